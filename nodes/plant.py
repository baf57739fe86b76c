"""The plant-simulator node: the leg that owns the session's clock.

Reads ``stim``; publishes ``joint_state`` every tick and ``diagnostics`` at 1 Hz and at the end.
Tick k is the state at t_k = k / rate_hz; the stimulation answering tick k is held over
[t_k, t_k+1) (zero-order hold), so both clock modes integrate the same loop:

- ``lockstep``: after publishing tick k the plant waits for the stimulation answering k (up to
  stim_timeout_ms; a timeout is a *missed* answer and the last stimulation is held), then
  integrates. Deterministic; equal to `fesloop.nodes.offline.run_offline`.
- ``realtime``: a fixed-rate loop on the wall clock. At the deadline of tick k+1 it integrates
  [t_k, t_k+1) with the latest stimulation received; if the answer to k is not there yet it is
  *late* (counted, never waited for). An answer that never arrives at all is *missed*.

The 1 Hz diagnostics carry the last second's period, latency and tick-deviation statistics; the
last message (counters.final = 1) carries the whole session's counts and the state-to-stimulation
latency percentiles (us), measured on this node's monotonic clock.
"""

from __future__ import annotations

import time

import numpy as np

from fesloop.leg.layout import MUSCLES
from fesloop.msgs.codec import DecodeError, decode, encode
from fesloop.msgs.types import Diagnostics, Joint, JointState, Stimulation
from fesloop.nodes.bus import NodeBus
from fesloop.nodes.config import SessionConfig
from fesloop.nodes.lifecycle import freeze_startup_heap, stop_on_signals
from fesloop.nodes.plant_model import Plant
from fesloop.nodes.scheduling import schedule_loop
from fesloop.nodes.stats import percentiles_us, period_stats

__all__ = ["run_plant", "PlantNode"]

SPIN_S = 0.0004  # the last 0.4 ms before a realtime deadline is spun, not slept (sleep overshoots)


def stimulation_levels(stim: Stimulation) -> np.ndarray:
    return np.array([getattr(stim, muscle).level for muscle in MUSCLES])


