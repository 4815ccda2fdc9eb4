"""Solving: build (and cache) the IPOPT solver of a structure, solve, diagnose failures, verify.

The stopper: a two-phase problem with a free switch time
---------------------------------------------------------
The swing starts on the stopper (SPEC 3). Phase 1 holds the wrist locked (``beta = beta_s``,
``beta' = 0``); the stopper's constraint torque ``lambda`` is solved from the model's own forward
dynamics (``f`` is affine in the wrist torque, so ``lambda`` makes ``beta'' = 0`` exactly) and
must stay ``<= 0`` (the stopper can only push). Phase 1 ends at the release, a free time where
``lambda = 0``; phase 2 is the free wrist (``beta <= beta_s``) integrated with the model's lean
RK4 step (:mod:`golfswing_ocp.leanstep`, via :mod:`.blocks`), up to impact. Both phases are
smooth and exact: there is no residual contact torque at all (the smoothed law leaves one), and
the stiff contact mode (``sqrt(k_s / I_club)`` ~ 490 rad/s) is gone, so RK4 steps of a few
milliseconds stay accurate. The smoothed law at widths that keep the
residual below 1 % of the peak stopper torque (~0.04 N m here) needs sub-millisecond steps:
with 2 ms steps it misses H1's paper head speed by 9 %. The price is a fixed mode sequence
(locked, then free, one release); the hard-law re-simulation checks it for every solution.
"""

from __future__ import annotations

import math
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from ..errors import InputError
from ..model import parameter_vector, set_parameters
from ..params import Subject
from ..simulate import ModelRangeWarning, NoImpactError, SwingResult, initial_state, simulate
from .blocks import Pieces, variant_of
from .compiled import pieces_for
from .frequency import unit_frequencies
from .problem import Objective, OcpError, OcpProblem, OcpVerificationError, SolverOptions, grid_too_big
from .result import LEGACY_STRUCTURE, OcpResult, WarmStart
from .transcription import Constraints, DecisionLayout, Structure, bound_values, transcribe

__all__ = ["MAX_STARTS", "WARM_START_MAX_ABS", "Prepared", "assemble", "build_nlp", "check_starts",
           "failure_message", "ipopt_options", "nlp_for", "prepare", "replay", "solve", "solve_starts",
           "verify_result"]  # fmt: skip


@dataclass
class Nlp:
    """An IPOPT solver of one structure, with the functions that evaluate its parts."""

    solver: ca.Function
    f_fn: ca.Function
    g_fn: ca.Function
    parts_fn: ca.Function
    constraints: Constraints
    x_names: list[str]
    setup_time: float
    compiled: bool

    @property
    def g_names(self) -> list[str]:
        return self.constraints.names


def ipopt_options(opts: SolverOptions, warm: bool) -> dict[str, Any]:
    """IPOPT's options for ``opts``, a cold start or (``warm``) a restart near the optimum."""
    ipopt = {"print_level": opts.print_level, "sb": "yes", "max_iter": opts.max_iter,
             "tol": opts.tol, "hessian_approximation": opts.hessian,
             "mu_strategy": "adaptive", "mu_oracle": opts.mu_oracle,
             "mumps_pivot_order": opts.mumps_pivot_order,
             "nlp_scaling_method": opts.nlp_scaling_method,
             "adaptive_mu_globalization": opts.adaptive_mu_globalization}  # fmt: skip
    if warm:  # a restart near the optimum: the default oracle (H1_delayed_release: 8 it, loqo 11)
        ipopt |= {"warm_start_init_point": "yes", "mu_init": 1e-6, "mu_oracle": "quality-function",
                  "warm_start_bound_push": 1e-9, "warm_start_bound_frac": 1e-9,
                  "warm_start_slack_bound_push": 1e-9, "warm_start_slack_bound_frac": 1e-9,
                  "warm_start_mult_bound_push": 1e-9}  # fmt: skip
    return ipopt


