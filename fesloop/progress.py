"""Progress of a long command, on stderr: a bar on a terminal, plain lines elsewhere.

A command opens one display with `shown(label)`; the work it calls reports into whatever display
is open, without knowing whether there is one (the analysis code never imports a CLI)::

    with shown("discover") as progress:          # in the command
        discover(..., progress=progress)         # a callback taking one message, or
    ...
    step("least squares", done=nfev)             # anywhere below it, e.g. in a fit's residual

On a terminal (``stream.isatty()``) one line is redrawn in place, at most `redraw_s` apart:
elapsed time, the label, a bar when the amount of work is known (``done`` of ``total``, or a
message ending in ``(k/n)``), and the latest message. Elsewhere (a pipe, a log file, CI) each
message that says something new is one plain line, and counts at most one line per `every_s`;
nothing is redrawn, so a log stays readable.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import sys
import time
from contextlib import contextmanager
from typing import Iterator, TextIO

__all__ = ["Progress", "shown", "step", "is_progress_line"]


def _columns(stream: TextIO) -> int:
    """The width of the terminal `stream` draws on (stderr's, not stdout's: stdout may be a pipe
    while the bar is on a terminal); $COLUMNS or 100 where the terminal does not say."""
    try:
        columns = os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        columns = 0
    return columns or shutil.get_terminal_size((100, 20)).columns

_LINE = re.compile(r"^\[ *\d+\.\d s\] ")  # how every line of a display starts
_FRACTION = re.compile(r"\((\d+)/(\d+)\)\s*$")  # "screening fatigue (3/7)"
_current: "Progress | None" = None


class Progress:
    """One display. Call it with a message (the ``progress=`` callbacks of discover, replay and
    the launcher), or `update` it with counts."""

    def __init__(self, label: str, *, total: int | None = None, stream: TextIO | None = None,
                 redraw_s: float = 0.1, every_s: float = 5.0, quiet: bool = False):
        self.label, self.total, self.quiet = label, total, quiet
        self.stream = sys.stderr if stream is None else stream
        self.terminal = bool(getattr(self.stream, "isatty", lambda: False)())
        self.redraw_s, self.every_s = redraw_s, every_s
        self.began = time.perf_counter()
        self.done: int | None = None
        self.message = ""
        # off a terminal the first count line waits every_s: a short command's log stays as it was
        self._drawn_at = -1e9 if self.terminal else self.began
        self._line_open = False

    def __call__(self, message: str) -> None:
        """A new message: a line of its own off a terminal; on one, the status line redrawn."""
        match = _FRACTION.search(message)
        if match:
            self.done, self.total = int(match.group(1)), int(match.group(2))
        self.message = message
        if self.terminal:
            self._draw(force=True)
        else:
            self._line(message)

    def update(self, message: str | None = None, *, done: int | None = None, total: int | None = None) -> None:
        """Counts moved on (cheap: call it as often as the work likes; it draws at most every
        `redraw_s` on a terminal, writes a line at most every `every_s` elsewhere)."""
        if done is not None:  # a count of its own: a message's (k/n) no longer applies
            self.done, self.total = done, total
        elif total is not None:
            self.total = total
        if message is not None:
            self.message = message
        now = time.perf_counter()
        if self.terminal:
            self._draw()
        elif now - self._drawn_at >= self.every_s:
            self._line(self.message + self._count(), at=now)

    def close(self, message: str | None = None) -> None:
        if self.terminal and self._line_open:
            self.stream.write("\r\x1b[K")
            self._line_open = False
        if message:
            self._line(message)
        self.stream.flush()

    def _elapsed(self) -> str:
        return f"[{time.perf_counter() - self.began:6.1f} s]"

    def _count(self) -> str:
        if self.done is None:
            return ""
        return f" ({self.done}/{self.total})" if self.total else f" ({self.done})"

    def _line(self, text: str, at: float | None = None) -> None:
        if self.quiet:
            return
        if self._line_open:
            self.stream.write("\r\x1b[K")
            self._line_open = False
        self.stream.write(f"{self._elapsed()} {self.label}: {text}\n")
        self.stream.flush()
        self._drawn_at = time.perf_counter() if at is None else at

    def _draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if self.quiet or (not force and now - self._drawn_at < self.redraw_s):
            return
        width = _columns(self.stream)
        bar = ""
        if self.total and self.done is not None:
            filled = int(20 * min(self.done, self.total) / self.total)
            bar = f" [{'#' * filled}{'.' * (20 - filled)}] {self.done}/{self.total}"
        elif self.done is not None:
            bar = f" ({self.done})"
        text = f"{self._elapsed()} {self.label}{bar} {self.message}"
        self.stream.write("\r\x1b[K" + text[: max(width - 1, 10)])
        self.stream.flush()
        self._line_open = True
        self._drawn_at = now


@contextmanager
def shown(label: str, *, total: int | None = None, stream: TextIO | None = None, quiet: bool = False,
          **options) -> Iterator[Progress]:
    """Open a display for the work inside the ``with``; `step` reports into it."""
    global _current
    progress = Progress(label, total=total, stream=stream, quiet=quiet, **options)
    previous, _current = _current, progress
    try:
        yield progress
    finally:
        _current = previous
        progress.close()


def is_progress_line(line: str) -> bool:
    """True for a line a display wrote (a script reading a command's stderr can drop them)."""
    return bool(_LINE.match(line))


def step(message: str | None = None, *, done: int | None = None, total: int | None = None) -> None:
    """Report into the open display, if a command opened one (else nothing: a library call, a test)."""
    if _current is not None:
        _current.update(message, done=done, total=total)
