"""Figures people would rather look at than read (PNG, matplotlib's Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fesloop.errors import UserError
from fesloop.whole_file import whole

__all__ = ["save_figure", "plot_simulation", "plot_session"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(figure, path: Path) -> Path:
    """Write `figure` as a PNG at `path` and close it; a UserError if the path is unwritable."""
    plt = _pyplot()
    figure.tight_layout()
    try:
        with whole(path) as partial:
            figure.savefig(partial, dpi=110)
    except OSError as error:
        raise UserError(f"{path}: cannot write figure ({error.strerror})") from None
    finally:
        plt.close(figure)
    return path


def plot_simulation(trial, result, path: Path, title: str = "") -> Path:
    """Measured against simulated hip and knee angles (deg), with the stimulation below."""
    plt = _pyplot()
    figure, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True, gridspec_kw={"height_ratios": [2, 2, 1]})
    for axis, joint, measured, simulated in ((axes[0], "hip", trial.hip_angle, result.hip_angle),
                                             (axes[1], "knee", trial.knee_angle, result.knee_angle)):
        axis.plot(trial.time, np.degrees(measured), color="0.3", lw=1.2, label="measured")
        axis.plot(result.time, np.degrees(simulated), color="tab:blue", lw=1.2, label="simulated")
        axis.set_ylabel(f"{joint} flexion (deg)")
        axis.grid(alpha=0.3)
        axis.legend(loc="upper right", fontsize=8)
    from fesloop.leg.layout import MUSCLES

    for index, muscle in enumerate(MUSCLES):
        axes[2].step(trial.time, trial.levels[:, index], where="post", lw=1, label=muscle)
    axes[2].set_ylabel("stimulation")
    axes[2].set_ylim(-0.05, 1.05)
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="upper right", fontsize=7, ncol=4)
    if title:
        axes[0].set_title(title)
    return save_figure(figure, path)


def plot_session(session, path: Path, title: str = "") -> Path:
    """A recorded session: reference against measured hip and knee angles (deg), and the
    stimulation level delivered per channel."""
    from fesloop.leg.layout import MUSCLES

    plt = _pyplot()
    rate = float(session.info.get("rate_hz", 100.0))
    states = session.topic("joint_state")
    references = session.topic("reference")
    stims = session.topic("stim")
    figure, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True, gridspec_kw={"height_ratios": [2, 2, 1.3]})
    for axis, joint in ((axes[0], "hip"), (axes[1], "knee")):
        if references:
            axis.plot([e.data["tick"] / rate for e in references],
                      [np.degrees(e.data[joint]["angle"]) for e in references], color="0.4", lw=1.2, ls="--",
                      label="reference")
        axis.plot([e.data["tick"] / rate for e in states], [np.degrees(e.data[joint]["angle"]) for e in states],
                  color="tab:blue", lw=1.4, label="measured")
        axis.set_ylabel(f"{joint} flexion (deg)")
        axis.grid(alpha=0.3)
        axis.legend(loc="upper right", fontsize=8)
    for muscle in MUSCLES:
        axes[2].step([e.data["tick"] / rate for e in stims], [e.data[muscle]["level"] for e in stims], where="post",
                     lw=1, label=muscle)
    axes[2].set_ylabel("stimulation level")
    axes[2].set_ylim(-0.05, 1.05)
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="upper right", fontsize=7, ncol=4)
    axes[0].set_title(title or f"session {session.info.get('config_name', session.path.stem)}")
    return save_figure(figure, path)