def build_nlp(s: Structure, opts: SolverOptions, warm: bool, pieces: Pieces,
              block_order: tuple[int, ...] | None = None) -> Nlp:  # fmt: skip
    """The IPOPT solver of structure ``s``.

    ``block_order`` permutes the constraint blocks (each keeps its bounds and labels); the
    problem is the same in any order, which the tests check.
    """
    t0 = time.perf_counter()
    tr = transcribe(s, pieces)
    c = tr.constraints if block_order is None else tr.constraints.reordered(block_order)
    g = c.g
    solver = ca.nlpsol("golf_ocp", "ipopt", {"x": tr.w, "p": tr.P, "f": tr.J, "g": g},
                       {"ipopt": ipopt_options(opts, warm), "print_time": False,
                        "record_time": True})  # fmt: skip
    f_fn = ca.Function("ocp_f", [tr.w, tr.P], [tr.J])
    g_fn = ca.Function("ocp_g", [tr.w, tr.P], [g])
    parts = ca.Function("ocp_parts", [tr.w, tr.P], list(tr.parts))
    return Nlp(solver, f_fn, g_fn, parts, c, tr.x_names, time.perf_counter() - t0, pieces.compiled)


#: built solvers kept per process: a population sweep meets a few structures (release nodes)
NLP_CACHE_SIZE = 8
_NLP_CACHE: OrderedDict[tuple, Nlp] = OrderedDict()


def nlp_for(s: Structure, opts: SolverOptions, warm: bool) -> Nlp:
    """The cached solver of (structure, solver options, warm flag, pieces); least recently used dropped."""
    pieces = pieces_for(s.substeps, s.variant)
    key = (s, opts, warm, pieces.compiled)
    nlp = _NLP_CACHE.pop(key, None)
    if nlp is None:
        nlp = build_nlp(s, opts, warm, pieces)
    _NLP_CACHE[key] = nlp
    while len(_NLP_CACHE) > NLP_CACHE_SIZE:
        _NLP_CACHE.popitem(last=False)
    return nlp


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
        # the guess only starts IPOPT: a trapezoid that bends a soft co-design shaft beyond the
        # linear beam's range says nothing of the optimum, whose re-simulation warns for itself
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ModelRangeWarning)
            return simulate(s, torque=s.torque.scaled(peak), p=p, dt=problem.verify_dt)
    except NoImpactError as exc:
        raise OcpError(f"{problem.name}: the initial-guess trapezoid swing fails: {exc}") from exc


def _structure(problem: OcpProblem, guess: SwingResult, warm: WarmStart | None) -> Structure:
    n = problem.intervals
    if warm is not None:
        n1 = int(warm.structure.get("n1", -1))
    else:
        release = guess.release_time if guess.release_time is not None else guess.impact_time / 2
        n1 = round(n * release / guess.impact_time)
    n1 = min(max(n1, 2), n - 2)
    s = Structure(
        n1=n1, n2=n - n1, substeps=problem.substeps,
        piecewise_linear=problem.parameterisation == "piecewise_linear",
        wrist=problem.wrist_torque is not None,
        start0=(problem.torque.start_at_zero,
                problem.wrist_torque.start_at_zero if problem.wrist_torque else False),
        design_ei=problem.ei_bounds is not None,
        variant=variant_of(guess.p, problem.ei_bounds is not None),
        terms=problem.terms,
    )  # fmt: skip
    if warm is not None and warm.layout() != s.layout:
        raise InputError(
            f"{warm.source}: the warm start was saved on {warm.layout().describe()}; this problem's "
            f"subject {problem.subject.name} has {s.layout.describe()}: a warm start of another "
            "layout cannot start it"
        )
    # a result saved before the layout was recorded is of the paper's (WarmStart.layout)
    saved = None if warm is None else LEGACY_STRUCTURE | warm.structure
    if warm is not None and saved != s.key():
        raise InputError(
            f"{warm.source}: the warm start does not fit this problem: saved structure "
            f"{warm.structure}, needed {s.key()} (same intervals, substeps, inputs and design)"
        )
    return s


