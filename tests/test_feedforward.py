"""Feedforward, PID + feedforward and file references, offline (run_offline = a lockstep session).

The plant is the default subject at 100 Hz, started at rest (no activation) on the reference's
first pose, noise-free; the controllers use the same subject unless a test says otherwise.
Bounds are stated next to each assertion with what was measured when they were written.
"""

from __future__ import annotations

import csv
import math
import textwrap

import numpy as np
import pytest

from fesloop.controllers import (FeedforwardController, JointSample, PIDFeedforwardController, ReferenceSample,
                                 build_controller, load_file_profile)
from fesloop.controllers.feedforward import needed_activation
from fesloop.controllers.reference import attach_trajectory
from fesloop.errors import UserError
from fesloop.leg.equations import accelerations, muscle_torque, passive_torque
from fesloop.leg.parameters import parameter_vector
from fesloop.nodes.config import load_session
from fesloop.nodes.steps import ControllerStep
from fesloop.nodes.offline import run_offline
from session_configs import REPO, SUBJECT

DT = 0.01
SHARED_GAIT = REPO.parent / "shared" / "data" / "normal_gait_right_leg.csv"   # the data file
PID_GAINS = """
co_contraction = 0.1
[controller.hip]
kp = 0.1
ki = 2.0
kd = 0.15
[controller.knee]
kp = 1.5
ki = 2.0
kd = 0.3
"""
KNEE_SINE = """
[reference.hip]
type = "constant"
angle_deg = 0.0
[reference.knee]
type = "sine"
min_deg = 5.0
max_deg = 60.0
frequency_hz = 0.25
"""
BOTH_SINES = """
[reference.hip]
type = "sine"
min_deg = 0.0
max_deg = 20.0
frequency_hz = 0.2
[reference.knee]
type = "sine"
min_deg = 5.0
max_deg = 50.0
frequency_hz = 0.25
"""


def session(directory, controller: str, reference: str, *, initial_hip_deg=0.0, initial_knee_deg=5.0,
            duration_s=12.0, plant_model: str | None = None, name="ff"):
    """A lockstep session config in `directory` (no recorder); returns the loaded SessionConfig."""
    plant = f'model = "{plant_model}"' if plant_model else ""
    text = f"""
name = "{name}"
rate_hz = 100
mode = "lockstep"
duration_s = {duration_s}
model = "{SUBJECT}"

[plant]
initial_hip_deg = {initial_hip_deg}
initial_knee_deg = {initial_knee_deg}
{plant}

[controller]
{textwrap.dedent(controller)}
{textwrap.dedent(reference)}
[stimulator]
backend = "sim"

[recorder]
enabled = false
"""
    path = directory / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return load_session(path)


def tracking(result, after_s: float):
    """(RMS, max) of measured - reference after `after_s`, deg, per joint (hip, knee)."""
    keep = result.time >= after_s
    error = np.degrees(result.measured[keep, :2] - result.reference[keep])
    return np.sqrt(np.mean(error ** 2, axis=0)), np.max(np.abs(error), axis=0)


# --- the inversion itself -------------------------------------------------------------------
def test_the_needed_activation_reproduces_the_reference_acceleration(default_subject):
    """Forward model (Eq. 1, 3-7) with the feedforward's activations gives back the reference's
    accelerations: the signs of Eq. 6 and the antagonist split are right, at random states."""
    p = parameter_vector(default_subject)
    rng = np.random.default_rng(1)
    out = np.zeros(6)
    checked = 0
    for _ in range(300):
        point = np.array([rng.uniform(-0.3, 0.6), rng.uniform(0.05, 1.3), rng.uniform(-1, 1), rng.uniform(-1, 1),
                          rng.uniform(-3, 3), rng.uniform(-3, 3)])
        floor = rng.choice([0.0, 0.05])
        needed_activation(p, point, floor, 10.0, out)     # limit 10: no saturation in this check
        hip, knee, hip_v, knee_v = point[:4]
        tau = []
        for index, muscle in enumerate(default_subject.muscles):
            angle, velocity = (hip, hip_v) if index < 2 else (knee, knee_v)
            tau.append(muscle_torque(out[index], *muscle.torque_angle, *muscle.torque_velocity, angle, velocity))
        ph, pk = default_subject.passive.hip, default_subject.passive.knee
        tau_hp = passive_torque(*ph.stiffness, ph.viscosity, hip, hip_v)
        tau_kp = passive_torque(*pk.stiffness, pk.viscosity, knee, knee_v)
        m_t = tau[0] - tau[1] - tau_hp                       # Eq. 6
        m_s = -tau[2] + tau[3] + tau_kp
        if min(out[:4]) < floor - 1e-12:
            continue
        hip_acc, knee_acc = accelerations(p, hip, knee, hip_v, knee_v, m_t, m_s)
        assert hip_acc == pytest.approx(point[4], abs=1e-9) and knee_acc == pytest.approx(point[5], abs=1e-9)
        assert min(out[0], out[1]) == pytest.approx(floor) and min(out[2], out[3]) == pytest.approx(floor)
        checked += 1
    assert checked > 250


