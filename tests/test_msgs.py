"""fesloop.msgs: round trips, the JSON Schemas, strict decoding, wire compatibility, fuzzing, topics, speed."""

from __future__ import annotations

import functools
import io
import json
import math
import time

import jsonschema
import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from fesloop import msgs as M


def _names(cls) -> list[str]:
    return [f.name for f in msgspec.structs.fields(cls)]

T = 1_712_345_678_123_456_789
CH = M.Channel(level=0.5, pulse_width_us=250.0, current_ma=40.0, frequency_hz=40.0)
SAMPLES = [
    M.JointState(seq=0, stamp_ns=T, tick=0, hip=M.Joint(angle=0.1, velocity=-1.5),
                 knee=M.Joint(angle=-0.0, velocity=1e-300)),
    M.Reference(seq=3, stamp_ns=T, tick=3, hip=M.JointReference(angle=0.2, velocity=0.0, acceleration=-9.81),
                knee=M.JointReference(angle=1.2, velocity=0.5, acceleration=1e6)),
    M.Activation(seq=4, stamp_ns=T, tick=3, controller="pid", hip_flexor=0.0, hip_extensor=1.0, knee_flexor=0.25,
                 knee_extensor=0.999),
    M.Activation(seq=5, stamp_ns=T, tick=4, controller="mypkg.ctrl:Mine", hip_flexor=0.1, hip_extensor=0.2,
                 knee_flexor=0.3, knee_extensor=0.4, internals={"p": 0.1, "i": -2.5, "d": 0.0}),
    M.Stimulation(seq=6, stamp_ns=T, tick=3, hip_flexor=CH, hip_extensor=M.Channel(
        level=0.0, pulse_width_us=0.0, current_ma=0.0, frequency_hz=0.0), knee_flexor=CH, knee_extensor=CH,
        limited=True),
    M.StimulatorStatus(seq=1, stamp_ns=T, state="fault", faults=("watchdog: no activation for 25 ms", "lead off"),
                       counters={"clipped": 3, "watchdog": 1}),
    M.StimulatorStatus(seq=2, stamp_ns=T, state="idle", faults=(), counters={}),
    M.EStop(seq=0, stamp_ns=T, reason="Not-Aus gedrückt \u270b \"quoted\" \\ back", source="operator"),
    M.EStop(seq=1, stamp_ns=T, reason="clear", source="operator", reset=True),
    M.Diagnostics(seq=9, stamp_ns=T, node="controller",
                  period=M.PeriodStats(mean_us=1000.0, p50_us=999.5, p99_us=1400.25, max_us=5000.0),
                  late=1, missed=2, rejected=3, counters={"swaps": 1}),
    M.ControllerSwap(seq=0, stamp_ns=T, tick=500, from_controller="pid", to_controller="pid+feedforward",
                     accepted=False, reason="bumpless seeding failed"),
    # which command an output answers (added later: the older recording's have the defaults)
    M.Stimulation(seq=7, stamp_ns=T, tick=4, hip_flexor=CH, hip_extensor=CH, knee_flexor=CH, knee_extensor=CH,
                  limited=False, command_seq=5, command_source="pid@91afc68a6f59b33cd24930010a246e06:6",
                  cause="activation"),
]
_ids = [f"{i}-{type(m).__name__}" for i, m in enumerate(SAMPLES)]


@functools.cache
def _validator(cls):
    return jsonschema.Draft202012Validator(M.json_schema(cls))


def _valid_dict(cls) -> dict:
    return json.loads(M.encode(next(m for m in SAMPLES if type(m) is cls)))


def test_samples_cover_every_type():
    assert {type(m) for m in SAMPLES} == set(M.MESSAGE_TYPES) == set(M.TOPICS)


# --- round trip, encoding ------------------------------------------------------------------

@pytest.mark.parametrize("msg", SAMPLES, ids=_ids)
def test_round_trip_equals_the_original(msg):
    data = M.encode(msg)
    back = M.decode(type(msg), data)
    assert type(back) is type(msg)
    assert back == msg
    assert M.encode(back) == data


@pytest.mark.parametrize("msg", SAMPLES, ids=_ids)
def test_encoding_is_compact_utf8_json_in_definition_order(msg):
    data = M.encode(msg)
    assert isinstance(data, bytes)
    obj = json.loads(data.decode("utf-8"))
    assert data == json.dumps(obj, separators=(",", ":"), ensure_ascii=False).encode()
    assert list(obj) == _names(type(msg))
    assert obj["seq"] == msg.seq and obj["stamp_ns"] == msg.stamp_ns


