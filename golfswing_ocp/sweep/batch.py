"""A block of cases in, rows out: case subjects and parameter vectors, the simulator's batch
engine over a block (:func:`simulate_batch`) and the task that runs locally and on Dask
workers alike (:func:`run_task`)."""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np

from ..errors import InputError
from ..model import (
    Model,
    layout_for,
    model_for,
    parameter_block,
    second_order_tip_limits,
    within_tip_limits,
)
from ..params import (
    Subject,
)
from ..simulate import SPLIT_LANES, SwingResult, check_horizon, lane_step_rule, run_lanes, with_notes
from .spec import OCP_OUTPUTS, Case, Sweep

__all__ = [
    "CASE_ERRORS",
    "PART_LANES",
    "case_parameters",
    "case_subject",
    "case_subjects",
    "error_text",
    "run_task",
    "simulate_batch",
    "sweep_row",
]

#: Errors that belong to a case (recorded in its row). Anything else is a failure of the
#: machinery (a killed worker, a bug): the task's cases stay missing and are redone on resume.
CASE_ERRORS = (InputError, FloatingPointError)


def case_subject(sweep: Sweep, case: Case) -> Subject:
    """The base subject with the case's axis values applied (named ``<sweep>#<case_id>``)."""
    return case_subjects(sweep, [case])[0]


def case_subjects(sweep: Sweep, cases: Sequence[Case]) -> list[Subject]:
    """:func:`case_subject` of each case. A block's cases share a few arms, clubs and torques
    (one per axis value): each is built once and shared, equal to what a case alone builds."""
    s = sweep.base
    parts: dict[tuple, Any] = {}

    def part(make: Any, *args: Any) -> Any:
        key = (make, *args)
        if key not in parts:
            parts[key] = make(*args)
        return parts[key]

    def arm_of(m1: float | None, J1: float | None) -> Any:
        if m1 is not None:
            return s.with_arm_mass(m1, inertia=J1).arm  # uniform rod (sweep's arm_inertia_rule) if J1 is None
        return s.arm if J1 is None else replace(s.arm, J1=J1)

    def wrist_of(c: float | None) -> Any:
        return s.wrist if c is None else replace(s.wrist, c=c)

    def club_of(ei: float | None, m_r: float | None) -> Any:
        club = s.club if ei is None else replace(s.club, EI=ei)
        return club if m_r is None else replace(club, mR=m_r)

    def torque_of(name: str, scale: float) -> Any:
        profile = sweep.profile(name)
        return profile.scaled(profile.peak * scale)

    out = []
    for case in cases:
        get = dict(case.params).get  # one dict, not one per Case.get
        m1, J1, c = get("arm_mass_kg"), get("arm_inertia_kg_m2"), get("wrist_damping_n_m_s_rad")
        ei, m_r = get("shaft_ei_n_m2"), get("head_mass_kg")
        name, scale = get("torque_profile", "subject"), get("torque_scale", 1.0)
        arm, wrist = part(arm_of, m1, J1), part(wrist_of, c)
        club, torque = part(club_of, ei, m_r), part(torque_of, name, scale)
        out.append(replace(s, name=f"{sweep.name}#{case.case_id}", arm=arm, wrist=wrist, club=club,
                           torque=torque))  # fmt: skip
    return out


def case_parameters(subject: Subject, base_ei: float) -> np.ndarray:
    """``parameter_vector(subject)`` of a sweep's case, its modes solved at the sweep's EI.

    EI enters the stiffness linearly and scales the frequencies by ``sqrt(EI / base_ei)``, so
    the modes are solved once per head at ``base_ei`` and every EI of the sweep reuses them
    (:func:`~golfswing_ocp.model.parameter_block` with ``shared_ei``); equal to
    ``parameter_vector(subject)`` (tests/test_sweep.py).

    Parameters
    ----------
    subject : Subject
        The case's subject (:func:`case_subject`).
    base_ei : float
        The EI the modes are solved at: the sweep's base club's.

    Returns
    -------
    numpy.ndarray
        The parameter vector of the case.
    """
    return parameter_block([subject], shared_ei=base_ei)[:, 0]