def _initial_guess(s: Structure, lay: DecisionLayout, guess: SwingResult, problem: OcpProblem) -> np.ndarray:
    t_rel = guess.release_time if guess.release_time is not None else guess.impact_time / 2
    T1 = min(max(t_rel, 0.05 * guess.impact_time), 0.95 * guess.impact_time)
    T2 = guess.impact_time - T1
    t_nodes = _node_times(s, T1, T2)
    w = np.zeros(lay.size)
    w[0], w[1] = T1, T2
    if s.design_ei:
        w[2] = problem.subject.club.EI
    ml = s.layout
    X = np.column_stack([np.interp(t_nodes, guess.t, guess.x[:, i]) for i in range(ml.nx)])
    X[: s.n1 + 1, ml.beta] = problem.subject.wrist.beta_s
    X[: s.n1 + 1, ml.beta_dot] = 0.0
    w[lay.i_x : lay.i_u1] = X.ravel()
    t_u = t_nodes if s.piecewise_linear else 0.5 * (t_nodes[:-1] + t_nodes[1:])
    peak = min(problem.subject.torque.peak, problem.torque.max_torque)
    w[lay.i_u1 : lay.i_u2] = problem.subject.torque.scaled(peak)(t_u)
    return w


def _perturbed(
    w: np.ndarray, s: Structure, lay: DecisionLayout, problem: OcpProblem, start: int
) -> np.ndarray:
    """The guess with each torque node scaled by U(0.5, 1.2) (wrist: U(-0.5, 0.5) of its bound)
    and the phase durations by U(0.85, 1.15), seeded by ``start``; states are left as they are
    (multiple shooting closes the gaps)."""
    rng = np.random.default_rng(start)
    w = w.copy()
    w[:2] *= rng.uniform(0.85, 1.15, 2)
    b = problem.torque.max_torque
    w[lay.i_u1 : lay.i_u2] = np.clip(w[lay.i_u1 : lay.i_u2] * rng.uniform(0.5, 1.2, s.n_u), -b, b)
    if s.wrist:
        w[lay.i_u2 : lay.size] = rng.uniform(-0.5, 0.5, s.n_u) * problem.wrist_torque.max_torque
    for i0, bounds in ((lay.i_u1, problem.torque), (lay.i_u2, problem.wrist_torque)):
        if bounds is not None and bounds.start_at_zero and s.piecewise_linear:
            w[i0] = 0.0
    return w


#: Default bound on the starts of a multi-start (``max_starts`` raises it): each start is a cold
#: solve and its re-simulation, :data:`START_COST_S` each, so 100 starts take a few minutes.
MAX_STARTS = 100
#: The cost of one start on the shipped single-solve problems, measured (2 shared cores, compiled
#: pieces, solve and re-simulation): 0.6-0.8 s a perturbed start, up to 2.0 s a first one (with
#: the solver's build); the bound's message multiplies the upper figure.
START_COST_S = 2.0


def check_starts(name: str, starts: int, max_starts: int = MAX_STARTS) -> None:
    """Refuse a number of starts below 1 or above ``max_starts`` (saying what they would cost)."""
    if starts < 1:
        raise InputError(f"{name}: the number of starts must be >= 1, got {starts}")
    if starts > max_starts:
        hours = starts * START_COST_S / 3600
        raise InputError(
            f"{name}: {starts:,} starts is beyond the bound of {max_starts:,}: each start is a cold "
            f"solve and its re-simulation (up to ~{START_COST_S:g} s on the shipped problems), so they "
            f"would take up to ~{hours:,.3g} hours; lower the number of starts, or raise the bound "
            "(--max-starts N, or max_starts= in solve_starts)"
        )


