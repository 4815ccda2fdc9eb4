"""The batch engine: lanes of swings through the chunk Function or the lane kernel until every
lane has hit or failed (:func:`run_lanes`), then their impacts and releases located inside their
steps, the results assembled, and the checks on a result's fields (clamped frequencies, shape
entries). :func:`golfswing_ocp.simulate.simulate` is its batch of one; the sweep's
``simulate_batch`` its batch of many."""


from __future__ import annotations

import math
import re
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from ..impact import ball_speed, tip_slope
from ..leanstep import LeanStep
from ..model import (
    Model,
    check_layout,
    check_state,
    club_moments,
    mass_margin_error,
)
from ..params import Club, Subject
from .events import impact_in_step, release_times
from .graph import (
    CHUNK,
    EVENT_MARGIN,
    EVENT_MARGIN_RATE,
    EVENT_POLAR,
    EVENT_POLAR_RATE,
    KERNEL_SPAN,
    LOCATE_FIELDS,
    SCALAR_LANES,
    SPLIT_LANES,
    BufferedFunction,
    TorqueFn,
    accumulator,
    buffered,
    chunk_function,
    compiled_lane_kernel,
    derive_step,
    locate_function,
    mapped,
    probe_function,
    start_function,
)
from .lanes import LaneInputs
from .result import SwingResult, ball_behind_error, no_impact_error, non_finite_error
from .stepcheck import clamped_omega, initial_state

__all__ = [
    "LANE_STEP",
    "advance_lanes",
    "run_lanes",
    "shape_warning",
]

#: map widths of a batch's running lanes: at most LANE_STEP - 1 padding lanes per chunk
LANE_STEP = 16


@dataclass
class _Run:
    """What stepping a batch leaves: the accumulators, the traces, the failures and the head's
    polar angle at the start of each lane; ``rows``: a single lane's states traced by the lane
    kernel straight into the rows 1, 2, ... of one array (row 0 left for the start state)."""

    Z: np.ndarray
    traces: list[list[np.ndarray]] | None
    non_finite: dict[int, tuple[float, float]]
    polar0: np.ndarray
    rows: np.ndarray | None = None