def test_without_a_trajectory_the_static_inverse_holds_a_pose(default_subject):
    """No look-ahead: u = A at the sample. A held reference is then exact at steady state."""
    from fesloop.leg import LegSimulator, initial_state

    ff = FeedforwardController(default_subject, co_contraction=0.1)
    leg = LegSimulator(default_subject, initial_state(default_subject, 0.2, 0.7))
    reference = ReferenceSample(0.2, 0.7)
    for k in range(1250):
        s = leg.state
        levels = ff.update(k * DT, JointSample(s.hip_angle, s.knee_angle, s.hip_velocity, s.knee_velocity),
                           reference, DT)
        leg.advance(levels, DT)
    assert ff.terms()["trajectory"] == 0.0 and ff.terms()["look_ahead_s"] == 0.0
    # measured after 12.5 s: 0.0016 deg hip, 0.0001 deg knee (the start at rest with no activation
    # rings out slowly: 0.3 deg at 2.5 s, 0.04 at 7.5 s)
    assert abs(math.degrees(leg.state.hip_angle - 0.2)) < 0.02
    assert abs(math.degrees(leg.state.knee_angle - 0.7)) < 0.02


def test_non_finite_inputs_give_zeros(default_subject):
    ff = FeedforwardController(default_subject)
    good, reference = JointSample(0.0, 0.3), ReferenceSample(0.0, 0.3)
    assert np.any(ff.update(0.0, good, reference, DT) > 0)
    for state, ref, dt in ((JointSample(math.nan, 0.3), reference, DT), (good, ReferenceSample(0.0, math.inf), DT),
                           (good, reference, 0.0), (good, reference, math.nan), (good, reference, -DT)):
        np.testing.assert_array_equal(ff.update(0.0, state, ref, dt), np.zeros(4))
        assert ff.terms()["active"] == 0.0
    absurd = ff.update(0.0, good, ReferenceSample(0.0, 1e300), DT)       # finite: clipped levels
    assert np.all(np.isfinite(absurd)) and np.all((absurd >= 0) & (absurd <= 1))


# --- tracking on the exact model --------------------------------------------------------------
def test_feedforward_tracks_smooth_references_on_the_exact_model(tmp_path):
    config = session(tmp_path, 'type = "feedforward"\nco_contraction = 0.05', BOTH_SINES)
    result = run_offline(config)
    rms, worst = tracking(result, 6.0)
    # measured after 6 s: max 0.11 deg hip, 0.06 deg knee (RMS 0.04, 0.03); the transient from the
    # leg's start at rest with no activation is 2-3 deg in the first second
    assert worst[0] < 0.3 and worst[1] < 0.3, (rms, worst)
    # each part of the inversion matters: without the look-ahead of the delay, or without the
    # inverse activation dynamics, the same run misses by degrees (measured 1.5 / 3.2, 2.7 / 7.5)
    for option in ("compensate_delay = false", "invert_activation = false"):
        ablated = run_offline(session(tmp_path, f'type = "feedforward"\nco_contraction = 0.05\n{option}', BOTH_SINES,
                                      name="ablated"))
        assert max(tracking(ablated, 6.0)[1]) > 1.0, option


def test_feedforward_without_co_contraction_tracks_the_knee_sine(tmp_path):
    result = run_offline(session(tmp_path, 'type = "feedforward"', KNEE_SINE, duration_s=14.0))
    rms, worst = tracking(result, 8.0)
    assert worst.max() < 0.3, (rms, worst)      # measured: max 0.03 deg after 8 s (0.26 after 4 s)


