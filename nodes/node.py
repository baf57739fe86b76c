"""What every node of the loop shares: its ports, stamped publishing, diagnostics, its lifecycle.

A node declares its ports as message types (`PORTS`); their keys come from
`fesloop.msgs.topics.TOPICS`, and `peers_of` is derived from them. It hosts one pure step
(`fesloop.nodes.steps`) through the lifecycle of ros2_control's hardware components::

    configure   build the step (the model, the controller, the core), before any bus
    activate    the Zenoh session is open (a `with`), the peers are reached, liveliness declared
    update      the loop: inputs to the step, its outputs published
    deactivate  in `finally`, whatever ended the loop (SIGTERM, SIGINT, an exception): the
                stimulator publishes zero on every channel; every node its final diagnostics

`run_node` does the part every node does alike (signals, the node built under the normal
scheduler and then SCHED_FIFO via `fesloop.nodes.scheduling` before the session opens so that
Zenoh's threads inherit it, the frozen start-up heap, the `with`,
diagnostics once a second, the `finally`); `Outlet` publishes
a step's messages with `seq` (+1 per message on each topic) and `stamp_ns` (the wall clock as
it leaves) set. How each input is read is the node's choice (`LoopNode.answers`, see
`fesloop.nodes.bus`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from msgspec.structs import replace

from fesloop.msgs.codec import encode
from fesloop.msgs.topics import SWAP_KEY, TOPICS
from fesloop.msgs.types import (MESSAGE_TYPES, Activation, ControllerSwap, Diagnostics, EStop, JointState, Message,
                                Reference, Stimulation, StimulatorStatus)
from fesloop.nodes.bus import NodeBus
from fesloop.nodes.config import SessionConfig
from fesloop.nodes.lifecycle import freeze_startup_heap, stop_on_signals
from fesloop.nodes.provenance import session_key
from fesloop.nodes.scheduling import schedule_loop, use_normal_scheduler

__all__ = ["Ports", "PORTS", "START_ORDER", "peers_of", "Outlet", "stamped", "LoopNode", "run_node"]


@dataclass(frozen=True)
class Ports:
    """The message types a node reads (inputs) and publishes (outputs), and the queryables it
    answers (keys relative to the namespace). A secured session's access control is derived
    from them (`fesloop.nodes.access_control`)."""

    inputs: tuple[type[Message], ...] = ()
    outputs: tuple[type[Message], ...] = ()
    serves: tuple[str, ...] = ()

    @property
    def topics(self) -> tuple[str, ...]:
        """The keys of the outputs, relative to the namespace."""
        return tuple(TOPICS[cls] for cls in self.outputs)


PORTS = {
    "recorder": Ports(inputs=MESSAGE_TYPES, outputs=(Diagnostics,)),
    # joint_state: the lockstep watchdog's clock, consulted while activations are overdue
    "stimulator": Ports(inputs=(Activation, EStop, JointState), outputs=(Stimulation, StimulatorStatus, Diagnostics)),
    "controller": Ports(inputs=(JointState,), outputs=(Activation, Reference, Diagnostics, ControllerSwap),
                        serves=(SWAP_KEY,)),
    "plant": Ports(inputs=(Stimulation,), outputs=(JointState, Diagnostics)),
}
START_ORDER = ("recorder", "stimulator", "controller", "plant")
"""The order `fesloop run` starts the nodes in; the plant, last, owns the clock and starts the loop."""


def peers_of(node: str, recorder: bool = True) -> tuple[str, ...]:
    """The nodes that `node` must reach before it declares itself alive: those started before it
    that read what it publishes (so whoever waits for its token knows its messages arrive).
    The ring closes at the plant: it waits for everyone, nobody waits for it."""
    earlier = START_ORDER[:START_ORDER.index(node)] if node in START_ORDER else START_ORDER
    outputs = PORTS[node].outputs if node in PORTS else ()
    return tuple(name for name in earlier if (recorder or name != "recorder")
                 and any(cls in PORTS[name].inputs for cls in outputs))


def stamped(message: Message, seq: int, stamp_ns: int) -> Message:
    """`message` with `seq` and `stamp_ns` set (messages are immutable: a copy)."""
    return replace(message, seq=seq, stamp_ns=stamp_ns)


class Outlet:
    """Publishes messages on their topics (`TOPICS`) through `put(topic, payload)`, setting
    `seq` per topic and `stamp_ns` to the wall clock (time.time_ns) as each leaves.

    Encoded without the codec's decode-back check (``encode(check=False)``): what a node
    publishes is its own step's output, built from values the step holds to their ranges (a
    controller's levels are finite and clipped, the stimulator core enforces its limits), and
    every receiver decodes strictly, so the check would be made twice. A value out of range
    still never reaches a muscle: the stimulator refuses the activation and answers with zero.
    """

    def __init__(self, put):
        self._put = put
        self.seq: dict[str, int] = {}

    def publish(self, message: Message) -> bytes:
        """Publish `message` (its own seq and stamp_ns are ignored); returns the payload sent."""
        topic = TOPICS[type(message)]
        seq = self.seq.get(topic, 0)
        payload = encode(stamped(message, seq, time.time_ns()), check=False)
        self._put(topic, payload)
        self.seq[topic] = seq + 1
        return payload


class LoopNode:
    """A node of the loop, hosting one step. Subclasses set `name`, build their step in
    `__init__` (configure), and define `update` (one pass of the loop: False when the node is
    done), `diagnostics` and, where they need them, `activate`, `deactivate` and `summary`.

    How each input is read (`fesloop.nodes.bus`): `answers` is the one topic the loop waits on
    straight from Zenoh (None: every input through the inbox, with exact timed waits),
    `on_demand` the inputs consulted only at times (declared and undeclared by the node); the
    other inputs are subscribed. The queryables are the ports' `serves`.
    """

    name = ""
    answers: str | None = None
    on_demand: tuple[str, ...] = ()
    signs: tuple[str, ...] = ()  # outputs put signed with the session key (fesloop.nodes.provenance)
    provenance = False  # received samples carry their signature and Zenoh source (fesloop.nodes.bus)
    wake_period_s = 0.1  # `answers`: the longest a wait goes without looking at the clock and the inbox

    def __init__(self, config: SessionConfig, stop, realtime_priority: int = 0):
        self.config = config
        self.stop = stop
        self.realtime_priority = realtime_priority  # the SCHED_FIFO priority it runs at (0: normal), for diagnostics
        self.ports = PORTS[self.name]
        self.bus: NodeBus | None = None
        self.outlet: Outlet | None = None
        self.diagnostics_period_s = 1.0
        self._last_diagnostics = time.monotonic()

    def bus_for(self, config: SessionConfig) -> NodeBus:
        """The node's bus, from its ports (not yet open)."""
        inputs = [TOPICS[cls] for cls in self.ports.inputs]
        return NodeBus(self.name, config.zenoh, namespace=config.namespace, publishes=self.ports.topics,
                       subscribes=tuple(t for t in inputs if t != self.answers and t not in self.on_demand),
                       waits_on=self.answers, wake_period_s=self.wake_period_s, serves=self.ports.serves,
                       wait_for=peers_of(self.name, config.recorder.enabled),
                       wait_timeout_s=config.plant.start_timeout_s, alive_on_enter=False,
                       signs=self.signs, key=session_key(), provenance=self.provenance,
                       lossless=config.mode == "lockstep")

    def activate(self, bus: NodeBus) -> None:
        """The session is open and the peers reached: the loop starts next."""
        self.bus = bus
        self.outlet = Outlet(bus.put)
        self._last_diagnostics = time.monotonic()  # the first ones a second into the loop, not into start-up

    def publish(self, message: Message) -> bytes:
        return self.outlet.publish(message)

    def update(self) -> bool:
        raise NotImplementedError

    def diagnostics(self, final: bool = False) -> Diagnostics:
        raise NotImplementedError

    def publish_diagnostics(self) -> None:
        """The 1 Hz diagnostics, if a second has passed (monotonic clock) since the last ones."""
        now = time.monotonic()
        if now - self._last_diagnostics >= self.diagnostics_period_s:
            self._last_diagnostics = now
            self.publish(self.diagnostics())

    def deactivate(self) -> None:
        """The loop ended, however: leave things safe (the stimulator: zero on every channel)."""

    def summary(self) -> str | None:
        """A line to print when the node has stopped."""
        return None


def run_node(node_class: type[LoopNode], config: SessionConfig) -> int:
    """Run one node of the loop to its end: configure, activate, update until done or asked to
    stop (SIGINT, SIGTERM), deactivate and the final diagnostics in `finally`."""
    stop = stop_on_signals()
    # built under the normal scheduler: a node's start-up takes a CPU for a second or more, which
    # under SCHED_FIFO it would take from a running loop (see fesloop.nodes.scheduling)
    use_normal_scheduler()
    node = node_class(config, stop)
    # before our liveliness token tells the plant to start: a full collection takes 20-60 ms
    freeze_startup_heap()
    # SCHED_FIFO once built, and before the Zenoh session: its threads inherit it
    node.realtime_priority = schedule_loop(config.loop_priority)
    with node.bus_for(config) as bus:
        node.activate(bus)
        bus.declare_alive()  # only now: activate may open a device the plant must not start without
        try:
            while not stop.is_set() and node.update():
                node.publish_diagnostics()
        finally:
            node.deactivate()
            node.publish(node.diagnostics(final=True))
            time.sleep(0.05)  # express publications leave at once; give the transport a moment
    line = node.summary()
    if line:
        print(line)
    return 0
