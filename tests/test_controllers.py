"""Controllers in a closed loop with the real leg model, offline (no bus), at 100 Hz.

The plant is `fesloop.leg.LegSimulator` on subjects/default.toml; each tick the controller sees
the state and the reference and its levels are held for one period (zero-order hold), as the
plant node does. Bounds are stated next to each assertion, with what was measured when they
were written.
"""

from __future__ import annotations

import math
import sys
import textwrap
from importlib.metadata import EntryPoint

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesloop.controllers import (CO_CONTRACTION_HIP_GAINS, CO_CONTRACTION_KNEE_GAINS, ContractGuard, JointGains,
                                 JointSample, PIDController, ReferenceSample, build_controller, register_controller)
from fesloop.controllers.registry import parse_controller
from fesloop.schema import Table, number
from fesloop.controllers import registry
from fesloop.errors import UserError
from fesloop.leg import LegSimulator, initial_state

DT = 0.01  # s, 100 Hz
DEG = math.radians


def closed_loop(subject, controller, reference, duration, *, knee0=DEG(10), torque=None):
    """Run `controller` on the leg; reference(t) -> (hip, knee) rad; torque(t) -> (hip, knee ext) N m.

    Returns time (n,), hip (n,), knee (n,) in deg, levels (n, 4) and the terms of each tick.
    """
    leg = LegSimulator(subject, initial_state(subject, knee_angle=knee0))
    state = leg.state
    n = int(round(duration / DT))
    time, hip, knee, levels, terms = np.arange(n) * DT, np.zeros(n), np.zeros(n), np.zeros((n, 4)), []
    for k in range(n):
        t = time[k]
        hip_ref, knee_ref = reference(t)
        u = controller.update(t, JointSample(state.hip_angle, state.knee_angle, state.hip_velocity,
                                             state.knee_velocity),
                              ReferenceSample(hip_ref, knee_ref, 0.0, 0.0, 0.0, 0.0), DT)
        assert u.shape == (4,) and np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 1))
        levels[k], hip[k], knee[k] = u, math.degrees(state.hip_angle), math.degrees(state.knee_angle)
        terms.append(controller.terms())
        state = leg.advance(u, DT, torques=(0.0, 0.0) if torque is None else torque(t))
    return time, hip, knee, levels, terms


def co_contraction_pid(**options):
    return PIDController(hip=CO_CONTRACTION_HIP_GAINS, knee=CO_CONTRACTION_KNEE_GAINS, co_contraction=0.1, **options)


def knee_step(t, step_at=2.0):
    return 0.0, DEG(10) if t < step_at else DEG(40)


# --- (c) tracking ---------------------------------------------------------------------------
@pytest.mark.parametrize("make, within_deg, after_s", [
    (PIDController, 3.0, 2.0),        # default gains, no co-contraction: measured 2.2 deg after 1.5 s
    (co_contraction_pid, 1.5, 1.0),   # co-contraction 0.1: measured 0.9 deg after 1.5 s
])
def test_pid_settles_a_knee_step_with_the_hip_held(default_subject, make, within_deg, after_s):
    time, hip, knee, _, _ = closed_loop(default_subject, make(), knee_step, 8.0)
    settled = time >= 2.0 + after_s
    assert np.max(np.abs(knee[settled] - 40.0)) < within_deg
    assert abs(knee[-1] - 40.0) < 0.5                    # the integral removes the offset
    assert np.max(np.abs(hip[time >= 2.0])) < 8.0        # the hip is held near 0 (measured 4-6 deg)


@pytest.mark.parametrize("make, rms_deg", [(PIDController, 5.0), (co_contraction_pid, 2.5)])
def test_pid_tracks_a_slow_knee_sinusoid(default_subject, make, rms_deg):
    # 25 +- 15 deg at 0.1 Hz; feedback alone lags (measured rms 3.7 and 1.7 deg)
    time, _, knee, _, _ = closed_loop(default_subject, make(),
                                      lambda t: (0.0, DEG(25) - DEG(15) * math.cos(2 * math.pi * 0.1 * t)), 15.0)
    reference = 25 - 15 * np.cos(2 * np.pi * 0.1 * time)
    assert np.sqrt(np.mean((knee - reference)[time >= 5] ** 2)) < rms_deg


