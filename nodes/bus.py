"""Every node's Zenoh session: its declared inputs and outputs, an inbox, its liveliness.

A node declares, when it is built, the topics it publishes and the topics it reads (Drake's
ports); the rest of the system sees it only through those topics. A topic is read one of three
ways, chosen when the node is built:

- ``subscribes``: Zenoh callbacks do one thing, hand (topic, payload, receive time) to the
  node's own thread through one FIFO inbox, which the loop waits on (`receive`). No logic and no
  Zenoh call ever runs inside a callback.
- ``waits_on``: the one topic a loop answers (the controller's joint_state, the stimulator's
  activation and the plant's stim) waits in a Zenoh (Rust) FIFO channel and the node's own
  thread blocks in it directly (`receive` too): no Python callback thread between Zenoh and the
  loop. A callback subscriber costs a thread hand-off per sample: measured, its thread took
  30-35 us of CPU a tick in each node, and the hop is on the loop's critical path. Zenoh's
  channels have no receive with a timeout (zenoh-python 1.x: `recv` blocks, `try_recv` does not
  wait), so a `Waker` wakes the wait at its deadline, after ``wake_period_s`` of waiting (signal
  handlers then run) and whenever the inbox (the other topics, queries) gets something, so
  timers, other inputs and stop requests are seen; it publishes nothing when the sample comes
  first (see `fesloop.nodes.waker`).
  Measured (lockstep with the recorder, 6000 ticks, three interleaved runs a side, load 4-5;
  together with the stimulator core's float fast path): CPU per tick of the four nodes 1871 ->
  1793 us (median), 1801 -> 1642 us (minimum), ticks/s 600 -> 639 (median);
  `benchmarks/bench_bus.py` compares the two ways on a ping-pong.
- ``batched``: samples wait in a Zenoh (Rust) FIFO channel, with no Python and no GIL per
  sample until the loop takes them all at once (`drain`); the receive time is the Zenoh
  timestamp put on each sample as it arrives (timestamping is switched on for such a node).
  For a reader that wants throughput, not wake-ups: the recorder.
- ``consults``: a Zenoh ring channel of one keeps only the newest sample, read when the loop
  wants it (`latest`), never waking the node: for state that is only consulted. `consult` and
  `stop_consulting` declare and undeclare one while the node runs, for state it needs only at
  times (the stimulator's lockstep clock, while activations are overdue): a subscription costs
  its publisher a send and us a receive per sample even if we never read them.

Config (the session config's ``[zenoh]`` table, see `fesloop.nodes.config`): the embedded
default is peer mode on loopback with multicast scouting off; ``listen`` and ``connect`` take
Zenoh endpoints (``tcp/127.0.0.1:7447``), ``config_file`` a JSON5 Zenoh config that the
listen/connect keys then extend. Peers find each other by gossip through the first one they
reach, so one listening node is enough on one machine. ``secure`` adds mutual TLS and
user-password authentication with a node's credentials (`fesloop.nodes.credentials`).
"""

from __future__ import annotations

import json
import random
import re
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from fesloop.errors import UserError
from fesloop.nodes.inbox import Inbox
from fesloop.nodes.provenance import source_name, tag
from fesloop.nodes.waker import Waker

__all__ = ["ZenohSettings", "zenoh_config", "NodeBus", "Inbound", "NodesUnreachable", "LIVELINESS_PREFIX",
           "NodeStartError", "free_ports", "free_port"]

LIVELINESS_PREFIX = "@node"
_DELETE = zenoh.SampleKind.DELETE
LEASE_MS = 2000  # a crashed node's liveliness token disappears after this (Zenoh's default: 10 s)
# Zenoh's default transmission queue holds 2 batches per priority and drops (DROP congestion
# control) after waiting 1 ms for room. An express message is a batch of its own, so a sender
# whose transmit thread is descheduled for a millisecond on a busy 2-core machine lost runs of
# 10-130 messages in our realtime sessions. 16 batches (Zenoh's maximum) and 2 ms of patience
# removed the losses; a publisher still never waits longer than that.
TX_QUEUE_BATCHES = 16
WAIT_BEFORE_DROP_US = 2000
# Samples a batched subscription holds before Zenoh's receive thread waits for the reader (a
# full FIFO blocks it, and then senders drop): 2.6 s of the recorder's 50,000 msg/s.
BATCH_CAPACITY = 1 << 17
# Samples of the `waits_on` topic that may wait for the loop (one a tick is the normal case).
DIRECT_CAPACITY = 1024


