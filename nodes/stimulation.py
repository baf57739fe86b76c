"""The stimulator's safety core: the last line of defence between a controller and muscles.

Pure Python + numpy, no bus: the stimulator node hosts a `StimulatorCore`, hands it every
activation it receives and calls `tick` once per tick; it publishes what `apply`/`tick` return on
``leg/stim`` and `status()` on ``leg/stimulator/status``.

One channel per muscle, in ``MUSCLES`` order (hip_flexor, hip_extensor, knee_flexor,
knee_extensor). Units: level in [0, 1] (the normalised evoked activity u of ``MODEL.md``),
pulse width in us, current in mA, frequency in Hz, time in s (``now_s``), watchdog in ms.

Lifecycle (ros2_control style)::

    configure(config) -> "idle"   arm() -> "armed"   apply(levels, now_s) -> "stimulating"
    estop(reason) -> "stopped" (latched zero)        any internal exception -> "fault" (zero)
    reset() -> "idle" (arm() again)                   disarm() -> "idle"

Guarantees, whatever arrives: every delivered level is in [0, max_level] and rises by at most
max_rise_per_tick from the previous delivered output (falls are never limited: stopping is
always allowed); pulse width <= max_pulse_width_us and current <= max_current_ma; level 0 means
no pulses (pulse width 0, current 0, frequency 0). A malformed activation (wrong length, NaN,
inf, non-number, outside [0, 1]) is counted as rejected and that call delivers ZERO on every
channel (fail safe, never "hold last"). Outside "armed"/"stimulating" the output is zero
(``limited`` is then true if the command asked for something: the state clipped it).
Watchdog: when `tick` sees no valid activation for ``watchdog_ms`` while stimulating, the output
is zero from that tick on, the fault ``watchdog`` is set and the state returns to "armed"; the next
valid activation resumes stimulation, rising from zero at max_rise_per_tick.

Config ([stimulator]; every key optional)::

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
    max_level = 1.0
    max_rise_per_tick = 0.1              # level units per delivered output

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
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields

import numpy as np

from fesloop.controllers._config import check_keys, subtable
from fesloop.errors import UserError
from fesloop.leg.layout import MUSCLES

__all__ = ["CHANNELS", "STATES", "RECRUITMENTS", "ZERO", "BLOCKED", "ChannelConfig", "StimulatorConfig",
           "ChannelStimulation", "Stimulation", "StimulatorStatus", "StimulatorCore", "parse_stimulator_config"]

CHANNELS = MUSCLES
STATES = ("idle", "armed", "stimulating", "stopped", "fault")
RECRUITMENTS = ("linear", "sigmoid")
_LIMIT_TOLERANCE = 1e-12


@dataclass(frozen=True, slots=True)
class ChannelConfig:
    """Calibration (threshold/saturation us, current mA, frequency Hz, recruitment) and limits."""

    threshold_pulse_width_us: float = 100.0
    saturation_pulse_width_us: float = 400.0
    current_ma: float = 60.0
    frequency_hz: float = 30.0
    recruitment: str = "linear"
    sigmoid_slope: float = 8.0
    max_pulse_width_us: float = 500.0
    max_current_ma: float = 100.0
    max_level: float = 1.0
    max_rise_per_tick: float = 0.1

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


@dataclass(frozen=True, slots=True)
class StimulatorConfig:
    """Four `ChannelConfig` in MUSCLES order and the watchdog (ms)."""

    channels: tuple[ChannelConfig, ...] = (ChannelConfig(),) * 4
    watchdog_ms: float = 100.0


@dataclass(frozen=True, slots=True)
class ChannelStimulation:
    """What one channel delivers: level (0..1), pulse_width_us, current_ma, frequency_hz."""

    level: float = 0.0
    pulse_width_us: float = 0.0
    current_ma: float = 0.0
    frequency_hz: float = 0.0


@dataclass(frozen=True, slots=True)
class Stimulation:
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


ZERO = Stimulation()
"""No pulses on any channel."""
BLOCKED = Stimulation(limited=True)
"""No pulses because the state (idle, stopped, fault) blocked a valid, non-zero command."""


@dataclass(frozen=True)
class StimulatorStatus:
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
        self.counters = {"accepted": 0, "rejected": 0, "limited": 0, "watchdog_trips": 0, "estops": 0}
        self._output = ZERO
        self._last_valid_s: float | None = None
        self.configure(config)

    # --- lifecycle ------------------------------------------------------------------------
    @property
    def state(self) -> str:
        return self._state

    @property
    def output(self) -> Stimulation:
        """The last delivered stimulation."""
        return self._output

    def configure(self, config: StimulatorConfig | dict | None) -> None:
        """Validate and take `config` (a [stimulator] table, a StimulatorConfig, or None = defaults).

        A bad config raises `UserError` and changes nothing. A good one zeroes the output and
        moves to "idle", except that a latched "stopped" or "fault" stays latched until `reset`.
        """
        if config is None:
            parsed = StimulatorConfig()
        elif isinstance(config, StimulatorConfig):
            parsed = parse_stimulator_config(_as_table(config))
        else:
            parsed = parse_stimulator_config(config)
        self.config = parsed
        self._output = ZERO
        self._last_valid_s = None
        if self._state not in ("stopped", "fault"):
            self._state = "idle"

    def arm(self) -> bool:
        """idle -> armed. True if armed (or already armed/stimulating); False when latched."""
        if self._state == "idle":
            self._state = "armed"
        return self._state in ("armed", "stimulating")

    def disarm(self) -> Stimulation:
        """armed/stimulating -> idle with zero output (ros2 deactivate)."""
        if self._state in ("armed", "stimulating"):
            self._state = "idle"
        self._output = ZERO
        return ZERO

    def estop(self, reason: str = "") -> Stimulation:
        """Latch zero output (state "stopped") until `reset`."""
        self._output = ZERO
        self._state = "stopped"
        self.counters["estops"] += 1
        text = f"estop: {reason}" if str(reason) else "estop"
        if text not in self._faults:
            self._faults.append(text)
        return ZERO

    def reset(self) -> None:
        """Clear the latch and the faults: back to "idle" with zero output (arm again)."""
        self._output = ZERO
        self._state = "idle"
        self._faults.clear()
        self._last_valid_s = None

    def status(self) -> StimulatorStatus:
        return StimulatorStatus(self._state, tuple(self._faults), dict(self.counters))

    # --- the loop -------------------------------------------------------------------------
    def apply(self, activation_levels, now_s: float) -> Stimulation:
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

    def tick(self, now_s: float) -> Stimulation:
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
    def _limit(self, levels: tuple[float, ...]) -> Stimulation:
        previous = self._output.channels
        limited = False
        out = []
        for channel, asked, before in zip(self.config.channels, levels, previous):
            level = min(float(asked), channel.max_level, before.level + channel.max_rise_per_tick)
            level = max(level, 0.0)
            limited |= level < asked - _LIMIT_TOLERANCE
            if level <= 0.0:
                out.append(ChannelStimulation())
                continue
            width = channel.pulse_width_us(level)
            limited |= width > channel.max_pulse_width_us + _LIMIT_TOLERANCE
            limited |= channel.current_ma > channel.max_current_ma + _LIMIT_TOLERANCE
            out.append(ChannelStimulation(level, min(width, channel.max_pulse_width_us),
                                          min(channel.current_ma, channel.max_current_ma), channel.frequency_hz))
        return Stimulation(tuple(out), bool(limited))

    def _fail(self, error: Exception) -> Stimulation:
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


def _as_table(config: StimulatorConfig) -> dict:
    if len(config.channels) != len(CHANNELS):
        raise UserError(f"StimulatorConfig: {len(config.channels)} channels, expected {len(CHANNELS)}")
    channels = {m: {f.name: getattr(c, f.name) for f in fields(c)} for m, c in zip(CHANNELS, config.channels)}
    return {"watchdog_ms": config.watchdog_ms, "channels": channels}


# --- config ---------------------------------------------------------------------------------
def parse_stimulator_config(table: dict, *, source: str = "[stimulator]",
                            ignore: tuple[str, ...] = ("backend",)) -> StimulatorConfig:
    """A validated `StimulatorConfig` from a [stimulator] table; `UserError` naming the key.

    Keys in `ignore` belong to the node hosting the core (e.g. ``backend``) and are skipped.
    """
    if not isinstance(table, dict):
        raise UserError(f"{source}: expected a table, got {table!r}")
    check_keys(table, ("watchdog_ms", "channels", *ignore), source)
    watchdog_ms = _number(table, "watchdog_ms", 100.0, source, 0.0, 10_000.0, low_open=True, unit="ms")
    channels_table = table.get("channels", {})
    where = subtable(source, "channels")
    if not isinstance(channels_table, dict):
        raise UserError(f"{source} channels: expected a table of [{where[1:-1]}.<muscle>] tables, "
                        f"got {channels_table!r}")
    for name in channels_table:
        if name not in CHANNELS:
            raise UserError(f"{where} {name}: unknown channel (expected {', '.join(CHANNELS)})")
    channels = tuple(_channel(channels_table.get(m, {}), subtable(where, m)) for m in CHANNELS)
    return StimulatorConfig(channels=channels, watchdog_ms=watchdog_ms)


def _channel(table, source: str) -> ChannelConfig:
    if not isinstance(table, dict):
        raise UserError(f"{source}: expected a table, got {table!r}")
    d = ChannelConfig()
    check_keys(table, tuple(f.name for f in fields(ChannelConfig)), source)
    max_pw = _number(table, "max_pulse_width_us", d.max_pulse_width_us, source, 0.0, 1000.0, low_open=True, unit="us")
    max_current = _number(table, "max_current_ma", d.max_current_ma, source, 0.0, 150.0, low_open=True, unit="mA")
    max_level = _number(table, "max_level", d.max_level, source, 0.0, 1.0, low_open=True)
    max_rise = _number(table, "max_rise_per_tick", d.max_rise_per_tick, source, 0.0, 1.0, low_open=True,
                       unit="level per tick")
    threshold = _number(table, "threshold_pulse_width_us", d.threshold_pulse_width_us, source, 0.0, max_pw,
                        high_open=True, unit="us, below max_pulse_width_us")
    saturation = _number(table, "saturation_pulse_width_us", d.saturation_pulse_width_us, source, threshold, max_pw,
                         low_open=True, unit="us, above threshold_pulse_width_us, at most max_pulse_width_us")
    current = _number(table, "current_ma", min(d.current_ma, max_current), source, 0.0, max_current, low_open=True,
                      unit="mA, at most max_current_ma")
    frequency = _number(table, "frequency_hz", d.frequency_hz, source, 0.0, 100.0, low_open=True, unit="Hz")
    recruitment = table.get("recruitment", d.recruitment)
    if recruitment not in RECRUITMENTS:
        raise UserError(f"{source} recruitment: expected one of {', '.join(map(repr, RECRUITMENTS))}, "
                        f"got {recruitment!r}")
    slope = _number(table, "sigmoid_slope", d.sigmoid_slope, source, 0.0, 40.0, low_open=True)
    return ChannelConfig(threshold, saturation, current, frequency, recruitment, slope, max_pw, max_current,
                         max_level, max_rise)


def _number(table: dict, key: str, default: float, source: str, low: float, high: float, *,
            low_open: bool = False, high_open: bool = False, unit: str = "") -> float:
    value = table.get(key, default)
    rule = (f"a number in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
            + (f" ({unit})" if unit else ""))
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(float(value))
    if ok:
        v = float(value)
        ok = (low < v if low_open else low <= v) and (v < high if high_open else v <= high)
    if not ok:
        raise UserError(f"{source} {key}: expected {rule}, got {value!r}")
    return float(value)
