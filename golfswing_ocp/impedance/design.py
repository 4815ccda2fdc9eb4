"""Designs of the loop's two filters with python-control, on the model's own linearisation.

- the constant-gain Kalman filter for the arm rate (``control.dlqe``); it models the arm as a
  white-acceleration rigid body, so it depends on the sensors only, not on the club;
- the motor driver's PI velocity loop: its gains are loop-shaped on the arm inertia, and its
  margins, bandwidth and closed-loop poles are analysed on the robot's model graph, linearised
  with the wrist locked and free. This analysis depends on the robot's club, whatever its shaft
  (modes, stiffening, profile): the linearisation is that club's model. Gains that make the loop
  unstable are refused with an :class:`~golfswing_ocp.errors.InputError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import control
import numpy as np

from ..model import Layout, model_for, parameter_vector
from ..params import Subject
from ..sensors import SensorConfig
from ..simulate import initial_state
from .config import DriverConfig, ImpedanceConfig, KalmanConfig, config_error

OPERATING_POINTS = ("locked", "free")  # wrist on the stopper / wrist free (club straight)


@dataclass(frozen=True)
class KalmanDesign:
    """Steady-state filter ``x+ = A x;  x = x+ + M (y - C x+)`` for ``x = (theta, omega)``.

    ``M`` is the measurement-update gain (filtered, not predicted, estimate), ``poles`` the
    eigenvalues of the filter's error dynamics, ``bandwidth_hz`` the -3 dB frequency of the
    rate estimate's response to the true rate.
    """

    A: np.ndarray
    C: np.ndarray
    M: np.ndarray
    poles: np.ndarray
    bandwidth_hz: float


@lru_cache(maxsize=64)
def design_kalman(sensors: SensorConfig, kalman: KalmanConfig) -> KalmanDesign:
    """Steady-state Kalman gain for a white-acceleration arm model, from ``control.dlqe``.

    The quantised resolver angle is the measurement, with the quantisation noise of
    ``measurement_sigma_counts`` counts; ``accel_sigma`` (rad/s^2 per sample) is the design
    weight that sets how fast the estimate follows the arm.
    """
    Ts = sensors.sample_time
    A = np.array([[1.0, Ts], [0.0, 1.0]])
    G = np.array([[0.5 * Ts**2], [Ts]])
    C = np.array([[1.0, 0.0]])
    step = 2 * math.pi / sensors.resolver_counts_per_rev
    R = np.array([[(kalman.measurement_sigma_counts * step) ** 2]])
    Q = np.array([[kalman.accel_sigma**2]])
    _, P, _ = control.dlqe(A, G, C, Q, R)
    # dlqe's gain is the one-step predictor gain (L = A M); M is the filter's update gain
    M = (P @ C.T @ np.linalg.inv(C @ P @ C.T + R)).ravel()
    poles = np.linalg.eigvals((np.eye(2) - np.outer(M, C)) @ A)
    if not (np.all(np.isfinite(M)) and np.max(np.abs(poles)) < 1):
        raise config_error(
            sensors.source, "kalman.accel_sigma_rad_s2",
            f"the Kalman design is degenerate (gain {M}, filter poles {poles}): the ratio of "
            "accel_sigma_rad_s2 to the quantisation noise is out of reach of the Riccati solver",
        )  # fmt: skip
    return KalmanDesign(A, C, M, poles, _kalman_bandwidth(A, C, M, Ts))


def _kalman_bandwidth(A: np.ndarray, C: np.ndarray, M: np.ndarray, Ts: float) -> float:
    """-3 dB frequency of omega_hat / omega for the filter fed with the exact angle."""
    # filter xh[n] = F xh[n-1] + M y[n], F = (I - M C) A; with w[n] = xh[n-1] as its state the
    # rate estimate is F[1] w + M[1] y. The angle is the sampled integral of the rate, Ts z/(z-1).
    F = (np.eye(2) - np.outer(M, C)) @ A
    filt = control.ss(F, M.reshape(2, 1), F[1:2, :], np.array([[M[1]]]), Ts)
    integ = control.tf([Ts, 0.0], [1.0, -1.0], Ts)
    return _bandwidth_hz(control.series(integ, filt), Ts)


def _bandwidth_hz(sys: control.LTI, dt: float) -> float:
    w = np.logspace(-1, math.log10(0.999 * math.pi / dt), 2000)
    mag = np.ravel(sys.frequency_response(w).magnitude)  # not .complex: python-control < 0.10.2 lacks it
    below = np.flatnonzero(mag < mag[0] / math.sqrt(2))
    return float(w[below[0]] / (2 * math.pi)) if below.size else float("inf")


# --------------------------------------------------------------------------------------------
# The PI velocity loop: design and analysis on the model's linearisation (python-control)
# --------------------------------------------------------------------------------------------
def _operating_state(subject: Subject, point: str, layout: Layout) -> np.ndarray:
    x = initial_state(subject)
    if point == "locked":  # on the stopper, just in contact, so its stiffness is linearised
        x[layout.beta] = subject.wrist.beta_s + 1e-9
    elif point == "free":  # free wrist, club in line with the arm (as at impact)
        x[layout.beta] = 0.0
    else:
        raise ValueError(f"operating point must be one of {OPERATING_POINTS}, got {point!r}")
    return x


def arm_inertia(subject: Subject, point: str) -> float:
    """Low-frequency inertia the shoulder motor drives (kg m^2), from the model's mass matrix.

    Locked wrist: the whole body rigid, ``B_tt``. Free wrist: the club turns freely about the
    wrist, ``B_tt - B_tb^2 / B_bb``.
    """
    model = model_for(subject)
    th, be = model.layout.theta, model.layout.beta  # rows of B are the generalised coordinates
    B = np.array(model.terms(_operating_state(subject, point, model.layout), parameter_vector(subject))[0])
    return float(B[th, th] if point == "locked" else B[th, th] - B[th, be] ** 2 / B[be, be])


def linearised_arm_plant(subject: Subject, point: str) -> control.StateSpace:
    """Continuous-time model ``tau1 -> theta'`` from the model graph, linearised at rest.

    Position states that the dynamics do not depend on at this point (the arm angle without
    gravity, the club angle of a free wrist) are pure integrators of their rates that nothing
    observes; they are dropped, which is exact, so closed-loop poles at z = 1 mean instability.
    A club's air drag drops out too: the drag and its Jacobian vanish at rest (``|v| v``).
    """
    model = model_for(subject)
    lay = model.layout
    x, u = ca.SX.sym("x", lay.nx), ca.SX.sym("u", 2)
    p = parameter_vector(subject)
    xdot = model.f(x, u, p)
    jac = ca.Function("arm_plant_jacobians", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
    A, B = (np.array(m) for m in jac(_operating_state(subject, point, lay), np.zeros(2)))
    keep = [i for i in range(lay.nx) if i >= lay.nq or np.any(A[:, i] != 0)]  # every rate stays
    A, B = A[np.ix_(keep, keep)], B[keep, :1]
    C = np.zeros((1, len(keep)))
    C[0, keep.index(lay.theta_dot)] = 1.0
    return control.ss(A, B, C, np.zeros((1, 1)))


def design_pi(inertia: float, crossover_hz: float, zero_ratio: float) -> tuple[float, float]:
    """Loop-shaping PI for ``1 / (J s)``: ``kp = J wc``, the PI zero ``ki / kp = wc / zero_ratio``."""
    wc = 2 * math.pi * crossover_hz
    kp = inertia * wc
    return kp, kp * wc / zero_ratio


@dataclass(frozen=True)
class LoopAnalysis:
    """The sampled PI velocity loop at one operating point."""

    point: str
    inertia: float
    stable: bool
    max_pole_radius: float
    crossover_hz: float
    bandwidth_hz: float
    gain_margin_db: float
    phase_margin_deg: float


def _loop(subject: Subject, driver: DriverConfig, point: str, dt: float) -> control.LTI:
    plant = control.c2d(linearised_arm_plant(subject, point), dt, "zoh")
    # I[k+1] = I[k] + ki dt e[k];  tau[k] = kp e[k] + I[k]  (as simulated)
    if driver.ki > 0:
        pi = control.ss([[1.0]], [[driver.ki * dt]], [[1.0]], [[driver.kp]], dt)
    else:  # a P loop: no integrator state (it would be an uncontrollable pole at z = 1)
        pi = control.tf([driver.kp], [1.0], dt)
    return control.series(pi, plant)


def _margins(L: control.LTI, dt: float) -> tuple[float, float, float]:
    """(crossover_hz, gain margin dB, phase margin deg) from the loop's frequency response.

    The gain margin is the upward one: phase crossings of -180 deg above the gain crossover
    (below it a type-2 loop sits at -180 deg, which is no margin to speak of).
    """
    w = np.logspace(-1, math.log10(0.999 * math.pi / dt), 3000)
    fr = L.frequency_response(w)  # magnitude and phase, not .complex: python-control < 0.10.2 lacks it
    resp = np.ravel(fr.magnitude * np.exp(1j * fr.phase))
    mag, ph = np.abs(resp), np.unwrap(np.angle(resp))
    cross = np.flatnonzero((mag[:-1] >= 1) & (mag[1:] < 1))
    if cross.size == 0:
        return float("nan"), float("nan"), float("nan")
    wc = w[cross[0]]
    pm = min(180.0 + math.degrees(_wrap(ph[i])) for i in cross)
    turns = np.floor((ph + math.pi) / (2 * math.pi))  # -180 deg crossings, any wrap
    pc = np.flatnonzero((np.diff(turns) != 0) & (w[1:] > wc))
    gms = list(-20 * np.log10(mag[pc + 1]))
    nyquist = complex(np.asarray(L(-1.0)).ravel()[0])  # z = -1: a sampled loop's phase ends here
    if nyquist.real < 0 and abs(nyquist.imag) < 1e-9 * abs(nyquist):
        gms.append(-20 * math.log10(abs(nyquist)))
    gm = float(min(gms)) if gms else float("inf")
    return float(wc / (2 * math.pi)), gm, pm


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


@lru_cache(maxsize=64)
def analyse_velocity_loop(
    subject: Subject, driver: DriverConfig, dt: float | None = None
) -> tuple[LoopAnalysis, ...]:
    """Closed-loop poles, crossover, -3 dB bandwidth and margins of the driver loop.

    Evaluated on the linearised robot (model graph) with the wrist locked and free, the PI
    sampled at the plant rate ``dt`` with its torque held over each step, exactly as simulated.
    """
    dt = subject.swing.dt if dt is None else dt
    out = []
    for point in OPERATING_POINTS:
        L = _loop(subject, driver, point, dt)
        T = control.feedback(L, 1)
        radius = float(np.max(np.abs(T.poles())))
        wc_hz, gm, pm = _margins(L, dt)
        out.append(
            LoopAnalysis(
                point=point,
                inertia=arm_inertia(subject, point),
                stable=radius < 1.0,
                max_pole_radius=radius,
                crossover_hz=wc_hz,
                bandwidth_hz=_bandwidth_hz(T, dt),
                gain_margin_db=gm,
                phase_margin_deg=pm,
            )
        )
    return tuple(out)


def check_velocity_loop(subject: Subject, config: ImpedanceConfig) -> tuple[LoopAnalysis, ...]:
    """:func:`analyse_velocity_loop`, refusing gains that make the loop unstable.

    Raises
    ------
    ProblemFileError : the closed loop has a pole on or outside the unit circle.
    """
    report = analyse_velocity_loop(subject, config.driver)
    bad = [a for a in report if not a.stable]
    if bad:
        where = ", ".join(f"wrist {a.point}: pole radius {a.max_pole_radius:.4f}" for a in bad)
        raise config_error(
            config.source,
            "driver.kp_n_m_s_rad",
            f"PI gains kp = {config.driver.kp}, ki = {config.driver.ki} make the velocity loop of "
            f"{subject.name} unstable ({where}; python-control closed-loop poles at dt = "
            f"{subject.swing.dt} s); lower kp or ki",
        )
    return report