# --- (a) anti-windup --------------------------------------------------------------------------
def test_anti_windup_limits_overshoot_after_a_blocked_knee(default_subject):
    # An examiner's hand (25 N m in the knee's extension direction) keeps the hamstrings from
    # reaching 40 deg for 5 s; then the hand lets go and 40 deg is reachable.
    def hand(t):
        return (0.0, 25.0 if t < 5.0 else 0.0)

    results = {}
    for anti_windup in (True, False):
        time, _, knee, _, terms = closed_loop(default_subject, co_contraction_pid(anti_windup=anti_windup),
                                              lambda t: (0.0, DEG(40)), 12.0, torque=hand)
        assert knee[time < 5.0].max() < 35.0            # the target really was out of reach
        results[anti_windup] = (knee[time >= 5.0].max() - 40.0, max(abs(x["knee_i"]) for x in terms))
    overshoot, integral = results[True]
    overshoot_free, integral_free = results[False]
    assert overshoot < 5.0                    # measured 2.1 deg
    assert overshoot_free > 20.0              # measured 51 deg: the wound-up integral
    assert integral <= 0.9 + 1e-9             # bias + I stays within the net limit (1 - 0.1)
    assert integral_free > 3.0                # measured 8.7


def test_anti_windup_releases_an_unreachable_reference_promptly(default_subject):
    # 110 deg is out of the hamstrings' reach (the knee stops near 91 deg); after 5 s the
    # reference drops to a reachable 40 deg. Here windup shows as the knee staying up: the
    # wound integral holds the flexor on. Time from the switch until the knee is below 60 deg:
    released = {}
    for anti_windup in (True, False):
        time, _, knee, _, _ = closed_loop(default_subject, co_contraction_pid(anti_windup=anti_windup),
                                          lambda t: (0.0, DEG(110) if t < 5.0 else DEG(40)), 12.0)
        assert knee[time < 5.0].max() < 100.0
        after = time >= 5.0
        released[anti_windup] = time[after][np.argmax(knee[after] < 60.0)] - 5.0
        if anti_windup:
            # with anti-windup the proportional term drives the knee past the target: bounded
            assert 40.0 - knee[after].min() < 15.0     # measured 11.7 deg
            assert abs(knee[-1] - 40.0) < 0.5
    assert released[True] < 1.2                        # measured 0.7 s
    assert released[False] > released[True] + 1.5     # measured 2.8 s


# --- (b) derivative kick ----------------------------------------------------------------------
def test_no_derivative_kick_on_a_reference_step(default_subject):
    step_tick = 200
    d_terms = {}
    for on in ("measurement", "error"):
        _, _, _, _, terms = closed_loop(default_subject, PIDController(derivative_on=on), knee_step, 3.0)
        d_terms[on] = np.array([x["knee_d"] for x in terms])
    on_measurement, on_error = d_terms["measurement"], d_terms["error"]
    # derivative on measurement: the step does not enter D at all (it changes only with the knee's
    # motion, which starts later through the activation lag)
    assert abs(on_measurement[step_tick] - on_measurement[step_tick - 1]) < 0.01
    assert np.max(np.abs(on_measurement[step_tick:])) < 0.3   # kd 0.09 s/rad x knee speed, measured ~0.14
    # derivative on error: the 30 deg step through the 20 ms filter spikes to kd de/dt dt/(tau + dt)
    assert on_error[step_tick] > 1.4                          # 0.09 x 0.524 / 0.01 / 3 = 1.57
    assert np.max(np.abs(on_error)) > 5 * np.max(np.abs(on_measurement[step_tick:]))


