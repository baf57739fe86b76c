"""``fesloop recover FILE.mcap [--out PATH]``: a complete, indexed copy of a truncated recording.

A recording whose recorder was killed, frozen or ran out of disk has no summary; this writes
everything readable in it (schemas, channels, messages, metadata, attachments) to
``<stem>-recovered.mcap`` beside it (or PATH; a directory: the file goes in it) and says how
many messages it kept and up to when. The original is never changed or removed. A file that is
already complete and indexed is left alone. See `fesloop.analysis.recovery`.
"""

from __future__ import annotations

import argparse
import time

__all__ = ["add_arguments", "run", "format_recovery"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="the recording (MCAP) to recover")
    parser.add_argument("--out", default=None, metavar="PATH",
                        help="where to write the recovered file (default: <stem>-recovered.mcap beside it); "
                             "never an existing file")


def run(args: argparse.Namespace) -> int:
    from fesloop.analysis.recovery import recover_recording

    print(format_recovery(recover_recording(args.file, args.out)))
    return 0


def _clock(ns: int) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(ns / 1e9)) + f".{ns % 1_000_000_000 // 1_000_000:03d}"


def format_recovery(recovery) -> str:
    if recovery.first_log_time_ns is None:
        span = "no messages"
    else:
        length_s = (recovery.last_log_time_ns - recovery.first_log_time_ns) / 1e9
        span = f"up to {_clock(recovery.last_log_time_ns)} ({length_s:.1f} s after the first)"
    contents = (f"{recovery.messages} messages on {recovery.channels} channels, {span}; {recovery.schemas} schemas, "
                f"{recovery.metadata} metadata records, {recovery.attachments} attachments")
    if recovery.already_indexed:
        return f"{recovery.source}: already complete and indexed ({contents}); nothing written"
    lines = [f"recovered {recovery.source} -> {recovery.output}: kept {contents}"]
    if recovery.stopped:
        lines.append(f"  the original: {recovery.stopped}")
    if recovery.damaged or recovery.orphans:
        lines.append(f"  left out: {recovery.damaged} damaged records, {recovery.orphans} messages whose channel "
                     "is not in the readable part")
    lines.append("  the original is unchanged")
    return "\n".join(lines)
