"""Wakes a node's thread that waits straight on a Zenoh FIFO channel (`NodeBus` ``waits_on``).

Zenoh's `Handler.recv()` blocks with no timeout, so a loop that waits in it would never see its
timer, its other inputs or a stop request. The waker is a thread of ours that, every period,
at the deadline the loop's wait asked for (`wake_at`) and whenever it is poked (something
landed in the node's inbox), publishes a DELETE on the very key the loop waits on, with
``allowed_destination=SESSION_LOCAL``: Zenoh delivers it only to this session's subscribers, on
the waker's thread, into the FIFO, and `recv()` returns. The loop treats any DELETE there as
"look at the clock and the inbox" (our publishers only ever PUT; a DELETE from elsewhere is just
one more wake-up). No Zenoh call runs in a Zenoh callback: a callback only pokes (sets an
event). The waker publishes only while the loop has said it is waiting (`armed`): a FIFO full
of wake-ups (a loop busy elsewhere, start-up) would block Zenoh's receive thread.
"""

from __future__ import annotations

import threading
import time

import zenoh

__all__ = ["Waker"]


class Waker:
    def __init__(self, session: zenoh.Session, key: str, period_s: float):
        self.period_s = period_s
        self._publisher = session.declare_publisher(key, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self._poked = threading.Event()
        self._wanted = False  # a poke: wake the loop now
        self._deadline: float | None = None  # monotonic s: wake the loop then too
        self._next_wake = 0.0  # when the thread's current wait ends (monotonic s)
        self._closed = False
        self.armed = False  # set by the loop before it looks at its inbox and waits, cleared after
        self._thread = threading.Thread(target=self._run, name=f"waker {key}", daemon=True)
        self._thread.start()

    def poke(self) -> None:
        """Wake the loop now (any thread; no Zenoh call)."""
        self._wanted = True
        self._poked.set()

    def wake_at(self, deadline_s: float | None) -> None:
        """Wake the loop at `deadline_s` (monotonic s; None: at the period only). The thread is
        woken to reschedule only when that comes before the end of its current wait."""
        self._deadline = deadline_s
        if deadline_s is not None and deadline_s < self._next_wake:
            self._poked.set()

    def _run(self) -> None:
        while True:
            now = time.monotonic()
            deadline = self._deadline
            timeout = self.period_s if deadline is None else min(self.period_s, max(0.0, deadline - now))
            self._next_wake = now + timeout
            if self._deadline is not deadline and self._deadline is not None and self._deadline < self._next_wake:
                continue  # `wake_at` asked for an earlier one while we computed this
            self._poked.wait(timeout)
            self._poked.clear()
            if self._closed:
                return
            now = time.monotonic()
            due = self._wanted or now >= self._next_wake - 1e-6
            if deadline is not None and now >= deadline:
                self._deadline = None if self._deadline == deadline else self._deadline
            if not due:
                continue  # woken to reschedule for an earlier deadline
            self._wanted = False
            if self.armed:
                self._publisher.delete()

    def close(self) -> None:
        """Stop the thread (call from the loop's thread, not while it waits) and undeclare."""
        self._closed = True
        self._poked.set()
        self._thread.join()
        self._publisher.undeclare()