# --- (e) bumpless switch ------------------------------------------------------------------------
def test_seed_from_gives_a_bumpless_switch(default_subject):
    old = PIDController()
    leg = LegSimulator(default_subject, initial_state(default_subject, knee_angle=DEG(30)))
    state, reference = leg.state, ReferenceSample(0.0, DEG(30))
    for k in range(150):
        sample = JointSample(state.hip_angle, state.knee_angle, state.hip_velocity, state.knee_velocity)
        levels = old.update(k * DT, sample, reference, DT)
        state = leg.advance(levels, DT)
    assert 0.0 < levels[2] < 1.0                  # the knee flexor is working, not saturated
    new = co_contraction_pid()
    new.seed_from(levels)
    sample = JointSample(state.hip_angle, state.knee_angle, state.hip_velocity, state.knee_velocity)
    first = new.update(150 * DT, sample, reference, DT)
    # co-contraction 0.1 raises the idle muscle to the floor; the net activation is what carries
    hip_net, knee_net = first[0] - first[1], first[2] - first[3]
    assert hip_net == pytest.approx(levels[0] - levels[1], abs=1e-9)
    assert knee_net == pytest.approx(levels[2] - levels[3], abs=1e-9)
    second = new.update(151 * DT, sample, reference, DT)
    assert np.max(np.abs(second - first)) < 0.05  # and no bump on the next tick either


def test_seed_from_reproduces_the_levels_exactly_without_co_contraction():
    pid = PIDController()
    levels = np.array([0.3, 0.0, 0.0, 0.2])
    pid.seed_from(levels)
    out = pid.update(0.0, JointSample(0.1, 0.5, 0.2, -0.3), ReferenceSample(0.3, 0.2), DT)
    np.testing.assert_allclose(out, levels, atol=1e-9)


def test_a_saturated_seed_is_reproduced_as_far_as_possible():
    pid = PIDController(output_limit=0.6)
    pid.seed_from(np.array([1.0, 0.0, 0.2, 0.0]))
    out = pid.update(0.0, JointSample(0.0, 0.0), ReferenceSample(0.0, 0.0), DT)
    np.testing.assert_allclose(out, [0.6, 0.0, 0.2, 0.0], atol=1e-9)


# --- the contract -----------------------------------------------------------------------------
def test_nothing_to_track_gives_zeros_and_keeps_the_integral():
    pid = PIDController()
    for k in range(10):
        pid.update(k * DT, JointSample(0.0, 0.2), ReferenceSample(0.0, 0.5), DT)
    integral = pid.terms()["knee_i"]
    assert integral > 0
    for bad_state, bad_reference, dt in [
        (JointSample(0.0, math.nan), ReferenceSample(0.0, 0.5), DT),
        (JointSample(0.0, 0.2), ReferenceSample(*(math.nan,) * 6), DT),
        (JointSample(0.0, 0.2), ReferenceSample(0.0, 0.5, knee_acceleration=math.inf), DT),
        (JointSample(0.0, 0.2), ReferenceSample(0.0, 0.5), 0.0),
        (JointSample(0.0, 0.2), ReferenceSample(0.0, 0.5), math.nan),
    ]:
        np.testing.assert_array_equal(pid.update(1.0, bad_state, bad_reference, dt), np.zeros(4))
        assert pid.terms()["active"] == 0.0
    pid.update(1.0, JointSample(0.0, 0.2), ReferenceSample(0.0, 0.5), DT)
    assert pid.terms()["knee_i"] == pytest.approx(integral + 0.7 * 0.3 * DT)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True, width=64),
                          st.floats(-1e6, 1e6), st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(-1e3, 1e3)), min_size=1, max_size=20),
       st.floats(0.0, 0.9), st.booleans())
def test_pid_output_is_always_finite_and_clipped(samples, floor, anti_windup):
    pid = PIDController(hip=JointGains(5, 50, 2, 0.3), knee=JointGains(50, 500, 5, -0.5), co_contraction=floor,
                        output_limit=0.95, anti_windup=anti_windup)
    for knee, knee_ref, hip, dt in samples:
        out = pid.update(0.0, JointSample(hip, knee), ReferenceSample(0.0, knee_ref), abs(dt) + 1e-6)
        assert out.shape == (4,) and np.all(np.isfinite(out))
        assert np.all(out >= 0.0) and np.all(out <= 0.95)
        assert all(math.isfinite(v) or not anti_windup for v in pid.terms().values())


