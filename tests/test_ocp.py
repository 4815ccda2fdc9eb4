"""Optimal torques (golfswing_ocp.ocp): optimality, verification, errors, warm start, EI design.

Coarse grids keep this file fast; the shipped problems' grids are benchmarked in
benchmarks/bench_ocp.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import edited_copy

from golfswing_ocp import ocp
from golfswing_ocp.cli import main
from golfswing_ocp.model import build_model, parameter_vector
from golfswing_ocp.ocp import blocks, solver
from golfswing_ocp.params import ProblemFileError, load_subject, problems_dir
from golfswing_ocp.simulate import initial_state, simulate

SHIPPED = problems_dir() / "ocp"


def _variant(tmp_path: Path, name: str, *edits: tuple[str, str], out: str | None = None) -> Path:
    """A copy of a shipped problem file with textual edits (each must apply)."""
    return edited_copy(SHIPPED / f"{name}.toml", tmp_path / f"{out or name}.toml", *edits)


COARSE = ("intervals = 50", "intervals = 30")
SUB3 = ("substeps = 2", "substeps = 3")  # keeps omega_max h <= 2 over the 0.6 s horizon


@pytest.fixture(scope="module")
def h1_fast(tmp_path_factory):
    path = _variant(tmp_path_factory.mktemp("h1"), "H1_max_head_speed", COARSE, SUB3)
    problem = ocp.load_problem(path)
    return problem, ocp.solve(problem)


# --------------------------------------------------------------------------------------------
# The pieces of the transcription
# --------------------------------------------------------------------------------------------
def test_locked_wrist_torque_matches_the_equations_of_motion():
    """lambda from the forward dynamics (f affine in tau2) = the stopper torque solved from terms."""
    subject = load_subject("R")
    p = parameter_vector(subject)
    x = initial_state(subject)
    x[[0, 2, 3, 4, 6, 7]] = [2.5, 0.01, -0.002, 12.0, 0.3, -0.5]  # arm moving, shaft bent
    u = np.array([18.0, 0.7])
    v = blocks.variant_of(p, False)
    pd = blocks.dynamics_args(v, ca.DM(p))[0]
    xdot, lam = (np.array(o).ravel() for o in blocks.locked_dynamics(v)(x, u, ca.evalf(pd)))
    B, h, Kq, G, Dqd, _ = (np.array(v) for v in build_model("hard").terms(x, p))
    # unknowns (theta'', lambda, q1'', q2''), beta'' = 0: B Qdd - e_beta lambda = tau - h - K q - G - D q'
    A = B.copy()
    A[:, 1] = [0.0, -1.0, 0.0, 0.0]
    rhs = np.array([u[0], u[1], 0, 0]) - (h + Kq + G + Dqd).ravel()
    sol = np.linalg.solve(A, rhs)
    assert xdot[5] == pytest.approx(0.0, abs=1e-12)
    assert lam[0] == pytest.approx(sol[1], rel=1e-9)
    np.testing.assert_allclose(xdot[[4, 6, 7]], sol[[0, 2, 3]], rtol=1e-9)


def test_unwrapped_head_angle_matches_the_simulator():
    """theta + atan2 in arm axes = the simulator's unwrapped polar angle along a whole swing."""
    subject = load_subject("H1")
    swing = simulate(subject, dt=4e-4)  # a coarse step, within the step rule (no AccuracyWarning)
    phi = np.array(blocks.head_fn().map(swing.t.size)(swing.x.T, swing.p)[0]).ravel()
    polar = np.unwrap(np.array(build_model("hard").head.map(swing.t.size)(swing.x.T, swing.p)[2]).ravel())
    np.testing.assert_allclose(phi, polar, atol=1e-12)
    assert phi[-1] == pytest.approx(subject.swing.ball_angle, abs=1e-9)


# --------------------------------------------------------------------------------------------
# Optimality
# --------------------------------------------------------------------------------------------
def test_resimulation_agrees(h1_fast):
    problem, r = h1_fast
    assert r.success and r.status == "Solve_Succeeded"
    assert abs(r.resim_head_speed / r.head_speed - 1) < problem.verify_tolerance
    assert r.resim.impact_time == pytest.approx(r.impact_time, abs=1e-3)
    # lambda <= 0 is imposed at nodes, so the hard law may let go up to one interval early
    locked_interval = r.release_time / r.meta["structure"].n1
    assert r.resim.release_time == pytest.approx(r.release_time, abs=locked_interval)