@dataclass(frozen=True)
class ZenohSettings:
    """Where a node meets the others. Endpoints are Zenoh locators, e.g. tcp/127.0.0.1:7447."""

    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    mode: str = "peer"
    gossip: bool = True  # learn of other peers through the ones we reach, and connect to them
    # A secured session (see `fesloop.nodes.credentials`): the keys directory, and whose
    # credentials in it this session presents (a node's name; the launcher's is the operator's)
    keys: str | None = None
    identity: str | None = None


def zenoh_config(settings: ZenohSettings, namespace: str = "leg") -> zenoh.Config:
    """The Zenoh config a node opens its session with; `namespace`: the session's, for a secured
    session's access control (`fesloop.nodes.access_control`)."""
    if settings.config_file:
        try:
            config = zenoh.Config.from_file(settings.config_file)
        except Exception as error:  # zenoh raises its own ZError with the parser's message
            raise UserError(f"{settings.config_file}: not a valid Zenoh JSON5 config ({error})") from None
    else:
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("mode", json.dumps(settings.mode))
    if not settings.gossip:
        config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    for priority in ("control", "real_time", "interactive_high", "interactive_low", "data_high", "data",
                     "data_low", "background"):
        config.insert_json5(f"transport/link/tx/queue/size/{priority}", str(TX_QUEUE_BATCHES))
    config.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", str(WAIT_BEFORE_DROP_US))
    # always explicit: Zenoh's own default would listen on every interface
    config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    if settings.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.keys:
        _secure(config, settings, namespace)
    return config


def _secure(config: zenoh.Config, settings: ZenohSettings, namespace: str) -> None:
    """Mutual TLS and user-password authentication with `settings.identity`'s credentials, and
    no other link than TLS: whoever has no certificate from the session's CA, or not the
    password of the name it claims, gets no session with us. What an authenticated peer may
    do is derived from the nodes' declared ports for `namespace` (subjects by certificate
    common name); it replaces any ``access_control`` of the config file, which could not know
    the ports or the namespace."""
    from fesloop.nodes.access_control import access_control
    from fesloop.nodes.credentials import credentials_of

    if not settings.identity:
        raise UserError(f"{settings.keys}: a secured session needs to know whose credentials to use")
    own = credentials_of(settings.keys, settings.identity)
    tls = {"root_ca_certificate": str(own.ca), "enable_mtls": True,
           "listen_private_key": str(own.private_key), "listen_certificate": str(own.certificate),
           "connect_private_key": str(own.private_key), "connect_certificate": str(own.certificate)}
    for key, value in tls.items():
        config.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    config.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    config.insert_json5("transport/auth/usrpwd", json.dumps({"user": own.name, "password": own.password,
                                                             "dictionary_file": str(own.passwords)}))
    config.insert_json5("access_control", json.dumps(access_control(namespace)))


def free_ports(count: int, host: str = "127.0.0.1") -> list[int]:
    """`count` distinct TCP ports on `host` that nothing holds now, for nodes to listen on.

    They come from outside the kernel's ephemeral range, on purpose: the kernel takes the source
    port of every outgoing connection from that range, so a port it hands out there (bind to port
    0) can be taken by another node's connect() between our probe and the node's own bind. CI saw
    exactly that: the recorder's connection to the hub took the stimulator's port, and the
    stimulator failed with "Address already in use". Outside the range, only a listener can.
    """
    first_ephemeral, last_ephemeral = _ephemeral_range()
    candidates = [*range(max(20000, first_ephemeral - 12000), first_ephemeral), *range(last_ephemeral + 1, 65536)]
    chooser = random.SystemRandom()  # not the seeded module state: two launches must not pick alike
    probes: list[socket.socket] = []
    try:
        while len(probes) < count:
            probe = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                probe.bind((host, chooser.choice(candidates)))  # no SO_REUSEADDR: a port in TIME_WAIT is not free
            except OSError:
                probe.close()
                continue
            probes.append(probe)  # held until all are chosen, so that they differ
        return [probe.getsockname()[1] for probe in probes]
    finally:
        for probe in probes:
            probe.close()


def free_port(host: str = "127.0.0.1") -> int:
    """One port as `free_ports` chooses them."""
    return free_ports(1, host)[0]


def _ephemeral_range() -> tuple[int, int]:
    try:
        first, last = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(first), int(last)
    except (OSError, ValueError):
        return 49152, 65535  # IANA's dynamic range (macOS and Windows use it)


