"""The closed loop over Zenoh on this machine: the floor, realtime quality, lockstep speed.

    python benchmarks/bench_loop.py [--seconds 60] [--quick] [--only realtime|lockstep]
                                    [--realtime-priority 50]

Floor and loop are scheduled alike: SCHED_FIFO at --realtime-priority where permitted (the
sessions' default, 50), else the normal scheduler with the short slice the nodes then ask for
(see fesloop.nodes.scheduling); the first line says which.

1. Floors, bare Zenoh rings on loopback (`bare_ring`: each process blocked in a Zenoh FIFO
   channel in its main thread, relaying 200 B express, scheduled as the nodes are): a
   2-process ping-pong (the two-hop round trip) and a 3-process ring (a tick's three hops,
   plant -> controller -> stimulator -> plant, with no work), the ring measured just before
   and just after the lockstep session it is compared with; and the 3-process ring paced at
   100 Hz (every process idle between round trips, as in a realtime session: not one of the
   issue's floors, but what the 100 Hz latency is made of).
2. Realtime at 100, 500 and 1000 Hz for --seconds with the recorder on (`fesloop run`): tick
   period deviation p99, late stimulations (count and share of ticks), state-to-stimulation
   latency p50/p99 and its ratio to the ping-pong's p99, and each node's CPU per tick.
3. Lockstep: closed-loop ticks per second without the recorder (from the plant's own loop
   time) against the ring's round trips per second (both under the normal scheduler, as
   lockstep runs: `SessionConfig.loop_priority`), and with the recorder (from the
   recording's receive times); and the CPU time per tick of each node process (all its
   threads, from /proc, over the loop's own time span: `node_cpu.py`), against the ring's CPU
   a round trip (all three processes). On a shared machine the CPU per tick is the figure to
   compare; ticks/s follows the load, hence the ratios to floors measured in the same run.
   What bounds it, beside: the same 3-process ring with each node's step run in its process
   (`bare_ring(steps_config=...)`: the loop's work without its codec, signatures and node
   runtime), one tick in flight and two (as in lockstep, whose plant steps ahead of its answers
   by the whole ticks within the muscles' delay: 2 at 100 Hz, see fesloop.nodes.steps).
4. What bounds the loop's figures (printed first): each node's step run in this process back to
   back and after its thread slept 0.1, 1 and 10 ms (`idle_penalty`). On this KVM guest the same
   Python work costs up to 5x as much CPU after 1 ms of idle and 2.7-10x after 10 ms (medians
   of 300, eleven runs on 2026-12-18, the machine otherwise idle; e.g. plant 32 -> 84 -> 200 us,
   controller 41 -> 93 -> 190 us, stimulator 12 -> 25 -> 110 us). The guest has no cpuidle
   driver, so /dev/cpu_dma_latency changes nothing (tried); a SCHED_IDLE spinner keeping each
   vCPU busy removed part of it only: the caches are the host's while our vCPU halts. Every node
   of the loop waits between its ticks (the other two nodes' turns in lockstep, 10 ms at
   100 Hz), so its Python work runs at the cold figure, which the bare ring, relaying without
   work, pays only for its recv and put. (Polling the input with sched_yield instead of
   blocking, tried, made lockstep slower: 793 against 1157 ticks/s, three pollers on 2 cores.)
Prints every figure with its ratio to the floor measured in the same run, and the machine's
load average when it was measured (the machine may be shared); the last lines are issue 16's
floors, each figure against its floor, MET or NOT MET.

Floor and loop are measured as from a shell: the floor's SCHED_FIFO is undone before the
sessions start (the launcher, in-process or `fesloop run`, and the recorder inherited it before,
so the recorder ran level with the loop's nodes).

Measured here, realtime only, 60 s sessions, the same script against main's code (before) and
this code (after: nodes built before they take SCHED_FIFO, the recorder receiving one priority
below the loop and writing under the normal scheduler, memory locked (since taken out), the
plant's spin 80 us under SCHED_FIFO), runs interleaved before, after, before, after on 2 shared cores at load
9-18 (other engineers' fits and test suites, some with SCHED_FIFO sessions of their own; a
FIFO-99 probe beside each run overslept by more than 1 ms 137-388 times, by up to 52-100 ms):
500 Hz late 174 and 134 of 30001 before (0.58 %, 0.45 %), 103 after (0.34 %, load 18; the first
after-run, without the spin and writer changes, 277); 1 kHz late 27 % and 32 % before, 21 %
after (the second after-run's 1 kHz session ended with exit 1, not reproduced: a 30 s rerun
finished, 47 % late at load 16); 100 Hz latency p99 4.6-5.0x the ping-pong's p99 in both, 3.5x
once before; but at 100 Hz late 1 and 3 before, 18 and 17 after, and missed 0 and 0 before, 3
and 8 after, with plant stalls of 48 and 80 ms after (6 and 22 ms before). Four 30 s 100 Hz
sessions interleaved right after (before, after, before, after; load 11-14, from a shell): late
8 and 11 before (missed 0 and 1, one 93 ms stall), 3 and 4 after (missed 0): noise. Late
ticks at these loads are mostly the machine's: of the first 27 late ticks of a 25 s 500 Hz
session (41 in all), 24 fell within 20 ms of a 5-16 ms stall of the FIFO-99 probe. Nothing of issue 16's realtime
floors is met at these loads; an idle machine was not to be had.

Measured earlier (2 shared cores, SCHED_FIFO 50, load 11-14 with other engineers' SCHED_FIFO
sessions running: a FIFO-50 probe that only sleeps 1 ms overslept by up to 109 ms meanwhile, so
the late ticks and the maxima are the machine's; read the ratios and the CPU), one run of
60 s sessions: lockstep without the recorder 1687 ticks/s = 0.50x the ring's 3387 round trips/s;
realtime with the recorder: 100 Hz latency p50 650 us, p99 2585 us = 12.2x the ping-pong's p99
of 211 us (against the 3-process ring paced at 100 Hz: p50 1.90x its 342 us); 500 Hz 224 late
of 30000 (0.75 %); 1 kHz 2.75 % late, period deviation p99 206 us. CPU per tick of the three
nodes in lockstep 712 us against the ring's 414 us (plant 242, controller 238, stimulator 232).
What bounds them: the steps' own work on the critical path, which the bare ring does not do
(in-process, CPU per tick: the plant's step 24 us, the controller's 26 us, the stimulator's
18 us), the decode at each hop (2-8 us a message), and Zenoh's own cost per message, which is
most of a node's CPU (in lockstep its rx/tx/acc threads take about 125 us a tick in each node,
as in the relay); at 100 Hz, waking every process from idle: the paced ring's hops alone take
about twice the back-to-back ping-pong.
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

RELAY = textwrap.dedent("""
    import sys, zenoh
    from fesloop.nodes.bus import ZenohSettings, zenoh_config
    from fesloop.nodes.scheduling import schedule_loop
    name, listen, connect, inbound, outbound, priority, role, config_path = sys.argv[1:9]
    work = lambda: None
    if role != "none":  # the node's own step between receive and put, on fixed inputs
        import itertools
        from msgspec.structs import replace
        from fesloop.nodes.config import load_session
        from fesloop.nodes.steps import ControllerStep, PlantStep, StimulatorStep
        config = load_session(config_path)
        state = PlantStep(config).start()
        controller = ControllerStep(config)
        if role == "controller":
            work = lambda: controller.update(state)
        else:
            activation, _ = controller.update(state)
            stimulator, ticks = StimulatorStep(config), itertools.count(1)
            stimulator.activate()
            def work():
                tick = next(ticks)
                stimulator.update(replace(activation, tick=tick), tick * config.period_s)
    schedule_loop(int(priority))
    settings = ZenohSettings(listen=tuple(e for e in listen.split(",") if e), connect=tuple(connect.split(",")),
                             gossip=False)
    with zenoh.open(zenoh_config(settings)) as s:
        pub = s.declare_publisher(outbound, congestion_control=zenoh.CongestionControl.DROP, express=True,
                                  priority=zenoh.Priority.REAL_TIME)
        sub = s.declare_subscriber(inbound, zenoh.handlers.FifoChannel(1024))
        token = s.liveliness().declare_token(f"bench/@node/{name}")
        while True:
            payload = sub.recv().payload.to_bytes()
            if payload != b"stop":
                work()
            pub.put(payload)
            if payload == b"stop":
                break
        token.undeclare(); sub.undeclare(); pub.undeclare()
