"""The message types of the fesloop topics: one definition each (DESIGN.md, "Topics").

Conventions (``docs/MODEL.md``): angles in rad with flexion positive (hip: thigh from the downward
vertical; knee: shank relative to the thigh, 0 = full extension), angular velocities rad/s,
activations and stimulation levels in [0, 1], muscles in the order hip_flexor, hip_extensor,
knee_flexor, knee_extensor (`fesloop.leg.layout.MUSCLES`).

Every message starts with `seq` (per publisher, +1 per message, so a reader counts losses from
the gaps) and `stamp_ns` (the sender's clock when it made the message; the recorder stores it
as MCAP publish_time). A tick is the sample number of the joint-state source, 0 at the start
of a session; messages that answer a joint state carry the tick they answer.

Messages are immutable, keyword-only `msgspec.Struct`s: ``JointState(seq=0, stamp_ns=t,
tick=0, hip=Joint(angle=0.1, velocity=0.0), knee=Joint(angle=0.2, velocity=0.0))``; a copy
with one field changed is ``msgspec.structs.replace(msg, tick=1)``. Each field's annotation is
its whole definition: the type, the range (`msgspec.Meta` ge/le) and the description with the
unit in brackets. The strict decoder and the JSON Schemas (`fesloop.msgs.codec`,
`fesloop.msgs.schema`) are msgspec's, read from these declarations. Building a message checks
nothing (publishers pay once, in `encode`, which refuses a message that would not decode).

Kinds of fields: an integer is in [0, INT_MAX] (ticks, sequence numbers, stamps, counts); a
float is finite (JSON has no NaN or infinity, and a number too large for a float is refused);
`Literal` strings are a closed set; a field with a default may be left out of the JSON.
"""

from __future__ import annotations

from typing import Annotated, Literal, get_args

from msgspec import Meta, Struct, field

__all__ = [
    "INT_MAX", "Message", "Joint", "JointState", "JointReference", "Reference", "Activation", "Channel",
    "Stimulation", "StimulationCause", "STIMULATION_CAUSES", "StimulatorState", "STIMULATOR_STATES", "StimulatorStatus", "EStop", "PeriodStats",
    "Diagnostics", "ControllerSwap", "MESSAGE_TYPES",
]

INT_MAX = 2**63 - 1
"""Largest integer a message carries (int64), so every value fits a C or MCAP field."""


def doc(text: str) -> Meta:
    """A field's description, as the JSON Schema shows it: "joint angle [rad]"."""
    return Meta(description=text)


Count = Annotated[int, Meta(ge=0, le=INT_MAX)]
"""Ticks, sequence numbers, stamps and event counts: an integer in [0, INT_MAX]."""
Fraction = Annotated[float, Meta(ge=0.0, le=1.0)]
"""Activations and stimulation levels: 0 = off, 1 = full."""
NonNegative = Annotated[float, Meta(ge=0.0)]


class _Record(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, gc=False):
    """Frozen, keyword-only, no unknown fields in the JSON; gc=False: a message holds numbers,
    strings and other records only, never a cycle. (kw_only is not inherited: every class
    below repeats it.)"""


class Message(_Record, kw_only=True):
    """Fields every message carries."""

    seq: Annotated[Count, doc("sequence number of this publisher, +1 per message; a gap is a loss")]
    stamp_ns: Annotated[Count, doc("sender's clock when the message was made [ns]")]


# --- leg/joint_state ------------------------------------------------------------------------

class Joint(_Record, kw_only=True):
    """Measured angle and angular velocity of one joint."""

    angle: Annotated[float, doc("joint angle, flexion positive [rad]")]
    velocity: Annotated[float, doc("angular velocity, flexion positive [rad/s]")]


class JointState(Message, kw_only=True):
    """The leg's joint angles and velocities at one tick (from the plant or a sensor)."""

    tick: Annotated[Count, doc("sample number of the joint-state source, 0 at the start of the session")]
    hip: Annotated[Joint, doc("hip: thigh from the downward vertical")]
    knee: Annotated[Joint, doc("knee: shank relative to the thigh, 0 = full extension")]


# --- leg/reference --------------------------------------------------------------------------

class JointReference(_Record, kw_only=True):
    """Desired motion of one joint."""

    angle: Annotated[float, doc("desired joint angle, flexion positive [rad]")]
    velocity: Annotated[float, doc("desired angular velocity [rad/s]")]
    acceleration: Annotated[float, doc("desired angular acceleration [rad/s^2]")]


class Reference(Message, kw_only=True):
    """The trajectory the controller tracks, sampled at one tick."""

    tick: Annotated[Count, doc("tick the reference is for")]
    hip: Annotated[JointReference, doc("desired hip motion")]
    knee: Annotated[JointReference, doc("desired knee motion")]


# --- leg/activation -------------------------------------------------------------------------

class Activation(Message, kw_only=True):
    """The controller's activation command per muscle, answering one joint state."""

    tick: Annotated[Count, doc("tick of the joint state this answers")]
    controller: Annotated[str, doc("name of the controller that computed it, e.g. pid")]
    hip_flexor: Annotated[Fraction, doc("activation of the hip flexor, 0 = off, 1 = full [-]")]
    hip_extensor: Annotated[Fraction, doc("activation of the hip extensor, 0 = off, 1 = full [-]")]
    knee_flexor: Annotated[Fraction, doc("activation of the knee flexor, 0 = off, 1 = full [-]")]
    knee_extensor: Annotated[Fraction, doc("activation of the knee extensor, 0 = off, 1 = full [-]")]
    internals: Annotated[dict[str, float], doc("controller internals by name (e.g. PID terms p, i, d), numbers "
                                               "only, in the units the controller documents")] = field(
        default_factory=dict)


