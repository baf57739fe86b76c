"""What a secured session (mutual TLS, user-password authentication, access control) costs the loop.

    python benchmarks/bench_secure.py [--ticks 3000] [--rounds 2] [--seconds 10]

The same sessions plain (tcp/) and secured (the access control derived from the nodes' ports,
throw-away keys), interleaved round by round on the same machine:

1. Lockstep without the recorder, --ticks ticks: closed-loop ticks/s (the plant's own loop time)
   and the CPU time per tick of each node (`node_cpu.py`), the figure to compare on a shared
   machine; the secured session's as a ratio to the plain one's of the same round.
2. Realtime at 100 Hz for --seconds with the recorder: late ticks, state-to-stimulation latency
   p50/p99, secured against plain.

Measured here (2 shared cores, SCHED_FIFO 50, load 7-13 from other work: read the ratios), one
run of two rounds: lockstep 3000 ticks, secured 1.00x and 0.94x the plain ticks/s (1577 and 1730),
CPU per tick 1.05x and 1.07x (837 against 800 us, 826 against 773; the stimulator 1.06-1.10x,
the plant and controller 1.04-1.07x): TLS and the ACL's checks cost about 50 us of CPU a tick
over four nodes. Realtime 100 Hz 10 s: latency p50 945 against 843 us (1.12x) and 850 against 846
us (1.00x); late 28 against 0 and 10 against 8, p99 52 ms against 1.4 ms and 3.2 ms against
7.4 ms: the tails follow the machine's load, not the security.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loop import load, plant_loop, write_config  # noqa: E402 - the benchmarks folder is no package
from node_cpu import NodeCpu  # noqa: E402
from fesloop.nodes.credentials import make_keys  # noqa: E402
from fesloop.nodes.scheduling import realtime_permitted  # noqa: E402

def secured(config: Path, keys: Path) -> Path:
    """`config` as a secured session: the same file with a [zenoh] table that secures it."""
    path = config.with_name(f"{config.stem}-secure.toml")
    path.write_text(config.read_text() + f'\n[zenoh]\nsecure = true\nkeys = "{keys}"\n', encoding="utf-8")
    return path


def lockstep(config: Path) -> tuple[float, dict]:
    """Ticks/s and CPU us per tick per node of a lockstep session without the recorder."""
    from fesloop.nodes.launcher import launch

    with NodeCpu(os.getpid()) as cpu:  # the launcher runs in this process: the nodes are our children
        ticks, loop_s, start = plant_loop(launch(config, progress=lambda *_: None))
    return ticks / loop_s, {} if start is None else cpu.per_tick_us(start, start + loop_s, ticks - 1)


def realtime(config: Path) -> dict:
    summary_path = config.with_suffix(".json")
    subprocess.run([sys.executable, "-m", "fesloop.cli", "run", str(config), "--json", str(summary_path)],
                   stdout=subprocess.DEVNULL, check=True)
    return json.loads(summary_path.read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000, help="ticks of each lockstep session")
    parser.add_argument("--rounds", type=int, default=2, help="plain/secured pairs of each kind")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each realtime session, s")
    args = parser.parse_args()
    priority = 50 if realtime_permitted(50) else 0
    with tempfile.TemporaryDirectory(prefix="bench-secure-") as tmp:
        directory = Path(tmp)
        keys = directory / "keys"
        make_keys(keys)
        plain = write_config(directory, "lockstep", "lockstep", 100, args.ticks / 100, priority, recorder=False)
        kinds = {"plain": plain, "secured": secured(plain, keys)}
        for round_ in range(args.rounds):
            figures = {kind: lockstep(config) for kind, config in kinds.items()}
            (plain_rate, plain_cpu), (secure_rate, secure_cpu) = figures["plain"], figures["secured"]
            print(f"lockstep round {round_ + 1}: plain {plain_rate:.0f} ticks/s, CPU {sum(plain_cpu.values()):.0f} us "
                  f"a tick; secured {secure_rate:.0f} ticks/s = {secure_rate / plain_rate:.2f}x, CPU "
                  f"{sum(secure_cpu.values()):.0f} us a tick = {sum(secure_cpu.values()) / sum(plain_cpu.values()):.2f}x "
                  f"({', '.join(f'{n} {secure_cpu[n] / plain_cpu[n]:.2f}x' for n in plain_cpu if n in secure_cpu)}); "
                  f"{load()}")
        plain = write_config(directory, "realtime", "realtime", 100, args.seconds, priority)
        kinds = {"plain": plain, "secured": secured(plain, keys)}
        for round_ in range(args.rounds):
            figures = {kind: realtime(config) for kind, config in kinds.items()}
            line = "; ".join(f"{kind} {s['ticks']} ticks, late {s['late']}, missed {s['missed']}, latency p50 "
                             f"{s['latency_us']['p50']} us p99 {s['latency_us']['p99']} us"
                             for kind, s in figures.items())
            ratio = figures["secured"]["latency_us"]["p50"] / figures["plain"]["latency_us"]["p50"]
            print(f"realtime 100 Hz round {round_ + 1}: {line}; secured p50 = {ratio:.2f}x plain; {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
