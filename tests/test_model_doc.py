"""docs/MODEL.md documents the model the code implements: every equation the code cites has its
section, and every key a subject file may hold (and every effect) is named there. Adding a
parameter, an effect or an equation citation without documenting it fails here."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from fesloop.leg import EffectConfig, dump_subject, parse_subject
from fesloop.leg.effects import EFFECTS

REPO = Path(__file__).resolve().parent.parent
DOC = (REPO / "docs" / "MODEL.md").read_text(encoding="utf-8")
SOURCES = ("leg", "analysis", "controllers", "nodes", "msgs", "fesloop")

# "Eq. 5", "Eq. 1-7", "Eq. 1, 3, 4", "Eqs. 2 and 6"
_CITATION = re.compile(r"\bEqs?\.\s*(\d+(?:\s*(?:,|-|–|and)\s*\d+)*)")


def cited_equations() -> set[int]:
    numbers = set()
    for folder in SOURCES:
        for path in (REPO / folder).rglob("*.py"):
            for match in _CITATION.finditer(path.read_text(encoding="utf-8")):
                for part in re.split(r"\s*(?:,|and)\s*", match.group(1)):
                    ends = [int(n) for n in re.split(r"\s*[-–]\s*", part)]
                    numbers.update(range(ends[0], ends[-1] + 1))
    return numbers


def documented_equations() -> set[int]:
    return {int(n) for n in re.findall(r"^#+ Eq\. (\d+)\b", DOC, flags=re.MULTILINE)}


def accepted_keys() -> set[str]:
    """Every key of a subject file with every effect on and every parameter written, which the
    loader reads back; muscle and joint names as the page writes them (<muscle>, <joint>)."""
    from fesloop.leg import load_subject

    subject = load_subject("default")
    for name, spec in EFFECTS.items():
        subject = subject.with_effect(EffectConfig(name, tuple((p.name, p.default) for p in spec.parameters)))
    data = tomllib.loads(dump_subject(subject))
    assert parse_subject(data) == subject                        # all of them accepted

    keys = set()

    def walk(table, prefix):
        for key, value in table.items():
            parts = prefix + [key]
            if isinstance(value, dict):
                walk(value, parts)
                continue
            if parts[0] == "muscles":
                parts[1] = "<muscle>"
            elif parts[0] == "passive":
                parts[1] = "<joint>"
            keys.add(".".join(parts))

    walk(data, [])
    return keys


def test_every_equation_the_code_cites_has_its_section():
    cited = cited_equations()
    assert cited >= set(range(1, 8))                             # the paper's seven, at least
    assert cited <= documented_equations(), f"cited but not documented: {sorted(cited - documented_equations())}"


def test_every_subject_file_key_is_documented():
    keys = accepted_keys()
    assert {"gravity", "thigh.mass", "passive.<joint>.stiffness", "muscles.<muscle>.delay",
            "effects.fatigue.floor"} <= keys
    missing = sorted(key for key in keys if f"`{key}`" not in DOC)
    assert missing == []


def test_every_effect_has_its_section():
    assert {name for name in EFFECTS} <= set(re.findall(r"^### (\w+)$", DOC, flags=re.MULTILINE))


def test_the_citation_pattern_reads_lists_and_ranges():
    assert [m.group(1) for m in _CITATION.finditer("Eq. 1-7; Eq. 1, 3, 4 and Eqs. 2 and 6")] == \
        ["1-7", "1, 3, 4", "2 and 6"]


def test_the_effect_tables_give_the_codes_units_defaults_and_bounds():
    rows = re.findall(r"^\| `effects\.(\w+)\.(\w+)` \| [^|]+ \| ([^|]+) \| ([^|]+) \| \[([^,]+), ([^\]]+)\]",
                      DOC, flags=re.MULTILINE)
    assert len(rows) == sum(len(spec.parameters) for spec in EFFECTS.values())
    for effect, name, unit, default, lower, upper in rows:
        spec = EFFECTS[effect].parameter(name)
        assert (unit.strip().replace("—", "-"), float(default), float(lower), float(upper)) == \
            (spec.unit, spec.default, spec.lower, spec.upper), (effect, name)
