"""Trial files (CSV): what was measured, and what drove the leg.

Columns (header row; any order; read by `fesloop.leg.csvfile`, which skips blank and ``#`` lines):
  time                      s, strictly increasing (required)
  hip_angle, knee_angle     rad, flexion positive (required)
  u_hip_flexor, u_hip_extensor, u_knee_flexor, u_knee_extensor
                            stimulation level in [0, 1], held until the next sample; a
                            missing column is 0
  hip_torque_ext            N m, flexion direction, held; knee_torque_ext N m, EXTENSION
                            direction (as M_S), held; missing = 0
  hip_velocity, knee_velocity
                            rad/s; only the first row is used, for the initial state
Without velocities a trial starts at rest: velocities 0, activations 0, effect states rested.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fesloop.leg.csvfile import read_columns
from fesloop.leg.layout import MUSCLES
from fesloop.whole_file import whole

__all__ = ["Trial", "read_trial", "write_trial", "TRIAL_COLUMNS"]

REQUIRED = ("time", "hip_angle", "knee_angle")
LEVEL_COLUMNS = tuple(f"u_{m}" for m in MUSCLES)
TORQUE_COLUMNS = ("hip_torque_ext", "knee_torque_ext")
VELOCITY_COLUMNS = ("hip_velocity", "knee_velocity")
TRIAL_COLUMNS = REQUIRED + LEVEL_COLUMNS + TORQUE_COLUMNS + VELOCITY_COLUMNS


@dataclass(frozen=True)
class Trial:
    """One trial. time (n,) s; hip_angle, knee_angle (n,) rad; levels (n, 4) in MUSCLES
    order; torques (n, 2) (hip flexion, knee extension) N m; initial velocities rad/s."""

    time: np.ndarray
    hip_angle: np.ndarray
    knee_angle: np.ndarray
    levels: np.ndarray
    torques: np.ndarray
    hip_velocity0: float = 0.0
    knee_velocity0: float = 0.0
    name: str = "trial"

    def __post_init__(self):
        n = self.time.shape[0]
        for label, array, shape in (("hip_angle", self.hip_angle, (n,)), ("knee_angle", self.knee_angle, (n,)),
                                    ("levels", self.levels, (n, 4)), ("torques", self.torques, (n, 2))):
            if array.shape != shape:
                raise ValueError(f"Trial.{label} has shape {array.shape}, expected {shape}")

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])


def read_trial(path: str | Path) -> Trial:
    """Read and check a trial CSV; every problem is a `UserError` naming file, row, column."""
    path = Path(path)
    columns = read_columns(path, REQUIRED, TRIAL_COLUMNS[len(REQUIRED):], what="trial")
    time = columns["time"]
    steps = np.diff(time)
    if np.any(steps <= 0):
        bad = int(np.argmax(steps <= 0))
        raise columns.error(bad + 1, "time", f"expected strictly increasing time, got {time[bad + 1]!r} after "
                            f"{time[bad]!r}")
    n = time.size
    levels = np.column_stack([columns.get(c, np.zeros(n)) for c in LEVEL_COLUMNS])
    outside = (levels < 0.0) | (levels > 1.0)
    if outside.any():
        row, muscle = np.argwhere(outside)[0]
        raise columns.error(row, LEVEL_COLUMNS[muscle], f"expected a level in [0, 1], got {levels[row, muscle]!r}")
    torques = np.column_stack([columns.get(c, np.zeros(n)) for c in TORQUE_COLUMNS])
    return Trial(
        time=time,
        hip_angle=columns["hip_angle"],
        knee_angle=columns["knee_angle"],
        levels=levels,
        torques=torques,
        hip_velocity0=float(columns["hip_velocity"][0]) if "hip_velocity" in columns else 0.0,
        knee_velocity0=float(columns["knee_velocity"][0]) if "knee_velocity" in columns else 0.0,
        name=path.stem,
    )


def write_trial(trial: Trial, path: str | Path, *, inputs: bool = True) -> Path:
    """Write a trial CSV (with its stimulation and torque columns unless inputs=False)."""
    path = Path(path)
    header = list(REQUIRED)
    columns = [trial.time, trial.hip_angle, trial.knee_angle]
    if inputs:
        header += list(LEVEL_COLUMNS) + list(TORQUE_COLUMNS)
        columns += [trial.levels[:, i] for i in range(4)] + [trial.torques[:, i] for i in range(2)]
    with whole(path) as partial, partial.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in zip(*columns):
            writer.writerow([repr(float(v)) for v in row])
    return path
