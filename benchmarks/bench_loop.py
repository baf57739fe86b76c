"""The closed loop over Zenoh on this machine: the floor, realtime quality, lockstep speed.

    python benchmarks/bench_loop.py [--seconds 60] [--quick] [--only realtime|lockstep]
                                    [--realtime-priority 50]

Floor and loop are scheduled alike: SCHED_FIFO at --realtime-priority where permitted (the
sessions' default, 50), else the normal scheduler with the short slice the nodes then ask for
(see fesloop.nodes.scheduling); the first line says which.

1. Floor: a bare 100-byte Zenoh ping-pong between two processes on loopback (peer mode,
   callbacks handing samples to the main thread through a queue, scheduled as the nodes are).
2. Realtime at 100 Hz and at 500 Hz for --seconds with the recorder on (`fesloop run`):
   tick period deviation p99, late stimulations, state-to-stimulation latency p50/p99.
3. Lockstep: closed-loop ticks per second (three hops a tick: plant -> controller ->
   stimulator -> plant), with the recorder (from the recording's receive times) and without
   it (from the plant's own loop time), and their ratio to the floor's 1.5 round trips per tick;
   and the CPU time per tick of each node process (all its threads, from /proc, over the loop's
   own time span: `node_cpu.py`), against the floor's CPU for 1.5 round trips (both processes).
   On a shared machine the CPU per tick is the figure to compare; ticks/s follows the load.
Prints every figure with its ratio to the floor measured in the same run, and the machine's
load average when it was measured (the machine may be shared).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from node_cpu import NodeCpu, process_cpu_s  # noqa: E402 - the benchmarks folder is no package
from fesloop.nodes.config import DEFAULT_REALTIME_PRIORITY  # noqa: E402
from fesloop.nodes.scheduling import describe, realtime_permitted  # noqa: E402
SUBJECT = REPO / "subjects" / "default.toml"

ECHO = textwrap.dedent("""
    import queue, sys, time, zenoh
    from fesloop.nodes.bus import ZenohSettings, zenoh_config
    from fesloop.nodes.scheduling import schedule_loop
    schedule_loop(int(sys.argv[2]))
    port = int(sys.argv[1])
    inbox = queue.SimpleQueue()
    with zenoh.open(zenoh_config(ZenohSettings(listen=(), connect=(f"tcp/127.0.0.1:{port}",), gossip=False))) as s:
        pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.DROP, express=True,
                                  priority=zenoh.Priority.REAL_TIME)
        sub = s.declare_subscriber("bench/ping", lambda sample: inbox.put(sample.payload.to_bytes()))
        token = s.liveliness().declare_token("bench/@node/echo")
        while True:
            payload = inbox.get()
            if payload == b"stop":
                break
            pub.put(payload)
        token.undeclare(); sub.undeclare(); pub.undeclare()
