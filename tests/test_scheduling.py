"""Who runs at which priority: the loop's nodes, the recorder below them, nothing inherited.

Real threads and real processes asking the real kernel; no timing (that is bench_loop.py's).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import pytest

from fesloop.analysis.recording import read_session
from fesloop.nodes.scheduling import (current_priority, lock_memory, realtime_permitted, schedule_below_loop,
                                      use_normal_scheduler, use_realtime_priority)
from session_configs import write_config


def in_thread(function):
    """`function()`'s result, run on a fresh thread (a policy is per thread: this one's stays)."""
    result = []
    errors = []

    def run():
        try:
            result.append(function())
        except BaseException as error:  # noqa: BLE001 - handed to the test's thread
            errors.append(error)

    thread = threading.Thread(target=run)
    thread.start()
    thread.join()
    if errors:
        raise errors[0]
    return result[0]


needs_fifo = pytest.mark.skipif(not realtime_permitted(50), reason="SCHED_FIFO is not permitted here")


@needs_fifo
def test_below_the_loop_is_one_priority_under_it_whatever_the_thread_ran_at():
    def check():
        assert use_realtime_priority(60)  # as a SCHED_FIFO parent would hand it down
        got = schedule_below_loop(50)
        return got, current_priority(), os.sched_getscheduler(0)

    assert in_thread(check) == (49, 49, os.SCHED_FIFO)


@needs_fifo
@pytest.mark.parametrize("loop_priority", [0, 1])
def test_below_a_loop_at_priority_0_or_1_is_the_normal_scheduler_even_from_sched_fifo(loop_priority):
    def check():
        assert use_realtime_priority(50)
        got = schedule_below_loop(loop_priority)
        return got, current_priority(), os.sched_getscheduler(0)

    assert in_thread(check) == (0, 0, os.SCHED_OTHER)


@needs_fifo
def test_the_normal_scheduler_replaces_an_inherited_sched_fifo_for_later_threads_too():
    def check():
        assert use_realtime_priority(40)
        assert use_normal_scheduler()
        return os.sched_getscheduler(0), in_thread(lambda: os.sched_getscheduler(0))

    assert in_thread(check) == (os.SCHED_OTHER, os.SCHED_OTHER)
    assert in_thread(use_normal_scheduler)  # already normal: nothing to do, and it says so


def test_locked_memory_holds_what_the_process_touches_afterwards():
    # in a process of its own: the test runner's memory is not to be locked
    code = ("from fesloop.nodes.scheduling import lock_memory\n"
            "locked = lock_memory()\n"
            "block = bytearray(16 << 20)\n"  # touched after the call: MCL_FUTURE | MCL_ONFAULT locks it
            "kb = [int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmLck:')][0]\n"
            "print(int(locked), kb)\n")
    locked, kb = map(int, subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                         check=True).stdout.split())
    with open("/proc/self/status") as status:
        capabilities = int(next(line for line in status if line.startswith("CapEff:")).split()[1], 16)
    if not capabilities >> 14 & 1:  # CAP_IPC_LOCK
        import resource

        if resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] != resource.RLIM_INFINITY:
            assert (locked, kb) == (0, 0)  # under a limit it is not tried: MCL_FUTURE would fail allocations
            return
    assert locked == 1
    assert kb >= 16 << 10


@pytest.mark.bus
@needs_fifo
def test_a_session_started_under_sched_fifo_keeps_its_recorder_below_the_loop(tmp_path):
    # `chrt -f 50 fesloop run`: the launcher, and whatever it starts, inherit SCHED_FIFO 50; the
    # recorder must not stay level with the loop's nodes (equal SCHED_FIFO priorities never
    # preempt each other: its flushes would hold up the tick)
    config = write_config(tmp_path, "inherited", mode="lockstep", duration_s=1.0)
    summary_path = tmp_path / "summary.json"
    completed = subprocess.run(["chrt", "-f", "50", sys.executable, "-m", "fesloop.cli", "run", str(config),
                                "--json", str(summary_path)], capture_output=True, text=True, timeout=180)
    assert completed.returncode == 0, completed.stderr + completed.stdout
    session = read_session(json.loads(summary_path.read_text())["recording"])
    priorities = {e.data["node"]: e.data["counters"]["realtime_priority"] for e in session.topic("diagnostics")}
    assert priorities == {"plant": 50, "controller": 50, "stimulator": 50, "recorder": 49}
