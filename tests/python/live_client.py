"""A viewer of advice's live view written against the Foxglove WebSocket protocol's published
spec (subprotocol `foxglove.sdk.v1`, github.com/foxglove/ws-protocol): it waits for the server's
`advertise`, subscribes to the topics asked, decodes each binary Message Data frame (opcode 1,
u32 subscription id, u64 timestamp, payload) against the schema advertised with its channel,
and prints what it got as JSON.

  live_client.py URL --topics /tf /robot/state --seconds 3
  live_client.py URL --topics /robot/state --stall 5   # subscribe, then stop reading for 5 s

Prints {"advertised": {topic: schema name}, "received": {topic: n}, "first": {topic: decoded},
"ticks": [tick of every /robot/state received], "stamps": {topic: [ns, ...]}}."""
import argparse
import asyncio
import base64
import json
import struct
import time

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


def decoder_for(channel):
    if channel["encoding"] == "json":
        return lambda data: json.loads(data)
    assert channel["encoding"] == "protobuf", channel
    assert channel["schemaEncoding"] == "protobuf", channel
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))

    def decode(data):
        msg = cls.FromString(data)
        out = {}
        for field in msg.DESCRIPTOR.fields:
            value = getattr(msg, field.name)
            out[field.name] = list(value) if field.is_repeated and field.type != field.TYPE_MESSAGE else (
                len(value) if field.is_repeated else value)
        return out

    return decode


async def main(url, topics, seconds, stall):
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        channels = {}
        deadline = time.monotonic() + 20
        while not all(t in channels for t in topics):
            if time.monotonic() > deadline:
                raise SystemExit(f"not advertised within 20 s: {set(topics) - set(channels)}")
            msg = await asyncio.wait_for(ws.recv(), 20)
            if isinstance(msg, str):
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    for c in m["channels"]:
                        channels[c["topic"]] = c
        subs = {i + 1: channels[t] for i, t in enumerate(topics)}
        decoders = {i: decoder_for(c) for i, c in subs.items()}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": c["id"]} for i, c in subs.items()]}))
        if stall > 0:
            # A viewer that stops reading: the server's queue for it fills.
            await asyncio.sleep(stall)
        received, first, ticks, stamps = {}, {}, [], {}
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.01, end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(msg, str) or msg[0] != 1:
                continue
            sub, stamp = struct.unpack_from("<IQ", msg, 1)
            topic = subs[sub]["topic"]
            value = decoders[sub](msg[13:])
            received[topic] = received.get(topic, 0) + 1
            first.setdefault(topic, value)
            stamps.setdefault(topic, []).append(stamp)
            if topic == "/robot/state":
                ticks.append(value["tick"])
        print(json.dumps({"advertised": {t: c["schemaName"] for t, c in channels.items()},
                          "received": received, "first": first, "ticks": ticks, "stamps": stamps}))


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("url")
    p.add_argument("--topics", nargs="+", required=True)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--stall", type=float, default=0.0)
    a = p.parse_args()
    asyncio.run(main(a.url, a.topics, a.seconds, a.stall))