""")


def ping_pong(realtime_priority: int, count: int = 3000) -> dict:
    import queue

    import numpy as np
    import zenoh

    from fesloop.nodes.bus import ZenohSettings, free_port, zenoh_config
    from fesloop.nodes.scheduling import schedule_loop

    schedule_loop(realtime_priority)  # as the nodes do; this process runs nothing else afterwards
    port = free_port()
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(zenoh_config(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",), gossip=False))) as session:
        sub = session.declare_subscriber("bench/pong", lambda sample: inbox.put(time.perf_counter_ns()))
        pub = session.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.DROP, express=True,
                                        priority=zenoh.Priority.REAL_TIME)
        echo = subprocess.Popen([sys.executable, "-c", ECHO, str(port), str(realtime_priority)])
        try:
            deadline = time.monotonic() + 30
            while not any(r.ok for r in session.liveliness().get("bench/@node/echo", timeout=0.5)):
                if time.monotonic() > deadline:
                    raise RuntimeError("echo process did not come up")
            payload = b"x" * 100
            rtts = []
            cpu_start = None
            for index in range(count + 200):
                if index == 200:  # warm-up done
                    cpu_start = time.process_time() + process_cpu_s(echo.pid)
                sent = time.perf_counter_ns()
                pub.put(payload)
                try:
                    received = inbox.get(timeout=1.0)
                except queue.Empty:
                    continue
                if index >= 200:  # warm-up
                    rtts.append(received - sent)
            cpu_s = time.process_time() + process_cpu_s(echo.pid) - cpu_start
            pub.put(b"stop")
        finally:
            echo.wait(timeout=10)
            sub.undeclare()
            pub.undeclare()
    values = np.array(rtts) / 1e3
    return {"samples": int(values.size), "p50_us": float(np.percentile(values, 50)),
            "p99_us": float(np.percentile(values, 99)), "max_us": float(values.max()),
            "cpu_us": cpu_s / count * 1e6}  # both processes, per round trip


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (5 min {five:.2f})"


def write_config(directory: Path, name: str, mode: str, rate_hz: float, seconds: float, realtime_priority: int,
                 recorder: bool = True) -> Path:
    config = directory / f"{name}.toml"
    config.write_text(textwrap.dedent(f"""
        name = "{name}"
        rate_hz = {rate_hz}
        mode = "{mode}"
        realtime_priority = {realtime_priority}
        duration_s = {seconds}
        model = "{SUBJECT}"
        [plant]
        initial_knee_deg = 5.0
        [controller]
        type = "pid"
        [reference.knee]
        type = "sine"
        min_deg = 5.0
        max_deg = 60.0
        frequency_hz = 0.25
        [recorder]
        enabled = {"true" if recorder else "false"}
        directory = "{directory / 'recordings'}"
    """), encoding="utf-8")
    return config


def plant_loop(launch_result) -> tuple[int, float, float | None]:
    """Ticks, loop seconds and loop start (unix s; None from a plant that does not print it)
    from the plant's last line ("plant: N ticks in S s from unix T, ...")."""
    match = re.search(r"plant: (\d+) ticks in ([0-9.]+) s( from unix ([0-9.]+))?", launch_result.stdout.get("plant", ""))
    if match is None:
        raise RuntimeError(f"no tick count in the plant's output: {launch_result.stdout.get('plant')!r}")
    return int(match.group(1)), float(match.group(2)), None if match.group(4) is None else float(match.group(4))


def lockstep_without_recorder(directory: Path, ticks: int, realtime_priority: int) -> tuple[int, float, dict]:
    """Ticks, plant loop seconds, CPU us per tick per node."""
    from fesloop.nodes.launcher import launch

    config = write_config(directory, "lockstep-norec", "lockstep", 100, ticks / 100, realtime_priority, recorder=False)
    with NodeCpu(os.getpid()) as cpu:  # the launcher runs in this process: the nodes are our children
        ticks, loop_s, start = plant_loop(launch(config, progress=lambda *_: None))
    return ticks, loop_s, {} if start is None else cpu.per_tick_us(start, start + loop_s, ticks - 1)


def session(directory: Path, name: str, mode: str, rate_hz: float, seconds: float,
            realtime_priority: int) -> tuple[dict, NodeCpu]:
    """The summary of a `fesloop run` session, and its nodes' CPU samples."""
    config = write_config(directory, name, mode, rate_hz, seconds, realtime_priority)
    summary_path = directory / f"{name}.json"
    started = time.perf_counter()
    process = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "run", str(config), "--json", str(summary_path)],
                               stdout=subprocess.DEVNULL)
    with NodeCpu(process.pid) as cpu:
        if process.wait(timeout=seconds * 20 + 300) != 0:
            raise RuntimeError(f"fesloop run {config} exited with {process.returncode}")
    summary = json.loads(summary_path.read_text())
    summary["wall_s"] = time.perf_counter() - started
    return summary, cpu


