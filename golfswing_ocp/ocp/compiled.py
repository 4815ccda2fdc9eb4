"""The transcription's graph pieces compiled to C once per machine, with their derivatives.

What is compiled does not depend on a problem's node counts, substeps, release node or subject:
one RK4 step of the locked and of the free dynamics, the locked dynamics (for the stopper
torque) and the head function, each with the derivatives IPOPT's exact Hessian needs and with
the model parameters declared non-differentiable; co-design problems (EI a decision) use a
second set, built when first needed, with EI split from the other parameters. CasADi's
``external`` finds a derivative in the library by name (``fwd1_F``, ``adj1_F``, ``fwd1_adj1_F``;
several directions are mapped over the one-direction function), so the MX transcription maps
and chains these compiled Functions as it would the symbolic ones. An interval of ``m``
substeps is ``m`` calls of the compiled step (the inputs interpolated as in
:func:`~golfswing_ocp.ocp.blocks.interval_fn`), so no substep count needs its own build.

The libraries live in cbuild's cache, keyed by the functions' signatures, the casadi version, a
hash of the package source and the compiler flags. Without a C compiler (or with
``GOLFSWING_OCP_COMPILE=0``) the symbolic pieces are used, and a message says so.
"""

from __future__ import annotations

import os
import sys
import time
from functools import lru_cache

import casadi as ca

from ..cbuild import compile_library, find_compiler, finish_library
from ..model import NX, PARAM_NAMES
from .blocks import Pieces, head_fn, interval_fn, locked_dynamics, mx_pieces

__all__ = ["COMPILE_ENV", "FLAGS", "pieces_for"]

#: set to 0 to solve with the uncompiled pieces (CasADi's virtual machine)
COMPILE_ENV = "GOLFSWING_OCP_COMPILE"
#: -O1: measured on R_max_head_speed, -O3 solves no faster (0.388 s both) and compiles slower
FLAGS = ("-O1",)
_NP = len(PARAM_NAMES)
_I_EI = PARAM_NAMES.index("EI")


def _with_derivatives(fn: ca.Function) -> list[ca.Function]:
    """``fn`` and the derivatives an exact-Hessian MX NLP asks of it (found by name in the library).

    Gradients and Jacobians use ``fwd1_`` / ``adj1_``; the Hessian is forward over adjoint
    (``fwd1_adj1_``), which CasADi maps over as many directions as the Hessian's colouring needs.
    """
    fwd, adj = fn.forward(1), fn.reverse(1)
    return [fn, fwd, adj, adj.forward(1)]


def _say(message: str) -> None:
    print(f"golfswing_ocp.ocp: {message}", file=sys.stderr, flush=True)


def _ei_split(fn: ca.Function, i_p: int) -> ca.Function:
    """``fn`` with EI as its own input after ``p`` (input ``i_p``), and ``p`` non-differentiable.

    The only model parameter a transcription makes a decision is EI (co-design); declaring the
    rest non-differentiable drops their derivatives from every derivative Function (30 % fewer
    operations in the Hessian's forward-over-adjoint step), and one library serves all problems.
    """
    ins = [ca.SX.sym(f"i{i}", fn.sparsity_in(i)) for i in range(fn.n_in())]
    ei = ca.SX.sym("ei")
    args = list(ins)
    args[i_p] = ca.vertcat(ins[i_p][:_I_EI], ei, ins[i_p][_I_EI + 1 :])
    new_ins = [*ins[: i_p + 1], ei, *ins[i_p + 1 :]]
    diff = [i != i_p for i in range(len(new_ins))]
    return ca.Function(f"{fn.name()}_ei", new_ins, fn.call(args), {"cse": True, "is_diff_in": diff})


def _joined(fn_ei: ca.Function, i_p: int, name: str) -> ca.Function:
    """The original signature again: ``p`` passed whole and its EI entry as the split input.

    Differentiable in ``p`` through EI only (the transcription's decision), see :func:`_ei_split`.
    """
    ins = [ca.MX.sym(f"i{i}", fn_ei.sparsity_in(i)) for i in range(fn_ei.n_in()) if i != i_p + 1]
    args = [*ins[: i_p + 1], ins[i_p][_I_EI], *ins[i_p + 1 :]]
    return ca.Function(name, ins, fn_ei.call(args))


