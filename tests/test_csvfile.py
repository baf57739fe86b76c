"""The one CSV reader (`fesloop.leg.csvfile`): what it accepts, and the one error format of its
refusals, on real files; and that the three file formats read through it."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from fesloop.errors import UserError
from fesloop.leg.csvfile import read_columns

REPO = Path(__file__).resolve().parent.parent


def write(tmp_path, text: str, name="data.csv", *, bom=False) -> Path:
    path = tmp_path / name
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    return path


def test_columns_come_back_by_name_in_any_order_with_each_rows_line_in_the_file(tmp_path):
    text = "# a comment before the header\ntorque, angle\n1.5,0.1\n\n  # and one between rows\n2.5,-0.2\n"
    columns = read_columns(write(tmp_path, text, bom=True), ("angle", "torque"), ("velocity",))
    assert set(columns) == {"angle", "torque"} and "velocity" not in columns
    np.testing.assert_array_equal(columns["angle"], [0.1, -0.2])
    np.testing.assert_array_equal(columns["torque"], [1.5, 2.5])
    assert columns.header == ("torque", "angle")
    assert columns.lines == (3, 6)                                    # as an editor numbers them
    assert str(columns.error(1, "angle", "too far")) == f"{tmp_path / 'data.csv'}: row 6, column 'angle': too far"


def test_other_columns_are_refused_by_default_or_left_unread_when_allowed(tmp_path):
    path = write(tmp_path, "time,knee_angle,note\n0,0.1,heel strike\n1,0.2,\n")
    with pytest.raises(UserError, match=r"unknown column 'note' \(expected some of: time, knee_angle\)"):
        read_columns(path, ("time",), ("knee_angle",))
    columns = read_columns(path, ("time",), ("knee_angle",), other_columns=True)
    assert set(columns) == {"time", "knee_angle"} and columns.header == ("time", "knee_angle", "note")


@pytest.mark.parametrize("text, message", [
    ("time,angle\n0,0\n1,x\n", r"data\.csv: row 3, column 'angle': expected a number, got 'x'$"),
    ("time,angle\n0,0\n\n1,inf\n", r"data\.csv: row 4, column 'angle': expected a finite number, got 'inf'$"),
    ("time,angle\n0,0\n1,\n", r"data\.csv: row 3, column 'angle': expected a number, got ''$"),
    ("time,angle\n0,0\n1,0,2\n", r"data\.csv: row 3 has 3 fields, expected 2$"),
    ("time,angel\n0,0\n", r"data\.csv: unknown column 'angel' \(did you mean 'angle'\? expected some of: time, angle\)$"),
    ("time,angle,time\n0,0,0\n", r"data\.csv: column 'time' appears 2 times in the header$"),
    ("angle\n0\n", r"data\.csv: missing column 'time' \(required: time, angle\)$"),
    ("time,angle\n", r"data\.csv: no data rows after the header$"),
    ("# only a comment\n\n", r"data\.csv: empty file, expected a header row with time, angle$"),
])
def test_every_refusal_is_one_line_naming_the_file_and_the_column_or_row(tmp_path, text, message):
    with pytest.raises(UserError, match=message):
        read_columns(write(tmp_path, text), ("time", "angle"))


def test_a_missing_or_binary_file_is_named_with_its_kind(tmp_path):
    with pytest.raises(UserError, match=r"nothing\.csv: pull test file not found$"):
        read_columns(tmp_path / "nothing.csv", ("angle",), what="pull test")
    (tmp_path / "latin1.csv").write_bytes(b"time,angle\n0,caf\xe9\n")
    with pytest.raises(UserError, match=r"latin1\.csv: not a UTF-8 text file"):
        read_columns(tmp_path / "latin1.csv", ("time", "angle"))


def test_trials_identification_data_and_file_references_are_read_by_it_alone():
    """No other module opens a CSV for reading: the three formats share one reader."""
    readers = []
    folders = [f for f in REPO.iterdir() if f.is_dir() and not f.name.startswith(".") and f.name not in ("tests", "benchmarks")]
    for path in (path for folder in folders for path in folder.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr in ("reader", "DictReader") \
                    and isinstance(node.value, ast.Name) and node.value.id == "csv":
                readers.append(str(path.relative_to(REPO)))
    assert readers == ["leg/csvfile.py"]
