"""`fesloop tune`: the linear model, the proposed gains, and the proof on the nonlinear leg.

The linear model is checked against finite differences of the compiled equations the simulator
integrates; the margins against `control.stability_margins` of a loop built here from
transfer functions; the proposed gains by running the NONLINEAR closed loop offline
(`run_offline`, identical to a lockstep session) on the default subject. Bounds are stated next
to each assertion with what was measured when they were written.
"""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest
from matplotlib.image import imread

from conftest import cli
from session_configs import write_config

from fesloop.analysis import tuning
from fesloop.controllers.pid import DEFAULT_HIP_GAINS, DEFAULT_KNEE_GAINS, JointGains
from fesloop.leg import equations as eq
from fesloop.leg import parameter_vector
from fesloop.leg.effects import effect_arrays
from fesloop.leg.integrator import net_torques
from fesloop.nodes.config import load_session
from fesloop.nodes.offline import run_offline

DEG = math.radians
KNEE_SINE_MEAN = DEG(22.5)          # write_config's knee sine: 5 -> 40 deg
SMALL_STEP = ('[reference.knee]\ntype = "step"\ninitial_deg = 22.5\nfinal_deg = 25.5\nat_s = 15.0\n')


def knee_config(directory, name, gains: JointGains | None = None, *, duration_s=20.0, reference=None,
                initial_knee_deg=None, controller_extra=""):
    """write_config's knee sine PID session (co_contraction 0), optionally with knee gains,
    another [reference.knee] table or another initial knee angle."""
    extra = controller_extra
    if gains is not None:
        extra += f"\n[controller.knee]\nkp = {gains.kp!r}\nki = {gains.ki!r}\nkd = {gains.kd!r}\n"
    path = write_config(directory, name, duration_s=duration_s, recorder=False, extra=extra)
    text = path.read_text(encoding="utf-8")
    if reference is not None:
        sine = '[reference.knee]\ntype = "sine"\nmin_deg = 5.0\nmax_deg = 40.0\nfrequency_hz = 0.25\n'
        assert sine in text
        text = text.replace(sine, reference)
    if initial_knee_deg is not None:
        text = text.replace("initial_knee_deg = 5.0", f"initial_knee_deg = {initial_knee_deg}")
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("tune")


@pytest.fixture(scope="module")
def knee_sine(work):
    return knee_config(work, "knee_sine")


@pytest.fixture(scope="module")
def tuned(knee_sine):
    """`tune_session` on the knee sine: the knee's proposed gains, hip under its defaults."""
    return tuning.tune_session(load_session(knee_sine), ("knee",))


def tracking(path):
    """Knee error (deg) of the nonlinear closed loop, the time (s) and the knee angle (deg)."""
    result = run_offline(load_session(path))
    error = np.degrees(result.reference[:, 1] - result.measured[:, 1])
    return result.time, error, np.degrees(result.measured[:, 1]), np.degrees(result.measured[:, 0])


def tremor_deg(time, knee_deg, *, after_s=4.0, above_hz=1.5):
    """RMS (deg) of the knee angle's spectrum above `above_hz` after `after_s`: the 0.25 Hz sine
    and its first harmonics lie below, an oscillation near the loop's crossover above."""
    y = knee_deg[time >= after_s]
    spectrum = np.fft.rfft(y - y.mean())
    frequency = np.fft.rfftfreq(y.size, time[1] - time[0])
    return float(np.sqrt(2.0 * np.sum(np.abs(spectrum[frequency > above_hz]) ** 2)) / y.size)


# --- the linear model -------------------------------------------------------------------------------

