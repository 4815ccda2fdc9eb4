"""The sweep file: its schema (:func:`load_sweep`, strict: file, line and key in every error)
and its expansion into numbered cases (:meth:`Sweep.cases`, :meth:`Sweep.case`)."""

from __future__ import annotations

import hashlib
import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..params import (
    ProblemFileError,
    Subject,
    TableReader,
    TorqueProfile,
    find_problem,
    load_club,
    load_subject,
    open_problem,
    problems_dir,
)
from ..shipped import find_toml

#: The axes a sweep may vary: name -> (role, lower limit rule). ``golfer`` axes describe who
#: swings, ``club`` axes what is swung; the summary ranks clubs within golfer classes.
#: ``shaft_ei_n_m2`` of a tapered shaft ([shaft.profile]) is its length-mean EI: the axis scales
#: the whole EI(x) profile by value / mean, which leaves the mode shapes as they are (so
#: :func:`case_parameters` solves them once) and scales every frequency by sqrt(value / mean).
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
DEFAULT_BLOCK = 512  # cases per batch call: amortises Python's per-chunk work, bounds memory
#: Default bound on a sweep's case count ([execution] max_cases raises it). The case list, the
#: fingerprint and the resume bookkeeping hold every case in memory (about 1 KB each), and a row
#: costs ~0.25 ms of CPU (simulation) or ~5 s (OCP): 1e6 cases are ~1 GB and ~2 min to hours.
MAX_CASES = 1_000_000
#: Measured costs the bound's message states (docs/sweep.md: bench_sweep, ocp_flex.toml).
BYTES_PER_CASE, SWINGS_PER_S, S_PER_SOLVE = 1_000, 4_000.0, 5.0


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
    from ..ocp import load_problem

    loaded = load_problem(problem)
    try:
        loaded.with_subject(base)
    except InputError as exc:
        raise top.error("subject", f"cannot be the subject of the OCP problem {problem}: {exc}") from exc


def load_sweep(path: str | Path) -> Sweep:
    """Read a sweep file. Every defect raises :class:`ProblemFileError` naming file, line, key.

    ``path`` may be a shipped sweep's name (``golfswing list sweeps``).

    Parameters
    ----------
    path : str or Path
        A shipped sweep's name or the path of a sweep file; its subject, club and OCP problem
        are found relative to it.

    Returns
    -------
    Sweep
        The base subject, job, axes, outputs and execution options; :meth:`Sweep.cases` expands
        them into numbered cases.

    Raises
    ------
    ProblemFileError
        The file is missing or not a sweep file, a key is missing, mistyped or out of range, the
        axes would make more than ``max_cases`` cases, or the OCP problem of an ``ocp`` job
        cannot take the sweep's subject (the message names the file, line and key).

    Examples
    --------
    >>> from golfswing_ocp import load_sweep
    >>> sweep = load_sweep("demo")   # problems/sweeps/demo.toml: 3 arm masses x 4 shafts
    >>> sweep.job.kind, [axis.name for axis in sweep.axes], len(sweep.cases())
    ('simulate', ['arm_mass_kg', 'shaft_ei_n_m2'], 12)
    """
    top = open_problem(path, "a sweep file", reader=_SweepReader, find=find_toml)  # by name from any folder
    path = top.path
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

