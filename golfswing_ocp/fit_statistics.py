"""Statistics of least-squares fits, shared by the swing and the ring-down identification.

- :func:`ljung_box`: the portmanteau test of a residual sequence's whiteness;
- :func:`newey_west_covariance`: the HAC sandwich of a fit with autocorrelated residuals;
- :func:`t_quantile`: Student-t quantiles of two-sided intervals;
- :func:`inverse_normal_matrix`: ``(J^T J)^-1`` by a column-scaled SVD, infinite along null
  directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

__all__ = [
    "Whiteness",
    "inverse_normal_matrix",
    "ljung_box",
    "newey_west_covariance",
    "t_quantile",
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
    rho = np.array([float(e[:-k] @ e[k:]) / denom for k in range(1, lags + 1)])
    q = n * (n + 2) * float(np.sum(rho**2 / (n - np.arange(1, lags + 1))))
    return Whiteness(q, lags, float(stats.chi2.sf(q, lags)), rho)


def newey_west_covariance(J: np.ndarray, r: np.ndarray, lag: int) -> np.ndarray:
    """Heteroscedasticity- and autocorrelation-consistent covariance of a least-squares fit.

    ``cov = (J^T J)^-1 S (J^T J)^-1`` with ``S = sum_{|l| <= lag} (1 - |l|/(lag+1)) sum_t g_t
    g_{t+l}^T`` and ``g_t = J_t r_t`` (Bartlett kernel, Newey & West 1987). With ``lag = 0`` and
    white residuals it reduces to the usual ``sigma^2 (J^T J)^-1``.
    """
    g = J * r[:, None]
    S = g.T @ g
    for k in range(1, lag + 1):
        G = g[:-k].T @ g[k:]
        S += (1.0 - k / (lag + 1.0)) * (G + G.T)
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
