"""The compiled engine: the chunk's event step in C with the lanes as the inner loop.

CasADi's ``map`` runs one lane's whole chunk after the other: each lane is scalar code. Here
the C that CasADi generates for the event step (``golfswing_ocp.swing.graph._event_step``,
the lean RK4 step and its event bookkeeping: straight-line code on local scalars) is wrapped as
an inline function whose inputs and outputs are addressed with a lane stride, and called in a
``#pragma omp simd`` loop over a block of lanes, once per step. gcc then evaluates several
lanes per instruction (AVX2: 4, AVX-512: 8 doubles), sin, cos and atan2 included through
glibc's vector math library (libmvec), and POSIX threads take blocks of lanes. Nothing of the
model is written here: the body is CasADi's code of the graph, only its addressing changes.

A block stops at the step where each of its lanes has had its event (the accumulator entries
``stop``: the impact, a stiffened shaft's validity), so one call can cover the whole horizon
without stepping past the impact; it can also keep the states of every step (``trace``). A
block of one lane is the *scalar* kernel, which single swings and small batches take: plain
libm calls (sin and cos fused into sincos) and no vector math library.

The vector sin/cos/atan2 of libmvec are accurate to a few ulp rather than correctly rounded, so
a lane here agrees with the same swing through :func:`~golfswing_ocp.simulate.simulate` to
~1e-13 relative, not bit for bit (``tests/test_sweep.py``); no ``-ffast-math``: the arithmetic
is otherwise the graph's, in its order (gcc may contract a product and a sum into an FMA).
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from .cbuild import compile_source, find_compiler, load
from .templates import render

__all__ = ["LaneKernel", "lane_kernel", "available"]

#: lanes per block of the vector kernel: a block's accumulators (nz x BLOCK doubles, twice) stay
#: in the L1/L2 cache
BLOCK = 64
#: the flags of both kernels: no errno or traps to keep (the graph's arithmetic is unchanged)
_COMMON = (
    "-pthread", "-fno-math-errno", "-fno-trapping-math",
    "-fno-tree-loop-distribute-patterns",  # else copies become memcpy calls in the step loop
)  # fmt: skip
FLAGS = (
    *_COMMON, "-fopenmp-simd",
    "-fno-builtin-sin", "-fno-builtin-cos",  # else sin and cos fuse into sincos: no vector variant
    "-mprefer-vector-width=512",  # AVX-512 where the machine has it: 8 lanes per instruction
)  # fmt: skip
#: the scalar kernel (a block of one lane) calls libm's sin and cos, which gcc fuses into sincos
SCALAR_FLAGS = _COMMON

def available() -> bool:
    """Whether a C compiler is there to build the kernel."""
    return find_compiler() is not None


def _body(fn: ca.Function) -> str:
    """The statements of the generated C of ``fn``, with lane-strided inputs and outputs."""
    cg = ca.CodeGenerator("k.c", {"with_header": False})
    cg.add(fn)
    src = cg.dump()
    start = src.index("static int casadi_f0(")
    body = src[src.index("{", start) + 1 : src.index("  return 0;\n}", start)]
    body = re.sub(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0", r"in\1[\2*s\1]", body)
    body = re.sub(r"if \(res\[0\]!=0\) res\[0\]\[(\d+)\]=", r"out0[\1*sr]=", body)
    # CasADi's truth values are doubles 0 and 1; written as arithmetic on them, every lane's
    # condition is a mask of doubles, which gcc vectorises (its bool patterns it does not)
    body = re.sub(r"\((a\d+)&&(a\d+)\)", r"(\1*\2)", body)
    body = re.sub(r"\((a\d+)\|\|(a\d+)\)", r"((\1+\2)!=0.)", body)
    body = re.sub(r"\(!(a\d+)\)", r"(\1==0.)", body)
    body = re.sub(r"\((a\d+)\?(a\d+):0\)", r"(\1!=0. ? \2 : 0.)", body)
    if re.search(r"\barg\[|\bres\[|\bw\[|\biw\[", body):
        raise RuntimeError(f"{fn.name()}: generated code outside the lane kernel's pattern")
    return body


def _source(fn: ca.Function, name: str, block: int, stop: tuple[int, ...], n_trace: int) -> str:
    """The kernel's C: CasADi's step of ``fn`` (:func:`_body`) inside the wrapper template
    ``templates/lanekernel.c.in`` (the block loop, its event stop, the threads)."""
    n_in = fn.n_in()
    body = _body(fn)
    for i in range(n_in):  # every block-local array has the stride BLOCK: affine for gcc
        body = body.replace(f"*s{i}]", "*BLOCK]")
    body = body.replace("*sr]", "*BLOCK]")
    extra = range(2, n_in)  # the inputs after the state and the torques: one row per lane
    local = "\n".join(
        f"  double b{i}[N{i} * BLOCK];\n  for (long i = 0; i < N{i} * BLOCK; i++) b{i}[i] = 0.0;\n"
        f"  for (long i = 0; i < N{i}; i++)\n"
        f"    for (long l = 0; l < m; l++) b{i}[i * BLOCK + l] = A{i}[i * L + b + l];"
        for i in extra
    )
    return render(
        "lanekernel.c.in",
        block=block,
        sizes="\n".join(f"#define N{i} {fn.nnz_in(i)}" for i in range(n_in)),
        n_trace=n_trace,
        params=", ".join(f"const double* restrict in{i}" for i in range(n_in)),
        body=body,
        rest=", ".join(f"const double* A{i}" for i in extra),
        local=local,
        call=", ".join(["zc + l", "u + l", *(f"b{i} + l" for i in extra)]),
        running=" && ".join(f"zc[{i} * BLOCK + l] < 0" for i in stop) or "1",
        rest_members="; ".join(f"const double* A{i}" for i in extra),
        rest_of_job=", ".join(f"j->A{i}" for i in extra),
        rest_names=", ".join(f"A{i}" for i in extra),
        name=name,
    )


class LaneKernel:
    """The compiled kernel of one event-step Function: :meth:`run` steps all lanes in place.

    ``block`` lanes share one vectorised loop (``block=1``: the scalar kernel, for a few lanes);
    a block stops once each of its lanes has an event in one of the accumulator entries ``stop``.
    """

    def __init__(self, fn: ca.Function, block: int = BLOCK, stop: tuple[int, ...] = (), n_trace: int = 0):
        self.fn = fn
        self.name = f"{fn.name()}_lanes{block}"
        vector = block > 1
        source = _source(fn, self.name, block, stop, n_trace)
        flags, libs = (FLAGS, ("-lmvec",)) if vector else (SCALAR_FLAGS, ())

        def build() -> Path:
            return compile_source(self.name, source, flags, libs)

        lib = load(build(), lambda path: ctypes.CDLL(str(path)), build)
        self._run = getattr(lib, self.name)
        self._run.restype = ctypes.c_int
        self._lib = lib
        self.nz, self.nu, self.block, self.n_trace = fn.nnz_in(0), fn.nnz_in(1), block, n_trace

    def run(
        self, Z: np.ndarray, S: np.ndarray, group: np.ndarray, scale: np.ndarray, rest: list[np.ndarray],
        threads: int, trace: np.ndarray | None = None,
    ) -> None:  # fmt: skip
        """``S.shape[1]`` steps of all lanes, in place on ``Z`` (nz, L), C-contiguous.

        ``S`` (groups, n, nu): the inputs of each torque group per step; lane ``l`` takes
        ``S[group[l]]`` with its shoulder torques scaled by ``scale[l]``; ``rest`` (rows, L).
        ``trace`` (n, n_trace, L), C-contiguous, receives the leading accumulator entries after
        each step, up to the step where the lane's block stopped.
        """
        L, n = Z.shape[1], S.shape[1]
        ptr = ctypes.c_void_p
        if trace is not None and (trace.shape != (n, self.n_trace, L) or not trace.flags.c_contiguous):
            raise ValueError(f"trace must be a C-contiguous ({n}, {self.n_trace}, {L}) array")
        S = np.ascontiguousarray(S, dtype=float)
        group = np.ascontiguousarray(group, dtype=np.int64)
        scale = np.ascontiguousarray(scale, dtype=float)
        arrays = [np.ascontiguousarray(a, dtype=float) for a in rest]
        code = self._run(
            ctypes.c_long(L), ctypes.c_long(n), Z.ctypes.data_as(ptr),
            None if trace is None else trace.ctypes.data_as(ptr), S.ctypes.data_as(ptr),
            group.ctypes.data_as(ptr), scale.ctypes.data_as(ptr),
            *(a.ctypes.data_as(ptr) for a in arrays), ctypes.c_int(threads),
        )  # fmt: skip
        if code != 0:  # the running threads took every block, but the request was not met
            err, started = divmod(code, 100)
            raise RuntimeError(
                f"{self.name}: the system refused thread {started + 1} of {threads} "
                f"({errno.errorcode.get(err, err)}: {os.strerror(err)}); run with fewer threads, "
                f"or raise the process limits (ulimit -u, ulimit -s)"
            )


@lru_cache(maxsize=16)
def lane_kernel(
    fn: ca.Function, block: int = BLOCK, stop: tuple[int, ...] = (), n_trace: int = 0
) -> LaneKernel:
    """The compiled lane kernel of an event-step Function (cached build, see :mod:`.cbuild`)."""
    return LaneKernel(fn, block, stop, n_trace)