def test_optimum_beats_the_paper_trapezoid(h1_fast):
    problem, r = h1_fast
    trap = problem.subject.torque
    # the paper trapezoid is admissible under the same bounds ...
    assert trap.peak <= problem.torque.max_torque
    rates = (trap.peak / trap.rise_end, trap.peak / (trap.fall_end - trap.hold_end))
    assert max(rates) <= problem.torque.max_rate * (1 + 1e-9)
    # ... and the optimum, re-simulated with the hard law, is clearly faster
    paper = simulate(problem.subject)
    assert r.resim_head_speed > 1.2 * paper.head_speed
    assert np.max(np.abs(r.tau1)) <= problem.torque.max_torque * (1 + 1e-6)


def test_first_order_optimality(h1_fast):
    """KKT conditions recomputed from the NLP's functions: stationarity and multiplier signs."""
    problem, r = h1_fast
    nlp = solver.nlp_for(r.meta["structure"], problem.solver, False)
    P = r.meta["nlp_parameters"]
    lbx, ubx, lbg, ubg = r.meta["bounds"]
    w, lam_x, lam_g = r.warm.w, r.warm.lam_x, r.warm.lam_g
    ws = ca.MX.sym("w", w.size)
    grad_f = ca.Function("gf", [ws], [ca.gradient(nlp.f_fn(ws, P), ws)])
    jac_g = ca.Function("jg", [ws], [ca.jacobian(nlp.g_fn(ws, P), ws)])
    stationarity = np.array(grad_f(w)).ravel() + np.array(jac_g(w).T @ lam_g).ravel() + lam_x
    assert np.max(np.abs(stationarity)) < 1e-5
    g = np.array(nlp.g_fn(w, P)).ravel()
    scale = 1e-5 * (1 + np.abs(g))
    pushing_up, pushing_down = lam_g > 1e-6, lam_g < -1e-6
    assert np.all(np.abs(g[pushing_up] - ubg[pushing_up]) < scale[pushing_up])
    assert np.all(np.abs(g[pushing_down] - lbg[pushing_down]) < scale[pushing_down])
    # the terminal head-angle multiplier is non-zero: the ball constraint shapes the optimum
    assert abs(lam_g[nlp.g_names.index("terminal head angle")]) > 1e-3


def test_weighted_objective_trades_speed_for_effort(tmp_path, h1_fast):
    """J = -v + w int tau^2 dt: an effort weight costs a little speed and saves effort."""
    problem, fastest = h1_fast
    weighted = ('type = "max_head_speed"', 'type = "weighted"\nhead_speed_weight_s_m = 1.0\n'
                "effort_weight = 0.01\ntorque_change_weight = 0.0")  # fmt: skip
    variant = ocp.load_problem(_variant(tmp_path, "H1_max_head_speed", COARSE, SUB3, weighted))
    r = ocp.solve(variant, warm_start=fastest.warm)  # same structure: primal-dual warm start
    assert r.objective == pytest.approx(-r.head_speed + 0.01 * r.effort, rel=1e-9)
    assert r.effort < fastest.effort and r.head_speed < fastest.head_speed
    assert r.objective <= -fastest.head_speed + 0.01 * fastest.effort + 1e-9  # it is optimal for its J
    assert abs(r.resim_head_speed / r.head_speed - 1) < problem.verify_tolerance


def test_bang_bang_without_a_rate_limit(tmp_path):
    """Control-affine dynamics with a torque box (Pontryagin): the optimum sits on the bounds.

    Piecewise-constant torque with no effective rate limit: all but a few switching intervals are
    at +-tau_max, and it beats the constant-maximum-torque swing, the simplest bang-bang.
    """
    path = _variant(
        tmp_path, "R_max_head_speed", ('parameterisation = "piecewise_linear"',
        'parameterisation = "piecewise_constant"'), ("max_rate_n_m_s = 1000.0", "max_rate_n_m_s = 1.0e6"),
        ("intervals = 50", "intervals = 24"), ("substeps = 2", "substeps = 3"),
    )  # fmt: skip
    problem = ocp.load_problem(path)
    r = ocp.solve(problem)
    at_bound = np.abs(np.abs(r.tau1) - problem.torque.max_torque) < 1e-3 * problem.torque.max_torque
    assert at_bound.mean() >= 0.8
    tmax = problem.torque.max_torque
    constant = simulate(problem.subject, torque=lambda t: np.full_like(np.asarray(t, float), tmax))
    assert r.resim_head_speed > constant.head_speed


