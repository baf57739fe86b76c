"""A RehaStim 2 that is not there: the device side of ScienceMode 2 on a pseudo-terminal.

`Emulator` opens a pty pair in raw mode; the host opens `path` as it would /dev/ttyUSB0. It
answers as the device: it sends Init until the host's InitAck comes, then acknowledges
InitChannelListMode, StartChannelListMode (the first start and every update) and
StopChannelListMode, answers a command in the wrong mode or out of the device's ranges with an
error result, and has its own watchdog: while stimulating, when neither an update nor a Watchdog
packet comes within ``watchdog_s`` (the device's is about 1.2 s), it stops stimulating and must be
initialised again. It reads the frames with the codec's `Decoder` (written from the protocol, not
from our encoder), so a framing bug on the host side is a FramingError here, logged, not mirrored.

Every pulse train it would deliver is one CSV row (`LOG_FIELDS`): time_s (Unix time, s), event
("update", or why it stopped: "stop", "watchdog", "error", "closed"), channel (1..8), current_ma,
pulse_width_us, interval_ms (the channel's period: main interval x (factor + 1) on the
low-frequency channels). A stop writes one zero row per channel.

Faults (`Fault`, counted over StartChannelListMode packets, the first is 1): ``error@N`` answers
the Nth with a StimulationError (electrode error) and stops; ``late@MS`` delays every answer by MS
ms; ``garble@N`` sends the Nth answer with a wrong checksum; ``close@N`` closes the port on the
Nth (the host sees the port vanish).
"""

from __future__ import annotations

import csv
import os
import select
import termios
import time
import tty
from dataclasses import dataclass

from fesloop.nodes import sciencemode2 as sm2
from fesloop.nodes.sciencemode2 import Command, FramingError

__all__ = ["Emulator", "Fault", "parse_fault", "LOG_FIELDS", "FAULT_KINDS"]

LOG_FIELDS = ("time_s", "event", "channel", "current_ma", "pulse_width_us", "interval_ms")
FAULT_KINDS = ("error", "late", "garble", "close")
INIT_EVERY_S = 0.2
"""How often the device repeats its Init packet until the host acknowledges it (s)."""
PARAMETER_ERROR, WRONG_MODE = -2, -3
ELECTRODE_ERROR = -2


@dataclass(frozen=True)
class Fault:
    kind: str
    value: int


def parse_fault(text: str) -> Fault:
    """``KIND@N`` (see the module docstring) -> Fault; ValueError naming what was expected."""
    kind, _, value = text.partition("@")
    if kind not in FAULT_KINDS or not value.isdigit() or int(value) < 1:
        raise ValueError(f"fault {text!r}: expected one of {', '.join(k + '@N' for k in FAULT_KINDS)} with N >= 1")
    return Fault(kind, int(value))


