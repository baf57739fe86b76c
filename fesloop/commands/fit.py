"""``fesloop fit``: fit a subject's passive and muscle parameters from the Section III experiments.

    fesloop fit pull DATA.csv --joint knee|hip [--hip-angle RAD | --knee-angle RAD] [--viscosity K]
    fesloop fit drop DATA.csv --joint knee|hip [--hip-angle RAD | --knee-angle RAD]
                              [--assume inertia|stiffness] [--free viscosity,c5,c6]
    fesloop fit isokinetic DATA.csv --muscle knee_extensor [--level U] [--isometric-tolerance W]
    common: [--model M.toml] [--out M2.toml] [--plot FIG.png] [--json R.json]

Starts from --model (default: the shipped default subject), prints the fitted values with 95 %
confidence intervals, and with --out writes the --model file with only the fitted keys changed
(its comments and layout kept) and their standard errors in its [uncertainty] table.
The CSV columns are in README.md ("Identification") and in each fesloop.analysis.identify module.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from fesloop.errors import UserError
from fesloop.progress import shown
from fesloop.whole_file import write_text

# the muscles of fesloop.leg.layout.MUSCLES, spelt out so that `--help` does not import the model
_MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="experiment", metavar="EXPERIMENT", parser_class=type(parser))
    sub.required = True
    pull = sub.add_parser("pull", help="Eq. 7's stiffness c1..c6 from a slow pull (angle, torque[, velocity])",
                          description="Fit Eq. 7's c1..c6 to a pull test after subtracting gravity "
                                      "(CSV: angle rad, torque N m applied in flexion, optional velocity rad/s).")
    _joint_arguments(pull)
    pull.add_argument("--viscosity", type=float, default=None,
                      help="N m s/rad to subtract as K*velocity and write (default: the model's, e.g. from a drop)")
    drop = sub.add_parser("drop", help="pendulum test: second-order fit, then the model's viscosity and stiffness",
                          description="Fit a released joint's swing (CSV: time s from release, angle rad): an "
                                      "underdamped second-order response, then the model itself by simulation.")
    _joint_arguments(drop)
    drop.add_argument("--assume", choices=("inertia", "stiffness"), default="inertia",
                      help="second-order fit: take the inertia from the segments (default) or the stiffness from "
                           "gravity and the model's passive stiffness")
    drop.add_argument("--free", default="viscosity,c5,c6",
                      help="model fit: comma-separated parameters to fit, of c1..c6, viscosity, inertia "
                           "(default viscosity,c5,c6)")
    iso = sub.add_parser("isokinetic", help="Eq. 3 and 4 of one muscle from dynamometer contractions",
                         description="Fit Eq. 3 (isometric rows) and Eq. 4 (isokinetic rows, normalised) "
                                     "(CSV: angle rad, velocity rad/s, torque N m, optional level).")
    iso.add_argument("--muscle", required=True, choices=_MUSCLES)
    iso.add_argument("--level", type=float, default=None,
                     help="stimulation level in (0, 1] of every row when the file has no level column (default 1)")
    iso.add_argument("--isometric-tolerance", type=float, default=0.05,
                     help="rows with |velocity| below this (rad/s) are isometric (default 0.05)")
    for command in (pull, drop, iso):
        command.add_argument("data", metavar="DATA.csv", help="the experiment's CSV file")
        command.add_argument("--model", default="default",
                             help="subject file to start from (TOML); 'default' is the shipped default subject")
        command.add_argument("--out", help="write the fitted subject file here (only the fitted keys change)")
        command.add_argument("--plot", help="draw the data and the fit into this PNG")
        command.add_argument("--json", help="write the fit (values, intervals, correlations) as JSON")


def _joint_arguments(parser) -> None:
    parser.add_argument("--joint", required=True, choices=("knee", "hip"))
    parser.add_argument("--hip-angle", type=float, default=None,
                        help="knee tests: the held thigh's angle from the downward vertical, rad (default 0; "
                             "1.571 = thigh horizontal, sitting or supine at a table edge)")
    parser.add_argument("--knee-angle", type=float, default=None,
                        help="hip tests: the braced knee's flexion angle, rad (default 0 = straight)")


def _held_angle(args) -> float:
    if args.joint == "knee" and args.knee_angle is not None:
        raise UserError("--knee-angle: a knee test holds the thigh; give its angle with --hip-angle")
    if args.joint == "hip" and args.hip_angle is not None:
        raise UserError("--hip-angle: a hip test swings the hip; give the braced knee's angle with --knee-angle")
    value = args.hip_angle if args.joint == "knee" else args.knee_angle
    value = 0.0 if value is None else value
    if not (math.isfinite(value) and abs(value) <= 3.5):
        name = "--hip-angle" if args.joint == "knee" else "--knee-angle"
        raise UserError(f"{name}: expected an angle in rad within [-3.5, 3.5], got {value}")
    return float(value)


def run(args: argparse.Namespace) -> int:
    from fesloop.leg import load_subject

    subject = load_subject(args.model)
    experiment = {"pull": _pull, "drop": _drop, "isokinetic": _isokinetic}[args.experiment]
    with shown(f"fit {args.experiment}"):
        fit, report, lines, plot = experiment(args, subject)
    if args.out:
        from fesloop.leg.subject_file import default_subject_path, update_subject_text

        # the --model file with the fitted values in place: its comments and layout are kept
        model = default_subject_path() if str(args.model) == "default" else Path(args.model)
        text = update_subject_text(model.read_text(encoding="utf-8-sig"), fit.subject, source=f"{args.out} (fitted)")
        try:
            write_text(args.out, text)
        except OSError as error:
            raise UserError(f"{args.out}: cannot write ({error.strerror})") from None
    if args.plot:
        plot(fit, Path(args.plot), title=f"{subject.name}: {Path(args.data).name}")
    report.update({"experiment": args.experiment, "data": str(args.data), "model": str(args.model),
                   "out": args.out, "plot": args.plot, "changed": list(fit.changed)})
    if args.json:
        try:
            write_text(args.json, json.dumps(report, indent=2) + "\n")
        except OSError as error:
            raise UserError(f"{args.json}: cannot write ({error.strerror})") from None
    print("\n".join(lines))
    if args.out:
        print(f"  written: {args.out} (changed: {', '.join(fit.changed)})")
        errors = [name for name, _ in fit.subject.uncertainty if name not in dict(subject.uncertainty)
                  or dict(subject.uncertainty)[name] != fit.subject.standard_error(name)]
        if errors:
            print(f"  standard errors in its [uncertainty] table: {', '.join(errors)} (fesloop discover's prior)")
    else:
        print("  not written (give --out M2.toml to save the fitted subject)")
    for label, path in (("figure", args.plot), ("summary", args.json)):
        if path:
            print(f"  {label}: {path}")
    return 0


def _table(estimate, names=None, indent="  ", assumed=()) -> list[str]:
    names = estimate.names if names is None else names
    lines = [f"{indent}{'parameter':<20} {'value':>11}   {'95 % interval':<27} unit"]
    for name in names:
        i = estimate.index(name)
        low, high = estimate.intervals[i]
        interval = f"[{low:.4g}, {high:.4g}]" if math.isfinite(estimate.stderr[i]) else "not determined by the data"
        interval = "assumed" if name in assumed else interval
        note = "  (at a bound: interval unreliable)" if estimate.at_bound[i] else ""
        lines.append(f"{indent}{name:<20} {estimate.values[i]:>11.5g}   {interval:<27} {estimate.units[i]}{note}")
    pairs = [p for p in estimate.collinear() if p[0] in names and p[1] in names]
    if pairs:
        lines.append(f"{indent}nearly collinear (|r| > 0.95; each alone is poorly determined, their combination "
                     "well): " + ", ".join(f"{a}~{b} r = {r:+.3f}" for a, b, r in pairs))
    return lines


def _pull(args, subject):
    from fesloop.analysis.identify.plots import plot_pull
    from fesloop.analysis.identify.pull import fit_pull, read_pull

    held = _held_angle(args)
    if args.viscosity is not None and not (math.isfinite(args.viscosity) and args.viscosity >= 0.0):
        raise UserError(f"--viscosity: expected a number >= 0 (N m s/rad), got {args.viscosity}")
    data = read_pull(args.data)
    fit = fit_pull(subject, args.joint, data["angle"], data["torque"], data.get("velocity"), other_angle=held,
                   viscosity=args.viscosity, source=str(args.data))
    e = fit.estimate
    held_text = f"thigh held at hip angle {held:g} rad" if args.joint == "knee" else f"knee braced at {held:g} rad"
    viscous = (f"viscosity {fit.viscosity:g} N m s/rad subtracted" if "velocity" in data
               else "no velocity column: viscosity ignored (slow pull)")
    lines = [f"fit pull: {args.joint}, {args.data}: {e.samples} rows, RMS residual {e.rms:.3g} N m",
             f"  gravity subtracted ({held_text}); {viscous}; start: {args.model}"]
    lines += _table(e)
    report = {"joint": args.joint, "held_angle": held, "viscosity": fit.viscosity, "fit": e.as_dict()}
    return fit, report, lines, plot_pull


def _drop(args, subject):
    from fesloop.analysis.identify.drop import fit_drop, read_drop
    from fesloop.analysis.identify.plots import plot_drop

    held = _held_angle(args)
    free = tuple(name.strip() for name in args.free.split(",") if name.strip())
    data = read_drop(args.data)
    fit = fit_drop(subject, args.joint, data["time"], data["angle"], other_angle=held, free=free,
                   assume=args.assume, source=str(args.data))
    so, eff, model = fit.second_order, fit.effective, fit.model
    held_text = f"thigh held at hip angle {held:g} rad" if args.joint == "knee" else f"knee braced at {held:g} rad"
    assumption = ("inertia from the segment parameters (J = k / w_n^2 is then not measured)" if args.assume == "inertia"
                  else "stiffness = gravity + the model's passive stiffness at the offset (J is then measured)")
    lines = [f"fit drop: {args.joint}, {args.data}: {so.samples} rows over {fit.time[-1] - fit.time[0]:.3g} s, "
             f"{held_text}; start: {args.model}",
             f"  (a) underdamped second-order response, RMS residual {math.degrees(so.rms):.3g} deg"]
    lines += _table(so, ("offset", "magnitude", "natural_frequency", "damping_ratio"), indent="    ")
    lines.append(f"    effective, linearised about the offset; assumed: {assumption}")
    # derived from three fitted numbers, these are correlated by construction: no collinearity note
    assumed = ("inertia",) if args.assume == "inertia" else ("stiffness",)
    lines += [line for line in _table(eff, indent="    ", assumed=assumed) if "collinear" not in line]
    lines.append(f"  (b) the model simulated and fitted, RMS residual {math.degrees(model.rms):.3g} deg")
    lines += _table(model, indent="    ")
    warnings = []
    if model.rms > 2.0 * so.rms:
        warnings.append(f"the model fits worse than the second-order response (RMS {math.degrees(model.rms):.3g} vs "
                        f"{math.degrees(so.rms):.3g} deg): the parameters held fixed do not match this subject and "
                        "(b)'s intervals mean little; free more (--free) or fit a pull test first")
    lines += [f"  warning: {w}" for w in warnings]
    report = {"joint": args.joint, "held_angle": held, "assume": args.assume, "warnings": warnings,
              "second_order": so.as_dict(), "effective": eff.as_dict(), "model_fit": model.as_dict()}
    return fit, report, lines, plot_drop


def _isokinetic(args, subject):
    from fesloop.analysis.identify.isokinetic import fit_isokinetic, read_isokinetic
    from fesloop.analysis.identify.plots import plot_isokinetic

    tolerance = args.isometric_tolerance
    if not (math.isfinite(tolerance) and tolerance > 0.0):
        raise UserError(f"--isometric-tolerance: expected a speed > 0 (rad/s), got {tolerance}")
    data = read_isokinetic(args.data, args.level)
    fit = fit_isokinetic(subject, args.muscle, data["angle"], data["velocity"], data["torque"], data["level"],
                         tolerance=tolerance, source=str(args.data))
    ta, tv = fit.torque_angle, fit.torque_velocity
    lines = [f"fit isokinetic: {args.muscle}, {args.data}: {int(fit.isometric.sum())} isometric rows "
             f"(|velocity| < {tolerance:g} rad/s), {int(fit.used.sum())} isokinetic rows used; start: {args.model}",
             f"  Eq. 3 torque-angle at full activation, RMS residual {ta.rms:.3g} N m"]
    lines += _table(ta)
    lines.append(f"  Eq. 4 torque-velocity, normalised to the isometric torque at the same angle, "
                 f"RMS residual {tv.rms:.3g}")
    lines += _table(tv)
    if not fit.b2_fitted:
        lines.append(f"  b2 = {fit.b2:.4g} kept from the model (raised to the data's highest g if needed): no "
                     "lengthening contractions reach Eq. 4's cap, so the data do not determine it")
    report = {"muscle": args.muscle, "isometric_tolerance": tolerance, "b2_fitted": fit.b2_fitted,
              "b1": fit.b1, "b2": fit.b2, "torque_angle": ta.as_dict(), "torque_velocity": tv.as_dict()}
    return fit, report, lines, plot_isokinetic
