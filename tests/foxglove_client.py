"""A Foxglove WebSocket client, as the Foxglove app connects to a live session (for the tests and
benchmarks/bench_viewer.py).

`watch(urls, seen)` takes the URL from the queue `urls`, connects offering both names of the
protocol (foxglove-sdk's server speaks ``foxglove.sdk.v1``, the successor of
``foxglove.websocket.v1``: the same advertise / subscribe / binary message-data frames),
subscribes to every channel advertised, and keeps each message until the server closes the
connection (or `timeout_s`). `seen` gets "subprotocol", "ops" (the text messages' ops in order),
"channels" (topic -> the advertised channel) and "messages" (topic -> [(log time ns, payload)]),
or "error" if anything failed.
"""

from __future__ import annotations

import json
import queue
import struct
import time

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 1  # the binary frame's opcode: u8 opcode, u32 subscription id, u64 log time (little endian), payload


def new_seen() -> dict:
    return {"channels": {}, "messages": {}, "ops": []}


def watch(urls: queue.Queue, seen: dict, timeout_s: float = 60.0) -> None:
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    try:
        url = urls.get(timeout=90)
        with connect(url, subprotocols=list(SUBPROTOCOLS), open_timeout=10, max_size=None) as ws:
            seen["subprotocol"] = ws.subprotocol
            subscriptions = {}
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                try:
                    frame = ws.recv(timeout=1.0)
                except TimeoutError:
                    continue
                except ConnectionClosed:
                    break
                if isinstance(frame, str):
                    message = json.loads(frame)
                    seen["ops"].append(message["op"])
                    if message["op"] == "advertise":
                        new = []
                        for channel in message["channels"]:
                            seen["channels"][channel["topic"]] = channel
                            new.append({"id": len(subscriptions), "channelId": channel["id"]})
                            subscriptions[len(subscriptions)] = channel["topic"]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                else:
                    opcode, subscription, log_time_ns = struct.unpack_from("<BIQ", frame)
                    if opcode != MESSAGE_DATA:
                        raise ValueError(f"binary frame with opcode {opcode}, expected message data")
                    seen["messages"].setdefault(subscriptions[subscription], []).append((log_time_ns, frame[13:]))
    except Exception as error:  # reported by the caller, not lost in the thread
        seen["error"] = repr(error)
