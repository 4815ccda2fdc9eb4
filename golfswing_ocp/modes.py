"""Assumed modes of the shaft: a clamped Euler-Bernoulli beam with a tip mass and tip inertia.

The mode shapes (paper Eqs. 13-23, SPEC section 2) are

    phi_i(x) = C1 (sin lam x - sinh lam x) + C2 (cos lam x - cosh lam x),

clamped at x = 0 and, at x = L, ``EI phi'' = JR w^2 phi'`` and ``EI phi''' = -mR w^2 phi`` with
``w^2 = lam^4 EI / rho``. In the dimensionless wavenumber ``z = lam L`` the roots depend only on
``mu = mR / (rho L)`` and ``eta = JR / (rho L^3)``. Shapes are normalised so that
``int_0^L rho phi_i^2 dx = rho L`` with ``phi_i(L) > 0``.

The integrals the Lagrangian needs are computed here once per club by Gauss-Legendre
quadrature of the analytic shapes; the model graph receives them as numbers.

A tapered shaft (``EI(x)``, ``rho(x)`` piecewise linear, :class:`ShaftProfile`) has no closed-form
modes: :func:`solve_profile_modes` computes them with Hermite-cubic beam elements (the tip mass
and rotary inertia lumped on the last node) and a generalised symmetric eigen-solve, with the
same normalisation. :class:`ProfileModeSet` offers the same integrals as :class:`ModeSet`.

Geometric stiffening (SPEC 1) needs the shaft's axial shortening
``u(x) = -1/2 q^T S(x) q`` with ``S_ij(x) = int_0^x phi_i' phi_j' ds``; both mode sets give
``S(x)`` and its mass moments (:func:`shortening_integrals`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .roots import bracketed_roots

__all__ = [
    "ModeSet",
    "ProfileModeSet",
    "fourth_order_integrals",
    "frequency_determinant",
    "pair_terms",
    "quartic_terms",
    "shortening_integrals",
    "solve_modes",
    "solve_profile_modes",
    "wavenumbers",
]

# shapes are entire functions; 96 Gauss-Legendre points integrate them to round-off
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(96)


def frequency_determinant(z: float, mu: float, eta: float) -> float:
    """Determinant of the 2x2 tip boundary-condition matrix, scaled by 1/cosh(z)^2.

    Zero at the dimensionless wavenumbers ``z = lam L``. For ``mu = eta = 0`` it reduces to
    ``-2 (1 + cos z cosh z) / cosh(z)^2``, the classic cantilever equation.
    """
    return float(_determinant(z, mu, eta))


def _determinant(z: float | np.ndarray, mu: float, eta: float) -> float | np.ndarray:
    """:func:`frequency_determinant` elementwise: the root scan evaluates a whole grid at once."""
    s, c, S, C = np.sin(z), np.cos(z), np.sinh(z), np.cosh(z)
    a11 = -(s + S) - eta * z**3 * (c - C)
    a12 = -(c + C) + eta * z**3 * (s + S)
    a21 = -(c + C) + mu * z * (s - S)
    a22 = (s - S) + mu * z * (c - C)
    return (a11 * a22 - a12 * a21) / C**2


def wavenumbers(mu: float, eta: float, n: int = 2) -> np.ndarray:
    """The first ``n`` dimensionless roots ``z_i = lam_i L`` of the frequency equation."""
    if mu < 0 or eta < 0:
        raise ValueError(f"tip mass and inertia ratios must be >= 0, got mu={mu}, eta={eta}")
    grid = np.linspace(1e-3, 4.0 * (n + 2), 4000 * (n + 2))
    vals = _determinant(grid, mu, eta)  # only its signs are used: they bracket the roots
    k = np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)[:n]
    if k.size < n:
        raise RuntimeError(f"found only {k.size} roots below z = {grid[-1]:.1f}")
    return bracketed_roots(lambda z: _determinant(z, mu, eta), grid[k], grid[k + 1], xtol=1e-15)


class _ModeIntegrals:
    """The integrals the Lagrangian needs, by quadrature of a mode set's shapes.

    A mode set supplies ``z``, ``EI``, ``tip_mass``, ``tip_inertia``, ``shape(x, derivative)``,
    ``_quad()`` (points and weights over the shaft), ``rho_at(x)``, ``_relative_stiffness(x)``
    (``EI(x) / EI``), ``tip`` and ``tip_slope``; the uniform and the tapered shaft share
    everything below.
    """

    @property
    def n(self) -> int:
        return len(self.z)

    @property
    def int_rho_phi(self) -> np.ndarray:
        """int_0^L rho phi_i dx (kg)."""
        x, w = self._quad()
        return self.shape(x) @ (w * self.rho_at(x))

    @property
    def int_rho_x_phi(self) -> np.ndarray:
        """int_0^L rho x phi_i dx (kg m)."""
        x, w = self._quad()
        return self.shape(x) @ (w * self.rho_at(x) * x)

    @property
    def int_rho_phi_phi(self) -> np.ndarray:
        """int_0^L rho phi_i phi_j dx (kg): the shaft-only mass matrix (not diagonal)."""
        x, w = self._quad()
        p = self.shape(x)
        return (p * (w * self.rho_at(x))) @ p.T

    @property
    def int_ddphi_ddphi(self) -> np.ndarray:
        """``int (EI(x) / EI) phi_i'' phi_j'' dx`` (1/m^3): the stiffness matrix per unit EI."""
        x, w = self._quad()
        p = self.shape(x, 2)
        return (p * (w * self._relative_stiffness(x))) @ p.T

    @property
    def modal_mass(self) -> np.ndarray:
        """The full mass operator: shaft + tip mass + tip inertia terms (diagonal, kg)."""
        t, ts = self.tip, self.tip_slope
        return self.int_rho_phi_phi + self.tip_mass * np.outer(t, t) + self.tip_inertia * np.outer(ts, ts)

    def shortening(self, x: np.ndarray) -> np.ndarray:
        """``S_ij(x) = int_0^x phi_i' phi_j' ds`` (1/m) at positions ``x``: an (n, n, len(x)) array."""
        return _shortening(self, x)


@dataclass(frozen=True)
class ModeSet(_ModeIntegrals):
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

    def rho_at(self, x: np.ndarray) -> np.ndarray:
        return np.full(np.shape(x), self.rho)

    def _relative_stiffness(self, x: np.ndarray) -> np.ndarray:
        # exactly 1: the stiffness integrals of a uniform shaft never read EI (sweeps rely on it)
        return np.ones(np.shape(x))

    def _tension(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``int_x^L rho ds`` and ``int_x^L rho s ds``: the shaft beyond x, per unit spin."""
        L = self.length
        return self.rho * (L - x), self.rho * (L**2 - x**2) / 2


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


