"""The viewer node: a running session, live, in the Foxglove app.

    fesloop run SESSION.toml --live          (the launcher starts it and prints the URL)
    fesloop node viewer --config SESSION.toml [--port 8765] [--connect ENDPOINT ...]

It serves the session over the Foxglove WebSocket protocol (`foxglove-sdk`'s server) on a
loopback port and prints ``live: ws://127.0.0.1:PORT``: the URL for Foxglove's "Open
connection". It offers every topic of the session as the recording names it
(``<namespace>/joint_state``, ...), JSON with our JSON Schemas (`fesloop.msgs.schema`), and the
leg for the 3D panel (``<namespace>/frames``, ``<namespace>/scene``: `fesloop.nodes.scene`,
Foxglove's schemas), so `recordings/foxglove-layout.json` works live as in playback.

It must never slow the loop, so it reads the bus as a display needs it, not as a recorder does:

- the state topics (`STATE_TOPICS`) are consulted (`NodeBus.consult`), and only while a client
  watches them (or the leg drawn from them): a subscription costs each publisher of the loop a
  send per sample, so with no client the viewer costs the loop nothing. Zenoh keeps only the
  newest sample of each in a ring of one, with no Python and no GIL per sample, and the viewer
  takes it once a frame (`FRAME_RATE_HZ`): newest wins. A viewer that stalls loses frames in its
  own process; Zenoh's receive thread never waits for it, so nobody's publisher does either
  (a FIFO that filled would make the senders wait, then drop);
- the event topics (`EVENT_TOPICS`: diagnostics, estop, controller swaps, a few a second) are
  subscribed, and every message is forwarded;
- each client has a queue of `BACKLOG` messages in the server; when a slow client's queue is
  full the oldest message is dropped for that client (the SDK's data-plane policy);
- nothing is sent or drawn for a topic that no client has subscribed to.

It publishes nothing on the bus and declares its liveliness token (``<namespace>/@node/viewer``)
once the server is listening; nobody waits for it. SIGINT/SIGTERM stop it.
"""

from __future__ import annotations

import sys
import threading
import time

from fesloop.errors import UserError
from fesloop.msgs.schema import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_bytes, schema_name
from fesloop.msgs.topics import TOPICS
from fesloop.msgs.types import ControllerSwap, Diagnostics, EStop
from fesloop.nodes.bus import NodeBus
from fesloop.nodes.config import SessionConfig
from fesloop.nodes.lifecycle import stop_on_signals
from fesloop.nodes.scene import FOXGLOVE_SCHEMAS, LegScene, foxglove_schema

__all__ = ["run_viewer", "LiveView", "NODE_NAME", "FRAME_RATE_HZ", "BACKLOG", "STATE_TOPICS", "EVENT_TOPICS",
           "DEFAULT_PORT", "HOST"]

NODE_NAME = "viewer"
HOST = "127.0.0.1"  # loopback only: the stream is the session's, unauthenticated
DEFAULT_PORT = 8765  # Foxglove's own default for a WebSocket connection
FRAME_RATE_HZ = 30.0
BACKLOG = 64  # messages a client may have queued (2 frames of every topic) before its oldest is dropped
EVENT_TOPICS = tuple(TOPICS[cls] for cls in (Diagnostics, EStop, ControllerSwap))
STATE_TOPICS = tuple(topic for topic in TOPICS.values() if topic not in EVENT_TOPICS)


