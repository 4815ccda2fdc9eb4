"""Graph pieces of the transcription: the model's lean RK4 step, its locked phase and the head.

The dynamics are :mod:`golfswing_ocp.leanstep`'s: the model graph's ``f`` with its structure
put to use (checked against :attr:`Model.f` to 1e-12 by ``tests/test_leanstep.py``), about
half the operations of the graph as differentiated, and so about half the cost of every
derivative IPOPT asks for. The step takes the derived parameters ``pd = derive(p)``, which
the transcription evaluates once in its graph, not in every RK4 stage of every interval. A club
with ``[shaft] kinematics = "fourth_order"`` has no lean form (its flexible mass block depends
on q): its step is :attr:`Model.f` itself with ``pd = p`` (``leanstep._graph_step``), and a
co-design's ``ei`` replaces the parameter EI. A club with air drag (``[shaft.aero]``,
:mod:`golfswing_ocp.aero`) takes the graph's ``f`` too: the lean step's hand-worked terms have no
drag, and its quadrature is most of the step's operations anyway.

Which lean step a problem uses, its :class:`Variant`, is fixed by the parameters: without
gravity in the swing plane (``g0 = 0``, the paper's plane) the step needs no sin/cos of
theta, and with orthogonal modes (the eigenmodes are) ``E`` and ``K`` are applied
elementwise. A co-design problem (EI a decision) derives ``pd`` with EI = 1, so its
stiffness entry ``K`` is ``k``, and the pieces take the decision ``ei`` as an input that
scales it: ``pd`` stays an NLP parameter, non-differentiable, and only ``ei`` is
differentiated.

The interval, locked-dynamics and head Functions do not depend on a problem's node counts; the
transcription maps them over its nodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ..leanstep import LeanStep, lean_step, orthogonal_modes
from ..model import PAPER_LAYOUT, Layout, Model, build_model, rk4

__all__ = ["Pieces", "Variant", "dynamics_args", "head_fn", "interval_fn", "lean_for", "locked_dynamics",
           "margin_fn", "model_of", "mx_pieces", "variant_of"]  # fmt: skip


@dataclass(frozen=True)
class Variant:
    """Which lean step a problem's parameters allow (see the module docstring).

    ``design``: EI is a decision, passed to the pieces as the input ``ei`` after ``pd``.
    """

    gravity: bool = True
    diagonal: bool = False
    design: bool = False
    #: the model graph's shaft options (:class:`~golfswing_ocp.model.Layout`); the paper's by default
    layout: Layout = PAPER_LAYOUT

    @property
    def suffix(self) -> str:
        # the paper's layout keeps its names, so its compiled libraries stay valid
        design = "_ei" if self.design else ""
        return f"_g{int(self.gravity)}d{int(self.diagonal)}{design}{_shaft_suffix(self.layout)}"


def _shaft_suffix(lay: Layout) -> str:
    """``_m<n>s<0|1>`` (``4`` appended for fourth-order kinematics, ``a`` for air drag); empty for
    the paper's."""
    if lay == PAPER_LAYOUT:
        return ""
    return f"_m{lay.n_modes}s{int(lay.stiffening)}{'4' if lay.fourth_order else ''}{'a' if lay.aero else ''}"


def model_of(layout: Layout) -> Model:
    """The hard-law model graph of ``layout``, air drag included where the layout has it (cached by
    :func:`~golfswing_ocp.model.build_model`)."""
    lay = layout
    return build_model("hard", n_modes=lay.n_modes, stiffening=lay.stiffening, kinematics=lay.kinematics,
                       aero=lay.aero)  # fmt: skip


def variant_of(p: np.ndarray, design: bool) -> Variant:
    """The variant for the model parameters ``p`` (their length tells the layout): gravity exactly
    when ``g0 != 0``, diagonal when the modes are orthogonal
    (:func:`golfswing_ocp.leanstep.orthogonal_modes`)."""
    layout = Layout.of(p)
    P = np.asarray(p, dtype=float).reshape(layout.n_params, 1)
    g0 = P[layout.param_index("g0"), 0]
    return Variant(bool(g0 != 0.0), orthogonal_modes(model_of(layout), P), design, layout)


def lean_for(v: Variant) -> LeanStep:
    """The simulator's lean step of the layout's model (hard stopper law) for variant ``v``."""
    return lean_step(model_of(v.layout), v.gravity, v.diagonal)


def _options(n_in: int, pd_input: int) -> dict:
    """CSE, with ``pd`` (input ``pd_input``) declared non-differentiable: it is derived from the
    NLP parameters only, so no derivative Function needs its seeds (30 % fewer operations in a
    Hessian's forward-over-adjoint step)."""
    return {"cse": True, "is_diff_in": [i != pd_input for i in range(n_in)]}


def _dyn_inputs(v: Variant) -> tuple[list[ca.SX], ca.SX]:
    """The symbols ``[pd]`` or ``[pd, ei]`` and the ``pd`` the lean step sees (K scaled by ei)."""
    lean = lean_for(v)
    pd = ca.SX.sym("pd", lean.n_pd)
    if not v.design:
        return [pd], pd
    ei = ca.SX.sym("ei")
    k = lean.pd_slice("K")
    return [pd, ei], ca.vertcat(pd[: k.start], ei * pd[k], pd[k.stop :])