def _shortening(modes: ModeSet | ProfileModeSet, x: np.ndarray) -> np.ndarray:
    x = np.atleast_1d(np.asarray(x, dtype=float))
    out = np.empty((modes.n, modes.n, x.size))
    for k, xk in enumerate(x):
        # S(x) = int_0^x of products of slopes: Gauss on [0, x]
        s, w = 0.5 * xk * (_GAUSS_X + 1.0), 0.5 * xk * _GAUSS_W
        d = modes.shape(s, 1)
        out[:, :, k] = (d * w) @ d.T
    return out


def shortening_integrals(modes: ModeSet | ProfileModeSet, offset: float) -> dict[str, np.ndarray]:
    """The mass moments of the axial shortening ``u(x) = -1/2 q^T S(x) q`` (SPEC 1).

    With ``dm`` the shaft (rho dx) and the head (mR at x = L), and the head point at ``offset + L``
    from the reference point along the shaft's axis (the wrist: ``offset`` is the grip length):

    - ``tip``: ``S(L)`` (1/m), the head's shortening ``u(L) = -1/2 q^T S(L) q``;
    - ``mass``: ``int S(x) dm = int_0^L phi' phi'^T (N0(s) + mR) ds`` (kg/m), so that
      ``int u dm = -1/2 q^T mass q``;
    - ``moment``: ``int (offset + x) S(x) dm`` (kg), i.e. the slope products weighted by the
      centrifugal tension per unit spin ``int_s^L rho (offset + x) dx + mR (offset + L)``: the
      geometric stiffness of the shaft spinning about the reference point.

    ``N0(s) = int_s^L rho dx`` is the shaft beyond s; swapping the order of integration turns the
    double integrals into single ones, integrated by the mode set's own quadrature.
    """
    x, w = modes._quad()
    d = modes.shape(x, 1)
    n0, n1 = modes._tension(x)
    mR, L = modes.tip_mass, modes.length

    def weighted(weight: np.ndarray | float) -> np.ndarray:
        return (d * (w * weight)) @ d.T

    return {
        "tip": weighted(1.0),
        "mass": weighted(n0 + mR),
        "moment": weighted(n1 + offset * n0 + mR * (offset + L)),
    }


