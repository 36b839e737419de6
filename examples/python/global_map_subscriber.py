"""Subscribe to the INVS global map and print it (iceoryx2 0.10.0 Python binding).

    pip install iceoryx2==0.10.0
    target/release/invs-runtime soak --config config/smoke.toml --prefix invs_ --duration 60s --quiet &
    python3 examples/python/global_map_subscriber.py --prefix invs_ --count 10

The layouts below mirror runtime/msgs/src/lib.rs (see docs/messages.md). iceoryx2 compares type
name, size and alignment of payload and user header: `type_name()` must return the Rust
`#[type_name]`, the user header must be declared, field order and types must match exactly, or
the open fails with IncompatibleTypes. The test `the_documented_live_run_commands_work`
(tests/tests/outside_clients.rs) runs this script against a live run.
"""

import argparse
import ctypes
import time

import iceoryx2 as iox2

MAX_VEHICLES = 1024
GLOBAL_MAP_CAPACITY = 2048


class MapObject(ctypes.Structure):
    _fields_ = [
        ("center_m", ctypes.c_float * 3),
        ("size_m", ctypes.c_float * 3),
        ("yaw_rad", ctypes.c_float),
        ("score", ctypes.c_float),
        ("support_mask", ctypes.c_uint32),
        ("support_count", ctypes.c_uint32),
        ("id", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "invs::MapObject"


class GlobalMap(ctypes.Structure):
    _fields_ = [
        ("count", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
        ("objects", MapObject * GLOBAL_MAP_CAPACITY),
    ]

    @staticmethod
    def type_name() -> str:
        return "invs::GlobalMap"


class VehicleMask(ctypes.Structure):
    """Vehicle k: bit k % 64 of words[k // 64]."""

    _fields_ = [("words", ctypes.c_uint64 * (MAX_VEHICLES // 64))]

    @staticmethod
    def type_name() -> str:
        return "invs::VehicleMask"


class MapHeader(ctypes.Structure):
    _fields_ = [
        ("layout_hash", ctypes.c_uint64),
        ("run_id", ctypes.c_uint64),
        ("frame", ctypes.c_uint64),
        ("capture_ns", ctypes.c_uint64),
        ("send_ns", ctypes.c_uint64),
        ("fusion_ns", ctypes.c_uint64),
        ("expected_lists", ctypes.c_uint32),
        ("received_lists", ctypes.c_uint32),
        ("received_mask", ctypes.c_uint32),
        ("fused_at_bound", ctypes.c_uint32),
        ("late_lists", ctypes.c_uint32),
        ("rejected_objects", ctypes.c_uint32),
        ("rejected_lists", ctypes.c_uint32),
        ("skipped_frames", ctypes.c_uint32),
        ("scenario_frame", ctypes.c_uint32),
        ("student_mask", ctypes.c_uint32),
        ("received", VehicleMask),
        ("list_transit_ns", ctypes.c_uint64 * MAX_VEHICLES),
    ]

    @staticmethod
    def type_name() -> str:
        return "invs::MapHeader"


def open_service(node, name, wait_s: float):
    """Opens the global map, waiting up to `wait_s` for the edge to create it."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return (
                node.service_builder(name)
                .publish_subscribe(GlobalMap)
                .user_header(MapHeader)
                .open()
            )
        except iox2.PublishSubscribeOpenError as e:
            # Only "not there yet" is worth waiting for; IncompatibleTypes etc. are final.
            if "DoesNotExist" not in str(e) or time.monotonic() >= deadline:
                raise
            time.sleep(0.1)


def print_map(h, m) -> None:
    now_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
    print(
        f"frame {h.frame} (scenario {h.scenario_frame}): {m.count} objects, "
        f"lists {h.received_lists}/{h.expected_lists}, "
        f"capture->publish {(h.send_ns - h.capture_ns) / 1e6:.2f} ms, "
        f"age {(now_ns - h.capture_ns) / 1e6:.2f} ms",
        flush=True,
    )
    for o in m.objects[: min(m.count, 5)]:
        print(
            f"  #{o.id} x={o.center_m[0]:.1f} y={o.center_m[1]:.1f} "
            f"l={o.size_m[0]:.1f} w={o.size_m[1]:.1f} yaw={o.yaw_rad:.2f} "
            f"score={o.score:.2f} vehicles={o.support_mask:#x}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", default="invs_", help="iceoryx2 prefix of the run ([runtime] prefix)")
    ap.add_argument("--count", type=int, default=0, help="stop after this many maps (0: run until Ctrl-C)")
    ap.add_argument("--wait", type=float, default=10.0, help="seconds to wait for the service to appear")
    args = ap.parse_args()

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    config = iox2.config.global_config()
    config.global_cfg.prefix = iox2.FileName.new(args.prefix)
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
    name = iox2.ServiceName.new("invs/edge/global_map")
    service = open_service(node, name, args.wait)
    # The newest 2 maps are enough here (the service allows a queue of 64).
    subscriber = service.subscriber_builder().buffer_size(2).create()
    # The edge notifies the event service of the same name after every map: wait on it.
    listener = node.service_builder(name).event().open().listener_builder().create()

    seen = 0
    try:
        while args.count == 0 or seen < args.count:
            # One wait returns every pending activation: the listener is drained.
            listener.timed_wait(iox2.Duration.from_millis(500))
            while args.count == 0 or seen < args.count:
                sample = subscriber.receive()
                if sample is None:
                    break
                print_map(sample.user_header().contents, sample.payload().contents)
                # At most 2 samples may be borrowed: give this one back before the next receive.
                sample.delete()
                seen += 1
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
