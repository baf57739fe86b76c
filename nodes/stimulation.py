"""The stimulator's safety core: the last line of defence between a controller and muscles.

Pure Python + numpy, no bus: the stimulator node hosts a `StimulatorCore`, hands it every
activation it receives and calls `tick` once per tick; it publishes what `apply`/`tick` return on
``leg/stim`` and `status()` on ``leg/stimulator/status``.

One channel per muscle, in ``MUSCLES`` order (hip_flexor, hip_extensor, knee_flexor,
knee_extensor). Units: level in [0, 1] (the normalised evoked activity u of ``docs/MODEL.md``),
pulse width in us, current in mA, frequency in Hz, time in s (``now_s``), watchdog in ms.

Lifecycle (ros2_control style)::

    configure(config) -> "idle"   arm() -> "armed"   apply(levels, now_s) -> "stimulating"
    estop(reason) -> "stopped" (latched zero)        any internal exception -> "fault" (zero)
    reset() -> "idle" (arm() again)                   disarm() -> "idle"

Guarantees, whatever arrives: every delivered level is in [0, max_level] and rises by at most
max_rise_per_tick from the previous delivered output (falls are never limited: stopping is
always allowed); pulse width <= max_pulse_width_us, current <= max_current_ma and the charge
of a pulse, current x pulse width, <= max_charge_uc (a pulse the charge limit shortens is
reported with the level its width recruits); level 0 means
no pulses (pulse width 0, current 0, frequency 0). A malformed activation (wrong length, NaN,
inf, non-number, outside [0, 1]) is counted as rejected and that call delivers ZERO on every
channel (fail safe, never "hold last"). Outside "armed"/"stimulating" the output is zero
(``limited`` is then true if the command asked for something: the state clipped it).
Watchdog: when `tick` sees no valid activation for ``watchdog_ms`` while stimulating, the output
is zero from that tick on, the fault ``watchdog`` is set and the state returns to "armed"; the next
valid activation resumes stimulation, rising from zero at max_rise_per_tick.

Config ([stimulator]; every key optional; declared once by `StimulatorConfig`, `ChannelConfig`)::

    backend = "sim"                      # or "rehastim2" (a Hasomed RehaStim 2, nodes/rehastim2_backend.py)
    port = "emulator"                    # rehastim2: "/dev/ttyUSB0", or "emulator"
    watchdog_ms = 100
    [stimulator.channels.<muscle>]       # one table per muscle, keys and defaults in ChannelConfig
    threshold_pulse_width_us = 100       # level 0+ maps here (motor threshold)
    saturation_pulse_width_us = 400      # level 1 maps here (full recruitment)
    current_ma = 60                      # fixed amplitude: pulse-width modulation
    frequency_hz = 30
    recruitment = "linear"               # or "sigmoid" (with sigmoid_slope)
    sigmoid_slope = 8
    max_pulse_width_us = 500
    max_current_ma = 100
    max_charge_uc = 40                   # charge per pulse, current x pulse width (mA x us / 1000)
    max_level = 1.0
    max_rise_per_tick = 0.1              # level units per delivered output
    device_channel = 1                   # rehastim2: its output 1..8 (default: hip_flexor 1 ... knee_extensor 4)

Recruitment (the level -> pulse width map is its inverse), with x = (pw - threshold) /
(saturation - threshold) in [0, 1]:

- ``linear``: level = x, so pw = threshold + level (saturation - threshold).
- ``sigmoid``: level = (S(s (x - 1/2)) - S(-s/2)) / (S(s/2) - S(-s/2)), S the logistic function
  and s = sigmoid_slope (dimensionless, > 0; small s approaches linear, large s recruits most
  fibres in the middle of the range); the inverse gives pw. Both map level 0+ to threshold and
  1 to saturation and are strictly increasing.

Defaults (surface FES of the thigh muscles; measure each person's threshold and saturation with
a recruitment test before use): commercial surface stimulators for FES cycling and standing
deliver pulse widths up to about 500 us and currents up to 100-130 mA; quadriceps and hamstrings
are stimulated at 20-40 Hz (a fused contraction from about 20 Hz, faster fatigue at higher
rates), with pulse widths of a few hundred us (reviews: Peckham & Knutson, Annu Rev Biomed Eng
7:327-360, 2005; Doucet, Lam & Griffin, Yale J Biol Med 85:201-215, 2012).

The charge per pulse (uC = mA x us / 1000) is what heats the tissue under an electrode and what
a stimulator's instructions for use state beside current, pulse width and frequency (IEC
60601-2-10 asks for the maximum output values in them). Its default, 40 uC, is a judgement, not
a standard's number: the default calibration recruits fully at 60 mA x 400 us = 24 uC, 40 uC
leaves room for a stronger person's calibration (100 mA x 400 us) and is below the 50 uC that
the default current and pulse-width maxima would allow together, so it is the limit that binds
first; the RehaStim 2 itself can give 130 mA x 500 us = 65 uC. Raise it only for a measured
calibration that needs more. A config whose full-recruitment pulse (current_ma x
saturation_pulse_width_us) exceeds it is refused when it is read, as one whose saturation
exceeds max_pulse_width_us is; the core clips to it anyway (defence in depth).
`channel_maxima` gives each channel's effective maximum output, which `fesloop run` prints.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields
from typing import Literal

import numpy as np

from fesloop.leg.layout import MUSCLES
from fesloop.schema import Table, integer, invalid, number, parse

__all__ = ["CHANNELS", "STATES", "RECRUITMENTS", "ZERO", "BLOCKED", "ChannelConfig", "StimulatorConfig",
           "ChannelStimulation", "CoreOutput", "CoreStatus", "StimulatorCore", "parse_stimulator_config",
           "ChannelMaximum", "channel_maxima", "charge_uc"]

CHANNELS = MUSCLES
STATES = ("idle", "armed", "stimulating", "stopped", "fault")
RECRUITMENTS = ("linear", "sigmoid")
_LIMIT_TOLERANCE = 1e-12


def charge_uc(current_ma: float, pulse_width_us: float) -> float:
    """The charge of one pulse, uC: mA x us = nC."""
    return current_ma * pulse_width_us * 1e-3


class ChannelConfig(Table, frozen=True):
    """[stimulator.channels.<muscle>]: calibration (threshold/saturation us, current mA,
    frequency Hz, recruitment) and limits."""

    threshold_pulse_width_us: number(ge=0, le=1000, unit="us", doc="level 0+ maps here (motor threshold); "
                                     "below max_pulse_width_us") = 100.0
    saturation_pulse_width_us: number(gt=0, le=1000, unit="us", doc="level 1 maps here (full recruitment); "
                                      "above threshold_pulse_width_us, at most max_pulse_width_us") = 400.0
    current_ma: number(gt=0, le=150, unit="mA", doc="fixed amplitude (pulse-width modulation); at most "
                       "max_current_ma") = 60.0
    frequency_hz: number(gt=0, le=100, unit="Hz") = 30.0
    recruitment: Literal[RECRUITMENTS] = "linear"
    sigmoid_slope: number(gt=0, le=40, doc="s of the sigmoid recruitment (dimensionless)") = 8.0
    max_pulse_width_us: number(gt=0, le=1000, unit="us") = 500.0
    max_current_ma: number(gt=0, le=150, unit="mA") = 100.0
    max_charge_uc: number(gt=0, le=150, unit="uC", doc="charge per pulse, current x pulse width; at least "
                          "current_ma x saturation_pulse_width_us") = 40.0
    max_level: number(gt=0, le=1) = 1.0
    max_rise_per_tick: number(gt=0, le=1, unit="level per tick") = 0.1
    device_channel: integer(ge=1, le=8, doc="the stimulator's output (rehastim2; default: the muscle's "
                            "place in MUSCLES, 1..4)") | None = None

    def __post_init__(self):
        high = self.max_pulse_width_us
        if not self.threshold_pulse_width_us < high:
            raise invalid("threshold_pulse_width_us", f"a number in [0, {high:g}) (us, below max_pulse_width_us)",
                          self.threshold_pulse_width_us)
        if not self.threshold_pulse_width_us < self.saturation_pulse_width_us <= high:
            raise invalid("saturation_pulse_width_us", f"a number in ({self.threshold_pulse_width_us:g}, {high:g}] "
                          "(us, above threshold_pulse_width_us, at most max_pulse_width_us)",
                          self.saturation_pulse_width_us)
        if self.current_ma > self.max_current_ma:
            raise invalid("current_ma", f"a number in (0, {self.max_current_ma:g}] (mA, at most max_current_ma)",
                          self.current_ma)
        full = charge_uc(self.current_ma, self.saturation_pulse_width_us)
        if full > self.max_charge_uc * (1 + _LIMIT_TOLERANCE):
            raise invalid("max_charge_uc", f"a number in [{full:g}, 150] (uC: the full-recruitment pulse, "
                          f"current_ma {self.current_ma:g} mA x saturation_pulse_width_us "
                          f"{self.saturation_pulse_width_us:g} us, carries {full:g} uC; or lower those)",
                          self.max_charge_uc)

    @property
    def max_charge_width_us(self) -> float:
        """The longest pulse (us) the charge limit allows at this channel's current."""
        return self.max_charge_uc * 1e3 / min(self.current_ma, self.max_current_ma)

    def pulse_width_us(self, level: float) -> float:
        """Pulse width (us) that recruits `level` in (0, 1]; 0 for level <= 0 (no pulses)."""
        if not level > 0.0:
            return 0.0
        level = min(float(level), 1.0)
        if self.recruitment == "sigmoid":
            s = self.sigmoid_slope
            low, span = _logistic(-s / 2.0), _logistic(s / 2.0) - _logistic(-s / 2.0)
            # logit(v) for v = low + level span, with 1 - v = low + (1 - level) span (S(-z) = 1 - S(z))
            x = 0.5 + (math.log(low + level * span) - math.log(low + (1.0 - level) * span)) / s
        else:
            x = level
        x = min(max(x, 0.0), 1.0)
        span = self.saturation_pulse_width_us - self.threshold_pulse_width_us
        return min(self.threshold_pulse_width_us + x * span, self.saturation_pulse_width_us)

    def recruited_level(self, pulse_width_us: float) -> float:
        """The forward recruitment curve: level (0..1) that `pulse_width_us` evokes."""
        if pulse_width_us <= 0.0:
            return 0.0
        span = self.saturation_pulse_width_us - self.threshold_pulse_width_us
        x = min(max((pulse_width_us - self.threshold_pulse_width_us) / span, 0.0), 1.0)
        if self.recruitment == "sigmoid":
            s = self.sigmoid_slope
            low, high = _logistic(-s / 2.0), _logistic(s / 2.0)
            return (_logistic(s * (x - 0.5)) - low) / (high - low)
        return x


