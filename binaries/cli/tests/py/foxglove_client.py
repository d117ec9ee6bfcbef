#!/usr/bin/env python3
"""An independent client of the Foxglove WebSocket protocol (v1), written against the
protocol's specification with the `websockets` package alone, no Foxglove SDK: what
tests/view.rs checks `dressflow view` and `dressflow replay --view` with.

The protocol's v1 is named `foxglove.websocket.v1` by the ws-protocol servers and
`foxglove.sdk.v1` by the Foxglove SDK's (the same messages under a new name; the SDK's server
refuses the old name): the client offers both, as the Foxglove app does, and speaks either.

It connects (retrying until the server listens), reads `serverInfo` and `advertise`, subscribes
to the channels of the topics asked for as soon as they are advertised, decodes each binary
`messageData` frame (opcode 0x01, subscription id u32 LE, log time u64 LE, payload), parses the
payload as JSON and validates it against the channel's advertised jsonschema. It prints one JSON
line per advertised channel ({"advertised": topic, ..., "unreadable": why Foxglove's schema
reader would refuse its schema, see foxglove_schema.py}) and one per message of the topics asked
for ({"topic", "log_time", "valid", "error", "message"}), and exits when every topic has --count
messages; 2 if --timeout passes first.

    foxglove_client.py ws://127.0.0.1:8765 --topic safety-gate/status --count 5
"""
import argparse
import asyncio
import json
import struct
import sys
import time

import jsonschema
import websockets

import foxglove_schema

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01
HEADER = struct.Struct("<BIQ")


def emit(line):
    print(json.dumps(line), flush=True)


async def connect(url, deadline):
    """The server may not be listening yet: retry until the deadline."""
    while True:
        try:
            return await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None)
        except (OSError, websockets.exceptions.InvalidHandshake) as e:
            if time.monotonic() >= deadline:
                raise SystemExit(f"cannot connect to {url}: {e}")
            await asyncio.sleep(0.1)


async def run(args):
    deadline = time.monotonic() + args.timeout
    ws = await connect(args.url, deadline)
    if ws.subprotocol not in SUBPROTOCOLS:
        raise SystemExit(f"the server chose subprotocol {ws.subprotocol!r}")
    wanted = set(args.topic)
    # subscription id -> (topic, validator)
    subscriptions = {}
    counts = {t: 0 for t in wanted}
    server_info = False
    try:
        while any(c < args.count for c in counts.values()):
            left = deadline - time.monotonic()
            if left <= 0:
                print(f"timed out: messages per topic {counts}, serverInfo seen: {server_info}",
                      file=sys.stderr)
                return 2
            try:
                frame = await asyncio.wait_for(ws.recv(), left)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                op = json.loads(frame)
                if op.get("op") == "serverInfo":
                    server_info = True
                elif op.get("op") == "advertise":
                    subscribe = []
                    for ch in op["channels"]:
                        schema = json.loads(ch["schema"])
                        emit({
                            "advertised": ch["topic"],
                            "encoding": ch["encoding"],
                            "schema_name": ch["schemaName"],
                            "schema_encoding": ch.get("schemaEncoding"),
                            "unreadable": foxglove_schema.problems(schema),
                        })
                        if ch["topic"] not in wanted:
                            continue
                        cls = jsonschema.validators.validator_for(schema)
                        cls.check_schema(schema)
                        sub_id = len(subscriptions) + 1
                        subscriptions[sub_id] = (ch["topic"], cls(schema))
                        subscribe.append({"id": sub_id, "channelId": ch["id"]})
                    if subscribe:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscribe}))
                continue
            if len(frame) < HEADER.size or frame[0] != MESSAGE_DATA:
                continue
            _, sub_id, log_time = HEADER.unpack_from(frame)
            if sub_id not in subscriptions:
                continue
            topic, validator = subscriptions[sub_id]
            message = json.loads(frame[HEADER.size:])
            errors = [e.message for e in validator.iter_errors(message)]
            emit({
                "topic": topic,
                "log_time": log_time,
                "valid": not errors,
                "error": "; ".join(errors) or None,
                "message": message,
            })
            counts[topic] += 1
        return 0
    finally:
        await ws.close()


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("url")
    p.add_argument("--topic", action="append", required=True,
                   help="a channel to subscribe to (repeatable)")
    p.add_argument("--count", type=int, default=5, help="messages to receive per topic")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds, connecting included")
    sys.exit(asyncio.run(run(p.parse_args())))


if __name__ == "__main__":
    main()
