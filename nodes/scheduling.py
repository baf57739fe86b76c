"""How a node of the loop asks the Linux scheduler for the CPU: SCHED_FIFO where permitted,
else short waits, which need no privileges.

`schedule_loop(priority)` is what the plant, the controller host and the stimulator call first:
with ``priority`` > 0 it asks for SCHED_FIFO at that priority (1-99), as a control loop on a
real rig runs (ros2_control's controller manager asks for SCHED_FIFO 50 the same way and goes
on without it when refused). That needs root with CAP_SYS_NICE, or an rtprio limit
(``ulimit -r``, /etc/security/limits.conf) of at least the priority. Refused, or with
priority 0, the node runs under the normal scheduler with `prefer_short_waits`. Linux's real-time
throttling (sched_rt_runtime_us, 95 % of each second by default) keeps a runaway FIFO node from
taking a CPU for good. Measured here (lockstep, 6000 ticks, recorder off, eight interleaved
pairs on the shared 2-core machine): SCHED_FIFO 50 was faster in seven, 1124-1706 ticks/s
(median 1315) against 1015-1263 (median 1204) under the normal scheduler; realtime at 100 Hz
(two pairs of 10 s) kept its period deviation p99 at 239-282 us against 325-367 us and its
state-to-stimulation latency max at 2.4-2.7 ms against 3.7-4.8 ms.

Short waits, the fallback:

Measured here (2 vCPUs shared with another engineer's fits, Linux 6.18): in our sessions the
nodes' threads waited longer for a CPU than they ran (schedstat). A node of the loop wakes for
one message, works ~100-200 us and sleeps again; under EEVDF a woken task with the default
request (1.4 ms here) may wait for the running task's request to end before it gets the CPU.
`prefer_short_waits` asks for a request (slice) of `SLICE_S` with ``sched_setattr``'s
``sched_runtime`` (Linux >= 6.12): a task with a short request has an early virtual deadline, so
it preempts a long-running task when it wakes. It does not get a larger share of the CPU (the
weights are untouched) and needs no privileges. Measured, realtime 100 Hz for 20 s with the
recorder, load 2.5-3.8, interleaved: the plant's tick period deviation p99 294 and 293 us with
it, 634 and 2339 us without; in lockstep the rate did not change measurably at load 4-5.

It is set before the Zenoh session opens, so Zenoh's threads (created later) inherit it. Where
the kernel refuses or does not know the call, nothing changes (the function returns False).

What else shares the CPUs with the loop (measured here, realtime 500 Hz with the recorder, a
SCHED_FIFO 99 probe thread beside it):
- A node's start-up (imports done, then its model, numba's cached code, the first collection)
  takes a CPU for a second or more. Run under SCHED_FIFO it takes it from whatever loop is
  running (another session's, on a shared machine), and three nodes starting at once can keep
  both CPUs in SCHED_FIFO long enough for Linux's real-time throttling (`sched_rt_runtime_us`)
  to stop every SCHED_FIFO thread of a CPU for the rest of its second: once, as a session
  started, the probe (priority 99) overslept by 99 ms, and the kernel logged "RT throttling
  activated" (six start-ups timed afterwards, three with this change and three without, showed
  nothing over 8 ms either way). So `fesloop.nodes.node.run_node` builds the node under the
  normal scheduler and asks for SCHED_FIFO only once it is built, just before its Zenoh session
  opens: start-up never counts against the loop's real-time budget.
- The recorder compresses and writes a chunk at every flush (up to a few ms of CPU). Started by
  a SCHED_FIFO process (a benchmark, `chrt -f 50 fesloop run`), it inherited the loop's own
  priority, and under SCHED_FIFO a thread of equal priority is never preempted: a loop node
  woken while the recorder held its CPU waited for it, unless the other CPU was free. It now
  receives at `schedule_below_loop` (its Zenoh threads: the loop's nodes preempt them the
  moment they wake, and normal tasks cannot starve them, which would make the senders wait in
  `put`, up to `WAIT_BEFORE_DROP_US`) and writes under the normal
  scheduler: its CPU is not taken from the loop, and does not count toward the real-time
  throttling budget that the loop's nodes share (95 % of each CPU, see above).
- What none of this removes: the probe alone, with nothing of ours running, oversleeps by 1-3 ms
  every few seconds (the machine's; a virtual machine's CPUs are not always its own), and more
  (5-16 ms) while other work loads the machine; a stall on the CPU that carries the tick is a
  late tick at 500 Hz and above.
"""

