"""The stimulator-interface node: the last line of defence before a muscle.

Reads ``activation`` and ``estop``; publishes ``stim`` (what it delivered, per channel),
``stimulator/status`` (on every change and at 1 Hz) and ``diagnostics``. All safety logic is
in `fesloop.nodes.stimulation.StimulatorCore` (calibration, limits, watchdog, e-stop latch);
this node only moves messages. A message that fails to decode is handed to the core as a
malformed command, which answers with zero output on every channel. The node arms the core
when it starts; ``estop`` with reset = true clears the latch and re-arms (the operator who
resets means to go on). On the way out (SIGTERM, SIGINT, or any error) it publishes zero.

The watchdog's clock: in ``realtime`` the wall clock (monotonic), as on a person. In
``lockstep`` the session's own time, tick / rate_hz of the newest joint state: a lockstep
session runs as fast as the bus allows and may stall for longer than watchdog_ms on a busy
machine without anything being wrong, and a wall-clock watchdog tripping there would make the
session differ from its offline twin. In lockstep the plant publishes tick k+1 only once the
stimulation answering k has arrived (or its stim_timeout_ms has passed), so an activation for
tick k says the session is at tick k: while activations come, they are the clock (one at most
a tick ahead of the newest tick known is believed). The watchdog still trips in lockstep when
the session advances watchdog_ms without a valid activation: when no activation has moved the
clock for half the plant's stim_timeout_ms of wall time, before the plant can move on without
an answer, or when one claimed an unbelievable tick, the node starts consulting ``joint_state``
(the newest sample waits in a Zenoh ring, read on each pass of the loop) and stops again at the
next believable activation (a malformed one carries no tick: it does not move the clock). It
does not subscribe to every tick's joint state: that cost the plant a send and this node a
receive per tick, for a clock that the activations already carry (measured in lockstep with the
recorder: about 90 us of CPU a tick less in this node and 70 us in the plant, minimum of four
interleaved runs each on the shared 2-core machine).
"""

from __future__ import annotations

import time

from fesloop.leg.layout import MUSCLES
from fesloop.msgs.codec import DecodeError, decode, encode
from fesloop.msgs.types import Activation, Channel, Diagnostics, EStop, JointState, Stimulation, StimulatorStatus
from fesloop.nodes.bus import NodeBus
from fesloop.nodes.config import SessionConfig, build_stimulator
from fesloop.nodes.lifecycle import freeze_startup_heap, stop_on_signals
from fesloop.nodes.scheduling import schedule_loop
from fesloop.nodes.stats import period_stats
from fesloop.nodes.stimulation import ZERO

__all__ = ["run_stimulator", "StimulatorNode"]


class StimulatorNode:
    """Message handling around a StimulatorCore; `publish` is the bus's put."""

    def __init__(self, config: SessionConfig, publish):
        self.session_clock = config.mode == "lockstep"
        self.period_s = config.period_s
        self.session_tick = 0  # lockstep: the newest tick known, from activations or joint states
        # lockstep: wall time without an activation that moved the clock after which the clock is
        # read from the joint states instead; and whether an activation's tick was not believed
        self.overdue_s = config.plant.stim_timeout_ms / 2e3
        self.last_clock_wall_s = time.monotonic()
        self.clock_in_doubt = False
        self.core = build_stimulator(config)
        self.core.arm()
        self.publish = publish
        self.seq = {"stim": 0, "stimulator/status": 0, "diagnostics": 0}
        self.last_tick = 0
        self.rejected = 0
        self._last_status = None
        self._last_status_time = 0.0

    def now(self) -> float:
        """The watchdog's clock, s (see the module docstring)."""
        return self.session_tick * self.period_s if self.session_clock else time.monotonic()

    def needs_joint_states(self) -> bool:
        """Lockstep: the session clock must be read from the joint states now: no activation
        has moved it for overdue_s of wall time, or one claimed a tick we could not believe."""
        return self.clock_in_doubt or time.monotonic() - self.last_clock_wall_s > self.overdue_s

    def on_joint_state(self, payload: bytes) -> None:
        try:
            state = decode(JointState, payload)
        except DecodeError:
            return
        self.session_tick = max(self.session_tick, state.tick)

    def _clock_from(self, activation: Activation) -> None:
        # The plant publishes tick k+1 only after it has the answer to k (or gave up waiting),
        # so a believable activation is at most one tick ahead of the newest tick known. One
        # further ahead (a lost activation, or a bad tick) does not move the clock: the joint
        # states are consulted until an activation agrees with them again. Were any tick
        # believed, one far ahead would stop the watchdog for that long.
        if activation.tick <= self.session_tick + 1:
            self.session_tick = max(self.session_tick, activation.tick)
            self.last_clock_wall_s = time.monotonic()
            self.clock_in_doubt = False
        else:
            self.clock_in_doubt = True

    def on_activation(self, payload: bytes, now_s: float) -> None:
        try:
            activation = decode(Activation, payload)
        except DecodeError:
            self.rejected += 1
            delivered = self.core.apply(None, now_s)  # malformed: the core answers with zero output
        else:
            self.last_tick = activation.tick
            if self.session_clock:  # it answers the newest joint state: its tick is the session's
                self._clock_from(activation)
                now_s = self.now()
            delivered = self.core.apply([getattr(activation, m) for m in MUSCLES], now_s)
        self.send(delivered)

    def on_estop(self, payload: bytes, now_s: float) -> None:
        try:
            estop = decode(EStop, payload)
        except DecodeError:
            self.rejected += 1
            return
        if estop.reset:
            self.core.reset()
            self.core.arm()
        else:
            self.core.estop(f"{estop.source}: {estop.reason}")
        self.send(ZERO)
        self.send_status(force=True)

    def on_timer(self, now_s: float) -> None:
        trips = self.core.counters["watchdog_trips"]
        delivered = self.core.tick(now_s)
        if self.core.counters["watchdog_trips"] != trips:  # it tripped: the output just went to zero
            self.send(delivered)
            self.send_status(force=True)
        else:
            self.send_status()

    def send(self, delivered) -> None:
        channels = {muscle: Channel(level=float(c.level), pulse_width_us=float(c.pulse_width_us),
                                    current_ma=float(c.current_ma), frequency_hz=float(c.frequency_hz))
                    for muscle, c in zip(MUSCLES, delivered.channels)}
        message = Stimulation(seq=self.seq["stim"], stamp_ns=time.time_ns(), tick=self.last_tick,
                              limited=bool(delivered.limited), **channels)
        self.publish("stim", encode(message))
        self.seq["stim"] += 1

    def send_status(self, force: bool = False) -> None:
        """Publish the status if it changed, or once a second (wall clock), or if forced."""
        status = self.core.status()
        snapshot = (status.state, tuple(status.faults))
        now = time.monotonic()
        if not force and snapshot == self._last_status and now - self._last_status_time < 1.0:
            return
        self._last_status, self._last_status_time = snapshot, now
        message = StimulatorStatus(seq=self.seq["stimulator/status"], stamp_ns=time.time_ns(), state=status.state,
                                   faults=tuple(status.faults), counters=dict(status.counters))
        self.publish("stimulator/status", encode(message))
        self.seq["stimulator/status"] += 1


