"""The transcription's graph pieces compiled to C once per machine, with their derivatives.

What is compiled does not depend on a problem's node counts, substeps, release node or subject:
one lean RK4 step of the locked and of the free dynamics, the locked dynamics (for the stopper
torque) and the head function, each with the derivatives IPOPT's exact Hessian needs and with
the derived parameters ``pd`` declared non-differentiable; each :class:`~.blocks.Variant`
(gravity or not, orthogonal modes or not, EI a decision or not) is a set of its own, built
when first needed. CasADi's ``external`` finds a derivative in the library by name
(``adj1_F``, ``jac_F``, ``jac_adj1_F``; with forward mode switched off it forms every forward
derivative, for any number of directions, as the dense Jacobian times the seeds), so the MX
transcription maps and chains these compiled Functions as it would the symbolic ones. An
interval of ``m`` substeps is ``m`` calls of the compiled step (the inputs interpolated as in
:func:`~golfswing_ocp.ocp.blocks.interval_fn`), so no substep count needs its own build.

The libraries live in cbuild's cache, keyed by what their C is generated from: each Function's
serialised graph (``Function.serialize``: every operation and constant of the model, so an edit
of model, leanstep or blocks that changes the graph rebuilds, and an edit elsewhere, a plot,
does not) and the source of the derivative recipe here (:func:`_derivative_recipe`); cbuild
adds the compiler and its version, the flags, the architecture and the casadi version. Without
a C compiler (or with ``GOLFSWING_OCP_COMPILE=0``, read at each :func:`pieces_for`, so a
process may change it between solves) the symbolic pieces are used, and a message says so.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import sys
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from ..cbuild import announce, compile_library, estimate_s, find_compiler, load
from .blocks import Pieces, Variant, head_fn, interval_fn, locked_dynamics, margin_fn, mx_pieces

__all__ = ["COMPILE_ENV", "FLAGS", "pieces_for"]

#: set to 0 to solve with the uncompiled pieces (CasADi's virtual machine)
COMPILE_ENV = "GOLFSWING_OCP_COMPILE"
#: -O1: on R_max_head_speed -O3 solves no faster and compiles slower (benchmarks/bench_ocp.py,
#: docs/speed.md)
FLAGS = ("-O1",)


def _with_derivatives(fn: ca.Function) -> list[ca.Function]:
    """``fn`` and the derivatives an exact-Hessian MX NLP asks of it (found by name in the library).

    Gradients use ``adj1_``. Every forward derivative goes through a dense Jacobian (``jac_``,
    ``jac_adj1_``; loaded with forward mode off, :data:`_LOAD_OPTIONS`): the colourings of
    ``jac_g`` and of the Hessian ask for 11-21 directions, which a one-direction ``fwd1_``
    would be mapped over, repeating the nominal and adjoint sweeps in each. One dense
    Jacobian of the paper's free step costs 6,135 operations against 17,745 for 13 mapped
    directions; the second derivatives (:func:`_jacobian_of_adjoint`) 17,993 against 44,031.
    """
    adj = fn.reverse(1)
    return [fn, adj, fn.jacobian(), _jacobian_of_adjoint(fn, adj)]


def _jacobian_of_adjoint(fn: ca.Function, adj: ca.Function) -> ca.Function:
    """``jac_adj1_`` of ``fn``, built from the symmetric Hessian of ``lambda . fn``.

    CasADi's own Jacobian of the adjoint differentiates the adjoint sweep again, blind to the
    symmetry of the second derivatives it holds; ``casadi.hessian`` colours symmetrically:
    17,993 operations instead of 24,258 for the paper's free step (21,591 against 30,977
    locked). The blocks are those of ``adj.jacobian()`` (same names and sparsity, so CasADi
    uses it wherever it would use its own): ``d adj_a / d b`` is the Hessian block of inputs
    ``a`` and ``b``, ``d adj_a / d lambda`` is ``(d fn / d a)^T``, and every block of a
    non-differentiable input or of the nominal outputs is zero.
    """
    ref = adj.jacobian()
    ins = [ca.SX.sym(ref.name_in(i), ref.sparsity_in(i)) for i in range(ref.n_in())]
    n, m = fn.n_in(), fn.n_out()  # adj's inputs: fn's inputs, fn's outputs, one seed per output
    outs, seeds = fn.call(ins[:n]), ins[n + m : n + 2 * m]
    diff = [i for i in range(n) if fn.is_diff_in(i)]
    lagrangian = sum(ca.dot(w, ca.vec(o)) for w, o in zip(seeds, outs, strict=True))
    H = ca.hessian(lagrangian, ca.vertcat(*(ca.vec(ins[i]) for i in diff)))[0]
    start = dict(zip(diff, np.cumsum([0] + [fn.nnz_in(i) for i in diff]), strict=False))
    blocks = []
    for a in range(adj.n_out()):
        for b in range(adj.n_in()):
            sp = ref.sparsity_out(len(blocks))
            if a in diff and b in diff:
                blk = H[start[a] : start[a] + fn.nnz_in(a), start[b] : start[b] + fn.nnz_in(b)]
            elif a in diff and b >= n + m:
                blk = ca.jacobian(ca.vec(outs[b - n - m]), ca.vec(ins[a])).T
            else:
                blk = ca.SX(*sp.shape)
            if not blk.sparsity().is_subset(sp):  # would be cut by project: never silently
                raise RuntimeError(f"{ref.name()}: block {ref.name_out(len(blocks))} has a wider sparsity")
            blocks.append(ca.project(blk, sp))
    names_in = [ref.name_in(i) for i in range(ref.n_in())]
    names_out = [ref.name_out(i) for i in range(ref.n_out())]
    return ca.Function(ref.name(), ins, blocks, names_in, names_out, {"cse": True})


#: casadi then forms forward derivatives of the loaded Functions (and of their adjoints) as the
#: dense Jacobian times the seeds, for any number of directions
_LOAD_OPTIONS = {"enable_forward": False, "reverse_options": {"enable_forward": False}}


def _say(message: str) -> None:
    print(f"golfswing_ocp.ocp: {message}", file=sys.stderr, flush=True)


@lru_cache(maxsize=4)
def _say_once(message: str) -> None:
    _say(message)


@lru_cache(maxsize=1)
def _derivative_recipe() -> str:
    """A hash of the code that derives the compiled derivatives from a Function: with the
    Function's graph, it determines the library's generated C."""
    text = "".join(inspect.getsource(f) for f in (_with_derivatives, _jacobian_of_adjoint))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _key(fn: ca.Function) -> tuple[str, ...]:
    """What the library of ``fn`` is generated from: its serialisation, far cheaper than generating
    its C."""
    return (fn.name(), hashlib.sha256(fn.serialize().encode()).hexdigest(), _derivative_recipe())


@lru_cache(maxsize=8)
def _compiled_base(v: Variant) -> dict[str, ca.Function] | None:
    """The four compiled Functions of variant ``v`` (built on first use, then loaded from the
    cache), or None."""
    if find_compiler() is None:
        _say("no C compiler found (set $CC or install gcc): solving with the uncompiled CasADi "
             "functions (about 3x slower)")  # fmt: skip
        return None
    fns = {"step_locked": interval_fn("locked", 1, v), "step_free": interval_fn("free", 1, v),
           "locked": locked_dynamics(v), "head": head_fn(v.layout)}  # fmt: skip
    try:
        return _build(fns)
    except (OSError, RuntimeError) as exc:  # a broken compiler or library: still solve, slower
        _say(f"the C build failed, solving with the uncompiled CasADi functions: {exc}")
        return None


def _build(fns: dict[str, ca.Function]) -> dict[str, ca.Function]:
    """Compile (in parallel) the libraries the cache lacks, then load all; one that does not
    load is rebuilt. The compilers are killed and their directories removed if anything fails."""
    jobs = {}
    try:
        for role, fn in fns.items():
            jobs[role] = compile_library(fn.name(), _with_derivatives(fn), _key(fn), FLAGS)
        building = [job for job in jobs.values() if job.building]
        if building:
            what = f"the OCP's model functions to C ({len(building)} libraries, {' '.join(FLAGS)})"
            c_bytes = sum(job.c_bytes for job in building)
            seconds = estimate_s(c_bytes, FLAGS) / min(len(building), os.cpu_count() or 1)
            with announce(what, seconds, building[0].lib.parent):
                for job in building:
                    job.finish()
    finally:
        for job in jobs.values():
            job.cancel()
    return {role: _load(fn, jobs[role].lib) for role, fn in fns.items()}


def _load(fn: ca.Function, lib: Path) -> ca.Function:
    def rebuild() -> Path:
        return compile_library(fn.name(), _with_derivatives(fn), _key(fn), FLAGS).finish()

    return load(lib, lambda path: ca.external(fn.name(), str(path), _LOAD_OPTIONS), rebuild)


def _chain(step: ca.Function, m: int, phase: str, v: Variant) -> ca.Function:
    """An interval of ``m`` calls of a one-step Function, inputs linear in time from ua to ub."""
    x0, ua, ub, h = ca.MX.sym("x", v.layout.nx), ca.MX.sym("ua", 2), ca.MX.sym("ub", 2), ca.MX.sym("h")
    dyn = [ca.MX.sym(step.name_in(3), step.sparsity_in(3))]
    if v.design:
        dyn.append(ca.MX.sym("ei"))
    x = x0
    for j in range(m):
        x = step(x, ua + j / m * (ub - ua), ua + (j + 1) / m * (ub - ua), *dyn, h / m)
    inputs = [x0, ua, ub, *dyn, h]
    diff = [i != 3 for i in range(len(inputs))]  # pd: NLP parameters only
    return ca.Function(f"interval_{phase}_{m}{v.suffix}_compiled", inputs, [x], {"is_diff_in": diff})


def pieces_for(substeps: int, v: Variant) -> Pieces:
    """The pieces of a transcription with ``substeps`` RK4 steps per interval: compiled if
    possible and not switched off by ``GOLFSWING_OCP_COMPILE=0`` (read at each call)."""
    if os.environ.get(COMPILE_ENV, "1") == "0":
        _say_once(f"{COMPILE_ENV}=0: solving with the uncompiled CasADi functions (about 3x slower)")
        return _pieces(substeps, v, False)
    return _pieces(substeps, v, True)


@lru_cache(maxsize=16)
def _pieces(substeps: int, v: Variant, compiled: bool) -> Pieces:
    if compiled and v.layout.fourth_order:
        # the fourth-order step is Model.f's (~6,400 operations, ~8x the lean step's; no lean
        # form yet): its exact second derivatives in C would take minutes to build, and the
        # solve refines a second-order optimum in a few iterations (solver._second_order_optimum)
        _say_once("fourth-order kinematics: the OCP evaluates its model functions uncompiled "
                  "(CasADi's virtual machine), starting from the second-order optimum")  # fmt: skip
        compiled = False
    if compiled and v.layout.aero:
        # the drag's step is Model.f's too (its quadrature has no lean form), and its locked
        # dynamics keep the wrist torque u[1] as a structural (numerically zero) dependence that
        # _jacobian_of_adjoint's sparsity check rightly refuses to cut: left uncompiled
        _say_once("air drag: the OCP evaluates its model functions uncompiled (CasADi's virtual machine)")
        compiled = False
    base = _compiled_base(v) if compiled else None
    if base is None:
        return mx_pieces(substeps, v)
    locked = _chain(base["step_locked"], substeps, "locked", v)
    free = _chain(base["step_free"], substeps, "free", v)
    # the margin (stiffened layouts only) is a few dozen operations per node: left symbolic
    return Pieces(locked, free, base["locked"], base["head"], v, compiled=True, margin=margin_fn(v.layout))
