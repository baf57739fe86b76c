"""ScienceMode 2 (Hasomed RehaStim 2) framing and commands: a pure codec, no port, no clock.

The host side of the protocol, written here because pysciencemode 1.1.5's RehaStim 2 path cannot
serve a control loop (it waits for acknowledgements by polling without a timeout and feeds the
device watchdog from a thread of its own); pysciencemode stays the byte-for-byte reference in
tests/test_sciencemode2.py.

A packet on the wire::

    0xF0 | 0x81 crc^0x55 | 0x81 len^0x55 | number | command | data ... | 0x0F

- ``crc`` is CRC-8 (polynomial 0x07, initial value 0, no reflection) over the payload as sent
  (number, command and the stuffed data); ``len`` counts those payload bytes. Both are always
  stuffed.
- Stuffing: a byte in `STUFFED` inside the payload is sent as 0x81 followed by the byte XOR 0x55.
  The packet number and command are never in `STUFFED` (`Link.next_number` skips those numbers;
  no command number used here is one except GetStimulationMode, see `encode`).

Channel-list mode (units): main stimulation interval 8..1025 ms in 0.5 ms steps, coded
(ms - 1) / 0.5 over 11 bits; pulse width 0..500 us (the device makes < 20 us into 20 us) in
whole us; current 0..130 mA in whole mA; channel 1..8 as bit (channel - 1) of the electrode mask;
low-frequency factor 0..7 (the channels in the low-frequency mask pulse once every factor+1
periods).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

__all__ = ["Command", "Packet", "FramingError", "Decoder", "STUFFED", "encode", "crc8",
           "init_ack", "watchdog", "stop_channel_list", "get_stimulation_mode", "init_channel_list",
           "start_channel_list", "ChannelPulse", "next_number", "interval_code", "interval_ms", "result_code",
           "ERROR_TEXT", "STIMULATION_ERROR_TEXT", "MAX_CHANNELS", "MAX_CURRENT_MA", "MIN_PULSE_WIDTH_US", "MAX_PULSE_WIDTH_US",
           "MIN_INTERVAL_MS", "MAX_INTERVAL_MS", "MAX_LOW_FREQUENCY_FACTOR"]

START, STOP, STUFFING, STUFF_KEY = 0xF0, 0x0F, 0x81, 0x55
STUFFED = frozenset((0xF0, 0x0F, 0x81, 0x55, 0x0A))
"""Bytes that never travel raw inside a packet (pysciencemode's set)."""

MAX_CHANNELS = 8
MAX_CURRENT_MA = 130
MIN_PULSE_WIDTH_US, MAX_PULSE_WIDTH_US = 20, 500
MIN_INTERVAL_MS, MAX_INTERVAL_MS = 8.0, 1025.0
MAX_LOW_FREQUENCY_FACTOR = 7


class Command(IntEnum):
    """ScienceMode 2 command numbers (the stimulation subset)."""

    Init = 1
    InitAck = 2
    UnknownCommand = 3
    Watchdog = 4
    GetStimulationMode = 10
    GetStimulationModeAck = 11
    InitChannelListMode = 30
    InitChannelListModeAck = 31
    StartChannelListMode = 32
    StartChannelListModeAck = 33
    StopChannelListMode = 34
    StopChannelListModeAck = 35
    StimulationError = 38


ERROR_TEXT = {
    # the result byte of an ack (signed)
    -1: "transfer error", -2: "parameter error", -3: "wrong mode error", -8: "busy error",
}
STIMULATION_ERROR_TEXT = {
    # the StimulationError packet's code (signed)
    -1: "emergency switch activated or not connected", -2: "electrode error", -3: "stimulation module error",
}


class FramingError(ValueError):
    """Bytes that are not a valid ScienceMode 2 packet (the decoder resynchronises after it)."""


@dataclass(frozen=True, slots=True)
class Packet:
    """One decoded packet: number (0..255), command (int, `Command` if known), data (unstuffed)."""

    number: int
    command: int
    data: bytes = b""


@dataclass(frozen=True, slots=True)
class ChannelPulse:
    """What one channel is told per period: mode (0 single, 1 doublet, 2 triplet), pulse_width_us
    (whole us, 0..500), current_ma (whole mA, 0..130)."""

    pulse_width_us: int
    current_ma: int
    mode: int = 0


def crc8(data: bytes) -> int:
    """CRC-8, polynomial 0x07, initial 0, not reflected, no final XOR (crccheck's Crc8)."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def _stuff(data: bytes) -> bytearray:
    out = bytearray()
    for byte in data:
        if byte in STUFFED:
            out += bytes((STUFFING, byte ^ STUFF_KEY))
        else:
            out.append(byte)
    return out


def encode(number: int, command: int, data: bytes | list[int] = b"") -> bytes:
    """The frame of one packet. `number` and `command` must not be in `STUFFED`: pysciencemode
    sends such a header byte XORed without its stuffing byte, which no decoder can tell apart
    from another number, so we refuse rather than send something ambiguous."""
    if not 0 <= number <= 255 or number in STUFFED:
        raise ValueError(f"packet number {number} is not in 0..255 outside {sorted(STUFFED)}")
    if not 0 <= command <= 255 or command in STUFFED:
        raise ValueError(f"command {command} cannot be framed unambiguously")
    payload = bytes((number, command)) + _stuff(bytes(data))
    if len(payload) > 255:
        raise ValueError(f"payload of {len(payload)} bytes (at most 255)")
    return bytes((START, STUFFING, crc8(payload) ^ STUFF_KEY, STUFFING, len(payload) ^ STUFF_KEY)) \
        + payload + bytes((STOP,))


class Decoder:
    """Incremental: `feed(bytes)` returns the complete packets in them, in order.

    Raises `FramingError` for a frame with a bad checksum, length or stuffing (decoding resumes
    at the next start byte after the bad frame's; packets completed before the
    bad frame in the same call are returned by the next `feed`, even `feed(b"")`). Bytes
    between frames are ignored: the device's line may carry noise at power-up."""

    def __init__(self):
        self._buffer = bytearray()
        self._ready: list[Packet] = []

    def feed(self, chunk: bytes) -> list[Packet]:
        self._buffer += chunk
        while True:
            start = self._buffer.find(START)
            if start < 0:
                self._buffer.clear()
                break
            del self._buffer[:start]
            if len(self._buffer) < 5:
                break
            # positional, not by searching the stop byte: the XORed checksum or length may
            # themselves be 0xF0 or 0x0F
            if self._buffer[1] != STUFFING or self._buffer[3] != STUFFING:
                del self._buffer[:1]
                raise FramingError("checksum and length must follow a stuffing byte")
            end = 5 + (self._buffer[4] ^ STUFF_KEY)
            if len(self._buffer) <= end:
                break
            frame = bytes(self._buffer[:end + 1])
            if frame[-1] != STOP:
                del self._buffer[:1]
                raise FramingError(f"no stop byte where the length field {end - 5} puts it")
            del self._buffer[:end + 1]
            self._ready.append(_parse(frame))
        ready, self._ready = self._ready, []
        return ready


def _parse(frame: bytes) -> Packet:
    """One frame from START to STOP inclusive -> Packet, or FramingError."""
    if len(frame) < 8:
        raise FramingError(f"frame of {len(frame)} bytes (at least 8)")
    if frame[1] != STUFFING or frame[3] != STUFFING:
        raise FramingError("checksum and length must follow a stuffing byte")
    checksum, payload = frame[2] ^ STUFF_KEY, frame[5:-1]
    if crc8(payload) != checksum:
        raise FramingError(f"checksum 0x{checksum:02x}, payload gives 0x{crc8(payload):02x}")
    number, command = payload[0], payload[1]
    if STUFFING in (number, command):
        raise FramingError("a stuffing byte in the packet header")
    data = bytearray()
    raw = iter(payload[2:])
    for byte in raw:
        if byte == STUFFING:
            escaped = next(raw, None)
            if escaped is None or escaped ^ STUFF_KEY not in STUFFED:
                raise FramingError("stuffing byte not followed by a stuffed byte")
            data.append(escaped ^ STUFF_KEY)
        else:  # a raw 0x55 or 0x0A is no framing byte: tolerated from a device
            data.append(byte)
    try:
        command = Command(command)
    except ValueError:
        pass
    return Packet(number, command, bytes(data))


def next_number(previous: int) -> int:
    """The packet number after `previous`, skipping those `encode` refuses (0..255)."""
    number = (previous + 1) % 256
    while number in STUFFED:
        number = (number + 1) % 256
    return number


def interval_code(interval_ms: float) -> int:
    """Main stimulation interval (ms, 8..1025 in 0.5 ms steps) -> its 11-bit code."""
    code = (interval_ms - 1.0) / 0.5
    if not (MIN_INTERVAL_MS <= interval_ms <= MAX_INTERVAL_MS and code == int(code)):
        raise ValueError(f"stimulation interval {interval_ms} ms is not in 8..1025 ms in 0.5 ms steps")
    return int(code)


def interval_ms(code: int) -> float:
    """The inverse of `interval_code` (ms)."""
    return 1.0 + 0.5 * code


def result_code(byte: int) -> int:
    """An ack's result byte as the signed number the protocol means (0 ok, < 0 an error)."""
    return byte - 256 if byte > 127 else byte


def init_ack(number: int, result: int = 0) -> bytes:
    """The host's answer to the device's Init packet: same packet number, result 0."""
    return encode(number, Command.InitAck, [result & 0xFF])


def watchdog(number: int) -> bytes:
    return encode(number, Command.Watchdog)


def stop_channel_list(number: int) -> bytes:
    return encode(number, Command.StopChannelListMode)


def get_stimulation_mode(number: int) -> bytes:
    """GetStimulationMode is command 10 (0x0A, in `STUFFED`): not framable unambiguously (raises)."""
    return encode(number, Command.GetStimulationMode)


def init_channel_list(number: int, channels: list[int], interval_ms: float, *, low_frequency_factor: int = 0,
                      low_frequency_channels: list[int] = (), inter_pulse_interval_ms: float = 2.0) -> bytes:
    """InitChannelListMode: `channels` 1..8 (the electrode mask), one main interval (ms) for all,
    the low-frequency factor 0..7 and the channels it applies to, the doublet/triplet inter-pulse
    interval (1.5..129 ms in 0.5 ms steps)."""
    if not 0 <= low_frequency_factor <= MAX_LOW_FREQUENCY_FACTOR:
        raise ValueError(f"low-frequency factor {low_frequency_factor} is not in 0..7")
    inter_pulse = (inter_pulse_interval_ms - 1.5) * 2
    if not (0 <= inter_pulse <= 255 and inter_pulse == int(inter_pulse)):
        raise ValueError(f"inter-pulse interval {inter_pulse_interval_ms} ms is not in 1.5..129 ms in 0.5 ms steps")
    code = interval_code(interval_ms)
    return encode(number, Command.InitChannelListMode,
                  [low_frequency_factor, _mask(channels), _mask(low_frequency_channels), int(inter_pulse),
                   code >> 8, code & 0xFF, 0])


def start_channel_list(number: int, pulses: list[ChannelPulse]) -> bytes:
    """StartChannelListMode (the first start and every update): one entry per initialised
    channel, in channel order."""
    data = []
    for pulse in pulses:
        if not (isinstance(pulse.pulse_width_us, int) and 0 <= pulse.pulse_width_us <= MAX_PULSE_WIDTH_US):
            raise ValueError(f"pulse width {pulse.pulse_width_us!r} is not a whole number of us in 0..500")
        if not (isinstance(pulse.current_ma, int) and 0 <= pulse.current_ma <= MAX_CURRENT_MA):
            raise ValueError(f"current {pulse.current_ma!r} is not a whole number of mA in 0..130")
        if pulse.mode not in (0, 1, 2):
            raise ValueError(f"mode {pulse.mode!r} is not 0 (single), 1 (doublet) or 2 (triplet)")
        data += [pulse.mode, pulse.pulse_width_us >> 8, pulse.pulse_width_us & 0xFF, pulse.current_ma]
    return encode(number, Command.StartChannelListMode, data)


def _mask(channels) -> int:
    mask = 0
    for channel in channels:
        if not 1 <= channel <= MAX_CHANNELS:
            raise ValueError(f"device channel {channel} is not in 1..8")
        mask |= 1 << (channel - 1)
    return mask