def cpu_line(per_tick: dict, floor_us: float) -> str:
    if not per_tick:
        return "CPU per tick: not measured (the plant did not say when its loop started)"
    total = sum(per_tick.values())
    nodes = ", ".join(f"{name} {us:.0f}" for name, us in per_tick.items())
    return f"CPU per tick: {nodes} = {total:.0f} us ({total / floor_us:.2f}x the floor's {floor_us:.0f} us for 3 hops)"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each realtime session, s")
    parser.add_argument("--quick", action="store_true", help="10 s sessions (a smoke run, not the figures)")
    parser.add_argument("--only", choices=("realtime", "lockstep"), help="after the floor, run only these sessions")
    parser.add_argument("--realtime-priority", type=int, default=DEFAULT_REALTIME_PRIORITY,
                        help="SCHED_FIFO priority of the floor's processes and the loop's nodes; 0: the normal "
                             "scheduler (default: the session default)")
    args = parser.parse_args()
    seconds = 10.0 if args.quick else args.seconds
    priority = args.realtime_priority if realtime_permitted(args.realtime_priority) else 0
    refused = f" (SCHED_FIFO {args.realtime_priority} not permitted)" if args.realtime_priority and not priority else ""
    print(f"scheduling of the floor and the loop: {describe(priority)}{refused}")

    floor = ping_pong(priority)
    print(f"floor: Zenoh ping-pong between two processes, 100 B: p50 {floor['p50_us']:.0f} us, "
          f"p99 {floor['p99_us']:.0f} us, max {floor['max_us']:.0f} us ({floor['samples']} round trips), "
          f"CPU {floor['cpu_us']:.0f} us a round trip (both processes); {load()}")
    one_tick_floor_us = 1.5 * floor["p50_us"]  # three hops = one and a half round trips
    one_tick_cpu_floor_us = 1.5 * floor["cpu_us"]
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as tmp:
        directory = Path(tmp)
        for rate in (100, 500) if args.only != "lockstep" else ():
            result, _ = session(directory, f"realtime{rate}", "realtime", rate, seconds, priority)
            latency = result["latency_us"]
            print(f"realtime {rate} Hz, {seconds:g} s, recorder on: {result['ticks']} ticks, "
                  f"late {result['late']}, missed {result['missed']}; "
                  f"tick period deviation p99 {result['period_deviation_us']['p99']} us "
                  f"(max {result['period_deviation_us']['max']} us); latency state->stimulation "
                  f"p50 {latency['p50']} us ({latency['p50'] / one_tick_floor_us:.2f}x the 3-hop floor), "
                  f"p99 {latency['p99']} us; {load()}")
        if args.only == "realtime":
            return 0
        ticks = 3000 if args.quick else 12000
        floor_rate = 1e6 / one_tick_floor_us
        bare_ticks, bare_s, bare_cpu = lockstep_without_recorder(directory, ticks, priority)
        bare_rate = (bare_ticks - 1) / bare_s
        print(f"lockstep, recorder off: {bare_ticks} ticks in {bare_s:.2f} s (plant loop) = {bare_rate:.0f} ticks/s "
              f"({bare_rate / floor_rate:.2f}x the floor of {floor_rate:.0f} ticks/s at 1.5 round trips a tick); "
              f"{load()}")
        print(f"  {cpu_line(bare_cpu, one_tick_cpu_floor_us)}")
        result, cpu = session(directory, "lockstep", "lockstep", 100, ticks / 100, priority)
        from fesloop.analysis.recording import read_session

        recording = read_session(result["recording"])
        states = recording.topic("joint_state")
        span_s = (states[-1].log_time_ns - states[0].log_time_ns) / 1e9
        rate = (len(states) - 1) / span_s
        print(f"lockstep, recorder on: {len(states)} ticks in {span_s:.2f} s (recorded receive times) = "
              f"{rate:.0f} ticks/s ({rate / floor_rate:.2f}x the floor of {floor_rate:.0f} ticks/s); "
              f"latency p50 {result['latency_us']['p50']} us; {load()}")
        per_tick = cpu.per_tick_us(states[0].log_time_ns / 1e9, states[-1].log_time_ns / 1e9, len(states) - 1)
        print(f"  {cpu_line(per_tick, one_tick_cpu_floor_us)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
