"""The OCP on the fourth-order shaft (issue 19, section 3): ``[shaft] kinematics = "fourth_order"``.

Its intervals are RK4 of the graph's own :attr:`Model.f` (no lean form: leanstep's premise, a
constant flexible mass block, fails there), solved from the second-order optimum and refined on
the fourth-order NLP (:func:`golfswing_ocp.ocp.solver._second_order_optimum`). The physics check
is the replay of that optimum's torque on the independent chain of ``tests/chain_model.py``, at
the tapered co-design's softest optimum (tip ~135 mm), where the second-order shaft is 0.3 % off.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from chain_model import Chain

from golfswing_ocp import ocp
from golfswing_ocp.errors import InputError
from golfswing_ocp.model import Layout, model_for, parameter_vector, set_parameters
from golfswing_ocp.ocp import solver
from golfswing_ocp.ocp.blocks import dynamics_args, interval_fn, variant_of
from golfswing_ocp.ocp.result import WarmStart
from golfswing_ocp.params import load_subject, problems_dir
from golfswing_ocp.simulate import simulate

PROBLEM = problems_dir() / "ocp" / "H1_tapered_soft_fourth_max_head_speed.toml"
FOURTH = Layout(2, True, "fourth_order")


def _rk4_reference(model, x, ua, ub, p, h, m):
    ref = x
    for j in range(m):
        U = np.column_stack([ua + s * (ub - ua) for s in (j / m, (j + 0.5) / m, (j + 1) / m)])
        ref = np.array(model.step(ref, U, p, h / m)).ravel()
    return ref


@pytest.mark.parametrize("design", [False, True])
def test_the_fourth_order_interval_is_rk4_of_model_f(design):
    """The transcription's free interval (2 substeps) on the fourth-order club equals two RK4
    steps of that layout's Model.f to 1e-12, with EI a parameter or (co-design) the input ``ei``."""
    s = load_subject("H1_tapered_soft_fourth")
    p = set_parameters(parameter_vector(s), k_s=0.0, c_s=0.0)  # the contact is handled by phases
    v = variant_of(p, design)
    assert v.layout == FOURTH
    rng = np.random.default_rng(7)
    x = rng.normal(0, 0.3, FOURTH.nx)
    x[FOURTH.beta] = 0.5  # off the stopper
    x[list(FOURTH.q)] *= 0.2  # deflections of the optimum's order, where the fourth order matters
    ua, ub, h, ei = np.array([20.0, 1.0]), np.array([24.0, -2.0]), 4e-3, 2.5
    args = dynamics_args(v, p, ca.DM(ei)) if design else dynamics_args(v, p)
    got = np.array(interval_fn("free", 2, v)(x, ua, ub, *args, h)).ravel()
    ref = _rk4_reference(model_for(s), x, ua, ub, set_parameters(p, EI=ei) if design else p, h, 2)
    assert np.max(np.abs(got - ref)) <= 1e-12 * (1 + np.max(np.abs(ref)))
    # the second-order graph differs there by far more than that: the check can fail
    second = replace(s, club=replace(s.club, kinematics="second_order"))
    p2 = set_parameters(parameter_vector(second), k_s=0.0, c_s=0.0)
    other = _rk4_reference(model_for(second), x, ua, ub, set_parameters(p2, EI=ei) if design else p2, h, 2)
    assert np.max(np.abs(other - ref)) > 1e-6


@pytest.fixture(scope="module")
def soft_optimum():
    """The shipped problem on a smaller grid (24 x 3: the soft shaft's modes allow it)."""
    problem = ocp.load_problem(PROBLEM).with_grid(intervals=24, substeps=3)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GOLFSWING_OCP_COMPILE", "0")  # no C build of the second-order stage in the suite
        return problem, ocp.solve(problem, raise_on_failure=False)