def test_pid_feedforward_beats_pid_on_the_knee_sine(tmp_path):
    pid = run_offline(session(tmp_path, 'type = "pid"' + PID_GAINS, KNEE_SINE, duration_s=16.0, name="pid"))
    both = run_offline(session(tmp_path, 'type = "pid+feedforward"' + PID_GAINS, KNEE_SINE, duration_s=16.0,
                               name="pidff"))
    pid_rms, pid_max = tracking(pid, 4.0)
    ff_rms, ff_max = tracking(both, 4.0)
    # measured after 4 s: PID knee RMS 10.1 deg (max 14.6), PID+FF 0.01 deg (max 0.05)
    assert pid_rms[1] > 5.0
    assert ff_rms[1] < 0.1 * pid_rms[1] and ff_max[1] < 0.5, (pid_rms, ff_rms, ff_max)
    assert ff_rms[0] < pid_rms[0]


def test_with_model_error_the_pid_corrects_what_the_feedforward_misses(tmp_path):
    """The plant's shank is 15 % heavier, its quadriceps 20 % weaker and its knee viscosity 50 %
    higher than the controller's model."""
    text = SUBJECT.read_text(encoding="utf-8")
    for old, new in (("mass = 4.575", "mass = 5.26"),
                     ("torque_angle = [30.0, 40.0, -20.0]", "torque_angle = [24.0, 32.0, -16.0]"),
                     ("viscosity = 0.3 ", "viscosity = 0.45 ")):
        assert old in text
        text = text.replace(old, new)
    plant = tmp_path / "other_leg.toml"
    plant.write_text(text, encoding="utf-8")
    runs = {kind: tracking(run_offline(session(tmp_path, table, KNEE_SINE, duration_s=16.0, plant_model=str(plant),
                                               name=kind.replace("+", "_"))), 8.0)[0]
            for kind, table in (("pid", 'type = "pid"' + PID_GAINS),
                                ("feedforward", 'type = "feedforward"\nco_contraction = 0.1'),
                                ("pid+feedforward", 'type = "pid+feedforward"' + PID_GAINS))}
    # measured knee RMS after 8 s: PID 10.0, FF 1.6, PID+FF 0.32 deg
    assert runs["pid+feedforward"][1] < 0.5 * runs["feedforward"][1] < 0.5 * runs["pid"][1], runs
    assert runs["pid+feedforward"][0] < runs["feedforward"][0], runs


# --- PID + feedforward: anti-windup sees the total ------------------------------------------------
def test_the_integral_stops_where_feedforward_plus_pid_saturates(default_subject):
    controller = PIDFeedforwardController(default_subject, knee={"kp": 0.2, "ki": 2.0}, co_contraction=0.1)
    limit = controller.limit                                       # 0.9
    reference = ReferenceSample(0.0, 1.0)                          # holding 57 deg needs knee flexor
    blocked = JointSample(0.0, 0.2)                                # the knee is held at 11 deg
    for k in range(600):
        levels = controller.update(k * DT, blocked, reference, DT)
        terms = controller.terms()
        ff_net = min(max(terms["knee_ff"], -limit), limit)
        assert ff_net + terms["knee_i"] <= limit + 1e-12            # bias (= feedforward) + I within the limit
        assert terms["knee_u"] <= limit + 1e-12
    assert terms["knee_ff"] > 0.2 and levels[2] == pytest.approx(1.0)   # saturated: flexor at output_limit
    # the integral stopped where the total hit the limit (measured 0.09 with the feedforward's
    # 0.65), instead of growing for 6 s (ki e t = 9.6) or to the limit as a PID alone would
    assert terms["knee_i"] <= limit - terms["knee_ff"] - terms["knee_p"] + 1e-9
    assert terms["knee_i"] < 0.5 * limit


def test_seed_from_gives_the_same_net_activation(default_subject):
    controller = PIDFeedforwardController(default_subject, co_contraction=0.1)
    controller.seed_from(np.array([0.3, 0.1, 0.6, 0.1]))
    controller.update(0.0, JointSample(0.0, 0.5), ReferenceSample(0.0, 0.5), DT)
    terms = controller.terms()
    assert terms["hip_u"] == pytest.approx(0.2) and terms["knee_u"] == pytest.approx(0.5)


