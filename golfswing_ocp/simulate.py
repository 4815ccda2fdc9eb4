"""Fixed-step RK4 simulation of swings to impact, on the model graph: one batch engine.

The integrator is the lean RK4 step of :mod:`golfswing_ocp.leanstep` (the model's dynamics,
held against :attr:`Model.f` by a test) in an event step that carries each lane's events in
the graph (:class:`ChunkAccumulator`): the first step whose end is at or past the ball angle,
the last state in contact with the stopper, the peaks before impact and, for a stiffened shaft, the
first state beyond its validity. A chunk of steps is one call, over the *lanes* of a batch
(subjects, parameter vectors, torques), never a Python loop per step or per lane-step: into
CasADi's virtual machine (``Function.mapaccum``, mapped), or compiled, into the lane kernel
(:mod:`.lanekernel`: the event step's generated C in a loop over lanes that stops at each
block's events). Chunks are evaluated until every lane has hit or failed; Python then locates
only the impact (SPEC section 4) and the wrist release (SPEC section 3) *inside* their steps,
for all lanes at once, by root finding on a partial RK4 step from the step's start (Newton and
secant steps from the step's end values, :func:`newton_lanes`), so both are as accurate as the
integration itself.

:func:`run_lanes` is that engine; :func:`simulate` is its batch of one, the sweep's
``simulate_batch`` its batch of many, and the impedance plant's impact uses its in-step
location (:func:`locate_impact`). What a swing's result holds is :class:`SwingResult`.
"""

from __future__ import annotations

import math
import re
import threading
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import InputError
from .impact import ball_speed, tip_slope
from .leanstep import LeanStep, derive_for, lean_step
from .model import (
    MASS_MARGIN_MIN,
    NU,
    Layout,
    Model,
    check_layout,
    check_state,
    club_moments,
    layout_for,
    mass_margin_error,
    model_for,
    parameter_vector,
    rk4,
    second_order_tip_limit,
    set_parameters,
    within_tip_limit,
)
from .params import Club, ProblemFileError, Subject, TorqueProfile, line_of
from .stepsize import (
    MAX_STEPS,
    STEP_BYTES,
    STEP_SECONDS,
    AccuracyWarning,
    ModeLimit,
    StepSizeError,
    accurate_steps,
    describe_mode,
    inaccurate,
    physical_memory,
    stable_steps,
    unstable_mode,
)

__all__ = [
    "BufferedFunction",
    "LaneInputs",
    "ChunkAccumulator",
    "ModelRangeWarning",
    "ResultFieldWarning",
    "NoImpactError",
    "NonFiniteStateError",
    "SwingResult",
    "ball_behind_error",
    "LinearModes",
    "check_horizon",
    "check_step",
    "clamped_omega",
    "compiled_lane_kernel",
    "chunk_function",
    "crossing_step",
    "impact_in_step",
    "initial_state",
    "integrate",
    "lane_step_rule",
    "lane_modes",
    "linear_modes",
    "linear_rates",
    "locate_impact",
    "newton_lanes",
    "no_impact_error",
    "non_finite_error",
    "on_backend",
    "phase_step_check",
    "probe_function",
    "release_times",
    "run_lanes",
    "shape_warning",
    "simulate",
    "stage_inputs",
    "stage_times",
    "with_notes",
]

TorqueFn = Callable[[np.ndarray], np.ndarray]
CHUNK = 500  # steps per mapaccum call: 50 ms of swing at the paper's dt


class NoImpactError(InputError):
    """The head never reached the ball within t_max: the subject or its torque cannot hit."""


def no_impact_error(name: str, ball: float, t_max: float, reached: float) -> NoImpactError:
    """The error of a swing whose head got only to the unwrapped polar angle ``reached``."""
    return NoImpactError(
        f"{name}: the club head never reached the ball angle "
        f"{math.degrees(ball):.1f} deg within t_max = {t_max} s "
        f"(it got to {math.degrees(reached):.1f} deg)"
    )


class NonFiniteStateError(InputError, FloatingPointError):
    """The simulated state overflowed (inf or NaN): inputs far beyond what the model describes.

    Also a ``FloatingPointError``, so code that caught the old arithmetic error still does.
    """


def non_finite_error(
    name: str, t: float, *, dt: float | None = None, peak_torque: float | None = None
) -> NonFiniteStateError:
    """The error of a swing whose state stopped being finite in the chunk starting at ``t``.

    ``dt`` and ``peak_torque`` (the largest ``|input torque|`` of that chunk, N m), when known, are
    named in the message: they are the usual causes.
    """
    run = f"RK4 at dt = {dt:g} s, " if dt is not None else ""
    torque = f"torques up to {peak_torque:.3g} N m, " if peak_torque is not None else ""
    return NonFiniteStateError(
        f"{name}: the simulated swing ({run}{torque}from t = {t:.4f} s) reached a non-finite state "
        "(inf or NaN): the inputs are beyond what the model can describe; check the torque "
        "(peak_n_m) and the subject's masses, lengths and stiffnesses for a typo"
    )


def ball_behind_error(subject: Subject, polar0: float) -> InputError:
    """The error of a ball angle at or behind the club head's start (polar angle ``polar0``):
    the first step would "hit" it at rest. Names the subject file's key where there is one."""
    sw = subject.swing
    message = (
        f"{subject.name}: the ball angle {math.degrees(sw.ball_angle):.1f} deg is not ahead of the club "
        f"head's start, at a polar angle of {math.degrees(polar0):.1f} deg about the shoulder "
        f"(theta0 = {math.degrees(sw.theta0):.1f} deg, beta0 = {math.degrees(sw.beta0):.1f} deg): "
        "the swing would 'hit' it at rest in its first step; put the ball ahead of the start"
    )
    source = subject.source
    if source is None or not Path(source).is_file():
        return InputError(f"{message} ([swing] ball_angle_deg)")
    line = line_of(Path(source).read_text(encoding="utf-8-sig"), "swing", "ball_angle_deg")
    return ProblemFileError(source, "swing.ball_angle_deg", message, line)


def initial_state(subject: Subject) -> np.ndarray:
    """SPEC section 4: theta0, beta0, no bending, all rates zero."""
    lay = layout_for(subject)
    x0 = np.zeros(lay.nx)
    x0[lay.theta], x0[lay.beta] = subject.swing.theta0, subject.swing.beta0
    return x0


@lru_cache(maxsize=8)
def _state_jacobian(model: Model) -> ca.Function:
    """``(x, p) -> df/dx`` at zero input: the linearised dynamics, from the model graph."""
    x, p = ca.SX.sym("x", model.nx), ca.SX.sym("p", model.f.size_in(2))
    return ca.Function("swing_jacobian", [x, p], [ca.jacobian(model.f(x, ca.DM.zeros(NU), p), x)])


