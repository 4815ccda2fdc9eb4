"""Synthetic swing logs for testing the identification, and the design of its experiments.

:func:`synthetic_swing_log` simulates a swing with known parameters and samples it through the
sensor models of :mod:`golfswing_ocp.sensors` (quantised angles, force noise, the stated
sampling conventions); :func:`excitation_study` predicts the uncertainty of a fit for candidate
torque profiles. The truth and noise of the shipped logs come from
``problems/identify_synthetic.toml`` (:func:`load_synthetic_settings`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .identify import SwingFit, identify_swing
from .identify_engine import apply_unknowns, nominal_unknowns
from .identify_settings import IdentifySettings, check_layout_params, check_params, load_identify_settings
from .logs import Log, format_log, parse_log
from .model import Layout, parameter_vector
from .params import Subject, load_subject, open_problem
from .sensors import SensorConfig, load_sensor_config, sample_swing
from .simulate import ResultFieldWarning, simulate

__all__ = [
    "NOISE_FREE_COUNTS",
    "SyntheticSettings",
    "excitation_study",
    "load_synthetic_settings",
    "sensor_sigmas",
    "synthetic_log",
    "synthetic_swing_log",
]


#: Counts per revolution that make the floor quantiser exact to ~1e-12 rad: a noise-free log.
NOISE_FREE_COUNTS = 2**40


def synthetic_swing_log(
    subject: Subject,
    truth: dict[str, float],
    sensor: SensorConfig,
    rng: np.random.Generator | None,
    *,
    torque: Callable[[np.ndarray], np.ndarray] | None = None,
    noise_free: bool = False,
    note: str = "",
    dt: float | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Columns and metadata of a simulated, sensed swing (write it with ``logs.write_log``).

    Parameters
    ----------
    subject : the robot (its problem file's name goes into the log's ``subject``).
    truth : values of estimable parameters (see :data:`ESTIMABLE`) that differ from the subject's;
        they are recorded in the metadata as ``true_<name>``.
    sensor : the sensor models (``sensors.load_sensor_config('impedance_R')``); its
        ``angle_quantiser`` and ``angle_offset_counts`` make logs of other counters. The log
        states its quantiser (``angle_quantiser``) only where its zero offsets are zero: an
        encoder zeroed off its nominal position is ``unknown`` to the reader, as on a robot.
    rng : noise source of the force channels (None: noise-free forces).
    torque : shoulder torque tau1(t) (default: the subject's trapezoid).
    noise_free : also no quantisation (the counters get :data:`NOISE_FREE_COUNTS` counts/rev).
    dt : the simulation's RK4 step (default the subject's ``[swing] dt_s``, the fit's own step
        at 10 substeps per 1 kHz sample). A finer step (``SyntheticSettings.log_dt``, 1e-5 s)
        makes the log a different computation from the fit, so the fit meets a model error as
        on a real robot instead of its own integrator's output. The sensor period must be a
        whole number of steps.

    Any club the model supports (its layout from the subject's club) makes a log; the truth's
    names are checked against that layout (``d3`` of a two-mode club is an InputError).
    """
    names = tuple(truth)
    check_params(names, where="truth")
    p0 = parameter_vector(subject)
    check_layout_params(names, Layout.of(p0), subject.club, where="truth")
    p = apply_unknowns(p0, names, [truth[n] for n in names])
    with warnings.catch_warnings():
        # a true f<i> changes k: the result's tip slope and ball speed (from the club's shapes)
        # are NaN, and the sensors read neither (the states and the sensor forces only)
        warnings.simplefilter("ignore", ResultFieldWarning)
        result = simulate(subject, torque=torque, p=p, dt=dt)
    if noise_free:
        sensor = replace(
            sensor, resolver_counts_per_rev=NOISE_FREE_COUNTS, encoder_counts_per_rev=NOISE_FREE_COUNTS
        )
        rng = None
    columns = sample_swing(result, sensor, rng)
    noisy = rng is not None
    meta: dict[str, object] = {
        "kind": "swing",
        "subject": subject.name,
        "sample_rate_hz": sensor.sample_rate_hz,
        "b_m": sensor.lever_arm_b_m,
        "ms_kg": subject.club.ms,
        "theta_counts_per_rev": sensor.resolver_counts_per_rev,
        "beta_counts_per_rev": sensor.encoder_counts_per_rev,
        "angle_quantiser": sensor.angle_quantiser if not any(sensor.angle_offset_counts) else "unknown",
        "force_noise_sigma_N": sensor.force_noise_sigma_n if noisy else 0.0,
        "load_cell_noise_sigma_N": sensor.load_cell_noise_sigma_n if noisy else 0.0,
        "force_sampling": sensor.force_sampling,
    }
    meta |= {f"true_{n}": float(truth[n]) for n in names}
    if any(sensor.angle_offset_counts):
        meta["true_theta_offset_counts"] = float(sensor.angle_offset_counts[0])
        meta["true_beta_offset_counts"] = float(sensor.angle_offset_counts[1])
    meta["impact_time_s"] = result.impact_time
    if note:
        meta["note"] = note
    return columns, meta


