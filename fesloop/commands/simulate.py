"""``fesloop simulate``: drive a subject model with a trial's inputs, offline.

    fesloop simulate --model M.toml --trial T.csv --out S.csv [--plot S.png] [--json R.json]

Starts from the trial's first sample (angles from the trial, velocities from it or 0, at rest)
and writes time, hip_angle, knee_angle (rad) at the trial's time stamps.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fesloop.errors import UserError
from fesloop.whole_file import write_text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", default="default",
                        help="subject model file (TOML); 'default' is the shipped default subject")
    parser.add_argument("--trial", required=True, help="trial CSV: time, hip_angle, knee_angle, u_<muscle>, ...")
    parser.add_argument("--out", help="write the simulated angles to this CSV")
    parser.add_argument("--plot", help="draw measured against simulated angles into this PNG")
    parser.add_argument("--json", help="write the summary (RMS error per joint, samples, paths) as JSON")
    parser.add_argument("--max-step", type=float, default=None,
                        help="largest integration step in s (default: the model's accurate default)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from fesloop.leg import DEFAULT_MAX_STEP, load_subject, read_trial, simulate

    max_step = DEFAULT_MAX_STEP if args.max_step is None else args.max_step
    if not (max_step > 0.0 and max_step <= 0.1):
        raise UserError(f"--max-step: expected a step in (0, 0.1] s, got {args.max_step}")
    subject = load_subject(args.model)
    trial = read_trial(args.trial)
    result = simulate(subject, trial, max_step=max_step)
    if not np.all(np.isfinite(result.states)):
        raise UserError(f"{args.model}: the simulation of {args.trial} diverged (non-finite angles); "
                        "check the subject's stiffness and muscle parameters")
    hip_rms = float(np.degrees(np.sqrt(np.mean((result.hip_angle - trial.hip_angle) ** 2))))
    knee_rms = float(np.degrees(np.sqrt(np.mean((result.knee_angle - trial.knee_angle) ** 2))))
    if args.out:
        _write_angles(Path(args.out), trial, result)
    if args.plot:
        from fesloop.analysis.figures import plot_simulation

        plot_simulation(trial, result, Path(args.plot), title=f"{subject.name}: {trial.name}")
    summary = {"model": str(args.model), "trial": str(args.trial), "samples": int(trial.time.size),
               "duration_s": trial.duration, "rms_deg": {"hip": hip_rms, "knee": knee_rms},
               "out": args.out, "plot": args.plot}
    if args.json:
        write_text(args.json, json.dumps(summary, indent=2) + "\n")
    print(f"simulated {subject.name} on {trial.name}: {trial.time.size} samples, {trial.duration:.2f} s")
    print(f"  measured vs simulated RMS: hip {hip_rms:.2f} deg, knee {knee_rms:.2f} deg")
    for label, path in (("angles", args.out), ("figure", args.plot), ("summary", args.json)):
        if path:
            print(f"  {label}: {path}")
    return 0


def _write_angles(path: Path, trial, result) -> None:
    """The simulated angles as a trial CSV (time, hip_angle, knee_angle), which `read_trial`,
    `csv` and a spreadsheet all read; the trial's inputs stay in the trial file."""
    from dataclasses import replace

    from fesloop.leg import write_trial

    simulated = replace(trial, time=result.time, hip_angle=result.hip_angle, knee_angle=result.knee_angle)
    try:
        write_trial(simulated, path, inputs=False)
    except OSError as error:
        raise UserError(f"{path}: cannot write ({error.strerror})") from None
