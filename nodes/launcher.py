"""``fesloop run CONFIG``: start a session's nodes as processes on loopback Zenoh and stop them.

The launcher checks the whole config first (nothing starts on a bad file), opens the hub
session (peer mode, multicast scouting off, listening on a free loopback port), starts the
recorder, stimulator, controller host and plant as separate processes that connect to it,
waits until each has declared its liveliness token, lets the plant run ``duration_s`` (the
plant owns the clock and ends the session), then stops the others in an order that loses
nothing: controller, stimulator (it drives every channel to zero on the way out), recorder
last. SIGINT/SIGTERM to the launcher stops the plant early and takes the same path, so the
recording is always finished and the summary always printed.

While the session runs, the launcher reads the plant's 1 Hz diagnostics and prints a progress
line at the first one (the loop is ticking) and then every `PROGRESS_PERIOD_S`.

A lost node: the launcher watches each node's process and its liveliness token (`_Watch`). A
node whose process ended (killed, crashed) or whose token went away while its process lives on
(frozen, or cut off: Zenoh drops a silent peer after `LEASE_MS`) is named with the reason, and
the session is ended safely: a node that stopped answering is killed (it cannot stop cleanly,
and resumed it would act on stale messages), then stimulation goes to zero first (the
controller is stopped, then the stimulator, which publishes zero on its way out), then the
plant and the recorder; `fesloop run` then exits 1. In realtime, with ``rejoin_s`` > 0, a lost
controller, stimulator or recorder may instead be restarted by hand within that time, with the
command the launcher prints (the endpoints it was started with: the nodes it had reached redial
it); the session goes on when its token is back. The plant owns the session's clock: its loss
always ends the session.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from fesloop.msgs import DecodeError, Diagnostics, decode
from fesloop.nodes.bus import LEASE_MS, NodeBus, ZenohSettings, free_ports
from fesloop.nodes.config import SessionConfig, load_session
from fesloop.nodes.endpoints import endpoint_arguments
from fesloop.nodes.node import START_ORDER
from fesloop.nodes.scheduling import realtime_permitted

__all__ = ["Launch", "launch", "say"]

STOP_TIMEOUT_S = 15.0
PROGRESS_PERIOD_S = 10.0
# A token gone while the process runs: a node stopping normally exits within this; one that is
# still there after it stopped answering (a stopped process, state T, is known at once)
SILENT_GRACE_S = LEASE_MS / 1e3
SAFE_STOP_ORDER = ("controller", "stimulator", "plant", "recorder")  # stimulation to zero first


def say(text: str) -> None:
    """Print a line now: stdout is block-buffered when it is a pipe, and progress must not wait."""
    print(text, flush=True)


@dataclass
class Launch:
    """What a launched session left behind: the recording, the exit codes, the output."""

    config: SessionConfig
    recording: Path | None = None
    exit_codes: dict[str, int] = field(default_factory=dict)
    interrupted: bool = False
    stdout: dict[str, str] = field(default_factory=dict)
    plant_diagnostics: dict | None = None  # the last diagnostics the plant published (its final one)
    lost: dict[str, str] = field(default_factory=dict)  # nodes lost (and not back): name -> why
    rejoined: list[str] = field(default_factory=list)  # nodes restarted by hand that came back


def _node_command(name: str, config: SessionConfig, listen: str, connect: list[str]) -> list[str]:
    settings = ZenohSettings(listen=(listen,), connect=tuple(connect), gossip=False)
    return [sys.executable, "-m", "fesloop.cli", "node", name, "--config", str(config.path),
            *endpoint_arguments(settings)]


def launch(config_path: str | Path, *, progress=say) -> Launch:
    config = load_session(config_path)
    names = [n for n in START_ORDER if n != "recorder" or config.recorder.enabled]
    # A fixed full mesh: every node listens on its own port and connects to the hub and to every
    # node started before it. With gossip, two peers could dial each other at once and Zenoh
    # replaced one link with the other mid-session, losing a second of messages on it.
    hub, *node_endpoints = (f"tcp/127.0.0.1:{port}" for port in free_ports(1 + len(names)))
    endpoints = dict(zip(names, node_endpoints))
    result = Launch(config=config)
    stop_requested = threading.Event()

    def on_signal(signum, frame):
        result.interrupted = True
        stop_requested.set()

    if config.realtime_priority and not realtime_permitted(config.realtime_priority):
        progress(f"  scheduling: SCHED_FIFO priority {config.realtime_priority} is not permitted here (it needs root "
                 f"or `ulimit -r` >= {config.realtime_priority}): the nodes run under the normal scheduler; "
                 "realtime_priority = 0 in the config asks for that and silences this line")
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    processes: dict[str, subprocess.Popen] = {}
    commands: dict[str, list[str]] = {}
    readers: dict[str, threading.Thread] = {}
    try:
        with NodeBus("launcher", ZenohSettings(listen=(hub,), connect=(), gossip=False), namespace=config.namespace,
                     subscribes=("diagnostics",)) as bus:
            for index, name in enumerate(names):
                connect = [hub] + [endpoints[earlier] for earlier in names[:index]]
                commands[name] = _node_command(name, config, endpoints[name], connect)
                processes[name] = subprocess.Popen(
                    commands[name], stdout=subprocess.PIPE, stderr=None,
                    text=True, start_new_session=True)  # Ctrl-C reaches the launcher only; it stops them in order
                readers[name] = _collect_output(processes[name], result.stdout, name)
            progress(f"session {config.name}: {config.mode} at {config.rate_hz:g} Hz for {config.duration_s:g} s")
            progress("  nodes: " + ", ".join(f"{name} {endpoints[name]}" for name in names))
            plant = processes["plant"]
            watch = _Watch(bus, processes)
            rejoin_s = config.rejoin_s if config.mode == "realtime" else 0.0
            waiting: dict[str, float] = {}  # lost nodes that may rejoin: name -> monotonic deadline
            next_progress_s = 0.0
            while plant.poll() is None or plant.returncode != 0:
                lost, rejoined = watch.changes()
                for name in rejoined:
                    waiting.pop(name, None)
                    result.lost.pop(name, None)
                    result.rejoined.append(name)
                    progress(f"node {name} rejoined the session (stop it yourself at the end: the launcher did "
                             "not start it)")
                for name, why in lost.items():
                    result.lost[name] = why
                    progress(f"node {name} lost: {why}")
                    if rejoin_s > 0 and name != "plant":
                        _kill(processes[name])  # frozen: free its endpoint; it must not resume
                        waiting[name] = time.monotonic() + rejoin_s
                        progress(f"  waiting {rejoin_s:g} s for it to rejoin; restart it with: "
                                 f"{_restart_command(commands[name])}")
                if any(name not in waiting for name in result.lost) or \
                        any(time.monotonic() > deadline for deadline in waiting.values()):
                    progress(f"ending the session: {', '.join(result.lost)} lost; stimulation to zero first "
                             "(controller, then stimulator), then the rest")
                    _end_safely(processes, result.lost, watch.ever_alive)
                    break
                if stop_requested.is_set():
                    _stop(plant)
                    break
                inbound = bus.inbox.get(timeout_s=0.05)
                diagnostics = _plant_diagnostics(inbound)
                if diagnostics is not None:
                    result.plant_diagnostics = diagnostics
                    if time.monotonic() >= next_progress_s and not diagnostics["counters"].get("final"):
                        progress(_progress_line(diagnostics, config))
                        next_progress_s = time.monotonic() + PROGRESS_PERIOD_S
            watch.close()
            _wait(plant)
            time.sleep(0.2)  # let the last answers and diagnostics reach the recorder
            while (inbound := bus.inbox.get(0)) is not None:  # the plant's final diagnostics
                result.plant_diagnostics = _plant_diagnostics(inbound) or result.plant_diagnostics
            for name in ("controller", "stimulator", "recorder"):
                if name in processes:
                    _stop(processes[name])
                    _wait(processes[name])
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.kill()
                process.wait()
        for reader in readers.values():
            reader.join(timeout=2.0)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    result.exit_codes = {name: process.returncode for name, process in processes.items()}
    recorder_output = result.stdout.get("recorder", "")
    for line in reversed(recorder_output.splitlines()):
        if line.startswith("recording: "):
            result.recording = Path(line.removeprefix("recording: ").strip())
            break
    return result


class _Watch:
    """Which of the launched nodes are alive: their processes, and their liveliness tokens as
    the launcher's session sees them (every node connects to it)."""

    def __init__(self, bus: NodeBus, processes: dict[str, subprocess.Popen]):
        self.processes = processes
        self.prefix = bus.liveliness_key("")
        self.tokens = bus.session.liveliness().declare_subscriber(bus.liveliness_key("*"),
                                                                  zenoh.handlers.FifoChannel(256), history=True)
        self.ever_alive: set[str] = set()  # token seen once
        self.silent: dict[str, float] = {}  # token gone, process running: name -> when
        self.lost: set[str] = set()
        self.replaced: set[str] = set()  # restarted by hand: the launcher's process is not it

    def changes(self) -> tuple[dict[str, str], list[str]]:
        """(nodes lost since the last call: name -> why, nodes back since the last call)."""
        lost, back = {}, []
        while (sample := self.tokens.try_recv()) is not None:
            name = str(sample.key_expr)[len(self.prefix):]
            if name not in self.processes:
                continue
            if sample.kind == zenoh.SampleKind.DELETE:
                self.silent[name] = time.monotonic()
            else:
                self.ever_alive.add(name)
                self.silent.pop(name, None)
                if name in self.lost:
                    self.lost.discard(name)
                    self.replaced.add(name)
                    back.append(name)
        for name, process in self.processes.items():
            if name in self.lost:
                continue
            mine = name not in self.replaced
            if mine and process.poll() is not None and not (name == "plant" and process.returncode == 0):
                lost[name] = _exit_reason(process.returncode)
            elif name in self.silent and not (mine and process.poll() is not None):
                if mine and _stopped(process.pid):
                    lost[name] = "it is stopped (SIGSTOP, state T): frozen, it answers nothing"
                elif time.monotonic() - self.silent[name] > SILENT_GRACE_S:
                    lost[name] = (f"its liveliness token went away and was not back within {SILENT_GRACE_S:g} s "
                                  "(it stopped, froze or was cut off)")
        self.lost.update(lost)
        return lost, back

    def close(self) -> None:
        self.tokens.undeclare()


