"""Fixed-step RK4 simulation of a swing to impact, on the model graph.

The integrator is the model's RK4 step wrapped in ``Function.mapaccum``: a chunk of steps is
one call into CasADi (its virtual machine, or compiled C), never a Python loop per step.
Chunks are evaluated until the head passes the ball; the impact (SPEC section 4) and the
wrist release (SPEC section 3) are then located *inside* their steps by root finding on a
partial RK4 step from the step's start, so both are as accurate as the integration itself.
The event helpers (``crossing_step``, ``impact_in_step``, ``last_contact``, ``release_times``,
``brentq_lanes``) work on arrays of lanes: one swing here is a batch of one, and the sweep's
batch (``golfswing_ocp.sweep``) locates the events of many swings with the same code.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from .errors import InputError
from .impact import ball_speed, tip_slope
from .model import NU, Model, check_mass_matrix, club_modes, model_for, parameter_vector
from .params import Subject
from .stepsize import (
    MAX_STEPS,
    RK4_REAL_STABILITY,
    RK4_STABILITY,
    AccuracyWarning,
    StepSizeError,
    inaccurate,
    unstable,
    unstable_decay,
)

__all__ = [
    "BufferedFunction",
    "NoImpactError",
    "NonFiniteStateError",
    "SwingResult",
    "brentq_lanes",
    "check_step",
    "chunk_function",
    "crossing_step",
    "impact_in_step",
    "initial_state",
    "integrate",
    "last_contact",
    "linear_rates",
    "no_impact_error",
    "non_finite_error",
    "on_backend",
    "probe_function",
    "release_times",
    "simulate",
    "stage_inputs",
    "stage_times",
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

    ``dt`` and ``peak_torque`` (the largest |input torque| of that chunk, N m), when known, are
    named in the message: they are the usual causes.
    """
    run = f"RK4 at dt = {dt:g} s, " if dt is not None else ""
    torque = f"torques up to {peak_torque:.3g} N m, " if peak_torque is not None else ""
    return NonFiniteStateError(
        f"{name}: the simulated swing ({run}{torque}from t = {t:.4f} s) reached a non-finite state "
        "(inf or NaN): the inputs are beyond what the model can describe; check the torque "
        "(peak_n_m) and the subject's masses, lengths and stiffnesses for a typo"
    )


def initial_state(subject: Subject) -> np.ndarray:
    """SPEC section 4: theta0, beta0, no bending, all rates zero."""
    x0 = np.zeros(2 * (2 + subject.club.modes))
    x0[0], x0[1] = subject.swing.theta0, subject.swing.beta0
    return x0


@lru_cache(maxsize=8)
def _state_jacobian(model: Model) -> ca.Function:
    """``(x, p) -> df/dx`` at zero input: the linearised dynamics, from the model graph."""
    x, p = ca.SX.sym("x", model.nx), ca.SX.sym("p", model.f.size_in(2))
    return ca.Function("swing_jacobian", [x, p], [ca.jacobian(model.f(x, ca.DM.zeros(NU), p), x)])


#: The wrist angle, beyond the stopper or short of it, at which the rates of the contact and of
#: the free wrist are taken: far beyond the smooth law's gap width (1e-4 rad), small against a swing.
_CONTACT_PROBE = 1e-3


def linear_rates(subject: Subject, p: np.ndarray, model: Model) -> tuple[float, float]:
    """The fastest rates the integrator meets at the start of the swing, from the linearised model.

    Returns ``(omega, r)``: ``omega`` (rad/s), the largest ``|lambda|`` of the oscillatory
    eigenvalues with the wrist free (the flexible club on a free wrist vibrates faster than the
    clamped shaft of ``club_modes``: 370 against 297 rad/s for the robot's club); ``r`` (1/s), the
    largest ``|lambda|`` of the real eigenvalues with the wrist pressed on the stopper (its stiff,
    overdamped contact). Both at rest: a spinning shaft stiffens, which :mod:`.stepsize` leaves
    to the caller's frequency.
    """
    x0 = initial_state(subject)
    return _linear_rates(model, np.asarray(p, dtype=float).tobytes(), x0.tobytes(), subject.wrist.beta_s)


