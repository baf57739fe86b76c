"""``fesloop report``: the numbers of one session (MCAP) or trial (CSV), as JSON, with figures.

    data = load_source("recordings/20250101-120000-demo.mcap")   # or "trials/walk.csv"
    report = session_report(data)                                  # a JSON-able dict
    write_report("recordings/...mcap", out_dir=None)               # report.json + PNGs
    write_report("recordings/...mcap", pulse_log="pulses.csv")     # a RehaStim 2 emulator's log

Conventions (``docs/MODEL.md``): angles rad in the data, degrees in the report; times s; session
time of a tick-carrying message is ``tick / rate_hz`` (tick 0 at 0 s), the time axis of every
figure. Muscles in `MUSCLES` order.

What the report holds (keys of `session_report`):

- ``tracking`` (only when references were recorded): per joint ``rms_deg`` and ``max_deg`` of
  measured - reference, matched by tick (`fesloop.analysis.summary.tracking_errors`).
- ``latency_us``: ``recording``: per tick, the log time of the stimulation answering tick k
  minus the publish stamp of joint state k (both ``time.time_ns`` on the recorder's and the
  plant's machine), p50/p99/max/count in us; ``plant``: the plant's own measurement from its
  final diagnostics (monotonic clock, counters ``latency_*_us``).
- ``tick_period_us``: from the joint states' publish stamps: nominal period, mean, std, and
  the deviation |period - nominal| p50/p99/max (in lockstep the ticks run as fast as the bus
  allows, so the deviation says how fast, not how regular). For a CSV: the time column.
- ``counts``: late, missed, rejected of the plant's final diagnostics, and ``by_node``: the
  last diagnostics of every node.
- ``stimulation``: per channel, with each sample held until the next (dt_k = t_k+1 - t_k; the
  last one is never applied, dt = 0): ``time_above_threshold_s`` (level > 0), ``mean_level``
  (time-weighted), ``max_level``, and ``charge_uC`` = sum(current_ma * pulse_width_us *
  frequency_hz * dt) / 1000 (mA * us = nC per pulse; times pulses/s and s; in uC). A CSV has
  levels only: ``charge_uC`` is None.
- ``events``: controller swaps (``controller/event``) and stimulator faults
  (``stimulator/status`` messages whose faults or state changed to a fault), each with its
  session time ``t_s``; a status message without a tick is placed at the tick of the last joint
  state received before it, ``after_session`` when it came after the last one.
- ``device`` (only with a RehaStim 2 emulator's pulse log: ``<recording stem>.rehastim2.csv``
  or the one beside the recording that overlaps it, `fesloop.analysis.pulse_log.find_pulse_log`;
  or given with ``--pulses``): ``pulse_log`` (its path) and ``channels``, per device channel
  ("1".."8"): pulse trains, updates, stops, current (mA) and pulse width (us) mean and max,
  interval (ms), charge per pulse max (uC); see `fesloop.analysis.pulse_log.device_channels`.
  The log's rows are placed on the session time axis as the status messages are (below).
- ``reevaluation`` (with ``--controller CONFIG``): see `fesloop.analysis.reevaluation`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fesloop.analysis.pulse_log import PulseLog, device_channels, find_pulse_log, read_pulse_log
from fesloop.errors import UserError
from fesloop.leg.layout import MUSCLES
from fesloop.whole_file import write_text

__all__ = ["SourceData", "load_source", "session_report", "write_report", "stimulation_delivered",
           "recorded_latencies_ns", "tick_period_stats", "events", "pulse_session_time", "MCAP_MAGIC"]

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class SourceData:
    """A session or trial on one time axis. Angles rad, velocities rad/s, times s.

    time (n,): joint-state time; hip, knee (n,) angles; hip_velocity, knee_velocity (n,) or
    None (a CSV has none); ticks (n,) or None; reference: dict time/hip/knee (+ velocities and
    accelerations) or None; stim_time (m,), levels (m, 4) delivered per channel; current_ma,
    pulse_width_us, frequency_hz (m, 4) or None; activation_time, activations (k, 4): what the
    controller commanded (a CSV: its levels); session: the `Session` (MCAP) or None; pulses:
    a RehaStim 2 emulator's pulse log or None.
    """

    path: Path
    kind: str  # "mcap" | "csv"
    name: str
    rate_hz: float
    time: np.ndarray
    hip: np.ndarray
    knee: np.ndarray
    hip_velocity: np.ndarray | None = None
    knee_velocity: np.ndarray | None = None
    ticks: np.ndarray | None = None
    reference: dict | None = None
    stim_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    levels: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    current_ma: np.ndarray | None = None
    pulse_width_us: np.ndarray | None = None
    frequency_hz: np.ndarray | None = None
    activation_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    activations: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    mode: str | None = None
    session: object = None
    pulses: PulseLog | None = None

    @property
    def duration_s(self) -> float:
        return float(self.time[-1] - self.time[0]) if self.time.size else 0.0


def load_source(path: str | os.PathLike) -> SourceData:
    """An MCAP session (by its magic bytes, or a .mcap name) or a CSV trial (.csv); anything
    else, or a missing file, is a `UserError` naming it."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no such file")
    if path.is_dir():
        raise UserError(f"{path}: is a directory, not an MCAP recording or a CSV trial")
    try:
        with open(path, "rb") as handle:
            head = handle.read(len(MCAP_MAGIC))
    except OSError as error:
        raise UserError(f"{path}: cannot read ({error.strerror or error})") from None
    if head == MCAP_MAGIC or path.suffix.lower() == ".mcap":
        from fesloop.analysis.recording import read_session

        return _from_session(read_session(path))
    if path.suffix.lower() == ".csv":
        from fesloop.leg.trial import read_trial

        return _from_trial(read_trial(path), path)
    raise UserError(f"{path}: neither an MCAP recording (no MCAP magic bytes) nor a CSV trial (.csv)")


