"""The plant-simulator node: the leg that owns the session's clock.

Hosts a `PlantStep`. Reads ``stim``; publishes ``joint_state`` every tick and ``diagnostics`` at
1 Hz and at the end. Tick k is the state at t_k = k / rate_hz; the stimulation answering tick k
is held over [t_k, t_k+1) (zero-order hold), so both clock modes integrate the same loop:

- ``lockstep``: after publishing tick k the plant waits for the stimulation answering tick
  k - L (up to stim_timeout_ms after that tick's state went out; a timeout is a *missed*
  answer, zero from that tick on), then integrates. L is the step's `lookahead_ticks`: the whole
  periods within the shortest muscle delay (30 ms at 100 Hz: L = 2), the answers that tick k+1's
  state cannot depend on yet; each answer is still held from its own tick on, so the result is
  the one of waiting for k (`fesloop.nodes.steps`), while the controller and the stimulator
  work on the ticks in between (all three busy at once: lockstep runs under the normal
  scheduler, `SessionConfig.loop_priority`). Deterministic; equal to
  `fesloop.nodes.offline.run_offline`, which calls the same step in order. At the end the plant
  waits for the answers still out.
- ``realtime``: a fixed-rate loop on the wall clock. At the deadline of tick k+1 it integrates
  [t_k, t_k+1) with the latest stimulation received; if the answer to k is not there yet it is
  *late* (counted, never waited for). An answer that never arrives at all is *missed*.

The stimulator lost (killed, frozen, cut off): the plant holds a stimulation for at most
``stim_timeout_ms`` without a newer one, then applies zero on every channel, as a stimulator
device does when its own watchdog sees no update in time (a RehaStim 2: about 1.2 s). In
realtime the age is wall time since the last stimulation arrived; in lockstep a missed answer
means the plant waited that long since the tick's state went out, so the same rule gives zero
from that tick on (the stimulation it cannot confirm is not assumed to go on). Counted:
``stim_timeouts`` (times a held stimulation was dropped) and ``stim_timeout_tick`` (the tick
of the last one). In lockstep the session then crawls at L + 1 ticks per stim_timeout_ms;
`fesloop run` notices the lost node and ends it (`fesloop.nodes.launcher`).

The 1 Hz diagnostics carry the last second's period, latency and tick-deviation statistics; the
last message (counters.final = 1) carries the whole session's counts and the state-to-stimulation
latency percentiles (us), measured on this node's monotonic clock.
"""

from __future__ import annotations

import os
import time
from array import array

import numpy as np

from fesloop.msgs.codec import DecodeError, decode
from fesloop.msgs.types import Diagnostics, JointState, Stimulation
from fesloop.nodes.config import SessionConfig
from fesloop.nodes.node import LoopNode, run_node
from fesloop.nodes.stats import percentiles_us, period_stats
from fesloop.nodes.steps import PlantStep

__all__ = ["run_plant", "PlantNode"]

# The last part before a realtime deadline is spun, not slept: a sleep overshoots. Under the
# normal scheduler by up to a few hundred us (timer slack, the wait for a CPU); under SCHED_FIFO
# (no timer slack, the CPU at once) measured here at load 13: p50 19 us, p99 45 us, p99.9 67 us
# for a 0.5 ms sleep. A spin is CPU the loop's other nodes then lack on a 2-core machine: at
# 1 kHz 0.2 ms of every tick was a fifth of a CPU.
SPIN_NS = 200_000
SPIN_FIFO_NS = 80_000