@lru_cache(maxsize=256)
def _linear_rates(model: Model, p_bytes: bytes, x0_bytes: bytes, beta_s: float) -> tuple[float, float]:
    """:func:`linear_rates` by value: a Jacobian costs more than a compiled swing's stepping."""
    jac, p, x = _state_jacobian(model), np.frombuffer(p_bytes), np.frombuffer(x0_bytes).copy()
    x[1] = min(x[1], beta_s - _CONTACT_PROBE)
    free = np.linalg.eigvals(np.array(jac(x, p)))
    x[1] = beta_s + _CONTACT_PROBE
    contact = np.linalg.eigvals(np.array(jac(x, p)))
    oscillating = free[np.abs(free.imag) > 1e-9 * np.abs(free)]
    real = contact[np.abs(contact.imag) <= 1e-9 * np.abs(contact)]
    return float(np.abs(oscillating).max(initial=0.0)), float(np.abs(real).max(initial=0.0))


def check_step(
    subject: Subject, p: np.ndarray, model: Model, dt: float, t_max: float, *, max_steps: int = MAX_STEPS
) -> list[str]:
    """The step rule of :mod:`.stepsize` for one swing: refuse what RK4 cannot do, warn where it is poor.

    Raises
    ------
    StepSizeError : ``dt`` or ``t_max`` not positive and finite, ``dt >= t_max``, more than
        ``max_steps`` steps, or ``omega dt`` beyond RK4's stability for the fastest vibration.

    Returns
    -------
    Warnings (text): the vibration or the stopper contact is poorly resolved at this step.
    """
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
    if n > max_steps:
        raise StepSizeError(
            f"{name}: dt = {dt:g} s over t_max = {t_max:g} s is {n:.3g} RK4 steps, beyond the bound of "
            f"{max_steps:,} (a million steps hold ~300 MB of states; the subject's "
            f"dt_s = {subject.swing.dt:g} s takes {t_max / subject.swing.dt:,.0f}); use a longer step, "
            "or raise the bound (simulate(..., max_steps=N), golfswing simulate --max-steps N)"
        )
    omega, rate = linear_rates(subject, p, model)
    reason = unstable(omega * dt)
    if reason is not None:
        raise StepSizeError(
            f"{name}: dt = {dt:g} s is too long for the club's fastest vibration, {omega:.4g} rad/s: "
            f"{reason}; use dt < {RK4_STABILITY / omega:.3g} s (the subject's dt_s is {subject.swing.dt:g} s)"
        )
    out = []
    reason = inaccurate(omega * dt)
    if reason is not None:
        out.append(
            f"{name}: dt = {dt:g} s resolves the club's fastest vibration ({omega:.4g} rad/s) poorly, "
            f"{reason}; head speed and bending may be wrong"
        )
    reason = unstable_decay(rate * dt)
    if reason is not None:  # a one-sided contact bounces off instead of blowing up: a warning
        out.append(
            f"{name}: dt = {dt:g} s is too long for the wrist stopper's contact, which decays at "
            f"{rate:.4g} 1/s: {reason}, so the contact chatters instead of holding and the release "
            f"and head speed may be wrong; dt < {RK4_REAL_STABILITY / rate:.3g} s resolves it"
        )
    return out


def stage_times(t0: float | np.ndarray, dt: float, n: int, h: float | np.ndarray | None = None) -> np.ndarray:
    """The RK4 stage times t, t+h/2, t+h of ``n`` steps of ``dt`` from ``t0`` (h defaults to dt).

    Scalars give the 3n times of one swing; arrays ``t0`` and ``h`` of one entry per lane (with
    ``n = 1``) give one row of 3 times per lane, computed by the same operations.
    """
    h = dt if h is None else np.asarray(h)
    starts = np.asarray(t0)[..., None] + dt * np.arange(n)
    offsets = np.stack([np.zeros_like(h), 0.5 * h, h], axis=-1)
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


