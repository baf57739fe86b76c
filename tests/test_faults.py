"""Every node's failure ends in zero stimulation: real node processes over real Zenoh, each node
killed (SIGKILL) and frozen (SIGSTOP), and what `fesloop run` does about it.

The tests share one realtime session that `fesloop run` launched with ``rejoin_s`` set, and
run in this file's order: a node a test killed (or the launcher killed, frozen) is restarted
by hand with the command the launcher printed, and rejoins; the plant goes last, and its loss
ends the session. The test's own Zenoh session connects to every node and hears every topic.
What each asserts is what the stimulator published or the plant counted, timed from the moment
the fault was injected:

- controller lost: zero within the watchdog and one tick; a controller frozen and resumed acts
  on no joint state older than state_timeout_ms (its backlog is dropped as stale);
- stimulator lost: the plant drops the stimulation it holds after its own stim_timeout_ms; a
  frozen one is noticed by the launcher (its liveliness token goes away), killed, and replaced;
- plant lost: the controller host's explicit zero (``[plant] state_timeout_ms``), well before
  the stimulator's watchdog (here 300 ms) could have given it; the launcher names the plant,
  ends the session with stimulation to zero first, and `fesloop run` exits 1.

A last test runs a lockstep session of its own, where only the controller's zero can stop the
stimulation of a frozen plant, and checks the launcher's stop order (controller, then stimulator).
"""

from __future__ import annotations

import os
import queue
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from fesloop.msgs.codec import decode
from fesloop.nodes.provenance import KEY_ENV
from fesloop.msgs.types import Activation, Diagnostics, JointState, Stimulation, StimulatorStatus
from bus_helpers import Peer, stop_node
from fesloop.nodes.bus import free_port
from session_configs import write_config

pytestmark = pytest.mark.bus

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")
TICK_S = 0.010
WATCHDOG_S = 0.300        # long, so that the controller's own zero is told apart from the watchdog's
STATE_TIMEOUT_S = 0.050
STIM_TIMEOUT_S = 0.200
DELIVERY_S = 0.040        # loopback delivery and a loaded machine's scheduling, on top of each bound
SHORT_FREEZE_S = 0.6      # well within Zenoh's 2 s lease: the launcher does not notice it
SESSION = dict(mode="realtime", duration_s=3600.0, recorder=False, top="rejoin_s = 60",
               stimulator=f"watchdog_ms = {WATCHDOG_S * 1e3:g}",
               plant=f"stim_timeout_ms = {STIM_TIMEOUT_S * 1e3:g}\nstate_timeout_ms = {STATE_TIMEOUT_S * 1e3:g}")
KINDS = {"stim": Stimulation, "activation": Activation, "joint_state": JointState,
         "stimulator/status": StimulatorStatus, "diagnostics": Diagnostics}


def zero(stim: Stimulation) -> bool:
    return all(getattr(stim, m).level == 0.0 for m in MUSCLES)