class Channels(Table, frozen=True):
    """[stimulator.channels]: one `ChannelConfig` per muscle; a sequence in MUSCLES order."""

    hip_flexor: ChannelConfig = ChannelConfig()
    hip_extensor: ChannelConfig = ChannelConfig()
    knee_flexor: ChannelConfig = ChannelConfig()
    knee_extensor: ChannelConfig = ChannelConfig()

    def __iter__(self):
        return (getattr(self, muscle) for muscle in CHANNELS)

    def __len__(self) -> int:
        return len(CHANNELS)

    def __getitem__(self, index: int) -> ChannelConfig:
        return getattr(self, CHANNELS[index])


class StimulatorConfig(Table, frozen=True):
    """[stimulator]: the four channels, the watchdog (ms) and the backend the node drives."""

    watchdog_ms: number(gt=0, le=10_000, unit="ms") = 100.0
    channels: Channels = Channels()
    backend: Literal["sim", "rehastim2"] = "sim"
    port: str = "emulator"  # rehastim2: the serial device (/dev/ttyUSB0), or "emulator": one started with the node

    def __post_init__(self):
        if self.backend == "rehastim2":   # the device's ranges, before anything opens its port
            from fesloop.nodes.rehastim2_backend import check_device_ranges
            check_device_ranges(self)


