"""The charge-per-pulse limit beside the current, pulse-width, level and rise limits: refused
when the calibration exceeds it, enforced by the core, by the RehaStim 2 path's quantisation,
and stated as each channel's maximum output."""

from __future__ import annotations

import pytest
from msgspec.structs import replace

from fesloop.errors import UserError
from fesloop.msgs.types import Channel, Stimulation
from fesloop.nodes.rehastim2_backend import Rehastim2Backend
from fesloop.nodes.stimulation import ChannelConfig, StimulatorCore, channel_maxima, parse_stimulator_config

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")


def test_a_calibration_above_the_charge_limit_is_refused_naming_the_key():
    with pytest.raises(UserError, match=r"^s\.toml: stimulator\.channels\.knee_extensor\.max_charge_uc: expected a "
                                        r"number in \[45, 150\] \(uC: the full-recruitment pulse, current_ma 100 mA x "
                                        r"saturation_pulse_width_us 450 us, carries 45 uC; or lower those\), got 40\.0$"):
        parse_stimulator_config({"channels": {"knee_extensor": {"current_ma": 100, "max_current_ma": 120,
                                                                  "saturation_pulse_width_us": 450}}}, source="s.toml")
    config = parse_stimulator_config({"channels": {"knee_extensor": {
        "current_ma": 100, "saturation_pulse_width_us": 450, "max_charge_uc": 45}}})
    assert config.channels[3].max_charge_uc == 45 and ChannelConfig().max_charge_uc == 40  # the default


def test_the_stated_maximum_is_what_the_core_delivers_at_most():
    config = parse_stimulator_config({"channels": {"hip_flexor": {"max_level": 0.5}, "knee_flexor": {
        "current_ma": 80, "max_pulse_width_us": 300, "saturation_pulse_width_us": 300, "max_charge_uc": 30}}})
    core = StimulatorCore(config)
    core.arm()
    for step in range(20):  # up the rise limit, then held at full
        out = core.apply([1.0] * 4, step * 0.01)
    stated = channel_maxima(config)
    assert [m.line() for m in stated] == ["hip_flexor 60 mA, 250 us, 15 uC, 30 Hz", "hip_extensor 60 mA, 400 us, 24 uC, 30 Hz",
                                          "knee_flexor 80 mA, 300 us, 24 uC, 30 Hz", "knee_extensor 60 mA, 400 us, 24 uC, 30 Hz"]
    for delivered, most in zip(out.channels, stated):
        assert (delivered.current_ma, delivered.pulse_width_us, delivered.frequency_hz) == pytest.approx(
            (most.current_ma, most.pulse_width_us, most.frequency_hz))


def test_the_rehastim2_path_never_tells_the_device_more_than_the_limits(tmp_path):
    """Whatever reaches the backend (here: pulses the core would never make), what the device
    is told, rounded to its whole us and mA, is within the channel's current, pulse-width and
    charge limits."""
    config = parse_stimulator_config({"backend": "rehastim2", "port": "emulator", "channels": {
        "hip_flexor": {"current_ma": 40, "max_current_ma": 49.6, "saturation_pulse_width_us": 300,
                       "max_charge_uc": 12.5},
        "knee_extensor": {"current_ma": 30, "max_charge_uc": 12.1}}})
    backend = Rehastim2Backend(config, emulator_log=str(tmp_path / "pulses.csv"))
    asked = Channel(level=1.0, pulse_width_us=500.0, current_ma=49.6, frequency_hz=30.0)
    stimulation = Stimulation(seq=0, stamp_ns=0, tick=1, limited=False, hip_flexor=asked, hip_extensor=asked,
                              knee_flexor=asked, knee_extensor=replace(asked, current_ma=30.4))
    backend.open()
    try:
        backend.configure()
        told = backend.deliver(stimulation)
        for _ in range(50):
            if backend.told is not None:
                break
            backend.keep_alive()
        told = replace(backend.told, tick=1)
    finally:
        backend.stop()
        backend.close()
    for muscle, channel in zip(MUSCLES, config.channels):
        out = getattr(told, muscle)
        assert out.current_ma <= channel.max_current_ma and out.pulse_width_us <= channel.max_pulse_width_us
        assert out.current_ma * out.pulse_width_us * 1e-3 <= channel.max_charge_uc
    assert (told.hip_flexor.current_ma, told.hip_flexor.pulse_width_us) == (49.0, 255.0)  # 12.5 uC / 49 mA
    assert (told.knee_extensor.current_ma, told.knee_extensor.pulse_width_us) == (30.0, 403.0)  # 12.1 uC / 30 mA
    assert (told.hip_extensor.current_ma, told.hip_extensor.pulse_width_us) == (50.0, 500.0)  # 40 uC allows it
