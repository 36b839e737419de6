"""The ROS 2 side of the bridge's `[network.ros2]` topics, without ROS 2: a zenoh subscriber that
does what an rmw_zenoh node does to take `/invs/global_map` (and the vehicles' lists), and checks
each piece of rmw_zenoh's conventions on its own.

    pip install eclipse-zenoh==1.10.2 rosbags==0.11.9 xxhash==3.5.0
    target/release/invs-runtime --config config/smoke.toml --prefix P &
    target/release/invs-runtime --config config/smoke.toml \
        --set 'network.ros2.listen=["tcp/127.0.0.1:7450"]' --set 'network.ros2.connect=[]' \
        node --prefix P bridge --ros2
    python3 examples/python/ros2_zenoh_sub.py --connect tcp/127.0.0.1:7450 --seconds 5

What it does, independently of the bridge's code:
- the type hash: RIHS01 computed here from rosbags' own ROS 2 Jazzy definition of
  visualization_msgs/msg/MarkerArray (REP 2011: the type description as
  rosidl_generator_type_description serializes it, default values left out, sha256);
- the key expression `<domain>/<topic>/visualization_msgs::msg::dds_::MarkerArray_/<hash>` built
  from that hash and subscribed to exactly (a wrong hash or type name receives nothing);
- the liveliness tokens under `@ros2_lv/<domain>/**`: the node's (NN) and each publisher's (MP),
  parsed by rmw_zenoh's grammar;
- each sample's attachment: 33 bytes, sequence number, source timestamp, GID length 16 and a
  GID equal to XXH3-128 of the publisher's token (the `xxhash` package);
- the payload: CDR decoded by rosbags' deserializer (`deserialize_cdr`) as a MarkerArray.

Prints one JSON object: `type_hash`, `tokens` (by kind), and per topic the messages received in
order (`sequence`, `source_timestamp_ns`, `received_ns` (CLOCK_REALTIME here), `stamp_ns`, the
markers' `frame_id`, `ns`, `id`, `type`, `action`, `position`, `scale`, `yaw_rad`) plus
`errors` (every convention broken; empty when all hold). The test `ros2_zenoh.rs` (tests/tests) runs it against a smoke run.
"""

import argparse
import hashlib
import json
import math
import struct
import sys
import threading
import time

import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
DDS_TYPE = "visualization_msgs::msg::dds_::MarkerArray_"

# type_description_interfaces/msg/FieldType ids of the rosbags base types.
BASE_IDS = {
    "int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7, "int64": 8,
    "uint64": 9, "float32": 10, "float64": 11, "char": 13, "bool": 15, "byte": 16, "string": 17,
}
NESTED = 1
UNBOUNDED_SEQUENCE = 144  # added to the element's id
ARRAY = 48


def field_type(ts, node):
    """(type_id, capacity, nested_type_name) of a rosbags field node."""
    kind = node[0].name
    if kind == "BASE":
        name, bound = node[1]
        if bound:
            raise ValueError(f"bounded {name} is not used by MarkerArray")
        return BASE_IDS[name], 0, ""
    if kind == "NAME":
        return NESTED, 0, node[1]
    if kind in ("SEQUENCE", "ARRAY"):
        (inner, size) = node[1]
        tid, _, nested = field_type(ts, inner)
        if kind == "SEQUENCE":
            if size:
                raise ValueError("bounded sequences are not used by MarkerArray")
            return tid + UNBOUNDED_SEQUENCE, 0, nested
        return tid + ARRAY, size, nested
    raise ValueError(f"field kind {kind}")


def individual(ts, name):
    fields = []
    for fname, node in ts.get_msgdef(name).fields:
        tid, cap, nested = field_type(ts, node)
        fields.append({
            "name": fname,
            "type": {"type_id": tid, "capacity": cap, "string_capacity": 0,
                     "nested_type_name": nested},
        })
    return {"type_name": name, "fields": fields}


def rihs01(ts, top):
    """rosidl_generator_type_description.calculate_type_hash of `top` (no default values)."""
    seen, queue = set(), [top]
    while queue:
        n = queue.pop()
        for f in individual(ts, n)["fields"]:
            nested = f["type"]["nested_type_name"]
            if nested and nested not in seen:
                seen.add(nested)
                queue.append(nested)
    desc = {
        "type_description": individual(ts, top),
        "referenced_type_descriptions": [individual(ts, n) for n in sorted(seen)],
    }
    text = json.dumps(desc, ensure_ascii=True, indent=None, separators=(", ", ": "),
                      sort_keys=False)
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def gid_of(token):
    # rmw_zenoh: XXH3-128 of the token, low 64 bits then high, each little-endian.
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


def parse_token(key):
    """rmw_zenoh's liveliness grammar: the parts by name, or None."""
    p = key.split("/")
    if len(p) < 9 or p[0] != "@ros2_lv":
        return None
    t = {"domain": p[1], "zid": p[2], "nid": p[3], "id": p[4], "kind": p[5],
         "enclave": p[6].replace("%", "/"), "namespace": p[7].replace("%", "/"),
         "node": p[8].replace("%", "/"), "key": key}
    if len(p) == 13:
        t.update(topic=p[9].replace("%", "/"), type=p[10].replace("%", "/"),
                 hash=p[11], qos=p[12])
    elif len(p) != 9:
        return None
    return t