@lru_cache(maxsize=8)
def locked_dynamics(v: Variant) -> ca.Function:
    """``(x, u, pd[, ei]) -> (xdot, lambda)`` with the wrist held on the stopper.

    ``f`` is affine in the wrist torque ``u[1]``, so the constraint torque that makes
    ``beta'' = 0`` is ``lambda = -beta''(u) / (d beta'' / d u[1])``; it is the stopper's torque.
    """
    f = lean_for(v).f
    x, u = ca.SX.sym("x", v.layout.nx), ca.SX.sym("u", 2)
    ins, pd = _dyn_inputs(v)
    bdd = f(x, u, pd)[v.layout.beta_dot]
    lam = -bdd / ca.jacobian(bdd, u[1])
    xdot = f(x, u + ca.vertcat(0, lam), pd)
    names = ["x", "u", "pd", "ei"][: 2 + len(ins)]
    return ca.Function(f"locked_f{v.suffix}", [x, u, *ins], [xdot, lam], names, ["xdot", "lambda"],
                       _options(2 + len(ins), 2))  # fmt: skip


def _input_stages(ua: ca.SX, ub: ca.SX, j: int, m: int) -> ca.SX:
    """Inputs at the RK4 stages of substep ``j`` of ``m``, linear in time from ua to ub."""
    return ca.horzcat(*(ua + s * (ub - ua) for s in (j / m, (j + 0.5) / m, (j + 1) / m)))


@lru_cache(maxsize=16)
def interval_fn(phase: str, m: int, v: Variant) -> ca.Function:
    """One shooting interval, ``m`` RK4 substeps: ``(x, ua, ub, pd[, ei], h) -> x_end``."""
    x0, ua, ub, h = ca.SX.sym("x", v.layout.nx), ca.SX.sym("ua", 2), ca.SX.sym("ub", 2), ca.SX.sym("h")
    ins, pd = _dyn_inputs(v)
    if phase == "free":
        dyn = lean_for(v).f
    else:
        locked = locked_dynamics(v)

        def dyn(x, u, _pd):  # locked scales K by ei itself: it takes the raw inputs
            return locked(x, u, *ins)[0]

    hs, x = h / m, x0
    for j in range(m):
        x = rk4(dyn, x, _input_stages(ua, ub, j, m), pd, hs)
    inputs = [x0, ua, ub, *ins, h]
    return ca.Function(f"interval_{phase}_{m}{v.suffix}", inputs, [x], _options(len(inputs), 3))


@lru_cache(maxsize=8)
def head_fn(layout: Layout = PAPER_LAYOUT) -> ca.Function:
    """``(x, p) -> (unwrapped polar angle, squared speed, tip deflection)`` of the club head.

    The polar angle is ``theta`` plus the head's angle in arm axes, an atan2 that never wraps
    while the head is in front of the wrist's normal; this is the unwrapped angle of SPEC 4.
    ``p`` is non-differentiable: the head does not depend on EI, the one parameter a
    transcription makes a decision.
    """
    head = model_of(layout).head
    x, p = ca.SX.sym("x", layout.nx), ca.SX.sym("p", layout.n_params)
    r, v, _, y_tip = head(x, p)
    th = x[0]
    rel_x = ca.cos(th) * r[0] + ca.sin(th) * r[1]
    rel_y = -ca.sin(th) * r[0] + ca.cos(th) * r[1]
    phi = th + ca.atan2(rel_y, rel_x)
    # the squared speed: sqrt has no derivative at rest, which poisons mapped sensitivities
    name = f"head_phi_speed2_pconst{_shaft_suffix(layout)}"
    return ca.Function(name, [x, p], [phi, ca.sumsqr(v), y_tip], _options(2, 1))


@lru_cache(maxsize=8)
def margin_fn(layout: Layout) -> ca.Function | None:
    """``(x, p) -> margin``, the stiffened model's mass-matrix margin (:attr:`Model.mass_margin`),
    or None where it is identically 1 (no stiffening). ``p`` is non-differentiable: the margin
    involves the masses and mode shapes only, not EI."""
    if not layout.stiffening:
        return None
    margin = model_of(layout).mass_margin
    x, p = ca.SX.sym("x", layout.nx), ca.SX.sym("p", layout.n_params)
    name = f"mass_margin{_shaft_suffix(layout)}"
    return ca.Function(name, [x, p], [margin(x, p)], ["x", "p"], ["margin"], _options(2, 1))


@dataclass(frozen=True)
class Pieces:
    """The Functions a transcription maps over its nodes (symbolic, or compiled C with derivatives).

    ``interval_*``: ``(x, ua, ub, pd[, ei], h) -> x_end``; ``locked``: ``(x, u, pd[, ei]) ->
    (xdot, lambda)``; ``head``: ``(x, p) -> (phi, v^2, y_tip)``; ``pd`` and ``ei`` from
    :func:`dynamics_args`.
    """

    interval_locked: ca.Function
    interval_free: ca.Function
    locked: ca.Function
    head: ca.Function
    variant: Variant
    compiled: bool = False
    #: ``(x, p) -> margin`` of a stiffened layout (:func:`margin_fn`), None without stiffening
    margin: ca.Function | None = None


def dynamics_args(v: Variant, p: ca.MX | ca.DM, ei: ca.MX | ca.DM | None = None) -> list:
    """``[pd]`` or, for co-design, ``[pd, ei]``: the pieces' inputs between ``u`` and ``h``.

    ``p`` holds the model parameters (SX, MX or numbers); co-design derives ``pd`` with EI = 1
    (its ``K`` is then ``k``, which ``ei`` scales).
    """
    derive = lean_for(v).derive
    if not v.design:
        return [derive(p)]
    i_ei = v.layout.param_index("EI")
    return [derive(ca.vertcat(p[:i_ei], 1.0, p[i_ei + 1 :])), ei]


def mx_pieces(substeps: int, v: Variant) -> Pieces:
    """The uncompiled pieces (CasADi's virtual machine): no compiler needed."""
    return Pieces(interval_fn("locked", substeps, v), interval_fn("free", substeps, v), locked_dynamics(v),
                  head_fn(v.layout), v, margin=margin_fn(v.layout))  # fmt: skip