""")
PAYLOAD = b"x" * 200  # about a joint state's size
WARM_UP = 200


def bare_ring(hops: int, realtime_priority: int, count: int, period_s: float = 0.0,
              steps_config: Path | None = None, in_flight: int = 1) -> dict:
    """The floor: `hops` processes in a ring on loopback (this one and hops - 1 relays), each
    blocked in a Zenoh FIFO channel in its main thread and publishing express to the next, as
    the loop's nodes at their leanest: no decode, no work, no callback thread. Two hops is a
    ping-pong. Round trips follow each other at once, or start every `period_s` (paced, as a
    realtime session's ticks: every process idle in between). With `steps_config` (3 hops),
    each process also runs its node's step (`fesloop.nodes.steps`, on fixed inputs: this one
    the plant's, the relays the controller's and the stimulator's) before it passes the payload
    on: the loop's own work without its codec, signatures and bus runtime; `in_flight` payloads
    circle at once (2: a loop whose plant could step a tick ahead of its answers). Returns the
    round trips' p50/p99/max (us), round trips per second and the CPU per round trip of all the
    processes (us)."""
    import numpy as np
    import zenoh

    from fesloop.nodes.bus import ZenohSettings, free_ports, zenoh_config
    from fesloop.nodes.scheduling import schedule_loop, use_normal_scheduler

    plant = None
    if steps_config is not None:
        from fesloop.nodes.config import load_session
        from fesloop.nodes.steps import PlantStep

        plant = PlantStep(load_session(steps_config))
        plant.start()
    roles = ("plant", "controller", "stimulator") if steps_config is not None else ("none",) * hops
    schedule_loop(realtime_priority)  # as the nodes do; undone at the end (see below)
    ports = free_ports(hops)
    endpoints = [f"tcp/127.0.0.1:{port}" for port in ports]
    with zenoh.open(zenoh_config(ZenohSettings(listen=(endpoints[0],), gossip=False))) as session:
        back = session.declare_subscriber(f"bench/ring/{hops - 1}", zenoh.handlers.FifoChannel(1024))
        pub = session.declare_publisher("bench/ring/0", congestion_control=zenoh.CongestionControl.DROP,
                                        express=True, priority=zenoh.Priority.REAL_TIME)
        relays = [subprocess.Popen([sys.executable, "-c", RELAY, f"relay{index}", endpoints[index],
                                    ",".join(endpoints[:index]), f"bench/ring/{index - 1}", f"bench/ring/{index}",
                                    str(realtime_priority), roles[index], str(steps_config or "")])
                      for index in range(1, hops)]  # a full mesh
        try:
            deadline = time.monotonic() + 60
            for index in range(1, hops):
                while not any(r.ok for r in session.liveliness().get(f"bench/@node/relay{index}", timeout=0.5)):
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"relay {index} did not come up")
            for _ in range(WARM_UP):  # until every declaration has reached every publisher
                pub.put(PAYLOAD)
                waited = time.monotonic() + 1.0
                while back.try_recv() is None and time.monotonic() < waited:
                    time.sleep(0.0002)
            while back.try_recv() is not None:
                pass
            rtts = []
            cpu_start = time.process_time() + sum(process_cpu_s(r.pid) for r in relays)
            started = time.perf_counter_ns()
            next_start = time.monotonic()
            for _ in range(in_flight - 1):
                pub.put(PAYLOAD)
            for _ in range(count):
                if period_s:
                    next_start += period_s
                    time.sleep(max(0.0, next_start - time.monotonic()))
                sent = time.perf_counter_ns()
                if plant is not None:
                    plant.update(None)
                pub.put(PAYLOAD)
                back.recv()
                rtts.append(time.perf_counter_ns() - sent)
            for _ in range(in_flight - 1):
                back.recv()
            wall_s = (time.perf_counter_ns() - started) / 1e9
            cpu_s = time.process_time() + sum(process_cpu_s(r.pid) for r in relays) - cpu_start
            pub.put(b"stop")
        finally:
            for relay in relays:
                try:
                    relay.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    relay.kill()
            back.undeclare()
            pub.undeclare()
    # this process also launches the sessions (in-process, or `fesloop run` as a child): they
    # must not inherit SCHED_FIFO, which a launcher and a recorder started from a shell never have
    use_normal_scheduler()
    values = np.array(rtts) / 1e3
    return {"samples": int(values.size), "p50_us": float(np.percentile(values, 50)),
            "p99_us": float(np.percentile(values, 99)), "max_us": float(values.max()),
            "rate": count / wall_s, "cpu_us": cpu_s / count * 1e6}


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


def cpu_line(per_tick: dict, floor_us: float, floor_name: str = "the bare ring") -> str:
    if not per_tick:
        return "CPU per tick: not measured (the plant did not say when its loop started)"
    total = sum(per_tick.values())
    nodes = ", ".join(f"{name} {us:.0f}" for name, us in per_tick.items())
    return f"CPU per tick: {nodes} = {total:.0f} us ({total / floor_us:.2f}x {floor_name}'s {floor_us:.0f} us)"


def realtime_cpu(cpu: NodeCpu, summary: dict) -> dict:
    """CPU us per tick of each node over a session's loop: from the first to the last joint
    state recorded (their receive times), start-up and shutdown left out."""
    from fesloop.analysis.recording import read_session

    states = read_session(summary["recording"]).topic("joint_state")
    if len(states) < 2:
        return {}
    return cpu.per_tick_us(states[0].log_time_ns / 1e9, states[-1].log_time_ns / 1e9, len(states) - 1)


# back to back; a short wait; a node's wait in lockstep (the other two nodes' turns) or a 1 kHz
# tick; a 100 Hz tick
IDLE_BEFORE_S = (0.0, 0.0001, 0.001, 0.01)


def idle_penalty(directory: Path, repeats: int = 300) -> dict:
    """The CPU (thread time, us, median) of one pass of each node's step in this process, run
    back to back and after its thread has slept for each of `IDLE_BEFORE_S`: what the same
    Python work costs a node that waits between ticks, as every node of the loop does. A bare
    ring relays without such work, so it pays this only for its recv and put."""
    import itertools
    import statistics

    from msgspec.structs import replace

    from fesloop.nodes.config import load_session
    from fesloop.nodes.steps import ControllerStep, PlantStep, StimulatorStep

    config = load_session(write_config(directory, "idle", "lockstep", 100, repeats * 2 / 100, 0, recorder=False))
    plant, controller, stimulator = PlantStep(config), ControllerStep(config), StimulatorStep(config)
    state = plant.start()
    activation, _ = controller.update(state)
    stimulator.activate()  # armed: the activations reach the channels, as in a session
    ticks = itertools.count(1)

    def stimulator_pass():  # its commands and its clock move on, as in a session
        tick = next(ticks)
        stimulator.update(replace(activation, tick=tick), tick * config.period_s)

    passes = {"plant": lambda: plant.update(None), "controller": lambda: controller.update(state),
              "stimulator": stimulator_pass}
    figures: dict = {}
    for name, one_pass in passes.items():
        for _ in range(repeats // 5):  # warm: the first passes load what later ones find ready
            one_pass()
        for idle_s in IDLE_BEFORE_S:
            costs = []
            for _ in range(repeats):
                if idle_s:
                    time.sleep(idle_s)
                started = time.thread_time_ns()
                one_pass()
                costs.append((time.thread_time_ns() - started) / 1e3)
            figures[name, idle_s] = statistics.median(costs)
    return figures


def print_idle_penalty(figures: dict) -> None:
    print("what bounds the loop: a step's CPU after its thread was idle (median of 300, us; ratio to back to back):")
    for name in dict.fromkeys(name for name, _ in figures):
        hot = figures[name, 0.0]
        cells = ", ".join(f"after {idle_s * 1e3:g} ms {figures[name, idle_s]:.0f} ({figures[name, idle_s] / hot:.1f}x)"
                          for idle_s in IDLE_BEFORE_S[1:])
        print(f"  {name}: back to back {hot:.0f}; {cells}")


def print_floors(floors: list) -> None:
    """Every floor of issue 16 measured in this run: figure, floor, met or not, in one block."""
    print(f"floors ({load()}):")
    for name, figure, relation, floor, detail in floors:
        met = figure >= floor if relation == ">=" else figure <= floor
        print(f"  {name}: {figure:.3g} (floor {relation} {floor:g}) {'MET' if met else 'NOT MET'}"
              f"{'  [' + detail + ']' if detail else ''}")


def add_priority_argument(parser: argparse.ArgumentParser, whose: str) -> None:
    parser.add_argument("--realtime-priority", type=int, default=DEFAULT_REALTIME_PRIORITY,
                        help=f"SCHED_FIFO priority of {whose}; 0: the normal scheduler (default: the session "
                             "default)")


def granted_priority(args: argparse.Namespace) -> tuple[int, str]:
    """The SCHED_FIFO priority this process may give (0: none) and what that means, for people."""
    priority = args.realtime_priority if realtime_permitted(args.realtime_priority) else 0
    refused = f" (SCHED_FIFO {args.realtime_priority} not permitted)" if args.realtime_priority and not priority else ""
    return priority, f"{describe(priority)}{refused}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each realtime session, s")
    parser.add_argument("--quick", action="store_true", help="10 s sessions (a smoke run, not the figures)")
    parser.add_argument("--only", choices=("realtime", "lockstep"), help="after the floor, run only these sessions")
    add_priority_argument(parser, "the floor's processes and the loop's nodes")
    args = parser.parse_args()
    seconds = 10.0 if args.quick else args.seconds
    priority, scheduling = granted_priority(args)
    print(f"scheduling of the floor and the loop: {scheduling}")

    ring_count = 3000 if args.quick else 12000

    def ring_line(name: str, floor: dict) -> str:
        return (f"{name}: p50 {floor['p50_us']:.0f} us, p99 {floor['p99_us']:.0f} us, max {floor['max_us']:.0f} us "
                f"a round trip = {floor['rate']:.0f} round trips/s ({floor['samples']}), CPU {floor['cpu_us']:.0f} us "
                f"a round trip (all processes); {load()}")

    floors: list = []
    with tempfile.TemporaryDirectory(prefix="bench-loop-idle-") as tmp:
        print_idle_penalty(idle_penalty(Path(tmp)))
    pong = bare_ring(2, priority, 3000)
    print(ring_line("floor, bare 2-process ping-pong", pong))
    # what a 100 Hz tick's three hops cost when every process sleeps between ticks, as in a
    # realtime session: waking Zenoh's threads and ours from idle, which the back-to-back floor
    # never does (not the floor: what bounds the latency, side by side)
    paced = bare_ring(3, priority, 500 if args.quick else 2000, period_s=0.01) if args.only != "lockstep" else None
    if paced is not None:
        print(ring_line("bare 3-process ring paced at 100 Hz (a realtime tick's hops, from idle)", paced))
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as tmp:
        directory = Path(tmp)
        for rate in (100, 500, 1000) if args.only != "lockstep" else ():
            result, cpu = session(directory, f"realtime{rate}", "realtime", rate, seconds, priority)
            latency = result["latency_us"]
            late_percent = 100.0 * result["late"] / max(1, result["ticks"])
            deviation_p99 = result["period_deviation_us"]["p99"]
            print(f"realtime {rate} Hz, {seconds:g} s, recorder on: {result['ticks']} ticks, "
                  f"late {result['late']} ({late_percent:.3f} %), missed {result['missed']}; "
                  f"tick period deviation p99 {deviation_p99} us "
                  f"(max {result['period_deviation_us']['max']} us); latency state->stimulation (3 hops) "
                  f"p50 {latency['p50']} us, p99 {latency['p99']} us ({latency['p99'] / pong['p99_us']:.2f}x the "
                  f"ping-pong's p99 of {pong['p99_us']:.0f} us); {load()}")
            print(f"  {cpu_line(realtime_cpu(cpu, result), pong['cpu_us'] * 1.5, 'the ping-pong x 1.5 (3 hops)')}")
            if rate == 100:
                floors.append(("100 Hz latency p99 / ping-pong p99", latency["p99"] / pong["p99_us"], "<=", 2.0,
                               f"{latency['p99']} us / {pong['p99_us']:.0f} us; / the paced 3-ring's p99 "
                               f"{paced['p99_us']:.0f} us: {latency['p99'] / paced['p99_us']:.2f}x, p50 "
                               f"{latency['p50']} / {paced['p50_us']:.0f} us: {latency['p50'] / paced['p50_us']:.2f}x"))
            elif rate == 500:
                floors.append(("500 Hz late ticks", result["late"], "<=", 0, f"of {result['ticks']}"))
            else:
                floors.append(("1 kHz late share %", late_percent, "<=", 0.1, f"{result['late']} of {result['ticks']}"))
                floors.append(("1 kHz period deviation p99 us", deviation_p99, "<=", 200, ""))
        if args.only == "realtime":
            print_floors(floors)
            return 0
        ticks = 3000 if args.quick else 12000
        # the ring just before and just after the session it is the floor of: the load moves.
        # Scheduled as lockstep's nodes are: normal (SessionConfig.loop_priority)
        before = bare_ring(3, 0, ring_count)
        bare_ticks, bare_s, bare_cpu = lockstep_without_recorder(directory, ticks, priority)
        after = bare_ring(3, 0, ring_count)
        print(ring_line("floor, bare 3-process ring before", before))
        print(ring_line("floor, bare 3-process ring after", after))
        ring_rate = (before["rate"] + after["rate"]) / 2
        ring_cpu_us = (before["cpu_us"] + after["cpu_us"]) / 2
        bare_rate = (bare_ticks - 1) / bare_s
        print(f"lockstep, recorder off: {bare_ticks} ticks in {bare_s:.2f} s (plant loop) = {bare_rate:.0f} ticks/s "
              f"= {bare_rate / ring_rate:.2f}x the bare 3-process ring's {ring_rate:.0f} round trips/s around it; "
              f"{load()}")
        print(f"  {cpu_line(bare_cpu, ring_cpu_us)}")
        # what bounds it: the same ring with each node's step in it, one tick and two in flight
        steps_config = write_config(directory, "ring-steps", "lockstep", 100, 10.0, priority, recorder=False)
        with_steps = bare_ring(3, 0, ring_count, steps_config=steps_config)
        two_in_flight = bare_ring(3, 0, ring_count, steps_config=steps_config, in_flight=2)
        print(ring_line("what bounds lockstep: the 3-process ring with each node's step in it (no codec, "
                        "signatures or node runtime)", with_steps) + f"; {with_steps['rate'] / ring_rate:.2f}x the ring")
        print(ring_line("  the same, two ticks in flight (a plant ahead of its answers)", two_in_flight)
              + f"; {two_in_flight['rate'] / ring_rate:.2f}x the ring")
        floors.insert(0, ("lockstep ticks/s / bare ring", bare_rate / ring_rate, ">=", 0.8,
                          f"{bare_rate:.0f} / {ring_rate:.0f}; the ring with the steps' work "
                          f"{with_steps['rate'] / ring_rate:.2f}x, two ticks in flight "
                          f"{two_in_flight['rate'] / ring_rate:.2f}x"))
        result, cpu = session(directory, "lockstep", "lockstep", 100, ticks / 100, priority)
        from fesloop.analysis.recording import read_session

        recording = read_session(result["recording"])
        states = recording.topic("joint_state")
        span_s = (states[-1].log_time_ns - states[0].log_time_ns) / 1e9
        rate = (len(states) - 1) / span_s
        print(f"lockstep, recorder on: {len(states)} ticks in {span_s:.2f} s (recorded receive times) = "
              f"{rate:.0f} ticks/s ({rate / ring_rate:.2f}x the ring); latency p50 {result['latency_us']['p50']} us; "
              f"{load()}")
        per_tick = cpu.per_tick_us(states[0].log_time_ns / 1e9, states[-1].log_time_ns / 1e9, len(states) - 1)
        print(f"  {cpu_line(per_tick, ring_cpu_us)}")
    print_floors(floors)
    return 0


if __name__ == "__main__":
    sys.exit(main())
