"""Small statistics the nodes report: loop periods and latencies, in microseconds."""

from __future__ import annotations

import numpy as np

from fesloop.msgs.types import PeriodStats

__all__ = ["period_stats", "percentiles_us", "warm_up"]


def period_stats(periods_ns) -> PeriodStats:
    """Mean, median, p99 and max of loop periods given in ns, as a PeriodStats in us."""
    values = np.asarray(periods_ns, dtype=float) / 1e3
    if values.size == 0:
        return PeriodStats(mean_us=0.0, p50_us=0.0, p99_us=0.0, max_us=0.0)
    return PeriodStats(mean_us=float(values.mean()), p50_us=float(np.percentile(values, 50)),
                       p99_us=float(np.percentile(values, 99)), max_us=float(values.max()))


def percentiles_us(values_ns) -> dict[str, int]:
    """p50, p99 and max of durations given in ns, as whole microseconds."""
    values = np.asarray(values_ns, dtype=float)
    if values.size == 0:
        return {"p50_us": 0, "p99_us": 0, "max_us": 0}
    return {"p50_us": int(round(np.percentile(values, 50) / 1e3)),
            "p99_us": int(round(np.percentile(values, 99) / 1e3)), "max_us": int(round(values.max() / 1e3))}


def warm_up() -> None:
    """Pay numpy's first-use cost of np.percentile now: 20 ms here, which in a node's first 1 Hz
    diagnostics of a session made the one late tick of a 100 Hz realtime run (the stimulator's,
    0.07 s and 0.6 s into two runs)."""
    period_stats([1, 2, 3])
    percentiles_us([1, 2, 3])
