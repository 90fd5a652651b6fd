#!/usr/bin/env python3
"""A Foxglove WebSocket client, as the Foxglove app speaks to `dpdl-view`.

Run by `processes/view/tests/live.rs` on the `websockets` package (no Foxglove code):

    foxglove_client.py check URI   connect, read the advertised channels, subscribe to
                                   /camera/rgb, /tf_static and /dpdl/predicates, decode an
                                   image, unsubscribe, disconnect; print what it saw as JSON
    foxglove_client.py stall URI S connect, subscribe to every channel, then read nothing
                                   for S seconds (a client that has stopped reading)

The protocol (https://github.com/foxglove/ws-protocol, subprotocol foxglove.sdk.v1): JSON
text messages (serverInfo, advertise, subscribe, unsubscribe) and binary ones whose first
byte is the opcode: 0x01 message data (u32 subscription id, u64 log time ns, payload),
0x02 time (u64 ns). Integers little-endian.
"""

import json
import struct
import sys
import time

from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA, TIME = 0x01, 0x02


def varint(buf, i):
    value, shift = 0, 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def protobuf_fields(buf):
    """Top-level fields of a protobuf message: field number -> list of values (ints for
    varints and fixed32, bytes for length-delimited and fixed64)."""
    fields, i = {}, 0
    while i < len(buf):
        key, i = varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = varint(buf, i)
        elif wire == 2:
            n, i = varint(buf, i)
            value, i = bytes(buf[i : i + n]), i + n
        elif wire == 1:
            value, i = bytes(buf[i : i + 8]), i + 8
        elif wire == 5:
            value, i = int.from_bytes(buf[i : i + 4], "little"), i + 4
        else:
            raise ValueError(f"wire type {wire}")
        fields.setdefault(number, []).append(value)
    return fields


def raw_image(payload):
    """foxglove.RawImage: timestamp 1, frame_id 7, width 2, height 3, encoding 4, step 5
    (the three fixed32), data 6."""
    f = protobuf_fields(payload)
    one = lambda n, default=0: f.get(n, [default])[0]  # noqa: E731
    return {
        "frame_id": one(7, b"").decode(),
        "width": one(2),
        "height": one(3),
        "encoding": one(4, b"").decode(),
        "step": one(5),
        "bytes": len(one(6, b"")),
    }


def frame_ids(payload):
    """Child frame ids of a foxglove.FrameTransforms (transforms 1; child_frame_id 3)."""
    return [protobuf_fields(t).get(3, [b""])[0].decode() for t in protobuf_fields(payload).get(1, [])]


def channels_of(ws, deadline_s=10.0, quiet_s=0.5):
    """serverInfo and the advertised channels (by topic): what was advertised until no new
    advertisement came for `quiet_s` (foxglove may advertise channel by channel)."""
    server, channels, end = None, {}, time.monotonic() + deadline_s
    last_news = time.monotonic()
    while time.monotonic() < end:
        if channels and time.monotonic() - last_news > quiet_s:
            break
        try:
            msg = ws.recv(timeout=0.1)
        except TimeoutError:
            continue
        if isinstance(msg, str):
            m = json.loads(msg)
            if m["op"] == "serverInfo":
                server = m
            elif m["op"] == "advertise":
                for c in m["channels"]:
                    channels[c["topic"]] = c
                last_news = time.monotonic()
    return server, channels


def check(uri):
    out = {"time_messages": 0}
    with connect(uri, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        server, channels = channels_of(ws)
        out["server"] = {"name": server["name"], "capabilities": server["capabilities"]}
        out["channels"] = {
            t: {"schemaName": c["schemaName"], "encoding": c["encoding"]} for t, c in channels.items()
        }
        wanted = {1: "/camera/rgb", 2: "/tf_static", 3: "/dpdl/predicates"}
        ws.send(json.dumps({
            "op": "subscribe",
            "subscriptions": [{"id": i, "channelId": channels[t]["id"]} for i, t in wanted.items()],
        }))
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not all(k in out for k in ("image", "tf_static", "predicates")):
            msg = ws.recv(timeout=max(0.1, end - time.monotonic()))
            if isinstance(msg, str):
                continue
            if msg[0] == TIME:
                out["time_messages"] += 1
                continue
            assert msg[0] == MESSAGE_DATA, msg[0]
            sub, log_time = struct.unpack_from("<IQ", msg, 1)
            payload = msg[13:]
            if sub == 1 and "image" not in out:
                out["image"] = raw_image(payload) | {"log_time_ns": log_time}
            elif sub == 2:
                out["tf_static"] = frame_ids(payload)
            elif sub == 3 and "predicates" not in out:
                p = json.loads(payload)
                out["predicates"] = {"facts": len(p["facts"]), "true": p["true"]}
        # Unsubscribed, no more images: what is already on its way is read for 1 s first.
        # Time messages are counted here too: the server sends them on its control queue,
        # apart from the data, so the first image may overtake the first one.
        ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [1]}))
        images_after = 0
        for settling in (True, False):
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                try:
                    msg = ws.recv(timeout=max(0.05, end - time.monotonic()))
                except TimeoutError:
                    break
                if isinstance(msg, bytes) and msg[0] == TIME:
                    out["time_messages"] += 1
                elif isinstance(msg, bytes) and msg[0] == MESSAGE_DATA and not settling:
                    images_after += struct.unpack_from("<I", msg, 1)[0] == 1
        out["images_after_unsubscribe"] = images_after
    print(json.dumps(out))


def stall(uri, seconds):
    # max_queue: websockets stops reading the socket once 4 frames wait unread, so the
    # server's socket and then its queue for this client fill up.
    with connect(uri, subprotocols=[SUBPROTOCOL], max_size=None, max_queue=4) as ws:
        _, channels = channels_of(ws, quiet_s=0.1)
        ws.send(json.dumps({
            "op": "subscribe",
            "subscriptions": [{"id": i, "channelId": c["id"]} for i, c in enumerate(channels.values())],
        }))
        print(json.dumps({"subscribed": sorted(channels)}), flush=True)
        time.sleep(seconds)


if __name__ == "__main__":
    if sys.argv[1] == "check":
        check(sys.argv[2])
    elif sys.argv[1] == "stall":
        stall(sys.argv[2], float(sys.argv[3]))
    else:
        sys.exit(f"unknown mode {sys.argv[1]}")
