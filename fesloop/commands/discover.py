"""``fesloop discover``: find where a model and measured trials disagree, name the effect the
model is missing, add it, and show the gap shrink.

    fesloop discover --model M.toml --out M2.toml --report R.json [--figures DIR]
                     [--holdout H.csv ...] [--candidates a,b] [--no-refit] [--workers N] T1.csv T2.csv ...

Trials are CSV trial files or recorded MCAP sessions (at least two: an effect is scored on the
trials it was not fitted to). M2 is a valid subject file: M with the effects found as
``[effects.*]`` tables and the refitted base parameters, and a term proposed from the data as
``[[terms]]`` when it passes the held-out test (also in its model form); M itself when nothing
is found. The
verdict (R.json's ``effect``, the summary's first line) is the effect named, ``none`` (the
residual is the noise and the base parameters within their prior) or ``unexplained`` (with
where, the prior violations and a term proposed from the data; also when the effects named only
partly explain the misfit: neither is the residual the noise nor a third of the misfit above it removed).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fesloop.errors import UserError
from fesloop.whole_file import write_text

# the candidates of fesloop.analysis.discover.space.CANDIDATES, spelt out so `--help` stays light
_CANDIDATES = ("fatigue", "fatigue_reserve", "stretch_reflex", "passive_hysteresis", "joint_friction",
               "recruitment_nonlinearity")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trials", nargs="+", metavar="TRIAL", help="measured trials: CSV trial files or MCAP sessions")
    parser.add_argument("--model", default="default",
                        help="subject model file (TOML) to start from; 'default' is the shipped default subject")
    parser.add_argument("--out", required=True, help="write the improved subject file here (TOML)")
    parser.add_argument("--report", required=True, help="write the report here (JSON)")
    parser.add_argument("--figures", help="draw the figures (PNG) into this folder")
    parser.add_argument("--holdout", nargs="+", default=[], metavar="TRIAL",
                        help="trials to evaluate the result on without fitting to them")
    parser.add_argument("--candidates", default=",".join(_CANDIDATES),
                        help=f"comma-separated candidate effects (default: all of {', '.join(_CANDIDATES)})")
    parser.add_argument("--no-refit", action="store_true",
                        help="keep the base parameters (viscosities, passive, muscle and inertia scales) as given")
    parser.add_argument("--max-effects", type=int, default=3, help="add at most this many effects (default 3)")
    parser.add_argument("--workers", type=int, default=None, help="simulation threads (default: every core)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def _candidates(text: str) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    for name in names:
        if name not in _CANDIDATES:
            raise UserError(f"--candidates: unknown effect {name!r}; expected some of {', '.join(_CANDIDATES)}")
    if not names:
        raise UserError(f"--candidates: expected at least one of {', '.join(_CANDIDATES)}")
    return names


def _writable(option: str, path: Path) -> None:
    if path.is_dir():
        raise UserError(f"{option} {path}: is a directory, expected a file path")
    if not path.parent.exists():
        raise UserError(f"{option} {path}: the folder {path.parent} does not exist")


def _progress(quiet: bool):
    from fesloop.progress import Progress

    return Progress("discover", quiet=quiet)  # a bar on a terminal, plain lines in a log


def run(args: argparse.Namespace) -> int:
    from fesloop.analysis.discover import discover, load_trials, report_dict
    from fesloop.leg import load_subject, save_subject

    candidates = _candidates(args.candidates)
    out, report_path = Path(args.out), Path(args.report)
    _writable("--out", out)
    _writable("--report", report_path)
    figures = Path(args.figures) if args.figures else None
    if figures is not None and figures.exists() and not figures.is_dir():
        raise UserError(f"--figures {figures}: exists and is not a folder")
    if args.max_effects < 1:
        raise UserError(f"--max-effects: expected at least 1, got {args.max_effects}")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers: expected at least 1, got {args.workers}")
    if len(args.trials) < 2:
        raise UserError("discover needs at least two trials: an effect is scored on trials it was not fitted to")
    model = load_subject(args.model)
    already = [name for name in candidates if model.effect(name) is not None]
    candidates = tuple(name for name in candidates if name not in already)
    trials = load_trials(args.trials)
    holdout = load_trials(args.holdout) if args.holdout else []
    clash = {t.name for t in trials} & {t.name for t in holdout}
    if clash:
        raise UserError(f"--holdout: {', '.join(sorted(clash))} is also a fitted trial")
    progress = _progress(args.quiet)
    samples = sum(t.time.size for t in trials)
    progress(f"{len(trials)} trials ({samples} samples, {sum(t.duration for t in trials):.0f} s), "
             f"{len(holdout)} held out; candidates: {', '.join(candidates) or 'none'}"
             + (f" ({', '.join(already)} already in the model)" if already else ""))
    discovery = discover(model, trials, holdout=holdout, candidates=candidates, refit_base=not args.no_refit,
                         max_effects=args.max_effects, workers=args.workers, progress=progress)
    paths = {t.name: str(p) for t, p in zip(trials + holdout, list(args.trials) + list(args.holdout))}
    report = report_dict(discovery, model_path=str(args.model), out_path=str(out), trial_paths=paths)
    try:
        save_subject(discovery.result, out)
    except OSError as error:
        raise UserError(f"--out {out}: cannot write ({error.strerror})") from None
    if figures is not None:
        from fesloop.analysis.discover.figures import draw_figures

        progress(f"figures: drawing into {figures}")
        figures.mkdir(parents=True, exist_ok=True)
        report["figures"] = [str(p) for p in draw_figures(discovery, figures)]
    try:
        write_text(report_path, json.dumps(report, indent=2) + "\n")
    except OSError as error:
        raise UserError(f"--report {report_path}: cannot write ({error.strerror})") from None
    progress.close()
    _print_summary(report, discovery, report_path)
    return 0


def _print_summary(report: dict, discovery, report_path: Path) -> None:
    effects, verdict, check = report["effects"], report["effect"], report["noise_test"]
    noise = (f"residual {'consistent' if check['consistent'] else 'NOT consistent'} with the noise "
             f"({check['noise_deg']:.2f} deg): RMS {check['rms_deg']:.2f} deg, {check['excess_rms_deg']:.2f} deg above it; "
             f"variance p = {check['variance_p']:.2g}, whiteness p = {check['whiteness_p']:.2g}, each needed >= "
             f"{check['level'] / 2:g}")
    named = [e for e in effects if not e.startswith("term:")]
    if named:
        headline = f"{', '.join(named)} (named)"
    elif verdict == "none":
        headline = "none: no missing effect; the result explains the trials down to the noise"
    elif report["partial"]:
        named = ", ".join(p["effect"] for p in report["partial"])
        headline = (f"unexplained: {named} explain{'s' if len(report['partial']) == 1 else ''} part of the misfit, "
                    "not enough to be named, and the model does not fit the trials")
    else:
        headline = "unexplained: no catalogue effect explains the trials, and the model does not fit them"
    print(f"discover: {headline} in {discovery.seconds:.1f} s")
    print(f"  {noise}")
    for p in report["partial"]:
        print(f"  not accepted: {p['effect']} (round {p['round']}): held-out RMS {p['heldout_rms_deg_before']:.2f} -> "
              f"{p['heldout_rms_deg_after']:.2f} deg ({p['ratio']:.2f}x)")
    if report["partial"]:
        print(f"  why: {report['acceptance']['reason']}; effects are named only if their residual is the noise or "
              f"they remove at least {100 * report['acceptance']['min_explained']:.0f} % of the misfit above it")
    for v in report["prior_violations"]:
        print(f"  prior violated: {v['parameter']} = {v['value']:.3g} {v['unit']} ({v['ratio_to_start']:.2g}x its "
              f"start {v['start']:.3g}, {v['z']:+.1f} prior SDs): evidence of a missing {v['mimics']}"
              + (f" ({', '.join(v['effects'])} in the catalogue)" if v["effects"] else ""))
    unexplained = report.get("unexplained")
    if unexplained:
        worst = unexplained["trials_and_joints_above_noise"][:4]
        if worst:
            print("  where: " + "; ".join(f"{e['trial']} {e['joint']} {e['excess_rms_deg']:.2f} deg above the noise"
                                          for e in worst))
        signals = unexplained["correlations"][:4]
        if signals:
            print("  correlates with: " + ", ".join(f"{c['joint']} {c['signal']} (r = {c['correlation']:+.2f})"
                                                    for c in signals))
    term = report.get("proposed_term")
    if term:
        equations = term.get("equation") or term.get("equation_regression") or {}
        for joint, text in equations.items():
            print(f"  proposed term at the {joint}: {text}")
        state = "passes the held-out test" if term["passes"] else "; ".join(term["reasons"])
        form = term.get("model_form")
        if form is None:
            print(f"  proposed term: {state} (not written into {report['out']})")
        elif form["written"]:
            print(f"  proposed term: {state}, also in model form (held-out error down by "
                  f"{100 * form['heldout_gain']:.1f} %): written into {report['out']} as [[terms]]")
        else:
            print(f"  proposed term: {state}; in model form: {'; '.join(form['reasons'])} (not written into "
                  f"{report['out']})")
    for round_ in report["rounds"]:
        print(f"  round {round_['index']}: {round_['winner'] or 'nothing added'}"
              + (f" ({round_['note']})" if round_["note"] else ""))
    print("  candidates (held-out RMS deg, lower is better):")
    for c in report["candidates"]:
        verdict_text = "PASS" if c["passes"] else "; ".join(c["reasons"])
        score = "  -  " if c["score"] is None else f"{c['score']:.3f}"  # screened out: not scored
        print(f"    round {c['round']} {c['name']:<26} {score}  {verdict_text}")
    for pair in report["confounded"]:
        print(f"  confounded: {' and '.join(pair)} (these trials cannot tell them apart)")
    print(f"  gap (RMS deg, hip+knee): before {report['gap_before_deg']:.2f} "
          f"[{report['gap_before_ci95'][0]:.2f}, {report['gap_before_ci95'][1]:.2f}], after {report['gap_after_deg']:.2f} "
          f"[{report['gap_after_ci95'][0]:.2f}, {report['gap_after_ci95'][1]:.2f}]; noise {report['noise_deg']:.2f}")
    if "heldout_gap_before_deg" in report:
        print(f"  held-out trials: before {report['heldout_gap_before_deg']:.2f}, after {report['heldout_gap_after_deg']:.2f}")
    print(f"  model: {report['out']}")
    print(f"  report: {report_path}")
    for figure in report.get("figures", []):
        print(f"  figure: {figure}")
