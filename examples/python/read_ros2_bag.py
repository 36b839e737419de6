"""Read an INVS recording made with `--record-profile ros2` with two independent ROS 2 readers
from PyPI and print what each decoded.

    pip install mcap-ros2-support rosbags
    target/release/invs-runtime --config config/smoke.toml --record R.mcap --record-profile ros2
    python3 examples/python/read_ros2_bag.py R/

The argument is the rosbag2 folder (R/ holds R_0.mcap and metadata.yaml). Prints one JSON
object with a part per reader:
- `mcap_ros2`: the MCAP file through `mcap.reader.make_reader` and mcap-ros2-support's
  `DecoderFactory` (the MCAP project's CDR decoder, reading the schemas in the file);
- `rosbags`: the folder through `rosbags.highlevel.AnyReader` (metadata.yaml, then the MCAP
  storage plugin; types from the definitions in the bag).
Each part has, per ROS 2 topic, the message count and type; per PointCloud2 topic the widths
and the first cloud's fields; per MarkerArray topic the marker counts and the first marker; and
every transform of /tf. The raw invs channels (no ROS type) are left out. The test
`a_ros2_profile_recording_decodes_with_mcap_ros2_and_rosbags` (tests/tests/record.rs) runs it.
"""

import json
import sys
from pathlib import Path

ROS_TYPES = {
    "sensor_msgs/msg/PointCloud2",
    "visualization_msgs/msg/MarkerArray",
    "tf2_msgs/msg/TFMessage",
}


def stamp(t):
    return [t.sec, t.nanosec]


class Collect:
    def __init__(self):
        self.topics = {}
        self.clouds = {}
        self.markers = {}
        self.tf = []

    def add(self, topic, msgtype, msg):
        t = self.topics.setdefault(topic, {"type": msgtype, "count": 0})
        t["count"] += 1
        if msgtype == "sensor_msgs/msg/PointCloud2":
            c = self.clouds.setdefault(topic, {"widths": []})
            c["widths"].append(msg.width)
            if "fields" not in c:
                c["fields"] = [[f.name, f.offset, f.datatype, f.count] for f in msg.fields]
                c["frame_id"] = msg.header.frame_id
                c["stamp"] = stamp(msg.header.stamp)
                c["height"] = msg.height
                c["point_step"] = msg.point_step
                c["row_step"] = msg.row_step
                c["data_len"] = len(msg.data)
                c["is_bigendian"] = bool(msg.is_bigendian)
                c["is_dense"] = bool(msg.is_dense)
        elif msgtype == "visualization_msgs/msg/MarkerArray":
            m = self.markers.setdefault(topic, {"counts": []})
            m["counts"].append(len(msg.markers))
            if "first" not in m and msg.markers:
                k = msg.markers[0]
                m["first"] = {
                    "frame_id": k.header.frame_id,
                    "stamp": stamp(k.header.stamp),
                    "ns": k.ns,
                    "id": k.id,
                    "type": k.type,
                    "action": k.action,
                    "position": [k.pose.position.x, k.pose.position.y, k.pose.position.z],
                    "orientation": [
                        k.pose.orientation.x,
                        k.pose.orientation.y,
                        k.pose.orientation.z,
                        k.pose.orientation.w,
                    ],
                    "scale": [k.scale.x, k.scale.y, k.scale.z],
                    "color": [k.color.r, k.color.g, k.color.b, k.color.a],
                    "lifetime": [k.lifetime.sec, k.lifetime.nanosec],
                }
        elif msgtype == "tf2_msgs/msg/TFMessage":
            for tr in msg.transforms:
                v, q = tr.transform.translation, tr.transform.rotation
                self.tf.append(
                    {
                        "parent": tr.header.frame_id,
                        "child": tr.child_frame_id,
                        "stamp": stamp(tr.header.stamp),
                        "translation": [v.x, v.y, v.z],
                        "rotation": [q.x, q.y, q.z, q.w],
                    }
                )

    def result(self):
        return {
            "topics": self.topics,
            "clouds": self.clouds,
            "markers": self.markers,
            "tf": self.tf,
        }


def with_mcap_ros2(mcap_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = Collect()
    profile = None
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        profile = reader.get_header().profile
        summary = reader.get_summary()
        ros_topics = [
            c.topic
            for c in summary.channels.values()
            if c.message_encoding == "cdr"
            and summary.schemas[c.schema_id].encoding == "ros2msg"
        ]
        for schema, channel, _message, decoded in reader.iter_decoded_messages(
            topics=ros_topics
        ):
            out.add(channel.topic, schema.name, decoded)
    r = out.result()
    r["profile"] = profile
    return r


def with_rosbags(bag):
    from rosbags.highlevel import AnyReader

    out = Collect()
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.msgtype in ROS_TYPES]
        for conn, _t, raw in reader.messages(connections=conns):
            out.add(conn.topic, conn.msgtype, reader.deserialize(raw, conn.msgtype))
    return out.result()


def main() -> None:
    bag = Path(sys.argv[1])
    files = sorted(bag.glob("*.mcap"))
    if len(files) != 1:
        sys.exit(f"{bag}: expected one .mcap file in the bag folder, found {len(files)}")
    print(json.dumps({"mcap_ros2": with_mcap_ros2(files[0]), "rosbags": with_rosbags(bag)}))


if __name__ == "__main__":
    main()
