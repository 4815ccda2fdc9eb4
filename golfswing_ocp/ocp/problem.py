"""The OCP problem file: its schema (:class:`OcpProblem` and parts) and its strict reader.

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
optional ``[solver]`` hessian (exact by default), max_iter, tol, print_level, and optionally
IPOPT's mu_oracle, nlp_scaling_method, adaptive_mu_globalization and mumps_pivot_order (0, 2-7,
default 6, QAMD: see :class:`SolverOptions`) per problem;
``[verification]`` dt_s, head_speed_tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from ..params import Subject, TableReader, load_subject, open_problem
from ..shipped import find_toml
from ..simulate import phase_step_check
from ..stepsize import unstable

if TYPE_CHECKING:
    from .compose import Terms
    from .result import OcpResult

__all__ = [
    "MAX_RK4_STEPS",
    "InputBounds",
    "Objective",
    "OcpError",
    "OcpProblem",
    "OcpVerificationError",
    "SolverOptions",
    "load_problem",
]

PARAMETERISATIONS = ("piecewise_constant", "piecewise_linear")
OBJECTIVES = ("max_head_speed", "min_effort", "min_torque_change", "weighted")
# the module docstring says why two phases and not the smoothed contact law
STOPPER_HANDLINGS = ("two_phase",)
TERMINAL_CONDITIONS = ("impact",)
MU_ORACLES = ("quality-function", "probing", "loqo")  # IPOPT's mu_oracle values
SCALINGS = ("gradient-based", "none")  # IPOPT's nlp_scaling_method values (equilibration needs HSL)
GLOBALIZATIONS = ("obj-constr-filter", "kkt-error", "never-monotone-mode")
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
    subject's own trapezoid swing, resolved at solve time) or None. ``kind`` is one of
    :data:`OBJECTIVES`, or ``'composed'`` (all weights zero) for a problem whose objective is
    composed in Python (:class:`~.compose.TorqueProblem`).
    """

    kind: str
    w_speed: float
    w_effort: float
    w_change: float
    required_head_speed: float | str | None


