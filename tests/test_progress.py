"""Progress of long commands: a bar redrawn in place on a real terminal (a pty), plain lines at
a bounded rate in a pipe or log, and a recording's reading shown through it."""

from __future__ import annotations

import fcntl
import io
import os
import select
import struct
import termios
import time

from fesloop.analysis.recording import read_session
from fesloop.progress import Progress, is_progress_line, shown, step
from test_report_page import _recording


def test_off_a_terminal_messages_are_lines_and_counts_are_rate_limited():
    log = io.StringIO()
    with shown("fit pull", stream=log, every_s=0.2) as progress:
        for done in range(1, 5001):  # within every_s of the start: no line (a short fit's log is as before)
            step("model evaluations", done=done)
        time.sleep(0.25)
        step("model evaluations", done=5001)
        step("model evaluations", done=5002)  # within every_s of the last line: not written
        progress("writing the subject (2/2)")
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and "\x1b" not in log.getvalue()  # nothing redrawn in a log
    assert all(is_progress_line(line) for line in lines)
    assert [line.split("] ", 1)[1] for line in lines] == [
        "fit pull: model evaluations (5001)", "fit pull: writing the subject (2/2)"]
    step("nobody is listening", done=1)  # outside a display: nothing, no error


def _terminal(columns: int):
    """A pty (leader fd, follower fd) whose window is `columns` wide, as a terminal says."""
    leader, follower = os.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    return leader, follower


def _read_terminal(leader: int, until: str | None = None, quiet_s: float = 0.3, timeout_s: float = 5.0) -> str:
    """What the terminal shows until `until` has been written (None: until nothing more comes
    for `quiet_s`), within `timeout_s`: a pty hands a reader the writes as they arrive, and one
    read need not hold them all."""
    written = ""
    deadline = time.monotonic() + timeout_s
    while (until is None or until not in written) and (remaining := deadline - time.monotonic()) > 0:
        if not select.select([leader], [], [], remaining if until is not None else min(quiet_s, remaining))[0]:
            if until is None:
                break
            continue
        written += os.read(leader, 65536).decode()
    return written


def test_on_a_terminal_one_line_is_redrawn_with_a_bar():
    leader, follower = _terminal(120)
    with os.fdopen(follower, "w", buffering=1) as terminal:
        assert terminal.isatty()
        progress = Progress("discover", stream=terminal, redraw_s=0.0)
        progress("round 1: screening fatigue (5/10)")
        progress.update("round 1: screened", done=10, total=10)
        progress.close("finished")
        written = _read_terminal(leader, until="discover: finished")
    os.close(leader)
    assert written.count("\r\x1b[K") >= 3  # each draw overwrites the line in place
    assert "discover [##########..........] 5/10 round 1: screening fatigue (5/10)" in written
    assert "discover [####################] 10/10 round 1: screened" in written
    assert written.rstrip().endswith("discover: finished")


def test_the_redrawn_line_fits_the_terminal_it_is_drawn_on():
    """The width is the progress stream's own terminal's, whatever stdout is (a pipe here)."""
    leader, follower = _terminal(40)
    with os.fdopen(follower, "w", buffering=1) as terminal:
        progress = Progress("discover", stream=terminal, redraw_s=0.0)
        progress("round 1: screening recruitment_nonlinearity (6/6)")
        written = _read_terminal(leader)
        progress.close("finished")
    os.close(leader)
    drawn = written.split("\r\x1b[K")[-1]
    assert drawn.startswith("[   0.0 s] discover [") and len(drawn) == 39, repr(drawn)  # one column spare


def test_reading_a_recording_reports_its_progress(tmp_path):
    log = io.StringIO()
    with shown("report", stream=log, every_s=0.0):
        session = read_session(_recording(tmp_path))
    assert "report: reading the recording: messages (0)" in log.getvalue()
    assert len(session.topic("joint_state")) == 300
