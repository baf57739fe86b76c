"""The stimulator-interface node: the last line of defence before a muscle.

Hosts a `StimulatorStep` (`fesloop.nodes.steps`). Reads ``activation`` and ``estop``; publishes
``stim`` (what it delivered, per channel), ``stimulator/status`` (on every change and at 1 Hz)
and ``diagnostics``. All safety logic is in `fesloop.nodes.stimulation.StimulatorCore`
(calibration, limits, watchdog, e-stop latch); this node only moves messages and keeps the
watchdog's clock. Each activation passes the gate first (`fesloop.nodes.command_gate`): with
the session key the launcher hands it (`fesloop.nodes.provenance`) only the controller's signed
activations count, and only from the one Zenoh source it follows, once each and in order; the
rest is counted by reason (``rejected_*`` in the status and the diagnostics) and dropped. A
message from the followed controller that fails to decode is handed to the core as a malformed
command, which answers with zero output on every channel. The node arms the core when it starts;
``estop`` with reset = true clears the latch and re-arms (the operator who resets means to go
on); with a session key only a signed reset does. On the way out (SIGTERM, SIGINT, or any error) it publishes zero.

The backend (`fesloop.nodes.rehastim2_backend`, ``[stimulator] backend``) gets the core's
output: ``sim`` passes it on; ``rehastim2`` tells a RehaStim 2 and what goes out on ``stim`` is
what the device was last told (its quantisation; an update that waited for the device's answer
and was replaced never appears), once a tick and once more whenever an update that waited goes
out later; zero (a stop, a fault) goes out at once. With a device, our watchdog, an e-stop, the
node stopping and every device failure (`DeviceError`: an error answer, no answer, the port
gone) send the device Stop and latch the core in "stopped" or "fault" with the reason; the
device's watchdog is fed from `update`, by the loop itself.

The watchdog's clock: in ``realtime`` the wall clock (monotonic), as on a person. In
``lockstep`` the session's own time, tick / rate_hz of the newest joint state: a lockstep
session runs as fast as the bus allows and may stall for longer than watchdog_ms on a busy
machine without anything being wrong, and a wall-clock watchdog tripping there would make the
session differ from its offline twin. In lockstep the plant publishes tick k+1 only once the
stimulation answering k - L has arrived (or its stim_timeout_ms has passed; L, its lookahead,
is 0-2 ticks at 100 Hz), so an activation for tick k says the session is at tick k to k + L:
while activations come, they are the clock (one at most a tick ahead of the newest tick known
is believed; the clock lags the plant by at most L ticks, which a watchdog counting session
time errs on the safe side of). The watchdog still trips in lockstep when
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

from fesloop.msgs.codec import DecodeError, decode
from fesloop.msgs.types import Activation, Diagnostics, EStop, JointState
from fesloop.nodes.config import SessionConfig
from fesloop.nodes.node import LoopNode, run_node
from fesloop.nodes.provenance import authentic, session_key
from fesloop.nodes.recording import recording_path
from fesloop.nodes.rehastim2_backend import DeviceError, make_backend
from fesloop.nodes.stats import period_stats
from fesloop.nodes.steps import MALFORMED, StimulatorStep

__all__ = ["run_stimulator", "StimulatorNode"]

STATUS_PERIOD_S = 1.0  # the status is published on every change and at least this often (wall clock)


class StimulatorNode(LoopNode):
    """Message handling and the watchdog's clock around a StimulatorStep."""

    name = "stimulator"
    answers = "activation"  # waited on straight from Zenoh: no callback thread between
    on_demand = ("joint_state",)  # lockstep: the clock, consulted while activations are overdue
    provenance = True  # each activation's signature and Zenoh source, for the gate

    def __init__(self, config: SessionConfig, stop, realtime_priority: int = 0):
        super().__init__(config, stop, realtime_priority)
        self.session_clock = config.mode == "lockstep"
        self.timer_s = self.wake_period_s = min(config.period_s, 0.005)
        # realtime with the sim backend, nothing to poll: the loop sleeps until the watchdog or
        # the status is due (a wake-up 5 ms after every activation cost a Zenoh publication and
        # a pass of the loop a tick at 100 Hz), waking at least every 0.1 s for signals
        self.sleeps_to_due = not self.session_clock and config.stimulator_config.backend == "sim"
        if self.sleeps_to_due:
            self.wake_period_s = 0.1
        self.period_s = config.period_s
        self.session_tick = 0  # lockstep: the newest tick known, from activations or joint states
        # lockstep: wall time without an activation that moved the clock after which the clock is
        # read from the joint states instead; and whether an activation's tick was not believed
        self.overdue_s = config.plant.stim_timeout_ms / 2e3
        self.last_clock_wall_s = time.monotonic()
        self.clock_in_doubt = False
        self.key = session_key()
        self.step = StimulatorStep(config, self.key)
        self.step.activate()
        self.backend = make_backend(config.stimulator_config, emulator_log=_emulator_log(config))
        self.rejected = 0
        self.periods: list[int] = []
        self._last_activation_ns = None
        self._last_status_s = 0.0
        self.device_fault = ""

    # --- the watchdog's clock ---------------------------------------------------------------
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
        # Activations come in tick order, one per joint state: a believable activation is at
        # most one tick ahead of the newest tick known. One further ahead (a lost activation,
        # or a bad tick) does not move the clock: the joint states are consulted until an
        # activation agrees with them again. Were any tick believed, one far ahead would stop
        # the watchdog for that long.
        if activation.tick <= self.session_tick + 1:
            self.session_tick = max(self.session_tick, activation.tick)
            self.last_clock_wall_s = time.monotonic()
            self.clock_in_doubt = False
        else:
            self.clock_in_doubt = True

    # --- messages ---------------------------------------------------------------------------
    def on_activation(self, payload: bytes, now_s: float, attachment: bytes | None = None, source: str = "") -> None:
        """Bytes on ``activation``: the gate (`fesloop.nodes.command_gate`) decides whether they
        are the followed controller's next command, malformed (zero) or dropped (counted)."""
        step = self.step
        activation = step.gate.admit(payload, attachment, source, step.core.state == "stimulating", time.time_ns())
        if activation is None:
            return
        if activation is MALFORMED:
            self.rejected += 1  # the core answers with zero output
        elif self.session_clock:  # it answers the newest joint state: its tick is the session's
            self._clock_from(activation)
            now_s = self.now()
        self.send(*step.update(activation, now_s, source))

    def on_estop(self, payload: bytes, now_s: float, attachment: bytes | None = None) -> None:
        """An e-stop is obeyed from anyone (stopping is always allowed); with a session key, a
        reset (which re-arms) only when signed: a stranger cannot undo an operator's stop."""
        try:
            estop = decode(EStop, payload)
        except DecodeError:
            self.rejected += 1
            return
        if estop.reset and self.key is not None and not authentic(self.key, payload, attachment):
            self.step.gate.counters["rejected_unsigned_reset"] += 1
            self.send(None, self.step.status(force=True))
            return
        self.send(*self.step.update(estop, now_s))

    def on_timer(self, now_s: float) -> None:
        stimulation, status = self.step.update(None, now_s)
        if status is None and time.monotonic() - self._last_status_s >= STATUS_PERIOD_S:
            status = self.step.status(force=True)
        self.send(stimulation, status)

    def _timeout_s(self) -> float:
        """How long this pass of the loop may wait for a command before the timer's work."""
        if not self.sleeps_to_due:
            return self.timer_s
        now = time.monotonic()  # the watchdog's clock in realtime
        due = self._last_status_s + STATUS_PERIOD_S
        watchdog = self.step.core.watchdog_due_s
        if watchdog is not None:
            due = min(due, watchdog)
        return max(0.0, due - now)

    def send(self, stimulation, status=None) -> None:
        if stimulation is not None:
            stimulation, status = self._deliver(stimulation, status)
            self.publish(stimulation)
        if status is not None:
            self.publish(status)
            self._last_status_s = time.monotonic()

    # --- the device -------------------------------------------------------------------------
    def _deliver(self, stimulation, status):
        """What the backend told the device (after its quantisation). Our watchdog, an e-stop
        and a device failure stop the device for good (no resume without a new session): the
        core latches "stopped" or "fault" with the reason and zero goes out."""
        if not self.backend.stops_for_good:
            return stimulation, status
        core = self.step.core
        if core.state == "armed" and "watchdog" in core.faults:
            self._device_failed("watchdog: no valid activation within "
                                f"{core.config.watchdog_ms:g} ms (the controller lost, or the session over)")
        elif core.state not in ("stopped", "fault"):
            try:
                return self.backend.deliver(stimulation), status
            except DeviceError as error:
                self._device_failed(error)
        else:
            self._stop_device()
        cause = "device" if core.state == "fault" else stimulation.cause
        return self.step.as_message(core.output, cause), self.step.status(force=True)

    def _device_failed(self, error) -> None:
        self.step.core.fault(f"rehastim2: {error}")
        self.device_fault = str(error)
        self._stop_device()

    def _stop_device(self) -> None:
        why = self.backend.stop()
        if why:
            self.step.core.fault(f"rehastim2 stop: {why}")

    # --- lifecycle --------------------------------------------------------------------------
    def activate(self, bus) -> None:
        super().activate(bus)
        try:
            self.backend.open()
            self.backend.configure()
        except DeviceError as error:
            self._device_failed(error)
        self.send(None, self.step.status(force=True))

    def update(self) -> bool:
        bus = self.bus
        inbound = bus.receive(self._timeout_s())
        if self.session_clock:
            if self.needs_joint_states():
                bus.consult("joint_state")
                if (state := bus.latest("joint_state")) is not None:
                    self.on_joint_state(state)
            else:
                bus.stop_consulting("joint_state")
        now_s = self.now()
        if inbound is not None and inbound.topic == "activation":
            self.on_activation(inbound.payload, now_s, inbound.attachment, inbound.source)
            if self._last_activation_ns is not None:
                self.periods.append(inbound.receive_monotonic_ns - self._last_activation_ns)
            self._last_activation_ns = inbound.receive_monotonic_ns
        elif inbound is not None and inbound.topic == "estop":
            self.on_estop(inbound.payload, now_s, inbound.attachment)
        self.on_timer(now_s)
        if self.step.core.state != "fault":   # the device's watchdog is fed here only: by a loop that runs
            try:
                sent = self.backend.keep_alive()
            except DeviceError as error:
                self._device_failed(error)
                self.send(self.step.as_message(self.step.core.output, "device"), self.step.status(force=True))
            else:
                if sent is not None:    # an update that waited for the device's answer went out
                    self.publish(sent)
        return True

    def deactivate(self) -> None:
        core = self.step.core
        if self.backend.stops_for_good and core.state not in ("stopped", "fault"):
            core.estop("the stimulator node stopped (the device is stopped)")
        self._stop_device()            # before the zero goes out, whatever ended the loop
        self.backend.close()
        self.publish(self.step.deactivate())
        self.publish(self.step.status(force=True))

    def summary(self) -> str | None:
        if self.device_fault:
            return f"stimulator: fault: rehastim2: {self.device_fault}"
        return None

    def diagnostics(self, final: bool = False) -> Diagnostics:
        periods, self.periods = self.periods, []
        counters = {k: int(v) for k, v in self.step.counters().items()}
        counters["realtime_priority"] = self.realtime_priority
        counters.update(self.backend.health())
        return Diagnostics(seq=0, stamp_ns=0, node="stimulator", period=period_stats(periods), late=0, missed=0,
                           rejected=self.rejected, counters=counters)


def _emulator_log(config: SessionConfig) -> str | None:
    """Where an emulator started for the session logs its pulse trains: beside the recording,
    named as it is (``YYYYmmdd-HHMMSS-<name>.rehastim2.csv``, this node's start time)."""
    if config.stimulator_config.backend != "rehastim2" or config.stimulator_config.port != "emulator":
        return None
    config.recorder.directory.mkdir(parents=True, exist_ok=True)
    return str(recording_path(config.recorder.directory, config.name, time.time_ns()).with_suffix(".rehastim2.csv"))


def run_stimulator(config: SessionConfig) -> int:
    return run_node(StimulatorNode, config)