class LiveView:
    """The session's topics as channels of a Foxglove context, and the leg drawn from them.

    `forward(samples, now_ns)` logs (topic relative to the namespace, payload) pairs with
    log time `now_ns` on the channels that have a subscriber, and the leg (frames and scene)
    when the scene is watched. Split from `run_viewer` so that a test drives it with a server and a client of its own.
    """

    def __init__(self, config: SessionConfig, context, subject=None):
        from foxglove import Channel, Schema

        prefix = config.namespace + "/"
        self.channels = {}
        for cls, topic in TOPICS.items():
            schema = Schema(name=schema_name(cls), encoding=SCHEMA_ENCODING, data=schema_bytes(cls))
            self.channels[topic] = Channel(prefix + topic, schema=schema, message_encoding=MESSAGE_ENCODING,
                                           context=context)
        for topic in FOXGLOVE_SCHEMAS:
            name, data = foxglove_schema(topic)
            self.channels[topic] = Channel(prefix + topic, schema=Schema(name=name, encoding=SCHEMA_ENCODING, data=data),
                                           message_encoding=MESSAGE_ENCODING, context=context)
        self.scene = LegScene(subject if subject is not None else config.plant_subject(), period_ns=0)
        self._scene_channels = [self.channels[topic] for topic in FOXGLOVE_SCHEMAS]
        self.forwarded = 0

    def forward(self, samples, now_ns: int) -> int:
        """Log `samples` (in order) and, after them, the leg if a joint state came; returns the
        count of messages logged."""
        channels = self.channels
        logged = 0
        joint_state = None
        for topic, payload in samples:
            channel = channels.get(topic)
            if channel is not None and channel.has_sinks():
                channel.log(payload, log_time=now_ns)
                logged += 1
            if topic == "joint_state":
                joint_state = payload  # drawn last, with the stimulation and reference of this frame
            elif topic in LegScene.INPUTS:
                self.scene.take(topic, payload, now_ns)
        if joint_state is not None and self.watched():
            for topic, payload in self.scene.take("joint_state", joint_state, now_ns):
                if channels[topic].has_sinks():
                    channels[topic].log(payload, log_time=now_ns)
                    logged += 1
        self.forwarded += logged
        return logged

    def watched(self) -> bool:
        """True if a client subscribed to the frames or the scene."""
        return any(channel.has_sinks() for channel in self._scene_channels)

    def wanted(self) -> set[str]:
        """The state topics some client watches, directly or through the leg drawn from them."""
        topics = {topic for topic in STATE_TOPICS if self.channels[topic].has_sinks()}
        return topics | set(LegScene.INPUTS) if self.watched() else topics


def run_viewer(config: SessionConfig, port: int = DEFAULT_PORT, *, stop: threading.Event | None = None,
               out=None) -> int:
    """Serve the session live until SIGINT/SIGTERM (or `stop` is set); returns 0."""
    import foxglove

    out = out if out is not None else sys.stdout
    context = foxglove.Context()
    view = LiveView(config, context)
    try:
        server = foxglove.start_server(name=f"fesloop {config.name}", host=HOST, port=port, context=context,
                                       message_backlog_size=BACKLOG)
    except RuntimeError as error:  # the SDK's bind error, e.g. the port is taken
        raise UserError(f"viewer: cannot serve on {HOST}:{port} ({error}); choose another with --port") from None
    stop = stop if stop is not None else stop_on_signals()
    bus = NodeBus(name=NODE_NAME, settings=config.zenoh, namespace=config.namespace, subscribes=EVENT_TOPICS)
    consulted: set[str] = set()
    try:
        with bus:
            print(f"live: ws://{HOST}:{server.port}", file=out, flush=True)
            start_cpu_s = time.process_time()  # imports, the server, the bus
            period_s = 1.0 / FRAME_RATE_HZ
            next_frame = time.monotonic()
            while not stop.is_set():
                samples = []
                while (inbound := bus.inbox.get(0)) is not None:
                    samples.append((inbound.topic, inbound.payload))
                wanted = view.wanted()
                for topic in consulted - wanted:
                    bus.stop_consulting(topic)
                for topic in wanted - consulted:
                    bus.consult(topic)
                consulted = wanted
                for topic in STATE_TOPICS:
                    payload = bus.latest(topic)
                    if payload is not None:
                        samples.append((topic, payload))
                view.forward(samples, time.time_ns())
                next_frame = max(next_frame + period_s, time.monotonic())
                stop.wait(max(0.0, next_frame - time.monotonic()))
    finally:
        server.stop()
    print(f"viewer: {view.forwarded} messages forwarded, {view.scene.drawn} frames of the leg drawn, "
          f"{time.process_time() - start_cpu_s:.2f} s CPU serving ({start_cpu_s:.2f} s starting)", file=out, flush=True)
    return 0
