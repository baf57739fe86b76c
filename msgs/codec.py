"""JSON encoding and strict decoding of the message types, done by msgspec.

    encode(msg) -> bytes           compact UTF-8 JSON, fields in definition order
    decode(MessageType, data)      the message, or DecodeError naming the field
    validate(msg) -> msg           the checks of encode, without keeping the bytes

Decoding is strict: anything but exactly the definition is a `DecodeError` (non-UTF-8 or
non-JSON bytes, NaN/Infinity, a number too large for a float, a missing, unknown or duplicated
field, a wrong type -- a bool is not an integer, a string is not a number, 1.0 is not an
integer -- a value out of its range, an unknown state). A receiver counts and drops such a
message; nothing else is raised for bad bytes. JSON integers are accepted for float fields (and
become floats). The work is one `msgspec.json.Decoder(MessageType, strict=True)` per type,
built from the declarations in `fesloop.msgs.types`; the field path of an error is msgspec's
("hip.angle", "faults[1]", and "internals[...]" for a value in a map).

A key given twice: msgspec checks every occurrence and keeps the last, as Python's json and
JavaScript's JSON.parse do; a reader that keeps the first would see another message. So it is
refused here too, cheaply for what `encode` writes: the decoded message is encoded again
(about 0.4 us), and bytes equal to that have no key twice; other bytes (another writer,
whitespace, an older version's float format) are searched for a repeated key with the
standard library (a few us).

Encoding checks the same rules by decoding what it wrote with the same decoder, and refuses a
message that would not decode (`EncodeError` naming the field), so a NaN or an out-of-range
level never leaves the publisher. It accepts what converts exactly: numpy integers for int
fields, any real number (numpy floats too) for float fields; a bool field takes only True or
False (not numpy.bool_: write bool(x)).

Validated once: ``encode(msg, check=False)`` is msgspec's encoder alone (no decode-back), for
what a node's own step built from values it already holds to their ranges (`fesloop.nodes.node`
publishes that way). Every receiver decodes strictly, so nothing it writes is trusted
unchecked: a value out of range (or a NaN, which msgspec writes as null) is refused where it
arrives, and a stimulator answers a refused command with zero. For a message as the steps
build them (floats in float fields) the bytes are those of the checked encode, so a recording
is the same either way (``tests/test_msgs.py``); the check cost 3-8 us a message of the ~11 a
tick.

Speed: about a microsecond per encode and per decode of a JointState;
`benchmarks/bench_msgs.py` measures it against the stdlib json and the previous codec.
"""

from __future__ import annotations

import json
import math
import numbers
import operator
import re

import msgspec

from fesloop.msgs.types import MESSAGE_TYPES, Message

__all__ = ["MessageError", "DecodeError", "EncodeError", "encode", "decode", "validate"]


class MessageError(ValueError):
    """A message that breaks its definition.

    type_name: the message type; field: the dotted path of the offending field ("hip.angle"),
    or "payload" for the bytes as a whole; reason: what is wrong.
    """

    def __init__(self, type_name: str, field: str, reason: str):
        super().__init__(f"{type_name}.{field}: {reason}")
        self.type_name, self.field, self.reason = type_name, field, reason


class DecodeError(MessageError):
    """Received bytes that are not a valid message of the expected type: count and drop."""


class EncodeError(MessageError):
    """A message object that would not decode: it is not sent."""


def _exact_number(value):
    """msgspec's enc_hook: numbers that convert exactly (numpy's); anything else is refused."""
    if isinstance(value, numbers.Integral):  # not numpy.bool_, which is no Integral
        return operator.index(value)
    if isinstance(value, numbers.Real):
        return float(value)
    raise TypeError(f"{type(value).__name__} is not a JSON value")


_DECODERS = {cls: msgspec.json.Decoder(cls, strict=True) for cls in MESSAGE_TYPES}
_encode = msgspec.json.Encoder(enc_hook=_exact_number).encode
_canonical = msgspec.json.Encoder().encode  # of a decoded message: builtins only, no hook needed


# --- the public functions ------------------------------------------------------------------