def quartic_terms(n: int) -> tuple[tuple[int, int, int, int], ...]:
    """The monomials ``q_i q_j q_k q_l`` (``i <= j <= k <= l``, 0-based) of a quartic form in n modes."""
    return tuple(itertools.combinations_with_replacement(range(n), 4))


def pair_terms(n: int) -> tuple[tuple[int, int], ...]:
    """The products ``q_i q_j`` (``i <= j``, 0-based): the upper triangle, row by row."""
    return tuple((i, j) for i in range(n) for j in range(i, n))


def _quartic(t: np.ndarray) -> np.ndarray:
    """Coefficients of the quartic form ``sum t_ijkl q_i q_j q_k q_l`` on :func:`quartic_terms`:
    every ordered index tuple added to its sorted monomial."""
    n = t.shape[0]
    index = {c: m for m, c in enumerate(quartic_terms(n))}
    out = np.zeros(len(index))
    for ijkl in np.ndindex(t.shape):
        out[index[tuple(sorted(ijkl))]] += t[ijkl]
    return out


def fourth_order_integrals(modes: ModeSet | ProfileModeSet, offset: float) -> dict[str, np.ndarray]:
    """The shaft's fourth-order geometric integrals (SPEC 1, issue 19): with them ``T`` and ``V``
    of the stiffened model are complete to fourth order in the elastic coordinates.

    ``dm`` and ``offset`` as in :func:`shortening_integrals`; ``s_p(x)`` the entries of
    ``S(x)`` on :func:`pair_terms` with the off-diagonal ones doubled, so that
    ``u2 = -1/2 sum_p s_p sigma_p`` with ``sigma_p = q_i q_j``:

    - ``uu``: ``int s_p s_r dm`` (kg/m^2), a symmetric matrix over pairs: ``int u2^2 dm`` and
      ``int u2'^2 dm`` are ``1/4 sigma^T uu sigma`` and ``1/4 sigma'^T uu sigma'``;
    - ``vu``: ``int phi_i s_p dm`` (kg/m), (n, pairs): ``int v u2 dm = -1/2 q^T vu sigma``;
    - the fourth-order shortening ``u4(x) = -1/8 int_0^x v'^4 ds`` (inextensible shaft:
      ``u = int_0^x (sqrt(1 - v'^2) - 1) ds``), as quartic-form coefficients on
      :func:`quartic_terms` of ``int u4 dm`` (``ra``, kg/m^3), ``int (offset + x) u4 dm``
      (``rc``, kg/m^2) and ``u4(L)`` (``rL``, 1/m^3), each times ``-8``;
    - ``kv``: the bending energy's fourth-order part, ``1/2 EI int (EI(x)/EI) v''^2 v'^2 dx``
      (the exact curvature ``v'' / sqrt(1 - v'^2)`` squared, to fourth order), as ``1/2 EI``
      times the quartic form ``kv`` (1/m^5).
    """
    x, w = modes._quad()
    n, mR, L = modes.n, modes.tip_mass, modes.length
    pairs = pair_terms(n)
    mult = np.array([1.0 if i == j else 2.0 for i, j in pairs])

    def pair_rows(S: np.ndarray) -> np.ndarray:  # (n, n, m) -> (pairs, m)
        return np.array([S[i, j] for i, j in pairs]) * mult[:, None]

    sp, sL = pair_rows(_shortening(modes, x)), pair_rows(_shortening(modes, np.array([L])))
    wm = w * modes.rho_at(x)
    uu = (sp * wm) @ sp.T + mR * sL @ sL.T
    vu = (modes.shape(x) * wm) @ sp.T + mR * modes.shape(np.array([L])) @ sL.T
    d, dd = modes.shape(x, 1), modes.shape(x, 2)
    n0, n1 = modes._tension(x)

    def four(a: np.ndarray, b: np.ndarray, weight: np.ndarray) -> np.ndarray:
        return _quartic(np.einsum("im,jm,km,lm,m->ijkl", a, a, b, b, weight))

    return {
        "uu": uu,
        "vu": vu,
        "ra": four(d, d, w * (n0 + mR)),
        "rc": four(d, d, w * (n1 + offset * n0 + mR * (offset + L))),
        "rL": four(d, d, w),
        "kv": four(dd, d, w * modes._relative_stiffness(x)),
    }