def solve_starts(
    problem: OcpProblem, starts: int, *, max_starts: int = MAX_STARTS
) -> tuple[OcpResult, list[OcpResult]]:
    """Multi-start: solve from the trapezoid guess and ``starts - 1`` perturbed guesses.

    The first start is :func:`solve` as usual (it raises on failure, after the reachability
    check); the others return failed results. Returns ``(best verified result, all results)``,
    the best by objective. More than ``max_starts`` starts is an InputError that says what they
    would cost, before any work.
    """
    check_starts(problem.name, starts, max_starts)
    results = [solve(problem)]
    results += [solve(problem, raise_on_failure=False, start=k) for k in range(1, starts)]
    best = min((r for r in results if r.success), key=lambda r: r.objective)
    return best, results


def _node_times(s: Structure, T1: float, T2: float) -> np.ndarray:
    return np.concatenate([T1 * np.arange(s.n1 + 1) / s.n1, T1 + T2 * np.arange(1, s.n2 + 1) / s.n2])


def _variable_bounds(s: Structure, lay: DecisionLayout, problem: OcpProblem) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (lbx, ubx) of the decision vector (the constraint bounds travel with their rows)."""
    sub = problem.subject
    inf = np.inf
    lbx, ubx = np.full(lay.size, -inf), np.full(lay.size, inf)
    lbx[:2], ubx[:2] = 0.0, problem.t_max
    if s.design_ei:
        lbx[2], ubx[2] = problem.ei_bounds
    ml = s.layout
    X_lb = np.full((s.n + 1, ml.nx), -inf)
    X_ub = np.full((s.n + 1, ml.nx), inf)
    X_lb[:, ml.beta] = sub.wrist.beta_min
    X_ub[:, ml.beta] = sub.wrist.beta_s
    X_lb[: s.n1 + 1, ml.beta] = X_ub[: s.n1 + 1, ml.beta] = sub.wrist.beta_s
    X_lb[: s.n1 + 1, ml.beta_dot] = X_ub[: s.n1 + 1, ml.beta_dot] = 0.0
    X_lb[0] = X_ub[0] = initial_state(sub)
    lbx[lay.i_x : lay.i_u1], ubx[lay.i_x : lay.i_u1] = X_lb.ravel(), X_ub.ravel()
    for i0, b in ((lay.i_u1, problem.torque), (lay.i_u2, problem.wrist_torque)):
        if b is None:
            continue
        lbx[i0 : i0 + s.n_u], ubx[i0 : i0 + s.n_u] = -b.max_torque, b.max_torque
        if b.start_at_zero and s.piecewise_linear:
            lbx[i0] = ubx[i0] = 0.0
    return lbx, ubx


def _nlp_parameters(problem: OcpProblem, p: np.ndarray) -> np.ndarray:
    o = problem.objective
    rate2 = problem.wrist_torque.max_rate if problem.wrist_torque else 0.0
    w = problem.subject.wrist
    omegas = unit_frequencies(p, w.beta_s, w.beta_min)  # per sqrt(EI): the RK4 bound's frequencies
    return np.concatenate([p, [problem.torque.max_rate, rate2, o.w_speed, o.w_effort, o.w_change, *omegas]])


#: The largest magnitude a warm-start value may have: IPOPT's diverging_iterates_tol (its default,
#: 1e20) declares any iterate beyond it divergent, so a larger value cannot start a solve.
WARM_START_MAX_ABS = 1e20
#: Relative distance outside a variable bound that is still "at" it: IPOPT relaxes every bound by
#: 1e-8 relative (bound_relax_factor) and a saved optimum may sit there, a little beyond.
BOUND_RELAX_RTOL = 1e-6


def _check_warm(warm: WarmStart, nlp: Nlp, lbx: np.ndarray, ubx: np.ndarray, P: np.ndarray) -> None:
    """Refuse, before IPOPT sees it, a warm start whose lengths, magnitudes or constraint values
    cannot start this problem; the message names the file, the field and the entry.

    Values outside the variable bounds are allowed (a solution of a problem with other bounds is a
    fair start: IPOPT moves it inside); values that make the constraints non-finite are not.
    """
    src = warm.source if warm.source is not None else "the warm start"
    for key, values, n in (("w", warm.w, lbx.size), ("lam_x", warm.lam_x, lbx.size),
                           ("lam_g", warm.lam_g, len(nlp.g_names))):  # fmt: skip
        if values.size != n:
            raise InputError(f"{src}: warm_start.{key} has {values.size} entries, this problem needs {n}")
        big = np.flatnonzero(~(np.abs(values) <= WARM_START_MAX_ABS))
        if big.size:
            i = int(big[0])
            names = nlp.g_names if key == "lam_g" else nlp.x_names
            raise InputError(
                f"{src}: warm_start.{key}[{i}] ({names[i]}) = {values[i]:g} is beyond "
                f"{WARM_START_MAX_ABS:g}, where IPOPT declares iterates divergent; give a warm start "
                "saved by an earlier optimize run"
            )
    g = np.array(nlp.g_fn(warm.w, P)).ravel()
    f = float(nlp.f_fn(warm.w, P))
    bad = np.flatnonzero(~np.isfinite(g))
    if bad.size or not math.isfinite(f):
        what = f"constraint {nlp.g_names[int(bad[0])]}" if bad.size else "objective"
        # beyond the bounds by more than IPOPT's own relaxation of them (a saved optimum sits there)
        slack = BOUND_RELAX_RTOL * np.maximum(1.0, np.abs(np.clip(warm.w, lbx, ubx)))  # the nearest bound
        excess = np.maximum(lbx - warm.w, warm.w - ubx)
        out = np.flatnonzero(excess > slack)
        order = out[np.argsort(-excess[out])][:3]
        listed = "; ".join(f"warm_start.w[{i}] ({nlp.x_names[i]}) = {warm.w[i]:g} outside [{lbx[i]:g}, "
                           f"{ubx[i]:g}]" for i in order)  # fmt: skip
        raise InputError(
            f"{src}: warm_start.w gives a non-finite {what} at the start"
            + (f"; the values furthest outside their bounds: {listed}" if listed else "")
        )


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
    start: int = 0,
) -> OcpResult:
    """Transcribe, solve with IPOPT and verify ``problem``.

    A club with ``kinematics = "fourth_order"`` is solved first on its second-order shaft, and
    that optimum refined on the fourth-order one (``result.meta["second_order_start"]``).

    Parameters
    ----------
    problem : OcpProblem
        The OCP (see :func:`load_problem`).
    warm_start : WarmStart, optional
        A previous solution of a problem of the same structure (primal and dual).
    verify : bool
        Re-simulate the optimal torque with the hard-law simulator (``problem.verify_dt``).
    raise_on_failure : bool
        Raise :class:`OcpError` when IPOPT fails or the verification disagrees by more than
        ``problem.verify_tolerance``, or, before the main solve, when the required head speed
        exceeds the maximum-head-speed optimum; otherwise return the result with
        ``success = False``.
    start : int
        0 starts from the trapezoid guess; ``k > 0`` from that guess with its torques and phase
        durations perturbed (seeded by ``k``), for a multi-start check (:func:`solve_starts`).

    Returns
    -------
    OcpResult
        The optimum, its re-simulation and IPOPT's statistics.

    Raises
    ------
    OcpError
        IPOPT did not converge (status, most violated constraints, a hint).
    OcpVerificationError
        The re-simulated head speed misses the OCP's by more than the tolerance.
    InputError
        A perturbed start with a warm start, or a grid beyond the step bound.

    Examples
    --------
    >>> from golfswing_ocp.ocp import load_problem, solve
    >>> result = solve(load_problem("R_max_head_speed"))
    >>> result.resim_head_speed > result.trapezoid_head_speed  # beats the paper's feasible swing
    True
    """
    if start and warm_start is not None:
        raise InputError(f"{problem.name}: a perturbed start and a warm start exclude each other")
    coarse = None
    if warm_start is None and problem.subject.club.kinematics == "fourth_order":
        coarse = _second_order_optimum(problem, start)
        if coarse is not None:
            warm_start, start = _as_fourth_order(coarse.warm), 0
    too_big = grid_too_big(problem.intervals, problem.substeps, problem.max_rk4_steps)
    if too_big is not None:  # a variant made in code (with_grid) is checked as a file is
        raise InputError(f"{problem.name}: {too_big}")
    prep = prepare(problem, warm_start)
    p, guess, v_req, s, lay, lbx, ubx, P = (prep.p, prep.guess, prep.v_req, prep.s, prep.lay, prep.lbx,
                                            prep.ubx, prep.P)  # fmt: skip
    # a required speed above the fastest swing is an error in seconds, not after max_iter iterations
    fastest = _check_reachable(problem, v_req, guess) if raise_on_failure else None
    nlp = nlp_for(s, problem.solver, warm_start is not None)
    lbg, ubg = prep.constraint_bounds(nlp.constraints)
    args: dict[str, Any] = {"p": P, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
    if warm_start is not None:
        _check_warm(warm_start, nlp, lbx, ubx, P)
        args |= {"x0": warm_start.w, "lam_x0": warm_start.lam_x, "lam_g0": warm_start.lam_g}
    else:
        args["x0"] = _initial_guess(s, lay, guess, problem)
        if start:
            args["x0"] = _perturbed(args["x0"], s, lay, problem, start)
    sol = nlp.solver(**args)
    stats = nlp.solver.stats()
    result = assemble(prep, nlp, sol, stats, lbg, ubg)
    result.meta["start"] = start
    if coarse is not None:  # the refinement's first stage, for the report and the benchmarks
        result.meta["second_order_start"] = {"iterations": coarse.iterations, "solve_time": coarse.solve_time,
                                             "head_speed": coarse.head_speed}  # fmt: skip
    if not result.success:
        if raise_on_failure:
            diagnosis = _speed_diagnosis(problem, v_req, fastest)
            diagnosis = diagnosis or _horizon_diagnosis(problem, guess, result)
            diagnosis = diagnosis or _rk4_diagnosis(problem, s, p, guess)
            raise OcpError(failure_message(result, diagnosis), result)
        return result
    if verify:
        verify_result(problem, result, raise_on_failure)
    return result


@dataclass
class Prepared:
    """What :func:`solve` makes of a problem before IPOPT: the model parameters ``p``, the
    trapezoid ``guess``, the required speed ``v_req``, the structure ``s`` and its decision layout
    ``lay``, the variable bounds ``lbx``/``ubx`` and the NLP parameters ``P``."""

    problem: OcpProblem
    p: np.ndarray
    guess: SwingResult
    v_req: float | None
    s: Structure
    lay: DecisionLayout
    lbx: np.ndarray
    ubx: np.ndarray
    P: np.ndarray

    def constraint_bounds(self, constraints: Constraints) -> tuple[np.ndarray, np.ndarray]:
        """``(lbg, ubg)`` of the transcription's rows, the named bounds filled from the problem."""
        return constraints.bounds(bound_values(self.problem, self.v_req))

    def initial_guess(self) -> np.ndarray:
        """The decision vector of the trapezoid guess (the start of a cold solve)."""
        return _initial_guess(self.s, self.lay, self.guess, self.problem)


