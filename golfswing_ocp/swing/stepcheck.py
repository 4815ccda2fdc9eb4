"""The swing's start and its step check: the state of SPEC section 4 at the top of the
downswing, the linearised modes of the swing's phases (:class:`LinearModes`), and the verdict on
a fixed RK4 step against the fastest of them (stable, accurate, or refused with the mode named);
the horizon's bound on a swing's steps and memory."""


from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from ..model import (
    NU,
    Model,
    layout_for,
    model_for,
    parameter_vector,
    set_parameters,
)
from ..params import Subject
from ..stepsize import (
    MAX_STEPS,
    STEP_BYTES,
    STEP_SECONDS,
    ModeLimit,
    StepSizeError,
    accurate_steps,
    describe_mode,
    inaccurate,
    physical_memory,
    stable_steps,
    unstable_mode,
)
from .graph import mapped
from .result import SwingResult, linear_range_warnings

__all__ = [
    "LinearModes",
    "check_horizon",
    "check_step",
    "clamped_omega",
    "initial_state",
    "lane_modes",
    "lane_step_rule",
    "linear_modes",
    "linear_rates",
    "phase_step_check",
    "with_notes",
]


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
    lin, n, be = mapped(_linearisation(model), lanes, 1), model.layout.nq, model.layout.beta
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
    """The step rule of :mod:`golfswing_ocp.stepsize` on every mode of both linearisations: raise for any mode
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
    ranges = linear_range_warnings(subject, model, result, inside)
    return replace(result, warnings=(*step_warnings, *result.warnings, *ranges))


def _bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


def check_step(
    subject: Subject, p: np.ndarray, model: Model, dt: float, t_max: float, *, max_steps: int = MAX_STEPS
) -> list[str]:
    """The step rule of :mod:`golfswing_ocp.stepsize` for one swing: refuse what RK4 cannot do,
    warn where it is poor.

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
    B, K = mapped(_clamped_matrices(model), lanes, 1)(P)
    B = np.array(B).reshape(n, lanes, n).transpose(1, 0, 2)
    K = np.array(K).reshape(n, lanes, n).transpose(1, 0, 2)
    w2 = np.linalg.eigvals(np.linalg.solve(B, K)).real  # B, K symmetric positive definite: real
    return np.sqrt(np.sort(w2, axis=1))
