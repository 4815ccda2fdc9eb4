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


def test_the_fft_autocorrelations_are_the_lagged_dot_products():
    """Ljung-Box's and the tapered form's autocorrelations by FFT, against the direct sums and the
    tapered form's own definition, A^T R A with R built entry by entry."""
    from golfswing_ocp.fit_statistics import autocorrelation, ljung_box, tapered_autocorrelation_form

    rng = np.random.default_rng(3)
    e = np.cumsum(rng.standard_normal(500)) * 0.1 + rng.standard_normal(500)  # strongly coloured
    direct = np.array([e[:-k] @ e[k:] for k in range(1, 41)])
    np.testing.assert_allclose(autocorrelation(e, 40), direct, rtol=1e-10, atol=1e-10 * (e @ e))
    c = e - e.mean()
    rho = np.array([c[:-k] @ c[k:] for k in range(1, 21)]) / (c @ c)
    np.testing.assert_allclose(ljung_box(e, 20).autocorr, rho, rtol=0, atol=1e-13)
    A, lag = rng.standard_normal((500, 4)), 30
    i, j = np.indices((500, 500))
    d = np.abs(i - j)
    full = np.concatenate([[c @ c], [c[:-k] @ c[k:] for k in range(1, 500)]]) / (c @ c)
    R = np.where(d <= lag, (1.0 - d / (lag + 1.0)) * full[d], 0.0)
    np.testing.assert_allclose(tapered_autocorrelation_form(A, e, lag), A.T @ R @ A, rtol=1e-11, atol=1e-11)