def prepare(problem: OcpProblem, warm_start: WarmStart | None = None) -> Prepared:
    """The numbers of ``problem`` for its NLP (see :class:`Prepared`), as :func:`solve` uses them.

    Raises :class:`InputError` for a warm start of another structure or a subject's parameters
    of another layout than the structure's, :class:`OcpError` when the guess swing fails.
    """
    p = parameter_vector(problem.subject)
    guess = _guess_swing(problem, p)
    v_req = _required_speed(problem, guess, p)
    s = _structure(problem, guess, warm_start)
    s.check_parameters(p, f"{problem.name} (subject {problem.subject.name})")
    lay = DecisionLayout(s)
    lbx, ubx = _variable_bounds(s, lay, problem)
    return Prepared(problem, p, guess, v_req, s, lay, lbx, ubx, _nlp_parameters(problem, p))


def _second_order_optimum(problem: OcpProblem, start: int) -> OcpResult | None:
    """The optimum of ``problem`` on its club's second-order kinematics, or None if that fails.

    A fourth-order problem starts from it: the two models differ by the shaft's fourth-order
    terms only (the same states, inputs and constraints), so their optima are close (H1's soft
    tapered co-design: 0.25 % in head speed), and from there IPOPT needs a few iterations of the
    fourth-order graph (~12x the lean step's operations, left uncompiled: compiled.py) where a
    cold start needs ~30. The refinement converges on the fourth-order NLP itself (its exact
    Hessian, its own tolerance): the first stage only chooses where it starts.
    """
    club = replace(problem.subject.club, kinematics="second_order")
    second = replace(problem, subject=replace(problem.subject, club=club))
    result = solve(second, verify=False, raise_on_failure=False, start=start)
    return result if result.success else None


