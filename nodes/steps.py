"""The tick, as three pure steps: what the plant, the controller host and the stimulator compute.

No bus, no clock, no process here. Each step takes the message it answers and returns the
messages it would publish (`fesloop.msgs` types), so a node and the offline loop run the very
same code: a node (`fesloop.nodes.node`) hosts one step and moves its messages over Zenoh,
setting `seq` and `stamp_ns` as it publishes (a step leaves both 0); `run_offline` calls the
three in a row. One tick k (t_k = k / rate_hz)::

    PlantStep.answer(k - 1, stimulation k-1); PlantStep.advance() -> joint_state k
                                                               (PlantStep.start() -> joint_state 0)
    ControllerStep.update(joint_state k) -> activation k, reference k
    StimulatorStep.update(activation k, t_k) -> stimulation k, status (when it changed)

The plant holds stimulation k over [t_k, t_k+1) (zero-order hold) and then measures k+1.
A muscle sees its level only after its delay (20-50 ms in the paper), so joint_state k+1 does
not depend on the stimulations answering the last `lookahead_ticks` states: a lockstep plant
advances as soon as the answer to tick k - lookahead_ticks has come, exactly as if it had waited
for k (`LegSimulator.hold`), and the three nodes work on different ticks at once. This is the
lookahead of conservative parallel simulation (Chandy and Misra), here the electromechanical
delay. `update(stimulation)` holds whatever came last (realtime: the wall clock decides).
"""

from __future__ import annotations

import json
import math
from collections import deque

import numpy as np

from fesloop.controllers.base import JointSample
from fesloop.controllers.reference import attach_trajectory
from fesloop.errors import UserError
from fesloop.leg.layout import MUSCLES
from fesloop.msgs.types import (Activation, Channel, ControllerSwap, EStop, Joint, JointReference, JointState,
                                Reference, Stimulation, StimulatorStatus)
from fesloop.nodes.command_gate import MALFORMED, CommandGate
from fesloop.nodes.config import SessionConfig, build_controller, build_stimulator

__all__ = ["PlantStep", "ControllerStep", "StimulatorStep", "MALFORMED", "lookahead_ticks"]

LOOKAHEAD_MARGIN_S = 2e-9  # > LegSimulator's LATE_MARGIN_S: tick times are sums of periods, not exact multiples


def lookahead_ticks(min_delay_s: float, period_s: float) -> int:
    """How many of the newest ticks' stimulations the next joint state does not depend on:
    the whole periods within the shortest muscle delay, strictly (a level that would reach a
    muscle exactly at the period's end counts as needed)."""
    return max(0, math.ceil((min_delay_s - LOOKAHEAD_MARGIN_S) / period_s) - 1)



