"""Optimal shoulder (and wrist) torques by multiple shooting with IPOPT, verified by re-simulation.

Public entry points (stable; the population sweeps call them):

- :func:`load_problem` reads an OCP problem file (``problems/ocp/*.toml``) into an
  :class:`OcpProblem`; ``problem.with_subject(subject)``, ``problem.with_torque_limits(...)`` and
  ``problem.with_ei(EI)``, ``problem.with_grid(...)`` give variants without touching the file.
- :func:`solve` transcribes, solves and verifies a problem and returns an :class:`OcpResult`
  (``.status``, ``.success``, ``.objective``, ``.head_speed``, ``.impact_time``,
  ``.resim_head_speed``, ``.summary()``, ``.save(dir)``). A failed or unverified solve raises
  :class:`OcpError` (an :class:`~golfswing_ocp.errors.InputError`) naming IPOPT's status, the
  most violated constraints and a hint.
- :func:`load_warm_start` reads a saved result for a primal-dual warm start.

Problem files
-------------
Tables (every assumption a key with its source in a comment; unknown keys are errors):
``subject``; ``[horizon]`` t_min_s, t_max_s (free final time); ``[grid]`` intervals, substeps,
max_omega_h, optional max_rk4_steps (bound on intervals x substeps, default :data:`MAX_RK4_STEPS`);
``[torque]`` parameterisation (piecewise_constant / piecewise_linear), max_n_m,
max_rate_n_m_s, start_at_zero; optional ``[wrist_torque]`` (a second input, same keys);
``[limits]`` max_tip_deflection_m; ``[stopper]`` handling (two_phase), beta_min_deg;
``[initial_state]`` theta0_deg, beta0_deg; ``[terminal]`` condition (impact), ball_angle_deg;
``[objective]`` type (max_head_speed, min_effort, min_torque_change, weighted with
head_speed_weight_s_m, effort_weight, torque_change_weight), required_head_speed_m_s (m/s or
"paper_swing"); optional ``[design]`` ei_min_n_m2, ei_max_n_m2, sweep_ei_n_m2, compare_subjects;
optional ``[solver]`` hessian (exact by default), max_iter, tol, print_level;
``[verification]`` dt_s, head_speed_tolerance.

The stopper: a two-phase problem with a free switch time
---------------------------------------------------------
The swing starts on the stopper (SPEC 3). Phase 1 holds the wrist locked (``beta = beta_s``,
``beta' = 0``); the stopper's constraint torque ``lambda`` is solved from the model's own forward
dynamics (``f`` is affine in the wrist torque, so ``lambda`` makes ``beta'' = 0`` exactly) and
must stay ``<= 0`` (the stopper can only push). Phase 1 ends at the release, a free time where
``lambda = 0``; phase 2 is the free wrist (``beta <= beta_s``) integrated with ``model.step``, up
to impact. Both phases are smooth and exact: there is no residual contact torque at all (the
smoothed law leaves one), and the stiff contact mode (``sqrt(k_s / I_club)`` ~ 490 rad/s) is
gone, so RK4 steps of a few milliseconds stay accurate. The smoothed law at widths that keep the
residual below 1 % of the peak stopper torque (~0.04 N m here) needs sub-millisecond steps:
with 2 ms steps it misses H1's paper head speed by 9 %. The price is a fixed mode sequence
(locked, then free, one release); the hard-law re-simulation checks it for every solution.

Transcription
-------------
Free final time by time scaling: each phase has its own duration (T1, T2) and a fixed number of
intervals (split in proportion to the initial guess's release), each interval ``substeps`` RK4
steps, mapped with ``casadi.Function.map``. The impact is the terminal constraint "head's
unwrapped polar angle = ball angle", written smoothly as ``theta + atan2`` of the head position
in arm axes (continuous while the head stays in front of the wrist's normal, which
``beta >= beta_min > -180 deg`` guarantees for these clubs); every earlier node is kept before
the ball. All numbers that change between solves (model parameters, bounds, rate limits,
objective weights) are NLP parameters or bounds, so one built solver serves many subjects.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import InputError
from .model import (
    NX,
    PARAM_NAMES,
    STATE_NAMES,
    build_model,
    paper_model,
    parameter_vector,
    rk4,
    set_parameters,
)
from .params import Subject, TableReader, load_subject, read_toml
from .simulate import NoImpactError, SwingResult, initial_state, simulate
from .stepsize import unstable

__all__ = [
    "InputBounds",
    "Objective",
    "OcpError",
    "OcpProblem",
    "OcpResult",
    "OcpVerificationError",
    "SolverOptions",
    "WarmStart",
    "FlexStudy",
    "codesign_ei",
    "ei_sweep",
    "flex_study",
    "load_problem",
    "load_warm_start",
    "solve",
    "torque_costs",
]

PARAMETERISATIONS = ("piecewise_constant", "piecewise_linear")
OBJECTIVES = ("max_head_speed", "min_effort", "min_torque_change", "weighted")
# the module docstring says why two phases and not the smoothed contact law
STOPPER_HANDLINGS = ("two_phase",)
TERMINAL_CONDITIONS = ("impact",)
_I_EI, _I_KS, _I_CS = (PARAM_NAMES.index(n) for n in ("EI", "k_s", "c_s"))
_NP = len(PARAM_NAMES)
_LOCKED_STATES = (1, 5)  # beta, beta_dot: fixed on the stopper in phase 1
#: Default bound on intervals x substeps, the RK4 steps of a transcription (``grid.max_rk4_steps``
#: raises it). The shipped problems use 100-160. Measured on H1's maximum head speed (2 shared
#: cores): 500 intervals of 2 steps took 48 s and 230 MB, 50 intervals of 40 steps 111 s and
#: 870 MB, and 1e6 intervals reached 3.5 GB before IPOPT started. 2000 is 12 times the shipped
#: grids, a couple of minutes and under a gigabyte.
MAX_RK4_STEPS = 2000


# ============================================================================================
# Errors
# ============================================================================================
class OcpError(InputError):
    """An OCP that IPOPT could not solve (or whose answer failed verification).

    ``result`` holds the failed :class:`OcpResult` for diagnosis; never plot it as a result.
    """

    def __init__(self, message: str, result: OcpResult | None = None):
        super().__init__(message)
        self.result = result


class OcpVerificationError(OcpError):
    """IPOPT converged but the hard-law re-simulation disagrees with the OCP's prediction."""


# ============================================================================================
# Problem data
# ============================================================================================
@dataclass(frozen=True)
class InputBounds:
    """One torque input: ``|tau| <= max_torque``, ``|dtau/dt| <= max_rate``, optional zero start."""

    max_torque: float
    max_rate: float
    start_at_zero: bool


@dataclass(frozen=True)
class Objective:
    """``J = -w_speed v + w_effort int tau^2 dt + w_change int (dtau/dt)^2 dt``, ``v >= v_req``.

    ``required_head_speed`` is a number (m/s), ``'paper_swing'`` (the head speed of the
    subject's own trapezoid swing, resolved at solve time) or None.
    """

    kind: str
    w_speed: float
    w_effort: float
    w_change: float
    required_head_speed: float | str | None


@dataclass(frozen=True)
class SolverOptions:
    """IPOPT settings: Hessian (``'exact'`` or ``'limited-memory'``), iteration cap, tolerance."""

    hessian: str = "exact"
    max_iter: int = 500
    tol: float = 1e-8
    print_level: int = 0


