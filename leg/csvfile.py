"""The one reader of the project's CSV files: trials, identification data, reference profiles.

A file is UTF-8 (a byte-order mark, which spreadsheet exports add, is not part of the header),
with a header row naming the columns in any order, then rows of numbers. Blank lines and lines
starting with ``#`` (comments) are skipped anywhere. `read_columns` returns the requested columns
as float arrays; every problem is one `UserError` naming the file and the column and row (rows
are counted as lines of the file, comments and blank lines included, as an editor shows them)::

    trial.csv: row 7, column 'knee_angle': expected a number, got 'x'
"""

from __future__ import annotations

import csv
import difflib
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from fesloop.errors import UserError

__all__ = ["Columns", "read_columns"]


class Columns(Mapping):
    """The columns read from one CSV file: ``columns[name]`` is a float array (n,) (of str for a
    column read as text).

    Holds the requested columns the file has. ``header``: every column of the file, in order;
    ``lines`` (n,): each data row's line in the file, for messages about a row found bad later
    (`error`).
    """

    def __init__(self, path: Path, header: tuple[str, ...], columns: dict[str, np.ndarray],
                 lines: tuple[int, ...]):
        self.path = path
        self.header = header
        self._columns = columns
        self.lines = lines

    def __getitem__(self, name: str) -> np.ndarray:
        return self._columns[name]

    def __iter__(self):
        return iter(self._columns)

    def __len__(self) -> int:
        return len(self._columns)

    def error(self, index: int, column: str, message: str) -> UserError:
        """The error for data row `index` (0-based) of `column`: "<file>: row N, column 'c': ..."."""
        return UserError(f"{self.path}: row {self.lines[index]}, column {column!r}: {message}")


class _Lines:
    """The file's lines that are neither blank nor comments; ``number`` is the line last read."""

    def __init__(self, handle):
        self.handle = handle
        self.number = 0

    def __iter__(self):
        for line in self.handle:
            self.number += 1
            if line.strip() and not line.lstrip().startswith("#"):
                yield line


def read_columns(path: str | Path, required: tuple[str, ...], optional: tuple[str, ...] = (), *,
                 text: tuple[str, ...] = (), what: str = "data", other_columns: bool = False,
                 empty_ok: bool = False) -> Columns:
    """Read the columns `required` (each must be there) and `optional` of a CSV file.

    what: the kind of file, for the messages ("trial" -> "trial file not found"); other_columns:
    allow (and leave unread) columns not named in `required` or `optional` (default: refuse
    them, naming the closest known one). Every cell of a read column must be a finite number,
    except in the columns named in `text`, which are read as stripped strings. empty_ok: a file
    with a header and no rows gives empty columns instead of an error.
    """
    path = Path(path)
    try:
        handle = path.open(newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise UserError(f"{path}: {what} file not found") from None
    except OSError as error:
        raise UserError(f"{path}: cannot read {what} file ({error.strerror})") from None
    with handle:
        try:
            lines = _Lines(handle)
            reader = csv.reader(lines)
            header = _header(path, reader, tuple(required), tuple(optional), other_columns)
            wanted = [(index, name) for index, name in enumerate(header)
                      if (name in required or name in optional) and name not in text]
            spelled = [(index, name) for index, name in enumerate(header) if name in text]
            rows, words, numbers = [], [], []
            for row in reader:
                if all(not cell.strip() for cell in row):
                    continue
                if len(row) != len(header):
                    raise UserError(f"{path}: row {lines.number} has {len(row)} fields, expected {len(header)}")
                rows.append([_number(path, lines.number, name, row[index]) for index, name in wanted])
                words.append([row[index].strip() for index, _ in spelled])
                numbers.append(lines.number)
        except UnicodeDecodeError as error:
            raise UserError(f"{path}: not a UTF-8 text file (byte {error.start}: {error.reason})") from None
        except csv.Error as error:
            raise UserError(f"{path}: not a CSV file ({error})") from None
    if not rows and not empty_ok:
        raise UserError(f"{path}: no data rows after the header")
    data = np.array(rows, dtype=float).reshape(len(rows), len(wanted))
    columns = {name: data[:, k].copy() for k, (_, name) in enumerate(wanted)}
    columns |= {name: np.array([w[k] for w in words], dtype=str) for k, (_, name) in enumerate(spelled)}
    return Columns(path, tuple(header), columns, tuple(numbers))


def _header(path: Path, reader, required, optional, other_columns: bool) -> list[str]:
    """The stripped header row, checked: no unknown (unless allowed) or repeated column, and
    every required one."""
    try:
        header = [cell.strip() for cell in next(reader)]
    except StopIteration:
        raise UserError(f"{path}: empty file, expected a header row with {', '.join(required)}") from None
    known = required + optional
    for column in header:
        if column not in known and not other_columns:
            close = difflib.get_close_matches(column, known, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise UserError(f"{path}: unknown column {column!r} ({hint}expected some of: {', '.join(known)})")
    for column in header:
        if header.count(column) > 1 and column in known:
            raise UserError(f"{path}: column {column!r} appears {header.count(column)} times in the header")
    for column in required:
        if column not in header:
            raise UserError(f"{path}: missing column {column!r} (required: {', '.join(required)})")
    return header


def _number(path: Path, line: int, column: str, cell: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise UserError(f"{path}: row {line}, column {column!r}: expected a number, got {cell.strip()!r}") from None
    if not math.isfinite(value):
        raise UserError(f"{path}: row {line}, column {column!r}: expected a finite number, got {cell.strip()!r}")
    return value
