"""``fesloop run CONFIG [--json PATH]``: run a session and print its summary.

Starts the nodes as processes on loopback Zenoh (see `fesloop.nodes.launcher`), records the
session to MCAP, and prints ticks, tracking RMS per joint, late/missed counts, latency p50/p99
and the recording's path. SIGINT/SIGTERM end the session early; the recording is still
finished and the summary still printed.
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


def run(args: argparse.Namespace) -> int:
    summary = run_session(args.config, json_path=args.json)
    return 0 if summary.get("complete") or summary.get("interrupted") else 1


def run_session(config_path, *, json_path=None, progress=None) -> dict:
    from fesloop.analysis.recording import read_session
    from fesloop.analysis.summary import format_summary, session_summary, unrecorded_summary
    from fesloop.nodes.launcher import launch, say

    progress = progress or say
    result = launch(config_path, progress=progress)
    failed = {name: code for name, code in result.exit_codes.items() if code not in (0, None)}
    config = result.config
    if result.recording is not None:
        summary = session_summary(read_session(result.recording))
    elif not config.recorder.enabled:
        summary = unrecorded_summary(config.name, config.mode, config.rate_hz, result.plant_diagnostics)
    else:
        raise UserError(f"{config_path}: the session left no recording "
                        f"(node exit codes: {result.exit_codes}); see the messages above")
    summary["interrupted"] = result.interrupted
    summary["exit_codes"] = result.exit_codes
    progress(format_summary(summary))
    if result.interrupted:
        progress("  (interrupted: the session ended early)")
    if failed:
        print(f"fesloop run: nodes exited with errors: {failed}", file=sys.stderr)
    if json_path:
        try:
            write_text(json_path, json.dumps(summary, indent=2) + "\n")
        except OSError as error:
            raise UserError(f"{json_path}: cannot write the summary ({error.strerror})") from None
    return summary
