"""How often the identification fits' 95 % intervals cover the truth, over many noise draws.

    python benchmarks/bench_identify.py [--drop-seeds 200-209] [--pull-seeds 100-119] [--json PATH]

Data: tests/test_identify.py's own synthetic data (the drop test from the one-joint pendulum
with 0.5 deg noise, case knee-supine; the knee pull from Eq. 7 plus gravity with 0.3 N m noise),
one noise draw per seed, fitted by `fit_drop` and `fit_pull` as the tests fit them.

Prints each fit's coverage (the share of intervals, over every seed and fitted parameter, that
hold the truth) and its wall time per fit. The baseline measured in the same run is the pull's
coverage: a linear least-squares fit, whose intervals are exact in theory (95 %); the drop's
coverage is printed with its ratio to it. The floor: drop coverage at least 0.80 (the test
suite's drop-interval sweep before it moved here: 10 draws, seeds 200-209), pull coverage at
least 0.85 (tests/test_identify.py keeps that sweep: 20 draws, about a second). Exits 1 below
a floor. tests/test_identify.py keeps one drop draw of the sweep (seed 200) whose intervals
must each hold the truth.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

import test_identify as T  # noqa: E402  (the tests' synthetic data, not a copy of it)
from fesloop.analysis.identify.drop import fit_drop  # noqa: E402
from fesloop.analysis.identify.pull import fit_pull  # noqa: E402
from fesloop.leg import load_subject  # noqa: E402

DROP_FLOOR, PULL_FLOOR = 0.80, 0.85


def seeds(text: str) -> list[int]:
    if "-" in text:
        first, last = (int(n) for n in text.split("-"))
        return list(range(first, last + 1))
    return [int(n) for n in text.split(",")]


def drop_coverage(subject, drop_seeds):
    joint, held, values, _ = T.DROP_CASES["knee-supine"]
    inside, started = [], time.perf_counter()
    for seed in drop_seeds:
        _, t, angle = T.drop_data(subject, "knee-supine", seed=seed)
        model = fit_drop(subject, joint, t, angle, other_angle=held).model
        inside += [model.interval(n)[0] <= v <= model.interval(n)[1] for n, v in values.items()]
    return float(np.mean(inside)), (time.perf_counter() - started) / len(drop_seeds)


def pull_coverage(subject, pull_seeds):
    inside, started = [], time.perf_counter()
    for seed in pull_seeds:
        _, angle, torque, velocity = T.pull_data(subject, "knee", seed=seed)
        estimate = fit_pull(subject, "knee", angle, torque, velocity).estimate
        inside += [estimate.interval(n)[0] <= v <= estimate.interval(n)[1] for n, v in T.PULL_TRUTH["knee"].items()]
    return float(np.mean(inside)), (time.perf_counter() - started) / len(pull_seeds)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drop-seeds", default="200-209")
    parser.add_argument("--pull-seeds", default="100-119")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    subject = load_subject(T.DEFAULT)
    pull, pull_s = pull_coverage(subject, seeds(args.pull_seeds))
    drop, drop_s = drop_coverage(subject, seeds(args.drop_seeds))
    print(f"pull (baseline): coverage {pull:.2f} of {len(seeds(args.pull_seeds))} draws x 6 coefficients, "
          f"{pull_s * 1e3:.0f} ms a fit (floor {PULL_FLOOR})")
    print(f"drop knee-supine: coverage {drop:.2f} of {len(seeds(args.drop_seeds))} draws x 3 parameters, "
          f"{drop_s * 1e3:.0f} ms a fit ({drop_s / pull_s:.0f}x the pull's), {drop / pull:.2f}x the pull's coverage "
          f"(floor {DROP_FLOOR})")
    if args.json:
        args.json.write_text(json.dumps({"pull": {"coverage": pull, "s_per_fit": pull_s},
                                         "drop": {"coverage": drop, "s_per_fit": drop_s,
                                                  "coverage_ratio": drop / pull}}, indent=2))
    return 0 if drop >= DROP_FLOOR and pull >= PULL_FLOOR else 1


if __name__ == "__main__":
    sys.exit(main())