def _by_tick(entries) -> dict[int, dict]:
    """tick -> the first message of that tick."""
    out: dict[int, dict] = {}
    for entry in entries:
        out.setdefault(int(entry.data["tick"]), entry)
    return out


def _from_session(session) -> SourceData:
    states = _by_tick(session.topic("joint_state"))
    if not states:
        raise UserError(f"{session.path}: the recording has no joint states ({session.namespace}/joint_state)")
    rate = float(session.info.get("rate_hz", 0) or 0)
    ticks = np.array(sorted(states), dtype=int)
    if not rate > 0:  # an old or foreign file: estimate the rate from the stamps
        stamps = np.array([states[t].publish_time_ns for t in ticks], dtype=float)
        rate = 1e9 / np.median(np.diff(stamps) / np.diff(ticks)) if ticks.size > 1 else 100.0
    data = [states[t].data for t in ticks]
    source = SourceData(
        path=Path(session.path), kind="mcap", name=session.info.get("config_name", Path(session.path).stem),
        rate_hz=rate, time=ticks / rate, ticks=ticks, mode=session.info.get("mode"), session=session,
        hip=np.array([d["hip"]["angle"] for d in data]), knee=np.array([d["knee"]["angle"] for d in data]),
        hip_velocity=np.array([d["hip"]["velocity"] for d in data]),
        knee_velocity=np.array([d["knee"]["velocity"] for d in data]))
    references = _by_tick(session.topic("reference"))
    if references:
        ref_ticks = np.array(sorted(references), dtype=int)
        ref = [references[t].data for t in ref_ticks]
        source.reference = {"tick": ref_ticks, "time": ref_ticks / rate}
        for joint in ("hip", "knee"):
            for quantity in ("angle", "velocity", "acceleration"):
                key = joint if quantity == "angle" else f"{joint}_{quantity}"
                source.reference[key] = np.array([r[joint][quantity] for r in ref])
    stims = _by_tick(session.topic("stim"))
    if stims:
        stim_ticks = np.array(sorted(stims), dtype=int)
        rows = [stims[t].data for t in stim_ticks]
        source.stim_time = stim_ticks / rate

        def channel(name):
            return np.array([[row[muscle][name] for muscle in MUSCLES] for row in rows], dtype=float)

        source.levels = channel("level")
        source.current_ma = channel("current_ma")
        source.pulse_width_us = channel("pulse_width_us")
        source.frequency_hz = channel("frequency_hz")
    activations = _by_tick(session.topic("activation"))
    if activations:
        act_ticks = np.array(sorted(activations), dtype=int)
        source.activation_time = act_ticks / rate
        source.activations = np.array([[activations[t].data[m] for m in MUSCLES] for t in act_ticks], dtype=float)
    return source