def test_decoded_numbers_have_their_declared_type():
    data = b'{"seq":1,"stamp_ns":2,"tick":3,"hip":{"angle":0,"velocity":1},"knee":{"angle":-2,"velocity":0}}'
    m = M.decode(M.JointState, data)
    assert type(m.hip.angle) is float and m.hip.velocity == 1.0 and type(m.tick) is int
    a = M.decode(M.Activation, M.encode(SAMPLES[2]).replace(b'"hip_extensor":1.0', b'"hip_extensor":1'))
    assert type(a.hip_extensor) is float and a.internals == {}


def test_optional_fields_may_be_left_out():
    d = _valid_dict(M.EStop)
    del d["reset"]
    assert M.decode(M.EStop, json.dumps(d).encode()).reset is False
    d = _valid_dict(M.Activation)
    assert "internals" in d  # always written
    del d["internals"]
    assert M.decode(M.Activation, json.dumps(d).encode()).internals == {}
    assert _validator(M.Activation).is_valid(d)


def test_decode_accepts_bytes_like_and_whitespace():
    data = M.encode(SAMPLES[0])
    assert M.decode(M.JointState, bytearray(data)) == SAMPLES[0]
    assert M.decode(M.JointState, memoryview(data)) == SAMPLES[0]
    pretty = json.dumps(json.loads(data), indent=2).encode() + b"\n"
    assert M.decode(M.JointState, b"  " + pretty) == SAMPLES[0]


def test_decode_rejects_a_caller_bug_with_type_error():
    with pytest.raises(TypeError):
        M.decode(M.Joint, b"{}")  # not a message type
    with pytest.raises(TypeError):
        M.decode(M.JointState, M.encode(SAMPLES[0]).decode())  # str, not bytes
    with pytest.raises(TypeError):
        M.encode({"seq": 1})


def test_encode_accepts_exact_numpy_values():
    m = M.JointState(seq=np.int64(0), stamp_ns=np.uint64(T), tick=np.int32(0),
                     hip=M.Joint(angle=np.float64(0.1), velocity=np.float32(-1.5)),
                     knee=M.Joint(angle=np.float64(-0.0), velocity=np.float64(1e-300)))
    ref = M.Reference(seq=3, stamp_ns=T, tick=3, hip=M.JointReference(angle=0.2, velocity=0, acceleration=-9.81),
                      knee=SAMPLES[1].knee)  # an int for a float field
    assert M.encode(ref) == M.encode(SAMPLES[1])
    assert M.encode(m) == M.encode(SAMPLES[0])


def _replace(msg, path: str, value):
    head, _, rest = path.partition(".")
    if rest:
        return msgspec.structs.replace(msg, **{head: _replace(getattr(msg, head), rest, value)})
    return msgspec.structs.replace(msg, **{head: value})


@pytest.mark.parametrize("msg, path, value", [
    (SAMPLES[0], "hip.angle", math.nan),
    (SAMPLES[0], "knee.velocity", math.inf),
    (SAMPLES[0], "tick", -1),
    (SAMPLES[0], "seq", True),
    (SAMPLES[0], "seq", 1.0),
    (SAMPLES[0], "stamp_ns", 2**63),
    (SAMPLES[0], "hip", M.JointReference(angle=0.0, velocity=0.0, acceleration=0.0)),
    (SAMPLES[0], "hip.angle", "0.1"),
    (SAMPLES[2], "knee_extensor", 1.0000001),
    (SAMPLES[2], "hip_flexor", -1e-9),
    (SAMPLES[2], "internals", {"p": math.nan}),
    (SAMPLES[2], "controller", None),
    (SAMPLES[4], "knee_flexor.level", 2.0),
    (SAMPLES[4], "limited", np.bool_(True)),
    (SAMPLES[5], "state", "on"),
    (SAMPLES[5], "faults", ("ok", 3)),
    (SAMPLES[5], "counters", {"clipped": -1}),
    (SAMPLES[7], "reset", 1),
    (SAMPLES[9], "period.max_us", -0.5),
], ids=lambda v: v if isinstance(v, str) else None)
def test_encode_refuses_what_would_not_decode(msg, path, value):
    bad = _replace(msg, path, value)
    with pytest.raises(M.EncodeError) as e:
        M.encode(bad)
    assert e.value.field.startswith(path)
    assert path in str(e.value)
    with pytest.raises(M.EncodeError):
        M.validate(bad)
    assert M.validate(msg) is msg


