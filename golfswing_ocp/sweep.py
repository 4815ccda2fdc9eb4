"""Population x club sweeps: many golfers, many shafts, one sweep file, nothing lost.

A *sweep file* (``problems/sweeps/*.toml``) names a base subject (and optionally a club file
replacing the subject's own), the axes to vary (grids or seeded random samples over arm mass,
arm inertia, torque scale and profile, shaft EI, head mass and wrist damping), the job (a
simulation with the subject's torque, or an OCP problem file) and the outputs to collect.
:func:`load_sweep` reads it strictly (file, line and key in every error); :meth:`Sweep.cases`
expands it into numbered cases.

Execution (:func:`run_sweep`): simulation cases run in *blocks*; a block is one batch of the
simulator's own engine (:func:`~golfswing_ocp.simulate.run_lanes`). Compiled (the default),
a block runs in the lane kernel (:mod:`golfswing_ocp.lanekernel`: CasADi's C of the RK4 step
with its events in a loop over the lanes; a batch of at least 64 lanes per thread is split
into one part per kernel thread); on the virtual machine (``backend = "vm"``) it is the RK4
chunk Function mapped over the lanes. A batch row is :func:`~golfswing_ocp.simulate.simulate`'s
summary of that case because it is the same code (bit for bit on the virtual machine). OCP
cases run one per process in a process pool. With a scheduler address the same tasks go to a Dask
distributed cluster; a task is a block, so the rows do not depend on where it ran.

Results (:class:`ResultStore`) are appended to ``results.csv`` as each task finishes, one row per
case with its parameters, outputs, status and error text. Running the same command again skips
every case that has a row and redoes only the rest: a killed sweep or a lost worker costs only
the unfinished tasks. A case that fails (no impact, non-finite state, failed OCP, or a shaft
bent beyond the sweep's ``max_tip_deflection_m``) is a row with its error; it never aborts the
sweep. :func:`summarize` gives the head-speed spread and the best club of each golfer class,
clubs compared on the same golfers; :func:`head_speed_grid` and :func:`optimal_ei` are the data
of the pictures in :mod:`golfswing_ocp.plots.sweep`.
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import importlib.metadata
import io
import itertools
import json
import math
import os
import signal
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any, TextIO

import casadi
import numpy as np

from .cbuild import CacheError, cache_dir, find_compiler
from .errors import InputError
from .model import (
    Model,
    layout_for,
    model_for,
    parameter_vector,
    set_parameters,
)
from .params import (
    ProblemFileError,
    Subject,
    TableReader,
    TorqueProfile,
    find_problem,
    load_club,
    load_subject,
    problems_dir,
    read_toml,
)
from .shipped import find_toml
from .simulate import SwingResult, check_horizon, lane_step_rule, run_lanes, with_notes

__all__ = [
    "AXES",
    "Axis",
    "Case",
    "Job",
    "ResultStore",
    "Sweep",
    "SweepReport",
    "case_subject",
    "check_workers",
    "code_version",
    "dask_client",
    "load_sweep",
    "run_sweep",
    "run_task",
    "simulate_batch",
    "sweep_row",
    "summarize",
]

#: The axes a sweep may vary: name -> (role, lower limit rule). ``golfer`` axes describe who
#: swings, ``club`` axes what is swung; the summary ranks clubs within golfer classes.
#: ``shaft_ei_n_m2`` of a tapered shaft ([shaft.profile]) is its length-mean EI: the axis scales
#: the whole EI(x) profile by value / mean, which leaves the mode shapes as they are (so
#: :func:`_case_parameters` solves them once) and scales every frequency by sqrt(value / mean).
AXES: dict[str, tuple[str, str]] = {
    "arm_mass_kg": ("golfer", "positive"),
    "arm_inertia_kg_m2": ("golfer", "positive"),
    "torque_profile": ("golfer", "name"),
    "torque_scale": ("golfer", "positive"),
    "wrist_damping_n_m_s_rad": ("golfer", "nonneg"),
    "shaft_ei_n_m2": ("club", "positive"),
    "head_mass_kg": ("club", "positive"),
}
SIM_OUTPUTS = (
    "head_speed_m_s", "impact_time_s", "theta_impact_deg", "beta_impact_deg", "release_time_s",
    "peak_tip_deflection_m", "peak_stopper_torque_n_m", "omega1_rad_s", "omega2_rad_s",
    # the head at impact (issue 12): which shaft suits which golfer by ball speed and head
    # orientation, not by head speed alone
    "tip_deflection_impact_m", "tip_slope_impact_deg", "ball_speed_m_s",
)  # fmt: skip
OCP_OUTPUTS = (
    "head_speed_m_s", "impact_time_s", "release_time_s", "objective", "resim_head_speed_m_s",
    "resim_relative_error", "trapezoid_head_speed_m_s", "effort_n2_m2_s", "peak_torque_n_m",
    "EI_n_m2", "iterations", "solve_time_s",
)  # fmt: skip
#: Errors that belong to a case (recorded in its row). Anything else is a failure of the
#: machinery (a killed worker, a bug): the task's cases stay missing and are redone on resume.
CASE_ERRORS = (InputError, FloatingPointError)
DEFAULT_BLOCK = 512  # cases per batch call: amortises Python's per-chunk work, bounds memory
#: Default bound on a sweep's case count ([execution] max_cases raises it). The case list, the
#: fingerprint and the resume bookkeeping hold every case in memory (about 1 KB each), and a row
#: costs ~0.25 ms of CPU (simulation) or ~5 s (OCP): 1e6 cases are ~1 GB and ~2 min to hours.
MAX_CASES = 1_000_000
#: Measured costs the bound's message states (docs/sweep.md: bench_sweep, ocp_flex.toml).
BYTES_PER_CASE, SWINGS_PER_S, S_PER_SOLVE = 1_000, 4_000.0, 5.0
#: Test hook (docs/sweep.md): the process kills itself (SIGKILL) once this many tasks' rows are
#: written, a crash at a known point that a resume test can replay deterministically.
KILL_AFTER_ENV = "GOLFSWING_SWEEP_KILL_AFTER_TASKS"
RESULTS, MANIFEST, LOCK = "results.csv", "sweep.json", "sweep.lock"


# ============================================================================================
# The sweep file
# ============================================================================================
@dataclass(frozen=True)
class Axis:
    """One varied quantity: a grid of ``values`` or ``random`` = (distribution, low, high)."""

    name: str
    values: tuple[Any, ...] | None = None
    random: tuple[str, float, float] | None = None

    @property
    def role(self) -> str:
        return AXES[self.name][0]


@dataclass(frozen=True)
class Job:
    """What each case runs: ``kind`` 'simulate' (the case subject's torque) or 'ocp' (``problem``)."""

    kind: str
    problem: Path | None = None
    t_max: float | None = None


@dataclass(frozen=True)
class Case:
    """One point of the sweep: its number and the axis values, in the order of :data:`AXES`."""

    case_id: int
    params: tuple[tuple[str, Any], ...]

    def get(self, name: str, default: Any = None) -> Any:
        return dict(self.params).get(name, default)


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file (see :func:`load_sweep`)."""

    name: str
    base: Subject
    job: Job
    axes: tuple[Axis, ...]
    outputs: tuple[str, ...]
    profiles: tuple[tuple[str, TorqueProfile], ...]
    inertia_rule: str | None
    seed: int | None
    samples: int | None
    block: int = DEFAULT_BLOCK
    backend: str = "compiled"
    max_tip_deflection: float | None = None
    source: Path | None = field(default=None, compare=False)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    def profile(self, name: str) -> TorqueProfile:
        return dict(self.profiles)[name]

    def cases(self) -> list[Case]:
        """The full case list: the product of the grid axes times the joint random samples."""
        return list(_expand(self))

    @property
    def n_cases(self) -> int:
        return math.prod(len(a.values) for a in self.axes if a.values is not None) * self.n_draws

    @property
    def n_draws(self) -> int:
        """Random samples per grid point (1 without random axes)."""
        return self.samples if any(a.random for a in self.axes) else 1

    def case(self, case_id: int) -> Case:
        """Case ``case_id`` without expanding the others (a task needs only its own)."""
        if not 0 <= case_id < self.n_cases:
            raise IndexError(f"sweep '{self.name}' has {self.n_cases} cases, no case {case_id}")
        grid = [a for a in self.axes if a.values is not None]
        g, d = divmod(case_id, self.n_draws)
        values = dict(_draws(self)[d])
        for a in reversed(grid):  # itertools.product order: the last grid axis runs fastest
            g, k = divmod(g, len(a.values))
            values[a.name] = a.values[k]
        return Case(case_id, tuple((n, values[n]) for n in self.axis_names))

    def fingerprint(self) -> str:
        """A hash of everything in the sweep that determines the rows (not of file paths or
        formatting). The cases follow from the axes, seed and samples by the code, which
        :func:`code_version` covers; so the case list is not expanded here."""
        base = replace(self.base, source=None, club=replace(self.base.club, source=None))
        job = replace(self.job, problem=None if self.job.problem is None else self.job.problem.name)
        ocp_text = self.job.problem.read_bytes() if self.job.problem is not None else b""
        key = repr((base, job, self.outputs, self.profiles, self.inertia_rule, self.backend,
                    self.max_tip_deflection, self.axes, self.seed, self.samples))  # fmt: skip
        return hashlib.sha256(key.encode() + ocp_text).hexdigest()[:20]


class _SweepReader(TableReader):
    """params.py's strict reader plus lists of numbers or names and header lines."""

    def header_error(self, message: str) -> ProblemFileError:
        return ProblemFileError(self.path, self.table, message, _header_line(self.text, self.table))

    def number_list(self, key: str, rule: str) -> tuple[float, ...]:
        v = self._get(key)
        if not isinstance(v, list):
            raise self.error(key, f"must be a list of numbers, got {v!r}")
        if not v:
            raise self.error(key, "is empty: a grid needs at least one value")
        out = []
        for item in v:
            if isinstance(item, bool) or not isinstance(item, int | float) or not math.isfinite(item):
                raise self.error(key, f"must hold finite numbers, got {item!r}")
            _check_rule(self, key, float(item), rule)
            out.append(float(item))
        if len(set(out)) != len(out):
            raise self.error(key, f"repeats a value: {out}")
        return tuple(out)

    def name_list(self, key: str) -> tuple[str, ...]:
        v = self._get(key)
        if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
            raise self.error(key, f"must be a list of names, got {v!r}")
        if not v:
            raise self.error(key, "is empty: a grid needs at least one value")
        if len(set(v)) != len(v):
            raise self.error(key, f"repeats a name: {v}")
        return tuple(v)


def _header_line(text: str, table: str) -> int | None:
    target = f"[{table}]"
    for i, raw in enumerate(text.splitlines(), start=1):
        if raw.split("#", 1)[0].strip().replace(" ", "") == target.replace(" ", ""):
            return i
    return None


def _check_rule(r: TableReader, key: str, v: float, rule: str) -> None:
    if rule == "positive" and v <= 0:
        raise r.error(key, f"must be positive, got {v}")
    if rule == "nonneg" and v < 0:
        raise r.error(key, f"must be non-negative, got {v}")


def _resolve(path: Path, ref: str, r: TableReader, key: str) -> Path:
    """A file named in a sweep file: relative to that file, else a shipped problem name."""
    candidate = Path(ref) if Path(ref).is_absolute() else path.parent / ref
    if candidate.is_file():
        return candidate
    if ref.endswith(".toml"):
        shipped = problems_dir() / ref
        if shipped.is_file():
            return shipped
        raise r.error(key, f"file {candidate} does not exist")
    try:
        return find_problem(ref)
    except ProblemFileError as exc:
        raise r.error(key, str(exc)) from exc


def _read_axis(r: _SweepReader, name: str, max_cases: int, job_kind: str) -> Axis:
    if name not in AXES:
        raise r.header_error(f"unknown axis '{name}'; known axes: {', '.join(AXES)}")
    rule = AXES[name][1]
    given = [k for k in ("values", "linspace", "random") if r.has(k)]
    if len(given) != 1:
        raise r.header_error("give exactly one of 'values', 'linspace' or 'random'")
    kind = given[0]
    if rule == "name":
        if kind != "values":
            raise r.error(kind, "a torque_profile axis is a list of profile names ('values')")
        axis = Axis(name, values=r.name_list("values"))
    elif kind == "values":
        axis = Axis(name, values=r.number_list("values", rule))
    elif kind == "linspace":
        v = r._get("linspace")
        ok = isinstance(v, list) and len(v) == 3 and isinstance(v[2], int) and not isinstance(v[2], bool)
        if not ok or not all(isinstance(a, int | float) and not isinstance(a, bool) for a in v[:2]):
            raise r.error("linspace", f"must be [start, stop, count], got {v!r}")
        if v[2] < 1:
            raise r.error("linspace", f"is empty: count must be >= 1, got {v[2]}")
        if v[2] > max_cases:  # before np.linspace allocates it
            raise r.error("linspace", _too_many(v[2], f"count {v[2]:,}", max_cases, job_kind))
        for end in v[:2]:
            _check_rule(r, "linspace", float(end), rule)
        axis = Axis(name, values=tuple(float(x) for x in np.linspace(v[0], v[1], v[2])))
    else:
        dist = r.string("random", ("uniform", "log_uniform"))
        low, high = r.number("low"), r.number("high")
        for key, val in (("low", low), ("high", high)):
            _check_rule(r, key, val, "positive" if dist == "log_uniform" else rule)
        if not low < high:
            raise r.error("high", f"must exceed low = {low}")
        axis = Axis(name, random=(dist, low, high))
    r.finish()
    return axis


def _read_profiles(top: _SweepReader) -> dict[str, TorqueProfile]:
    if not top.has("profiles"):
        return {}
    table = top.sub("profiles")
    out = {}
    for name in list(table.data):
        t = table.sub(name)
        prof = t.trapezoid()
        t.finish()
        out[name] = prof
    table.finish()
    return out


def _subject_profile(r: _SweepReader, name: str, defined: list[str]) -> TorqueProfile:
    """A profile named after a shipped subject is that subject's [torque] trapezoid."""
    try:
        return load_subject(find_problem(name)).torque
    except ProblemFileError as exc:
        raise r.error("values", f"unknown profile '{name}': not in [profiles] ({defined}) and {exc}") from exc


def _read_job(top: _SweepReader, path: Path) -> Job:
    j = top.sub("job")
    kind = j.string("kind", ("simulate", "ocp"))
    problem = _resolve(path, j.string("problem"), j, "problem") if kind == "ocp" else None
    t_max = j.number("t_max_s", positive=True) if j.has("t_max_s") else None
    if kind == "ocp" and t_max is not None:
        raise j.error("t_max_s", "an OCP job takes its horizon from its problem file")
    j.finish()
    return Job(kind, problem, t_max)


def _check_problem(top: _SweepReader, problem: Path, base: Subject) -> None:
    """Read the OCP problem file once, before any case: a defect in it is one file error (its
    file, line and key), not a failed row per case."""
    from .ocp import load_problem

    loaded = load_problem(problem)
    try:
        loaded.with_subject(base)
    except InputError as exc:
        raise top.error("subject", f"cannot be the subject of the OCP problem {problem}: {exc}") from exc


def load_sweep(path: str | Path) -> Sweep:
    """Read a sweep file. Every defect raises :class:`ProblemFileError` naming file, line, key.

    ``path`` may be a shipped sweep's name (``golfswing list sweeps``)."""
    path = find_toml(path)  # a shipped file by its name, from any folder
    text, data = read_toml(path)
    top = _SweepReader(path, text, data)
    top.expect_kind("a sweep file")
    name = top.stem("name")  # the default results folder is out/sweeps/<name>
    top.string("description")
    base = load_subject(_resolve(path, top.string("subject"), top, "subject"))
    if top.has("club"):  # another base club than the subject's own
        club = load_club(_resolve(path, top.string("club"), top, "club"))
        base = replace(base, club=club)
    job = _read_job(top, path)
    if job.kind == "ocp":
        _check_problem(top, job.problem, base)
    profiles = {"subject": base.torque} | _read_profiles(top)

    block, backend, max_cases = DEFAULT_BLOCK, "compiled", MAX_CASES
    if top.has("execution"):  # first: max_cases bounds the axes before they are built
        e = top.sub("execution")
        block = e.integer("block_cases", minimum=1) if e.has("block_cases") else block
        backend = e.string("backend", ("compiled", "vm")) if e.has("backend") else backend
        max_cases = e.integer("max_cases", minimum=1) if e.has("max_cases") else max_cases
        e.finish()

    ax = top.sub("axes")
    axes = tuple(_read_axis(ax.sub(n), n, max_cases, job.kind) for n in sorted(ax.data, key=_axis_rank))
    ax.finish()
    if not axes:
        raise ax.header_error("a sweep needs at least one axis")
    names = {a.name for a in axes}
    inertia_rule = None
    if "arm_mass_kg" in names and "arm_inertia_kg_m2" not in names:
        inertia_rule = top.string("arm_inertia_rule", ("uniform_rod",))
    elif top.has("arm_inertia_rule"):
        raise top.error("arm_inertia_rule", "only for an arm_mass_kg axis without arm_inertia_kg_m2")
    for a in axes:
        for v in a.values or ():
            if a.name == "torque_profile" and v not in profiles:
                profiles[v] = _subject_profile(ax.sub(a.name), v, sorted(profiles))
    if job.kind == "ocp" and names & {"torque_profile", "torque_scale"}:
        raise ax.header_error("an OCP job optimises the torque: no torque_profile/torque_scale axes")

    random_axes = [a for a in axes if a.random is not None]
    seed = samples = None
    if random_axes or top.has("sampling"):
        s = top.sub("sampling")
        seed, samples = s.integer("seed", minimum=0), s.integer("samples", minimum=1)
        s.finish()
        if not random_axes:
            raise s.error("samples", "there is no random axis to sample")
    sizes = [(a.name, len(a.values)) for a in axes if a.values is not None]
    if samples is not None:
        sizes.append(("samples", samples))
    n_cases = math.prod(n for _, n in sizes)  # counted from the sizes: nothing is expanded yet
    if n_cases > max_cases:
        product = " x ".join(f"{n:,} ({name})" for name, n in sizes)
        message = _too_many(n_cases, product, max_cases, job.kind)
        largest = max(sizes, key=lambda kv: kv[1])[0]  # the key to blame, with its line
        if largest == "samples":
            raise s.error("samples", message)
        raise ax.sub(largest).header_error(message)

    o = top.sub("outputs")
    allowed = SIM_OUTPUTS if job.kind == "simulate" else OCP_OUTPUTS
    outputs = o.name_list("collect")
    for out in outputs:
        if out not in allowed:
            raise o.error("collect", f"unknown output '{out}' for a {job.kind} job; known: {list(allowed)}")
    if "head_speed_m_s" not in outputs:
        raise o.error("collect", "the summary and the plots need 'head_speed_m_s'")
    limit = None
    if o.has("max_tip_deflection_m"):
        limit = o.number("max_tip_deflection_m", positive=True)
        if job.kind != "simulate":
            raise o.error("max_tip_deflection_m", "applies to simulation jobs only")
    o.finish()

    top.finish()
    return Sweep(name, base, job, axes, outputs, tuple(profiles.items()), inertia_rule, seed,
                 samples, block, backend, limit, source=path)  # fmt: skip


def _too_many(n_cases: int, product: str, max_cases: int, kind: str) -> str:
    """The case-count bound's message: what the sweep would cost and how to raise the bound."""
    gb = n_cases * BYTES_PER_CASE / 1e9
    work = (f"~{n_cases / SWINGS_PER_S / 3600:,.3g} h of swings on 2 cores at {SWINGS_PER_S:,.0f} swings/s"
            if kind == "simulate" else
            f"~{n_cases * S_PER_SOLVE / 3600:,.3g} h of IPOPT solves at ~{S_PER_SOLVE:g} s each")  # fmt: skip
    return (f"{product} = {n_cases:,} cases exceeds max_cases = {max_cases:,}: the case list alone "
            f"needs about {gb:,.3g} GB of memory, then {work}; to run it anyway, raise max_cases "
            f"in the sweep file's [execution] table")  # fmt: skip


def _axis_rank(name: str) -> int:
    return list(AXES).index(name) if name in AXES else -1  # unknown names fail in _read_axis


def _draws(sweep: Sweep) -> tuple[tuple[tuple[str, float], ...], ...]:
    """The joint random samples (one per row, the same for every grid point), from the seed."""
    rand = [a for a in sweep.axes if a.random is not None]
    if not rand:
        return ((),)
    return _draws_cached(sweep.seed, sweep.samples, tuple(rand))


@lru_cache(maxsize=8)
def _draws_cached(seed: int, samples: int, rand: tuple[Axis, ...]) -> tuple:
    u = np.random.default_rng(seed).random((samples, len(rand)))  # columns in axis order
    return tuple(tuple((a.name, _draw(a, float(x))) for a, x in zip(rand, row, strict=True)) for row in u)


def _expand(sweep: Sweep) -> Iterable[Case]:
    grid = [a for a in sweep.axes if a.values is not None]
    draws = [dict(d) for d in _draws(sweep)]
    case_id = 0
    for point in itertools.product(*(a.values for a in grid)):
        fixed = dict(zip((a.name for a in grid), point, strict=True))
        for d in draws:
            values = fixed | d
            yield Case(case_id, tuple((n, values[n]) for n in sweep.axis_names))
            case_id += 1


def _draw(axis: Axis, u: float) -> float:
    dist, low, high = axis.random
    if dist == "uniform":
        return low + (high - low) * u
    return math.exp(math.log(low) + (math.log(high) - math.log(low)) * u)


# ============================================================================================
# From a case to a subject and a parameter vector
# ============================================================================================
def case_subject(sweep: Sweep, case: Case) -> Subject:
    """The base subject with the case's axis values applied (named ``<sweep>#<case_id>``)."""
    s, get = sweep.base, dict(case.params).get  # one dict, not one per Case.get
    arm, wrist, club = s.arm, s.wrist, s.club
    m1 = get("arm_mass_kg")
    J1 = get("arm_inertia_kg_m2")
    if m1 is not None:
        arm = s.with_arm_mass(m1, inertia=J1).arm  # uniform rod (sweep's arm_inertia_rule) if J1 is None
    elif J1 is not None:
        arm = replace(arm, J1=J1)
    if get("wrist_damping_n_m_s_rad") is not None:
        wrist = replace(wrist, c=get("wrist_damping_n_m_s_rad"))
    if get("shaft_ei_n_m2") is not None:
        club = replace(club, EI=get("shaft_ei_n_m2"))
    if get("head_mass_kg") is not None:
        club = replace(club, mR=get("head_mass_kg"))
    profile = sweep.profile(get("torque_profile", "subject"))
    torque = profile.scaled(profile.peak * get("torque_scale", 1.0))
    return replace(s, name=f"{sweep.name}#{case.case_id}", arm=arm, wrist=wrist, club=club, torque=torque)


def _case_parameters(subject: Subject, base_ei: float) -> np.ndarray:
    """``parameter_vector(subject)``, solving the modes once per head (EI enters K linearly)."""
    p = parameter_vector(replace(subject, club=replace(subject.club, EI=base_ei)))
    return set_parameters(p, EI=subject.club.EI)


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
    ps: Sequence[np.ndarray] | None = None,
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
    subjects : the swings; they must share one swing table.
    ps : their parameter vectors, if already known (default: ``parameter_vector`` of each; given,
        they must be that, with any EI: the tip slope and ball speed use the clubs' shapes).
    t_max : horizon in s (default: the swing table's).
    model, backend : the model graph (default: hard stopper law) and 'compiled' or 'vm'.
    threads : the lane kernel's threads (compiled) or CasADi's map threads (vm).
    omega : also report the natural frequencies (``omega1_rad_s``, ``omega2_rad_s``) and the
        tip slope; False skips them, since each new EI costs a mode solve (~50 ms), far more
        than its swing.

    Returns
    -------
    Per subject, either :func:`sweep_row` of its result or the exception that ``simulate``
    would raise (:class:`NoImpactError`, ``FloatingPointError``, ``ModelValidityError``,
    ``StepSizeError``).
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
    P = np.stack([parameter_vector(s) if ps is None else ps[i] for i, s in enumerate(subjects)], 1)
    t_max = swing.t_max if t_max is None else t_max
    check_horizon(subjects[0], swing.dt, t_max)
    rules = lane_step_rule(model, subjects, P, swing.dt)
    run = np.array([i for i, r in enumerate(rules) if not isinstance(r, Exception)], dtype=int)
    out: list[dict[str, Any] | Exception] = [r for r in rules]  # type: ignore[misc]
    if run.size:
        results = run_lanes(
            model, [subjects[i] for i in run], P[:, run], dt=swing.dt, t_max=t_max,
            backend=backend, threads=threads, modes=omega, check_shapes=False,
        )  # fmt: skip
        for i, r in zip(run, results, strict=True):
            out[i] = r if isinstance(r, Exception) else sweep_row(with_notes(subjects[i], model, r, rules[i]))
    return out


# ============================================================================================
# Tasks: a block of cases in, rows out (the same function runs locally and on Dask workers)
# ============================================================================================
def _row(sweep: Sweep, case: Case, result: dict[str, Any] | Exception) -> dict[str, Any]:
    row: dict[str, Any] = {"case_id": case.case_id, **dict(case.params)}
    if isinstance(result, Exception):
        return row | {"status": "failed", **dict.fromkeys(sweep.outputs), "error": _error_text(result),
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


def _error_text(exc: Exception) -> str:
    return f"{type(exc).__name__}: " + " ".join(str(exc).split())


def run_task(sweep: Sweep, case_ids: Sequence[int], threads: int = 1) -> list[dict[str, Any]]:
    """Run the cases ``case_ids`` of ``sweep`` and return their rows (one per case, in order).

    Case errors (:data:`CASE_ERRORS`) become rows with status 'failed'; any other exception
    propagates, so the task counts as lost and its cases are redone on resume.
    """
    cases = [sweep.case(i) for i in case_ids]
    if sweep.job.kind == "ocp":
        return [_row(sweep, c, _solve_ocp(sweep, c)) for c in cases]
    prepared: list[tuple[Case, Subject, np.ndarray] | tuple[Case, Exception]] = []
    for c in cases:
        try:
            s = case_subject(sweep, c)
            prepared.append((c, s, _case_parameters(s, sweep.base.club.EI)))
        except CASE_ERRORS as exc:
            prepared.append((c, exc))
    runnable = [item for item in prepared if len(item) == 3]
    results: dict[int, dict[str, Any] | Exception] = {}
    if runnable:
        batch = simulate_batch(
            [s for _, s, _ in runnable], ps=[p for _, _, p in runnable], t_max=sweep.job.t_max,
            backend=sweep.backend, threads=threads,
            omega=any(o.startswith("omega") for o in sweep.outputs),
        )  # fmt: skip
        results = {c.case_id: r for (c, _, _), r in zip(runnable, batch, strict=True)}
    return [_row(sweep, item[0], results.get(item[0].case_id, item[-1])) for item in prepared]


def _solve_ocp(sweep: Sweep, case: Case) -> dict[str, Any] | Exception:
    from . import ocp

    try:
        problem = ocp.load_problem(sweep.job.problem).with_subject(case_subject(sweep, case))
        if case.get("shaft_ei_n_m2") is not None:
            problem = problem.with_ei(case.get("shaft_ei_n_m2"))
        summary = ocp.solve(problem).summary()
    except CASE_ERRORS as exc:
        return exc
    return {k: summary.get(k) for k in OCP_OUTPUTS}


# ============================================================================================
# The results on disk: one CSV row per case, appended as tasks finish
# ============================================================================================
@lru_cache(maxsize=1)
def code_version() -> tuple[str, str]:
    """(package version, hash of what determines a row): the package's modules except the
    command line and the plots, and the CasADi and numpy versions (the compiled kernel is
    CasADi's C). A resume refuses rows written by another pair (:meth:`ResultStore.open`)."""
    try:
        version = importlib.metadata.version("golfswing_ocp")
    except importlib.metadata.PackageNotFoundError:
        version = "(not installed)"
    root = Path(__file__).resolve().parent
    h = hashlib.sha256(f"casadi {casadi.__version__}, numpy {np.__version__}".encode())
    for f in sorted(root.rglob("*.py")):
        rel = f.relative_to(root)
        if rel.parts[0] not in ("cli", "plots"):  # they draw and print rows, they do not make them
            h.update(rel.as_posix().encode() + b"\0" + f.read_bytes())
    return version, h.hexdigest()[:16]


class ResultStore:
    """``results.csv`` (one row per case), ``sweep.json`` (which sweep and which code they
    belong to) and ``sweep.lock`` (held by the one run writing into the folder)."""

    def __init__(self, out: str | Path, sweep: Sweep):
        self.dir = Path(out)
        self.path, self.manifest, self.lock = self.dir / RESULTS, self.dir / MANIFEST, self.dir / LOCK
        self.sweep = sweep
        self.columns = ["case_id", *sweep.axis_names, "status", *sweep.outputs, "error", "warnings"]
        self.warnings: list[str] = []
        self._lock_fd: int | None = None

    def open(self) -> dict[int, dict[str, Any]]:
        """Create the directory or check that it holds this sweep; the rows already there.

        Takes the folder's lock until :meth:`close`: a second run into the same folder would
        run every case again and write each row twice, so it is refused while this one runs."""
        self.dir.mkdir(parents=True, exist_ok=True)
        self._acquire()
        try:
            return self._open()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the folder's lock (the kernel releases it too when the process dies)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def _acquire(self) -> None:
        fd = os.open(self.lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise InputError(
                f"{self.dir}: another sweep is writing into it (process {holder} holds {self.lock}); "
                "two sweeps into one folder would run every case twice. Wait for it to finish "
                "(then rerun to resume), or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd

    def _open(self) -> dict[int, dict[str, Any]]:
        fp = self.sweep.fingerprint()
        version, code = code_version()
        if self.manifest.exists():
            doc = json.loads(self.manifest.read_text(encoding="utf-8"))
            if (doc.get("version"), doc.get("code")) != (version, code):
                raise InputError(
                    f"{self.dir}: its rows were written by golfswing_ocp "
                    f"{doc.get('version', '(an older version)')} (code {doc.get('code', 'unrecorded')}), "
                    f"this is golfswing_ocp {version} (code {code}); a resume would mix rows of two "
                    f"versions. Start afresh: remove {self.dir} (or choose another --out) and rerun"
                )
            if doc.get("fingerprint") != fp:
                raise InputError(
                    f"{self.dir}: holds results of another sweep ('{doc.get('name')}', fingerprint "
                    f"{doc.get('fingerprint')}, this one {fp}); choose another --out or remove it"
                )
        elif self.path.exists():
            raise InputError(f"{self.path}: results without {MANIFEST}; choose another --out")
        else:
            doc = {"format": "golfswing-sweep/1", "name": self.sweep.name, "fingerprint": fp,
                   "version": version, "code": code, "cases": self.sweep.n_cases,
                   "columns": self.columns}  # fmt: skip
            self.manifest.write_text(json.dumps(doc, indent=1), encoding="utf-8")
        if not self.path.exists():
            self._write(",".join(self.columns) + "\n")
        return {r["case_id"]: r for r in self.rows()}

    def append(self, rows: Sequence[dict[str, Any]]) -> None:
        """Append rows in one write, flushed to disk: a kill never leaves half a task."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        for r in rows:
            w.writerow([_fmt(r[c]) for c in self.columns])
        self._write(buf.getvalue())

    def _write(self, text: str) -> None:
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, text.encode("utf-8"))
            os.fsync(fd)
        finally:
            os.close(fd)

    def rows(self) -> list[dict[str, Any]]:
        """All rows, sorted by case id. A torn last line (a kill mid-write) is cut off, with a
        warning; its case is redone. Any other defect is an error naming the line."""
        raw = self.path.read_bytes()
        if raw and not raw.endswith(b"\n"):
            cut = raw.rfind(b"\n") + 1
            self.warnings.append(f"{self.path}: removed a torn last line (an interrupted write)")
            with self.path.open("r+b") as fh:
                fh.truncate(cut)
            raw = raw[:cut]
        lines = raw.decode("utf-8").splitlines()
        if not lines or lines[0] != ",".join(self.columns):
            raise InputError(f"{self.path}, line 1: header is not {','.join(self.columns)}")
        n_cases, out = self.sweep.n_cases, {}
        for lineno, fields in enumerate(csv.reader(lines[1:]), start=2):
            row = self._parse(fields, lineno)
            if not 0 <= row["case_id"] < n_cases:
                raise InputError(f"{self.path}, line {lineno}: case_id {row['case_id']} is not in the sweep")
            if row["case_id"] in out and out[row["case_id"]] != row:
                raise InputError(
                    f"{self.path}, line {lineno}: a second, different row for case {row['case_id']}"
                )
            out[row["case_id"]] = row
        return [out[k] for k in sorted(out)]

    def _parse(self, fields: list[str], lineno: int) -> dict[str, Any]:
        if len(fields) != len(self.columns):
            raise InputError(
                f"{self.path}, line {lineno}: {len(fields)} fields, expected {len(self.columns)}"
            )
        row: dict[str, Any] = {}
        for col, text in zip(self.columns, fields, strict=True):
            try:
                row[col] = _parse_value(col, text)
            except ValueError as exc:
                raise InputError(f"{self.path}, line {lineno}, column '{col}': {exc}") from exc
        if row["status"] not in ("ok", "failed"):
            raise InputError(f"{self.path}, line {lineno}, column 'status': {row['status']!r}")
        return row


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool | str):
        return str(v)
    if isinstance(v, int | np.integer):
        return str(int(v))
    return repr(float(v))  # round-trips exactly


def _parse_value(col: str, text: str) -> Any:
    if col == "case_id":
        return int(text)
    if col in ("status", "error", "warnings", "torque_profile"):
        return text
    return None if text == "" else float(text)


# ============================================================================================
# Running a sweep
# ============================================================================================
@dataclass
class SweepReport:
    """What a run did: case counts, speed, where the rows are, the summary."""

    cases: int
    done: int
    failed: int
    missing: int
    ran: int
    elapsed_s: float
    swings_per_s: float
    out: Path
    summary: dict[str, Any]
    lost: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return self.missing == 0

    def as_dict(self) -> dict[str, Any]:
        return {"cases": self.cases, "done": self.done, "failed": self.failed, "missing": self.missing,
                "ran": self.ran, "elapsed_s": self.elapsed_s, "swings_per_s": self.swings_per_s,
                "out": str(self.out), "lost_tasks": self.lost, "warnings": self.warnings,
                "summary": self.summary}  # fmt: skip


class _Progress:
    """cases done, failed, rate and ETA on one line of stderr (redrawn on a terminal)."""

    def __init__(self, stream: TextIO | None, total: int, already: int, failed: int, unit: str):
        self.stream, self.total, self.done, self.failed, self.unit = stream, total, already, failed, unit
        self.ran, self.start, self.shown, self.drawn = 0, time.perf_counter(), 0.0, (-1, -1)
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())

    def update(self, rows: Sequence[dict[str, Any]]) -> None:
        self.ran += len(rows)
        self.done += len(rows)
        self.failed += sum(r["status"] == "failed" for r in rows)
        now = time.perf_counter()
        if self.tty or now - self.shown >= 1.0 or self.done == self.total:
            self.shown = now
            self._draw(final=False)

    def _draw(self, final: bool) -> None:
        if self.stream is None:
            return
        elapsed = time.perf_counter() - self.start
        rate = self.ran / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        line = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} cases, "
                f"{self.failed} failed, {rate:.3g} {self.unit}/s, ETA "
                f"{'--' if math.isinf(eta) else f'{eta:.1f} s'}")  # fmt: skip
        self.drawn = (self.done, self.failed)
        end = "\n" if final or not self.tty else ""
        print(("\r" if self.tty else "") + line, end=end, file=self.stream, flush=True)

    def close(self) -> None:
        """The last line: redrawn unless it is already on screen."""
        if self.tty or self.shown == 0.0 or self.drawn != (self.done, self.failed):
            self._draw(final=True)


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    *,
    scheduler: str | Any | None = None,
    workers: int | None = None,
    progress: TextIO | None = None,
) -> SweepReport:
    """Run (or resume) ``sweep``, writing rows to ``out``; only cases without a row are run.

    Parameters
    ----------
    scheduler : a Dask scheduler address (``tcp://host:8786``) or a ``distributed.Client``;
        None runs locally.
    workers : locally, the threads of a simulation block (lane kernel threads compiled, CasADi
        map threads on the VM; default 2, the cores) or the processes of the OCP pool; on Dask,
        the threads inside each task (default 1: Dask's workers are the parallelism).
    progress : stream for the progress line (stderr in the CLI), None for silence.

    Everything that can refuse the run (Dask missing or unreachable, Dask workers of another
    code version, a folder of another sweep, version or run) does so before a file is written.
    With :data:`KILL_AFTER_ENV` set to k, the process kills itself after the k-th task's rows
    are written (a test hook).
    """
    kill_after = _kill_after()
    client = None if scheduler is None else dask_client(scheduler)  # before anything is written
    if scheduler is None and (sweep.job.kind == "ocp" or sweep.backend == "compiled") and find_compiler():
        cache_dir()  # an unusable build cache is one error before the folder is written, not per task
    store = ResultStore(out, sweep)
    try:
        if client is not None:
            check_workers(client)
        return _run(sweep, store, client, workers, progress, kill_after)
    finally:
        store.close()
        if client is not None and client is not scheduler:
            client.close()


def dask_client(scheduler: str | Any) -> Any:
    """A ``distributed.Client`` for ``scheduler`` (an address, or a client, returned as is);
    InputError if Dask is not installed or the scheduler cannot be reached."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise InputError("--scheduler needs Dask: pip install '.[cluster]'") from exc
    if isinstance(scheduler, Client):
        return scheduler
    try:
        return Client(scheduler, timeout="10s")
    except OSError as exc:
        raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc


def check_workers(client: Any) -> None:
    """Refuse a cluster whose workers run another code version than this process: their rows
    would mix two versions in one results.csv (the resume check cannot see them)."""
    here = code_version()
    try:
        theirs = client.run(code_version)
    except Exception as exc:  # e.g. a worker without the package: nothing of it would run
        raise InputError(f"the Dask workers cannot run golfswing_ocp: {_error_text(exc)}") from exc
    for worker, there in sorted(theirs.items()):
        if tuple(there) != here:
            raise InputError(
                f"Dask worker {worker} runs golfswing_ocp {there[0]} (code {there[1]}), this is "
                f"{here[0]} (code {here[1]}); its rows would mix two versions. Install the same "
                "version on every worker"
            )


def _kill_after() -> int | None:
    text = os.environ.get(KILL_AFTER_ENV, "")
    if not text:
        return None
    if not text.isdigit() or int(text) < 1:
        raise InputError(f"{KILL_AFTER_ENV} = {text!r}: must be a positive number of tasks")
    return int(text)


def _run(sweep: Sweep, store: ResultStore, client: Any, workers: int | None,
         progress: TextIO | None, kill_after: int | None) -> SweepReport:  # fmt: skip
    existing = store.open()
    cases = sweep.cases()
    pending = [c.case_id for c in cases if c.case_id not in existing]
    per_task = sweep.block if sweep.job.kind == "simulate" else 1
    tasks = [pending[i : i + per_task] for i in range(0, len(pending), per_task)]
    n_failed = sum(r["status"] == "failed" for r in existing.values())
    unit = "swings" if sweep.job.kind == "simulate" else "solves"
    bar = _Progress(progress, len(cases), len(existing), n_failed, unit)
    lost: list[str] = []
    t0 = time.perf_counter()

    written = 0

    def take(rows: Sequence[dict[str, Any]]) -> None:
        nonlocal written
        store.append(rows)
        bar.update(rows)
        written += 1
        if written == kill_after:
            os.kill(os.getpid(), signal.SIGKILL)

    try:
        if client is not None:
            _run_dask(sweep, tasks, client, workers or 1, take, lost)
        elif sweep.job.kind == "ocp":
            _run_pool(sweep, tasks, workers or 2, take, lost)
        else:
            _run_local(sweep, tasks, workers or 2, take, lost)
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    rows = store.rows()
    return SweepReport(
        cases=len(cases), done=len(rows), failed=sum(r["status"] == "failed" for r in rows),
        missing=len(cases) - len(rows), ran=bar.ran, elapsed_s=elapsed,
        swings_per_s=bar.ran / elapsed if elapsed > 0 and bar.ran else 0.0, out=store.dir,
        summary=summarize(sweep, rows), lost=lost, warnings=store.warnings,
    )  # fmt: skip


def _lost(task: Sequence[int], exc: BaseException) -> str:
    return f"cases {task[0]}..{task[-1]}: {_error_text(exc)}"  # type: ignore[arg-type]


def _run_local(sweep: Sweep, tasks, threads: int, take, lost: list[str]) -> None:
    for task in tasks:
        try:
            rows = run_task(sweep, task, threads)
        except CacheError:
            raise  # an unusable build cache fails every task alike: one error, not N lost tasks
        except Exception as exc:  # a broken task must not stop the others
            lost.append(_lost(task, exc))
            continue
        take(rows)


def _run_pool(sweep: Sweep, tasks, processes: int, take, lost: list[str]) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=processes) as pool:
        futures = {pool.submit(run_task, sweep, task, 1): task for task in tasks}
        for fut in as_completed(futures):
            try:
                take(fut.result())
            except CacheError:
                raise  # an unusable build cache fails every task alike: one error, not N lost tasks
            except Exception as exc:  # a lost worker costs only its task
                lost.append(_lost(futures[fut], exc))


def _run_dask(sweep: Sweep, tasks, client: Any, threads: int, take, lost: list[str]) -> None:
    from distributed import as_completed

    remote = client.scatter(sweep, broadcast=True)
    futures = {client.submit(run_task, remote, task, threads, pure=False): task for task in tasks}
    for fut in as_completed(futures):
        try:
            take(fut.result())
        except Exception as exc:  # a lost worker costs only its task
            lost.append(_lost(futures[fut], exc))


# ============================================================================================
# Summary: the population's spread and the best club of each golfer class
# ============================================================================================
def summarize(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Head-speed spread over the population and the best club per golfer class.

    A golfer class is one value of each *gridded* golfer axis; the random golfer axes are the
    population inside a class (the same draws for every club). A club is one combination of
    club-axis values. Clubs are compared on the same golfers: the class's draws for which every
    club with any success succeeded (``paired``); if there are none, each club's mean runs over
    its own successful cases (``paired`` False). Clubs without any success in the class are
    counted in ``clubs_never_ok``.
    """
    ok = [r for r in rows if r["status"] == "ok"]
    out: dict[str, Any] = {"cases": len(rows), "ok": len(ok), "failed": len(rows) - len(ok)}
    if not ok:
        return out | {"head_speed_m_s": None, "classes": []}
    v = np.array([r["head_speed_m_s"] for r in ok])
    q = np.percentile(v, [0, 10, 50, 90, 100])
    out["head_speed_m_s"] = {"min": q[0], "p10": q[1], "median": q[2], "p90": q[3], "max": q[4],
                             "mean": float(v.mean()), "std": float(v.std())}  # fmt: skip
    golfer = [a.name for a in sweep.axes if a.role == "golfer" and a.values is not None]
    club = [a.name for a in sweep.axes if a.role == "club"]
    all_clubs = set(_group(rows, club))
    classes = []
    for g_key, members in _group(ok, golfer).items():
        by_club = {c: {r["case_id"] % sweep.n_draws: r["head_speed_m_s"] for r in rs}
                   for c, rs in _group(members, club).items()}  # fmt: skip
        common = set.intersection(*(set(d) for d in by_club.values()))
        means = {c: float(np.mean([d[k] for k in (common or d)])) for c, d in by_club.items()}
        best, worst = max(means, key=means.get), min(means, key=means.get)
        classes.append({
            "golfer": dict(zip(golfer, g_key, strict=True)), "cases": len(members),
            "paired": bool(common), "golfers_compared": len(common),
            "clubs_never_ok": len(all_clubs - set(by_club)),
            "best_club": dict(zip(club, best, strict=True)), "best_head_speed_m_s": means[best],
            "worst_club": dict(zip(club, worst, strict=True)), "worst_head_speed_m_s": means[worst],
            "gain_percent": 100.0 * (means[best] / means[worst] - 1.0),
        })  # fmt: skip
    return out | {"classes": classes}


def _group(rows: Iterable[dict[str, Any]], keys: Sequence[str]) -> dict[tuple, list[dict[str, Any]]]:
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    return dict(sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0])))


def summary_table(summary: dict[str, Any]) -> str:
    """The summary as plain text: population spread, then one line per golfer class."""
    lines = [f"cases {summary['cases']}: {summary['ok']} ok, {summary['failed']} failed"]
    hs = summary.get("head_speed_m_s")
    if hs:
        lines.append(
            "head speed over the population (m/s): "
            + ", ".join(f"{k} {hs[k]:.3f}" for k in ("min", "p10", "median", "p90", "max", "mean", "std"))
        )
    if summary.get("classes"):
        lines.append("best club per golfer class (mean head speed over the class):")
        for c in summary["classes"]:
            who = ", ".join(f"{k}={_short(v)}" for k, v in c["golfer"].items()) or "everyone"
            best = ", ".join(f"{k}={_short(v)}" for k, v in c["best_club"].items()) or "the base club"
            basis = (f"same {_count(c['golfers_compared'], 'golfer')} for every club" if c["paired"]
                     else "unpaired: no golfer valid with every club")  # fmt: skip
            never = f"; {_count(c['clubs_never_ok'], 'club')} never valid" if c["clubs_never_ok"] else ""
            lines.append(f"  {who}: {best} -> {c['best_head_speed_m_s']:.3f} m/s "
                         f"(+{c['gain_percent']:.2f} % over the worst; {basis}{never})")  # fmt: skip
    return "\n".join(lines)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _short(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


# ============================================================================================
# Head speed over (arm mass x shaft EI): the data behind the pictures
# ============================================================================================
def head_speed_grid(
    sweep: Sweep, rows: Sequence[dict[str, Any]]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean head speed on the (arm mass x shaft EI) grid, over all other axes.

    Returns (arm masses, EIs, means[mass, EI], failed[mass, EI]). A cell's mean is taken only
    when every one of its cases succeeded, so that all cells average over the same golfers and
    heads; a cell with a failed case (no impact, outside the shaft model's validity) is NaN and
    counts its failures in ``failed``. Needs both axes as grids (``values`` or ``linspace``).
    """
    axes = {a.name: a for a in sweep.axes}
    for name in ("arm_mass_kg", "shaft_ei_n_m2"):
        if name not in axes or axes[name].values is None:
            raise InputError(f"sweep '{sweep.name}': the (arm mass x EI) grid needs a grid axis {name}")
    masses, eis = np.array(axes["arm_mass_kg"].values), np.array(axes["shaft_ei_n_m2"].values)
    total, count, failed = (np.zeros((masses.size, eis.size)) for _ in range(3))
    im, ie = {m: i for i, m in enumerate(masses)}, {e: i for i, e in enumerate(eis)}
    for r in rows:
        cell = im[r["arm_mass_kg"]], ie[r["shaft_ei_n_m2"]]
        if r["status"] == "ok":
            total[cell] += r["head_speed_m_s"]
            count[cell] += 1
        else:
            failed[cell] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return masses, eis, np.where((count > 0) & (failed == 0), total / count, np.nan), failed


def optimal_ei(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Which flex for which golfer: per arm mass, the EI of the highest mean head speed.

    ``ei_grid_n_m2`` is the best grid value; ``ei_refined_n_m2`` the vertex of the parabola in
    log EI through it and its two neighbours (None at the grid's edge: the optimum may lie
    beyond the swept range).
    """
    masses, eis, v, _ = head_speed_grid(sweep, rows)
    out = []
    for i, m in enumerate(masses):
        if np.all(np.isnan(v[i])):
            out.append({"arm_mass_kg": float(m), "ei_grid_n_m2": None, "ei_refined_n_m2": None,
                        "head_speed_m_s": None})  # fmt: skip
            continue
        j = int(np.nanargmax(v[i]))
        refined = None
        if 0 < j < eis.size - 1 and np.all(np.isfinite(v[i, j - 1 : j + 2])):
            x, y = np.log(eis[j - 1 : j + 2]), v[i, j - 1 : j + 2]
            a, b, _ = np.polyfit(x, y, 2)
            refined = float(np.exp(-b / (2 * a))) if a < 0 else None
        out.append({"arm_mass_kg": float(m), "ei_grid_n_m2": float(eis[j]), "ei_refined_n_m2": refined,
                    "head_speed_m_s": float(v[i, j])})  # fmt: skip
    return out
