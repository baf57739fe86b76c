"""Hot swap of the controller in a running session, over real Zenoh."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from fesloop.analysis.recording import read_session
from bus_helpers import read_until_ticking
from session_configs import write_config

pytestmark = pytest.mark.bus

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")


def test_swap_is_bumpless_refusal_keeps_the_old_one_and_both_are_recorded(tmp_path):
    config = write_config(tmp_path, "swap", mode="realtime", duration_s=8.0)
    new = tmp_path / "new.toml"
    new.write_text('[controller]\ntype = "pid"\nco_contraction = 0.1\n[controller.hip]\nkp = 0.1\nki = 2.0\n'
                   'kd = 0.15\n[controller.knee]\nkp = 1.5\nki = 2.0\nkd = 0.3\n', encoding="utf-8")
    bad = tmp_path / "bad.toml"
    bad.write_text('[controller]\ntype = "pid"\n[controller.knee]\nkpp = 1.0\n', encoding="utf-8")
    session = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "run", str(config), "--json",
                                str(tmp_path / "summary.json")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    printed = "".join(read_until_ticking(session))
    match = re.search(r"controller (tcp/[\d.]+:\d+)", printed)
    assert match, f"the launcher did not print the controller's endpoint: {printed}"
    endpoint = match.group(1)
    time.sleep(1.0)  # some ticks of the old controller, to compare the switch with

    def swap(path):
        return subprocess.run([sys.executable, "-m", "fesloop.cli", "swap", str(path), "--connect", endpoint],
                              capture_output=True, text=True, timeout=60)

    refused = swap(bad)
    accepted = swap(new)
    stdout, stderr = session.communicate(timeout=120)
    assert session.returncode == 0, stderr
    assert refused.returncode == 2 and "kpp" in refused.stderr, refused.stderr
    assert accepted.returncode == 0 and "swapped" in accepted.stdout, accepted.stderr

    recording = read_session(json.loads((tmp_path / "summary.json").read_text())["recording"])
    events = [e.data for e in recording.topic("controller/event")]
    assert [e["accepted"] for e in events] == [False, True]
    assert "kpp" in events[0]["reason"]
    activations = [e.data for e in recording.topic("activation")]
    ticks = [a["tick"] for a in activations]
    assert ticks == sorted(ticks)
    levels = np.array([[a[m] for m in MUSCLES] for a in activations])
    switch = events[1]["tick"]
    after = ticks.index(switch) + 1  # the first tick answered by the new controller
    # no bump in what moves the joints, the net activation (flexor - extensor) of each: its step
    # at the switch is no larger than the steps around it. (The new controller's co-contraction
    # floor adds 0.1 to both antagonists at once, which by design changes no net activation.)
    net = np.column_stack([levels[:, 0] - levels[:, 1], levels[:, 2] - levels[:, 3]])
    steps = np.abs(np.diff(net, axis=0)).max(axis=1)
    around = np.concatenate([steps[max(0, after - 30):after - 2], steps[after + 1:after + 30]])
    assert steps[after - 1] <= max(0.02, 3 * around.max()), (steps[after - 1], around.max())
    # and the new controller is really running after the switch (its co-contraction floor)
    assert levels[after + 50:, 1].min() >= 0.1 - 1e-9 and levels[:after - 1, 1].min() < 0.1
