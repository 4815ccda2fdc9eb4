"""Zero-copy calls of CasADi Functions from numpy (:class:`BufferedFunction`), one per thread and
Function (:func:`buffered`): the swing engine's calls (:mod:`golfswing_ocp.swing.graph`) take
them, since SWIG's conversion of numpy arguments costs more than the evaluations themselves
(`golfswing bench`). Below the model, so that any job's module may take them."""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np

__all__ = ["BufferedFunction", "buffered"]


class BufferedFunction:
    """Zero-copy evaluation of a casadi.Function through ``Function.buffer()``.

    SWIG's conversion of numpy arguments costs more than the compiled integration itself, so the
    inputs and outputs are bound once as contiguous arrays (CasADi reads them column-major).
    The bound arrays are its state: one instance per thread (:func:`buffered`), never shared.
    """

    def __init__(self, fn: ca.Function):
        self.buf, self._eval = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.shapes = [fn.size_out(i) for i in range(fn.n_out())]
        # a memoryview, not the array: CasADi 3.6-3.7 accept only that, 3.8 both
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self.buf.set_res(i, memoryview(r))

    def __call__(self, *args: np.ndarray | float | None, copy: bool = True) -> list[np.ndarray]:
        """Outputs as (columns, rows) arrays, i.e. transposed: one row per mapped evaluation.

        An argument given as None is already in its buffer (``self.args``). With ``copy=False``
        the outputs are views of the buffers, valid until the next call.
        """
        for a, v in zip(self.args, args, strict=True):
            if v is not None:
                a[:] = np.ravel(v, order="F")
        self._eval()
        out = [r.reshape(c, rw) for r, (rw, c) in zip(self.res, self.shapes, strict=True)]
        return [o.copy() for o in out] if copy else out


_BUFFERS = threading.local()


def buffered(fn: ca.Function) -> BufferedFunction:
    """The calling thread's :class:`BufferedFunction` of ``fn``, bound once (a build costs as much
    as a swing's event location: `golfswing bench`): a thread's runs take turns, they never nest."""
    cache = _BUFFERS.__dict__.setdefault("cache", {})
    if fn not in cache:
        if len(cache) >= 64:  # as many as the Function caches above hold alive
            cache.clear()
        cache[fn] = BufferedFunction(fn)
    return cache[fn]
