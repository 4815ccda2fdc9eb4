"""The CasADi Functions a swing runs: the stage inputs of RK4 steps, the event step that carries
each lane's events in the graph (:class:`ChunkAccumulator`), the chunk Function (``mapaccum``
over steps), the in-step probe, the in-step root finds in one call (:func:`locate_function`),
the compiled lane kernel (:mod:`golfswing_ocp.lanekernel`), the backends (CasADi's virtual
machine or compiled C) and, from :mod:`golfswing_ocp.buffers`, the per-thread buffered calls."""


from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from functools import lru_cache

import casadi as ca
import numpy as np

from ..buffers import BufferedFunction, buffered
from ..leanstep import LeanStep, derive_for, lean_step
from ..model import (
    MASS_MARGIN_MIN,
    NU,
    Model,
    rk4,
)
from ..params import TorqueProfile
from .events import (
    IMPACT_RTOL,
    IMPACT_XTOL,
    RELEASE_RTOL,
    RELEASE_XTOL,
    GraphOps,
    impact_guess,
    newton_function,
    release_guess,
)

__all__ = [
    "BufferedFunction",
    "CHUNK",
    "ChunkAccumulator",
    "EVENT_MARGIN",
    "EVENT_MARGIN_RATE",
    "EVENT_POLAR",
    "EVENT_POLAR_RATE",
    "KERNEL_SPAN",
    "SCALAR_LANES",
    "SPLIT_LANES",
    "STAGE_FRACTIONS",
    "TRACE_STRIDE",
    "TRAPEZOID_SIZE",
    "TorqueFn",
    "accumulator",
    "buffered",
    "chunk_function",
    "compiled_lane_kernel",
    "derive_step",
    "locate_function",
    "mapped",
    "on_backend",
    "probe_function",
    "stage_inputs",
    "stage_times",
    "start_function",
    "trapezoid_shape",
    "trapezoid_torque",
]

TorqueFn = Callable[[np.ndarray], np.ndarray]
CHUNK = 500  # steps per mapaccum call: 50 ms of swing at the paper's dt

STAGE_FRACTIONS = np.array([0.0, 0.5, 1.0])


@lru_cache(maxsize=16)
def _step_grid(dt: float, n: int) -> np.ndarray:
    """The 3n stage times of n steps of dt from 0: dt k + (0, dt/2, dt) for k < n."""
    grid = (dt * np.arange(n))[:, None] + np.multiply.outer(dt, STAGE_FRACTIONS)[None, :]
    grid = grid.ravel()
    grid.flags.writeable = False  # shared by every chunk of this size
    return grid


def stage_times(t0: float | np.ndarray, dt: float, n: int, h: float | np.ndarray | None = None) -> np.ndarray:
    """The RK4 stage times t, t+h/2, t+h of ``n`` steps of ``dt`` from ``t0`` (h defaults to dt).

    Scalars give the 3n times of one swing; arrays ``t0`` and ``h`` of one entry per lane (with
    ``n = 1``) give one row of 3 times per lane, computed by the same operations.
    """
    if h is None and np.ndim(t0) == 0:  # a chunk of one swing: one sum on the cached grid
        return t0 + _step_grid(dt, n)
    steps = dt * np.arange(n)
    offsets = np.multiply.outer(dt if h is None else np.asarray(h), STAGE_FRACTIONS)
    starts = np.asarray(t0)[..., None] + steps
    ts = starts[..., :, None] + offsets[..., None, :]
    return ts.reshape(*np.shape(t0), 3 * n)


def stage_inputs(
    tau1: TorqueFn, tau2: TorqueFn | None, t0: float, dt: float, n: int, h: float | None = None
) -> np.ndarray:
    """Inputs at the RK4 stage times t, t+h/2, t+h of ``n`` steps: a 2 x 3n matrix."""
    ts = stage_times(t0, dt, n, h)
    u = np.zeros((2, ts.size))
    u[0] = tau1(ts)
    if tau2 is not None:
        u[1] = tau2(ts)
    return u


