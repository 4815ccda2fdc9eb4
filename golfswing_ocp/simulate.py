"""Fixed-step RK4 simulation of a swing to impact, on the model graph.

The integrator is the model's RK4 step wrapped in ``Function.mapaccum``: a chunk of steps is
one call into CasADi (its virtual machine, or compiled C), never a Python loop per step.
Chunks are evaluated until the head passes the ball; the impact (SPEC section 4) and the
wrist release (SPEC section 3) are then located *inside* their steps by root finding on a
partial RK4 step from the step's start, so both are as accurate as the integration itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from .errors import InputError
from .model import NU, NX, Model, build_model, club_modes, parameter_vector
from .params import Subject

__all__ = [
    "NoImpactError",
    "SwingResult",
    "initial_state",
    "integrate",
    "simulate",
    "stage_inputs",
]

TorqueFn = Callable[[np.ndarray], np.ndarray]
CHUNK = 500  # steps per mapaccum call: 50 ms of swing at the paper's dt


class NoImpactError(InputError):
    """The head never reached the ball within t_max: the subject or its torque cannot hit."""


def initial_state(subject: Subject) -> np.ndarray:
    """SPEC section 4: theta0, beta0, no bending, all rates zero."""
    x0 = np.zeros(NX)
    x0[0], x0[1] = subject.swing.theta0, subject.swing.beta0
    return x0


def stage_inputs(
    tau1: TorqueFn, tau2: TorqueFn | None, t0: float, dt: float, n: int, h: float | None = None
) -> np.ndarray:
    """Inputs at the RK4 stage times t, t+h/2, t+h of ``n`` steps: a 2 x 3n matrix."""
    h = dt if h is None else h
    starts = t0 + dt * np.arange(n)
    ts = (starts[:, None] + np.array([0.0, 0.5 * h, h])[None, :]).ravel()
    u = np.zeros((2, ts.size))
    u[0] = tau1(ts)
    if tau2 is not None:
        u[1] = tau2(ts)
    return u


@lru_cache(maxsize=16)
def _chunk_fn(model: Model, n: int, backend: str) -> ca.Function:
    """``n`` RK4 steps (mapaccum) followed by the monitor of every state they reach."""
    steps = model.step.mapaccum(f"swing_steps_{model.contact}_{n}", n)
    # p and h are declared once per chunk, not stacked per step as mapaccum's own inputs are
    x0, p, h = ca.MX.sym("x0", NX), ca.MX.sym("p", model.step.size_in(2)), ca.MX.sym("h")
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
    if backend == "vm":
        return fn
    if backend == "compiled":
        from .cbuild import compile_function

        return compile_function(fn)
    raise ValueError(f"backend must be 'vm' or 'compiled', got {backend!r}")


class _Buffered:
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
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, a)
        for i, r in enumerate(self.res):
            self.buf.set_res(i, r)

    def __call__(self, *args: np.ndarray | float) -> list[np.ndarray]:
        """Outputs as (columns, rows) arrays, i.e. transposed: one row per mapped evaluation."""
        for a, v in zip(self.args, args, strict=True):
            a[:] = np.ravel(v, order="F")
        self._eval()
        return [r.reshape(c, rw).copy() for r, (rw, c) in zip(self.res, self.shapes, strict=True)]


@lru_cache(maxsize=4)
def _probe_fn(model: Model) -> ca.Function:
    """A partial RK4 step and the event functions at its end, in one call."""
    x, p, h = ca.MX.sym("x", NX), ca.MX.sym("p", model.step.size_in(2)), ca.MX.sym("h")
    U = ca.MX.sym("U", NU, 3)
    x_next = model.step(x, U, p, h)
    polar = model.head(x_next, p)[2]
    margin = model.stopper(x_next, p)[1]
    return ca.Function("swing_probe", [x, U, p, h], [x_next, ca.vertcat(polar, margin)])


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
    """States after each of ``n_steps`` RK4 steps from ``x0``: an (n_steps + 1, NX) array."""
    out = [np.asarray(x0, dtype=float)[None, :]]
    runners: dict[int, _Buffered] = {}
    done = 0
    while done < n_steps:
        n = min(CHUNK, n_steps - done)
        if n not in runners:
            runners[n] = _Buffered(_chunk_fn(model, n, backend))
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
        }


def _unwrap_near(angle: float, reference: float) -> float:
    return angle + 2 * math.pi * round((reference - angle) / (2 * math.pi))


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
) -> SwingResult:
    """Simulate ``subject`` from the start of the downswing to impact.

    Parameters
    ----------
    subject : the robot or golfer (problem file data).
    torque : shoulder torque tau1(t), vectorised; default the subject's trapezoid.
    wrist_torque : optional active wrist torque tau2(t).
    p : model parameter vector; default :func:`parameter_vector` of the subject.
    dt, t_max : step and horizon; default from the subject's [swing] table.
    model : the model Functions; default the hard-contact model.
    backend : ``'vm'`` (CasADi virtual machine) or ``'compiled'`` (generated C, -O3, cached).

    Raises
    ------
    NoImpactError : the head does not reach the ball angle within ``t_max``.
    """
    model = build_model("hard") if model is None else model
    p = parameter_vector(subject) if p is None else np.asarray(p, dtype=float)
    tau1 = subject.torque if torque is None else torque
    dt = subject.swing.dt if dt is None else dt
    t_max = subject.swing.t_max if t_max is None else t_max
    ball = subject.swing.ball_angle
    n_max = int(math.ceil(t_max / dt - 1e-9))

    x0 = initial_state(subject)
    _, _, polar0, y0 = model.head(x0, p)
    tau0, margin0 = (float(v) for v in model.stopper(x0, p))
    chunks, monitors = [x0[None, :]], [np.array([[float(polar0)], [float(y0)], [tau0], [margin0]])]
    runners: dict[int, _Buffered] = {}
    done, hit = 0, False
    while done < n_max and not hit:
        n = min(CHUNK, n_max - done)
        if n not in runners:
            runners[n] = _Buffered(_chunk_fn(model, n, backend))
        U = stage_inputs(tau1, wrist_torque, done * dt, dt, n)
        X, mon = runners[n](chunks[-1][-1], U, p, dt)
        mon = mon.T
        if not np.all(np.isfinite(X)):
            raise FloatingPointError(f"{subject.name}: non-finite state near t = {done * dt:.4f} s")
        mon[0] = np.unwrap(np.concatenate([[monitors[-1][0, -1]], mon[0]]))[1:]
        chunks.append(X)
        monitors.append(mon)
        done += n
        hit = mon[0, -1] >= ball
    polar, y_tip, tau_stop, margin = np.hstack(monitors)
    if not hit:
        raise NoImpactError(
            f"{subject.name}: the club head never reached the ball angle "
            f"{math.degrees(ball):.1f} deg within t_max = {t_max} s "
            f"(it got to {math.degrees(polar.max()):.1f} deg)"
        )
    k_hit = int(np.argmax(polar >= ball)) - 1  # the step that crosses the ball angle
    X = np.vstack(chunks)[: k_hit + 1]

    probe = _Buffered(_probe_fn(model))

    def partial(k: int, h: float) -> tuple[np.ndarray, np.ndarray]:
        """State after a step of length h from X[k], and (polar angle, stopper margin) there."""
        x_next, events = probe(X[k], stage_inputs(tau1, wrist_torque, k * dt, dt, 1, h=h), p, h)
        return x_next.ravel(), events.ravel()

    def head_gap(h: float) -> float:
        return _unwrap_near(partial(k_hit, h)[1][0], polar[k_hit]) - ball

    h_hit = brentq(head_gap, 0.0, dt, xtol=1e-14 * max(dt, 1.0), rtol=1e-15)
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
    release = _release_time(margin, t, lambda k, h: partial(k, h)[1][1], dt)
    return SwingResult(
        subject=subject.name,
        t=t,
        x=x,
        u=u,
        p=p,
        impact_time=float(t_hit),
        head_speed=float(np.linalg.norm(np.array(v_hit))),
        release_time=release,
        peak_tip_deflection=float(max(np.abs(y_tip[: k_hit + 1]).max(), abs(float(y_hit)))),
        omega=club_modes(subject.club).omega,
        peak_stopper_torque=float(max(np.abs(tau_stop[: k_hit + 1]).max(), abs(tau_hit))),
        meta={"dt": dt, "backend": backend, "contact": model.contact},
    )


def _release_time(
    margin: np.ndarray, t: np.ndarray, margin_at: Callable[[int, float], float], dt: float
) -> float | None:
    """End of the last contact interval before impact, located inside its step."""
    in_contact = margin > 0
    if not in_contact.any():
        return None
    last = int(np.flatnonzero(in_contact)[-1])
    if last >= t.size - 1:
        return float(t[-1])  # still on the stopper at impact: it never let go
    if last == t.size - 2:  # the contact ends in the impact step; no steps beyond it
        return float(t[last])
    return float(t[last] + brentq(lambda h: margin_at(last, h), 0.0, dt, xtol=1e-15, rtol=1e-14))