def test_wrist_torque_input_is_bounded_and_verified(tmp_path):
    # 30 x 4 steps: the free wrist's 381 rad/s needs steps under 5.2 ms (max_omega_h = 2, issue 19)
    sub4 = ("substeps = 3", "substeps = 4")
    problem = ocp.load_problem(_variant(tmp_path, "H1_delayed_release", COARSE, sub4))
    r = ocp.solve(problem)
    assert r.tau2 is not None and r.resim.u[:, 1].any()
    assert np.max(np.abs(r.tau2)) <= problem.wrist_torque.max_torque * (1 + 1e-6)
    h = np.diff(r.t)
    assert np.all(np.abs(np.diff(r.tau2)) <= problem.wrist_torque.max_rate * h * (1 + 1e-6) + 1e-9)
    assert abs(r.resim_head_speed / r.head_speed - 1) < problem.verify_tolerance


# --------------------------------------------------------------------------------------------
# Failures
# --------------------------------------------------------------------------------------------
def test_unreachable_head_speed_is_a_clear_error(tmp_path, capsys):
    path = _variant(
        tmp_path, "H1_min_effort",
        ('required_head_speed_m_s = "paper_swing"', "required_head_speed_m_s = 60.0"),
        COARSE, ("max_iter = 500", "max_iter = 40"),
    )  # fmt: skip
    plot = tmp_path / "failed.png"
    assert main(["optimize", str(path), "--out", str(tmp_path), "--plot", str(plot)]) == 2
    err = capsys.readouterr().err
    # refused before the main solve, against the maximum-head-speed optimum (tests/test_guards.py)
    assert "fastest admissible swing" in err
    assert "required head speed 60 m/s is unreachable" in err and "Hint:" in err
    assert not (tmp_path / "H1_min_effort.json").exists()  # nothing saved for a failure ...
    assert not plot.exists()  # ... and no figure of it


def test_verification_disagreement_is_an_error(h1_fast):
    """The 0.5 % check is enforced: an OCP prediction the hard-law re-simulation misses raises."""
    from dataclasses import replace

    problem, r = h1_fast
    off = replace(r, head_speed=1.01 * r.head_speed, resim=None)
    with pytest.raises(ocp.OcpVerificationError, match=r"re-simulation \(dt = 0.0001 s\).*> 0.50 %"):
        solver.verify_result(problem, off, raise_on_failure=True)
    assert not off.success and off.status == "Verification_Failed"


def test_bad_warm_start_file_exits_2(tmp_path, capsys):
    junk = tmp_path / "junk.json"
    junk.write_text('{"status": "Solve_Succeeded"}')
    problem = SHIPPED / "H1_max_head_speed.toml"
    assert main(["optimize", str(problem), "--warm-start", str(junk), "--out", str(tmp_path)]) == 2
    assert "not a saved OCP result" in capsys.readouterr().err


def test_failed_solution_is_not_plotted(tmp_path):
    from golfswing_ocp.plots.ocp import plot_solution

    path = _variant(tmp_path, "H1_max_head_speed", ("max_iter = 500", "max_iter = 2"), COARSE)
    problem = ocp.load_problem(path)
    with pytest.raises(ocp.OcpError, match="Maximum_Iterations_Exceeded"):
        ocp.solve(problem)
    failed = ocp.solve(problem, raise_on_failure=False)
    assert not failed.success
    with pytest.raises(ValueError, match="refusing to plot"):
        plot_solution(failed, tmp_path / "x.png")


