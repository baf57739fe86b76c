"""The controller-host node: answers every joint state with an activation.

Hosts a `ControllerStep` (the controller and the reference; see `fesloop.nodes.steps`). Reads
``joint_state``; publishes ``activation`` (first: it is what the loop waits for), ``reference``,
``diagnostics`` and ``controller/event``. Time for the controller is the tick's model time
(tick / rate_hz), never the wall clock, so a lockstep session is deterministic.

Hot swap: the queryable ``controller/swap`` takes a controller table as JSON (what a
``[controller]`` table holds). The host checks it and builds the new controller; only then,
between two joint states (a tick boundary), does it switch, seeding the new controller from
the old one's last output so the levels do not jump (bumpless). Every request, accepted or
refused, is answered and published as a ``ControllerSwap`` event, so it is in the recording; a
refused one leaves the old controller running.
"""

from __future__ import annotations

import time

from fesloop.msgs.codec import DecodeError, decode
from fesloop.msgs.types import Diagnostics, JointState
from fesloop.nodes.config import SessionConfig
from fesloop.nodes.node import LoopNode, run_node
from fesloop.nodes.stats import period_stats
from fesloop.nodes.steps import ControllerStep

__all__ = ["run_controller", "ControllerNode"]


class ControllerNode(LoopNode):
    name = "controller"
    answers = "joint_state"
    signs = ("activation",)  # with the session key the launcher gives (fesloop.nodes.provenance)
    serves = ("controller/swap",)

    def __init__(self, config: SessionConfig, stop, realtime_priority: int = 0):
        super().__init__(config, stop, realtime_priority)
        self.step = ControllerStep(config)
        self.rejected = 0
        self.periods: list[int] = []
        self._last_answer_ns = None

    def update(self) -> bool:
        inbound = self.bus.receive(0.1)
        if inbound is None:
            return True
        if inbound.query is not None:
            self.bus.reply(inbound, self.publish(self.step.swap(inbound.payload)))
            return True
        try:
            state = decode(JointState, inbound.payload)
        except DecodeError:
            self.rejected += 1
            return True
        activation, reference = self.step.update(state)
        self.publish(activation)
        self.publish(reference)
        now_ns = time.monotonic_ns()
        if self._last_answer_ns is not None:
            self.periods.append(now_ns - self._last_answer_ns)
        self._last_answer_ns = now_ns
        return True

    def diagnostics(self, final: bool = False) -> Diagnostics:
        periods, self.periods = self.periods, []
        return Diagnostics(seq=0, stamp_ns=0, node="controller", period=period_stats(periods), late=0, missed=0,
                           rejected=self.rejected, counters={"answered": self.step.answered, "swaps": self.step.swaps,
                                                             "realtime_priority": self.realtime_priority})


def run_controller(config: SessionConfig) -> int:
    return run_node(ControllerNode, config)
