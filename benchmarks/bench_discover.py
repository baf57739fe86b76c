"""How fast `fesloop discover` is, and what it names, on trials with a hidden effect.

    python benchmarks/bench_discover.py [--sweep NAME] [--truths a,b,...] [--seeds 0,1,2 | 100-119]
                                        [--mismatch 0.03] [--workers N] [--candidates a,b,...] [--json PATH]
    python benchmarks/bench_discover.py --confusion [--cases KIND|LABEL,...] [--clean N] [--workers N]
                                        [--shard I/N] [--json PATH]
    python benchmarks/bench_discover.py --merge A.json B.json ...

Data: tests/hidden_legs.py's fit set (8 trials, 230 s at 100 Hz: three whole-leg drops, a
knee drop, intermittent hamstrings, quadriceps/hamstrings alternation, a quadriceps staircase,
hip bursts; 0.5 deg of goniometer noise), from a truth leg with the effect hidden. discover
runs with all six candidates (or those of --candidates) and the base refit, as `fesloop
discover` does.

Prints, per truth and seed: the verdict (the effects named, or none / unexplained, with the
noise test's excess over the noise and the base parameters outside their prior), the held-out
gap (5 trials never given to discover) of the given and of the resulting model, and the wall time. The baseline measured in
the same run: one simulation of the whole fit set on one core (the unit a fit is made of);
each time is printed with its ratio to it. The floor: discover within 120 s on this 2-core
machine. The end: the confusion matrix, truth (rows) x named (columns), and how many cases
named their truth (a truth's first named effect is its candidate; a pair's named set is both;
"none" names nothing and leaves the model as given, byte for byte in its subject file) with the
held-out gap at most halved.

--sweep runs a sweep the tests once ran whole (tests/test_discover.py keeps one to three of its
cases), with its floor:
    null      no hidden effect, seeds 100-119: at most 1 of 20 names an effect
    ours      our six forms, seed 0 (the tests run all six, through the CLI): every one named, gap halved
    other     the six other functional forms, seed 1: every one named, held-out gap halved
    mismatch  our six forms with 3 % parameter mismatch, seed 2: every one named, gap halved
    pairs     two hidden effects at once, seed 3: both named, gap halved
    absorbed  a friction (ours and Stribeck's) with no friction or hysteresis among the candidates, seeds
              0-1: unexplained every time (the base refit absorbs it into a viscosity; issue 13's overclaim)

--confusion runs `fesloop discover` (in-process, as a user would) on every case of `cases()`
and reads its verdict from R.json's ``effect`` field (a named effect, ``none`` or, once
discover says so, ``unexplained``; a pair's from ``effects``):
    catalogue         our six forms, seed 0
    variant           every other form of a catalogue family (hidden_legs.VARIANTS), seed 1
    pair              two hidden effects at once, seed 3
    viscosity         a velocity-dependent effect in a subject whose viscosities are twice the
                      model's, seed 4
    out_of_catalogue  physics in no catalogue (hidden_legs.OUT_OF_CATALOGUE), seed 5
    clean             no hidden effect, seeds 100-119 (--clean N: the first N)
It prints each case's verdict, held-out gap before -> after (the 5 trials discover never sees,
the given model against the file it wrote) and its time, then the confusion matrix (truth x
verdict) and the floors: the right name in every catalogue, variant, pair and viscosity case
with the held-out gap at least halved; `unexplained` (or a new family, a name in no catalogue)
and never a catalogue name for the out-of-catalogue cases; `none` on at least 19 of 20 clean
cases; at most 120 s a case. --cases keeps the cases of those kinds or labels (a reduced run).
Each case's time is its wall time with the workers discover ran on, and the CPU time of this
process over the case (every thread's).

Two processes side by side, one core each, then one table:
    python benchmarks/bench_discover.py --confusion --workers 1 --shard 1/2 --json /tmp/a.json &
    python benchmarks/bench_discover.py --confusion --workers 1 --shard 2/2 --json /tmp/b.json
    python benchmarks/bench_discover.py --merge /tmp/a.json /tmp/b.json
A shard takes every N-th case from the I-th (every kind in each); --merge prints the cases, the
confusion matrix and the floors of them all.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

import hidden_legs  # noqa: E402

FLOOR_S = 120.0
OURS = "fatigue,fatigue_reserve,stretch_reflex,passive_hysteresis,joint_friction,recruitment_nonlinearity"
SWEEPS = {  # name: (truths, seeds, mismatch, cases allowed to miss, candidates or None for all)
    "null": ("none", "100-119", 0.0, 1, None),
    "ours": (OURS, "0", 0.0, 0, None),
    "other": ("fatigue_three_compartment,fatigue_ding,reflex_force_feedback,friction_stribeck,hysteresis_dahl,"
              "recruitment_threshold_saturation", "1", 0.0, 0, None),
    "mismatch": (OURS, "2", 0.03, 0, None),
    "pairs": ("fatigue+joint_friction,stretch_reflex+recruitment_nonlinearity", "3", 0.0, 0, None),
    "absorbed": ("joint_friction,friction_stribeck", "0-1", 0.0, 0,
                 "fatigue,fatigue_reserve,stretch_reflex,recruitment_nonlinearity"),
}


def _seeds(text: str) -> list[int]:
    """'0,1,2' or '100-119' (inclusive) or a mix."""
    seeds = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        seeds += list(range(int(low), int(high or low) + 1))
    return seeds


def _right(truth: str, named: tuple[str, ...], expected: tuple[str, ...], unchanged: bool,
           before: float, after: float, verdict: str) -> bool:
    """The property tests/test_discover.py asserts for this kind of truth."""
    if expected == ("none",):
        return not named and unchanged and verdict == "none"
    if expected == ("unexplained",):
        return not named and verdict == "unexplained"
    first = set(named) == set(expected) if "+" in truth else named[:1] == expected
    return first and after <= 0.5 * before


class Case:
    """One --confusion case: hidden `forms` (a tuple: several at once) on truth seed `seed`,
    the truth subject's viscosities times `viscosity_factor`; `expected`: the names discover
    should give ("none"; "unexplained": anything but a catalogue name)."""

    def __init__(self, kind: str, forms: tuple[str, ...], seed: int, expected: tuple[str, ...],
                 viscosity_factor: float = 1.0):
        self.kind, self.forms, self.seed, self.expected = kind, forms, seed, expected
        self.viscosity_factor = viscosity_factor
        self.label = "+".join(forms) + (f" (viscosity x{viscosity_factor:g})" if viscosity_factor != 1.0 else "")
        if kind == "clean":
            self.label = f"none seed {seed}"

    @property
    def truth(self) -> str:
        return "clean" if self.kind == "clean" else self.label


def cases(clean: int = 20) -> list[Case]:
    out = [Case("catalogue", (name,), 0, (name,)) for name in OURS.split(",")]
    out += [Case("variant", (truth,), 1, (effect,)) for effect, truths in hidden_legs.VARIANTS.items()
            for truth in truths]
    out += [Case("pair", ("fatigue", "joint_friction"), 3, ("fatigue", "joint_friction")),
            Case("pair", ("stretch_reflex", "recruitment_nonlinearity"), 3,
                 ("stretch_reflex", "recruitment_nonlinearity"))]
    out += [Case("viscosity", (name,), 4, (name,), viscosity_factor=2.0) for name in ("stretch_reflex", "joint_friction")]
    out += [Case("out_of_catalogue", (truth,), 5, ("unexplained",)) for truth in hidden_legs.OUT_OF_CATALOGUE]
    out += [Case("clean", ("none",), seed, ("none",)) for seed in range(100, 100 + clean)]
    return out


def _verdict_right(case: Case, effect: str, effects: tuple[str, ...], catalogue, before: float, after: float) -> bool:
    if case.kind == "clean":
        return effect == "none"
    if case.kind == "out_of_catalogue":
        return effect != "none" and effect not in catalogue
    named = set(effects) == set(case.expected) if case.kind == "pair" else effect == case.expected[0]
    return named and after <= 0.5 * before


def _shard(text: str) -> tuple[int, int]:
    """'1/2' -> (1, 2): the first of two shards."""
    index, _, count = text.partition("/")
    try:
        i, n = int(index), int(count)
    except ValueError:
        raise SystemExit(f"--shard {text}: expected I/N, e.g. 1/2") from None
    if not 1 <= i <= n:
        raise SystemExit(f"--shard {text}: I must be between 1 and N")
    return i, n


def run_confusion(args) -> int:
    """--confusion: every case (or this shard's) through `fesloop discover`, the verdict read
    from R.json; the matrix and floors of the cases run (or, with --merge, of shards' JSON)."""
    from fesloop import cli
    from fesloop.analysis.discover import CANDIDATES, load_trials
    from fesloop.analysis.discover.engine import forget_results
    from fesloop.leg import load_subject

    model = load_subject("default")
    everything = cases(args.clean)
    chosen = everything
    if args.cases:
        keep = set(args.cases.split(","))
        chosen = [c for c in chosen if c.kind in keep or c.label in keep or c.truth in keep]
        if not chosen:
            raise SystemExit(f"--cases {args.cases}: no case of those kinds or labels")
    shard = _shard(args.shard) if args.shard else (1, 1)
    # every N-th case from the I-th: each shard gets its share of every kind (the slow
    # out-of-catalogue ones included), so that shards run side by side end together
    chosen = chosen[shard[0] - 1::shard[1]]
    workers = args.workers or os.cpu_count() or 1
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; {len(chosen)} cases"
          + (f" (shard {shard[0]}/{shard[1]})" if shard[1] > 1 else "")
          + f"; discover on {workers} worker{'s' if workers > 1 else ''}; catalogue: {', '.join(CANDIDATES)}",
          flush=True)
    rows, baseline_s, baseline_cpu_s = [], None, None
    for case in chosen:
        with tempfile.TemporaryDirectory() as folder:
            folder = Path(folder)
            forms = case.forms if len(case.forms) > 1 else case.forms[0]
            fit, heldout = hidden_legs.make_trials(forms, case.seed, folder / "trials",
                                                   viscosity_factor=case.viscosity_factor)
            held = load_trials(heldout)
            if baseline_s is None:
                baseline_s, baseline_cpu_s = _one_pass_s(load_trials(fit), cpu=True)
                print(f"baseline: one simulation of the fit set on one core: wall {baseline_s * 1e3:.1f} ms, "
                      f"cpu {baseline_cpu_s * 1e3:.1f} ms", flush=True)
            argv = ["discover", *map(str, fit), "--model", "default", "--out", str(folder / "M2.toml"),
                    "--report", str(folder / "R.json"), "--quiet", "--workers", str(workers)]
            forget_results()  # this case's time as if alone: nothing reused from an earlier case
            load_before = os.getloadavg()[0]
            began, cpu_began = time.perf_counter(), time.process_time()
            with contextlib.redirect_stdout(io.StringIO()):
                status = cli.main(argv)
            seconds, cpu_seconds = time.perf_counter() - began, time.process_time() - cpu_began
            if status != 0:
                raise SystemExit(f"{case.label}: fesloop discover exited {status}")
            report = json.loads((folder / "R.json").read_text(encoding="utf-8"))
            result = load_subject(folder / "M2.toml")
        effect, effects = report["effect"], tuple(report["effects"])
        verdict = "+".join(effects) if case.kind == "pair" and len(effects) > 1 else effect
        before = hidden_legs.model_gap_deg(model, held)
        after = hidden_legs.model_gap_deg(result, held)
        right = _verdict_right(case, effect, effects, CANDIDATES, before, after)
        load = os.getloadavg()[0]
        accepted = report.get("acceptance")  # the named effects' acceptance: held-out ratio, share above the noise, noise test
        judged = "" if accepted is None else (
            f" [{'accepted' if accepted['accepted'] else 'NOT accepted'}: {'+'.join(accepted['effects'])} LOTO "
            f"{accepted['ratio']:.2f}x, {100 * accepted['explained_above_noise']:.0f} % above the noise, noise "
            f"{'yes' if accepted['residual_consistent_with_noise'] else 'no'}]")
        print(f"{case.kind:16s} {case.label:48s} -> {verdict:28s} {'right' if right else 'WRONG'}{judged}; held-out gap "
              f"{before:5.2f} -> {after:5.2f} deg ({after / before:4.2f}x); wall {seconds:6.1f} s on {workers} "
              f"worker{'s' if workers > 1 else ''} ({seconds / baseline_s:,.0f}x the baseline's), cpu {cpu_seconds:6.1f} s "
              f"(this process, all threads; {cpu_seconds / baseline_cpu_s:,.0f}x the baseline's); load {load_before:.2f} -> {load:.2f}", flush=True)
        rows.append({"kind": case.kind, "label": case.label, "truth": case.truth, "seed": case.seed,
                     "expected": list(case.expected), "effect": effect, "effects": list(effects), "verdict": verdict,
                     "right": right, "heldout_gap_before_deg": before, "heldout_gap_after_deg": after,
                     "seconds": seconds, "cpu_seconds": cpu_seconds, "workers": workers, "baseline_s": baseline_s,
                     "baseline_cpu_s": baseline_cpu_s,
                     "load_before": load_before, "load_after": load, "acceptance": accepted,
                     "partial": report.get("partial", [])})
    _confusion_summary(rows, CANDIDATES)
    if args.json:
        Path(args.json).write_text(json.dumps({"baseline_s": baseline_s, "baseline_cpu_s": baseline_cpu_s,
                                               "shard": list(shard), "workers": workers,
                                               "cases": args.cases, "clean": args.clean, "cores": os.cpu_count(),
                                               "rows": rows}, indent=2) + "\n")
    return 0


def run_merge(paths: list[str]) -> int:
    """--merge: the shards' JSON (from --confusion --shard I/N --json) as one confusion matrix
    and floors table."""
    from fesloop.analysis.discover import CANDIDATES

    rows, seen, reduced, clean = [], {}, False, 0
    for path in paths:
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
            shard_rows, baseline_s = data["rows"], data["baseline_s"]
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise SystemExit(f"--merge {path}: not a --confusion --json file ({error})") from None
        shard = data.get("shard", [1, 1])
        reduced, clean = reduced or bool(data.get("cases")), max(clean, data.get("clean", 20))
        print(f"{path}: shard {shard[0]}/{shard[1]}, {len(shard_rows)} cases on {data.get('workers')} worker(s), "
              f"baseline wall {baseline_s * 1e3:.1f} ms, cpu {data.get('baseline_cpu_s', float('nan')) * 1e3:.1f} ms")
        for r in shard_rows:
            if r["label"] in seen:
                raise SystemExit(f"--merge: case {r['label']!r} is in both {seen[r['label']]} and {path}")
            seen[r["label"]] = path
        rows += shard_rows
    missing = [c.label for c in cases(clean) if c.label not in seen]
    if missing and not reduced:
        print(f"not in any shard: {', '.join(missing)}")
    order = {c.label: i for i, c in enumerate(cases(200))}
    rows.sort(key=lambda r: order.get(r["label"], len(order)))
    for r in rows:
        print(f"{r['kind']:16s} {r['label']:48s} -> {r['verdict']:28s} {'right' if r['right'] else 'WRONG'}; "
              f"held-out gap {r['heldout_gap_before_deg']:5.2f} -> {r['heldout_gap_after_deg']:5.2f} deg; wall "
              f"{r['seconds']:6.1f} s on {r['workers']} worker(s), cpu {r['cpu_seconds']:6.1f} s; "
              f"load {r.get('load_after', float('nan')):.2f}")
    _confusion_summary(rows, CANDIDATES)
    return 0


def _confusion_summary(rows: list[dict], catalogue) -> None:
    """The confusion matrix (truth x verdict) and the floors of `rows`."""
    columns = list(catalogue) + ["none", "unexplained"]
    columns += sorted({r["verdict"] for r in rows} - set(columns))  # pairs, new families
    matrix: dict[str, dict[str, int]] = {}
    for r in rows:
        matrix.setdefault(r["truth"], {}).setdefault(r["verdict"], 0)
        matrix[r["truth"]][r["verdict"]] += 1
    short = {c: c.replace("recruitment_nonlinearity", "recruit").replace("passive_hysteresis", "hysteresis")
             .replace("fatigue_reserve", "reserve").replace("stretch_reflex", "reflex")
             .replace("joint_friction", "friction") for c in columns}
    print("\nconfusion matrix (rows: truth, columns: R.json's verdict; counts)")
    print(f"{'':52s} " + " ".join(f"{short[c][:16]:>16s}" for c in columns))
    for truth, counts in matrix.items():
        print(f"{truth[:52]:52s} " + " ".join(f"{counts.get(c, 0) or '.':>16}" for c in columns))

    def floor(kinds, text, ok) -> None:
        group = [r for r in rows if r["kind"] in kinds]
        if group:
            good = sum(r["right"] for r in group)
            print(f"  {text}: {good}/{len(group)}: {'PASS' if ok(good, len(group)) else 'FAIL'}")

    print("\nfloors")
    floor(("catalogue", "variant", "pair", "viscosity"), "right name, held-out gap at least halved",
          lambda good, n: good == n)
    floor(("out_of_catalogue",), "unexplained or a new family, never a catalogue name", lambda good, n: good == n)
    wrong_name = sum(r["effect"] in catalogue for r in rows if r["kind"] == "out_of_catalogue")
    if any(r["kind"] == "out_of_catalogue" for r in rows):
        print(f"  out-of-catalogue cases given a catalogue name: {wrong_name}")
    floor(("clean",), "none on clean cases (floor: at most 1 in 20 not)",
          lambda good, n: n - good <= max(1, n // 20) if n >= 20 else good >= n - 1)
    times = np.array([r["seconds"] for r in rows])
    cpu = np.array([r["cpu_seconds"] for r in rows])
    workers = sorted({r.get("workers") for r in rows}, key=str)
    print(f"  wall time a case (on {'/'.join(map(str, workers))} worker(s)): median {np.median(times):.1f} s, "
          f"max {times.max():.1f} s (floor {FLOOR_S:.0f} s: {'PASS' if times.max() <= FLOOR_S else 'FAIL'})")
    print(f"  cpu time a case (the process, all threads): median {np.median(cpu):.1f} s, max {cpu.max():.1f} s "
          f"(at most {FLOOR_S:.0f} s: {'yes' if cpu.max() <= FLOOR_S else 'no'}: two cases side by side, "
          f"one core each, {'would' if cpu.max() <= FLOOR_S else 'would not'} meet the floor on an idle machine)")


def _one_pass_s(trials, cpu: bool = False):
    """One simulation of every fit trial, one core, the fitting step: the run's baseline, s
    (wall; with cpu=True, (wall, cpu of the process))."""
    from fesloop.analysis.discover.engine import Engine, prepare
    from fesloop.analysis.discover.space import ModelSpace
    from fesloop.leg import load_subject

    space = ModelSpace(load_subject("default"))
    prepared = [prepare(t) for t in trials]
    with Engine(workers=1, reuse=False) as engine:  # every pass simulated, none taken from the store
        engine.run((space, space.start, t) for t in prepared)  # compile / warm
        began, cpu_began = time.perf_counter(), time.process_time()
        for _ in range(5):
            engine.run((space, space.start, t) for t in prepared)
    wall, cpu_s = (time.perf_counter() - began) / 5, (time.process_time() - cpu_began) / 5
    return (wall, cpu_s) if cpu else wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweep", choices=sorted(SWEEPS), help="a former test sweep (sets truths, seeds, mismatch)")
    parser.add_argument("--truths", default="fatigue,none")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--mismatch", type=float, default=0.0)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--candidates", help="comma-separated candidate effects (default: all of CANDIDATES)")
    parser.add_argument("--json")
    parser.add_argument("--confusion", action="store_true",
                        help="every hidden-effect case and 20 clean ones through fesloop discover: confusion matrix, floors")
    parser.add_argument("--cases", help="with --confusion: only the cases of these kinds or labels (comma-separated)")
    parser.add_argument("--clean", type=int, default=20, help="with --confusion: this many clean cases (default 20)")
    parser.add_argument("--shard", help="with --confusion: I/N, run every N-th case from the I-th (e.g. 1/2 and 2/2 "
                                        "side by side, --workers 1 each, --json each)")
    parser.add_argument("--merge", nargs="+", metavar="JSON",
                        help="the --json files of --confusion shards: one confusion matrix and floors table")
    args = parser.parse_args()
    if args.merge:
        return run_merge(args.merge)
    if args.shard and not args.confusion:
        parser.error("--shard goes with --confusion")
    if args.confusion:
        return run_confusion(args)
    allowed_misses = None
    if args.sweep:
        args.truths, args.seeds, args.mismatch, allowed_misses, sweep_candidates = SWEEPS[args.sweep]
        args.candidates = sweep_candidates or args.candidates

    from fesloop.analysis.discover import CANDIDATES, discover, load_trials
    from fesloop.leg import dump_subject, load_subject

    candidates = tuple(args.candidates.split(",")) if args.candidates else CANDIDATES
    unknown = set(candidates) - set(CANDIDATES)
    if unknown:
        parser.error(f"--candidates: unknown {', '.join(sorted(unknown))}; known: {', '.join(CANDIDATES)}")

    model = load_subject("default")
    truths = [t for t in args.truths.split(",") if t]
    seeds = _seeds(args.seeds)
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; candidates: {', '.join(candidates)}")
    rows, confusion = [], {}
    baseline_s = None
    for truth in truths:
        for seed in seeds:
            with tempfile.TemporaryDirectory() as folder:
                form = truth.split("+") if "+" in truth else truth
                fit, heldout = hidden_legs.make_trials(form, seed, Path(folder), mismatch=args.mismatch)
                trials, held = load_trials(fit), load_trials(heldout)
            if baseline_s is None:
                baseline_s = _one_pass_s(trials)
                print(f"baseline: one simulation of the fit set ({len(trials)} trials, "
                      f"{sum(t.duration for t in trials):.0f} s of data) on one core: {baseline_s * 1e3:.1f} ms")
            began = time.perf_counter()
            discovery = discover(model, trials, candidates=candidates, workers=args.workers)
            seconds = time.perf_counter() - began
            before = hidden_legs.model_gap_deg(model, held)
            after = hidden_legs.model_gap_deg(discovery.result, held)
            named = "+".join(discovery.effects) or discovery.verdict
            families = [hidden_legs.TRUTHS.get(t, t) for t in truth.split("+")]
            expected = "+".join(f if f == "none" or f in candidates else "unexplained" for f in families)
            unchanged = dump_subject(discovery.result) == dump_subject(model)
            right = _right(truth, discovery.effects, tuple(expected.split("+")), unchanged, before, after,
                           discovery.verdict)
            check = discovery.noise_check
            outside = ", ".join(f"{v['parameter']} {v['z']:+.1f} SD" for v in discovery.violations) or "none"
            term = discovery.term or {}
            proposed = "; ".join((term.get("equation") or term.get("equation_regression") or {}).values())
            confusion.setdefault(truth, {}).setdefault(named, 0)
            confusion[truth][named] += 1
            verdict = "PASS" if seconds <= FLOOR_S else "FAIL"
            print(f"{truth:34s} seed {seed}: verdict {named:40s} (truth {expected}); residual "
                  f"{check['excess_rms_deg']:.2f} deg above the noise ({'consistent' if check['consistent'] else 'not consistent'}); "
                  f"outside the prior: {outside}" + (f"; proposed: {proposed} ({'passes' if term.get('passes') else 'fails'})"
                                                     if proposed else ""))
            print(f"{'':34s} held-out gap {before:.2f} -> "
                  f"{after:.2f} deg; {'right' if right else 'WRONG'}; {seconds:6.1f} s = {seconds / baseline_s:,.0f}x the baseline; floor "
                  f"{FLOOR_S:.0f} s: {verdict}; load {os.getloadavg()[0]:.2f}", flush=True)
            rows.append({"truth": truth, "seed": seed, "named": named, "verdict": discovery.verdict,
                         "noise_consistent": check["consistent"], "excess_rms_deg": check["excess_rms_deg"],
                         "prior_violations": discovery.violations, "proposed_term": term.get("equation"),
                         "expected": expected, "right": right,
                         "model_unchanged": unchanged, "seconds": seconds,
                         "heldout_gap_before_deg": before, "heldout_gap_after_deg": after,
                         "simulations": discovery.simulations})
    columns = sorted({n for counts in confusion.values() for n in counts})
    print("\nconfusion matrix (rows: truth, columns: verdict; counts over seeds)")
    print(f"{'':34s} " + " ".join(f"{c[:14]:>14s}" for c in columns))
    for truth, counts in confusion.items():
        print(f"{truth:34s} " + " ".join(f"{counts.get(c, 0):14d}" for c in columns))
    wrong = sum(not r["right"] for r in rows)
    verdict = "" if allowed_misses is None else (f" (sweep {args.sweep}: at most {allowed_misses} wrong: "
                                                 f"{'PASS' if wrong <= allowed_misses else 'FAIL'})")
    print(f"\nright in {len(rows) - wrong}/{len(rows)} cases{verdict}")
    times = np.array([r["seconds"] for r in rows])
    print(f"\ndiscover time: median {np.median(times):.1f} s, max {times.max():.1f} s (floor {FLOOR_S:.0f} s: "
          f"{'PASS' if times.max() <= FLOOR_S else 'FAIL'}); baseline {baseline_s * 1e3:.1f} ms")
    if args.json:
        Path(args.json).write_text(json.dumps({"baseline_s": baseline_s, "rows": rows, "confusion": confusion},
                                              indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
