"""The highest shaft frequency of each OCP phase, from the model graph: the RK4 step bound.

RK4 keeps a vibration of angular frequency ``omega`` bounded only for ``omega h < 2 sqrt 2``
(:mod:`golfswing_ocp.stepsize`); the transcription bounds ``omega_max h`` by the problem's
``max_omega_h`` in each phase, so ``omega_max`` must be the phase's own highest frequency:

- locked (phase 1): the wrist held on the stopper, the arm free: the generalised coordinates
  ``(theta, q)``;
- free (phase 2): ``(theta, beta, q)``.

Each is the largest ``omega`` of ``K v = omega^2 B v`` for the model's mass matrix ``B`` (from
:attr:`Model.terms`) and its elastic stiffness ``K = d(K Q)/dQ``, both from the CasADi graph, at
rest with a straight shaft. The rigid coordinates carry no stiffness, so condensing them (the
Schur complement of ``B``) only raises the shaft's frequencies: clamped (``q`` alone, the
frequencies of :mod:`golfswing_ocp.modes`) <= locked <= free. ``B`` depends on the wrist angle:
the free phase takes the largest over :data:`FREE_BETAS` points between ``beta_min`` and the
stopper, the locked phase its value at the stopper. Damping (it lowers ``|lambda|`` a little for
these lightly damped modes), gravity (a pendulum of a few rad/s) and the stiffened model's
centrifugal stiffness (of order the club's spin squared, ~1 % of ``omega^2`` in these swings)
are left out: so ``omega^2`` is exactly proportional to EI, and the values are returned per unit
``sqrt(EI)``, which a co-design's EI decision scales.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ..model import Layout, set_parameters
from .blocks import model_of

__all__ = ["FREE_BETAS", "PhaseFrequencies", "phase_frequencies", "unit_frequencies"]

#: Wrist angles, evenly from ``beta_min`` to the stopper, over which the free phase's highest
#: frequency is maximised. It varies smoothly with beta: for the robot's club from 370.4 rad/s
#: at the stopper to 381.2 at beta = 0 (a grid point for the shipped -90..90 deg; a grid of 61
#: finds no higher value).
FREE_BETAS = 17


@dataclass(frozen=True)
class PhaseFrequencies:
    """Natural frequencies (rad/s, ascending) of the shaft modes at one wrist angle."""

    clamped: np.ndarray  # arm and wrist held: the clamped club of modes.py
    locked: np.ndarray  # wrist on the stopper, arm free
    free: np.ndarray  # arm and wrist free


@lru_cache(maxsize=16)
def _matrices(layout: Layout) -> ca.Function:
    """``(x, p) -> (B, K)``: the mass matrix and the elastic stiffness of the model graph."""
    model = model_of(layout)
    x, p = ca.SX.sym("x", layout.nx), ca.SX.sym("p", layout.n_params)
    B, _, Kq = model.terms(x, p)[:3]
    K = ca.jacobian(Kq, x[: layout.nq])
    return ca.Function(f"mass_stiffness_m{layout.n_modes}s{int(layout.stiffening)}", [x, p], [B, K])


def _top(B: np.ndarray, K: np.ndarray, keep: list[int], n_modes: int) -> np.ndarray:
    """The ``n_modes`` non-zero frequencies of ``K v = w^2 B v`` on the coordinates ``keep``."""
    Bk, Kk = B[np.ix_(keep, keep)], K[np.ix_(keep, keep)]
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(Bk, Kk)).real)[-n_modes:]
    return np.sqrt(np.maximum(w2, 0.0))


def phase_frequencies(p: np.ndarray, betas: np.ndarray) -> list[PhaseFrequencies]:
    """:class:`PhaseFrequencies` of the parameter vector ``p`` (its length tells the layout) at
    each wrist angle of ``betas`` (rad), at rest with a straight shaft."""
    layout = Layout.of(p)
    betas = np.atleast_1d(np.asarray(betas, dtype=float))
    X = np.zeros((layout.nx, betas.size))
    X[layout.beta] = betas
    B, K = _matrices(layout).map(betas.size)(X, np.asarray(p, dtype=float))
    nq, n = layout.nq, layout.n_modes
    B = np.array(B).reshape(nq, betas.size, nq)
    K = np.array(K).reshape(nq, betas.size, nq)
    q = list(layout.q)
    return [
        PhaseFrequencies(
            _top(B[:, j], K[:, j], q, n),
            _top(B[:, j], K[:, j], [layout.theta, *q], n),
            _top(B[:, j], K[:, j], list(range(nq)), n),
        )
        for j in range(betas.size)
    ]


def unit_frequencies(p: np.ndarray, beta_s: float, beta_min: float) -> tuple[float, float]:
    """``(omega_locked, omega_free)``: each phase's highest frequency per unit ``sqrt(EI)``
    (rad/s / sqrt(N m^2)), the locked one at the stopper ``beta_s``, the free one the largest
    over :data:`FREE_BETAS` wrist angles in ``[beta_min, beta_s]``."""
    p = np.asarray(p, dtype=float)
    return _unit(p.tobytes(), float(beta_s), float(beta_min))


@lru_cache(maxsize=64)
def _unit(p_bytes: bytes, beta_s: float, beta_min: float) -> tuple[float, float]:
    # at EI = 1: omega^2 is EI times these (the module docstring says why exactly)
    p = set_parameters(np.frombuffer(p_bytes), EI=1.0)
    betas = np.linspace(beta_min, beta_s, FREE_BETAS)
    freqs = phase_frequencies(p, betas)
    return float(freqs[-1].locked[-1]), float(max(f.free[-1] for f in freqs))
