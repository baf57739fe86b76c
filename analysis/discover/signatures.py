"""Where the model and the data disagree: residual segments above the noise, and residual
statistics against the signals each effect would leave its mark on.

Signature signals, per joint, from the model's own simulation of each trial:
- cumulative_activation: each muscle's activation times its own history of activation
  (integrated with a 30 s leak), flexor minus extensor: the torque a fatigue would take away;
- direction_of_motion: tanh(velocity / 0.05 rad/s) (friction and hysteresis switch with it);
- stretch_velocity: the part of |velocity| above 0.5 rad/s, signed (a stretch reflex fires on it);
- stimulation_level: flexor minus extensor level (a recruitment curve bends with it);
- angle: the joint angle (a stiffness error grows with it);
- velocity: the joint velocity (a viscosity error, a velocity-dependent damping);
- activation: flexor minus extensor activation (a strength error);
- time: since the trial's start (a slow drift, a fatigue not tied to activation).
Each correlation comes with its band under no correlation, widened for the autocorrelation of
both series (`correlation_band`): outside the band is a signature.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fesloop.analysis.discover.statistics import correlation_band, noise_level
from fesloop.leg.parameters import JOINTS, MUSCLES
from fesloop.leg.state import activations, joint_angles, joint_velocities

__all__ = ["SIGNATURES", "signature_signals", "residual_signatures", "misfit_segments", "Segment"]

SIGNATURES = ("cumulative_activation", "direction_of_motion", "stretch_velocity", "stimulation_level", "angle",
              "velocity", "activation", "time")
_LEAK_S = 30.0
_SMOOTHING_VELOCITY = 0.05
_STRETCH_THRESHOLD = 0.5


def signature_signals(states: np.ndarray, time: np.ndarray, levels: np.ndarray, joint: int) -> dict[str, np.ndarray]:
    """The signature signals (n,) of joint 0 (hip) or 1 (knee) from simulated states (n, nx)."""
    angle = joint_angles(states)[:, joint]
    velocity = joint_velocities(states)[:, joint]
    flexor, extensor = MUSCLES.index(f"{JOINTS[joint]}_flexor"), MUSCLES.index(f"{JOINTS[joint]}_extensor")
    dt = np.diff(time, prepend=time[0])
    decay = np.exp(-dt / _LEAK_S)
    fatigue_torque = np.zeros(time.size)
    for muscle, sign in ((flexor, 1.0), (extensor, -1.0)):
        activation = np.clip(activations(states)[:, muscle], 0.0, None)
        history = np.zeros(time.size)
        for k in range(1, time.size):
            history[k] = history[k - 1] * decay[k] + activation[k] * dt[k]
        fatigue_torque += sign * activation * history
    return {
        "cumulative_activation": fatigue_torque,
        "direction_of_motion": np.tanh(velocity / _SMOOTHING_VELOCITY),
        "stretch_velocity": np.sign(velocity) * np.clip(np.abs(velocity) - _STRETCH_THRESHOLD, 0.0, None),
        "stimulation_level": levels[:, flexor] - levels[:, extensor],
        "angle": angle,
        "velocity": velocity,
        "activation": activations(states)[:, flexor] - activations(states)[:, extensor],
        "time": time - time[0],
    }


def residual_signatures(residuals: list[np.ndarray], signals: list[list[dict]]) -> list[dict]:
    """Per joint and signature: correlation with the residual over all trials, its band, and
    whether it lies outside. residuals: per trial (n, 2); signals: per trial, per joint."""
    out = []
    for joint, joint_name in enumerate(JOINTS):
        r = np.concatenate([res[:, joint] for res in residuals])
        for name in SIGNATURES:
            s = np.concatenate([trial_signals[joint][name] for trial_signals in signals])
            correlation, band = correlation_band(s, r)
            out.append({"joint": joint_name, "signal": name, "correlation": correlation, "band": band,
                        "signature": bool(abs(correlation) > band)})
    return out


@dataclass(frozen=True)
class Segment:
    joint: str
    start_s: float
    end_s: float
    peak_deg: float


def misfit_segments(time: np.ndarray, residuals: np.ndarray, noise_rad: float, *, window_s: float = 0.25,
                    minimum_s: float = 0.2) -> list[Segment]:
    """Stretches where the residual, averaged over `window_s`, exceeds 3 noise SDs of that
    average (and at least one noise SD): where the model misses, not where the goniometer jitters."""
    out = []
    if time.size < 3:
        return out
    dt = float(np.median(np.diff(time)))
    width = max(1, int(round(window_s / dt)))
    kernel = np.ones(width) / width
    threshold = max(3.0 * noise_rad / np.sqrt(width), noise_rad)
    for joint, joint_name in enumerate(JOINTS):
        smooth = np.convolve(residuals[:, joint], kernel, mode="same")
        above = np.abs(smooth) > threshold
        edges = np.flatnonzero(np.diff(np.concatenate([[0], above.astype(int), [0]])))
        for start, end in zip(edges[::2], edges[1::2]):
            if time[end - 1] - time[start] >= minimum_s:
                peak = float(np.degrees(smooth[start:end][np.argmax(np.abs(smooth[start:end]))]))
                out.append(Segment(joint_name, float(time[start]), float(time[end - 1]), peak))
    return out


def pooled_noise(residuals: list[np.ndarray]) -> float:
    """The goniometer noise SD, rad, estimated from all trials' residuals."""
    return noise_level(np.vstack(residuals))