@lru_cache(maxsize=16)
def chunk_function(model: Model, n: int, backend: str) -> ca.Function:
    """``n`` RK4 steps (mapaccum) followed by the monitor of every state they reach."""
    steps = model.step.mapaccum(f"swing_steps_{model.contact}_{n}", n)
    # p and h are declared once per chunk, not stacked per step as mapaccum's own inputs are
    x0, p, h = ca.MX.sym("x0", model.nx), ca.MX.sym("p", model.step.size_in(2)), ca.MX.sym("h")
    U = ca.MX.sym("U", *steps.size_in(1))
    X = steps(x0, U, p, h)
    _, _, polar, y_tip = model.head.map(n)(X, p)
    tau_stop, margin = model.stopper.map(n)(X, p)
    fn = ca.Function(
        f"swing_chunk_{model.contact}_{n}",
        [x0, U, p, h],
        [X, ca.vertcat(polar, y_tip, tau_stop, margin)],
        ["x0", "U", "p", "h"],
        ["X", "monitor"],
    )
    return on_backend(fn, backend)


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
    One instance per simulate() call: the bound arrays are its state, so it is never shared.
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


@lru_cache(maxsize=8)
def probe_function(model: Model, backend: str = "vm") -> ca.Function:
    """A partial RK4 step and the event functions at its end, in one call."""
    x, p, h = ca.MX.sym("x", model.nx), ca.MX.sym("p", model.step.size_in(2)), ca.MX.sym("h")
    U = ca.MX.sym("U", NU, 3)
    x_next = model.step(x, U, p, h)
    polar = model.head(x_next, p)[2]
    margin = model.stopper(x_next, p)[1]
    return on_backend(ca.Function("swing_probe", [x, U, p, h], [x_next, ca.vertcat(polar, margin)]), backend)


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
    """States after each of ``n_steps`` RK4 steps from ``x0``: an (n_steps + 1, model.nx) array."""
    out = [np.asarray(x0, dtype=float)[None, :]]
    runners: dict[int, BufferedFunction] = {}
    done = 0
    while done < n_steps:
        n = min(CHUNK, n_steps - done)
        if n not in runners:
            runners[n] = BufferedFunction(chunk_function(model, n, backend))
        U = stage_inputs(tau1, tau2, t0 + done * dt, dt, n)
        out.append(runners[n](out[-1][-1], U, p, dt)[0])
        done += n
    return np.vstack(out)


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
    omega: np.ndarray
    peak_stopper_torque: float
    meta: dict = field(default_factory=dict)
    #: the step rule's warnings (:func:`check_step`): where they are, the numbers are inaccurate
    warnings: tuple[str, ...] = ()
    tip_deflection_impact: float = math.nan  # y(L) along n_psi at impact (m)
    tip_slope_impact: float = math.nan  # y'(L) at impact (rad), see golfswing_ocp.impact
    ball_speed: float = math.nan  # after a square impact (m/s), see golfswing_ocp.impact

    @property
    def theta(self) -> np.ndarray:
        return self.x[:, 0]

    @property
    def beta(self) -> np.ndarray:
        return self.x[:, 1]

    @property
    def impact_state(self) -> np.ndarray:
        return self.x[-1]

    def summary(self) -> dict:
        """The impact summary as plain JSON-ready numbers."""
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
        }


def _unwrap_near(angle: np.ndarray, reference: np.ndarray) -> np.ndarray:
    return angle + 2 * math.pi * np.round((reference - angle) / (2 * math.pi))


