"""Checking the data of the identification experiments.

The CSV files are read by `fesloop.leg.csvfile.read_columns` (every problem with the file, a
column or a cell is a `UserError` naming the file, the column and the row). The `require_*`
checks here refuse data that cannot determine a fit: too few rows, a column that does not vary,
angles that look like degrees. Units: rad, rad/s, N m, s (``docs/MODEL.md``).
"""

from __future__ import annotations

import numpy as np

from fesloop.errors import UserError

__all__ = ["require_rows", "require_span", "require_radians", "require_increasing"]


def require_rows(path, count: int, minimum: int, why: str) -> None:
    """Refuse fewer than `minimum` rows (``why``: what they are needed for)."""
    if count < minimum:
        raise UserError(f"{path}: only {count} rows, need at least {minimum} {why}")


def require_span(path, column: str, values: np.ndarray, minimum: float, unit: str, why: str) -> None:
    """Refuse a column whose range (max - min) is below `minimum` (in `unit`)."""
    span = float(np.ptp(values)) if values.size else 0.0
    if not span >= minimum:
        raise UserError(f"{path}: column {column!r} spans only {span:.3g} {unit} (flat); need at least "
                        f"{minimum:.3g} {unit} {why}")


def require_radians(path, column: str, values: np.ndarray, limit: float = 3.5) -> None:
    """Refuse angles beyond `limit` rad (200 deg): they are almost surely in degrees."""
    worst = float(np.max(np.abs(values))) if values.size else 0.0
    if worst > limit:
        raise UserError(f"{path}: column {column!r} reaches {worst:.4g}, expected rad (|angle| <= {limit}); "
                        "degrees? multiply by pi/180")


def require_increasing(path, column: str, values: np.ndarray) -> None:
    steps = np.diff(values)
    if np.any(steps <= 0):
        bad = int(np.argmax(steps <= 0))
        raise UserError(f"{path}: column {column!r}: expected strictly increasing values, got {values[bad + 1]!r} "
                        f"after {values[bad]!r} (data row {bad + 2})")