class PlantStep:
    """The leg and its goniometer (`Plant`): stimulation in, the next joint state out.

    Two ways to give it stimulation. `answer(tick, stimulation)` then `advance()` (lockstep and
    the offline loop): the stimulation answering joint_state `tick` is held from t_tick on, and
    `advance` needs the answers up to tick - lookahead_ticks only (see the module docstring).
    `update(stimulation)` (realtime): hold whatever came last over the next period.
    """

    def __init__(self, config: SessionConfig):
        # here, not at the top: the stimulator and the controller host import this module too,
        # and the plant's model brings numba (half a second of CPU) with it
        from fesloop.nodes.plant_model import Plant

        settings = config.plant
        self.plant = Plant(config.plant_subject(), hip_angle=settings.initial_hip_angle,
                           knee_angle=settings.initial_knee_angle, period_s=config.period_s,
                           max_step_s=settings.max_step_s, noise_deg=settings.noise_deg,
                           quantisation_deg=settings.quantisation_deg, seed=settings.seed)
        self.tick = 0
        self.levels = np.zeros(len(MUSCLES))  # held stimulation levels, MUSCLES order, [0, 1]
        self.lookahead_ticks = lookahead_ticks(self.plant.min_delay_s, config.period_s)
        # answer/advance: the first tick not answered yet, the start times (leg time, s) of it
        # and of the ticks after it, and answers that came before an earlier tick's
        self.next_unanswered = 0
        self._tick_times = deque([self.plant.time_s])
        self._early: dict[int, np.ndarray] = {}

    def start(self) -> JointState:
        """Tick 0's joint state."""
        return self._measure()

    def hold(self, stimulation: Stimulation) -> None:
        """Hold `stimulation`'s levels from the next `update` on."""
        self.levels = _levels_of(stimulation)

    def release(self) -> bool:
        """Zero on every channel from the next `update` on, as a stimulator device does when its
        own watchdog sees no update in time; True if anything was held (False: already zero)."""
        held = bool(self.levels.any())
        self.levels = np.zeros(len(MUSCLES))
        return held

    def update(self, stimulation: Stimulation | None) -> JointState:
        """Hold `stimulation` (None: whatever is held, see `hold` and `release`) over one period
        and return the joint state of the next tick."""
        if stimulation is not None:
            self.hold(stimulation)
        self.plant.advance(self.levels)
        self.tick += 1
        # what came last is held: every earlier tick counts as answered
        self.next_unanswered = self.tick
        self._tick_times.clear()
        self._tick_times.append(self.plant.time_s)
        return self._measure()

    def answer(self, tick: int, stimulation: Stimulation | None) -> bool:
        """The stimulation answering joint_state `tick`, held from t_tick on; None: none came in
        time, zero from t_tick on (as a stimulator device's own watchdog does). Only the first
        answer to a tick counts: True if this one was taken (False: that tick is answered already,
        or not published yet)."""
        if not self.next_unanswered <= tick <= self.tick or tick in self._early:
            return False
        self._early[tick] = np.zeros(len(MUSCLES)) if stimulation is None else _levels_of(stimulation)
        while self.next_unanswered in self._early:
            levels = self._early.pop(self.next_unanswered)
            self.plant.hold(self._tick_times.popleft(), levels)
            self.levels = levels
            self.next_unanswered += 1
        return True

    def give_up(self, tick: int) -> bool:
        """No answer to `tick` came in time: `answer(tick, None)`. True if anything was held
        before (False: already zero)."""
        held = bool(self.levels.any())
        self.answer(tick, None)
        return held

    def answered(self, tick: int) -> bool:
        """True once `tick` and every tick before it are answered (`answer`)."""
        return tick < self.next_unanswered

    def advance(self) -> JointState:
        """One period on the answers given so far (`answer`), which must reach tick -
        lookahead_ticks; returns the next tick's joint state."""
        if not self.answered(self.tick - self.lookahead_ticks):
            raise RuntimeError(f"PlantStep.advance: tick {self.tick - self.lookahead_ticks} is not answered yet")
        self.plant.advance_held()
        self.tick += 1
        self._tick_times.append(self.plant.time_s)
        return self._measure()

    def _measure(self) -> JointState:
        sample = self.plant.measure()
        return JointState(seq=0, stamp_ns=0, tick=self.tick,
                          hip=Joint(angle=sample.hip_angle, velocity=sample.hip_velocity),
                          knee=Joint(angle=sample.knee_angle, velocity=sample.knee_velocity))


def _levels_of(stimulation: Stimulation) -> np.ndarray:
    return np.array([getattr(stimulation, muscle).level for muscle in MUSCLES])


def _finite_terms(terms: dict) -> dict[str, float]:
    """The entries a message can carry: real numbers within +-1e300, as floats, keyed by str
    (a controller's own terms are that already: nothing is converted then)."""
    return {k if type(k) is str else str(k): v if type(v) is float else float(v)
            for k, v in terms.items() if isinstance(v, (int, float)) and -1e300 < v < 1e300}


