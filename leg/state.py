"""The leg's mutable state, with named fields (MuJoCo's "data" beside the immutable model).

Angles in rad (flexion positive), velocities in rad/s, activations dimensionless in [0, 1]
(their rates in 1/s), effect states as each effect defines them, time in s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fesloop.leg import layout

__all__ = ["LegState", "joint_angles", "joint_velocities", "activations"]


@dataclass
class LegState:
    time: float = 0.0
    hip_angle: float = 0.0
    knee_angle: float = 0.0
    hip_velocity: float = 0.0
    knee_velocity: float = 0.0
    activation: np.ndarray = field(default_factory=lambda: np.zeros(layout.N_MUSCLES))
    activation_rate: np.ndarray = field(default_factory=lambda: np.zeros(layout.N_MUSCLES))
    effect_states: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def to_vector(self) -> np.ndarray:
        """The integrator's state vector (layout in `fesloop.leg.layout`)."""
        head = [self.hip_angle, self.knee_angle, self.hip_velocity, self.knee_velocity]
        return np.concatenate([head, self.activation, self.activation_rate, self.effect_states]).astype(float)

    @classmethod
    def from_vector(cls, x: np.ndarray, time: float = 0.0) -> "LegState":
        x = np.asarray(x, dtype=float)
        head = x[:layout.X_ACTIVATION].tolist()  # the joints' four, as floats in one call
        return cls(
            time=time,
            hip_angle=head[layout.X_HIP_ANGLE],
            knee_angle=head[layout.X_KNEE_ANGLE],
            hip_velocity=head[layout.X_HIP_VELOCITY],
            knee_velocity=head[layout.X_KNEE_VELOCITY],
            activation=x[layout.X_ACTIVATION:layout.X_ACTIVATION + layout.N_MUSCLES].copy(),
            activation_rate=x[layout.X_ACTIVATION_RATE:layout.X_ACTIVATION_RATE + layout.N_MUSCLES].copy(),
            effect_states=x[layout.STATE_BASE:].copy(),
        )


# views into the integrator's states (..., nx), so that no one outside fesloop.leg indexes them
def joint_angles(states: np.ndarray) -> np.ndarray:
    """(..., 2) hip and knee flexion angles, rad, of the states (..., nx)."""
    return states[..., layout.X_HIP_ANGLE:layout.X_KNEE_ANGLE + 1]


def joint_velocities(states: np.ndarray) -> np.ndarray:
    """(..., 2) hip and knee flexion velocities, rad/s, of the states (..., nx)."""
    return states[..., layout.X_HIP_VELOCITY:layout.X_KNEE_VELOCITY + 1]


def activations(states: np.ndarray) -> np.ndarray:
    """(..., 4) activations A in MUSCLES order of the states (..., nx)."""
    return states[..., layout.X_ACTIVATION:layout.X_ACTIVATION + layout.N_MUSCLES]
