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

Freshness (``[plant] state_timeout_ms``, T): a joint state older than T when the host takes it
(its ``stamp_ns`` against this node's wall clock) is dropped, never answered: counted as
``stale``. A backlog (this node was frozen, or the link stalled) is stale states. When no fresh
joint state has come for T, the host publishes one activation of zero on every muscle (its
internals say ``state_timeout``), counted as ``state_timeouts``, resets the controller and says
nothing more until a fresh state comes (none follows the session's last tick, after which the
states stop by design). In lockstep T is stim_timeout_ms + state_timeout_ms:
a lockstep plant may wait stim_timeout_ms for an answer before its next state, and an
activation of zero sent meanwhile would change the session.

Why an explicit zero and not silence, leaving the stimulator's watchdog to zero the output:
- faster: it goes out the moment the host knows (T, 50 ms by default), while the watchdog
  counts watchdog_ms (100 ms by default) from the last activation, and it is one message
  through the same path as every command, with nothing else to wait for;
- safer: two independent mechanisms instead of one. And in lockstep the watchdog counts
  session time, which stops with the plant: with the plant lost or frozen it never trips, so
  without this zero the last stimulation would be held for as long as the stimulator runs;
- explained: the zero is on ``activation``, so the recording says why the stimulation stopped.
It is sent once, not every period: the stimulator holds it, and its watchdog remains the
backstop should that one message be lost. Clocks: across machines, the plant's and the
host's must agree within a small part of T (PTP or NTP), as every stamp_ns compared does.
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

    def __init__(self, config: SessionConfig, stop, realtime_priority: int = 0):
        super().__init__(config, stop, realtime_priority)
        self.step = ControllerStep(config)
        self.rejected = 0
        self.stale = 0
        plant = config.plant
        timeout_ms = plant.state_timeout_ms + (plant.stim_timeout_ms if config.mode == "lockstep" else 0.0)
        self.state_timeout_ns = int(timeout_ms * 1e6)
        self.zero_due_ns: int | None = None  # monotonic; None: no command out that a zero must follow
        self.last_tick = config.ticks  # the plant's last tick (it stops there)
        self.periods: list[int] = []
        self._last_answer_ns = None

    def update(self) -> bool:
        wait_s = 0.1
        if self.zero_due_ns is not None:
            wait_s = min(wait_s, max(0.0, (self.zero_due_ns - time.monotonic_ns()) / 1e9))
        inbound = self.bus.receive(wait_s)
        if inbound is not None:
            if inbound.query is not None:
                self.bus.reply(inbound, self.publish(self.step.swap(inbound.payload)))
            else:
                self.answer(inbound)
        if self.zero_due_ns is not None and time.monotonic_ns() >= self.zero_due_ns:
            self.zero_due_ns = None
            self.publish(self.step.zero("state_timeout"))
        return True

    def answer(self, inbound) -> None:
        try:
            state = decode(JointState, inbound.payload)
        except DecodeError:
            self.rejected += 1
            return
        if inbound.receive_ns - state.stamp_ns > self.state_timeout_ns:
            self.stale += 1
            return
        # after the session's last tick the joint states stop by design: no zero follows (the
        # stimulator's watchdog and its stop end the stimulation, as they always did)
        self.zero_due_ns = inbound.receive_monotonic_ns + self.state_timeout_ns if state.tick < self.last_tick else None
        activation, reference = self.step.update(state)
        self.publish(activation)
        self.publish(reference)
        now_ns = time.monotonic_ns()
        if self._last_answer_ns is not None:
            self.periods.append(now_ns - self._last_answer_ns)
        self._last_answer_ns = now_ns

    def diagnostics(self, final: bool = False) -> Diagnostics:
        periods, self.periods = self.periods, []
        return Diagnostics(seq=0, stamp_ns=0, node="controller", period=period_stats(periods), late=0, missed=0,
                           rejected=self.rejected,
                           counters={"answered": self.step.answered, "swaps": self.step.swaps, "stale": self.stale,
                                     "state_timeouts": self.step.zeros, "realtime_priority": self.realtime_priority})


def run_controller(config: SessionConfig) -> int:
    return run_node(ControllerNode, config)
