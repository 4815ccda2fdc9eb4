"""Torque problems composed in Python (issue 23 section 2): the same route as a problem file.

Small grids (20 intervals of 5 RK4 steps on R): each solve takes about a second.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from golfswing_ocp.errors import InputError
from golfswing_ocp.ocp import SharedTorque, TorqueProblem, load_problem, solve
from golfswing_ocp.ocp.solver import nlp_for

# R's maximum head speed on a coarse grid (20 x 5 RK4 steps of ~3 ms: verified within 0.5 %)
SETTINGS = "R_max_head_speed"


@pytest.fixture(scope="module")
def base():
    return load_problem(SETTINGS).with_grid(20, 5)


@pytest.fixture(scope="module")
def toml_result(base):
    return solve(base)


def _nlp(problem, result):
    return nlp_for(result.meta["structure"], problem.solver, False)


def test_the_file_front_end_is_the_file_problem(base):
    assert TorqueProblem.from_problem(base).problem() is base
    assert TorqueProblem.from_problem(SETTINGS).problem() == load_problem(SETTINGS)


def test_composed_max_head_speed_is_the_toml_problem(base, toml_result):
    tp = TorqueProblem("R", settings=base)
    tp.maximize(tp.head_speed)
    problem = tp.problem()
    composed = solve(problem)
    # the same NLP: the same constraint rows, by name, and the same objective at the same point
    toml_nlp, comp_nlp = _nlp(base, toml_result), _nlp(problem, composed)
    assert comp_nlp.g_names == toml_nlp.g_names
    w = toml_result.warm.w
    f_toml = float(toml_nlp.f_fn(w, toml_result.meta["nlp_parameters"]))
    f_comp = float(comp_nlp.f_fn(w, composed.meta["nlp_parameters"]))
    assert f_comp == pytest.approx(f_toml, rel=1e-12)
    # and so the same optimum, verified by the re-simulation as the file's is
    assert composed.objective == pytest.approx(toml_result.objective, rel=1e-9)
    assert composed.success and composed.resim_error < problem.verify_tolerance
    assert composed.objective_kind == "composed"


def test_ball_speed_is_the_momentum_formula(base):
    tp = TorqueProblem("R", settings=base)
    club = tp.subject.club
    f = ca.Function("ball", [tp.head_speed], [tp.ball_speed])
    expected = (1 + club.restitution) * club.mR / (club.mR + club.ball_mass) * 30.0
    assert float(f(30.0)) == pytest.approx(expected, rel=1e-14)
    # the analytic limit: a perfectly elastic head on a massless ball sends it off at twice its speed
    subject = tp.subject
    light = replace(subject, club=replace(club, restitution=1.0, ball_mass=1e-12))
    tp = TorqueProblem(light, settings=base)
    f = ca.Function("ball", [tp.head_speed], [tp.ball_speed])
    assert float(f(30.0)) == pytest.approx(60.0, rel=1e-10)


def test_a_constraint_bound_is_honoured(base, toml_result):
    assert np.max(np.abs(toml_result.tau1)) == pytest.approx(25.0, rel=1e-6)  # the bound is used
    tp = TorqueProblem("R", settings=base)
    tp.maximize(tp.head_speed)
    tp.subject_to(tp.path("tau1"), -20.0, 20.0, "peak shoulder torque")
    problem = tp.problem()
    r = solve(problem)
    names = _nlp(problem, r).g_names
    assert names[-tp.nodes :] == [f"peak shoulder torque [{k}]" for k in range(tp.nodes)]
    peak = np.max(np.abs(r.tau1))
    assert peak <= 20.0 * (1 + 1e-7)  # IPOPT's bound relaxation (1e-8 relative) and tol
    assert peak == pytest.approx(20.0, rel=1e-6)  # active
    assert r.head_speed < toml_result.head_speed  # a tighter bound costs speed
    assert tp.value(tp.head_speed, r) == r.head_speed
    np.testing.assert_array_equal(tp.value(tp.path("tau1"), r), r.tau1)


def test_identical_compositions_share_a_solver_and_others_do_not(base):
    def composed(upper):
        tp = TorqueProblem("R", settings=base)
        tp.maximize(tp.head_speed)
        tp.subject_to(tp.release_time, 0.0, upper, "release by")
        return tp.problem().terms

    assert composed(0.3) == composed(0.3) and hash(composed(0.3)) == hash(composed(0.3))
    assert composed(0.3) != composed(0.2)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda tp: tp.path("gamma"), "unknown state or torque name 'gamma'"),
        (lambda tp: tp.at("theta", 21), "node 21 of 'theta' is out of range: 0 to 20"),
        (lambda tp: tp.at("theta", -1), "node -1 of 'theta' is out of range"),
        (lambda tp: tp.path("tau2"), "'tau2' .* is no input of these settings"),
        (lambda tp: tp.subject_to(tp.impact_time, 0.4, 0.3, "t"), "lower = 0.4 > upper = 0.3"),
        (lambda tp: tp.subject_to(tp.impact_time, float("nan"), 0.3, "t"), "lower bound must be a number"),
        (lambda tp: tp.subject_to(tp.impact_time, 0.1, 0.3, ""), "non-empty label"),
        (lambda tp: tp.subject_to(ca.MX(1.0), 0.1, 0.3, "c"), "'c': the expression is a constant"),
        (lambda tp: tp.minimize(ca.MX.sym("v")), "uses the symbol 'v', which is not one of this problem's"),
        (lambda tp: tp.minimize(ca.SX.sym("v")), "takes a CasADi MX expression .* got SX"),
        (lambda tp: tp.minimize(tp.path("theta")), r"needs a scalar, got shape \(21, 1\)"),
        (lambda tp: tp.problem(), "nothing to optimise"),
    ],
)
def test_bad_input_is_named(base, make, match):
    with pytest.raises(InputError, match=match):
        make(TorqueProblem("R", settings=base))


def test_an_expression_of_another_problem_is_refused(base):
    one, other = TorqueProblem("R", settings=base), TorqueProblem("R", settings=base)
    with pytest.raises(InputError, match="uses the symbol 'head_speed', which is not one of this problem's"):
        one.maximize(other.head_speed)


# --------------------------------------------------------------------------------------------
# One torque for several golfers (SharedTorque)
# --------------------------------------------------------------------------------------------
GOLFERS = ("H1", "H2", "H3")


@pytest.fixture(scope="module")
def golfer_settings():
    return load_problem("H1_max_head_speed").with_grid(20, 5)


def _fastest(subject, settings):
    tp = TorqueProblem(subject, settings=settings)
    tp.maximize(tp.head_speed)
    return tp


@pytest.fixture(scope="module")
def own_optima(golfer_settings):
    return {h: _fastest(h, golfer_settings).solve() for h in GOLFERS}


@pytest.fixture(scope="module")
def shared(golfer_settings):
    return SharedTorque([_fastest(h, golfer_settings) for h in GOLFERS]).solve()


def test_the_shared_torque_is_verified_for_every_golfer(shared, golfer_settings):
    assert shared.success and set(shared.results) == set(GOLFERS)
    for h, r in shared.results.items():
        assert abs(r.resim_head_speed / r.head_speed - 1) < golfer_settings.verify_tolerance, h
        # the subject's node torques are the shared profile at its node times
        np.testing.assert_allclose(r.tau1, shared.torque_function(1)(r.t), atol=1e-9)
    mean = np.mean([r.head_speed for r in shared.results.values()])
    assert -shared.objective == pytest.approx(mean, rel=1e-9)  # equal weights: the average


def test_no_golfer_beats_its_own_optimum_with_the_shared_torque(shared, own_optima):
    """Each golfer's own optimum bounds what any one profile gives it (the shared one included),
    and the shared profile costs each golfer little (measured 0.3-0.4 % on this grid)."""
    for h in GOLFERS:
        own, mine = own_optima[h].resim_head_speed, shared.results[h].resim_head_speed
        assert mine <= own * (1 + 1e-3), h  # 0.1 %: the two verifications' tolerance
        assert mine >= own * (1 - 0.02), h


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda s: SharedTorque([_fastest("H1", s)]), "at least two subjects"),
        (lambda s: SharedTorque([_fastest("H1", s), _fastest("H1", s)]), "subjects must differ"),
        (lambda s: SharedTorque([_fastest("H1", s), _fastest("H2", s)], weights=[1.0]), "weights must be 2"),
        (lambda s: SharedTorque([_fastest("H1", s), _fastest("H2", s)], weights=[1.0, -1.0]),
         "non-negative"),
        (lambda s: SharedTorque([_fastest("H1", s), _fastest("H2", s.with_grid(30, 5))]), "differs from"),
    ],
)  # fmt: skip
def test_bad_shared_input_is_named(golfer_settings, build, match):
    with pytest.raises(InputError, match=match):
        build(golfer_settings)
