"""Reference trajectories per joint: what the controller should make the leg do.

Config (a session's ``[reference]`` table, one sub-table per joint; a joint without one holds
``hold_deg`` for the hip, knee)::

    [reference.knee]
    type = "sine"          # "constant" | "step" | "sine" | "ramp" | "file"
    min_deg = 5.0          # sine: oscillates between min_deg and max_deg
    max_deg = 60.0
    frequency_hz = 0.25
    start = "min"          # where the sine is at t = 0: "min" or "max"

    constant: angle_deg
    step:     initial_deg, final_deg, at_s
    ramp:     from_deg, to_deg, start_s, duration_s  (constant before and after)
    file:     path, period_s, repeat, start_s  (see below)

Angles in the config are degrees (what people think in); `Reference.sample` returns rad, rad/s,
rad/s^2 (the model's units).

A file reference (``type = "file"``) plays one column of a CSV file::

    [reference.knee]
    type = "file"
    path = "gait_cycle.csv"  # relative to the session config file
    period_s = 4.0           # optional: time-scale the file to last this long (s); default: as recorded
    repeat = true            # optional, default false: play it cyclically
    start_s = 0.0            # optional: session time (s) at which the file's first sample plays

The CSV has a header row with ``time`` (s, strictly increasing) and the joint's angle, either
``hip_angle`` / ``knee_angle`` in rad or ``hip_flexion_deg`` / ``knee_flexion_deg`` in degrees
(the columns of ``shared/data/normal_gait_right_leg.csv``); the rad column is used when both
are there. Lines starting with ``#`` are comments. The samples are interpolated by a cubic
spline (`scipy.interpolate.CubicSpline`), whose first and second derivatives give the velocity
and acceleration, so they are smooth and exact for the interpolant rather than finite
differences of raw samples. With ``repeat = true`` and a closed cycle (last sample within
`CLOSED_CYCLE_RAD`, 0.5 deg, of the first) the last sample is set to the first and the spline is
periodic: angle, velocity and acceleration are continuous across cycles. An open cycle that
repeats jumps back at every period (a not-a-knot spline). Before ``start_s`` the first sample
is held, and without ``repeat`` the last one after the end (velocity and acceleration 0).
A cubic spline's jerk jumps at every knot; the feedforward, which needs A'' and so the
reference's fourth derivative, smooths that over its ``derivative_step_s``.
Relative paths resolve against the directory of the session config (`build_reference`'s base).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from typing import Annotated, Literal, Union

from msgspec import Meta

from fesloop.controllers.base import ReferenceSample
from fesloop.errors import UserError
from fesloop.leg.csvfile import read_columns
from fesloop.schema import Table, invalid, number, parse

__all__ = ["JointProfile", "FileProfile", "Reference", "build_reference", "load_file_profile", "attach_trajectory",
           "PROFILE_TYPES", "CLOSED_CYCLE_RAD", "ReferenceTable"]

PROFILE_TYPES = ("constant", "step", "sine", "ramp", "file")
CLOSED_CYCLE_RAD = math.radians(0.5)
"""A file cycle is closed when its last sample is within this of its first (rad)."""
_ANGLE_COLUMNS = {"hip": (("hip_angle", 1.0), ("hip_flexion_deg", math.pi / 180.0)),
                  "knee": (("knee_angle", 1.0), ("knee_flexion_deg", math.pi / 180.0))}


@dataclass(frozen=True)
class JointProfile:
    """One joint's reference. kind: one of PROFILE_TYPES; angles in rad, times in s."""

    kind: str
    a: float = 0.0  # constant: angle; step: initial; sine: min; ramp: from
    b: float = 0.0  # step: final; sine: max; ramp: to
    time: float = 0.0  # step: at; ramp: start
    rate: float = 0.0  # sine: frequency (Hz); ramp: duration (s)
    sign: float = 1.0  # sine: +1 starts at a (min), -1 starts at b (max)

    def sample(self, t: float) -> tuple[float, float, float]:
        """(angle rad, velocity rad/s, acceleration rad/s^2) at time t (s)."""
        if self.kind == "constant":
            return self.a, 0.0, 0.0
        if self.kind == "step":
            return (self.b if t >= self.time else self.a), 0.0, 0.0
        if self.kind == "sine":
            mid, omega = 0.5 * (self.a + self.b), 2.0 * math.pi * self.rate
            amplitude = 0.5 * (self.b - self.a) * self.sign
            return (mid - amplitude * math.cos(omega * t), amplitude * omega * math.sin(omega * t),
                    amplitude * omega * omega * math.cos(omega * t))
        # ramp
        if t <= self.time:
            return self.a, 0.0, 0.0
        if t >= self.time + self.rate:
            return self.b, 0.0, 0.0
        slope = (self.b - self.a) / self.rate
        return self.a + slope * (t - self.time), slope, 0.0