class Emulator:
    """The device. `serve()` runs until `close()` (or a ``close@N`` fault)."""

    def __init__(self, log_path: str | os.PathLike | None = None, faults: tuple[Fault, ...] = (),
                 watchdog_s: float = 1.2):
        self.watchdog_s = float(watchdog_s)
        self.faults = {f.kind: f.value for f in faults}
        self._master, self._slave = os.openpty()
        for fd in (self._master, self._slave):
            tty.setraw(fd, termios.TCSANOW)
        self.path = os.ttyname(self._slave)
        self._decoder = sm2.Decoder()
        self._log_file = open(log_path, "w", newline="") if log_path else None
        self._log = csv.writer(self._log_file) if self._log_file else None
        if self._log:
            self._log.writerow(LOG_FIELDS)
            self._log_file.flush()
        self._outbox: list[tuple[float, bytes]] = []
        self.mode = "start"            # start -> ready (InitAck) -> initialised -> stimulating
        self.channels: list[int] = []
        self.interval_ms = 0.0
        self._low = (0, 0)             # (factor, mask)
        self.pulses: list[tuple[int, int, int]] = []   # (mode, pulse_width_us, current_ma) per channel
        self.updates = 0
        self.framing_errors = 0
        self._number = 0
        self._last_feed = 0.0
        self._last_init = 0.0
        self._closed = False

    # -- the loop ----------------------------------------------------------------------------
    def serve(self) -> None:
        while not self._closed:
            now = time.monotonic()
            if self.mode == "start" and now - self._last_init >= INIT_EVERY_S:
                self._last_init = now
                self._send_now(sm2.encode(self._next_number(), Command.Init, [0]))
            if self.mode == "stimulating" and now - self._last_feed > self.watchdog_s:
                self._stop("watchdog", "ready")
            self._flush_due(now)
            timeout = min([0.01] + [max(due - now, 0.0) for due, _ in self._outbox])
            try:
                readable, _, _ = select.select([self._master], [], [], timeout)
            except (OSError, ValueError):
                break
            if not readable:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:        # the host closed its side; the device waits for the next one
                time.sleep(0.01)
                continue
            self._receive(chunk)
        self.close()

    def close(self) -> None:
        if self.mode == "stimulating":
            self._stop("closed", "start")
        if not self._closed:
            self._closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
        if self._log_file and not self._log_file.closed:
            self._log_file.close()

    # -- packets -----------------------------------------------------------------------------
    def _receive(self, chunk: bytes) -> None:
        while True:
            try:
                packets = self._decoder.feed(chunk)
            except FramingError:
                self.framing_errors += 1
                chunk = b""
                continue
            break
        for packet in packets:
            self._handle(packet)
            if self._closed:
                return

    def _handle(self, packet: sm2.Packet) -> None:
        command, data = packet.command, packet.data
        if command == Command.InitAck:
            if self.mode == "start":
                self.mode = "ready"
        elif self.mode == "start":
            return                      # the device speaks only after the handshake
        elif command == Command.Watchdog:
            self._last_feed = time.monotonic()
        elif command == Command.InitChannelListMode:
            self._answer(Command.InitChannelListModeAck, self._init(data))
        elif command == Command.StartChannelListMode:
            self.updates += 1
            if self.faults.get("close") == self.updates:
                self._stop("closed", "start")
                self._closed = True
                for fd in (self._master, self._slave):
                    os.close(fd)
                return
            if self.faults.get("error") == self.updates:
                if self.mode == "stimulating":
                    self._stop("error", "ready")
                self._answer(Command.StimulationError, ELECTRODE_ERROR)
                return
            self._answer(Command.StartChannelListModeAck, self._start(data),
                         garble=self.faults.get("garble") == self.updates)
        elif command == Command.StopChannelListMode:
            if self.mode == "stimulating":
                self._stop("stop", "ready")
            elif self.mode == "initialised":
                self.mode = "ready"
            self._answer(Command.StopChannelListModeAck, 0)
        else:
            self._answer(Command.UnknownCommand, None)

    def _init(self, data: bytes) -> int:
        if self.mode not in ("ready", "initialised"):
            return WRONG_MODE
        if len(data) != 7:
            return PARAMETER_ERROR
        factor, mask, low_mask, _inter_pulse, msb, lsb, _group = data
        code = (msb << 8) | lsb
        if not (0 <= factor <= 7 and mask and low_mask & ~mask == 0 and 14 <= code <= 2048):
            return PARAMETER_ERROR
        self.channels = [c for c in range(1, 9) if mask & (1 << (c - 1))]
        self.interval_ms = sm2.interval_ms(code)
        self._low = (factor, low_mask)
        self.pulses = []
        self.mode = "initialised"
        return 0

    def _start(self, data: bytes) -> int:
        if self.mode not in ("initialised", "stimulating"):
            return WRONG_MODE
        if len(data) != 4 * len(self.channels):
            return PARAMETER_ERROR
        pulses = []
        for i in range(0, len(data), 4):
            mode, width, current = data[i], data[i + 1] << 8 | data[i + 2], data[i + 3]
            if mode > 2 or width > 500 or current > 130:
                return PARAMETER_ERROR
            pulses.append((mode, max(width, 20) if width else 0, current))
        self.pulses = pulses
        self.mode = "stimulating"
        self._last_feed = time.monotonic()
        self._log_rows("update", [(c, p[2], p[1]) for c, p in zip(self.channels, pulses)])
        return 0

    def _stop(self, event: str, mode: str) -> None:
        self._log_rows(event, [(c, 0, 0) for c in self.channels])
        self.pulses = []
        self.mode = mode

    def _log_rows(self, event: str, rows) -> None:
        if not self._log:
            return
        now = time.time()
        factor, low_mask = self._low
        for channel, current, width in rows:
            period = self.interval_ms * (factor + 1 if low_mask & (1 << (channel - 1)) else 1)
            self._log.writerow((f"{now:.6f}", event, channel, current, width, f"{period:g}"))
        self._log_file.flush()

    # -- answers -----------------------------------------------------------------------------
    def _answer(self, command: int, result: int | None, *, garble: bool = False) -> None:
        frame = sm2.encode(self._next_number(), command, [] if result is None else [result & 0xFF])
        if garble:
            frame = frame[:2] + bytes([frame[2] ^ 0x01]) + frame[3:]
        late_s = self.faults.get("late", 0) / 1000.0
        self._outbox.append((time.monotonic() + late_s, frame))

    def _flush_due(self, now: float) -> None:
        while self._outbox and self._outbox[0][0] <= now:
            self._send_now(self._outbox.pop(0)[1])

    def _send_now(self, frame: bytes) -> None:
        try:
            os.write(self._master, frame)
        except OSError:
            pass

    def _next_number(self) -> int:
        self._number = sm2.next_number(self._number)
        return self._number