def advance_lanes(
    model: Model, x0: np.ndarray, P: np.ndarray, PD: np.ndarray, lean: LeanStep, inputs: LaneInputs,
    dt: float, n_max: int, ball: float, *, backend: str, threads: int, trace: bool, t0: float = 0.0,
) -> _Run:  # fmt: skip
    """The only simulation loop: chunks of all running lanes until each hits, fails or times out."""
    L, lanes = accumulator(model.nx, model.stiffening), x0.shape[0]
    Z = np.zeros((lanes, L.nz))
    polar0, y0, tau0, margin0 = buffered(mapped(start_function(model), lanes, 1))(x0.T, P)[0].T
    Z[:, L["x"]], Z[:, L["x_last"]] = x0, x0
    Z[:, L["polar"]], Z[:, L["reached"]], Z[:, L["k"]] = polar0, polar0, round(t0 / dt)
    Z[:, L["k_hit"]], Z[:, L["last"]], Z[:, L["m_last"]] = -1, np.where(margin0 > 0, 0, -1), margin0
    Z[:, L["peak_y"]], Z[:, L["peak_tau"]] = np.abs(y0), np.abs(tau0)
    if model.stiffening:
        Z[:, L["k_bad"]] = -1
    traces = [[] for _ in range(lanes)] if trace else None
    non_finite: dict[int, tuple[float, float]] = {}
    running = np.ones(lanes, dtype=bool)
    runners: dict[tuple[int, int], BufferedFunction] = {}
    done = 0
    kernel = compiled_lane_kernel(model, lean, lanes < SCALAR_LANES) if backend == "compiled" else None
    # one lane traced by the kernel: its states go straight into the rows of the result's x (a
    # copy of a swing's states costs a tenth of its kernel); untouched rows take no memory
    rows = np.empty((n_max + 2, model.nx)) if trace and lanes == 1 and kernel is not None else None
    while done < n_max and running.any():
        n = min(CHUNK if kernel is None else KERNEL_SPAN, n_max - done)
        idx = np.flatnonzero(running)  # lanes that hit drop out: no work after impact
        if kernel is not None:  # compiled: lanes as the inner, vectorised loop, stopping at events
            table, lane_group, scale = inputs.table(t0 + done * dt, dt, n, idx)
            end = np.ascontiguousarray(Z[idx].T)
            rest = [P[:, idx], PD[:, idx], np.full((1, idx.size), dt), np.full((1, idx.size), ball)]
            if rows is not None:
                states = rows[1 + done : 1 + done + n].reshape(n, model.nx, 1)
            else:
                states = np.empty((n, model.nx, idx.size)) if traces is not None else None
            kernel.run(end, table, lane_group, scale, rest, threads, states)
            end = end.T
            if traces is not None:
                for m, i in enumerate(idx):
                    traces[i].append(states[:, :, m])
        else:
            # each map width is built once per process (~40 ms compiled): widths in LANE_STEPs
            width = lanes if lanes <= LANE_STEP else LANE_STEP * math.ceil(idx.size / LANE_STEP)
            padded = np.concatenate([idx, np.full(width - idx.size, idx[-1])])
            if (n, width) not in runners:
                fn = chunk_function(model, n, backend, trace, lean)
                runners[n, width] = buffered(mapped(fn, width, min(threads, width)))
            run = runners[n, width]
            inputs.chunk(t0 + done * dt, dt, n, padded, out=run.args[1])
            (out,) = run(Z[padded].T, None, P[:, padded], PD[:, padded], np.full(width, dt),
                         np.full(width, ball), copy=False)  # fmt: skip
            out = out.reshape(width, -1, L.nz)[: idx.size]
            end = out[:, -1]
            if traces is not None:
                for m, i in enumerate(idx):
                    traces[i].append(out[m, :, L["x"]].copy())
        Z[idx] = end
        ok = np.isfinite(end[:, L["x"]]).all(axis=1)
        if not ok.all():  # the largest |input| of the chunk, for the message
            if kernel is not None:
                peak_u = np.abs(table).max(axis=(1, 2))[lane_group] * np.maximum(np.abs(scale), 1.0)
            else:
                peak_u = np.abs(run.args[1].reshape(width, -1)[: idx.size]).max(axis=1)
            for m in np.flatnonzero(~ok):
                non_finite[int(idx[m])] = (t0 + done * dt, float(peak_u[m]))
        go = ok & (end[:, L["k_hit"]] < 0)
        if model.stiffening:
            go &= end[:, L["k_bad"]] < 0
        running[idx] = go
        done += n
    return _Run(Z, traces, non_finite, polar0, rows)