def _as_fourth_order(warm: WarmStart) -> WarmStart:
    """A second-order optimum as the start of the same problem on fourth-order kinematics (the
    decision vector and the multipliers have the same layout: only the model graph differs)."""
    return replace(warm, structure=warm.structure | {"kinematics": "fourth_order"})


def assemble(prep: Prepared, nlp: Nlp, sol: dict, stats: dict, lbg: np.ndarray, ubg: np.ndarray) -> OcpResult:
    """The :class:`OcpResult` of IPOPT's solution ``sol`` (``x``, ``f``, ``lam_x``, ``lam_g``) and
    ``stats`` for the prepared problem, its violations measured against the bounds given."""
    problem, s, lay, P, p = prep.problem, prep.s, prep.lay, prep.P, prep.p
    lbx, ubx, guess, v_req = prep.lbx, prep.ubx, prep.guess, prep.v_req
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
        x=w[lay.i_x : lay.i_u1].reshape(s.n + 1, s.layout.nx),
        tau1=w[lay.i_u1 : lay.i_u2].copy(),
        tau2=w[lay.i_u2 : lay.size].copy() if s.wrist else None,
        parameterisation=problem.parameterisation,
        trapezoid_head_speed=guess.head_speed,
        required_head_speed=v_req,
        violations=viol,
        warm=WarmStart(s.key(), w, np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel()),
        meta={"p": p_used, "structure": s, "nlp_parameters": P, "bounds": (lbx, ubx, lbg, ubg)},
        horizon=(problem.t_min, problem.t_max),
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
        # a composed problem's constraints bound the fastest swing too; its objective terms do not
        terms=None if problem.terms is None else problem.terms.without_objective(),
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