# --- file references ---------------------------------------------------------------------------
def write_sine_file(path, samples=50, degrees=False):
    """One period (1 s) of hip = 0.3 + 0.4 sin(2 pi t), knee = 0.5 - 0.2 cos(2 pi t), rad (or deg)."""
    names = ("hip_flexion_deg", "knee_flexion_deg") if degrees else ("hip_angle", "knee_angle")
    scale = 180.0 / math.pi if degrees else 1.0
    with open(path, "w", encoding="utf-8", newline="") as handle:
        handle.write("# a synthetic sine\n")
        writer = csv.writer(handle)
        writer.writerow(("time",) + names)
        for k in range(samples + 1):
            t = k / samples
            writer.writerow((repr(t), repr(scale * (0.3 + 0.4 * math.sin(2 * math.pi * t))),
                             repr(scale * (0.5 - 0.2 * math.cos(2 * math.pi * t)))))
    return path


def test_file_reference_derivatives_match_the_analytic_ones(tmp_path):
    path = write_sine_file(tmp_path / "sine.csv")
    period, start = 4.0, 1.5                                # slowed 4x, starting at 1.5 s
    hip = load_file_profile(path, "hip", period_s=period, repeat=True, start_s=start)
    knee = load_file_profile(write_sine_file(tmp_path / "sine_deg.csv", degrees=True), "knee", period_s=period,
                             repeat=True, start_s=start)
    assert hip.periodic and knee.periodic
    w = 2 * math.pi / period
    for t in np.linspace(start, start + 3 * period, 1201):       # three cycles, across the wraps
        s = t - start
        a, v, acc = hip.sample(t)
        # measured with 50 samples a cycle: 3e-7 rad, 1.0e-5 rad/s, 1.3e-3 rad/s^2 (of 0.63, 0.99)
        assert a == pytest.approx(0.3 + 0.4 * math.sin(w * s), abs=1e-6)
        assert v == pytest.approx(0.4 * w * math.cos(w * s), abs=3e-5)
        assert acc == pytest.approx(-0.4 * w * w * math.sin(w * s), abs=3e-3)
        a, v, acc = knee.sample(t)
        assert a == pytest.approx(0.5 - 0.2 * math.cos(w * s), abs=1e-6)
        assert v == pytest.approx(0.2 * w * math.sin(w * s), abs=3e-5)
        assert acc == pytest.approx(0.2 * w * w * math.cos(w * s), abs=3e-3)
    # before start_s the first sample is held; without repeat, the last one after the end
    assert hip.sample(0.0) == (pytest.approx(0.3), 0.0, 0.0)
    once = load_file_profile(path, "hip", period_s=period, start_s=start)
    assert not once.periodic and once.sample(start + period + 0.1) == (pytest.approx(0.3), 0.0, 0.0)


def test_file_reference_paths_resolve_relative_to_the_config(tmp_path, monkeypatch):
    (tmp_path / "refs").mkdir()
    write_sine_file(tmp_path / "refs" / "sine.csv")
    reference = """
    [reference.knee]
    type = "file"
    path = "refs/sine.csv"
    period_s = 2.0
    repeat = true
    """
    config = session(tmp_path, 'type = "feedforward"', reference, initial_knee_deg=math.degrees(0.3))
    monkeypatch.chdir(tmp_path / "refs")                             # elsewhere: still found
    sample = config.reference().sample(0.5)                          # a quarter of the 2 s cycle
    assert sample.knee_angle == pytest.approx(0.5, abs=1e-6)
    assert sample.knee_velocity == pytest.approx(0.2 * math.pi, abs=1e-4)
    assert sample.hip_angle == 0.0                                   # no [reference.hip]: held


