"""Who sent a command: the session key that signs the controller's activations, and the
Zenoh source of a sample.

Defence in depth for an open bus (no TLS, no access control): the launcher makes a random key
for each session and hands it to the controller host and the stimulator only, in the
environment (``FESLOOP_SESSION_KEY``, hex; never on a command line, never on the bus, never in
a recording). The controller host puts every activation with a Zenoh attachment holding
HMAC-SHA256(key, payload) (the standard library's `hmac`: a standard MAC, no crypto of our
own), and with Zenoh's source info (its publisher's id, and the message's seq). The stimulator,
given a key, acts only on activations whose tag verifies: a process without the key cannot
make one, and a copy of a signed one is refused as a replay (its seq is not new).

Zenoh's source info alone would not do: the publisher writes it, so any session can claim
another's id (tried: a third session's put with the controller's `SourceInfo` arrived with the
controller's zid), and a put without it carries none. It names the sender in ``leg/stim`` and
lets the stimulator hold to the one source it was following (`fesloop.nodes.command_gate`), also
where no key is set (a node started by hand, a test playing the controller).
"""

from __future__ import annotations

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


def tag(key: bytes, payload: bytes) -> bytes:
    """The attachment that signs `payload`."""
    return hmac.digest(key, payload, "sha256")[:TAG_BYTES]  # the one-shot C path: ~1 us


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