# --- JSON Schema ---------------------------------------------------------------------------

@pytest.mark.parametrize("cls", M.MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_schema_is_draft_2020_12_and_describes_every_field(cls):
    schema = M.json_schema(cls)
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["title"] == M.schema_name(cls) == f"fesloop.msgs.{cls.__name__}"
    assert schema["additionalProperties"] is False
    assert list(schema["properties"]) == _names(cls)
    for name, prop in schema["properties"].items():
        assert prop["description"], name
    assert json.loads(M.schema_bytes(cls)) == schema


def test_schema_descriptions_carry_units():
    js = M.json_schema(M.JointState)["properties"]
    assert js["hip"]["properties"]["angle"]["description"].endswith("[rad]")
    assert js["knee"]["properties"]["velocity"]["description"].endswith("[rad/s]")
    assert M.json_schema(M.Reference)["properties"]["hip"]["properties"]["acceleration"]["description"].endswith(
        "[rad/s^2]")
    ch = M.json_schema(M.Stimulation)["properties"]["knee_extensor"]["properties"]
    assert ch["pulse_width_us"]["description"].endswith("[us]") and ch["current_ma"]["description"].endswith("[mA]")
    assert ch["level"]["minimum"] == 0.0 and ch["level"]["maximum"] == 1.0
    assert sorted(M.json_schema(M.StimulatorStatus)["properties"]["state"]["enum"]) == sorted(M.STIMULATOR_STATES)


@pytest.mark.parametrize("msg", SAMPLES, ids=_ids)
def test_schema_validates_the_encoded_json(msg):
    _validator(type(msg)).validate(json.loads(M.encode(msg)))


def test_schema_works_as_an_mcap_jsonschema():
    from mcap.reader import make_reader
    from mcap.writer import Writer

    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start()
    channels = {}
    for key, cls in M.topics().items():
        sid = writer.register_schema(M.schema_name(cls), M.SCHEMA_ENCODING, M.schema_bytes(cls))
        channels[cls] = writer.register_channel(key, M.MESSAGE_ENCODING, sid)
    for i, msg in enumerate(SAMPLES):
        writer.add_message(channels[type(msg)], log_time=T + i, data=M.encode(msg), publish_time=msg.stamp_ns,
                           sequence=msg.seq)
    writer.finish()
    buf.seek(0)
    back = []
    for schema, channel, message in make_reader(buf).iter_messages():
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        cls = M.message_type(channel.topic)
        assert schema.name == M.schema_name(cls)
        jsonschema.Draft202012Validator(json.loads(schema.data)).validate(json.loads(message.data))
        back.append(M.decode(cls, message.data))
    assert back == SAMPLES


# --- strict decoding -----------------------------------------------------------------------

def _set(d: dict, path: str, value):
    *heads, last = path.split(".")
    for h in heads:
        d = d[h]
    d[last] = value


def _delete(d: dict, path: str):
    *heads, last = path.split(".")
    for h in heads:
        d = d[h]
    del d[last]


_MISSING = object()
# (type, field path, replacement (or _MISSING to delete the field), schema can tell)
MALFORMED = [
    (M.JointState, "tick", _MISSING, True),
    (M.JointState, "seq", _MISSING, True),
    (M.JointState, "hip.velocity", _MISSING, True),
    (M.JointState, "extra", 1, True),
    (M.JointState, "hip.acceleration", 0.0, True),
    (M.JointState, "tick", True, True),
    (M.JointState, "tick", "3", True),
    (M.JointState, "tick", 3.5, True),
    (M.JointState, "tick", 3.0, False),  # JSON Schema counts 1.0 as an integer; the decoder does not
    (M.JointState, "tick", -1, True),
    (M.JointState, "seq", -1, True),
    (M.JointState, "stamp_ns", -5, True),
    (M.JointState, "stamp_ns", 2**63, True),
    (M.JointState, "hip.angle", "0.1", True),
    (M.JointState, "hip.angle", True, True),
    (M.JointState, "hip.angle", None, True),
    (M.JointState, "hip.angle", [0.1], True),
    (M.JointState, "knee", [0.1, 0.2], True),
    (M.JointState, "knee", None, True),
    (M.Reference, "knee.acceleration", {}, True),
    (M.Activation, "hip_flexor", 1.0000001, True),
    (M.Activation, "knee_extensor", -0.01, True),
    (M.Activation, "knee_flexor", 2, True),
    (M.Activation, "controller", 7, True),
    (M.Activation, "controller", _MISSING, True),
    (M.Activation, "internals", {"p": "x"}, True),
    (M.Activation, "internals", {"p": None}, True),
    (M.Activation, "internals", {"p": False}, True),
    (M.Activation, "internals", [1.0], True),
    (M.Stimulation, "knee_extensor.level", 1.5, True),
    (M.Stimulation, "hip_flexor.level", -0.5, True),
    (M.Stimulation, "hip_flexor.pulse_width_us", -1.0, True),
    (M.Stimulation, "hip_extensor.current_ma", "40", True),
    (M.Stimulation, "limited", 0, True),
    (M.Stimulation, "limited", "false", True),
    (M.StimulatorStatus, "state", "on", True),
    (M.StimulatorStatus, "state", "IDLE", True),
    (M.StimulatorStatus, "state", 1, True),
    (M.StimulatorStatus, "faults", "lead off", True),
    (M.StimulatorStatus, "faults", ["ok", 3], True),
    (M.StimulatorStatus, "counters", {"clipped": -1}, True),
    (M.StimulatorStatus, "counters", {"clipped": 1.5}, True),
    (M.StimulatorStatus, "counters", {"clipped": True}, True),
    (M.EStop, "reset", "yes", True),
    (M.EStop, "reset", 1, True),
    (M.EStop, "reason", None, True),
    (M.EStop, "source", _MISSING, True),
    (M.Diagnostics, "period.p99_us", -1.0, True),
    (M.Diagnostics, "rejected", -1, True),
    (M.Diagnostics, "node", _MISSING, True),
    (M.ControllerSwap, "accepted", None, True),
    (M.ControllerSwap, "to_controller", ["pid"], True),
]


def _case_id(case):
    cls, path, value, _ = case
    return f"{cls.__name__}.{path}={'missing' if value is _MISSING else repr(value)}"


@pytest.mark.parametrize("case", MALFORMED, ids=_case_id)
def test_malformed_field_raises_decode_error_naming_it(case):
    cls, path, value, schema_can_tell = case
    d = _valid_dict(cls)
    if value is _MISSING:
        _delete(d, path)
    else:
        _set(d, path, value)
    with pytest.raises(M.DecodeError) as e:
        M.decode(cls, json.dumps(d).encode())
    assert e.value.field.startswith(path), e.value
    assert path in str(e.value) and cls.__name__ in str(e.value)
    assert isinstance(e.value, ValueError)
    if schema_can_tell:
        assert not _validator(cls).is_valid(d)
    else:
        assert _validator(cls).is_valid(d)


@pytest.mark.parametrize("text", ["NaN", "Infinity", "-Infinity", "1e400", "-1e999"])
@pytest.mark.parametrize("path", ["hip.angle", "knee.velocity"])
def test_nan_and_infinity_are_rejected_naming_the_field(text, path):
    d = _valid_dict(M.JointState)
    _set(d, path, "@@")
    data = json.dumps(d).replace('"@@"', text).encode()
    with pytest.raises(M.DecodeError) as e:
        M.decode(M.JointState, data)
    assert e.value.field == path and path in str(e.value)


def test_non_finite_in_a_map_or_range_field_is_rejected():
    d = _valid_dict(M.Activation)
    for field, text in [("hip_flexor", "NaN"), ("internals", '{"p":Infinity}'), ("internals", '{"p":1e400}')]:
        _set(d, field, "@@")
        with pytest.raises(M.DecodeError) as e:
            M.decode(M.Activation, json.dumps(d).replace('"@@"', text).encode())
        assert e.value.field.startswith(field)
        _set(d, field, 0.5 if field == "hip_flexor" else {})


def test_duplicate_field_is_rejected():
    data = M.encode(SAMPLES[2])
    dup = data.replace(b'"hip_flexor":0.0', b'"hip_flexor":0.0,"hip_flexor":1.0')
    with pytest.raises(M.DecodeError) as e:
        M.decode(M.Activation, dup)
    assert e.value.field == "hip_flexor" and "duplicate" in str(e.value)
    nested = M.encode(SAMPLES[0]).replace(b'"angle":0.1', b'"angle":0.1,"angle":0.2')
    with pytest.raises(M.DecodeError, match="angle"):
        M.decode(M.JointState, nested)
    # a colon inside a string is no duplicate
    assert M.decode(M.Activation, M.encode(SAMPLES[3])) == SAMPLES[3]


def test_duplicate_field_is_rejected_in_bytes_another_writer_made():
    """Bytes that are not what `encode` writes take the slow path, which finds a repeated key
    whatever else differs: whitespace, an omitted optional field (that the duplicate would
    balance in a count of keys), an invalid first occurrence."""
    pretty = json.dumps(json.loads(M.encode(SAMPLES[2])), indent=2)
    with pytest.raises(M.DecodeError, match=r"Activation\.tick: duplicate field"):
        M.decode(M.Activation, pretty.replace('"tick": 3,', '"tick": 3, "tick": 4,').encode())
    estop = b'{"seq":0,"stamp_ns":1,"reason":"stop","reason":"never mind","source":"operator"}'  # no reset
    with pytest.raises(M.DecodeError, match=r"EStop\.reason: duplicate field"):
        M.decode(M.EStop, estop)
    first_invalid = M.encode(SAMPLES[2]).replace(b'"hip_flexor":0.0', b'"hip_flexor":7.0,"hip_flexor":0.0')
    with pytest.raises(M.DecodeError, match="hip_flexor"):
        M.decode(M.Activation, first_invalid)
    assert M.decode(M.Activation, pretty.encode()) == SAMPLES[2]


# What the previous codec (hand-written, before msgspec) put on the wire and in recordings:
# non-ASCII escaped, floats as Python's repr (1e-05, 1e+16). They decode to the same messages.
PREVIOUS_CODEC = [
    (b'{"seq":0,"stamp_ns":1712345678123456789,"reason":"Not-Aus gedr\\u00fcckt \\u270b \\"quoted\\" \\\\ back",'
     b'"source":"operator","reset":false}', SAMPLES[7]),
    (b'{"seq":7,"stamp_ns":1712345678123456789,"tick":7,"hip":{"angle":1.2e-05,"velocity":-2.5e-07},'
     b'"knee":{"angle":1e+16,"velocity":-1.7976931348623157e+308}}',
     M.JointState(seq=7, stamp_ns=T, tick=7, hip=M.Joint(angle=1.2e-05, velocity=-2.5e-07),
                  knee=M.Joint(angle=1e16, velocity=-1.7976931348623157e308))),
    (b'{"seq":5,"stamp_ns":1712345678123456789,"tick":4,"controller":"mypkg.ctrl:Mine","hip_flexor":1e-05,'
     b'"hip_extensor":0.2,"knee_flexor":0.0,"knee_extensor":1.0,"internals":{"p":1e+22,"i":-2.5}}',
     M.Activation(seq=5, stamp_ns=T, tick=4, controller="mypkg.ctrl:Mine", hip_flexor=1e-05, hip_extensor=0.2,
                  knee_flexor=0.0, knee_extensor=1.0, internals={"p": 1e22, "i": -2.5})),
]


@pytest.mark.parametrize("data, msg", PREVIOUS_CODEC,
                         ids=lambda v: type(v).__name__ if isinstance(v, M.Message) else None)
def test_what_the_previous_codec_wrote_still_decodes(data, msg):
    assert M.decode(type(msg), data) == msg
    assert json.loads(M.encode(msg)) == json.loads(data)  # the same JSON, written the new way


@pytest.mark.parametrize("data", [
    b"", b" ", b"\xff\xfe\x00", b"\x80abc", b"not json", b"{", b"}", b"[1, 2]", b"null", b"true", b"1", b'"text"',
    b"NaN", b"\xef\xbb\xbf{}", b'{"seq":1}garbage', b"[" * 100_000, b'{"a":' * 50_000, b'{"seq":1,"seq":' * 50_000,
    b'{"seq":1,"stamp_ns":2,"reason":"\xff","source":"x"}', b'{"seq":1,"stamp_ns":2,"reason":"\\ud800","source":"x"}',
    '{"seq": 1}'.encode("utf-16"), '{"seq": 1}'.encode("utf-32"), b'{"seq":1,"stamp_ns":2,"tick":3,"hip":{"angle":0.1',
])
def test_garbage_payload_raises_decode_error(data):
    """Bytes that are not JSON blame the payload, even where msgspec first met a bad field."""
    with pytest.raises(M.DecodeError) as e:
        M.decode(M.JointState, data)
    assert e.value.field == "payload" and str(e.value).startswith("JointState.payload: ")
    if data.strip():  # after a valid message, as trailing garbage
        with pytest.raises(M.DecodeError) as e:
            M.decode(M.JointState, M.encode(SAMPLES[0]) + data)
        assert e.value.field == "payload"


def test_an_integer_too_long_for_any_field_is_out_of_range():
    # JSON allows it (the stdlib's 4300-digit limit is its own); msgspec names the field
    with pytest.raises(M.DecodeError, match=r"JointState\.seq: integer value out of range"):
        M.decode(M.JointState, b'{"seq":' + b"1" * 5000 + b"}")
    with pytest.raises(M.DecodeError, match=r"JointState\.hip\.angle: number out of range"):
        M.decode(M.JointState, M.encode(SAMPLES[0]).replace(b'"angle":0.1', b'"angle":' + b"1" * 5000))


def test_empty_object_names_the_first_missing_field():
    with pytest.raises(M.DecodeError, match=r"JointState\.seq: missing field"):
        M.decode(M.JointState, b"{}")


def test_truncations_of_every_message_raise_decode_error():
    for msg in SAMPLES:
        data = M.encode(msg)
        for n in range(len(data)):
            with pytest.raises(M.DecodeError):
                M.decode(type(msg), data[:n])


def test_decode_error_is_the_only_error_type():
    assert issubclass(M.DecodeError, M.MessageError) and issubclass(M.EncodeError, M.MessageError)
    assert issubclass(M.MessageError, ValueError)
    e = M.DecodeError("JointState", "hip.angle", "expected a number")
    assert str(e) == "JointState.hip.angle: expected a number" and e.field == "hip.angle"


# --- fuzzing -------------------------------------------------------------------------------

_NAMES = sorted({name for cls in (*M.MESSAGE_TYPES, M.Joint, M.JointReference, M.Channel, M.PeriodStats)
                 for name in _names(cls)})
_scalars = (st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats() | st.text(max_size=8)
            | st.sampled_from(M.STIMULATOR_STATES))
json_values = st.recursive(
    _scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(_NAMES) | st.text(max_size=4), inner,
                                                                 max_size=6),
    max_leaves=12)