@pytest.mark.parametrize("table, file_text, message", [
    ({"path": "missing.csv"}, None, r"reference\.knee\.path: .*missing\.csv: reference file not found"),
    ({"path": "ref.csv"}, "time,hip_angle\n0,0\n1,0\n2,0\n3,0\n",
     r"reference\.knee\.path: .*ref\.csv: no column 'knee_angle' or 'knee_flexion_deg' \(columns: time, hip_angle\)"),
    ({"path": "ref.csv"}, "t,knee_angle\n0,0\n1,0\n2,0\n3,0\n", r"reference\.knee\.path: .*ref\.csv: missing column 'time'"),
    ({"path": "ref.csv"}, "time,knee_angle\n0,0\n1,x\n2,0\n3,0\n",
     r"reference\.knee\.path: .*ref\.csv: row 3, column 'knee_angle': expected a number, got 'x'"),
    ({"path": "ref.csv"}, "time,knee_angle\n0,0\n1,0\n1,0\n3,0\n",
     r"ref\.csv: row 4, column 'time': expected strictly increasing times"),
    ({"path": "ref.csv"}, "time,knee_angle\n0,0\n1,0\n", r"ref\.csv: 2 samples; a reference needs at least 4"),
    ({"path": "ref.csv"}, "time,knee_angle\n0,0\n1,0,3\n2,0\n3,0\n", r"ref\.csv: row 3 has 3 fields, expected 2"),
    ({"path": "ref.csv"}, "", r"ref\.csv: empty file"),
    ({"path": "ref.csv", "perod_s": 4.0}, "time,knee_angle\n0,0\n1,0\n2,0\n3,0\n",
     r"reference\.knee\.perod_s: expected one of path, period_s, repeat, start_s, got an unknown key "
     r"\(did you mean period_s\?\)$"),
    ({"path": "ref.csv", "period_s": 0.0}, "time,knee_angle\n0,0\n1,0\n2,0\n3,0\n",
     r"reference\.knee\.period_s: expected a number > 0"),
    ({"path": "ref.csv", "repeat": "yes"}, "time,knee_angle\n0,0\n1,0\n2,0\n3,0\n",
     r"reference\.knee\.repeat: expected true or false"),
    ({}, None, r"reference\.knee\.path: expected a CSV file name, got nothing \(missing key\)$"),
])
def test_bad_file_references_name_the_key_and_the_file(tmp_path, table, file_text, message):
    if file_text is not None:
        (tmp_path / "ref.csv").write_text(file_text, encoding="utf-8")
    lines = ['[reference.knee]', 'type = "file"']
    lines += [f"{key} = {value!r}".replace("'", '"') if isinstance(value, str) else f"{key} = {value}"
              for key, value in table.items()]
    with pytest.raises(UserError, match=message) as error:
        session(tmp_path, 'type = "feedforward"', "\n".join(lines))
    assert str(tmp_path / "ff.toml") in str(error.value)             # and the config file


# --- the shipped files ---------------------------------------------------------------------------
def test_the_shipped_gait_files_are_the_shared_data_in_rad(repo):
    def rows(path):
        with open(path, encoding="utf-8") as handle:
            return list(csv.DictReader(line for line in handle if not line.startswith("#")))

    shared = rows(SHARED_GAIT) if SHARED_GAIT.exists() else None
    cycle, swing = rows(repo / "configs" / "gait_cycle.csv"), rows(repo / "configs" / "gait_swing.csv")
    assert len(cycle) == 51 and float(cycle[-1]["time"]) == 1.0
    assert [r["time"] for r in swing] == [r["time"] for r in cycle if float(r["time"]) >= 0.58 - 1e-9]
    for row in swing:
        assert row == next(r for r in cycle if r["time"] == row["time"])
    if shared is not None:
        for mine, theirs in zip(cycle, shared):
            assert float(mine["hip_angle"]) == pytest.approx(math.radians(float(theirs["hip_flexion_deg"])), abs=1e-6)
            assert float(mine["knee_angle"]) == pytest.approx(math.radians(float(theirs["knee_flexion_deg"])), abs=1e-6)
    text = (repo / "configs" / "gait_cycle.csv").read_text(encoding="utf-8")
    assert "opensim-org/opensim-core" in text and "Apache License 2.0" in text


@pytest.mark.parametrize("name, controller", [("feedforward", "feedforward"), ("pid_feedforward", "pid+feedforward"),
                                              ("knee_extension", "pid+feedforward")])
