"""Every node's failure ends in zero stimulation: real node processes over real Zenoh, each node
killed (SIGKILL) and frozen (SIGSTOP), and what `fesloop run` does about it.

The six node faults share one realtime loop (stimulator, controller host, plant as their own
processes; the test's Zenoh session is their hub and hears every topic); a test that kills a
node starts it again, with the same endpoints, for the next (the others redial it), so each
test finds the loop stimulating. What each asserts is what the stimulator published or the
plant counted, timed from the moment the fault was injected:

- plant lost: the controller host's explicit zero (``[plant] state_timeout_ms``), well before
  the stimulator's watchdog (here 300 ms) could have given it;
- controller lost: zero within the watchdog and one tick; a controller frozen and resumed acts
  on no joint state older than state_timeout_ms (its backlog is dropped as stale);
- stimulator lost: the plant drops the stimulation it holds after its own stim_timeout_ms.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fesloop.msgs.codec import decode
from fesloop.msgs.types import Activation, Diagnostics, JointState, Stimulation, StimulatorStatus
from fesloop.nodes.bus import free_port
from bus_helpers import open_peer, read_until_ticking, start_node, stop_node
from session_configs import write_config

pytestmark = pytest.mark.bus

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")
TICK_S = 0.010
WATCHDOG_S = 0.300        # long, so that the controller's own zero is told apart from the watchdog's
STATE_TIMEOUT_S = 0.050
STIM_TIMEOUT_S = 0.200
DELIVERY_S = 0.040        # loopback delivery and a loaded machine's scheduling, on top of each bound
LOOP = dict(mode="realtime", duration_s=3600.0, recorder=False, stimulator=f"watchdog_ms = {WATCHDOG_S * 1e3:g}",
            plant=f"stim_timeout_ms = {STIM_TIMEOUT_S * 1e3:g}\nstate_timeout_ms = {STATE_TIMEOUT_S * 1e3:g}")


def zero(stim: Stimulation) -> bool:
    return all(getattr(stim, m).level == 0.0 for m in MUSCLES)


class Loop:
    """The three nodes of a realtime loop, each restartable with its own endpoints."""

    NAMES = ("stimulator", "controller", "plant")

    def __init__(self, config, peer):
        self.config, self.peer = config, peer
        self.endpoints = {name: f"tcp/127.0.0.1:{free_port()}" for name in self.NAMES}
        self.processes: dict[str, subprocess.Popen] = {}

    def connect(self, name):
        earlier = self.NAMES[:self.NAMES.index(name)]
        return [self.peer.endpoint, *(self.endpoints[n] for n in earlier)]

    def start(self, *names):
        for name in names:
            self.processes[name] = start_node(name, self.config, self.connect(name), listen=self.endpoints[name])
        for name in names:
            try:
                self.peer.wait_alive(name, timeout_s=30.0)
            except TimeoutError:
                raise AssertionError(f"{name} did not start: {stop_node(self.processes[name], timeout=5.0)}")

    def ensure_stimulating(self, timeout_s=60.0):
        """Every node running again (a stopped one killed and started anew), and the stimulator
        driving a muscle."""
        for name, process in self.processes.items():
            if process.poll() is None:
                os.kill(process.pid, signal.SIGCONT)
        dead = [name for name, process in self.processes.items() if process.poll() is not None]
        self.start(*dead)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(not zero(decode(Stimulation, payload)) for payload, _ in self.peer.collect("stim", 0.2)):
                self.peer.drain()
                return
        pytest.fail("the loop never stimulated")

    def plant_counter(self, name) -> int:
        """A counter of the plant's next diagnostics."""
        heard = self.record(2.0, until=lambda d: d.node == "plant")
        return counters_of(heard, "plant")[-1][name]

    def inject(self, name, sig) -> float:
        """Send `sig` to node `name`; the monotonic time just before."""
        self.peer.drain()
        injected = time.monotonic()
        os.kill(self.processes[name].pid, sig)
        return injected

    def record(self, seconds, until=None):
        """{topic: [(message, arrival time)]} of what the hub hears for `seconds`, or until
        `until(message)` is true of a diagnostics message (then a little longer)."""
        kinds = {"stim": Stimulation, "activation": Activation, "joint_state": JointState,
                 "stimulator/status": StimulatorStatus, "diagnostics": Diagnostics}
        heard: dict[str, list] = {}
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                topic, payload, when = self.peer.inbox.get(timeout=remaining)
            except Exception:
                break
            if topic in kinds:
                message = decode(kinds[topic], payload)
                heard.setdefault(topic, []).append((message, when))
                if until is not None and topic == "diagnostics" and until(message):
                    until, deadline = None, min(deadline, time.monotonic() + 2 * TICK_S)
        return heard

    def close(self):
        for process in self.processes.values():
            if process.poll() is None:
                os.kill(process.pid, signal.SIGCONT)
            stop_node(process, timeout=10.0)


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    config = write_config(tmp_path_factory.mktemp("faults"), "faults", **LOOP)
    with open_peer() as peer:
        running = Loop(config, peer)
        try:
            running.start(*Loop.NAMES)
            yield running
        finally:
            running.close()