def _from_trial(trial, path: Path) -> SourceData:
    steps = np.diff(trial.time)
    rate = float(1.0 / np.median(steps)) if steps.size else 1.0
    time = np.asarray(trial.time, dtype=float) - float(trial.time[0])
    return SourceData(path=path, kind="csv", name=trial.name, rate_hz=rate, time=time,
                      hip=np.asarray(trial.hip_angle, dtype=float), knee=np.asarray(trial.knee_angle, dtype=float),
                      stim_time=time, levels=np.asarray(trial.levels, dtype=float), activation_time=time,
                      activations=np.asarray(trial.levels, dtype=float))


# --- metrics ------------------------------------------------------------------------------

def _percentiles(values) -> dict:
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {"p50": None, "p99": None, "max": None, "count": 0}
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max()), "count": int(values.size)}


def recorded_latencies_ns(session) -> np.ndarray:
    """Per tick with both: stim log time - joint-state publish stamp (ns), in tick order."""
    states = _by_tick(session.topic("joint_state"))
    stims = _by_tick(session.topic("stim"))
    ticks = sorted(set(states) & set(stims))
    return np.array([stims[t].log_time_ns - states[t].publish_time_ns for t in ticks], dtype=np.int64)


def tick_period_stats(periods_us, nominal_us: float) -> dict:
    """Statistics (us) of sample periods (us) against the nominal period (us)."""
    periods = np.asarray(periods_us, dtype=float)
    if periods.size == 0:
        return {"nominal": nominal_us, "mean": None, "std": None, "min": None, "max": None,
                "deviation": _percentiles([])}
    return {"nominal": nominal_us, "mean": float(periods.mean()), "std": float(periods.std()),
            "min": float(periods.min()), "max": float(periods.max()),
            "deviation": _percentiles(np.abs(periods - nominal_us))}


def stimulation_delivered(time_s, levels, current_ma=None, pulse_width_us=None, frequency_hz=None) -> dict:
    """Per channel: time above threshold (level > 0, s), time-weighted mean and max level,
    charge (uC; None without current, pulse width and frequency). Sample k is held for
    dt_k = t_k+1 - t_k; the last sample for 0 s."""
    time_s = np.asarray(time_s, dtype=float)
    levels = np.asarray(levels, dtype=float).reshape(-1, len(MUSCLES))
    dt = np.append(np.diff(time_s), 0.0) if time_s.size else np.zeros(0)
    total = float(dt.sum())
    out = {}
    for index, muscle in enumerate(MUSCLES):
        level = levels[:, index]
        entry = {
            "time_above_threshold_s": float(dt[level > 0].sum()),
            "mean_level": float((level * dt).sum() / total) if total > 0 else (float(level.mean()) if level.size
                                                                               else 0.0),
            "max_level": float(level.max()) if level.size else 0.0,
            "charge_uC": None,
        }
        if current_ma is not None and pulse_width_us is not None and frequency_hz is not None:
            charge_nC = (np.asarray(current_ma)[:, index] * np.asarray(pulse_width_us)[:, index]
                         * np.asarray(frequency_hz)[:, index] * dt).sum()
            entry["charge_uC"] = float(charge_nC / 1e3)
        out[muscle] = entry
    return out