class ControllerStep:
    """The session's controller and reference: a joint state in, its activation and reference out.

    Time for the controller is the tick's model time (tick / rate_hz), never the wall clock.
    `swap` replaces the controller between two updates, bumpless (seeded from the last levels).
    `zero` is the command its host sends when the joint states stop (see
    `fesloop.nodes.controller_host`): zero on every muscle, and the controller starts again
    from rest at the next joint state.
    """

    def __init__(self, config: SessionConfig):
        self.config = config
        self.controller = build_controller(config)
        self.reference = config.reference()
        attach_trajectory(self.controller, self.reference)   # for controllers that look ahead (feedforward)
        self.period_s = config.period_s
        self._warm_up(config)
        self.answered = 0
        self.swaps = 0
        self.zeros = 0
        self.last_tick = 0
        self.last_levels = np.zeros(len(MUSCLES))

    def _warm_up(self, config: SessionConfig) -> None:
        # A compiled controller (feedforward) loads its machine code on the first update, which
        # can take a second: do it before the session starts, then forget it.
        plant = config.plant
        start = JointSample(plant.initial_hip_angle, plant.initial_knee_angle)
        self.controller.update(0.0, start, self.reference.sample(0.0), self.period_s)
        self.controller.reset()

    def update(self, state: JointState) -> tuple[Activation, Reference]:
        t = state.tick * self.period_s
        reference = self.reference.sample(t)
        sample = JointSample(state.hip.angle, state.knee.angle, state.hip.velocity, state.knee.velocity)
        levels = self.controller.update(t, sample, reference, self.period_s)
        self.last_tick, self.last_levels = state.tick, np.asarray(levels, dtype=float)
        hip_flexor, hip_extensor, knee_flexor, knee_extensor = self.last_levels.tolist()  # MUSCLES order
        activation = Activation(seq=0, stamp_ns=0, tick=state.tick, controller=self.controller.name,
                                hip_flexor=hip_flexor, hip_extensor=hip_extensor, knee_flexor=knee_flexor,
                                knee_extensor=knee_extensor, internals=_finite_terms(self.controller.terms()))
        reference_message = Reference(
            seq=0, stamp_ns=0, tick=state.tick,
            hip=JointReference(angle=reference.hip_angle, velocity=reference.hip_velocity,
                               acceleration=reference.hip_acceleration),
            knee=JointReference(angle=reference.knee_angle, velocity=reference.knee_velocity,
                                acceleration=reference.knee_acceleration))
        self.answered += 1
        return activation, reference_message

    def zero(self, reason: str) -> Activation:
        """Zero on every muscle, answering the last tick answered; `reason` (e.g.
        ``state_timeout``) is the one internal it carries, so a recording says why. The
        controller is reset and seeded from rest: what it had integrated belongs to states it
        will not see again."""
        self.controller.reset()
        self.last_levels = np.zeros(len(MUSCLES))
        self.controller.seed_from(self.last_levels.copy())
        self.zeros += 1
        return Activation(seq=0, stamp_ns=0, tick=self.last_tick, controller=self.controller.name, hip_flexor=0.0,
                          hip_extensor=0.0, knee_flexor=0.0, knee_extensor=0.0, internals={reason: 1.0})

    def swap(self, request: bytes) -> ControllerSwap:
        """Switch to the controller `request` describes (JSON of a [controller] table), or
        refuse it with the reason; the returned event says which."""
        before = self.controller.name
        wanted = "?"
        try:
            try:
                table = json.loads(request)
            except (ValueError, UnicodeDecodeError) as error:
                raise UserError(f"swap request: not a JSON controller table ({error})") from None
            if not isinstance(table, dict):
                raise UserError("swap request: expected a JSON object (a [controller] table)")
            wanted = str(table.get("type", "?"))
            from fesloop.controllers.registry import build_controller as build

            controller = build(table, subject=self.config.controller_subject(), source="swap request")
            attach_trajectory(controller, self.reference)
            controller.seed_from(self.last_levels.copy())
        except UserError as error:
            return self._event(before, wanted, False, str(error))
        self.controller = controller
        self.swaps += 1
        return self._event(before, controller.name, True, "")

    def _event(self, before: str, after: str, accepted: bool, reason: str) -> ControllerSwap:
        return ControllerSwap(seq=0, stamp_ns=0, tick=self.last_tick, from_controller=before, to_controller=after,
                              accepted=accepted, reason=reason)