# --------------------------------------------------------------------------------------------
# Tapered shafts: Hermite-cubic finite elements
# --------------------------------------------------------------------------------------------
# 6 Gauss points per element integrate (cubic shape)^2 x (linear rho or EI) exactly
_ELEM_X, _ELEM_W = np.polynomial.legendre.leggauss(6)
_ELEM_X, _ELEM_W = 0.5 * (_ELEM_X + 1.0), 0.5 * _ELEM_W


def _hermite(s: np.ndarray, h: np.ndarray, derivative: int) -> np.ndarray:
    """The 4 Hermite-cubic basis functions (w0, theta0, w1, theta1) at local s in [0, 1],
    differentiated ``derivative`` times in x (element length ``h``); shape (4, len(s))."""
    s, h = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(h, dtype=float))
    one = np.ones_like(s)
    basis = {
        0: (1 - 3 * s**2 + 2 * s**3, s - 2 * s**2 + s**3, 3 * s**2 - 2 * s**3, -(s**2) + s**3),
        1: (-6 * s + 6 * s**2, 1 - 4 * s + 3 * s**2, 6 * s - 6 * s**2, -2 * s + 3 * s**2),
        2: (-6 + 12 * s, -4 + 6 * s, 6 - 12 * s, -2 + 6 * s),
        3: (12 * one, 6 * one, -12 * one, 6 * one),
    }[derivative]
    # the slope functions carry a factor h; each x-derivative divides by h
    return np.stack([basis[0], h * basis[1], basis[2], h * basis[3]]) / h**derivative


