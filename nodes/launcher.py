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
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from fesloop.msgs import DecodeError, Diagnostics, decode
from fesloop.nodes.bus import NodeBus, ZenohSettings, free_ports
from fesloop.nodes.config import SessionConfig, load_session
from fesloop.nodes.endpoints import endpoint_arguments
from fesloop.nodes.node import START_ORDER
from fesloop.nodes.provenance import KEY_ENV, new_session_key
from fesloop.nodes.scheduling import realtime_permitted
from fesloop.nodes.stimulation import channel_maxima

__all__ = ["Launch", "launch", "say"]

STOP_TIMEOUT_S = 15.0
PROGRESS_PERIOD_S = 10.0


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
    readers: dict[str, threading.Thread] = {}
    try:
        with NodeBus("launcher", ZenohSettings(listen=(hub,), connect=(), gossip=False), namespace=config.namespace,
                     subscribes=("diagnostics",)) as bus:
            key_env = {**os.environ, KEY_ENV: new_session_key()}  # the controller signs, the stimulator checks
            for index, name in enumerate(names):
                connect = [hub] + [endpoints[earlier] for earlier in names[:index]]
                processes[name] = subprocess.Popen(
                    _node_command(name, config, endpoints[name], connect), stdout=subprocess.PIPE, stderr=None,
                    text=True, start_new_session=True,  # Ctrl-C reaches the launcher only; it stops them in order
                    env=key_env if name in ("controller", "stimulator") else None)
                readers[name] = _collect_output(processes[name], result.stdout, name)
            progress(f"session {config.name}: {config.mode} at {config.rate_hz:g} Hz for {config.duration_s:g} s")
            progress("  nodes: " + ", ".join(f"{name} {endpoints[name]}" for name in names))
            progress("  stimulation at most: " + "; ".join(m.line() for m in channel_maxima(config.stimulator_config)))
            plant = processes["plant"]
            next_progress_s = 0.0
            while plant.poll() is None:
                failed = [n for n, p in processes.items() if n != "plant" and p.poll() is not None]
                if failed:
                    progress(f"node {failed[0]} stopped early (exit {processes[failed[0]].returncode}); "
                             "ending the session")
                    stop_requested.set()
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
