"""Impedance control: the robot R emulates a golfer's arm (paper Sec. 3-4, SPEC section 5).

The closed loop is multi-rate and lives entirely in casadi:

- plant: the robot through the model graph (``model.step``, RK4 at the robot's ``dt``);
- motor driver: a PI velocity loop with a torque limit at the plant rate, its torque held over
  each plant step; its velocity feedback is the true arm rate (assumption: the driver's own
  velocity estimate is fast and clean compared with everything else here);
- sensors (:mod:`.sensors`): quantised resolver and encoder, anti-aliased (or point) force
  channels with noise;
- the impedance controller at ``1 / sample_rate_hz``, zero-order hold on its velocity command:
  a constant-gain Kalman filter for the arm rate, the arm acceleration by backward difference,
  the club's reaction on the arm from Eqs. 36 and 41, and Eq. 35 integrating the golfer's
  virtual arm (J1h, f_gh) into the velocity command. Optionally (default on) the modelled wrist
  friction ``-c beta'`` that no sensor sees is added, with ``beta'`` from the club encoder.

The controller is one ``casadi.Function`` (:class:`Controller`) whose inputs are what a real
controller has (sample time, counts, Fn, TX, TY, the golfer's torque command, its own state),
so it can be turned into C as it is. One controller tick plus its plant sub-steps is another
Function (:func:`tick_function`), and a run is that tick's ``mapaccum``: a chunk of ticks is
one call, never a Python loop per tick.

Designs use python-control: the Kalman gain (``control.dlqe``) and the analysis of the PI
velocity loop on the model's own linearisation (margins, bandwidth, closed-loop poles); gains
that make the loop unstable are refused with an :class:`~golfswing_ocp.errors.InputError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache
from pathlib import Path

import casadi as ca
import control
import numpy as np

from .errors import InputError
from .model import Layout, Model, check_layout, paper_model, parameter_vector, set_parameters, state_names
from .params import Club, ProblemFileError, ShaftProfile, Subject, TableReader, find_problem, read_toml
from .sensors import SensorConfig, force_noise, read_sensor_table, sensor_functions
from .simulate import NoImpactError, crossing_step, initial_state, locate_impact, non_finite_error, simulate

__all__ = [
    "CONTROLLER_STATE",
    "Controller",
    "ControllerOptions",
    "DriverConfig",
    "EmulationResult",
    "ImpedanceConfig",
    "KalmanConfig",
    "KalmanDesign",
    "LoopAnalysis",
    "MAX_SEED",
    "analyse_velocity_loop",
    "arm_inertia",
    "build_controller",
    "check_velocity_loop",
    "compare_swings",
    "design_kalman",
    "design_pi",
    "emulate",
    "emulation_report",
    "error_table",
    "linearised_arm_plant",
    "load_impedance_config",
    "plant_period_function",
    "tick_function",
    "with_options",
]

#: The controller's own state, in order.
CONTROLLER_STATE = ("omega_ref", "theta_hat", "omega_hat", "beta_prev", "arm_torque_prev")
OPERATING_POINTS = ("locked", "free")  # wrist on the stopper / wrist free (club straight)
TICK_CHUNK = 50  # controller ticks per mapaccum call: 50 ms of swing
#: The largest noise seed: a seed is a whole number 0..2**32-1, as the CLI's --seed takes it
#: (numpy's generators take any non-negative integer; one range keeps runs reproducible by name).
MAX_SEED = 2**32 - 1


# --------------------------------------------------------------------------------------------
# Configuration (problems/impedance_<robot>.toml)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DriverConfig:
    """PI velocity loop of the motor driver: ``tau = sat(kp e + I)``, ``I' = ki e``."""

    kp: float
    ki: float
    torque_limit: float
    anti_windup: str


@dataclass(frozen=True)
class KalmanConfig:
    """Design weights of the constant-gain arm-rate Kalman filter."""

    accel_sigma: float
    measurement_sigma_counts: float


@dataclass(frozen=True)
class ControllerOptions:
    """``friction_compensation``: add ``-c beta'`` (``beta'`` by backward difference of the club
    encoder); ``force_sample``: 'previous' (Eq. 35 as printed) or 'newest'."""

    friction_compensation: bool
    force_sample: str