@dataclass(frozen=True)
class FileProfile:
    """One joint's reference played from a CSV file: a cubic spline of its samples.

    breaks: segment starts in file time from the first sample (s, ascending, the last one the
    end); coefficients: (c3, c2, c1, c0) per segment of y = c3 dx^3 + c2 dx^2 + c1 dx + c0,
    y in rad; scale: file seconds per session second (duration / period_s); start_s: session
    time (s) of the first sample; period_s: session seconds one pass lasts; repeat: cyclic.
    """

    path: str
    breaks: tuple[float, ...] = dataclasses.field(repr=False)
    coefficients: tuple[tuple[float, float, float, float], ...] = dataclasses.field(repr=False)
    scale: float
    start_s: float
    period_s: float
    repeat: bool
    periodic: bool

    @property
    def kind(self) -> str:
        return "file"

    def sample(self, t: float) -> tuple[float, float, float]:
        """(angle rad, velocity rad/s, acceleration rad/s^2) at session time t (s)."""
        s = t - self.start_s
        if s < 0.0:
            return self.coefficients[0][3], 0.0, 0.0
        if self.repeat:
            s = math.fmod(s, self.period_s)
        elif s > self.period_s:
            c3, c2, c1, c0 = self.coefficients[-1]
            dx = self.breaks[-1] - self.breaks[-2]
            return ((c3 * dx + c2) * dx + c1) * dx + c0, 0.0, 0.0
        x = s * self.scale
        breaks = self.breaks
        index = min(max(bisect.bisect_right(breaks, x) - 1, 0), len(breaks) - 2)
        c3, c2, c1, c0 = self.coefficients[index]
        dx = x - breaks[index]
        k = self.scale
        return (((c3 * dx + c2) * dx + c1) * dx + c0, ((3.0 * c3 * dx + 2.0 * c2) * dx + c1) * k,
                (6.0 * c3 * dx + 2.0 * c2) * k * k)


@dataclass(frozen=True)
class Reference:
    """Both joints' references; each profile's ``sample(t)`` gives (rad, rad/s, rad/s^2)."""

    hip: JointProfile | FileProfile
    knee: JointProfile | FileProfile

    def sample(self, t: float) -> ReferenceSample:
        hip_angle, hip_velocity, hip_acceleration = self.hip.sample(t)
        knee_angle, knee_velocity, knee_acceleration = self.knee.sample(t)
        return ReferenceSample(hip_angle=hip_angle, knee_angle=knee_angle, hip_velocity=hip_velocity,
                               knee_velocity=knee_velocity, hip_acceleration=hip_acceleration,
                               knee_acceleration=knee_acceleration)


def attach_trajectory(controller, reference: Reference) -> bool:
    """Hand the whole `reference` to a controller that looks ahead along it.

    A controller that wants the trajectory (not only the sample at t) has a method
    ``set_trajectory(reference)``; the controller host and `run_offline` call this once after
    building the controller. A `ContractGuard` is looked through. Returns True if handed over.
    """
    for candidate in (controller, getattr(controller, "inner", None)):
        setter = getattr(candidate, "set_trajectory", None)
        if callable(setter):
            setter(reference)
            return True
    return False


def load_file_profile(path: str | Path, joint: str, *, period_s: float | None = None, repeat: bool = False,
                      start_s: float = 0.0, label: str | None = None) -> FileProfile:
    """Read `joint`'s ("hip" | "knee") angle from the CSV at `path` (see the module docstring).

    period_s: s (None: as recorded); start_s: s. Every `UserError` names the file and the column
    or line, after `label` (e.g. the config file and key) if given.
    """
    from scipy.interpolate import CubicSpline

    path = Path(path)
    if joint not in _ANGLE_COLUMNS:
        raise ValueError(f"load_file_profile: joint must be 'hip' or 'knee', got {joint!r}")
    time, angle = _read_columns(path, joint, f"{label}: " if label else "")
    duration = time[-1] - time[0]
    closed = repeat and abs(angle[-1] - angle[0]) <= CLOSED_CYCLE_RAD
    if closed:
        angle[-1] = angle[0]   # the end of a cycle is the start of the next
    spline = CubicSpline([x - time[0] for x in time], angle, bc_type="periodic" if closed else "not-a-knot")
    coefficients = tuple(tuple(float(c) for c in spline.c[:, i]) for i in range(spline.c.shape[1]))
    period = duration if period_s is None else float(period_s)
    return FileProfile(path=str(path), breaks=tuple(float(x) for x in spline.x), coefficients=coefficients,
                       scale=duration / period, start_s=float(start_s), period_s=period, repeat=bool(repeat),
                       periodic=closed)


