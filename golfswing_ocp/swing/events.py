"""Event location, lane by lane: the impact (SPEC section 4) and the wrist release (SPEC
section 3) inside their steps, by Newton and secant steps on a partial RK4 step from the step's
start (:func:`newton_lanes`); one swing is a batch of one, a sweep's block a batch of many."""


from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .result import unwrap_near

__all__ = [
    "crossing_step",
    "impact_in_step",
    "newton_lanes",
    "release_times",
]


class _Floats:
    """The array operations :func:`newton_lanes` uses, on Python floats: a single swing's root
    find without numpy's per-call cost on arrays of one element, which is most of the time there."""

    where = staticmethod(lambda c, a, b: a if c else b)
    abs, minimum, maximum, all = staticmethod(abs), staticmethod(min), staticmethod(max), staticmethod(bool)
    isfinite, logical_not = staticmethod(math.isfinite), staticmethod(lambda c: not c)

    @staticmethod
    def divide(a: float, b: float) -> float:
        return a / b if b else math.copysign(math.inf, a) if a else math.nan


def newton_lanes(
    f: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    neg: np.ndarray,
    pos: np.ndarray,
    x0: np.ndarray,
    *,
    xtol: float,
    rtol: float,
    maxiter: int = 100,
) -> np.ndarray:
    """Roots of ``f`` between ``neg_i`` (where f <= 0) and ``pos_i`` (f >= 0), all lanes at once.

    Newton's method from ``x0`` with the slope ``f`` gives, then secant steps (the slope given
    may be approximate: the rate along the dynamics is not exactly the slope of a partial RK4
    step), kept inside the bracket: a step that leaves it, has no finite slope, or shrinks less
    than half the step before (rounding noise near the root) bisects instead, and every value
    narrows the bracket. A lane is done where ``f`` is zero, where the bracket is narrower than
    ``xtol + rtol |x|`` (scipy's ``brentq`` criterion, and contract), or where a step that is
    no bisection is within half that; it then stays at its root while the others go on.

    Parameters
    ----------
    f : maps an array of abscissae (one per lane) to the values and slopes there. It is always
        called on every lane (one mapped CasADi call); the last call is at the returned roots.
    neg, pos : the bracket ends; ``x0`` the first guess, inside.

    Returns
    -------
    The roots, one per lane.
    """
    if np.size(x0) == 1:  # one lane (every single swing): the same steps on floats

        def f1(v: float) -> tuple[float, float]:
            fx, slope = f(np.array([v]))
            return float(np.ravel(fx)[0]), float(np.ravel(slope)[0])

        args = (float(np.ravel(neg)[0]), float(np.ravel(pos)[0]), float(np.ravel(x0)[0]), False)
        return np.array([_newton(f1, *args, xtol=xtol, rtol=rtol, maxiter=maxiter, xp=_Floats)])
    neg, pos, x = (np.array(v, dtype=float) for v in (neg, pos, x0))
    with np.errstate(divide="ignore", invalid="ignore"):
        return _newton(f, neg, pos, x, np.zeros(x.shape, dtype=bool), xtol=xtol, rtol=rtol,
                       maxiter=maxiter, xp=np)  # fmt: skip