@lru_cache(maxsize=8)
def _linearisation(model: Model) -> ca.Function:
    """``(x, p) -> (df/dx, B)``: the linearised dynamics at zero input and the mass matrix (which
    names a mode's coordinates, :func:`_modes_of`), in one graph."""
    x, p = ca.SX.sym("x", model.nx), ca.SX.sym("p", model.f.size_in(2))
    jac = _state_jacobian(model)(x, p)
    return ca.Function("swing_linearisation", [x, p], [jac, model.terms(x, p)[0]], {"cse": True})


#: The wrist angle, beyond the stopper or short of it, at which the rates of the contact and of
#: the free wrist are taken: far beyond the smooth law's gap width (1e-4 rad), small against a swing.
_CONTACT_PROBE = 1e-3


@dataclass(frozen=True)
class LinearModes:
    """The modes of the linearised model at the start of a swing, wrist free and on the stopper.

    ``free``, ``contact``: the eigenvalues of the CasADi Jacobian of ``model.f`` at zero input,
    with the wrist just short of the stopper and pressed on it; ``free_coord``, ``contact_coord``:
    per eigenvalue the coordinate (index into the angles and modal amplitudes) that dominates its
    eigenvector's displacements, to name what the mode is.
    """

    free: np.ndarray
    free_coord: np.ndarray
    contact: np.ndarray
    contact_coord: np.ndarray
    #: :func:`~golfswing_ocp.stepsize.step_limits` of ``free`` and of ``contact``: (stability, accuracy)
    free_limits: tuple[ModeLimit, ModeLimit]
    contact_limits: tuple[ModeLimit, ModeLimit]


