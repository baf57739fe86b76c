"""How a node of the loop asks the Linux scheduler for short waits, without privileges.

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
"""

from __future__ import annotations

import ctypes
import os
import platform

__all__ = ["prefer_short_waits", "SLICE_S"]

SLICE_S = 100e-6  # the shortest request Linux accepts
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

