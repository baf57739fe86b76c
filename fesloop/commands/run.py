"""``fesloop run CONFIG [--json PATH]``: run a session and print its summary.

Starts the nodes as processes on loopback Zenoh (see `fesloop.nodes.launcher`), records the
session to MCAP, and prints ticks, tracking RMS per joint, late/missed counts, latency p50/p99
and the recording's path. With ``--live`` a viewer node serves the session to the Foxglove app
while it runs (`fesloop.nodes.viewer`). SIGINT/SIGTERM end the session early; the recording is still
finished and the summary still printed. A node lost during the session (killed, crashed,
frozen; see `fesloop.nodes.launcher`) ends it early, and the exit status is 1.
"""

from __future__ import annotations

import argparse
import json
import sys

from fesloop.errors import UserError
from fesloop.whole_file import write_text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="session config (TOML)")
    parser.add_argument("--json", help="also write the summary as JSON to this path")
    parser.add_argument("--live", action="store_true",
                        help="also serve the session to the Foxglove app (prints live: ws://127.0.0.1:PORT)")


def run(args: argparse.Namespace) -> int:
    return exit_status(run_session(args.config, json_path=args.json, live=args.live))


def exit_status(summary: dict) -> int:
    """0 for a session that ran to its end (or was interrupted by the user), 1 if a node was
    lost or it ended early otherwise (`fesloop run` and `fesloop demo` alike)."""
    if summary.get("lost_nodes"):
        return 1
    return 0 if summary.get("complete") or summary.get("interrupted") else 1


def run_session(config_path, *, json_path=None, progress=None, live=False) -> dict:
    from fesloop.analysis.recording import read_session
    from fesloop.analysis.summary import format_summary, session_summary, unrecorded_summary
    from fesloop.nodes.launcher import launch, say

    progress = progress or say
    result = launch(config_path, progress=progress, live=live)
    failed = {name: code for name, code in result.exit_codes.items() if code not in (0, None)}
    config = result.config
    if result.recording is not None:
        session = read_session(result.recording)
        summary = session_summary(session)
        partial = result.recorder_loss is not None or _final_plant_diagnostics_missing(session)
        if partial and result.plant_diagnostics is not None:
            # the recording stopped before the loop did: its figures as the launcher heard them
            heard = unrecorded_summary(config.name, config.mode, config.rate_hz, result.plant_diagnostics)
            summary["recorded_ticks"] = summary["ticks"]
            summary.update({key: heard[key] for key in _LOOP_FIGURES})
        summary["recording_complete"] = session.complete
    elif not config.recorder.enabled:
        summary = unrecorded_summary(config.name, config.mode, config.rate_hz, result.plant_diagnostics)
    else:
        raise UserError(f"{config_path}: the recorder made no recording "
                        f"(node exit codes: {result.exit_codes}); see the messages above")
    summary["interrupted"] = result.interrupted
    summary["exit_codes"] = result.exit_codes
    loss = result.recorder_loss
    summary["recorder_lost"] = None if loss is None else {"reason": loss.reason, "at_s": loss.at_s,
                                                          "ended_session": result.ended_by_recorder_loss}
    if result.ended_by_recorder_loss:
        summary["complete"] = False  # ended for the recorder: `fesloop run` and `fesloop demo` exit 1
    summary["recorder_required"] = config.recorder.required
    summary["lost_nodes"] = result.lost
    summary["rejoined_nodes"] = result.rejoined
    progress(format_summary(summary))
    if result.interrupted:
        progress("  (interrupted: the session ended early)")
    for name, why in result.lost.items():
        print(f"fesloop run: node {name} lost ({why}); the session was ended early, stimulation to zero first",
              file=sys.stderr)
    if failed:
        print(f"fesloop run: nodes exited with errors: {failed}", file=sys.stderr)
    if result.ended_by_recorder_loss:
        print(f"fesloop run: the recorder was lost {loss.when()} ({loss.reason}); the session was ended early",
              file=sys.stderr)
    if json_path:
        try:
            write_text(json_path, json.dumps(summary, indent=2) + "\n")
        except OSError as error:
            raise UserError(f"{json_path}: cannot write the summary ({error.strerror})") from None
    return summary


# what the plant's final diagnostics say (`fesloop.analysis.summary`), taken from the launcher
# when the recording does not hold them
_LOOP_FIGURES = ("ticks", "late", "missed", "rejected", "latency_us", "period_deviation_us", "realtime_priority",
                 "complete")


def _final_plant_diagnostics_missing(session) -> bool:
    return not any(entry.data.get("node") == "plant" and entry.data.get("counters", {}).get("final")
                   for entry in session.topic("diagnostics"))