def _read_columns(path: Path, joint: str, where: str) -> tuple[list[float], list[float]]:
    """(time s, angle rad) of `joint`'s reference file; every error after `where`."""
    names = [name for name, _ in _ANGLE_COLUMNS[joint]]
    try:
        columns = read_columns(path, ("time",), tuple(names), what="reference", other_columns=True)
        found = [(name, factor) for name, factor in _ANGLE_COLUMNS[joint] if name in columns]
        if not found:
            raise UserError(f"{path}: no column {' or '.join(repr(name) for name in names)} "
                            f"(columns: {', '.join(columns.header)})")
        column, factor = found[0]
        time, angle = columns["time"], columns[column] * factor
        if time.size < 4:
            raise UserError(f"{path}: {time.size} samples; a reference needs at least 4")
        for k in range(1, time.size):
            if not time[k] > time[k - 1]:
                raise columns.error(k, "time", f"expected strictly increasing times, got {time[k]:g} after "
                                    f"{time[k - 1]:g}")
    except UserError as error:
        raise UserError(f"{where}{error}") from None
    return time.tolist(), angle.tolist()


# --- the [reference] table: one declaration per profile type -------------------------------------
Angle = number(ge=-180, le=180, unit="deg")
Time = number(ge=0, unit="s")


class Constant(Table, frozen=True, tag_field="type", tag="constant"):
    angle_deg: Angle


class Step(Table, frozen=True, tag_field="type", tag="step"):
    initial_deg: Angle
    final_deg: Angle
    at_s: Time


class Sine(Table, frozen=True, tag_field="type", tag="sine"):
    min_deg: Angle
    max_deg: Angle
    frequency_hz: number(gt=0, le=20, unit="Hz")
    start: Literal["min", "max"] = "min"

    def __post_init__(self):
        if self.max_deg < self.min_deg:
            raise invalid("max_deg", f">= min_deg ({self.min_deg:g})", self.max_deg)


class Ramp(Table, frozen=True, tag_field="type", tag="ramp"):
    from_deg: Angle
    to_deg: Angle
    start_s: Time
    duration_s: number(gt=0, unit="s")


class File(Table, frozen=True, tag_field="type", tag="file"):
    path: Annotated[str, Meta(pattern=r"\S", extra={"expected": "a CSV file name"})]
    period_s: Union[number(gt=0, unit="s"), None] = None
    repeat: bool = False
    start_s: Time = 0.0


Profile = Union[Constant, Step, Sine, Ramp, File]


class ReferenceTable(Table, frozen=True):
    """[reference]: [reference.hip] and [reference.knee], each absent = hold the initial angle."""

    hip: Union[Profile, None] = None
    knee: Union[Profile, None] = None


def _profile(table, hold: float, joint: str, base: Path, source: str) -> JointProfile | FileProfile:
    rad = math.radians
    if table is None:
        return JointProfile("constant", hold)
    if isinstance(table, Constant):
        return JointProfile("constant", rad(table.angle_deg))
    if isinstance(table, Step):
        return JointProfile("step", rad(table.initial_deg), rad(table.final_deg), table.at_s)
    if isinstance(table, Sine):
        return JointProfile("sine", rad(table.min_deg), rad(table.max_deg), 0.0, table.frequency_hz,
                            1.0 if table.start == "min" else -1.0)
    if isinstance(table, Ramp):
        return JointProfile("ramp", rad(table.from_deg), rad(table.to_deg), table.start_s, table.duration_s)
    path = Path(table.path).expanduser()
    return load_file_profile(path if path.is_absolute() else base / path, joint, period_s=table.period_s,
                             repeat=table.repeat, start_s=table.start_s, label=f"{source}: reference.{joint}.path")


def parse_reference(table: dict, *, source: str = "<config>") -> ReferenceTable:
    """The checked [reference] table; an empty joint table holds, as an absent one does."""
    if isinstance(table, dict):
        table = {joint: value for joint, value in table.items() if not (joint in ("hip", "knee") and value == {})}
    return parse(ReferenceTable, table, source=source, table="reference")


def build_reference(table: ReferenceTable | dict, hold_hip: float = 0.0, hold_knee: float = 0.0, *,
                    base: str | Path | None = None, source: str = "<config>") -> Reference:
    """The session's reference from its ``[reference]`` table; hold_* (rad) for absent joints.

    base: the directory relative file paths resolve against (the session config's), default the
    current one; source: the file the table came from, for messages.
    """
    if not isinstance(table, ReferenceTable):
        table = parse_reference(table, source=source)
    base = Path.cwd() if base is None else Path(base)
    return Reference(hip=_profile(table.hip, hold_hip, "hip", base, source),
                     knee=_profile(table.knee, hold_knee, "knee", base, source))
