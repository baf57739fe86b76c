"""The first look: the shipped demo and realtime configs start from a pose the leg holds and
track with the best shipped controller; the demo says in words what it shows."""

from pathlib import Path

import numpy as np
import pytest

from fesloop.commands.demo import demo_config_path, what_you_see
from fesloop.nodes.config import load_session
from fesloop.nodes.offline import run_offline

SHIPPED = {"demo": demo_config_path(), "realtime": demo_config_path().with_name("realtime.toml")}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_session_tracks_from_its_first_second(name):
    config = load_session(SHIPPED[name])
    assert config.controller["type"] == "pid+feedforward"
    result = run_offline(config)
    knee_error_deg = np.degrees(result.measured[:, 1] - result.reference[:, 1])
    first_second = knee_error_deg[: int(config.rate_hz)]
    # PID alone gave 13.7 deg RMS, and a 24 deg sag in the first second from a flexed start
    assert np.sqrt(np.mean(knee_error_deg ** 2)) < 1.0
    assert np.abs(first_second).max() < 2.0


def test_the_demo_says_what_it_shows():
    config = load_session(SHIPPED["demo"])
    summary = {"rms_deg": {"hip": 0.64, "knee": 0.19}}
    text = what_you_see(config, summary, Path("recordings/x-demo.png"))
    assert "goes from 5 to 50 deg of flexion and back every 5 s" in text
    assert "pid+feedforward" in text and "knee 0.19 deg" in text and "x-demo.png" in text
