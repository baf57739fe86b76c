"""100 Hz realtime with and without two other processes burning both cores (issue 12, "Load").

    python benchmarks/bench_load.py [--seconds 30] [--rate 100] [--pairs 1] [--realtime-priority 50]

One run, side by side: a realtime session (`fesloop run`, recorder on) on the machine as it
is, then the same session while two burner processes spin on both cores (busy loops at the
normal scheduler, nice 0, that stop by themselves when the session's time is up, and are
killed at the end if they did not), alternating `--pairs` times. Prints, for each session,
late ticks (count and share), missed ticks, state-to-stimulation latency p50/p99/max, tick
period deviation p99 and each node's CPU per tick; then the loaded sessions' figures as ratios
to the unloaded ones. The nodes ask for SCHED_FIFO (--realtime-priority, the session default)
where permitted and fall back to the normal scheduler with short waits: the first line says
which; with 0 the burners compete with the nodes on equal terms.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loop import add_priority_argument, granted_priority, load, realtime_cpu, session  # noqa: E402

BURNERS = 2  # the machine's two cores
BURN = "import time, sys\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end:\n    pass\n"


def burners(seconds: float) -> list[subprocess.Popen]:
    """Processes that each keep one CPU busy for `seconds`, then exit by themselves."""
    return [subprocess.Popen([sys.executable, "-c", BURN, str(seconds)]) for _ in range(BURNERS)]


def stop(processes: list[subprocess.Popen]) -> None:
    for process in processes:
        if process.poll() is None:
            process.kill()
        process.wait()


def figures(result: dict) -> dict:
    ticks = max(1, result["ticks"])
    return {"late": result["late"], "late_percent": 100.0 * result["late"] / ticks, "missed": result["missed"],
            "ticks": result["ticks"], "latency_p50_us": result["latency_us"]["p50"],
            "latency_p99_us": result["latency_us"]["p99"], "latency_max_us": result["latency_us"]["max"],
            "deviation_p99_us": result["period_deviation_us"]["p99"]}


def line(name: str, f: dict, cpu: dict) -> str:
    nodes = ", ".join(f"{node} {us:.0f}" for node, us in cpu.items()) or "not measured"
    return (f"{name}: {f['ticks']} ticks, late {f['late']} ({f['late_percent']:.3f} %), missed {f['missed']}; "
            f"latency p50 {f['latency_p50_us']} us, p99 {f['latency_p99_us']} us, max {f['latency_max_us']} us; "
            f"period deviation p99 {f['deviation_p99_us']} us; CPU us per tick: {nodes}; {load()}")


def mean(runs: list[dict], key: str) -> float | None:
    values = [run[key] for run in runs]
    return None if not values or any(v is None for v in values) else sum(values) / len(values)


def ratio(loaded: float, quiet: float) -> str:
    return f"{loaded / quiet:.2f}x" if quiet else ("1.00x" if loaded == quiet else "inf (from 0)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="length of each session, s")
    parser.add_argument("--rate", type=float, default=100.0, help="the sessions' rate, Hz")
    parser.add_argument("--pairs", type=int, default=1, help="quiet/loaded pairs, alternating")
    add_priority_argument(parser, "the nodes")
    args = parser.parse_args()
    priority, scheduling = granted_priority(args)
    print(f"scheduling of the nodes: {scheduling}; burners: {BURNERS} busy loops at nice "
          f"{os.getpriority(os.PRIO_PROCESS, 0)}, normal scheduler")
    quiet_runs, loaded_runs = [], []
    with tempfile.TemporaryDirectory(prefix="bench-load-") as tmp:
        directory = Path(tmp)
        for pair in range(args.pairs):
            result, cpu = session(directory, f"quiet{pair}", "realtime", args.rate, args.seconds, priority)
            quiet_runs.append(figures(result))
            print(line(f"{args.rate:g} Hz without load", quiet_runs[-1], realtime_cpu(cpu, result)))
            # the session's start-up (imports, Zenoh, the peers) is loaded too: the burners outlast it
            burning = burners(args.seconds + 60)
            try:
                result, cpu = session(directory, f"loaded{pair}", "realtime", args.rate, args.seconds, priority)
            finally:
                stop(burning)
            loaded_runs.append(figures(result))
            print(line(f"{args.rate:g} Hz with {BURNERS} burners", loaded_runs[-1], realtime_cpu(cpu, result)))
    print(f"loaded / quiet (mean of {args.pairs} pair{'s' if args.pairs > 1 else ''}):")
    for key in ("late", "missed", "latency_p50_us", "latency_p99_us", "latency_max_us", "deviation_p99_us"):
        quiet, loaded = mean(quiet_runs, key), mean(loaded_runs, key)
        if quiet is None or loaded is None:
            print(f"  {key}: n/a")
        else:
            print(f"  {key}: quiet {quiet:g}, loaded {loaded:g} = {ratio(loaded, quiet)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
