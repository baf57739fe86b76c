"""What the stimulator node drives behind its safety core: a backend.

The interface (every backend; times in s)::

    open()                 reach the device (the port, the handshake)
    configure()            tell it the channels, the stimulation interval, the low-frequency factor
    deliver(stimulation)   one tick's channels (the core's limited output, a msgs.Stimulation);
                           returns the tick's leg/stim: what the device was last told
    keep_alive()           called on every pass of the loop: read answers, feed the device watchdog;
                           returns the leg/stim of an update it sent then (one that waited), or None
    stop()                 the device stops stimulating (bounded wait; never raises)
    close()
    health()               {name: int} for the diagnostics (ack latencies in us, counts)

`SimBackend` delivers what it is given (the simulation's plant reads leg/stim). `Rehastim2Backend`
drives a Hasomed RehaStim 2 through `Rehastim2Link`: whole mA, whole us, one main stimulation
interval in 0.5 ms steps for all channels, the channels at a lower frequency pulsing once every
factor+1 periods. Every `DeviceError` it raises is a reason for a person; the node latches the
core in "fault" with it and stops the device.

What leg/stim carries with a device: the channels (and ``limited``) of the update the device
was last told (written to it: in flight or acknowledged), after its quantisation, never one that
waited and was replaced. The tick's answer carries the tick's number (the plant in lockstep waits
for it) with the newest update written, which is an earlier tick's while the device has not
answered; a waiting update that goes out later (`keep_alive`) is published then, with its own
tick. So every leg/stim is a pulse train the device got, in the order it got them.

`check_device_ranges(config)` is the parse-time check of a rehastim2 [stimulator] table
(`StimulatorConfig.__post_init__` calls it): channels 1..8 and distinct, current <= 130 mA, pulse
widths in 20..500 us, one frequency for all channels or two that one low-frequency factor (1..7)
relates.
"""

from __future__ import annotations

import math
import subprocess
import sys

from msgspec.structs import replace

from fesloop.leg.layout import MUSCLES
from fesloop.nodes import sciencemode2 as sm2
from fesloop.nodes.rehastim2_link import DeviceError, Rehastim2Link
from fesloop.nodes.sciencemode2 import ChannelPulse
from fesloop.schema import invalid

__all__ = ["SimBackend", "Rehastim2Backend", "make_backend", "check_device_ranges", "device_plan", "DeviceError"]

_RELATIVE = 1e-9


class SimBackend:
    """Today's behaviour: what the core delivers is what leg/stim carries."""

    name = "sim"
    stops_for_good = False  # the core re-arms after a watchdog trip or an e-stop reset

    def open(self) -> None: ...
    def configure(self) -> None: ...
    def deliver(self, stimulation):
        return stimulation
    def keep_alive(self):
        return None
    def stop(self) -> None: ...
    def close(self) -> None: ...
    def health(self) -> dict[str, int]:
        return {}


def _channel_of(config, index: int) -> int:
    channel = config.channels[index]
    return channel.device_channel if channel.device_channel is not None else index + 1


def device_plan(config) -> tuple[float, int, list[int], list[int]]:
    """(main interval ms, low-frequency factor, device channels in MUSCLES order, the
    low-frequency ones) of a rehastim2 StimulatorConfig that `check_device_ranges` passed."""
    frequencies = [channel.frequency_hz for channel in config.channels]
    main = max(frequencies)
    interval = min(max(round((1000.0 / main - 1.0) / 0.5) * 0.5 + 1.0, sm2.MIN_INTERVAL_MS), sm2.MAX_INTERVAL_MS)
    factor = 0
    for frequency in frequencies:
        if not math.isclose(frequency, main, rel_tol=_RELATIVE):
            factor = round(main / frequency) - 1
    channels = [_channel_of(config, i) for i in range(len(MUSCLES))]
    low = [c for c, f in zip(channels, frequencies) if not math.isclose(f, main, rel_tol=_RELATIVE)]
    return interval, factor, channels, low


def check_device_ranges(config) -> None:
    """Raise `invalid` naming the key when the RehaStim 2 cannot give what `config` asks."""
    seen: dict[int, str] = {}
    for index, muscle in enumerate(MUSCLES):
        channel, key = config.channels[index], f"channels.{muscle}"
        number = _channel_of(config, index)
        if number in seen:
            raise invalid(f"{key}.device_channel", f"a device channel 1..8 not used by {seen[number]}", number)
        seen[number] = muscle
        if channel.max_current_ma > sm2.MAX_CURRENT_MA:
            raise invalid(f"{key}.max_current_ma", "a number in (0, 130] (mA, the RehaStim 2's range)",
                          channel.max_current_ma)
        if channel.max_pulse_width_us > sm2.MAX_PULSE_WIDTH_US:
            raise invalid(f"{key}.max_pulse_width_us", "a number in (20, 500] (us, the RehaStim 2's range)",
                          channel.max_pulse_width_us)
        if channel.threshold_pulse_width_us < sm2.MIN_PULSE_WIDTH_US:
            raise invalid(f"{key}.threshold_pulse_width_us", "a number in [20, 500) (us: the RehaStim 2 "
                          "gives at least 20 us)", channel.threshold_pulse_width_us)
    frequencies = [channel.frequency_hz for channel in config.channels]
    main = max(frequencies)
    if not 1000.0 / sm2.MAX_INTERVAL_MS <= main <= 1000.0 / sm2.MIN_INTERVAL_MS:
        raise invalid(f"channels.{MUSCLES[frequencies.index(main)]}.frequency_hz",
                      "a number in [0.98, 125] (Hz, the RehaStim 2's stimulation interval 8..1025 ms)", main)
    lower = None
    for muscle, frequency in zip(MUSCLES, frequencies):
        if math.isclose(frequency, main, rel_tol=_RELATIVE):
            continue
        ratio = main / frequency
        if lower is None and round(ratio) in range(2, 9) and math.isclose(ratio, round(ratio), rel_tol=1e-6):
            lower = frequency
        if lower is None or not math.isclose(frequency, lower, rel_tol=_RELATIVE):
            raise invalid(f"channels.{muscle}.frequency_hz", f"{main:g} Hz (one stimulation interval for all "
                          f"channels) or {main:g}/k Hz for one k in 2..8 (the low-frequency factor)", frequency)


