"""The swing fit's damped Gauss-Newton step and its cap on the unknowns' log steps (issue 20):
an unknown that runs off (a mode's damping whose best value is zero, its sensitivity vanishing on
the way) takes at most the cap, and the others still take their own step."""

import numpy as np
import pytest

from golfswing_ocp.identify_engine import _lm_step

TH = slice(1, 3)  # a state, then two unknowns: a well-determined one and a runaway
CAP = 1.0


def _problem(weak: float):
    """A linear least-squares model ``J dz + r`` whose exact solution is ``dz_true``; the last
    column is ``weak`` times smaller than the others and correlated with the second."""
    rng = np.random.default_rng(3)
    J = rng.standard_normal((200, 3))
    J[:, 2] = weak * (0.6 * J[:, 1] + 0.8 * rng.standard_normal(200))
    dz_true = np.array([0.05, 0.3, -40.0 if weak < 1e-3 else -0.4])
    scale = np.linalg.norm(J, axis=0)
    return J, -J @ dz_true, scale, dz_true


def test_a_runaway_unknown_takes_the_cap_and_the_others_their_own_step():
    """Against an independent route: the least squares of the other columns with the runaway's
    step fixed at the cap (the minimiser on that face of the box). Scaling the free step down to
    the cap, as the fit did, moved the well-determined unknown 1/40 of its way (seed 36 of the
    3-mode coverage case: c frozen 5 standard errors off while d3 ran to zero)."""
    J, r, scale, dz_true = _problem(weak=1e-6)
    mu = 1e-12
    dz = _lm_step(J / scale, r, scale, mu, TH, CAP)
    assert dz[2] == pytest.approx(-CAP, rel=1e-9)
    # the others given the runaway at the cap: min ||J[:, :2] x + (r - J[:, 2] CAP)|| (+ damping)
    A = np.vstack([J[:, :2] / scale[:2], np.sqrt(mu) * np.eye(2)])
    b = np.concatenate([-(r - J[:, 2] * CAP), np.zeros(2)])
    ref = np.linalg.lstsq(A, b, rcond=None)[0] / scale[:2]
    assert dz[:2] == pytest.approx(ref, rel=1e-7)
    # it is the well-determined unknown's own step (the runaway column is 1e-6 as strong), not a
    # fraction of it
    assert dz[1] == pytest.approx(dz_true[1], rel=1e-3)
    assert abs(dz_true[1] * CAP / abs(dz_true[2]) - dz[1]) > 0.25


def test_a_step_inside_the_cap_is_the_damped_gauss_newton_step():
    """Within the cap the step is the Levenberg-Marquardt step, here by a second route: the
    normal equations ``(Js^T Js + mu I) dzs = -Js^T r`` in the scaled variables."""
    J, r, scale, dz_true = _problem(weak=1.0)
    Js, mu = J / scale, 1e-3
    dz = _lm_step(Js, r, scale, mu, TH, CAP)
    ref = np.linalg.solve(Js.T @ Js + mu * np.eye(3), -Js.T @ r) / scale
    assert np.max(np.abs(dz[TH])) < CAP
    assert dz == pytest.approx(ref, rel=1e-9)
    assert dz == pytest.approx(dz_true, rel=1e-2)  # mu is small against J^T J (measured 0.3 %)


def test_a_three_mode_log_whose_d3_runs_to_zero_fits_c_as_from_its_truth():
    """The log that missed (seed 36 of ``bench_identify_coverage.py --cases stiffened-3modes``,
    made here at the fit's own step, where it missed alike): d3's best value is zero. Started
    at the subject's values, the fit must reach the minimum that a fit started at the truth
    reaches, and c's interval hold the truth; with the step scaled to the cap it stopped with c
    5 standard errors off and theta's residual twice its noise."""
    from dataclasses import replace

    from golfswing_ocp.identify import identify_swing, load_identify_settings
    from golfswing_ocp.identify_synthetic import load_synthetic_settings, synthetic_log, synthetic_swing_log
    from golfswing_ocp.params import load_subject

    cfg, subject = load_synthetic_settings(), load_subject("R_stiffened_3modes")
    rng = np.random.default_rng(1036)  # the benchmark's draws: truths, zero offsets, force noise
    ranges = {"c": (0.015, 0.06), "d1": (0.1, 0.5), "d2": (0.2, 0.8), "d3": (0.2, 0.8)}
    truth = {k: float(rng.uniform(*r)) for k, r in ranges.items()}
    sensor = replace(
        cfg.sensor, angle_quantiser="round", angle_offset_counts=tuple(rng.uniform(-1, 1, 2)),
        force_noise_sigma_n=0.05, load_cell_noise_sigma_n=0.05, force_sampling="averaged",
    )  # fmt: skip
    cols, meta = synthetic_swing_log(subject, truth, sensor, rng, torque=subject.torque.scaled(22.0))
    log = synthetic_log(cols, meta)
    settings = load_identify_settings().with_params(tuple(ranges))
    fit = identify_swing(log, settings)
    ref = identify_swing(log, settings, initial=truth)
    assert "d3" in fit.unidentifiable and fit.fit_values["d3"] < 1e-3 * truth["d3"]  # it ran off
    lo, hi = fit.ci95["c"]
    assert lo <= truth["c"] <= hi
    for k in ("c", "d1", "d2"):
        assert abs(fit.fit_values[k] - ref.fit_values[k]) < 0.05 * fit.std_errors[k], k
    assert fit.sigma["theta"] < 1.2 * ref.sigma["theta"]
