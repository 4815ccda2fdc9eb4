"""The O(n log n) rounding-error contraction against the dense O(n^2) form (issue 22 section 3)."""

from __future__ import annotations

import numpy as np
import pytest

from golfswing_ocp.fit_statistics import quadratic_form_quantised, rounding_error_covariance


def _dense(A, x, q, white=0.0):
    """Today's O(n^2) form: the covariance built in full, then contracted."""
    return A.T @ (rounding_error_covariance(x, x, q) + white * np.eye(x.size)) @ A


@pytest.mark.parametrize("seed", range(5))
def test_the_sorted_contraction_is_the_dense_one(seed):
    rng = np.random.default_rng(seed)
    n, p = rng.integers(2, 400), rng.integers(1, 6)
    q = rng.uniform(1e-4, 1.0)
    x = np.cumsum(rng.uniform(-3 * q, 3 * q, n))  # a moving signal, several counts a sample
    A = rng.standard_normal((n, p))
    white = rng.uniform(0, q * q)
    dense = _dense(A, x, q, white)
    scale = np.abs(A).sum(axis=0)
    # relative to the largest possible entry q^2/12 * sum|A_a| sum|A_b|
    tol = 1e-12 * q * q / 12 * np.outer(scale, scale) + 1e-12 * white * np.outer(scale, scale)
    assert np.all(np.abs(quadratic_form_quantised(A, x, q, white) - dense) <= tol)


def test_ties_and_whole_counts_apart():
    """Samples a whole count apart share their error (covariance q^2/12); tied phases sort either
    way and change nothing."""
    q = 0.5
    x = np.array([0.0, 0.5, 1.0, 0.25, 0.75, 0.25])
    A = np.eye(6)
    np.testing.assert_allclose(quadratic_form_quantised(A, x, q), rounding_error_covariance(x, x, q),
                               rtol=0, atol=1e-15)  # fmt: skip
    assert quadratic_form_quantised(A, x, q)[0, 2] == pytest.approx(q * q / 12, rel=1e-14)
    assert quadratic_form_quantised(A, x, q)[0, 3] == pytest.approx(-q * q / 24, rel=1e-14)  # half a count
