"""Optimal control with air drag (issue 21, section 3): the transcription's step is the model
graph's own ``f`` with the drag's quadrature, and its optimum is checked three ways: against
the hard-law re-simulation, against the independent chain with the same drag law
(tests/chain_model.py) and against the drag-free optimum's torque replayed with drag.

The optima are R's maximum head speed on a 30-interval grid (the shipped problem's 50 cut for
time) with shaft damping 0 on both sides, since the chain has none: the same problem for the
drag club (problems/ocp/R_aero_max_head_speed.toml) and for its drag-free twin
(R_stiffened_max_head_speed.toml). The pieces are uncompiled, as for every drag club.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from chain_model import Chain

from golfswing_ocp import ocp
from golfswing_ocp.errors import InputError
from golfswing_ocp.model import Layout, model_for, parameter_vector, set_parameters
from golfswing_ocp.ocp.blocks import dynamics_args, interval_fn, variant_of
from golfswing_ocp.ocp.result import WarmStart
from golfswing_ocp.ocp.solver import replay
from golfswing_ocp.params import load_subject

#: the coarse grid of these tests: the drag optimum's re-simulation still agrees within 0.07 %
INTERVALS = 30


def _undamped(subject):
    club = subject.club
    return dataclasses.replace(subject, club=dataclasses.replace(club, d=(0.0,) * club.modes))


def _problem(name: str) -> ocp.OcpProblem:
    problem = ocp.load_problem(name)
    return problem.with_subject(_undamped(problem.subject)).with_grid(intervals=INTERVALS)


@pytest.fixture(scope="module")
def optima():
    """(drag problem, drag optimum, drag-free problem, drag-free optimum): ~25 s."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GOLFSWING_OCP_COMPILE", "0")  # no C build of the drag-free step in the suite
        aero, free = _problem("R_aero_max_head_speed"), _problem("R_stiffened_max_head_speed")
        return aero, ocp.solve(aero), free, ocp.solve(free)


def test_the_transcriptions_interval_is_rk4_of_the_drag_graph():
    """The free interval (2 substeps) equals two RK4 steps of model_for(R_aero).f, drag included,
    to 1e-12; the drag-free graph's steps miss it by far more: the drag is in the transcription."""
    s = load_subject("R_aero")
    p = set_parameters(parameter_vector(s), k_s=0.0, c_s=0.0)  # the contact is handled by phases
    v = variant_of(p, False)
    assert v.layout.aero
    x = np.array([2.0, 0.3, 0.01, -0.002, -30.0, 10.0, 1.0, -0.5])  # a fast swing: the drag is large
    ua, ub, h = np.array([20.0, 1.0]), np.array([24.0, -2.0]), 4e-3
    got = np.array(interval_fn("free", 2, v)(x, ua, ub, *dynamics_args(v, p), h)).ravel()

    def rk4_steps(model, p_model):
        ref = x
        for j in range(2):
            U = np.column_stack([ua + c * (ub - ua) for c in (j / 2, (j + 0.5) / 2, (j + 1) / 2)])
            ref = np.array(model.step(ref, U, p_model, h / 2)).ravel()
        return ref

    ref = rk4_steps(model_for(s), p)
    assert np.max(np.abs(got - ref)) <= 1e-12 * (1 + np.max(np.abs(ref)))
    free = load_subject("R_stiffened")
    p_free = set_parameters(parameter_vector(free), k_s=0.0, c_s=0.0)
    assert np.max(np.abs(rk4_steps(model_for(free), p_free) - ref)) > 1e-4


def test_the_drag_optimum_re_simulates_with_drag(optima):
    """IPOPT converges, the hard-law re-simulation with drag agrees within the problem's 0.5 %
    (measured 0.06 % on this grid), and the summary says the club has drag."""
    aero, r, _, _ = optima
    assert r.status == "Solve_Succeeded"
    assert Layout.of(r.meta["p"]).aero and Layout.of(r.resim.p).aero
    assert r.resim_error < aero.verify_tolerance
    summary = r.summary()
    assert summary["aero"] is True and "air drag" in summary["layout"]
    assert summary["resim_beta_impact_deg"] == pytest.approx(np.degrees(r.resim.x[-1, 1]))


def test_the_drag_optimum_replayed_on_the_chain_with_drag(optima):
    """An optimiser finds model error: the optimum's torque on the independent chain with the
    same drag law, converged in its segments (Richardson from 8 and 12, error ~ 1/N^2 from 8 on),
    gives the re-simulated head speed within 0.1 % (measured 0.02 %). ~25 s."""
    _, r, _, _ = optima
    torque = r.torque_function(1)
    s = _undamped(load_subject("R_aero"))
    v8, v12 = (Chain(s, n, torque=torque).swing(rtol=1e-6).head_speed for n in (8, 12))
    ref = v12 + (v12 - v8) * (1 / 144) / (1 / 64 - 1 / 144)
    assert abs(v12 - ref) < 1e-3 * ref  # the extrapolation's correction: the chain has converged
    assert abs(r.resim_head_speed / ref - 1) < 1e-3, (r.resim_head_speed, ref)


def test_the_drag_optimum_beats_the_drag_free_torque_replayed_with_drag(optima):
    """Optimality: the drag-free optimum's torque, replayed on the drag club (the route of
    ``golfswing optimize ... --replay-on R_aero``), is slower than the drag optimum (measured
    0.13 % on this grid), and both are slower than the drag-free optimum on its own model."""
    _, r, free, r_free = optima
    replayed = replay(free, r_free, _undamped(load_subject("R_aero")))
    assert Layout.of(replayed.p).aero
    assert r.resim_head_speed > replayed.head_speed, (r.resim_head_speed, replayed.head_speed)
    assert r_free.resim_head_speed > r.resim_head_speed * 1.02  # the drag costs ~4 %


def test_a_drag_free_warm_start_is_refused_naming_both_layouts(optima):
    aero, _, _, r_free = optima
    with pytest.raises(InputError) as err:
        ocp.solve(aero, warm_start=r_free.warm)
    text = str(err.value)
    assert "8 states (2 modes, stiffened);" in text and "8 states (2 modes, stiffened, air drag)" in text


def test_a_warm_starts_drag_flag_is_read_and_checked(optima):
    """A result saved before drag was recorded (no ``aero`` in its structure) is drag-free; a
    drag result's structure keeps ``aero = true``; a flag that is not a boolean is refused."""
    _, r, _, r_free = optima
    assert r.warm.structure["aero"] is True and r.warm.layout().aero
    legacy = WarmStart({k: v for k, v in r_free.warm.structure.items() if k != "aero"}, r_free.warm.w,
                       r_free.warm.lam_x, r_free.warm.lam_g)  # fmt: skip
    assert legacy.layout() == r_free.warm.layout() and not legacy.layout().aero
    bad = WarmStart(r.warm.structure | {"aero": "yes"}, r.warm.w, r.warm.lam_x, r.warm.lam_g)
    with pytest.raises(InputError, match="aero = 'yes'"):
        bad.layout()