def test_the_shipped_configs_load_and_track(repo, name, controller):
    config = load_session(repo / "configs" / f"{name}.toml")
    assert config.controller["type"] == controller
    result = run_offline(config, ticks=1200)
    rms, worst = tracking(result, 8.0)
    # measured after 8 s: feedforward (gait cycle in 4 s) 0.14 / 0.24 deg RMS, max 0.35 / 0.71;
    # pid_feedforward (knee sine) and knee_extension below 0.02 deg
    assert rms.max() < 0.5 and worst.max() < 1.5, (rms, worst)


def test_the_controller_host_and_run_offline_hand_over_the_trajectory(repo):
    config = load_session(repo / "configs" / "feedforward.toml")
    host = ControllerStep(config)
    assert host.controller._trajectory is host.reference
    assert attach_trajectory(build_controller({"type": "pid"}), host.reference) is False


# --- registry ------------------------------------------------------------------------------------
def test_the_registry_builds_both(default_subject):
    ff = build_controller({"type": "feedforward", "co_contraction": 0.05}, subject=default_subject)
    assert isinstance(ff, FeedforwardController) and ff.co_contraction == 0.05 and ff.name == "feedforward"
    both = build_controller({"type": "pid+feedforward", "feedforward": {"derivative_step_s": 0.02}},
                            subject=default_subject)
    assert isinstance(both, PIDFeedforwardController) and both.feedforward.derivative_step_s == 0.02
    assert both.pid.derivative_on == "error"
    assert "FeedforwardController(subject='default'" in repr(ff)


@pytest.mark.parametrize("table, message", [
    ({"type": "feedforward", "co_contration": 0.1}, r"^s\.toml: controller\.co_contration: expected one of .*got an unknown key \(did you mean co_contraction\?\)$"),
    ({"type": "feedforward", "co_contraction": 1.0}, r"^s\.toml: controller\.co_contraction: expected a number in"),
    ({"type": "feedforward", "derivative_step_s": -1}, r"^s\.toml: controller\.derivative_step_s: expected"),
    ({"type": "feedforward", "invert_activation": 1}, r"^s\.toml: controller\.invert_activation: expected true"),
    ({"type": "pid+feedforward", "feedforward": {"co_contraction": 0.1}},
     r"^s\.toml: controller\.feedforward\.co_contraction: expected one of .*got an unknown key$"),
    ({"type": "pid+feedforward", "feedforward": 3}, r"^s\.toml: controller\.feedforward: expected a table"),
    ({"type": "pid+feedforward", "knee": {"kpp": 1}}, r"^s\.toml: controller\.knee\.kpp: expected one of kp, ki, kd, bias"),
])
def test_bad_feedforward_tables_name_the_key(default_subject, table, message):
    with pytest.raises(UserError, match=message):
        build_controller(table, subject=default_subject, source="s.toml")


# --- the prefilter: a feasible reference (two degrees of freedom) ------------------------------------
KNEE_STEP = """
[reference.hip]
type = "constant"
angle_deg = 0.0
[reference.knee]
type = "step"
initial_deg = 10.0
final_deg = 50.0
at_s = 5.0
"""


def largest_drop(levels, ticks=5):
    """The largest fall of a level within `ticks` ticks: max over k of levels[k] - min(levels[k+1 .. k+ticks])."""
    return max(float(levels[k] - levels[k + 1:k + 1 + ticks].min()) for k in range(levels.size - 1))


def test_on_the_knee_step_pid_feedforward_beats_pid_and_does_not_slam_the_flexor(tmp_path):
    """The issue's step (bench_tracking: knee 10 -> 50 deg at 5 s, hip held at 0), offline, nominal:
    the feedforward inverts the model along the prefiltered step, the PID corrects the error to it."""
    runs = {name: run_offline(session(tmp_path, f'type = "{kind}"' + PID_GAINS + extra, KNEE_STEP,
                                      initial_knee_deg=10.0, duration_s=15.0, name=name))
            for name, kind, extra in (("pid", "pid", ""), ("pidff", "pid+feedforward", ""),
                                      ("raw", "pid+feedforward", "[controller.feedforward]\nprefilter_hz = 0.0\n"))}
    rms = {name: tracking(result, 2.0)[0] for name, result in runs.items()}
    # measured knee steady RMS (t >= 2 s): PID 6.62 deg, PID+FF 6.36 (overshoot 0.9 %); with the
    # prefilter off (the raw step inverted) 7.05 (overshoot 13.6 %)
    assert rms["pidff"][1] < rms["pid"][1] < rms["raw"][1], rms
    assert rms["pidff"][0] < rms["pid"][0], rms
    around = (runs["pidff"].time >= 4.5) & (runs["pidff"].time <= 6.5)
    for muscle in (2, 3):                                          # knee flexor, knee extensor
        with_prefilter = largest_drop(runs["pidff"].commanded[around, muscle])
        # measured: the flexor falls by at most 0.10 within 5 ticks (the raw step: 1.0 -> 0 in 3 ticks)
        assert with_prefilter < 0.3, (muscle, with_prefilter)
    assert largest_drop(runs["raw"].commanded[around, 2]) > 0.9    # what the prefilter removes
    knee = np.degrees(runs["pidff"].measured[:, 1])
    assert knee.max() < 50.0 + 0.05 * 40.0                        # overshoot < 5 % (measured 0.9 %)