@dataclass(frozen=True, slots=True)
class ChannelStimulation:
    """What one channel delivers: level (0..1), pulse_width_us, current_ma, frequency_hz."""

    level: float = 0.0
    pulse_width_us: float = 0.0
    current_ma: float = 0.0
    frequency_hz: float = 0.0


@dataclass(frozen=True, slots=True)
class CoreOutput:
    """The delivered stimulation, per channel in MUSCLES order; `limited` if a limit clipped."""

    channels: tuple[ChannelStimulation, ...] = (ChannelStimulation(),) * 4
    limited: bool = False

    @property
    def levels(self) -> np.ndarray:
        """(4,) delivered levels, MUSCLES order."""
        return np.array([c.level for c in self.channels])

    def as_dict(self) -> dict:
        """{muscle: {level, pulse_width_us, current_ma, frequency_hz}, ..., "limited": bool}."""
        out: dict = {m: {f.name: getattr(c, f.name) for f in fields(c)} for m, c in zip(CHANNELS, self.channels)}
        out["limited"] = self.limited
        return out


_OFF = ChannelStimulation()
ZERO = CoreOutput()
"""No pulses on any channel."""
BLOCKED = CoreOutput(limited=True)
"""No pulses because the state (idle, stopped, fault) blocked a valid, non-zero command."""


