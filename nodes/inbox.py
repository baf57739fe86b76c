"""A node's inbox: Zenoh callback threads put, the node's own thread waits with a timeout.

Not `queue.SimpleQueue`: its `get(timeout=...)`, when a signal interrupts the wait and the
handler returns after the deadline, recomputes a negative timeout and then waits forever (a
negative timeout means "block" to the lock underneath; CPython's ``_queuemodule.c``, 3.11 to
3.13 at least). A node's loop waits in its inbox nearly all the time and stops on SIGTERM: one
`fesloop demo` in seven lost its stimulator that way (it never woke again; the launcher killed
it after 15 s). `threading.Lock.acquire(timeout=...)` checks for exactly that case, so the wait
here is a lock that a put releases; it costs what SimpleQueue costs (~18 us a hand-off and back,
measured). `tests/test_node_stop.py` makes the race certain.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Generic, TypeVar

__all__ = ["Inbox"]

T = TypeVar("T")


class Inbox(Generic[T]):
    """FIFO of items from any number of threads to one consumer thread."""

    def __init__(self):
        self._items: collections.deque[T] = collections.deque()
        # unlocked = "items may be waiting": a put releases it, the consumer takes it to wait
        self._ready = threading.Lock()
        self._ready.acquire()

    def put(self, item: T) -> None:
        self._items.append(item)
        try:
            self._ready.release()
        except RuntimeError:  # already released by an earlier put that the consumer has not seen
            pass

    def get(self, timeout_s: float | None) -> T | None:
        """The oldest item, waiting at most timeout_s (None: forever; <= 0: no wait); None if none came."""
        items = self._items
        if items:
            return items.popleft()
        if timeout_s is not None and timeout_s <= 0:
            return None
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            # a release left over from items already taken wakes us with nothing to take: wait again
            if not self._ready.acquire(True, -1 if timeout_s is None else timeout_s):
                return None
            if items:
                return items.popleft()
            if deadline is not None:
                timeout_s = deadline - time.monotonic()
                if timeout_s <= 0:
                    return None