@lru_cache(maxsize=2)
def _compiled_base(design: bool = False) -> dict[str, ca.Function] | None:
    """The four compiled Functions (built on first use, then loaded from the cache), or None.

    ``design``: the co-design set, EI split from ``p`` and differentiable (:func:`_ei_split`);
    otherwise ``p`` is non-differentiable altogether. Measured: the split set costs the
    fixed-parameter problems 10-20 % per Hessian, the full-``p`` set costs co-design ~15 %.
    """
    if os.environ.get(COMPILE_ENV, "1") == "0":
        _say(f"{COMPILE_ENV}=0: solving with the uncompiled CasADi functions (about 4x slower)")
        return None
    if find_compiler() is None:
        _say("no C compiler found (set $CC or install gcc): solving with the uncompiled CasADi "
             "functions (about 4x slower)")  # fmt: skip
        return None
    if design:
        fns = {"step_locked": _ei_split(interval_fn("locked", 1), 3),
               "step_free": _ei_split(interval_fn("free", 1), 3),
               "locked": _ei_split(locked_dynamics(), 2), "head": _ei_split(head_fn(), 1)}  # fmt: skip
    else:
        fns = {"step_locked": interval_fn("locked", 1, False), "step_free": interval_fn("free", 1, False),
               "locked": locked_dynamics(False), "head": head_fn(False)}  # fmt: skip
    t0 = time.perf_counter()
    try:
        jobs = {}
        for role, fn in fns.items():
            key = (fn.name(), str(fn), "fwd1 adj1 fwd1_adj1")
            jobs[role] = compile_library(fn.name(), _with_derivatives(fn), key, FLAGS)
        building = [lib.name for lib, proc in jobs.values() if proc is not None]
        if building:
            _say(f"compiling the OCP's model functions to C once ({len(building)} libraries, "
                 f"{' '.join(FLAGS)}; cached in {next(iter(jobs.values()))[0].parent}) ...")  # fmt: skip
        libs = {role: finish_library(*job) for role, job in jobs.items()}
        loaded = {role: ca.external(fns[role].name(), str(lib)) for role, lib in libs.items()}
    except (OSError, RuntimeError) as exc:  # a broken compiler or library: still solve, slower
        _say(f"the C build failed, solving with the uncompiled CasADi functions: {exc}")
        return None
    if building:
        _say(f"compiled in {time.perf_counter() - t0:.1f} s; later runs load them in milliseconds")
    return loaded


def _chain(step: ca.Function, m: int, phase: str, design: bool) -> ca.Function:
    """An interval of ``m`` calls of a one-step Function, inputs linear in time from ua to ub.

    ``design``: ``step`` is EI-split (:func:`_ei_split`) and the chain differentiable in ``p``
    through EI only; otherwise ``p`` is non-differentiable.
    """
    x0, ua, ub = ca.MX.sym("x", NX), ca.MX.sym("ua", 2), ca.MX.sym("ub", 2)
    p, h = ca.MX.sym("p", _NP), ca.MX.sym("h")
    x = x0
    for j in range(m):
        ei = (p[_I_EI],) if design else ()
        x = step(x, ua + j / m * (ub - ua), ua + (j + 1) / m * (ub - ua), p, *ei, h / m)
    opts = {} if design else {"is_diff_in": [True, True, True, False, True]}
    return ca.Function(f"interval_{phase}_{m}_compiled", [x0, ua, ub, p, h], [x], opts)


@lru_cache(maxsize=8)
def pieces_for(substeps: int, p_diff: bool = False) -> Pieces:
    """The pieces of a transcription with ``substeps`` RK4 steps per interval: compiled if possible.

    ``p_diff``: the problem makes EI a decision (co-design): the pieces are differentiable in EI
    (compiled) or in all of ``p`` (uncompiled); otherwise ``p`` is non-differentiable.
    """
    base = _compiled_base(p_diff)
    if base is None:
        return mx_pieces(substeps, p_diff)
    locked = _chain(base["step_locked"], substeps, "locked", p_diff)
    free = _chain(base["step_free"], substeps, "free", p_diff)
    if not p_diff:
        return Pieces(locked, free, base["locked"], base["head"], compiled=True)
    head = _joined(base["head"], 1, "head_compiled")
    stopper = _joined(base["locked"], 2, "locked_compiled")
    return Pieces(locked, free, stopper, head, compiled=True)