def _newton(f, neg, pos, x, done, *, xtol: float, rtol: float, maxiter: int, xp):
    """:func:`newton_lanes` on arrays (``xp`` numpy) or on the floats of one lane (``_Floats``)."""
    x_pre = f_pre = step_pre = None
    where, absolute = xp.where, xp.abs
    for _ in range(maxiter):
        fx, slope = f(x)
        act = xp.logical_not(done)
        neg, pos = where(act & (fx < 0), x, neg), where(act & (fx > 0), x, pos)
        if x_pre is not None:
            secant = xp.divide(fx - f_pre, x - x_pre)
            slope = where(xp.isfinite(secant) & (secant != 0), secant, slope)
        step = xp.divide(fx, slope)
        tol = (xtol + rtol * absolute(x)) / 2
        done = done | (fx == 0) | (absolute(pos - neg) <= 2 * tol)
        x_new = x - step
        bisect = xp.logical_not((x_new > xp.minimum(neg, pos)) & (x_new < xp.maximum(neg, pos)))  # NaN too
        if step_pre is not None:
            bisect = bisect | (absolute(step) > absolute(step_pre) / 2)
        done = done | (xp.logical_not(bisect) & (absolute(step) <= tol))
        if xp.all(done):
            return x
        x_pre, f_pre, step_pre = x, fx, where(bisect, math.inf, step)
        x = where(done, x, where(bisect, (neg + pos) / 2, x_new))
    raise RuntimeError(f"newton_lanes: no convergence in {maxiter} iterations")


def crossing_step(polar: np.ndarray, ball: float) -> np.ndarray:
    """The step that crosses the ball angle: per row of unwrapped polar angles of the states
    0, 1, ..., the index k of the first state after which the head is at or past the ball
    (polar[k] < ball <= polar[k + 1]). Every row must reach the ball."""
    return np.argmax(polar >= ball, axis=-1) - 1


def impact_in_step(
    polar_after: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    polar_k: np.ndarray,
    polar_k1: np.ndarray,
    ball: float,
    dt: float,
) -> np.ndarray:
    """Length of the partial step from each lane's crossing step start to the ball angle.

    ``polar_after(h)`` is the (wrapped) polar angle of the head and its rate after partial steps
    of lengths ``h`` (one per lane) from the crossing steps' start states, whose unwrapped angles
    are ``polar_k``; ``polar_k1``, at the steps' ends, give the first guess.
    """

    def gap(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        polar, rate = polar_after(h)
        return unwrap_near(polar, polar_k) - ball, rate

    n = np.shape(polar_k)
    guess = dt * (ball - polar_k) / (polar_k1 - polar_k)  # polar_k < ball <= polar_k1
    guess = np.where((guess > 0) & (guess < dt), guess, dt / 2)
    return newton_lanes(gap, np.zeros(n), np.full(n, dt), guess, xtol=1e-14 * max(dt, 1.0), rtol=1e-15)


def release_times(
    last: np.ndarray,
    k_hit: np.ndarray,
    t_hit: np.ndarray,
    margin_after: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    margins: tuple[np.ndarray, np.ndarray],
    dt: float,
) -> np.ndarray:
    """End of the last contact interval before impact, per lane (SPEC 3); NaN for never.

    ``last`` indexes the last state in contact among the grid states 0..k_hit and the impact
    state (index k_hit + 1). ``margin_after(lanes, h)`` is the stopper margin and its rate after
    partial steps of lengths ``h`` from the states ``last`` of those lanes; ``margins`` are the
    margins of those states and of the states after them (the first guess; for a contact that
    ends inside the impact step, the impact state's). The step from ``last`` is a whole one,
    or, where contact ends inside the impact step, the partial one that reaches the ball
    (``t_hit - k_hit dt``): the same root find either way.
    """
    out = np.full(np.shape(last), np.nan)
    out = np.where(last >= k_hit + 1, t_hit, out)  # still on the stopper at impact: never let go
    lanes = np.flatnonzero((last >= 0) & (last <= k_hit))
    if lanes.size:
        n = lanes.size
        span = np.where(last[lanes] == k_hit[lanes], t_hit[lanes] - dt * k_hit[lanes], dt)
        m0, m1 = margins[0][lanes], margins[1][lanes]
        guess = span * m0 / (m0 - m1)  # m1 <= 0 < m0
        guess = np.where((guess > 0) & (guess < span), guess, span / 2)
        h = newton_lanes(lambda h: margin_after(lanes, h), span, np.zeros(n), guess,
                         xtol=1e-15, rtol=1e-14)  # fmt: skip
        out[lanes] = dt * last[lanes] + h
    return out
