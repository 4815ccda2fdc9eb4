"""The multiple-shooting transcription: decision layout, NLP expressions, each constraint with its bounds.

Free final time by time scaling: each phase has its own duration (T1, T2) and a fixed number of
intervals (split in proportion to the initial guess's release), each interval ``substeps`` RK4
steps, mapped with ``casadi.Function.map``. The impact is the terminal constraint "head's
unwrapped polar angle = ball angle", written smoothly as ``theta + atan2`` of the head position
in arm axes (continuous while the head stays in front of the wrist's normal, which
``beta >= beta_min > -180 deg`` guarantees for these clubs); every earlier node is kept before
the ball. All numbers that change between solves (model parameters, bounds, rate limits,
objective weights) are NLP parameters or bounds, so one built NLP serves many subjects.

Every constraint row is added by :meth:`Constraints.add` together with its lower and upper bound
and its label, so the bound vectors and the names are built from the same list as ``g``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ..errors import InputError
from ..model import MASS_MARGIN_MIN, Layout
from .blocks import Pieces, Variant, dynamics_args

if TYPE_CHECKING:
    from .compose import Terms
    from .problem import OcpProblem

__all__ = ["Constraints", "DecisionLayout", "Structure", "Transcription", "transcribe"]

#: NLP parameters after the model's (whose number is the layout's): the rate limits, the
#: objective weights and the highest shaft frequency per unit sqrt(EI) with the wrist locked
#: and free (:func:`~golfswing_ocp.ocp.frequency.unit_frequencies`)
EXTRA_PARAMETERS = ("rate1", "rate2", "w_speed", "w_effort", "w_change", "omega_locked", "omega_free")


def n_parameters(layout: Layout) -> int:
    """Length of the NLP parameter vector of a transcription on ``layout``."""
    return layout.n_params + len(EXTRA_PARAMETERS)


def _extra(P: ca.MX, layout: Layout, name: str) -> ca.MX:
    return P[layout.n_params + EXTRA_PARAMETERS.index(name)]
#: the problem values a constraint bound may name (see :meth:`Constraints.bounds`)
BOUND_VALUES = ("ball_angle", "max_tip_deflection", "required_head_speed", "t_min", "t_max", "max_omega_h")

Bound = float | str  # a number, or the name of a problem value in BOUND_VALUES ("-name": negated)


@dataclass(frozen=True)
class Structure:
    """Everything that fixes the NLP's shape; a solver is built once per structure."""

    n1: int
    n2: int
    substeps: int
    piecewise_linear: bool
    wrist: bool
    start0: tuple[bool, bool]
    design_ei: bool
    #: the lean step the parameters allow and the model's layout; of it, :meth:`key` holds the
    #: layout (a saved result of another layout cannot start this one), not the lean variant
    variant: Variant = Variant()
    #: objective terms and constraints composed in Python (:class:`~.compose.Terms`), or None;
    #: they change the NLP, so they are part of the structure (compared by their digest)
    terms: Terms | None = None

    @property
    def layout(self) -> Layout:
        return self.variant.layout

    def check_parameters(self, p: np.ndarray, who: str) -> None:
        """Refuse model parameters ``p`` of another layout than the structure's (their length
        tells theirs), naming both: e.g. a stiffened subject's on a paper-shaft NLP."""
        try:
            given = Layout.of(p)
        except ValueError as exc:
            built = self.layout.describe()
            raise InputError(f"{who}: {exc}; the problem's structure is built for {built}") from None
        if given != self.layout:
            raise InputError(
                f"{who}: the problem's structure is built for {self.layout.describe()}, the model "
                f"parameters given are of {given.describe()}"
            )

    @property
    def n(self) -> int:
        return self.n1 + self.n2

    @property
    def n_u(self) -> int:
        return self.n + 1 if self.piecewise_linear else self.n

    def n_rate_rows(self, start0: bool) -> int:
        """Rate-bound rows of one input: a step per interval, less the first one unless
        the torque is piecewise linear or jumps from zero into the first interval."""
        return self.n if self.piecewise_linear or start0 else self.n - 1

    def key(self) -> dict:
        key = {"n1": self.n1, "n2": self.n2, "substeps": self.substeps,
               "piecewise_linear": self.piecewise_linear, "wrist": self.wrist,
               "start0": list(self.start0), "design_ei": self.design_ei,
               "n_modes": self.layout.n_modes, "stiffening": self.layout.stiffening,
               "kinematics": self.layout.kinematics, "aero": self.layout.aero}  # fmt: skip
        if self.terms is not None:  # absent for a problem file's own, so its saved results still fit
            key["terms"] = self.terms.key
        return key


