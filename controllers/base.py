"""The controller interface: samples in, four stimulation levels out.

Calling convention (every controller in this package, and any a user plugs in):

    levels = controller.update(t, state, reference, dt)

- ``t`` s, the time stamp of the measured state; ``dt`` s, the control period, given
  explicitly (a controller never reads a clock, so tests never sleep).
- ``state``: `JointSample`, the measured angles (rad, flexion positive, ``docs/MODEL.md``) and
  velocities (rad/s).
- ``reference``: `ReferenceSample`, the desired angles, velocities and accelerations
  (rad, rad/s, rad/s^2). NaN anywhere means "nothing to track yet".
- returns a float array of shape (4,), the stimulation levels in [0, 1] in ``MUSCLES`` order
  (hip_flexor, hip_extensor, knee_flexor, knee_extensor): always finite, always clipped. A
  command is computed only when the reference and the measurement are both finite (and dt is
  a finite number > 0); otherwise the output is zero on every channel.

Net activation of a joint: u in [-1, 1], positive = flexor, negative = extensor;
`allocate` turns the two nets into the four antagonist levels and `net_activation` goes back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fesloop.leg.layout import MUSCLES, N_MUSCLES
from fesloop.schema import invalid, number

__all__ = ["JointSample", "ReferenceSample", "Controller", "MUSCLES", "NOTHING_TO_TRACK", "allocate",
           "net_activation", "is_finite_sample", "is_valid_period", "zero_levels", "OutputLimit", "CoContraction",
           "check_level_limits"]

# the two keys every allocating controller's table has (see `allocate`)
OutputLimit = number(gt=0, le=1, doc="max level of any muscle")
CoContraction = number(ge=0, le=1, doc="level floor on both muscles of a joint, below output_limit")


def check_level_limits(config) -> None:
    """For a table's ``__post_init__``: co_contraction must leave room below output_limit."""
    if not config.co_contraction < config.output_limit:
        raise invalid("co_contraction", f"a number in [0, {config.output_limit:g})", config.co_contraction)


@dataclass(frozen=True, slots=True)
class JointSample:
    """Measured joint state: angles in rad (flexion +), velocities in rad/s."""

    hip_angle: float
    knee_angle: float
    hip_velocity: float = 0.0
    knee_velocity: float = 0.0


@dataclass(frozen=True, slots=True)
class ReferenceSample:
    """Desired joint trajectory point: rad, rad/s, rad/s^2. NaN means "nothing to track yet"."""

    hip_angle: float
    knee_angle: float
    hip_velocity: float = 0.0
    knee_velocity: float = 0.0
    hip_acceleration: float = 0.0
    knee_acceleration: float = 0.0


NOTHING_TO_TRACK = ReferenceSample(*(math.nan,) * 6)
"""The reference a controller host holds before the first one arrives (ros2_controllers)."""


class Controller(Protocol):
    """What the controller host calls. See the module docstring for the convention."""

    name: str

    def reset(self) -> None:
        """Forget all internal state (integrators, filters, memories)."""

    def update(self, t: float, state: JointSample, reference: ReferenceSample, dt: float) -> np.ndarray:
        """Four levels in [0, 1], MUSCLES order; zeros unless state, reference and dt are finite."""

    def terms(self) -> dict[str, float]:
        """The internals of the last update (e.g. hip_p, hip_i, hip_d, knee_p, ...), finite floats."""

    def seed_from(self, levels: np.ndarray) -> None:
        """Bumpless hot swap: start so that the first output equals `levels` as far as possible."""


def zero_levels() -> np.ndarray:
    """A fresh (4,) array of zeros: no stimulation on any channel."""
    return np.zeros(N_MUSCLES)


def is_finite_sample(sample) -> bool:
    """True when every field of a `JointSample` / `ReferenceSample` is a finite real number."""
    try:  # the slots, not dataclasses.astuple: that deep-copies and cost the loop 20 us a tick
        return all(math.isfinite(float(getattr(sample, name))) for name in sample.__slots__)
    except (TypeError, ValueError, AttributeError):
        return False


def is_valid_period(dt) -> bool:
    """True when `dt` (s) is a finite real number > 0."""
    try:
        return not isinstance(dt, bool) and math.isfinite(float(dt)) and float(dt) > 0.0
    except (TypeError, ValueError):
        return False


def allocate(hip_net: float, knee_net: float, co_contraction: float = 0.0, output_limit: float = 1.0) -> np.ndarray:
    """Antagonist allocation of two net activations to four levels (MUSCLES order).

    net u > 0: flexor = u + floor, extensor = floor; u < 0: extensor = -u + floor,
    flexor = floor (floor = `co_contraction`). Each level is clipped to [0, output_limit].
    A non-finite net gives zero on both muscles of that joint.
    """
    levels = []  # in floats, one array at the end: numpy on four numbers costs more than the sums
    for u in (float(hip_net), float(knee_net)):
        if math.isfinite(u):
            levels += (min(max(max(u, 0.0) + co_contraction, 0.0), output_limit),
                       min(max(max(-u, 0.0) + co_contraction, 0.0), output_limit))
        else:
            levels += (0.0, 0.0)
    return np.array(levels)


def net_activation(levels) -> tuple[float, float]:
    """(hip, knee) net activations flexor - extensor of four levels; non-finite levels count as 0."""
    values = np.asarray(levels, dtype=float).reshape(N_MUSCLES)
    values = np.clip(np.where(np.isfinite(values), values, 0.0), 0.0, 1.0)
    return float(values[0] - values[1]), float(values[2] - values[3])