@dataclass(frozen=True)
class ImpedanceConfig:
    """Everything of the impedance loop that is not the robot or the golfer."""

    robot: str
    sensors: SensorConfig
    driver: DriverConfig
    kalman: KalmanConfig
    controller: ControllerOptions
    source: Path | None = None


def load_impedance_config(path_or_name: str | Path) -> ImpedanceConfig:
    """Read an impedance problem file by name (``'impedance_R'``) or path, strictly.

    Raises
    ------
    ProblemFileError : a missing, unknown or malformed key (names the file, line and key).
    """
    path = find_problem(path_or_name)
    text, data = read_toml(path)
    top = TableReader(path, text, data)
    robot = top.string("robot")
    sensors = read_sensor_table(top.sub("sensors"))
    d = top.sub("driver")
    driver = DriverConfig(
        kp=d.number("kp_n_m_s_rad", positive=True),
        ki=d.number("ki_n_m_rad", nonneg=True),
        torque_limit=d.number("torque_limit_n_m", positive=True),
        anti_windup=d.string("anti_windup", ("clamp", "none")),
    )
    k = top.sub("kalman")
    kalman = KalmanConfig(
        accel_sigma=k.number("accel_sigma_rad_s2", positive=True),
        measurement_sigma_counts=k.number("measurement_sigma_counts", positive=True),
    )
    c = top.sub("controller")
    options = ControllerOptions(
        friction_compensation=c.boolean("friction_compensation"),
        force_sample=c.string("force_sample", ("previous", "newest")),
    )
    for r in (d, k, c, top):
        r.finish()
    return ImpedanceConfig(robot, sensors, driver, kalman, options, source=path)


def with_options(
    config: ImpedanceConfig,
    *,
    friction_compensation: bool | None = None,
    force_sampling: str | None = None,
    force_sample: str | None = None,
    driver: DriverConfig | None = None,
    sensors: SensorConfig | None = None,
) -> ImpedanceConfig:
    """A copy of ``config`` with some options changed (``None`` keeps the file's value)."""
    opts = config.controller
    if friction_compensation is not None:
        opts = replace(opts, friction_compensation=friction_compensation)
    if force_sample is not None:
        opts = replace(opts, force_sample=force_sample)
    sens = config.sensors if sensors is None else sensors
    if force_sampling is not None:
        sens = replace(sens, force_sampling=force_sampling)
    return replace(config, controller=opts, sensors=sens, driver=driver or config.driver)


def _config_error(source: Path | None, key: str, message: str) -> ProblemFileError:
    return ProblemFileError(source or "<impedance config>", key, message)


