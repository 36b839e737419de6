"""Read an INVS MCAP recording with the Python `mcap` package and print what it holds.

    pip install mcap
    target/release/invs-runtime --config config/smoke.toml --record R.mcap
    python3 examples/python/read_recording.py R.mcap

Prints one JSON object: per topic the message count, message encoding, schema name and (for
the raw channels) the `invs.type` and `invs.layout` metadata; the frames of the recorded global
maps (read from the raw `invs::MapHeader` bytes); and a check of every `foxglove.PointCloud`
message (its base64 data holds whole 16-byte points). The test
`a_recorded_smoke_run_reads_back_and_replays_identically` (tests/tests/record.rs) runs it.
"""

import base64
import json
import struct
import sys

from mcap.reader import make_reader


def main() -> None:
    path = sys.argv[1]
    topics = {}
    map_frames = []
    clouds_checked = 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            topics[channel.topic] = {
                "count": 0,
                "encoding": channel.message_encoding,
                "schema": schema.name if schema else "",
                "type": channel.metadata.get("invs.type", ""),
                "layout": channel.metadata.get("invs.layout", ""),
            }
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic]["count"] += 1
            if channel.topic == "invs/edge/global_map":
                # MapHeader: layout_hash, run_id, frame (u64 at offset 16), ...
                (frame,) = struct.unpack_from("<Q", message.data, 16)
                map_frames.append(frame)
            if schema is not None and schema.name == "foxglove.PointCloud":
                cloud = json.loads(message.data)
                data = base64.b64decode(cloud["data"])
                assert cloud["point_stride"] == 16, cloud["point_stride"]
                assert len(data) % 16 == 0, len(data)
                assert [f["name"] for f in cloud["fields"]] == ["x", "y", "z", "intensity"]
                clouds_checked += 1
    print(
        json.dumps(
            {"topics": topics, "map_frames": map_frames, "clouds_checked": clouds_checked},
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