class PlantNode(LoopNode):
    """The plant's loop. Counters are public for the tests and the summary."""

    name = "plant"
    answers = "stim"  # waited on straight from Zenoh, in both modes: no callback thread between

    def __init__(self, config: SessionConfig, stop, realtime_priority: int = 0):
        super().__init__(config, stop, realtime_priority)
        self.lockstep = config.mode == "lockstep"
        self.stim_timeout_ns = int(config.plant.stim_timeout_ms * 1e6)
        self.stim_received_ns = time.monotonic_ns()  # monotonic arrival of the newest stimulation
        self.stim_timeouts = 0
        self.stim_timeout_tick: int | None = None
        self.wake_period_s = min(0.02, config.plant.stim_timeout_ms / 4e3)
        self.step = PlantStep(config)
        self.ticks_published = 0
        self.late = 0
        self.missed = 0
        self.rejected = 0
        self.answered = bytearray()  # per tick published: 1 once its answer came (a set took ~70 bytes a tick)
        self.answered_count = 0
        # per tick, for the whole session's percentiles: int64 arrays, 8 bytes an entry (a list
        # of ints held 40, the plant's memory grew 3 MB a minute at 100 Hz; bench_soak.py)
        self.sent_ns = array("q")  # monotonic publish time of each tick
        self.latencies_ns = array("q")
        self.period_ns = array("q")
        self.deviation_ns = array("q")
        self._interval_start = (0, 0, 0)  # where this interval's latencies, deviations and periods begin
        self.period_ns_target = int(round(1e9 / config.rate_hz))
        self.finished = False  # the loop reached the session's last tick
        self.spin_ns = SPIN_NS

    # --- messages ---------------------------------------------------------------------------
    def publish_state(self, state: JointState) -> None:
        self.publish(state)
        now = time.monotonic_ns()
        if self.sent_ns:
            self.period_ns.append(now - self.sent_ns[-1])
        self.sent_ns.append(now)
        self.answered.append(0)
        self.ticks_published += 1

    def take(self, inbound) -> Stimulation | None:
        """Decode a received stimulation, hold its levels, record its latency."""
        if inbound.topic != "stim":
            return None
        try:
            stim = decode(Stimulation, inbound.payload)
        except DecodeError:
            self.rejected += 1
            return None
        if 0 <= stim.tick < len(self.sent_ns) and not self.answered[stim.tick]:
            self.answered[stim.tick] = 1
            self.answered_count += 1
            self.latencies_ns.append(inbound.receive_monotonic_ns - self.sent_ns[stim.tick])
        if self.lockstep:
            self.step.answer(stim.tick, stim)
        else:
            self.step.hold(stim)
        self.stim_received_ns = inbound.receive_monotonic_ns
        return stim

    def drop_stimulation(self, tick: int | None = None) -> None:
        """No stimulation for stim_timeout_ms: zero from `tick` on (lockstep: the tick whose
        answer did not come), from this tick on in realtime (see the module docstring)."""
        if self.step.give_up(tick) if self.lockstep else self.step.release():
            self.stim_timeouts += 1
            self.stim_timeout_tick = self.step.tick if tick is None else tick

    def await_answer(self, tick: int) -> None:
        """Lockstep: take stimulations until `tick` and the ticks before it are answered, giving
        up on each (missed) once stim_timeout_ms have passed since its state went out."""
        step = self.step
        while not step.answered(tick):
            deadline_ns = self.sent_ns[step.next_unanswered] + self.stim_timeout_ns
            inbound = self.bus.receive(max(0.0, (deadline_ns - time.monotonic_ns()) / 1e9))
            if inbound is None:
                self.missed += 1
                self.drop_stimulation(step.next_unanswered)
            else:
                self.take(inbound)

    def diagnostics(self, final: bool = False) -> Diagnostics:
        counters = {"ticks": self.ticks_published, "answered": self.answered_count, "final": int(final),
                    "realtime_priority": self.realtime_priority, "stim_timeouts": self.stim_timeouts}
        if self.stim_timeout_tick is not None:
            counters["stim_timeout_tick"] = self.stim_timeout_tick
        # the 1 Hz messages describe the last interval, the final one the whole session: over the
        # whole session so far, the percentiles cost 9 ms a second after a minute at 500 Hz
        series = (self.latencies_ns, self.deviation_ns, self.period_ns)
        latencies, deviations, periods = (values[0 if final else start:]
                                          for values, start in zip(series, self._interval_start))
        self._interval_start = tuple(len(values) for values in series)
        counters.update({f"latency_{k}": v for k, v in percentiles_us(latencies).items()})
        if deviations:
            counters["period_deviation_p99_us"] = int(round(np.percentile(np.abs(deviations), 99) / 1e3))
            counters["period_deviation_max_us"] = int(round(np.max(np.abs(deviations)) / 1e3))
        return Diagnostics(seq=0, stamp_ns=0, node="plant", period=period_stats(periods), late=self.late,
                           missed=self.missed, rejected=self.rejected, counters=counters)

    # --- lifecycle: tick 0 on activation, one tick an update ----------------------------------
    def activate(self, bus) -> None:
        super().activate(bus)
        self.spin_ns = SPIN_FIFO_NS if self.realtime_priority else SPIN_NS  # scheduled by now (run_node)
        self.started_unix = time.time()  # printed: benchmarks read the nodes' CPU over the loop's span
        self.started = time.perf_counter()
        self.stim_received_ns = time.monotonic_ns()
        if self.lockstep:
            self.publish_state(self.step.start())
        else:
            self.start_ns = time.monotonic_ns() + 10_000_000
            self._wait_until(self.start_ns)
            self.deviation_ns.append(time.monotonic_ns() - self.start_ns)
            self.publish_state(self.step.start())

    def update(self) -> bool:
        tick = self.step.tick
        if tick == self.config.ticks:
            self.finished = True
            return False
        if self.lockstep:
            needed = tick - self.step.lookahead_ticks  # the newest answer the next state depends on
            if needed >= 0:
                self.await_answer(needed)
            self.publish_state(self.step.advance())
            return True
        target_ns = self.start_ns + (tick + 1) * self.period_ns_target
        self._wait_until(target_ns, answer=tick)
        if not self.answered[tick]:
            self.late += 1
        if time.monotonic_ns() - self.stim_received_ns > self.stim_timeout_ns:
            self.drop_stimulation()
        state = self.step.update(None)
        self.deviation_ns.append(time.monotonic_ns() - target_ns)
        self.publish_state(state)
        return True

    def deactivate(self) -> None:
        if self.lockstep and self.finished:
            # the answers still out (all but the last state's, which the loop never waits for)
            self.await_answer(self.ticks_published - 2)
        self.elapsed_s = time.perf_counter() - self.started
        if not self.lockstep:
            # answers to the last ticks may still be on their way: give them one period to count
            self._wait_until(time.monotonic_ns() + 2 * self.period_ns_target,
                             answer=self.ticks_published - 1 if self.ticks_published else None)
            self.missed = self.answered[:self.ticks_published - 1].count(0)

    def summary(self) -> str:
        return (f"plant: {self.ticks_published} ticks in {self.elapsed_s:.3f} s from unix {self.started_unix:.3f}, "
                f"late {self.late}, missed {self.missed}, rejected {self.rejected}")

    def _wait_until(self, target_ns: int, answer: int | None = None) -> None:
        """Take stimulations until `target_ns` (monotonic ns): waiting in Zenoh for the answer
        to tick `answer` (None: none), then, answered, asleep (no wake-up of ours to publish:
        see fesloop.nodes.waker), and the last `spin_ns` spun, not slept (sleep overshoots)."""
        spin_from_ns = target_ns - self.spin_ns
        while answer is None or not self.answered[answer]:
            remaining_s = (spin_from_ns - time.monotonic_ns()) / 1e9
            if remaining_s <= 0:
                break
            inbound = self.bus.receive(remaining_s)
            if inbound is not None:
                self.take(inbound)
        remaining_s = (spin_from_ns - time.monotonic_ns()) / 1e9
        if remaining_s > 0:
            time.sleep(remaining_s)  # what comes meanwhile is taken below, before the deadline
        while True:
            inbound = self.bus.receive(0)
            if inbound is not None:
                self.take(inbound)
            elif time.monotonic_ns() >= target_ns:
                return
            else:  # under SCHED_FIFO, a spin that never yields keeps Zenoh's own threads off this CPU
                os.sched_yield()


def run_plant(config: SessionConfig) -> int:
    return run_node(PlantNode, config)