# --------------------------------------------------------------------------------------------
# The chunk Function: RK4 steps with the events tracked inside the graph
# --------------------------------------------------------------------------------------------
class ChunkAccumulator:
    """The per-lane accumulator ``z`` that the chunk Function carries from step to step.

    ``x`` the state at step ``k``, held from the start of the step that crosses the ball angle
    (``k_hit``, -1 before); ``polar``, ``wraps`` the head's polar angle (wrapped) and the
    multiple of 2 pi that unwraps it; ``phi_k`` and ``phi_1`` the unwrapped angle at the start
    and the end of step ``k_hit``; ``last`` and ``x_last`` the last state in contact with the
    stopper before it (-1: none), ``m_last`` its stopper margin and ``m_next`` the margin of the
    state after it (the in-step root finds start from these ends' values); ``peak_y``,
    ``peak_tau`` the largest ``|tip deflection|`` and ``|stopper torque|`` before it; ``reached`` the
    furthest unwrapped angle; with stiffening ``k_bad``, ``margin_bad``, ``y_bad``: the first
    state whose mass-matrix margin is below :data:`~golfswing_ocp.model.MASS_MARGIN_MIN`.
    """

    def __init__(self, nx: int, stiffening: bool):
        sizes = {"x": nx, "polar": 1, "wraps": 1, "k": 1, "k_hit": 1, "phi_k": 1, "phi_1": 1,
                 "last": 1, "x_last": nx, "m_last": 1, "m_next": 1, "peak_y": 1, "peak_tau": 1,
                 "reached": 1}  # fmt: skip
        if stiffening:
            sizes |= {"k_bad": 1, "margin_bad": 1, "y_bad": 1}
        self.slices, k = {}, 0
        for key, size in sizes.items():
            self.slices[key] = slice(k, k + size) if size > 1 or key.startswith("x") else k
            k += size
        self.nz, self.stiffening = k, stiffening
        self._columns: dict[tuple[str, ...], np.ndarray] = {}

    def __getitem__(self, key: str) -> slice | int:
        return self.slices[key]

    def columns(self, keys: tuple[str, ...]) -> np.ndarray:
        """The indices of the entries ``keys`` in ``z``, in that order (built once per ``keys``)."""
        if keys not in self._columns:
            every = np.arange(self.nz)
            self._columns[keys] = np.concatenate([np.atleast_1d(every[self.slices[k]]) for k in keys])
        return self._columns[keys]


@lru_cache(maxsize=8)
def accumulator(nx: int, stiffening: bool) -> ChunkAccumulator:
    """The :class:`ChunkAccumulator` of a state size and shaft, built once (read-only; a build
    costs as much as a swing's root finds, and the engine asks for it several times a swing).

    Parameters
    ----------
    nx : int
        The state size.
    stiffening : bool
        Whether the shaft stiffens (the entries of the first invalid state).

    Returns
    -------
    ChunkAccumulator
        Shared between callers: never changed.
    """
    return ChunkAccumulator(nx, stiffening)