@dataclass(frozen=True)
class OcpProblem:
    """An optimal control problem on one subject (see ``problems/ocp/*.toml``)."""

    name: str
    subject: Subject
    t_min: float
    t_max: float
    intervals: int
    substeps: int
    parameterisation: str
    torque: InputBounds
    wrist_torque: InputBounds | None
    objective: Objective
    ei_bounds: tuple[float, float] | None
    max_tip_deflection: float
    solver: SolverOptions
    verify_dt: float
    verify_tolerance: float
    max_omega_h: float
    sweep_ei: tuple[float, ...]
    compare_subjects: tuple[str, ...]
    stopper_handling: str
    theta0: float
    beta0: float
    beta_min: float
    ball_angle: float
    source: Path | None = None
    max_rk4_steps: int = MAX_RK4_STEPS

    def with_subject(self, subject: Subject) -> OcpProblem:
        """The same problem for another robot or golfer (the problem's start, range and ball kept)."""
        return replace(self, subject=_posed(subject, self.theta0, self.beta0, self.beta_min, self.ball_angle))

    def with_torque_limits(
        self, max_torque: float | None = None, max_rate: float | None = None
    ) -> OcpProblem:
        """The same problem with other shoulder-torque bounds (None keeps a bound)."""
        t = self.torque
        return replace(
            self,
            torque=replace(
                t,
                max_torque=t.max_torque if max_torque is None else float(max_torque),
                max_rate=t.max_rate if max_rate is None else float(max_rate),
            ),
        )

    def with_grid(self, intervals: int | None = None, substeps: int | None = None) -> OcpProblem:
        """The same problem on another shooting grid (None keeps a value)."""
        return replace(
            self,
            intervals=self.intervals if intervals is None else int(intervals),
            substeps=self.substeps if substeps is None else int(substeps),
        )

    def with_ei(self, EI: float) -> OcpProblem:
        """The same problem with the shaft stiffness fixed at ``EI`` (N m^2), not a design variable."""
        club = replace(self.subject.club, EI=float(EI))
        return replace(self, subject=replace(self.subject, club=club), ei_bounds=None)


# --------------------------------------------------------------------------------------------
# The problem-file reader
# --------------------------------------------------------------------------------------------
class _OcpReader(TableReader):
    """The strict TOML reader of params.py, plus positive lists and speed requirements."""

    def positive_list(self, key: str) -> tuple[float, ...]:
        v = self._get(key)
        if not isinstance(v, list) or len(v) < 2:
            raise self.error(key, f"must be a list of at least 2 numbers, got {v!r}")
        for item in v:
            number = not isinstance(item, bool) and isinstance(item, int | float)
            if not number or not math.isfinite(item) or item <= 0:
                raise self.error(key, f"entries must be positive finite numbers, got {item!r}")
        if any(b <= a for a, b in zip(v, v[1:], strict=False)):
            raise self.error(key, "must be strictly increasing")
        return tuple(float(x) for x in v)

    def string_list(self, key: str) -> tuple[str, ...]:
        v = self._get(key)
        if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
            raise self.error(key, f"must be a non-empty list of names, got {v!r}")
        return tuple(v)

    def speed_requirement(self, key: str) -> float | str:
        v = self.data.get(key)
        if isinstance(v, str):
            return self.string(key, ("paper_swing",))
        return self.number(key, positive=True)


def _read_bounds(r: _OcpReader) -> InputBounds:
    b = InputBounds(
        max_torque=r.number("max_n_m", positive=True),
        max_rate=r.number("max_rate_n_m_s", positive=True),
        start_at_zero=r.boolean("start_at_zero"),
    )
    r.finish()
    return b


def _read_objective(r: _OcpReader, parameterisation: str) -> Objective:
    kind = r.string("type", OBJECTIVES)
    weights = {"max_head_speed": (1.0, 0.0, 0.0), "min_effort": (0.0, 1.0, 0.0),
               "min_torque_change": (0.0, 0.0, 1.0)}  # fmt: skip
    if kind == "weighted":
        w = (r.number("head_speed_weight_s_m", nonneg=True), r.number("effort_weight", nonneg=True),
             r.number("torque_change_weight", nonneg=True))  # fmt: skip
        if not any(w):
            raise r.error("head_speed_weight_s_m", "all weights are zero: nothing to optimise")
    else:
        w = weights[kind]
    need_speed = kind in ("min_effort", "min_torque_change")
    if need_speed and not r.has("required_head_speed_m_s"):
        raise r.error("required_head_speed_m_s", f"objective '{kind}' needs a required head speed")
    v_req = r.speed_requirement("required_head_speed_m_s") if r.has("required_head_speed_m_s") else None
    if w[2] > 0 and parameterisation != "piecewise_linear":
        raise r.error("type", "int (dtau/dt)^2 dt needs torque.parameterisation = 'piecewise_linear'")
    r.finish()
    return Objective(kind, w[0], w[1], w[2], v_req)


def _resolve_subject(top: _OcpReader, path: Path) -> Subject:
    ref = top.string("subject")
    target = path.parent / ref if ref.endswith(".toml") and not Path(ref).is_absolute() else ref
    if ref.endswith(".toml") and not Path(target).is_file():
        raise top.error("subject", f"subject file {target} does not exist")
    return load_subject(target)


def _posed(subject: Subject, theta0: float, beta0: float, beta_min: float, ball_angle: float) -> Subject:
    """The subject with the problem file's initial state, wrist range and ball angle.

    The two-phase stopper handling needs the swing to start on the stopper (SPEC 3: no preload).
    """
    if abs(beta0 - subject.wrist.beta_s) > 1e-12:
        raise InputError(
            f"{subject.name}: the OCP starts the wrist at beta0 = {math.degrees(beta0):g} deg, but the "
            f"stopper is at {math.degrees(subject.wrist.beta_s):g} deg; the two-phase stopper handling "
            "needs the swing to start on the stopper (initial_state.beta0_deg = stopper_angle_deg)"
        )
    if beta_min >= subject.wrist.beta_s:
        raise InputError(f"{subject.name}: stopper.beta_min_deg must be below the stopper angle")
    return replace(
        subject,
        wrist=replace(subject.wrist, beta_min=beta_min),
        swing=replace(subject.swing, theta0=theta0, beta0=beta0, ball_angle=ball_angle),
    )


