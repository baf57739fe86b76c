"""One schema mechanism for every TOML table, and its one error format.

A table is declared once, beside its owner, as a `Table` (a frozen msgspec ``Struct`` that
refuses unknown keys) whose fields carry their type, bounds, unit and doc::

    class Segment(Table):
        mass: number(gt=0, unit="kg", doc="segment mass")
        length: number(gt=0, unit="m")

`parse(Segment, data, source="x.toml", table="thigh")` checks the table and returns the typed
object. msgspec does the checking; this module turns its first complaint into the one message
every config error has::

    <file>: <table.key>: expected <what>, got <value>

``<what>`` is read from the field's declaration (``a number > 0 (kg)``), an unknown key adds
``did you mean <key>?`` when one is close, a missing required key says ``got nothing``. A
check across fields raises `invalid(key, expected, got)` from the table's ``__post_init__``.
NaN and infinity (TOML allows ``nan`` and ``inf``) are never a valid setting.
"""

from __future__ import annotations

import difflib
import functools
import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any

import msgspec
from msgspec import Meta, inspect as mi

from fesloop.errors import UserError

__all__ = ["Table", "number", "integer", "parse", "check_finite", "invalid", "error", "unknown_key", "read_toml",
           "json_schema", "JSON_SCHEMA_DIALECT"]

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"  # what msgspec writes (prefixItems, $defs)


