"""The PNG figures of ``fesloop report`` (matplotlib, Agg backend).

`draw_figures(source, report, out_dir, reevaluation)` writes, on the session time axis (s),
with controller swaps (green) and stimulator faults (red) as vertical lines:

- ``angles.png``: hip and knee flexion (deg), measured and (if recorded) reference;
- ``errors.png``: tracking error measured - reference (deg), only with references;
- ``stimulation.png``: the level delivered per channel, one panel per muscle;
- ``latency.png``: histogram of the state -> stimulation latency (us), only for a recording;
- ``pulses.png``: current (mA) and pulse width (us) per device channel as the RehaStim 2
  emulator logged them (each held until the channel's next row), only with a pulse log;
- ``reevaluation.png``: recorded against re-evaluated activations per muscle (``--controller``).

Returns {name: path} of the files written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fesloop.analysis.figures import save_figure
from fesloop.leg.layout import MUSCLES

__all__ = ["draw_figures", "EVENT_COLOURS"]

EVENT_COLOURS = {"controller_swap": "tab:green", "stimulator_fault": "tab:red"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _mark_events(axes, events) -> None:
    for axis in np.atleast_1d(axes):
        for event in events:
            axis.axvline(event["t_s"], color=EVENT_COLOURS.get(event["kind"], "0.5"), lw=1, ls=":", alpha=0.9)


def draw_figures(source, report: dict, out_dir: Path, reevaluation=None) -> dict[str, Path]:
    plt = _pyplot()
    out_dir = Path(out_dir)
    events = report.get("events", [])
    written: dict[str, Path] = {}
    title = f"{source.kind.upper()} {source.name}"

    figure, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for axis, joint in zip(axes, ("hip", "knee")):
        if source.reference is not None:
            axis.plot(source.reference["time"], np.degrees(source.reference[joint]), color="0.4", ls="--", lw=1.2,
                      label="reference")
        axis.plot(source.time, np.degrees(getattr(source, joint)), color="tab:blue", lw=1.3, label="measured")
        axis.set_ylabel(f"{joint} flexion (deg)")
        axis.grid(alpha=0.3)
        axis.legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{title}: joint angles")
    axes[-1].set_xlabel("time (s)")
    _mark_events(axes, events)
    written["angles"] = save_figure(figure, out_dir / "angles.png")

    if "tracking" in report and source.session is not None:
        from fesloop.analysis.summary import tracking_errors

        errors = tracking_errors(source.session)
        figure, axis = plt.subplots(figsize=(9, 3.5))
        for joint, colour in (("hip", "tab:orange"), ("knee", "tab:blue")):
            axis.plot(errors["tick"] / source.rate_hz, np.degrees(errors[joint]), color=colour, lw=1.1,
                      label=f"{joint} (RMS {report['tracking'][joint]['rms_deg']:.2f} deg)")
        axis.axhline(0.0, color="0.5", lw=0.8)
        axis.set_ylabel("measured - reference (deg)")
        axis.set_xlabel("time (s)")
        axis.set_title(f"{title}: tracking error")
        axis.grid(alpha=0.3)
        axis.legend(loc="upper right", fontsize=8)
        _mark_events(axis, events)
        written["errors"] = save_figure(figure, out_dir / "errors.png")

    figure, axes = plt.subplots(len(MUSCLES), 1, figsize=(9, 7), sharex=True)
    for index, (axis, muscle) in enumerate(zip(axes, MUSCLES)):
        if source.levels.size:
            axis.step(source.stim_time, source.levels[:, index], where="post", lw=1.1, color=f"C{index}")
        stats = report["stimulation"][muscle]
        charge = "" if stats["charge_uC"] is None else f", {stats['charge_uC']:.0f} uC"
        axis.set_ylabel(muscle.replace("_", "\n"), fontsize=8)
        axis.set_ylim(-0.05, 1.05)
        axis.grid(alpha=0.3)
        axis.text(0.01, 0.85, f"above 0: {stats['time_above_threshold_s']:.2f} s, mean {stats['mean_level']:.3f}"
                  f"{charge}", transform=axis.transAxes, fontsize=7)
    axes[0].set_title(f"{title}: stimulation level delivered per channel")
    axes[-1].set_xlabel("time (s)")
    _mark_events(axes, events)
    written["stimulation"] = save_figure(figure, out_dir / "stimulation.png")

    if source.session is not None:
        from fesloop.analysis.report import recorded_latencies_ns

        latencies = recorded_latencies_ns(source.session) / 1e3
        if latencies.size:
            figure, axis = plt.subplots(figsize=(7, 3.5))
            axis.hist(latencies, bins=min(60, max(10, latencies.size // 5)), color="tab:purple", alpha=0.8)
            stats = report["latency_us"]["recording"]
            for key, style in (("p50", "-"), ("p99", "--")):
                axis.axvline(stats[key], color="k", ls=style, lw=1, label=f"{key} {stats[key]:.0f} us")
            axis.set_xlabel("joint state stamp -> stimulation received (us)")
            axis.set_ylabel("ticks")
            axis.set_title(f"{title}: state -> stimulation latency")
            axis.legend(fontsize=8)
            written["latency"] = save_figure(figure, out_dir / "latency.png")

    if source.pulses is not None:
        written["pulses"] = _draw_pulses(plt, source, report, title, events, out_dir / "pulses.png")

    if reevaluation is not None:
        figure, axes = plt.subplots(len(MUSCLES), 1, figsize=(9, 7), sharex=True)
        rms = reevaluation.rms_difference()
        for index, (axis, muscle) in enumerate(zip(axes, MUSCLES)):
            axis.plot(reevaluation.time, reevaluation.recorded[:, index], color="0.3", lw=1.1, label="recorded")
            axis.plot(reevaluation.time, reevaluation.activations[:, index], color=f"C{index}", lw=1.1,
                      label=f"{reevaluation.controller} (re-evaluated)")
            axis.set_ylabel(muscle.replace("_", "\n"), fontsize=8)
            axis.set_ylim(-0.05, 1.05)
            axis.grid(alpha=0.3)
            text = "n/a" if rms[muscle] is None else f"{rms[muscle]:.3f}"
            axis.text(0.01, 0.85, f"RMS difference {text}", transform=axis.transAxes, fontsize=7)
        axes[0].legend(loc="upper right", fontsize=7)
        axes[0].set_title(f"{title}: activations, recorded vs {reevaluation.config.name} (open loop)")
        axes[-1].set_xlabel("time (s)")
        _mark_events(axes, events)
        written["reevaluation"] = save_figure(figure, out_dir / "reevaluation.png")
    return written


def _draw_pulses(plt, source, report: dict, title: str, events, path: Path) -> Path:
    from fesloop.analysis.report import pulse_session_time

    log = source.pulses
    times = pulse_session_time(source)
    figure, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for index, (channel, stats) in enumerate(report["device"]["channels"].items()):
        mine = log.channel == int(channel)
        for axis, values in zip(axes, (log.current_ma, log.pulse_width_us)):
            axis.step(times[mine], values[mine], where="post", lw=1.1, color=f"C{index}",
                      label=f"channel {channel} ({stats['pulse_trains']} trains)")
    for axis, label in zip(axes, ("current (mA)", "pulse width (us)")):
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7)
    axes[0].set_title(f"{title}: pulse trains the device got ({log.path.name})")
    axes[-1].set_xlabel("time (s)")
    _mark_events(axes, events)
    return save_figure(figure, path)