def load_problem(path: str | Path) -> OcpProblem:
    """Read an OCP problem file; every defect raises :class:`ProblemFileError` (file, line, key)."""
    path = Path(path)
    text, data = read_toml(path)
    top = _OcpReader(path, text, data)
    top.expect_kind("an OCP problem")
    name = top.stem("name")  # the output files are <name>.csv and <name>.json
    top.string("description")
    subject = _resolve_subject(top, path)
    paper_model(subject, "optimal control")

    h = top.sub("horizon")
    t_min, t_max = h.number("t_min_s", positive=True), h.number("t_max_s", positive=True)
    if t_min >= t_max:
        raise h.error("t_max_s", f"must exceed t_min_s = {t_min}")
    h.finish()

    g = top.sub("grid")
    intervals, substeps = g.integer("intervals", minimum=4), g.integer("substeps", minimum=1)
    max_steps = g.integer("max_rk4_steps") if g.has("max_rk4_steps") else MAX_RK4_STEPS
    too_big = _grid_too_big(intervals, substeps, max_steps)
    if too_big is not None:
        raise g.error("intervals", too_big)
    max_omega_h = g.number("max_omega_h", positive=True)
    reason = unstable(max_omega_h)  # the simulator's rule (golfswing_ocp.stepsize)
    if reason is not None:
        raise g.error("max_omega_h", f"must stay below RK4's stability limit: {reason}")
    g.finish()

    t = top.sub("torque")
    parameterisation = t.string("parameterisation", PARAMETERISATIONS)
    torque = _read_bounds(t)
    wt = top.optional_sub("wrist_torque")
    wrist = _read_bounds(wt) if wt is not None else None
    objective = _read_objective(top.sub("objective"), parameterisation)

    d = top.optional_sub("design")
    ei_bounds, sweep_ei, compare = None, (), ()
    if d is not None:
        ei_bounds = (d.number("ei_min_n_m2", positive=True), d.number("ei_max_n_m2", positive=True))
        if ei_bounds[0] >= ei_bounds[1]:
            raise d.error("ei_max_n_m2", f"must exceed ei_min_n_m2 = {ei_bounds[0]}")
        sweep_ei = d.positive_list("sweep_ei_n_m2")
        if sweep_ei[0] < ei_bounds[0] or sweep_ei[-1] > ei_bounds[1]:
            raise d.error("sweep_ei_n_m2", f"must lie within [ei_min_n_m2, ei_max_n_m2] = {list(ei_bounds)}")
        compare = d.string_list("compare_subjects")
        d.finish()

    lim = top.sub("limits")
    max_tip = lim.number("max_tip_deflection_m", positive=True)
    lim.finish()

    st = top.sub("stopper")
    handling = st.string("handling", STOPPER_HANDLINGS)
    beta_min = math.radians(st.number("beta_min_deg"))
    if beta_min >= subject.wrist.beta_s:
        raise st.error("beta_min_deg", f"must be below the stopper angle "
                      f"{math.degrees(subject.wrist.beta_s):g} deg of {subject.name}")  # fmt: skip
    st.finish()

    ini = top.sub("initial_state")
    theta0 = math.radians(ini.number("theta0_deg"))
    beta0 = math.radians(ini.number("beta0_deg"))
    if abs(beta0 - subject.wrist.beta_s) > 1e-12:
        beta_s = math.degrees(subject.wrist.beta_s)
        raise ini.error("beta0_deg", f"must equal the stopper angle {beta_s:g} deg of {subject.name}: "
                       "the two-phase stopper handling starts on the stopper")  # fmt: skip
    ini.finish()

    term = top.sub("terminal")
    term.string("condition", TERMINAL_CONDITIONS)
    ball_angle = math.radians(term.number("ball_angle_deg"))
    if ball_angle <= theta0:
        raise term.error("ball_angle_deg", "must lie ahead of the start (above initial_state.theta0_deg)")
    term.finish()
    subject = _posed(subject, theta0, beta0, beta_min, ball_angle)

    s = top.optional_sub("solver")
    solver = SolverOptions()
    if s is not None:
        solver = SolverOptions(
            hessian=s.string("hessian", ("exact", "limited-memory")),
            max_iter=s.integer("max_iter", minimum=1),
            tol=s.number("tol", positive=True),
            print_level=s.integer("print_level", minimum=0),
        )
        s.finish()

    v = top.sub("verification")
    verify_dt = v.number("dt_s", positive=True)
    verify_tol = v.number("head_speed_tolerance", positive=True)
    v.finish()
    top.finish()
    return OcpProblem(
        name=name, subject=subject, t_min=t_min, t_max=t_max, intervals=intervals,
        substeps=substeps, parameterisation=parameterisation, torque=torque, wrist_torque=wrist,
        objective=objective, ei_bounds=ei_bounds, max_tip_deflection=max_tip, solver=solver,
        verify_dt=verify_dt, verify_tolerance=verify_tol, max_omega_h=max_omega_h,
        sweep_ei=sweep_ei, compare_subjects=compare, stopper_handling=handling, theta0=theta0,
        beta0=beta0, beta_min=beta_min, ball_angle=ball_angle,
        source=path, max_rk4_steps=max_steps,
    )  # fmt: skip


def _grid_too_big(intervals: int, substeps: int, max_steps: int) -> str | None:
    """Why a shooting grid is larger than any user means (see :data:`MAX_RK4_STEPS`), or None."""
    if intervals * substeps <= max_steps:
        return None
    return (
        f"intervals x substeps = {intervals:,} x {substeps:,} = {intervals * substeps:,} RK4 steps, "
        f"beyond the bound of {max_steps:,} (the shipped problems use 100-160; 1000 take ~50 s); "
        "lower grid.intervals or grid.substeps, or raise the bound with grid.max_rk4_steps"
    )


# ============================================================================================
# Building blocks from the model graph
# ============================================================================================
@lru_cache(maxsize=1)
def _locked_dynamics() -> ca.Function:
    """``(x, u, p) -> (xdot, lambda)`` with the wrist held on the stopper.

    ``f`` is affine in the wrist torque ``u[1]``, so the constraint torque that makes
    ``beta'' = 0`` is ``lambda = -beta''(u) / (d beta'' / d u[1])``; it is the stopper's torque.
    """
    f = build_model("hard").f
    x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", 2), ca.SX.sym("p", _NP)
    bdd = f(x, u, p)[5]
    lam = -bdd / ca.jacobian(bdd, u[1])
    xdot = f(x, u + ca.vertcat(0, lam), p)
    return ca.Function("locked_f", [x, u, p], [xdot, lam], ["x", "u", "p"], ["xdot", "lambda"],
                       {"cse": True})  # fmt: skip


def _input_stages(ua: ca.SX, ub: ca.SX, j: int, m: int) -> ca.SX:
    """Inputs at the RK4 stages of substep ``j`` of ``m``, linear in time from ua to ub."""
    return ca.horzcat(*(ua + s * (ub - ua) for s in (j / m, (j + 0.5) / m, (j + 1) / m)))


@lru_cache(maxsize=16)
def _interval_fn(phase: str, m: int) -> ca.Function:
    """One shooting interval, ``m`` RK4 substeps: ``(x, ua, ub, p, h) -> x_end``."""
    x0, ua, ub = ca.SX.sym("x", NX), ca.SX.sym("ua", 2), ca.SX.sym("ub", 2)
    p, h = ca.SX.sym("p", _NP), ca.SX.sym("h")
    hs, x = h / m, x0
    if phase == "free":
        dyn = build_model("hard").f
    else:
        locked = _locked_dynamics()

        def dyn(x, u, p):
            return locked(x, u, p)[0]

    for j in range(m):
        x = rk4(dyn, x, _input_stages(ua, ub, j, m), p, hs)
    return ca.Function(f"interval_{phase}_{m}", [x0, ua, ub, p, h], [x], {"cse": True})


@lru_cache(maxsize=1)
def _head_fn() -> ca.Function:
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
    return ca.Function("head_phi_speed2", [x, p], [phi, ca.sumsqr(v), y_tip], {"cse": True})


# ============================================================================================
# The transcription
# ============================================================================================
@dataclass(frozen=True)
class _Structure:
    """Everything that fixes the NLP's shape; a solver is built once per structure."""

    n1: int
    n2: int
    substeps: int
    piecewise_linear: bool
    wrist: bool
    start0: tuple[bool, bool]
    design_ei: bool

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
        return {"n1": self.n1, "n2": self.n2, "substeps": self.substeps,
                "piecewise_linear": self.piecewise_linear, "wrist": self.wrist,
                "start0": list(self.start0), "design_ei": self.design_ei}  # fmt: skip