class Table(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Base of every config table: immutable, and an unknown key is an error."""


def number(*, unit: str = "", doc: str = "", expect: str = "", **bounds) -> Any:
    """A float field: bounds are msgspec's ge/gt/le/lt; unit and doc go into messages and docs;
    `expect` replaces the generated "a number ..." in messages."""
    extra = {key: value for key, value in (("unit", unit), ("expected", expect)) if value}
    return Annotated[float, Meta(**bounds, description=doc or None, extra=extra or None)]


def integer(*, unit: str = "", doc: str = "", **bounds) -> Any:
    """An int field (a TOML float such as 1.0 is refused); see `number`."""
    return Annotated[int, Meta(**bounds, description=doc or None, extra={"unit": unit} if unit else None)]


def invalid(key: str, expected: str, got) -> ValueError:
    """Raise from ``__post_init__`` for a check across fields: names `key` of that table."""
    return ValueError(f"{key}: expected {expected}, got {got!r}")


_MISSING = object()


def error(source: str, key: str, expected: str, got=_MISSING) -> UserError:
    """The one message: ``<source>: <key>: expected <expected>, got <got>``."""
    shown = "nothing (missing key)" if got is _MISSING else repr(got)
    return UserError(f"{source}: {key}: expected {expected}, got {shown}")


def unknown_key(source: str, key: str, known) -> UserError:
    """``key`` (dotted, its last part the unknown name) is not one of `known`."""
    name = key.rpartition(".")[2]
    close = difflib.get_close_matches(name, list(known), n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return UserError(f"{source}: {key}: expected one of {', '.join(known)}, got an unknown key{hint}")


def read_toml(path: str | Path, what: str) -> tuple[dict, str]:
    """(parsed table, text) of a TOML file; `UserError` naming the file otherwise."""
    path = Path(path)
    try:
        # utf-8-sig: a byte-order mark (Windows editors add one) is not part of the TOML
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise UserError(f"{path}: {what} not found") from None
    except UnicodeDecodeError as err:
        raise UserError(f"{path}: not a UTF-8 text file (byte {err.start}: {err.reason})") from None
    except OSError as err:
        raise UserError(f"{path}: cannot read {what} ({err.strerror})") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as err:
        raise UserError(f"{path}: not valid TOML ({err})") from None


def parse(kind: type, data, *, source: str, table: str = ""):
    """`data` (a parsed TOML table, or keyword arguments) checked into a `kind`, else the first
    mistake as a one-line `UserError` naming `source` and the dotted key under `table`."""
    data = msgspec.to_builtins(data)   # a Struct given for a sub-table is checked like its table
    info = _info(kind)
    if not isinstance(data, dict):
        raise error(source, table or "(top level)", "a table", data)
    bad = _non_finite(data, ())
    if bad is not None:
        path, value = bad
        raise error(source, _join(table, path), _describe(_resolve(info, path, data), finite=True), value)
    try:
        return msgspec.convert(data, kind)
    except msgspec.ValidationError as err:
        raise _user_error(str(err), info, data, source, table) from None


def json_schema(kind: type, title: str) -> dict:
    """The JSON Schema of a TOML file whose top-level table is `kind`, from its declaration
    (msgspec's: bounds, defaults, docs, and ``additionalProperties: false`` for every `Table`),
    for editors to check config files with. What a ``__post_init__`` checks across fields is
    not in it: `parse` stays the authority."""
    return {"$schema": JSON_SCHEMA_DIALECT, "title": title, **msgspec.json.schema(kind)}


def check_finite(data, *, source: str, table: str = "") -> None:
    """For a table without a schema: only that no number in it is NaN or infinite."""
    bad = _non_finite(data, ())
    if bad is not None:
        raise error(source, _join(table, bad[0]), "a finite number", bad[1])


@functools.lru_cache(maxsize=512)    # a plugin's schema read from its signature is a new type each time
def _info(kind: type):
    return mi.type_info(kind)


_WHERE = re.compile(r"^(?P<message>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_SEGMENT = re.compile(r"\.([^.\[]+)|\[(\d+)\]|\['([^']*)'\]")


def _user_error(text: str, info, data, source: str, table: str) -> UserError:
    match = _WHERE.match(text)
    message, path = match["message"], _split(match["path"] or "")
    for pattern, build in ((r"Object contains unknown field `(.*)`", "unknown"),
                           (r"Object missing required field `(.*)`", "missing")):
        found = re.fullmatch(pattern, message)
        if found:
            key = path + (found[1],)
            if build == "unknown":
                return unknown_key(source, _join(table, key),
                                   _field_names(_resolve(info, path, data), _value_at(data, path)))
            return error(source, _join(table, key), _describe(_resolve(info, key, data)))
    if message.startswith(("Expected ", "Invalid ")):
        return error(source, _join(table, path), _describe(_resolve(info, path, data)), _value_at(data, path))
    key, _, rest = message.partition(": ")
    if rest.startswith("expected "):               # from `invalid` in a __post_init__
        return UserError(f"{source}: {_join(table, path + (key,))}: {rest}")
    # any other ValueError or TypeError of a __post_init__: the table and its message
    return error(source, _join(table, path) or "(top level)", f"a valid table ({message})", _value_at(data, path))


def _split(path: str) -> tuple:
    return tuple(a or (int(b) if b else c) for a, b, c in _SEGMENT.findall(path))


def _join(table: str, path: tuple) -> str:
    out = table
    for part in path:
        out = f"{out}[{part}]" if isinstance(part, int) else (f"{out}.{part}" if out else str(part))
    return out


def _value_at(data, path: tuple):
    for part in path:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return None
    return data


def _non_finite(data, path: tuple):
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for key, value in items:
        if isinstance(value, float) and not math.isfinite(value):
            return path + (key,), value
        found = _non_finite(value, path + (key,))
        if found is not None:
            return found
    return None


def _unwrap(info):
    extra = {}
    while isinstance(info, mi.Metadata):
        extra.update(info.extra or {})
        info = info.type
    return info, extra


def _resolve(info, path: tuple, data):
    """The type (with its metadata) at `path`; a tagged union is resolved by the data's tag."""
    for depth, part in enumerate(path):
        bare, _ = _unwrap(info)
        if isinstance(bare, mi.UnionType):
            structs = [t for t in bare.types if isinstance(t, mi.StructType)]
            if structs and structs[0].tag_field is not None and structs[0].tag_field == part:
                return mi.LiteralType(tuple(s.tag for s in structs))
            bare = _pick(bare, _value_at(data, path[:depth]), part)
        if isinstance(bare, mi.StructType):
            info = next((f.type for f in bare.fields if f.name == part), None)
        elif isinstance(bare, (mi.ListType, mi.VarTupleType, mi.DictType)):
            info = bare.value_type if isinstance(bare, mi.DictType) else bare.item_type
        elif isinstance(bare, mi.TupleType) and isinstance(part, int) and part < len(bare.item_types):
            info = bare.item_types[part]
        else:
            return None
    return info


def _pick(bare, value, part=None):
    """The member of a union that `value` is meant to be: by its tag, by the kind of container
    that `part` (an index or a key) steps into, or the one that is not None."""
    if not isinstance(bare, mi.UnionType):
        return bare
    structs = [t for t in bare.types if isinstance(t, mi.StructType)]
    if structs and structs[0].tag_field is not None:
        tag = value.get(structs[0].tag_field) if isinstance(value, dict) else None
        return next((s for s in structs if s.tag == tag), bare)
    others = [t for t in bare.types if not isinstance(t, mi.NoneType)]
    if part is not None:
        arrays = (mi.ListType, mi.VarTupleType, mi.TupleType)
        wanted = arrays if isinstance(part, int) else (mi.StructType, mi.DictType)
        others = [t for t in others if isinstance(_unwrap(t)[0], wanted)] or others
    return others[0] if len(others) == 1 else bare


def _field_names(info, value) -> list[str]:
    bare = _pick(_unwrap(info)[0], value)
    bare = _unwrap(bare)[0]
    return [f.name for f in bare.fields] if isinstance(bare, mi.StructType) else []


def _bounds(t) -> str:
    low = (">", t.gt) if t.gt is not None else (">=", t.ge) if t.ge is not None else None
    high = ("<", t.lt) if t.lt is not None else ("<=", t.le) if t.le is not None else None
    if low and high:
        return f" in {'(' if low[0] == '>' else '['}{low[1]:g}, {high[1]:g}{')' if high[0] == '<' else ']'}"
    if low or high:
        sign, value = low or high
        return f" {sign} {value:g}"
    return ""


def _describe(info, finite: bool = False) -> str:
    if info is None:
        return "a finite number" if finite else "a valid value"
    bare, extra = _unwrap(info)
    if "expected" in extra:
        return extra["expected"]
    picked = _pick(bare, None)
    if picked is not bare:            # "x | None": what x expects
        return _describe(picked, finite)
    unit = f" ({extra['unit']})" if "unit" in extra else ""
    if isinstance(bare, mi.FloatType):
        bounds = _bounds(bare)
        return (f"a number{bounds}" if bounds else "a finite number") + unit
    if isinstance(bare, mi.IntType):
        return f"a whole number{_bounds(bare)}{unit}"
    if isinstance(bare, mi.BoolType):
        return "true or false"
    if isinstance(bare, mi.StrType):
        return "a non-empty string" if bare.min_length else "a string"
    if isinstance(bare, mi.LiteralType):
        return "one of " + ", ".join(map(repr, bare.values))
    if isinstance(bare, mi.TupleType):
        kinds = {type(_unwrap(t)[0]) for t in bare.item_types}
        what = "numbers" if kinds <= {mi.FloatType, mi.IntType} else "values"
        return f"a list of {len(bare.item_types)} {what}"
    if isinstance(bare, (mi.ListType, mi.VarTupleType)):
        return "a list of strings" if isinstance(_unwrap(bare.item_type)[0], mi.StrType) else "a list"
    if isinstance(bare, (mi.StructType, mi.DictType, mi.UnionType)):
        return "a table"
    if isinstance(bare, mi.AnyType):
        return "a finite number" if finite else "a value"
    return "a valid value"