_fuzz = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _decodes_or_rejects(cls, data: bytes):
    """Decode; return the message or None for a DecodeError. Anything else fails the test."""
    try:
        return M.decode(cls, data)
    except M.DecodeError as e:
        assert e.field and str(e)
        return None


@_fuzz
@given(cls=st.sampled_from(M.MESSAGE_TYPES), data=st.binary(max_size=300))
def test_random_bytes_only_raise_decode_error(cls, data):
    _decodes_or_rejects(cls, data)


@_fuzz
@given(cls=st.sampled_from(M.MESSAGE_TYPES), value=json_values)
def test_random_json_only_raises_decode_error(cls, value):
    msg = _decodes_or_rejects(cls, json.dumps(value).encode())  # allow_nan: NaN/Infinity get through
    if msg is not None:
        assert M.decode(cls, M.encode(msg)) == msg


_SPLICES = st.sampled_from([b"NaN", b"-Infinity", b"1e999", b"1" * 30, b"1.0", b"true", b"null", b'"', b"\\", b":",
                            b",", b"{", b"}", b"[", b"]", b" ", b'\\u0000', b'\\ud800', b"\xff", b'"seq":1,',
                            b',"tick":2', b',"angle":0.5', b',"reset":true']) | st.binary(min_size=1, max_size=6)


