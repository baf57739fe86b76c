"""Who runs at which priority: the loop's nodes, the recorder below them, nothing inherited.

Real threads and real processes asking the real kernel; no timing (that is bench_loop.py's).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import pytest

from fesloop.analysis.recording import read_session
from fesloop.nodes.scheduling import (realtime_permitted, schedule_below_loop, use_normal_scheduler,
                                      use_realtime_priority)
from session_configs import write_config


def current_priority() -> int:
    """The calling thread's SCHED_FIFO priority, 0 under another policy."""
    return os.sched_getparam(0).sched_priority if os.sched_getscheduler(0) == os.SCHED_FIFO else 0


def thread_policies(pid: int) -> dict[int, tuple[int, int]]:
    """Each thread of process `pid`: (policy, SCHED_FIFO priority), from /proc (stat fields 41, 40)."""
    policies = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            fields = open(f"/proc/{pid}/task/{tid}/stat").read().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended meanwhile
            continue
        policies[int(tid)] = (int(fields[38]), int(fields[37]))
    return policies


def process_of(*words: str) -> int | None:
    """The pid of the process whose command line holds every one of `words`, or None."""
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            command = open(f"/proc/{pid}/cmdline", "rb").read().decode(errors="replace").split("\0")
        except OSError:
            continue
        if all(word in command for word in words):
            return int(pid)
    return None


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


@pytest.mark.bus
@needs_fifo
def test_a_session_started_under_sched_fifo_keeps_its_recorder_below_the_loop(tmp_path):
    # `chrt -f 50 fesloop run`: the launcher, and whatever it starts, inherit SCHED_FIFO 50; the
    # recorder must not stay level with the loop's nodes (equal SCHED_FIFO priorities never
    # preempt each other: its flushes held up the tick): it receives at 49 and writes normally
    config = write_config(tmp_path, "inherited", mode="realtime", duration_s=4.0)
    summary_path = tmp_path / "summary.json"
    process = subprocess.Popen(["chrt", "-f", "50", sys.executable, "-m", "fesloop.cli", "run", str(config),
                                "--json", str(summary_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen, recorder = {}, None
    try:
        deadline = time.monotonic() + 120
        while process.poll() is None and time.monotonic() < deadline:
            pid = process_of("recorder", str(config))
            if pid is not None:
                try:
                    policies = thread_policies(pid)
                except OSError:  # it ended meanwhile
                    policies = {}
                # the writer is normal by now: its Zenoh session is open. The fullest view is kept,
                # not the last: at the session's end the Zenoh threads go before the writer does
                if policies.get(pid, (None,))[0] == os.SCHED_OTHER and len(policies) > max(1, len(seen)):
                    seen, recorder = policies, pid
            time.sleep(0.2)
        stdout, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 0, stderr + stdout
    assert recorder is not None, "the recorder's writer never ran under the normal scheduler"
    assert seen.pop(recorder) == (os.SCHED_OTHER, 0)  # its main thread, the writer
    # its Zenoh threads (numpy's OpenBLAS starts one at import, before, which keeps the parent's)
    assert list(seen.values()).count((os.SCHED_FIFO, 49)) >= 3
    session = read_session(json.loads(summary_path.read_text())["recording"])
    priorities = {e.data["node"]: e.data["counters"]["realtime_priority"] for e in session.topic("diagnostics")}
    assert priorities == {"plant": 50, "controller": 50, "stimulator": 50, "recorder": 49}