@lru_cache(maxsize=16)
def _event_step(model: Model, lean: LeanStep) -> ca.Function:
    """``(z, U, p, pd, h, ball) -> z_next``: one lean RK4 step and the event bookkeeping."""
    L = ChunkAccumulator(model.nx, model.stiffening)
    z, U = ca.SX.sym("z", L.nz), ca.SX.sym("U", NU, 3)
    p, pd = ca.SX.sym("p", model.step.size_in(2)), ca.SX.sym("pd", lean.n_pd)
    h, ball = ca.SX.sym("h"), ca.SX.sym("ball")
    x, k = z[L["x"]], z[L["k"]]
    x1 = lean.step(x, U, pd, h)
    _, _, polar1, y1 = model.head(x1, p)
    tau1, margin1 = model.stopper(x1, p)
    dd = polar1 - z[L["polar"]]  # atan2 jumps by 2 pi where the head passes the -x axis
    wraps1 = z[L["wraps"]] + 2 * math.pi * ((dd < -math.pi) - (dd > math.pi))
    phi, phi1 = z[L["polar"]] + z[L["wraps"]], polar1 + wraps1
    running = z[L["k_hit"]] < 0
    if model.stiffening:
        running = ca.logic_and(running, z[L["k_bad"]] < 0)
    hit = ca.logic_and(running, phi1 >= ball)
    pre = ca.logic_and(running, ca.logic_not(hit))  # x1 is a state before the impact
    contact = ca.logic_and(pre, margin1 > 0)
    left = ca.logic_and(ca.logic_and(pre, margin1 <= 0), z[L["last"]] == k)  # x is x_last
    new = {
        # x stays at the start of the crossing step, where the in-step root find starts
        "x": ca.if_else(pre, x1, x), "polar": polar1, "wraps": wraps1, "k": k + 1,
        "k_hit": ca.if_else(hit, k, z[L["k_hit"]]), "phi_k": ca.if_else(hit, phi, z[L["phi_k"]]),
        "phi_1": ca.if_else(hit, phi1, z[L["phi_1"]]),
        "last": ca.if_else(contact, k + 1, z[L["last"]]),
        "x_last": ca.if_else(contact, x1, z[L["x_last"]]),
        "m_last": ca.if_else(contact, margin1, z[L["m_last"]]),
        "m_next": ca.if_else(left, margin1, z[L["m_next"]]),
        "peak_y": ca.if_else(pre, ca.fmax(z[L["peak_y"]], ca.fabs(y1)), z[L["peak_y"]]),
        "peak_tau": ca.if_else(pre, ca.fmax(z[L["peak_tau"]], ca.fabs(tau1)), z[L["peak_tau"]]),
        "reached": ca.fmax(z[L["reached"]], phi1),  # read only where there was no impact
    }  # fmt: skip
    if model.stiffening:
        margin = model.mass_margin(x1, p)
        bad = ca.logic_and(pre, margin < MASS_MARGIN_MIN)
        new |= {"k_bad": ca.if_else(bad, k + 1, z[L["k_bad"]]),
                "margin_bad": ca.if_else(bad, margin, z[L["margin_bad"]]),
                "y_bad": ca.if_else(bad, y1, z[L["y_bad"]])}  # fmt: skip
    z1 = ca.vertcat(*new.values())
    return ca.Function("swing_event_step", [z, U, p, pd, h, ball], [z1], {"cse": True})


@lru_cache(maxsize=16)
def _drag_step(model: Model) -> LeanStep:
    """A model with air drag steps on the graph's own ``Model.f`` with ``pd = p``: the lean step's
    hand-worked terms (:mod:`golfswing_ocp.leanstep`) have no drag, and the drag's quadrature
    dominates the step's cost anyway."""
    p = ca.SX.sym("p", model.layout.n_params)
    x, u, U, h = ca.SX.sym("x", model.nx), ca.SX.sym("u", NU), ca.SX.sym("U", NU, 3), ca.SX.sym("h")
    derive = ca.Function("swing_derive", [p], [p], ["p"], ["pd"], {"cse": True})
    f = ca.Function("swing_lean_f", [x, u, p], [model.f(x, u, p)], ["x", "u", "pd"], ["xdot"], {"cse": True})
    step = ca.Function("swing_lean_rk4", [x, U, p, h], [rk4(model.f, x, U, p, h, paired=True)],
                       ["x", "U", "pd", "h"], ["x_next"], {"cse": True})  # fmt: skip
    return LeanStep(derive, f, step, True, False, (("p", 0, p.numel()),))


def _step_of(model: Model) -> LeanStep:
    """The step the engine takes for ``model``: the lean step, or with drag the graph's own."""
    return lean_step(model, turned=True) if model.drag is None else _drag_step(model)


def derive_step(model: Model, p: np.ndarray) -> tuple[LeanStep, np.ndarray]:
    """:func:`~golfswing_ocp.leanstep.derive_for`, with drag the graph's step and ``pd = p``."""
    if model.drag is None:
        return derive_for(model, p)
    return _drag_step(model), np.array(p, dtype=float, copy=True)


def _variant(lean: LeanStep) -> str:
    """The lean step's variant in a Function's name: with gravity or without, diagonal or not."""
    return ("_g" if lean.gravity else "") + ("_d" if lean.diagonal else "")


#: steps per inner mapaccum of a chunk that returns only its end (the sweep's lanes): the
#: trajectory of CHUNK steps is never stored, only every TRACE_STRIDE-th accumulator
TRACE_STRIDE = 50