def _keys_once(pairs):
    keys = [k for k, _ in pairs]
    assert len(keys) == len(set(keys)), f"accepted a key given twice: {keys}"
    return dict(pairs)


@_fuzz
@given(msg=st.sampled_from(SAMPLES), at=st.floats(0, 1), cut=st.integers(0, 8), splice=_SPLICES)
def test_spliced_bytes_only_raise_decode_error_and_never_pass_a_repeated_key(msg, at, cut, splice):
    """Bytes near a valid message (a piece cut out, a token put in): a DecodeError, or a message
    whose bytes the standard library reads with every key once, as the schema allows."""
    data = M.encode(msg)
    i = int(at * len(data))
    spliced = data[:i] + splice + data[i + cut:]
    back = _decodes_or_rejects(type(msg), spliced)
    event("decoded" if back is not None else "rejected")
    if back is not None:
        value = json.loads(spliced.decode("utf-8"), object_pairs_hook=_keys_once)
        _validator(type(msg)).validate(value)
        assert M.decode(type(msg), M.encode(back)) == back


@st.composite
def mutated(draw):
    """A valid encoded message with one field replaced by random JSON, deleted, or one added."""
    msg = draw(st.sampled_from(SAMPLES))
    d = json.loads(M.encode(msg))
    objects = [d] + [v for v in d.values() if isinstance(v, dict) and v]
    obj = draw(st.sampled_from(objects))
    how = draw(st.sampled_from(["replace", "replace", "replace", "delete", "add"]))
    if how == "add":
        obj[draw(st.text(min_size=1, max_size=5))] = draw(json_values)
    else:
        key = draw(st.sampled_from(sorted(obj)))
        if how == "delete":
            del obj[key]
        else:
            obj[key] = draw(_scalars | json_values)
    return type(msg), d