@pytest.fixture
def stimulating(loop):
    loop.ensure_stimulating()
    return loop


def first_zero_after(heard, since):
    return next((when for stim, when in heard.get("stim", []) if when >= since and zero(stim)), None)


def counters_of(heard, node):
    return [d.counters for d, _ in heard.get("diagnostics", []) if d.node == node]


@pytest.mark.parametrize("sig", [signal.SIGSTOP, signal.SIGKILL], ids=["frozen", "killed"])
def test_plant_lost_the_controller_commands_zero_before_any_watchdog(stimulating, sig):
    injected = stimulating.inject("plant", sig)
    # until the controller's 1 Hz diagnostics count it, at least until the watchdog could have acted
    heard = stimulating.record(WATCHDOG_S + 1.5, until=lambda d: d.node == "controller"
                               and d.counters["state_timeouts"] > 0 and time.monotonic() > injected + WATCHDOG_S)
    zero_at = first_zero_after(heard, injected)
    assert zero_at is not None, "the stimulation never went to zero"
    assert zero_at - injected <= STATE_TIMEOUT_S + TICK_S + DELIVERY_S  # far less than the 300 ms watchdog
    zeros = [a for a, _ in heard["activation"] if "state_timeout" in a.internals]
    assert len(zeros) == 1 and all(getattr(zeros[0], m) == 0.0 for m in MUSCLES)   # once, then silence
    # not the watchdog's zero: it trips (at zero output) only watchdog_ms after the controller's
    assert not any("watchdog" in s.faults for s, when in heard.get("stimulator/status", []) if when <= zero_at)
    assert all(zero(stim) for stim, when in heard["stim"] if when >= zero_at)
    assert max(c["state_timeouts"] for c in counters_of(heard, "controller")) >= 1


@pytest.mark.parametrize("sig", [signal.SIGSTOP, signal.SIGKILL], ids=["frozen", "killed"])
def test_controller_lost_zero_within_the_watchdog_and_one_tick(stimulating, sig):
    injected = stimulating.inject("controller", sig)
    heard = stimulating.record(WATCHDOG_S + 0.3)
    zero_at = first_zero_after(heard, injected)
    assert zero_at is not None and zero_at - injected <= WATCHDOG_S + TICK_S + DELIVERY_S
    assert any("watchdog" in s.faults for s, _ in heard["stimulator/status"])
    if sig == signal.SIGSTOP:
        # resumed, it has a backlog of joint states up to 0.6 s old: none is answered
        os.kill(stimulating.processes["controller"].pid, signal.SIGCONT)
        heard = stimulating.record(2.0, until=lambda d: d.node == "controller" and d.counters["stale"] > 0)
        stamps = {s.tick: s.stamp_ns for s, _ in heard["joint_state"]}
        answers = [a for a, _ in heard.get("activation", []) if not a.internals.get("state_timeout")]
        assert answers, "the resumed controller never answered a fresh joint state"
        for activation in answers:
            if activation.tick in stamps:
                assert activation.stamp_ns - stamps[activation.tick] <= STATE_TIMEOUT_S * 1e9, activation.tick
        assert max(c["stale"] for c in counters_of(heard, "controller")) > 0  # the backlog was seen, and dropped