def _horizon_diagnosis(problem: OcpProblem, guess: SwingResult, result: OcpResult) -> str | None:
    """When the horizon may be too short for the head to reach the ball, say so: the trapezoid
    guess reaches it only after t_max (an infeasible horizon often ends at max_iter with only
    shooting gaps among the worst violations), or IPOPT found the problem locally infeasible with
    the impact time at t_max (an optimum at t_max alone is normal: min-effort uses all of it)."""
    pinned = result.horizon_bound == "t_max_s" and "Infeasible" in result.status
    late = guess.impact_time > problem.t_max
    if not (pinned or late):
        return None
    signs = []
    if late:
        signs.append(f"the initial-guess trapezoid reaches the ball only at {guess.impact_time:.4g} s, "
                     f"after t_max_s = {problem.t_max:g} s")  # fmt: skip
    if pinned:
        signs.append(f"the last iterate's impact time is pinned at [horizon] t_max_s = {problem.t_max:g} s")
    ball = math.degrees(problem.ball_angle)
    tail = "" if "Infeasible" in result.status else "; if a longer one does not help, raise solver.max_iter"
    return (f"{' and '.join(signs)}: the head may not reach the ball ({ball:g} deg) within the horizon; "
            f"raise horizon.t_max_s (or the torque bounds){tail}")  # fmt: skip