@dataclass(frozen=True)
class CoreStatus:
    """state (one of STATES), faults (active ones), counters (cumulative)."""

    state: str
    faults: tuple[str, ...]
    counters: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"state": self.state, "faults": list(self.faults), "counters": dict(self.counters)}


class StimulatorCore:
    """Validated calibration and limits, lifecycle, watchdog and estop; see the module docstring."""

    def __init__(self, config: StimulatorConfig | dict | None = None):
        self.config = StimulatorConfig()
        self._state = "idle"
        self._faults: list[str] = []
        # accepted: acted on; blocked: valid but the state (idle, stopped, fault) let nothing out
        self.counters = {"accepted": 0, "rejected": 0, "blocked": 0, "limited": 0, "watchdog_trips": 0, "estops": 0}
        self._output = ZERO
        self._last_valid_s: float | None = None
        self.configure(config)

    # --- lifecycle ------------------------------------------------------------------------
    @property
    def state(self) -> str:
        return self._state

    @property
    def output(self) -> CoreOutput:
        """The last delivered stimulation."""
        return self._output

    def configure(self, config: StimulatorConfig | dict | None) -> None:
        """Validate and take `config` (a [stimulator] table, a StimulatorConfig, or None = defaults).

        A bad config raises `UserError` and changes nothing. A good one zeroes the output and
        moves to "idle", except that a latched "stopped" or "fault" stays latched until `reset`.
        """
        parsed = StimulatorConfig() if config is None else parse_stimulator_config(config)
        self.config = parsed
        self._channels = tuple(parsed.channels)  # MUSCLES order, for the loop
        self._output = ZERO
        self._last_valid_s = None
        if self._state not in ("stopped", "fault"):
            self._state = "idle"

    def arm(self) -> bool:
        """idle -> armed. True if armed (or already armed/stimulating); False when latched."""
        if self._state == "idle":
            self._state = "armed"
        return self._state in ("armed", "stimulating")

    def disarm(self) -> CoreOutput:
        """armed/stimulating -> idle with zero output (ros2 deactivate)."""
        if self._state in ("armed", "stimulating"):
            self._state = "idle"
        self._output = ZERO
        return ZERO

    def estop(self, reason: str = "") -> CoreOutput:
        """Latch zero output (state "stopped") until `reset`."""
        self._output = ZERO
        self._state = "stopped"
        self.counters["estops"] += 1
        text = f"estop: {reason}" if str(reason) else "estop"
        if text not in self._faults:
            self._faults.append(text)
        return ZERO

    def fault(self, reason: str) -> CoreOutput:
        """Latch zero output (state "fault") with `reason` until `reset`: the device failed."""
        self._output = ZERO
        self._state = "fault"
        self._set_fault(reason)
        return ZERO

    def reset(self) -> None:
        """Clear the latch and the faults: back to "idle" with zero output (arm again)."""
        self._output = ZERO
        self._state = "idle"
        self._faults.clear()
        self._last_valid_s = None

    @property
    def faults(self) -> tuple[str, ...]:
        """The active faults, oldest first."""
        return tuple(self._faults)

    def status(self) -> CoreStatus:
        return CoreStatus(self._state, self.faults, dict(self.counters))

    @property
    def watchdog_due_s(self) -> float | None:
        """When (on `tick`'s clock, s) the watchdog trips if no valid activation comes first;
        None while it cannot trip (not stimulating). Lets a loop sleep until then."""
        if self._state != "stimulating" or self._last_valid_s is None:
            return None
        return self._last_valid_s + self.config.watchdog_ms * 1e-3

    # --- the loop -------------------------------------------------------------------------
    def apply(self, activation_levels, now_s: float) -> CoreOutput:
        """Deliver `activation_levels` (4 levels in [0, 1], MUSCLES order) at time `now_s` (s)."""
        try:
            levels = _valid_levels(activation_levels)
            if levels is None or not _finite_number(now_s):
                self.counters["rejected"] += 1
                self._set_fault("rejected_input")
                self._output = ZERO
                return ZERO
            if self._state not in ("armed", "stimulating"):   # idle, stopped, fault: nothing leaves
                self._output = BLOCKED if any(level > 0.0 for level in levels) else ZERO
                self.counters["limited"] += self._output.limited
                self.counters["blocked"] += 1
                return self._output
            self.counters["accepted"] += 1
            self._clear_fault("rejected_input")
            self._clear_fault("watchdog")
            self._last_valid_s = float(now_s)
            self._state = "stimulating"
            self._output = self._limit(levels)
            if self._output.limited:
                self.counters["limited"] += 1
            return self._output
        except Exception as error:  # noqa: BLE001 - the core must fail to zero, whatever happened
            return self._fail(error)

    def tick(self, now_s: float) -> CoreOutput:
        """Run the watchdog at time `now_s` (s); returns the output to deliver now."""
        try:
            if not _finite_number(now_s):
                raise ValueError(f"tick: now_s must be a finite number, got {now_s!r}")
            if self._state == "stimulating" and self._last_valid_s is not None:
                if float(now_s) - self._last_valid_s >= self.config.watchdog_ms * 1e-3 - 1e-9:
                    self.counters["watchdog_trips"] += 1
                    self._set_fault("watchdog")
                    self._state = "armed"
                    self._output = ZERO
            return self._output
        except Exception as error:  # noqa: BLE001
            return self._fail(error)

    # --- internals ------------------------------------------------------------------------
    def _limit(self, levels: tuple[float, ...]) -> CoreOutput:
        """`levels` (floats, `_valid_levels`) within the channels' limits, rise limit included."""
        limited = False
        out = []
        for channel, asked, before in zip(self._channels, levels, self._output.channels):
            level = max(min(asked, channel.max_level, before.level + channel.max_rise_per_tick), 0.0)
            limited |= level < asked - _LIMIT_TOLERANCE
            if level <= 0.0:
                out.append(_OFF)
                continue
            width = channel.pulse_width_us(level)
            current = min(channel.current_ma, channel.max_current_ma)
            longest = min(channel.max_pulse_width_us, channel.max_charge_width_us)
            limited |= channel.current_ma > channel.max_current_ma + _LIMIT_TOLERANCE
            if width > longest:   # a parsed config never gets here: its full-recruitment pulse is within both
                limited = True
                width = longest
                level = min(level, channel.recruited_level(width))
            out.append(ChannelStimulation(level, width, current, channel.frequency_hz))
        return CoreOutput(tuple(out), limited)

    def _fail(self, error: Exception) -> CoreOutput:
        self._output = ZERO
        self._state = "fault"
        self._set_fault(f"internal: {type(error).__name__}: {error}")
        return ZERO

    def _set_fault(self, text: str) -> None:
        if text not in self._faults:
            self._faults.append(text)

    def _clear_fault(self, text: str) -> None:
        if text in self._faults:
            self._faults.remove(text)


