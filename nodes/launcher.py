"""``fesloop run CONFIG``: start a session's nodes as processes on loopback Zenoh and stop them.

The launcher checks the whole config first (nothing starts on a bad file), opens the hub
session (peer mode, multicast scouting off, listening on a free loopback port), starts the
recorder, stimulator, controller host and plant as separate processes that connect to it,
waits until each has declared its liveliness token, lets the plant run ``duration_s`` (the
plant owns the clock and ends the session), then stops the others in an order that loses
nothing: controller, stimulator (it drives every channel to zero on the way out), recorder
last. SIGINT/SIGTERM to the launcher stops the plant early and takes the same path, so the
recording is always finished and the summary always printed.

With ``live`` (``fesloop run --live``) it also starts the viewer node (`fesloop.nodes.viewer`)
and prints ``live: ws://127.0.0.1:PORT`` once it serves; the session never waits for it, and
goes on if it fails.

While the session runs, the launcher reads the plant's 1 Hz diagnostics and prints a progress
line at the first one (the loop is ticking) and then every `PROGRESS_PERIOD_S`.

Before any process starts, the recordings directory must take the session's recording
(`check_recording_space`). If the recorder is lost during the session (`RecorderWatch`: killed,
ended by a write error, frozen, silent), the launcher says so and when; with ``[recorder]
required = true`` (the default) it ends the session safely (controller first, so that the
stimulator goes to zero, then the stimulator, then the plant) and `Launch.ended_by_recorder_loss`
tells the caller to exit non-zero; with ``required = false`` the session goes on (unless the
loop had not started: the other nodes wait for the recorder to start). Either way, once
the recorder has stopped, one line says what its file holds (`describe_recording`).

A lost node: the launcher watches each node's process and its liveliness token (`_Watch`). A
node whose process ended (killed, crashed) or whose token went away while its process lives on
(frozen, or cut off: Zenoh drops a silent peer after `LEASE_MS`) is named with the reason, and
the session is ended safely: a node that stopped answering is killed (it cannot stop cleanly,
and resumed it would act on stale messages), then stimulation goes to zero first (the
controller is stopped, then the stimulator, which publishes zero on its way out), then the
plant and the recorder; `fesloop run` then exits 1. In realtime, with ``rejoin_s`` > 0, a lost
controller or stimulator may instead be restarted by hand within that time, with the
command the launcher prints (the endpoints it was started with: the nodes it had reached redial
it); the session goes on when its token is back. The plant owns the session's clock: its loss
always ends the session. The recorder is watched as above (`RecorderWatch`), under ``required``;
the viewer's loss never ends a session.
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
from fesloop.nodes.access_control import LAUNCHER_NODE, sets_access_control
from fesloop.nodes.bus import LEASE_MS, NodeBus, ZenohSettings, free_ports
from fesloop.nodes.config import SessionConfig, load_session
from fesloop.nodes.credentials import HUB_IDENTITY, check_valid, has_keys, make_keys
from fesloop.nodes.endpoints import endpoint_arguments
from fesloop.nodes.node import START_ORDER
from fesloop.nodes.recorder import RECORDING_DONE, RECORDING_TO
from fesloop.nodes.recorder_watch import RecorderLoss, RecorderWatch, describe_recording
from fesloop.nodes.recording import check_recording_space, estimated_size_bytes
from fesloop.nodes.processes import exit_reason, is_stopped
from fesloop.nodes.provenance import KEY_ENV, new_session_key
from fesloop.nodes.scheduling import realtime_permitted
from fesloop.nodes.stimulation import channel_maxima

__all__ = ["Launch", "launch", "say"]

STOP_TIMEOUT_S = 15.0
PROGRESS_PERIOD_S = 10.0
VIEWER_START_TIMEOUT_S = 30.0
# A token gone while the process runs: a node stopping normally exits within this; one that is
# still there after it stopped answering (a stopped process, state T, is known at once)
SILENT_GRACE_S = LEASE_MS / 1e3
SIGNED = ("controller", "stimulator")  # share the session key: the controller signs, the stimulator checks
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
    recorder_loss: RecorderLoss | None = None  # the recorder was lost while the session ran
    ended_by_recorder_loss: bool = False  # ... and the session was ended for it
    lost: dict[str, str] = field(default_factory=dict)  # nodes lost (and not back): name -> why
    rejoined: list[str] = field(default_factory=list)  # nodes restarted by hand that came back


def _node_command(name: str, config: SessionConfig, listen: str, connect: list[str], extra=()) -> list[str]:
    settings = ZenohSettings(listen=(listen,), connect=tuple(connect), gossip=False)
    return [sys.executable, "-m", "fesloop.cli", "node", name, "--config", str(config.path),
            *endpoint_arguments(settings), *extra]


def _hub_settings(config: SessionConfig, hub: str, progress) -> ZenohSettings:
    """The launcher's own session: the hub every node connects to. In a secured session it
    presents the operator's credentials (it acts for whoever runs it), made first if the keys
    directory has none: a fresh machine runs a secured session with throw-away keys."""
    keys = config.zenoh.keys
    if keys is not None:
        if not has_keys(keys):
            make_keys(keys)
            progress(f"  keys: none in {keys}: made throw-away ones there (a CA, a certificate and a password per "
                     "node; `fesloop keys DIR` makes them by hand)")
        check_valid(keys)
        if config.zenoh.config_file and sets_access_control(config.zenoh.config_file):
            progress(f"  zenoh: {config.zenoh.config_file}: its access_control is not used; a secured session's "
                     "is derived from the nodes' declared ports (the file's other settings apply)")
    return ZenohSettings(listen=(hub,), connect=(), gossip=False, config_file=config.zenoh.config_file, keys=keys,
                         identity=HUB_IDENTITY)


def launch(config_path: str | Path, *, progress=say, live: bool = False) -> Launch:
    """live: also start the viewer (first, so every node links to it), serving Foxglove on a
    free loopback port, and print ``live: ws://127.0.0.1:PORT`` once it listens."""
    config = load_session(config_path)
    if config.recorder.enabled:
        check_recording_space(config.recorder.directory, estimated_size_bytes(config.ticks))
    names = ["viewer"] * live + [n for n in START_ORDER if n != "recorder" or config.recorder.enabled]
    # A fixed full mesh: every node listens on its own port and connects to the hub and to every
    # node started before it. With gossip, two peers could dial each other at once and Zenoh
    # replaced one link with the other mid-session, losing a second of messages on it.
    scheme = "tls" if config.zenoh.keys else "tcp"
    hub, *node_endpoints = (f"{scheme}/127.0.0.1:{port}" for port in free_ports(1 + len(names) + live))
    extra = {"viewer": ["--port", node_endpoints.pop().rsplit(":", 1)[1]]} if live else {}
    endpoints = dict(zip(names, node_endpoints))
    result = Launch(config=config)
    stop_requested = threading.Event()

    def on_signal(signum, frame):
        result.interrupted = True
        stop_requested.set()

    if config.loop_priority and not realtime_permitted(config.loop_priority):
        progress(f"  scheduling: SCHED_FIFO priority {config.loop_priority} is not permitted here (it needs root "
                 f"or `ulimit -r` >= {config.loop_priority}): the nodes run under the normal scheduler; "
                 "realtime_priority = 0 in the config asks for that and silences this line")
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    processes: dict[str, subprocess.Popen] = {}
    commands: dict[str, list[str]] = {}
    readers: dict[str, threading.Thread] = {}
    try:
        with NodeBus(LAUNCHER_NODE, _hub_settings(config, hub, progress), namespace=config.namespace,
                     subscribes=("diagnostics",)) as bus:
            key_env = {**os.environ, KEY_ENV: new_session_key()}  # the controller signs, the stimulator checks
            for index, name in enumerate(names):
                connect = [hub] + [endpoints[earlier] for earlier in names[:index]]
                commands[name] = _node_command(name, config, endpoints[name], connect, extra.get(name, ()))
                processes[name] = subprocess.Popen(
                    commands[name], stdout=subprocess.PIPE, stderr=None,
                    text=True, start_new_session=True,  # Ctrl-C reaches the launcher only; it stops them in order
                    env=key_env if name in SIGNED else None)
                readers[name] = _collect_output(processes[name], result.stdout, name)
            progress(f"session {config.name}: {config.mode} at {config.rate_hz:g} Hz for {config.duration_s:g} s")
            progress("  nodes: " + ", ".join(f"{name} {endpoints[name]}" for name in names))
            progress("  stimulation at most: " + "; ".join(m.line() for m in channel_maxima(config.stimulator_config)))
            if live:
                _announce_viewer(bus, processes["viewer"], extra["viewer"][1], progress)
            plant = processes["plant"]
            # every node but the recorder (watched under [recorder] required) and the viewer (never
            # ends a session)
            watch = _Watch(bus, {n: p for n, p in processes.items() if n not in ("recorder", "viewer")})
            recorder_watch = RecorderWatch(processes["recorder"], config.rate_hz) if "recorder" in processes else None
            rejoin_s = config.rejoin_s if config.mode == "realtime" else 0.0
            waiting: dict[str, float] = {}  # lost nodes that may rejoin: name -> monotonic deadline
            next_progress_s = 0.0
            started_s, said_waiting = time.monotonic(), False
            while plant.poll() is None or plant.returncode != 0:
                if not said_waiting and result.plant_diagnostics is None and time.monotonic() - started_s > 5.0:
                    progress("  waiting for the nodes to start (a first run compiles the leg model's integrator: "
                             "half a minute to two minutes, cached after that)")
                    said_waiting = True
                if recorder_watch is not None and _recorder_lost(recorder_watch, config, result, processes, progress):
                    stop_requested.set()
                if stop_requested.is_set():  # before the watch: the nodes a recorder's loss stopped are not lost
                    _stop(plant)
                    break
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
                                 f"{_restart_command(commands[name], key_env[KEY_ENV] if name in SIGNED else None)}")
                if any(name not in waiting for name in result.lost) or \
                        any(time.monotonic() > deadline for deadline in waiting.values()):
                    progress(f"ending the session: {', '.join(result.lost)} lost; stimulation to zero first "
                             "(controller, then stimulator), then the rest")
                    # the unwatched (recorder, viewer) count as alive: stopped in order, never killed
                    _end_safely(processes, result.lost, watch.ever_alive | (processes.keys() - watch.processes.keys()))
                    break
                inbound = bus.inbox.get(timeout_s=0.05)
                if recorder_watch is not None:
                    recorder_watch.heard(inbound)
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
            for name in ("controller", "stimulator", "recorder", "viewer"):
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
    result.recording, finished = _recording_of(result.stdout.get("recorder", ""))
    if result.recording is not None and (result.recorder_loss is not None or not finished):
        progress(describe_recording(result.recording, config.rate_hz, result.recorder_loss))
    return result