def _rk4_diagnosis(problem: OcpProblem, s: Structure, p: np.ndarray, guess: SwingResult) -> str | None:
    """Why the grid cannot hold the swing: the RK4 bound ``omega_max h <= max_omega_h`` caps each
    phase at its intervals x substeps steps of ``max_omega_h / omega_max``; None when the cap
    leaves room for the trapezoid guess's swing."""
    w = problem.subject.wrist
    ei = problem.ei_bounds[1] if problem.ei_bounds is not None else problem.subject.club.EI
    w_locked, w_free = (math.sqrt(ei) * u for u in unit_frequencies(p, w.beta_s, w.beta_min))
    cap = s.substeps * problem.max_omega_h * (s.n1 / w_locked + s.n2 / w_free)
    if cap >= guess.impact_time:
        return None
    need = math.ceil(s.substeps * guess.impact_time / cap)
    return (f"the RK4 step bound (max_omega_h = {problem.max_omega_h:g} over the shaft's highest "
            f"frequencies, {w_locked:.4g} rad/s wrist locked and {w_free:.4g} rad/s free) caps the "
            f"swing at {cap:.3g} s on {s.n} intervals x {s.substeps} substeps, shorter than the "
            f"trapezoid guess's {guess.impact_time:.3g} s: raise grid.substeps (to about {need}) "
            "or grid.intervals")


def failure_message(r: OcpResult, diagnosis: str | None = None) -> str:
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


def verify_result(problem: OcpProblem, result: OcpResult, raise_on_failure: bool) -> None:
    """Re-simulate with the hard contact law at ``verify_dt`` and compare head speeds.

    Any refusal of the simulator (no impact, the model's validity range, the step rule, any other
    input it cannot use) and any non-finite re-simulated head speed is a failed verification with
    its reason in ``result.meta["verification"]``: a multi-start goes on to its next start.
    """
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
    except InputError as exc:
        what = "misses the ball" if isinstance(exc, NoImpactError) else "cannot be re-simulated"
        reason = f"{problem.name}: the optimal swing {what}: {exc}"
        _failed_verification(result, reason, raise_on_failure, exc)
        return
    err = result.resim_error
    if not math.isfinite(err):
        _failed_verification(
            result,
            f"{problem.name}: the hard-law re-simulation (dt = {problem.verify_dt} s) of the optimal swing "
            f"gives a non-finite head speed ({result.resim.head_speed}), the OCP predicted "
            f"{result.head_speed:.4f} m/s. Hint: lower verification.dt_s.",
            raise_on_failure,
        )
    elif err > problem.verify_tolerance:
        _failed_verification(
            result,
            f"{problem.name}: the hard-law re-simulation (dt = {problem.verify_dt} s) gives "
            f"{result.resim.head_speed:.4f} m/s, the OCP predicted {result.head_speed:.4f} m/s "
            f"({100 * err:.2f} % > {100 * problem.verify_tolerance:.2f} %). Hint: raise "
            "grid.substeps or grid.intervals.",
            raise_on_failure,
        )


def replay(problem: OcpProblem, result: OcpResult, subject: Subject) -> SwingResult:
    """The hard-law simulation of ``result``'s optimal torques on another ``subject`` (any layout),
    posed as the problem poses its own (start, wrist range, ball); a co-design's EI is kept."""
    other = problem.with_subject(subject)
    if problem.ei_bounds is not None:
        other = other.with_ei(result.EI)
    t_max = max(other.subject.swing.t_max, 1.5 * result.impact_time)
    return simulate(other.subject, torque=result.torque_function(1), wrist_torque=result.torque_function(2),
                    dt=problem.verify_dt, t_max=t_max)  # fmt: skip


def _failed_verification(result: OcpResult, reason: str, raise_on_failure: bool,
                         cause: Exception | None = None) -> None:  # fmt: skip
    result.success = False
    result.status = "Verification_Failed"
    result.meta["verification"] = reason
    if raise_on_failure:
        raise OcpVerificationError(reason, result) from cause