# ============================================================================================
# Batch simulation: the simulator's batch engine over a block of cases
# ============================================================================================
def sweep_row(result: SwingResult) -> dict[str, Any]:
    """A simulation case's outputs: :meth:`SwingResult.summary` with the first two natural
    frequencies as columns (None where they were not computed) and the result's warnings
    (``simulate()``'s: the step rule's and the linear shaft's range)."""
    summary = result.summary()
    w = [*summary.pop("omega_rad_s"), None, None]
    return summary | {"omega1_rad_s": w[0], "omega2_rad_s": w[1]}


def simulate_batch(
    subjects: Sequence[Subject],
    *,
    ps: np.ndarray | Sequence[np.ndarray] | None = None,
    t_max: float | None = None,
    model: Model | None = None,
    backend: str = "compiled",
    threads: int = 2,
    omega: bool = True,
) -> list[dict[str, Any] | Exception]:
    """Simulate many subjects to impact in one batch: ``simulate(subject).summary()`` of each.

    All subjects share the start state, step, horizon and ball of ``subjects[0].swing`` (a
    sweep varies arm, wrist, club and torque, never the swing table). The batch is the
    simulator's own engine (:func:`~golfswing_ocp.simulate.run_lanes`) behind simulate()'s own
    checks: the step and horizon are refused for the whole batch as simulate() refuses them
    (:func:`~golfswing_ocp.simulate.check_horizon`), a case whose modes the step cannot hold is
    that case's ``StepSizeError``, and a row's ``warnings`` are the texts simulate() warns of
    (step rule, linear shaft's range). What differs: they are carried in the row, not issued
    as Python warnings (a sweep of thousands would repeat them thousands of times).

    Parameters
    ----------
    subjects : sequence of Subject
        The swings; they must share one swing table.
    ps : numpy.ndarray or sequence of numpy.ndarray, optional
        Their parameter vectors, if already known: a sequence of vectors or the ``(n_p, n)``
        array of them as columns (default: ``parameter_block``, i.e. ``parameter_vector`` of
        each; given, they must be that, with any EI: the tip slope and ball speed use the clubs'
        shapes).
    t_max : float, optional
        Horizon in s (default: the swing table's).
    model : Model, optional
        The model graph (default: the subjects' club's, hard stopper law).
    backend : str
        ``'compiled'`` (the lane kernel) or ``'vm'`` (CasADi's virtual machine).
    threads : int
        The lane kernel's threads (compiled) or CasADi's map threads (vm).
    omega : bool
        Also report the natural frequencies (``omega1_rad_s``, ``omega2_rad_s``) and the tip
        slope; False skips them, since each new EI costs a mode solve, far more than its swing
        (``golfswing bench``: its per-call costs).

    Returns
    -------
    list of dict or Exception
        Per subject, either :func:`sweep_row` of its result or the exception that ``simulate``
        would raise (:class:`NoImpactError`, ``FloatingPointError``, ``ModelValidityError``,
        ``StepSizeError``).

    Raises
    ------
    InputError
        Subjects of different swing tables or shaft layouts.
    StepSizeError
        A step or horizon that simulate() refuses, for the whole batch
        (:func:`~golfswing_ocp.simulate.check_horizon`).

    Examples
    --------
    >>> from golfswing_ocp import load_subject, simulate_batch
    >>> from golfswing_ocp.simulate import simulate
    >>> h1, h2 = load_subject("H1"), load_subject("H2")
    >>> rows = simulate_batch([h1, h2], backend="vm")
    >>> [round(row["head_speed_m_s"], 2) for row in rows]   # the paper's golfers H1 and H2
    [16.19, 14.94]
    >>> rows[0]["head_speed_m_s"] == simulate(h1).head_speed   # simulate's engine, bit for bit on the VM
    True
    """
    model = model_for(subjects[0]) if model is None else model
    swing = subjects[0].swing
    for s in subjects:
        if s.swing != swing:
            raise InputError(f"{s.name}: a batch needs one swing table (start, dt, t_max, ball)")
        if layout_for(s) != model.layout:
            raise InputError(
                f"{s.name}: a batch needs one shaft model (modes, geometric_stiffening, kinematics): "
                f"its club's is of layout {layout_for(s).describe()}, the batch's {model.layout.describe()}"
            )
    if ps is None:
        P = parameter_block(subjects)
    else:
        P = ps if isinstance(ps, np.ndarray) and ps.ndim == 2 else np.stack(list(ps), 1)
    t_max = swing.t_max if t_max is None else t_max
    check_horizon(subjects[0], swing.dt, t_max)
    parts = _parts(len(subjects), threads, backend)
    if len(parts) == 1:
        return _finish(model, subjects, _run_part(model, subjects, P, t_max, backend, threads, omega))
    # a pipeline: this thread checks the steps of part k + 1 and writes the rows of finished parts
    # while the kernel threads step earlier parts (the kernel releases the GIL), so the Python
    # around the kernel no longer waits for it nor it for the Python
    out: list[dict[str, Any] | Exception] = []
    with ThreadPoolExecutor(threads) as pool:
        futures = [pool.submit(_run_part, model, [subjects[i] for i in idx], P[:, idx], t_max, backend, 1,
                               omega, lane_step_rule(model, [subjects[i] for i in idx], P[:, idx], swing.dt))
                   for idx in parts]  # fmt: skip
        for idx, fut in zip(parts, futures, strict=True):
            out += _finish(model, [subjects[i] for i in idx], fut.result())
    return out