# --------------------------------------------------------------------------------------------
# Event location, lane by lane: one swing is a batch of one, a sweep's block a batch of many
# --------------------------------------------------------------------------------------------
def brentq_lanes(
    f: Callable[[np.ndarray], np.ndarray],
    a: np.ndarray,
    b: np.ndarray,
    *,
    xtol: float,
    rtol: float,
    maxiter: int = 100,
) -> np.ndarray:
    """Roots of ``f`` in the brackets ``[a_i, b_i]``, all lanes at once.

    The algorithm is scipy's ``brentq`` (Brent 1973 as written in scipy/optimize/Zeros/brentq.c)
    operation for operation, so each lane returns the bit pattern scipy returns for it; a lane
    that has converged is frozen while the others continue.

    Parameters
    ----------
    f : maps an array of abscissae (one per lane) to an array of values. It is always called
        on every lane, so it can be one mapped CasADi call.
    a, b : the brackets; ``f(a)`` and ``f(b)`` must differ in sign on every lane.
    xtol, rtol, maxiter : as for ``scipy.optimize.brentq``.

    Returns
    -------
    The roots, one per lane.
    """
    if np.size(a) == 1:
        # One lane (every single swing): scipy's C loop gives the same bits without the ~50 us
        # of numpy bookkeeping per iteration that the lane-wise form costs.
        def f1(v: float) -> float:
            return float(np.asarray(f(np.array([v])), dtype=float)[0])

        a1, b1 = float(np.ravel(a)[0]), float(np.ravel(b)[0])
        return np.array([brentq(f1, a1, b1, xtol=xtol, rtol=rtol, maxiter=maxiter)])
    xpre, xcur = np.array(a, dtype=float), np.array(b, dtype=float)
    fpre, fcur = np.array(f(xpre), dtype=float), np.array(f(xcur), dtype=float)
    if np.isnan(fpre).any() or np.isnan(fcur).any():
        raise ValueError("brentq_lanes: the function is NaN at a bracket end")
    root = np.where(fpre == 0, xpre, np.where(fcur == 0, xcur, np.nan))
    done = (fpre == 0) | (fcur == 0)
    if np.any(~done & (np.signbit(fpre) == np.signbit(fcur))):
        raise ValueError("brentq_lanes: f(a) and f(b) must have different signs")
    xblk, fblk, spre, scur = (np.zeros_like(xpre) for _ in range(4))
    for _ in range(maxiter):
        if done.all():
            return root
        act = ~done
        flip = act & (fpre != 0) & (fcur != 0) & (np.signbit(fpre) != np.signbit(fcur))
        xblk, fblk = np.where(flip, xpre, xblk), np.where(flip, fpre, fblk)
        spre, scur = np.where(flip, xcur - xpre, spre), np.where(flip, xcur - xpre, scur)
        swap = act & (np.abs(fblk) < np.abs(fcur))
        xpre, xcur, xblk = (np.where(swap, u, v) for u, v in ((xcur, xpre), (xblk, xcur), (xcur, xblk)))
        fpre, fcur, fblk = (np.where(swap, u, v) for u, v in ((fcur, fpre), (fblk, fcur), (fcur, fblk)))
        delta = (xtol + rtol * np.abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        converged = act & ((fcur == 0) | (np.abs(sbis) < delta))
        root, done = np.where(converged, xcur, root), done | converged
        act = ~done
        with np.errstate(divide="ignore", invalid="ignore"):  # lanes that bisect discard these
            interpolate = -fcur * (xcur - xpre) / (fcur - fpre)
            dpre, dblk = (fpre - fcur) / (xpre - xcur), (fblk - fcur) / (xblk - xcur)
            extrapolate = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
        stry = np.where(xpre == xblk, interpolate, extrapolate)
        short = (np.abs(spre) > delta) & (np.abs(fcur) < np.abs(fpre))
        short &= 2 * np.abs(stry) < np.minimum(np.abs(spre), 3 * np.abs(sbis) - delta)
        spre = np.where(act, np.where(short, scur, sbis), spre)
        scur = np.where(act, np.where(short, stry, sbis), scur)
        xpre, fpre = np.where(act, xcur, xpre), np.where(act, fcur, fpre)
        step = np.where(np.abs(scur) > delta, scur, np.where(sbis > 0, delta, -delta))
        xcur = np.where(act, xcur + step, xcur)
        if act.any():
            fcur = np.where(act, np.asarray(f(xcur), dtype=float), fcur)
    raise RuntimeError(f"brentq_lanes: no convergence in {maxiter} iterations")


def crossing_step(polar: np.ndarray, ball: float) -> np.ndarray:
    """The step that crosses the ball angle: per row of unwrapped polar angles of the states
    0, 1, ..., the index k of the first state after which the head is at or past the ball
    (polar[k] < ball <= polar[k + 1]). Every row must reach the ball."""
    return np.argmax(polar >= ball, axis=-1) - 1


def impact_in_step(
    polar_after: Callable[[np.ndarray], np.ndarray], polar_k: np.ndarray, ball: float, dt: float
) -> np.ndarray:
    """Length of the partial step from each lane's crossing step start to the ball angle.

    ``polar_after(h)`` is the (wrapped) polar angle of the head after partial steps of lengths
    ``h`` (one per lane) from the crossing steps' start states, whose unwrapped angles are
    ``polar_k``.
    """

    def gap(h: np.ndarray) -> np.ndarray:
        return _unwrap_near(polar_after(h), polar_k) - ball

    n = np.shape(polar_k)
    return brentq_lanes(gap, np.zeros(n), np.full(n, dt), xtol=1e-14 * max(dt, 1.0), rtol=1e-15)


def last_contact(margin: np.ndarray) -> np.ndarray:
    """Per row of stopper margins (states 0, 1, ...): the index of the last state in contact
    (margin > 0), or -1 where the wrist never touches the stopper."""
    in_contact = margin > 0
    last = in_contact.shape[-1] - 1 - np.argmax(in_contact[..., ::-1], axis=-1)
    return np.where(in_contact.any(axis=-1), last, -1)


def release_times(
    last: np.ndarray,
    k_hit: np.ndarray,
    t_hit: np.ndarray,
    margin_after: Callable[[np.ndarray, np.ndarray], np.ndarray],
    dt: float,
) -> np.ndarray:
    """End of the last contact interval before impact, per lane (SPEC 3); NaN for never.

    ``last`` indexes the last state in contact among the grid states 0..k_hit and the impact
    state (index k_hit + 1). ``margin_after(lanes, h)`` is the stopper margin after partial
    steps of lengths ``h`` from the states ``last`` of those lanes.
    """
    out = np.full(np.shape(last), np.nan)
    out = np.where(last >= k_hit + 1, t_hit, out)  # still on the stopper at impact: never let go
    out = np.where(last == k_hit, dt * last, out)  # contact ends in the impact step; no steps beyond
    lanes = np.flatnonzero((last >= 0) & (last < k_hit))
    if lanes.size:
        n = lanes.size
        h = brentq_lanes(
            lambda h: margin_after(lanes, h), np.zeros(n), np.full(n, dt), xtol=1e-15, rtol=1e-14
        )
        out[lanes] = dt * last[lanes] + h
    return out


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
    """Simulate ``subject`` from the start of the downswing to impact.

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

    Raises
    ------
    StepSizeError : a step RK4 cannot take (see :func:`check_step`).
    NoImpactError : the head does not reach the ball angle within ``t_max``.
    NonFiniteStateError : the state overflowed (inputs far beyond the model's range).
    """
    model = model_for(subject.club) if model is None else model
    p = parameter_vector(subject) if p is None else np.asarray(p, dtype=float)
    tau1 = subject.torque if torque is None else torque
    dt = subject.swing.dt if dt is None else dt
    t_max = subject.swing.t_max if t_max is None else t_max
    ball = subject.swing.ball_angle
    step_warnings = check_step(subject, p, model, dt, t_max, max_steps=max_steps)
    for text in step_warnings:
        warnings.warn(text, AccuracyWarning, stacklevel=2)
    n_max = int(math.ceil(t_max / dt - 1e-9))

    x0 = initial_state(subject)
    _, _, polar0, y0 = model.head(x0, p)
    tau0, margin0 = (float(v) for v in model.stopper(x0, p))
    chunks, monitors = [x0[None, :]], [np.array([[float(polar0)], [float(y0)], [tau0], [margin0]])]
    runners: dict[int, BufferedFunction] = {}
    done, hit = 0, False
    while done < n_max and not hit:
        n = min(CHUNK, n_max - done)
        if n not in runners:
            runners[n] = BufferedFunction(chunk_function(model, n, backend))
        U = stage_inputs(tau1, wrist_torque, done * dt, dt, n)
        X, mon = runners[n](chunks[-1][-1], U, p, dt)
        mon = mon.T
        check_mass_matrix(model, X[np.all(np.isfinite(X), axis=1)], p, subject.name, (done + 1) * dt, dt)
        if not np.all(np.isfinite(X)):
            raise non_finite_error(subject.name, done * dt, dt=dt, peak_torque=float(np.abs(U).max()))
        mon[0] = np.unwrap(np.concatenate([[monitors[-1][0, -1]], mon[0]]))[1:]
        chunks.append(X)
        monitors.append(mon)
        done += n
        hit = mon[0, -1] >= ball
    polar, y_tip, tau_stop, margin = np.hstack(monitors)
    if not hit:
        raise no_impact_error(subject.name, ball, t_max, polar.max())
    k_hit = int(crossing_step(polar, ball))
    X = np.vstack(chunks)[: k_hit + 1]

    probe = BufferedFunction(probe_function(model, backend))

    def partial(k: int, h: float) -> tuple[np.ndarray, np.ndarray]:
        """State after a step of length h from X[k], and (polar angle, stopper margin) there."""
        x_next, events = probe(X[k], stage_inputs(tau1, wrist_torque, k * dt, dt, 1, h=h), p, h)
        return x_next.ravel(), events.ravel()

    def polar_after(h: np.ndarray) -> np.ndarray:
        return partial(k_hit, float(h[0]))[1][:1]

    h_hit = float(impact_in_step(polar_after, polar[k_hit : k_hit + 1], ball, dt)[0])
    x_hit = partial(k_hit, h_hit)[0]
    t_hit = k_hit * dt + h_hit
    t = np.append(dt * np.arange(k_hit + 1), t_hit)
    x = np.vstack([X, x_hit])
    u = np.zeros((t.size, 2))
    u[:, 0] = tau1(t)
    if wrist_torque is not None:
        u[:, 1] = wrist_torque(t)

    _, v_hit, _, y_hit = model.head(x_hit, p)
    tau_hit, margin_hit = (float(v) for v in model.stopper(x_hit, p))
    margin = np.append(margin[: k_hit + 1], margin_hit)
    last = last_contact(margin)
    release = float(
        release_times(
            np.array([last]),
            np.array([k_hit]),
            np.array([t_hit]),
            lambda lanes, h: partial(int(last), float(h[0]))[1][1:],
            dt,
        )[0]
    )
    return SwingResult(
        subject=subject.name,
        t=t,
        x=x,
        u=u,
        p=p,
        impact_time=float(t_hit),
        head_speed=float(np.linalg.norm(np.array(v_hit))),
        release_time=None if math.isnan(release) else release,
        peak_tip_deflection=float(max(np.abs(y_tip[: k_hit + 1]).max(), abs(float(y_hit)))),
        omega=club_modes(subject.club).omega,
        peak_stopper_torque=float(max(np.abs(tau_stop[: k_hit + 1]).max(), abs(tau_hit))),
        meta={"dt": dt, "backend": backend, "contact": model.contact},
        warnings=tuple(step_warnings),
        tip_deflection_impact=float(y_hit),
        tip_slope_impact=tip_slope(subject.club, x_hit),
        ball_speed=ball_speed(float(np.linalg.norm(np.array(v_hit))), subject.club),
    )
