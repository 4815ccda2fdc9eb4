"""Impedance control of R emulating H1-H3 (SPEC 5, issue 7): the claims, each against a check."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from golfswing_ocp.cli import main
from golfswing_ocp.errors import InputError
from golfswing_ocp.impedance import (
    CONTROLLER_STATE,
    analyse_velocity_loop,
    arm_inertia,
    build_controller,
    compare_swings,
    design_kalman,
    design_pi,
    emulate,
    emulation_report,
    load_impedance_config,
    with_options,
)
from golfswing_ocp.model import build_model, parameter_vector
from golfswing_ocp.params import ProblemFileError, find_problem, load_subject
from golfswing_ocp.sensors import sample_swing
from golfswing_ocp.simulate import initial_state, simulate

ARM_BOUND_DEG = 1.0  # SPEC 5: an independent model of this loop reaches 0.4-0.6 deg


@pytest.fixture(scope="module")
def config():
    return load_impedance_config("impedance_R")


@pytest.fixture(scope="module")
def robot():
    return load_subject("R")


@pytest.fixture(scope="module")
def reports(config, robot):
    """The default loop (noise, friction compensation) and the replay baseline for H1-H3."""
    return {
        g: emulation_report(load_subject(g), robot, config, noise=True, seed=1) for g in ("H1", "H2", "H3")
    }


# --------------------------------------------------------------------------------------------
# The reconstruction of the club's reaction (Eqs. 36, 41) and its use in the loop
# --------------------------------------------------------------------------------------------
def test_reconstructed_reaction_is_club_torque_less_friction(config, robot):
    """Noise-free, exact angles and acceleration: F_r L1 + N_r = club torque on arm + c beta'."""
    swing = simulate(robot)
    data = sample_swing(swing, replace(config.sensors, force_sampling="point"))
    idx = np.rint(data["t"] / swing.meta["dt"]).astype(int)
    model = build_model("hard")
    x, u = swing.x[idx], swing.u[idx]
    alpha = np.array(model.f.map(idx.size)(x.T, u.T, swing.p))[4]
    ctrl = build_controller(load_subject("H1"), robot, config)
    F_r, N_r = (
        np.array(v).ravel()
        for v in ctrl.reaction.map(idx.size)(x[:, 1], alpha, data["Fn"], data["TX"], data["TY"])
    )
    club_torque = np.array(model.loads.map(idx.size)(x.T, u.T, swing.p)[0]).ravel()
    friction_on_arm = -robot.wrist.c * x[:, 5]
    lhs = F_r * robot.arm.a1 + N_r
    assert np.abs(friction_on_arm).max() > 0.3  # the friction is there to be missed (N m)
    np.testing.assert_allclose(lhs, club_torque - friction_on_arm, atol=1e-9 * np.abs(club_torque).max())


def test_in_loop_reconstruction_is_exact_but_for_the_acceleration_estimate(config, robot):
    """In the closed loop (noise-free), the controller's F_r L1 + N_r per tick matches the period
    mean of the model's club torque plus c beta'; what is left is the sensor body's
    ms L1^2 (alpha_hat - alpha), alpha the true period-mean acceleration."""
    run = emulate(load_subject("H1"), robot, config, rng=None)
    model, p = build_model("hard"), parameter_vector(robot)
    m = round(config.sensors.sample_time / robot.swing.dt)
    n = run.t.size - 1
    u = np.vstack([run.tau[:n], np.zeros(n)])
    torque = (
        np.array(model.loads.map(n)(run.x[1 : n + 1].T, u, p)[0]).ravel()
        + robot.wrist.c * run.x[1 : n + 1, 5]
    )
    k = np.arange(1, run.t_ticks.size)
    k = k[m * k <= n]
    period_mean = torque[: m * k[-1]].reshape(-1, m).mean(axis=1)[k - 1]
    alpha_true = (run.x[m * k, 4] - run.x[m * (k - 1), 4]) / config.sensors.sample_time
    rec = run.ticks["arm_torque"][k]
    corrected = rec + robot.club.ms * robot.arm.a1**2 * (run.ticks["alpha_hat"][k] - alpha_true)
    peak = np.abs(period_mean).max()
    assert peak > 5.0
    assert np.sqrt(np.mean((rec - period_mean) ** 2)) < 0.05 * peak
    assert np.abs(corrected - period_mean).max() < 0.02 * peak
    assert np.abs(corrected - period_mean).max() < 0.3 * np.abs(rec - period_mean).max()