def _has_integral_float(v) -> bool:
    if isinstance(v, float):
        return math.isfinite(v) and v.is_integer()
    if isinstance(v, list):
        return any(map(_has_integral_float, v))
    if isinstance(v, dict):
        return any(map(_has_integral_float, v.values()))
    return False


def _same(encoded, original) -> bool:
    """Equal, except that an integer given for a number field may come back as its float."""
    if isinstance(original, dict):
        return isinstance(encoded, dict) and encoded.keys() == original.keys() and all(
            _same(encoded[k], original[k]) for k in original)
    if isinstance(original, (list, tuple)):
        return isinstance(encoded, list) and len(encoded) == len(original) and all(
            _same(e, o) for e, o in zip(encoded, original))
    if type(original) is int and type(encoded) is float:
        return encoded == float(original)
    return encoded == original and type(encoded) is type(original) or (
        isinstance(encoded, (int, float)) and not isinstance(encoded, bool) and encoded == original)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=mutated())
def test_decoder_and_schema_agree_on_mutated_messages(case):
    cls, d = case
    data = json.dumps(d).encode()
    msg = _decodes_or_rejects(cls, data)
    has_non_finite = "NaN" in data.decode() or "Infinity" in data.decode()
    schema_ok = not has_non_finite and _validator(cls).is_valid(d)
    if msg is not None:
        assert schema_ok, d
        defaults = {f.name: f.default if f.default_factory is msgspec.NODEFAULT else f.default_factory()
                    for f in msgspec.structs.fields(cls) if not f.required}
        # nothing lost or changed (1 == 1.0 here); an integer in a number field comes back as
        # the nearest float, which for |n| > 2**53 is not n itself (hypothesis found 2**53 + 1)
        assert _same(json.loads(M.encode(msg)), defaults | d), (json.loads(M.encode(msg)), defaults | d)
    event("decoded" if msg is not None else "rejected by both" if not schema_ok else "rejected, schema-valid")
    if msg is None and schema_ok:  # the one rule JSON Schema cannot state: 3.0 is not an integer
        with pytest.raises(M.DecodeError, match="expected an integer"):
            M.decode(cls, data)
        assert _has_integral_float(d)


