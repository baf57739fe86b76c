"""The RehaStim 2 emulator's pulse log (``*.rehastim2.csv``) for ``fesloop report``.

The log (`fesloop.nodes.rehastim2_emulator.LOG_FIELDS`) has one row per device channel and
pulse train the device would deliver: ``time_s`` (Unix time, s), ``event`` (``update``, or why
it stopped: ``stop``, ``watchdog``, ``error``, ``closed``; a stop row has zero current and
width), ``channel`` (1..8), ``current_ma``, ``pulse_width_us``, ``interval_ms`` (the channel's
period).

`find_pulse_log(recording, first_ns, last_ns)` finds the log of a session's emulator beside its
recording: ``<recording stem>.rehastim2.csv``; failing that (the stimulator node names its log at
its own start, the recorder its file at its own, a second apart at times), the
``*.rehastim2.csv`` beside it whose rows overlap the recording's span (Unix ns) the most.
`read_pulse_log(path)` reads one; `device_channels(log)` gives the report's numbers.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fesloop.errors import UserError
from fesloop.leg.csvfile import read_columns
from fesloop.nodes.rehastim2_emulator import LOG_FIELDS

__all__ = ["PulseLog", "find_pulse_log", "read_pulse_log", "device_channels", "PULSE_LOG_SUFFIX"]

PULSE_LOG_SUFFIX = ".rehastim2.csv"


@dataclass
class PulseLog:
    """A pulse log as columns, in file order: time_s (Unix s), event, channel, current_ma (mA),
    pulse_width_us (us), interval_ms (ms)."""

    path: Path
    time_s: np.ndarray
    event: np.ndarray
    channel: np.ndarray
    current_ma: np.ndarray
    pulse_width_us: np.ndarray
    interval_ms: np.ndarray


def read_pulse_log(path: str | os.PathLike) -> PulseLog:
    """Read a pulse log; a missing file or a row that is not the emulator's is a `UserError`
    naming the file (and the line)."""
    path = Path(path)
    try:
        columns = read_columns(path, LOG_FIELDS, text=("event",), what="pulse log", empty_ok=True)
    except UserError as error:
        raise UserError(f"{error} (not a RehaStim 2 pulse log: expected the columns {','.join(LOG_FIELDS)})") from None
    return PulseLog(path, columns["time_s"], columns["event"], columns["channel"].astype(int),
                    columns["current_ma"], columns["pulse_width_us"], columns["interval_ms"])


def find_pulse_log(recording: Path, first_ns: int, last_ns: int) -> Path | None:
    """The pulse log of the session recorded in `recording` (see the module docstring), or None."""
    exact = recording.with_name(recording.stem + PULSE_LOG_SUFFIX)
    if exact.is_file():
        return exact
    best, best_overlap = None, 0.0
    for candidate in sorted(recording.parent.glob("*" + PULSE_LOG_SUFFIX)):
        if candidate.stat().st_mtime < first_ns / 1e9:   # last written before the recording began
            continue
        try:
            times = read_pulse_log(candidate).time_s
        except UserError:
            continue
        if times.size:
            overlap = min(times.max(), last_ns / 1e9) - max(times.min(), first_ns / 1e9)
            if overlap > best_overlap:
                best, best_overlap = candidate, overlap
    return best


def device_channels(log: PulseLog) -> dict[str, dict]:
    """Per device channel ("1".."8", those in the log): ``updates`` (update rows), ``pulse_trains``
    (update rows with current and width > 0: the trains that stimulate), ``stops`` (rows that
    stopped it, any event but update), ``current_ma`` and ``pulse_width_us`` {mean, max} over the
    pulse trains (each once; None without any), ``interval_ms`` (of its last update) and
    ``charge_per_pulse_uC_max`` = max(current_ma * pulse_width_us) / 1000 (mA * us = nC)."""
    out = {}
    for channel in sorted(set(log.channel.tolist())):
        mine = log.channel == channel
        update = mine & (log.event == "update")
        trains = update & (log.current_ma > 0) & (log.pulse_width_us > 0)
        current, width = log.current_ma[trains], log.pulse_width_us[trains]
        out[str(channel)] = {
            "updates": int(update.sum()),
            "pulse_trains": int(trains.sum()),
            "stops": int((mine & ~update).sum()),
            "current_ma": _mean_max(current),
            "pulse_width_us": _mean_max(width),
            "interval_ms": float(log.interval_ms[update][-1]) if update.any() else None,
            "charge_per_pulse_uC_max": float((current * width).max() / 1e3) if trains.any() else None,
        }
    return out


def _mean_max(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"mean": None, "max": None}
    return {"mean": float(values.mean()), "max": float(values.max())}