@dataclass(frozen=True, slots=True)
class ChannelMaximum:
    """The most a channel can deliver: current (mA), pulse width (us), charge per pulse (uC),
    frequency (Hz), level; what a stimulator's instructions for use state."""

    muscle: str
    current_ma: float
    pulse_width_us: float
    charge_uc: float
    frequency_hz: float
    level: float

    def line(self) -> str:
        return (f"{self.muscle} {self.current_ma:g} mA, {self.pulse_width_us:g} us, {self.charge_uc:g} uC, "
                f"{self.frequency_hz:g} Hz")


def channel_maxima(config: StimulatorConfig) -> tuple[ChannelMaximum, ...]:
    """Each channel's effective maximum output under `config`, MUSCLES order: the pulse at
    max_level, within every limit (what `StimulatorCore` can deliver at most)."""
    out = []
    for muscle, channel in zip(CHANNELS, config.channels):
        current = min(channel.current_ma, channel.max_current_ma)
        width = min(channel.pulse_width_us(channel.max_level), channel.max_pulse_width_us, channel.max_charge_width_us)
        out.append(ChannelMaximum(muscle, current, width, charge_uc(current, width), channel.frequency_hz,
                                  min(channel.max_level, channel.recruited_level(width))))
    return tuple(out)


def _finite_number(value) -> bool:
    return (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
            and math.isfinite(float(value)))


