"""Swing identification: output-error least squares by multiple shooting on the model graph.

The unknowns (``c, d1, d2`` by default; any of ``c``, ``J1``, ``EI``, each mode's damping
``d1 ... dN`` or the clamped club's modal frequencies ``f1 ... fN`` for a club of N modes, of any
layout the model supports, and the shaft's drag coefficient ``cd`` for a club with
``[shaft.aero]``, whose air drag the fit's graph carries (issue 21); see
``problems/identify_swing.toml``) and the initial state are estimated from a logged swing
(SPEC section 6): the measured arm and club angles and, where the log has them, the force
channels Fn, TX, TY, with the logged shoulder torque ``tau1`` as the input (first-order hold
between samples). Positive quantities are estimated by their logarithms.

Model of the measurements (the sensor laws of :mod:`golfswing_ocp.sensors`, written once):
``theta_k = theta(t_k) + o_theta + e``, likewise ``beta_k``, with ``e`` the quantisation error
of a counter of step ``q`` (``theta_counts_per_rev``). The zero offset ``o`` is known only where
the log states its quantiser (``angle_quantiser``, SPEC 6): ``floor``, half a count low
(``-q/2``), or ``round``, zero. Otherwise (``unknown``, the default: a real encoder is zeroed
within about a count) each angle channel's offset is a nuisance unknown of the fit, not
reported, its uncertainty in everyone else's. theta's offset is left out where it is the same
as another initial arm angle (theta0 free, no in-plane gravity). Each force sample is the mean
of the sensor forces over the period before it, by the trapezoid rule on the
``substeps_per_sample`` RK4 sub-steps (``force_sampling: averaged``, SPEC 5), or the value at
``t_k`` (``point``). The input ``tau1`` is read the same way (``tau1_sampling``, see
:data:`golfswing_ocp.logs.TAU1_SAMPLINGS`): point samples joined by a first-order hold, or period
means held over their periods; a closed loop's log that states its motor driver
(:data:`golfswing_ocp.logs.DRIVER_KEYS` and the ``omega_ref`` column) has the driver's PI torque
modelled inside each period, its mean the logged one. The
least-squares engine (multiple shooting with condensing, Gauss-Newton/Levenberg-Marquardt) is
:mod:`golfswing_ocp.identify_engine`.

Contact: the hard stopper law of SPEC 3 (the generator's law). Near a fit the contact sequence
is fixed, the model is piecewise smooth in the unknowns, and Gauss-Newton with the hard law
converges; a smoothed law would bias the estimates against logs of the real (hard) robot.

Statistics: the channels are weighted by ``1 / sigma_j``; after a first fit each sigma_j is
re-estimated as ``sigma_j^2 = ||e_j||^2 / (N_j - n_z N_j / N)`` (``e_j`` the channel's residuals,
``n_z`` the free variables) and the fit repeated. The covariance is the sandwich

    Cov(z) = J^+ Omega J^+T = H^-1 (J^T Omega J) H^-1,    H = J^T J,

with ``J`` the weighted sensitivity of all residuals to z (the condensed Jacobian) and
``Omega`` the covariance of the weighted measurement errors: on an angle channel of stated step
q, the exact covariance of rounding errors of unknown sub-count phase,
``q^2 (1/12 - d (1 - d)/2)``, ``d = frac((x_j - x_i)/q)`` on the fitted trajectory
(:func:`~golfswing_ocp.fit_statistics.rounding_error_covariance`), plus white noise for any
residual sigma beyond ``q / sqrt(12)``; a force channel white with its residual sigma. A channel
whose residuals fail the Ljung-Box test at ``[adequacy] whiteness_p`` (a model error) has its
white part replaced by its own Bartlett-tapered autocorrelation. Standard errors of the log
parameters give intervals ``exp(log p +- t_{0.975} se)``; the reported standard error of p is
``p se_log`` (delta method). A parameter whose interval is wider than ``max_ci_ratio`` or whose
correlation with another estimated parameter exceeds ``max_abs_correlation`` is reported as
unidentifiable, with no estimate. Given ``known_sigma`` (an experiment design), the white
Cramer-Rao bound ``(J_w^T J_w)^-1`` is used instead.

Adequacy (``SwingFit.warnings``): a channel whose residual sigma is far above its stated noise,
or whose residuals are not white, is named with its lag-1 autocorrelation and sigma ratio; a
log with force channels that does not state ``force_sampling`` is refitted with the other
convention and a warning names the key to add when that fits far better. An angle residual
beyond ``max_angle_residual_rad`` (the log of another robot) and a value no sensor gives are
refused (:class:`~golfswing_ocp.logs.LogValueError`). So are, before any work, a log of more
than ``[fit] max_samples`` rows, a log with nothing to identify (an all-zero torque in a plane
without gravity, a channel that never changes) and a stated count per revolution that the
angles' steps contradict.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import InputError
from .fit_statistics import (
    Whiteness,
    inverse_normal_matrix,
    ljung_box,
    pseudo_inverse,
    quadratic_form_quantised,
    t_quantile,
    tapered_autocorrelation_form,
)
from .identify_engine import (
    ANGLES,
    Driver,
    Problem,
    Solution,
    Weights,
    clamped_modes,
    gauss_newton,
    interval_graph,
    interval_inputs,
    mapped,
    model_outputs,
    noise_model,
    nominal_unknowns,
    resolve_backend,
    start_point,
    whiten_transpose,
)
from .identify_settings import (
    DRAG_PARAM,
    IdentifySettings,
    check_layout_params,
    fit_cost_text,
    load_identify_settings,
)
from .logs import DRIVER_KEYS, FORCE_COLUMNS, Log, LogValueError
from .model import Layout, parameter_vector
from .params import ProblemFileError, Subject, load_subject
from .sensors import FORCE_SAMPLING, SensorConfig

__all__ = ["SwingFit", "identify_swing", "load_identify_settings"]


def _json_number(v: float) -> float | None:
    """``v``, or None where it is not finite (JSON has no infinity; an unbounded CI end)."""
    return float(v) if math.isfinite(v) else None


# --------------------------------------------------------------------------------------------
# What the log brings: subject, sensors, channels, prior sigmas
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _LogSetup:
    subject: Subject
    sensor: SensorConfig | None  # None: no force channels
    channels: tuple[str, ...]  # measured outputs used, in residual order
    bias: dict[str, float]  # known quantisation bias of the angle channels (rad)
    steps: dict[str, float | None]  # quantisation step of each angle channel (rad), if stated
    offsets: tuple[str, ...]  # angle channels whose zero offset is a nuisance unknown
    prior_sigma: dict[str, float]
    unused: tuple[str, ...]  # logged columns that are not outputs of the open-loop model
    stated_sigma: dict[str, float]  # the noise the log states (or implies: a count / sqrt(12))
    driver: Driver | None = None  # a closed loop's driver inside each period (DRIVER_KEYS)


def _log_subject(log: Log) -> Subject:
    try:
        subject = load_subject(log.subject)
    except ProblemFileError as exc:
        raise log.error(
            LogValueError, "subject", f"the subject is not a usable problem file: {exc}"
        ) from None
    return subject


def _count_step(log: Log, key: str) -> float | None:
    counts = log.meta_float_or_none(key, positive=True)
    return None if counts is None else 2 * math.pi / counts


def _log_setup(log: Log, settings: IdentifySettings, subject: Subject | None = None) -> _LogSetup:
    if log.kind != "swing":
        raise log.error(
            LogValueError, "kind", f"swing identification needs a swing log, this is {log.kind!r}"
        )
    subject = _log_subject(log) if subject is None else subject
    rate = log.sample_rate_hz
    channels = list(ANGLES)
    bias: dict[str, float] = {}
    steps: dict[str, float | None] = {}
    prior = dict(settings.prior_sigma)
    quantiser = log.angle_quantiser
    for ch, key in (("theta", "theta_counts_per_rev"), ("beta", "beta_counts_per_rev")):
        step = steps[ch] = _count_step(log, key)
        # a stated floor counter reads the count below: half a count low on average
        bias[ch] = -step / 2 if step is not None and quantiser == "floor" else 0.0
        if step is not None:
            prior[ch] = max(step / math.sqrt(12.0), 1e-3 * settings.prior_sigma[ch])
    # a stated floor of unstated step still leaves its half-count offset unknown
    offsets = tuple(
        ch for ch in _offset_channels(subject, settings)
        if quantiser == "unknown" or (quantiser == "floor" and steps[ch] is None)
    )  # fmt: skip
    sensor = None
    forces = tuple(c for c in FORCE_COLUMNS if log.has(c))
    if forces:
        ms = log.meta_float("ms_kg", nonneg=True)
        if abs(ms - subject.club.ms) > 1e-9 * max(1.0, ms):
            raise log.error(
                LogValueError, "ms_kg",
                f"the log's sensor body mass {ms} kg differs from the club of subject "
                f"{subject.name!r} ({subject.club.ms} kg); the force channels would not fit",
            )  # fmt: skip
        sampling = log.meta.get("force_sampling", "averaged")
        if sampling not in FORCE_SAMPLING:
            raise log.error(
                LogValueError, "force_sampling", f"must be 'averaged' or 'point', got {sampling!r}"
            )
        sensor = SensorConfig(
            sample_rate_hz=float(rate),
            resolver_counts_per_rev=1,  # counts are not used by the force law
            encoder_counts_per_rev=1,
            encoder_zero=0.0,
            force_noise_sigma_n=0.0,
            load_cell_noise_sigma_n=0.0,
            lever_arm_b_m=log.meta_float("b_m", positive=True),
            force_sampling=sampling,
        )
        for ch, key in (
            ("TX", "force_noise_sigma_N"),
            ("TY", "force_noise_sigma_N"),
            ("Fn", "load_cell_noise_sigma_N"),
        ):
            v = log.meta_float_or_none(key)
            if v is not None and v > 0:
                prior[ch] = v
        channels += list(forces)
    driver = _log_driver(log, settings)
    inputs = ("t", "tau1", "omega_ref") if driver is not None else ("t", "tau1")
    unused = tuple(c for c in log.columns if c not in (*inputs, *channels))
    stated = {ch: st / math.sqrt(12.0) for ch, st in steps.items() if st is not None}
    for ch in forces:
        if prior[ch] != settings.prior_sigma[ch]:
            stated[ch] = prior[ch]
    return _LogSetup(subject, sensor, tuple(channels), bias, steps, offsets, prior, unused, stated, driver)


def _log_driver(log: Log, settings: IdentifySettings) -> Driver | None:
    """The closed loop's driver a log states (:data:`~golfswing_ocp.logs.DRIVER_KEYS` and the
    ``omega_ref`` column, with ``tau1_sampling: averaged``), or None.

    All of them or none: a log with some is refused naming the missing one; the driver's rate
    must be the fit's sub-step rate, where the driver's torque is held.
    """
    given = [k for k in DRIVER_KEYS if k in log.meta]
    if not given:
        return None
    missing = [k for k in DRIVER_KEYS if k not in log.meta]
    if missing or not log.has("omega_ref") or log.tau1_sampling != "averaged":
        what = (f"key {missing[0]!r}" if missing else "the omega_ref column" if not log.has("omega_ref")
                else "'tau1_sampling: averaged'")  # fmt: skip
        raise log.error(
            LogValueError, given[0], f"the log states its driver ({', '.join(given)}) but not {what}: "
            f"the fit models the driver's torque inside each period from {', '.join(DRIVER_KEYS)}, the "
            "omega_ref column and the period-mean tau1 (tau1_sampling: averaged); state them all or none",
        )  # fmt: skip
    rate = log.meta_float("driver_rate_hz", positive=True)
    fit_rate = log.sample_rate_hz * settings.substeps
    if abs(rate - fit_rate) > 1e-9 * rate:
        raise log.error(
            LogValueError, "driver_rate_hz", f"the driver runs at {rate:g} Hz, the fit's sub-steps at "
            f"{fit_rate:g} Hz ({settings.substeps} per sample at {log.sample_rate_hz:g} Hz): set [fit] "
            f"substeps_per_sample = {rate / log.sample_rate_hz:g} in a copy of the settings (--settings)",
        )  # fmt: skip
    kp = log.meta_float("driver_kp_n_m_s_rad", nonneg=True)
    ki = log.meta_float("driver_ki_n_m_rad", nonneg=True)
    return (kp, ki, settings.driver_passes)


def _check_ranges(log: Log, setup: _LogSetup, settings: IdentifySettings) -> None:
    """Refuse a logged value no sensor delivers (a defect of the log), naming its line and column:
    it would overflow the fit long before any statistics could flag it."""
    for col in ("tau1", *setup.channels):
        limit = settings.max_abs["angle" if col in ANGLES else "torque" if col == "tau1" else "force"]
        bad = np.flatnonzero(np.abs(log[col]) > limit)
        if bad.size:
            k = int(bad[0])
            raise LogValueError(
                log.path, f"{float(log[col][k])!r} is beyond any {col} a swing logs (|value| <= {limit:g}, "
                "settings [adequacy])", line=log.header_line + 1 + k, column=col,
            )  # fmt: skip


def _check_size(log: Log, settings: IdentifySettings) -> None:
    """Refuse, before any work, a fit that would run for many minutes ([fit] max_samples, and
    max_substeps_per_sample for settings made in code rather than read from a file)."""
    source = settings.source or "the settings"
    if settings.substeps > settings.max_substeps:
        raise InputError(
            f"{source}: [fit] substeps_per_sample = {settings.substeps:,} is more than "
            f"max_substeps_per_sample = {settings.max_substeps}: a 1 s log would take "
            f"{fit_cost_text(1000, settings.substeps)}; raise max_substeps_per_sample to allow it"
        )
    if log.n > settings.max_samples:
        raise LogValueError(
            log.path, f"the log has {log.n:,} samples, more than [fit] max_samples = "
            f"{settings.max_samples:,} of {source}: the fit would take "
            f"{fit_cost_text(log.n, settings.substeps)}; cut the log to the swing, or raise "
            "max_samples in a copy of the settings file (--settings)",
            line=log.header_line + 1 + settings.max_samples, column="t",
        )  # fmt: skip


def _check_excitation(log: Log, setup: _LogSetup) -> None:
    """Refuse a log that carries nothing to identify, naming the real cause, before the fit.

    On such a log the least squares are singular (LAPACK's DLASCL complains on the terminal)
    or the model cannot follow the log, and the error would blame the subject.
    """
    first = log.header_line + 1
    p = parameter_vector(setup.subject)
    g0 = float(p[Layout.of(p).param_index("g0")])
    # with in-plane gravity a zero torque is a drop test, which moves the model too
    if g0 == 0.0 and not np.any(log["tau1"]):
        raise LogValueError(
            log.path, f"the torque column is all zero (lines {first}-{first + log.n - 1}): the "
            f"log has no excitation (and subject {setup.subject.name!r} has no in-plane gravity), "
            "so there is nothing to identify; is the shoulder torque logged?", line=first, column="tau1",
        )  # fmt: skip
    for ch in setup.channels:
        y = log[ch]
        if np.all(y == y[0]):
            cause = {
                "theta": "the arm never moved (or its resolver is not read)",
                "beta": "the club never left its stopper (or its encoder is not counting)",
            }.get(ch, "a sensor that is not connected; remove the column to fit without it")
            raise LogValueError(
                log.path, f"every row reads {float(y[0])!r} (lines {first}-{first + log.n - 1}): "
                f"a constant {ch} carries nothing to fit: {cause}", line=first, column=ch,
            )  # fmt: skip


#: How far (in counts) an angle step may lie from a whole number of the stated counts: the
#: angles are whole counts times the count, and a log written with 6 decimals is off by 0.01
#: count at 51,200 counts/rev; a resolution that contradicts the data is off by far more.
COUNT_TOLERANCE = 0.25


def _check_resolution(log: Log, setup: _LogSetup) -> None:
    """Refuse a stated count per revolution that the angle data contradict.

    Every step of a quantised angle is a whole number of counts; a stated count far coarser
    than the data's own steps (``theta_counts_per_rev: 0.5`` on a 51,200-count log) would make
    every parameter unidentifiable, with no word about the contradiction.
    """
    first = log.header_line + 1
    for ch, key in (("theta", "theta_counts_per_rev"), ("beta", "beta_counts_per_rev")):
        step = setup.steps.get(ch)
        if step is None:
            continue
        y = log[ch]
        d = np.abs(np.diff(y))
        k_moving = np.flatnonzero(d > 0.0)
        if k_moving.size == 0:
            continue
        counts = d[k_moving] / step
        bad = np.flatnonzero(
            (np.abs(counts - np.round(counts)) > COUNT_TOLERANCE) | (counts < 1.0 - COUNT_TOLERANCE)
        )
        if bad.size == 0:
            continue
        k, finest = int(k_moving[bad[0]]), float(d[k_moving].min())
        raise log.error(
            LogValueError, key,
            f"{log.meta[key]} counts/rev is a count of {step:.6g} rad, but {ch} moves by "
            f"{d[k]:.6g} rad ({counts[bad[0]]:.4g} counts) from line {first + k} to "
            f"{first + k + 1}; its steps are as fine as {finest:.6g} rad, about "
            f"{2 * math.pi / finest:,.0f} counts/rev. Correct the key (or remove it: then the "
            "fit takes the angle noise from settings [noise])",
        )  # fmt: skip


def _offset_channels(subject: Subject, settings: IdentifySettings) -> tuple[str, ...]:
    """The angle channels whose unknown zero offset the fit can tell apart from the rest.

    In a horizontal plane (no in-plane gravity, ``g0 = 0``) nothing in the model depends on
    the arm's absolute angle: an offset of theta is the same as another initial arm angle, so
    with theta0 free its offset is already absorbed and would only make the problem singular.
    beta is the wrist angle against the stopper, which fixes its zero.
    """
    theta_free = "theta" in settings.free_states
    p = parameter_vector(subject)
    g0 = float(p[Layout.of(p).param_index("g0")])
    return ("beta",) if theta_free and g0 == 0.0 else ("theta", "beta")


# --------------------------------------------------------------------------------------------
# The result
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SwingFit:
    """Estimates of a swing fit with their uncertainty (see the module docstring for formulas).

    ``estimates`` holds None for an unidentifiable parameter; ``fit_values`` holds the number
    the optimiser stopped at for every parameter (not an estimate when unidentifiable).
    """

    names: tuple[str, ...]
    fit_values: dict[str, float]
    std_errors: dict[str, float]
    ci95: dict[str, tuple[float, float]]
    correlation: np.ndarray
    unidentifiable: tuple[str, ...]
    reasons: dict[str, str]
    cost: float
    s2: float
    sigma: dict[str, float]
    iterations: int
    converged: bool
    solve_time_s: float
    casadi_t_wall_s: float
    x0: np.ndarray
    t: np.ndarray
    measured: dict[str, np.ndarray]
    fitted: dict[str, np.ndarray]
    whiteness: dict[str, Whiteness]
    channels: tuple[str, ...]
    unused_columns: tuple[str, ...]
    confidence: float
    suggestion: str
    subject: str
    used_samples: dict[str, int]
    #: per channel, True for the samples the fit uses (False where a quantised angle dwells)
    used_mask: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    covariance_method: str = ""
    angle_quantiser: str = "unknown"
    #: angle channels whose zero offset was estimated as a nuisance (not reported as a result)
    nuisance_offsets: tuple[str, ...] = ()
    #: adequacy warnings: dicts with at least ``kind``, ``channel`` (or None) and ``message``
    warnings: tuple[dict, ...] = ()

    @property
    def estimates(self) -> dict[str, float | None]:
        return {n: (None if n in self.unidentifiable else self.fit_values[n]) for n in self.names}

    def residuals(self, channel: str) -> np.ndarray:
        return self.measured[channel] - self.fitted[channel]

    def as_dict(self) -> dict:
        """JSON-ready summary (the keys of issue 5 and more)."""
        return {
            "subject": self.subject,
            "params": list(self.names),
            "estimates": self.estimates,
            # no standard error for what is not determined: its interval says how little is known
            "std_errors": {
                k: None if k in self.unidentifiable else _json_number(v) for k, v in self.std_errors.items()
            },
            "ci95": {k: [_json_number(x) for x in v] for k, v in self.ci95.items()},
            "confidence": self.confidence,
            "unidentifiable": list(self.unidentifiable),
            "unidentifiable_reasons": dict(self.reasons),
            "fit_values": dict(self.fit_values),
            "correlation": self.correlation.tolist(),
            "cost": self.cost,
            "s2": self.s2,
            "sigma": dict(self.sigma),
            "channels": list(self.channels),
            "used_samples": dict(self.used_samples),
            "unused_columns": list(self.unused_columns),
            "whiteness": {k: v.as_dict() for k, v in self.whiteness.items()},
            "iterations": self.iterations,
            "converged": self.converged,
            "solve_time_s": self.solve_time_s,
            "casadi_t_wall_s": self.casadi_t_wall_s,
            "initial_state": self.x0.tolist(),
            "suggestion": self.suggestion,
            "covariance_method": self.covariance_method,
            "angle_quantiser": self.angle_quantiser,
            "nuisance_offsets": list(self.nuisance_offsets),
            "warnings": [dict(w) for w in self.warnings],
        }


def _suggestion(unidentifiable: Sequence[str], subject: Subject) -> str:
    """Which excitation would determine the parameters this log does not."""
    if not unidentifiable:
        return ""
    # the clamped club's modes of the model itself (coupled assumed modes included)
    f = clamped_modes(parameter_vector(subject))[0] / (2 * math.pi)
    tips = []
    for name in unidentifiable:
        m = int(name[1:]) - 1 if name[0] in "df" and name[1:].isdigit() else None
        if m is not None and m > 0:
            tips.append(
                f"{name}: mode {m + 1} ({f[m]:.1f} Hz) barely moves theta, beta or the forces "
                "in this swing; "
                f"add shoulder torque at {f[m]:.0f} Hz (e.g. a 2 N m sine or a chirp through {f[m]:.0f} Hz "
                "on top of the trapezoid) or measure it in a ring-down test (golfswing ringdown)"
            )
        elif m == 0 or name == "EI":
            tips.append(
                f"{name}: excite the first mode ({f[0]:.1f} Hz): a torque step or a sine at "
                f"{f[0]:.1f} Hz after the release, or a ring-down test"
            )
        elif name == "c":
            tips.append(
                "c: the wrist must move fast for long: a larger peak torque and a longer log "
                "after the release"
            )
        elif name == DRAG_PARAM:
            tips.append(
                f"{DRAG_PARAM}: the drag grows with the square of the shaft's speed: a larger peak "
                "torque (a faster swing) and a longer log after the release"
            )
        else:
            tips.append(f"{name}: vary the shoulder acceleration more (a torque with several levels)")
    return "; ".join(tips)


def _report(
    names: tuple[str, ...], th: np.ndarray, cov_th: np.ndarray, dof: int, settings: IdentifySettings
) -> tuple[dict, dict, dict, np.ndarray, tuple[str, ...], dict]:
    q = t_quantile(settings.confidence, dof)
    se_log = np.sqrt(np.clip(np.diag(cov_th), 0.0, np.inf))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_th / np.outer(se_log, se_log)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    values = {n: float(math.exp(v)) for n, v in zip(names, th, strict=True)}
    se = {n: values[n] * float(s) for n, s in zip(names, se_log, strict=True)}
    ci = {}
    reasons: dict[str, str] = {}
    for j, n in enumerate(names):
        half = q * se_log[j]
        ci[n] = (math.exp(th[j] - half), math.exp(th[j] + half)) if half < 700 else (0.0, math.inf)
        ratio = math.exp(min(2 * half, 700.0))
        others = [abs(corr[j, k]) for k in range(len(names)) if k != j]
        worst = max(others) if others else 0.0
        if not math.isfinite(se_log[j]) or ratio > settings.max_ci_ratio:
            pct = int(round(100 * settings.confidence))
            reasons[n] = f"{pct} % interval spans a factor {ratio:.3g} (> {settings.max_ci_ratio:g})"
        elif worst > settings.max_abs_correlation:
            partner = names[[k for k in range(len(names)) if k != j][int(np.argmax(others))]]
            reasons[n] = f"|correlation| with {partner} is {worst:.4f} (> {settings.max_abs_correlation:g})"
    return values, se, ci, corr, tuple(n for n in names if n in reasons), reasons


def identify_swing(
    log: Log,
    settings: IdentifySettings | None = None,
    *,
    backend: str = "auto",
    initial: dict[str, float] | None = None,
    known_sigma: dict[str, float] | None = None,
    subject: Subject | None = None,
) -> SwingFit:
    """Estimate ``settings.params`` and the initial state from a swing log.

    Output-error least squares on the model graph of the log's subject (multiple shooting,
    Gauss-Newton), with sandwich intervals, correlations, whiteness tests and an
    identifiability verdict (module docstring).

    Parameters
    ----------
    log : Log
        A validated swing log (:func:`~golfswing_ocp.logs.read_log`).
    settings : IdentifySettings, optional
        The fit's settings (default ``problems/identify_swing.toml``,
        :func:`~golfswing_ocp.identify_settings.load_identify_settings`).
    backend : str, optional
        ``'auto'`` (the default: the compiled interval where a C compiler is found and its
        first build, announced on stderr, is estimated to take at most
        :data:`~golfswing_ocp.identify_engine.AUTO_BUILD_MAX_S`; CasADi's virtual machine
        otherwise), ``'vm'`` or ``'compiled'`` (C of the interval, built once per settings and
        cached on disk). The environment variable ``GOLFSWING_IDENTIFY_BACKEND`` sets what
        ``'auto'`` means. The result's ``meta['backend']`` says which ran.
    initial : dict, optional
        Starting values of the unknowns (default: the log subject's problem-file values).
    known_sigma : dict, optional
        The channels' noise sigmas, if known (e.g. for a predicted covariance of a noise-free
        log): then the weights are ``1 / sigma`` throughout and ``s^2 = 1``.
    subject : Subject, optional
        The model to fit the log with, instead of the log's own ``subject`` (default): the bias
        study of issue 21 fits a log of a club with air drag (``R_aero``) with the same robot and
        club without ``[shaft.aero]`` (``R_stiffened``). Its club's sensor body must be the
        log's (``ms_kg``); the result's ``subject`` names it.

    Returns
    -------
    SwingFit
        The estimates (None where unidentifiable), standard errors, intervals, correlations,
        residual sigmas and whiteness, warnings, the fitted trajectories and a suggested
        excitation for what is unidentifiable.

    Raises
    ------
    LogValueError
        The log cannot be fitted (too few samples, values out of range, no excitation, a
        subject the log does not match, a fit that fails numerically), naming file, line, key.
    InputError
        A parameter the subject's club does not have (``d3`` of a two-mode club, ``cd`` of a
        club without ``[shaft.aero]``).

    Examples
    --------
    >>> from golfswing_ocp import find_log, identify_swing, read_log
    >>> log = read_log(find_log("swing_R_noisy"))    # synthetic: its truth in its metadata
    >>> fit = identify_swing(log)
    >>> lo, hi = fit.ci95["c"]
    >>> bool(lo <= float(log.meta["true_c"]) <= hi), round(fit.estimates["c"], 4)
    (True, 0.045)
    """
    settings = load_identify_settings() if settings is None else settings
    t_start = time.perf_counter()
    _check_size(log, settings)
    setup = _log_setup(log, settings, subject)
    names = settings.params
    p0 = parameter_vector(setup.subject)
    # any club the model supports: its layout comes with the subject's club (model.layout_for),
    # with the drag's cd where the club has [shaft.aero]
    check_layout_params(names, Layout.of(p0), setup.subject.club, where=settings.params_source)
    th0 = np.log(nominal_unknowns(p0, names) if initial is None else np.array([initial[n] for n in names]))
    t, n = log.t, log.n
    if n < 3:
        raise log.error(LogValueError, "sample_rate_hz", f"only {n} samples: too few to identify anything")
    _check_ranges(log, setup, settings)
    _check_excitation(log, setup)
    _check_resolution(log, setup)
    try:
        prob, sol, w, iterations = _fit(log, setup, settings, backend, th0, known_sigma)
    except (ZeroDivisionError, FloatingPointError, np.linalg.LinAlgError) as exc:
        raise log.error(
            LogValueError, "subject", f"the fit failed numerically ({type(exc).__name__}: {exc}): "
            f"the model of subject {setup.subject.name!r} cannot follow this log",
        ) from None  # fmt: skip
    sigma = {ch: 1.0 / w[ch][0] for ch in setup.channels}
    n_res = sol.r.size
    dof = n_res - len(prob.cols)
    s2 = float(sol.r @ sol.r) / dof if known_sigma is None else 1.0
    fitted = model_outputs(prob, sol.pt.S, sol.pt.F, sol.pt.off)
    final = noise_model(prob, sol, settings)  # the residual sigmas of the final fit
    if known_sigma is None:
        cov = _sandwich(
            prob, sol, w, setup, fitted, final,
            settings.whiteness_lags, settings.coloured_lag, settings.whiteness_p,
        )  # fmt: skip
        method = SANDWICH
    else:
        cov, method = inverse_normal_matrix(sol.J), CRAMER_RAO
    cov_th = cov[prob.th_cols, prob.th_cols]
    values, se, ci, corr, unident, reasons = _report(names, sol.pt.th, cov_th, dof, settings)
    resid = {ch: prob.y[ch] - fitted[ch] for ch in setup.channels}
    whiteness = {ch: ljung_box(resid[ch][prob.use[ch] > 0], settings.whiteness_lags) for ch in resid}
    warnings = []
    if known_sigma is None:
        warnings = _adequacy(log, setup, prob, resid, final, whiteness, settings)
        warnings += _sampling_check(log, setup, settings, prob, sol, w)
        warnings += _driver_check(log, setup)
    return SwingFit(
        names=names, fit_values=values, std_errors=se, ci95=ci, correlation=corr,
        unidentifiable=unident, reasons=reasons, cost=0.5 * float(sol.r @ sol.r), s2=s2, sigma=sigma,
        iterations=iterations, converged=sol.converged,
        solve_time_s=time.perf_counter() - t_start,
        casadi_t_wall_s=prob.t_wall, x0=sol.pt.S[0].copy(), t=t.copy(),
        measured={ch: prob.y[ch].copy() for ch in setup.channels},
        fitted={ch: fitted[ch] for ch in setup.channels},
        whiteness=whiteness, warnings=tuple(warnings),
        used_samples={ch: int(prob.use[ch].sum()) for ch in setup.channels},
        used_mask={ch: prob.use[ch] > 0 for ch in setup.channels},
        channels=setup.channels, unused_columns=setup.unused, confidence=settings.confidence,
        suggestion=_suggestion(unident, setup.subject), subject=setup.subject.name,
        meta={"n_evaluations": prob.n_eval, "backend": prob.backend, "covariance": cov_th,
              "offsets": dict(zip(setup.offsets, sol.pt.off.tolist(), strict=True))},
        covariance_method=method, angle_quantiser=log.angle_quantiser, nuisance_offsets=setup.offsets,
    )  # fmt: skip


def _fit(
    log: Log, setup: _LogSetup, settings: IdentifySettings, backend: str, th0: np.ndarray,
    known_sigma: dict[str, float] | None, weights: Weights | None = None,
) -> tuple[Problem, Solution, Weights, int]:  # fmt: skip
    """The least-squares fit of a set-up log: its problem, solution, final weights, iterations.

    ``weights`` given: one pass with those weights, none re-estimated (a comparison fit).
    """
    names, t, n = settings.params, log.t, log.n
    p0 = parameter_vector(setup.subject)
    layout = Layout.of(p0)
    graph = interval_graph(names, settings.substeps, setup.sensor, layout, setup.driver)
    backend = resolve_backend(backend, graph.interval)
    omega = log["omega_ref"] if setup.driver is not None else None
    prob = Problem(
        graph=graph, fn=mapped(graph.interval, n - 1, backend), p0=p0,
        U=interval_inputs(t, log["tau1"], settings.substeps, log.tau1_sampling, omega),
        u0=np.array([log["tau1"][0], 0.0]),
        h=float(1.0 / (log.sample_rate_hz * settings.substeps)),
        y={ch: log[ch] for ch in setup.channels}, bias=setup.bias, channels=setup.channels,
        use={ch: _moving_samples(log[ch]) if setup.steps.get(ch) else np.ones(n) for ch in setup.channels},
        free_states=settings.free_state_indices(layout), n=n, nth=len(names), offsets=setup.offsets,
        backend=backend,
    )  # fmt: skip
    s0 = _initial_state(log, setup, settings)
    prior = setup.prior_sigma if known_sigma is None else known_sigma
    w = weights or {ch: (1.0 / prior[ch], 0.0) for ch in setup.channels}
    sol = gauss_newton(prob, start_point(prob, s0, th0, np.zeros(len(setup.offsets))), w, settings)
    iterations = sol.iterations
    for _ in range(settings.reweight_passes if known_sigma is None and weights is None else 0):
        w = noise_model(prob, sol, settings)
        sol = gauss_newton(prob, sol.pt, w, settings)  # already evaluated there
        iterations += sol.iterations
    return prob, sol, w, iterations


# --------------------------------------------------------------------------------------------
# Does the model describe the log? (warnings, and a refusal where it plainly does not)
# --------------------------------------------------------------------------------------------
def _adequacy(
    log: Log, setup: _LogSetup, prob: Problem, resid: dict[str, np.ndarray], final: Weights,
    whiteness: dict[str, Whiteness], settings: IdentifySettings,
) -> list[dict]:  # fmt: skip
    """Warnings on residuals that are far above the sensor noise or not white; an error for an
    angle channel whose residual is so large that no estimate of this model means anything."""
    out = []
    for ch in setup.channels:
        e = resid[ch][prob.use[ch] > 0]
        rms = float(np.sqrt(np.mean(e * e)))
        if ch in ANGLES and rms > settings.max_angle_residual:
            raise log.error(
                LogValueError, "subject",
                f"the model of subject {setup.subject.name!r} does not describe this log: the "
                f"{ch} residual is {rms:.3g} rad rms (limit {settings.max_angle_residual:g} rad, "
                "[adequacy] max_angle_residual_rad); is the subject the robot that made the log?",
            )  # fmt: skip
        sigma = 1.0 / final[ch][0]
        stated = setup.stated_sigma.get(ch)
        floor = settings.noise_floor["angle" if ch in ANGLES else "force"]
        noise = max(stated if stated is not None else setup.prior_sigma[ch], floor)
        source = "stated" if stated is not None else "prior (settings [noise])"
        ratio = sigma / noise
        lag1 = float(whiteness[ch].autocorr[0]) if whiteness[ch].autocorr.size else 0.0
        base = {"channel": ch, "sigma": sigma, "noise_sigma": noise, "noise_source": source,
                "sigma_ratio": ratio, "autocorr_lag1": lag1}  # fmt: skip
        if ratio > settings.misfit_ratio:
            out.append(base | {
                "kind": "model_misfit",
                "message": f"{ch}: residual sigma {sigma:.3g} is {ratio:.3g}x the {source} noise "
                f"{noise:.3g}: the model does not describe the log (a wrong subject, a sampling "
                "convention the log does not state, or an unmodelled effect); the estimates and "
                "intervals describe the model's best compromise, not the robot",
            })  # fmt: skip
        if whiteness[ch].p_value < settings.whiteness_p and sigma > floor:
            out.append(base | {
                "kind": "residuals_not_white",
                "p_value": whiteness[ch].p_value,
                "message": f"{ch}: residuals not white (Ljung-Box p {whiteness[ch].p_value:.2g}, "
                f"lag-1 autocorrelation {lag1:.2f}, residual sigma {ratio:.3g}x the {source} "
                f"noise): a model error, not sensor noise. Its own autocorrelation over "
                f"{settings.coloured_lag} samples widens the intervals, but an error that "
                "persists longer than that or lies along the parameters is not covered: read "
                "the intervals as approximate",
            })  # fmt: skip
    return out


def _force_residual_sum(prob: Problem, sol: Solution) -> float:
    fitted = model_outputs(prob, sol.pt.S, sol.pt.F, sol.pt.off)
    return sum(float(np.sum((prob.y[ch] - fitted[ch]) ** 2)) for ch in prob.channels if ch in FORCE_COLUMNS)


def _sampling_check(
    log: Log, setup: _LogSetup, settings: IdentifySettings, prob: Problem, sol: Solution, w: Weights
) -> list[dict]:
    """A log with force channels that does not state ``force_sampling`` is fitted as SPEC 6's
    default (period means); refit it as point samples and compare the force channels' residual
    sums of squares. The fit keeps the default (no silent guess) and warns if the other fits
    far better."""
    if setup.sensor is None or "force_sampling" in log.meta:
        return []
    other = "point" if setup.sensor.force_sampling == "averaged" else "averaged"
    alt = replace(setup, sensor=replace(setup.sensor, force_sampling=other))
    # in the VM: a comparison, one pass with the main fit's weights, is not worth a C build
    alt_prob, alt_sol, _, _ = _fit(log, alt, settings, "vm", sol.pt.th, None, weights=w)
    base = _force_residual_sum(prob, sol)
    cost_other = _force_residual_sum(alt_prob, alt_sol)
    if base <= settings.sampling_cost_ratio * cost_other:
        return []
    return [{
        "kind": "force_sampling",
        "channel": None,
        "assumed": setup.sensor.force_sampling,
        "better": other,
        "cost_assumed": base,
        "cost_other": cost_other,
        "message": f"the log does not state force_sampling; it was read as the default "
        f"'{setup.sensor.force_sampling}', but as '{other}' the force residuals' sum of squares is "
        f"{base / cost_other:.3g}x smaller ({cost_other:.4g} against {base:.4g} N^2). If its forces "
        f"are {other} samples, add '# force_sampling: {other}' to the log and fit again",
    }]  # fmt: skip


def _driver_check(log: Log, setup: _LogSetup) -> list[dict]:
    """A closed loop's log (period-mean torque and a command column) that does not state its
    driver: the fit held each period's mean torque, which the driver's PI loop does not hold."""
    if setup.driver is not None or not log.has("omega_ref") or log.tau1_sampling != "averaged":
        return []
    return [{
        "kind": "driver_not_stated",
        "channel": None,
        "message": "the log has omega_ref and period-mean torques (a closed loop) but does not state "
        f"its driver ({', '.join(DRIVER_KEYS)}): each period's mean torque was held over it, while "
        "the driver's torque varies inside the period; add those keys to the log's header so the "
        "fit models it (on the C loop's log the held mean left c 2.7 standard errors low)",
    }]  # fmt: skip


#: How the intervals are computed (named in the report and in ``--json``).
SANDWICH = (
    "sandwich H^-1 (J^T Omega J) H^-1; Omega: angles the exact covariance of rounding errors of "
    "unknown sub-count phase, forces white (a coloured channel: its own autocorrelation)"
)
CRAMER_RAO = "Cramer-Rao: (J_w^T J_w)^-1 with the given sigmas, white"


def _sandwich(
    prob: Problem, sol: Solution, w: Weights, setup: _LogSetup, fitted: dict[str, np.ndarray],
    final: Weights, lags: int, lag: int, p_coloured: float,
) -> np.ndarray:  # fmt: skip
    """``Cov(z) = J^+ Cov(r) J^+T`` of the free variables, with ``J^+ = (J^T J)^-1 J^T``.

    The estimator weights channel j by ``w_j`` (and AR(1)-prewhitens it if asked); the weighted
    residuals of an angle channel with a stated count step q have the covariance of rounding
    errors (:func:`~golfswing_ocp.fit_statistics.rounding_error_covariance`): the errors of
    samples a whole count apart are equal, and the low-frequency part of that error lies along
    the Jacobian's columns, which the fit removes from the residuals, so no residual-based
    estimate can see it. Where a channel's residual sigma exceeds q / sqrt(12), the excess is
    added as white noise. The force channels (and angles of unknown step) are white with the
    residual sigma of the final fit (``final``). A channel whose residuals fail the Ljung-Box
    test (a model error, e.g. a closed loop's torque varying within each logged period) has
    that white part replaced by its own Bartlett-tapered residual autocorrelation over ``lag``
    samples (:func:`~golfswing_ocp.fit_statistics.tapered_autocorrelation_form`).
    """
    P, null = pseudo_inverse(sol.J)
    out = np.zeros((P.shape[0], P.shape[0]))
    for k, ch in enumerate(prob.channels):
        rows = slice(k * prob.n, (k + 1) * prob.n)
        used = prob.use[ch] > 0
        # r_j = W D e_j, so P_j Cov(r_j) P_j^T = A^T Cov(e_j) A with A = D W^T P_j^T
        A = whiten_transpose(P[:, rows].T, w[ch][1]) * (w[ch][0] * prob.use[ch])[:, None]
        var = (1.0 / final[ch][0]) ** 2
        e = (prob.y[ch] - fitted[ch])[used]
        coloured = ljung_box(e, lags).p_value < p_coloured
        step = setup.steps.get(ch)
        white = var
        if step is not None:
            white = max(var - step * step / 12.0, 0.0)
            out += quadratic_form_quantised(A[used], fitted[ch][used], step, 0.0 if coloured else white)
        if coloured:
            out += white * tapered_autocorrelation_form(A[used], e, lag)
        elif step is None:
            out += white * (A[used].T @ A[used])
    out[null, :] = np.inf
    out[:, null] = np.inf
    return out


def _moving_samples(y: np.ndarray) -> np.ndarray:
    """1.0 where a quantised angle differs from both neighbours, 0.0 where the counter dwells.

    While an angle dwells on one count (the wrist on the stopper, the arm at rest), its samples
    repeat one error, a deterministic function of the unknown sub-count position: as many
    samples would weigh one error as many times. They are left out of that channel (counted in
    ``SwingFit.used_samples``); the moving samples' errors, correlated where they lie a whole
    count apart, are what the sandwich's quantisation covariance describes.
    """
    same_prev = np.r_[False, y[1:] == y[:-1]]
    same_next = np.r_[y[:-1] == y[1:], False]
    return (~(same_prev | same_next)).astype(float)


def _initial_state(log: Log, setup: _LogSetup, settings: IdentifySettings) -> np.ndarray:
    """Where the search for the initial state begins (SPEC 4: at rest, no bending).

    The arm angle from the first sample (bias removed); the wrist on its stopper when its
    angle is not free, else from the first sample too.
    """
    lay = Layout.of(parameter_vector(setup.subject))
    x0 = np.zeros(lay.nx)
    x0[lay.theta] = log["theta"][0] - setup.bias["theta"]
    beta_free = "beta" in settings.free_states
    x0[lay.beta] = log["beta"][0] - setup.bias["beta"] if beta_free else setup.subject.wrist.beta_s
    return x0
