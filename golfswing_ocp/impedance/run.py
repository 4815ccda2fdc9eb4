"""The emulation run: the robot under impedance control emulating a golfer, up to impact.

A run is the tick's ``mapaccum`` (:func:`~.loop.tick_function`): a chunk of ticks is one call,
never a Python loop per tick; the impact is located inside its plant step as the simulator does.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from ..model import MASS_MARGIN_MIN, Model, mass_margin_error, model_for, parameter_vector
from ..params import Subject
from ..sensors import force_noise, sensor_functions
from ..simulate import (
    NoImpactError,
    check_step,
    crossing_step,
    initial_state,
    locate_impact,
    non_finite_error,
)
from ..stepsize import AccuracyWarning
from .config import ImpedanceConfig, config_error
from .controller import Controller, build_controller
from .design import KalmanDesign, LoopAnalysis, check_velocity_loop, design_kalman
from .loop import TICK_LOG, tick_function

TICK_CHUNK = 50  # controller ticks per mapaccum call: 50 ms of swing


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
def tick_chunk(tick: ca.Function, n: int) -> ca.Function:
    """``n`` ticks of :func:`~.loop.tick_function` as one call (its ``mapaccum``), cached."""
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
    golfer : Subject
        Whose arm (J1h, f_gh) and shoulder torque profile the robot emulates.
    robot : Subject
        The plant (its model parameters, start state and plant step).
    config : ImpedanceConfig
        Sensors, driver, Kalman filter and controller options
        (:func:`~golfswing_ocp.impedance.load_impedance_config`).
    rng : numpy.random.Generator, optional
        Force-sensor noise source; ``None`` runs noise-free (quantisation stays).
    t_max : float, optional
        Horizon; default the robot's ``t_max``.

    Returns
    -------
    EmulationResult
        The plant's trajectory to impact, the motor torque, the controller's per-tick log, the
        impact time and head speed, the velocity loop's analysis and the Kalman design.

    Warns
    -----
    AccuracyWarning
        The plant step resolves the club's vibration or the stopper contact poorly.

    Raises
    ------
    InputError
        Bad golfer (J1h <= 0), unstable PI gains, a config for another robot, a plant step
        beyond RK4's stability for the club's modes (StepSizeError), or no impact within
        ``t_max``.
    ModelValidityError
        A stiffened shaft bent beyond its model's range
        (:data:`~golfswing_ocp.model.MASS_MARGIN_MIN`).

    Examples
    --------
    >>> from golfswing_ocp import emulate, load_subject
    >>> from golfswing_ocp.impedance import load_impedance_config
    >>> from golfswing_ocp.simulate import simulate
    >>> h1 = load_subject("H1")
    >>> run = emulate(h1, load_subject("R"), load_impedance_config("impedance_R"))
    >>> round(run.head_speed, 1)   # m/s: the robot R swinging as the golfer H1
    16.2
    >>> abs(run.head_speed - simulate(h1).head_speed) < 0.1   # H1's own swing, simulated
    True
    """
    if config.robot != robot.name:
        raise config_error(
            config.source, "robot", f"this file is for robot {config.robot!r}, not {robot.name!r}"
        )
    model = model_for(robot)
    p = parameter_vector(robot)
    Ts, h = config.sensors.sample_time, robot.swing.dt
    t_max = robot.swing.t_max if t_max is None else t_max
    # the plant is the club's model under RK4 at the robot's dt, as in simulate: the same step
    # rule refuses a step its modes cannot take and warns where it resolves them poorly
    for text in check_step(robot, p, model, h, t_max):
        warnings.warn(text, AccuracyWarning, stacklevel=2)
    loop = check_velocity_loop(robot, config)
    kalman = design_kalman(config.sensors, config.kalman)
    controller, tick = _loop_functions(golfer, robot, config)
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


def _check_mass_margin(model: Model, t: np.ndarray, x: np.ndarray, p: np.ndarray, name: str) -> None:
    """Refuse a closed-loop swing that bends the stiffened shaft beyond its model's range, as
    :func:`~golfswing_ocp.simulate.simulate` refuses an open-loop one; ``x`` (nx x n) are the
    states at the times ``t`` before the impact."""
    if t.size == 0:
        return
    margin = np.array(model.mass_margin.map(t.size)(x, p)).ravel()
    bad = np.flatnonzero(margin < MASS_MARGIN_MIN)
    if bad.size:
        k = int(bad[0])
        y_tip = float(model.head(x[:, k], p)[3])
        raise mass_margin_error(name, float(t[k]), float(margin[k]), y_tip, model.kinematics)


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
    nx, h, ball = model.layout.nx, robot.swing.dt, robot.swing.ball_angle
    name = f"robot {robot.name} emulating {golfer.name}"
    xs, taus, logs = [acc[:nx, None]], [], []
    polar = [float(model.head(acc[:nx], p)[2])]
    n_ticks_max, done = noise.shape[1], 0
    while done < n_ticks_max:
        n = min(TICK_CHUNK, n_ticks_max - done)
        tau1h = golfer.torque(Ts * np.arange(done, done + n))[None, :]
        acc_all, log, xf, tf = (
            np.array(a) for a in tick_chunk(tick, n)(acc, tau1h, noise[:, done : done + n], p)
        )
        finite = np.all(np.isfinite(xf), axis=0)
        n_ok = xf.shape[1] if finite.all() else int(np.argmin(finite))  # the finite states first
        heads = np.array(model.head.map(n_ok)(xf[:, :n_ok], p)[2]).ravel() if n_ok else np.zeros(0)
        ahead = np.unwrap(np.concatenate([[polar[-1]], heads]))[1:]
        if model.stiffening:  # the shaft's range first: a singular mass matrix is what overflows
            n_pre = int(np.argmax(ahead >= ball)) if np.any(ahead >= ball) else n_ok
            _check_mass_margin(model, h * (len(polar) + np.arange(n_pre)), xf[:, :n_pre], p, name)
        if n_ok < xf.shape[1]:
            raise non_finite_error(f"emulating {golfer.name} on {robot.name}", done * Ts,
                                   peak_torque=float(np.abs(tau1h).max()))  # fmt: skip
        acc = acc_all[:, -1]
        xs.append(xf)
        taus.append(tf)
        logs.append(log)
        polar.extend(ahead.tolist())
        done += n
        if polar[-1] >= ball:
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
