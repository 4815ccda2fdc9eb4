"""The simulator's lean step against the model graph: the same dynamics to 1e-12."""

import dataclasses

import numpy as np
import pytest

from golfswing_ocp.leanstep import derive_for, lean_step
from golfswing_ocp.model import build_model, param_names, parameter_vector
from golfswing_ocp.params import load_subject

SHAFTS = [(2, False), (2, True), (3, False), (3, True), (1, False)]


def subject(n, stiff):
    s = load_subject("R")
    d = (s.club.d + (0.0,) * n)[:n]
    return dataclasses.replace(s, club=dataclasses.replace(s.club, modes=n, geometric_stiffening=stiff, d=d))


def random_cases(n, stiff, gravity, rng, count=40):
    """States of a swing (angles anywhere, deflections to 5 cm, rates to ~30 rad/s), inputs,
    and the club's parameters each scaled by a random factor in [0.8, 1.2]."""
    p0 = parameter_vector(subject(n, stiff))
    g = param_names(n, stiff).index("g0")
    for _ in range(count):
        p = p0 * rng.uniform(0.8, 1.2, p0.size)
        p[g] = rng.uniform(2.0, 9.81) if gravity else 0.0
        x = np.concatenate([rng.uniform(-4, 4, 2), rng.normal(0, 0.03, n), rng.normal(0, 15, 2),
                            rng.normal(0, 2, n)])  # fmt: skip
        x[1] = p[param_names(n, stiff).index("beta_s")] + rng.uniform(-0.5, 0.02)  # both sides
        yield x, rng.normal(0, 30, 2), p


@pytest.mark.parametrize("n, stiff", SHAFTS)
@pytest.mark.parametrize("gravity", [True, False])
@pytest.mark.parametrize("turned", [False, True])
def test_lean_dynamics_equal_the_model_graph(n, stiff, gravity, turned):
    """Both stage forms: the classic (the OCP's) and the turned one (the simulator's: sin and cos
    of a stage's angles from the step's start by the angle-sum identities)."""
    rng = np.random.default_rng(13 + n + 7 * stiff + 3 * gravity)
    for contact in ("hard", "smooth"):
        model = build_model(contact, n_modes=n, stiffening=stiff)
        lean = lean_step(model, gravity, turned=turned)
        for x, u, p in random_cases(n, stiff, gravity, rng, count=20):
            pd = np.asarray(lean.derive(p)).ravel()
            ref = np.asarray(model.f(x, u, p)).ravel()
            got = np.asarray(lean.f(x, u, pd)).ravel()
            assert np.abs(got - ref).max() <= 1e-12 * np.abs(ref).max()
            U, h = np.column_stack([u, 0.5 * u, -u]), 1e-4
            ref = np.asarray(model.step(x, U, p, h)).ravel()
            got = np.asarray(lean.step(x, U, pd, h)).ravel()
            assert np.abs(got - ref).max() <= 1e-12 * np.abs(ref).max()


@pytest.mark.parametrize("n, stiff", [(2, True), (3, True)])
def test_the_flexible_mass_block_stays_constant_with_stiffening(n, stiff):
    """What the lean solve assumes: B_qq = Bq at every state; only B's coupling rows vary."""
    model = build_model(n_modes=n, stiffening=stiff)
    rng = np.random.default_rng(5)
    for x, _, p in random_cases(n, stiff, True, rng, count=10):
        B = np.array(model.terms(x, p)[0])
        B0 = np.array(model.terms(np.zeros_like(x), p)[0])
        assert np.abs(B[2:, 2:] - B0[2:, 2:]).max() <= 1e-15 * np.abs(B0[2:, 2:]).max()
        assert np.abs(B[:2, 2:] - B0[:2, 2:]).max() > 1e-6 * np.abs(B0[:2, 2:]).max()


def test_the_gravity_free_variant_is_chosen_exactly_when_g0_is_zero():
    model = build_model()
    p = parameter_vector(load_subject("H1"))  # the paper's horizontal swing plane: g0 = 0
    assert not derive_for(model, p)[0].gravity
    p[param_names().index("g0")] = 1e-3
    assert derive_for(model, p)[0].gravity


def test_the_lean_step_is_leaner():
    """The point of it (the figures are benchmarks: golfswing bench --json, step_ops)."""
    for n, stiff in SHAFTS[:2]:
        model = build_model(n_modes=n, stiffening=stiff)
        assert lean_step(model, True).step.n_instructions() < 0.7 * model.step.n_instructions()


@pytest.mark.parametrize("name", ["R", "H1", "H2", "H3"])
@pytest.mark.parametrize("n, stiff", SHAFTS)
def test_the_diagonal_step_on_the_real_clubs_equals_the_model_graph(name, n, stiff):
    """The shipped clubs' modes are orthogonal under Bq and k: derive_for takes the diagonal step.
    It equals the graph to 1e-12 with the off-diagonal entries (rounding, <= 2e-13 of the
    diagonal) set to zero, and the graph of the clubs' own parameters to 1e-10 (what dropping
    them costs at these states, whose deflections and rates exceed any swing's)."""
    s = load_subject(name)
    d = (s.club.d + (0.0,) * n)[:n]
    s = dataclasses.replace(s, club=dataclasses.replace(s.club, modes=n, geometric_stiffening=stiff, d=d))
    p0, g = parameter_vector(s), param_names(n, stiff).index("g0")
    model = build_model(n_modes=n, stiffening=stiff)
    rng = np.random.default_rng(len(name) + 5 * n + stiff)
    for g0 in (0.0, 4.0):
        p = p0.copy()
        p[g] = g0
        lean, pd = derive_for(model, p)
        assert lean.diagonal
        p_orth = p.copy()
        for i in range(1, n + 1):
            for j in range(i + 1, n + 1):
                p_orth[[param_names(n, stiff).index(f"{pre}{i}{j}") for pre in ("Bq", "k")]] = 0.0
        for x, u, _ in random_cases(n, stiff, False, rng, count=10):
            got = np.asarray(lean.f(x, u, pd)).ravel()
            ref = np.asarray(model.f(x, u, p_orth)).ravel()
            assert np.abs(got - ref).max() <= 1e-12 * np.abs(ref).max()
            ref = np.asarray(model.f(x, u, p)).ravel()
            assert np.abs(got - ref).max() <= 1e-10 * np.abs(ref).max()


def test_coupled_modes_take_the_general_step():
    """An off-diagonal mass or stiffness entry that is not rounding: the general step, and it
    still equals the graph (the diagonal one would not)."""
    names = param_names(2, False)
    p = parameter_vector(load_subject("H1"))
    model = build_model()
    assert derive_for(model, p)[0].diagonal
    for key, diag in (("Bq12", ("Bq11", "Bq22")), ("k12", ("k11", "k22"))):
        q = p.copy()
        q[names.index(key)] = 0.05 * np.sqrt(q[names.index(diag[0])] * q[names.index(diag[1])])
        lean, pd = derive_for(model, q)
        assert not lean.diagonal
        x, u = np.array([0.3, -0.2, 0.01, -0.004, 8.0, 3.0, 0.5, -2.0]), np.array([20.0, 1.0])
        ref = np.asarray(model.f(x, u, q)).ravel()
        assert np.abs(np.asarray(lean.f(x, u, pd)).ravel() - ref).max() <= 1e-12 * np.abs(ref).max()
        diag_lean = lean_step(model, False, True)
        wrong = np.asarray(diag_lean.f(x, u, np.asarray(diag_lean.derive(q)).ravel())).ravel()
        assert np.abs(wrong - ref).max() > 1e-6 * np.abs(ref).max()
