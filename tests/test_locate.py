"""The in-step root finds in one compiled call (issue 22 section 2) against the Python route.

A compiled swing whose torque is a trapezoid locates its impact and release in one call of
:func:`golfswing_ocp.swing.graph.locate_function`: ``newton_lanes``'s iterations in the graph.
Any other torque (a callable) takes the Python route, one probe call per iteration. The same
trapezoid given as a callable (the same products, so the same steps to the bit) therefore
compares the two routes on the same trajectory: the impact and release times to 1e-14 s, the
impact state and what is read at it to 1e-13 relative. The iteration itself is held against
scipy's brentq-checked ``newton_lanes`` on a synthetic function, and the in-graph trapezoid
against numpy's interpolation of it, bit for bit in CasADi's virtual machine.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from varied_swings import h1_variants

import golfswing_ocp.swing.engine as engine
from golfswing_ocp.cbuild import find_compiler
from golfswing_ocp.model import model_for, parameter_vector
from golfswing_ocp.params import TorqueProfile, load_subject
from golfswing_ocp.simulate import newton_lanes, run_lanes, simulate
from golfswing_ocp.swing.events import newton_function
from golfswing_ocp.swing.graph import TRAPEZOID_SIZE, trapezoid_shape, trapezoid_torque

compiled = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")

#: impact and release times of the two routes (s): both are within the root finds' tolerances
#: (1e-14 max(dt, 1) and 1e-15 + 1e-14 t) of the same root
TIME_ATOL = 1e-14
#: the impact state, head speed, deflection and stopper torque: the same root to ~1e-18 s
STATE_RTOL = 1e-13


def as_callable(torque: TorqueProfile):
    """The trapezoid as a plain callable, evaluated as the lanes evaluate a trapezoid (its peak
    times the unit trapezoid): the same torque, taking the Python route."""
    unit = torque.scaled(1.0)
    return lambda t: torque.peak * unit(t)


def assert_same_swing(a, b, what: str) -> None:
    assert abs(a.impact_time - b.impact_time) <= TIME_ATOL, what
    assert (a.release_time is None) == (b.release_time is None), what
    if a.release_time is not None:
        assert abs(a.release_time - b.release_time) <= TIME_ATOL, what
    np.testing.assert_allclose(a.x[-1], b.x[-1], rtol=STATE_RTOL, atol=1e-15, err_msg=what)
    for key in ("head_speed", "tip_deflection_impact", "peak_stopper_torque", "peak_tip_deflection"):
        assert getattr(a, key) == pytest.approx(getattr(b, key), rel=STATE_RTOL, abs=1e-15), (what, key)


@compiled
@pytest.mark.parametrize("name", ["R", "H1", "H1_stiffened", "R_stiffened_3modes"])
def test_one_compiled_call_locates_what_the_probe_route_does(name, monkeypatch):
    s = load_subject(name)
    reference = simulate(s, backend="compiled", torque=as_callable(s.torque))  # the Python route

    def no_probes(*args, **kwargs):
        raise AssertionError("a trapezoid's swing took the probe route")

    monkeypatch.setattr(engine, "_located_by_probes", no_probes)
    assert_same_swing(simulate(s, backend="compiled"), reference, name)


@compiled
def test_a_batch_locates_lane_by_lane_what_the_probe_route_does():
    """Lanes of other arms, clubs and peaks, one that never reaches the ball (the others then
    pad the mapped call), through the trapezoid route and the callable route."""
    H1 = load_subject("H1")
    subjects = [
        *h1_variants(),
        replace(H1.with_arm_mass(6.0), name="mid", torque=replace(H1.torque, hold_end=0.2, fall_end=0.3)),
    ]
    model = model_for(H1.club)
    P = np.stack([parameter_vector(s) for s in subjects], 1)
    run = {"dt": H1.swing.dt, "t_max": 0.5, "backend": "compiled"}
    graph = run_lanes(model, subjects, P, **run)
    probes = run_lanes(model, subjects, P, torques=[as_callable(s.torque) for s in subjects], **run)
    for s, a, b in zip(subjects, graph, probes, strict=True):
        if isinstance(b, Exception):
            assert type(a) is type(b) and str(a) == str(b)
            continue
        assert_same_swing(a, b, s.name)
    assert isinstance(graph[3], Exception)


def test_the_graphs_iterations_are_newton_lanes():
    """newton_function on a synthetic bracketed function with a 10 % wrong slope (as the rate
    along the dynamics is off a partial step's) against newton_lanes (itself held against scipy's
    brentq in tests/test_sweep.py): each root is within xtol + rtol |x| of the true one."""
    rng = np.random.default_rng(1)
    c, r0 = rng.normal(size=(200, 3)), rng.uniform(0.05, 0.95, 200)

    def g(x, c, r0, sin=np.sin):
        return (x - r0) * (1 + c[0] * x + c[1] * x**2) + c[2] * sin(7 * x) * (x - r0) ** 2

    lo, hi = g(0.0, c.T, r0), g(1.0, c.T, r0)
    ok = np.sign(lo) != np.sign(hi)
    c, r0, n, rising = c[ok], r0[ok], int(ok.sum()), hi[ok] > 0
    neg, pos = np.where(rising, 0.0, 1.0), np.where(rising, 1.0, 0.0)
    step = 1e-7

    def slope_np(x):
        return g(x, c.T, r0), 1.1 * (g(x + step, c.T, r0) - g(x - step, c.T, r0)) / (2 * step)

    x, k = ca.SX.sym("x"), ca.SX.sym("k", 4)

    def g_sx(v):
        return g(v, k[:3], k[3], sin=ca.sin)

    f = ca.Function("g", [x, k], [g_sx(x), 1.1 * (g_sx(x + step) - g_sx(x - step)) / (2 * step), x])
    solve = newton_function("synthetic", f, xtol=1e-14, rtol=1e-15).map(n)
    root, done, extra = solve(np.full(n, 0.5), neg, pos, np.zeros(n), np.vstack([c.T, r0]))
    root, done = np.asarray(root).ravel(), np.asarray(done).ravel()
    lanes = newton_lanes(slope_np, neg, pos, np.full(n, 0.5), xtol=1e-14, rtol=1e-15)
    assert n > 100 and done.all()
    np.testing.assert_allclose(root, lanes, rtol=2e-15, atol=2e-14)
    assert np.array_equal(np.asarray(extra).ravel(), root)  # the last evaluation is at the root
    one = newton_function("synthetic", f, xtol=1e-14, rtol=1e-15)
    skipped = one(0.25, neg[0], pos[0], 1.0, [*c[0], r0[0]])
    assert float(skipped[0]) == 0.25 and float(skipped[1]) == 1.0  # no root wanted: x0, done


@pytest.mark.parametrize("shape", [(25.0, 0.05, 0.2, 0.3), (-3.0, 0.1, 0.1, 0.4), (7.0, 0.02, 0.3, 0.3)])
def test_the_graphs_trapezoid_is_numpys_interpolation(shape):
    """Bit for bit in the virtual machine: at the knots, between them, before 0 and after the
    end; a hold of zero length and a fall of zero length."""
    torque = TorqueProfile(*shape)
    t = np.concatenate([[-0.01, 0.0, *shape[1:], 0.5], np.random.default_rng(2).uniform(-0.05, 0.5, 200)])
    ts, sh = ca.SX.sym("t"), ca.SX.sym("shape", TRAPEZOID_SIZE)
    fn = ca.Function("trapezoid", [ts, sh], [trapezoid_torque(ts, sh)]).map(t.size)
    got = np.asarray(fn(t, np.array(trapezoid_shape(torque.scaled(1.0), torque.peak)))).ravel()
    assert np.array_equal(got, torque.peak * torque.scaled(1.0)(t))