class NodeStartError(UserError):
    """Zenoh refused to open a node's session: an endpoint is taken, malformed or not this
    machine's. `reason` is Zenoh's own message without its Rust source lines."""

    def __init__(self, node: str, settings: ZenohSettings, reason: str):
        self.reason = reason
        hint = ""
        if "already in use" in reason:
            hint = ": another process listens on that port; choose another with --listen or [zenoh] listen"
        connect = f"; connect {', '.join(settings.connect)}" if settings.connect else ""
        super().__init__(f"node {node}: Zenoh could not open its session (listen {', '.join(settings.listen)}{connect}): "
                         f"{reason}{hint}")


def _open_session(name: str, config: zenoh.Config, settings: ZenohSettings) -> zenoh.Session:
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        reason = re.sub(r"\s*at \S+\.rs:\d+\.?", "", str(error))
        raise NodeStartError(name, settings, reason.replace("[", "").replace("]", "").strip().rstrip(".")) from None


class NodesUnreachable(RuntimeError):
    """The nodes a node must reach did not appear in time."""


@dataclass(frozen=True, slots=True)
class Inbound:
    """A received sample: topic relative to the namespace, raw payload, receive time (ns,
    time.time_ns: comparable across processes on one machine) and monotonic receive time."""

    topic: str
    payload: bytes
    receive_ns: int
    receive_monotonic_ns: int
    query: object = None  # a zenoh.Query for a queryable's request: answer it with NodeBus.reply
    attachment: bytes | None = None  # `provenance`: the sample's Zenoh attachment (a signature)
    source: str = ""  # `provenance`: its Zenoh source, "zid:eid" ("" when it carries none)


def _with_provenance(topic: str, sample) -> Inbound:
    """A received sample with its signature (the Zenoh attachment) and its Zenoh source, for a
    node that checks who sent it (the stimulator's gate); both receive paths make it here."""
    attachment = sample.attachment
    return Inbound(topic, sample.payload.to_bytes(), time.time_ns(), time.monotonic_ns(),
                   attachment=None if attachment is None else attachment.to_bytes(), source=source_name(sample))


