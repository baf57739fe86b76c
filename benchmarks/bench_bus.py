"""NodeBus ping-pong between two processes: the inbox (callback subscriber) against `waits_on`.

    python benchmarks/bench_bus.py [--round-trips 3000] [--repeats 3]

Each side is a `NodeBus` that echoes (or sends) 100 B on loopback, as the nodes of the loop
do. Baseline: ``subscribes`` (Zenoh's receive thread -> zenoh-python's callback thread -> our
inbox -> the loop). Against it: ``waits_on`` (the loop blocks in Zenoh's FIFO channel itself).
Prints, per variant and interleaved, CPU per round trip of both processes (utime + stime from
/proc, all threads) and wall time per round trip, then the ratios; and the load average, since
the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from node_cpu import process_cpu_s  # noqa: E402 - the benchmarks folder is no package

WAKE_PERIOD_S = 0.005
ECHO = textwrap.dedent("""
    import sys
    from fesloop.nodes.bus import NodeBus, ZenohSettings
    port, variant = sys.argv[1], sys.argv[2]
    reading = {"waits_on": "ping", "wake_period_s": %r} if variant == "waits_on" else {"subscribes": ("ping",)}
    settings = ZenohSettings(listen=(), connect=(f"tcp/127.0.0.1:{port}",), gossip=False)
    with NodeBus("echo", settings, namespace="bench", publishes=("pong",), control_topics=("pong",),
                 **reading) as bus:
        while True:
            got = bus.receive(%r)
            if got is None:
                continue
            if got.payload == b"stop":
                break
            bus.put("pong", got.payload)
""" % (WAKE_PERIOD_S, WAKE_PERIOD_S))


def ping_pong(variant: str, round_trips: int) -> tuple[float, float]:
    """(CPU us, wall us) per round trip."""
    from fesloop.nodes.bus import NodeBus, ZenohSettings, free_port

    port = free_port()
    reading = {"waits_on": "pong", "wake_period_s": WAKE_PERIOD_S} if variant == "waits_on" else {"subscribes": ("pong",)}
    with NodeBus("ping", ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",), gossip=False), namespace="bench",
                 publishes=("ping",), control_topics=("ping",), **reading) as bus:
        echo = subprocess.Popen([sys.executable, "-c", ECHO, str(port), variant])
        try:
            if bus.wait_for_nodes(["echo"], 30):
                raise RuntimeError("echo process did not come up")
            payload = b"x" * 100
            for _ in range(200):  # warm-up
                bus.put("ping", payload)
                bus.receive(1.0)
            cpu_start, wall_start = time.process_time() + process_cpu_s(echo.pid), time.perf_counter()
            for _ in range(round_trips):
                bus.put("ping", payload)
                while bus.receive(1.0) is None:
                    pass
            cpu_s = time.process_time() + process_cpu_s(echo.pid) - cpu_start
            wall_s = time.perf_counter() - wall_start
        finally:
            bus.put("ping", b"stop")
            echo.wait(timeout=10)
    return cpu_s / round_trips * 1e6, wall_s / round_trips * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--round-trips", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    results: dict[str, list[tuple[float, float]]] = {"subscribes": [], "waits_on": []}
    for _ in range(args.repeats):
        for variant, rows in results.items():
            rows.append(ping_pong(variant, args.round_trips))
            cpu, wall = rows[-1]
            print(f"{variant:10s}: CPU {cpu:.0f} us a round trip (both processes), wall {wall:.0f} us; "
                  f"load {os.getloadavg()[0]:.2f}", flush=True)
    base_cpu = statistics.median(c for c, _ in results["subscribes"])
    base_wall = statistics.median(w for _, w in results["subscribes"])
    cpu = statistics.median(c for c, _ in results["waits_on"])
    wall = statistics.median(w for _, w in results["waits_on"])
    print(f"waits_on against subscribes (medians): CPU {cpu:.0f} / {base_cpu:.0f} us = {cpu / base_cpu:.2f}x, "
          f"wall {wall:.0f} / {base_wall:.0f} us = {wall / base_wall:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
