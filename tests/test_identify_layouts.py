"""Identification on any club the model supports (issue 20, section 1): the clamped club's modes
from the model's own eigen-solve, d1...dN and f1...fN, logs from any club made by a finer
computation than the fit, and a closed loop's driver modelled inside each logged period."""

import math

import casadi as ca
import numpy as np
import pytest

from golfswing_ocp.errors import InputError
from golfswing_ocp.identify import identify_swing, load_identify_settings
from golfswing_ocp.identify_engine import _driver_torques, apply_unknowns, clamped_modes, nominal_unknowns
from golfswing_ocp.identify_synthetic import load_synthetic_settings, synthetic_log, synthetic_swing_log
from golfswing_ocp.impedance import emulate, load_impedance_config
from golfswing_ocp.model import Layout, club_modes, model_for, parameter_vector
from golfswing_ocp.params import load_subject


@pytest.fixture(scope="module")
def cfg():
    return load_synthetic_settings()


@pytest.fixture(scope="module")
def settings():
    return load_identify_settings()


def _sym(p, prefix):
    lay = Layout.of(p)
    n, at = lay.n_modes, lay.param_index
    idx = range(1, n + 1)
    return np.array([[p[at(f"{prefix}{min(i, j)}{max(i, j)}")] for j in idx] for i in idx])


def _with_sym(p, prefix, A):
    p, at = p.copy(), Layout.of(p).param_index
    for i in range(A.shape[0]):
        for j in range(i, A.shape[0]):
            p[at(f"{prefix}{i + 1}{j + 1}")] = A[i, j]
    return p


@pytest.mark.parametrize("name", ["R_tapered", "R_stiffened_3modes"])
def test_clamped_modes_are_the_shaft_solves_frequencies(name):
    """The eigen-solve of the model's (Bq, EI k) against modes.py's own solve of the shaft (the
    frequency equation of a clamped beam with a tip mass, or the tapered profile's)."""
    subject = load_subject(name)
    omega, V = clamped_modes(parameter_vector(subject))
    assert omega == pytest.approx(club_modes(subject.club).omega, rel=1e-8)
    assert V.T @ _sym(parameter_vector(subject), "Bq") @ V == pytest.approx(np.eye(omega.size), abs=1e-10)


def test_a_frequency_moves_its_own_mode_only_when_the_modes_are_coupled():
    """Coupled assumed modes (a congruence T^T Bq T, T^T k T of the 3-mode club: the same
    frequencies, no diagonal matrix): f2 set to 60 Hz gives eigenvalues (f1, 60, f3) and every
    mode shape unchanged; the diagonal formula EI k_ii / Bq_ii misreads these modes."""
    p = parameter_vector(load_subject("R_stiffened_3modes"))
    T = np.array([[1.0, 0.3, -0.2], [0.1, 1.0, 0.25], [-0.15, 0.2, 1.0]])
    pc = _with_sym(_with_sym(p, "Bq", T.T @ _sym(p, "Bq") @ T), "k", T.T @ _sym(p, "k") @ T)
    f0 = clamped_modes(p)[0] / (2 * math.pi)
    assert nominal_unknowns(pc, ("f1", "f2", "f3")) == pytest.approx(f0, rel=1e-9)
    EI = p[Layout.of(p).param_index("EI")]
    diagonal = np.sqrt(EI * np.diag(_sym(pc, "k")) / np.diag(_sym(pc, "Bq"))) / (2 * math.pi)
    assert np.max(np.abs(diagonal / f0 - 1)) > 0.05  # the formula this replaces is wrong here
    q = apply_unknowns(pc, ("f2",), [60.0])
    assert clamped_modes(q)[0] / (2 * math.pi) == pytest.approx([f0[0], 60.0, f0[2]], rel=1e-9)
    V0, V1 = clamped_modes(pc)[1], clamped_modes(q)[1]
    assert np.abs(V0.T @ _sym(pc, "Bq") @ V1) == pytest.approx(np.eye(3), abs=1e-9)


def test_f1_is_fitted_on_a_tapered_club_from_a_finer_log(cfg, settings):
    """The coupled-profile club R_tapered, its first clamped frequency 6.52 Hz, the truth 6.8 Hz;
    the log simulated at 1e-5 s, the fit at 1e-4 s: f1 comes out within 1e-4 (the step's model
    error), far inside the 4 % it had to move."""
    subject = load_subject("R_tapered")
    truth = {"c": 0.045, "d1": 0.35, "f1": 6.8}
    start = nominal_unknowns(parameter_vector(subject), ("f1",))[0]
    assert abs(start / truth["f1"] - 1) > 0.04
    cols, meta = synthetic_swing_log(subject, truth, cfg.sensor, None, noise_free=True, dt=cfg.log_dt)
    fit = identify_swing(synthetic_log(cols, meta), settings.with_params(("c", "d1", "f1")))
    assert fit.converged and not fit.unidentifiable
    assert fit.fit_values["f1"] == pytest.approx(truth["f1"], rel=1e-4)
    assert fit.fit_values["c"] == pytest.approx(truth["c"], rel=1e-3)