def _values(t: msgspec.inspect.Type):
    """Valid values of a field, drawn from its declaration (msgspec.inspect: type and bounds)."""
    I = msgspec.inspect
    if isinstance(t, I.Metadata):  # a description
        return _values(t.type)
    if isinstance(t, I.IntType):
        return st.integers(t.ge, t.le)
    if isinstance(t, I.FloatType):
        return st.floats(t.ge, t.le, allow_nan=False, allow_infinity=False)
    if isinstance(t, I.BoolType):
        return st.booleans()
    if isinstance(t, I.StrType):
        return st.text(max_size=20)
    if isinstance(t, I.LiteralType):
        return st.sampled_from(t.values)
    if isinstance(t, I.VarTupleType):
        return st.lists(_values(t.item_type), max_size=3).map(tuple)
    if isinstance(t, I.DictType):
        return st.dictionaries(st.text(max_size=8), _values(t.value_type), max_size=4)
    if isinstance(t, I.StructType):
        return st.builds(t.cls, **{f.name: _values(f.type) for f in t.fields})
    raise AssertionError(f"no strategy for {t}")


def _strategy(cls):
    """Valid instances of a message type."""
    return _values(msgspec.inspect.type_info(cls))


@settings(max_examples=300, deadline=None)
@given(msg=st.one_of(*map(_strategy, M.MESSAGE_TYPES)))
def test_any_valid_message_round_trips_and_validates(msg):
    data = M.encode(msg)
    assert M.decode(type(msg), data) == msg
    _validator(type(msg)).validate(json.loads(data))


