"""Statistics of least-squares fits, shared by the swing and the ring-down identification.

- :func:`ljung_box`: the portmanteau test of a residual sequence's whiteness;
- :func:`newey_west_covariance`: the HAC sandwich of a fit with autocorrelated residuals;
- :func:`t_quantile`: Student-t quantiles of two-sided intervals;
- :func:`inverse_normal_matrix`: ``(J^T J)^-1`` by a column-scaled SVD, infinite along null
  directions; :func:`pseudo_inverse`, ``J^+``, for sandwich covariances ``J^+ Omega J^+T``;
- :func:`rounding_error_covariance`: the exact covariance of quantisation errors whose
  sub-count phase is unknown, and :func:`quadratic_form_quantised`, ``A^T Omega A`` with it,
  in O(n log n) by sorting the phases; :func:`tapered_autocorrelation_form`, the same with a coloured
  residual's own (Bartlett-tapered) autocorrelation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import fft, signal, stats

__all__ = [
    "Whiteness",
    "autocorrelation",
    "inverse_normal_matrix",
    "ljung_box",
    "newey_west_covariance",
    "pseudo_inverse",
    "quadratic_form_quantised",
    "rounding_error_covariance",
    "t_quantile",
    "tapered_autocorrelation_form",
]


@dataclass(frozen=True)
class Whiteness:
    """Ljung-Box portmanteau test of a residual sequence.

    ``q`` is ``n (n + 2) sum_k rho_k^2 / (n - k)`` over ``lags`` lags, chi-square with ``lags``
    degrees of freedom under whiteness; ``white`` is ``p_value >= 0.05``. ``autocorr`` holds
    rho_1 .. rho_lags.
    """

    q: float
    lags: int
    p_value: float
    autocorr: np.ndarray

    @property
    def white(self) -> bool:
        return bool(self.p_value >= 0.05)

    def as_dict(self) -> dict:
        return {
            "ljung_box_q": self.q,
            "lags": self.lags,
            "p_value": self.p_value,
            "white": self.white,
            "autocorr_lag1": float(self.autocorr[0]),
        }


def ljung_box(residual: np.ndarray, lags: int = 20) -> Whiteness:
    """Ljung-Box test of ``residual`` (1-D) over ``lags`` lags."""
    e = np.asarray(residual, dtype=float) - np.mean(residual)
    n = e.size
    lags = int(min(lags, n - 1))
    denom = float(e @ e)
    if denom == 0.0:
        return Whiteness(0.0, lags, 1.0, np.zeros(lags))
    rho = autocorrelation(e, lags) / denom
    q = n * (n + 2) * float(np.sum(rho**2 / (n - np.arange(1, lags + 1))))
    return Whiteness(q, lags, float(stats.chi2.sf(q, lags)), rho)


def autocorrelation(e: np.ndarray, lags: int) -> np.ndarray:
    """The lagged sums of products of a 1-D sequence, ``sum_t e_t e_(t+k)`` for every lag ``k``
    from 1 to ``lags``, all by one FFT (zero-padded to at least twice its length, so that no lag
    wraps around).

    Parameters
    ----------
    e : numpy.ndarray
        The sequence (1-D).
    lags : int
        The largest lag (below ``e.size``).

    Returns
    -------
    numpy.ndarray
        ``lags`` sums, lag 1 first.

    Examples
    --------
    >>> import numpy as np
    >>> from golfswing_ocp.fit_statistics import autocorrelation
    >>> e = np.array([1.0, -2.0, 3.0, 0.5])
    >>> np.allclose(autocorrelation(e, 2), [e[:-1] @ e[1:], e[:-2] @ e[2:]])
    True
    """
    m = fft.next_fast_len(2 * e.size, real=True)
    spectrum = fft.rfft(e, m)
    return fft.irfft(spectrum * np.conj(spectrum), m)[1 : lags + 1]


def newey_west_covariance(J: np.ndarray, r: np.ndarray, lag: int) -> np.ndarray:
    """Heteroscedasticity- and autocorrelation-consistent covariance of a least-squares fit.

    ``cov = (J^T J)^-1 S (J^T J)^-1`` with ``S = sum_{|l| <= lag} (1 - |l|/(lag+1)) sum_t g_t
    g_{t+l}^T`` and ``g_t = J_t r_t`` (Bartlett kernel, Newey & West 1987). With ``lag = 0`` and
    white residuals it reduces to the usual ``sigma^2 (J^T J)^-1``.
    """
    g = J * r[:, None]
    S = g.T @ g
    if lag > 0:
        # the weighted sum over lags is g^T (w * g), w the Bartlett window: one FFT convolution
        # per column, so the cost no longer grows with the lag (a loop over lags is quadratic in it;
        # a 0.5 s window at 20 kHz is 10000 lags)
        w = 1.0 - np.abs(np.arange(-lag, lag + 1)) / (lag + 1.0)
        S = g.T @ signal.fftconvolve(g, w[:, None], mode="same", axes=0)
        S = 0.5 * (S + S.T)  # symmetric but for rounding
    H_inv = np.linalg.pinv(J.T @ J)
    return H_inv @ S @ H_inv


def t_quantile(confidence: float, dof: int) -> float:
    """Two-sided Student-t quantile for a ``confidence`` interval with ``dof`` degrees of freedom."""
    return float(stats.t.ppf(0.5 + confidence / 2.0, max(dof, 1)))


def inverse_normal_matrix(J: np.ndarray) -> np.ndarray:
    """``(J^T J)^-1`` from the SVD of the column-scaled ``J`` (pseudo-inverse if singular)."""
    scale = np.linalg.norm(J, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    _, sv, Vt = np.linalg.svd(J / scale, full_matrices=False)
    inv_sv2 = np.where(sv > sv[0] * 1e-14, 1.0 / np.maximum(sv, 1e-300) ** 2, np.inf)
    with np.errstate(invalid="ignore"):
        core = (Vt.T * inv_sv2) @ Vt
    # a null direction (singular value ~ 0) has unbounded variance: infinite, never a number
    return core / np.outer(scale, scale)


# --------------------------------------------------------------------------------------------
# Quantised measurements: the covariance of rounding errors with an unknown sub-count phase
# --------------------------------------------------------------------------------------------
def rounding_error_covariance(x_i: np.ndarray, x_j: np.ndarray, step: float) -> np.ndarray:
    """Covariance of the quantisation errors of samples ``x_i`` (rows) and ``x_j`` (columns).

    A quantiser of step ``q`` whose zero (sub-count phase) is unknown, uniform over a count,
    makes errors ``e = Q(x + phi) - x - phi`` that are uniform on a count and a deterministic
    function of ``x``: ``Cov(e_i, e_j) = q^2 (1/12 - d (1 - d) / 2)`` with
    ``d = frac((x_j - x_i) / q)``. Two samples a whole number of counts apart have the same
    error (covariance ``q^2 / 12``); half a count apart, ``-q^2 / 24``. It holds for a floor, a
    round or any other staircase of step ``q``: the phase is what is unknown.
    """
    d = np.mod((np.asarray(x_j)[None, :] - np.asarray(x_i)[:, None]) / step, 1.0)
    return step * step * (1.0 / 12.0 - 0.5 * d * (1.0 - d))


def quadratic_form_quantised(A: np.ndarray, x: np.ndarray, step: float, white_var: float = 0.0) -> np.ndarray:
    """``A^T Omega A`` for ``Omega`` = :func:`rounding_error_covariance` of samples ``x``, plus
    ``white_var I`` (independent noise on top of the quantisation), exact in O(n log n + n p^2).

    ``Omega`` is n x n and dense (the errors of samples a whole count apart are equal, however
    far apart in time), so it is never formed. With the phases ``u = frac(x / q)`` in [0, 1) and
    ``delta = u_j - u_i``, ``d (1 - d) = |delta| - delta^2`` for ``d = frac(delta)``, so
    ``Omega_ij = q^2 (1/12 - |u_j - u_i| / 2 + (u_j - u_i)^2 / 2)``: the constant and the square
    are sums of rank-one terms in ``sum A``, ``sum u A`` and ``sum u^2 A``; the absolute value
    is, once the samples are sorted by phase, ``M + M^T`` with
    ``M = sum_i A_i^T (u_i P0_i - P1_i)``, where ``P0_i`` and ``P1_i`` are the prefix sums of
    ``A`` and ``u A`` over the samples of lower phase. Equal to the dense form to rounding
    (tests/test_fit_statistics.py, against :func:`rounding_error_covariance`).

    Parameters
    ----------
    A : numpy.ndarray
        Shape (n, p): one row per sample.
    x : numpy.ndarray
        The n quantised samples (or the values they quantise), in units of ``step``'s.
    step : float
        The quantiser's step ``q``.
    white_var : float, optional
        The variance of independent noise added to each sample.

    Returns
    -------
    numpy.ndarray
        The symmetric p x p matrix.

    Examples
    --------
    >>> import numpy as np
    >>> from golfswing_ocp.fit_statistics import quadratic_form_quantised, rounding_error_covariance
    >>> x, A = np.array([0.0, 0.25, 1.0, 1.6]), np.ones((4, 1))
    >>> dense = A.T @ rounding_error_covariance(x, x, 1.0) @ A
    >>> bool(np.allclose(quadratic_form_quantised(A, x, 1.0), dense, rtol=1e-14, atol=0))
    True
    """
    A = np.asarray(A, dtype=float)
    A = A.reshape(A.shape[0], -1)
    u = np.mod(np.asarray(x, dtype=float).ravel() / step, 1.0)
    order = np.argsort(u, kind="stable")
    u, As = u[order], A[order]
    s0, s1, s2 = As.sum(axis=0), (u[:, None] * As).sum(axis=0), ((u * u)[:, None] * As).sum(axis=0)
    # prefix sums over the samples of strictly lower phase (ties add |delta| = 0 either way)
    P0 = np.cumsum(As, axis=0) - As
    P1 = np.cumsum(u[:, None] * As, axis=0) - u[:, None] * As
    M = As.T @ (u[:, None] * P0 - P1)
    square = np.outer(s0, s2) - 2.0 * np.outer(s1, s1) + np.outer(s2, s0)
    out = step * step * (np.outer(s0, s0) / 12.0 - 0.5 * (M + M.T) + 0.5 * square)
    out += white_var * (A.T @ A)
    return 0.5 * (out + out.T)


def pseudo_inverse(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``J^+ = (J^T J)^-1 J^T`` by the SVD of the column-scaled ``J``, and a mask of the
    columns that lie along a null direction (their variance is unbounded)."""
    scale = np.linalg.norm(J, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    U, sv, Vt = np.linalg.svd(J / scale, full_matrices=False)
    keep = sv > sv[0] * 1e-14
    pinv = (Vt[keep].T / sv[keep]) @ U[:, keep].T
    null = np.any(np.abs(Vt[~keep]) > 1e-8, axis=0) if (~keep).any() else np.zeros(J.shape[1], bool)
    return pinv / scale[:, None], null


def tapered_autocorrelation_form(A: np.ndarray, residual: np.ndarray, lag: int) -> np.ndarray:
    """``A^T R A`` for ``R_ij = (1 - |i - j| / (lag + 1)) rho_|i-j|``, the Bartlett-tapered
    autocorrelation matrix of ``residual`` (rows of ``A`` and ``residual`` aligned).

    The biased sample autocorrelation is a positive semi-definite sequence and so is the
    Bartlett window; their product is too (Schur), so ``R`` is a valid correlation matrix. For a
    coloured residual it replaces the identity of the white-noise model: a model error that
    persists over many samples informs the fit less than as many independent errors.
    """
    e = np.asarray(residual, dtype=float) - np.mean(residual)
    denom = float(e @ e)
    lag = min(lag, e.size - 1)
    if denom == 0.0 or lag < 1:
        return A.T @ A
    k = np.arange(1, lag + 1)
    c = (1.0 - k / (lag + 1.0)) * autocorrelation(e, lag) / denom
    # A^T R A = A^T (R A), R A by one FFT convolution per column with the kernel R's rows share
    # (R is Toeplitz): O(n log n) rather than a product A[:-k]^T A[k:] for every lag k
    kernel = np.concatenate([c[::-1], [1.0], c])
    RA = signal.fftconvolve(A, kernel[:, None], mode="same", axes=0)
    out = A.T @ RA
    return 0.5 * (out + out.T)  # symmetric but for rounding