@pytest.mark.parametrize("sig", [signal.SIGSTOP, signal.SIGKILL], ids=["frozen", "killed"])
def test_stimulator_lost_the_plant_drops_the_stimulation_after_its_own_timeout(stimulating, sig):
    before = stimulating.plant_counter("stim_timeouts")
    injected = stimulating.inject("stimulator", sig)
    heard = stimulating.record(STIM_TIMEOUT_S + 1.5, until=lambda d: d.node == "plant" and d.counters["stim_timeouts"]
                               > before and time.monotonic() > injected + STIM_TIMEOUT_S)
    plant = [c for c in counters_of(heard, "plant") if c["stim_timeouts"] > before]
    assert plant, "the plant never dropped the stimulation it held"
    # the plant drops it at the deadline of that tick and publishes the next state at once
    dropped_tick = plant[-1]["stim_timeout_tick"]
    dropped_at = min(when for state, when in heard["joint_state"] if state.tick > dropped_tick)
    assert STIM_TIMEOUT_S - 2 * TICK_S <= dropped_at - injected <= STIM_TIMEOUT_S + 2 * TICK_S + DELIVERY_S
    assert not any(when > injected + DELIVERY_S for _, when in heard.get("stim", []))  # nothing from it since


def node_pid(launcher: subprocess.Popen, name: str) -> int:
    """The pid of node `name` that `launcher` started (a child of it)."""
    for pid in Path(f"/proc/{launcher.pid}/task/{launcher.pid}/children").read_text().split():
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        if b"node" in argv and argv[argv.index(b"node") + 1].decode() == name:
            return int(pid)
    raise AssertionError(f"no node {name} under the launcher")


def read_until(launcher: subprocess.Popen, text: str, lines: list[str]) -> str:
    for line in launcher.stdout:
        lines.append(line)
        if text in line:
            return line
    raise AssertionError(f"the launcher never printed {text!r}: {''.join(lines)}")


def test_the_launcher_lets_a_lost_node_rejoin_then_names_a_frozen_one_ends_safely_and_exits_1(tmp_path):
    """`fesloop run`, realtime, rejoin_s = 60: the controller killed is named, the launcher prints
    the command that restarts it, and restarted by hand it rejoins (stimulation comes back,
    the session goes on). Then the plant frozen: no rejoin for the clock's owner; the launcher
    names it (its liveliness token goes away), kills it, stops the rest with stimulation to
    zero first, and exits 1."""
    config = write_config(tmp_path, "lost", mode="realtime", duration_s=600.0, recorder=False, top="rejoin_s = 60",
                          plant="state_timeout_ms = 50")
    launcher = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "run", str(config)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    restarted = None
    lines: list[str] = []
    try:
        nodes = read_until(launcher, "nodes: ", lines)
        stimulator = nodes.split("stimulator ", 1)[1].split(",")[0].strip()
        with open_peer(connect=(stimulator,)) as peer:
            lines += read_until_ticking(launcher)
            os.kill(node_pid(launcher, "controller"), signal.SIGKILL)
            command = shlex.split(read_until(launcher, "restart it with: ", lines).split("restart it with: ", 1)[1])
            assert command[:3] == ["fesloop", "node", "controller"] and "--listen" in command
            restarted = subprocess.Popen([sys.executable, "-m", "fesloop.cli", *command[1:]],
                                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            read_until(launcher, "node controller rejoined", lines)
            peer.drain()
            deadline = time.monotonic() + 30
            while not any(not zero(decode(Stimulation, p)) for p, _ in peer.collect("stim", 0.2)):
                assert time.monotonic() < deadline, "no stimulation after the controller rejoined"
            assert launcher.poll() is None  # the session went on

            os.kill(node_pid(launcher, "plant"), signal.SIGSTOP)
            out, err = launcher.communicate(timeout=60)
            stims = [decode(Stimulation, p) for p, _ in peer.collect("stim", 0.3)]
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
        if restarted is not None:
            stop_node(restarted)
    out = "".join(lines) + out
    assert "node controller lost: killed by SIGKILL" in out
    assert "node plant lost: it is stopped" in out and "ending the session: plant lost" in out
    assert launcher.returncode == 1, err
    assert "fesloop run: node plant lost" in err
    assert stims and zero(stims[-1])  # the stimulator's zero on its way out, the last it said