def yaw_of(q):
    return 2.0 * math.atan2(q.z, q.w)


def main():
    a = argparse.ArgumentParser()
    a.add_argument("--connect", required=True, help="zenoh endpoint of the bridge or router")
    a.add_argument("--domain", type=int, default=0)
    a.add_argument("--topic", action="append", default=None,
                   help="topics to take (repeatable; default /invs/global_map)")
    a.add_argument("--seconds", type=float, default=5.0)
    a.add_argument("--until-messages", type=int, default=0,
                   help="stop early once every topic has this many messages")
    args = a.parse_args()
    topics = args.topic or ["/invs/global_map"]

    ts = get_typestore(Stores.ROS2_JAZZY)
    type_hash = rihs01(ts, MARKER_ARRAY)
    MarkerArray = ts.types[MARKER_ARRAY]

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    session = zenoh.open(conf)

    lock = threading.Lock()
    out = {"type_hash": type_hash, "tokens": {}, "topics": {t: [] for t in topics},
           "errors": []}
    tokens = {}  # key → parsed token
    gids = {}  # topic → the GID of its publisher's MP token

    def error(msg):
        with lock:
            if len(out["errors"]) < 50:
                out["errors"].append(msg)

    def on_token(sample):
        key = str(sample.key_expr)
        if sample.kind != zenoh.SampleKind.PUT:
            return
        t = parse_token(key)
        if t is None:
            error(f"a liveliness token rmw_zenoh would not parse: {key}")
            return
        with lock:
            tokens[key] = t
            if t["kind"] == "MP":
                gids[t["topic"]] = gid_of(key)

    lv_key = f"@ros2_lv/{args.domain}/**"
    lv_sub = session.liveliness().declare_subscriber(lv_key, on_token)
    for reply in session.liveliness().get(lv_key, timeout=2.0):
        if reply.ok is not None:
            on_token(reply.ok)

    def on_data(topic):
        def cb(sample):
            recv_ns = time.time_ns()
            att = sample.attachment
            att = bytes(att.to_bytes()) if att is not None else b""
            if len(att) != 33 or att[16] != 16:
                error(f"{topic}: attachment of {len(att)} bytes: {att.hex()}")
                return
            seq, src_ts = struct.unpack_from("<qq", att, 0)
            gid = att[17:]
            with lock:
                want = gids.get(topic)
            if want is not None and gid != want:
                error(f"{topic}: GID {gid.hex()} is not XXH3-128 of the MP token ({want.hex()})")
            try:
                msg = ts.deserialize_cdr(bytes(sample.payload.to_bytes()), MARKER_ARRAY)
            except Exception as e:  # noqa: BLE001 — any decode failure is the finding
                error(f"{topic}: rosbags cannot decode the CDR MarkerArray: {e}")
                return
            assert isinstance(msg, MarkerArray)
            markers = [{
                "frame_id": m.header.frame_id,
                "ns": m.ns, "id": m.id, "type": m.type, "action": m.action,
                "position": [m.pose.position.x, m.pose.position.y, m.pose.position.z],
                "scale": [m.scale.x, m.scale.y, m.scale.z],
                "yaw_rad": yaw_of(m.pose.orientation),
            } for m in msg.markers]
            stamp = (msg.markers[0].header.stamp if msg.markers else None)
            with lock:
                out["topics"][topic].append({
                    "sequence": seq, "source_timestamp_ns": src_ts, "received_ns": recv_ns,
                    "stamp_ns": stamp.sec * 1_000_000_000 + stamp.nanosec if stamp else None,
                    "markers": markers,
                })
        return cb

    subs = []
    for t in topics:
        key = f"{args.domain}/{t.strip('/')}/{DDS_TYPE}/{type_hash}"
        subs.append(session.declare_subscriber(key, on_data(t)))

    end = time.monotonic() + args.seconds
    while time.monotonic() < end:
        time.sleep(0.05)
        if args.until_messages:
            with lock:
                if all(len(v) >= args.until_messages for v in out["topics"].values()):
                    break

    with lock:
        for t in tokens.values():
            out["tokens"].setdefault(t["kind"], []).append(t)
        for t in topics:
            if t not in gids:
                error(f"{t}: no MP liveliness token")
        got = out["topics"]
        for t, msgs in got.items():
            seqs = [m["sequence"] for m in msgs]
            if seqs != sorted(seqs) or len(set(seqs)) != len(seqs):
                error(f"{t}: sequence numbers out of order: {seqs[:20]}")
        text = json.dumps(out)
    for s in subs:
        s.undeclare()
    lv_sub.undeclare()
    session.close()
    print(text)


if __name__ == "__main__":
    sys.exit(main())
