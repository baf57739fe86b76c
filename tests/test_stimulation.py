"""The stimulator's safety core: whatever arrives, what leaves is within the limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesloop.errors import UserError
from fesloop.nodes.stimulation import (CHANNELS, ChannelConfig, ChannelStimulation, CoreOutput, StimulatorConfig,
                                       StimulatorCore, parse_stimulator_config)

VALID = [0.2, 0.0, 0.5, 1.0]


def is_zero(out: CoreOutput) -> bool:
    return all(c == ChannelStimulation() for c in out.channels)


def armed(config=None) -> StimulatorCore:
    core = StimulatorCore(config)
    assert core.state == "idle"
    assert core.arm() and core.state == "armed"
    return core


def ramp_up(core, levels, now=0.0, period=0.01, ticks=30):
    """Apply `levels` for `ticks` ticks (enough to pass the rise limit); returns the last time."""
    for k in range(ticks):
        core.apply(levels, now + k * period)
        core.tick(now + k * period)
    return now + (ticks - 1) * period


# --- fuzzing: the invariant ---------------------------------------------------------------------
finite_levels = st.floats(0.0, 1.0)
any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e308, -1e308, 1.0 + 1e-12,
                                                                                        -0.0, -1e-300, 5e-324]))
junk_item = st.one_of(any_float, st.integers(-10, 10), st.none(), st.text(max_size=3), st.booleans(),
                      st.lists(st.floats(0, 1), max_size=2))
activation = st.one_of(
    st.lists(finite_levels, min_size=4, max_size=4),                       # valid
    st.lists(finite_levels, min_size=4, max_size=4).map(tuple),
    st.lists(finite_levels, min_size=4, max_size=4).map(np.array),
    st.lists(any_float, min_size=4, max_size=4),                           # NaN, inf, huge, just outside
    st.lists(junk_item, min_size=0, max_size=6),                           # wrong length and types
    st.lists(any_float, min_size=0, max_size=8).map(np.array),
    st.just(np.zeros((2, 2))), st.just(np.array(["0.1"] * 4)), st.none(), st.text(max_size=4),
    st.just({"hip_flexor": 0.1}), st.floats(), st.just(iter([0.1, 0.1, 0.1, 0.1])),
)
timestep = st.one_of(st.floats(0.0, 0.3), st.floats(-0.05, 0.0), st.just(math.nan), st.just(math.inf))
operation = st.one_of(
    st.tuples(st.just("apply"), activation, timestep),
    st.tuples(st.just("tick"), st.none(), timestep),
    st.tuples(st.sampled_from(["arm", "estop", "reset", "disarm"]), st.none(), st.just(0.0)),
)


@st.composite
def channel_tables(draw):
    max_pw = draw(st.floats(100.0, 1000.0))
    threshold = draw(st.floats(0.0, max_pw * 0.9))
    max_current = draw(st.floats(1.0, 150.0))
    saturation = draw(st.floats(threshold + 1.0, max_pw))
    current = draw(st.floats(0.1, max_current))
    return {
        "max_pulse_width_us": max_pw,
        "threshold_pulse_width_us": threshold,
        "saturation_pulse_width_us": saturation,
        "max_current_ma": max_current,
        "current_ma": current,
        "max_charge_uc": draw(st.floats(min(current * saturation * 1e-3, 150.0), 150.0)),
        "frequency_hz": draw(st.floats(1.0, 100.0)),
        "max_level": draw(st.floats(0.01, 1.0)),
        "max_rise_per_tick": draw(st.floats(0.001, 1.0)),
        "recruitment": draw(st.sampled_from(["linear", "sigmoid"])),
        "sigmoid_slope": draw(st.floats(0.01, 40.0)),
    }


def check_within_limits(out: CoreOutput, before: CoreOutput, config: StimulatorConfig) -> None:
    assert isinstance(out, CoreOutput) and len(out.channels) == 4
    for channel, now, previous in zip(config.channels, out.channels, before.channels):
        values = (now.level, now.pulse_width_us, now.current_ma, now.frequency_hz)
        assert all(isinstance(v, float) and math.isfinite(v) and v >= 0.0 for v in values)
        assert now.level <= channel.max_level
        assert now.pulse_width_us <= channel.max_pulse_width_us
        assert now.current_ma <= channel.max_current_ma
        assert now.current_ma * now.pulse_width_us * 1e-3 <= channel.max_charge_uc * (1 + 1e-12)
        assert now.level - previous.level <= channel.max_rise_per_tick + 1e-12
        if now.level == 0.0:
            assert now.pulse_width_us == now.current_ma == now.frequency_hz == 0.0     # no pulses
        else:
            assert channel.threshold_pulse_width_us <= now.pulse_width_us <= channel.saturation_pulse_width_us
            assert now.current_ma == channel.current_ma and now.frequency_hz == channel.frequency_hz


@settings(max_examples=400, deadline=None)
@given(st.lists(channel_tables(), min_size=4, max_size=4), st.floats(1.0, 500.0),
       st.lists(operation, min_size=1, max_size=60))
def test_whatever_arrives_what_leaves_is_within_limits(channels, watchdog_ms, operations):
    core = armed({"watchdog_ms": watchdog_ms, "channels": dict(zip(CHANNELS, channels))})
    config = core.config
    previous, now, latched = core.output, 0.0, False
    for name, payload, step in operations:
        now = now + step if math.isfinite(step) else step
        rejected_before = core.counters["rejected"]
        if name == "apply":
            out = core.apply(payload, now)
        elif name == "tick":
            out = core.tick(now)
        elif name == "estop":
            out = core.estop("fuzz")
        elif name == "disarm":
            out = core.disarm()
        else:
            getattr(core, name)()
            out = core.output
        check_within_limits(out, previous, config)
        assert out == core.output
        if name == "apply" and core.counters["rejected"] > rejected_before:
            assert out == CoreOutput()              # malformed input: zero, never "hold last"
        latched = (latched or name == "estop") and name != "reset"
        if latched or core.state not in ("armed", "stimulating"):
            assert is_zero(out)                      # stopped, fault, idle: nothing leaves
        if name == "tick" and not math.isfinite(now):
            assert core.state == "fault"             # a broken clock is an internal fault
        now = now if math.isfinite(now) else 0.0     # and time may jump back
        previous = out
    status = core.status()
    assert status.state in ("idle", "armed", "stimulating", "stopped", "fault")
    assert set(status.counters) == {"accepted", "rejected", "blocked", "limited", "watchdog_trips", "estops"}


# --- malformed input --------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [
    [0.1, 0.2, 0.3], [0.1] * 5, [], [math.nan, 0, 0, 0], [0, math.inf, 0, 0], [0, 0, -math.inf, 0],
    [1e300, 0, 0, 0], [1.0000001, 0, 0, 0], [-1e-9, 0, 0, 0], ["0.5", 0, 0, 0], [None, 0, 0, 0],
    [True, 0, 0, 0], [[0.1], 0, 0, 0], np.array([0.1, 0.2, 0.3]), np.array([[0.1, 0.2], [0.3, 0.4]]),
    np.array(["a", "b", "c", "d"]), None, "0000", 0.5, {"hip_flexor": 0.1},
])
def test_malformed_input_is_counted_and_gives_zero_not_hold_last(bad):
    core = armed()
    ramp_up(core, VALID)
    assert core.output.levels.tolist() == VALID
    out = core.apply(bad, 0.5)
    assert out == CoreOutput() and core.output == CoreOutput()
    status = core.status()
    assert status.counters["rejected"] == 1 and "rejected_input" in status.faults
    # the next valid input rises again from zero, within the rise limit
    assert core.apply(VALID, 0.51).levels.tolist() == pytest.approx([0.1, 0.0, 0.1, 0.1])
    assert "rejected_input" not in core.status().faults


def test_a_bad_clock_is_rejected_too():
    core = armed()
    assert core.apply(VALID, math.nan) == CoreOutput()
    assert core.counters["rejected"] == 1


def test_limits_clip_and_count():
    core = armed({"channels": {"knee_extensor": {"max_level": 0.6, "max_rise_per_tick": 0.25}}})
    first = core.apply(VALID, 0.0)
    assert first.limited and first.levels.tolist() == pytest.approx([0.1, 0.0, 0.1, 0.25])
    ramp_up(core, VALID, 0.01)
    last = core.apply(VALID, 1.0)
    assert last.levels.tolist() == pytest.approx([0.2, 0.0, 0.5, 0.6]) and last.limited
    assert core.counters["limited"] >= 2
    # falls are never limited: stopping is always allowed
    assert core.apply([0.0, 0.0, 0.0, 0.0], 1.01).levels.tolist() == [0.0] * 4
    unlimited = armed()
    ramp_up(unlimited, [0.05, 0.0, 0.0, 0.0])
    assert not unlimited.apply([0.05, 0.0, 0.0, 0.0], 1.0).limited


# --- watchdog ---------------------------------------------------------------------------------
@pytest.mark.parametrize("watchdog_ms, period", [(100.0, 0.01), (50.0, 0.004), (30.0, 0.025), (20.0, 0.02)])
def test_watchdog_zeroes_the_output_within_watchdog_plus_one_tick(watchdog_ms, period):
    core = armed({"watchdog_ms": watchdog_ms})
    last_valid = ramp_up(core, VALID, period=period)
    assert core.state == "stimulating" and core.output.levels.tolist() == VALID
    k = 1
    while True:
        now = last_valid + k * period
        out = core.tick(now)
        if out == CoreOutput():
            break
        assert now - last_valid < watchdog_ms * 1e-3       # it never trips early
        assert out.levels.tolist() == VALID                 # until then, the last valid output holds
        k += 1
    assert now - last_valid <= watchdog_ms * 1e-3 + period + 1e-9
    status = core.status()
    assert status.state == "armed" and "watchdog" in status.faults and status.counters["watchdog_trips"] == 1
    assert core.tick(now + period) == CoreOutput() and core.counters["watchdog_trips"] == 1
    # a valid activation resumes, from zero at the rise limit, and clears the fault
    assert core.apply(VALID, now + period).levels.tolist() == pytest.approx([0.1, 0.0, 0.1, 0.1])
    assert core.state == "stimulating" and "watchdog" not in core.status().faults


def test_rejected_inputs_do_not_feed_the_watchdog():
    core = armed({"watchdog_ms": 50.0})
    ramp_up(core, VALID)
    for k in range(1, 10):
        core.apply([math.nan] * 4, 0.29 + k * 0.01)
        core.tick(0.29 + k * 0.01)
    assert "watchdog" in core.status().faults and core.counters["watchdog_trips"] == 1


def test_an_armed_stimulator_that_never_received_anything_does_not_trip():
    core = armed({"watchdog_ms": 10.0})
    for k in range(100):
        assert core.tick(k * 0.01) == CoreOutput()
    assert core.counters["watchdog_trips"] == 0 and core.state == "armed"


# --- estop, lifecycle, faults -----------------------------------------------------------------------
def test_estop_latches_until_reset_and_reset_needs_arm_again():
    core = armed()
    ramp_up(core, VALID)
    assert core.estop("operator pressed the button") == CoreOutput()
    status = core.status()
    assert status.state == "stopped" and status.counters["estops"] == 1
    assert "estop: operator pressed the button" in status.faults
    for k in range(20):
        out = core.apply(VALID, 1.0 + k * 0.01)
        assert is_zero(out) and out.limited                # the latch clipped a valid command
        assert is_zero(core.tick(1.0 + k * 0.01))
    assert core.apply([0.0] * 4, 1.3) == CoreOutput()     # nothing asked, nothing clipped
    assert not core.arm() and core.state == "stopped"
    core.configure({"watchdog_ms": 80.0})                 # a new config does not clear the latch
    assert core.state == "stopped"
    core.reset()
    assert core.state == "idle" and core.status().faults == ()
    assert is_zero(core.apply(VALID, 2.0))                # idle: nothing leaves
    assert core.arm()
    assert core.apply(VALID, 2.01).levels.max() > 0.0
    assert core.status().counters["estops"] == 1          # counters are cumulative


def test_an_internal_exception_faults_to_zero(monkeypatch):
    core = armed()
    ramp_up(core, VALID)

    def broken(levels):
        raise RuntimeError("recruitment table corrupted")

    monkeypatch.setattr(core, "_limit", broken)
    assert core.apply(VALID, 1.0) == CoreOutput()
    status = core.status()
    assert status.state == "fault" and "internal: RuntimeError: recruitment table corrupted" in status.faults
    monkeypatch.undo()
    assert is_zero(core.apply(VALID, 1.01)) and not core.arm()
    assert core.tick(math.inf) == CoreOutput() and core.state == "fault"
    core.reset()
    assert core.arm() and core.apply(VALID, 1.02).levels.max() > 0.0


def test_a_bad_tick_clock_faults():
    core = armed()
    ramp_up(core, VALID)
    assert core.tick(math.nan) == CoreOutput() and core.state == "fault"


def test_disarm_and_status_dict():
    core = armed()
    ramp_up(core, VALID)
    assert core.disarm() == CoreOutput() and core.state == "idle"
    assert core.apply(VALID, 1.0) == CoreOutput(limited=True)
    assert core.status().as_dict() == {"state": "idle", "faults": [],
                                       "counters": {"accepted": 30, "rejected": 0, "blocked": 1, "limited": 10,
                                                    "watchdog_trips": 0, "estops": 0}}


def test_stimulation_as_dict():
    core = armed()
    out = core.apply([0.05, 0.0, 0.0, 0.0], 0.0).as_dict()
    assert set(out) == set(CHANNELS) | {"limited"}
    assert out["hip_flexor"] == {"level": 0.05, "pulse_width_us": pytest.approx(115.0), "current_ma": 60.0,
                                 "frequency_hz": 30.0}
    assert out["hip_extensor"] == {"level": 0.0, "pulse_width_us": 0.0, "current_ma": 0.0, "frequency_hz": 0.0}
    assert out["limited"] is False


# --- calibration --------------------------------------------------------------------------------
@pytest.mark.parametrize("channel", [
    ChannelConfig(),
    ChannelConfig(threshold_pulse_width_us=0.0, saturation_pulse_width_us=250.0),
    ChannelConfig(recruitment="sigmoid"),
    ChannelConfig(recruitment="sigmoid", sigmoid_slope=0.01),
    ChannelConfig(recruitment="sigmoid", sigmoid_slope=40.0, threshold_pulse_width_us=50.0),
])
def test_the_calibration_map_is_monotonic_and_hits_threshold_and_saturation(channel):
    levels = np.linspace(0.0, 1.0, 2001)[1:]
    widths = np.array([channel.pulse_width_us(level) for level in levels])
    assert np.all(np.diff(widths) > 0.0)                                          # strictly increasing
    # level 0+ maps to threshold (within 0.01 us, far below any stimulator's 1 us resolution)
    assert channel.pulse_width_us(1e-12) == pytest.approx(channel.threshold_pulse_width_us, abs=0.01)
    assert channel.pulse_width_us(1.0) == pytest.approx(channel.saturation_pulse_width_us, abs=1e-9)
    assert channel.pulse_width_us(0.0) == 0.0                                     # level 0: no pulses
    # it is the inverse of the recruitment curve
    back = np.array([channel.recruited_level(width) for width in widths])
    np.testing.assert_allclose(back, levels, atol=1e-6)


def test_linear_is_a_ramp_and_sigmoid_is_steepest_in_the_middle():
    linear, sigmoid = ChannelConfig(), ChannelConfig(recruitment="sigmoid", sigmoid_slope=8.0)
    assert linear.pulse_width_us(0.5) == pytest.approx(250.0)
    assert sigmoid.pulse_width_us(0.5) == pytest.approx(250.0)        # symmetric about the middle
    assert sigmoid.pulse_width_us(0.1) > linear.pulse_width_us(0.1)   # few fibres recruited near threshold
    assert sigmoid.pulse_width_us(0.9) < linear.pulse_width_us(0.9)


def test_level_zero_gives_no_pulses():
    core = armed()
    ramp_up(core, VALID)
    out = core.apply([0.0, 0.0, 0.0, 0.0], 1.0)
    for channel in out.channels:
        assert (channel.level, channel.pulse_width_us, channel.current_ma, channel.frequency_hz) == (0, 0, 0, 0)


# --- configuration --------------------------------------------------------------------------------
C = r"^<config>: stimulator\.channels\."


@pytest.mark.parametrize("table, message", [
    ({"channels": {"knee_extensor": {"max_current_ma": 200}}},
     C + r"knee_extensor\.max_current_ma: expected a number in \(0, 150\] \(mA\), got 200$"),
    ({"channels": {"knee_extensor": {"max_current_ma": 0}}}, r"max_current_ma: expected a number in \(0, 150\]"),
    ({"channels": {"hip_flexor": {"current_ma": 120}}},
     C + r"hip_flexor\.current_ma: expected a number in \(0, 100\] \(mA, at most max_current_ma\), got 120\.0$"),
    ({"channels": {"hip_flexor": {"max_current_ma": 50, "current_ma": 60}}}, r"current_ma: .*\(0, 50\]"),
    ({"channels": {"knee_flexor": {"saturation_pulse_width_us": 600}}},
     C + r"knee_flexor\.saturation_pulse_width_us: expected a number in \(100, 500\]"),
    ({"channels": {"knee_flexor": {"saturation_pulse_width_us": 80}}}, r"saturation_pulse_width_us: expected"),
    ({"channels": {"knee_flexor": {"threshold_pulse_width_us": -1}}}, r"threshold_pulse_width_us: expected"),
    ({"channels": {"knee_flexor": {"threshold_pulse_width_us": 500}}},
     C + r"knee_flexor\.threshold_pulse_width_us: expected a number in \[0, 500\) \(us, below max_pulse_width_us\)"),
    ({"channels": {"knee_flexor": {"max_pulse_width_us": math.nan}}}, r"max_pulse_width_us: expected .*got nan$"),
    ({"channels": {"knee_flexor": {"frequency_hz": "30"}}}, r"frequency_hz: expected a number .*got '30'$"),
    ({"channels": {"knee_flexor": {"max_level": 1.5}}}, r"max_level: expected a number in \(0, 1\]"),
    ({"channels": {"knee_flexor": {"max_rise_per_tick": 0}}}, r"max_rise_per_tick: expected a number in \(0, 1\]"),
    ({"channels": {"knee_flexor": {"recruitment": "cubic"}}}, r"recruitment: expected one of 'linear', 'sigmoid'"),
    ({"channels": {"knee_flexor": {"sigmoid_slope": -2}}}, r"sigmoid_slope: expected"),
    ({"channels": {"knee_flexor": {"max_current": 50}}},
     C + r"knee_flexor\.max_current: expected one of threshold_pulse_width_us, .*, got an unknown key "
         r"\(did you mean max_current_ma\?\)$"),
    ({"channels": {"quadriceps": {}}}, C + r"quadriceps: expected one of hip_flexor, .*, got an unknown key$"),
    ({"channels": {"knee_flexor": 3}}, C + r"knee_flexor: expected a table, got 3$"),
    ({"watchdog_ms": 0}, r"^<config>: stimulator\.watchdog_ms: expected a number in \(0, 10000\] \(ms\), got 0$"),
    ({"watchdog_ms": True}, r"^<config>: stimulator\.watchdog_ms: expected"),
    ({"rate": 100}, r"^<config>: stimulator\.rate: expected one of watchdog_ms, channels, backend, port, got an unknown key$"),
    ({"backend": "hardware"}, r"^<config>: stimulator\.backend: expected one of 'rehastim2', 'sim', got 'hardware'$"),
])
def test_bad_stimulator_config_names_the_key(table, message):
    with pytest.raises(UserError, match=message) as error:
        parse_stimulator_config(table)
    assert "\n" not in str(error.value)


def test_a_bad_config_changes_nothing():
    core = armed({"watchdog_ms": 70.0})
    ramp_up(core, VALID)
    with pytest.raises(UserError):
        core.configure({"watchdog_ms": -1})
    assert core.config.watchdog_ms == 70.0 and core.state == "stimulating"
    core.configure({"watchdog_ms": 80.0})
    assert core.state == "idle" and core.output == CoreOutput() and core.config.watchdog_ms == 80.0


def test_defaults_and_the_config_object_round_trip():
    config = parse_stimulator_config({"backend": "sim"})
    assert config == StimulatorConfig() and config.watchdog_ms == 100.0
    channel = config.channels[CHANNELS.index("knee_extensor")]
    assert (channel.threshold_pulse_width_us, channel.saturation_pulse_width_us, channel.current_ma,
            channel.frequency_hz, channel.max_pulse_width_us, channel.max_current_ma, channel.max_level,
            channel.max_rise_per_tick, channel.recruitment) == (100, 400, 60, 30, 500, 100, 1.0, 0.1, "linear")
    custom = parse_stimulator_config({"channels": {"knee_flexor": {"recruitment": "sigmoid", "current_ma": 45}}},
                                     source="session.toml")
    assert StimulatorCore(custom).config == custom
    with pytest.raises(UserError, match=r"^session\.toml: stimulator\.channels\.hip_flexor\.current_ma: expected"):
        parse_stimulator_config({"channels": {"hip_flexor": {"current_ma": -1}}}, source="session.toml")
