"""Bracketed roots of many scalar functions at once: the model's own root finds (the shaft's
wavenumbers, the linear shaft's range) without scipy, whose ``optimize`` package alone takes
about as long to import as a whole sweep of a thousand swings takes to run (issue 22)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["bracketed_roots"]

#: regula falsi steps in a row that may shrink a bracket by less than half before one bisects
_SLOW_STEPS = 3


def bracketed_roots(
    f: Callable[[np.ndarray], np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    xtol: float = 2e-12,
    rtol: float = 4 * np.finfo(float).eps,
    maxiter: int = 200,
) -> np.ndarray:
    """A root of ``f`` inside each bracket ``[lo_i, hi_i]``, all brackets at once.

    Regula falsi in the Anderson-Bjorck variant (the end kept twice in a row has its value
    scaled down by ``1 - f_new / f_last``, or halved as in the Illinois variant where that is not
    positive, so both ends close in), with a bisection wherever a step would leave its bracket or three
    steps in a row shrank it by less than half: at least linear, usually superlinear, and never
    outside the bracket. A bracket is done where ``f`` is zero at an end or it is narrower than
    ``xtol + rtol |x|`` (scipy's ``brentq`` criterion); done brackets keep their ends.

    Parameters
    ----------
    f : callable
        Maps an array of abscissae (one per bracket) to ``f`` there, elementwise; it is always
        called on every bracket.
    lo, hi : numpy.ndarray
        The bracket ends; ``f(lo_i)`` and ``f(hi_i)`` must not have the same sign.
    xtol, rtol : float
        The absolute and relative tolerance on the root.
    maxiter : int
        Iterations before giving up.

    Returns
    -------
    numpy.ndarray
        Per bracket, the end of the final bracket with the smaller ``|f|``.

    Raises
    ------
    ValueError
        A bracket whose ends have values of the same sign (or not finite).
    RuntimeError
        No convergence in ``maxiter`` iterations.

    Examples
    --------
    >>> import numpy as np
    >>> from golfswing_ocp.roots import bracketed_roots
    >>> r = bracketed_roots(lambda x: x**2 - np.array([2.0, 3.0]), np.zeros(2), np.full(2, 2.0))
    >>> bool(np.allclose(r, np.sqrt([2.0, 3.0]), rtol=1e-14, atol=0))
    True
    """
    a, b = np.array(lo, dtype=float), np.array(hi, dtype=float)
    fa, fb = np.asarray(f(a), dtype=float), np.asarray(f(b), dtype=float)
    bad = ~(np.isfinite(fa) & np.isfinite(fb)) | (np.sign(fa) * np.sign(fb) > 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"bracket {i} [{a.flat[i]:.17g}, {b.flat[i]:.17g}] holds no sign change: "
                         f"f = {fa.flat[i]:.3g}, {fb.flat[i]:.3g}")  # fmt: skip
    slow, width0 = np.zeros(a.shape, dtype=int), np.abs(b - a)
    for _ in range(maxiter):
        done = (fa == 0) | (fb == 0) | (np.abs(b - a) <= xtol + rtol * np.minimum(np.abs(a), np.abs(b)))
        if done.all():
            return np.where(np.abs(fa) < np.abs(fb), a, b)
        with np.errstate(divide="ignore", invalid="ignore"):
            c = b - fb * (b - a) / (fb - fa)
        bisect = ~((c > np.minimum(a, b)) & (c < np.maximum(a, b))) | (slow >= _SLOW_STEPS)
        # a step of at least half the tolerance, towards the far end (as brentq steps): where f
        # is at its rounding floor, regula falsi would land on b again and never close the bracket
        tol = 0.5 * (xtol + rtol * np.abs(b))
        c = np.where(np.abs(c - b) < tol, b + np.copysign(tol, a - b), c)
        c = np.where(bisect, 0.5 * (a + b), c)
        fc = np.asarray(f(c), dtype=float)
        flip = np.sign(fc) != np.sign(fb)  # the root lies between b and c: b becomes the far end
        with np.errstate(divide="ignore", invalid="ignore"):
            m = 1.0 - fc / fb  # Anderson-Bjorck: shrink the kept end's value by the step's own ratio
        m = np.where(np.isfinite(m) & (m > 0), m, 0.5)
        a_new, fa_new = np.where(flip, b, a), np.where(flip, fb, m * fa)
        a, fa = np.where(done, a, a_new), np.where(done, fa, fa_new)
        b, fb = np.where(done, b, c), np.where(done, fb, fc)
        width = np.abs(b - a)
        slow = np.where(bisect | (width <= 0.5 * width0), 0, slow + 1)
        width0 = np.where(slow == 0, width, width0)
    raise RuntimeError(f"bracketed_roots: no convergence in {maxiter} iterations")
