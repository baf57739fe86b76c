"""The host side of a RehaStim 2 on a serial port: ScienceMode 2 frames (`sciencemode2`) over a
tty opened with termios (460800 baud, 8 data bits, even parity, 1 stop bit, raw).

No thread and no unbounded wait: `open` and `stop` wait for their answers at most their timeouts,
and the loop drives the rest by calling `send_update` and `poll` (which never blocks). At most one
command is in flight: an update asked for while the previous one is unanswered replaces the
waiting one (the newest wins; nothing stale is queued); `send_update` and `poll` say whether they
wrote an update, so that the caller knows what the device was told. `poll` matches each answer to
the command in flight and keeps its latency (command written -> answer read, s). The device's
watchdog is fed by `keep_alive`, which the loop calls: a frozen loop feeds nothing and the device
stops itself.

`DeviceError` is every way the device says no or goes away: an error answer, no answer within
`answer_timeout_s`, a FramingError, the port closing (EIO, EOF). Its message is for a person.
"""

from __future__ import annotations

import os
import select
import termios
import time
import tty

from fesloop.nodes import sciencemode2 as sm2
from fesloop.nodes.sciencemode2 import ChannelPulse, Command, FramingError

__all__ = ["Rehastim2Link", "DeviceError", "BAUD_RATE"]

BAUD_RATE = 460800
ACK_OF = {Command.InitChannelListMode: Command.InitChannelListModeAck,
          Command.StartChannelListMode: Command.StartChannelListModeAck,
          Command.StopChannelListMode: Command.StopChannelListModeAck}


class DeviceError(RuntimeError):
    """The stimulator refused, did not answer, or went away (message for a person)."""