def encode(msg: Message, check: bool = True) -> bytes:
    """The compact JSON of `msg` as UTF-8 bytes; EncodeError if a field breaks its definition.
    check=False: no check (see the module docstring: for messages our own code built)."""
    decoder = _DECODERS.get(type(msg))
    if decoder is None:
        raise TypeError(f"not a fesloop message type: {type(msg).__name__}")
    if not check:
        try:
            return _encode(msg)
        except (TypeError, ValueError, msgspec.MsgspecError) as error:  # a value no JSON carries
            field, reason = _bad_leaf(msg) or _where(error)
            raise EncodeError(type(msg).__name__, field, reason) from None
    try:
        # What a receiver would refuse is not sent: the same decoder decides. The bytes are those
        # of the decoded message, so a float field holding an int (or a numpy number) is written
        # as the float a receiver gets, and `decode` takes its fast path for every message sent.
        data = _canonical(decoder.decode(_encode(msg)))
    except (TypeError, ValueError, msgspec.MsgspecError) as error:  # ValueError: DecodeError, lone surrogates
        field, reason = _bad_leaf(msg) or _where(error)
        raise EncodeError(type(msg).__name__, field, reason) from None
    return data


def validate(msg: Message) -> Message:
    """Check every field of `msg` as `encode` does (EncodeError if one is wrong); return it."""
    encode(msg)
    return msg


def decode(cls: type[Message], data: bytes):
    """The message of type `cls` in `data` (UTF-8 JSON bytes, or anything `bytes()` takes but str/int).

    Raises DecodeError, naming the field, for anything that is not exactly a valid `cls`;
    TypeError only if `cls` is not a message type or `data` is not bytes-like (a caller's bug).
    """
    try:
        decoder = _DECODERS[cls]
    except (KeyError, TypeError):
        raise TypeError(f"not a fesloop message type: {cls!r}") from None
    if type(data) is not bytes:
        if isinstance(data, (str, int)):
            raise TypeError(f"decode takes bytes, not {type(data).__name__}")
        data = bytes(data)
    try:
        msg = decoder.decode(data)
    # ValidationError is a DecodeError; msgspec 0.18 raises UnicodeDecodeError for a bad key
    except (msgspec.DecodeError, UnicodeDecodeError, RecursionError) as error:
        raise _decode_error(cls, data, error) from None
    if _canonical(msg) != data:
        _refuse_duplicates(cls, data)
    return msg


# --- errors: msgspec's, in the words and paths of MessageError ------------------------------

_AT = re.compile(r"(.*?)(?: - at `\$\.?(.*)`)?", re.DOTALL)
_FIELD = re.compile(r"Object (missing required|contains unknown) field `(.*)`", re.DOTALL)
_TYPE = re.compile(r"`(int|float|str|bool|object|array|null)`")
_TYPE_NAMES = {"int": "an integer", "float": "a number", "str": "a string", "bool": "a boolean",
               "object": "an object", "array": "an array", "null": "null"}


def _key(k: str) -> str:
    """A JSON key as it appears in a field path: as is if it is a plain name, else quoted."""
    return k if k.isidentifier() else json.dumps(k)


def _decode_error(cls: type, data: bytes, error: Exception) -> DecodeError:
    """The DecodeError for bytes msgspec refused: a fault of the JSON as such (malformed,
    truncated, not UTF-8, nested too deeply) blames the payload, or the field that holds a NaN;
    else the first field that breaks the definition is named."""
    if isinstance(error, msgspec.ValidationError):  # msgspec stops at the first field it refuses:
        try:                                       # is the rest of the text JSON?
            msgspec.json.decode(data)
        except msgspec.ValidationError:  # a number out of range: the field's fault after all
            pass
        except (msgspec.DecodeError, UnicodeDecodeError, RecursionError) as malformed:
            error = malformed
    if isinstance(error, RecursionError):
        return DecodeError(cls.__name__, "payload", "nested too deeply")
    if isinstance(error, UnicodeDecodeError):
        return DecodeError(cls.__name__, "payload", "invalid UTF-8")
    field, reason = _json_constant(data) or _where(error)
    return DecodeError(cls.__name__, field, reason)