def pulse_session_time(source: SourceData) -> np.ndarray:
    """Session time (s) of each row of the pulse log: on a recording's axis as `_session_time`
    places it, for a CSV trial seconds since the log's first row."""
    times = source.pulses.time_s
    if source.session is None:
        return times - times[0] if times.size else times
    return _session_time(source, np.round(times * 1e9).astype(np.int64))[0]


def _session_time(source: SourceData, log_times_ns) -> tuple[np.ndarray, np.ndarray]:
    """Session time (s) of messages without a tick: the tick of the last joint state received
    before each (before the first: negative wall seconds); and whether each came after the last."""
    states = _by_tick(source.session.topic("joint_state"))
    ticks = np.array(sorted(states), dtype=int)
    logs = np.array([states[t].log_time_ns for t in ticks], dtype=np.int64)
    order = np.argsort(logs, kind="stable")
    logs, ticks = logs[order], ticks[order]
    log_times_ns = np.asarray(log_times_ns, dtype=np.int64)
    index = np.searchsorted(logs, log_times_ns, side="right") - 1
    times = np.where(index >= 0, ticks[np.clip(index, 0, None)] / source.rate_hz,
                     (log_times_ns - logs[0]) / 1e9)
    return times, log_times_ns > logs[-1]


def events(source: SourceData) -> list[dict]:
    """Controller swaps and stimulator faults on the session time axis, in time order."""
    if source.session is None:
        return []
    session = source.session
    found = []
    for entry in session.topic("controller/event"):
        d = entry.data
        found.append({"t_s": d["tick"] / source.rate_hz, "kind": "controller_swap", "tick": d["tick"],
                      "from": d.get("from_controller"), "to": d.get("to_controller"),
                      "accepted": d.get("accepted"), "reason": d.get("reason", "")})
    statuses = session.topic("stimulator/status")
    if statuses:
        times, after = _session_time(source, [e.log_time_ns for e in statuses])
        previous = ((), "")
        for entry, t, late in zip(statuses, times, after):
            faults = tuple(entry.data.get("faults", ()))
            state = entry.data.get("state", "")
            current = (faults, state)
            if (faults or state == "fault") and current != previous:
                found.append({"t_s": float(t), "kind": "stimulator_fault", "state": state, "faults": list(faults),
                              "after_session": bool(late)})
            previous = current
    found.sort(key=lambda event: event["t_s"])
    return found


def _final_diagnostics(session) -> dict[str, dict]:
    last: dict[str, dict] = {}
    for entry in session.topic("diagnostics"):
        last[entry.data.get("node", "?")] = entry.data
    return last


def _deg(values) -> tuple[float | None, float | None]:
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return None, None
    return float(np.degrees(np.sqrt(np.mean(values ** 2)))), float(np.degrees(np.max(np.abs(values))))