def _exit_reason(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"its process exited with code {code}"


def _stopped(pid: int) -> bool:
    """Whether process `pid` is stopped by a signal (Linux /proc; elsewhere: not known, False)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] in ("T", "t")
    except (OSError, IndexError):
        return False


def _restart_command(command: list[str]) -> str:
    """A node's command line as a user types it: the same endpoints, so that the nodes it had
    reached, and those that had reached it (they redial), meet it again."""
    return shlex.join(["fesloop", *command[command.index("fesloop.cli") + 1:]])


def _end_safely(processes: dict[str, subprocess.Popen], lost: dict[str, str], ever_alive: set[str]) -> None:
    """Kill the lost nodes that still run (they answer nothing) and those not yet alive (still
    starting, they have nothing to leave safe and see a stop only once started), then stop the
    rest in `SAFE_STOP_ORDER`, each waited for before the next."""
    for name in processes:
        if name in lost or name not in ever_alive:
            _kill(processes[name])
    for name in SAFE_STOP_ORDER:
        if name in processes:
            _stop(processes[name])
            _wait(processes[name])


def _kill(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.kill()
        process.wait()


def _plant_diagnostics(inbound) -> dict | None:
    """The plant's diagnostics in `inbound` as a dict (as a recording holds it); None for other
    nodes' messages, nothing, or what fails to decode."""
    if inbound is None:
        return None
    try:
        diagnostics = decode(Diagnostics, inbound.payload)
    except DecodeError:
        return None  # a stranger on the topic: the recorder keeps it, the launcher ignores it
    return json.loads(inbound.payload) if diagnostics.node == "plant" else None


def _progress_line(diagnostics: dict, config: SessionConfig) -> str:
    counters = diagnostics["counters"]
    ticks = counters.get("ticks", 0)
    return (f"  {ticks / config.rate_hz:.0f} s of {config.duration_s:g} s: {ticks} ticks, late {diagnostics['late']}, "
            f"missed {diagnostics['missed']}, latency p50 {counters.get('latency_p50_us', 0)} us")


def _collect_output(process: subprocess.Popen, sink: dict, name: str) -> threading.Thread:
    def read():
        lines = []
        for line in process.stdout:
            lines.append(line)
        sink[name] = "".join(lines)

    thread = threading.Thread(target=read, name=f"{name}-stdout", daemon=True)
    thread.start()
    return thread


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        try:
            os.kill(process.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass


def _wait(process: subprocess.Popen) -> None:
    try:
        process.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