def run_stimulator(config: SessionConfig) -> int:
    stop = stop_on_signals()
    realtime_priority = schedule_loop(config.realtime_priority)  # before the Zenoh session: its threads inherit it
    timer_s = min(config.period_s, 0.005)
    periods: list[int] = []
    last_report = time.monotonic()
    # before our liveliness token tells the plant to start: a full collection takes 20-60 ms
    freeze_startup_heap()
    # lockstep: the loop waits on activations straight from Zenoh (the throughput case); realtime
    # keeps the inbox's exact timed waits for the wall-clock watchdog
    lockstep = config.mode == "lockstep"
    with NodeBus("stimulator", config.zenoh, namespace=config.namespace,
                 publishes=("stim", "stimulator/status", "diagnostics"),
                 subscribes=("estop",) if lockstep else ("activation", "estop"),
                 waits_on="activation" if lockstep else None, wake_period_s=timer_s,
                 wait_for=config.peers_of("stimulator"), wait_timeout_s=config.plant.start_timeout_s) as bus:
        node = StimulatorNode(config, bus.put)
        try:
            node.send_status(force=True)
            last_activation_ns = None
            while not stop.is_set():
                inbound = bus.receive(timer_s)
                if node.session_clock:
                    if node.needs_joint_states():
                        bus.consult("joint_state")
                        if (state := bus.latest("joint_state")) is not None:
                            node.on_joint_state(state)
                    else:
                        bus.stop_consulting("joint_state")
                now_s = node.now()
                if inbound is not None and inbound.topic == "activation":
                    node.on_activation(inbound.payload, now_s)
                    if last_activation_ns is not None:
                        periods.append(inbound.receive_monotonic_ns - last_activation_ns)
                    last_activation_ns = inbound.receive_monotonic_ns
                elif inbound is not None and inbound.topic == "estop":
                    node.on_estop(inbound.payload, now_s)
                node.on_timer(now_s)
                if time.monotonic() - last_report >= 1.0:
                    last_report = time.monotonic()
                    _publish_diagnostics(bus, node, periods, realtime_priority)
                    periods = []
        finally:
            node.send(node.core.disarm())
            node.send_status(force=True)
            _publish_diagnostics(bus, node, periods, realtime_priority)
            time.sleep(0.05)
    return 0


def _publish_diagnostics(bus: NodeBus, node: StimulatorNode, periods, realtime_priority: int) -> None:
    counters = {k: int(v) for k, v in node.core.status().counters.items()}
    counters["realtime_priority"] = realtime_priority
    message = Diagnostics(seq=node.seq["diagnostics"], stamp_ns=time.time_ns(), node="stimulator",
                          period=period_stats(periods), late=0, missed=0, rejected=node.rejected, counters=counters)
    bus.put("diagnostics", encode(message))
    node.seq["diagnostics"] += 1