class Rehastim2Link:
    """One RehaStim 2 on `port` (a device path). Times in s."""

    def __init__(self, port: str, *, answer_timeout_s: float = 0.25, keep_alive_s: float = 0.5):
        self.port = port
        self.answer_timeout_s = answer_timeout_s
        self.keep_alive_s = keep_alive_s
        self.latencies_s: list[float] = []
        self._fd: int | None = None
        self._decoder = sm2.Decoder()
        self._number = 0
        self._in_flight: tuple[int, float] | None = None   # (command, sent at, monotonic s)
        self._waiting: list[ChannelPulse] | None = None   # the newest update not yet sent
        self._stale: list[int] = []   # answers to commands given up on (by stop)
        self._last_sent_s = 0.0
        self.updates_replaced = 0

    # -- open and close ----------------------------------------------------------------------
    def open(self, timeout_s: float = 3.0) -> None:
        """Open the port and answer the device's Init (it repeats it until answered)."""
        try:
            self._fd = os.open(self.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as error:
            raise DeviceError(f"cannot open {self.port}: {error.strerror}") from None
        tty.setraw(self._fd, termios.TCSANOW)
        attributes = termios.tcgetattr(self._fd)
        speed = getattr(termios, f"B{BAUD_RATE}", None)
        if speed is not None:
            attributes[4] = attributes[5] = speed
        attributes[2] |= termios.PARENB                     # even parity, 1 stop bit
        attributes[2] &= ~(termios.PARODD | termios.CSTOPB)
        termios.tcsetattr(self._fd, termios.TCSANOW, attributes)
        termios.tcflush(self._fd, termios.TCIFLUSH)          # Inits from before we were listening
        packet = self._wait_for((Command.Init,), timeout_s, "its Init packet")
        self._write(sm2.init_ack(packet.number))

    def close(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    # -- commands ----------------------------------------------------------------------------
    def init_channels(self, channels: list[int], interval_ms: float, low_frequency_factor: int = 0,
                      low_frequency_channels: list[int] = ()) -> None:
        """InitChannelListMode, waiting for its answer (before the loop starts)."""
        self._send(Command.InitChannelListMode,
                   sm2.init_channel_list(self._next_number(), channels, interval_ms,
                                         low_frequency_factor=low_frequency_factor,
                                         low_frequency_channels=low_frequency_channels))
        self._settle(self.answer_timeout_s)

    def send_update(self, pulses: list[ChannelPulse]) -> bool:
        """Send this update now (True), or if one is in flight, keep it (replacing any older) for
        `poll` (False)."""
        if self._in_flight is not None:
            self.updates_replaced += self._waiting is not None
            self._waiting = pulses
            return False
        self._send(Command.StartChannelListMode, sm2.start_channel_list(self._next_number(), pulses))
        return True

    def keep_alive(self) -> None:
        """A Watchdog packet if nothing went out for keep_alive_s (call it from the loop)."""
        if self._fd is not None and time.monotonic() - self._last_sent_s >= self.keep_alive_s:
            self._write(sm2.watchdog(self._next_number()))

    def stop(self, timeout_s: float = 0.2) -> None:
        """StopChannelListMode, waiting at most timeout_s for its answer (DeviceError if none)."""
        self._waiting = None
        if self._in_flight is not None:   # its answer may still come: not an error, not Stop's answer
            self._stale.append(ACK_OF[self._in_flight[0]])
        self._send(Command.StopChannelListMode, sm2.stop_channel_list(self._next_number()))
        self._settle(timeout_s)

    def poll(self) -> bool:
        """Read what arrived (never blocks): match answers, send the waiting update (True when it
        did), check the answer timeout."""
        for packet in self._read():
            self._answered(packet)
        if self._in_flight is not None and time.monotonic() - self._in_flight[1] > self.answer_timeout_s:
            command = Command(self._in_flight[0]).name
            raise DeviceError(f"no answer to {command} within {self.answer_timeout_s * 1e3:.0f} ms")
        if self._in_flight is None and self._waiting is not None:
            pulses, self._waiting = self._waiting, None
            self._send(Command.StartChannelListMode, sm2.start_channel_list(self._next_number(), pulses))
            return True
        return False

    @property
    def busy(self) -> bool:
        return self._in_flight is not None

    # -- internals ---------------------------------------------------------------------------
    def _send(self, command: int, frame: bytes) -> None:
        self._write(frame)
        self._in_flight = (command, time.monotonic())

    def _settle(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self._in_flight is not None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DeviceError(f"no answer to {Command(self._in_flight[0]).name} within {timeout_s * 1e3:.0f} ms")
            select.select([self._fd], [], [], remaining)
            for packet in self._read():
                self._answered(packet)

    def _answered(self, packet: sm2.Packet) -> None:
        if packet.command == Command.StimulationError:
            code = sm2.result_code(packet.data[0]) if packet.data else 0
            raise DeviceError(f"stimulator error: {sm2.STIMULATION_ERROR_TEXT.get(code, f'code {code}')}")
        if packet.command in (Command.Init, Command.GetStimulationModeAck):
            return   # a repeated Init after our InitAck crossed it
        if packet.command == Command.UnknownCommand:
            raise DeviceError("the stimulator did not know a command we sent")
        if packet.command in self._stale:
            self._stale.remove(packet.command)
            return
        if self._in_flight is None or packet.command != ACK_OF.get(self._in_flight[0]):
            raise DeviceError(f"unexpected answer {packet.command!r} from the stimulator")
        command, sent_s = self._in_flight
        self._in_flight = None
        self.latencies_s.append(time.monotonic() - sent_s)
        result = sm2.result_code(packet.data[0]) if packet.data else -1
        if result != 0:
            raise DeviceError(f"stimulator answered {Command(command).name} with "
                              f"{sm2.ERROR_TEXT.get(result, f'error {result}')}")

    def _wait_for(self, commands, timeout_s: float, what: str) -> sm2.Packet:
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            select.select([self._fd], [], [], remaining)
            for packet in self._read():
                if packet.command in commands:
                    return packet
        raise DeviceError(f"no stimulator on {self.port}: {what} did not come within {timeout_s:g} s")

    def _read(self) -> list[sm2.Packet]:
        if self._fd is None:
            raise DeviceError(f"the port {self.port} is closed")
        try:
            chunk = os.read(self._fd, 4096)
        except BlockingIOError:
            return []
        except OSError as error:
            raise DeviceError(f"the port {self.port} went away: {error.strerror}") from None
        if not chunk:
            raise DeviceError(f"the port {self.port} went away")
        try:
            return self._decoder.feed(chunk)
        except FramingError as error:
            raise DeviceError(f"garbled answer from the stimulator: {error}") from None

    def _write(self, frame: bytes) -> None:
        if self._fd is None:
            raise DeviceError(f"the port {self.port} is closed")
        try:
            os.write(self._fd, frame)
        except OSError as error:
            raise DeviceError(f"the port {self.port} went away: {error.strerror}") from None
        self._last_sent_s = time.monotonic()

    def _next_number(self) -> int:
        self._number = sm2.next_number(self._number)
        return self._number