@pytest.mark.parametrize("co_contraction", [0.0, 0.1])
def test_linear_model_is_the_jacobian_of_the_compiled_model(default_subject, co_contraction):
    """Analytic M, K, B, G against central differences of net_torques + accelerations (the
    integrator's own functions) at the hold activations, both joints free."""
    hip, knee = DEG(5.0), KNEE_SINE_MEAN
    leg = tuning.linearise(default_subject, hip, knee, co_contraction=co_contraction)
    p = parameter_vector(default_subject)
    arrays = effect_arrays(default_subject)

    def activations(u_hip, u_knee):
        a = np.full(4, co_contraction)
        for index, u in ((0, u_hip), (2, u_knee)):
            a[index] += max(u, 0.0)
            a[index + 1] += max(-u, 0.0)
        return a

    hold = (leg.joint("hip").hold_net, leg.joint("knee").hold_net)

    def acceleration(q, v, u):
        x = np.zeros(12 + arrays.n_states)
        x[0:2], x[2:4] = q, v
        torques = net_torques(p, arrays.codes, arrays.par_offsets, arrays.state_offsets, arrays.params, x,
                              activations(*u), 0.0, 0.0)
        return np.array(eq.accelerations(p, q[0], q[1], v[0], v[1], *torques))

    q0, v0, u0 = np.array([hip, knee]), np.zeros(2), np.array(hold)
    assert np.max(np.abs(acceleration(q0, v0, u0))) < 1e-9        # the hold activations hold the pose
    h = 1e-6
    jac_q, jac_v, jac_u = np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2))
    for i in range(2):
        d = np.zeros(2)
        d[i] = h
        jac_q[:, i] = (acceleration(q0 + d, v0, u0) - acceleration(q0 - d, v0, u0)) / (2 * h)
        jac_v[:, i] = (acceleration(q0, v0 + d, u0) - acceleration(q0, v0 - d, u0)) / (2 * h)
        jac_u[:, i] = (acceleration(q0, v0, u0 + d) - acceleration(q0, v0, u0 - d)) / (2 * h)
    minv = np.linalg.inv(leg.mass)
    np.testing.assert_allclose(-minv @ leg.stiffness, jac_q, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(-minv @ np.diag(leg.damping), jac_v, rtol=1e-5, atol=1e-5)
    # the hold's muscle is the one the (constant) reference needs, so G is the slope at the hold
    np.testing.assert_allclose(minv @ np.diag(leg.gain), jac_u, rtol=1e-5, atol=1e-5)
    knee_mech = leg.joint("knee")
    assert knee_mech.muscle == "knee_flexor" and knee_mech.hold_net > 0      # gravity pulls the shank down
    assert leg.joint("hip").muscle == "hip_extensor" and leg.joint("hip").hold_net < 0
    assert knee_mech.stiffness == pytest.approx(knee_mech.stiffness_gravity + knee_mech.stiffness_passive
                                                + knee_mech.stiffness_active)
    assert knee_mech.damping == pytest.approx(knee_mech.damping_passive + knee_mech.damping_active)


def test_locked_plant_is_the_textbook_transfer_function(default_subject):
    """G / (M s^2 + B s + K) * w^2 / (s + w)^2 * pade(d + T/2, 3), built here from tfs; and the
    coupled plant (hip under its PID) has the same DC gain: the hip's integral holds it."""
    leg = tuning.linearise(default_subject, 0.0, KNEE_SINE_MEAN, sample_period_s=0.01)
    m = leg.joint("knee")
    num, den = control.pade(0.030 + 0.005, 3)
    expected = (control.tf([m.gain], [m.inertia, m.damping, m.stiffness])
                * control.tf([9.4 ** 2], [1.0, 2 * 9.4, 9.4 ** 2]) * control.tf(num, den))
    locked = tuning.joint_plant(leg, "knee")
    omega = np.logspace(-1, 2, 50)
    np.testing.assert_allclose(np.squeeze(control.frequency_response(locked, omega).complex),
                               np.squeeze(control.frequency_response(expected, omega).complex), rtol=1e-8)
    coupled = tuning.joint_plant(leg, "knee", other_gains=DEFAULT_HIP_GAINS, tau=0.025)
    assert control.dcgain(coupled) == pytest.approx(m.gain / m.stiffness, rel=1e-6)


def test_configured_margins_match_stability_margins_computed_here(tuned):
    """The printed margins of the configured gains against control.stability_margins of
    L = C P with C = kp + ki/s + kd s/(tau s + 1) built from transfer functions here."""
    knee = tuned.joints["knee"]
    g = knee.configured
    assert (g.kp, g.ki, g.kd) == (DEFAULT_KNEE_GAINS.kp, DEFAULT_KNEE_GAINS.ki, DEFAULT_KNEE_GAINS.kd)
    tau = 0.02 + 0.01 / 2          # derivative_filter_s + T/2
    assert knee.tau == pytest.approx(tau)
    controller = control.tf([g.kp], [1]) + control.tf([g.ki], [1, 0]) + control.tf([g.kd, 0], [tau, 1])
    with np.errstate(over="ignore", invalid="ignore"):
        gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(controller * knee.plant)
    metrics = knee.configured_metrics
    assert metrics.gain_margin_db == pytest.approx(20 * math.log10(gm), rel=1e-6)
    assert metrics.phase_margin_deg == pytest.approx(pm, rel=1e-6)
    assert metrics.crossover_rad_s == pytest.approx(wgc, rel=1e-6)
    assert metrics.phase_crossover_rad_s == pytest.approx(wpc, rel=1e-6)
    # and the closed loop's step response: T = P (kp + ki/s) / (1 + P C), written as the
    # feedback of P Cpi through 1 + Cd / Cpi so that no integrator sits outside the loop
    pi = control.tf([g.kp, g.ki], [1, 0])
    derivative = control.tf([g.kd, 0, 0], np.polymul([tau, 1], [g.kp, g.ki]))
    info = control.step_info(control.feedback(knee.plant * pi, 1 + derivative))
    assert metrics.rise_time_s == pytest.approx(info["RiseTime"], rel=0.02)
    assert metrics.overshoot_pct == pytest.approx(info["Overshoot"], rel=0.05, abs=0.2)


def test_the_linear_analysis_explains_the_gains_found_by_simulation(default_subject):
    """controllers/pid.py: kp 2-4 /rad oscillates without co-contraction; with 0.1 the knee takes
    1.5/2.0/0.3. Measured: c 0: default GM 7.4 dB, PM 89 deg; 3/3/0.3 GM -8.6 dB (unstable);
    c 0.1: damping ratio 0.40 -> 0.95, 1.5/2/0.3 GM 4.3 dB PM 45 deg, 3/3/0.3 GM 0.5 dB."""
    results = {}
    for c, hip in ((0.0, DEFAULT_HIP_GAINS), (0.1, JointGains(0.1, 2.0, 0.15))):
        leg = tuning.linearise(default_subject, 0.0, KNEE_SINE_MEAN, co_contraction=c)
        plant = tuning.joint_plant(leg, "knee", other_gains=hip, tau=0.025)
        results[c] = (leg.joint("knee"), {gains: tuning.loop_metrics(plant, JointGains(*gains), 0.025)
                                          for gains in ((0.2, 0.7, 0.09), (1.5, 2.0, 0.3), (3.0, 3.0, 0.3),
                                                        (2.0, 0.7, 0.09), (4.0, 0.7, 0.09))})
    mech0, loops0 = results[0.0]
    mech1, loops1 = results[0.1]
    assert mech1.damping_ratio > 2 * mech0.damping_ratio        # 0.95 vs 0.40
    assert loops0[(0.2, 0.7, 0.09)].stable and loops0[(0.2, 0.7, 0.09)].gain_margin_db > 6.0
    for gains in ((2.0, 0.7, 0.09), (4.0, 0.7, 0.09), (3.0, 3.0, 0.3), (1.5, 2.0, 0.3)):
        assert not loops0[gains].stable and loops0[gains].gain_margin_db < 0.0
    assert loops1[(1.5, 2.0, 0.3)].stable and loops1[(1.5, 2.0, 0.3)].phase_margin_deg > 40.0
    assert 0.0 < loops1[(3.0, 3.0, 0.3)].gain_margin_db < 2.0   # on the edge: the nonlinear leg rings


# --- the proposal, on the nonlinear leg -------------------------------------------------------------

def test_proposed_gains_meet_the_margins_on_the_linear_model(tuned):
    knee = tuned.joints["knee"]
    m = knee.proposed_metrics
    assert m.stable
    assert m.gain_margin_db >= tuning.MIN_GAIN_MARGIN_DB - 1e-6
    assert m.phase_margin_deg >= tuning.MIN_PHASE_MARGIN_DEG - 1e-6
    # measured 0.262/0.699/0.102 (the simulation found 0.2/0.7/0.09): the same family
    assert 0.1 < knee.proposed.kp < 0.6 and 0.3 < knee.proposed.ki < 1.5 and 0.03 < knee.proposed.kd < 0.3


def test_proposed_gains_track_the_knee_sine_on_the_nonlinear_leg(work, tuned):
    """run_offline with the proposed knee gains: bounded error, RMS at least as good as the
    simulation-found defaults, no growing oscillation, no ringing near the crossover.
    Measured: RMS 10.3 deg (defaults 11.1), max 15.8 deg, first/last third 15.8/14.8 deg,
    tremor 0.04 deg (3/3/0.3: 7.0 deg)."""
    time, error, knee, hip = tracking(knee_config(work, "proposed", tuned.joints["knee"].proposed))
    _, default_error, _, _ = tracking(knee_config(work, "defaults"))
    assert np.all(np.isfinite(error))
    rms, default_rms = float(np.sqrt(np.mean(error ** 2))), float(np.sqrt(np.mean(default_error ** 2)))
    assert np.max(np.abs(error)) < 20.0                  # the sine spans 35 deg
    assert rms < 11.0 and rms <= 1.02 * default_rms
    third = error.size // 3
    assert np.max(np.abs(error[-third:])) <= 1.05 * np.max(np.abs(error[:third]))
    assert tremor_deg(time, knee) < 0.2
    assert np.max(np.abs(hip)) < 6.0                     # the hip, held at 0 by its PID, is pulled ~4 deg
    # the gains the linear model calls (nearly) unstable do ring on the nonlinear leg
    time, _, knee, _ = tracking(knee_config(work, "ringing", JointGains(3.0, 3.0, 0.3)))
    assert tremor_deg(time, knee) > 1.0


def test_linear_step_agrees_with_the_nonlinear_small_step(work, tuned):
    """A 3 deg knee step at the operating point after 15 s of settling: 10-90 % rise time
    within a factor of 2 of the linear model's (measured 0.69 s vs 0.69 s), overshoot small on
    both (measured 2.7 % vs 2.3 %)."""
    knee = tuned.joints["knee"]
    path = knee_config(work, "small_step", knee.proposed, duration_s=22.0, reference=SMALL_STEP,
                       initial_knee_deg=22.5)
    result = run_offline(load_session(path))
    t, y = result.time, np.degrees(result.measured[:, 1])
    before = y[(t >= 14.0) & (t < 15.0)]
    assert np.ptp(before) < 0.1                          # settled before the step
    rise = y[t >= 15.0] - before.mean()
    after = t[t >= 15.0] - 15.0
    final = float(np.mean(rise[-100:]))
    assert final == pytest.approx(3.0, abs=0.1)
    nonlinear_rise = after[np.argmax(rise >= 0.9 * final)] - after[np.argmax(rise >= 0.1 * final)]
    nonlinear_overshoot = 100.0 * (rise.max() - final) / final
    linear = knee.proposed_metrics
    assert 0.5 < nonlinear_rise / linear.rise_time_s < 2.0
    assert nonlinear_overshoot < 15.0 and linear.overshoot_pct < 15.0


# --- the command ------------------------------------------------------------------------------------

def test_cli_prints_the_table_and_writes_json_and_figures(work, knee_sine, tuned):
    out, figures = work / "tune.json", work / "figures"
    run = cli("tune", knee_sine, "--joint", "knee", "--json", out, "--plot", figures)
    assert run.returncode == 0, run.stderr
    assert "proposed" in run.stdout and "configured" in run.stdout and "GM dB" in run.stdout
    data = json.loads(out.read_text(encoding="utf-8"))
    assert {"config", "subject", "rate_hz", "method", "co_contraction", "operating_point_deg", "joints"} <= set(data)
    knee = data["joints"]["knee"]
    assert set(knee) == {"plant", "proposed", "configured"}
    for side in ("proposed", "configured"):
        assert set(knee[side]["gains"]) == {"kp", "ki", "kd"}
        assert {"gain_margin_db", "phase_margin_deg", "crossover_rad_s", "crossover_hz", "bandwidth_rad_s",
                "bandwidth_hz", "rise_time_s", "overshoot_pct", "stable"} <= set(knee[side]["metrics"])
    assert {"inertia", "stiffness", "damping", "gain", "muscle", "delay"} <= set(knee["plant"])
    assert data["operating_point_deg"]["knee"] == pytest.approx(22.5, abs=1e-6)
    # deterministic: the command found what tuning.tune found
    proposed = tuned.joints["knee"].proposed
    assert knee["proposed"]["gains"] == {"kp": proposed.kp, "ki": proposed.ki, "kd": proposed.kd}
    assert knee["configured"]["metrics"]["phase_margin_deg"] == pytest.approx(
        tuned.joints["knee"].configured_metrics.phase_margin_deg, rel=1e-9)
    for side in ("proposed", "configured"):
        metrics = knee[side]["metrics"]  # the crossover in Hz is the one in rad/s, not a second finding
        assert metrics["crossover_hz"] == pytest.approx(metrics["crossover_rad_s"] / (2 * math.pi), rel=1e-12)
        assert all(isinstance(v, float) and math.isfinite(v) for v in knee[side]["gains"].values())
    # the figures, read back by matplotlib's PNG reader (the one tune run of the suite:
    # test_command_outputs leaves tune's files to this test)
    assert sorted(p.name for p in figures.iterdir()) == ["bode.png", "step.png"]
    for path in figures.iterdir():
        image = imread(path)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100, path
        assert image[..., :3].std() > 0.01, f"{path}: the figure is blank"


@pytest.mark.parametrize("extra, key", [
    ("\n[controller.knee]\nkp = -1.0\n", "kp"),
    ("\n[controller.knee]\nkpp = 1.0\n", "kpp"),
    ("\n[reference.hip]\ntype = \"sine\"\nmin_deg = 5.0\n", "max_deg"),
])
def test_bad_config_exits_2_naming_the_key(work, capsys, extra, key):
    from fesloop.cli import main

    path = knee_config(work, f"bad_{key}", controller_extra=extra)
    assert main(["tune", str(path), "--joint", "knee"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and "Traceback" not in err


def test_a_controller_without_pid_exits_2_naming_the_type(work, capsys, monkeypatch):
    from fesloop.cli import main

    (work / "bang_bang.py").write_text(
        "import numpy as np\n\n"
        "class BangBang:\n"
        "    def reset(self):\n        pass\n\n"
        "    def update(self, t, state, reference, dt):\n"
        "        return np.array([0.0, 0.0, float(state.knee_angle < reference.knee_angle), 0.0])\n",
        encoding="utf-8")
    monkeypatch.syspath_prepend(str(work))
    path = knee_config(work, "not_pid")
    path.write_text(path.read_text(encoding="utf-8").replace('type = "pid"', 'type = "bang_bang:BangBang"'),
                    encoding="utf-8")
    assert main(["tune", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: controller.type: expected" in err and "bang_bang:BangBang" in err