def _where(error: Exception) -> tuple[str, str]:
    """(field path, reason) of a msgspec error; "payload" when no field is to blame."""
    reason, path = _AT.fullmatch(str(error)).groups()
    path = path or ""
    named = _FIELD.fullmatch(reason)
    if named:
        field = f"{path}.{_key(named[2])}" if path else _key(named[2])
        return field, "missing field" if named[1] == "missing required" else "unknown field"
    if not isinstance(error, msgspec.ValidationError):
        path = ""  # malformed JSON, truncated, not UTF-8, ...: the bytes as a whole
    reason = _TYPE.sub(lambda m: _TYPE_NAMES[m[1]], reason)
    if not path and reason.startswith("Expected an object"):
        reason = "Expected a JSON object" + reason[len("Expected an object"):]
    if not reason[:2].isupper():  # "Expected ..." -> "expected ...", but "JSON is malformed" stays
        reason = reason[:1].lower() + reason[1:]
    return path or "payload", reason


class _Constant:
    """Stands in for NaN/Infinity while the standard library parses, so the field gets the blame."""

    def __init__(self, text: str):
        self.text = text


def _json_constant(data: bytes) -> tuple[str, str] | None:
    """Where NaN or Infinity sits in otherwise well-formed JSON (msgspec only says "malformed")."""
    if b"NaN" not in data and b"Infinity" not in data:
        return None
    try:
        value = json.loads(data.decode("utf-8"), parse_constant=_Constant)
    except (ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
        return None
    stack = [("", value)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, _Constant):
            return path or "payload", f"{value.text} is not allowed in JSON (not a finite number)"
        if isinstance(value, dict):
            items = [(f"{path}.{_key(k)}" if path else _key(k), v) for k, v in value.items()]
        elif isinstance(value, list):
            items = [(f"{path}[{i}]", v) for i, v in enumerate(value)]
        else:
            continue
        stack.extend(reversed(items))  # depth first, in the order of the text
    return None


class _Duplicate(Exception):
    def __init__(self, key: str):
        self.key = key


def _no_duplicates(pairs: list) -> None:
    seen = set()
    for k, _ in pairs:
        if k in seen:
            raise _Duplicate(k)
        seen.add(k)


def _refuse_duplicates(cls: type, data: bytes) -> None:
    """Slow path: bytes that are not what `encode` writes for their message. DecodeError naming
    a key given twice, if one is (its name only: the pairs hook does not know the path)."""
    try:
        json.loads(data.decode("utf-8"), object_pairs_hook=_no_duplicates)
    except _Duplicate as duplicate:
        raise DecodeError(cls.__name__, _key(duplicate.key), "duplicate field") from None
    except (ValueError, RecursionError) as error:  # msgspec read it; refuse what another reader cannot
        raise DecodeError(cls.__name__, "payload", f"not JSON to the standard library: {error}") from None


def _bad_leaf(msg: Message) -> tuple[str, str] | None:
    """The first value in `msg` that no JSON can carry (NaN, infinity, an object that is not
    an exact number, a lone surrogate), as (field path, reason); None if there is none."""
    stack: list = [("", msg)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, msgspec.Struct):
            items = [(f"{path}.{name}" if path else name, getattr(value, name)) for name in value.__struct_fields__]
        elif isinstance(value, dict):
            items = [(f"{path}.{_key(str(k))}", v) for k, v in value.items()]
        elif isinstance(value, (list, tuple)):
            items = [(f"{path}[{i}]", v) for i, v in enumerate(value)]
        elif isinstance(value, float):
            if not math.isfinite(value):
                return path, f"{float(value)!r} is not a finite number"
            continue
        elif isinstance(value, str):
            try:
                value.encode("utf-8")
            except UnicodeEncodeError as error:
                return path, f"not encodable as UTF-8 ({error.reason})"
            continue
        elif value is None or isinstance(value, int):
            continue
        else:
            try:
                number = _exact_number(value)
            except TypeError:
                kind = f"{type(value).__module__}.{type(value).__qualname__}"
                return path, f"{kind} {value!r} is not a JSON value (convert it: bool(x), int(x), ...)"
            if not math.isfinite(number):
                return path, f"{number!r} is not a finite number"
            continue
        stack.extend(reversed(items))
    return None
