"""The launcher's eye on its recorder: is it lost, since when, and what does its file hold?

A recorder is lost when its process has ended before the session (killed, a write error, a
stop request), when the kernel has it stopped (SIGSTOP, SIGTSTP: state ``T`` in
``/proc/<pid>/stat``) for `STOPPED_S`, or when none of its 1 Hz diagnostics has come while
`SILENT_REPORTS` of the plant's did (hung in a write, or cut off the bus). Counting the plant's
reports, not seconds, keeps a launcher or a machine that stalls for a while from calling a
recorder whose reports wait in the inbox silent. `RecorderWatch.check` says so once, with the
session time; the launcher then ends the session or goes on as ``[recorder] required`` says.
`describe_recording` says, once the recorder has stopped, what its file holds: complete, or
truncated with how many messages are readable and up to when.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from fesloop.errors import UserError
from fesloop.msgs import DecodeError, Diagnostics, decode
from fesloop.nodes.processes import exit_reason, is_stopped

__all__ = ["RecorderWatch", "RecorderLoss", "describe_recording", "STOPPED_S", "SILENT_REPORTS"]

STOPPED_S = 0.5  # stopped by a signal this long: lost (not a passing SIGSTOP/SIGCONT pair)
# Silence: the plant reported five times (1 Hz) and the recorder not once. A loaded 2-core
# machine delays one report by a second or two, never by five.
SILENT_REPORTS = 5


@dataclass(frozen=True)
class RecorderLoss:
    """Why the recorder is lost, and when the launcher noticed (seconds of the session; None
    before the loop ticked)."""

    reason: str
    at_s: float | None

    def when(self) -> str:
        return "before the loop started" if self.at_s is None else f"at {self.at_s:.1f} s"


class RecorderWatch:
    """Watches the recorder's process (a `subprocess.Popen`) and the diagnostics the launcher
    hears (`heard`, with every sample of ``<namespace>/diagnostics``)."""

    def __init__(self, process, rate_hz: float):
        self.process = process
        self.rate_hz = rate_hz
        self.loss: RecorderLoss | None = None
        self._loop_start: float | None = None  # monotonic time of tick 0 (from the plant's diagnostics)
        self._plant_reports = 0  # the plant's diagnostics heard since the recorder's last
        self._stopped_since: float | None = None

    def heard(self, inbound) -> None:
        """One sample from the diagnostics topic (anything else, or undecodable: ignored)."""
        if inbound is None:
            return
        try:
            diagnostics = decode(Diagnostics, inbound.payload)
        except DecodeError:
            return
        if diagnostics.node == "recorder":
            self._plant_reports = 0
        elif diagnostics.node == "plant":
            self._plant_reports += 1
            if self._loop_start is None:
                self._loop_start = time.monotonic() - diagnostics.counters.get("ticks", 0) / self.rate_hz

    def session_time_s(self, now: float | None = None) -> float | None:
        if self._loop_start is None:
            return None
        return max(0.0, (time.monotonic() if now is None else now) - self._loop_start)

    def check(self) -> RecorderLoss | None:
        """The loss, the first time it is seen; None while the recorder records (and after the
        loss has been reported once)."""
        if self.loss is not None:
            return None
        reason = self._reason(time.monotonic())
        if reason is None:
            return None
        self.loss = RecorderLoss(reason, self.session_time_s())
        return self.loss

    def _reason(self, now: float) -> str | None:
        code = self.process.poll()
        if code is not None:
            return exit_reason(code)
        if is_stopped(self.process.pid):
            if self._stopped_since is None:
                self._stopped_since = now
            elif now - self._stopped_since >= STOPPED_S:
                return "frozen (stopped by a signal, SIGSTOP)"
        else:
            self._stopped_since = None
        if self._plant_reports >= SILENT_REPORTS:
            return f"silent (no diagnostics from it in the plant's last {self._plant_reports})"
        return None


def describe_recording(path: Path, rate_hz: float, loss: RecorderLoss | None = None) -> str:
    """One line: what the recording at `path` holds (read back as `fesloop report` reads it)."""
    from fesloop.analysis.recording import read_session

    cause = f" (the recorder was {loss.reason} {loss.when()})" if loss is not None else ""
    try:
        session = read_session(path)
    except UserError as error:
        return f"recording: {error}{cause}"
    states = session.topic("joint_state")
    if states:
        until = f"up to {states[-1].data['tick'] / rate_hz:.1f} s of the session (tick {states[-1].data['tick']})"
    else:
        until = "with no joint state"
    if session.complete:
        return f"recording: {path} is complete, {len(session)} messages, {until}{cause}"
    return (f"recording: {path} is truncated{cause}: {len(session)} messages readable, {until}; "
            f"`fesloop recover {path}` writes a complete, indexed copy beside it")