class StimulatorStep:
    """The stimulator's safety core (`StimulatorCore`) as messages: a command in, what the
    channels deliver and the status out.

    `update(command, now_s, source)` takes an `Activation`, an `EStop`, `MALFORMED` (a command
    that failed to decode: zero on every channel) or None (no command: the watchdog looks at the
    clock), at time `now_s` (s, the watchdog's clock), and returns the stimulation to deliver
    (None when nothing changed) and the status (None unless it changed, or an e-stop or a
    watchdog trip must be told). ``estop`` with reset = true clears the latch and re-arms (the
    operator who resets means to go on). Every stimulation says which activation it answers
    (command_seq, command_source: the controller's name and `source`, its Zenoh source) and
    why it is what it is (cause). `gate` decides which received bytes become commands (the node
    asks it; `fesloop.nodes.command_gate`); its counters are in the status.
    """

    def __init__(self, config: SessionConfig, key: bytes | None = None):
        self.core = build_stimulator(config)
        # the longest a controller's ticks may jump: a larger gap would have tripped the watchdog
        watchdog_ticks = math.ceil(config.stimulator_config.watchdog_ms * 1e-3 / config.period_s)
        # in realtime a command older than the watchdog when it is taken is no command for now
        # (a backlog after a stall); in lockstep the session's time is the plant's, not the wall's
        max_age_s = config.stimulator_config.watchdog_ms * 1e-3 if config.mode == "realtime" else None
        self.gate = CommandGate(key, max_tick_jump=watchdog_ticks + 1, max_age_s=max_age_s)
        self.last_tick = 0  # the tick of the newest valid activation, which the stimulation carries
        self.last_seq = 0
        self.last_source = ""
        self._last_status = None

    def activate(self) -> None:
        self.core.arm()

    def deactivate(self) -> Stimulation:
        """Disarm: zero on every channel."""
        return self.as_message(self.core.disarm(), "stop")

    def update(self, command, now_s: float, source: str = "") -> tuple[Stimulation | None, StimulatorStatus | None]:
        core = self.core
        if command is None:
            trips = core.counters["watchdog_trips"]
            delivered = core.tick(now_s)
            if core.counters["watchdog_trips"] != trips:  # it tripped: the output just went to zero
                return self.as_message(delivered, "watchdog"), self.status(force=True)
            return None, self.status()
        if type(command) is EStop:
            if command.reset:
                core.reset()
                core.arm()
            else:
                core.estop(f"{command.source}: {command.reason}")
            return self.as_message(core.output, "reset" if command.reset else "estop"), self.status(force=True)
        if command is MALFORMED:
            delivered = core.apply(None, now_s)
            return self.as_message(delivered, "malformed"), self.status()
        self.last_tick, self.last_seq = command.tick, command.seq
        self.last_source = f"{command.controller}@{source}" if source else command.controller
        delivered = core.apply([command.hip_flexor, command.hip_extensor, command.knee_flexor,
                                command.knee_extensor], now_s)
        return self.as_message(delivered), self.status()

    def status(self, force: bool = False) -> StimulatorStatus | None:
        """The status, if it changed since the last one returned (or `force`), else None."""
        snapshot = (self.core.state, self.core.faults)
        if not force and snapshot == self._last_status:
            return None
        self._last_status = snapshot
        status = self.core.status()
        return StimulatorStatus(seq=0, stamp_ns=0, state=status.state, faults=tuple(status.faults),
                                counters=self.counters())

    def counters(self) -> dict[str, int]:
        """The core's counters and the gate's (received, rejected_<reason>)."""
        return {**self.core.counters, **self.gate.counters}

    def as_message(self, delivered, cause: str = "activation") -> Stimulation:
        """The core's output `delivered` as the leg/stim message of the newest valid tick."""
        hip_flexor, hip_extensor, knee_flexor, knee_extensor = (  # MUSCLES order
            Channel(level=float(c.level), pulse_width_us=float(c.pulse_width_us), current_ma=float(c.current_ma),
                    frequency_hz=float(c.frequency_hz)) for c in delivered.channels)
        return Stimulation(seq=0, stamp_ns=0, tick=self.last_tick, limited=bool(delivered.limited),
                           hip_flexor=hip_flexor, hip_extensor=hip_extensor, knee_flexor=knee_flexor,
                           knee_extensor=knee_extensor, command_seq=self.last_seq, command_source=self.last_source,
                           cause=cause)
