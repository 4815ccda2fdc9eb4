"""Graph pieces of the transcription, built from model.py's functions.

The interval, locked-dynamics and head Functions do not depend on a problem's node counts; the
transcription maps them over its nodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca

from ..model import NX, PARAM_NAMES, build_model, rk4

__all__ = ["Pieces", "head_fn", "interval_fn", "locked_dynamics", "mx_pieces"]

_NP = len(PARAM_NAMES)


def _options(diff_in: list[bool]) -> dict:
    """CSE, and the inputs marked non-differentiable where ``diff_in`` is False.

    With ``p_diff = False`` the model parameters ``p`` are declared non-differentiable: a problem
    whose parameters are all NLP parameters never needs their derivatives, and every derivative
    Function drops them (30 % fewer operations in a Hessian's forward-over-adjoint step). A
    co-design problem (EI a decision variable) uses the differentiable pieces.
    """
    return {"cse": True} if all(diff_in) else {"cse": True, "is_diff_in": diff_in}


def _suffix(p_diff: bool) -> str:
    return "" if p_diff else "_pconst"


@lru_cache(maxsize=2)
def locked_dynamics(p_diff: bool = True) -> ca.Function:
    """``(x, u, p) -> (xdot, lambda)`` with the wrist held on the stopper.

    ``f`` is affine in the wrist torque ``u[1]``, so the constraint torque that makes
    ``beta'' = 0`` is ``lambda = -beta''(u) / (d beta'' / d u[1])``; it is the stopper's torque.
    ``p_diff = False``: ``p`` is not differentiable (see :func:`_options`).
    """
    f = build_model("hard").f
    x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", 2), ca.SX.sym("p", _NP)
    bdd = f(x, u, p)[5]
    lam = -bdd / ca.jacobian(bdd, u[1])
    xdot = f(x, u + ca.vertcat(0, lam), p)
    return ca.Function(f"locked_f{_suffix(p_diff)}", [x, u, p], [xdot, lam], ["x", "u", "p"],
                       ["xdot", "lambda"], _options([True, True, p_diff]))  # fmt: skip


def _input_stages(ua: ca.SX, ub: ca.SX, j: int, m: int) -> ca.SX:
    """Inputs at the RK4 stages of substep ``j`` of ``m``, linear in time from ua to ub."""
    return ca.horzcat(*(ua + s * (ub - ua) for s in (j / m, (j + 0.5) / m, (j + 1) / m)))


@lru_cache(maxsize=16)
def interval_fn(phase: str, m: int, p_diff: bool = True) -> ca.Function:
    """One shooting interval, ``m`` RK4 substeps: ``(x, ua, ub, p, h) -> x_end``."""
    x0, ua, ub = ca.SX.sym("x", NX), ca.SX.sym("ua", 2), ca.SX.sym("ub", 2)
    p, h = ca.SX.sym("p", _NP), ca.SX.sym("h")
    hs, x = h / m, x0
    if phase == "free":
        dyn = build_model("hard").f
    else:
        locked = locked_dynamics()

        def dyn(x, u, p):
            return locked(x, u, p)[0]

    for j in range(m):
        x = rk4(dyn, x, _input_stages(ua, ub, j, m), p, hs)
    name = f"interval_{phase}_{m}{_suffix(p_diff)}"
    return ca.Function(name, [x0, ua, ub, p, h], [x], _options([True, True, True, p_diff, True]))


@lru_cache(maxsize=2)
def head_fn(p_diff: bool = True) -> ca.Function:
    """``(x, p) -> (unwrapped polar angle, squared speed, tip deflection)`` of the club head.

    The polar angle is ``theta`` plus the head's angle in arm axes, an atan2 that never wraps
    while the head is in front of the wrist's normal; this is the unwrapped angle of SPEC 4.
    """
    head = build_model("hard").head
    x, p = ca.SX.sym("x", NX), ca.SX.sym("p", _NP)
    r, v, _, y_tip = head(x, p)
    th = x[0]
    rel_x = ca.cos(th) * r[0] + ca.sin(th) * r[1]
    rel_y = -ca.sin(th) * r[0] + ca.cos(th) * r[1]
    phi = th + ca.atan2(rel_y, rel_x)
    # the squared speed: sqrt has no derivative at rest, which poisons mapped sensitivities
    return ca.Function(f"head_phi_speed2{_suffix(p_diff)}", [x, p], [phi, ca.sumsqr(v), y_tip],
                       _options([True, p_diff]))  # fmt: skip



@dataclass(frozen=True)
class Pieces:
    """The Functions a transcription maps over its nodes (symbolic, or compiled C with derivatives)."""

    interval_locked: ca.Function
    interval_free: ca.Function
    locked: ca.Function
    head: ca.Function
    compiled: bool = False


def mx_pieces(substeps: int, p_diff: bool = True) -> Pieces:
    """The uncompiled pieces (CasADi's virtual machine): no compiler needed."""
    locked, free = interval_fn("locked", substeps, p_diff), interval_fn("free", substeps, p_diff)
    return Pieces(locked, free, locked_dynamics(p_diff), head_fn(p_diff))