@dataclass(frozen=True)
class DecisionLayout:
    """Where each block sits in the decision vector ``w = [T1, T2, EI?, X, tau1, tau2?]``."""

    s: Structure

    @property
    def i_x(self) -> int:
        return 3 if self.s.design_ei else 2

    @property
    def i_u1(self) -> int:
        return self.i_x + self.s.layout.nx * (self.s.n + 1)

    @property
    def i_u2(self) -> int:
        return self.i_u1 + self.s.n_u

    @property
    def size(self) -> int:
        return self.i_u2 + (self.s.n_u if self.s.wrist else 0)

    def names(self) -> list[str]:
        out = ["release time T1", "free-phase duration T2"] + (["EI"] if self.s.design_ei else [])
        out += [f"{name}, node {k}" for k in range(self.s.n + 1) for name in self.s.layout.state_names]
        out += [f"shoulder torque, {self._u_label(k)}" for k in range(self.s.n_u)]
        if self.s.wrist:
            out += [f"wrist torque, {self._u_label(k)}" for k in range(self.s.n_u)]
        return out

    def _u_label(self, k: int) -> str:
        return f"node {k}" if self.s.piecewise_linear else f"interval {k}"



@dataclass(frozen=True)
class _Block:
    rows: int
    lower: Bound
    upper: Bound
    labels: tuple[str, ...]


