"""Assumed modes of the shaft: a clamped Euler-Bernoulli beam with a tip mass and tip inertia.

The mode shapes (paper Eqs. 13-23, SPEC section 2) are

    phi_i(x) = C1 (sin lam x - sinh lam x) + C2 (cos lam x - cosh lam x),

clamped at x = 0 and, at x = L, ``EI phi'' = JR w^2 phi'`` and ``EI phi''' = -mR w^2 phi`` with
``w^2 = lam^4 EI / rho``. In the dimensionless wavenumber ``z = lam L`` the roots depend only on
``mu = mR / (rho L)`` and ``eta = JR / (rho L^3)``. Shapes are normalised so that
``int_0^L rho phi_i^2 dx = rho L`` with ``phi_i(L) > 0``.

The integrals the Lagrangian needs are computed here once per club by Gauss-Legendre
quadrature of the analytic shapes; the model graph receives them as numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

__all__ = ["ModeSet", "frequency_determinant", "solve_modes", "wavenumbers"]

# shapes are entire functions; 96 Gauss-Legendre points integrate them to round-off
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(96)


def frequency_determinant(z: float, mu: float, eta: float) -> float:
    """Determinant of the 2x2 tip boundary-condition matrix, scaled by 1/cosh(z)^2.

    Zero at the dimensionless wavenumbers ``z = lam L``. For ``mu = eta = 0`` it reduces to
    ``-2 (1 + cos z cosh z) / cosh(z)^2``, the classic cantilever equation.
    """
    s, c, S, C = np.sin(z), np.cos(z), np.sinh(z), np.cosh(z)
    a11 = -(s + S) - eta * z**3 * (c - C)
    a12 = -(c + C) + eta * z**3 * (s + S)
    a21 = -(c + C) + mu * z * (s - S)
    a22 = (s - S) + mu * z * (c - C)
    return float((a11 * a22 - a12 * a21) / C**2)


def wavenumbers(mu: float, eta: float, n: int = 2) -> np.ndarray:
    """The first ``n`` dimensionless roots ``z_i = lam_i L`` of the frequency equation."""
    if mu < 0 or eta < 0:
        raise ValueError(f"tip mass and inertia ratios must be >= 0, got mu={mu}, eta={eta}")
    roots: list[float] = []
    grid = np.linspace(1e-3, 4.0 * (n + 2), 4000 * (n + 2))
    vals = np.array([frequency_determinant(z, mu, eta) for z in grid])
    for k in np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0):
        roots.append(brentq(frequency_determinant, grid[k], grid[k + 1], args=(mu, eta), xtol=1e-15))
        if len(roots) == n:
            return np.array(roots)
    raise RuntimeError(f"found only {len(roots)} roots below z = {grid[-1]:.1f}")


@dataclass(frozen=True)
class ModeSet:
    """Normalised assumed modes of one shaft and the integrals the Lagrangian needs.

    Attributes
    ----------
    z : dimensionless roots lam_i L.
    omega : natural angular frequencies (rad/s) of the clamped club.
    coeffs : (n, 2) array of (C1, C2) per mode, for the dimensionless coordinate xi = x / L.
    length, rho, EI, tip_mass, tip_inertia : the beam data (SI).
    """

    z: np.ndarray
    omega: np.ndarray
    coeffs: np.ndarray
    length: float
    rho: float
    EI: float
    tip_mass: float
    tip_inertia: float

    @property
    def n(self) -> int:
        return len(self.z)

    def shape(self, x: np.ndarray, derivative: int = 0) -> np.ndarray:
        """``d^k phi_i / dx^k`` at positions ``x`` (m); returns an (n, len(x)) array."""
        xi = np.atleast_1d(np.asarray(x, dtype=float)) / self.length
        out = np.empty((self.n, xi.size))
        for i, (z, (c1, c2)) in enumerate(zip(self.z, self.coeffs, strict=True)):
            zx = z * xi
            s, c, S, C = np.sin(zx), np.cos(zx), np.sinh(zx), np.cosh(zx)
            # derivatives cycle: (sin - sinh) -> (cos - cosh) -> (-sin - sinh) -> (-cos - cosh)
            cyc_1 = [s - S, c - C, -s - S, -c - C, s - S]
            cyc_2 = [c - C, -s - S, -c - C, s - S, c - C]
            out[i] = (z / self.length) ** derivative * (c1 * cyc_1[derivative] + c2 * cyc_2[derivative])
        return out

    def _quad(self) -> tuple[np.ndarray, np.ndarray]:
        return 0.5 * self.length * (_GAUSS_X + 1.0), 0.5 * self.length * _GAUSS_W

    @property
    def tip(self) -> np.ndarray:
        """phi_i(L)."""
        return self.shape(self.length)[:, 0]

    @property
    def tip_slope(self) -> np.ndarray:
        """phi_i'(L)."""
        return self.shape(self.length, 1)[:, 0]

    @property
    def int_rho_phi(self) -> np.ndarray:
        """int_0^L rho phi_i dx (kg)."""
        x, w = self._quad()
        return self.rho * self.shape(x) @ w

    @property
    def int_rho_x_phi(self) -> np.ndarray:
        """int_0^L rho x phi_i dx (kg m)."""
        x, w = self._quad()
        return self.rho * self.shape(x) @ (w * x)

    @property
    def int_rho_phi_phi(self) -> np.ndarray:
        """int_0^L rho phi_i phi_j dx (kg): the shaft-only mass matrix (not diagonal)."""
        x, w = self._quad()
        p = self.shape(x)
        return self.rho * (p * w) @ p.T

    @property
    def int_ddphi_ddphi(self) -> np.ndarray:
        """int_0^L phi_i'' phi_j'' dx (1/m^3): the stiffness matrix per unit EI."""
        x, w = self._quad()
        p = self.shape(x, 2)
        return (p * w) @ p.T

    @property
    def modal_mass(self) -> np.ndarray:
        """The full mass operator: shaft + tip mass + tip inertia terms (diagonal, kg)."""
        t, ts = self.tip, self.tip_slope
        return self.int_rho_phi_phi + self.tip_mass * np.outer(t, t) + self.tip_inertia * np.outer(ts, ts)


