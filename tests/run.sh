#!/usr/bin/env bash
# The README's test command: installs the outside clients the tests drive (each only when
# missing), then runs every test target of the workspace, all of them even when one fails.
#
#   tests/run.sh            # everything
#   tests/run.sh -p invs-fusion   # extra arguments go to `cargo test`
#
# What it installs, and why:
# - the `iox2` CLI, iceoryx2-cli 0.10.0 (`cargo install`, ~4 min to compile once), and the Python
#   `iceoryx2` 0.10.0: tests/tests/outside_clients.rs runs the commands of docs/messages.md
#   against a live run; the version must equal the crates' (=0.10.0) or they do not see each other;
# - the Python `mcap` package: tests/tests/record.rs reads a recording back with it
#   (examples/python/read_recording.py);
# - the Python `mcap-ros2-support` 0.6.0 and `rosbags` 0.11.9: tests/tests/ros2_bag.rs decodes a
#   `--record-profile ros2` bag with both (examples/python/read_ros2_bag.py); tests/tests/real_lidar.rs
#   writes the KITTI frame as a bag with rosbags;
# - the Python `websockets` 17.4 and `protobuf` 7.37.1: tests/tests/live_view.rs connects a
#   Foxglove WebSocket client to `--view` and decodes what it serves (examples/python/live_view.py);
# - the Python `eclipse-zenoh` 1.10.2 (the zenoh crate's version) and `xxhash` 3.5.0:
#   tests/tests/ros2_zenoh.rs takes the bridge's ROS 2 topics as an rmw_zenoh node would
#   (examples/python/ros2_zenoh_sub.py; rosbags decodes the CDR, xxhash checks the GIDs);
# - `ip` (Debian's iproute2, as root only): tests/tests/multihost.rs makes network namespaces.
# Set INVS_NO_INSTALL=1 to install nothing (the tests that need a missing tool then fail and say
# which).
set -euo pipefail
cd "$(dirname "$0")/.."

if [ "${INVS_NO_INSTALL:-0}" != 1 ]; then
    if [ "$(iox2 service --version 2>/dev/null)" != "iox2 service 0.10.0" ]; then
        echo "tests/run.sh: installing the iox2 CLI (iceoryx2-cli 0.10.0, ~4 min)" >&2
        cargo install iceoryx2-cli --version 0.10.0 --locked
    fi
    py_version() {
        python3 -c "import importlib.metadata as m; print(m.version('$1'))" 2>/dev/null || true
    }
    if [ "$(py_version iceoryx2)" != "0.10.0" ]; then
        echo "tests/run.sh: installing the Python iceoryx2 0.10.0" >&2
        python3 -m pip install --quiet iceoryx2==0.10.0
    fi
    if [ -z "$(py_version mcap)" ]; then
        echo "tests/run.sh: installing the Python mcap package" >&2
        python3 -m pip install --quiet mcap
    fi
    if [ "$(py_version mcap-ros2-support)" != "0.6.0" ]; then
        echo "tests/run.sh: installing the Python mcap-ros2-support 0.6.0" >&2
        python3 -m pip install --quiet mcap-ros2-support==0.6.0
    fi
    if [ "$(py_version rosbags)" != "0.11.9" ]; then
        echo "tests/run.sh: installing the Python rosbags 0.11.9" >&2
        python3 -m pip install --quiet rosbags==0.11.9
    fi
    if [ "$(py_version websockets)" != "17.4" ]; then
        echo "tests/run.sh: installing the Python websockets 17.4" >&2
        python3 -m pip install --quiet websockets==17.4
    fi
    if [ "$(py_version protobuf)" != "7.37.1" ]; then
        echo "tests/run.sh: installing the Python protobuf 7.37.1" >&2
        python3 -m pip install --quiet protobuf==7.37.1
    fi
    if [ "$(py_version eclipse-zenoh)" != "1.10.2" ]; then
        echo "tests/run.sh: installing the Python eclipse-zenoh 1.10.2" >&2
        python3 -m pip install --quiet eclipse-zenoh==1.10.2
    fi
    if [ "$(py_version xxhash)" != "3.5.0" ]; then
        echo "tests/run.sh: installing the Python xxhash 3.5.0" >&2
        python3 -m pip install --quiet xxhash==3.5.0
    fi
    if ! command -v ip >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
        echo "tests/run.sh: installing iproute2 (ip) for the multi-host test" >&2
        apt-get update -qq && apt-get install -y -qq iproute2
    fi
fi

exec cargo test --workspace --release --no-fail-fast "$@"