def _announce_viewer(bus: NodeBus, viewer: subprocess.Popen, port: str, progress) -> None:
    """Print the viewer's URL once its token shows that it serves (or say that it did not start)."""
    deadline = time.monotonic() + VIEWER_START_TIMEOUT_S
    while viewer.poll() is None and time.monotonic() < deadline:
        if not bus.wait_for_nodes(("viewer",), timeout_s=0.5):
            progress(f"live: ws://127.0.0.1:{port}")
            return
    progress("  viewer: not serving (see its messages above); the session goes on without it")


def _recorder_lost(watch: RecorderWatch, config: SessionConfig, result: Launch, processes: dict, progress) -> bool:
    """Look at the recorder; True if it has just been found lost and the session must end
    ([recorder] required). The commands stop here, before the plant, in `SAFE_STOP_ORDER`."""
    loss = watch.check()
    if loss is None:
        return False
    result.recorder_loss = loss
    # A frozen or silent recorder is asked to finish its file now (SIGTERM, SIGCONT): it then
    # keeps what it still holds, and its listening port stops answering. A frozen listener
    # held every node that had connected to it for 6-9 s in its Zenoh close (a reconnection
    # waiting for a handshake), at the end of the session.
    _stop(watch.process)
    if not config.recorder.required and loss.at_s is not None:
        progress(f"recorder lost {loss.when()}: {loss.reason}; the recording stops about there, the session goes "
                 "on ([recorder] required = false)")
        return False
    # before the loop, the other nodes still wait for the recorder to start: required or not
    why = "[recorder] required = true" if config.recorder.required else "the other nodes wait for it to start"
    progress(f"recorder lost {loss.when()}: {loss.reason}; ending the session ({why}): "
             "controller, stimulator (to zero), plant")
    result.ended_by_recorder_loss = True
    for name in SAFE_STOP_ORDER[:2]:  # the commands, before the plant
        if name in processes:
            _stop(processes[name])
            _wait(processes[name])
    return True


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
                lost[name] = exit_reason(process.returncode)
            elif name in self.silent and not (mine and process.poll() is not None):
                if mine and is_stopped(process.pid):
                    lost[name] = "it is stopped (SIGSTOP, state T): frozen, it answers nothing"
                elif time.monotonic() - self.silent[name] > SILENT_GRACE_S:
                    lost[name] = (f"its liveliness token went away and was not back within {SILENT_GRACE_S:g} s "
                                  "(it stopped, froze or was cut off)")
        self.lost.update(lost)
        return lost, back

    def close(self) -> None:
        self.tokens.undeclare()


def _restart_command(command: list[str], session_key: str | None = None) -> str:
    """A node's command line as a user types it: the same endpoints, so that the nodes it had
    reached, and those that had reached it (they redial), meet it again; for the controller and
    the stimulator, with the session key in its environment (the operator's terminal sees it; the
    bus never does), without which the stimulator would refuse the restarted controller."""
    line = shlex.join(["fesloop", *command[command.index("fesloop.cli") + 1:]])
    return line if session_key is None else f"{KEY_ENV}={session_key} {line}"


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


def _recording_of(recorder_output: str) -> tuple[Path | None, bool]:
    """The recorder's file from its standard output, and whether it finished it (its last
    line); the file it started (its first line) if it did not."""
    started = None
    for line in recorder_output.splitlines():
        if line.startswith(RECORDING_DONE):
            return Path(line.removeprefix(RECORDING_DONE).strip()), True
        if started is None and line.startswith(RECORDING_TO):
            started = Path(line.removeprefix(RECORDING_TO).strip())
    return started, False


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
            os.kill(process.pid, signal.SIGCONT)  # a frozen node acts on the SIGTERM (a recorder finishes its file)
        except ProcessLookupError:
            pass


def _wait(process: subprocess.Popen) -> None:
    try:
        process.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