@dataclass(frozen=True)
class _Layout:
    """Where each block sits in the decision vector ``w = [T1, T2, EI?, X, tau1, tau2?]``."""

    s: _Structure

    @property
    def i_x(self) -> int:
        return 3 if self.s.design_ei else 2

    @property
    def i_u1(self) -> int:
        return self.i_x + NX * (self.s.n + 1)

    @property
    def i_u2(self) -> int:
        return self.i_u1 + self.s.n_u

    @property
    def size(self) -> int:
        return self.i_u2 + (self.s.n_u if self.s.wrist else 0)

    def names(self) -> list[str]:
        out = ["release time T1", "free-phase duration T2"] + (["EI"] if self.s.design_ei else [])
        out += [f"{name}, node {k}" for k in range(self.s.n + 1) for name in STATE_NAMES]
        out += [f"shoulder torque, {self._u_label(k)}" for k in range(self.s.n_u)]
        if self.s.wrist:
            out += [f"wrist torque, {self._u_label(k)}" for k in range(self.s.n_u)]
        return out

    def _u_label(self, k: int) -> str:
        return f"node {k}" if self.s.piecewise_linear else f"interval {k}"


# NLP parameter vector: model parameters, then rate limits and objective weights
_P_RATE1, _P_RATE2, _P_WV, _P_WE, _P_WC = range(_NP, _NP + 5)
_NPAR = _NP + 5


@dataclass
class _Nlp:
    solver: ca.Function
    f_fn: ca.Function
    g_fn: ca.Function
    parts_fn: ca.Function
    g_names: list[str]
    x_names: list[str]
    setup_time: float


def _omega_max_squared(p: ca.MX) -> ca.MX:
    """Square of the shaft's highest modal frequency (clamped grip): max eigenvalue of Bqq^-1 EI k."""
    e = {n: p[PARAM_NAMES.index(n)] for n in ("EI", "k11", "k12", "k22", "Bq11", "Bq12", "Bq22")}
    det_b = e["Bq11"] * e["Bq22"] - e["Bq12"] ** 2
    # A = Bqq^-1 K for the symmetric 2x2 blocks, K = EI k
    a11 = (e["Bq22"] * e["k11"] - e["Bq12"] * e["k12"]) / det_b
    a22 = (e["Bq11"] * e["k22"] - e["Bq12"] * e["k12"]) / det_b
    a12 = (e["Bq22"] * e["k12"] - e["Bq12"] * e["k22"]) / det_b
    a21 = (e["Bq11"] * e["k12"] - e["Bq12"] * e["k11"]) / det_b
    tr, det = a11 + a22, a11 * a22 - a12 * a21
    return e["EI"] * (tr / 2 + ca.sqrt(tr**2 / 4 - det))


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


def _build_nlp(s: _Structure, opts: SolverOptions, warm: bool) -> _Nlp:
    t0 = time.perf_counter()
    lay = _Layout(s)
    w = ca.MX.sym("w", lay.size)
    P = ca.MX.sym("P", _NPAR)
    T1, T2 = w[0], w[1]
    p_model = P[:_NP]
    if s.design_ei:
        p_model = _replace_entries(p_model, {_I_EI: w[2]})
    p_dyn = _replace_entries(p_model, {_I_KS: 0, _I_CS: 0})  # the contact is handled by phases
    X = ca.reshape(w[lay.i_x : lay.i_u1], NX, s.n + 1)
    u1 = w[lay.i_u1 : lay.i_u2]
    u2 = w[lay.i_u2 : lay.size] if s.wrist else ca.MX.zeros(s.n_u)
    U = ca.horzcat(u1, u2).T  # 2 x n_u
    Ua = U[:, : s.n]
    Ub = U[:, 1:] if s.piecewise_linear else Ua
    h1, h2 = T1 / s.n1, T2 / s.n2
    h = ca.vertcat(ca.repmat(h1, s.n1, 1), ca.repmat(h2, s.n2, 1))

    g, names = [], []

    def add(expr: ca.MX, label) -> None:
        g.append(ca.vec(expr))
        names.extend(label if isinstance(label, list) else [label] * expr.numel())

    # shooting gaps; beta and beta_dot are fixed in phase 1, so their rows are dropped there
    lock = _interval_fn("locked", s.substeps).map(s.n1)
    free = _interval_fn("free", s.substeps).map(s.n2)
    X1 = lock(X[:, : s.n1], Ua[:, : s.n1], Ub[:, : s.n1], p_dyn, h1)
    X2 = free(X[:, s.n1 : s.n], Ua[:, s.n1 :], Ub[:, s.n1 :], p_dyn, h2)
    kept = [i for i in range(NX) if i not in _LOCKED_STATES]
    gap1 = X[kept, 1 : s.n1 + 1] - X1[kept, :]
    add(gap1, [f"shooting gap {STATE_NAMES[i]}, interval {k}" for k in range(s.n1) for i in kept])
    gap2 = X[:, s.n1 + 1 :] - X2
    add(gap2, [f"shooting gap {STATE_NAMES[i]}, interval {k}"
               for k in range(s.n1, s.n) for i in range(NX)])  # fmt: skip

    # the stopper pushes (lambda <= 0) while locked and lets go (lambda = 0) at the release
    u_left = Ub[:, : s.n1] if s.piecewise_linear else Ua[:, : s.n1]  # input arriving at node k+1
    lam = _locked_dynamics().map(s.n1)(X[:, 1 : s.n1 + 1], u_left, p_dyn)[1]
    add(lam[: s.n1 - 1].T, [f"stopper torque <= 0 (wrist locked), node {k}" for k in range(1, s.n1)])
    add(lam[s.n1 - 1], "release: stopper torque = 0 at the switch")

    phi, v2, y_tip = _head_fn().map(s.n + 1)(X, p_model)
    speed = ca.sqrt(v2[s.n])
    add(phi[1 : s.n].T, [f"head before the ball, node {k}" for k in range(1, s.n)])
    add(y_tip[1:].T, [f"tip deflection bound, node {k}" for k in range(1, s.n + 1)])
    add(phi[s.n], "terminal head angle")
    add(speed, "required head speed")
    add(T1 + T2, "horizon (impact time)")
    # RK4 is stable only for omega h < 2.83: without this bound the optimiser exploits a blow-up
    w2 = _omega_max_squared(p_model)
    add(h1 / s.substeps * ca.sqrt(w2), "RK4 step (omega_max h), locked phase")
    add(h2 / s.substeps * ca.sqrt(w2), "RK4 step (omega_max h), free phase")
    for j, (u, start0, rate) in enumerate(((u1, s.start0[0], P[_P_RATE1]), (u2, s.start0[1], P[_P_RATE2]))):
        if j == 1 and not s.wrist:
            continue
        who = "torque rate" if j == 0 else "wrist torque rate"
        lo, hi = _rate_rows(u, h, rate, start0, s.piecewise_linear)
        offset = s.n - s.n_rate_rows(start0)
        labels = [f"{who}, interval {k + offset}" for k in range(lo.numel())]
        add(lo, labels)
        add(hi, labels)

    effort, change = _effort(U, h, s.piecewise_linear), _change(U, h, s.piecewise_linear)
    J = -P[_P_WV] * speed + P[_P_WE] * effort + P[_P_WC] * change
    gg = ca.vertcat(*g)
    ipopt = {"print_level": opts.print_level, "sb": "yes", "max_iter": opts.max_iter,
             "tol": opts.tol, "hessian_approximation": opts.hessian,
             "mu_strategy": "adaptive"}  # fmt: skip
    if warm:
        ipopt |= {"warm_start_init_point": "yes", "mu_init": 1e-6,
                  "warm_start_bound_push": 1e-9, "warm_start_bound_frac": 1e-9,
                  "warm_start_slack_bound_push": 1e-9, "warm_start_slack_bound_frac": 1e-9,
                  "warm_start_mult_bound_push": 1e-9}  # fmt: skip
    solver = ca.nlpsol("golf_ocp", "ipopt", {"x": w, "p": P, "f": J, "g": gg},
                       {"ipopt": ipopt, "print_time": False, "record_time": True})  # fmt: skip
    f_fn = ca.Function("ocp_f", [w, P], [J])
    g_fn = ca.Function("ocp_g", [w, P], [gg])
    parts = ca.Function("ocp_parts", [w, P], [speed, effort, change])
    return _Nlp(solver, f_fn, g_fn, parts, names, lay.names(), time.perf_counter() - t0)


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


