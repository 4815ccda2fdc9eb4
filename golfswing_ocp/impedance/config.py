"""The impedance loop's settings: ``problems/impedance_<robot>.toml`` read strictly.

Sensors (:mod:`golfswing_ocp.sensors`), the motor driver's PI velocity loop, the arm-rate
Kalman filter's weights and the controller's options. Nothing here depends on the club.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from ..params import ProblemFileError, open_problem
from ..sensors import SensorConfig, read_sensor_table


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
    top = open_problem(path_or_name, "an impedance settings file")
    path = top.path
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


def config_error(source: Path | None, key: str, message: str) -> ProblemFileError:
    """The error of an impedance settings value, naming the file (when there is one) and key."""
    return ProblemFileError(source or "<impedance config>", key, message)