from __future__ import annotations

import ctypes
import os
import platform
import threading

__all__ = ["schedule_loop", "schedule_below_loop", "realtime_permitted", "use_realtime_priority",
           "use_normal_scheduler", "prefer_short_waits", "describe", "SLICE_S", "MAX_PRIORITY"]

SLICE_S = 100e-6  # the shortest request Linux accepts
MAX_PRIORITY = 99  # SCHED_FIFO priorities are 1-99 on Linux
_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}  # syscall numbers
_SCHED_FLAG_KEEP_POLICY = 0x08  # leave the policy (SCHED_OTHER, or what a user chose) alone


class _SchedAttr(ctypes.Structure):
    """struct sched_attr, version 0 (48 bytes): what every kernel with sched_setattr takes."""

    _fields_ = [("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32), ("sched_flags", ctypes.c_uint64),
                ("sched_nice", ctypes.c_int32), ("sched_priority", ctypes.c_uint32),
                ("sched_runtime", ctypes.c_uint64), ("sched_deadline", ctypes.c_uint64),
                ("sched_period", ctypes.c_uint64)]


def prefer_short_waits(slice_s: float = SLICE_S) -> bool:
    """Request a scheduler slice of `slice_s` for the calling thread and the threads it starts
    later. True if the kernel took it."""
    number = _SCHED_SETATTR.get(platform.machine())
    if number is None or not hasattr(os, "getpriority"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        nice = os.getpriority(os.PRIO_PROCESS, 0)  # kept: asking for a lower one would need privileges
        attr = _SchedAttr(size=ctypes.sizeof(_SchedAttr), sched_flags=_SCHED_FLAG_KEEP_POLICY, sched_nice=nice,
                          sched_runtime=int(slice_s * 1e9))
        return libc.syscall(number, 0, ctypes.byref(attr), 0) == 0
    except (OSError, AttributeError):
        return False


def use_realtime_priority(priority: int) -> bool:
    """Put the calling thread, and the threads it starts later, under SCHED_FIFO at `priority`
    (1-99). True if the kernel took it; False, with nothing changed, where it refused."""
    if not 0 < priority <= MAX_PRIORITY or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError:  # PermissionError without the privilege; EINVAL where the policy is unknown
        return False
    return True


def use_normal_scheduler() -> bool:
    """Put the calling thread, and the threads it starts later, under the normal scheduler if it
    runs under a real-time policy (inherited from a SCHED_FIFO parent). True if it is normal now."""
    if not hasattr(os, "sched_getscheduler"):
        return False
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # lowering needs no privilege
    except OSError:
        return False
    return True


def schedule_below_loop(loop_priority: int) -> int:
    """Schedule a thread that serves the loop and must never delay it (the recorder; before its
    Zenoh session opens): SCHED_FIFO one below `loop_priority` where permitted, else, and with a
    loop priority of 0 or 1, the normal scheduler, set explicitly rather than inherited. Returns
    the SCHED_FIFO priority obtained, 0 for the normal scheduler."""
    below = loop_priority - 1
    if below >= 1 and use_realtime_priority(below):
        return below
    use_normal_scheduler()
    return 0


def schedule_loop(priority: int) -> int:
    """Schedule a loop node's thread (before its Zenoh session opens: Zenoh's threads inherit
    it): SCHED_FIFO at `priority` where permitted, else short waits. Returns the SCHED_FIFO
    priority obtained, 0 for the normal scheduler."""
    if use_realtime_priority(priority):
        return priority
    prefer_short_waits()
    return 0


def realtime_permitted(priority: int) -> bool:
    """Whether this process may use SCHED_FIFO at `priority`, asked on a throwaway thread so
    that the caller's own scheduling does not change (Linux sets the policy per thread)."""
    answer = []
    probe = threading.Thread(target=lambda: answer.append(use_realtime_priority(priority)), name="sched probe")
    probe.start()
    probe.join()
    return bool(answer and answer[0])


def describe(priority: int) -> str:
    """What `schedule_loop`'s result means, for people: "SCHED_FIFO priority 50" or "normal"."""
    return f"SCHED_FIFO priority {priority}" if priority else "normal"