# --------------------------------------------------------------------------------------------
# Kalman filter for the arm rate (python-control)
# --------------------------------------------------------------------------------------------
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
        raise _config_error(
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
    model = paper_model(subject, "impedance control")
    th, be = model.layout.theta, model.layout.beta  # rows of B are the generalised coordinates
    B = np.array(model.terms(_operating_state(subject, point, model.layout), parameter_vector(subject))[0])
    return float(B[th, th] if point == "locked" else B[th, th] - B[th, be] ** 2 / B[be, be])


def linearised_arm_plant(subject: Subject, point: str) -> control.StateSpace:
    """Continuous-time model ``tau1 -> theta'`` from the model graph, linearised at rest.

    Position states that the dynamics do not depend on at this point (the arm angle without
    gravity, the club angle of a free wrist) are pure integrators of their rates that nothing
    observes; they are dropped, which is exact, so closed-loop poles at z = 1 mean instability.
    """
    model = paper_model(subject, "impedance control")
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
        raise _config_error(
            config.source,
            "driver.kp_n_m_s_rad",
            f"PI gains kp = {config.driver.kp}, ki = {config.driver.ki} make the velocity loop of "
            f"{subject.name} unstable ({where}; python-control closed-loop poles at dt = "
            f"{subject.swing.dt} s); lower kp or ki",
        )
    return report


# --------------------------------------------------------------------------------------------
# The impedance controller: one casadi.Function
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Controller:
    """The impedance controller of one golfer on one robot.

    step : ``(Ts, theta_counts, beta_counts, Fn, TX, TY, tau1h, z) -> (omega_ref, z_next)``;
        ``Ts`` must be the sample time the constant Kalman gain was designed for.
    init : ``(theta_counts, beta_counts) -> z0``, the state before the first tick.
    monitor : same inputs as ``step`` -> ``(omega_hat, alpha_hat, arm_torque, friction)``: the
        filtered arm rate, the arm acceleration, the reconstructed ``F_r L1 + N_r`` and the
        friction compensation torque; for logging and tests, not needed to control.
    reaction : ``(beta, alpha, Fn, TX, TY) -> (F_r, N_r)``, Eqs. 41 and 36.
    """

    golfer: str
    step: ca.Function
    init: ca.Function
    monitor: ca.Function
    reaction: ca.Function


def _reaction_function(robot: Subject, sensors: SensorConfig) -> ca.Function:
    beta, alpha, Fn, TX, TY = (ca.SX.sym(n) for n in ("beta", "alpha", "Fn", "TX", "TY"))
    L1r, ms = robot.arm.a1, robot.club.ms
    F_r = -ms * alpha * L1r + TX * ca.sin(beta) - TY * ca.cos(beta)  # Eq. 41
    N_r = -Fn * sensors.lever_arm_b_m  # Eq. 36
    return ca.Function(
        "impedance_reaction", [beta, alpha, Fn, TX, TY], [F_r, N_r],
        ["beta", "alpha", "Fn", "TX", "TY"], ["F_r", "N_r"],
    )  # fmt: skip


def _golfer_arm_functions(golfer: Subject) -> tuple[ca.Function, ca.Function]:
    """``f_gh(theta)`` and the wrist friction torque on the arm ``-c beta'`` from the model graph.

    The arm's gravity torque is the model's gravity force on theta with the club removed
    (its masses zeroed in the golfer's parameter vector); the friction is the model's Rayleigh
    term on beta with the golfer's wrist damping.
    """
    model = paper_model(golfer, "impedance control")
    lay = model.layout
    p = parameter_vector(golfer)
    club_masses = {"Mc": 0.0, "ms": 0.0, "Su": 0.0} | {f"s{i}": 0.0 for i in range(1, lay.n_modes + 1)}
    p_arm = set_parameters(p, **club_masses)
    theta, beta_dot = ca.SX.sym("theta"), ca.SX.sym("beta_dot")
    x, xb = ca.SX.zeros(lay.nx), ca.SX.zeros(lay.nx)
    x[lay.theta], xb[lay.beta_dot] = theta, beta_dot
    # terms' G and D q' are generalised forces, indexed like the coordinates (theta, beta, q)
    f_gh = ca.Function("golfer_arm_gravity", [theta], [-model.terms(x, p_arm)[3][lay.theta]])
    friction = ca.Function("golfer_wrist_friction", [beta_dot], [-model.terms(xb, p)[4][lay.beta]])
    return f_gh, friction


#: The club file's key of each :class:`~golfswing_ocp.params.Club` field, for messages.
_CLUB_KEYS = {
    "m2": "grip.mass_kg", "J2": "grip.inertia_kg_m2", "a2": "grip.length_m",
    "grip_com_fraction": "grip.com_fraction", "rho": "shaft.mass_per_length_kg_m", "a3": "shaft.length_m",
    "EI": "shaft EI (area_moment_m4 * youngs_modulus_pa)", "d": "shaft.mode_damping_n_s_m",
    "mR": "head.mass_kg", "JR": "head.inertia_kg_m2", "R": "head.radius_m", "ms": "sensor.mass_kg",
    "profile": "shaft.profile", "modes": "shaft.modes", "geometric_stiffening": "shaft.geometric_stiffening",
    "kinematics": "shaft.kinematics",
    "ball_mass": "impact.ball_mass_kg", "restitution": "impact.restitution",
}  # fmt: skip


def _club_differences(golfer_club: Club, robot_club: Club) -> list[tuple[str, str, str]]:
    """``(key, golfer's value, robot's value)`` of every club field that differs (name and
    file aside), values as the club file writes them."""

    def text(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, tuple):
            return "[" + ", ".join(text(x) for x in v) + "]"
        if isinstance(v, ShaftProfile):
            return f"a profile of {len(v.x)} stations"
        return "none (uniform)" if v is None else repr(v)

    out = []
    for f in fields(golfer_club):
        if f.name in ("name", "source"):  # labels, not the club's physics
            continue
        g, r = getattr(golfer_club, f.name), getattr(robot_club, f.name)
        if g != r:
            gt, rt = text(g), text(r)
            if gt == rt:  # two profiles of as many stations: their values differ
                gt, rt = f"{gt} (other values)", f"{rt} (other values)"
            out.append((_CLUB_KEYS.get(f.name, f.name), gt, rt))
    return out


def build_controller(
    golfer: Subject, robot: Subject, config: ImpedanceConfig, kalman: KalmanDesign | None = None
) -> Controller:
    """The impedance controller that makes ``robot`` emulate ``golfer``'s arm (Eq. 35).

    Raises
    ------
    InputError : the golfer's arm inertia J1h is not positive, the arm lengths differ (the
        method assumes L1h = L1r) or the golfer holds another club than the robot.
    """
    J1h = golfer.arm.J1
    if not (math.isfinite(J1h) and J1h > 0):
        raise InputError(f"golfer {golfer.name}: the virtual arm inertia J1h must be positive, got {J1h}")
    if not math.isclose(golfer.arm.a1, robot.arm.a1, rel_tol=1e-12):
        raise InputError(
            f"golfer {golfer.name} has arm length {golfer.arm.a1} m, robot {robot.name} "
            f"{robot.arm.a1} m: the method needs L1h = L1r (paper Sec. 3)"
        )
    differ = _club_differences(golfer.club, robot.club)
    if differ:
        # the names alone may agree (one club file edited, or a field replaced in Python): the
        # fields that differ are the cause
        theirs = "; ".join(f"{k} = {g}" for k, g, _ in differ)
        ours = "; ".join(f"{k} = {r}" for k, _, r in differ)
        raise InputError(
            f"golfer {golfer.name} and robot {robot.name} hold different clubs: club of {robot.name} "
            f"({robot.club.name!r}): {ours}; club of {golfer.name} ({golfer.club.name!r}): {theirs}. "
            "Eq. 41 hands the virtual golfer the reaction of the club the robot swings, so both must "
            "hold the same club (paper Sec. 3, SPEC 4)"
        )
    kalman = design_kalman(config.sensors, config.kalman) if kalman is None else kalman
    sf = sensor_functions(config.sensors)
    reaction = _reaction_function(robot, config.sensors)
    f_gh, friction = _golfer_arm_functions(golfer)
    opts = config.controller

    Ts, tc, bc, Fn, TX, TY, tau1h = (
        ca.SX.sym(n) for n in ("Ts", "theta_counts", "beta_counts", "Fn", "TX", "TY", "tau1h")
    )
    z = ca.SX.sym("z", len(CONTROLLER_STATE))
    omega_ref, th_hat, om_hat, beta_prev, torque_prev = (z[i] for i in range(len(CONTROLLER_STATE)))
    theta_m, beta_m = sf.angles(tc, bc)

    # constant-gain Kalman filter: predict, then update with the new resolver angle
    M0, M1 = (float(v) for v in kalman.M)
    th_pred, om_pred = th_hat + Ts * om_hat, om_hat
    innov = theta_m - th_pred
    th_new, om_new = th_pred + M0 * innov, om_pred + M1 * innov
    alpha = (om_new - om_hat) / Ts  # backward difference of the filtered rate

    F_r, N_r = reaction(beta_m, alpha, Fn, TX, TY)
    arm_torque = F_r * golfer.arm.a1 + N_r  # L1h = L1r
    beta_dot = (beta_m - beta_prev) / Ts
    fric = friction(beta_dot) if opts.friction_compensation else ca.SX(0)
    torque_now = tau1h + arm_torque + f_gh(theta_m) + fric
    used = torque_prev if opts.force_sample == "previous" else torque_now
    omega_next = omega_ref + Ts / J1h * used  # Eq. 35
    z_next = ca.vertcat(omega_next, th_new, om_new, beta_m, torque_now)

    inputs = [Ts, tc, bc, Fn, TX, TY, tau1h, z]
    names = ["Ts", "theta_counts", "beta_counts", "Fn", "TX", "TY", "tau1h", "z"]
    step = ca.Function(
        f"impedance_{golfer.name}",
        inputs,
        [omega_next, z_next],
        names,
        ["omega_ref", "z_next"],
        {"cse": True},
    )
    monitor = ca.Function(
        f"impedance_{golfer.name}_monitor", inputs, [om_new, alpha, arm_torque, fric], names,
        ["omega_hat", "alpha_hat", "arm_torque", "friction"], {"cse": True},
    )  # fmt: skip
    z0 = ca.vertcat(0.0, theta_m, 0.0, beta_m, 0.0)  # at rest before the swing: no torque, no rate
    init = ca.Function(
        f"impedance_{golfer.name}_init", [tc, bc], [z0], ["theta_counts", "beta_counts"], ["z0"]
    )
    return Controller(golfer.name, step, init, monitor, reaction)


# --------------------------------------------------------------------------------------------
# One controller tick with its plant sub-steps, and its mapaccum
# --------------------------------------------------------------------------------------------
#: Rows of the per-tick log of :func:`tick_function`.
TICK_LOG = ("omega_ref", "theta_counts", "beta_counts", "Fn", "TX", "TY", "omega_hat", "alpha_hat",
            "arm_torque", "friction")  # fmt: skip


def plant_period_function(config: ImpedanceConfig, robot: Subject, model: Model | None = None) -> ca.Function:
    """One controller period of the plant under a held velocity command, with force sampling.

    ``(x, I, omega_ref, p) -> (x_next, I_next, F_next, tau_mean, x_fine, tau_fine)``: ``n``
    steps of the motor driver's PI loop (torque limit, anti-windup) and ``model.step``; ``I``
    is the driver's integrator; ``F_next`` the force sample (Fn, TX, TY) the sensors deliver at
    the end of the period (noise-free); ``tau_mean`` the motor torque averaged over the period
    (what an averaging acquisition of the driver's torque monitor reports); ``x_fine``
    (nx x n) and ``tau_fine`` (1 x n) the states after each sub-step and the torque during it.
    This is the plant a software-in-the-loop harness steps (:mod:`.codegen`).

    Raises
    ------
    ProblemFileError : the controller period is not a whole multiple of the robot's plant step.
    """
    robot_model = paper_model(robot, "impedance control")
    model = robot_model if model is None else model
    check_layout(robot_model.layout, model.layout, f"the model given for robot {robot.name}'s plant")
    sens, drv = config.sensors, config.driver
    h = robot.swing.dt
    n_sub = round(sens.sample_time / h)
    if n_sub < 1 or abs(n_sub * h - sens.sample_time) > 1e-9 * sens.sample_time:
        raise _config_error(
            config.source, "sensors.sample_rate_hz",
            f"the controller period {sens.sample_time} s is not a whole multiple of the plant step {h} s",
        )  # fmt: skip
    lay = model.layout
    sf = sensor_functions(sens, lay)
    x0, integ0 = ca.SX.sym("x", lay.nx), ca.SX.sym("I")
    omega_ref, p = ca.SX.sym("omega_ref"), ca.SX.sym("p", lay.n_params)
    x, integ = x0, integ0
    xs, taus, forces = [], [], []
    for _ in range(n_sub):
        err = omega_ref - x[lay.theta_dot]
        tau_free = drv.kp * err + integ
        tau = ca.fmin(ca.fmax(tau_free, -drv.torque_limit), drv.torque_limit)
        u = ca.vertcat(tau, 0)
        x = model.step(x, ca.repmat(u, 1, 3), p, h)
        gate = (ca.fabs(tau_free) < drv.torque_limit) if drv.anti_windup == "clamp" else 1
        integ = integ + gate * drv.ki * h * err
        xs.append(x)
        taus.append(tau)
        forces.append(ca.vertcat(*sf.forces(x, u, p)))  # the sensor reads the force of this step
    F_next = sum(forces) / n_sub if sens.force_sampling == "averaged" else forces[-1]
    return ca.Function(
        f"impedance_plant_period_{robot.name}",
        [x0, integ0, omega_ref, p], [x, integ, F_next, sum(taus) / n_sub, ca.hcat(xs), ca.hcat(taus)],
        ["x", "I", "omega_ref", "p"], ["x_next", "I_next", "F_next", "tau_mean", "x_fine", "tau_fine"],
        {"cse": True},
    )  # fmt: skip


def tick_function(
    controller: Controller, config: ImpedanceConfig, robot: Subject, model: Model | None = None
) -> ca.Function:
    """One controller period: sample, control, then ``n`` plant steps under the held command.

    ``(acc, tau1h, noise, p) -> (acc_next, log, x_fine, tau_fine)`` where
    ``acc = (x, I, z, F_sample)``: plant state, driver integrator, controller state and the
    force sample (Fn, TX, TY) prepared over the period just ended. ``noise`` (3) is added to
    that sample. ``log`` holds :data:`TICK_LOG`; ``x_fine`` (nx x n) and ``tau_fine`` (1 x n)
    are the plant states after each sub-step and the motor torque during it.

    It is the composition of three Functions a real-time harness calls one by one (the sensor
    counts, ``controller.step`` and :func:`plant_period_function`), inlined into one graph.
    """
    sens = config.sensors
    model = paper_model(robot, "impedance control") if model is None else model
    plant = plant_period_function(config, robot, model)
    lay = model.layout
    sf = sensor_functions(sens, lay)
    nz, nx = len(CONTROLLER_STATE), lay.nx
    acc = ca.SX.sym("acc", nx + 1 + nz + 3)
    tau1h, noise = ca.SX.sym("tau1h"), ca.SX.sym("noise", 3)
    p = ca.SX.sym("p", lay.n_params)
    x, integ, z, F_sample = acc[:nx], acc[nx], acc[nx + 1 : nx + 1 + nz], acc[nx + 1 + nz :]

    tc, bc = sf.counts(x)
    meas = F_sample + noise
    args = (sens.sample_time, tc, bc, meas[0], meas[1], meas[2], tau1h, z)
    omega_ref, z_next = controller.step(*args)
    om_hat, alpha, arm_torque, fric = controller.monitor(*args)
    x_next, integ_next, F_next, _, x_fine, tau_fine = plant(x, integ, omega_ref, p)
    acc_next = ca.vertcat(x_next, integ_next, z_next, F_next)
    log = ca.vertcat(omega_ref, tc, bc, meas, om_hat, alpha, arm_torque, fric)
    return ca.Function(
        f"impedance_tick_{controller.golfer}",
        [acc, tau1h, noise, p], [acc_next, log, x_fine, tau_fine],
        ["acc", "tau1h", "noise", "p"], ["acc_next", "log", "x_fine", "tau_fine"], {"cse": True},
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# Running the loop
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EmulationResult:
    """A closed-loop swing of the robot emulating a golfer, up to the robot's impact.

    ``t``/``x``/``tau`` are on the plant grid (``x[k]`` at ``t[k]``, ``tau[k]`` the motor
    torque over the step after it; the last row is the impact instant, located inside its
    step). ``ticks`` holds the controller's log (:data:`TICK_LOG`) at ``t_ticks``.
    """

    golfer: str
    robot: str
    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    t_ticks: np.ndarray
    ticks: dict[str, np.ndarray]
    impact_time: float
    head_speed: float
    loop: tuple[LoopAnalysis, ...]
    kalman: KalmanDesign
    meta: dict = field(default_factory=dict)


@lru_cache(maxsize=32)
def _chunk(tick: ca.Function, n: int) -> ca.Function:
    return tick.mapaccum(f"{tick.name()}_x{n}", n)


def emulate(
    golfer: Subject,
    robot: Subject,
    config: ImpedanceConfig,
    rng: np.random.Generator | None = None,
    *,
    t_max: float | None = None,
) -> EmulationResult:
    """Run the closed loop: ``robot`` under impedance control emulating ``golfer``.

    Parameters
    ----------
    golfer : whose arm (J1h, f_gh) and shoulder torque profile the robot emulates.
    robot : the plant (its model parameters, start state and plant step).
    config : sensors, driver, Kalman filter and controller options.
    rng : force-sensor noise source; ``None`` runs noise-free (quantisation stays).
    t_max : horizon; default the robot's ``t_max``.

    Raises
    ------
    InputError : bad golfer (J1h <= 0), unstable PI gains, a config for another robot, or no
        impact within ``t_max``.
    """
    if config.robot != robot.name:
        raise _config_error(
            config.source, "robot", f"this file is for robot {config.robot!r}, not {robot.name!r}"
        )
    loop = check_velocity_loop(robot, config)
    kalman = design_kalman(config.sensors, config.kalman)
    controller, tick = _loop_functions(golfer, robot, config)
    model = paper_model(robot, "impedance control")
    p = parameter_vector(robot)
    Ts, h = config.sensors.sample_time, robot.swing.dt
    t_max = robot.swing.t_max if t_max is None else t_max
    n_ticks_max = int(math.ceil(t_max / Ts - 1e-9))

    x0 = initial_state(robot)
    tc0, bc0 = sensor_functions(config.sensors, model.layout).counts(x0)
    acc = np.concatenate([x0, [0.0], np.array(controller.init(tc0, bc0)).ravel(), np.zeros(3)])
    noise = force_noise(config.sensors, n_ticks_max, rng)
    ball = robot.swing.ball_angle
    X, tau, log, polar = _run_to_ball(tick, model, golfer, robot, acc, noise, p, Ts)
    k_hit = int(crossing_step(np.asarray(polar), ball))
    held = float(tau[k_hit])  # the motor torque is held over the plant step (zero-order hold)
    t_hit, x_hit = locate_impact(
        model, X[k_hit], k_hit, polar[k_hit], p, lambda t: np.full(np.shape(t), held), h, ball
    )
    t = np.append(h * np.arange(k_hit + 1), k_hit * h + t_hit)
    x = np.vstack([X[: k_hit + 1], x_hit])
    n_log = min(log.shape[1], int(math.floor(t[-1] / Ts + 1e-9)) + 1)
    ticks = {name: log[i, :n_log] for i, name in enumerate(TICK_LOG)}
    return EmulationResult(
        golfer=golfer.name,
        robot=robot.name,
        t=t,
        x=x,
        tau=np.append(tau[: k_hit + 1], tau[k_hit]),
        t_ticks=Ts * np.arange(n_log),
        ticks=ticks,
        impact_time=float(t[-1]),
        head_speed=float(np.linalg.norm(np.array(model.head(x_hit, p)[1]).ravel())),
        loop=loop,
        kalman=kalman,
        meta={"noise": rng is not None, "config": config},
    )


def _run_to_ball(
    tick: ca.Function,
    model: Model,
    golfer: Subject,
    robot: Subject,
    acc: np.ndarray,
    noise: np.ndarray,
    p: np.ndarray,
    Ts: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """Chunks of ticks (one mapaccum call each) until the head passes the ball.

    Returns the plant states (rows, from the start), the motor torque of each plant step, the
    tick log (rows :data:`TICK_LOG`) and the head's unwrapped polar angle at each state.
    """
    nx = model.layout.nx
    xs, taus, logs = [acc[:nx, None]], [], []
    polar = [float(model.head(acc[:nx], p)[2])]
    n_ticks_max, done = noise.shape[1], 0
    while done < n_ticks_max:
        n = min(TICK_CHUNK, n_ticks_max - done)
        tau1h = golfer.torque(Ts * np.arange(done, done + n))[None, :]
        acc_all, log, xf, tf = (
            np.array(a) for a in _chunk(tick, n)(acc, tau1h, noise[:, done : done + n], p)
        )
        if not np.all(np.isfinite(xf)):
            raise non_finite_error(f"emulating {golfer.name} on {robot.name}", done * Ts,
                                   peak_torque=float(np.abs(tau1h).max()))  # fmt: skip
        acc = acc_all[:, -1]
        xs.append(xf)
        taus.append(tf)
        logs.append(log)
        heads = np.array(model.head.map(xf.shape[1])(xf, p)[2]).ravel()
        polar.extend(np.unwrap(np.concatenate([[polar[-1]], heads]))[1:].tolist())
        done += n
        if polar[-1] >= robot.swing.ball_angle:
            return np.hstack(xs).T, np.hstack(taus).ravel(), np.hstack(logs), polar
    raise NoImpactError(
        f"robot {robot.name} emulating {golfer.name} never reached the ball within "
        f"{n_ticks_max * Ts:.3f} s (t_max)"
    )


@lru_cache(maxsize=32)
def _loop_functions(
    golfer: Subject, robot: Subject, config: ImpedanceConfig
) -> tuple[Controller, ca.Function]:
    """The controller and its tick, built once per golfer, robot and configuration."""
    controller = build_controller(golfer, robot, config)
    return controller, tick_function(controller, config, robot)


# --------------------------------------------------------------------------------------------
# Comparison with the golfer (paper Figs. 12-14)
# --------------------------------------------------------------------------------------------
ERROR_SIGNALS = ("theta", "beta", "theta_dot", "beta_dot")


def compare_swings(
    golfer_t: np.ndarray, golfer_x: np.ndarray, robot_t: np.ndarray, robot_x: np.ndarray
) -> dict:
    """Errors robot minus golfer of arm/club angle and rate on the common plant grid.

    Both runs start at t = 0 on the same step, so grid rows coincide; the comparison stops at
    the earlier of the two impacts (each run's last, off-grid row is left out).
    """
    n = min(golfer_t.size, robot_t.size) - 1
    if not np.allclose(golfer_t[:n], robot_t[:n], atol=1e-12):
        raise ValueError("the golfer's and the robot's runs are not on the same time grid")
    if golfer_x.shape[1] != robot_x.shape[1]:
        raise InputError(
            f"the golfer's run has {golfer_x.shape[1]} states and the robot's {robot_x.shape[1]}: "
            "the two swings come from models of different layouts"
        )
    names = state_names(robot_x.shape[1] // 2 - 2)  # nx = 2 (2 + n_modes)
    err = {name: robot_x[:n, names.index(name)] - golfer_x[:n, names.index(name)] for name in ERROR_SIGNALS}
    return {"t": golfer_t[:n], **err}


def error_table(errors: dict) -> dict[str, float]:
    """Max |error| and RMS error of each signal: angles in deg, rates in deg/s."""
    out = {}
    for name in ERROR_SIGNALS:
        e = np.degrees(errors[name])
        unit = "deg_s" if name.endswith("_dot") else "deg"
        out[f"max_abs_error_{name}_{unit}"] = float(np.max(np.abs(e)))
        out[f"rms_error_{name}_{unit}"] = float(np.sqrt(np.mean(e**2)))
    return out


def emulation_report(
    golfer: Subject,
    robot: Subject,
    config: ImpedanceConfig,
    *,
    noise: bool = True,
    seed: int = 0,
) -> tuple[dict, dict]:
    """Golfer vs emulating robot vs replay baseline: the numbers and the curves.

    Returns ``(summary, curves)``; ``summary`` is JSON-ready (the CLI's ``--json``), ``curves``
    holds the error time series of the emulation and of the replay and the runs themselves.

    Raises
    ------
    InputError : ``seed`` is not a whole number in 0..:data:`MAX_SEED`.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed <= MAX_SEED:
        raise InputError(f"seed {seed!r}: a noise seed is a whole number in 0..{MAX_SEED} (2**32-1)")
    golfer_run = simulate(golfer)
    rng = np.random.default_rng(seed) if noise else None
    robot_run = emulate(golfer, robot, config, rng)
    replay = simulate(robot, torque=golfer.torque)
    err = compare_swings(golfer_run.t, golfer_run.x, robot_run.t, robot_run.x)
    err_replay = compare_swings(golfer_run.t, golfer_run.x, replay.t, replay.x)
    table = error_table(err)
    replay_table = {f"replay_{k}": v for k, v in error_table(err_replay).items()}
    summary = {
        "golfer": golfer.name,
        "robot": robot.name,
        "noise": noise,
        "seed": seed if noise else None,
        "friction_compensation": config.controller.friction_compensation,
        "force_sampling": config.sensors.force_sampling,
        "force_sample": config.controller.force_sample,
        **table,
        **replay_table,
        "golfer_head_speed_m_s": golfer_run.head_speed,
        "robot_head_speed_m_s": robot_run.head_speed,
        "replay_head_speed_m_s": replay.head_speed,
        "golfer_impact_time_s": golfer_run.impact_time,
        "robot_impact_time_s": robot_run.impact_time,
        "replay_impact_time_s": replay.impact_time,
        "velocity_loop": [_finite_or_none(vars(a)) for a in robot_run.loop],
        "kalman_bandwidth_hz": robot_run.kalman.bandwidth_hz,
        "peak_motor_torque_n_m": float(np.max(np.abs(robot_run.tau))),
    }
    curves = {
        "errors": err,
        "replay_errors": err_replay,
        "golfer": golfer_run,
        "robot": robot_run,
        "replay": replay,
    }
    return summary, curves


def _finite_or_none(d: dict) -> dict:
    """JSON has no infinity: a bandwidth beyond Nyquist or an infinite margin becomes None."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}