def _modes_of(jacobians: np.ndarray, mass: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (lanes, nx) of stacked Jacobians (lanes, nx, nx), and per eigenvalue the
    coordinate holding the largest share of its kinetic energy ``v_j (B v)_j`` (mass matrices
    ``mass``, (lanes, nx/2, nx/2)): radians and modal amplitudes are not comparable, energies are."""
    lam, vec = np.linalg.eig(jacobians)
    v = vec[:, : mass.shape[-1], :]
    share = np.abs((np.conj(v) * (mass @ v)).real)
    return lam, np.argmax(share, axis=1)


def lane_modes(model: Model, subjects: Sequence[Subject], P: np.ndarray) -> list[LinearModes]:
    """:class:`LinearModes` of each lane (parameters ``P``, one column each): one mapped Jacobian
    call and one stacked eigen-solve for the whole batch."""
    X = np.stack([initial_state(s) for s in subjects], 1)
    beta_s, P = np.array([s.wrist.beta_s for s in subjects]), np.asarray(P, dtype=float)
    # lanes of equal start, stopper and parameters (a sweep's torque draws) share one linearisation
    _, first, back = np.unique(np.vstack([X, beta_s, P]), axis=1, return_index=True, return_inverse=True)
    modes = _lane_modes(model, X[:, first], beta_s[first], P[:, first])
    return [modes[j] for j in back.ravel()]


def _lane_modes(model: Model, X: np.ndarray, beta_s: np.ndarray, P: np.ndarray) -> list[LinearModes]:
    lanes = X.shape[1]
    lin, n, be = _mapped(_linearisation(model), lanes, 1), model.layout.nq, model.layout.beta
    out = []
    for side in (np.minimum(X[be], beta_s - _CONTACT_PROBE), beta_s + _CONTACT_PROBE):
        X = X.copy()
        X[be] = side
        J, B = lin(X, P)
        J = np.array(J).reshape(model.nx, lanes, model.nx).transpose(1, 0, 2)
        B = np.array(B).reshape(n, lanes, n).transpose(1, 0, 2)
        out.append(_modes_of(J, B))
    (free, fc), (contact, cc) = out
    # the bounds of all lanes' eigenvalues in one vectorised bisection each, and each lane's
    # limiting mode per (side, kind), as Python numbers in one conversion
    rows = np.arange(lanes)
    per_lane = []
    for lam in (free, contact):
        for h in (stable_steps(lam), accurate_steps(lam)):
            k = np.argmin(h, axis=1)
            per_lane.append(zip(lam[rows, k].tolist(), h[rows, k].tolist(), k.tolist(), strict=True))
    limits = [tuple(ModeLimit(*v) for v in vs) for vs in zip(*per_lane, strict=True)]
    return [LinearModes(free[i], fc[i], contact[i], cc[i], limits[i][:2], limits[i][2:]) for i in rows]


def linear_modes(subject: Subject, p: np.ndarray, model: Model) -> LinearModes:
    """:class:`LinearModes` of one swing (cached by value: a Jacobian costs more than a compiled
    swing's stepping)."""
    p = np.asarray(p, dtype=float)
    return _linear_modes(model, p.tobytes(), initial_state(subject).tobytes(), subject.wrist.beta_s)


@lru_cache(maxsize=256)
def _linear_modes(model: Model, p_bytes: bytes, x0_bytes: bytes, beta_s: float) -> LinearModes:
    X = np.frombuffer(x0_bytes)[:, None]
    return _lane_modes(model, X, np.array([beta_s]), np.frombuffer(p_bytes)[:, None])[0]


def linear_rates(subject: Subject, p: np.ndarray, model: Model) -> tuple[float, float]:
    """The fastest rates the integrator meets at the start of the swing, from the linearised model.

    Returns ``(omega, r)``: ``omega`` (rad/s), the largest ``|lambda|`` of the oscillatory
    eigenvalues with the wrist free (the flexible club on a free wrist vibrates faster than the
    clamped shaft of ``club_modes``: 370 against 297 rad/s for the robot's club); ``r`` (1/s), the
    largest ``|lambda|`` of the real eigenvalues with the wrist pressed on the stopper (its stiff,
    overdamped contact). Both at rest. The step rule itself (:func:`check_step`) looks at every
    eigenvalue, :func:`linear_modes`.
    """
    m = linear_modes(subject, p, model)
    free, contact = m.free, m.contact
    oscillating = free[np.abs(free.imag) > 1e-9 * np.abs(free)]
    real = contact[np.abs(contact.imag) <= 1e-9 * np.abs(contact)]
    return float(np.abs(oscillating).max(initial=0.0)), float(np.abs(real).max(initial=0.0))


def _mode_cause(subject: Subject, model: Model, lam: complex, coord: int, contact: bool) -> str:
    """What a mode of the linearised model is, in the problem file's terms."""
    w, club = subject.wrist, subject.club
    if coord >= 2:
        i = coord - 1
        what = f"mostly shaft mode {i}"
        if abs(lam.imag) <= 1e-9 * abs(lam):  # damping beyond critical: the modal damping is the cause
            what += f", whose damping mode_damping_n_s_m[{i - 1}] = {club.d[i - 1]:g} N s/m overdamps it"
        return what
    if coord == 1 and contact:
        return (f"the wrist stopper's contact: stopper_stiffness_n_m_rad = {w.k_s:g}, "
                f"stopper_damping_n_m_s_rad = {w.c_s:g}")  # fmt: skip
    if coord == 1:
        return f"mostly the wrist angle beta (wrist damping damping_n_m_s_rad = {w.c:g})"
    return "mostly the arm angle theta"


def _step_verdict(subject: Subject, model: Model, modes: LinearModes, dt: float) -> list[str]:
    """The step rule of :mod:`.stepsize` on every mode of both linearisations: raise for any mode
    RK4 cannot hold, return the warnings for the modes it resolves poorly. A contact mode beyond
    the stability limit does not blow up, since the one-sided stopper lets go. A damping-dominated
    (real) one is then a warning: the wrist is let go a little early, and an OCP verified at
    dt = 1e-3 s (r h = 6) still agreed within 0.5 % (tests/test_guards.py). An oscillating one
    chatters instead: k_s = 5e6 gave 16.09 m/s and beta -11.2 deg against 16.19 and -5.5 at a
    resolving step, and k_s = 1e7-1e9 gave 9.6-57 m/s, so it is refused like a free mode."""
    name = subject.name
    (free_stable, free_accurate), (contact_stable, contact_accurate) = modes.free_limits, modes.contact_limits
    if dt > free_stable.h:
        lam = free_stable.eigenvalue
        cause = _mode_cause(subject, model, lam, int(modes.free_coord[free_stable.index]), False)
        raise StepSizeError(
            f"{name}: dt = {dt:g} s is too long for {describe_mode(lam)} of the linearised swing "
            f"({cause}): {unstable_mode(lam, dt)}; use dt < {free_stable.h:.3g} s "
            f"(the subject's dt_s is {subject.swing.dt:g} s)"
        )
    if dt > contact_stable.h and abs(contact_stable.eigenvalue.imag) > abs(contact_stable.eigenvalue.real):
        lam = contact_stable.eigenvalue
        cause = _mode_cause(subject, model, lam, int(modes.contact_coord[contact_stable.index]), True)
        raise StepSizeError(
            f"{name}: dt = {dt:g} s is too long for {describe_mode(lam)} with the wrist on the "
            f"stopper ({cause}): {unstable_mode(lam, dt)}, so the wrist would chatter on the "
            f"stopper instead of resting on it, and the release and head speed would be wrong; "
            f"use dt < {contact_stable.h:.3g} s (the subject's dt_s is {subject.swing.dt:g} s)"
        )
    out = []
    if dt > free_accurate.h:
        lam = free_accurate.eigenvalue
        cause = _mode_cause(subject, model, lam, int(modes.free_coord[free_accurate.index]), False)
        out.append(
            f"{name}: dt = {dt:g} s resolves the fastest mode, {describe_mode(lam)} "
            f"({cause}), poorly: {inaccurate(abs(lam) * dt)}; head speed and bending may be wrong"
        )
    if dt > contact_stable.h:  # a damping-dominated contact mode (an oscillating one raised above)
        lam = contact_stable.eigenvalue
        cause = _mode_cause(subject, model, lam, int(modes.contact_coord[contact_stable.index]), True)
        out.append(
            f"{name}: dt = {dt:g} s is too long for {describe_mode(lam)} with the wrist on the "
            f"stopper ({cause}): {unstable_mode(lam, dt)}, so the stopper lets the wrist go "
            f"early and the release and head speed may be wrong; dt < {contact_stable.h:.3g} s "
            "resolves it"
        )
    elif dt > contact_accurate.h and contact_accurate.h < free_accurate.h:  # not warned above
        lam = contact_accurate.eigenvalue
        cause = _mode_cause(subject, model, lam, int(modes.contact_coord[contact_accurate.index]), True)
        out.append(
            f"{name}: dt = {dt:g} s resolves {describe_mode(lam)} with the wrist on the stopper "
            f"({cause}) poorly: {inaccurate(abs(lam) * dt)}; the release and head speed may be "
            f"wrong; dt < {contact_accurate.h:.3g} s resolves it"
        )
    return out


def check_horizon(
    subject: Subject, dt: float, t_max: float, *, max_steps: int = MAX_STEPS
) -> None:
    """The step rule's checks that need no model: ``dt``, ``t_max`` and the number of steps."""
    name = subject.name
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise StepSizeError(f"{name}: max_steps must be a positive integer, got {max_steps!r}")
    for key, v in (("dt", dt), ("t_max", t_max)):
        if not (math.isfinite(v) and v > 0):
            raise StepSizeError(f"{name}: {key} must be a positive finite number of seconds, got {v!r}")
    if dt >= t_max:
        raise StepSizeError(
            f"{name}: the step dt = {dt:g} s is not shorter than the horizon t_max = {t_max:g} s"
        )
    n = t_max / dt
    cost = (f"{n:.3g} steps would hold ~{_bytes(n * STEP_BYTES)} of states and take "
            f"~{n * STEP_SECONDS:.2g} s")  # fmt: skip
    if n > max_steps:
        raise StepSizeError(
            f"{name}: dt = {dt:g} s over t_max = {t_max:g} s is {n:.3g} RK4 steps, beyond the bound of "
            f"{max_steps:,} ({cost}; the subject's dt_s = {subject.swing.dt:g} s takes "
            f"{t_max / subject.swing.dt:,.0f}); use a longer step, or raise the bound "
            "(simulate(..., max_steps=N), golfswing simulate --max-steps N)"
        )
    memory = physical_memory()
    if memory is not None and n * STEP_BYTES > memory:  # no bound raised by hand can make room
        raise StepSizeError(
            f"{name}: dt = {dt:g} s over t_max = {t_max:g} s is {n:.3g} RK4 steps: {cost}, more than "
            f"this machine's {_bytes(memory)} of memory; use a longer step or a shorter t_max"
        )


def phase_step_check(subject: Subject, omega_h: float) -> str | None:
    """The step rule for an OCP whose RK4 steps keep ``omega_max h <= omega_h`` (``omega_max`` the
    clamped shaft's top frequency, :func:`clamped_omega`): why its longest step is beyond RK4's
    stability for a mode of the wrist-free linearisation, or None. The OCP handles the stopper
    by phases (no contact law), so the contact is left out (``k_s = c_s = 0``); what remains
    beyond the shaft's vibrations is any damping-dominated mode."""
    model = model_for(subject.club)
    p = set_parameters(parameter_vector(subject), k_s=0.0, c_s=0.0)
    w_max = float(clamped_omega(model, p[:, None])[0, -1])
    h = omega_h / w_max
    modes = linear_modes(subject, p, model)
    stable, _ = modes.free_limits
    if h <= stable.h:
        return None
    lam = stable.eigenvalue
    cause = _mode_cause(subject, model, lam, int(modes.free_coord[stable.index]), False)
    return (
        f"{subject.name}: the longest RK4 step it allows, {h:.3g} s (max_omega_h = {omega_h:g} over the "
        f"clamped shaft's {w_max:.4g} rad/s), is beyond RK4's stability for {describe_mode(lam)} "
        f"({cause}): {unstable_mode(lam, h)}; it needs max_omega_h < {stable.h * w_max:.3g}"
    )


def lane_step_rule(
    model: Model, subjects: Sequence[Subject], P: np.ndarray, dt: float
) -> list[list[str] | StepSizeError]:
    """:func:`check_step`'s mode rule for each lane of a batch (after :func:`check_horizon`, which
    the lanes share): per lane its warnings or its refusal, from one mapped linearisation."""
    out: list[list[str] | StepSizeError] = []
    for s, modes in zip(subjects, lane_modes(model, subjects, P), strict=True):
        try:
            out.append(_step_verdict(s, model, modes, dt))
        except StepSizeError as exc:
            out.append(exc)
    return out


def with_notes(
    subject: Subject, model: Model, result: SwingResult, step_warnings: Sequence[str],
    inside: bool | None = None,
) -> SwingResult:
    """``result`` with every note :func:`simulate` gives it: the step rule's, its own (fields the
    parameters cannot give) and the linear shaft's range (:class:`ModelRangeWarning`).
    ``inside``: :func:`~golfswing_ocp.model.within_tip_limit` of its peak deflection if known
    (a batch asks :func:`~golfswing_ocp.model.within_tip_limits` once for all its lanes)."""
    ranges = _linear_range_warnings(subject, model, result, inside)
    return replace(result, warnings=(*step_warnings, *result.warnings, *ranges))


def _bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


def check_step(
    subject: Subject, p: np.ndarray, model: Model, dt: float, t_max: float, *, max_steps: int = MAX_STEPS
) -> list[str]:
    """The step rule of :mod:`.stepsize` for one swing: refuse what RK4 cannot do, warn where it is poor.

    Every eigenvalue of the model's linearisation at the start counts, with the wrist free and
    on the stopper (:func:`linear_modes`): vibrations, damping-dominated modes and the contact.

    Raises
    ------
    StepSizeError : ``dt`` or ``t_max`` not positive and finite, ``dt >= t_max``, more than
        ``max_steps`` steps, or ``dt`` beyond RK4's stability for a mode with the wrist free.

    Returns
    -------
    Warnings (text): a mode is poorly resolved, or the stopper contact is beyond stability (it
    chatters: a one-sided contact does not blow up).
    """
    check_horizon(subject, dt, t_max, max_steps=max_steps)
    return _step_verdict(subject, model, linear_modes(subject, p, model), dt)


#: the RK4 stage times' offsets in units of the step: t, t + h/2, t + h
_STAGE_FRACTIONS = np.array([0.0, 0.5, 1.0])


@lru_cache(maxsize=16)
def _step_grid(dt: float, n: int) -> np.ndarray:
    """The 3n stage times of n steps of dt from 0: dt k + (0, dt/2, dt) for k < n."""
    grid = (dt * np.arange(n))[:, None] + np.multiply.outer(dt, _STAGE_FRACTIONS)[None, :]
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
    offsets = np.multiply.outer(dt if h is None else np.asarray(h), _STAGE_FRACTIONS)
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

    def __getitem__(self, key: str) -> slice | int:
        return self.slices[key]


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
    return lean_step(model) if model.drag is None else _drag_step(model)


def _derive(model: Model, p: np.ndarray) -> tuple[LeanStep, np.ndarray]:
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
        from .cbuild import compile_function

        return compile_function(fn)
    raise ValueError(f"backend must be 'vm' or 'compiled', got {backend!r}")


class BufferedFunction:
    """Zero-copy evaluation of a casadi.Function through ``Function.buffer()``.

    SWIG's conversion of numpy arguments costs more than the compiled integration itself, so the
    inputs and outputs are bound once as contiguous arrays (CasADi reads them column-major).
    The bound arrays are its state: one instance per thread (:func:`buffered`), never shared.
    """

    def __init__(self, fn: ca.Function):
        self.buf, self._eval = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.shapes = [fn.size_out(i) for i in range(fn.n_out())]
        # a memoryview, not the array: CasADi 3.6-3.7 accept only that, 3.8 both
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self.buf.set_res(i, memoryview(r))

    def __call__(self, *args: np.ndarray | float | None, copy: bool = True) -> list[np.ndarray]:
        """Outputs as (columns, rows) arrays, i.e. transposed: one row per mapped evaluation.

        An argument given as None is already in its buffer (``self.args``). With ``copy=False``
        the outputs are views of the buffers, valid until the next call.
        """
        for a, v in zip(self.args, args, strict=True):
            if v is not None:
                a[:] = np.ravel(v, order="F")
        self._eval()
        out = [r.reshape(c, rw) for r, (rw, c) in zip(self.res, self.shapes, strict=True)]
        return [o.copy() for o in out] if copy else out


_BUFFERS = threading.local()


def buffered(fn: ca.Function) -> BufferedFunction:
    """The calling thread's :class:`BufferedFunction` of ``fn``, bound once (a build costs as much
    as a swing's event location: `golfswing bench`): a thread's runs take turns, they never nest."""
    cache = _BUFFERS.__dict__.setdefault("cache", {})
    if fn not in cache:
        if len(cache) >= 64:  # as many as the Function caches above hold alive
            cache.clear()
        cache[fn] = BufferedFunction(fn)
    return cache[fn]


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
    lean = _step_of(model) if lean is None else lean
    x, p, h = ca.MX.sym("x", model.nx), ca.MX.sym("p", model.step.size_in(2)), ca.MX.sym("h")
    pd, U = ca.MX.sym("pd", lean.n_pd), ca.MX.sym("U", NU, 3)
    x_next = lean.step(x, U, pd, h)
    _, v_head, polar, y_tip = model.head(x_next, p)
    tau_stop, margin = model.stopper(x_next, p)
    rates = _event_rates(model, lean)(x_next, U[:, 2], p, pd)
    events = ca.vertcat(polar, margin, ca.norm_2(v_head), y_tip, tau_stop, rates)
    name = f"swing_probe_{_shaft_tag(model)}{_variant(lean)}"
    return on_backend(ca.Function(name, [x, U, p, pd, h], [x_next, events]), backend)


@lru_cache(maxsize=16)
def _start_function(model: Model) -> ca.Function:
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
    from .lanekernel import BLOCK, available, lane_kernel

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
def _mapped(fn: ca.Function, lanes: int, threads: int) -> ca.Function:
    if lanes == 1:
        return fn
    return fn.map(lanes, "thread", threads) if threads > 1 else fn.map(lanes)


@dataclass(frozen=True)
class SwingResult:
    """A simulated swing up to impact (SPEC section 4).

    ``t`` and ``x`` end at the impact instant (located inside its step). ``u`` holds
    (tau1, tau2_active) at those times. Angles in radians, SI throughout.
    """

    subject: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    p: np.ndarray
    impact_time: float
    head_speed: float
    release_time: float | None
    peak_tip_deflection: float
    omega: np.ndarray  # the clamped shaft's frequencies (rad/s) of ``p``, :func:`clamped_omega`
    peak_stopper_torque: float
    meta: dict = field(default_factory=dict)
    #: the step rule's warnings (:func:`check_step`): where they are, the numbers are inaccurate
    warnings: tuple[str, ...] = ()
    tip_deflection_impact: float = math.nan  # y(L) along n_psi at impact (m)
    tip_slope_impact: float = math.nan  # y'(L) at impact (rad), see golfswing_ocp.impact
    ball_speed: float = math.nan  # after a square impact (m/s), see golfswing_ocp.impact

    @property
    def layout(self) -> Layout:
        """The layout of the model the swing ran on, told by its parameter vector."""
        return Layout.of(self.p)

    @property
    def theta(self) -> np.ndarray:
        return self.x[:, self.layout.theta]

    @property
    def beta(self) -> np.ndarray:
        return self.x[:, self.layout.beta]

    @property
    def impact_state(self) -> np.ndarray:
        return self.x[-1]

    def summary(self) -> dict:
        """The impact summary as plain JSON-ready numbers, and the result's warnings (texts)."""
        return {
            "subject": self.subject,
            "impact_time_s": self.impact_time,
            "head_speed_m_s": self.head_speed,
            "theta_impact_deg": math.degrees(self.x[-1, 0]),
            "beta_impact_deg": math.degrees(self.x[-1, 1]),
            "release_time_s": self.release_time,
            "peak_tip_deflection_m": self.peak_tip_deflection,
            "peak_stopper_torque_n_m": self.peak_stopper_torque,
            "omega_rad_s": [float(w) for w in self.omega],
            "tip_deflection_impact_m": self.tip_deflection_impact,
            "tip_slope_impact_deg": math.degrees(self.tip_slope_impact),
            "ball_speed_m_s": self.ball_speed,
            "aero": self.layout.aero,  # air drag on the club ([shaft.aero])
            "warnings": list(self.warnings),
        }


def _unwrap_near(angle: np.ndarray, reference: np.ndarray) -> np.ndarray:
    return angle + 2 * math.pi * np.round((reference - angle) / (2 * math.pi))


# --------------------------------------------------------------------------------------------
# Event location, lane by lane: one swing is a batch of one, a sweep's block a batch of many
# --------------------------------------------------------------------------------------------
class _Floats:
    """The array operations :func:`newton_lanes` uses, on Python floats: a single swing's root
    find without numpy's per-call cost on arrays of one element, which is most of the time there."""

    where = staticmethod(lambda c, a, b: a if c else b)
    abs, minimum, maximum, all = staticmethod(abs), staticmethod(min), staticmethod(max), staticmethod(bool)
    isfinite, logical_not = staticmethod(math.isfinite), staticmethod(lambda c: not c)

    @staticmethod
    def divide(a: float, b: float) -> float:
        return a / b if b else math.copysign(math.inf, a) if a else math.nan


def newton_lanes(
    f: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    neg: np.ndarray,
    pos: np.ndarray,
    x0: np.ndarray,
    *,
    xtol: float,
    rtol: float,
    maxiter: int = 100,
) -> np.ndarray:
    """Roots of ``f`` between ``neg_i`` (where f <= 0) and ``pos_i`` (f >= 0), all lanes at once.

    Newton's method from ``x0`` with the slope ``f`` gives, then secant steps (the slope given
    may be approximate: the rate along the dynamics is not exactly the slope of a partial RK4
    step), kept inside the bracket: a step that leaves it, has no finite slope, or shrinks less
    than half the step before (rounding noise near the root) bisects instead, and every value
    narrows the bracket. A lane is done where ``f`` is zero, where the bracket is narrower than
    ``xtol + rtol |x|`` (scipy's ``brentq`` criterion, and contract), or where a step that is
    no bisection is within half that; it then stays at its root while the others go on.

    Parameters
    ----------
    f : maps an array of abscissae (one per lane) to the values and slopes there. It is always
        called on every lane (one mapped CasADi call); the last call is at the returned roots.
    neg, pos : the bracket ends; ``x0`` the first guess, inside.

    Returns
    -------
    The roots, one per lane.
    """
    if np.size(x0) == 1:  # one lane (every single swing): the same steps on floats

        def f1(v: float) -> tuple[float, float]:
            fx, slope = f(np.array([v]))
            return float(np.ravel(fx)[0]), float(np.ravel(slope)[0])

        args = (float(np.ravel(neg)[0]), float(np.ravel(pos)[0]), float(np.ravel(x0)[0]), False)
        return np.array([_newton(f1, *args, xtol=xtol, rtol=rtol, maxiter=maxiter, xp=_Floats)])
    neg, pos, x = (np.array(v, dtype=float) for v in (neg, pos, x0))
    with np.errstate(divide="ignore", invalid="ignore"):
        return _newton(f, neg, pos, x, np.zeros(x.shape, dtype=bool), xtol=xtol, rtol=rtol,
                       maxiter=maxiter, xp=np)  # fmt: skip


def _newton(f, neg, pos, x, done, *, xtol: float, rtol: float, maxiter: int, xp):
    """:func:`newton_lanes` on arrays (``xp`` numpy) or on the floats of one lane (``_Floats``)."""
    x_pre = f_pre = step_pre = None
    where, absolute = xp.where, xp.abs
    for _ in range(maxiter):
        fx, slope = f(x)
        act = xp.logical_not(done)
        neg, pos = where(act & (fx < 0), x, neg), where(act & (fx > 0), x, pos)
        if x_pre is not None:
            secant = xp.divide(fx - f_pre, x - x_pre)
            slope = where(xp.isfinite(secant) & (secant != 0), secant, slope)
        step = xp.divide(fx, slope)
        tol = (xtol + rtol * absolute(x)) / 2
        done = done | (fx == 0) | (absolute(pos - neg) <= 2 * tol)
        x_new = x - step
        bisect = xp.logical_not((x_new > xp.minimum(neg, pos)) & (x_new < xp.maximum(neg, pos)))  # NaN too
        if step_pre is not None:
            bisect = bisect | (absolute(step) > absolute(step_pre) / 2)
        done = done | (xp.logical_not(bisect) & (absolute(step) <= tol))
        if xp.all(done):
            return x
        x_pre, f_pre, step_pre = x, fx, where(bisect, math.inf, step)
        x = where(done, x, where(bisect, (neg + pos) / 2, x_new))
    raise RuntimeError(f"newton_lanes: no convergence in {maxiter} iterations")


def crossing_step(polar: np.ndarray, ball: float) -> np.ndarray:
    """The step that crosses the ball angle: per row of unwrapped polar angles of the states
    0, 1, ..., the index k of the first state after which the head is at or past the ball
    (polar[k] < ball <= polar[k + 1]). Every row must reach the ball."""
    return np.argmax(polar >= ball, axis=-1) - 1


def impact_in_step(
    polar_after: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    polar_k: np.ndarray,
    polar_k1: np.ndarray,
    ball: float,
    dt: float,
) -> np.ndarray:
    """Length of the partial step from each lane's crossing step start to the ball angle.

    ``polar_after(h)`` is the (wrapped) polar angle of the head and its rate after partial steps
    of lengths ``h`` (one per lane) from the crossing steps' start states, whose unwrapped angles
    are ``polar_k``; ``polar_k1``, at the steps' ends, give the first guess.
    """

    def gap(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        polar, rate = polar_after(h)
        return _unwrap_near(polar, polar_k) - ball, rate

    n = np.shape(polar_k)
    guess = dt * (ball - polar_k) / (polar_k1 - polar_k)  # polar_k < ball <= polar_k1
    guess = np.where((guess > 0) & (guess < dt), guess, dt / 2)
    return newton_lanes(gap, np.zeros(n), np.full(n, dt), guess, xtol=1e-14 * max(dt, 1.0), rtol=1e-15)


def release_times(
    last: np.ndarray,
    k_hit: np.ndarray,
    t_hit: np.ndarray,
    margin_after: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    margins: tuple[np.ndarray, np.ndarray],
    dt: float,
) -> np.ndarray:
    """End of the last contact interval before impact, per lane (SPEC 3); NaN for never.

    ``last`` indexes the last state in contact among the grid states 0..k_hit and the impact
    state (index k_hit + 1). ``margin_after(lanes, h)`` is the stopper margin and its rate after
    partial steps of lengths ``h`` from the states ``last`` of those lanes; ``margins`` are the
    margins of those states and of the states after them (the first guess; for a contact that
    ends inside the impact step, the impact state's). The step from ``last`` is a whole one,
    or, where contact ends inside the impact step, the partial one that reaches the ball
    (``t_hit - k_hit dt``): the same root find either way.
    """
    out = np.full(np.shape(last), np.nan)
    out = np.where(last >= k_hit + 1, t_hit, out)  # still on the stopper at impact: never let go
    lanes = np.flatnonzero((last >= 0) & (last <= k_hit))
    if lanes.size:
        n = lanes.size
        span = np.where(last[lanes] == k_hit[lanes], t_hit[lanes] - dt * k_hit[lanes], dt)
        m0, m1 = margins[0][lanes], margins[1][lanes]
        guess = span * m0 / (m0 - m1)  # m1 <= 0 < m0
        guess = np.where((guess > 0) & (guess < span), guess, span / 2)
        h = newton_lanes(lambda h: margin_after(lanes, h), span, np.zeros(n), guess,
                         xtol=1e-15, rtol=1e-14)  # fmt: skip
        out[lanes] = dt * last[lanes] + h
    return out


# --------------------------------------------------------------------------------------------
# The batch engine: lanes of swings through the chunk Function; simulate() is a batch of one
# --------------------------------------------------------------------------------------------
class LaneInputs:
    """The torques of a batch's lanes.

    Lanes whose shoulder torque is a :class:`~golfswing_ocp.params.TorqueProfile` (and no wrist
    torque) are evaluated together: one unit trapezoid per distinct shape on the shared times,
    scaled by each lane's peak (the trapezoid is linear in its peak). Any other torque callable
    is evaluated on its own, once per distinct pair.
    """

    def __init__(self, torques: Sequence[TorqueFn], wrist_torques: Sequence[TorqueFn | None]):
        self.pairs = list(zip(torques, wrist_torques, strict=True))
        self.peak = np.ones(len(self.pairs))
        groups: dict[Any, list[int]] = {}
        unit: dict[Any, TorqueProfile] = {}  # the shape; the lane's peak scales it
        for lane, (tau1, tau2) in enumerate(self.pairs):
            if isinstance(tau1, TorqueProfile) and tau2 is None:
                key: Any = (tau1.rise_end, tau1.hold_end, tau1.fall_end)  # a trapezoid's shape
                if key not in unit:
                    unit[key] = tau1.scaled(1.0)  # once per shape, not per lane
                self.peak[lane] = tau1.peak
            else:
                key = (tau1, tau2)
            groups.setdefault(key, []).append(lane)
        self.groups = [(unit.get(key, key), np.array(rows)) for key, rows in groups.items()]
        self.group = np.zeros(len(self.pairs), dtype=int)
        for g, (_, rows) in enumerate(self.groups):
            self.group[rows] = g

    @staticmethod
    def _eval(key: Any, ts: np.ndarray, out: np.ndarray, peak: np.ndarray | None) -> None:
        """Write (tau1, tau2) of one group at the times ``ts`` into ``out[..., 0:2]`` (the shoulder
        torque of a trapezoid times each lane's ``peak``; None: the unit trapezoid)."""
        if isinstance(key, TorqueProfile):
            out[..., 0], out[..., 1] = key(ts) if peak is None else peak[:, None] * key(ts), 0.0
            return
        tau1, tau2 = key
        out[..., 0] = tau1(ts)
        out[..., 1] = 0.0 if tau2 is None else tau2(ts)

    def chunk(self, t0: float, dt: float, n: int, idx: np.ndarray, out: np.ndarray) -> None:
        """stage_inputs of lanes ``idx`` for ``n`` steps from ``t0``, written lane after lane into
        ``out``, the (2, 3 n lanes) input buffer in CasADi's column-major order."""
        ts = stage_times(t0, dt, n)  # simulate's stage times, exactly
        U = out.reshape(idx.size, 3 * n, 2)
        if len(self.groups) == 1:
            self._eval(self.groups[0][0], ts[None, :], U, self.peak[idx])
            return
        group = self.group[idx]
        for g in np.unique(group):
            rows = np.flatnonzero(group == g)
            block = np.zeros((rows.size, 3 * n, 2))
            self._eval(self.groups[g][0], ts[None, :], block, self.peak[idx[rows]])
            U[rows] = block

    def table(self, t0: float, dt: float, n: int, idx: np.ndarray) -> tuple[np.ndarray, ...]:
        """The inputs of ``n`` steps from ``t0`` of lanes ``idx`` for the lane kernel: the table
        ``(groups, n, 6)`` of each torque group's U per step (2 x 3, column-major), each lane's
        row in it and its shoulder-torque scale (its peak for a trapezoid, else 1)."""
        ts = stage_times(t0, dt, n)
        if len(self.groups) == 1:
            present, lane_group = np.zeros(1, dtype=int), np.zeros(idx.size, dtype=int)
        else:
            present, lane_group = np.unique(self.group[idx], return_inverse=True)
        table = np.empty((present.size, 3 * n, 2))
        for row, g in enumerate(present):
            self._eval(self.groups[g][0], ts[None, :], table[row : row + 1], None)
        return table.reshape(present.size, n, 6), lane_group, self.peak[idx]

    def partial(self, lanes: np.ndarray, k: np.ndarray, h: np.ndarray, dt: float) -> np.ndarray:
        """Inputs of partial steps of lengths ``h`` from steps ``k`` of ``lanes``: (lanes, 3, 2).

        The stage times are stage_inputs' for one step of length h from k dt, operation for
        operation."""
        # stage_times(k dt, dt, 1, h) without its generality: the same sums, bit for bit
        ts = (k * dt)[:, None] + h[:, None] * _STAGE_FRACTIONS  # the outer product, elementwise
        U = np.zeros((lanes.size, 3, 2))
        if len(self.groups) == 1:  # one torque for every lane (every single swing): no grouping
            self._eval(self.groups[0][0], ts, U, self.peak[lanes])
            return U
        group = self.group[lanes]
        for g in np.unique(group):
            rows = np.flatnonzero(group == g)
            block = np.zeros((rows.size, 3, 2))
            self._eval(self.groups[g][0], ts[rows], block, self.peak[lanes[rows]])
            U[rows] = block
        return U

    def at(self, lane: int, t: np.ndarray) -> np.ndarray:
        """(tau1, tau2) of one lane at the times ``t``: a (len(t), 2) array."""
        out = np.zeros((1, np.size(t), 2))
        self._eval(self.groups[self.group[lane]][0], np.atleast_1d(t)[None, :], out, self.peak[[lane]])
        return out[0]


#: map widths of a batch's running lanes: at most LANE_STEP - 1 padding lanes per chunk
LANE_STEP = 16


@dataclass
class _Run:
    """What stepping a batch leaves: the accumulators, the traces and the failures."""

    Z: np.ndarray
    traces: list[list[np.ndarray]] | None
    non_finite: dict[int, tuple[float, float]]


def _advance(
    model: Model, x0: np.ndarray, P: np.ndarray, PD: np.ndarray, lean: LeanStep, inputs: LaneInputs,
    dt: float, n_max: int, ball: float, *, backend: str, threads: int, trace: bool, t0: float = 0.0,
) -> _Run:  # fmt: skip
    """The only simulation loop: chunks of all running lanes until each hits, fails or times out."""
    L, lanes = ChunkAccumulator(model.nx, model.stiffening), x0.shape[0]
    Z = np.zeros((lanes, L.nz))
    polar0, y0, tau0, margin0 = buffered(_mapped(_start_function(model), lanes, 1))(x0.T, P)[0].T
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
    while done < n_max and running.any():
        n = min(CHUNK if kernel is None else KERNEL_SPAN, n_max - done)
        idx = np.flatnonzero(running)  # lanes that hit drop out: no work after impact
        if kernel is not None:  # compiled: lanes as the inner, vectorised loop, stopping at events
            table, lane_group, scale = inputs.table(t0 + done * dt, dt, n, idx)
            end = np.ascontiguousarray(Z[idx].T)
            rest = [P[:, idx], PD[:, idx], np.full((1, idx.size), dt), np.full((1, idx.size), ball)]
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
                runners[n, width] = buffered(_mapped(fn, width, min(threads, width)))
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
    return _Run(Z, traces, non_finite)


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
    lean, PD = _derive(model, P)
    PD = PD.reshape(lean.n_pd, lanes)
    n_max = int(math.ceil(t_max / dt - 1e-9))
    run = _advance(model, x0, P, PD, lean, inputs, dt, n_max, ball,
                   backend=backend, threads=threads, trace=trace)  # fmt: skip
    L, Z = ChunkAccumulator(model.nx, model.stiffening), run.Z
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
    polar0 = buffered(_mapped(_start_function(model), lanes, 1))(x0.T, P)[0][:, 0]
    for i in np.flatnonzero(polar0 >= ball):  # the first step would "hit", at rest
        out[i] = ball_behind_error(subjects[i], float(polar0[i]))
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
    L, Z, nh = ChunkAccumulator(model.nx, model.stiffening), run.Z[hit], hit.size
    k_hit, x_k = Z[:, L["k_hit"]].astype(int), Z[:, L["x"]]
    # the probe is mapped over all the batch's lanes, whichever hit: one map width per batch
    # size (mapping a compiled Function costs far more than a probe: `golfswing bench`), the
    # others compute throw-away steps
    width = len(subjects)
    lanes = np.concatenate([hit, np.full(width - nh, hit[0])])
    # serial: CasADi's thread map costs more per lane and call than the probe itself
    probe = buffered(_mapped(probe_function(model, backend, lean), width, 1))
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
    margin_hit, speed_hit, y_hit, tau_hit = at_hit[:, 1:5].T
    last = np.where(margin_hit > 0, k_hit + 1, Z[:, L["last"]].astype(int))
    x_last = Z[:, L["x_last"]]

    def margin_after(sel: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        events = partial(sel, x_last[sel], last[sel], h)[1]
        return events[:, EVENT_MARGIN], events[:, EVENT_MARGIN_RATE]

    # a contact that ends inside the impact step: the impact state's margin is the far end
    m_next = np.where(last == k_hit, margin_hit, Z[:, L["m_next"]])
    release = release_times(last, k_hit, t_hit, margin_after, (Z[:, L["m_last"]], m_next), dt)
    omega = clamped_omega(model, P[:, hit]) if modes else np.zeros((nh, 0))
    for m, i in enumerate(hit):
        s = subjects[i]
        shapes_differ = _shape_entries_differ(model, s, P[:, i]) if check_shapes else ()
        if run.traces is not None:  # the grid states 0..k_hit, then the impact state
            n = k_hit[m] + 1
            t, x = np.empty(n + 1), np.empty((n + 1, model.nx))
            t[:n], t[n] = dt * np.arange(n), t_hit[m]
            x[0], x[n], rows = initial_state(s), x_hit[m], 1
            for piece in run.traces[i]:
                take = min(len(piece), n - rows)
                x[rows : rows + take], rows = piece[:take], rows + take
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


@lru_cache(maxsize=16)
def _clamped_matrices(model: Model) -> ca.Function:
    """``p -> (B_qq, K_qq)``: the flexible mass block and the shaft's stiffness ``d(K q)/dq`` of the
    model graph at rest (grip clamped), whose generalised eigenvalues are the clamped shaft's
    ``omega^2`` (the modes of :func:`~golfswing_ocp.model.club_modes`, from the parameters)."""
    x, p = ca.SX.sym("x", model.nx), ca.SX.sym("p", model.step.size_in(2))
    B, _, Kq = model.terms(x, p)[:3]
    n = model.nx // 2
    K = ca.substitute(ca.jacobian(Kq[2:n], x[2:n]), x, ca.DM.zeros(model.nx))
    Bqq = ca.substitute(B[2:n, 2:n], x, ca.DM.zeros(model.nx))
    return ca.Function("swing_clamped_matrices", [p], [Bqq, K])


def clamped_omega(model: Model, P: np.ndarray) -> np.ndarray:
    """The clamped shaft's natural frequencies (rad/s, ascending) of each parameter vector (a
    column of ``P``): what :class:`SwingResult.omega` reports, from the parameters simulated."""
    P = np.asarray(P, dtype=float)
    return _clamped_omega(model, P.tobytes(order="F"), P.shape[1]).copy()


@lru_cache(maxsize=64)
def _clamped_omega(model: Model, p_bytes: bytes, lanes: int) -> np.ndarray:
    """:func:`clamped_omega` by value: its mapped call and eigen-solve cost as much as a third of
    a compiled swing, and a single swing's parameters repeat from call to call."""
    P, n = np.frombuffer(p_bytes).reshape(-1, lanes, order="F"), model.n_modes
    B, K = _mapped(_clamped_matrices(model), lanes, 1)(P)
    B = np.array(B).reshape(n, lanes, n).transpose(1, 0, 2)
    K = np.array(K).reshape(n, lanes, n).transpose(1, 0, 2)
    w2 = np.linalg.eigvals(np.linalg.solve(B, K)).real  # B, K symmetric positive definite: real
    return np.sqrt(np.sort(w2, axis=1))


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


def locate_impact(
    model: Model, x_k: np.ndarray, k: int, polar_k: float, p: np.ndarray, torque: TorqueFn,
    dt: float, ball: float, backend: str = "vm",
) -> tuple[float, np.ndarray]:  # fmt: skip
    """The impact inside the step ``k`` from the state ``x_k`` (unwrapped head angle
    ``polar_k``) under ``torque``: the engine's in-step location for a trajectory computed
    elsewhere (the impedance plant). Returns the time into the step and the impact state."""
    lean, pd = _derive(model, p)
    inputs = LaneInputs([torque], [None])
    probe = buffered(probe_function(model, backend, lean))
    lane, kk = np.array([0]), np.array([k])

    def step(h: np.ndarray):
        U = inputs.partial(lane, kk, h, dt)
        return probe(x_k, U.reshape(-1, 2).T, p, pd, h)

    end = step(np.array([dt]))[1][0, EVENT_POLAR]  # the step's end: the first guess
    polar_and_rate = [EVENT_POLAR, EVENT_POLAR_RATE]
    h_hit = impact_in_step(lambda h: tuple(step(h)[1][:, polar_and_rate].T), np.array([polar_k]),
                           np.array([_unwrap_near(end, polar_k)]), ball, dt)  # fmt: skip
    return float(h_hit[0]), step(h_hit)[0].ravel()


def integrate(
    model: Model,
    x0: np.ndarray,
    p: np.ndarray,
    tau1: TorqueFn,
    dt: float,
    n_steps: int,
    tau2: TorqueFn | None = None,
    t0: float = 0.0,
    backend: str = "vm",
) -> np.ndarray:
    """States after each of ``n_steps`` RK4 steps from ``x0``: an (n_steps + 1, model.nx) array
    (the engine's loop with no ball to stop at)."""
    p = np.asarray(p, dtype=float)
    check_layout(model.layout, p, "the parameter vector p")
    check_state(model.layout, np.asarray(x0), "the start state x0")
    lean, pd = _derive(model, p)
    run = _advance(model, np.asarray(x0, dtype=float)[None, :], p[:, None], pd.reshape(-1, 1),
                   lean, LaneInputs([tau1], [tau2]), dt, n_steps, math.inf,
                   backend=backend, threads=1, trace=True, t0=t0)  # fmt: skip
    return np.vstack([np.asarray(x0, dtype=float)[None, :], *run.traces[0]])


def simulate(
    subject: Subject,
    *,
    torque: TorqueFn | None = None,
    wrist_torque: TorqueFn | None = None,
    p: np.ndarray | None = None,
    dt: float | None = None,
    t_max: float | None = None,
    model: Model | None = None,
    backend: str = "vm",
    max_steps: int = MAX_STEPS,
) -> SwingResult:
    """Simulate ``subject`` from the start of the downswing to impact: a batch of one lane.

    Parameters
    ----------
    subject : the robot or golfer (problem file data).
    torque : shoulder torque tau1(t), vectorised; default the subject's trapezoid.
    wrist_torque : optional active wrist torque tau2(t).
    p : model parameter vector; default :func:`parameter_vector` of the subject.
    dt, t_max : step and horizon; default from the subject's [swing] table.
    model : the model Functions; default the hard-contact model of the subject's club.
    backend : ``'vm'`` (CasADi virtual machine) or ``'compiled'`` (generated C, -O3, cached).
    max_steps : the most RK4 steps ``t_max / dt`` may take (:data:`.stepsize.MAX_STEPS`).

    Warns
    -----
    AccuracyWarning : the step resolves the club's vibration or the stopper contact poorly
        (also in ``result.warnings``).
    ModelRangeWarning : the paper's linear shaft bent beyond the range of any shaft model here
        (also in ``result.warnings``).

    Raises
    ------
    StepSizeError : a step RK4 cannot take (see :func:`check_step`).
    NoImpactError : the head does not reach the ball angle within ``t_max``.
    NonFiniteStateError : the state overflowed (inputs far beyond the model's range).
    ModelValidityError : a stiffened shaft bent beyond its second-order model.
    """
    model = model_for(subject.club) if model is None else model
    given = p is not None  # the subject's own p holds its club's shapes by construction
    p = parameter_vector(subject) if p is None else np.asarray(p, dtype=float)
    check_layout(model.layout, p, "the parameter vector p")
    dt = subject.swing.dt if dt is None else dt
    t_max = subject.swing.t_max if t_max is None else t_max
    step_warnings = check_step(subject, p, model, dt, t_max, max_steps=max_steps)
    for text in step_warnings:
        warnings.warn(text, AccuracyWarning, stacklevel=2)
    (result,) = run_lanes(
        model, [subject], p[:, None], torques=[subject.torque if torque is None else torque],
        wrist_torques=[wrist_torque], dt=dt, t_max=t_max, backend=backend, trace=True, check_shapes=given,
    )  # fmt: skip
    if isinstance(result, Exception):
        raise result
    noted = with_notes(subject, model, result, step_warnings)
    for text in result.warnings:
        warnings.warn(text, ResultFieldWarning, stacklevel=2)
    for text in noted.warnings[len(step_warnings) + len(result.warnings) :]:
        warnings.warn(text, ModelRangeWarning, stacklevel=2)
    return noted


class ResultFieldWarning(AccuracyWarning):
    """A field of a result that the parameters simulated cannot give (see :func:`shape_warning`):
    it is NaN."""


class ModelRangeWarning(AccuracyWarning):
    """The paper's linear shaft bent beyond any range it can describe (see
    :func:`~golfswing_ocp.model.second_order_tip_limit`): its numbers are not physical."""


def _linear_range_warnings(
    subject: Subject, model: Model, result: SwingResult, inside: bool | None = None
) -> list[str]:
    """The linear shaft has no guard of its own (the stiffened one refuses such swings): warn where
    its peak tip deflection passes the bound of the second-order model of the same club."""
    if inside is None and not model.stiffening:
        inside = within_tip_limit(subject, result.peak_tip_deflection)
    if model.stiffening or inside:
        return []
    limit = second_order_tip_limit(subject)  # for the message: bisected only where it is passed
    return [
        f"{subject.name}: the paper's linear shaft bends to a tip deflection of "
        f"{result.peak_tip_deflection:.3g} m ({100 * result.peak_tip_deflection / subject.club.a3:.0f} % "
        f"of the shaft's length), beyond {limit:.3g} m, where even the second-order shaft with "
        "centrifugal stiffening stops being valid: the linear beam's head speed, deflection and "
        "slope here are not physical (geometric_stiffening = true refuses such a swing)"
    ]
