#!/usr/bin/env python3
"""A Foxglove WebSocket client (protocol foxglove.websocket.v1) for the live view.

Connects to ws://HOST:PORT (retrying until --connect-timeout), reads the
server's channel advertisements, subscribes to the --topic channels, and
decodes every message by the protobuf schema its channel advertises
(google.protobuf, from the FileDescriptorSet in the advertisement). Writes one
JSON line per message to stdout:

    {"topic": ..., "log_time": ns, "payload": base64, "message": {decoded fields}}

and a last line {"done": true, "channels": [topics advertised]} when the server
closes the connection or --seconds have passed.

--read-nothing subscribes to every channel and then reads nothing (a stalled
client) until --seconds have passed or the server goes away; the server must
drop it without slowing the run.
"""

import argparse
import base64
import json
import socket
import struct
import sys
import time

from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.websocket.v1"
MESSAGE_DATA = 0x01


def message_class(schema_name, schema_b64):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    added = set()
    while pending:
        progress = False
        for f in list(pending):
            if all(d in added for d in f.dependency):
                pool.Add(f)
                added.add(f.name)
                pending.remove(f)
                progress = True
        if not progress:
            raise SystemExit(f"schema {schema_name}: unresolved imports {[f.name for f in pending]}")
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def open_connection(url, timeout):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return connect(url, subprotocols=[SUBPROTOCOL], open_timeout=2, max_size=None)
        except (OSError, ConnectionClosed, TimeoutError) as e:
            if time.monotonic() > deadline:
                raise SystemExit(f"cannot connect to {url}: {e}")
            time.sleep(0.05)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("url")
    ap.add_argument("--topic", action="append", default=[])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--connect-timeout", type=float, default=30.0)
    ap.add_argument("--read-nothing", action="store_true")
    args = ap.parse_args()

    with open_connection(args.url, args.connect_timeout) as ws:
        run(ws, args)


def run(ws, args):
    assert ws.subprotocol == SUBPROTOCOL, ws.subprotocol
    channels = {}
    deadline = time.monotonic() + args.seconds
    # The server sends serverInfo, then advertises its channels.
    wanted = set(args.topic)
    subscribed = {}
    out = sys.stdout
    try:
        while time.monotonic() < deadline:
            try:
                frame = ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        if args.read_nothing or ch["topic"] in wanted:
                            sid = len(subscribed) + 1
                            subscribed[sid] = ch
                            subs.append({"id": sid, "channelId": ch["id"]})
                    if subs:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    if args.read_nothing:
                        # A stalled client: never read again.
                        sock = ws.socket
                        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
                        while time.monotonic() < deadline:
                            time.sleep(0.1)
                        break
                continue
            if not frame or frame[0] != MESSAGE_DATA:
                continue
            sid, log_time = struct.unpack_from("<IQ", frame, 1)
            payload = frame[13:]
            ch = subscribed.get(sid)
            if ch is None:
                continue
            if "class" not in ch:
                if ch["encoding"] != "protobuf":
                    raise SystemExit(f"{ch['topic']}: encoding {ch['encoding']}")
                ch["class"] = message_class(ch["schemaName"], ch["schema"])
            decoded = ch["class"].FromString(payload)
            out.write(
                json.dumps(
                    {
                        "topic": ch["topic"],
                        "log_time": log_time,
                        "payload": base64.b64encode(payload).decode(),
                        "message": json_format.MessageToDict(decoded, preserving_proto_field_name=True),
                    }
                )
                + "\n"
            )
    except ConnectionClosed:
        pass
    out.write(json.dumps({"done": True, "channels": sorted(c["topic"] for c in channels.values())}) + "\n")
    out.flush()


if __name__ == "__main__":
    main()