def test_terms_and_repr():
    pid = PIDController(knee=JointGains(kp=2.0, ki=1.0, kd=0.1, bias=0.05), derivative_filter_s=0.03)
    pid.update(0.0, JointSample(0.0, 0.1), ReferenceSample(0.0, 0.3), DT)
    terms = pid.terms()
    assert set(terms) == {"active"} | {f"{j}_{k}" for j in ("hip", "knee") for k in ("error", "p", "i", "d", "u")}
    assert terms["knee_p"] == pytest.approx(2.0 * 0.2)
    assert terms["knee_u"] == pytest.approx(0.05 + terms["knee_p"] + terms["knee_i"] + terms["knee_d"])
    text = repr(pid)
    for piece in ("kp=2.0", "ki=1.0", "kd=0.1", "bias=0.05", "derivative_filter_s=0.03", "output_limit=1.0",
                  "co_contraction=0.0", "anti_windup=True"):
        assert piece in text


def test_allocation_with_a_co_contraction_floor():
    pid = PIDController(hip=JointGains(kp=1.0), knee=JointGains(kp=1.0), co_contraction=0.1, output_limit=0.8)
    out = pid.update(0.0, JointSample(0.0, 0.5), ReferenceSample(0.3, 0.2), DT)   # hip +0.3, knee -0.3
    np.testing.assert_allclose(out, [0.4, 0.1, 0.1, 0.4])
    out = pid.update(0.0, JointSample(0.0, 0.0), ReferenceSample(5.0, 0.0), DT)   # hip saturates
    np.testing.assert_allclose(out[:2], [0.8, 0.1])


# --- (d) the registry --------------------------------------------------------------------------
USER_MODULE = '''
import numpy as np

class KneeP:
    """A user's controller: P on the knee only, with a hamstring bias."""
    def __init__(self, gain: float, bias: float = 0.0, subject=None):
        self.gain, self.bias, self.subject, self.calls = gain, bias, subject, 0
    def reset(self):
        self.calls = 0
    def update(self, t, state, reference, dt):
        self.calls += 1
        u = self.gain * (reference.knee_angle - state.knee_angle) + self.bias
        return np.array([0.0, 0.0, max(u, 0.0), max(-u, 0.0)])

class Broken:
    def __init__(self, mode="nan"):
        self.mode = mode
    def reset(self):
        pass
    def update(self, t, state, reference, dt):
        return {"nan": np.full(4, np.nan), "big": np.full(4, 7.0), "short": np.zeros(3)}[self.mode]

class NoUpdate:
    def reset(self):
        pass

def not_a_class_factory(level: float = 0.1):
    return KneeP(gain=0.0, bias=level)
'''


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    (tmp_path / "my_fes_controllers.py").write_text(textwrap.dedent(USER_MODULE))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "my_fes_controllers"
    sys.modules.pop("my_fes_controllers", None)


def test_a_user_class_by_import_path_is_built_and_drives_the_leg(default_subject, user_module):
    controller = build_controller({"type": f"{user_module}:KneeP", "gain": 1.0, "bias": 0.2},
                                  subject=default_subject)
    assert isinstance(controller, ContractGuard)
    assert controller.inner.subject is default_subject and controller.inner.gain == 1.0
    assert controller.name == f"{user_module}:KneeP"
    _, _, knee, levels, terms = closed_loop(default_subject, controller, lambda t: (0.0, DEG(30)), 2.0)
    assert controller.inner.calls == 200 and terms[-1] == {}
    assert levels[:, 2].max() > 0.2 and knee.max() > 15.0     # it really stimulated the hamstrings
    controller.seed_from(np.zeros(4))                          # no seed_from: a no-op
    controller.reset()
    assert controller.inner.calls == 0


def test_a_factory_function_and_an_entry_point(user_module, monkeypatch):
    controller = build_controller({"type": f"{user_module}:not_a_class_factory", "level": 0.3})
    out = controller.update(0.0, JointSample(0.0, 0.0), ReferenceSample(0.0, 0.0), DT)
    np.testing.assert_allclose(out, [0, 0, 0.3, 0])
    point = EntryPoint(name="knee-p", value=f"{user_module}:KneeP", group=registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points",
                        lambda group: [point] if group == registry.ENTRY_POINT_GROUP else [])
    assert build_controller({"type": "knee-p", "gain": 2.0}).inner.gain == 2.0
    assert "knee-p" in registry.known_controllers()
    with pytest.raises(UserError, match=r"controller\.type: expected one of pid, feedforward, pid\+feedforward, knee-p "
                                        r"or \"package\.module:Class\", got 'nope'$"):
        build_controller({"type": "nope"})


