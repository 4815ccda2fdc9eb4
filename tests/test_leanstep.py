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
def test_lean_dynamics_equal_the_model_graph(n, stiff, gravity):
    rng = np.random.default_rng(13 + n + 7 * stiff + 3 * gravity)
    for contact in ("hard", "smooth"):
        model = build_model(contact, n_modes=n, stiffening=stiff)
        lean = lean_step(model, gravity)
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