class Session:
    """A running `fesloop run`: its output line by line, its nodes, and a peer hearing them all."""

    def __init__(self, config: Path):
        self.process = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "run", str(config)],
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.SimpleQueue = queue.SimpleQueue()
        self.out: list[str] = []
        self.errors: list[str] = []
        # one reader a pipe, for the whole session: communicate() beside the stdout reader raced
        # it for the lines and closed the pipe under it
        threading.Thread(target=self._read, daemon=True).start()
        self._error_reader = threading.Thread(target=lambda: self.errors.extend(self.process.stderr), daemon=True)
        self._error_reader.start()
        self.restarted: list[subprocess.Popen] = []
        self.last_stim: Stimulation | None = None
        self.node_pids: dict[str, int] = {}
        self.peer: Peer | None = None

    def start(self) -> None:
        """Until the loop ticks; the nodes' endpoints and pids; the peer connected to them."""
        nodes = self.expect("nodes: ")
        self.endpoints = dict(part.split() for part in nodes.split("nodes: ", 1)[1].split(", "))
        self.peer = Peer(free_port(), connect=tuple(self.endpoints.values()))
        self.expect(" ticks, late ")  # the plant's first diagnostics: the loop ticks
        self.node_pids = {name: self.pid(name) for name in self.endpoints}  # by now each runs its own program

    def _read(self):
        for line in self.process.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def expect(self, text: str, timeout_s: float = 60.0) -> str:
        """The next line of the launcher's output that holds `text`."""
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                break
            if line is None:
                break
            self.out.append(line)
            if text in line:
                return line
        raise AssertionError(f"the launcher never printed {text!r}: {''.join(self.out)}")

    def finish(self, timeout_s: float = 60.0) -> str:
        """Wait for the launcher to exit by itself; what it wrote to stderr."""
        self.process.wait(timeout=timeout_s)
        self._error_reader.join(timeout=timeout_s)
        return "".join(self.errors)

    def pid(self, name: str) -> int:
        """The pid of the node `name` the launcher started (a child of it)."""
        for pid in Path(f"/proc/{self.process.pid}/task/{self.process.pid}/children").read_text().split():
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            if b"node" in argv and argv[argv.index(b"node") + 1].decode() == name:
                return int(pid)
        raise AssertionError(f"no node {name} under the launcher")

    def inject(self, name: str, sig) -> float:
        """Send `sig` to node `name`; the monotonic time just before."""
        self.peer.drain()
        injected = time.monotonic()
        os.kill(self.node_pids[name], sig)
        return injected

    def restart(self, name: str) -> None:
        """Start `name` again by hand with the command the launcher printed; wait until it rejoined."""
        line = self.expect("restart it with: ")
        command = shlex.split(line.split("restart it with: ", 1)[1])
        # as a shell runs it: NAME=value words first go to the command's environment
        environment = dict(os.environ)
        while "=" in command[0]:
            key, _, value = command.pop(0).partition("=")
            environment[key] = value
        assert command[:3] == ["fesloop", "node", name] and "--listen" in command
        # the controller and the stimulator share the session's key (the controller signs its commands)
        assert (KEY_ENV in environment) == (name in ("controller", "stimulator")) or KEY_ENV in os.environ
        self.restarted.append(subprocess.Popen([sys.executable, "-m", "fesloop.cli", *command[1:]],
                                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                               env=environment))
        self.node_pids[name] = self.restarted[-1].pid
        self.expect(f"node {name} rejoined")

    def stimulating(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not any(not zero(stim) for stim, _ in self.record(0.2).get("stim", [])):
            assert time.monotonic() < deadline, "the loop does not stimulate"

    def record(self, seconds: float, until=None) -> dict[str, list]:
        """{topic: [(message, arrival time)]} of what the peer hears for `seconds`, or until
        `until(message)` is true of a diagnostics message (then two ticks longer)."""
        heard: dict[str, list] = {}
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                topic, payload, when = self.peer.inbox.get(timeout=remaining)
            except queue.Empty:
                break
            if topic in KINDS:
                message = decode(KINDS[topic], payload)
                heard.setdefault(topic, []).append((message, when))
                if topic == "stim":
                    self.last_stim = message
                if until is not None and topic == "diagnostics" and until(message):
                    until, deadline = None, min(deadline, time.monotonic() + 2 * TICK_S)
        return heard

    def close(self) -> None:
        """Whatever the tests left: frozen nodes resumed, the launcher asked to stop (it stops its
        nodes), then killed with its nodes if it did not; the nodes started by hand stopped."""
        pids = list(self.node_pids.values())
        for pid in pids:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                for pid in [self.process.pid, *pids]:
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                self.process.wait()
        for process in self.restarted:
            stop_node(process, timeout=10.0)
        if self.peer is not None:
            self.peer.close()


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    running = Session(write_config(tmp_path_factory.mktemp("faults"), "faults", **SESSION))
    try:
        running.start()
        yield running
    finally:
        running.close()


def first_zero_after(heard, since):
    return next((when for stim, when in heard.get("stim", []) if when >= since and zero(stim)), None)


def counters_of(heard, node):
    return [d.counters for d, _ in heard.get("diagnostics", []) if d.node == node]


def assert_zero_within(heard, injected, bound_s):
    zero_at = first_zero_after(heard, injected)
    assert zero_at is not None, "the stimulation never went to zero"
    assert zero_at - injected <= bound_s, zero_at - injected
    assert all(zero(stim) for stim, when in heard["stim"] if when >= zero_at)  # and it stayed there
    return zero_at


# --- the controller ------------------------------------------------------------------------

def test_controller_frozen_zero_within_the_watchdog_and_then_no_stale_state_answered(session):
    session.stimulating()
    injected = session.inject("controller", signal.SIGSTOP)
    heard = session.record(SHORT_FREEZE_S)
    assert_zero_within(heard, injected, WATCHDOG_S + TICK_S + DELIVERY_S)
    assert any("watchdog" in s.faults for s, _ in heard.get("stimulator/status", [])), "the watchdog did not trip"
    # resumed, it finds a backlog of joint states up to SHORT_FREEZE_S old: none is answered
    os.kill(session.node_pids["controller"], signal.SIGCONT)
    heard = session.record(2.0, until=lambda d: d.node == "controller" and d.counters["stale"] > 0)
    # the diagnostics that say so may come first of all: half a second more of fresh states and answers
    for topic, items in session.record(0.5).items():
        heard.setdefault(topic, []).extend(items)
    stamps = {s.tick: s.stamp_ns for s, _ in heard.get("joint_state", [])}
    answers = [a for a, _ in heard.get("activation", []) if "state_timeout" not in a.internals]
    assert answers, f"the resumed controller never answered a fresh joint state: {counters_of(heard, 'controller')}"
    for activation in answers:  # its age when taken is at most T; publishing it may take a little more
        if activation.tick in stamps:
            age_s = (activation.stamp_ns - stamps[activation.tick]) / 1e9
            assert age_s <= STATE_TIMEOUT_S + DELIVERY_S, (activation.tick, age_s)
    assert max(c["stale"] for c in counters_of(heard, "controller")) > 0  # the backlog was seen, and dropped


def test_controller_killed_zero_within_the_watchdog_and_the_launcher_names_it(session):
    session.stimulating()
    injected = session.inject("controller", signal.SIGKILL)
    heard = session.record(WATCHDOG_S + 0.2)
    assert_zero_within(heard, injected, WATCHDOG_S + TICK_S + DELIVERY_S)
    assert any("watchdog" in s.faults for s, _ in heard["stimulator/status"])
    session.expect("node controller lost: killed by SIGKILL")


def test_a_controller_restarted_by_hand_rejoins_and_stimulation_comes_back(session):
    session.restart("controller")
    session.stimulating()
    assert session.process.poll() is None  # the session went on


# --- the stimulator ------------------------------------------------------------------------

def plant_drops_stimulation(session, injected, before):
    """The plant's diagnostics say it dropped the stimulation after the fault: when (the state it
    published right after, as the peer heard it), from the injection."""
    heard = session.record(STIM_TIMEOUT_S + 1.5, until=lambda d: d.node == "plant"
                           and d.counters["stim_timeouts"] > before and time.monotonic() > injected + STIM_TIMEOUT_S)
    plant = [c for c in counters_of(heard, "plant") if c["stim_timeouts"] > before]
    assert plant, "the plant never dropped the stimulation it held"
    dropped_tick = plant[-1]["stim_timeout_tick"]  # dropped at that tick's deadline, the next state at once
    dropped_at = min(when for state, when in heard["joint_state"] if state.tick > dropped_tick)
    assert STIM_TIMEOUT_S - 2 * TICK_S <= dropped_at - injected <= STIM_TIMEOUT_S + 2 * TICK_S + DELIVERY_S
    assert not any(when > injected + DELIVERY_S for _, when in heard.get("stim", []))  # nothing from it since


def stim_timeouts(session) -> int:
    heard = session.record(2.0, until=lambda d: d.node == "plant")
    return counters_of(heard, "plant")[-1]["stim_timeouts"]


def test_stimulator_frozen_the_plant_drops_it_and_the_launcher_replaces_it(session):
    session.stimulating()
    before = stim_timeouts(session)
    injected = session.inject("stimulator", signal.SIGSTOP)
    plant_drops_stimulation(session, injected, before)
    # frozen, it would hang a lockstep session: the launcher notices once its token goes away,
    # and kills it (resumed, it would act on stale activations)
    session.expect("node stimulator lost: it is stopped", timeout_s=10.0)
    assert time.monotonic() - injected < 6.0
    session.restart("stimulator")


def test_stimulator_killed_the_plant_drops_the_stimulation_after_its_own_timeout(session):
    session.stimulating()
    before = stim_timeouts(session)
    injected = session.inject("stimulator", signal.SIGKILL)  # the one started by hand: no child of the launcher
    plant_drops_stimulation(session, injected, before)
    session.expect("node stimulator lost: its liveliness token went away", timeout_s=10.0)
    session.restart("stimulator")


# --- the plant -----------------------------------------------------------------------------

def assert_the_controller_commanded_zero(session, injected, resume=lambda: None, count=1):
    heard = session.record(WATCHDOG_S + 2 * TICK_S)  # as long as the watchdog might have taken
    resume()
    zero_at = assert_zero_within(heard, injected, STATE_TIMEOUT_S + TICK_S + DELIVERY_S)  # < the 300 ms watchdog
    zeros = [a for a, when in heard["activation"] if "state_timeout" in a.internals]
    assert len(zeros) == 1 and all(getattr(zeros[0], m) == 0.0 for m in MUSCLES)  # once, then silence
    # not the watchdog's zero: it trips (at zero output) only watchdog_ms after the controller's
    assert not any("watchdog" in s.faults for s, when in heard.get("stimulator/status", []) if when <= zero_at)
    heard = session.record(1.5, until=lambda d: d.node == "controller" and d.counters["state_timeouts"] >= count)
    assert max(c["state_timeouts"] for c in counters_of(heard, "controller")) >= count  # counted


def test_plant_frozen_the_controller_commands_zero_before_any_watchdog(session):
    session.stimulating()
    injected = session.inject("plant", signal.SIGSTOP)
    assert_the_controller_commanded_zero(session, injected, lambda: os.kill(session.node_pids["plant"], signal.SIGCONT))


def test_plant_killed_the_controller_commands_zero_before_any_watchdog(session):
    session.stimulating()
    injected = session.inject("plant", signal.SIGKILL)
    assert_the_controller_commanded_zero(session, injected, count=2)  # the second of this controller


def test_the_launcher_names_the_lost_plant_ends_the_session_and_exits_1(session):
    session.expect("node plant lost: killed by SIGKILL")
    session.expect("ending the session: plant lost; stimulation to zero first")
    err = session.finish()
    assert session.process.returncode == 1, err
    assert "fesloop run: node plant lost (killed by SIGKILL)" in err
    assert zero(session.last_stim)  # the last stimulation any stimulator published


@pytest.mark.slow  # a session of its own: about 9 s
def test_lockstep_plant_frozen_only_the_controller_stops_the_stimulation_and_the_launcher_ends_in_order(tmp_path):
    """Lockstep: the stimulator's watchdog counts session time, which stops with a frozen plant,
    so the controller's zero (after stim_timeout_ms + state_timeout_ms, as long as a lockstep
    plant may take between states) is the only thing that stops the stimulation. The launcher
    names the plant, kills it, stops the controller, then the stimulator (its zero is the last
    thing said), and exits 1."""
    stim_timeout_s = 0.100
    config = write_config(tmp_path, "lockstep-frozen", mode="lockstep", duration_s=600.0, recorder=False,
                          plant=f"stim_timeout_ms = {stim_timeout_s * 1e3:g}\n"
                                f"state_timeout_ms = {STATE_TIMEOUT_S * 1e3:g}")
    session = Session(config)
    try:
        session.start()
        session.stimulating()
        injected = session.inject("plant", signal.SIGSTOP)
        heard = session.record(stim_timeout_s + STATE_TIMEOUT_S + 0.2)
        assert_zero_within(heard, injected, stim_timeout_s + STATE_TIMEOUT_S + TICK_S + DELIVERY_S)
        internals = [a.internals for a, _ in heard["activation"]]  # those in flight at the freeze, then the zero
        assert internals[-1] == {"state_timeout": 1.0} and internals.count(internals[-1]) == 1
        assert not any("watchdog" in s.faults for s, _ in heard.get("stimulator/status", []))
        session.expect("node plant lost: it is stopped")
        err = session.finish()  # what the nodes say meanwhile waits in the peer's inbox
        heard = session.record(0.5)
    finally:
        session.close()
    assert session.process.returncode == 1, err
    assert "fesloop run: node plant lost (it is stopped" in err
    last = {node: max(when for d, when in heard["diagnostics"] if d.node == node) for node in ("controller", "stimulator")}
    assert last["controller"] < last["stimulator"]  # the controller stopped first
    assert zero(heard["stim"][-1][0]) and heard["stim"][-1][1] >= last["controller"]  # then the stimulator's zero
