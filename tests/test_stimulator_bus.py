"""The stimulator node over real Zenoh, in its own process: whatever arrives on
``leg/activation``, what leaves it is within limits; the watchdog and the e-stop latch."""

from __future__ import annotations

import json
import math
import queue
import random
import signal
import time
from pathlib import Path

import pytest

from fesloop.msgs.codec import decode
from fesloop.msgs.types import StimulatorStatus, Stimulation
from bus_helpers import activation_payload, open_peer, start_node, stimulator_and_controller, stop_node
from session_configs import write_config

pytestmark = pytest.mark.bus

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")
LIMITS = {"max_level": 0.6, "max_pulse_width_us": 300.0, "max_current_ma": 50.0, "max_rise_per_tick": 0.1}
STIMULATOR = f"""watchdog_ms = 100
[stimulator.channels.knee_extensor]
current_ma = 50.0
saturation_pulse_width_us = 300.0
max_level = {LIMITS['max_level']}
max_pulse_width_us = {LIMITS['max_pulse_width_us']}
max_current_ma = {LIMITS['max_current_ma']}
max_rise_per_tick = {LIMITS['max_rise_per_tick']}
"""


@pytest.fixture
def stimulator_config(tmp_path):
    return write_config(tmp_path, "stim", mode="realtime", recorder=False, stimulator=STIMULATOR)


def stims(samples):
    return [decode(Stimulation, payload) for payload, _ in samples]


def malformed_payloads(rng: random.Random):
    valid = json.loads(activation_payload(0, 0, [0.5] * 4))
    cases = [b"", b"\xff\xfe garbage", b"[1, 2, 3]", b"{\"seq\": 1", b"null"]
    for key, value in [("knee_extensor", 1.5), ("knee_extensor", -0.2), ("hip_flexor", "0.5"),
                       ("hip_flexor", None), ("knee_flexor", True), ("knee_extensor", 1e308), ("tick", -1)]:
        cases.append(json.dumps({**valid, key: value}).encode())
    cases.append(json.dumps(valid).replace('"knee_extensor": 0.5', '"knee_extensor": NaN').encode())
    cases.append(json.dumps(valid).replace('"knee_extensor": 0.5', '"knee_extensor": Infinity').encode())
    missing = dict(valid)
    del missing["knee_flexor"]
    cases.append(json.dumps(missing).encode())
    cases.append(json.dumps({**valid, "extra": 1}).encode())
    cases.append(bytes(rng.getrandbits(8) for _ in range(64)))
    return cases


def test_the_stimulator_runs_without_the_compiled_leg_model(stimulator_config):
    """The safety node loads the least code: no subject file, no numba (half a second of CPU at
    each start, and tens of MB): its running process maps neither numba's nor llvmlite's
    libraries, while it does map Zenoh's."""
    with open_peer() as peer:
        process = start_node("stimulator", stimulator_config, [peer.endpoint])
        try:
            peer.wait_alive("stimulator")
            libraries = {line.split()[-1] for line in Path(f"/proc/{process.pid}/maps").read_text().splitlines()
                         if line.rstrip().endswith(".so") or ".so." in line}
        finally:
            stop_node(process)
    assert any("zenoh" in path for path in libraries), libraries
    assert not [path for path in libraries if "numba" in path or "llvmlite" in path]


def test_whatever_arrives_what_leaves_is_within_limits(stimulator_config):
    rng = random.Random(3)
    with open_peer() as peer:
        process = start_node("stimulator", stimulator_config, [peer.endpoint])
        try:
            peer.wait_alive("stimulator")
            bad = malformed_payloads(rng)
            sent_bad = 0
            for index in range(400):
                if rng.random() < 0.3:
                    peer.put("activation", bad[index % len(bad)])
                    sent_bad += 1
                else:
                    peer.put("activation", activation_payload(index, index, [rng.random() for _ in range(4)]))
                time.sleep(0.004)
            delivered = stims(peer.collect("stim", 2.0))
        finally:
            stop_node(process)
    assert len(delivered) >= 400 - 5  # one answer per message (DROP may lose a few on a busy machine)
    knee = [s.knee_extensor for s in delivered]
    assert max(c.level for c in knee) > 0.3  # it did stimulate: the limits were exercised
    for channel in knee:
        assert channel.level <= LIMITS["max_level"] + 1e-12
        assert channel.pulse_width_us <= LIMITS["max_pulse_width_us"] + 1e-9
        assert channel.current_ma <= LIMITS["max_current_ma"] + 1e-9
    for before, after in zip(knee, knee[1:]):
        assert after.level - before.level <= LIMITS["max_rise_per_tick"] + 1e-12
    for stim in delivered:
        for muscle in MUSCLES:
            channel = getattr(stim, muscle)
            assert 0.0 <= channel.level <= 1.0 and math.isfinite(channel.pulse_width_us)
            if channel.level == 0.0:
                assert channel.pulse_width_us == 0.0 and channel.current_ma == 0.0


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])  # lockstep: activations read straight from Zenoh
def test_malformed_activation_gives_zero_and_estop_latches_until_reset(tmp_path, mode):
    stimulator_config = write_config(tmp_path, "stim", mode=mode, recorder=False, stimulator=STIMULATOR)
    with open_peer() as peer:
        process = start_node("stimulator", stimulator_config, [peer.endpoint])
        try:
            peer.wait_alive("stimulator")
            for tick in range(20):  # ramp up under the rise limit
                peer.put("activation", activation_payload(tick, tick, [0.4] * 4))
                time.sleep(0.005)
            peer.put("activation", b"{not json")
            delivered = stims(peer.collect("stim", 0.5))
            answers = [s for s in delivered if s.tick == 19]  # the malformed one carries the last good tick
            assert answers[0].knee_flexor.level == pytest.approx(0.4)
            assert len(answers) >= 2 and all(getattr(answers[-1], m).level == 0.0 for m in MUSCLES)

            peer.put("estop", json.dumps({"seq": 0, "stamp_ns": time.time_ns(), "reason": "test",
                                          "source": "pytest", "reset": False}).encode())
            time.sleep(0.2)
            peer.drain()
            for tick in range(20, 40):
                peer.put("activation", activation_payload(tick, tick, [0.4] * 4))
                time.sleep(0.005)
            latched = peer.collect("stim", 0.5)
            assert len(latched) >= 15
            assert all(getattr(s, m).level == 0.0 for s in stims(latched) for m in MUSCLES)

            peer.put("estop", json.dumps({"seq": 1, "stamp_ns": time.time_ns(), "reason": "done", "source": "pytest",
                                          "reset": True}).encode())
            time.sleep(0.2)
            peer.drain()
            for tick in range(40, 60):
                peer.put("activation", activation_payload(tick, tick, [0.4] * 4))
                time.sleep(0.005)
            resumed = stims(peer.collect("stim", 0.5))
            assert max(s.knee_flexor.level for s in resumed) == pytest.approx(0.4)
        finally:
            stop_node(process)


