"""The compiled equations (`fesloop.leg.equations`, Eq. 1-5 and 7) against docs/MODEL.md.

Eq. 3 and Eq. 4 at and around their breakpoints, Eq. 1 as their product, Eq. 7 term by term,
Eq. 5 against the same equations typed again in numpy (`model_md`), inverse dynamics against
forward dynamics, and the exact activation step (Eq. 2) against its closed form.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import model_md
from fesloop.leg import equations as eq
from fesloop.leg import parameter_vector

EPS = 1e-9


# --- Eq. 3: f = F where F >= 0, else 0 ----------------------------------------------------------

# F = a0 + a1 th + a2 th^2 with two real roots; f must be F between them and 0 outside.
TORQUE_ANGLE = [(20.0, 15.0, -10.0), (30.0, 40.0, -20.0), (30.0, 0.0, -13.3)]


@pytest.mark.parametrize("a", TORQUE_ANGLE)
def test_torque_angle_is_clipped_at_zero_exactly_at_the_roots(a):
    a0, a1, a2 = a
    disc = math.sqrt(a1 * a1 - 4 * a2 * a0)
    roots = sorted(((-a1 + disc) / (2 * a2), (-a1 - disc) / (2 * a2)))
    low, high = roots
    for root in roots:
        assert eq.torque_angle(a0, a1, a2, root) == pytest.approx(0.0, abs=1e-9)
    # just outside the roots F < 0, so f = 0 exactly; just inside F > 0, small and positive
    for outside in (low - 1e-6, high + 1e-6, low - 1.0, high + 1.0):
        assert a0 + a1 * outside + a2 * outside ** 2 < 0.0
        assert eq.torque_angle(a0, a1, a2, outside) == 0.0
    for inside in (low + 1e-6, high - 1e-6):
        value = eq.torque_angle(a0, a1, a2, inside)
        assert 0.0 < value < 1e-3
        assert value == pytest.approx(a0 + a1 * inside + a2 * inside ** 2, rel=1e-6)
    # in between it is the polynomial itself
    for angle in np.linspace(low + 0.01, high - 0.01, 17):
        assert eq.torque_angle(a0, a1, a2, angle) == pytest.approx(a0 + a1 * angle + a2 * angle ** 2,
                                                                    rel=1e-14)


def test_torque_angle_is_zero_wherever_the_polynomial_is_negative():
    # a0 < 0 and no real root: F < 0 everywhere
    for angle in np.linspace(-2, 2, 41):
        assert eq.torque_angle(-1.0, 0.0, -1.0, angle) == 0.0
    # a0 > 0, opening upwards: never clipped
    for angle in np.linspace(-2, 2, 41):
        assert eq.torque_angle(1.0, 0.5, 2.0, angle) == pytest.approx(1.0 + 0.5 * angle + 2 * angle ** 2)


# --- Eq. 4: g = b2 where G >= b2, G where 0 < G < b2, 0 where G <= 0 ----------------------------

@pytest.mark.parametrize("b1", [0.3, 0.5, -0.3, -0.5], ids=["extensor-0.3", "extensor-0.5", "flexor-0.3",
                                                          "flexor-0.5"])
@pytest.mark.parametrize("b2", [1.2, 1.5, 1.8])
def test_torque_velocity_at_and_around_its_breakpoints(b1, b2):
    # G = 1 + b1 w reaches b2 at w_cap and 0 at w_zero
    w_cap = (b2 - 1.0) / b1
    w_zero = -1.0 / b1
    assert eq.torque_velocity(b1, b2, 0.0) == 1.0  # isometric: g = 1
    assert eq.torque_velocity(b1, b2, w_cap) == pytest.approx(b2, abs=1e-12)
    assert eq.torque_velocity(b1, b2, w_zero) == pytest.approx(0.0, abs=1e-12)
    beyond = math.copysign(1.0, w_cap)  # the direction in which G grows
    for extra in (1e-6, 0.1, 10.0, 1e3):
        assert eq.torque_velocity(b1, b2, w_cap + beyond * extra) == b2  # capped
        assert eq.torque_velocity(b1, b2, w_zero - beyond * extra) == 0.0  # never negative
    for fraction in (1e-6, 0.25, 0.5, 0.75, 1 - 1e-6):
        w = w_zero + fraction * (w_cap - w_zero)  # 0 < G < b2: g = G
        assert eq.torque_velocity(b1, b2, w) == pytest.approx(1.0 + b1 * w, rel=1e-9, abs=1e-12)
    # a muscle is weaker while it shortens: an extensor shortens when the joint extends
    # (w < 0), a flexor when it flexes (w > 0)
    shortening = -1.0 if b1 > 0 else 1.0
    assert eq.torque_velocity(b1, b2, 0.5 * shortening) < 1.0
    assert eq.torque_velocity(b1, b2, -0.5 * shortening) > 1.0


def test_torque_velocity_is_continuous_across_the_breakpoints():
    b1, b2 = 0.4, 1.5
    for w in ((b2 - 1.0) / b1, -1.0 / b1):
        left = eq.torque_velocity(b1, b2, w - EPS)
        right = eq.torque_velocity(b1, b2, w + EPS)
        assert abs(left - right) <= 2 * b1 * EPS + 1e-15


# --- Eq. 1: tau = A f g -------------------------------------------------------------------------

def test_muscle_torque_is_the_product_of_the_three_factors():
    rng = np.random.default_rng(1)
    for _ in range(200):
        a = rng.uniform(0, 1)
        a0, a1, a2 = rng.uniform(0, 40), rng.uniform(-20, 40), rng.uniform(-20, 0)
        b1, b2 = rng.uniform(-0.5, 0.5), rng.uniform(1.2, 1.8)
        angle, velocity = rng.uniform(-0.5, 2.5), rng.uniform(-8, 8)
        expected = a * model_md.eq3((a0, a1, a2), angle) * model_md.eq4((b1, b2), velocity)
        got = eq.muscle_torque(a, a0, a1, a2, b1, b2, angle, velocity)
        assert got >= 0.0
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-14)


# --- Eq. 7 ------------------------------------------------------------------------------------

def test_passive_torque_term_by_term(default_subject):
    joint = default_subject.passive.knee
    c = (0.05, 2.5, 1.0, -15.0, 0.7, 3.0)
    for angle, velocity in [(0.0, 0.0), (0.3, -1.0), (-0.1, 2.0), (1.9, 0.5)]:
        got = eq.passive_torque(*c, 0.3, angle, velocity)
        expected = (c[0] * math.exp(c[1] * angle) - c[2] * math.exp(c[3] * angle) + c[4] + c[5] * angle
                    + 0.3 * velocity)
        assert got == pytest.approx(expected, rel=1e-13)
    # the default stiffness resists flexion at the top of the range and extension at the bottom
    c_default = joint.stiffness
    assert eq.passive_torque(*c_default, 0.0, 2.0, 0.0) > 0.0   # > 0 resists flexion
    assert eq.passive_torque(*c_default, 0.0, -0.2, 0.0) < 0.0  # < 0 resists extension
    # viscosity resists the motion: positive for flexing
    assert eq.passive_torque(0, 0, 0, 0, 0, 0, 0.6, 0.3, 2.0) == pytest.approx(1.2)


# --- Eq. 5 ------------------------------------------------------------------------------------

def _random_states(rng, n):
    return [(rng.uniform(-0.6, 1.8), rng.uniform(-0.1, 2.2), rng.uniform(-6, 6), rng.uniform(-8, 8))
            for _ in range(n)]


def test_mass_matrix_and_bias_terms_match_model_md(default_subject):
    p = parameter_vector(default_subject)
    rng = np.random.default_rng(2)
    for hip, knee, hip_v, knee_v in _random_states(rng, 50):
        m11, m12, m22, h, g1, g2 = model_md.eq5_terms(default_subject, hip, knee)
        assert eq.mass_matrix(p, knee) == pytest.approx((m11, m12, m22, h), rel=1e-13)
        b_t, b_s = eq.bias_terms(p, hip, knee, hip_v, knee_v)
        assert b_t == pytest.approx(-2 * h * hip_v * knee_v + h * knee_v ** 2 + g1, rel=1e-12, abs=1e-12)
        assert b_s == pytest.approx(-h * hip_v ** 2 + g2, rel=1e-12, abs=1e-12)


def test_forward_dynamics_matches_model_md(default_subject):
    subject = dataclasses.replace(default_subject, gravity=9.80665)
    p = parameter_vector(subject)
    rng = np.random.default_rng(3)
    for hip, knee, hip_v, knee_v in _random_states(rng, 50):
        m_t, m_s = rng.uniform(-60, 60, size=2)
        expected = model_md.eq5_forward(subject, hip, knee, hip_v, knee_v, m_t, m_s)
        got = eq.accelerations(p, hip, knee, hip_v, knee_v, m_t, m_s)
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)


def test_inverse_dynamics_inverts_forward_dynamics(default_subject):
    p = parameter_vector(default_subject)
    rng = np.random.default_rng(4)
    for hip, knee, hip_v, knee_v in _random_states(rng, 200):
        torques = rng.uniform(-80, 80, size=2)
        acc = eq.accelerations(p, hip, knee, hip_v, knee_v, *torques)
        back = eq.joint_torques(p, hip, knee, hip_v, knee_v, *acc)
        np.testing.assert_allclose(back, torques, rtol=0, atol=1e-9)
        acc_wanted = rng.uniform(-200, 200, size=2)
        torque = eq.joint_torques(p, hip, knee, hip_v, knee_v, *acc_wanted)
        np.testing.assert_allclose(eq.accelerations(p, hip, knee, hip_v, knee_v, *torque), acc_wanted,
                                   rtol=0, atol=1e-9)


def test_gravity_pulls_the_thigh_back_to_the_vertical(default_subject):
    p = parameter_vector(default_subject)
    # a flexed, resting, straight leg with no torque swings back (extends at the hip)
    hip_acc, knee_acc = eq.accelerations(p, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert hip_acc < 0.0
    # a flexed knee on a vertical thigh falls back to extension
    hip_acc, knee_acc = eq.accelerations(p, 0.0, 0.8, 0.0, 0.0, 0.0, 0.0)
    assert knee_acc < 0.0


# --- Eq. 2, solved exactly ----------------------------------------------------------------------

@pytest.mark.parametrize("omega", [6.0, 9.4, 19.0])
def test_activation_after_is_the_step_response(omega):
    durations = np.array([0.0, 1e-4, 0.0237, 0.1, 0.5, 2.0])
    expected, expected_rate = model_md.step_response(omega, durations)
    for duration, a, r in zip(durations, expected, expected_rate):
        got = eq.activation_after(0.0, 0.0, 1.0, omega, duration)
        assert got == pytest.approx((a, r), abs=1e-14)
    # chaining two pieces equals one piece of the summed length (a held level)
    a1, r1 = eq.activation_after(0.2, 0.7, 0.6, omega, 0.0137)
    a2, r2 = eq.activation_after(a1, r1, 0.6, omega, 0.0411)
    assert eq.activation_after(0.2, 0.7, 0.6, omega, 0.0548) == pytest.approx((a2, r2), abs=1e-14)