@dataclass(frozen=True)
class ProfileModeSet(_ModeIntegrals):
    """Assumed modes of a shaft with piecewise-linear ``EI(x)`` and ``rho(x)`` (Hermite cubics).

    Attributes
    ----------
    z : equivalent dimensionless roots ``L (omega^2 rho_mean / EI)^(1/4)`` (lam_i L when uniform).
    omega : natural angular frequencies (rad/s) of the clamped club.
    nodes : element node positions (m); ``dofs`` (n, 2 len(nodes)): the nodal deflections and
        slopes of each normalised mode.
    profile_x, profile_ei, profile_rho : the profile (m, N m^2, kg/m), linear between the points.
    length, tip_mass, tip_inertia : as for :class:`ModeSet`; ``rho`` is the mean mass per length
    (``int rho dx = rho L``) and ``EI`` the stiffness scale: ``int_ddphi_ddphi`` is weighted by
    ``EI(x) / EI``, so that the model's stiffness ``EI * int_ddphi_ddphi`` is the profile's.
    """

    z: np.ndarray
    omega: np.ndarray
    nodes: np.ndarray
    dofs: np.ndarray
    profile_x: np.ndarray
    profile_ei: np.ndarray
    profile_rho: np.ndarray
    length: float
    rho: float
    EI: float
    tip_mass: float
    tip_inertia: float

    def shape(self, x: np.ndarray, derivative: int = 0) -> np.ndarray:
        """``d^k phi_i / dx^k`` at positions ``x`` (m); returns an (n, len(x)) array."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        e = np.clip(np.searchsorted(self.nodes, x, side="right") - 1, 0, self.nodes.size - 2)
        h = self.nodes[e + 1] - self.nodes[e]
        basis = _hermite((x - self.nodes[e]) / h, h, derivative)  # (4, m)
        idx = 2 * e[None, :] + np.arange(4)[:, None]  # (4, m) global dof numbers
        return np.einsum("km,nkm->nm", basis, self.dofs[:, idx])

    def _quad(self) -> tuple[np.ndarray, np.ndarray]:
        a, h = self.nodes[:-1], np.diff(self.nodes)
        return (a[:, None] + h[:, None] * _ELEM_X).ravel(), (h[:, None] * _ELEM_W).ravel()

    def rho_at(self, x: np.ndarray) -> np.ndarray:
        return np.interp(x, self.profile_x, self.profile_rho)

    def ei_at(self, x: np.ndarray) -> np.ndarray:
        return np.interp(x, self.profile_x, self.profile_ei)

    def _relative_stiffness(self, x: np.ndarray) -> np.ndarray:
        return self.ei_at(x) / self.EI

    def rigid_moment(self, offset: float, power: int) -> float:
        """``int_0^L rho (offset + x)^power dx`` (exact: polynomial on each element)."""
        x, w = self._quad()
        return float(np.sum(w * self.rho_at(x) * (offset + x) ** power))

    def _tension(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``int_x^L rho ds`` and ``int_x^L rho s ds``, exactly for the piecewise-linear rho."""
        xp, rp = self.profile_x, self.profile_rho

        def cumulative(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            k = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, xp.size - 2)
            slope = np.diff(rp) / np.diff(xp)
            seg0 = np.concatenate([[0.0], np.cumsum(0.5 * (rp[1:] + rp[:-1]) * np.diff(xp))])
            a, b = xp[:-1], xp[1:]
            full1 = rp[:-1] * (b**2 - a**2) / 2 + slope * ((b**3 - a**3) / 3 - a * (b**2 - a**2) / 2)
            seg1 = np.concatenate([[0.0], np.cumsum(full1)])
            a, r, m = xp[k], rp[k], slope[k]
            f0 = seg0[k] + r * (x - a) + m * (x - a) ** 2 / 2
            f1 = seg1[k] + r * (x**2 - a**2) / 2 + m * ((x**3 - a**3) / 3 - a * (x**2 - a**2) / 2)
            return f0, f1

        x = np.asarray(x, dtype=float)
        f0, f1 = cumulative(x)
        end0, end1 = cumulative(np.array([self.length]))
        return end0[0] - f0, end1[0] - f1

    @property
    def tip(self) -> np.ndarray:
        return self.dofs[:, -2].copy()

    @property
    def tip_slope(self) -> np.ndarray:
        return self.dofs[:, -1].copy()