def run_lanes(
    model: Model,
    subjects: Sequence[Subject],
    P: np.ndarray,
    *,
    torques: Sequence[TorqueFn] | None = None,
    wrist_torques: Sequence[TorqueFn | None] | None = None,
    dt: float,
    t_max: float,
    backend: str = "vm",
    threads: int = 1,
    trace: bool = False,
    modes: bool = True,
    check_shapes: bool = True,
) -> list[SwingResult | Exception]:
    """Simulate the lanes ``subjects`` (parameters ``P``, one column each) to impact, together.

    All lanes share the start state's layout, ``dt``, ``t_max`` and the ball angle of
    ``subjects[0].swing``. Each chunk of steps of all running lanes is one call of the chunk
    Function mapped over them (``threads`` CasADi threads), or compiled, of the lane kernel
    (a batch of ``threads * SPLIT_LANES`` lanes or more splits into one part per thread); the
    chunk tracks each lane's events in the graph, so Python only locates the impact and the
    release inside their steps, for all lanes at once.

    Parameters
    ----------
    torques, wrist_torques : per lane; default each subject's torque and no wrist torque.
    trace : keep each lane's states (``SwingResult.t``, ``x``, ``u`` from the start); without
        it they hold only the impact instant.
    modes : also report the natural frequencies (from ``P``).
    check_shapes : check that ``P`` holds the clubs' shapes and heads (what the tip slope and
        ball speed use, :func:`shape_warning`); False where ``P`` is ``parameter_vector`` of
        the subjects with any EI, as :func:`simulate` and the sweep build it.

    Returns
    -------
    Per lane, its :class:`SwingResult` or the exception :func:`simulate` raises for it
    (:class:`NoImpactError`, :class:`NonFiniteStateError`, ``ModelValidityError``).
    """
    ball, lanes = subjects[0].swing.ball_angle, len(subjects)
    torques = [s.torque for s in subjects] if torques is None else list(torques)
    wrist_torques = [None] * lanes if wrist_torques is None else list(wrist_torques)
    if backend == "compiled" and threads > 1 and lanes >= threads * SPLIT_LANES:
        # one part of the lanes per thread, each the whole engine on one kernel thread: the
        # kernel releases the GIL, so one part's Python (inputs, root finds, results) runs
        # while the other's kernel steps, instead of after both
        def part(idx: np.ndarray) -> list[SwingResult | Exception]:
            return run_lanes(model, [subjects[i] for i in idx], P[:, idx], torques=[torques[i] for i in idx],
                             wrist_torques=[wrist_torques[i] for i in idx], dt=dt, t_max=t_max,
                             backend=backend, threads=1, trace=trace, modes=modes,
                             check_shapes=check_shapes)  # fmt: skip

        with ThreadPoolExecutor(threads) as pool:
            return [r for rows in pool.map(part, np.array_split(np.arange(lanes), threads)) for r in rows]
    check_layout(model.layout, P[:, 0], "the parameter vectors P (a column per lane)")
    x0 = np.stack([initial_state(s) for s in subjects])
    check_state(model.layout, x0.T, f"the start state of subject {subjects[0].name!r}")
    inputs = LaneInputs(torques, wrist_torques)
    lean, PD = derive_step(model, P)
    PD = PD.reshape(lean.n_pd, lanes)
    n_max = int(math.ceil(t_max / dt - 1e-9))
    run = advance_lanes(model, x0, P, PD, lean, inputs, dt, n_max, ball,
                   backend=backend, threads=threads, trace=trace)  # fmt: skip
    L, Z = accumulator(model.nx, model.stiffening), run.Z
    out: list[SwingResult | Exception | None] = [None] * lanes
    for i, s in enumerate(subjects):
        if model.stiffening and Z[i, L["k_bad"]] >= 0:
            out[i] = mass_margin_error(s.name, Z[i, L["k_bad"]] * dt, Z[i, L["margin_bad"]], Z[i, L["y_bad"]],
                                       model.kinematics)  # fmt: skip
        elif i in run.non_finite:
            t_fail, peak = run.non_finite[i]
            out[i] = non_finite_error(s.name, t_fail, dt=dt, peak_torque=peak)
        elif Z[i, L["k_hit"]] < 0:
            out[i] = no_impact_error(s.name, ball, t_max, Z[i, L["reached"]])
    for i in np.flatnonzero(run.polar0 >= ball):  # the first step would "hit", at rest
        out[i] = ball_behind_error(subjects[i], float(run.polar0[i]))
    hit = np.array([i for i in range(lanes) if out[i] is None], dtype=int)
    if hit.size:
        finished = _impacts(model, subjects, P, PD, lean, inputs, run, hit, dt, ball, backend=backend,
                            threads=threads, modes=modes, check_shapes=check_shapes)  # fmt: skip
        for i, result in zip(hit, finished, strict=True):
            out[i] = result
    return out  # type: ignore[return-value]