def test_killed_controller_means_zero_output_within_the_watchdog(stimulator_config):
    watchdog_s, tick_s = 0.100, 0.010
    with open_peer() as peer, stimulator_and_controller(stimulator_config, peer) as (stimulator, controller):

        def joint_state(tick):
            return json.dumps({"seq": tick, "stamp_ns": time.time_ns(), "tick": tick,
                               "hip": {"angle": 0.0, "velocity": 0.0},
                               "knee": {"angle": 1.2, "velocity": 0.0}}).encode()  # far above the reference

        tick = 0
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # until the loop stimulates
            peer.put("joint_state", joint_state(tick))
            tick += 1
            got = stims(peer.collect("stim", tick_s))
            if any(s.knee_extensor.level > 0.05 for s in got):
                break
        else:
            pytest.fail("the controller never drove the knee extensor")
        peer.drain()
        stop_node(controller, signal.SIGKILL)
        killed = time.monotonic()
        zero_at = None
        faults = set()
        while time.monotonic() - killed < 1.0:
            peer.put("joint_state", joint_state(tick))
            tick += 1
            end = time.monotonic() + tick_s
            while (remaining := end - time.monotonic()) > 0:
                try:
                    topic, payload, when = peer.inbox.get(timeout=remaining)
                except Exception:
                    break
                if topic == "stim" and zero_at is None:
                    stim = decode(Stimulation, payload)
                    if all(getattr(stim, m).level == 0.0 for m in MUSCLES):
                        zero_at = when
                elif topic == "stimulator/status":
                    faults.update(decode(StimulatorStatus, payload).faults)
    assert zero_at is not None, "the output never went to zero"
    # from the kill, not from the last activation: an upper bound, plus delivery on loopback
    assert zero_at - killed <= watchdog_s + tick_s + 0.030
    assert "watchdog" in faults


def test_in_lockstep_the_watchdog_counts_session_time_from_the_joint_states(tmp_path):
    """Lockstep: the watchdog's clock is the session's (tick / rate_hz). While activations come,
    nothing trips however slowly the session runs; when they stop and the plant goes on (one tick
    per stim_timeout_ms, as a lockstep plant does without answers), it trips once the joint states
    have advanced watchdog_ms past the last valid activation, and not before; an activation's
    tick far ahead of the session's does not move the clock."""
    config = write_config(tmp_path, "lockstep-watchdog", mode="lockstep", recorder=False,
                          stimulator="watchdog_ms = 100", plant="stim_timeout_ms = 60")

    def joint_state(tick):
        return json.dumps({"seq": tick, "stamp_ns": time.time_ns(), "tick": tick,
                           "hip": {"angle": 0.0, "velocity": 0.0}, "knee": {"angle": 0.5, "velocity": 0.0}}).encode()

    with open_peer() as peer:
        process = start_node("stimulator", config, [peer.endpoint])
        try:
            peer.wait_alive("stimulator")
            for tick in range(20):  # 10 ticks of session time in 0.5-2 s of wall time: never a trip
                peer.put("joint_state", joint_state(tick))
                peer.put("activation", activation_payload(tick, tick, [0.3] * 4))
                time.sleep(0.1 if tick % 5 == 4 else 0.01)
            answered = stims(peer.collect("stim", 0.3))
            assert answered and answered[-1].tick == 19 and answered[-1].knee_extensor.level > 0.2
            # a last activation from far in the future: believed, it would blind the watchdog
            peer.put("activation", activation_payload(20, 10**9, [0.3] * 4))
            time.sleep(0.05)
            tripped_after = None
            for tick in range(20, 40):  # the controller is gone; the plant goes on
                peer.put("joint_state", joint_state(tick))
                end = time.monotonic() + 0.06
                while (remaining := end - time.monotonic()) > 0:
                    try:
                        topic, payload, _ = peer.inbox.get(timeout=remaining)
                    except queue.Empty:
                        break
                    if topic == "stimulator/status" and "watchdog" in decode(StimulatorStatus, payload).faults:
                        tripped_after = tripped_after or tick
                    if topic == "stim" and tripped_after is not None:
                        assert all(getattr(decode(Stimulation, payload), m).level == 0.0 for m in MUSCLES)
        finally:
            stop_node(process)
    # the last valid activation answered tick 19: 100 ms of session time later is tick 29
    assert tripped_after == 29
