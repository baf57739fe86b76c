"""``fesloop tune``: linearise the plant at a session's operating point and propose PID gains.

    fesloop tune CONFIG [--joint knee|hip|both] [--plot DIR] [--json PATH]

The session's controller subject is linearised per joint at the mean of the reference (the
other joint regulated at its reference by its configured PID), with Eq. 2's activation and a
Pade approximation of the delay; the proposed gains minimise the ITAE of the linear step
response subject to phase margin >= 45 deg and gain margin >= 6 dB (`fesloop.analysis.tuning`).
Prints, for the proposed and the configured gains: gain and phase margins, crossover and
bandwidth (rad/s and Hz), rise time and overshoot. ``--json`` writes the same numbers;
``--plot DIR`` writes DIR/bode.png and DIR/step.png.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from fesloop.errors import UserError
from fesloop.whole_file import write_text

_JOINT_CHOICES = {"knee": ("knee",), "hip": ("hip",), "both": ("knee", "hip")}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="session config (TOML) with a 'pid' or 'pid+feedforward' [controller]")
    parser.add_argument("--joint", choices=tuple(_JOINT_CHOICES), default="both",
                        help="the joint(s) to tune (default: both; the knee first)")
    parser.add_argument("--plot", metavar="DIR", help="write bode.png and step.png (proposed vs configured) here")
    parser.add_argument("--json", metavar="PATH",
                        help="write the plant, the gains, the margins and the step-response numbers as JSON")


def run(args: argparse.Namespace) -> int:
    from fesloop.analysis.tuning import tune_session
    from fesloop.nodes.config import load_session

    config = load_session(args.config)
    result = tune_session(config, _JOINT_CHOICES[args.joint])
    print(format_result(result))
    if args.plot:
        directory = Path(args.plot)
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise UserError(f"--plot: cannot create {directory} ({error.strerror})") from None
        paths = plot_result(result, directory)
        for path in paths:
            print(f"  figure: {path}")
    if args.json:
        _write_json(Path(args.json), result.as_dict())
        print(f"  summary: {args.json}")
    return 0


def _number(value: float, digits: int = 3, width: int = 7) -> str:
    if value is None or not math.isfinite(value):
        return f"{'inf' if value == math.inf else '-':>{width}}"
    return f"{value:>{width}.{digits}g}"


def format_result(result) -> str:
    """The human table: per joint, the plant in one paragraph, then proposed and configured."""
    from fesloop.analysis.tuning import MIN_GAIN_MARGIN_DB, MIN_PHASE_MARGIN_DEG

    s = result.settings
    lines = [f"fesloop tune: {result.config}",
             f"  subject {result.subject}, {result.rate_hz:g} Hz, co_contraction {s.co_contraction:g}, "
             f"derivative filter {s.derivative_filter_s:g} s on {s.derivative_on}",
             f"  method: {result.method}"]
    header = (f"    {'':<11}{'kp':>7} {'ki':>7} {'kd':>7}  {'GM dB':>7} {'PM deg':>7}  "
              f"{'crossover rad/s (Hz)':>21}  {'bandwidth rad/s (Hz)':>21}  {'rise s':>7} {'overshoot %':>11}")
    for name, tuning in result.joints.items():
        m = tuning.mechanics
        other = "hip" if name == "knee" else "knee"
        other_angle = result.leg.hip_angle if other == "hip" else result.leg.knee_angle
        lines += ["",
                  f"  {name} at {math.degrees(m.angle):.1f} deg ({other} at {math.degrees(other_angle):.1f} deg, "
                  f"under its PID): inertia {m.inertia:.3f} kg m^2, stiffness {m.stiffness:.2f} N m/rad (gravity "
                  f"{m.stiffness_gravity:.2f}, passive {m.stiffness_passive:.2f}, active {m.stiffness_active:.2f}), "
                  f"damping {m.damping:.2f} N m s/rad (passive {m.damping_passive:.2f}, active "
                  f"{m.damping_active:.2f}): {m.natural_frequency:.2f} rad/s, damping ratio {m.damping_ratio:.2f}",
                  f"    gain {m.gain:.1f} N m per unit u ({m.muscle}, holding u {m.hold_net:+.3f}); activation "
                  f"{m.activation_frequency:.1f} rad/s, delay {1e3 * m.delay:.0f} ms + T/2 = "
                  f"{1e3 * m.modelled_delay:.0f} ms (Pade {result.leg.pade_order})",
                  header]
        for label, gains, metrics in (("proposed", tuning.proposed, tuning.proposed_metrics),
                                      ("configured", tuning.configured, tuning.configured_metrics)):
            crossover = f"{_number(metrics.crossover_rad_s, 3, 7)} ({_number(metrics.crossover_hz, 2, 5).strip()})"
            bandwidth = f"{_number(metrics.bandwidth_rad_s, 3, 7)} ({_number(metrics.bandwidth_hz, 2, 5).strip()})"
            lines.append(f"    {label:<11}{_number(gains.kp)} {_number(gains.ki)} {_number(gains.kd)}  "
                         f"{_number(metrics.gain_margin_db, 3)} {_number(metrics.phase_margin_deg, 3)}  "
                         f"{crossover:>21}  {bandwidth:>21}  {_number(metrics.rise_time_s, 3)} "
                         f"{_number(metrics.overshoot_pct, 3, 11)}"
                         + ("" if metrics.stable else "   UNSTABLE (linear closed loop)"))
        limit = s.output_limit - s.co_contraction
        if abs(m.hold_net) > limit:
            lines.append(f"    note: holding the operating point needs |u| = {abs(m.hold_net):.2f}, beyond the PID's "
                         f"limit {limit:g}: the loop saturates there")
        p = tuning.proposed_metrics
        if not (p.stable and p.gain_margin_db >= MIN_GAIN_MARGIN_DB - 0.05
                and p.phase_margin_deg >= MIN_PHASE_MARGIN_DEG - 0.05):
            lines.append(f"    note: no gains met GM >= {MIN_GAIN_MARGIN_DB:g} dB and PM >= "
                         f"{MIN_PHASE_MARGIN_DEG:g} deg on the linear model; the proposal is the best found")
    return "\n".join(lines)


def plot_result(result, directory: Path) -> list[Path]:
    """bode.png (loop L = C P, proposed vs configured) and step.png (closed loop), per joint."""
    import matplotlib

    matplotlib.use("Agg")
    import control
    import matplotlib.pyplot as plt
    import numpy as np

    from fesloop.analysis.tuning import closed_loop, loop_transfer

    joints = list(result.joints.values())
    omega = np.logspace(-1, 2.5, 600)
    styles = (("proposed", "tab:blue", "-"), ("configured", "0.4", "--"))
    figure, axes = plt.subplots(2, len(joints), figsize=(6.5 * len(joints), 6.5), squeeze=False, sharex=True)
    step_figure, step_axes = plt.subplots(1, len(joints), figsize=(6.5 * len(joints), 4), squeeze=False)
    for column, tuning in enumerate(joints):
        for label, color, line in styles:
            gains = tuning.proposed if label == "proposed" else tuning.configured
            metrics = tuning.proposed_metrics if label == "proposed" else tuning.configured_metrics
            plant = tuning.plant if label == "configured" else tuning.proposed_plant
            response = control.frequency_response(loop_transfer(plant, gains, tuning.tau, tuning.derivative_on),
                                                  omega)
            text = (f"{label} kp {gains.kp:.3g}, ki {gains.ki:.3g}, kd {gains.kd:.3g}: "
                    f"GM {metrics.gain_margin_db:.1f} dB, PM {metrics.phase_margin_deg:.0f} deg")
            axes[0, column].semilogx(omega, 20 * np.log10(np.squeeze(response.magnitude)), color=color, ls=line,
                                     label=text)
            axes[1, column].semilogx(omega, np.degrees(np.unwrap(np.squeeze(response.phase))), color=color, ls=line)
            closed = closed_loop(plant, gains, tuning.tau, tuning.derivative_on)
            t = np.linspace(0.0, 5.0, 1001)
            if metrics.stable:
                y = np.squeeze(control.step_response(closed, t).outputs)
                step_axes[0, column].plot(t, y, color=color, ls=line,
                                          label=f"{label}: rise {metrics.rise_time_s:.2f} s, overshoot "
                                                f"{metrics.overshoot_pct:.0f} %")
        axes[0, column].axhline(0.0, color="0.7", lw=0.8)
        axes[1, column].axhline(-180.0, color="0.7", lw=0.8)
        axes[0, column].set_title(f"{tuning.joint}: loop C(s) P(s), net activation -> rad")
        axes[0, column].set_ylabel("magnitude (dB)")
        axes[1, column].set_ylabel("phase (deg)")
        axes[1, column].set_xlabel("frequency (rad/s)")
        axes[0, column].legend(fontsize=8)
        step_axes[0, column].set_title(f"{tuning.joint}: linear closed loop, unit reference step")
        step_axes[0, column].set_xlabel("time (s)")
        step_axes[0, column].set_ylabel("angle / step")
        step_axes[0, column].legend(fontsize=8)
    paths = [directory / "bode.png", directory / "step.png"]
    from fesloop.analysis.figures import save_figure

    for fig, path in zip((figure, step_figure), paths):
        save_figure(fig, path)
    return paths


def _write_json(path: Path, data: dict) -> None:
    try:
        write_text(path, json.dumps(data, indent=2) + "\n")
    except OSError as error:
        raise UserError(f"{path}: cannot write ({error.strerror})") from None