def synthetic_log(columns: dict[str, np.ndarray], meta: dict[str, object]) -> Log:
    """A validated in-memory :class:`~golfswing_ocp.logs.Log` (no file)."""
    return parse_log(format_log(columns, meta))


def sensor_sigmas(sensor: SensorConfig) -> dict[str, float]:
    """Noise sigmas of the channels: one count / sqrt(12) for the angles, the force sigmas."""
    return {
        "theta": 2 * math.pi / sensor.resolver_counts_per_rev / math.sqrt(12.0),
        "beta": 2 * math.pi / sensor.encoder_counts_per_rev / math.sqrt(12.0),
        "Fn": sensor.load_cell_noise_sigma_n,
        "TX": sensor.force_noise_sigma_n,
        "TY": sensor.force_noise_sigma_n,
    }


def _first_order_hold(grid: np.ndarray, values: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    def held(t: np.ndarray) -> np.ndarray:
        return np.interp(t, grid, values)

    return held


def excitation_study(
    subject: Subject,
    truth: dict[str, float],
    sensor: SensorConfig,
    torques: dict[str, Callable[[np.ndarray], np.ndarray]],
    settings: IdentifySettings | None = None,
) -> dict[str, SwingFit]:
    """Predicted uncertainty of ``settings.params`` for candidate shoulder-torque profiles.

    Each profile (sampled at the sensor rate with first-order hold, which is what a log carries
    and what the fit reconstructs) is simulated noise-free, fitted from the truth, and its
    covariance evaluated with the sensor's noise sigmas (:func:`sensor_sigmas`): the
    Cramer-Rao bound of that experiment. Compare ``fit.ci95`` and ``fit.unidentifiable``.
    """
    settings = load_identify_settings() if settings is None else settings
    start = parameter_vector(subject)
    full = dict(zip(settings.params, nominal_unknowns(start, settings.params), strict=True)) | truth
    out = {}
    grid = np.arange(0.0, subject.swing.t_max + sensor.sample_time, sensor.sample_time)
    for name, torque in torques.items():
        # the profile as the log can carry it: samples at the sensor rate, first-order hold
        held = _first_order_hold(grid, np.asarray(torque(grid), dtype=float))
        cols, meta = synthetic_swing_log(subject, truth, sensor, None, torque=held, noise_free=True)
        out[name] = identify_swing(
            synthetic_log(cols, meta), settings, initial=full, known_sigma=sensor_sigmas(sensor)
        )
    return out


@dataclass(frozen=True)
class SyntheticSettings:
    """The synthetic test logs' truth and noise (``problems/identify_synthetic.toml``)."""

    subject: Subject
    sensor: SensorConfig
    swing_truth: dict[str, float]
    swing_seed: int
    ringdown: dict
    #: the RK4 step of the tests' and benchmarks' logs (s): finer than the fit's, so that the
    #: fit meets a model error (``[swing] log_dt_s``)
    log_dt: float = 1e-5


def load_synthetic_settings(name_or_path: str | Path = "identify_synthetic") -> SyntheticSettings:
    """Read the synthetic-log settings (used by data/regenerate.py and the tests)."""
    top = open_problem(name_or_path, None)
    subject = load_subject(top.string("subject"))
    sensor = load_sensor_config(top.string("sensors"))
    s, r = top.sub("swing"), top.sub("ringdown")
    truth = {
        "c": s.number("true_c_n_m_s_rad", positive=True),
        "d1": s.number("true_d1_n_s_m", positive=True),
        "d2": s.number("true_d2_n_s_m", positive=True),
    }
    ring = {
        "d": (r.number("true_d1_n_s_m", positive=True), r.number("true_d2_n_s_m", positive=True)),
        "q0": r.numbers("q0_m", 2),
        "duration_s": r.number("duration_s", positive=True),
        "sample_rate_hz": r.number("sample_rate_hz", positive=True),
        "substeps": r.integer("substeps"),
        "noise_sigma": r.number("noise_sigma_m_s2", nonneg=True),
        "seed": r.integer("seed"),
    }
    log_dt = s.number("log_dt_s", positive=True)
    out = SyntheticSettings(subject, sensor, truth, s.integer("seed"), ring, log_dt)
    for reader in (s, r, top):
        reader.finish()
    return out
