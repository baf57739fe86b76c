"""Nodes stop on SIGTERM whenever it arrives, over real Zenoh, each in its own process.

A node's loop waits for its inbox with a timeout (`NodeBus.receive`: `queue.SimpleQueue.get`).
CPython's SimpleQueue.get, interrupted by a signal whose handler runs until the wait's deadline
has passed, recomputes a negative timeout and then waits forever (``_queuemodule.c``: a negative
timeout means "block"). It bit one `fesloop demo` in seven: SIGTERM came while the stimulator
(5 ms waits) was inside one, it never woke again, and the launcher killed it after 15 s.
Stopping the process (SIGSTOP) during the wait and sending SIGTERM to its main thread before
SIGCONT makes that race certain: the deadline has long passed when the handler returns. (Sent to
the process, a signal that arrives while every thread is stopped goes to whichever thread wakes
first, usually one of Zenoh's, and the main thread's wait is not interrupted at all.)
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import threading
import time

import pytest

from fesloop.msgs.codec import decode
from fesloop.msgs.types import Stimulation
from bus_helpers import open_peer, start_node, stimulator_and_controller, stop_node
from session_configs import write_config

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")


def signal_main_thread(pid: int, sig: int) -> None:
    """Send `sig` to the main thread of process `pid` (thread id = pid), not to the process."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.tgkill(pid, pid, int(sig)) != 0:
        raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))


def stop_while_waiting(process, *, stopped_s: float = 0.3, exit_timeout_s: float = 10.0) -> int | None:
    """SIGTERM delivered to a node that was frozen in the middle of a wait; its exit code, or
    None if it did not exit within exit_timeout_s (it is then killed)."""
    os.kill(process.pid, signal.SIGSTOP)
    try:
        time.sleep(stopped_s)  # every wait's deadline passes meanwhile
        signal_main_thread(process.pid, signal.SIGTERM)
    finally:
        os.kill(process.pid, signal.SIGCONT)
    try:
        return process.wait(timeout=exit_timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        return None


@pytest.mark.bus
@pytest.mark.parametrize("round_", range(3))
def test_the_stimulator_stops_on_sigterm_even_in_the_middle_of_a_wait(tmp_path, round_):
    config = write_config(tmp_path, "stop", mode="lockstep", recorder=False)
    with open_peer() as peer:
        process = start_node("stimulator", config, [peer.endpoint])
        try:
            peer.wait_alive("stimulator")
            peer.drain()
            code = stop_while_waiting(process)
            delivered = [decode(Stimulation, payload) for payload, _ in peer.collect("stim", 1.0)]
        finally:
            stop_node(process)
    assert code == 0, "the stimulator did not exit on SIGTERM"
    assert delivered and all(getattr(delivered[-1], m).level == 0.0 for m in MUSCLES)  # zero on the way out


@pytest.mark.bus
def test_the_controller_stops_on_sigterm_even_in_the_middle_of_a_wait(tmp_path):
    config = write_config(tmp_path, "stop", mode="lockstep", recorder=False)
    with open_peer() as peer, stimulator_and_controller(config, peer) as (stimulator, controller):
        code = stop_while_waiting(controller)
    assert code == 0, "the controller did not exit on SIGTERM"


def test_the_inbox_is_fifo_across_threads_and_its_waits_end_on_time():
    import threading

    from fesloop.nodes.inbox import Inbox

    inbox = Inbox()
    assert inbox.get(0) is None and inbox.get(-1) is None
    started = time.monotonic()
    assert inbox.get(0.05) is None
    assert 0.04 < time.monotonic() - started < 1.0
    for producer in range(3):
        threading.Thread(target=lambda p=producer: [inbox.put((p, i)) for i in range(2000)]).start()
    taken = [inbox.get(5.0) for _ in range(6000)]
    assert None not in taken and inbox.get(0.01) is None  # nothing lost, nothing left
    for producer in range(3):
        assert [i for p, i in taken if p == producer] == list(range(2000))  # each producer's order kept


def test_a_wait_on_the_answered_topic_ends_at_its_timeout_not_at_the_next_wake_period():
    # the realtime plant's deadlines are such waits: they must end on time, not a wake period late
    from fesloop.nodes.bus import NodeBus, ZenohSettings, free_port

    settings = ZenohSettings(listen=(f"tcp/127.0.0.1:{free_port()}",), gossip=False)
    with NodeBus("waiter", settings, namespace="waits", waits_on="answer", wake_period_s=5.0) as bus:
        for timeout_s in (0.02, 0.2, 0.05):
            started = time.monotonic()
            assert bus.receive(timeout_s) is None
            waited = time.monotonic() - started
            assert timeout_s <= waited < timeout_s + 1.0, (timeout_s, waited)
        assert bus.receive(0) is None


def test_the_waker_publishes_only_for_a_wait_whose_time_came_unanswered():
    # A sample that comes before a wait's deadline needs no wake-up: the loop's waits every tick
    # cost a Zenoh publication each when the waker published at every deadline (issue 16).
    import zenoh

    from fesloop.nodes.bus import NodeBus, ZenohSettings, free_port

    port = free_port()
    settings = ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",), gossip=False)
    with NodeBus("waiter", settings, namespace="waits", waits_on="answer", wake_period_s=0.05) as bus:
        # the waker's DELETEs go to this session's subscribers only: count them on a second one
        wake_ups = bus.session.declare_subscriber("waits/answer", zenoh.handlers.FifoChannel(4096))
        sender = ZenohSettings(listen=(), connect=(f"tcp/127.0.0.1:{port}",), gossip=False)
        with NodeBus("sender", sender, namespace="waits", publishes=("answer",)) as peer:
            deadline = time.monotonic() + 10
            while bus.receive(0) is None and time.monotonic() < deadline:  # until the route is up
                peer.put("answer", b"hello")
                time.sleep(0.01)
            while bus.receive(0.05) is not None:
                pass
            while wake_ups.try_recv() is not None:
                pass
            # a sample every 2 ms for 0.2 s, each waited for with a wait of 0.05 s: every wait is
            # answered, and the deadlines of earlier waits pass while later ones wait
            sending = threading.Thread(target=lambda: [(peer.put("answer", b"%d" % i), time.sleep(0.002))
                                                       for i in range(100)])
            sending.start()
            received, give_up = 0, time.monotonic() + 10
            while received < 100 and time.monotonic() < give_up:
                received += bus.receive(0.05) is not None  # None: a gap of 0.05 s (a loaded machine)
            sending.join()
            assert received == 100
            time.sleep(0.1)  # the waits' last deadlines pass with nobody waiting
            samples = []
            while (sample := wake_ups.try_recv()) is not None:
                samples.append(sample.kind)
            deletes = sum(1 for kind in samples if kind == zenoh.SampleKind.DELETE)
            assert deletes <= 2, samples  # a wait or two may be slow on a loaded machine, not dozens
            started = time.monotonic()
            assert bus.receive(0.03) is None  # unanswered: woken at its deadline, once
            assert 0.03 <= time.monotonic() - started < 1.0
            time.sleep(0.05)
            kinds = []
            while (sample := wake_ups.try_recv()) is not None:
                kinds.append(sample.kind)
            assert kinds.count(zenoh.SampleKind.DELETE) == 1, kinds
        wake_ups.undeclare()