def test_controller_function_is_the_loop(config, robot):
    """Fed the logged measurements, the controller Function alone reproduces every command."""
    golfer = load_subject("H2")
    ctrl = build_controller(golfer, robot, config)
    assert ctrl.step.name_in() == ["Ts", "theta_counts", "beta_counts", "Fn", "TX", "TY", "tau1h", "z"]
    assert ctrl.step.name_out() == ["omega_ref", "z_next"]
    assert ctrl.step.size1_in(7) == len(CONTROLLER_STATE)
    assert ctrl.step.is_a("SXFunction")  # a pure expression graph: C code generation takes it as is
    run = emulate(golfer, robot, config, rng=np.random.default_rng(3))
    log = run.ticks
    z = ctrl.init(log["theta_counts"][0], log["beta_counts"][0])
    commands = []
    for i, t in enumerate(run.t_ticks):
        w, z = ctrl.step(config.sensors.sample_time, log["theta_counts"][i], log["beta_counts"][i],
                         log["Fn"][i], log["TX"][i], log["TY"][i], golfer.torque(t), z)  # fmt: skip
        commands.append(float(w))
    np.testing.assert_allclose(commands, log["omega_ref"], rtol=1e-12, atol=1e-12)


def test_controller_integrates_eq35_analytically(config, robot):
    """No club load, the arm at rest on its estimate: one tick adds Ts/J1h (tau1h + f_gh(theta)),
    with f_gh = -m1 l1 g sin(alpha) cos(theta) the arm's own gravity torque (paper Eq. 29)."""
    golfer = load_subject("H2")
    tilted = replace(golfer, swing=replace(golfer.swing, plane_inclination=math.radians(30.0)))
    cfg = with_options(config, force_sample="newest", friction_compensation=False)
    ctrl = build_controller(tilted, robot, cfg)
    Ts, n_rev = cfg.sensors.sample_time, cfg.sensors.resolver_counts_per_rev
    for counts in (1000, 17066, 40000):
        theta = counts * 2 * math.pi / n_rev
        z = np.array(ctrl.init(counts, 0)).ravel()
        w, _ = ctrl.step(Ts, counts, 0, 0.0, 0.0, 0.0, 3.0, z)
        g0 = tilted.swing.gravity * math.sin(math.radians(30.0))
        f_gh = -tilted.arm.m1 * tilted.arm.l1 * g0 * math.cos(theta)
        assert float(w) == pytest.approx(Ts / tilted.arm.J1 * (3.0 + f_gh), rel=1e-12)


# --------------------------------------------------------------------------------------------
# The paper's claim, and the loop's timing
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("golfer", ["H1", "H2", "H3"])
def test_default_loop_follows_the_golfer(reports, golfer):
    s, _ = reports[golfer]
    assert s["noise"] and s["friction_compensation"]
    assert s["max_abs_error_theta_deg"] <= ARM_BOUND_DEG
    assert s["max_abs_error_beta_deg"] <= 2 * ARM_BOUND_DEG
    assert s["robot_head_speed_m_s"] == pytest.approx(s["golfer_head_speed_m_s"], rel=0.02)
    assert s["robot_impact_time_s"] == pytest.approx(s["golfer_impact_time_s"], abs=2e-3)


def test_replay_baseline_is_clearly_worse(reports):
    for g in ("H1", "H2"):
        s, _ = reports[g]
        assert s["replay_max_abs_error_theta_deg"] > 10 * s["max_abs_error_theta_deg"]
        assert s["replay_max_abs_error_theta_deg"] > 10.0
    s3, _ = reports["H3"]  # H3's arm is closest to the robot's
    assert 1.0 < s3["replay_max_abs_error_theta_deg"] < 5.0
    assert s3["replay_max_abs_error_theta_deg"] > 3 * s3["max_abs_error_theta_deg"]
    ordered = [reports[g][0]["replay_max_abs_error_theta_deg"] for g in ("H1", "H2", "H3")]
    assert ordered == sorted(ordered, reverse=True)  # the heavier the golfer's arm, the worse