def test_the_fourth_order_optimum_is_a_kkt_point_and_re_simulates(soft_optimum):
    """Refined from the second-order optimum, the result is the fourth-order NLP's own: IPOPT
    converged on it, the KKT stationarity of its Lagrangian holds, and the hard-law simulator
    on the same fourth-order club agrees within the problem's 0.5 %."""
    problem, r = soft_optimum
    assert r.status == "Solve_Succeeded"
    assert r.meta["structure"].layout == FOURTH
    first = r.meta["second_order_start"]
    assert first["head_speed"] < r.head_speed  # the second-order shaft is slow at this deflection
    assert r.resim_error < problem.verify_tolerance
    nlp = solver.nlp_for(r.meta["structure"], problem.solver, True)
    P = r.meta["nlp_parameters"]
    w, lam_x, lam_g = r.warm.w, r.warm.lam_x, r.warm.lam_g
    ws = ca.MX.sym("w", w.size)
    grad = ca.Function("gf", [ws], [ca.gradient(nlp.f_fn(ws, P), ws)])
    jac = ca.Function("jg", [ws], [ca.jacobian(nlp.g_fn(ws, P), ws)])
    stationarity = np.array(grad(w)).ravel() + np.array(jac(w).T @ lam_g).ravel() + lam_x
    assert np.max(np.abs(stationarity)) < 1e-5


def test_the_fourth_order_optimum_replayed_on_the_chain(soft_optimum):
    """Issue 19's goal where the optima go: the fourth-order optimum's torque (shaft damping 0)
    on the simulator's fourth-order club and on the independent chain (same EI(x), rho(x);
    Richardson from 8 and 16 segments) agree within 0.05 % in head speed and 0.5 mm in tip
    deflection at impact; the second-order club misses by more than 0.2 % (the negative control:
    why the OCP runs the fourth order). ~30 s, most of it the chain."""
    _, r = soft_optimum
    torque = r.torque_function(1)  # as the verification replays it
    s = load_subject("H1_tapered_soft_fourth")
    club = replace(s.club, d=(0.0,) * s.club.modes)
    undamped = replace(s, club=club)
    linear = replace(undamped, club=replace(club, geometric_stiffening=False, kinematics="second_order"))
    coarse, fine = (Chain(linear, n, torque=torque).swing(rtol=1e-8) for n in (8, 16))
    a = np.array([coarse.head_speed, coarse.tip_deflection])
    b = np.array([fine.head_speed, fine.tip_deflection])
    ref = b + (b - a) / 3.0  # the chain's error ~ 1/N^2
    assert abs(b[0] - a[0]) / 3.0 < 6e-4 * ref[0]  # the chain converged to the goal's order
    sim = simulate(undamped, torque=torque)
    y_tip = float(model_for(undamped).head(sim.x[-1], sim.p)[3])
    assert sim.peak_tip_deflection > 0.12  # the aggressive regime: ~135 mm
    assert abs(sim.head_speed / ref[0] - 1) < 5e-4, (sim.head_speed, ref[0])
    assert abs(y_tip - ref[1]) < 5e-4, (y_tip, ref[1])
    second = replace(undamped, club=replace(club, kinematics="second_order"))
    assert simulate(second, torque=torque).head_speed / ref[0] - 1 < -2e-3


def test_a_fourth_order_warm_start_carries_its_kinematics(soft_optimum):
    """The warm start records the kinematics: on the second-order club it is refused, naming both
    layouts; a saved structure with an unknown kinematics is an InputError."""
    problem, r = soft_optimum
    assert r.warm.structure["kinematics"] == "fourth_order" and r.warm.layout() == FOURTH
    sub = problem.subject
    second = replace(problem, subject=replace(sub, club=replace(sub.club, kinematics="second_order")))
    with pytest.raises(InputError, match="fourth-order kinematics.*8 states \\(2 modes, stiffened\\)"):
        ocp.solve(second, warm_start=r.warm)
    bad = WarmStart(r.warm.structure | {"kinematics": "third_order"}, r.warm.w, r.warm.lam_x, r.warm.lam_g)
    with pytest.raises(InputError, match="kinematics = 'third_order'"):
        bad.layout()
