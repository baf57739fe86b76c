"""Process lifecycle shared by the nodes: SIGINT/SIGTERM ask a node to stop, never kill it.

A node's loop checks the returned event; its ``finally`` then does the safe thing (the
stimulator publishes zero output, the recorder finishes its file). `freeze_startup_heap` is
called once a node is built and warmed up, just before its loop; it also warms up the loop
statistics (`fesloop.nodes.stats`).
"""

from __future__ import annotations

import gc
import signal
import threading

from fesloop.nodes.stats import warm_up

__all__ = ["stop_on_signals", "freeze_startup_heap"]


def stop_on_signals() -> threading.Event:
    """An event that SIGINT or SIGTERM sets (installed for the main thread of this process)."""
    stop = threading.Event()

    def request_stop(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    return stop


def freeze_startup_heap() -> None:
    """Take everything allocated so far (imports, numba, the model, the bus) out of the cyclic
    garbage collector's sight, for good.

    A node holds about 110,000 tracked objects after start-up; a full collection of them took
    15-80 ms here (timed with gc.callbacks in each node), and Python starts one whenever enough
    objects have survived younger collections: one inside the loop would be a late tick. Frozen
    objects are never scanned again; what the loop allocates is still collected, and quickly
    (the loop keeps few objects). Call it before declaring liveliness: the plant starts ticking
    as soon as it sees every token.
    """
    warm_up()  # the loops' statistics, whose first call would cost 20 ms inside the loop
    gc.collect()
    gc.freeze()
