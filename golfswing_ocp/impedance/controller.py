"""The impedance controller of Eq. 35: one ``casadi.Function`` a real controller can run as C.

Its inputs are what a real controller has: the sample time, the resolver and encoder counts,
the load cell's Fn and the 6-D sensor's TX, TY, the golfer's torque command and its own state.
Eq. 35 integrates the golfer's virtual arm (J1h, f_gh) under the golfer's torque, the club's
reaction reconstructed from the force sensors (Eqs. 36 and 41) and, optionally, the modelled
wrist friction ``-c beta'``. The shaft's model enters nowhere: the sensors measure the club's
reaction, whatever the shaft does; with a club's air drag (``[shaft.aero]``) that reaction is
the momentum's rate less gravity less the drag (:attr:`~golfswing_ocp.model.Model.loads`), so
the virtual arm feels the drag through the wrist as the golfer's arm would, with no drag term
here. What the controller takes from the club is the sensor body's mass ``ms`` (Eq. 41) and
nothing else; the golfer's arm gravity and wrist friction are read from the model graph with
the club removed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import casadi as ca

from ..errors import InputError
from ..model import model_for, parameter_vector, set_parameters
from ..params import AERO_SECTIONS, Aero, Club, ShaftProfile, Subject
from ..sensors import SensorConfig, sensor_functions
from .config import ImpedanceConfig
from .design import KalmanDesign, design_kalman

#: The controller's own state, in order.
CONTROLLER_STATE = ("omega_ref", "theta_hat", "omega_hat", "beta_prev", "arm_torque_prev")


@dataclass(frozen=True)
class Controller:
    """The impedance controller of one golfer on one robot.

    Attributes
    ----------
    golfer : str
        The emulated golfer's name.
    step : casadi.Function
        ``(Ts, theta_counts, beta_counts, Fn, TX, TY, tau1h, z) -> (omega_ref, z_next)``;
        ``Ts`` must be the sample time the constant Kalman gain was designed for.
    init : casadi.Function
        ``(theta_counts, beta_counts) -> z0``, the state before the first tick.
    monitor : casadi.Function
        Same inputs as ``step`` -> ``(omega_hat, alpha_hat, arm_torque, friction)``: the
        filtered arm rate, the arm acceleration, the reconstructed ``F_r L1 + N_r`` and the
        friction compensation torque; for logging and tests, not needed to control.
    reaction : casadi.Function
        ``(beta, alpha, Fn, TX, TY) -> (F_r, N_r)``, Eqs. 41 and 36.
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
    (its masses zeroed in the golfer's parameter vector) and the shaft straight (q = 0, where a
    stiffened shaft's shortening terms, quadratic in q, vanish too): the golfer's arm alone,
    whatever the club's model (a club's air drag is not in ``terms`` but in ``model.drag``: the
    arm alone has none). The friction is the model's Rayleigh term on beta with the golfer's
    wrist damping.
    """
    model = model_for(golfer)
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
    "kinematics": "shaft.kinematics", "aero": "shaft.aero and head.aero",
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
        if isinstance(v, Aero):  # the keys of [shaft.aero] and [head.aero]
            key = AERO_SECTIONS[v.section]
            width = repr(v.width[0]) if len(set(v.width)) == 1 else f"a profile of {len(v.x)} stations"
            return (f"section {v.section!r}, {key} {width}, drag_coefficient {v.drag_coefficient!r}, "
                    f"air_density_kg_m3 {v.air_density!r}, head drag_area_m2 "
                    f"{v.head_drag_area!r}")  # fmt: skip
        return repr(v)

    def value(name: str, v: object) -> str:
        if v is None:  # the two optional tables: a uniform shaft, a club without drag
            return "none (no drag)" if name == "aero" else "none (uniform)"
        return text(v)

    out = []
    for f in fields(golfer_club):
        if f.name in ("name", "source"):  # labels, not the club's physics
            continue
        g, r = getattr(golfer_club, f.name), getattr(robot_club, f.name)
        if g != r:
            gt, rt = value(f.name, g), value(f.name, r)
            if gt == rt:  # two profiles (or drag widths) of as many stations: their values differ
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
            "hold the same club (paper Sec. 3, SPEC 4; the CLI's emulate --club CLUB gives both one)"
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