class Rehastim2Backend:
    """A RehaStim 2 on `config.port` (or an emulator started here when it is "emulator")."""

    name = "rehastim2"
    stops_for_good = True   # a stopped device is not restarted: a new session is needed

    def __init__(self, config, *, emulator_log: str | None = None):
        self.config = config
        self.interval_ms, self.factor, self.channels, self.low = device_plan(config)
        self._order = sorted(range(len(MUSCLES)), key=lambda i: self.channels[i])   # device channel order
        self._emulator_log = emulator_log
        self.emulator: subprocess.Popen | None = None
        self.link: Rehastim2Link | None = None
        self.stopped = False
        self.told = None      # the leg/stim of the update last written to the device
        self._waiting = None  # the leg/stim of the update the link keeps until the device answers

    def open(self) -> None:
        port = self.config.port
        if port == "emulator":
            command = [sys.executable, "-m", "fesloop.cli", "emulate", "rehastim2"]
            if self._emulator_log:
                command += ["--log", self._emulator_log]
            # its own process group: a SIGSTOP or SIGINT meant for this node does not reach it
            self.emulator = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, start_new_session=True)
            port = self.emulator.stdout.readline().strip()
            if not port:
                raise DeviceError("the RehaStim 2 emulator did not start")
        self.link = Rehastim2Link(port)
        self.link.open()

    def configure(self) -> None:
        self.link.init_channels(sorted(self.channels), self.interval_ms, self.factor, self.low)

    def deliver(self, stimulation):
        """Quantise to what the device takes, send it (newest wins); return what the device was
        last told, with this tick's number."""
        told = {}
        for index, muscle in enumerate(MUSCLES):
            asked = getattr(stimulation, muscle)
            calibration = self.config.channels[index]
            width = int(round(asked.pulse_width_us)) if asked.level > 0 else 0
            current = min(int(round(asked.current_ma)), math.floor(calibration.max_current_ma)) if width else 0
            if width and current > 0:
                # whole us and mA, rounded, never above a limit: the charge limit at the current sent
                longest = min(math.floor(calibration.max_pulse_width_us),
                              math.floor(calibration.max_charge_uc * 1e3 / current + 1e-9))
                width = min(max(width, sm2.MIN_PULSE_WIDTH_US), sm2.MAX_PULSE_WIDTH_US, longest)
                frequency = 1000.0 / self.interval_ms / (self.factor + 1 if self.channels[index] in self.low else 1)
                told[muscle] = replace(asked, level=float(calibration.recruited_level(width)),
                                       pulse_width_us=float(width), current_ma=float(current), frequency_hz=frequency)
            else:
                told[muscle] = replace(asked, level=0.0, pulse_width_us=0.0, current_ma=0.0, frequency_hz=0.0)
        if self.link is None or self.stopped:
            raise DeviceError("the RehaStim 2 is not open")
        asked = replace(stimulation, **told)
        if self.link.send_update([ChannelPulse(int(told[MUSCLES[i]].pulse_width_us),
                                               int(told[MUSCLES[i]].current_ma)) for i in self._order]):
            self.told, self._waiting = asked, None
        else:
            self._waiting = asked
        self._poll()
        return replace(self.told, tick=stimulation.tick)

    def keep_alive(self):
        if self.link is None or self.stopped:
            return None
        sent = self._poll()
        self.link.keep_alive()
        return sent

    def _poll(self):
        """The link's poll; the leg/stim of the waiting update when it went out now, else None."""
        if not self.link.poll():
            return None
        self.told, self._waiting = self._waiting, None
        return self.told

    def stop(self) -> str | None:
        """Stop the device (once); returns why that failed, or None. The port is closed either way."""
        if self.link is None or self.stopped:
            return None
        self.stopped = True
        try:
            self.link.stop()
            return None
        except DeviceError as error:
            return str(error)
        finally:
            self.link.close()

    def close(self) -> None:
        if self.link is not None:
            self.link.close()
        if self.emulator is not None and self.emulator.poll() is None:
            self.emulator.terminate()
            try:
                self.emulator.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.emulator.kill()

    def health(self) -> dict[str, int]:
        """Command -> acknowledgement latencies since the last call (us), and counts."""
        if self.link is None or not self.link.latencies_s:
            return {}
        latencies, self.link.latencies_s = sorted(self.link.latencies_s), []
        return {"ack_latency_p50_us": int(latencies[len(latencies) // 2] * 1e6),
                "ack_latency_p99_us": int(latencies[min(len(latencies) - 1, int(len(latencies) * 0.99))] * 1e6),
                "ack_latency_max_us": int(latencies[-1] * 1e6), "acks": len(latencies),
                "updates_replaced": self.link.updates_replaced}


def make_backend(config, *, emulator_log: str | None = None):
    """The backend a StimulatorConfig names."""
    if config.backend == "rehastim2":
        return Rehastim2Backend(config, emulator_log=emulator_log)
    return SimBackend()
