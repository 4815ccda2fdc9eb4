"""The stiffened graph against an independent nonlinear multibody swing (tests/chain_model.py).

The chain (rigid shaft segments, rotational springs, exact kinematics) is converged in its
segment count by Richardson extrapolation from 8 and 16 segments; its own discretisation error
is estimated by the extrapolation's correction. R driven by its 25 N m trapezoid is the paper's
fastest swing (22 m/s), shaft damping off in both models (the chain has none), wrist damping
and the hard stopper as in SPEC 3.
"""

import dataclasses

import numpy as np
import pytest
from chain_model import Chain

from golfswing_ocp.model import model_for, parameter_vector, set_parameters
from golfswing_ocp.params import load_subject
from golfswing_ocp.simulate import simulate


def undamped_shaft(subject, *, stiffening, modes=2):
    club = dataclasses.replace(subject.club, d=(0.0,) * modes, modes=modes, geometric_stiffening=stiffening)
    return dataclasses.replace(subject, club=club)


def graph_impact(subject):
    r = simulate(subject)
    y_tip = float(model_for(subject).head(r.x[-1], r.p)[3])
    return np.array([r.impact_time, r.head_speed, r.x[-1, 1], y_tip, r.release_time])


def chain_impact(subject, segments):
    c = Chain(subject, segments).swing(rtol=1e-8)
    return np.array([c.time, c.head_speed, c.beta, c.tip_deflection, c.release_time])


QUANTITIES = ("impact time (s)", "head speed (m/s)", "beta at impact (rad)", "tip deflection (m)",
              "release time (s)")  # fmt: skip


@pytest.fixture(scope="module")
def chain_reference():
    s = undamped_shaft(load_subject("R"), stiffening=False)
    coarse, fine = chain_impact(s, 8), chain_impact(s, 16)
    correction = (fine - coarse) / 3.0  # Richardson, error ~ 1/N^2
    return fine + correction, np.abs(correction)


def test_chain_conserves_energy():
    """The chain's own check: no torque, no wrist damping, stopper out of reach."""
    s = load_subject("R")
    s = dataclasses.replace(
        s, wrist=dataclasses.replace(s.wrist, c=0.0, beta_s=10.0),
        torque=s.torque.scaled(0.0),
    )  # fmt: skip
    ch = Chain(s, 4)
    n = ch.N + 2
    y0 = np.zeros(2 * n)
    y0[:2], y0[n : n + 3] = (2.0, 1.0), (8.0, -15.0, 2.0)

    def energy(y):
        q, qd = y[:n], y[n:]
        alpha = ch.A @ q
        B = ch.A.T @ (ch.G * np.cos(alpha[None, :] - alpha[:, None])) @ ch.A + ch.B_rot
        return 0.5 * qd @ B @ qd + 0.5 * ch.k @ q[2:] ** 2

    from scipy.integrate import solve_ivp

    sol = solve_ivp(ch.rhs, (0, 0.05), y0, method="DOP853", rtol=1e-11, atol=1e-13)
    E = np.array([energy(y) for y in sol.y.T])
    assert np.abs(E / E[0] - 1).max() < 1e-8


def test_stiffened_graph_matches_the_nonlinear_chain_and_the_paper_graph_does_not(chain_reference):
    """Tolerance: twice the chain's own discretisation error (its Richardson correction at 16
    segments). The stiffened graph is within it on every impact quantity; the paper's graph is
    10-100 times outside it: head speed 1.6 % high, the tip's deflection at impact 17 mm off and
    of the other sign, the wrist released 3 ms late (the issue's independent model found the
    same)."""
    ref, chain_error = chain_reference
    tol = 2.0 * chain_error
    s = load_subject("R")
    stiff = graph_impact(undamped_shaft(s, stiffening=True, modes=4))
    paper = graph_impact(undamped_shaft(s, stiffening=False))
    for name, r, t, a, b in zip(QUANTITIES, ref, tol, stiff, paper, strict=True):
        assert abs(a - r) < t, f"stiffened graph, {name}: {a:.6g} vs chain {r:.6g} +- {t:.2g}"
        assert abs(b - r) > 10 * t, f"paper graph, {name}: {b:.6g} vs chain {r:.6g} +- {t:.2g}"
    # each ingredient matters: without the wrist's acceleration loading the shaft axially (the
    # terms of int u dm, parameters sa) the centrifugal tension alone is not enough
    half = undamped_shaft(s, stiffening=True, modes=4)
    p = parameter_vector(half)
    p = set_parameters(p, **{n: 0.0 for n in model_for(half).param_names if n.startswith("sa")})
    r = simulate(half, p=p)
    assert abs(r.head_speed - ref[1]) > 5 * tol[1] and abs(r.x[-1, 1] - ref[2]) > 5 * tol[2]
    assert 0.012 < (paper[1] - ref[1]) / ref[1] < 0.02  # too fast by 1.6 %
    assert paper[3] < -0.01 < 0 < ref[3]  # the kick at the ball: opposite sign
    assert 0.002 < paper[4] - ref[4] < 0.004  # release about 3 ms late