# --- topics --------------------------------------------------------------------------------

def test_topic_registry_matches_the_design():
    assert M.topics() == {
        "leg/joint_state": M.JointState, "leg/reference": M.Reference, "leg/activation": M.Activation,
        "leg/stim": M.Stimulation, "leg/stimulator/status": M.StimulatorStatus, "leg/estop": M.EStop,
        "leg/diagnostics": M.Diagnostics, "leg/controller/event": M.ControllerSwap,
    }
    assert M.DEFAULT_NAMESPACE == "leg"
    assert M.subscribe_all() == "leg/**"
    assert M.liveliness_key("plant-sim") == "leg/@node/plant-sim"


@pytest.mark.parametrize("namespace", ["leg", "lab2/leg", "rig_3"])
def test_topic_and_message_type_are_inverse(namespace):
    for cls in M.MESSAGE_TYPES:
        key = M.topic(cls, namespace)
        assert key.startswith(namespace + "/")
        assert M.message_type(key, namespace) is cls
        assert M.topic(SAMPLES[[type(m) for m in SAMPLES].index(cls)], namespace) == key


def test_unknown_keys_and_bad_namespaces():
    with pytest.raises(KeyError, match="leg/nope"):
        M.message_type("leg/nope")
    with pytest.raises(KeyError):
        M.message_type("other/joint_state")
    with pytest.raises(KeyError):
        M.message_type("leg/joint_state", "lab/leg")
    with pytest.raises(KeyError):
        M.topic(M.Joint)
    for bad in ["", "/leg", "leg/", "leg//x", "leg/*", "le$g", "leg/**", " leg", "@leg", 5]:
        with pytest.raises(ValueError, match="namespace"):
            M.topic(M.JointState, bad)
    with pytest.raises(ValueError, match="node name"):
        M.liveliness_key("a/*")


# --- speed ---------------------------------------------------------------------------------

def test_encode_decode_is_fast_enough():
    """A generous bound (10x the target of a microsecond each), in CPU time, which other load on
    the machine barely moves; benchmarks/bench_msgs.py measures the real figure."""
    msg, n = SAMPLES[0], 3000
    for _ in range(300):
        M.decode(M.JointState, M.encode(msg))
    best = math.inf
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(n):
            M.decode(M.JointState, M.encode(msg))
        best = min(best, (time.process_time() - t0) / n)
    assert best < 20e-6, f"{best * 1e6:.1f} us CPU per encode + decode"


def test_unchecked_encode_writes_the_checked_bytes_of_what_the_steps_build(tmp_path):
    """The nodes publish with check=False (validated once, on receipt): for every message the
    three steps build in a session, the bytes are those of the checked encode, so recordings do
    not change; and what the unchecked encode lets out that breaks the definition is refused by
    the receiver's strict decode (a NaN goes out as null)."""
    from fesloop.nodes.config import load_session
    from fesloop.nodes.steps import ControllerStep, PlantStep, StimulatorStep
    from session_configs import write_config

    config = load_session(write_config(tmp_path, duration_s=1.0))
    plant, controller, stimulator = PlantStep(config), ControllerStep(config), StimulatorStep(config)
    stimulator.activate()
    state, compared = plant.start(), 0
    for tick in range(100):
        activation, reference = controller.update(state)
        stimulation, status = stimulator.update(activation, tick * config.period_s)
        for msg in (state, activation, reference, stimulation, status, stimulator.status(force=True)):
            if msg is not None:
                assert M.encode(msg, check=False) == M.encode(msg)
                compared += 1
        state = plant.update(stimulation)
    assert compared >= 500
    for bad in (_replace(SAMPLES[0], "hip.angle", math.nan), _replace(SAMPLES[2], "knee_extensor", 1.5)):
        with pytest.raises(M.DecodeError):
            M.decode(type(bad), M.encode(bad, check=False))
    with pytest.raises(M.EncodeError):  # no JSON at all still refuses at once
        M.encode(_replace(SAMPLES[0], "hip.angle", object()), check=False)