def test_a_stiffened_three_mode_club_logs_and_fits_d3(cfg, settings):
    """Any club makes a synthetic log, and d1...dN of its own modes are fitted (d3 of the
    stiffened three-mode club); d4 of a three-mode club is refused naming the club's layout."""
    subject = load_subject("R_stiffened_3modes")
    truth = {"c": 0.045, "d3": 0.9}
    cols, meta = synthetic_swing_log(subject, truth, cfg.sensor, None, noise_free=True, dt=cfg.log_dt)
    log = synthetic_log(cols, meta)
    fit = identify_swing(log, settings.with_params(("c", "d3")))
    assert fit.converged
    # noise-free: what is left is the model error of the fit's 1e-4 s step against the log's
    # 1e-5 s (measured: c 4e-7, d3 0.27 %, the third mode at 143 Hz)
    assert fit.fit_values["c"] == pytest.approx(truth["c"], rel=1e-5)
    assert fit.fit_values["d3"] == pytest.approx(truth["d3"], rel=1e-2)
    assert abs(fit.fit_values["d3"] / truth["d3"] - 1) > 1e-4  # a different computation from the fit
    with pytest.raises(InputError, match=r"d4 not in club .* of layout 10 states \(3 modes, stiffened\)"):
        identify_swing(log, settings.with_params(("c", "d4")))
    with pytest.raises(InputError, match=r"truth: d3 not in club .* of layout 8 states \(2 modes"):
        synthetic_swing_log(cfg.subject, {"d3": 0.5}, cfg.sensor, None)


def test_the_driver_torque_inside_a_period_is_the_emulated_drivers():
    """The fit's driver model (the logged period mean, the command and the arm rate of the
    interval itself) against the closed loop's own driver (impedance.emulate's PI loop at the
    plant rate): the torque inside each period within 0.5 % of its variation there; the held
    mean, what the fit used before, is off by the whole variation."""
    golfer, robot, config = load_subject("H1"), load_subject("R"), load_impedance_config("impedance_R")
    run = emulate(golfer, robot, config)
    model = model_for(robot)
    m = round(config.sensors.sample_time / robot.swing.dt)
    s, p = ca.MX.sym("s", model.layout.nx), ca.MX.sym("p", model.layout.n_params)
    tau_bar, omega = ca.MX.sym("tau_bar"), ca.MX.sym("omega")
    driver = (config.driver.kp, config.driver.ki, load_identify_settings().driver_passes)
    torques = _driver_torques(model, s, p, robot.swing.dt, tau_bar, omega, m, driver)
    f = ca.Function("drv", [s, p, tau_bar, omega], [ca.vertcat(*torques)])
    pv = parameter_vector(robot)
    worst, held, spread = 0.0, 0.0, 0.0
    for k in range(0, min(run.t_ticks.size - 1, (run.tau.size - 1) // m), 7):
        true = run.tau[k * m : (k + 1) * m]
        got = np.array(f(run.x[k * m], pv, true.mean(), run.ticks["omega_ref"][k])).ravel()
        worst = max(worst, float(np.max(np.abs(got - true))))
        held = max(held, float(np.max(np.abs(true - true.mean()))))
        spread = max(spread, float(np.ptp(true)))
    assert held > 0.5  # N m: the torque does vary inside a period
    assert worst < 0.005 * spread, (worst, spread)  # measured: 0.006 of 4.36 N m at 2 passes


def _closed_loop_log(meta_extra: dict):
    from golfswing_ocp.codegen import emulation_log_columns

    golfer, robot, config = load_subject("H1"), load_subject("R"), load_impedance_config("impedance_R")
    run = emulate(golfer, robot, config)
    sens = config.sensors
    meta = {
        "subject": robot.name, "sample_rate_hz": sens.sample_rate_hz, "b_m": sens.lever_arm_b_m,
        "ms_kg": robot.club.ms, "theta_counts_per_rev": sens.resolver_counts_per_rev,
        "beta_counts_per_rev": sens.encoder_counts_per_rev, "tau1_sampling": "averaged",
        "angle_quantiser": "floor",
    } | meta_extra  # fmt: skip
    return synthetic_log(emulation_log_columns(run, config, robot), meta)


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        ({"driver_kp_n_m_s_rad": 67.0}, "but not key 'driver_ki_n_m_rad'"),
        ({"driver_kp_n_m_s_rad": 67.0, "driver_ki_n_m_rad": 5300.0, "driver_rate_hz": 5000.0},
         "the driver runs at 5000 Hz, the fit's sub-steps at 10000 Hz"),
    ],
)  # fmt: skip
def test_a_driver_stated_in_part_or_at_another_rate_is_refused_before_the_fit(extra, words, settings):
    from golfswing_ocp.logs import LogValueError

    with pytest.raises(LogValueError, match=words):
        identify_swing(_closed_loop_log(extra), settings)
