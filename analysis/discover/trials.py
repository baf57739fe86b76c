"""Trials for a discovery: CSV trial files, or recorded MCAP sessions turned into trials.

A session becomes a trial of its measured joint states (one sample a tick) and the stimulation
the stimulator delivered, each tick's level held until the next tick, as the plant applied it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fesloop.errors import UserError
from fesloop.leg.trial import Trial

__all__ = ["load_trials"]


def _from_source(source) -> Trial:
    time = np.asarray(source.time, dtype=float)
    levels = np.zeros((time.size, 4))
    if source.levels.size:
        # the level in force at each joint-state tick: the newest delivered at or before it
        index = np.searchsorted(source.stim_time, time + 1e-9, side="right") - 1
        known = index >= 0
        levels[known] = np.clip(source.levels[index[known]], 0.0, 1.0)
    velocity = (float(source.hip_velocity[0]) if source.hip_velocity is not None else 0.0,
                float(source.knee_velocity[0]) if source.knee_velocity is not None else 0.0)
    return Trial(time=time, hip_angle=np.asarray(source.hip, dtype=float), knee_angle=np.asarray(source.knee, dtype=float),
                 levels=levels, torques=np.zeros((time.size, 2)), hip_velocity0=velocity[0],
                 knee_velocity0=velocity[1], name=Path(source.path).stem)


def load_trials(paths, *, minimum_samples: int = 20) -> list[Trial]:
    """Read each path (CSV trial or MCAP session); a `UserError` names a bad or too short one."""
    from fesloop.analysis.report import load_source
    from fesloop.leg.trial import read_trial

    trials = []
    for path in map(Path, paths):
        if path.suffix.lower() == ".csv":
            trial = read_trial(path)
        else:
            trial = _from_source(load_source(path))
        if trial.time.size < minimum_samples:
            raise UserError(f"{path}: {trial.time.size} samples; a trial needs at least {minimum_samples}")
        trials.append(trial)
    names = [t.name for t in trials]
    for name in names:
        if names.count(name) > 1:
            raise UserError(f"two trials are named {name!r} (the file name without its extension); rename one")
    return trials