def test_register_controller(monkeypatch):
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    seen = {}

    def factory(params, *, subject=None, source="[controller]"):
        seen.update(params=params, source=source)
        return PIDController(**params, source=source)

    register_controller("feedforward-test", factory)
    controller = build_controller({"type": "feedforward-test", "co_contraction": 0.05}, source="s.toml")
    assert isinstance(controller, PIDController) and controller.co_contraction == 0.05
    assert seen == {"params": {"co_contraction": 0.05}, "source": "s.toml"}
    # with a schema, the factory gets the parsed table, and a mistake is found without building
    register_controller("pid-test", lambda params, *, subject=None, source="": PIDController.from_config(params),
                        config=PIDController.Config)
    spec = parse_controller({"type": "pid-test", "knee": {"kp": 2.0}}, source="s.toml")
    assert isinstance(spec.params, PIDController.Config) and spec.params.knee.kp == 2.0
    assert build_controller(spec).knee_gains.kp == 2.0
    with pytest.raises(UserError, match=r"^s\.toml: controller\.knee\.kp: expected a number >= 0 \(1/rad\), got -2$"):
        parse_controller({"type": "pid-test", "knee": {"kp": -2}}, source="s.toml")
    with pytest.raises(ValueError):
        register_controller("feedforward-test", factory)
    with pytest.raises(ValueError):
        register_controller("a:b", factory)


T = r"^<config>: controller\.type: expected "


@pytest.mark.parametrize("table, message", [
    ({"type": "pid", "knee": {"kpp": 1.0}},
     r"^<config>: controller\.knee\.kpp: expected one of kp, ki, kd, bias, got an unknown key \(did you mean kp\?\)$"),
    ({"type": "pid", "hip": {"kd": -0.1}}, r"^<config>: controller\.hip\.kd: expected a number >= 0 \(s/rad\), got -0\.1$"),
    ({"type": "pid", "knee": {"ki": math.inf}}, r"^<config>: controller\.knee\.ki: expected a number >= 0 .*got inf$"),
    ({"type": "pid", "knee": {"kp": "2"}}, r"^<config>: controller\.knee\.kp: expected a number >= 0 .*got '2'$"),
    ({"type": "pid", "knee": {"kp": True}}, r"^<config>: controller\.knee\.kp: expected a number .*got True$"),
    ({"type": "pid", "knee": 3}, r"^<config>: controller\.knee: expected a table, got 3$"),
    ({"type": "pid", "gains": 1}, r"^<config>: controller\.gains: expected one of hip, knee, derivative_filter_s, .*, "
                                  r"got an unknown key$"),
    ({"type": "pid", "output_limit": 1.5}, r"^<config>: controller\.output_limit: expected a number in \(0, 1\]"),
    ({"type": "pid", "co_contraction": 0.5, "output_limit": 0.4},
     r"^<config>: controller\.co_contraction: expected a number in \[0, 0\.4\), got 0\.5$"),
    ({"type": "pid", "derivative_filter_s": math.nan}, r"^<config>: controller\.derivative_filter_s: expected .*got nan$"),
    ({"type": "pid", "anti_windup": 1}, r"^<config>: controller\.anti_windup: expected true or false, got 1$"),
    ({"type": "pid", "derivative_on": "setpoint"}, r"^<config>: controller\.derivative_on: expected one of"),
    ({}, T + r"one of pid, .*, got nothing \(missing key\)$"),
    ({"type": 3}, T + r"one of pid, .*, got 3$"),
    ({"type": "fuzzy"}, T + r"one of pid, feedforward, pid\+feedforward .*, got 'fuzzy'$"),
    ({"type": "no_such_package.ctrl:X"}, T + r"a module that imports \(module 'no_such_package\.ctrl': .*\), "
                                         r"got 'no_such_package\.ctrl:X'$"),
    ({"type": "math:NoSuchClass"}, T + r"a class or factory in module 'math' .*, got 'math:NoSuchClass'$"),
    ({"type": ":X"}, T + r"\"package\.module:Class\", got ':X'$"),
    ({"type": "math:pi"}, T + r"a class or factory \(got a float\), got 'math:pi'$"),
])
def test_bad_controller_tables_name_the_key(table, message):
    with pytest.raises(UserError, match=message) as error:
        parse_controller(table)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize("extra, message", [
    ({"type": "{m}:NoUpdate"}, T + r"a Controller \(missing update\), got '\S+:NoUpdate'$"),
    ({"type": "{m}:KneeP"}, r"^<config>: controller\.gain: expected a finite number, got nothing \(missing key\)$"),
    ({"type": "{m}:KneeP", "gain": 1.0, "gian": 2},
     r"^<config>: controller\.gian: expected one of gain, bias, got an unknown key \(did you mean gain\?\)$"),
    ({"type": "{m}:KneeP", "gain": "high"}, r"^<config>: controller\.gain: expected a finite number, got 'high'$"),
    ({"type": "{m}:KneeP", "gain": math.nan}, r"^<config>: controller\.gain: expected a finite number, got nan$"),
    ({"type": "{m}:KneeP", "gain": 1.0, "subject": "x"}, r"^<config>: controller\.subject: expected one of gain, bias"),
])
def test_bad_user_controllers_name_the_key(user_module, extra, message):
    table = {key: value.format(m=user_module) if isinstance(value, str) and key == "type" else value
             for key, value in extra.items()}
    with pytest.raises(UserError, match=message):
        parse_controller(table)