def _impacts(model, subjects, P, PD, lean, inputs, run: _Run, hit, dt, ball, *, backend, threads, modes,
             check_shapes):  # fmt: skip
    """The impact and the release inside their steps, for all lanes that hit; their results."""
    L, Z, nh = accumulator(model.nx, model.stiffening), run.Z[hit], hit.size
    k_hit = Z[:, L["k_hit"]].astype(int)
    # the root finds are mapped over all the batch's lanes, whichever hit: one map width per
    # batch size (mapping a compiled Function costs far more than a probe: `golfswing bench`),
    # the others compute throw-away steps
    width = len(subjects)
    lanes = np.concatenate([hit, np.full(width - nh, hit[0])])
    located = None
    if backend == "compiled":
        located = _located_in_graph(model, lean, inputs, Z, P, PD, hit, lanes, dt, ball)
    if located is None:  # a torque the graph does not hold, or the virtual machine
        located = _located_by_probes(model, lean, inputs, Z, P, PD, lanes, k_hit, dt, ball, backend)
    h_hit, x_hit, at_hit, release = located
    t_hit = k_hit * dt + h_hit
    speed_hit, y_hit, tau_hit = at_hit[:, 2:5].T
    omega = clamped_omega(model, P[:, hit]) if modes else np.zeros((nh, 0))
    for m, i in enumerate(hit):
        s = subjects[i]
        shapes_differ = _shape_entries_differ(model, s, P[:, i]) if check_shapes else ()
        if run.traces is not None:  # the grid states 0..k_hit, then the impact state
            n = k_hit[m] + 1
            t = np.empty(n + 1)
            t[:n], t[n] = dt * np.arange(n), t_hit[m]
            if run.rows is not None:  # the kernel's states are x's rows already
                x = run.rows[: n + 1]
            else:
                x, rows = np.empty((n + 1, model.nx)), 1
                for piece in run.traces[i]:
                    take = min(len(piece), n - rows)
                    x[rows : rows + take], rows = piece[:take], rows + take
            x[0], x[n] = initial_state(s), x_hit[m]
        else:
            t, x = np.array([t_hit[m]]), x_hit[m][None, :]
        u = inputs.at(int(i), t)
        speed = float(speed_hit[m])
        yield SwingResult(
            subject=s.name,
            t=t,
            x=x,
            u=u,
            p=P[:, i].copy(),
            impact_time=float(t_hit[m]),
            head_speed=speed,
            release_time=None if math.isnan(release[m]) else float(release[m]),
            peak_tip_deflection=float(max(Z[m, L["peak_y"]], abs(y_hit[m]))),
            omega=omega[m],
            peak_stopper_torque=float(max(Z[m, L["peak_tau"]], abs(tau_hit[m]))),
            meta={"dt": dt, "backend": backend, "contact": model.contact},
            tip_deflection_impact=float(y_hit[m]),
            # the slope needs the shapes' phi_i'(L), the ball speed the head's mass: the club's,
            # valid only while p describes the club's shapes and head (any EI, damping, wrist)
            tip_slope_impact=math.nan if shapes_differ else tip_slope(s.club, x_hit[m]),
            ball_speed=math.nan if shapes_differ else ball_speed(speed, s.club),
            warnings=(shape_warning(s.name, shapes_differ),) if shapes_differ else (),
        )


def _located_in_graph(model, lean, inputs, Z, P, PD, hit, lanes, dt, ball):
    """The impacts and releases of the lanes ``hit`` (accumulators ``Z``) by one call of the
    compiled root finds (:func:`~golfswing_ocp.swing.graph.locate_function`): (h_hit, x_hit,
    events at it, release times); None where a lane's torque is no trapezoid or a root find
    did not converge (the probe route then runs, and raises)."""
    shapes = inputs.trapezoids(hit)
    if shapes is None:
        return None
    L, nh, width = accumulator(model.nx, model.stiffening), hit.size, lanes.size
    z = Z[:, L.columns(LOCATE_FIELDS)]
    if width > nh:  # the other lanes repeat the first (throw-away root finds)
        pad = np.concatenate([np.arange(nh), np.zeros(width - nh, dtype=int)])
        z, shapes = z[pad], shapes[pad]
    locate = buffered(mapped(locate_function(model, lean), width, 1))
    h_hit, x_hit, events, release, done = locate(z.T, P[:, lanes], PD[:, lanes], dt, ball, shapes.T)
    if not done[:nh].all():
        return None
    return h_hit[:nh, 0], x_hit[:nh], events[:nh], release[:nh, 0]


