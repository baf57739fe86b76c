"""The topic registry: which message type travels on which Zenoh key expression.

Keys are relative to a namespace, "leg" unless the session config says otherwise
(DESIGN.md, "Topics"): with namespace "lab2/leg" the joint states are on
"lab2/leg/joint_state". The recorder and the replayer map both ways:

    topic(JointState)                      -> "leg/joint_state"
    message_type("leg/joint_state")        -> JointState
    topics("leg")                          -> {"leg/joint_state": JointState, ...}
"""

from __future__ import annotations

from types import MappingProxyType

from fesloop.msgs.types import (Activation, ControllerSwap, Diagnostics, EStop, JointState, Message, Reference,
                                StimulatorStatus, Stimulation)

__all__ = ["DEFAULT_NAMESPACE", "TOPICS", "SWAP_KEY", "check_namespace", "topic", "message_type", "topics", "subscribe_all",
           "liveliness_key"]

DEFAULT_NAMESPACE = "leg"

TOPICS: MappingProxyType[type[Message], str] = MappingProxyType({
    JointState: "joint_state",
    Reference: "reference",
    Activation: "activation",
    Stimulation: "stim",
    StimulatorStatus: "stimulator/status",
    EStop: "estop",
    Diagnostics: "diagnostics",
    ControllerSwap: "controller/event",
})
"""Message type -> key relative to the namespace."""

SWAP_KEY = "controller/swap"
"""The controller host's queryable (relative to the namespace): a controller table in, a
`ControllerSwap` out (`fesloop swap`)."""

_BY_KEY = {key: cls for cls, key in TOPICS.items()}


def check_namespace(namespace: str) -> str:
    """Return `namespace` if it can prefix the keys, else raise ValueError naming it.

    A namespace is one or more '/'-separated chunks, none empty, without the Zenoh wildcard
    and reserved characters * $ ? # @.
    """
    return _chunks(namespace, "namespace")


def _chunks(value: str, what: str) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{what}: expected a non-empty string, got {value!r}")
    for chunk in value.split("/"):
        if not chunk or chunk != chunk.strip() or any(c in chunk for c in "*$?#@"):
            raise ValueError(f"{what} {value!r}: the parts between '/' must be non-empty, with no space at "
                             f"either end and none of * $ ? # @")
    return value


def topic(cls: type[Message] | Message, namespace: str = DEFAULT_NAMESPACE) -> str:
    """The key expression of a message type (or of a message's type)."""
    cls = cls if isinstance(cls, type) else type(cls)
    try:
        key = TOPICS[cls]
    except KeyError:
        raise KeyError(f"no topic for {cls.__name__}") from None
    return f"{check_namespace(namespace)}/{key}"


def message_type(key: str, namespace: str = DEFAULT_NAMESPACE) -> type[Message]:
    """The message type published on key expression `key`; KeyError naming the key if none is."""
    prefix = check_namespace(namespace) + "/"
    cls = _BY_KEY.get(key[len(prefix):]) if key.startswith(prefix) else None
    if cls is None:
        raise KeyError(f"no message type on {key!r} (namespace {namespace!r})")
    return cls


def topics(namespace: str = DEFAULT_NAMESPACE) -> dict[str, type[Message]]:
    """Every key expression of the namespace and its message type, in the topic table's order."""
    return {topic(cls, namespace): cls for cls in TOPICS}


def subscribe_all(namespace: str = DEFAULT_NAMESPACE) -> str:
    """The key expression that matches every topic of the namespace: "leg/**"."""
    return f"{check_namespace(namespace)}/**"


def liveliness_key(node: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """The key of a node's liveliness token: "leg/@node/<node>"."""
    _chunks(node, "node name")
    return f"{check_namespace(namespace)}/@node/{node}"
