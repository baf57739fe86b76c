"""Message types of the fesloop topics, their JSON encoding and JSON Schemas.

One definition per message (`types`: a frozen `msgspec.Struct` whose annotations give each
field's type, range, description and unit); msgspec's strict decoder, its encoder and its JSON
Schemas are built from it (`codec`, `schema`). `topics` maps message types to Zenoh key
expressions under a namespace ("leg" by default). A receiver does::

    try:
        state = decode(JointState, sample.payload.to_bytes())
    except DecodeError:
        rejected += 1          # counted and dropped, never acted on

Units: SI (rad, rad/s, rad/s^2) unless the field name says otherwise (_ns, _us, _ma, _hz);
activations and levels in [0, 1]; muscles in `fesloop.leg.layout.MUSCLES` order.
"""

from fesloop.msgs.codec import DecodeError, EncodeError, MessageError, decode, encode, validate
from fesloop.msgs.schema import MESSAGE_ENCODING, SCHEMA_ENCODING, json_schema, schema_bytes, schema_name
from fesloop.msgs.topics import (DEFAULT_NAMESPACE, TOPICS, check_namespace, liveliness_key, message_type,
                                 subscribe_all, topic, topics)
from fesloop.msgs.types import (INT_MAX, MESSAGE_TYPES, STIMULATOR_STATES, Activation, Channel, ControllerSwap,
                                Diagnostics, EStop, Joint, JointReference, JointState, Message, PeriodStats,
                                Reference, StimulatorState, StimulatorStatus, Stimulation)

__all__ = [
    # types
    "Message", "Joint", "JointState", "JointReference", "Reference", "Activation", "Channel", "Stimulation",
    "StimulatorState", "STIMULATOR_STATES", "StimulatorStatus", "EStop", "PeriodStats", "Diagnostics",
    "ControllerSwap", "MESSAGE_TYPES", "INT_MAX",
    # codec
    "encode", "decode", "validate", "MessageError", "DecodeError", "EncodeError",
    # schema
    "json_schema", "schema_bytes", "schema_name", "SCHEMA_ENCODING", "MESSAGE_ENCODING",
    # topics
    "DEFAULT_NAMESPACE", "TOPICS", "topic", "message_type", "topics", "subscribe_all", "liveliness_key",
    "check_namespace",
]
