"""The discovery's figures (PNG): angles, residuals over time, residual signatures, the
candidate scoreboard and the gaps per trial."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fesloop.analysis.discover.statistics import bootstrap_rms
from fesloop.analysis.figures import _pyplot, save_figure
from fesloop.leg.layout import JOINTS

__all__ = ["draw_figures"]


def _label(discovery) -> str:
    added = tuple(discovery.effects) + tuple(discovery.terms_added)
    return " + ".join(added) if added else "none found"


def plot_angles(discovery, path: Path) -> Path:
    """Measured vs the given model vs the improved one, every trial, hip and knee (deg)."""
    plt = _pyplot()
    gaps = discovery.gaps
    figure, axes = plt.subplots(len(gaps), 2, figsize=(12, 1.9 * len(gaps) + 0.6), squeeze=False)
    for row, gap in enumerate(gaps):
        t = gap.trial.time
        for joint in range(2):
            axis = axes[row, joint]
            measured = (gap.trial.hip_angle, gap.trial.knee_angle)[joint]
            axis.plot(t, np.degrees(measured), color="0.45", lw=0.8, label="measured")
            axis.plot(t, np.degrees(gap.simulated_before[:, joint]), color="tab:red", lw=1.0, label="given model")
            axis.plot(t, np.degrees(gap.simulated_after[:, joint]), color="tab:blue", lw=1.0, label=_label(discovery))
            held = " (held out)" if gap.heldout else ""
            axis.set_title(f"{gap.trial.name}{held}: {JOINTS[joint]}", fontsize=8)
            axis.set_ylabel("deg", fontsize=8)
            axis.tick_params(labelsize=7)
            axis.grid(alpha=0.3)
    axes[0, 1].legend(loc="upper right", fontsize=7)
    for axis in axes[-1]:
        axis.set_xlabel("time (s)")
    return save_figure(figure, path)


def plot_residuals(discovery, path: Path) -> Path:
    """Residual (simulated - measured) of the refitted base model over time, stimulation shaded."""
    plt = _pyplot()
    gaps = discovery.gaps
    figure, axes = plt.subplots(len(gaps), 1, figsize=(11, 1.6 * len(gaps) + 0.6), squeeze=False)
    noise = discovery.noise_deg
    for row, gap in enumerate(gaps):
        axis = axes[row, 0]
        t = gap.trial.time
        stimulated = gap.trial.levels.max(axis=1) > 0
        if stimulated.any():
            axis.fill_between(t, 0, 1, where=stimulated, step="post", color="gold", alpha=0.3,
                              transform=axis.get_xaxis_transform(), label="stimulation on")
        for joint, color in ((0, "tab:purple"), (1, "tab:green")):
            axis.plot(t, np.degrees(gap.refit[:, joint]), color=color, lw=0.8, label=f"{JOINTS[joint]} (base refit)")
            axis.plot(t, np.degrees(gap.after[:, joint]), color=color, lw=0.6, alpha=0.45, ls="--",
                      label=f"{JOINTS[joint]} (with {_label(discovery)})")
        axis.axhspan(-2 * noise, 2 * noise, color="0.85", zorder=0)
        for segment in discovery.segments.get(gap.trial.name, []):
            axis.axvspan(segment.start_s, segment.end_s, ymin=0.0, ymax=0.06, color="tab:red")
        axis.set_title(f"{gap.trial.name}" + (" (held out)" if gap.heldout else ""), fontsize=8)
        axis.set_ylabel("residual deg", fontsize=8)
        axis.tick_params(labelsize=7)
    axes[0, 0].legend(loc="upper right", fontsize=6, ncol=3)
    axes[-1, 0].set_xlabel("time (s); grey band: 2 noise SD; red ticks: misfit above the noise")
    return save_figure(figure, path)


def plot_signatures(discovery, path: Path) -> Path:
    """Correlation of the base model's residual with each signature signal, with its band."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharey=True)
    for joint, axis in enumerate(axes):
        rows = [s for s in discovery.signatures if s["joint"] == JOINTS[joint]]
        y = np.arange(len(rows))
        values = [s["correlation"] for s in rows]
        bands = [s["band"] for s in rows]
        colors = ["tab:red" if s["signature"] else "0.6" for s in rows]
        axis.barh(y, values, color=colors)
        axis.errorbar(np.zeros(len(rows)), y, xerr=bands, fmt="none", ecolor="k", capsize=3, lw=0.8)
        axis.set_yticks(y, [s["signal"].replace("_", " ") for s in rows], fontsize=8)
        axis.set_xlim(-1, 1)
        axis.axvline(0, color="k", lw=0.5)
        axis.set_title(f"{JOINTS[joint]}: residual vs signature (red: outside the band)", fontsize=9)
        axis.set_xlabel("correlation")
    return save_figure(figure, path)


