"""How long tests/hidden_legs.py takes to make a hidden-effect truth's trials.

    python benchmarks/bench_hidden_legs.py [--truth reflex_force_feedback] [--repeats 3] [--json PATH]

Times `hidden_legs.truth_angles` (the truth's own RK4 at 1 ms over both trial sets: 8 fit
trials of 230 s and 5 held-out trials of 150 s) for --truth, after one call that compiles.
The baseline measured in the same run: `fesloop.leg.simulate` of the default subject over the
same trials (the product's integrator, 2.5 ms steps). Prints the best of --repeats (the
machine is shared) of each and the ratio. The floor: both sets within 2.0 s (the test suite
held this as a test, test_hidden_legs.test_generation_is_fast, before timing moved here:
a test of time on a shared 2-core machine measures the machine). Exits 1 above it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

import hidden_legs as hl  # noqa: E402
from fesloop.leg import simulate  # noqa: E402

FLOOR_S = 2.0
SEED = 0


def best_of(repeats: int, call) -> float:
    took = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        took.append(time.perf_counter() - started)
    return min(took)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--truth", default="reflex_force_feedback")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    subject = hl.default_subject()
    fit, heldout = hl.trial_designs(SEED)
    trials = fit + heldout
    hl.truth_angles(args.truth, SEED)  # compiled (numba's cache: once a clean clone)
    simulate(subject, trials[0])
    seeds = iter(range(SEED + 1, SEED + 1 + args.repeats))
    truth_s = best_of(args.repeats, lambda: hl.truth_angles(args.truth, next(seeds)))
    product_s = best_of(args.repeats, lambda: [simulate(subject, trial) for trial in trials])
    print(f"leg.simulate of both sets (baseline): {product_s:.3f} s")
    print(f"hidden_legs.truth_angles({args.truth!r}): {truth_s:.3f} s, {truth_s / product_s:.1f}x the baseline "
          f"(floor {FLOOR_S} s: {'met' if truth_s < FLOOR_S else 'NOT met'})")
    if args.json:
        args.json.write_text(json.dumps({"truth": args.truth, "truth_s": truth_s, "baseline_s": product_s,
                                         "ratio": truth_s / product_s, "floor_s": FLOOR_S}, indent=2))
    return 0 if truth_s < FLOOR_S else 1


if __name__ == "__main__":
    sys.exit(main())