_nlp = lru_cache(maxsize=None)(_build_nlp)  # one IPOPT solver per structure, options and warm flag


# ============================================================================================
# Warm start and results
# ============================================================================================
@dataclass(frozen=True)
class WarmStart:
    """A previous solution: primal ``w``, bound multipliers ``lam_x``, constraint multipliers ``lam_g``."""

    structure: dict
    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    source: Path | None = None


@dataclass
class OcpResult:
    """A solved (or failed) OCP. Angles in radians, SI units; node arrays have one row per node."""

    problem: str
    subject: str
    status: str
    success: bool
    iterations: int
    solve_time: float
    setup_time: float
    objective: float
    objective_kind: str
    head_speed: float
    impact_time: float
    release_time: float
    effort: float
    torque_change: float
    EI: float
    t: np.ndarray
    x: np.ndarray
    tau1: np.ndarray
    tau2: np.ndarray | None
    parameterisation: str
    trapezoid_head_speed: float
    required_head_speed: float | None
    violations: list[tuple[str, float]]
    warm: WarmStart
    resim: SwingResult | None = None
    meta: dict = field(default_factory=dict)

    @property
    def resim_head_speed(self) -> float | None:
        return None if self.resim is None else self.resim.head_speed

    @property
    def resim_error(self) -> float | None:
        """Relative difference of the re-simulated head speed from the OCP's prediction."""
        return None if self.resim is None else abs(self.resim.head_speed / self.head_speed - 1)

    def torque_function(self, which: int = 1):
        """The optimal torque (1: shoulder, 2: wrist) as a vectorised function of time."""
        values = self.tau1 if which == 1 else self.tau2
        if values is None:
            return None
        return _torque_callable(self.t, values, self.parameterisation)

    def summary(self) -> dict:
        """JSON-ready numbers of the solution and of its verification."""
        r = self.resim
        return {
            "problem": self.problem,
            "subject": self.subject,
            "status": self.status,
            "success": self.success,
            "objective": self.objective,
            "objective_kind": self.objective_kind,
            "head_speed_m_s": self.head_speed,
            "impact_time_s": self.impact_time,
            "release_time_s": self.release_time,
            "resim_head_speed_m_s": None if r is None else r.head_speed,
            "resim_impact_time_s": None if r is None else r.impact_time,
            "resim_release_time_s": None if r is None else r.release_time,
            "resim_relative_error": self.resim_error,
            "trapezoid_head_speed_m_s": self.trapezoid_head_speed,
            "required_head_speed_m_s": self.required_head_speed,
            "effort_n2_m2_s": self.effort,
            "torque_change_n2_m2_per_s": self.torque_change,
            "peak_torque_n_m": float(np.max(np.abs(self.tau1))),
            "EI_n_m2": self.EI,
            "iterations": self.iterations,
            "solve_time_s": self.solve_time,
            "setup_time_s": self.setup_time,
            "intervals": [int(self.warm.structure["n1"]), int(self.warm.structure["n2"])],
            "most_violated": [{"constraint": n, "violation": v} for n, v in self.violations[:5]],
        }

    def save(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write ``<problem>.csv`` (node trajectories) and ``<problem>.json`` (summary + warm start)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        csv_path, json_path = out / f"{self.problem}.csv", out / f"{self.problem}.json"
        phi, v2, _ = (np.array(v).ravel() for v in _head_fn().map(self.t.size)(self.x.T, self.meta["p"]))
        speed = np.sqrt(v2)
        with csv_path.open("w", newline="", encoding="utf-8") as fh:
            wr = csv.writer(fh)
            wr.writerow(["t", *STATE_NAMES, "tau1", "tau2", "head_polar_angle", "head_speed"])
            for k in range(self.t.size):
                wr.writerow([repr(float(v)) for v in (self.t[k], *self.x[k], _node_value(self.tau1, k),
                             _node_value(self.tau2, k), phi[k], speed[k])])  # fmt: skip
        doc = self.summary() | {
            "format": "golfswing-ocp/1",
            "parameterisation": self.parameterisation,
            "warm_start": {
                "structure": self.warm.structure,
                "w": self.warm.w.tolist(),
                "lam_x": self.warm.lam_x.tolist(),
                "lam_g": self.warm.lam_g.tolist(),
            },
        }
        json_path.write_text(json.dumps(doc, indent=1), encoding="utf-8")
        return csv_path, json_path


def _node_value(values: np.ndarray | None, k: int) -> float:
    """Torque at node k (piecewise constant: the interval starting there; the last holds)."""
    if values is None:
        return 0.0
    return float(values[min(k, values.size - 1)])


def _torque_callable(t_nodes: np.ndarray, values: np.ndarray, parameterisation: str):
    if parameterisation == "piecewise_linear":
        return lambda t: np.interp(t, t_nodes, values)

    def pwc(t):
        k = np.clip(np.searchsorted(t_nodes, t, side="right") - 1, 0, values.size - 1)
        return values[k]

    return pwc


def load_warm_start(path: str | Path) -> WarmStart:
    """Read the warm-start block of a result JSON written by :meth:`OcpResult.save`."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read a saved OCP result: {exc}") from exc
    block = doc.get("warm_start") if isinstance(doc, dict) else None
    if not isinstance(block, dict) or not {"structure", "w", "lam_x", "lam_g"} <= block.keys():
        raise InputError(
            f"{path}: not a saved OCP result (no 'warm_start' block with structure, w, lam_x, lam_g)"
        )
    if not isinstance(block["structure"], dict):
        raise InputError(f"{path}: warm_start.structure must be an object, got {block['structure']!r}")
    arrays = {key: _finite_list(block[key], path, f"warm_start.{key}") for key in ("w", "lam_x", "lam_g")}
    return WarmStart(block["structure"], arrays["w"], arrays["lam_x"], arrays["lam_g"], path)


def _finite_list(values: Any, path: Path, key: str) -> np.ndarray:
    """A JSON list of finite numbers as an array; anything else names the file, key and entry."""
    if not isinstance(values, list):
        raise InputError(f"{path}: {key} must be a list of finite numbers, got {type(values).__name__}")
    out = np.empty(len(values))
    for i, v in enumerate(values):
        number = not isinstance(v, bool) and isinstance(v, int | float)
        out[i] = float(v) if number and abs(v) <= sys.float_info.max else math.nan  # ints beyond a double too
        if not math.isfinite(out[i]):
            raise InputError(f"{path}: {key}[{i}] must be a finite number, got {v!r}")
    return out


# ============================================================================================
# Solving
# ============================================================================================
def _required_speed(problem: OcpProblem, guess: SwingResult, p: np.ndarray) -> float | None:
    """The head-speed requirement in m/s; 'paper_swing' is the subject's own trapezoid swing."""
    v_req = problem.objective.required_head_speed
    if v_req != "paper_swing":
        return v_req
    if problem.subject.torque.peak <= problem.torque.max_torque:
        return guess.head_speed  # the guess is the paper swing itself
    return simulate(problem.subject, p=p, dt=problem.verify_dt).head_speed


def _guess_swing(problem: OcpProblem, p: np.ndarray) -> SwingResult:
    """The initial guess: the subject's trapezoid, its peak clipped to the torque bound."""
    s = problem.subject
    peak = min(s.torque.peak, problem.torque.max_torque)
    try:
        return simulate(s, torque=s.torque.scaled(peak), p=p, dt=problem.verify_dt)
    except NoImpactError as exc:
        raise OcpError(f"{problem.name}: the initial-guess trapezoid swing fails: {exc}") from exc


def _structure(problem: OcpProblem, guess: SwingResult, warm: WarmStart | None) -> _Structure:
    n = problem.intervals
    if warm is not None:
        n1 = int(warm.structure.get("n1", -1))
    else:
        release = guess.release_time if guess.release_time is not None else guess.impact_time / 2
        n1 = round(n * release / guess.impact_time)
    n1 = min(max(n1, 2), n - 2)
    s = _Structure(
        n1=n1, n2=n - n1, substeps=problem.substeps,
        piecewise_linear=problem.parameterisation == "piecewise_linear",
        wrist=problem.wrist_torque is not None,
        start0=(problem.torque.start_at_zero,
                problem.wrist_torque.start_at_zero if problem.wrist_torque else False),
        design_ei=problem.ei_bounds is not None,
    )  # fmt: skip
    if warm is not None and warm.structure != s.key():
        raise InputError(
            f"{warm.source}: the warm start does not fit this problem: saved structure "
            f"{warm.structure}, needed {s.key()} (same intervals, substeps, inputs and design)"
        )
    return s


def _initial_guess(s: _Structure, lay: _Layout, guess: SwingResult, problem: OcpProblem) -> np.ndarray:
    t_rel = guess.release_time if guess.release_time is not None else guess.impact_time / 2
    T1 = min(max(t_rel, 0.05 * guess.impact_time), 0.95 * guess.impact_time)
    T2 = guess.impact_time - T1
    t_nodes = _node_times(s, T1, T2)
    w = np.zeros(lay.size)
    w[0], w[1] = T1, T2
    if s.design_ei:
        w[2] = problem.subject.club.EI
    X = np.column_stack([np.interp(t_nodes, guess.t, guess.x[:, i]) for i in range(NX)])
    X[: s.n1 + 1, 1] = problem.subject.wrist.beta_s
    X[: s.n1 + 1, 5] = 0.0
    w[lay.i_x : lay.i_u1] = X.ravel()
    t_u = t_nodes if s.piecewise_linear else 0.5 * (t_nodes[:-1] + t_nodes[1:])
    peak = min(problem.subject.torque.peak, problem.torque.max_torque)
    w[lay.i_u1 : lay.i_u2] = problem.subject.torque.scaled(peak)(t_u)
    return w


def _node_times(s: _Structure, T1: float, T2: float) -> np.ndarray:
    return np.concatenate([T1 * np.arange(s.n1 + 1) / s.n1, T1 + T2 * np.arange(1, s.n2 + 1) / s.n2])


def _bounds(s: _Structure, lay: _Layout, problem: OcpProblem, v_req: float | None):
    """Variable bounds (lbx, ubx) and constraint bounds (lbg, ubg)."""
    sub = problem.subject
    inf = np.inf
    lbx, ubx = np.full(lay.size, -inf), np.full(lay.size, inf)
    lbx[:2], ubx[:2] = 0.0, problem.t_max
    if s.design_ei:
        lbx[2], ubx[2] = problem.ei_bounds
    X_lb = np.full((s.n + 1, NX), -inf)
    X_ub = np.full((s.n + 1, NX), inf)
    X_lb[:, 1] = sub.wrist.beta_min
    X_ub[:, 1] = sub.wrist.beta_s
    X_lb[: s.n1 + 1, 1] = X_ub[: s.n1 + 1, 1] = sub.wrist.beta_s
    X_lb[: s.n1 + 1, 5] = X_ub[: s.n1 + 1, 5] = 0.0
    X_lb[0] = X_ub[0] = initial_state(sub)
    lbx[lay.i_x : lay.i_u1], ubx[lay.i_x : lay.i_u1] = X_lb.ravel(), X_ub.ravel()
    for i0, b in ((lay.i_u1, problem.torque), (lay.i_u2, problem.wrist_torque)):
        if b is None:
            continue
        lbx[i0 : i0 + s.n_u], ubx[i0 : i0 + s.n_u] = -b.max_torque, b.max_torque
        if b.start_at_zero and s.piecewise_linear:
            lbx[i0] = ubx[i0] = 0.0
    ball = sub.swing.ball_angle
    n_gap = (NX - len(_LOCKED_STATES)) * s.n1 + NX * s.n2
    n_rate = s.n_rate_rows(s.start0[0])
    n_rate2 = s.n_rate_rows(s.start0[1]) if s.wrist else 0
    y_max = problem.max_tip_deflection
    lo = [
        np.zeros(n_gap),
        np.full(s.n1 - 1, -inf),
        [0.0],
        np.full(s.n - 1, -inf),
        np.full(s.n, -y_max),
        [ball],
        [v_req if v_req is not None else 0.0],
        [problem.t_min],
        [0.0, 0.0],
        np.full(n_rate, -inf),
        np.zeros(n_rate),
        np.full(n_rate2, -inf),
        np.zeros(n_rate2),
    ]
    hi = [np.zeros(n_gap), np.zeros(s.n1 - 1), [0.0], np.full(s.n - 1, ball), np.full(s.n, y_max),
          [ball], [inf],
          [problem.t_max], [problem.max_omega_h] * 2, np.zeros(n_rate), np.full(n_rate, inf),
          np.zeros(n_rate2),
          np.full(n_rate2, inf)]  # fmt: skip
    return lbx, ubx, np.concatenate(lo), np.concatenate(hi)


def _nlp_parameters(problem: OcpProblem, p: np.ndarray) -> np.ndarray:
    o = problem.objective
    rate2 = problem.wrist_torque.max_rate if problem.wrist_torque else 0.0
    return np.concatenate([p, [problem.torque.max_rate, rate2, o.w_speed, o.w_effort, o.w_change]])


def _violations(
    names: list[str], values: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> list[tuple[str, float]]:
    v = np.maximum(lb - values, 0) + np.maximum(values - ub, 0)
    order = np.argsort(-v)
    return [(names[i], float(v[i])) for i in order[:10] if v[i] > 0]


def solve(
    problem: OcpProblem,
    warm_start: WarmStart | None = None,
    *,
    verify: bool = True,
    raise_on_failure: bool = True,
) -> OcpResult:
    """Transcribe, solve with IPOPT and verify ``problem``.

    Parameters
    ----------
    problem : the OCP (see :func:`load_problem`).
    warm_start : a previous solution of a problem of the same structure (primal and dual).
    verify : re-simulate the optimal torque with the hard-law simulator (``problem.verify_dt``).
    raise_on_failure : raise :class:`OcpError` when IPOPT fails or the verification disagrees
        by more than ``problem.verify_tolerance``, or, before the main solve, when the required
        head speed exceeds the maximum-head-speed optimum; otherwise return the result with
        ``success = False``.

    Raises
    ------
    OcpError : IPOPT did not converge (status, most violated constraints, a hint).
    OcpVerificationError : the re-simulated head speed misses the OCP's by more than the tolerance.
    """
    too_big = _grid_too_big(problem.intervals, problem.substeps, problem.max_rk4_steps)
    if too_big is not None:  # a variant made in code (with_grid) is checked as a file is
        raise InputError(f"{problem.name}: {too_big}")
    p = parameter_vector(problem.subject)
    guess = _guess_swing(problem, p)
    v_req = _required_speed(problem, guess, p)
    s = _structure(problem, guess, warm_start)
    # a required speed above the fastest swing is an error in seconds, not after max_iter iterations
    fastest = _check_reachable(problem, v_req, guess) if raise_on_failure else None
    lay = _Layout(s)
    nlp = _nlp(s, problem.solver, warm_start is not None)
    lbx, ubx, lbg, ubg = _bounds(s, lay, problem, v_req)
    P = _nlp_parameters(problem, p)
    args: dict[str, Any] = {"p": P, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
    if warm_start is not None:
        if warm_start.w.size != lay.size or warm_start.lam_g.size != lbg.size:
            raise InputError(
                f"{warm_start.source}: warm-start vectors have the wrong length for this problem"
            )
        args |= {"x0": warm_start.w, "lam_x0": warm_start.lam_x, "lam_g0": warm_start.lam_g}
    else:
        args["x0"] = _initial_guess(s, lay, guess, problem)
    sol = nlp.solver(**args)
    stats = nlp.solver.stats()
    result = _assemble(problem, s, lay, nlp, sol, stats, P, p, lbx, ubx, lbg, ubg, guess, v_req)
    if not result.success:
        if raise_on_failure:
            raise OcpError(_failure_message(result, _speed_diagnosis(problem, v_req, fastest)), result)
        return result
    if verify:
        _verify(problem, result, raise_on_failure)
    return result


def _assemble(problem, s, lay, nlp, sol, stats, P, p, lbx, ubx, lbg, ubg, guess, v_req) -> OcpResult:
    w = np.array(sol["x"]).ravel()
    v, effort, change = (float(a) for a in nlp.parts_fn(w, P))
    g = np.array(nlp.g_fn(w, P)).ravel()
    viol = sorted(_violations(nlp.g_names, g, lbg, ubg) + _violations(nlp.x_names, w, lbx, ubx),
                  key=lambda nv: -nv[1])  # fmt: skip
    T1, T2 = float(w[0]), float(w[1])
    EI = float(w[2]) if s.design_ei else problem.subject.club.EI
    p_used = set_parameters(p, EI=EI)
    return OcpResult(
        problem=problem.name,
        subject=problem.subject.name,
        status=str(stats["return_status"]),
        success=bool(stats["success"]),
        iterations=int(stats["iter_count"]),
        solve_time=float(stats["t_wall_total"]),
        setup_time=nlp.setup_time,
        objective=float(sol["f"]),
        objective_kind=problem.objective.kind,
        head_speed=v,
        impact_time=T1 + T2,
        release_time=T1,
        effort=effort,
        torque_change=change,
        EI=EI,
        t=_node_times(s, T1, T2),
        x=w[lay.i_x : lay.i_u1].reshape(s.n + 1, NX),
        tau1=w[lay.i_u1 : lay.i_u2].copy(),
        tau2=w[lay.i_u2 : lay.size].copy() if s.wrist else None,
        parameterisation=problem.parameterisation,
        trapezoid_head_speed=guess.head_speed,
        required_head_speed=v_req,
        violations=viol,
        warm=WarmStart(s.key(), w, np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel()),
        meta={"p": p_used, "structure": s, "nlp_parameters": P, "bounds": (lbx, ubx, lbg, ubg)},
    )


_HINTS = {
    "required head speed": "no admissible torque reaches the required head speed: lower "
    "objective.required_head_speed_m_s or raise torque.max_n_m / max_rate_n_m_s",
    "terminal head angle": "the head cannot reach the ball within the horizon: raise "
    "horizon.t_max_s or the torque bounds",
    "horizon": "the impact time is pinned at a horizon bound: widen horizon.t_min_s / t_max_s",
    "release": "the stopper never lets go under these bounds: check the torque bounds and the horizon",
    "torque rate": "the torque-rate bound is too tight for the other constraints: raise max_rate_n_m_s",
}


def _fastest_swing(problem: OcpProblem) -> OcpResult:
    """The maximum-head-speed optimum of the same subject, bounds and grid (not verified).

    IPOPT rarely proves infeasibility cleanly; the maximum head speed under the same bounds (an
    unconstrained solve, ~25 iterations for H1) says directly whether a requirement can be met.
    """
    # at least the default iteration budget, whatever the problem's own solve has
    budget = max(problem.solver.max_iter, SolverOptions().max_iter)
    fastest = replace(
        problem,
        objective=Objective("max_head_speed", 1.0, 0.0, 0.0, None),
        solver=replace(problem.solver, max_iter=budget),
    )
    return solve(fastest, verify=False, raise_on_failure=False)


_SPEED_REMEDY = "lower objective.required_head_speed_m_s or raise torque.max_n_m / max_rate_n_m_s"


def _unreachable(v_req: float, best: OcpResult, how: str = "") -> str:
    return (
        f"the required head speed {v_req:.4g} m/s is unreachable: the fastest admissible swing "
        f"under these bounds{how} reaches {best.head_speed:.4g} m/s"
    )


def _check_reachable(problem: OcpProblem, v_req: float | None, guess: SwingResult) -> OcpResult | None:
    """Refuse, before the main solve, a required head speed above the problem's fastest swing.

    A requirement the trapezoid guess already meets needs no check. Otherwise the maximum-speed
    optimum is solved first (seconds): an infeasible requirement would take IPOPT its whole
    iteration budget (500 iterations, 80 s for H1) to fail. The optimum is a local one, from the
    same start as the main solve; a requirement below it goes on to the main solve.

    Returns the fastest swing when it was solved (for the diagnosis of a later failure).
    """
    if v_req is None or v_req <= guess.head_speed:
        return None
    best = _fastest_swing(problem)
    if best.success and best.head_speed < v_req:
        how = f" (the maximum-head-speed optimum, solved first in {best.iterations} IPOPT iterations)"
        raise OcpError(
            f"{problem.name} ({problem.subject.name}): {_unreachable(v_req, best, how)}. "
            f"Hint: {_SPEED_REMEDY}.",
            best,
        )
    return best


def _speed_diagnosis(problem: OcpProblem, v_req: float | None, best: OcpResult | None = None) -> str | None:
    """When a required head speed may be the culprit, compare it with the reachable maximum."""
    if v_req is None:
        return None
    best = _fastest_swing(problem) if best is None else best
    if best.success and best.head_speed < v_req:
        return f"{_unreachable(v_req, best)}; {_SPEED_REMEDY}"
    return None


def _failure_message(r: OcpResult, diagnosis: str | None = None) -> str:
    worst = r.violations[:5]
    listed = "; ".join(f"{n} (by {v:.3g})" for n, v in worst) or "none above zero"
    hint = diagnosis or next((h for key, h in _HINTS.items() for n, _ in worst if n.startswith(key)), None)
    if hint is None:
        hint = (
            "raise solver.max_iter, or start from a nearby solution with --warm-start"
            if "Maximum" in r.status
            else "check the bounds for a contradiction; try more intervals"
        )
    return (f"{r.problem} ({r.subject}): IPOPT returned {r.status} after {r.iterations} iterations; "
            f"most violated constraints: {listed}. Hint: {hint}.")  # fmt: skip


def _verify(problem: OcpProblem, result: OcpResult, raise_on_failure: bool) -> None:
    """Re-simulate with the hard contact law at ``verify_dt`` and compare head speeds."""
    t_max = max(problem.subject.swing.t_max, 1.5 * result.impact_time)
    try:
        result.resim = simulate(
            problem.with_ei(result.EI).subject,  # its club's modes are the optimised shaft's
            torque=result.torque_function(1),
            wrist_torque=result.torque_function(2),
            p=result.meta["p"],
            dt=problem.verify_dt,
            t_max=t_max,
        )
    except NoImpactError as exc:
        result.success = False
        result.status = "Verification_Failed"
        if raise_on_failure:
            raise OcpVerificationError(f"{problem.name}: the re-simulated swing misses the ball: {exc}",
                                       result) from exc  # fmt: skip
        return
    err = result.resim_error
    if err > problem.verify_tolerance:
        result.success = False
        result.status = "Verification_Failed"
        if raise_on_failure:
            raise OcpVerificationError(
                f"{problem.name}: the hard-law re-simulation (dt = {problem.verify_dt} s) gives "
                f"{result.resim.head_speed:.4f} m/s, the OCP predicted {result.head_speed:.4f} m/s "
                f"({100 * err:.2f} % > {100 * problem.verify_tolerance:.2f} %). Hint: raise "
                "grid.substeps or grid.intervals.",
                result,
            )


def ei_sweep(problem: OcpProblem, ei_values: np.ndarray) -> list[OcpResult]:
    """Solve ``problem`` with the shaft stiffness fixed at each ``EI`` (N m^2), warm-started in turn.

    Each solve is verified; the structure (intervals) is kept from the first solve so that the
    previous solution is a valid warm start.
    """
    out: list[OcpResult] = []
    warm = None
    for EI in np.asarray(ei_values, dtype=float):
        res = solve(problem.with_ei(float(EI)), warm_start=warm)
        out.append(res)
        warm = res.warm
    return out


def codesign_ei(problem: OcpProblem, ei_values: np.ndarray) -> tuple[OcpResult, list[OcpResult]]:
    """Club-flex co-design, robust to the local optima of the max-speed problem.

    Solves the sweep :func:`ei_sweep` at ``ei_values``, then the co-design problem (EI free
    within ``problem.ei_bounds``) twice: from the trapezoid guess and from the best point of the
    sweep. The better verified optimum is returned, so the answer is never worse than the sweep.
    Returns ``(co-optimised result, sweep results)``.
    """
    if problem.ei_bounds is None:
        raise InputError(f"{problem.name}: no [design] table, EI is not a design variable")
    sweep = ei_sweep(problem, ei_values)
    start = max(sweep, key=lambda r: r.head_speed)
    candidates = [
        solve(problem, raise_on_failure=False),
        solve(problem, warm_start=_with_free_ei(start.warm, start.EI), raise_on_failure=False),
    ]
    verified = [r for r in candidates if r.success]
    if not verified:
        raise OcpError(_failure_message(candidates[-1]), candidates[-1])
    return max(verified, key=lambda r: r.head_speed), sweep


def _with_free_ei(warm: WarmStart, EI: float) -> WarmStart:
    """A fixed-EI solution as the start of the co-design problem (EI inserted, its multiplier 0)."""
    structure = dict(warm.structure, design_ei=True)
    return WarmStart(
        structure, np.insert(warm.w, 2, EI), np.insert(warm.lam_x, 2, 0.0), warm.lam_g, warm.source
    )


@dataclass
class FlexStudy:
    """Maximum head speed against shaft stiffness EI, per subject, under the same torque bounds.

    ``sweeps[name]``: verified results at the fixed EIs of the sweep; ``optima[name]``: the
    verified co-optimum (torque and EI together, :func:`codesign_ei`).
    """

    problem: str
    sweeps: dict[str, list[OcpResult]]
    optima: dict[str, OcpResult]

    def rows(self) -> list[dict]:
        """One row per solve: subject, kind (``sweep`` / ``co-optimised``), EI and head speeds."""
        out = []
        for name, sweep in self.sweeps.items():
            for kind, r in [("sweep", r) for r in sweep] + [("co-optimised", self.optima[name])]:
                out.append({"subject": name, "kind": kind, "EI_n_m2": r.EI, "head_speed_m_s": r.head_speed,
                            "resim_head_speed_m_s": r.resim_head_speed, "impact_time_s": r.impact_time,
                            "iterations": r.iterations, "solve_time_s": r.solve_time})  # fmt: skip
        return out

    def summary(self) -> dict:
        """The co-optimised answer per subject, and every row."""
        return {
            "problem": self.problem,
            "co_optimised": {
                name: {
                    "EI_n_m2": r.EI,
                    "head_speed_m_s": r.head_speed,
                    "resim_head_speed_m_s": r.resim_head_speed,
                }
                for name, r in self.optima.items()
            },
            "rows": self.rows(),
        }

    def save(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write ``<problem>_flex_study.csv`` (one row per solve) and ``.json`` (summary)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        csv_path, json_path = out / f"{self.problem}_flex_study.csv", out / f"{self.problem}_flex_study.json"
        rows = self.rows()
        with csv_path.open("w", newline="", encoding="utf-8") as fh:
            wr = csv.DictWriter(fh, fieldnames=list(rows[0]))
            wr.writeheader()
            wr.writerows(rows)
        json_path.write_text(json.dumps(self.summary(), indent=1), encoding="utf-8")
        return csv_path, json_path


def flex_study(
    problem: OcpProblem,
    subjects: tuple[str, ...] | None = None,
    ei_values: np.ndarray | None = None,
) -> FlexStudy:
    """Which flex gives the highest head speed? Sweep EI and co-optimise, for each subject.

    Parameters
    ----------
    problem : a co-design problem (a ``[design]`` table); its torque bounds hold for every subject.
    subjects : robot or golfer names or files (default ``design.compare_subjects``).
    ei_values : the sweep grid in N m^2 (default ``design.sweep_ei_n_m2``).
    """
    if problem.ei_bounds is None:
        raise InputError(f"{problem.name}: no [design] table, EI is not a design variable")
    names = problem.compare_subjects if subjects is None else subjects
    grid = np.asarray(problem.sweep_ei if ei_values is None else ei_values, dtype=float)
    sweeps, optima = {}, {}
    for name in names:
        best, sweeps[name] = codesign_ei(problem.with_subject(load_subject(name)), grid)
        optima[name] = best
    return FlexStudy(problem.name, sweeps, optima)


def torque_costs(t: np.ndarray, tau: np.ndarray) -> tuple[float, float]:
    """``(int tau^2 dt, int (dtau/dt)^2 dt)`` of a sampled torque (trapezoid rule, finite differences).

    The objectives of ``min_effort`` and ``min_torque_change``, for comparing any torque (e.g. the
    paper's trapezoid sampled finely) with an optimum's ``effort`` and ``torque_change``.
    """
    t, tau = np.asarray(t, dtype=float), np.asarray(tau, dtype=float)
    dt = np.diff(t)
    effort = float(np.sum(0.5 * (tau[1:] ** 2 + tau[:-1] ** 2) * dt))
    change = float(np.sum(np.diff(tau) ** 2 / dt))
    return effort, change