def plot_scoreboard(discovery, path: Path) -> Path:
    """Held-out RMS error of every candidate refitted in every round against the model it must
    beat; the ones screened out are named without a bar."""
    plt = _pyplot()
    rounds = discovery.selection.rounds
    figure, axes = plt.subplots(1, len(rounds), figsize=(5 * len(rounds), 3.6), squeeze=False)
    for axis, round_ in zip(axes[0], rounds):
        names = [c.name for c in round_.candidates]
        scores = [c.score for c in round_.candidates]
        colors = ["tab:green" if c.name == round_.winner else ("tab:orange" if c.passes else "0.6")
                  for c in round_.candidates]
        y = np.arange(len(names))
        scored = np.isfinite(scores)
        axis.barh(y[scored], np.asarray(scores)[scored], color=[c for c, s in zip(colors, scored) if s])
        for k in np.flatnonzero(~scored):  # never refitted jointly, so never scored held out
            axis.text(0.02, y[k], "screened out", va="center", fontsize=7, color="0.4",
                      transform=axis.get_yaxis_transform())  # x in axes fractions: a round may have no bar
        axis.axvline(round_.current.heldout_rms_deg, color="tab:red", ls="--",
                     label=f"current model {round_.current.heldout_rms_deg:.2f}")
        axis.axvline(discovery.noise_deg, color="k", ls=":", label=f"noise {discovery.noise_deg:.2f}")
        axis.set_yticks(y, [n.replace("_", " ") for n in names], fontsize=8)
        axis.set_xlim(left=0.0)
        axis.set_ylim(-0.6, len(names) - 0.4)
        axis.set_xlabel("held-out RMS (deg)")
        before = " + ".join(round_.effects_before) or "base"
        axis.set_title(f"round {round_.index} (from {before}): {round_.winner or 'nothing added'}", fontsize=9)
        axis.legend(fontsize=7, loc="lower right")
    return save_figure(figure, path)


def plot_gaps(discovery, path: Path) -> Path:
    """Gap per trial before and after, with bootstrap intervals; held-out trials marked."""
    plt = _pyplot()
    rng = np.random.default_rng(0)
    gaps = discovery.gaps
    figure, axis = plt.subplots(figsize=(max(6, 0.8 * len(gaps) + 2), 3.8))
    x = np.arange(len(gaps))
    for offset, attribute, color, label in ((-0.2, "before", "tab:red", "given model"),
                                            (0.2, "after", "tab:blue", _label(discovery))):
        values, lows, highs = [], [], []
        for gap in gaps:
            r = getattr(gap, attribute)
            values.append(np.degrees(np.sqrt(np.mean(r ** 2))))
            low, high = bootstrap_rms(r, rng)
            lows.append(np.degrees(low))
            highs.append(np.degrees(high))
        values = np.array(values)
        axis.bar(x + offset, values, width=0.4, color=color, label=label,
                 yerr=[values - np.array(lows), np.array(highs) - values], capsize=2)
    axis.axhline(discovery.noise_deg, color="k", ls=":", label="noise")
    axis.set_xticks(x, [g.trial.name + ("\n(held out)" if g.heldout else "") for g in gaps], fontsize=7, rotation=30)
    axis.set_ylabel("RMS gap (deg)")
    axis.legend(fontsize=8)
    return save_figure(figure, path)


def draw_figures(discovery, folder: Path) -> list[Path]:
    folder = Path(folder)
    return [plot_angles(discovery, folder / "angles.png"), plot_residuals(discovery, folder / "residuals.png"),
            plot_signatures(discovery, folder / "signatures.png"), plot_scoreboard(discovery, folder / "scoreboard.png"),
            plot_gaps(discovery, folder / "gaps.png")]


