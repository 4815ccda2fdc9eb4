"""The golfer, the emulating robot and the replay compared (paper Figs. 12-14).

Each swing runs on its own club's model: the golfer's reference swing and the replay of the
golfer's torque on the robot are :func:`~golfswing_ocp.simulate.simulate` on the subject's club,
the emulation the closed loop on the robot's.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..model import layout_for, state_names
from ..params import Subject
from ..simulate import simulate
from .config import ImpedanceConfig
from .run import emulate

#: The largest noise seed: a seed is a whole number 0..2**32-1, as the CLI's --seed takes it
#: (numpy's generators take any non-negative integer; one range keeps runs reproducible by name).
MAX_SEED = 2**32 - 1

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
    """Max ``|error|`` and RMS error of each signal: angles in deg, rates in deg/s."""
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
        "club": robot.club.name,
        "layout": layout_for(robot).describe(),  # the plant's and the golfer's (one club)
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
