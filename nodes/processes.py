"""What became of a node's process, in words a person reads: the launcher's and the recorder
watch's one way to say it."""

from __future__ import annotations

import signal

__all__ = ["exit_reason", "is_stopped"]


def exit_reason(code: int) -> str:
    """Why a process with exit status `code` (subprocess's: -N for signal N) ended."""
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    if code == 0:
        return "stopped (exit status 0)"
    return f"ended by an error (exit status {code}; its message is above)"


def is_stopped(pid: int) -> bool:
    """True if the kernel has `pid` stopped by a signal or a tracer (Linux; elsewhere False)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            text = stat.read()
    except OSError:
        return False
    # pid (comm) state ...: comm may hold spaces and parentheses; the state follows the last ')'
    return text[text.rfind(b")") + 2:text.rfind(b")") + 3] in (b"T", b"t")
