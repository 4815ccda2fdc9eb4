"""Event location, lane by lane: the impact (SPEC section 4) and the wrist release (SPEC
section 3) inside their steps, by Newton and secant steps on a partial RK4 step from the step's
start (:func:`newton_lanes`); one swing is a batch of one, a sweep's block a batch of many.

The iteration (:func:`_newton_update`) is written once on an array namespace: numpy's for the
lanes, Python floats' for one lane, CasADi's for :func:`newton_function`, the same iterations
inside a graph, which :func:`~golfswing_ocp.swing.graph.locate_function` compiles into one call
for both root finds; their first guesses (:func:`impact_guess`, :func:`release_guess`) alike."""


from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from .result import unwrap_near

__all__ = [
    "GraphOps",
    "IMPACT_RTOL",
    "IMPACT_XTOL",
    "MAXITER",
    "NumpyOps",
    "RELEASE_RTOL",
    "RELEASE_XTOL",
    "crossing_step",
    "impact_guess",
    "impact_in_step",
    "newton_function",
    "newton_lanes",
    "release_guess",
    "release_times",
]


class _Floats:
    """The array operations :func:`newton_lanes` uses, on Python floats: a single swing's root
    find without numpy's per-call cost on arrays of one element, which is most of the time there."""

    where = staticmethod(lambda c, a, b: a if c else b)
    abs, minimum, maximum, all = staticmethod(abs), staticmethod(min), staticmethod(max), staticmethod(bool)
    isfinite, logical_not = staticmethod(math.isfinite), staticmethod(lambda c: not c)
    logical_and, logical_or = staticmethod(lambda a, b: a and b), staticmethod(lambda a, b: a or b)

    @staticmethod
    def divide(a: float, b: float) -> float:
        return a / b if b else math.copysign(math.inf, a) if a else math.nan


class NumpyOps:
    """The array operations of :func:`newton_lanes` on numpy arrays (lanes)."""

    where, abs, minimum, maximum, all = np.where, np.abs, np.minimum, np.maximum, np.all
    isfinite, logical_not, divide = np.isfinite, np.logical_not, np.divide
    logical_and, logical_or = np.logical_and, np.logical_or


class GraphOps:
    """The same operations on CasADi expressions (:func:`newton_function`): truth values are
    0 and 1, a choice is ``if_else``; ``isfinite`` is ``|v| < inf`` (False for NaN, as numpy's)."""

    where, abs, minimum, maximum = ca.if_else, ca.fabs, ca.fmin, ca.fmax
    logical_not, logical_and, logical_or = ca.logic_not, ca.logic_and, ca.logic_or
    isfinite = staticmethod(lambda v: ca.fabs(v) < math.inf)
    divide = staticmethod(lambda a, b: a / b)


#: the tolerances of the in-step root finds: the impact's (``xtol`` scaled by ``max(dt, 1)`` s)
#: and the release's, both in seconds of the partial step
IMPACT_XTOL, IMPACT_RTOL = 1e-14, 1e-15
RELEASE_XTOL, RELEASE_RTOL = 1e-15, 1e-14
#: the most Newton/secant iterations of an in-step root find
MAXITER = 100


def newton_lanes(
    f: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    neg: np.ndarray,
    pos: np.ndarray,
    x0: np.ndarray,
    *,
    xtol: float,
    rtol: float,
    maxiter: int = MAXITER,
) -> np.ndarray:
    """Roots of ``f`` between ``neg_i`` (where f <= 0) and ``pos_i`` (f >= 0), all lanes at once.

    Newton's method from ``x0`` with the slope ``f`` gives, then secant steps (the slope given
    may be approximate: the rate along the dynamics is not exactly the slope of a partial RK4
    step), kept inside the bracket: a step that leaves it, has no finite slope, or shrinks less
    than half the step before (rounding noise near the root) bisects instead, and every value
    narrows the bracket. A lane is done where ``f`` is zero, where the bracket is narrower than
    ``xtol + rtol |x|`` (scipy's ``brentq`` criterion, and contract), or where a step that is
    no bisection is within half that; it then stays at its root while the others go on. The
    iteration itself is :func:`_newton_update`, which :func:`newton_function` runs in a graph.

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
                       maxiter=maxiter, xp=NumpyOps)  # fmt: skip


def _newton(f, neg, pos, x, done, *, xtol: float, rtol: float, maxiter: int, xp):
    """:func:`newton_lanes` on arrays (``xp`` numpy) or on the floats of one lane (``_Floats``)."""
    pre = (math.nan, math.nan, math.inf)  # no step before the first: no secant, no shrink test
    for _ in range(maxiter):
        fx, slope = f(x)
        x_next, neg, pos, done, pre = _newton_update(xp, x, fx, slope, neg, pos, done, pre, xtol=xtol,
                                                     rtol=rtol)  # fmt: skip
        if xp.all(done):
            return x
        x = x_next
    raise RuntimeError(f"newton_lanes: no convergence in {maxiter} iterations")


def _newton_update(xp, x, fx, slope, neg, pos, done, pre, *, xtol: float, rtol: float):
    """One iteration of :func:`newton_lanes` after ``f(x) = (fx, slope)``, in the operations ``xp``
    (numpy, floats or a CasADi graph): the next abscissa (``x`` where done), the bracket, the
    done flags and ``pre`` = (x, f, step) for the next secant and shrink test; the first
    iteration's ``pre`` is (NaN, NaN, inf), which make neither (a NaN secant is no finite slope)."""
    where, absolute, both, either, no = xp.where, xp.abs, xp.logical_and, xp.logical_or, xp.logical_not
    x_pre, f_pre, step_pre = pre
    act = no(done)
    neg, pos = where(both(act, fx < 0), x, neg), where(both(act, fx > 0), x, pos)
    secant = xp.divide(fx - f_pre, x - x_pre)
    slope = where(both(xp.isfinite(secant), secant != 0), secant, slope)
    step = xp.divide(fx, slope)
    tol = (xtol + rtol * absolute(x)) / 2
    done = either(either(done, fx == 0), absolute(pos - neg) <= 2 * tol)
    x_new = x - step
    bisect = no(both(x_new > xp.minimum(neg, pos), x_new < xp.maximum(neg, pos)))  # NaN too
    bisect = either(bisect, absolute(step) > absolute(step_pre) / 2)
    done = either(done, both(no(bisect), absolute(step) <= tol))
    x_next = where(done, x, where(bisect, (neg + pos) / 2, x_new))
    return x_next, neg, pos, done, (x, fx, where(bisect, math.inf, step))