BAD_EDITS = [
    (("[grid]", "[grid]\nbogus = 1"), "grid.bogus", "unknown key"),
    (("t_max_s = 0.6", "t_max_s = 0.01"), "horizon.t_max_s", "must exceed"),
    (("intervals = 50", "intervals = 50.5"), "grid.intervals", "integer"),
    (("max_omega_h = 2.0", "max_omega_h = 3.0"), "grid.max_omega_h", "stability limit"),
    (('parameterisation = "piecewise_linear"', 'parameterisation = "cubic"'), "torque.parameterisation",
     "must be one of"),
    (("start_at_zero = true", "start_at_zero = 1"), "torque.start_at_zero", "true or false"),
    (('type = "min_effort"', 'type = "fastest"'), "objective.type", "must be one of"),
    (('required_head_speed_m_s = "paper_swing"', 'required_head_speed_m_s = "fast"'),
     "objective.required_head_speed_m_s", "must be one of"),
    (('required_head_speed_m_s = "paper_swing"', ""), "objective.required_head_speed_m_s", "needs"),
    (("max_n_m = 25.0", "max_n_m = -25.0"), "torque.max_n_m", "positive"),
    (('subject = "H1"', 'subject = "nosuch.toml"'), "subject", "does not exist"),
    (('handling = "two_phase"', 'handling = "smoothed"'), "stopper.handling", "must be one of"),
    (("beta_min_deg = -90.0", "beta_min_deg = 95.0"), "stopper.beta_min_deg", "below the stopper angle"),
    (("beta0_deg = 90.0", "beta0_deg = 80.0"), "initial_state.beta0_deg", "starts on the stopper"),
    (('condition = "impact"', 'condition = "apex"'), "terminal.condition", "must be one of"),
    (("ball_angle_deg = 270.0", "ball_angle_deg = 100.0"), "terminal.ball_angle_deg", "ahead of the start"),
    (("[terminal]", "[terminal_condition]"), "terminal", "missing table"),
    (("dt_s = 1.0e-4", "dt_s = 0"), "verification.dt_s", "positive"),
]  # fmt: skip


@pytest.mark.parametrize(("edit", "key", "words"), BAD_EDITS, ids=[b[1] for b in BAD_EDITS])
def test_bad_problem_files(tmp_path, edit, key, words):
    path = _variant(tmp_path, "H1_min_effort", edit)
    with pytest.raises(ProblemFileError) as info:
        ocp.load_problem(path)
    msg = str(info.value)
    assert str(path) in msg and f"key '{key}'" in msg and words in msg
    if "missing" not in words and "needs" not in words:  # a missing key or table has no line
        assert ", line " in msg


DESIGN_EDITS = [
    (("[1.0, 2.0, 3.0,", "[1.0, 3.0, 2.0,"), "design.sweep_ei_n_m2", "increasing"),
    (("sweep_ei_n_m2 = [1.0,", "sweep_ei_n_m2 = [0.5,"), "design.sweep_ei_n_m2", "within"),
    (('["H1", "H2", "H3"]', "[]"), "design.compare_subjects", "list of names"),
    (("ei_max_n_m2 = 20.0", "ei_max_n_m2 = 0.5"), "design.ei_max_n_m2", "must exceed"),
]  # fmt: skip


@pytest.mark.parametrize(("edit", "key", "words"), DESIGN_EDITS, ids=["order", "range", "subjects", "bounds"])
def test_bad_design_tables(tmp_path, edit, key, words):
    path = _variant(tmp_path, "H1_flex_codesign", edit)
    with pytest.raises(ProblemFileError) as info:
        ocp.load_problem(path)
    msg = str(info.value)
    assert str(path) in msg and f"key '{key}'" in msg and words in msg and ", line " in msg


def test_weighted_objective_zero_weights_rejected(tmp_path):
    edit = ('type = "max_head_speed"', 'type = "weighted"\nhead_speed_weight_s_m = 0\neffort_weight = 0.0\n'
            "torque_change_weight = 0.0")  # fmt: skip
    with pytest.raises(ProblemFileError, match="all weights are zero"):
        ocp.load_problem(_variant(tmp_path, "R_max_head_speed", edit))


