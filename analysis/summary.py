"""The numbers of a recorded session that `fesloop run` prints and writes as JSON.

Everything is computed from the recording, the one source of truth: tracking error from the
recorded joint states and references (matched by tick), late/missed counts and the
state-to-stimulation latency from the plant's final diagnostics; the messages that never
reached the recorder from the gaps in their senders' seq, which the recorder counted
(`missing_by_seq`, from the recording's ``session_end`` record).
"""

from __future__ import annotations

import json
import math

import numpy as np

from fesloop.nodes.scheduling import describe

__all__ = ["session_summary", "unrecorded_summary", "tracking_errors", "missing_by_seq", "format_summary"]


def tracking_errors(session) -> dict[str, np.ndarray]:
    """Per-tick tracking error (measured - reference, rad) of hip and knee, for the ticks that
    have both a recorded joint state and a recorded reference; also the ticks."""
    states = {entry.data["tick"]: entry.data for entry in session.topic("joint_state")}
    references = {entry.data["tick"]: entry.data for entry in session.topic("reference")}
    ticks = np.array(sorted(set(states) & set(references)), dtype=int)
    errors = {"tick": ticks}
    for joint in ("hip", "knee"):
        errors[joint] = np.array([states[t][joint]["angle"] - references[t][joint]["angle"] for t in ticks])
    return errors


def missing_by_seq(session) -> dict[str, int] | None:
    """Per topic (relative to the namespace), the messages that never reached the recorder: the
    gaps in their senders' seq, as the recorder counted them (`fesloop.nodes.recording`). Only
    topics that lost any; None for a recording without its ``session_end`` record (a recovered
    file: the recorder never finished it)."""
    end = session.metadata.get("session_end")
    if end is None or "topics" not in end:
        return None
    prefix = f"{session.namespace}/"
    counts = {topic[len(prefix):] if topic.startswith(prefix) else topic: int(stats.get("missing", 0))
              for topic, stats in json.loads(end["topics"]).items()}
    return {topic: count for topic, count in sorted(counts.items()) if count}


def _final_diagnostics(session, node: str):
    """The last diagnostics entry of `node`, or None."""
    final = None
    for entry in session.topic("diagnostics"):
        if entry.data.get("node") == node:
            final = entry
    return final


def session_summary(session) -> dict:
    errors = tracking_errors(session)
    final = _final_diagnostics(session, "plant")
    # faults while the session ran: after the plant's last tick the watchdog trips by design
    end_ns = final.log_time_ns if final is not None else float("inf")
    faults = sorted({fault for entry in session.topic("stimulator/status") if entry.log_time_ns <= end_ns
                     for fault in entry.data.get("faults", [])})

    def rms(values):
        return float(math.degrees(math.sqrt(np.mean(values ** 2)))) if values.size else None

    def peak(values):
        return float(math.degrees(np.max(np.abs(values)))) if values.size else None

    summary = {
        "session": session.info.get("config_name", session.path.stem),
        "mode": session.info.get("mode"),
        "rate_hz": float(session.info["rate_hz"]) if "rate_hz" in session.info else None,
        "ticks": len(session.topic("joint_state")),
        "rms_deg": {"hip": rms(errors["hip"]), "knee": rms(errors["knee"])},
        "max_deg": {"hip": peak(errors["hip"]), "knee": peak(errors["knee"])},
    }
    summary.update(_loop_figures(final.data if final is not None else {}))
    summary.update({"stimulator_faults": faults, "recording": str(session.path),
                    "missing_by_seq": missing_by_seq(session)})
    return summary


def unrecorded_summary(name: str, mode: str, rate_hz: float, plant_diagnostics: dict | None) -> dict:
    """The summary of a session without a recording ([recorder] enabled = false), from the
    plant's final diagnostics as the launcher heard them: the loop's figures, no tracking
    error (that needs the recorded states and references)."""
    diagnostics = plant_diagnostics or {}
    summary = {"session": name, "mode": mode, "rate_hz": float(rate_hz),
               "ticks": int(diagnostics.get("counters", {}).get("ticks", 0)),
               "rms_deg": {"hip": None, "knee": None}, "max_deg": {"hip": None, "knee": None}}
    summary.update(_loop_figures(diagnostics))
    summary.update({"stimulator_faults": [], "recording": None})
    return summary


def _loop_figures(plant: dict) -> dict:
    """Late/missed/rejected counts, latency, period deviation and scheduling from the plant's
    final diagnostics (a dict as recorded; empty if there was none)."""
    counters = plant.get("counters", {})
    return {
        "late": int(plant.get("late", 0)),
        "missed": int(plant.get("missed", 0)),
        "rejected": int(plant.get("rejected", 0)),
        "latency_us": {"p50": counters.get("latency_p50_us"), "p99": counters.get("latency_p99_us"),
                       "max": counters.get("latency_max_us")},
        "period_deviation_us": {"p99": counters.get("period_deviation_p99_us"),
                                "max": counters.get("period_deviation_max_us")},
        "realtime_priority": counters.get("realtime_priority"),  # the plant's SCHED_FIFO priority, 0: normal
        "complete": bool(counters.get("final", 0)),
    }


def format_summary(summary: dict) -> str:
    def deg(value):
        return "n/a" if value is None else f"{value:.2f} deg"

    latency = summary["latency_us"]
    lines = [
        f"session {summary['session']} ({summary['mode']}, {summary['rate_hz']:g} Hz): {summary['ticks']} ticks",
        f"  tracking RMS: hip {deg(summary['rms_deg']['hip'])}, knee {deg(summary['rms_deg']['knee'])}"
        f"  (max: hip {deg(summary['max_deg']['hip'])}, knee {deg(summary['max_deg']['knee'])})",
        f"  late {summary['late']}, missed {summary['missed']}, rejected {summary['rejected']}",
        f"  latency state->stimulation: p50 {latency['p50']} us, p99 {latency['p99']} us, max {latency['max']} us",
    ]
    priority = summary.get("realtime_priority")
    if priority is not None:  # recordings from before it was counted do not say
        lockstep = not priority and summary["mode"] == "lockstep"
        why = " (lockstep keeps no deadline: SCHED_FIFO is for realtime)" if lockstep else ""
        lines.append(f"  scheduling: {describe(priority)}{why}")
    if summary["stimulator_faults"]:
        lines.append(f"  stimulator faults: {', '.join(summary['stimulator_faults'])}")
    missing = summary.get("missing_by_seq")
    if missing:
        counts = ", ".join(f"{topic} {count}" for topic, count in missing.items())
        lines.append(f"  {sum(missing.values())} messages never reached the recorder (gaps in seq): {counts}")
    lines.append(f"  recording: {summary['recording']}" if summary["recording"]
                 else "  recording: none ([recorder] enabled = false; no tracking error without one)")
    return "\n".join(lines)
