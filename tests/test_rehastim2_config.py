"""A [stimulator] table for a RehaStim 2 asks only what the device can give: checked when the
config is parsed, exit 2 naming the key, before anything opens the port."""

import pytest

from conftest import cli
from session_configs import write_config

from fesloop.nodes.rehastim2_backend import device_plan
from fesloop.nodes.stimulation import parse_stimulator_config

BAD = [
    ('port = "/dev/nonexistent-rehastim"\n[stimulator.channels.knee_flexor]\ndevice_channel = 9',
     "stimulator.channels.knee_flexor.device_channel: expected a whole number in [1, 8], got 9"),
    ('port = "/dev/nonexistent-rehastim"\n[stimulator.channels.hip_flexor]\ncurrent_ma = 140\nmax_current_ma = 140\nmax_charge_uc = 60',
     "stimulator.channels.hip_flexor.max_current_ma: expected a number in (0, 130] (mA, the RehaStim 2's range), "
     "got 140.0"),
    ('port = "/dev/nonexistent-rehastim"\n[stimulator.channels.knee_extensor]\nsaturation_pulse_width_us = 600\n'
     'max_pulse_width_us = 600',
     "stimulator.channels.knee_extensor.max_pulse_width_us: expected a number in (20, 500] (us, the RehaStim 2's "
     "range), got 600.0"),
    ('port = "/dev/nonexistent-rehastim"\n[stimulator.channels.hip_extensor]\nfrequency_hz = 25',
     "stimulator.channels.hip_extensor.frequency_hz: expected 30 Hz (one stimulation interval for all channels) "
     "or 30/k Hz for one k in 2..8 (the low-frequency factor), got 25.0"),
    ('port = "/dev/nonexistent-rehastim"\n[stimulator.channels.hip_extensor]\ndevice_channel = 1',
     "stimulator.channels.hip_extensor.device_channel: expected a device channel 1..8 not used by hip_flexor, got 1"),
]


@pytest.mark.parametrize("table, message", BAD)
def test_bad_rehastim2_config_is_exit_2_naming_the_key(tmp_path, table, message):
    config = write_config(tmp_path, backend="rehastim2", stimulator=table, duration_s=1.0)
    done = cli("node", "stimulator", "--config", config)  # in this process: refused before anything opens
    assert done.returncode == 2
    assert done.stderr.strip() == f"fesloop node: error: {config}: {message}"


def test_a_low_frequency_channel_and_the_interval_steps():
    config = parse_stimulator_config({"backend": "rehastim2", "channels": {
        "hip_flexor": {"frequency_hz": 40, "device_channel": 5}, "hip_extensor": {"frequency_hz": 20},
        "knee_flexor": {"frequency_hz": 40}, "knee_extensor": {"frequency_hz": 20, "device_channel": 8}}})
    assert device_plan(config) == (25.0, 1, [5, 2, 3, 8], [2, 8])
    config = parse_stimulator_config({"backend": "rehastim2"})   # 30 Hz: 33.33 ms -> 33.5 ms, its 0.5 ms steps
    assert device_plan(config) == (33.5, 0, [1, 2, 3, 4], [])
