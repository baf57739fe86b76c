"""The plant-simulator node: the leg that owns the session's clock.

Hosts a `PlantStep`. Reads ``stim``; publishes ``joint_state`` every tick and ``diagnostics`` at
1 Hz and at the end. Tick k is the state at t_k = k / rate_hz; the stimulation answering tick k
is held over [t_k, t_k+1) (zero-order hold), so both clock modes integrate the same loop:

- ``lockstep``: after publishing tick k the plant waits for the stimulation answering k (up to
  stim_timeout_ms; a timeout is a *missed* answer and the last stimulation is held), then
  integrates. Deterministic; equal to `fesloop.nodes.offline.run_offline`, which calls the same
  step.
- ``realtime``: a fixed-rate loop on the wall clock. At the deadline of tick k+1 it integrates
  [t_k, t_k+1) with the latest stimulation received; if the answer to k is not there yet it is
  *late* (counted, never waited for). An answer that never arrives at all is *missed*.

The stimulator lost (killed, frozen, cut off): the plant holds a stimulation for at most
``stim_timeout_ms`` without a newer one, then applies zero on every channel, as a stimulator
device does when its own watchdog sees no update in time (a RehaStim 2: about 1.2 s). In
realtime the age is wall time since the last stimulation arrived; in lockstep a missed answer
means the plant waited exactly that long, so the same rule gives zero for that tick (the
stimulation it cannot confirm is not assumed to go on). Counted: ``stim_timeouts`` (times a
held stimulation was dropped) and ``stim_timeout_tick`` (the tick of the last one). In lockstep
the session then crawls at one tick per stim_timeout_ms; `fesloop run` notices the lost node
and ends it (`fesloop.nodes.launcher`).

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
        self.step.hold(stim)
        self.stim_received_ns = inbound.receive_monotonic_ns
        return stim

    def drop_stimulation(self) -> None:
        """No stimulation for stim_timeout_ms: zero from this tick on (see the module docstring)."""
        if self.step.release():
            self.stim_timeouts += 1
            self.stim_timeout_tick = self.step.tick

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
            return False
        if self.lockstep:
            deadline = time.monotonic() + self.config.plant.stim_timeout_ms / 1e3
            while not self.answered[tick]:
                inbound = self.bus.receive(deadline - time.monotonic())
                if inbound is None:
                    self.missed += 1
                    self.drop_stimulation()
                    break
                self.take(inbound)
            self.publish_state(self.step.update(None))  # the levels held are the answer's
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