#: Lanes per pipeline part (:func:`simulate_batch`): at least the lane kernel's split width per
#: thread, few enough parts that the per-call costs stay small against the stepping.
PART_LANES = 128


def _parts(lanes: int, threads: int, backend: str) -> list[np.ndarray]:
    """The lanes in pipeline parts: one part unless compiled on several threads with lanes enough
    for two parts per thread."""
    if backend != "compiled" or threads < 2 or lanes < 2 * threads * SPLIT_LANES:
        return [np.arange(lanes)]
    return np.array_split(np.arange(lanes), max(2 * threads, lanes // PART_LANES))


def _run_part(
    model: Model, subjects: Sequence[Subject], P: np.ndarray, t_max: float, backend: str, threads: int,
    omega: bool, rules: list | None = None,
) -> tuple[list, list]:
    """The step rule's verdict and the engine's result of each lane (the rule's error where it
    refuses the step)."""
    if rules is None:
        rules = lane_step_rule(model, subjects, P, subjects[0].swing.dt)
    run = np.array([i for i, r in enumerate(rules) if not isinstance(r, Exception)], dtype=int)
    out: list = list(rules)
    if run.size:
        results = run_lanes(
            model, [subjects[i] for i in run], P[:, run], dt=subjects[0].swing.dt, t_max=t_max,
            backend=backend, threads=threads, modes=omega, check_shapes=False,
        )  # fmt: skip
        for i, r in zip(run, results, strict=True):
            out[i] = r
    return rules, out


def _finish(
    model: Model, subjects: Sequence[Subject], ran: tuple[list, list]
) -> list[dict[str, Any] | Exception]:
    """Rows of :func:`_run_part`'s results: each swing with simulate()'s notes, or its error."""
    rules, results = ran
    out: list[dict[str, Any] | Exception] = list(results)
    done = [(i, r) for i, r in enumerate(results) if not isinstance(r, Exception)]
    # the linear shaft's range: limits found (then cached) for the clubs of many lanes, one margin
    # evaluation per lane for the others
    lanes, peaks = [subjects[i] for i, _ in done], [r.peak_tip_deflection for _, r in done]
    inside = np.ones(len(done), dtype=bool) if model.stiffening else within_tip_limits(lanes, peaks)
    # the limits the warnings state, of all clubs passing theirs found at once (then cached)
    second_order_tip_limits([s for s, ok in zip(lanes, inside, strict=True) if not ok])
    for (i, r), ok in zip(done, inside, strict=True):
        out[i] = sweep_row(with_notes(subjects[i], model, r, rules[i], inside=bool(ok)))
    return out


# ============================================================================================
# Tasks: a block of cases in, rows out (the same function runs locally and on Dask workers)
# ============================================================================================
def _row(sweep: Sweep, case: Case, result: dict[str, Any] | Exception) -> dict[str, Any]:
    row: dict[str, Any] = {"case_id": case.case_id, **dict(case.params)}
    if isinstance(result, Exception):
        return row | {"status": "failed", **dict.fromkeys(sweep.outputs), "error": error_text(result),
                      "warnings": ""}  # fmt: skip
    row |= {"status": "ok", **{k: result.get(k) for k in sweep.outputs}, "error": "",
            "warnings": " | ".join(" ".join(w.split()) for w in result.get("warnings", []))}  # fmt: skip
    y, limit = result.get("peak_tip_deflection_m"), sweep.max_tip_deflection
    if limit is not None and y is not None and y > limit:
        # the swing exists, but the shaft model does not hold there: keep the numbers, fail the row
        row |= {"status": "failed", "error": (
            f"ModelValidityError: peak tip deflection {y:.4g} m exceeds max_tip_deflection_m = "
            f"{limit:g} m (linear assumed-mode shaft without foreshortening, SPEC 1)")}  # fmt: skip
    return row


def error_text(exc: Exception) -> str:
    """A case's or a task's error as one line of a result row: its type and its message."""
    return f"{type(exc).__name__}: " + " ".join(str(exc).split())


def run_task(sweep: Sweep, case_ids: Sequence[int], threads: int = 1) -> list[dict[str, Any]]:
    """Run the cases ``case_ids`` of ``sweep`` and return their rows (one per case, in order).

    Case errors (:data:`CASE_ERRORS`) become rows with status 'failed'; any other exception
    propagates, so the task counts as lost and its cases are redone on resume.
    """
    cases = [sweep.case(i) for i in case_ids]
    if sweep.job.kind == "ocp":
        return [_row(sweep, c, _solve_ocp(sweep, c)) for c in cases]
    results: dict[int, dict[str, Any] | Exception] = {}
    try:
        subjects = case_subjects(sweep, cases)
        P = parameter_block(subjects, shared_ei=sweep.base.club.EI)
    except CASE_ERRORS:
        subjects, P = _one_by_one(sweep, cases, results)  # which cases raise: each its own row
    if subjects:
        batch = simulate_batch(
            subjects, ps=P, t_max=sweep.job.t_max, backend=sweep.backend, threads=threads,
            omega=any(o.startswith("omega") for o in sweep.outputs),
        )  # fmt: skip
        live = [c for c in cases if c.case_id not in results]
        results |= {c.case_id: r for c, r in zip(live, batch, strict=True)}
    return [_row(sweep, c, results[c.case_id]) for c in cases]


def _one_by_one(
    sweep: Sweep, cases: Sequence[Case], errors: dict[int, dict[str, Any] | Exception]
) -> tuple[list[Subject], np.ndarray | None]:
    """The block's subjects and parameters case by case: a case that raises goes into ``errors``."""
    subjects, ps = [], []
    for c in cases:
        try:
            s = case_subject(sweep, c)
            ps.append(case_parameters(s, sweep.base.club.EI))
            subjects.append(s)
        except CASE_ERRORS as exc:
            errors[c.case_id] = exc
    return subjects, np.stack(ps, 1) if ps else None


def _solve_ocp(sweep: Sweep, case: Case) -> dict[str, Any] | Exception:
    from .. import ocp

    try:
        problem = ocp.load_problem(sweep.job.problem).with_subject(case_subject(sweep, case))
        if case.get("shaft_ei_n_m2") is not None:
            problem = problem.with_ei(case.get("shaft_ei_n_m2"))
        summary = ocp.solve(problem).summary()
    except CASE_ERRORS as exc:
        return exc
    return {k: summary.get(k) for k in OCP_OUTPUTS}