class PlantNode:
    """The plant's loop, given an open bus. Counters are public for the tests and the summary."""

    def __init__(self, config: SessionConfig, bus: NodeBus, stop, realtime_priority: int = 0):
        self.config = config
        self.bus = bus
        self.stop = stop
        settings = config.plant
        self.plant = Plant(config.plant_subject(), hip_angle=settings.initial_hip_angle,
                           knee_angle=settings.initial_knee_angle, period_s=config.period_s,
                           max_step_s=settings.max_step_s, noise_deg=settings.noise_deg,
                           quantisation_deg=settings.quantisation_deg, seed=settings.seed)
        self.levels = np.zeros(len(MUSCLES))
        self.seq = {"joint_state": 0, "diagnostics": 0}
        self.ticks_published = 0
        self.late = 0
        self.missed = 0
        self.rejected = 0
        self.answered: set[int] = set()
        self.sent_ns: list[int] = []  # monotonic publish time of each tick
        self.latencies_ns: list[int] = []
        self.period_ns: list[int] = []
        self.deviation_ns: list[int] = []
        self._last_diagnostics = time.monotonic()
        self._interval_start = (0, 0, 0)  # where this interval's latencies, deviations and periods begin
        self.realtime_priority = realtime_priority  # SCHED_FIFO priority it runs at (0: normal), for diagnostics

    # --- messages ---------------------------------------------------------------------------
    def publish_state(self, tick: int) -> None:
        sample = self.plant.measure()
        message = JointState(seq=self.seq["joint_state"], stamp_ns=time.time_ns(), tick=tick,
                             hip=Joint(angle=sample.hip_angle, velocity=sample.hip_velocity),
                             knee=Joint(angle=sample.knee_angle, velocity=sample.knee_velocity))
        payload = encode(message)
        now = time.monotonic_ns()
        self.bus.put("joint_state", payload)
        self.seq["joint_state"] += 1
        if self.sent_ns:
            self.period_ns.append(now - self.sent_ns[-1])
        self.sent_ns.append(now)
        self.ticks_published += 1

    def take(self, inbound) -> Stimulation | None:
        """Decode a received stimulation, keep its levels, record its latency."""
        if inbound.topic != "stim":
            return None
        try:
            stim = decode(Stimulation, inbound.payload)
        except DecodeError:
            self.rejected += 1
            return None
        if 0 <= stim.tick < len(self.sent_ns) and stim.tick not in self.answered:
            self.answered.add(stim.tick)
            self.latencies_ns.append(inbound.receive_monotonic_ns - self.sent_ns[stim.tick])
        self.levels = stimulation_levels(stim)
        return stim

    def publish_diagnostics(self, final: bool = False) -> None:
        now = time.monotonic()
        if not final and now - self._last_diagnostics < 1.0:
            return
        self._last_diagnostics = now
        counters = {"ticks": self.ticks_published, "answered": len(self.answered), "final": int(final),
                    "realtime_priority": self.realtime_priority}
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
        message = Diagnostics(seq=self.seq["diagnostics"], stamp_ns=time.time_ns(), node="plant",
                              period=period_stats(periods), late=self.late, missed=self.missed,
                              rejected=self.rejected, counters=counters)
        self.bus.put("diagnostics", encode(message))
        self.seq["diagnostics"] += 1

    # --- the two clock modes ----------------------------------------------------------------
    def run_lockstep(self) -> None:
        timeout_s = self.config.plant.stim_timeout_ms / 1e3
        ticks = self.config.ticks
        for tick in range(ticks + 1):
            self.publish_state(tick)
            if tick == ticks or self.stop.is_set():
                break
            deadline = time.monotonic() + timeout_s
            while tick not in self.answered:
                inbound = self.bus.receive(deadline - time.monotonic())
                if inbound is None:
                    self.missed += 1
                    break
                self.take(inbound)
            self.plant.advance(self.levels)
            self.publish_diagnostics()

    def run_realtime(self) -> None:
        period_ns = int(round(1e9 / self.config.rate_hz))
        ticks = self.config.ticks
        start_ns = time.monotonic_ns() + 10_000_000
        for tick in range(ticks + 1):
            target_ns = start_ns + tick * period_ns
            self._wait_until(target_ns)
            if tick > 0:
                if tick - 1 not in self.answered:
                    self.late += 1
                self.plant.advance(self.levels)
            self.deviation_ns.append(time.monotonic_ns() - target_ns)
            self.publish_state(tick)
            self.publish_diagnostics()
            if self.stop.is_set():
                break
        # answers to the last ticks may still be on their way: give them one period to count
        self._wait_until(time.monotonic_ns() + 2 * period_ns)
        self.missed = sum(1 for tick in range(self.ticks_published - 1) if tick not in self.answered)

    def _wait_until(self, target_ns: int) -> None:
        while True:
            remaining = (target_ns - time.monotonic_ns()) / 1e9
            if remaining > SPIN_S:
                inbound = self.bus.receive(remaining - SPIN_S)
            else:
                inbound = self.bus.receive(0)
            if inbound is not None:
                self.take(inbound)
                continue
            if remaining <= 0:
                return
            if remaining <= SPIN_S:
                time.sleep(0)  # spin, but let the Zenoh callback threads take the GIL


def run_plant(config: SessionConfig) -> int:
    stop = stop_on_signals()
    realtime_priority = schedule_loop(config.realtime_priority)  # before the Zenoh session: its threads inherit it
    # lockstep: the loop waits on stim straight from Zenoh (the throughput case; its timeout may end
    # a wake period late); realtime keeps the inbox's exact timed waits for its deadlines
    lockstep = config.mode == "lockstep"
    with NodeBus("plant", config.zenoh, namespace=config.namespace, publishes=("joint_state", "diagnostics"),
                 subscribes=() if lockstep else ("stim",), waits_on="stim" if lockstep else None,
                 wake_period_s=min(0.02, config.plant.stim_timeout_ms / 4e3), wait_for=config.peers_of("plant"),
                 wait_timeout_s=config.plant.start_timeout_s) as bus:
        node = PlantNode(config, bus, stop, realtime_priority)
        freeze_startup_heap()
        started_unix = time.time()  # printed: benchmarks read the nodes' CPU over the loop's span
        started = time.perf_counter()
        if config.mode == "lockstep":
            node.run_lockstep()
        else:
            node.run_realtime()
        elapsed_s = time.perf_counter() - started
        node.publish_diagnostics(final=True)
        time.sleep(0.05)  # express publications leave at once; give the transport a moment
    print(f"plant: {node.ticks_published} ticks in {elapsed_s:.3f} s from unix {started_unix:.3f}, late {node.late}, "
          f"missed {node.missed}, rejected {node.rejected}")
    return 0