def test_bad_problem_file_exits_2_on_the_cli(tmp_path, capsys):
    path = _variant(tmp_path, "H1_min_effort", ("intervals = 50", "intervals = 2"))
    assert main(["optimize", str(path), "--json", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "grid.intervals" in err and ">= 4" in err


def test_torque_change_needs_piecewise_linear(tmp_path):
    edit = ('parameterisation = "piecewise_linear"', 'parameterisation = "piecewise_constant"')
    path = _variant(tmp_path, "H1_min_torque_change", edit)
    with pytest.raises(ProblemFileError, match="objective.type.*piecewise_linear"):
        ocp.load_problem(path)


def test_shipped_problems_load():
    names = sorted(p.stem for p in SHIPPED.glob("*.toml"))
    shipped = {"R_max_head_speed", "H1_min_effort", "H1_min_torque_change", "H1_flex_codesign",
               "H1_max_head_speed", "H1_delayed_release"}  # fmt: skip
    assert shipped <= set(names)
    for name in names:
        assert ocp.load_problem(SHIPPED / f"{name}.toml").name == name


# --------------------------------------------------------------------------------------------
# CLI, saving and warm start
# --------------------------------------------------------------------------------------------
def test_cli_json_save_and_warm_start(tmp_path, capsys):
    path = _variant(tmp_path, "H1_min_torque_change", COARSE)
    plot = tmp_path / "sol.png"
    assert main(["optimize", str(path), "--json", "--out", str(tmp_path), "--plot", str(plot)]) == 0
    cold = json.loads(capsys.readouterr().out)
    for key in ("status", "objective", "head_speed_m_s", "impact_time_s", "resim_head_speed_m_s",
                "iterations", "solve_time_s"):  # fmt: skip
        assert key in cold
    assert cold["head_speed_m_s"] >= cold["required_head_speed_m_s"] * (1 - 1e-6)
    assert plot.stat().st_size > 0
    rows = (tmp_path / "H1_min_torque_change.csv").read_text().splitlines()
    assert rows[0].startswith("t,theta,beta") and len(rows) == 1 + 31

    # a 1 % tighter torque bound, warm-started from the saved solution
    tighter = _variant(tmp_path, "H1_min_torque_change", COARSE, ("max_n_m = 25.0", "max_n_m = 24.75"),
                       out="tighter")  # fmt: skip
    warm_file = tmp_path / "H1_min_torque_change.json"
    assert main(["optimize", str(tighter), "--json", "--out", str(tmp_path / "w"),
                 "--warm-start", str(warm_file)]) == 0  # fmt: skip
    warm = json.loads(capsys.readouterr().out)
    assert warm["iterations"] < cold["iterations"]
    assert warm["objective"] == pytest.approx(cold["objective"], rel=0.05)
    assert warm["peak_torque_n_m"] <= 24.75 * (1 + 1e-6)


def test_warm_start_of_another_structure_is_rejected(tmp_path, h1_fast):
    _, r = h1_fast
    _, json_path = r.save(tmp_path)
    other = ocp.load_problem(_variant(tmp_path, "H1_max_head_speed", ("intervals = 50", "intervals = 20")))
    with pytest.raises(ocp.InputError, match="does not fit"):
        ocp.solve(other, warm_start=ocp.load_warm_start(json_path))


# --------------------------------------------------------------------------------------------
# Club-flex co-design
# --------------------------------------------------------------------------------------------
def test_flex_study_cli_co_optimum_beats_every_fixed_flex(tmp_path, capsys):
    """EI free beside the torque: the co-optimum is verified and at least as fast as any fixed EI."""
    path = _variant(
        tmp_path, "H1_flex_codesign", ("intervals = 40", "intervals = 24"),
        ("sweep_ei_n_m2 = [1.0, 2.0, 3.0, 4.725, 7.0, 10.0, 14.0, 20.0]", "sweep_ei_n_m2 = [4.0, 12.0]"),
        ('compare_subjects = ["H1", "H2", "H3"]', 'compare_subjects = ["H1"]'),
    )  # fmt: skip
    plot = tmp_path / "flex.png"
    args = ["optimize", str(path), "--flex-study", "--json", "--out", str(tmp_path), "--plot", str(plot)]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    best = doc["co_optimised"]["H1"]
    problem = ocp.load_problem(path)
    lo, hi = problem.ei_bounds
    assert lo <= best["EI_n_m2"] <= hi
    assert abs(best["resim_head_speed_m_s"] / best["head_speed_m_s"] - 1) < problem.verify_tolerance
    sweep = [r for r in doc["rows"] if r["kind"] == "sweep"]
    assert [r["EI_n_m2"] for r in sweep] == [4.0, 12.0]
    assert all(best["head_speed_m_s"] >= r["head_speed_m_s"] * (1 - 1e-6) for r in sweep)
    assert plot.stat().st_size > 0
    rows = (tmp_path / "H1_flex_codesign_flex_study.csv").read_text().splitlines()
    assert rows[0].startswith("subject,kind,EI_n_m2") and len(rows) == 1 + 3


def test_flex_study_needs_a_design_table():
    with pytest.raises(ocp.InputError, match="no \\[design\\] table"):
        ocp.flex_study(ocp.load_problem(SHIPPED / "H1_max_head_speed.toml"))
