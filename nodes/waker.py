"""Wakes a node's thread that waits straight on a Zenoh FIFO channel (`NodeBus` ``waits_on``).

Zenoh's `Handler.recv()` blocks with no timeout (zenoh-python 1.x has `recv` and `try_recv`
only), so a loop that waits in it would never see its timer, its other inputs or a stop
request. The waker is a thread of ours that, at the time the loop's wait asked for (`arm`) and
whenever it is poked (something landed in the node's inbox), publishes a DELETE on the very key
the loop waits on, with ``allowed_destination=SESSION_LOCAL``: Zenoh delivers it only to this
session's subscribers, on the waker's thread, into the FIFO, and `recv()` returns. The loop
treats any DELETE there as "look at the clock and the inbox" (our publishers only ever PUT; a
DELETE from elsewhere is just one more wake-up). No Zenoh call runs in a Zenoh callback: a
callback only pokes (sets an event). The waker publishes only while the loop is waiting
(`arm` ... `disarm`): a FIFO full of wake-ups (a loop busy elsewhere, start-up) would block
Zenoh's receive thread.

It publishes nothing when the sample the loop waits for comes first, which is the normal case
of a tick: a wait whose time has moved on (the loop took a sample and waits again, for a later
time) ends the thread's own wait without a publication, and the thread is woken early only
when a wait asks for an earlier time than the one it sleeps to. Publishing at every period
and at times a wait no longer wanted cost each node a DELETE, a Zenoh delivery and a wake-up of
its loop several times a tick (measured: the stimulator at 1 kHz, one every 5 ms). Between two
waits the thread sleeps to the time the last one asked for, not for ever: the next wait, asking
for a later time as a loop's next wait mostly does, then needs no poke (a thread wake-up and a
GIL hand-over: in lockstep the stimulator's waker woke 0.31-0.45 times a tick before, 0.17
after, two interleaved runs each).
"""

from __future__ import annotations

import threading
import time

import zenoh

__all__ = ["Waker"]

_NEVER = float("inf")


class Waker:
    def __init__(self, session: zenoh.Session, key: str):
        self._publisher = session.declare_publisher(key, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self._poked = threading.Event()
        # _wake_at changes under the lock only: the thread clears the wait it fires for, never
        # one the loop armed in the meantime (that one would then never be woken)
        self._lock = threading.Lock()
        self._wanted = False  # a poke: wake the loop now
        self._wake_at = _NEVER  # monotonic s: when the loop's current wait wants waking (_NEVER: not waiting)
        self._last_wake_at = _NEVER  # what the last wait asked for: slept to while the loop is not waiting
        self._sleeps_to = _NEVER  # when the thread's current wait ends (monotonic s; 0 while it is awake)
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"waker {key}", daemon=True)
        self._thread.start()

    @property
    def armed(self) -> bool:
        return self._wake_at != _NEVER

    def arm(self, wake_at_s: float) -> None:
        """The loop is about to wait: wake it at `wake_at_s` (monotonic s) unless a sample comes
        first. Call before looking at the inbox, so that a poke after that look wakes the wait."""
        with self._lock:
            self._wake_at = self._last_wake_at = wake_at_s
            earlier = wake_at_s < self._sleeps_to
        if earlier:
            self._poked.set()  # the thread sleeps to a later time: reschedule it

    def disarm(self) -> None:
        """The loop's wait is over (it has a sample, or its time came)."""
        with self._lock:
            self._wake_at = _NEVER

    def poke(self) -> None:
        """Wake the loop now (any thread; no Zenoh call)."""
        self._wanted = True
        self._poked.set()

    def _run(self) -> None:
        poked, publisher, lock = self._poked, self._publisher, self._lock
        while True:
            with lock:
                wake_at = self._wake_at
                if wake_at == _NEVER and self._last_wake_at > time.monotonic():
                    wake_at = self._last_wake_at  # not waiting now: to where the last wait would have ended
                self._sleeps_to = wake_at
            poked.wait(None if wake_at == _NEVER else max(0.0, wake_at - time.monotonic()))
            with lock:
                self._sleeps_to = 0.0  # awake: an `arm` from now on is seen at the top, unpoked
            poked.clear()
            if self._closed:
                return
            fire = False
            with lock:
                if self._wanted:
                    self._wanted = False
                    fire = self._wake_at != _NEVER
                elif self._wake_at != _NEVER and time.monotonic() >= self._wake_at - 1e-6:
                    self._wake_at = _NEVER  # once per wait: the loop arms again if it waits on
                    fire = True
            if fire:
                publisher.delete()

    def close(self) -> None:
        """Stop the thread (call from the loop's thread, not while it waits) and undeclare."""
        self._closed = True
        self._poked.set()
        self._thread.join()
        self._publisher.undeclare()