def newton_function(
    name: str, f: ca.Function, *, xtol: float, rtol: float, maxiter: int = MAXITER
) -> ca.Function:
    """:func:`newton_lanes` of one lane as a CasADi Function: the same iterations, in the graph.

    Parameters
    ----------
    name : the Function's name.
    f : ``(x, c) -> (f, slope, extra)``: the value and slope at the scalar ``x`` given the
        constants ``c``, and what else the evaluation gives (kept from the last one).
    xtol, rtol, maxiter : as :func:`newton_lanes`.

    Returns
    -------
    ``(x0, neg, pos, skip, c) -> (root, done, extra)``: ``maxiter`` iterations of
    :func:`_newton_update`, each a switch (``Function.conditional``) that evaluates ``f`` only
    while the lane is not done, and copies its state once it is (so a root found in 2
    iterations costs 2 evaluations); ``done`` is 0 where ``maxiter`` did not converge (where
    :func:`newton_lanes` raises). ``skip`` nonzero: no root is wanted (``root`` stays ``x0``,
    ``done`` 1). ``extra`` is that of ``f`` at ``root``.
    """
    n_extra, c = f.nnz_out(2), ca.MX.sym("c", f.sparsity_in(1))
    # the iteration's state: x, neg, pos, done, (x, f, step) before, the abscissa evaluated, extra
    s = ca.MX.sym("s", 8 + n_extra)
    x, neg, pos, done = s[0], s[1], s[2], s[3]
    fx, slope, extra = f(x, c)
    x_next, neg, pos, done, pre = _newton_update(GraphOps, x, fx, slope, neg, pos, done, (s[4], s[5], s[6]),
                                                 xtol=xtol, rtol=rtol)  # fmt: skip
    iterate = ca.Function(f"{name}_iterate", [s, c], [ca.vertcat(x_next, neg, pos, done, *pre, x, extra)])
    keep = ca.Function(f"{name}_keep", [s, c], [s])
    switch = ca.Function.conditional(f"{name}_switch", [iterate], keep)  # index 0: not done
    body = ca.Function(f"{name}_body", [s, c], [switch(s[3], s, c)])
    loop = body.mapaccum(f"{name}_loop", maxiter)
    x0, lo, hi, skip = ca.MX.sym("x0"), ca.MX.sym("neg"), ca.MX.sym("pos"), ca.MX.sym("skip")
    s0 = ca.vertcat(x0, lo, hi, skip != 0, math.nan, math.nan, math.inf, x0, ca.DM.zeros(n_extra))
    end = loop(s0, c)[:, -1]
    return ca.Function(name, [x0, lo, hi, skip, c], [end[7], end[3], end[8:]],
                       ["x0", "neg", "pos", "skip", "c"], ["root", "done", "extra"])  # fmt: skip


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
    guess = impact_guess(NumpyOps, polar_k, polar_k1, ball, dt)
    return newton_lanes(gap, np.zeros(n), np.full(n, dt), guess, xtol=IMPACT_XTOL * max(dt, 1.0),
                        rtol=IMPACT_RTOL)  # fmt: skip


def impact_guess(xp: type, polar_k: Any, polar_k1: Any, ball: Any, dt: Any) -> Any:
    """The first guess of the impact's partial step, linear between the step's ends.

    Parameters
    ----------
    xp : the operations, :class:`NumpyOps` (lanes) or :class:`GraphOps` (a graph).
    polar_k, polar_k1 : the unwrapped polar angle at the crossing step's start and end.
    ball, dt : the ball angle and the step.

    Returns
    -------
    The guess, mid-step where the linear one is outside the step.
    """
    guess = dt * (ball - polar_k) / (polar_k1 - polar_k)  # polar_k < ball <= polar_k1
    return xp.where(xp.logical_and(guess > 0, guess < dt), guess, dt / 2)


def release_guess(xp: type, span: Any, m0: Any, m1: Any) -> Any:
    """The first guess of the release's partial step, linear between the stopper margins at its
    ends.

    Parameters
    ----------
    xp : the operations, :class:`NumpyOps` (lanes) or :class:`GraphOps` (a graph).
    span : the partial step's length (a whole step, or the impact's).
    m0, m1 : the margins at its start (> 0, in contact) and its end (<= 0).

    Returns
    -------
    The guess, mid-span where the linear one is outside the span.
    """
    guess = span * m0 / (m0 - m1)
    return xp.where(xp.logical_and(guess > 0, guess < span), guess, span / 2)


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
        guess = release_guess(NumpyOps, span, margins[0][lanes], margins[1][lanes])
        h = newton_lanes(lambda h: margin_after(lanes, h), span, np.zeros(n), guess,
                         xtol=RELEASE_XTOL, rtol=RELEASE_RTOL)  # fmt: skip
        out[lanes] = dt * last[lanes] + h
    return out