@dataclass
class NodeBus:
    """A node's Zenoh session. Use as a context manager; it undeclares everything on exit.

    name: the node's name (its liveliness token is ``<namespace>/@node/<name>``).
    publishes: topics it writes (relative to namespace); subscribes: topics (or key
    expressions like ``**``) it reads; all samples land in one inbox, in arrival order.
    """

    name: str
    settings: ZenohSettings
    namespace: str = "leg"
    # the session it joins, whose access control a secured session applies (None: `namespace`;
    # the replayer's bus is replay/leg in the session leg)
    session_namespace: str | None = None
    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()  # queryables: requests land in the inbox like samples
    batched: tuple[str, ...] = ()  # read with `drain` (see the module docstring)
    consults: tuple[str, ...] = ()  # read with `latest`
    waits_on: str | None = None  # read with `receive`, straight from Zenoh (see the module docstring)
    wake_period_s: float = 0.1  # waits_on: the longest a wait goes without looking at the clock
    # who sent a command (fesloop.nodes.provenance): `signs` topics are put with an attachment
    # signing the payload under `key` and with Zenoh source info; with `provenance`, every
    # received sample's Inbound carries its attachment and source
    signs: tuple[str, ...] = ()
    key: bytes | None = None
    provenance: bool = False
    control_topics: tuple[str, ...] = ("joint_state", "activation", "stim", "estop", "reference")
    # lockstep: a publisher waits for room in a full queue (Zenoh's BLOCK) instead of dropping:
    # a lockstep session keeps no deadline but must lose nothing, and under the normal scheduler
    # a sender's transmit thread may wait for a CPU longer than WAIT_BEFORE_DROP_US (a
    # 6000-tick session lost runs of 12 stims on the recorder's link so). A peer that stops
    # reading holds a put at most until Zenoh closes that link: its lease (LEASE_MS) when it is
    # frozen, else Zenoh's block/wait_before_close (5 s by default). A lockstep session has
    # stalled by then anyway (a frozen recorder, tried: the launcher ended the session in order)
    lossless: bool = False
    wait_for: tuple[str, ...] = ()
    wait_timeout_s: float = 60.0
    # False: the owner calls `declare_alive` itself, once its hardware is ready (a stimulator
    # that opens its device after the session: the plant must not start before it)
    alive_on_enter: bool = True
    inbox: "Inbox[Inbound]" = field(default_factory=Inbox)  # not queue.SimpleQueue: see fesloop.nodes.inbox

    def __enter__(self) -> "NodeBus":
        config = zenoh_config(self.settings, self.session_namespace or self.namespace)
        if self.batched:
            # Zenoh stamps each sample as it arrives (in its receive thread): the receive time
            # of a batched sample does not depend on when the loop drains it
            config.insert_json5("timestamping/enabled", "true")
        self._session = _open_session(self.name, config, self.settings)
        self._publishers = {}
        self._subscribers = []
        self._batches = []
        self._latest = {}
        self._direct = self._waker = None
        prefix_length = len(self.namespace) + 1
        inbox = self.inbox
        put = inbox.put
        if self.waits_on is not None:
            key = f"{self.namespace}/{self.waits_on}"
            self._direct = self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(DIRECT_CAPACITY))
            self._waker = waker = Waker(self._session, key)

            def put(inbound, _put=inbox.put, _poke=waker.poke):  # the loop may be waiting in Zenoh
                _put(inbound)
                _poke()

        def hand_over(sample, _put=put, _cut=prefix_length):
            _put(Inbound(str(sample.key_expr)[_cut:], sample.payload.to_bytes(), time.time_ns(),
                         time.monotonic_ns()))

        if self.provenance:
            def hand_over(sample, _put=put, _cut=prefix_length):  # noqa: F811 - with the signature
                _put(_with_provenance(str(sample.key_expr)[_cut:], sample))

        for topic in self.publishes:
            self._publishers[topic] = self._declare_publisher(topic)
        self._signed = {topic: (self._publishers[topic], 0) for topic in self.signs}
        def hand_over_query(query, _put=put, _cut=prefix_length):
            payload = query.payload.to_bytes() if query.payload is not None else b""
            _put(Inbound(str(query.key_expr)[_cut:], payload, time.time_ns(), time.monotonic_ns(), query))

        for topic in self.subscribes:
            self._subscribers.append(self._session.declare_subscriber(f"{self.namespace}/{topic}", hand_over))
        for topic in self.serves:
            self._subscribers.append(self._session.declare_queryable(f"{self.namespace}/{topic}", hand_over_query))
        for topic in self.batched:
            subscriber = self._session.declare_subscriber(f"{self.namespace}/{topic}",
                                                          zenoh.handlers.FifoChannel(BATCH_CAPACITY))
            self._subscribers.append(subscriber)
            self._batches.append(subscriber)
        for topic in self.consults:
            self.consult(topic)
        # Declare ourselves alive only once the nodes we publish to are reachable: whoever waits
        # for our token then knows our messages reach them too (a token arrives only over a
        # direct link, after the declarations sent before it).
        missing = self.wait_for_nodes(self.wait_for, self.wait_timeout_s)
        if missing:
            self._close()
            raise NodesUnreachable(f"{self.name}: nodes not reachable after {self.wait_timeout_s:g} s: "
                                   f"{', '.join(sorted(missing))}")
        self._token = None
        if self.alive_on_enter:
            self.declare_alive()
        return self

    def declare_alive(self) -> None:
        """Declare the liveliness token that tells the others this node is ready (once)."""
        if self._token is None:
            self._token = self._session.liveliness().declare_token(self.liveliness_key(self.name))

    def _declare_publisher(self, topic: str):
        congestion = zenoh.CongestionControl.BLOCK if self.lossless else zenoh.CongestionControl.DROP
        if topic in self.control_topics:
            return self._session.declare_publisher(f"{self.namespace}/{topic}", congestion_control=congestion,
                                                   priority=zenoh.Priority.REAL_TIME, express=True)
        return self._session.declare_publisher(f"{self.namespace}/{topic}", congestion_control=congestion)

    def __exit__(self, *exc) -> None:
        if self._token is not None:
            self._token.undeclare()
        self._close()

    def _close(self) -> None:
        # undeclare before close, or the process may hang at exit
        if self._waker is not None:
            self._waker.close()
            self._direct.undeclare()
        for subscriber in self._subscribers:
            subscriber.undeclare()
        for topic in list(self._latest):
            self.stop_consulting(topic)
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._session.close()

    @property
    def session(self) -> zenoh.Session:
        return self._session

    def liveliness_key(self, node: str) -> str:
        return f"{self.namespace}/{LIVELINESS_PREFIX}/{node}"

    def put(self, topic: str, payload: bytes) -> None:
        signed = self._signed.get(topic)
        if signed is None:
            self._publishers[topic].put(payload)
            return
        publisher, sn = signed
        self._signed[topic] = (publisher, sn + 1)
        publisher.put(payload, attachment=tag(self.key, payload) if self.key else None,
                      source_info=zenoh.SourceInfo(publisher.id, sn))

    def reply(self, inbound: Inbound, payload: bytes) -> None:
        """Answer a request that arrived from one of our queryables (outside the callback)."""
        inbound.query.reply(inbound.query.key_expr, payload)
        inbound.query.drop()

    def receive(self, timeout_s: float | None) -> Inbound | None:
        """The next inbound sample, waiting at most timeout_s (None: forever; 0: no wait), or
        None. With `waits_on`, the inbox first, then the direct topic; the waker ends a wait at
        its deadline (a thread wake-up late, some 10-100 us) and every `wake_period_s` (so that
        signal handlers run), publishing nothing when a sample comes first."""
        if self._direct is None:
            return self.inbox.get(timeout_s)
        direct = self._direct
        if timeout_s is not None and timeout_s <= 0:
            inbound = self.inbox.get(0)
            if inbound is not None:
                return inbound
            sample = direct.try_recv()
            while sample is not None and sample.kind == _DELETE:  # a wake-up that came late: none needed now
                sample = direct.try_recv()
            return None if sample is None else self._inbound(sample)
        now = time.monotonic()
        deadline = None if timeout_s is None else now + timeout_s
        waker, period = self._waker, self.wake_period_s
        try:
            while True:
                waker.arm(now + period if deadline is None or deadline - now > period else deadline)
                inbound = self.inbox.get(0)
                if inbound is not None:
                    return inbound
                sample = direct.recv()
                if sample.kind != _DELETE:  # a DELETE is the waker's (see fesloop.nodes.waker)
                    return self._inbound(sample)
                now = time.monotonic()
                if deadline is not None and now >= deadline - 1e-6:
                    return self.inbox.get(0)
        finally:
            waker.disarm()

    def _inbound(self, sample) -> Inbound:
        if self.provenance:
            return _with_provenance(self.waits_on, sample)
        return Inbound(self.waits_on, sample.payload.to_bytes(), time.time_ns(), time.monotonic_ns())

    def drain(self, limit: int) -> list[tuple[str, bytes, int]]:
        """What waits in the batched subscriptions, at most `limit` samples, without waiting:
        (topic relative to the namespace, payload, receive time in ns since the epoch) each, in
        arrival order per subscription. The receive time is Zenoh's arrival stamp, or now if a
        sample has none."""
        cut = len(self.namespace) + 1
        taken = []
        for subscriber in self._batches:
            take = subscriber.try_recv
            while len(taken) < limit:
                sample = take()
                if sample is None:
                    break
                stamp = sample.timestamp
                taken.append((str(sample.key_expr)[cut:], sample.payload.to_bytes(),
                              stamp.get_time_as_ntp64().as_nanos() if stamp is not None else time.time_ns()))
        return taken

    def consult(self, topic: str) -> None:
        """Keep the newest sample of `topic` from now on, for `latest` (nothing if already kept).
        Samples published before the declaration reaches the publisher are not seen."""
        if topic not in self._latest:
            self._latest[topic] = self._session.declare_subscriber(f"{self.namespace}/{topic}",
                                                                   zenoh.handlers.RingChannel(1))

    def stop_consulting(self, topic: str) -> None:
        """Undeclare the subscription of `consult` (nothing if there is none)."""
        subscriber = self._latest.pop(topic, None)
        if subscriber is not None:
            subscriber.undeclare()

    def latest(self, topic: str) -> bytes | None:
        """The payload of the newest sample on a consulted topic that was not read yet, or None
        (also when the topic is not consulted now)."""
        subscriber = self._latest.get(topic)
        sample = None if subscriber is None else subscriber.try_recv()
        return None if sample is None else sample.payload.to_bytes()

    def alive_nodes(self, timeout_s: float = 0.5) -> set[str]:
        """Names of the nodes whose liveliness tokens are visible now."""
        prefix = f"{self.namespace}/{LIVELINESS_PREFIX}/"
        replies = self._session.liveliness().get(f"{prefix}*", timeout=timeout_s)
        return {str(reply.ok.key_expr)[len(prefix):] for reply in replies if reply.ok is not None}

    def wait_for_nodes(self, names, timeout_s: float) -> set[str]:
        """Wait until every node in `names` is alive; returns the ones still missing."""
        deadline = time.monotonic() + timeout_s
        missing = set(names)
        while missing and time.monotonic() < deadline:
            missing -= self.alive_nodes(timeout_s=min(0.5, max(0.05, deadline - time.monotonic())))
            if missing:
                time.sleep(0.05)
        return missing


