"""Does a live viewer slow the loop? Realtime sessions with and without `--live` and a client.

    python benchmarks/bench_viewer.py [--seconds 15] [--rate 500] [--rounds 2]

Each round runs the same realtime session twice, without the viewer and with it (`fesloop run
--live`) and a Foxglove WebSocket client subscribed to every channel (tests/foxglove_client.py,
in a thread of this process, as the Foxglove app would be), the order alternating between
rounds so that a drift in the machine's load does not favour one side. Per session: late ticks
(count and share), state-to-stimulation latency p50/p99 and the tick period's deviation p99
(the plant's own figures), the CPU time per tick of each node over the plant's loop (from
/proc, node_cpu.py: on a shared machine the steadier figure), and with the viewer its CPU time
while serving (its own report) and the messages the client received. Prints each figure with the ratio with/without over the same rounds, and
the machine's load average (the machine may be shared: read the ratios).

Measured here (2 cores shared with other helpers' sessions, load 13-17, SCHED_FIFO 50, 500 Hz,
15 s, 3 rounds): late ticks with / without the viewer 66 / 59 = 1.12x (0.89 % vs 0.79 % of
ticks), latency p50 0.90x, p99 1.08x, period deviation p99 1.38x; CPU per tick of the loop's
nodes with / without: plant 0.95x, controller 0.87x, stimulator 0.86x (no cost seen); the
viewer 137 us a tick (7 % of a core) while a client watches every topic. Earlier runs of the
same code gave late 1.33x (2 rounds), 1.50x and 2.44x: at this load, one stall of a few ms in a
session moves its late count by tens, so read several runs.
"""

from __future__ import annotations

import argparse
import os
import queue
import re
import sys
import tempfile
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loop import plant_loop  # noqa: E402 - the benchmarks folder is no package
from node_cpu import NodeCpu  # noqa: E402
from foxglove_client import new_seen, watch  # noqa: E402 - the tests' client, as the app connects
from session_configs import write_config  # noqa: E402


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (5 min {five:.2f})"


def session(config: Path, live: bool) -> dict:
    """Run the session in this process (the launcher needs the main thread); with `live`, a
    client thread watches it. Returns its figures."""
    from fesloop.analysis.recording import read_session
    from fesloop.analysis.summary import session_summary
    from fesloop.nodes.launcher import launch

    urls: queue.Queue = queue.Queue()
    seen = new_seen()
    client = threading.Thread(target=watch, args=(urls, seen), daemon=True) if live else None
    if client is not None:
        client.start()

    def progress(line):
        if line.startswith("live: "):
            urls.put(line.removeprefix("live: "))

    with NodeCpu(os.getpid()) as cpu:  # the launcher runs in this process: the nodes are our children
        result = launch(config, progress=progress, live=live)
    ticks, loop_s, start = plant_loop(result)
    summary = session_summary(read_session(result.recording))
    figures = {"ticks": summary["ticks"], "late": summary["late"], "missed": summary["missed"],
               "latency_p50_us": summary["latency_us"]["p50"], "latency_p99_us": summary["latency_us"]["p99"],
               "period_deviation_p99_us": summary["period_deviation_us"]["p99"], "load": load(),
               "cpu_us_per_tick": {} if start is None else cpu.per_tick_us(start, start + loop_s, ticks - 1)}
    if client is not None:
        client.join(timeout=30)
        if "error" in seen:
            raise RuntimeError(f"the client failed: {seen['error']}")
        match = re.search(r"viewer: (\d+) messages forwarded, (\d+) frames .*?([0-9.]+) s CPU serving",
                          result.stdout.get("viewer", ""))
        figures.update({"received": sum(map(len, seen["messages"].values())),
                        "viewer_cpu_s": float(match.group(3)) if match else None,
                        "frames_drawn": int(match.group(2)) if match else None})
    return figures


def mean(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--rate", type=float, default=500.0, help="joint-state rate, Hz")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    runs = {False: [], True: []}
    with tempfile.TemporaryDirectory(prefix="bench-viewer-") as directory:
        config = write_config(Path(directory), "bench-viewer", mode="realtime", rate_hz=args.rate,
                              duration_s=args.seconds)
        for round_index in range(args.rounds):
            for live in ((False, True) if round_index % 2 == 0 else (True, False)):
                figures = session(config, live)
                runs[live].append(figures)
                side = "with viewer   " if live else "without viewer"
                extra = (f", client got {figures['received']} messages, viewer CPU {figures['viewer_cpu_s']} s"
                         if live else "")
                print(f"round {round_index + 1} {side}: {figures['ticks']} ticks, late {figures['late']}, "
                      f"missed {figures['missed']}, latency p50 {figures['latency_p50_us']} us p99 "
                      f"{figures['latency_p99_us']} us, period deviation p99 {figures['period_deviation_p99_us']} us"
                      f"{extra} ({figures['load']})", flush=True)
    print(f"\n{args.rounds} rounds, realtime {args.rate:g} Hz for {args.seconds:g} s, mean with / without viewer:")
    for key in ("late", "missed", "latency_p50_us", "latency_p99_us", "period_deviation_p99_us"):
        with_, without = mean(r[key] for r in runs[True]), mean(r[key] for r in runs[False])
        ratio = "n/a" if not without else f"{with_ / without:.2f}x"
        share = ""
        if key in ("late", "missed"):
            ticks = mean(r["ticks"] for r in runs[True] + runs[False])
            share = f" ({100 * with_ / ticks:.3f} % vs {100 * without / ticks:.3f} % of ticks)"
        print(f"  {key}: {with_:.1f} / {without:.1f} = {ratio}{share}")
    for node in ("plant", "controller", "stimulator", "recorder", "viewer"):
        with_ = mean(r["cpu_us_per_tick"].get(node) for r in runs[True])
        without = mean(r["cpu_us_per_tick"].get(node) for r in runs[False])
        if with_ is not None:
            ratio = f" = {with_ / without:.2f}x" if without else ""
            print(f"  CPU per tick, {node}: {with_:.1f} / {'-' if without is None else f'{without:.1f}'} us{ratio}")
    cpu = mean(r["viewer_cpu_s"] for r in runs[True])
    if cpu is not None:
        print(f"  viewer CPU while serving: {cpu:.2f} s per session of {args.seconds:g} s = "
              f"{100 * cpu / args.seconds:.1f} % of a core; the client received {mean(r['received'] for r in runs[True]):.0f} messages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
