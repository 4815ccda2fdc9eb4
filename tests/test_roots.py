"""The bracketed root finder the model uses (golfswing_ocp/roots.py), against scipy's brentq."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from golfswing_ocp.modes import frequency_determinant, wavenumbers
from golfswing_ocp.roots import bracketed_roots


def test_many_brackets_agree_with_brentq_each_solved_alone():
    rng = np.random.default_rng(7)
    k = rng.uniform(0.5, 5.0, 40)
    c = rng.uniform(-0.9, 0.9, 40)

    def f(x):
        return np.tanh(k * x) - c + 0.05 * x**3

    lo, hi = np.full(40, -3.0), np.full(40, 3.0)
    got = bracketed_roots(f, lo, hi, xtol=1e-14, rtol=1e-14)
    want = [brentq(lambda x, i=i: float(np.tanh(k[i] * x) - c[i] + 0.05 * x**3), -3, 3, xtol=1e-15)
            for i in range(40)]  # fmt: skip
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-14)


def test_a_function_at_its_rounding_floor_still_closes_its_bracket():
    """Where f is only rounding noise near the root, regula falsi alone lands on one end again and
    again; the minimum step closes the bracket within the tolerance in few calls."""
    calls = []

    def f(x):
        calls.append(1)
        return (1.0 + 1e-7 * (x - 0.3)) - 1.0  # resolves x - 0.3 only to ~2e-9

    r = bracketed_roots(f, np.zeros(3), np.ones(3), xtol=0.0, rtol=1e-10)
    np.testing.assert_allclose(r, 0.3, rtol=1e-8)
    assert len(calls) < 60


def test_the_cantilever_wavenumbers_are_the_classic_ones():
    """mu = eta = 0: 1 + cos z cosh z = 0 (its roots to 1e-15, solved in extended precision)."""
    def classic(z):
        z = np.longdouble(z)
        return float((1 + np.cos(z) * np.cosh(z)) / np.cosh(z))

    want = [brentq(classic, a, a + 0.6, xtol=1e-16) for a in (1.6, 4.4, 7.6, 10.7)]
    np.testing.assert_allclose(wavenumbers(0.0, 0.0, 4), want, rtol=1e-12)
    for mu, eta in ((0.3, 0.01), (2.0, 0.5)):  # a tip mass and inertia: each root is a zero
        for z in wavenumbers(mu, eta, 3):
            assert abs(frequency_determinant(z, mu, eta)) < 1e-9


def test_a_bracket_without_a_sign_change_is_refused():
    with pytest.raises(ValueError, match="bracket 1"):
        bracketed_roots(lambda x: x**2 - 1.0, np.array([0.0, 2.0]), np.array([2.0, 3.0]))
