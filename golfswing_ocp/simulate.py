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
from .model import NX, Model, build_model, club_modes, parameter_vector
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
    fn = model.step.mapaccum(f"swing_chunk_{model.contact}_{n}", n)
    if backend == "vm":
        return fn
    if backend == "compiled":
        from .cbuild import compile_function

        return compile_function(fn)
    raise ValueError(f"backend must be 'vm' or 'compiled', got {backend!r}")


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
    done = 0
    while done < n_steps:
        n = min(CHUNK, n_steps - done)
        U = stage_inputs(tau1, tau2, t0 + done * dt, dt, n)
        X = np.array(_chunk_fn(model, n, backend)(out[-1][-1], U, p, dt)).T
        out.append(X)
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

    chunks = [initial_state(subject)[None, :]]
    polar = [float(model.head(chunks[0][0], p)[2])]
    k_hit = None
    done = 0
    while done < n_max:
        n = min(CHUNK, n_max - done)
        U = stage_inputs(tau1, wrist_torque, done * dt, dt, n)
        X = np.array(_chunk_fn(model, n, backend)(chunks[-1][-1], U, p, dt)).T
        if not np.all(np.isfinite(X)):
            raise FloatingPointError(
                f"{subject.name}: the state became non-finite near t = {done * dt:.4f} s"
            )
        ang = np.unwrap(
            np.concatenate([[polar[-1]], np.array(model.head.map(n)(X.T, p)[2]).ravel()])
        )[1:]
        chunks.append(X)
        polar.extend(ang.tolist())
        done += n
        if ang[-1] >= ball:
            k_hit = int(np.argmax(np.asarray(polar) >= ball)) - 1  # step that crosses
            break
    if k_hit is None:
        raise NoImpactError(
            f"{subject.name}: the club head never reached the ball angle "
            f"{math.degrees(ball):.1f} deg within t_max = {t_max} s "
            f"(it got to {math.degrees(max(polar)):.1f} deg)"
        )
    X = np.vstack(chunks)[: k_hit + 1]
    polar_arr = np.asarray(polar[: k_hit + 1])

    def partial(k: int, h: float) -> np.ndarray:
        U = stage_inputs(tau1, wrist_torque, k * dt, dt, 1, h=h)
        return np.array(model.step(X[k], U, p, h)).ravel()

    def head_gap(h: float) -> float:
        a = float(model.head(partial(k_hit, h), p)[2])
        return _unwrap_near(a, polar_arr[k_hit]) - ball

    h_hit = brentq(head_gap, 0.0, dt, xtol=1e-14 * max(dt, 1.0), rtol=1e-15)
    x_hit = partial(k_hit, h_hit)
    t_hit = k_hit * dt + h_hit
    t = np.append(dt * np.arange(k_hit + 1), t_hit)
    x = np.vstack([X, x_hit])
    u = np.zeros((t.size, 2))
    u[:, 0] = tau1(t)
    if wrist_torque is not None:
        u[:, 1] = wrist_torque(t)

    tau_stop, margin = (np.array(v).ravel() for v in model.stopper.map(t.size)(x.T, p))
    release = _release_time(margin, t, lambda k, h: float(model.stopper(partial(k, h), p)[1]), dt)
    y_tip = np.array(model.head.map(t.size)(x.T, p)[3]).ravel()
    v_hit = np.array(model.head(x_hit, p)[1]).ravel()
    return SwingResult(
        subject=subject.name,
        t=t,
        x=x,
        u=u,
        p=p,
        impact_time=float(t_hit),
        head_speed=float(np.linalg.norm(v_hit)),
        release_time=release,
        peak_tip_deflection=float(np.max(np.abs(y_tip))),
        omega=club_modes(subject.club).omega,
        peak_stopper_torque=float(np.max(np.abs(tau_stop))),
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