# --- leg/stim -------------------------------------------------------------------------------

class Channel(_Record, kw_only=True):
    """What one stimulation channel delivered."""

    level: Annotated[Fraction, doc("stimulation level u, 0 = off, 1 = full [-]")]
    pulse_width_us: Annotated[NonNegative, doc("pulse width [us]")]
    current_ma: Annotated[NonNegative, doc("pulse amplitude [mA]")]
    frequency_hz: Annotated[NonNegative, doc("pulse frequency [Hz]")]


StimulationCause = Literal["", "activation", "malformed", "watchdog", "estop", "reset", "stop", "device"]
STIMULATION_CAUSES: tuple[str, ...] = get_args(StimulationCause)


class Stimulation(Message, kw_only=True):
    """The stimulation delivered per muscle channel, after the safety limits."""

    tick: Annotated[Count, doc("tick of the activation this delivered")]
    hip_flexor: Annotated[Channel, doc("hip flexor channel")]
    hip_extensor: Annotated[Channel, doc("hip extensor channel")]
    knee_flexor: Annotated[Channel, doc("knee flexor channel")]
    knee_extensor: Annotated[Channel, doc("knee extensor channel")]
    limited: Annotated[bool, doc("true if a safety limit or the e-stop latch changed the commanded output")]
    # which command this output answers, so that a recording explains what it shows (defaults:
    # recordings made before these fields decode, with "" for "not recorded")
    command_seq: Annotated[Count, doc("seq of the activation this output answers: the newest the stimulator acted "
                                      "on (0 before any)")] = 0
    command_source: Annotated[str, doc("who sent that activation: the controller's name, and after @ its Zenoh "
                                       "source (session id:entity id) when the sample carried one")] = ""
    cause: Annotated[StimulationCause, doc("why this output: activation (it answers command_seq), malformed (a "
                                           "command that failed to decode: zero), watchdog, estop, reset, stop (the "
                                           "node stopping), device (the stimulator device failed); empty in "
                                           "recordings made before")] = ""


# --- leg/stimulator/status ------------------------------------------------------------------

StimulatorState = Literal["idle", "armed", "stimulating", "stopped", "fault"]
STIMULATOR_STATES: tuple[str, ...] = get_args(StimulatorState)


class StimulatorStatus(Message, kw_only=True):
    """The stimulator interface's state, active faults and event counters."""

    state: Annotated[StimulatorState, doc("idle, armed, stimulating, stopped (e-stop latched) or fault")]
    faults: Annotated[tuple[str, ...], doc("active faults, one line each; empty when healthy")]
    counters: Annotated[dict[str, Count], doc("event counts since start by name, e.g. clipped, watchdog")]


# --- leg/estop ------------------------------------------------------------------------------

class EStop(Message, kw_only=True):
    """Emergency stop: latches the stimulator to zero output until a message with reset=true."""

    reason: Annotated[str, doc("why the stop was sent")]
    source: Annotated[str, doc("who sent it: node or operator name")]
    reset: Annotated[bool, doc("true clears the latch instead of setting it")] = False


# --- leg/diagnostics ------------------------------------------------------------------------

class PeriodStats(_Record, kw_only=True):
    """Statistics of a node's loop period over the last report interval."""

    mean_us: Annotated[NonNegative, doc("mean period [us]")]
    p50_us: Annotated[NonNegative, doc("median period [us]")]
    p99_us: Annotated[NonNegative, doc("99th percentile of the period [us]")]
    max_us: Annotated[NonNegative, doc("longest period [us]")]


class Diagnostics(Message, kw_only=True):
    """A node's health, published at 1 Hz."""

    node: Annotated[str, doc("name of the node")]
    period: Annotated[PeriodStats, doc("loop period over the last interval")]
    late: Annotated[Count, doc("answers that arrived after their deadline, since start")]
    missed: Annotated[Count, doc("answers that never arrived (timeouts), since start")]
    rejected: Annotated[Count, doc("received messages dropped because they failed to decode, since start")]
    counters: Annotated[dict[str, Count], doc("other event counts since start by name")]


# --- leg/controller/event -------------------------------------------------------------------

class ControllerSwap(Message, kw_only=True):
    """A request to swap the running controller, and whether the host did it."""

    tick: Annotated[Count, doc("tick at which the swap took effect or was refused")]
    from_controller: Annotated[str, doc("controller running before")]
    to_controller: Annotated[str, doc("controller asked for")]
    accepted: Annotated[bool, doc("true if the host swapped")]
    reason: Annotated[str, doc("why it was refused, or a note; empty if there is nothing to say")]


MESSAGE_TYPES: tuple[type[Message], ...] = (JointState, Reference, Activation, Stimulation, StimulatorStatus, EStop,
                                            Diagnostics, ControllerSwap)
"""Every message type, in the order of DESIGN.md's topic table."""
