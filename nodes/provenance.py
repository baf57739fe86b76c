"""Who sent a command: the session key that signs the controller's activations, and the
Zenoh source of a sample.

Defence in depth for an open bus (no TLS, no access control): the launcher makes a random key
for each session and hands it to the controller host and the stimulator only, in the
environment (``FESLOOP_SESSION_KEY``, hex; never on a command line, never on the bus, never in
a recording). The controller host puts every activation with a Zenoh attachment holding
HMAC-SHA256(key, payload), and with Zenoh's source info (its publisher's id, and the message's
seq). The stimulator, given a key, acts only on activations whose tag verifies: a process
without the key cannot make one, and a copy of a signed one is refused as a replay (its seq is
not new). The MAC is a standard one, no crypto of our own: RFC 2104's construction on hashlib's
SHA-256, with the key's two padded blocks hashed once per key as its section 4 suggests, so
that a tag costs two short hashes. It equals the standard library's `hmac.digest` (tested) at
about half its CPU here: 2.8 against 4.9 us back to back, 17 against 36 us after 1 ms of idle;
the controller tags and the stimulator checks every activation on the loop's critical path.

Zenoh's source info alone would not do: the publisher writes it, so any session can claim
another's id (tried: a third session's put with the controller's `SourceInfo` arrived with the
controller's zid), and a put without it carries none. It names the sender in ``leg/stim`` and
lets the stimulator hold to the one source it was following (`fesloop.nodes.command_gate`), also
where no key is set (a node started by hand, a test playing the controller).
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import os
import secrets

__all__ = ["KEY_ENV", "TAG_BYTES", "new_session_key", "session_key", "tag", "authentic", "source_name"]

KEY_ENV = "FESLOOP_SESSION_KEY"
TAG_BYTES = 16  # HMAC-SHA256 truncated to 128 bits (RFC 2104 section 5 allows half the hash or more)


def new_session_key() -> str:
    """A fresh random key, hex (32 bytes), for `KEY_ENV`."""
    return secrets.token_hex(32)


def session_key(environ=os.environ) -> bytes | None:
    """The session key from `KEY_ENV`, or None when it is not set (or not hex: then no key,
    and the node says so where it starts)."""
    text = environ.get(KEY_ENV, "")
    try:
        return bytes.fromhex(text) or None
    except ValueError:
        return None


_BLOCK = 64  # SHA-256's block, bytes


@functools.lru_cache(maxsize=8)
def _pads(key: bytes):
    """SHA-256 states that have hashed the key's inner and outer padded blocks (RFC 2104)."""
    block = (hashlib.sha256(key).digest() if len(key) > _BLOCK else key).ljust(_BLOCK, b"\0")
    return (hashlib.sha256(bytes(b ^ 0x36 for b in block)), hashlib.sha256(bytes(b ^ 0x5C for b in block)))


def tag(key: bytes, payload: bytes) -> bytes:
    """The attachment that signs `payload`: HMAC-SHA256(key, payload), truncated."""
    inner_pad, outer_pad = _pads(key)
    inner = inner_pad.copy()
    inner.update(payload)
    outer = outer_pad.copy()
    outer.update(inner.digest())
    return outer.digest()[:TAG_BYTES]


def authentic(key: bytes, payload: bytes, attachment: bytes | None) -> bool:
    """True if `attachment` is the tag of `payload` under `key` (compared in constant time)."""
    return attachment is not None and hmac.compare_digest(tag(key, payload), attachment)


def source_name(sample) -> str:
    """A Zenoh sample's source as "<session zid>:<entity id>", or "" when it carries none."""
    info = sample.source_info
    if info is None:
        return ""
    source = info.source_id
    return f"{source.zid}:{source.eid}"