def test_the_prefilter_is_the_critically_damped_step_response_and_nothing_on_a_sine(tmp_path, default_subject):
    w = 2 * math.pi * 1.5
    a, b, at = math.radians(10.0), math.radians(50.0), 5.0

    def response(t, t0):                    # (s + w)^-4 w^4 step response from a to b at t0
        x = w * max(t - t0, 0.0)
        return b - (b - a) * math.exp(-x) * (1 + x + x * x / 2 + x ** 3 / 6)

    for text, smooth in ((KNEE_STEP, False), (KNEE_SINE, True)):
        reference = session(tmp_path, 'type = "pid+feedforward"', text, name="pf").reference()
        ff = FeedforwardController(default_subject, co_contraction=0.1)
        assert ff.prefilter_hz == 1.5 and ff.prefilter_order == 4      # on by default
        ff.set_trajectory(reference)
        worst, last = 0.0, None
        for k in range(1000):
            t = k * DT
            ff.update(t, JointSample(0.0, 0.3), reference.sample(t), DT)
            hip, knee = ff.feasible()
            raw = reference.sample(t)
            assert hip == pytest.approx(raw.hip_angle, abs=1e-12)
            if smooth:
                worst = max(worst, abs(knee - raw.knee_angle))
            else:                           # the jump is resolved to one tick (dt): between these two
                low, high = sorted((response(t, at), response(t, at + DT)))
                assert low - 1e-9 <= knee <= high + 1e-9, (t, knee, low, high)
                if last is not None:
                    assert 0.0 <= knee - last < math.radians(1.0)   # monotone, no jump: < 1 deg a tick
            last = knee
        if smooth:
            assert worst < 1e-5, worst      # measured 1.6e-6 rad (1e-4 deg) on the 0.25 Hz sine
        else:
            assert last == pytest.approx(b, abs=1e-6)
    # a jump of t backwards (a new session, a replay) restarts the filter on the reference
    ff.update(0.0, JointSample(0.0, 0.3), reference.sample(0.0), DT)
    assert ff.feasible()[1] == pytest.approx(reference.sample(0.0).knee_angle)


@pytest.mark.parametrize("table, message", [
    ({"type": "feedforward", "prefilter_hz": -1.0}, r"^s\.toml: controller\.prefilter_hz: expected a number in"),
    ({"type": "feedforward", "prefilter_order": 5}, r"^s\.toml: controller\.prefilter_order: expected one of 2, 3, 4, got 5$"),
    ({"type": "pid+feedforward", "feedforward": {"prefilter_hz": "fast"}},
     r"^s\.toml: controller\.feedforward\.prefilter_hz: expected a number"),
])
def test_bad_prefilter_keys_name_the_key(default_subject, table, message):
    with pytest.raises(UserError, match=message):
        build_controller(table, subject=default_subject, source="s.toml")


def test_the_prefilter_key_reaches_the_feedforward(default_subject):
    both = build_controller({"type": "pid+feedforward", "feedforward": {"prefilter_hz": 0.0}}, subject=default_subject)
    assert both.feedforward.prefilter_hz == 0.0
    ff = build_controller({"type": "feedforward", "prefilter_hz": 1.2, "prefilter_order": 2}, subject=default_subject)
    assert (ff.prefilter_hz, ff.prefilter_order) == (1.2, 2) and "prefilter_hz=1.2" in repr(ff)