def solve_profile_modes(
    x: np.ndarray,
    ei: np.ndarray,
    rho: np.ndarray,
    tip_mass: float,
    tip_inertia: float,
    n: int = 2,
    *,
    EI: float | None = None,
    elements: int = 200,
) -> ProfileModeSet:
    """The first ``n`` modes of a clamped shaft with piecewise-linear ``ei`` and ``rho`` at ``x``.

    ``x`` runs from 0 (the clamp) to the shaft length. The mesh has ``elements`` equal elements
    with the profile's points added as nodes, so that EI and rho are linear on every element and
    the element matrices are integrated exactly. The Hermite-cubic eigenvalues converge as
    ``h^4`` (the frequencies are the modes' Rayleigh quotients, so the eigen-solver's round-off
    enters squared); with 200 elements the first root is exact to 1e-11, the sixth to 3e-7.
    ``EI`` is the stiffness scale the model multiplies (default: the mean of EI(x) over the
    length).
    """
    x, ei, rho = (np.asarray(v, dtype=float) for v in (x, ei, rho))
    if x.ndim != 1 or x.size < 2 or ei.shape != x.shape or rho.shape != x.shape:
        raise ValueError("a profile needs x, EI and rho of the same length, at least 2 points")
    if x[0] != 0.0 or np.any(np.diff(x) <= 0):
        raise ValueError("profile x must start at 0 and increase strictly")
    if np.any(ei <= 0) or np.any(rho <= 0) or tip_mass < 0 or tip_inertia < 0:
        raise ValueError("profile EI and rho must be positive, tip mass and inertia >= 0")
    L = float(x[-1])
    mean_rho = float(np.sum(0.5 * (rho[1:] + rho[:-1]) * np.diff(x))) / L
    EI = float(np.sum(0.5 * (ei[1:] + ei[:-1]) * np.diff(x))) / L if EI is None else float(EI)
    nodes = np.unique(np.concatenate([np.linspace(0.0, L, elements + 1), x]))
    nodes = nodes[np.concatenate([[True], np.diff(nodes) > 1e-12 * L])]
    ne = nodes.size - 1
    if 2 * ne < n:
        raise ValueError(f"{ne} elements cannot carry {n} modes")
    h = np.diff(nodes)
    K = np.zeros((2 * ne + 2, 2 * ne + 2))
    M = np.zeros_like(K)
    for s, w in zip(_ELEM_X, _ELEM_W, strict=True):
        xg = nodes[:-1] + s * h
        N = _hermite(np.full(ne, s), h, 0)  # (4, ne)
        B = _hermite(np.full(ne, s), h, 2)
        ke = np.einsum("ie,je->eij", B, B) * (w * h * np.interp(xg, x, ei))[:, None, None]
        me = np.einsum("ie,je->eij", N, N) * (w * h * np.interp(xg, x, rho))[:, None, None]
        for e in range(ne):
            sl = slice(2 * e, 2 * e + 4)
            K[sl, sl] += ke[e]
            M[sl, sl] += me[e]
    M_shaft = M[2:, 2:].copy()
    M[-2, -2] += tip_mass
    M[-1, -1] += tip_inertia
    # shift-invert about 0 (the flexibility form K^-1 M v = v / omega^2): the wanted modes are
    # its largest eigenvalues, so K's condition number (~ (L/h)^4) does not spoil them; the
    # banded matrices make it a sparse solve (scipy imported here: a uniform shaft's sweep never
    # needs it, and its import costs as much as such a sweep, issue 22)
    if 2 * ne > 6 * n:
        from scipy.sparse import csc_matrix
        from scipy.sparse.linalg import eigsh

        # a fixed start vector: ARPACK's random one made two solves of one club differ by ~3e-11
        start = np.ones(K.shape[0] - 2)
        lam, vec = eigsh(
            csc_matrix(K[2:, 2:]), k=n, M=csc_matrix(M[2:, 2:]), sigma=0.0, which="LM", tol=0.0, v0=start
        )
    else:
        from scipy.linalg import eigh

        lam, vec = eigh(K[2:, 2:], M[2:, 2:], subset_by_index=[0, n - 1])
    order = np.argsort(lam)
    lam, vec = lam[order], vec[:, order].T  # (n, dofs), ascending frequency
    # normalise int rho phi^2 = int rho dx and fix the sign by phi(L) > 0
    scale = np.sqrt(mean_rho * L / np.einsum("nd,de,ne->n", vec, M_shaft, vec)) * np.sign(vec[:, -2])
    dofs = np.hstack([np.zeros((n, 2)), vec * scale[:, None]])
    raw = ProfileModeSet(np.ones(n), np.sqrt(lam), nodes, dofs, x, ei, rho, L, mean_rho, EI,
                         float(tip_mass), float(tip_inertia))  # fmt: skip
    # the Rayleigh quotient of each mode, its energy summed element by element: stationary at
    # the eigenvector, it carries the solver's round-off squared
    omega = np.sqrt(EI * np.diag(raw.int_ddphi_ddphi) / np.diag(raw.modal_mass))
    z = L * (omega**2 * mean_rho / EI) ** 0.25
    return ProfileModeSet(
        z, omega, nodes, dofs, x, ei, rho, L, mean_rho, EI, float(tip_mass), float(tip_inertia)
    )