def solve_modes(
    length: float, rho: float, EI: float, tip_mass: float, tip_inertia: float, n: int = 2
) -> ModeSet:
    """Solve the frequency equation and normalise the first ``n`` mode shapes."""
    for name, v in (("length", length), ("rho", rho), ("EI", EI)):
        if not v > 0:
            raise ValueError(f"{name} must be positive, got {v}")
    mu = tip_mass / (rho * length)
    eta = tip_inertia / (rho * length**3)
    z = wavenumbers(mu, eta, n)
    coeffs = np.empty((n, 2))
    for i, zi in enumerate(z):
        s, c, S, C = np.sin(zi), np.cos(zi), np.sinh(zi), np.cosh(zi)
        a = np.array(
            [
                [-(s + S) - eta * zi**3 * (c - C), -(c + C) + eta * zi**3 * (s + S)],
                [-(c + C) + mu * zi * (s - S), (s - S) + mu * zi * (c - C)],
            ]
        )
        coeffs[i] = np.linalg.svd(a)[2][-1]  # null vector of the singular BC matrix
    omega = z**2 / length**2 * np.sqrt(EI / rho)
    raw = ModeSet(z, omega, coeffs, length, rho, EI, tip_mass, tip_inertia)
    # normalise int rho phi^2 = rho L and fix the sign by phi(L) > 0
    scale = np.sqrt(rho * length / np.diag(raw.int_rho_phi_phi)) * np.sign(raw.tip)
    return ModeSet(z, omega, coeffs * scale[:, None], length, rho, EI, tip_mass, tip_inertia)