@lru_cache(maxsize=32)
def chunk_function(
    model: Model, n: int, backend: str, trace: bool = True, lean: LeanStep | None = None
) -> ca.Function:
    """``n`` RK4 steps of one lane with its events: ``(z0, U, p, pd, h, ball) -> Z``.

    ``Z`` holds the accumulator (:class:`ChunkAccumulator`) after each step (``trace``), or after every
    :data:`TRACE_STRIDE`-th one (``n`` a multiple of it); its last column is the chunk's end.
    """
    lean = _step_of(model) if lean is None else lean
    step = _event_step(model, lean)
    name = f"swing_chunk_{model.contact}_{_shaft_tag(model)}_{n}"
    name += f"{'_t' if trace else ''}{_variant(lean)}"
    if trace or n % TRACE_STRIDE:
        fn = step.mapaccum(name, n)
    else:
        inner = step.mapaccum(f"{name}_in", TRACE_STRIDE)
        args = inner.mx_in()
        last = ca.Function(f"{name}_end", args, [inner.call(args)[0][:, -1]])
        fn = last.mapaccum(name, n // TRACE_STRIDE)
    # p, pd, h and ball are declared once per chunk, not stacked per step as mapaccum's are
    z0, p = ca.MX.sym("z0", step.size_in(0)), ca.MX.sym("p", step.size_in(2))
    pd, h, ball = ca.MX.sym("pd", step.size_in(3)), ca.MX.sym("h"), ca.MX.sym("ball")
    U = ca.MX.sym("U", *fn.size_in(1))
    out = ca.Function(name, [z0, U, p, pd, h, ball], [fn(z0, U, p, pd, h, ball)],
                      ["z0", "U", "p", "pd", "h", "ball"], ["Z"])  # fmt: skip
    return on_backend(out, backend)


def _shaft_tag(model: Model) -> str:
    """The shaft options in a generated function's name: ``2``, ``2s``, ``2s4`` (fourth order),
    ``2sa`` (air drag)."""
    lay = model.layout
    tags = ("s" if lay.stiffening else "") + ("4" if lay.fourth_order else "") + ("a" if lay.aero else "")
    return f"{lay.n_modes}{tags}"


def on_backend(fn: ca.Function, backend: str) -> ca.Function:
    """``fn`` itself for ``'vm'``; its generated C (-O3, cached build) for ``'compiled'``."""
    if backend == "vm":
        return fn
    if backend == "compiled":
        from ..cbuild import compile_function

        return compile_function(fn)
    raise ValueError(f"backend must be 'vm' or 'compiled', got {backend!r}")


@lru_cache(maxsize=16)
def _event_rates(model: Model, lean: LeanStep) -> ca.Function:
    """``(x, u, p, pd) -> (d polar / dt, d margin / dt)`` along the dynamics at the state ``x``."""
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", NU)
    p, pd = ca.SX.sym("p", model.step.size_in(2)), ca.SX.sym("pd", lean.n_pd)
    _, _, polar, _ = model.head(x, p)
    _, margin = model.stopper(x, p)
    rates = ca.jtimes(ca.vertcat(polar, margin), x, lean.f(x, u, pd))
    return ca.Function("swing_event_rates", [x, u, p, pd], [rates], {"cse": True})


#: where the probe's events (:func:`probe_function`) hold the polar angle and the stopper margin,
#: and their rates (the Newton slopes of the in-step root finds): entries of the events vector,
#: not of the state (whose indices are the model's :class:`~golfswing_ocp.model.Layout`)
EVENT_POLAR, EVENT_MARGIN, EVENT_POLAR_RATE, EVENT_MARGIN_RATE = 0, 1, 5, 6


@lru_cache(maxsize=16)
def probe_function(model: Model, backend: str = "vm", lean: LeanStep | None = None) -> ca.Function:
    """A partial lean RK4 step and the event functions at its end, in one call:
    ``(x, U, p, pd, h) -> (x_next, events)``, events = (polar angle, stopper margin, the head's
    speed, tip deflection, stopper torque, and the rates of the polar angle and the margin
    along the dynamics, the Newton slopes of the in-step root finds)."""
    return on_backend(_probe(model, _step_of(model) if lean is None else lean), backend)


@lru_cache(maxsize=16)
def _probe(model: Model, lean: LeanStep) -> ca.Function:
    """:func:`probe_function` in CasADi's virtual machine (what its compiled C is generated from)."""
    x, p, h = ca.MX.sym("x", model.nx), ca.MX.sym("p", model.step.size_in(2)), ca.MX.sym("h")
    pd, U = ca.MX.sym("pd", lean.n_pd), ca.MX.sym("U", NU, 3)
    x_next = lean.step(x, U, pd, h)
    _, v_head, polar, y_tip = model.head(x_next, p)
    tau_stop, margin = model.stopper(x_next, p)
    rates = _event_rates(model, lean)(x_next, U[:, 2], p, pd)
    events = ca.vertcat(polar, margin, ca.norm_2(v_head), y_tip, tau_stop, rates)
    name = f"swing_probe_{_shaft_tag(model)}{_variant(lean)}"
    return ca.Function(name, [x, U, p, pd, h], [x_next, events])


def trapezoid_torque(t: ca.SX | ca.MX, shape: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """The trapezoid shoulder torque at ``t`` in the graph, ``shape`` = :func:`trapezoid_shape`:
    :class:`~golfswing_ocp.params.TorqueProfile` as the lanes evaluate it (the peak times the
    unit trapezoid, :class:`~golfswing_ocp.swing.lanes.LaneInputs`), by the operations of
    ``numpy.interp`` (each piece ``slope (t - t_j) + tau_j``, the value at a knot its own; the
    slopes given, as CasADi would turn ``(1 / r) t`` into ``t / r``), so equal to its value (the
    compiled C may fuse a product and a sum: to rounding)."""
    peak, rise, hold, fall, up, down = (shape[i] for i in range(TRAPEZOID_SIZE))
    falling = ca.if_else(t < fall, down * (t - hold) + 1.0, 0.0)
    unit = ca.if_else(t < rise, up * t, ca.if_else(t < hold, 1.0, falling))
    return peak * ca.if_else(t < 0, 0.0, unit)


#: the size of :func:`trapezoid_shape`
TRAPEZOID_SIZE = 6


def trapezoid_shape(torque: TorqueProfile, peak: float) -> tuple[float, ...]:
    """What :func:`trapezoid_torque` takes of a trapezoid scaled to ``peak``: (peak, rise_end,
    hold_end, fall_end, the unit trapezoid's rising and falling slopes as ``numpy.interp``
    computes them, -inf where the fall takes no time)."""
    r, h, f = torque.rise_end, torque.hold_end, torque.fall_end
    with np.errstate(divide="ignore"):
        down = float(np.divide(0.0 - 1.0, f - h))
    return peak, r, h, f, (1.0 - 0.0) / (r - 0.0), down


#: what :func:`locate_function` reads of a lane's accumulator (:class:`ChunkAccumulator`), in order
LOCATE_FIELDS = ("x", "x_last", "k_hit", "phi_k", "phi_1", "last", "m_last", "m_next")


def _partial_inputs(t_k: ca.MX, h: ca.MX, shape: ca.MX) -> ca.MX:
    """``U`` (NU x 3) of a partial step of length ``h`` from ``t_k`` under a trapezoid, no wrist
    torque: the stage times of :meth:`~golfswing_ocp.swing.lanes.LaneInputs.partial`."""
    ts = (t_k, t_k + h * STAGE_FRACTIONS[1], t_k + h * STAGE_FRACTIONS[2])
    return ca.vertcat(ca.horzcat(*(trapezoid_torque(t, shape) for t in ts)), ca.DM.zeros(NU - 1, 3))


@lru_cache(maxsize=16)
def locate_function(model: Model, lean: LeanStep, backend: str = "compiled") -> ca.Function:
    """The impact and the release inside their steps, both root finds in one call: what
    :func:`~golfswing_ocp.swing.events.impact_in_step` and
    :func:`~golfswing_ocp.swing.events.release_times` find with a probe call per iteration, for a
    lane whose shoulder torque is a trapezoid (:func:`trapezoid_torque`) and has no wrist torque.

    ``(z, p, pd, dt, ball, shape) -> (h_hit, x_hit, events, release, done)``: ``z`` the lane's
    accumulator entries :data:`LOCATE_FIELDS` after stepping; ``h_hit`` the impact's partial step,
    ``x_hit`` and ``events`` the probe's at it; ``release`` the release time (NaN: never); ``done``
    1 where both root finds converged within :data:`~golfswing_ocp.swing.events.MAXITER`
    iterations (0: the caller takes the Python route, which raises). Each root find is
    :func:`~golfswing_ocp.swing.events.newton_function` of the probe of :func:`probe_function`:
    the same iterations as the Python route's, on the same step.
    """
    nx, n_p, probe = model.nx, model.step.size1_in(2), _probe(model, lean)
    sizes = {"x": nx, "x_last": nx}
    z = ca.MX.sym("z", sum(sizes.get(k, 1) for k in LOCATE_FIELDS))
    Z, k = {}, 0
    for key in LOCATE_FIELDS:
        Z[key] = z[k : k + sizes.get(key, 1)]
        k += sizes.get(key, 1)
    p, pd, shape = ca.MX.sym("p", n_p), ca.MX.sym("pd", lean.n_pd), ca.MX.sym("shape", TRAPEZOID_SIZE)
    dt, ball, h = ca.MX.sym("dt"), ca.MX.sym("ball"), ca.MX.sym("h")

    def root_find(name: str, x0: ca.MX, k0: ca.MX, value) -> ca.Function:
        """The root find in h of ``value(x_next, events)`` after a partial step from ``x0`` at
        step ``k0``, its constants c = (x0, k0, dt, ball, polar_k, p, pd, shape)."""
        c = ca.vertcat(x0, k0, dt, ball, Z["phi_k"], p, pd, shape)
        cs = ca.MX.sym("c", c.numel())
        x_s, k_s, dt_s, ball_s, phi_s = cs[:nx], cs[nx], cs[nx + 1], cs[nx + 2], cs[nx + 3]
        p_s, pd_s = cs[nx + 4 : nx + 4 + n_p], cs[nx + 4 + n_p : nx + 4 + n_p + lean.n_pd]
        shape_s = cs[nx + 4 + n_p + lean.n_pd :]
        x_next, events = probe(x_s, _partial_inputs(k_s * dt_s, h, shape_s), p_s, pd_s, h)
        fx, slope, extra = value(x_next, events, phi_s, ball_s)
        f = ca.Function(f"{name}_f", [h, cs], [fx, slope, extra])
        tol = {"impact": (IMPACT_XTOL, IMPACT_RTOL), "release": (RELEASE_XTOL, RELEASE_RTOL)}[name]
        return newton_function(f"swing_{name}", f, xtol=tol[0], rtol=tol[1]), c

    def gap(x_next, events, phi_k, ball_s):
        # unwrap_near(polar, phi_k) - ball; numpy's round (half to even) as floor(v + 1/2): the
        # two differ only at a half turn exactly, which a head within a step of the ball never is
        polar = events[EVENT_POLAR]
        turns = ca.floor((phi_k - polar) / (2 * math.pi) + 0.5)
        return polar + 2 * math.pi * turns - ball_s, events[EVENT_POLAR_RATE], ca.vertcat(x_next, events)

    def margin(x_next, events, phi_k, ball_s):
        return events[EVENT_MARGIN], events[EVENT_MARGIN_RATE], ca.MX(0, 1)

    impact, c_hit = root_find("impact", Z["x"], Z["k_hit"], gap)
    guess = impact_guess(GraphOps, Z["phi_k"], Z["phi_1"], ball, dt)
    h_hit, done_hit, at = impact(guess, 0.0, dt, 0.0, c_hit)
    x_hit, events = at[:nx], at[nx:]
    # release_times, lane by lane: the last state in contact, the step from it and its guess
    k_hit, t_hit = Z["k_hit"], Z["k_hit"] * dt + h_hit
    margin_hit = events[EVENT_MARGIN]
    last = ca.if_else(margin_hit > 0, k_hit + 1, Z["last"])
    need = ca.logic_and(last >= 0, last <= k_hit)
    within = last == k_hit  # contact ends inside the impact step: the partial step to the ball
    span = ca.if_else(within, t_hit - dt * k_hit, dt)
    guess = release_guess(GraphOps, span, Z["m_last"], ca.if_else(within, margin_hit, Z["m_next"]))
    release, c_rel = root_find("release", Z["x_last"], last, margin)
    h_rel, done_rel, _ = release(guess, span, 0.0, ca.logic_not(need), c_rel)
    never = ca.if_else(last >= k_hit + 1, t_hit, math.nan)  # still on the stopper at impact: t_hit
    t_rel = ca.if_else(need, dt * last + h_rel, never)
    done = ca.logic_and(done_hit, done_rel)
    name = f"swing_locate_{_shaft_tag(model)}{_variant(lean)}"
    fn = ca.Function(name, [z, p, pd, dt, ball, shape], [h_hit, x_hit, events, t_rel, done],
                     ["z", "p", "pd", "dt", "ball", "shape"], ["h_hit", "x_hit", "events", "release", "done"])
    return on_backend(fn, backend)


@lru_cache(maxsize=16)
def start_function(model: Model) -> ca.Function:
    """``(x0, p) -> (polar angle, tip deflection, stopper torque, stopper margin)`` at the start."""
    x, p = ca.SX.sym("x", model.nx), ca.SX.sym("p", model.step.size_in(2))
    _, _, polar, y_tip = model.head(x, p)
    tau_stop, margin = model.stopper(x, p)
    return ca.Function("swing_start", [x, p], [ca.vertcat(polar, y_tip, tau_stop, margin)])


#: steps per call of the lane kernel (0.41 s at the paper's dt: most swings reach the ball in
#: one): a block stops at its lanes' events, so a long call wastes no steps; what it costs is
#: the torque table of steps that may not be taken (~20 ns a step)
KERNEL_SPAN = 4096
#: a compiled batch on several threads splits into parts of at least this many lanes
SPLIT_LANES = 64
#: below this many lanes the scalar kernel (a block of one lane, libm's sincos) runs them: a
#: vector block of 64 lanes costs as much as ~20 scalar lanes
SCALAR_LANES = 16


@lru_cache(maxsize=16)
def compiled_lane_kernel(model: Model, lean: LeanStep, scalar: bool):
    """The compiled lane kernel of the event step, the stepping of the compiled backend.

    Built once per model graph and variant (cached), from the event step's C
    (:mod:`golfswing_ocp.lanekernel`).

    Parameters
    ----------
    model : Model
        The model graph.
    lean : LeanStep
        Its lean step (:func:`~golfswing_ocp.leanstep.derive_for`), the variant of the lanes'
        parameters.
    scalar : bool
        Blocks of one lane (libm's sincos) instead of vector blocks: below
        :data:`SCALAR_LANES` lanes.

    Returns
    -------
    golfswing_ocp.lanekernel.LaneKernel or None
        None without a C compiler, or where it does not build (no vector math library; with a
        warning): a batch then maps the compiled chunk Function.
    """
    from ..lanekernel import BLOCK, available, lane_kernel

    if not available():
        return None
    L = ChunkAccumulator(model.nx, model.stiffening)
    stop = (L["k_hit"], L["k_bad"]) if model.stiffening else (L["k_hit"],)
    try:
        return lane_kernel(_event_step(model, lean), 1 if scalar else BLOCK, stop, model.nx)
    except (RuntimeError, OSError) as exc:
        warnings.warn(f"the compiled lane kernel does not build here ({exc}); swings run "
                      "through CasADi's map instead (slower, same numbers)", stacklevel=3)  # fmt: skip
        return None


@lru_cache(maxsize=64)
def mapped(fn: ca.Function, lanes: int, threads: int) -> ca.Function:
    """``fn`` mapped over ``lanes`` (CasADi's thread map with ``threads > 1``), cached: a new
    width builds a new Function, so the engine maps in widths of ``LANE_STEP``."""
    if lanes == 1:
        return fn
    return fn.map(lanes, "thread", threads) if threads > 1 else fn.map(lanes)