def _valid_levels(levels) -> tuple[float, ...] | None:
    """The 4 levels as Python floats if every one is a finite real number in [0, 1], else None."""
    # The stimulator node's case, first: a list of 4 floats as decoded (the chained comparison
    # also refuses NaN; infinities are out of range). The general checks below accept exactly
    # these too; skipping them saves ~8 us an activation, and plain floats make _limit cheaper
    # than numpy scalars did.
    if type(levels) is list and len(levels) == 4 and all(type(v) is float and 0.0 <= v <= 1.0 for v in levels):
        return tuple(levels)
    if isinstance(levels, np.ndarray):
        if levels.shape != (4,) or levels.dtype.kind not in "iuf":
            return None
        items = levels.tolist()
    elif isinstance(levels, (list, tuple)):
        items = list(levels)
    else:
        return None
    if len(items) != 4 or not all(_finite_number(v) for v in items):
        return None
    values = tuple(float(v) for v in items)
    if any(not 0.0 <= v <= 1.0 for v in values):
        return None
    return values


def _logistic(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-z))


# --- config ---------------------------------------------------------------------------------
def parse_stimulator_config(table, *, source: str = "<config>") -> StimulatorConfig:
    """A checked `StimulatorConfig` from a [stimulator] table (or a StimulatorConfig, checked
    again); a `UserError` naming `source` and the key otherwise."""
    if isinstance(table, dict) and isinstance(table.get("channels"), dict):
        channels = {}
        for muscle, channel in table["channels"].items():
            if isinstance(channel, dict) and "current_ma" not in channel and _is_number(channel.get("max_current_ma")):
                # the default amplitude never exceeds a lower limit the user set
                channel = {**channel, "current_ma": min(ChannelConfig().current_ma, channel["max_current_ma"])}
            channels[muscle] = channel
        table = {**table, "channels": channels}
    return parse(StimulatorConfig, table, source=source, table="stimulator")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
