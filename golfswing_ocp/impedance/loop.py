"""The closed loop's plant and one controller tick, as casadi Functions.

The plant is the robot through its club's model graph (:func:`~golfswing_ocp.model.model_for`:
the paper's shaft, or the stiffened, tapered or N-mode one the club file asks for, with the air's
drag on the shaft and the head when it has ``[shaft.aero]``: the drag acts on the robot's real
club, so the plant, and the generated C plant of :mod:`golfswing_ocp.codegen`, carry it), stepped by
the model's own RK4 (``model.step``) at the robot's ``dt`` under the motor driver's PI velocity
loop (torque limit, anti-windup) at that rate, its torque held over each plant step. The driver's
velocity feedback is the true arm rate (assumption: the driver's own velocity estimate is fast
and clean compared with everything else here). The force sensors read the model's loads (with
drag, what the wrist carries: the club's momentum rate less gravity less the drag).
"""

from __future__ import annotations

import casadi as ca

from ..model import Model, check_layout, model_for
from ..params import Subject
from ..sensors import sensor_functions
from .config import ImpedanceConfig, config_error
from .controller import CONTROLLER_STATE, Controller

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
    This is the plant a software-in-the-loop harness steps (:mod:`golfswing_ocp.codegen`).

    Raises
    ------
    ProblemFileError : the controller period is not a whole multiple of the robot's plant step.
    """
    robot_model = model_for(robot)
    model = robot_model if model is None else model
    check_layout(robot_model.layout, model.layout, f"the model given for robot {robot.name}'s plant")
    sens, drv = config.sensors, config.driver
    h = robot.swing.dt
    n_sub = round(sens.sample_time / h)
    if n_sub < 1 or abs(n_sub * h - sens.sample_time) > 1e-9 * sens.sample_time:
        raise config_error(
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
    model = model_for(robot) if model is None else model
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
