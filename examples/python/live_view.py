"""A Foxglove WebSocket client of the INVS live view: connects, lists the advertised channels,
subscribes, decodes what arrives and prints one JSON object.

    pip install websockets protobuf
    target/release/invs-runtime --config config/smoke.toml --view          # ws://127.0.0.1:8765
    python3 examples/python/live_view.py ws://127.0.0.1:8765 --per-channel 5

The protobuf channels (`foxglove.PointCloud`, `foxglove.SceneUpdate`, `foxglove.FrameTransforms`)
are decoded with the schema the server advertises (a base64 FileDescriptorSet, read with the
`protobuf` package's descriptor pool), the `json` ones (`invs.Latency`) as JSON. Options:

- `--per-channel N`: stop once every channel of the wanted schemas (`--schemas`) has sent N
  messages (default 3), or at `--timeout`;
- `--dump DIR`: also write each message's bytes to DIR (named in the output), so a test can
  compare them with what the recording's view encoder makes of the same raw sample;
- `--slow-ms MS --duration S`: a slow viewer for S seconds — it sleeps MS after every message
  it reads, and the server must drop for it, never the run (benches/results/live_view.md).

The test `a_live_view_serves_the_recordings_view_channels` (tests/tests/live_view.rs) runs it.
"""

import argparse
import asyncio
import base64
import json
import os
import struct
import sys
import time

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

SUBPROTOCOL = "foxglove.websocket.v1"
# Server → client binary opcodes (foxglove.websocket.v1).
MESSAGE_DATA = 0x01


def protobuf_class(schema_name: str, schema_b64: str):
    """The message class of `schema_name` from an advertised FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    added = set()
    # Dependencies first, whatever order the set lists them in.
    while pending:
        ready = [f for f in pending if all(d in added for d in f.dependency)]
        if not ready:
            raise ValueError(f"{schema_name}: unresolvable dependencies in the schema")
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            pending.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def summary(schema_name: str, msg) -> dict:
    """The values a test checks, per schema."""
    if schema_name == "foxglove.PointCloud":
        stride = msg.point_stride
        first = list(struct.unpack_from("<4f", msg.data, 0)) if len(msg.data) >= 16 else []
        return {
            "frame_id": msg.frame_id,
            "point_stride": stride,
            "points": len(msg.data) // stride if stride else 0,
            "data_bytes": len(msg.data),
            "fields": [(f.name, f.offset, f.type) for f in msg.fields],
            "first_point": first,
            "stamp_ns": msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos,
        }
    if schema_name == "foxglove.SceneUpdate":
        return {
            "entities": [
                {
                    "id": e.id,
                    "frame_id": e.frame_id,
                    "cubes": len(e.cubes),
                    "first_cube": (
                        [e.cubes[0].pose.position.x, e.cubes[0].pose.position.y,
                         e.cubes[0].size.x, e.cubes[0].size.y, e.cubes[0].size.z]
                        if e.cubes else []
                    ),
                }
                for e in msg.entities
            ],
        }
    if schema_name == "foxglove.FrameTransforms":
        return {
            "transforms": [
                {
                    "parent": t.parent_frame_id,
                    "child": t.child_frame_id,
                    "translation": [t.translation.x, t.translation.y, t.translation.z],
                    "rotation": [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w],
                }
                for t in msg.transforms
            ],
        }
    return {}


async def connect(url: str, timeout_s: float):
    """Connects, retrying while the server is not up yet."""
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            return await websockets.connect(
                url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=5
            )
        except (OSError, websockets.exceptions.InvalidHandshake):
            if time.monotonic() > t_end:
                raise
            await asyncio.sleep(0.2)


async def run(args) -> dict:
    wanted = set(args.schemas.split(","))
    ws = await connect(args.url, args.timeout)
    out = {
        "subprotocol": ws.subprotocol,
        "server": {},
        "channels": [],
        "messages": [],
        "received": {},
    }
    channels = {}  # id -> advertised channel
    decoders = {}  # channel id -> callable(bytes) -> (decoded summary)
    subs = {}  # subscription id -> channel id
    counts = {}  # topic -> messages received
    t_end = time.monotonic() + (args.duration or args.timeout)
    if args.dump:
        os.makedirs(args.dump, exist_ok=True)
    try:
        while time.monotonic() < t_end:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(0.05, t_end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            except websockets.exceptions.ConnectionClosed:
                # The run ended (its view stops with it).
                out["closed_by_server"] = True
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                op = msg.get("op")
                if op == "serverInfo":
                    out["server"] = {k: msg.get(k) for k in ("name", "capabilities")}
                elif op == "advertise":
                    new = []
                    for c in msg["channels"]:
                        channels[c["id"]] = c
                        out["channels"].append(
                            {k: c.get(k) for k in ("id", "topic", "encoding", "schemaName", "schemaEncoding")}
                        )
                        if c["encoding"] == "protobuf":
                            cls = protobuf_class(c["schemaName"], c["schema"])
                            decoders[c["id"]] = (lambda cls: lambda b: cls.FromString(b))(cls)
                        elif c["encoding"] == "json":
                            decoders[c["id"]] = lambda b: json.loads(b)
                        new.append(c["id"])
                    sub = [{"id": 1000 + cid, "channelId": cid} for cid in new]
                    for s in sub:
                        subs[s["id"]] = s["channelId"]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": sub}))
                continue
            if not frame or frame[0] != MESSAGE_DATA:
                continue
            sub_id, log_time_ns = struct.unpack_from("<IQ", frame, 1)
            payload = bytes(frame[13:])
            c = channels[subs[sub_id]]
            topic, schema = c["topic"], c["schemaName"]
            counts[topic] = counts.get(topic, 0) + 1
            if args.slow_ms:
                # A slow viewer: it reads, then dawdles; the server's queue for it fills.
                await asyncio.sleep(args.slow_ms / 1e3)
                continue
            if counts[topic] > args.per_channel:
                continue
            decoded = decoders[c["id"]](payload)
            rec = {
                "topic": topic,
                "schema": schema,
                "log_time_ns": log_time_ns,
                "bytes": len(payload),
                "decoded": decoded if isinstance(decoded, dict) else summary(schema, decoded),
            }
            if args.dump:
                name = f"{len(out['messages']):05d}.bin"
                with open(os.path.join(args.dump, name), "wb") as f:
                    f.write(payload)
                rec["file"] = name
            out["messages"].append(rec)
            done = [
                counts.get(ch["topic"], 0) >= args.per_channel
                for ch in channels.values()
                if ch["schemaName"] in wanted
            ]
            if not args.duration and done and all(done):
                break
    finally:
        await ws.close()
    out["received"] = counts
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("url", nargs="?", default="ws://127.0.0.1:8765")
    p.add_argument("--per-channel", type=int, default=3)
    p.add_argument("--schemas", default="foxglove.PointCloud,foxglove.SceneUpdate")
    p.add_argument("--timeout", type=float, default=60.0)
    p.add_argument("--dump", default="")
    p.add_argument("--slow-ms", type=float, default=0.0)
    p.add_argument("--duration", type=float, default=0.0)
    p.add_argument("--out", default="", help="write the JSON here instead of stdout")
    args = p.parse_args()
    out = asyncio.run(run(args))
    text = json.dumps(out, indent=1)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