def test_identity_golfer_with_the_robots_arm(config, robot):
    """Emulating R's own arm under R's torque gives R's open-loop swing (catches timing errors)."""
    s, curves = emulation_report(robot, robot, config, noise=True, seed=2)
    own = simulate(robot)
    err = compare_swings(own.t, own.x, curves["robot"].t, curves["robot"].x)
    assert np.degrees(np.abs(err["theta"]).max()) <= ARM_BOUND_DEG
    assert s["robot_impact_time_s"] == pytest.approx(own.impact_time, abs=2e-3)
    assert s["robot_head_speed_m_s"] == pytest.approx(own.head_speed, rel=0.02)


def _ideal(config, robot, rate_hz):
    """A stiff P velocity loop (deadbeat-like, kp ~ J_free / dt) and a resolution of 2^24 counts,
    with the Kalman filter kept as designed (same weights per count of the default resolver)."""
    counts = 2**24
    sensors = replace(config.sensors, resolver_counts_per_rev=counts, encoder_counts_per_rev=counts,
                      sample_rate_hz=rate_hz)  # fmt: skip
    kalman = replace(
        config.kalman, measurement_sigma_counts=config.kalman.measurement_sigma_counts * counts / 51200
    )
    kp = arm_inertia(robot, "free") / robot.swing.dt
    return replace(
        with_options(config, sensors=sensors, driver=replace(config.driver, kp=kp, ki=0.0)), kalman=kalman
    )


def test_ideal_loop_error_is_the_hold_error(config, robot):
    """With a stiff loop and no quantisation the only error left is the sampling's: it is below
    half a controller period of arm travel and halves with the period (first order in Ts)."""
    golfer = load_subject("H1")
    errs = {}
    for rate in (1000.0, 2000.0):
        s, curves = emulation_report(golfer, robot, _ideal(config, robot, rate), noise=False)
        errs[rate] = s["max_abs_error_theta_deg"]
        omega_max = np.abs(curves["golfer"].x[:, 4]).max()
    assert errs[1000.0] <= math.degrees(omega_max * 1e-3 / 2)
    assert 1.6 < errs[1000.0] / errs[2000.0] < 2.6


def test_friction_compensation_helps(config, robot, reports):
    off = with_options(config, friction_compensation=False)
    for g in ("H1", "H3"):
        s_off, _ = emulation_report(load_subject(g), robot, off, noise=True, seed=1)
        s_on = reports[g][0]
        assert s_off["max_abs_error_theta_deg"] > 1.5 * s_on["max_abs_error_theta_deg"]
        assert s_off["max_abs_error_beta_deg"] > 1.5 * s_on["max_abs_error_beta_deg"]


def test_point_sampling_aliases(config, robot, reports):
    """Point samples alias the driver's 1 kHz ripple: several degrees instead of a fraction."""
    s_pt, _ = emulation_report(
        load_subject("H1"), robot, with_options(config, force_sampling="point"), seed=1
    )
    s_avg = reports["H1"][0]
    assert s_pt["max_abs_error_theta_deg"] > 1.5
    assert s_pt["max_abs_error_theta_deg"] > 5 * s_avg["max_abs_error_theta_deg"]


# --------------------------------------------------------------------------------------------
# Designs (python-control) against independent checks
# --------------------------------------------------------------------------------------------
def test_kalman_gain_is_the_limit_of_the_time_varying_filter(config):
    kd = design_kalman(config.sensors, config.kalman)
    Ts = config.sensors.sample_time
    A, C = kd.A, kd.C
    G = np.array([[Ts**2 / 2], [Ts]])
    Q = config.kalman.accel_sigma**2 * (G @ G.T)
    R = (config.kalman.measurement_sigma_counts * 2 * math.pi / 51200) ** 2
    P = np.eye(2)  # the Riccati recursion from any start converges to the steady state
    for _ in range(5000):
        P = A @ P @ A.T + Q
        K = P @ C.T / (C @ P @ C.T + R)
        P = (np.eye(2) - K @ C) @ P
    np.testing.assert_allclose(kd.M, K.ravel(), rtol=1e-6)
    assert np.all(np.abs(kd.poles) < 1)
    assert 50.0 < kd.bandwidth_hz < 300.0


