"""`fesloop schema session|subject`: JSON Schemas written from the Table declarations; every
shipped config and subject validates against them (jsonschema), and a misspelt key or an
out-of-range value is refused by the schema as by the parser."""

from __future__ import annotations

import copy
import json
import tomllib

import pytest
from jsonschema import Draft202012Validator

from fesloop.cli import main
from fesloop.errors import UserError
from fesloop.leg import dump_subject, parse_subject
from fesloop.nodes.config import load_session
from session_configs import REPO, SUBJECT, write_config

SESSIONS = sorted((REPO / "configs").rglob("*.toml"))
SUBJECTS = sorted((REPO / "subjects").glob("*.toml"))


@pytest.fixture(scope="module")
def schemas(tmp_path_factory):
    """{"session": validator, "subject": validator}, from the files the command wrote."""
    directory = tmp_path_factory.mktemp("schemas")
    validators = {}
    for name in ("session", "subject"):
        assert main(["schema", name, "--out", str(directory / f"{name}.json")]) == 0
        schema = json.loads((directory / f"{name}.json").read_text(encoding="utf-8"))
        Draft202012Validator.check_schema(schema)  # a valid JSON Schema of its declared dialect
        validators[name] = Draft202012Validator(schema)
    return validators


def _errors(validator, data) -> list[str]:
    return [f"{'.'.join(map(str, error.absolute_path))}: {error.message}" for error in validator.iter_errors(data)]


def test_every_shipped_config_and_subject_validates(schemas):
    assert REPO / "configs" / "secure" / "session.toml" in SESSIONS and len(SESSIONS) >= 8 and SUBJECTS
    for path in SESSIONS:
        assert _errors(schemas["session"], tomllib.loads(path.read_text(encoding="utf-8"))) == [], path
    for path in SUBJECTS:
        assert _errors(schemas["subject"], tomllib.loads(path.read_text(encoding="utf-8"))) == [], path


def test_the_printed_schema_is_the_written_one(schemas, tmp_path, capsys):
    assert main(["schema", "subject"]) == 0
    assert json.loads(capsys.readouterr().out)["title"] == "fesloop subject file"
    assert main(["schema", "session", "--out", str(tmp_path / "missing" / "x.json")]) == 2
    assert "cannot write the schema" in capsys.readouterr().err


BAD_SESSION = [  # (where, key, value): a misspelt key at each level, and values out of range
    ((), "rate", 100),
    (("plant",), "noise_dg", 1.0),
    (("controller",), "kp_typo", 1.0),
    (("controller", "knee"), "kd_", 0.1),
    (("reference", "knee"), "frequency", 0.2),
    (("stimulator",), "watchdog", 100),
    (("zenoh",), "secured", True),
    ((), "rate_hz", 0),
    (("reference", "knee"), "type", "square"),
]


@pytest.mark.parametrize("where, key, value", BAD_SESSION)
def test_a_bad_session_key_is_refused_by_the_schema_and_the_parser(schemas, tmp_path, where, key, value):
    config = write_config(tmp_path, recorder=False)
    good = tomllib.loads(config.read_text())
    assert _errors(schemas["session"], good) == []
    bad = copy.deepcopy(good)
    table = bad
    for part in where:
        table = table.setdefault(part, {})
    table[key] = value
    errors = _errors(schemas["session"], bad)
    assert errors, (where, key)
    if value in (0, "square"):  # out of range, not one of the profiles
        assert any(error.startswith(".".join((*where, key))) or error.startswith(".".join(where)) for error in errors)
    else:  # a misspelt key: named (an editor points at it)
        assert any(repr(key) in error for error in errors), errors
    import tomlkit

    config.write_text(tomlkit.dumps(bad))
    with pytest.raises(UserError):
        load_session(config)


def test_a_plugin_controller_is_open_and_a_registered_one_closed(schemas):
    base = {"model": str(SUBJECT)}
    assert _errors(schemas["session"], {**base, "controller": {"type": "mypkg.ctrl:Mine", "gain": 3.0}}) == []
    assert _errors(schemas["session"], {**base, "controller": {"type": "pid", "gain": 3.0}})
    assert _errors(schemas["session"], {**base, "controller": {"gain": 3.0}})  # no type


def test_a_bad_subject_key_is_refused_by_the_schema_and_the_parser(schemas, default_subject):
    good = tomllib.loads(dump_subject(default_subject))
    assert _errors(schemas["subject"], good) == []
    for table, key, value in (("thigh", "mas", 7.5), ("thigh", "mass", -1.0), ("effects", "no_such_effect", {})):
        bad = copy.deepcopy(good)
        bad.setdefault(table, {})[key] = value
        assert _errors(schemas["subject"], bad), (table, key)
        with pytest.raises(UserError):
            parse_subject(bad)
