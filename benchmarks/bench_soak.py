"""A long realtime session: memory, schedule drift, counters, late ticks (issue 12, "Soak").

    python benchmarks/bench_soak.py [--minutes 10] [--rate 100] [--realtime-priority 50]

Runs one realtime session (`fesloop run`, recorder on) for --minutes and prints:
- each node's resident memory (RSS, from /proc) a few seconds into the loop and at its end,
  the growth and the ratio end/start;
- the drift of the tick schedule: each joint state's stamp (the plant's wall clock as it
  published tick k) against the schedule t_0 + k / rate, at the end and at its largest, and as
  a rate (ppm); the plant schedules on the monotonic clock, so this also shows how far the two
  clocks part;
- late, missed and rejected ticks, latency p50/p99/max, tick period deviation p99, and the CPU
  per tick of each node over the first and the last minute (a node that slows down over time
  shows here: ratio last/first);
- every node's final counters as recorded (the recorder's written/missing, the stimulator's
  watchdog trips, ...).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loop import add_priority_argument, granted_priority, load, session  # noqa: E402

SETTLE_S = 5.0  # memory "at start": this far into the loop (imports and first allocations done)
WINDOW_S = 60.0  # CPU per tick over the first and the last this long


def final_counters(recording) -> dict[str, dict]:
    """Each node's last recorded diagnostics: late/missed/rejected and its counters."""
    last = {}
    for entry in recording.topic("diagnostics"):
        last[entry.data.get("node")] = entry.data
    return last


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="length of the session (default 10)")
    parser.add_argument("--rate", type=float, default=100.0, help="the session's rate, Hz")
    add_priority_argument(parser, "the nodes")
    args = parser.parse_args()
    priority, scheduling = granted_priority(args)
    seconds = args.minutes * 60
    print(f"soak: realtime {args.rate:g} Hz for {args.minutes:g} min, recorder on; scheduling {scheduling}; "
          f"{load()}")
    from fesloop.analysis.recording import read_session

    with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp:
        result, cpu = session(Path(tmp), "soak", "realtime", args.rate, seconds, priority)
        recording = read_session(result["recording"])
        recording_bytes = Path(result["recording"]).stat().st_size
        states = recording.topic("joint_state")
        counters = final_counters(recording)
    print(f"ended: {load()}; recording {recording_bytes / 1e6:.1f} MB")

    first_s, last_s = states[0].log_time_ns / 1e9, states[-1].log_time_ns / 1e9
    start_rss, end_rss = cpu.rss_bytes(first_s + SETTLE_S), cpu.rss_bytes(last_s, after=False)
    print(f"memory (RSS) {SETTLE_S:g} s into the loop -> at its end ({(last_s - first_s) / 60:.1f} min later):")
    for node, before in start_rss.items():
        after = end_rss.get(node)
        if after is None:
            print(f"  {node}: {before / 1e6:.1f} MB -> not sampled at the end")
            continue
        minutes = max(1e-9, (last_s - first_s - SETTLE_S) / 60)
        print(f"  {node}: {before / 1e6:.1f} MB -> {after / 1e6:.1f} MB ({(after - before) / 1e6:+.2f} MB, "
              f"{(after - before) / 1e3 / minutes:+.1f} kB/min, {after / before:.3f}x)")

    ticks = np.array([s.data["tick"] for s in states], dtype=np.int64)
    stamps = np.array([s.publish_time_ns for s in states], dtype=np.int64)
    period_ns = 1e9 / args.rate
    drift_us = ((stamps - stamps[0]) - (ticks - ticks[0]) * period_ns) / 1e3
    span_s = (stamps[-1] - stamps[0]) / 1e9
    print(f"tick schedule ({len(states)} joint states recorded, ticks {ticks[0]}..{ticks[-1]}): drift at the end "
          f"{drift_us[-1]:+.0f} us ({drift_us[-1] / max(span_s, 1e-9):+.2f} ppm), largest {np.max(np.abs(drift_us)):.0f} us; "
          f"gaps in the recorded ticks {int(np.sum(np.diff(ticks) != 1))}")

    ticks_total = max(1, result["ticks"])
    latency, deviation = result["latency_us"], result["period_deviation_us"]
    print(f"loop: {result['ticks']} ticks, late {result['late']} ({100.0 * result['late'] / ticks_total:.3f} %), "
          f"missed {result['missed']}, rejected {result['rejected']}; latency p50 {latency['p50']} us, "
          f"p99 {latency['p99']} us, max {latency['max']} us; period deviation p99 {deviation['p99']} us, "
          f"max {deviation['max']} us")
    window = min(WINDOW_S, (last_s - first_s) / 2)
    per_tick = {}
    for name, (start, end) in (("first", (first_s, first_s + window)), ("last", (last_s - window, last_s))):
        per_tick[name] = cpu.per_tick_us(start, end, max(1, int(window * args.rate)))
    print(f"CPU us per tick, first {window:.0f} s -> last {window:.0f} s:")
    for node, first in per_tick["first"].items():
        last = per_tick["last"].get(node, float("nan"))
        print(f"  {node}: {first:.0f} -> {last:.0f} ({last / first:.2f}x)" if first else f"  {node}: {first} -> {last}")
    print("final counters as recorded:")
    for node, data in counters.items():
        print(f"  {node}: late {data.get('late')}, missed {data.get('missed')}, rejected {data.get('rejected')}, "
              f"counters {data.get('counters')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
