"""Read an INVS MCAP recording with the Python `mcap` package and print what it holds.

    pip install mcap protobuf
    target/release/invs-runtime --config config/smoke.toml --record R.mcap
    python3 examples/python/read_recording.py R.mcap

Prints one JSON object: per topic the message count, message encoding, schema name and (for
the raw channels) the `invs.type` and `invs.layout` metadata; the frames of the recorded global
maps (read from the raw `invs::MapHeader` bytes); and a check of every `foxglove.PointCloud`
message, decoded with the protobuf schema the file carries (its data holds whole 16-byte
points, x, y, z, intensity). The test `a_recorded_smoke_run_reads_back_and_replays_identically`
(tests/tests/record.rs) runs it.
"""

import json
import struct
import sys

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader


def protobuf_class(schema):
    """The message class of an MCAP `protobuf` schema record (a FileDescriptorSet)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    pending, added = list(fds.file), set()
    while pending:  # dependencies first
        ready = [f for f in pending if all(d in added for d in f.dependency)]
        if not ready:
            raise ValueError(f"{schema.name}: unresolvable dependencies")
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            pending.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def main() -> None:
    path = sys.argv[1]
    topics = {}
    map_frames = []
    clouds_checked = 0
    classes = {}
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
                assert schema.encoding == "protobuf", schema.encoding
                if schema.id not in classes:
                    classes[schema.id] = protobuf_class(schema)
                cloud = classes[schema.id].FromString(message.data)
                assert cloud.point_stride == 16, cloud.point_stride
                assert len(cloud.data) % 16 == 0, len(cloud.data)
                assert [f.name for f in cloud.fields] == ["x", "y", "z", "intensity"]
                # foxglove.NumericType FLOAT32
                assert all(f.type == 7 for f in cloud.fields), list(cloud.fields)
                assert cloud.frame_id == channel.topic.split("/")[2], cloud.frame_id
                clouds_checked += 1
    print(
        json.dumps(
            {"topics": topics, "map_frames": map_frames, "clouds_checked": clouds_checked},
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
