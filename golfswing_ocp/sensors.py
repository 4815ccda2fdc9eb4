"""The robot's sensors as models with parameters (SPEC sections 5 and 6).

- arm angle: an absolute resolver, ``resolver_counts_per_rev`` counts per revolution;
- club (wrist) angle: an incremental encoder zeroed at ``encoder_zero`` (on the stopper);
- the stopper's 1-D load cell: ``Fn = -tau_stop / b`` (compression >= 0, SPEC 5, Eq. 36);
- the 6-D force sensor at the wrist, axes fixed to the grip: ``TX, TY`` = force of its measuring
  face on the club (the sensor body excluded), straight from ``model.loads``.

Angles are quantised by ``floor`` like a counter (or, for synthetic logs of other hardware, to
the nearest count), optionally with a zero offset of a fraction of a count. The force channels
are either anti-aliased (each sample is the mean over the sample period before it, an
oversampling, averaging acquisition) or point samples; ``SensorConfig.force_sampling`` chooses.
Gaussian noise of the configured sigma is added to each delivered force sample when a random
generator is given.

The sensor laws are written once, as casadi expressions (:func:`sensor_functions`), and used by
both the open-loop sampler :func:`sample_swing` and the closed loop of :mod:`golfswing_ocp.impedance`.
All numbers come from a problem file (``problems/impedance_R.toml``, table ``[sensors]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from .errors import InputError
from .model import PAPER_LAYOUT, Layout, build_model
from .params import TableReader, open_problem
from .simulate import SwingResult

__all__ = [
    "CHANNELS",
    "FORCE_SAMPLING",
    "QUANTISERS",
    "SensorConfig",
    "SensorFunctions",
    "force_noise",
    "load_sensor_config",
    "quantize_angle",
    "read_sensor_table",
    "sample_swing",
    "sensor_functions",
]

#: Channel names of a sampled swing, in SPEC section 6's spelling and units.
CHANNELS = ("t", "theta", "beta", "tau1", "Fn", "TX", "TY")
FORCE_SAMPLING = ("averaged", "point")
#: The counters' rounding: ``floor`` (the robot's counters) or ``round`` (the nearest count).
QUANTISERS = ("floor", "round")


@dataclass(frozen=True)
class SensorConfig:
    """Sensor models of the robot (table ``[sensors]`` of an impedance problem file).

    Attributes
    ----------
    sample_rate_hz : the acquisition (and controller) rate.
    resolver_counts_per_rev : arm resolver resolution (absolute).
    encoder_counts_per_rev : club encoder resolution (incremental).
    encoder_zero : club angle (rad) at which the incremental encoder reads 0 counts.
    force_noise_sigma_n : noise sigma of each of TX, TY per delivered sample (N).
    load_cell_noise_sigma_n : noise sigma of Fn per delivered sample (N).
    lever_arm_b_m : lever arm b of the load cell about the wrist (m), Eq. 36.
    force_sampling : ``'averaged'`` (mean over the period before each sample) or ``'point'``.
    source : the file it was read from.
    angle_quantiser : ``'floor'`` (the robot's counters, the default) or ``'round'``.
    angle_offset_counts : zero offsets of the (theta, beta) counters in counts: the counter
        reads ``Q(angle / step + offset)``, where an encoder was zeroed off its nominal position.
    """

    sample_rate_hz: float
    resolver_counts_per_rev: int
    encoder_counts_per_rev: int
    encoder_zero: float
    force_noise_sigma_n: float
    load_cell_noise_sigma_n: float
    lever_arm_b_m: float
    force_sampling: str
    source: Path | None = None
    angle_quantiser: str = "floor"
    angle_offset_counts: tuple[float, float] = (0.0, 0.0)

    @property
    def sample_time(self) -> float:
        """The sample period (s)."""
        return 1.0 / self.sample_rate_hz


def read_sensor_table(r: TableReader) -> SensorConfig:
    """Read and check one ``[sensors]`` table (``r`` points at it); used by every loader."""
    cfg = SensorConfig(
        sample_rate_hz=r.number("sample_rate_hz", positive=True),
        resolver_counts_per_rev=r.integer("resolver_counts_per_rev"),
        encoder_counts_per_rev=r.integer("encoder_counts_per_rev"),
        encoder_zero=math.radians(r.number("encoder_zero_deg")),
        force_noise_sigma_n=r.number("force_noise_sigma_n", nonneg=True),
        load_cell_noise_sigma_n=r.number("load_cell_noise_sigma_n", nonneg=True),
        lever_arm_b_m=r.number("lever_arm_b_m", positive=True),
        force_sampling=r.string("force_sampling", FORCE_SAMPLING),
        source=r.path,
    )
    r.finish()
    return cfg


def load_sensor_config(path_or_name: str | Path) -> SensorConfig:
    """Read the ``[sensors]`` table of an impedance problem file.

    Parameters
    ----------
    path_or_name : ``'impedance_R'`` (a shipped problem file) or a path to a TOML file.

    Raises
    ------
    ProblemFileError : the file is missing or malformed; the message names file, line and key.
    """
    return read_sensor_table(open_problem(path_or_name, None).sub("sensors"))


# --------------------------------------------------------------------------------------------
# The sensor laws, once, in casadi
# --------------------------------------------------------------------------------------------
def _counts(angle, counts_per_rev, quantiser: str, offset: float):
    scaled = angle * (counts_per_rev / (2 * math.pi)) + offset
    if quantiser == "floor":
        return ca.floor(scaled)
    if quantiser == "round":
        return ca.floor(scaled + 0.5)
    raise InputError(f"angle_quantiser must be one of {list(QUANTISERS)}, got {quantiser!r}")


def quantize_angle(angle_rad: float | np.ndarray, counts_per_rev: int) -> np.ndarray:
    """The angle a counter of ``counts_per_rev`` reports: floored to whole counts.

    >>> count = 2 * math.pi / 9000
    >>> float(quantize_angle(1e-9, 9000)), round(float(quantize_angle(-1e-9, 9000)) / count, 12)
    (0.0, -1.0)
    """
    if counts_per_rev <= 0:
        raise InputError(f"counts_per_rev must be positive, got {counts_per_rev}")
    counts = np.floor(np.asarray(angle_rad, dtype=float) * (counts_per_rev / (2 * math.pi)))
    return counts * (2 * math.pi / counts_per_rev)


@dataclass(frozen=True)
class SensorFunctions:
    """casadi.Functions of the sensor laws for one configuration.

    counts : ``(x) -> (theta_counts, beta_counts)``, whole counts as doubles.
    angles : ``(theta_counts, beta_counts) -> (theta, beta)``, what the controller reconstructs.
    forces : ``(x, u, p) -> (Fn, TX, TY)`` noise-free, at one instant (from ``model.loads``).
    """

    counts: ca.Function
    angles: ca.Function
    forces: ca.Function


@lru_cache(maxsize=16)
def sensor_functions(config: SensorConfig, layout: Layout = PAPER_LAYOUT) -> SensorFunctions:
    """The sensor laws of ``config`` on the (hard-contact) model graph of ``layout``, cached."""
    model = build_model(
        "hard", n_modes=layout.n_modes, stiffening=layout.stiffening, kinematics=layout.kinematics,
        aero=layout.aero,
    )
    lay = model.layout
    x = ca.SX.sym("x", lay.nx)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", model.f.size1_in(2))
    nr, ne, q = config.resolver_counts_per_rev, config.encoder_counts_per_rev, config.angle_quantiser
    counts = ca.Function(
        "sensor_counts", [x],
        [
            _counts(x[lay.theta], nr, q, config.angle_offset_counts[0]),
            _counts(x[lay.beta] - config.encoder_zero, ne, q, config.angle_offset_counts[1]),
        ],
        ["x"], ["theta_counts", "beta_counts"],
    )  # fmt: skip
    tc, bc = ca.SX.sym("theta_counts"), ca.SX.sym("beta_counts")
    angles = ca.Function(
        "sensor_angles", [tc, bc],
        [tc * (2 * math.pi / nr), config.encoder_zero + bc * (2 * math.pi / ne)],
        ["theta_counts", "beta_counts"], ["theta", "beta"],
    )  # fmt: skip
    loads = model.loads(x=x, u=u, p=p)
    Fn = -loads["tau_stop"] / config.lever_arm_b_m  # Eq. 36 with N_r = tau_stop (torque on arm)
    forces = ca.Function(
        "sensor_forces", [x, u, p], [Fn, loads["TX"], loads["TY"]],
        ["x", "u", "p"], ["Fn", "TX", "TY"], {"cse": True},
    )  # fmt: skip
    return SensorFunctions(counts, angles, forces)


def force_noise(config: SensorConfig, n: int, rng: np.random.Generator | None) -> np.ndarray:
    """A (3, n) array of noise for (Fn, TX, TY), zeros when ``rng`` is None."""
    if rng is None:
        return np.zeros((3, n))
    sigma = np.array([config.load_cell_noise_sigma_n, config.force_noise_sigma_n, config.force_noise_sigma_n])
    return sigma[:, None] * rng.standard_normal((3, n))


# --------------------------------------------------------------------------------------------
# Sampling a simulated open-loop swing
# --------------------------------------------------------------------------------------------
def _samples_per_period(result: SwingResult, config: SensorConfig) -> int:
    dt = float(result.meta.get("dt", result.t[1] - result.t[0]))
    ratio = config.sample_time / dt
    if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        raise InputError(
            f"sensor period {config.sample_time} s is not a whole multiple of the swing's step {dt} s"
        )
    return round(ratio)


def _check_layout(result: SwingResult) -> Layout:
    """The swing's layout, told by its parameter vector and matched by its states: refuse a
    mismatch by name, not by a casadi shape error inside the mapped call. Any layout the model
    supports is sampled (its sensor laws are built on that layout's graph)."""
    n_states = result.x.shape[1] if result.x.ndim == 2 else -1
    try:
        got = Layout.of(result.p)
    except ValueError:
        raise InputError(
            f"this swing's parameter vector has {np.size(result.p)} entries, which is no model "
            "layout's parameter vector"
        ) from None
    if n_states != got.nx:
        raise InputError(
            f"this swing's states have {n_states} entries, but its parameter vector is of layout "
            f"{got.describe()}: the states and the parameters come from different models"
        )
    return got


def sample_swing(
    result: SwingResult, config: SensorConfig, rng: np.random.Generator | None = None
) -> dict[str, np.ndarray]:
    """What the robot's sensors record of a simulated swing, at ``config.sample_rate_hz``.

    Parameters
    ----------
    result : an open-loop swing from :func:`~golfswing_ocp.simulate.simulate` (its fine RK4 grid).
    config : the sensor models.
    rng : noise source for the force channels; ``None`` gives noise-free forces.

    Returns
    -------
    dict of 1-D arrays keyed by :data:`CHANNELS`: ``t`` (s), quantised ``theta`` and ``beta``
    (rad), ``tau1`` (N m, the commanded shoulder torque at the sample instant), ``Fn``, ``TX``,
    ``TY`` (N). Samples are taken at ``k / sample_rate_hz`` up to the impact. The force sample at
    ``k >= 1`` is the mean over ``[t_k - T, t_k]`` by the trapezoid rule on the fine grid
    (``'averaged'``) or the value at ``t_k`` (``'point'``); the first sample, with no period
    before it, is a point.

    Raises
    ------
    InputError : the swing's states and parameters are of different layouts, or the sensor
        period is not a whole multiple of its step.
    """
    layout = _check_layout(result)
    m = _samples_per_period(result, config)
    n_fine = result.t.size - 1  # the last row is the impact instant, off the grid
    ks = np.arange(0, n_fine, m)
    sf = sensor_functions(config, layout)
    x_grid, u_grid = result.x[:n_fine].T, result.u[:n_fine].T
    forces = np.array(ca.vertcat(*sf.forces.map(n_fine)(x_grid, u_grid, result.p)))
    sampled = forces[:, ks]
    if config.force_sampling == "averaged":
        # the mean over the period by the trapezoid rule on the fine grid (second order in its
        # step, as the fit's own average): the two ends weigh half a step each
        csum = np.concatenate([np.zeros((3, 1)), np.cumsum(forces, axis=1)], axis=1)
        inner = csum[:, ks[1:] + 1] - csum[:, ks[1:] + 1 - m]
        sampled[:, 1:] = (inner + 0.5 * (forces[:, ks[1:] - m] - forces[:, ks[1:]])) / m
    sampled = sampled + force_noise(config, ks.size, rng)
    tc, bc = sf.counts.map(ks.size)(result.x[ks].T)
    theta, beta = (np.array(a).ravel() for a in sf.angles.map(ks.size)(tc, bc))
    return {
        "t": result.t[ks],
        "theta": theta,
        "beta": beta,
        "tau1": result.u[ks, 0],
        "Fn": sampled[0],
        "TX": sampled[1],
        "TY": sampled[2],
    }
