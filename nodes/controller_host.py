"""The controller-host node: answers every joint state with an activation.

Reads ``joint_state``; publishes ``activation`` (first: it is what the loop waits for),
``reference``, ``diagnostics`` and ``controller/event``. It hosts one controller built from the
session's ``[controller]`` table; the controller itself knows nothing of the bus. Time for the
controller is the tick's model time (tick / rate_hz), never the wall clock, so a lockstep
session is deterministic.

Hot swap: the queryable ``controller/swap`` takes a controller table as JSON (what a
``[controller]`` table holds). The host checks it and builds the new controller; only then,
between two joint states (a tick boundary), does it switch, seeding the new controller from
the old one's last output so the levels do not jump (bumpless). Every request, accepted or
refused, is answered and published as a ``ControllerSwap`` event, so it is in the recording; a
refused one leaves the old controller running.
"""

from __future__ import annotations

import json
import time

import numpy as np

from fesloop.controllers.base import JointSample
from fesloop.controllers.reference import attach_trajectory
from fesloop.leg.layout import MUSCLES
from fesloop.msgs.codec import DecodeError, decode, encode
from fesloop.errors import UserError
from fesloop.msgs.types import Activation, ControllerSwap, Diagnostics, JointReference, JointState, Reference
from fesloop.nodes.bus import NodeBus
from fesloop.nodes.config import SessionConfig, build_controller
from fesloop.nodes.lifecycle import freeze_startup_heap, stop_on_signals
from fesloop.nodes.scheduling import schedule_loop
from fesloop.nodes.stats import period_stats

__all__ = ["run_controller", "ControllerHost"]


def _finite_terms(terms: dict) -> dict[str, float]:
    return {str(k): float(v) for k, v in terms.items() if isinstance(v, (int, float)) and abs(float(v)) < 1e300}


class ControllerHost:
    """Turns decoded joint states into Activation and Reference messages (no bus inside)."""

    def __init__(self, config: SessionConfig):
        self.config = config
        self.controller = build_controller(config)
        self.reference = config.reference()
        attach_trajectory(self.controller, self.reference)   # for controllers that look ahead (feedforward)
        self.period_s = config.period_s
        self._warm_up(config)
        self.seq = {"activation": 0, "reference": 0, "diagnostics": 0, "controller/event": 0}
        self.rejected = 0
        self.answered = 0
        self.swaps = 0
        self.last_tick = 0
        self.last_levels = np.zeros(len(MUSCLES))

    def _warm_up(self, config: SessionConfig) -> None:
        # A compiled controller (feedforward) loads its machine code on the first update, which
        # can take a second: do it before the session starts, then forget it.
        plant = config.plant
        start = JointSample(plant.initial_hip_angle, plant.initial_knee_angle)
        self.controller.update(0.0, start, self.reference.sample(0.0), self.period_s)
        self.controller.reset()

    def answer(self, state: JointState) -> tuple[Activation, Reference]:
        t = state.tick * self.period_s
        reference = self.reference.sample(t)
        sample = JointSample(state.hip.angle, state.knee.angle, state.hip.velocity, state.knee.velocity)
        levels = self.controller.update(t, sample, reference, self.period_s)
        self.last_tick, self.last_levels = state.tick, np.asarray(levels, dtype=float)
        now = time.time_ns()
        activation = Activation(seq=self.seq["activation"], stamp_ns=now, tick=state.tick,
                                controller=self.controller.name,
                                internals=_finite_terms(self.controller.terms()),
                                **{muscle: float(level) for muscle, level in zip(MUSCLES, levels)})
        reference_message = Reference(
            seq=self.seq["reference"], stamp_ns=now, tick=state.tick,
            hip=JointReference(angle=reference.hip_angle, velocity=reference.hip_velocity,
                               acceleration=reference.hip_acceleration),
            knee=JointReference(angle=reference.knee_angle, velocity=reference.knee_velocity,
                                acceleration=reference.knee_acceleration))
        self.seq["activation"] += 1
        self.seq["reference"] += 1
        self.answered += 1
        return activation, reference_message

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

            controller = build(table, subject=self.config.controller_subject(), source="swap request [controller]")
            attach_trajectory(controller, self.reference)
            controller.seed_from(self.last_levels.copy())
        except UserError as error:
            return self._event(before, wanted, False, str(error))
        self.controller = controller
        self.swaps += 1
        return self._event(before, controller.name, True, "")

    def _event(self, before: str, after: str, accepted: bool, reason: str) -> ControllerSwap:
        event = ControllerSwap(seq=self.seq["controller/event"], stamp_ns=time.time_ns(), tick=self.last_tick,
                               from_controller=before, to_controller=after, accepted=accepted, reason=reason)
        self.seq["controller/event"] += 1
        return event


def run_controller(config: SessionConfig) -> int:
    stop = stop_on_signals()
    realtime_priority = schedule_loop(config.realtime_priority)  # before the Zenoh session: its threads inherit it
    host = ControllerHost(config)
    periods: list[int] = []
    last_answer_ns = None
    last_report = time.monotonic()
    # before our liveliness token tells the plant to start: a full collection takes 20-60 ms
    freeze_startup_heap()
    with NodeBus("controller", config.zenoh, namespace=config.namespace,
                 publishes=("activation", "reference", "diagnostics", "controller/event"),
                 waits_on="joint_state", serves=("controller/swap",), wait_for=config.peers_of("controller"),
                 wait_timeout_s=config.plant.start_timeout_s) as bus:
        while not stop.is_set():
            inbound = bus.receive(0.1)
            if inbound is not None and inbound.query is not None:
                event = host.swap(inbound.payload)
                payload = encode(event)
                bus.put("controller/event", payload)
                bus.reply(inbound, payload)
            elif inbound is not None:
                try:
                    state = decode(JointState, inbound.payload)
                except DecodeError:
                    host.rejected += 1
                    continue
                activation, reference = host.answer(state)
                bus.put("activation", encode(activation))
                bus.put("reference", encode(reference))
                now_ns = time.monotonic_ns()
                if last_answer_ns is not None:
                    periods.append(now_ns - last_answer_ns)
                last_answer_ns = now_ns
            if time.monotonic() - last_report >= 1.0:
                last_report = time.monotonic()
                _publish_diagnostics(bus, host, periods, realtime_priority)
                periods = []
        _publish_diagnostics(bus, host, periods, realtime_priority)
    return 0


def _publish_diagnostics(bus: NodeBus, host: ControllerHost, periods, realtime_priority: int) -> None:
    message = Diagnostics(seq=host.seq["diagnostics"], stamp_ns=time.time_ns(), node="controller",
                          period=period_stats(periods), late=0, missed=0, rejected=host.rejected,
                          counters={"answered": host.answered, "swaps": host.swaps,
                                    "realtime_priority": realtime_priority})
    bus.put("diagnostics", encode(message))
    host.seq["diagnostics"] += 1