def session_report(source: SourceData) -> dict:
    """The report's numbers (see the module docstring); JSON-able."""
    report = {"source": str(source.path), "kind": source.kind, "name": source.name, "mode": source.mode,
              "rate_hz": source.rate_hz, "samples": int(source.time.size), "duration_s": source.duration_s}
    if source.session is not None and source.reference is not None:
        from fesloop.analysis.summary import tracking_errors

        errors = tracking_errors(source.session)
        report["tracking"] = {"ticks": int(errors["tick"].size)}
        for joint in ("hip", "knee"):
            rms, peak = _deg(errors[joint])
            report["tracking"][joint] = {"rms_deg": rms, "max_deg": peak}
    latency = {"recording": None, "plant": None}
    counts = {"late": None, "missed": None, "rejected": None, "by_node": {}}
    if source.session is not None:
        latency["recording"] = _percentiles(recorded_latencies_ns(source.session) / 1e3)
        diagnostics = _final_diagnostics(source.session)
        plant = diagnostics.get("plant")
        if plant is not None:
            c = plant.get("counters", {})
            latency["plant"] = {"p50": c.get("latency_p50_us"), "p99": c.get("latency_p99_us"),
                                "max": c.get("latency_max_us"), "count": c.get("answered")}
            counts.update(late=int(plant["late"]), missed=int(plant["missed"]), rejected=int(plant["rejected"]))
        counts["by_node"] = {node: {"late": d.get("late"), "missed": d.get("missed"), "rejected": d.get("rejected")}
                             for node, d in diagnostics.items()}
        states = _by_tick(source.session.topic("joint_state"))
        stamps_ns = np.array([states[t].publish_time_ns for t in sorted(states)], dtype=np.int64)
        report["tick_period_us"] = tick_period_stats(np.diff(stamps_ns) / 1e3, 1e6 / source.rate_hz)
    else:
        report["tick_period_us"] = tick_period_stats(np.diff(source.time) * 1e6, 1e6 / source.rate_hz)
    report["latency_us"] = latency
    report["counts"] = counts
    report["stimulation"] = stimulation_delivered(source.stim_time, source.levels, source.current_ma,
                                                  source.pulse_width_us, source.frequency_hz)
    report["events"] = events(source)
    if source.pulses is not None:
        report["device"] = {"pulse_log": str(source.pulses.path), "channels": device_channels(source.pulses)}
    return report


def _pulse_log(source: SourceData, pulse_log: str | os.PathLike | None) -> PulseLog | None:
    """`pulse_log` read, or for a recording the one `find_pulse_log` finds beside it, or None."""
    if pulse_log is None and source.session is not None:
        logged_ns = [entry.log_time_ns for entry in source.session.topic("joint_state")]
        pulse_log = find_pulse_log(source.path, min(logged_ns), max(logged_ns))
    return None if pulse_log is None else read_pulse_log(pulse_log)


def default_out_dir(path: Path) -> Path:
    """``<dir>/<stem>-report/`` beside the file."""
    return path.with_name(f"{path.stem}-report")


def write_report(path: str | os.PathLike, out_dir: str | os.PathLike | None = None, *,
                 controller_config: str | os.PathLike | None = None,
                 pulse_log: str | os.PathLike | None = None) -> dict:
    """Load `path` (and `pulse_log`, or the one beside a recording), compute the report, write
    ``report.json``, the PNG figures and the self-contained ``session.html`` into `out_dir`
    (default `default_out_dir`); returns the report (with ``figures``, ``page`` and ``json``)."""
    from fesloop.analysis.report_figures import draw_figures
    from fesloop.analysis.report_page import write_page

    path = Path(path)
    source = load_source(path)
    source.pulses = _pulse_log(source, pulse_log)
    report = session_report(source)
    reevaluated = None
    if controller_config is not None:
        from fesloop.analysis.reevaluation import reevaluate

        reevaluated = reevaluate(source, controller_config)
        report["reevaluation"] = reevaluated.summary()
    out = Path(out_dir) if out_dir is not None else default_out_dir(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserError(f"{out}: cannot create the report directory ({error.strerror or error})") from None
    report["figures"] = {name: str(p) for name, p in draw_figures(source, report, out, reevaluated).items()}
    try:
        report["page"] = str(write_page(report, out))
    except OSError as error:
        raise UserError(f"{out}: cannot write the session page ({error.strerror or error})") from None
    json_path = out / "report.json"
    report["json"] = str(json_path)
    try:
        write_text(json_path, json.dumps(_finite(report), indent=2) + "\n")
    except OSError as error:
        raise UserError(f"{json_path}: cannot write the report ({error.strerror or error})") from None
    return report


def _finite(value):
    """NaN and infinities become null (JSON has no NaN)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(item) for item in value]
    return value