class Hold(Table, frozen=True):
    level: number(ge=0, le=1, unit="level") = 0.1


def test_a_plugin_may_declare_its_parameters_as_a_schema(user_module, default_subject):
    """A class with a `Config` Table is checked by it (bounds, units) before it is built."""
    module = sys.modules.get(user_module) or __import__(user_module)

    class Holder:
        Config = Hold

        def __init__(self, level):
            self.level = level

        def reset(self):
            pass

        def update(self, t, state, reference, dt):
            return np.array([0.0, 0.0, self.level, 0.0])

    module.Holder = Holder
    with pytest.raises(UserError, match=r"^s\.toml: controller\.level: expected a number in \[0, 1\] \(level\), got 2$"):
        parse_controller({"type": f"{user_module}:Holder", "level": 2}, source="s.toml")
    spec = parse_controller({"type": f"{user_module}:Holder", "level": 0.4}, source="s.toml")
    assert spec.params == Hold(level=0.4)
    out = build_controller(spec, subject=default_subject).update(0.0, JointSample(0.0, 0.0), ReferenceSample(0.0, 0.0), DT)
    np.testing.assert_allclose(out, [0, 0, 0.4, 0])


def test_the_guard_keeps_a_broken_user_controller_within_the_contract(user_module):
    state, reference = JointSample(0.0, 0.0), ReferenceSample(0.0, 0.0)
    nan = build_controller({"type": f"{user_module}:Broken", "mode": "nan"})
    np.testing.assert_array_equal(nan.update(0.0, state, reference, DT), np.zeros(4))
    big = build_controller({"type": f"{user_module}:Broken", "mode": "big"})
    np.testing.assert_array_equal(big.update(0.0, state, reference, DT), np.ones(4))
    np.testing.assert_array_equal(big.update(0.0, JointSample(math.nan, 0.0), reference, DT), np.zeros(4))
    short = build_controller({"type": f"{user_module}:Broken", "mode": "short"})
    with pytest.raises(ValueError, match=r"Broken\.update returned shape \(3,\), expected \(4,\)"):
        short.update(0.0, state, reference, DT)


def test_pid_by_import_path_is_the_same_as_by_name():
    by_path = build_controller({"type": "fesloop.controllers.pid:PIDController", "knee": {"kp": 1.0}})
    by_name = build_controller({"type": "pid", "knee": {"kp": 1.0}})
    assert repr(by_path.inner) == repr(by_name)
    with pytest.raises(UserError, match=r"^<config>: controller\.knee\.kpp: expected one of kp, ki, kd, bias"):
        build_controller({"type": "fesloop.controllers.pid:PIDController", "knee": {"kpp": 1.0}})