class Constraints:
    """The constraint rows of an NLP, each block added with its bounds and labels in one call.

    A bound is a number or the name of a problem value (:data:`BOUND_VALUES`) filled in per
    solve by :meth:`bounds`, so one NLP serves every problem of its structure.
    """

    def __init__(self) -> None:
        self._exprs: list[ca.MX] = []
        self._blocks: list[_Block] = []

    def add(self, expr: ca.MX, lower: Bound, upper: Bound, label: str | Sequence[str]) -> None:
        """Add the rows ``lower <= vec(expr) <= upper``; ``label`` is one name or one per row."""
        e = ca.vec(expr)
        labels = (label,) * e.numel() if isinstance(label, str) else tuple(label)
        if len(labels) != e.numel():
            raise ValueError(f"{len(labels)} labels for {e.numel()} rows ({labels[:1]})")
        for b in (lower, upper):
            if isinstance(b, str) and b.removeprefix("-") not in BOUND_VALUES:
                raise ValueError(f"unknown bound value {b!r}; one of {BOUND_VALUES}")
        self._exprs.append(e)
        self._blocks.append(_Block(e.numel(), lower, upper, labels))

    def reordered(self, order: Sequence[int]) -> Constraints:
        """The same rows with the blocks in another order (a check that nothing depends on it)."""
        if sorted(order) != list(range(len(self._blocks))):
            raise ValueError("order must be a permutation of the blocks")
        out = Constraints()
        out._exprs = [self._exprs[i] for i in order]
        out._blocks = [self._blocks[i] for i in order]
        return out

    @property
    def n_blocks(self) -> int:
        return len(self._blocks)

    @property
    def g(self) -> ca.MX:
        return ca.vertcat(*self._exprs)

    @property
    def names(self) -> list[str]:
        return [name for b in self._blocks for name in b.labels]

    def bounds(self, values: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """``(lbg, ubg)`` with the named bounds taken from ``values`` (every name must be there)."""

        def fill(b: Bound, rows: int) -> np.ndarray:
            if isinstance(b, str):
                value = -float(values[b[1:]]) if b.startswith("-") else float(values[b])
            else:
                value = float(b)
            return np.full(rows, value)

        lo = [fill(b.lower, b.rows) for b in self._blocks]
        hi = [fill(b.upper, b.rows) for b in self._blocks]
        return np.concatenate(lo), np.concatenate(hi)


@dataclass
class Transcription:
    """The NLP of one structure: decision ``w``, parameters ``P``, objective, constraints, parts."""

    w: ca.MX
    P: ca.MX
    J: ca.MX
    constraints: Constraints
    parts: tuple[ca.MX, ca.MX, ca.MX]  # head speed, effort, torque change
    x_names: list[str]


def _replace_entries(p: ca.MX, values: dict[int, Any]) -> ca.MX:
    return ca.vertcat(*(values.get(i, p[i]) for i in range(p.shape[0])))


def _rate_rows(u: ca.MX, h: ca.MX, rate: ca.MX, start0: bool, linear: bool):
    """Rows ``du - rate h`` (<= 0) and ``du + rate h`` (>= 0) for each step of the torque."""
    du = u[1:] - u[:-1]
    if linear:
        hk = h
    else:  # jumps between intervals, and from zero into the first when it starts at zero
        hk = h[:-1]
        if start0:
            du, hk = ca.vertcat(u[0], du), ca.vertcat(h[0], hk)
    return du - rate * hk, du + rate * hk


def transcribe(s: Structure, pieces: Pieces) -> Transcription:
    """The NLP expressions of structure ``s``, with the graph pieces ``pieces`` mapped over its nodes."""
    inf = np.inf
    lay, ml = DecisionLayout(s), s.layout
    if pieces.variant.layout != ml:
        got = pieces.variant.layout.describe()
        raise ValueError(f"pieces for {got} given to a structure of {ml.describe()}")
    w = ca.MX.sym("w", lay.size)
    P = ca.MX.sym("P", n_parameters(ml))
    T1, T2 = w[0], w[1]
    p_model = P[: ml.n_params]
    i_ei = ml.param_index("EI")
    if s.design_ei:
        p_model = _replace_entries(p_model, {i_ei: w[2]})
    # the contact is handled by phases
    p_dyn = _replace_entries(p_model, {ml.param_index("k_s"): 0, ml.param_index("c_s"): 0})
    X = ca.reshape(w[lay.i_x : lay.i_u1], ml.nx, s.n + 1)
    u1 = w[lay.i_u1 : lay.i_u2]
    u2 = w[lay.i_u2 : lay.size] if s.wrist else ca.MX.zeros(s.n_u)
    U = ca.horzcat(u1, u2).T  # 2 x n_u
    Ua = U[:, : s.n]
    Ub = U[:, 1:] if s.piecewise_linear else Ua
    h1, h2 = T1 / s.n1, T2 / s.n2
    h = ca.vertcat(ca.repmat(h1, s.n1, 1), ca.repmat(h2, s.n2, 1))
    c = Constraints()

    # shooting gaps; beta and beta_dot are fixed in phase 1, so their rows are dropped there
    lock = pieces.interval_locked.map(s.n1)
    free = pieces.interval_free.map(s.n2)
    # the derived parameters once here, not in every stage of every interval
    dyn = dynamics_args(pieces.variant, p_dyn, w[2] if s.design_ei else None)
    X1 = lock(X[:, : s.n1], Ua[:, : s.n1], Ub[:, : s.n1], *dyn, h1)
    X2 = free(X[:, s.n1 : s.n], Ua[:, s.n1 :], Ub[:, s.n1 :], *dyn, h2)
    kept = [i for i in range(ml.nx) if i not in ml.locked]

    def gap(k: int, i: int) -> str:
        return f"shooting gap {ml.state_names[i]}, interval {k}"

    c.add(X[kept, 1 : s.n1 + 1] - X1[kept, :], 0.0, 0.0, [gap(k, i) for k in range(s.n1) for i in kept])
    c.add(X[:, s.n1 + 1 :] - X2, 0.0, 0.0, [gap(k, i) for k in range(s.n1, s.n) for i in range(ml.nx)])

    # the stopper pushes (lambda <= 0) while locked and lets go (lambda = 0) at the release
    u_left = Ub[:, : s.n1] if s.piecewise_linear else Ua[:, : s.n1]  # input arriving at node k+1
    lam = pieces.locked.map(s.n1)(X[:, 1 : s.n1 + 1], u_left, *dyn)[1]
    pushing = [f"stopper torque <= 0 (wrist locked), node {k}" for k in range(1, s.n1)]
    c.add(lam[: s.n1 - 1].T, -inf, 0.0, pushing)
    c.add(lam[s.n1 - 1], 0.0, 0.0, "release: stopper torque = 0 at the switch")

    phi, v2, y_tip = pieces.head.map(s.n + 1)(X, p_model)
    speed = ca.sqrt(v2[s.n])
    c.add(phi[1 : s.n].T, -inf, "ball_angle", [f"head before the ball, node {k}" for k in range(1, s.n)])
    c.add(y_tip[1:].T, "-max_tip_deflection", "max_tip_deflection",
          [f"tip deflection bound, node {k}" for k in range(1, s.n + 1)])
    c.add(phi[s.n], "ball_angle", "ball_angle", "terminal head angle")
    c.add(speed, "required_head_speed", inf, "required head speed")
    c.add(T1 + T2, "t_min", "t_max", "horizon (impact time)")
    if pieces.margin is not None:  # the stiffened shaft holds only where its mass margin does
        margin = pieces.margin.map(s.n)(X[:, 1:], p_model)
        what = f"mass-matrix margin >= {MASS_MARGIN_MIN} (stiffened shaft)"
        labels = [f"{what}, node {k}" for k in range(1, s.n + 1)]
        c.add(margin.T, MASS_MARGIN_MIN, inf, labels)
    # RK4 is stable only for omega h < 2.83: without this bound the optimiser exploits a blow-up.
    # Each phase's highest frequency scales with sqrt(EI) (K = EI k, the masses do not depend on
    # it), so a co-design's EI decision moves it exactly
    root_ei = ca.sqrt(p_model[i_ei])
    for phase, hk in (("locked", h1), ("free", h2)):
        omega = root_ei * _extra(P, ml, f"omega_{phase}")
        c.add(hk / s.substeps * omega, 0.0, "max_omega_h", f"RK4 step (omega_max h), {phase} phase")
    rates = (_extra(P, ml, "rate1"), _extra(P, ml, "rate2"))
    for j, (u, start0, rate) in enumerate(((u1, s.start0[0], rates[0]), (u2, s.start0[1], rates[1]))):
        if j == 1 and not s.wrist:
            continue
        who = "torque rate" if j == 0 else "wrist torque rate"
        lo, hi = _rate_rows(u, h, rate, start0, s.piecewise_linear)
        offset = s.n - s.n_rate_rows(start0)
        labels = [f"{who}, interval {k + offset}" for k in range(lo.numel())]
        c.add(lo, -inf, 0.0, labels)
        c.add(hi, 0.0, inf, labels)

    effort, change = _effort(U, h, s.piecewise_linear), _change(U, h, s.piecewise_linear)
    w_v, w_e, w_c = (_extra(P, ml, n) for n in ("w_speed", "w_effort", "w_change"))
    J = -w_v * speed + w_e * effort + w_c * change
    if s.terms is not None:  # composed in Python: its terms on the same quantities, its rows in c
        quantities = {"X": X, "tau1": u1, "tau2": u2, "release_time": T1, "impact_time": T1 + T2,
                      "head_speed": speed}  # fmt: skip
        J = J + s.terms.apply(quantities, c)
    return Transcription(w, P, J, c, (speed, effort, change), lay.names())


def bound_values(problem: OcpProblem, v_req: float | None) -> dict[str, float]:
    """The problem values the constraint bounds name (:data:`BOUND_VALUES`)."""
    return {
        "ball_angle": problem.subject.swing.ball_angle,
        "max_tip_deflection": problem.max_tip_deflection,
        "required_head_speed": 0.0 if v_req is None else v_req,
        "t_min": problem.t_min,
        "t_max": problem.t_max,
        "max_omega_h": problem.max_omega_h,
    }


def _effort(U: ca.MX, h: ca.MX, linear: bool) -> ca.MX:
    """int (tau1^2 + tau2^2) dt, exact for the parameterisation."""
    if linear:
        a, b = U[:, :-1], U[:, 1:]
        return ca.sum2(ca.sum1(a * a + a * b + b * b) / 3 * h.T)
    return ca.sum2(ca.sum1(U * U) * h.T)


def _change(U: ca.MX, h: ca.MX, linear: bool) -> ca.MX:
    """int (dtau1/dt)^2 + (dtau2/dt)^2 dt for piecewise linear torques (0 otherwise)."""
    if not linear:
        return ca.MX(0)
    d = U[:, 1:] - U[:, :-1]
    return ca.sum2(ca.sum1(d * d) / h.T)