def test_pi_gains_come_from_the_design(config, robot):
    kp, ki = design_pi(arm_inertia(robot, "locked"), crossover_hz=50.0, zero_ratio=4.0)
    assert config.driver.kp == pytest.approx(kp, rel=0.01)
    assert config.driver.ki == pytest.approx(ki, rel=0.01)
    for a in analyse_velocity_loop(robot, config.driver):
        assert a.stable
        assert 40.0 < a.bandwidth_hz < 80.0
        assert a.phase_margin_deg > 60.0
        assert a.gain_margin_db > 20.0


def _p_loop_torque(robot, kp, n=300):
    """The nonlinear plant (model.step) at the free-wrist point under a P velocity loop."""
    model, p = build_model("hard"), parameter_vector(robot)
    x = initial_state(robot)
    x[1] = 0.0  # the club in line with the arm, the analysis' 'free' point
    peak = 0.0
    for k in range(n):
        tau = kp * (1.0 - x[4])
        x = np.array(model.step(x, np.tile([[tau], [0.0]], (1, 3)), p, robot.swing.dt)).ravel()
        if k >= n - 50:
            peak = max(peak, abs(tau)) if math.isfinite(tau) else math.inf
    return peak


def test_stability_verdict_matches_the_nonlinear_plant(config, robot):
    stable, unstable = replace(config.driver, kp=2000.0, ki=0.0), replace(config.driver, kp=2800.0, ki=0.0)
    assert all(a.stable for a in analyse_velocity_loop(robot, stable))
    verdict = {a.point: a.stable for a in analyse_velocity_loop(robot, unstable)}
    assert verdict == {"locked": True, "free": False}
    assert _p_loop_torque(robot, 2000.0) < 10.0
    assert _p_loop_torque(robot, 2800.0) > 1e3


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------
def test_unstable_gains_are_refused(config, robot):
    bad = with_options(config, driver=replace(config.driver, kp=2800.0, ki=0.0))
    with pytest.raises(ProblemFileError, match=r"driver\.kp_n_m_s_rad.*unstable.*wrist free"):
        emulate(load_subject("H1"), robot, bad)


def test_non_positive_virtual_inertia_is_refused(config, robot, tmp_path):
    golfer = load_subject("H1")
    for J in (0.0, -0.1):
        with pytest.raises(InputError, match="J1h must be positive"):
            build_controller(replace(golfer, arm=replace(golfer.arm, J1=J)), robot, config)
    text = find_problem("H1").read_text().replace('inertia_rule = "uniform_rod"', "inertia_kg_m2 = 0.0")
    path = tmp_path / "H1_bad.toml"
    path.write_text(text)
    (tmp_path / "club_robot.toml").write_text(find_problem("club_robot").read_text())
    with pytest.raises(ProblemFileError, match="inertia_kg_m2.*positive"):
        load_subject(path)


def test_golfer_with_another_club_is_refused(config, robot):
    golfer = load_subject("H1")
    other = replace(golfer, club=replace(golfer.club, ms=0.0))
    with pytest.raises(InputError, match="same club"):
        build_controller(other, robot, config)


def test_config_for_another_robot_is_refused(config, robot):
    with pytest.raises(ProblemFileError, match="robot"):
        emulate(load_subject("H1"), replace(robot, name="R2"), config)


def test_bad_impedance_file_names_file_line_key(tmp_path):
    text = find_problem("impedance_R").read_text()
    path = tmp_path / "imp.toml"
    path.write_text(text.replace("friction_compensation = true", "friction_compensation = 1"))
    with pytest.raises(ProblemFileError, match=r"line \d+.*controller\.friction_compensation.*true or false"):
        load_impedance_config(path)
    path.write_text(text.replace("[kalman]", "[kalman]\nq = 1"))
    with pytest.raises(ProblemFileError, match="kalman.q.*unknown"):
        load_impedance_config(path)


def test_cli_json_and_unknown_golfer(capsys):
    assert main(["emulate", "H3", "--no-noise", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    keys = ["max_abs_error_theta_deg", "max_abs_error_beta_deg", "rms_error_theta_deg", "rms_error_beta_deg",
            "replay_max_abs_error_theta_deg", "replay_max_abs_error_beta_deg",
            "golfer_head_speed_m_s", "robot_head_speed_m_s"]  # fmt: skip
    for key in keys:
        assert math.isfinite(out[key])
    assert out["noise"] is False and out["friction_compensation"] is True
    assert main(["emulate", "H9"]) == 2
    assert "no such problem file" in capsys.readouterr().err