def _located_by_probes(model, lean, inputs, Z, P, PD, lanes, k_hit, dt, ball, backend):
    """:func:`_located_in_graph` from Python: :func:`impact_in_step` and :func:`release_times`,
    each iteration one call of the probe mapped over ``lanes``."""
    L, nh, width = accumulator(model.nx, model.stiffening), k_hit.size, lanes.size
    x_k = Z[:, L["x"]]
    # serial: CasADi's thread map costs more per lane and call than the probe itself
    probe = buffered(mapped(probe_function(model, backend, lean), width, 1))
    args = probe.args
    args[2][:], args[3][:] = P[:, lanes].ravel(order="F"), PD[:, lanes].ravel(order="F")

    def partial(sel: np.ndarray, X: np.ndarray, k: np.ndarray, h: np.ndarray):
        """Partial steps of lengths h from the states X at steps k, for the lanes sel of hit;
        the other lanes compute a throw-away step from the start state of the first."""
        if sel.size == width:  # every lane, in order (each single swing): nothing to pad
            Xf, kf, hf = X, k, h
        else:
            Xf, kf, hf = np.tile(x_k[:1], (width, 1)), np.zeros(width, dtype=int), np.zeros(width)
            Xf[sel], kf[sel], hf[sel] = X, k, h
        # straight into the bound buffers: C order of (lanes, ...) is CasADi's column-major
        args[0][:], args[1][:], args[4][:] = Xf.ravel(), inputs.partial(lanes, kf, hf, dt).ravel(), hf
        x_next, events = probe(None, None, None, None, None, copy=False)
        return (x_next, events) if sel.size == width else (x_next[sel], events[sel])

    every, seen = np.arange(nh), {}

    def impact_after(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        seen["x"], seen["events"] = partial(every, x_k, k_hit, h)
        return seen["events"][:, EVENT_POLAR], seen["events"][:, EVENT_POLAR_RATE]

    h_hit = impact_in_step(impact_after, Z[:, L["phi_k"]], Z[:, L["phi_1"]], ball, dt)
    x_hit, at_hit = seen["x"].copy(), seen["events"].copy()  # newton_lanes ends at its roots
    t_hit = k_hit * dt + h_hit
    margin_hit = at_hit[:, EVENT_MARGIN]
    last = np.where(margin_hit > 0, k_hit + 1, Z[:, L["last"]].astype(int))
    x_last = Z[:, L["x_last"]]

    def margin_after(sel: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        events = partial(sel, x_last[sel], last[sel], h)[1]
        return events[:, EVENT_MARGIN], events[:, EVENT_MARGIN_RATE]

    # a contact that ends inside the impact step: the impact state's margin is the far end
    m_next = np.where(last == k_hit, margin_hit, Z[:, L["m_next"]])
    release = release_times(last, k_hit, t_hit, margin_after, (Z[:, L["m_last"]], m_next), dt)
    return h_hit, x_hit, at_hit, release



def _shape_entries_differ(model: Model, subject: Subject, p: np.ndarray) -> tuple[str, ...]:
    """The entries of ``p`` that the club's shapes and head fix (all of the club's but its EI and
    modal damping) and that ``p`` changes: the tip slope and the ball speed of a result use the
    club's shapes and head, so they hold only where ``p`` agrees with them."""
    names, index, values, tol = _shape_reference(model, replace(subject.club, EI=1.0))
    p = np.asarray(p)
    if index.size and (index.max() >= p.size or (index < 0).any()):  # another layout than the club's
        return tuple(n for n, i in zip(names, index, strict=True) if i < 0 or i >= p.size)
    bad = np.flatnonzero(np.abs(p[index] - values) > tol)
    return tuple(names[i] for i in bad)


@lru_cache(maxsize=64)
def _shape_reference(model: Model, unit_club: Club) -> tuple[tuple[str, ...], np.ndarray, ...]:
    """The shape entries of a club (at unit stiffness: the solve the tip slope uses too), their
    indices in ``p``, values and tolerances: 1e-6 of the largest entry of the same matrix or
    vector, so a matrix's near-zero entries (a tapered shaft's k12) compare at its scale (a
    tapered shaft's mode solve repeats to ~1e-8 of it across EI: the same shapes)."""
    ref = club_moments(unit_club)
    family = {name: re.sub(r"\d", "", name) for name in ref}
    scale: dict[str, float] = {}
    for name, value in ref.items():
        scale[family[name]] = max(scale.get(family[name], 0.0), abs(value))
    names = tuple(n for n in ref if n != "EI" and family[n] != "d")
    where = {name: i for i, name in enumerate(model.param_names)}
    index = np.array([where.get(n, -1) for n in names])  # -1: the model has no such entry
    values = np.array([ref[n] for n in names])
    return names, index, values, np.array([1e-6 * scale[family[n]] for n in names])


def shape_warning(name: str, entries: Sequence[str]) -> str:
    """Why a result has no tip slope and ball speed: ``p`` changed what the club's shapes fix."""
    return (
        f"{name}: the parameter vector changes {', '.join(entries)}, which the club's mode shapes "
        "and head fix: its tip slope and ball speed (from the club's shapes and head mass) are "
        "not those of the parameters simulated, so they are reported as NaN"
    )