@dataclass(frozen=True)
class SolverOptions:
    """IPOPT settings: Hessian (``'exact'`` or ``'limited-memory'``), iteration cap, tolerance, strategy."""

    hessian: str = "exact"
    max_iter: int = 500
    tol: float = 1e-8
    print_level: int = 0
    #: IPOPT's barrier-parameter oracle of cold solves (its default, quality-function, unless a
    #: problem file says); warm starts always use the default
    mu_oracle: str = "quality-function"
    #: MUMPS fill-reducing ordering; 6 (QAMD) measured 5-10 % faster than 5 (METIS) and IPOPT's
    #: automatic choice (7) on the shipped problems, at the same iterations and optima, once the
    #: function evaluations had become cheap (benchmarks/bench_ocp.py)
    mumps_pivot_order: int = 6
    #: IPOPT's nlp_scaling_method (gradient-based, its default, or none) and
    #: adaptive_mu_globalization (obj-constr-filter, its default, kkt-error or never-monotone-mode)
    nlp_scaling_method: str = "gradient-based"
    adaptive_mu_globalization: str = "obj-constr-filter"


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
    #: objective terms and constraints composed in Python (:class:`~.compose.TorqueProblem`), added
    #: to the file's; None for a problem file's own
    terms: Terms | None = None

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
    """Read an OCP problem file; every defect raises :class:`ProblemFileError` (file, line, key).

    ``path`` may be a shipped problem's name (``golfswing list problems``).

    Parameters
    ----------
    path : str or Path
        A shipped problem's name or the path of an OCP problem file; its subject is found
        relative to it.

    Returns
    -------
    OcpProblem
        The subject, horizon, shooting grid, torque bounds, objective, constraints and solver
        and verification options (:func:`~golfswing_ocp.ocp.solver.solve` solves it;
        :meth:`OcpProblem.with_grid` and the other ``with_*`` methods make variants).

    Raises
    ------
    ProblemFileError
        The file is missing or not an OCP problem, a key is missing, mistyped or out of range,
        the grid needs more RK4 steps than its bound, or the start or ball angles do not fit the
        subject (the message names the file, line and key).

    Examples
    --------
    >>> from golfswing_ocp import load_problem, solve
    >>> problem = load_problem("R_max_head_speed")
    >>> problem.subject.name, problem.intervals, problem.substeps
    ('R', 50, 2)
    >>> result = solve(problem.with_grid(20, 5))   # a coarse grid: about a second
    >>> result.success, result.resim_head_speed > result.trapezoid_head_speed
    (True, True)
    """
    top = open_problem(path, "an OCP problem", reader=_OcpReader, find=find_toml)  # by name from any folder
    path = top.path
    name = top.stem("name")  # the output files are <name>.csv and <name>.json
    top.string("description")
    subject = _resolve_subject(top, path)  # a club with [shaft.aero] brings its drag (blocks.py)

    h = top.sub("horizon")
    t_min, t_max = h.number("t_min_s", positive=True), h.number("t_max_s", positive=True)
    if t_min >= t_max:
        raise h.error("t_max_s", f"must exceed t_min_s = {t_min}")
    h.finish()

    g = top.sub("grid")
    intervals, substeps = g.integer("intervals", minimum=4), g.integer("substeps", minimum=1)
    max_steps = g.integer("max_rk4_steps") if g.has("max_rk4_steps") else MAX_RK4_STEPS
    too_big = grid_too_big(intervals, substeps, max_steps)
    if too_big is not None:
        raise g.error("intervals", too_big)
    max_omega_h = g.number("max_omega_h", positive=True)
    reason = unstable(max_omega_h)  # the simulator's rule (golfswing_ocp.stepsize)
    if reason is not None:
        raise g.error("max_omega_h", f"must stay below RK4's stability limit: {reason}")
    reason = phase_step_check(subject, max_omega_h)  # every mode of the dynamics, damping-dominated too
    if reason is not None:
        raise g.error("max_omega_h", reason)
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
            mu_oracle=_optional_string(s, "mu_oracle", MU_ORACLES),
            mumps_pivot_order=_pivot_order(s),
            nlp_scaling_method=_optional_string(s, "nlp_scaling_method", SCALINGS),
            adaptive_mu_globalization=_optional_string(s, "adaptive_mu_globalization", GLOBALIZATIONS),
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


def _optional_string(r: _OcpReader, key: str, choices: tuple[str, ...]) -> str:
    """An optional [solver] choice; absent, the :class:`SolverOptions` default (IPOPT's own)."""
    return r.string(key, choices) if r.has(key) else getattr(SolverOptions, key)


def _pivot_order(r: _OcpReader) -> int:
    """MUMPS's ICNTL(7): 0 AMD, 2 AMF, 3 SCOTCH, 4 PORD, 5 METIS, 6 QAMD, 7 automatic."""
    if not r.has("mumps_pivot_order"):
        return SolverOptions.mumps_pivot_order
    order = r.integer("mumps_pivot_order", minimum=0)
    if order > 7 or order == 1:
        raise r.error("mumps_pivot_order", f"must be one of 0, 2-7 (MUMPS ICNTL(7)), got {order}")
    return order


def grid_too_big(intervals: int, substeps: int, max_steps: int) -> str | None:
    """Why a shooting grid is larger than any user means (see :data:`MAX_RK4_STEPS`), or None."""
    if intervals * substeps <= max_steps:
        return None
    return (
        f"intervals x substeps = {intervals:,} x {substeps:,} = {intervals * substeps:,} RK4 steps, "
        f"beyond the bound of {max_steps:,} (the shipped problems use 100-160, and the solve time "
        "grows with them); "
        "lower grid.intervals or grid.substeps, or raise the bound with grid.max_rk4_steps"
    )

