"""Which received activations the stimulator acts on: the one controller it follows, once each,
in order. Pure: bytes and their provenance in, a decision out; no bus, no clock.

`CommandGate.admit(payload, attachment, source, following)` takes an activation's bytes, its
Zenoh attachment and source (`fesloop.nodes.provenance`) and whether the stimulator is
following a controller now (state "stimulating"), and returns the `Activation` to act on,
`MALFORMED` (bytes from the controller that are no activation: the core answers with zero), or
None (dropped: no output, the watchdog covers the gap). Checked in this order, each refusal
counted under its reason (`REASONS`)::

    unauthenticated   a session key is set and the attachment is not the payload's tag
    foreign_source    following, and the Zenoh source is not the one followed
    malformed         the bytes are no Activation (not JSON, wrong schema, NaN, out of range)
    replayed_seq      following, and seq is not above the last acted on
    stale_tick        following, and tick is below the last acted on
    future_tick       following, and tick is more than `max_tick_jump` above it
    stale_age         with `max_age_s` (realtime), older than that when it is taken: its stamp
                      against the caller's wall clock (`now_ns`). After a stall of the
                      stimulator (frozen shorter than Zenoh's lease, so nobody noticed), its
                      queue holds commands up to the stall's length old: none of them is a
                      command for now. Assumes the controller's clock agrees with this one
                      (one machine, or NTP/PTP), as the controller's own state timeout does.

While not following (armed and waiting, after a watchdog trip, a reset), the next activation
that passes the first three and answers a newer tick than the last one acted on (else:
stale_tick) becomes the one followed: its source and seq are where the checks start again. So
a controller restarted by hand (a new Zenoh source, seq from 0, the plant's current tick)
takes over once the watchdog has stopped the output, and never while the loop runs; a copy of
an old signed command, replayed from another session after a stop, does not. Without a key, a
stranger that speaks first after such a stop is followed too: the key (and Zenoh's access
control) closes that. The counters add up: ``received`` = the sum of the ``rejected_*`` counts +
what was handed on (the core counts those as accepted or blocked).
"""

from __future__ import annotations

from fesloop.msgs.codec import DecodeError, decode
from fesloop.msgs.types import Activation
from fesloop.nodes.provenance import authentic

__all__ = ["REASONS", "MALFORMED", "CommandGate"]

REASONS = ("unauthenticated", "foreign_source", "malformed", "replayed_seq", "stale_tick", "future_tick",
           "stale_age")

MALFORMED = object()
"""What the stimulator is handed for a command that failed to decode: it answers with zero."""


class CommandGate:
    """The checks of the module docstring; `counters` by reason, `reason` of the last refusal."""

    def __init__(self, key: bytes | None = None, max_tick_jump: int = 11, max_age_s: float | None = None):
        self.key = key
        self.max_tick_jump = max_tick_jump
        self.max_age_ns = None if max_age_s is None else int(max_age_s * 1e9)
        self.counters = {"received": 0, **{f"rejected_{reason}": 0 for reason in REASONS},
                         "rejected_unsigned_reset": 0}  # e-stop resets, counted by the node (not received)
        self.source: str | None = None  # the source followed
        self.last_seq = self.last_tick = -1
        self.reason = ""

    def admit(self, payload: bytes, attachment: bytes | None, source: str, following: bool,
              now_ns: int | None = None):
        self.counters["received"] += 1
        if self.key is not None and not authentic(self.key, payload, attachment):
            return self._refuse("unauthenticated")
        following = following and self.source is not None
        if following and source != self.source:
            return self._refuse("foreign_source")
        try:
            activation = decode(Activation, payload)
        except DecodeError:
            self._refuse("malformed")
            return MALFORMED
        if following:
            if activation.seq <= self.last_seq:
                return self._refuse("replayed_seq")
            if activation.tick < self.last_tick:
                return self._refuse("stale_tick")
            if activation.tick > self.last_tick + self.max_tick_jump:
                return self._refuse("future_tick")
        elif activation.tick <= self.last_tick:
            # a new source answers a newer joint state than the last command acted on; a copy
            # of an old signed command, replayed by another session after a stop, does not
            return self._refuse("stale_tick")
        if self.max_age_ns is not None and now_ns is not None and now_ns - activation.stamp_ns > self.max_age_ns:
            return self._refuse("stale_age")
        self.source, self.last_seq, self.last_tick = source, activation.seq, activation.tick
        return activation

    def _refuse(self, reason: str) -> None:
        self.counters[f"rejected_{reason}"] += 1
        self.reason = reason
        return None
