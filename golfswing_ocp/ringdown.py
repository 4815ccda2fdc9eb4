"""Ring-down identification: natural frequencies and damping ratios of a clamped club.

A ring-down log (SPEC section 6, ``kind: ringdown``) records the free vibration of a clamped
club or beam: tip acceleration or strain. Each mode of a linear, proportionally damped
structure contributes ``exp(-sigma t) (a cos(omega_d t) + b sin(omega_d t))`` to any linear
output, with ``omega_n^2 = omega_d^2 + sigma^2`` and ``zeta = sigma / omega_n``. The fit is that
sum over ``n_modes`` modes plus an offset and a linear drift, by nonlinear least squares over
the whole free decay (not a log decrement of a few peaks), started from the spectral peaks and
an envelope slope per mode.

Uncertainty: two covariances of the fitted parameters, the white-noise formula
``Cov = s^2 (J^T J)^-1`` with ``s^2 = r^T r / (N - n_par)`` (``r`` the residuals, ``J`` their
Jacobian, ``N`` the samples fitted, ``n_par`` the parameters) and the Newey-West sandwich
:func:`~golfswing_ocp.fit_statistics.newey_west_covariance` with a Bartlett window of ``hac_lag_s``
(real residuals are coloured: drift, amplitude-dependent damping, timing jitter). The
reported standard error of each frequency and damping ratio (delta method) is the larger of
the two: the sandwich is the honest one for coloured residuals, but with a window that is a
sizeable part of a short record it is biased low (on white noise it covered the truth in only
75-90 % of 20 synthetic seeds, against 95-100 % for the white formula). Intervals are
``estimate +- t_{0.975, N - n_par} se``.

Modal damping of the model: the clamped club's modal equation is
``m_i q_i'' + d_i q_i' + EI k_ii q_i = 0`` with ``m_i`` the modal mass
(:attr:`~golfswing_ocp.modes.ModeSet.modal_mass`), so ``d_i = 2 zeta_i omega_i m_i``.

The fit runs on the signal divided by its largest deviation from the median, so the answer does
not depend on the signal's units. A fit is refused (:class:`~golfswing_ocp.errors.InputError`
naming the settings key) when its residual rms exceeds ``max_residual_fraction`` of the
signal's (a mode left out, outside ``band_hz``, or aliased), when a fitted mode is not in the
data (:func:`_check_modes_in_data`), and beyond ``max_samples``; a non-uniform log is refused
when its time jumps by more than ``max_gap_s`` or ``resample_rate_hz`` is too low for it.

Non-uniform logs are resampled to ``resample_rate_hz`` by averaging the samples inside each
grid period (an anti-aliasing mean), with a :class:`NonUniformSamplingWarning`. Grid periods
that hold no sample (gaps of the recording host's clock) are not interpolated across: they are
left out of the fit, and the warning says how many.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from .errors import InputError
from .fit_statistics import Whiteness, ljung_box, newey_west_covariance, t_quantile
from .logs import RINGDOWN_SIGNALS, Log, LogValueError
from .model import Model, check_layout, club_modes, paper_model, parameter_vector, set_parameters
from .params import (
    Club,
    ProblemFileError,
    Subject,
    TableReader,
    find_problem,
    line_of,
    load_club,
    load_subject,
    read_toml,
)

__all__ = [
    "NonUniformSamplingWarning",
    "RingdownFit",
    "RingdownSettings",
    "UniformSignal",
    "amplitude_spectrum",
    "clamped_club_response",
    "fit_damped_sinusoids",
    "identify_ringdown",
    "load_ringdown_settings",
    "log_club",
    "modal_damping",
    "resolve_club",
    "synthetic_ringdown_log",
    "uniform_signal",
]


class NonUniformSamplingWarning(UserWarning):
    """A non-uniformly sampled log was resampled to a uniform grid."""


# --------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RingdownSettings:
    """Settings of the ring-down fit (table ``[fit]`` of ``problems/identify_ringdown.toml``)."""

    n_modes: int
    resample_rate_hz: float
    start: float | None  # None: automatic
    start_after_peak_s: float
    duration_s: float
    drift: str
    band_hz: tuple[float, float]
    min_peak_separation_hz: float
    hac_lag_s: float
    confidence: float
    max_frequency_ratio: float
    max_gap_s: float
    max_residual_fraction: float
    max_samples: int
    source: Path | None = None

    def error(self, key: str, message: str) -> InputError:
        """The error for ``key`` of table ``[fit]``, naming the settings file and the key's line."""
        if self.source is None:
            return InputError(f"ring-down setting {key}: {message}")
        line = line_of(self.source.read_text(), "fit", key)
        return ProblemFileError(self.source, f"fit.{key}", message, line)


def load_ringdown_settings(name_or_path: str | Path = "identify_ringdown") -> RingdownSettings:
    """Read ring-down settings from a problem file (default: the shipped one)."""
    path = find_problem(name_or_path)
    text, data = read_toml(path)
    r = TableReader(path, text, data).sub("fit")
    n_modes = r.number("n_modes", positive=True)
    if n_modes != int(n_modes):
        raise r.error("n_modes", f"must be a whole number, got {n_modes}")
    start_raw = r._get("start")
    if start_raw == "auto":
        start = None
    elif isinstance(start_raw, int | float) and not isinstance(start_raw, bool) and start_raw >= 0:
        start = float(start_raw)
    else:
        raise r.error("start", f"must be 'auto' or a time >= 0 in s, got {start_raw!r}")
    band = r.numbers("band_hz", 2, nonneg=True)
    if not band[0] < band[1]:
        raise r.error("band_hz", f"must be [low, high] with low < high, got {list(band)}")
    max_samples = r.number("max_samples", positive=True)
    if max_samples != int(max_samples):
        raise r.error("max_samples", f"must be a whole number, got {max_samples}")
    conf = r.number("confidence", positive=True)
    if conf >= 1:
        raise r.error("confidence", f"must lie in (0, 1), got {conf}")
    settings = RingdownSettings(
        n_modes=int(n_modes),
        resample_rate_hz=r.number("resample_rate_hz", positive=True),
        start=start,
        start_after_peak_s=r.number("start_after_peak_s", nonneg=True),
        duration_s=r.number("duration_s", nonneg=True),
        drift=r.string("drift", ("linear", "constant")),
        band_hz=(band[0], band[1]),
        min_peak_separation_hz=r.number("min_peak_separation_hz", positive=True),
        hac_lag_s=r.number("hac_lag_s", nonneg=True),
        confidence=conf,
        max_frequency_ratio=r.number("max_frequency_ratio", positive=True),
        max_gap_s=r.number("max_gap_s", positive=True),
        max_residual_fraction=r.number("max_residual_fraction", positive=True),
        max_samples=int(max_samples),
        source=path,
    )
    r.finish()
    return settings


# --------------------------------------------------------------------------------------------
# The signal on a uniform grid
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UniformSignal:
    """A ring-down signal on a uniform grid; ``valid`` is False where the log has no sample."""

    t: np.ndarray
    y: np.ndarray
    valid: np.ndarray
    column: str
    resampled: bool


def _signal_column(log: Log) -> str:
    present = [c for c in RINGDOWN_SIGNALS if log.has(c)]
    if len(present) != 1:
        raise LogValueError(
            log.path, f"a ringdown log needs exactly one of {list(RINGDOWN_SIGNALS)}, it has {present}",
            line=log.header_line,
        )  # fmt: skip
    return present[0]


def uniform_signal(log: Log, rate_hz: float) -> UniformSignal:
    """The log's signal on a uniform grid: as logged, or resampled (with a warning)."""
    col = _signal_column(log)
    t, y = log.t, log[col]
    if log.sample_rate_hz is not None:
        return UniformSignal(t, y, np.ones(t.size, dtype=bool), col, False)
    T = 1.0 / rate_hz
    n = int(math.floor((t[-1] - t[0]) / T)) + 1
    k = np.minimum(((t - t[0]) / T).astype(int), n - 1)  # grid period of each sample
    counts = np.bincount(k, minlength=n)
    sums = np.bincount(k, weights=y, minlength=n)
    tsum = np.bincount(k, weights=t, minlength=n)
    valid = counts > 0
    ybar = np.where(valid, sums / np.maximum(counts, 1), 0.0)
    # the mean of the samples sits at their mean time: the grid point is the period's centre,
    # and for dense sampling (5 or more per period) the two differ by far less than a period
    tg = np.where(valid, tsum / np.maximum(counts, 1), t[0] + (np.arange(n) + 0.5) * T)
    dt = np.diff(t)
    warnings.warn(
        f"{log.path}: non-uniform sampling (median step {np.median(dt) * 1e3:.3g} ms, largest gap "
        f"{dt.max() * 1e3:.3g} ms) resampled to {rate_hz:g} Hz by averaging each period; "
        f"{int((~valid).sum())} of {n} periods hold no sample and are left out of the fit",
        NonUniformSamplingWarning,
        stacklevel=2,
    )
    return UniformSignal(tg, ybar, valid, col, True)


#: Measured cost of a 2-mode fit per sample (394994 samples at 20 kHz: 12 s and 470 MB peak on
#: a 2-core machine), for the message of a fit beyond ``max_samples``.
SECONDS_PER_SAMPLE = 3e-5
BYTES_PER_SAMPLE = 1200


def _check_resampling(log: Log, settings: RingdownSettings) -> None:
    """Refuse a non-uniform log the resampling grid cannot represent, before any allocation."""
    t = log.t
    dt = np.diff(t)
    if dt.size:
        k = int(np.argmax(dt))
        if dt[k] > settings.max_gap_s:
            raise LogValueError(
                log.path,
                f"time jumps by {dt[k]:.6g} s (from {t[k]:.6g} to {t[k + 1]:.6g} s), "
                f"{dt[k] / np.median(dt):.3g} times the median sample period {np.median(dt) * 1e3:.3g} ms "
                f"and beyond max_gap_s = {settings.max_gap_s:g} of {settings.source}: two records joined? "
                "Fit each record alone, or raise max_gap_s",
                line=log.header_line + 2 + k, column="t",
            )  # fmt: skip
    rate, hi = settings.resample_rate_hz, settings.band_hz[1]
    n_grid = int(math.floor((t[-1] - t[0]) * rate)) + 1
    n_min = 10 * (4 * settings.n_modes + 2)
    if rate <= 2 * hi or n_grid < n_min:
        raise settings.error(
            "resample_rate_hz",
            f"{rate:g} Hz is too low for {log.path}: the grid's Nyquist frequency must exceed band_hz's "
            f"upper end {hi:g} Hz (resample_rate_hz > {2 * hi:g}) and the {t[-1] - t[0]:.4g} s record needs "
            f"at least {n_min} grid samples for {settings.n_modes} modes (resample_rate_hz >= "
            f"{(n_min - 1) / (t[-1] - t[0]) if t[-1] > t[0] else math.inf:.4g}); this gives {n_grid}",
        )
    if n_grid > settings.max_samples:
        raise settings.error(
            "max_samples",
            f"{log.path}: resampling the {t[-1] - t[0]:.4g} s record at {rate:g} Hz gives {n_grid} grid "
            f"samples (bound {settings.max_samples}); lower resample_rate_hz (> {2 * hi:g}) or raise "
            "max_samples",
        )


def _free_decay_window(sig: UniformSignal, settings: RingdownSettings) -> np.ndarray:
    """Mask of the grid points used by the fit: from the start of the free decay on."""
    if settings.start is None:
        yv = sig.y[sig.valid]
        peak = sig.t[sig.valid][int(np.argmax(np.abs(yv - np.median(yv))))]
        t0 = peak + settings.start_after_peak_s
    else:
        t0 = settings.start
    mask = sig.valid & (sig.t >= t0)
    if settings.duration_s > 0:
        mask &= sig.t <= t0 + settings.duration_s
    return mask


# --------------------------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RingdownFit:
    """Frequencies and damping ratios of the fitted modes (lowest first) with their uncertainty.

    Attributes
    ----------
    frequencies_hz, damping_ratios : undamped natural frequency f_n = omega_n / 2 pi and zeta.
    frequencies_ci, damping_ci : ``confidence`` intervals.
    frequencies_se, damping_se : their standard errors, the larger of the Newey-West and the
        white-noise values (module docstring).
    damping_se_white, frequencies_se_white : by the white-noise formula alone.
    damping_se_hac, frequencies_se_hac : by the Newey-West sandwich alone.
    amplitudes : initial amplitude of each mode at the start of the fit (signal units).
    amplitudes_se : their standard errors (the larger of the two formulas).
    t0 : the start of the fit (s); t, y, fitted, mask : the data and the model on the grid.
    residual_rms : ``sqrt(r^T r / (N - n_par))`` (signal units).
    warnings : what the fit suspects but does not refuse (``kind``, ``message``), e.g. a
        vibration in the residual above ``band_hz``.
    """

    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    frequencies_se: np.ndarray
    damping_se: np.ndarray
    frequencies_ci: np.ndarray
    damping_ci: np.ndarray
    damping_se_white: np.ndarray
    frequencies_se_white: np.ndarray
    damping_se_hac: np.ndarray
    frequencies_se_hac: np.ndarray
    amplitudes: np.ndarray
    amplitudes_se: np.ndarray
    t0: float
    residual_rms: float
    whiteness: Whiteness
    t: np.ndarray
    y: np.ndarray
    fitted: np.ndarray
    mask: np.ndarray
    column: str
    resampled: bool
    confidence: float
    n_iterations: int
    meta: dict = field(default_factory=dict)
    warnings: list[dict] = field(default_factory=list)

    def as_dict(self) -> dict:
        """JSON-ready summary (lists lowest mode first)."""
        return {
            "frequencies_hz": self.frequencies_hz.tolist(),
            "damping_ratios": self.damping_ratios.tolist(),
            "frequencies_se_hz": self.frequencies_se.tolist(),
            "damping_ratios_se": self.damping_se.tolist(),
            "frequencies_ci_hz": self.frequencies_ci.tolist(),
            "damping_ratios_ci": self.damping_ci.tolist(),
            "damping_ratios_se_white_noise": self.damping_se_white.tolist(),
            "damping_ratios_se_newey_west": self.damping_se_hac.tolist(),
            "confidence": self.confidence,
            "amplitudes": self.amplitudes.tolist(),
            "amplitudes_se": self.amplitudes_se.tolist(),
            "fit_start_s": self.t0,
            "n_samples": int(self.mask.sum()),
            "residual_rms": self.residual_rms,
            "whiteness": self.whiteness.as_dict(),
            "signal": self.column,
            "resampled": self.resampled,
            "iterations": self.n_iterations,
        }


def _model_and_jacobian(beta: np.ndarray, t: np.ndarray, n_modes: int, n_drift: int):
    """Sum of damped sinusoids + polynomial drift, and its Jacobian in ``beta``.

    ``beta = [drift coefficients..., (a, b, log sigma, omega_d) per mode]``.
    """
    y = np.zeros_like(t)
    J = np.empty((t.size, beta.size))
    for k in range(n_drift):
        y += beta[k] * t**k
        J[:, k] = t**k
    for i in range(n_modes):
        a, b, ls, w = beta[n_drift + 4 * i : n_drift + 4 * i + 4]
        e = np.exp(-np.exp(ls) * t)
        c, s = np.cos(w * t), np.sin(w * t)
        osc = e * (a * c + b * s)
        y += osc
        j = n_drift + 4 * i
        J[:, j], J[:, j + 1] = e * c, e * s
        J[:, j + 2] = -np.exp(ls) * t * osc
        J[:, j + 3] = t * e * (-a * s + b * c)
    return y, J


def amplitude_spectrum(t: np.ndarray, y: np.ndarray, *, pad: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Hann-windowed amplitude spectrum of ``y(t)``: ``(frequencies_hz, amplitude)``.

    Scaled so that a steady sinusoid of amplitude A shows a peak of height A (a decaying mode
    shows less: its mean amplitude). The FFT needs a uniform grid: ``y`` is interpolated onto
    the median step, which bridges gaps (fine for a look or a starting guess, not for the fit).
    ``pad`` > 1 zero-pads to the next power of two of ``pad`` times the length, for finer peaks.
    """
    T = float(np.median(np.diff(t)))
    yy = np.interp(np.arange(t[0], t[-1], T), t, y)
    window = np.hanning(yy.size)
    n_fft = yy.size if pad <= 1 else 1 << int(math.ceil(math.log2(pad * yy.size)))
    spec = 2.0 * np.abs(np.fft.rfft((yy - yy.mean()) * window, n_fft)) / window.sum()
    return np.fft.rfftfreq(n_fft, T), spec


def _spectral_peaks(t: np.ndarray, y: np.ndarray, settings: RingdownSettings) -> np.ndarray:
    """The ``n_modes`` largest periodogram peaks in the band (angular frequencies, ascending)."""
    freq, spec = amplitude_spectrum(t, y, pad=8)
    lo, hi = settings.band_hz
    inband = (freq >= lo) & (freq <= hi)
    is_peak = np.zeros_like(inband)
    is_peak[1:-1] = (spec[1:-1] > spec[:-2]) & (spec[1:-1] >= spec[2:]) & inband[1:-1]
    order = np.flatnonzero(is_peak)[np.argsort(spec[is_peak])[::-1]]
    chosen: list[float] = []
    for k in order:
        if all(abs(freq[k] - f) >= settings.min_peak_separation_hz for f in chosen):
            chosen.append(float(freq[k]))
        if len(chosen) == settings.n_modes:
            break
    if len(chosen) < settings.n_modes:
        raise InputError(
            f"found only {len(chosen)} spectral peaks in {list(settings.band_hz)} Hz; "
            f"cannot fit {settings.n_modes} modes"
        )
    return 2 * math.pi * np.sort(np.array(chosen))


def _envelope_decay(t: np.ndarray, y: np.ndarray, omega: float) -> float:
    """Decay rate sigma of the component at ``omega``: slope of its demodulated log amplitude."""
    periods = 8
    win = max(int(round(periods * 2 * math.pi / omega / np.median(np.diff(t)))), 4)
    z = (y - y.mean()) * np.exp(-1j * omega * t)
    n_win = z.size // win
    if n_win < 3:
        return 1.0 / max(t[-1] - t[0], 1e-9)
    amp = np.abs(z[: n_win * win].reshape(n_win, win).mean(axis=1))
    tc = t[: n_win * win].reshape(n_win, win).mean(axis=1)
    keep = amp > 0.1 * amp.max()  # the tail at the noise floor would flatten the slope
    if keep.sum() < 2:
        return 1.0 / max(t[-1] - t[0], 1e-9)
    slope = np.polyfit(tc[keep], np.log(amp[keep]), 1)[0]
    return float(max(-slope, 1e-3 / max(t[-1] - t[0], 1e-9)))


def _linear_coefficients(beta: np.ndarray, t: np.ndarray, y: np.ndarray, n_modes: int, n_drift: int):
    """Given the decay rates and frequencies, the best drift and mode amplitudes (linear LS)."""
    _, J = _model_and_jacobian(beta, t, n_modes, n_drift)
    lin = list(range(n_drift)) + [n_drift + 4 * i + k for i in range(n_modes) for k in (0, 1)]
    beta = beta.copy()
    beta[lin] = np.linalg.lstsq(J[:, lin], y, rcond=None)[0]
    return beta


def fit_damped_sinusoids(
    t: np.ndarray, y: np.ndarray, settings: RingdownSettings, *, column: str = "signal",
    resampled: bool = False, mask: np.ndarray | None = None, origin: str = "the record",
) -> RingdownFit:  # fmt: skip
    """Fit ``settings.n_modes`` damped sinusoids (+ drift) to ``y(t)`` where ``mask`` is True.

    ``origin`` (the log's file) starts the message of a refused fit.
    """
    mask = np.ones(t.size, dtype=bool) if mask is None else mask
    if mask.sum() < 10 * (4 * settings.n_modes + 2):
        raise InputError(
            f"only {int(mask.sum())} samples in the free decay: too few to fit {settings.n_modes} modes"
        )
    t0 = float(t[mask][0])
    tt = t[mask] - t0
    # the fit runs on the signal divided by its largest deviation from the median: the answer
    # must not depend on the signal's units (at 1e-12 or 1e12 the solver's tolerances and the
    # pseudo-inverse's cut-off would act on some columns of J and not others; at 1e200 r^T r
    # overflows); amplitudes and residuals are scaled back afterwards
    scale = float(np.max(np.abs(y[mask] - np.median(y[mask]))))
    if not scale > 0:
        raise InputError(f"the {column} signal is constant over the free decay: there is no vibration to fit")
    yy = y[mask] / scale
    n_drift = 2 if settings.drift == "linear" else 1
    omegas = _spectral_peaks(tt, yy, settings)
    beta0 = np.zeros(n_drift + 4 * settings.n_modes)
    for i, w in enumerate(omegas):
        beta0[n_drift + 4 * i + 2] = math.log(_envelope_decay(tt, yy, w))
        beta0[n_drift + 4 * i + 3] = w
    beta0 = _linear_coefficients(beta0, tt, yy, settings.n_modes, n_drift)

    def fun(b):
        return _model_and_jacobian(b, tt, settings.n_modes, n_drift)[0] - yy

    def jac(b):
        return _model_and_jacobian(b, tt, settings.n_modes, n_drift)[1]

    # each mode stays within half the peak separation of its own spectral peak: a weak mode
    # must not slide onto a strong one (two close modes mimic amplitude-dependent damping)
    lo, hi = np.full(beta0.size, -np.inf), np.full(beta0.size, np.inf)
    half = math.pi * settings.min_peak_separation_hz
    for i, w in enumerate(omegas):
        lo[n_drift + 4 * i + 3], hi[n_drift + 4 * i + 3] = w - half, w + half
        hi[n_drift + 4 * i + 2] = math.log(w)  # sigma <= omega_d: an oscillation, not a creep
        beta0[n_drift + 4 * i + 2] = min(beta0[n_drift + 4 * i + 2], math.log(w) - 1e-6)
    sol = least_squares(
        fun, beta0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15
    )
    beta = sol.x
    r = sol.fun
    J = sol.jac  # the Jacobian at sol.x (linear loss: not modified)
    dof = tt.size - beta.size
    s2 = float(r @ r) / dof
    cov_white = s2 * np.linalg.pinv(J.T @ J)
    step = float(np.median(np.diff(tt)))
    ratio = math.sqrt(s2) / float(np.std(yy))
    freq, spec = amplitude_spectrum(tt, r)
    f_res = float(freq[int(np.argmax(spec))])
    lo, hi = settings.band_hz
    aliasing = (
        f"aliased or above Nyquist (f_s/2 = {0.5 / step:.4g} Hz): record at a higher rate with an "
        "anti-aliasing filter"
    )
    if ratio > settings.max_residual_fraction:
        cause = (
            f"a mode at {f_res:.4g} Hz inside band_hz is left out: raise n_modes (now {settings.n_modes})"
            if lo <= f_res <= hi
            else f"the vibration is outside band_hz {list(settings.band_hz)} Hz (widen it), or {aliasing}"
        )
        raise settings.error(
            "max_residual_fraction",
            f"{origin}: the {settings.n_modes} fitted modes do not describe the {column} signal: the "
            f"residual rms is {ratio:.3g} of the signal's (bound {settings.max_residual_fraction:g}) and its "
            f"strongest frequency is {f_res:.4g} Hz; {cause}",
        )
    warned = []
    peak = float(spec.max() / np.median(spec))
    if f_res > hi and peak > RESIDUAL_PEAK_FACTOR:
        warned.append({
            "kind": "residual_vibration", "frequency_hz": f_res,
            "message": f"{origin}: the residual holds a vibration at {f_res:.4g} Hz above band_hz "
            f"{list(settings.band_hz)} Hz ({peak:.3g}x the residual spectrum's median; white noise about 3): "
            f"a mode above the band (widen band_hz and raise n_modes), or {aliasing}",
        })  # fmt: skip
    lag = int(round(settings.hac_lag_s / step))
    cov_hac = newey_west_covariance(J, r, lag) * tt.size / dof
    fitted = scale * _model_and_jacobian(beta, t - t0, settings.n_modes, n_drift)[0]
    return _modal_summary(
        beta, cov_hac, cov_white, settings, n_drift, t0=t0, residual_rms=scale * math.sqrt(s2),
        whiteness=ljung_box(r), t=t, y=y, mask=mask, fitted=fitted, scale=scale,
        column=column, resampled=resampled, n_iter=int(sol.nfev), dof=dof, origin=origin, warnings=warned,
    )  # fmt: skip


def _modal_summary(
    beta, cov_hac, cov_white, settings, n_drift, *, dof, n_iter, scale, origin, **kw
) -> RingdownFit:
    """Frequencies, damping ratios and their delta-method uncertainty, lowest mode first.

    ``beta`` and the covariances are of the signal divided by ``scale``: amplitudes are scaled back.
    """
    n = settings.n_modes
    f, z, amp = np.empty(n), np.empty(n), np.empty(n)
    se_f, se_z, se_f_w, se_z_w, se_a, se_ls, decay = (np.empty(n) for _ in range(7))
    duration = float(kw["t"][kw["mask"]][-1] - kw["t0"])
    for i in range(n):
        j = n_drift + 4 * i
        a, b, ls, wd = beta[j : j + 4]
        sig = math.exp(ls)
        wn = math.hypot(wd, sig)
        f[i], z[i], amp[i] = wn / (2 * math.pi), sig / wn, scale * math.hypot(a, b)
        decay[i] = sig * duration
        # gradients of (f_n, zeta) in (log sigma, omega_d)
        g_f = np.array([sig * sig / wn, wd / wn]) / (2 * math.pi)
        g_z = np.array([sig / wn - sig**3 / wn**3, -sig * wd / wn**3])
        block = slice(j + 2, j + 4)
        for cov, out_f, out_z in ((cov_hac, se_f, se_z), (cov_white, se_f_w, se_z_w)):
            C = cov[block, block]
            out_f[i] = math.sqrt(max(float(g_f @ C @ g_f), 0.0))
            out_z[i] = math.sqrt(max(float(g_z @ C @ g_z), 0.0))
        # the amplitude hypot(a, b): its gradient is the unit vector (a, b) / hypot(a, b)
        g_a = np.array([a, b]) / max(math.hypot(a, b), np.finfo(float).tiny)
        se_ls[i] = math.sqrt(max(cov_hac[j + 2, j + 2], cov_white[j + 2, j + 2], 0.0))
        se_a[i] = scale * max(
            math.sqrt(max(float(g_a @ cov[j : j + 2, j : j + 2] @ g_a), 0.0)) for cov in (cov_hac, cov_white)
        )
    # the conservative of the two (module docstring): HAC is biased low on short records
    sf, sz = np.maximum(se_f, se_f_w), np.maximum(se_z, se_z_w)
    order = np.argsort(f)
    q = t_quantile(settings.confidence, dof)
    by_f = (f[order], z[order], amp[order], se_a[order], se_ls[order], decay[order])
    _check_modes_in_data(origin, settings, *by_f, q)
    cols = dict(f=f, z=z, sf=sf, sz=sz, sfw=se_f_w, szw=se_z_w, sfh=se_f, szh=se_z, a=amp, sa=se_a)
    pick = {k: v[order] for k, v in cols.items()}
    return RingdownFit(
        frequencies_hz=pick["f"], damping_ratios=pick["z"],
        frequencies_se=pick["sf"], damping_se=pick["sz"],
        frequencies_ci=np.column_stack([pick["f"] - q * pick["sf"], pick["f"] + q * pick["sf"]]),
        damping_ci=np.column_stack([pick["z"] - q * pick["sz"], pick["z"] + q * pick["sz"]]),
        damping_se_white=pick["szw"], frequencies_se_white=pick["sfw"],
        damping_se_hac=pick["szh"], frequencies_se_hac=pick["sfh"], amplitudes=pick["a"],
        amplitudes_se=pick["sa"],
        confidence=settings.confidence, n_iterations=n_iter, **kw,
    )  # fmt: skip


#: A mode whose decay rate's interval spans more than this factor is not measured by the data
#: (the factor-10 rule of :mod:`golfswing_ocp.identify` for an unidentifiable parameter).
UNRESOLVED_FACTOR = 10.0
#: A mode whose envelope falls by less than this fraction over the fitted record does not
#: decay: the solver drove its sigma to 0 (zeta 1e-49 and below, the Jacobian column of its
#: decay rate exactly zero, so its interval has zero width). The shipped records: 0.8 to 2.5.
MIN_DECAY = 1e-6
#: A residual spectral peak above ``band_hz`` this many times the residual spectrum's median is
#: a vibration the fit left out (white residuals: 3.1 to 3.5 on the shipped and synthetic
#: records; an unfitted 400 Hz mode of the synthetic record's amplitude: 7.2).
RESIDUAL_PEAK_FACTOR = 5.0


def _check_modes_in_data(
    origin: str, settings: RingdownSettings, f: np.ndarray, z: np.ndarray, amp: np.ndarray, se_a: np.ndarray,
    se_ls: np.ndarray, decay: np.ndarray, q: float,
) -> None:  # fmt: skip
    """Refuse a fit with modes the data do not contain (``n_modes`` above the record's modes).

    A mode is invented when its amplitude is within ``q`` standard errors of zero, when it does
    not decay over the record (``decay`` = sigma T below :data:`MIN_DECAY`: a steady noise peak
    fitted with zeta -> 0, whose interval is degenerate), when its decay rate's interval spans
    more than :data:`UNRESOLVED_FACTOR`, or when it lies within ``min_peak_separation_hz`` of a
    stronger mode.
    """
    why: dict[int, str] = {}
    for i in range(f.size):
        if not amp[i] > q * se_a[i]:
            why[i] = f"its amplitude {amp[i]:.3g} is within {q:.3g} standard errors ({se_a[i]:.2g}) of zero"
        elif decay[i] < MIN_DECAY:
            why[i] = (f"it does not decay over the record (zeta {z[i]:.2g}, envelope falls by "
                      f"{decay[i]:.2g} of itself): a steady noise peak, its interval degenerate")  # fmt: skip
        elif math.exp(2 * q * se_ls[i]) > UNRESOLVED_FACTOR:
            why[i] = (f"its damping ratio {z[i]:.3g} is unresolved (its {settings.confidence:.0%} interval "
                      f"spans a factor {math.exp(min(2 * q * se_ls[i], 700.0)):.2g})")  # fmt: skip
    for i in range(f.size):
        for j in range(i + 1, f.size):
            if abs(f[j] - f[i]) < settings.min_peak_separation_hz and not {i, j} & why.keys():
                weak = i if amp[i] < amp[j] else j
                why[weak] = (f"it duplicates the mode at {f[i + j - weak]:.4g} Hz (closer than "
                             f"min_peak_separation_hz = {settings.min_peak_separation_hz:g})")  # fmt: skip
    if not why:
        return
    real = [i for i in range(f.size) if i not in why]
    kept = ", ".join(f"{f[i]:.4g}" for i in real)
    lines = "; ".join(f"mode {i + 1} at {f[i]:.4g} Hz: {why[i]}" for i in sorted(why))
    renumbered = "".join(
        f"; the real mode at {f[i]:.4g} Hz would be filed as mode {i + 1}"
        for k, i in enumerate(real)
        if i != k
    )
    band = f"band_hz {list(settings.band_hz)} Hz"
    if not real:
        msg = f"{origin}: {lines}. The record holds no mode the fit resolves in {band}"
        raise settings.error("n_modes", msg)
    raise settings.error(
        "n_modes",
        f"{origin}: n_modes = {settings.n_modes}, but the record holds {len(real)} mode(s) in {band} "
        f"({kept} Hz): {lines}{renumbered}. Set n_modes = {len(real)}",
    )


def identify_ringdown(log: Log, settings: RingdownSettings | None = None) -> RingdownFit:
    """Fit the modes of a ring-down log (resampling a non-uniform one, with a warning)."""
    if log.kind != "ringdown":
        raise log.error(
            LogValueError, "kind", f"a ring-down fit needs 'kind: ringdown', this log is {log.kind!r}"
        )
    settings = load_ringdown_settings() if settings is None else settings
    if log.sample_rate_hz is None:
        _check_resampling(log, settings)
    sig = uniform_signal(log, settings.resample_rate_hz)
    mask = _free_decay_window(sig, settings)
    n_fit = int(mask.sum())
    if n_fit > settings.max_samples:
        raise settings.error(
            "max_samples",
            f"{log.path}: the fit would use {n_fit} samples (bound {settings.max_samples}), about "
            f"{n_fit * SECONDS_PER_SAMPLE:.0f} s and {n_fit * BYTES_PER_SAMPLE / 1e6:.0f} MB; raise "
            "max_samples, or fit a shorter window (duration_s)",
        )
    return fit_damped_sinusoids(
        sig.t, sig.y, settings, column=sig.column, resampled=sig.resampled, mask=mask,
        origin=str(log.path) if log.path is not None else "the log",
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# From modal parameters to the model's modal damping
# --------------------------------------------------------------------------------------------
def resolve_club(name_or_path: str | Path) -> Club:
    """The club of a club problem file, or of a subject problem file (``'R'``, ``'club_robot'``)."""
    path = find_problem(name_or_path)
    _, data = read_toml(path)
    return load_club(path) if "shaft" in data else load_subject(path).club


def log_club(log: Log) -> Club | None:
    """The club a ring-down log's ``subject`` names (a club or subject problem file), if any."""
    try:
        return resolve_club(log.subject)
    except ProblemFileError:
        return None  # free text (a test beam): nothing to compare with


def modal_damping(fit: RingdownFit, club: Club, *, max_frequency_ratio: float | None = None) -> dict:
    """``d_i = 2 zeta_i omega_i m_i`` with the model's modal masses, and the model's frequencies.

    The measured omega_i is used (not the model's), so ``d_i`` reproduces the measured decay
    rate ``sigma_i = d_i / (2 m_i)`` exactly. Intervals by the delta method at ``fit.confidence``.
    With ``max_frequency_ratio`` (settings ``max_frequency_ratio``), a mode whose measured
    frequency is beyond that factor of the model's is not that mode of this club: its ``d_i``
    and interval are None, and ``warnings`` says why (the model's modal mass would turn its
    damping ratio into a confident wrong number).
    """
    modes = club_modes(club)
    n = min(fit.frequencies_hz.size, modes.n)
    m = np.diag(modes.modal_mass)[:n]
    w = 2 * math.pi * fit.frequencies_hz[:n]
    z = fit.damping_ratios[:n]
    d = 2 * z * w * m
    rel = np.hypot(fit.damping_se[:n] / z, fit.frequencies_se[:n] / fit.frequencies_hz[:n])
    se = d * rel
    q = (fit.damping_ci[:n, 1] - z) / np.where(fit.damping_se[:n] > 0, fit.damping_se[:n], 1.0)
    f_model = modes.omega[:n] / (2 * math.pi)
    ratio = fit.frequencies_hz[:n] / f_model
    ci = np.column_stack([d - q * se, d + q * se]).tolist()
    d_out, se_out, warn = d.tolist(), se.tolist(), []
    for i in range(n):
        if max_frequency_ratio is not None and not 1 / max_frequency_ratio <= ratio[i] <= max_frequency_ratio:
            d_out[i] = se_out[i] = ci[i] = None
            # the real cause: another of the model's modes (the fit numbers the record's modes from
            # its lowest, and a record may lack one of the model's), or another club
            other = [
                j for j in range(modes.n)
                if j != i and 1 / max_frequency_ratio <= fit.frequencies_hz[i] * 2 * math.pi / modes.omega[j]
                <= max_frequency_ratio
            ]  # fmt: skip
            f_other = modes.omega[other[0]] / (2 * math.pi) if other else math.nan
            cause = (
                f"it matches the model's mode {other[0] + 1} ({f_other:.4g} Hz): the fit numbers the "
                f"record's modes from its lowest, and this record holds that mode as its mode {i + 1}"
                if other
                else "check --club or the log's subject"
            )
            warn.append({
                "kind": "frequency_mismatch", "mode": i + 1, "ratio": float(ratio[i]),
                "message": f"mode {i + 1}: measured {fit.frequencies_hz[i]:.4g} Hz is {ratio[i]:.3g}x "
                f"the model's {f_model[i]:.4g} Hz of club {club.name!r} (limit {max_frequency_ratio:g}x): "
                f"the log is not of this club's mode {i + 1}, so no d{i + 1} is derived from its modal "
                f"mass; {cause}",
            })  # fmt: skip
    return {
        "club": club.name,
        "modal_mass_kg": m.tolist(),
        "d_n_s_m": d_out,
        "d_se_n_s_m": se_out,
        "d_ci_n_s_m": ci,
        "model_frequencies_hz": f_model.tolist(),
        "frequency_ratio_measured_to_model": ratio.tolist(),
        "model_d_n_s_m": list(club.d[:n]),
        "warnings": warn,
    }


# --------------------------------------------------------------------------------------------
# Free vibration of the clamped club, on the model graph (for synthetic ring-down logs)
# --------------------------------------------------------------------------------------------
def _clamped_functions(model: Model) -> tuple[ca.Function, ca.Function]:
    """RK4 step of the clamped club's (q, q') and its tip acceleration, from ``model.terms``.

    Clamped: theta and beta held, their rates zero, so the flexible rows of
    ``B Q'' + h + K Q + G + D Q' = 0`` give ``B_qq q'' = -(h + K Q + G + D Q')_q``.
    """
    lay = model.layout
    nm = lay.n_modes
    z = ca.SX.sym("z", 2 * nm)  # q_1..q_n, then their rates
    ang = ca.SX.sym("ang", 2)  # theta, beta (held)
    p = ca.SX.sym("p", lay.n_params)
    x = ca.SX.zeros(lay.nx)
    x[lay.theta], x[lay.beta] = ang[0], ang[1]
    for i in range(nm):
        x[lay.q[i]], x[lay.q_dot[i]] = z[i], z[nm + i]
    B, h, Kq, G, Dqd, _ = model.terms(x, p)
    fl = slice(lay.q[0], lay.nq)  # the flexible rows of the generalised coordinates
    qdd = ca.solve(B[fl, fl], -(h[fl] + Kq[fl] + G[fl] + Dqd[fl]))
    zdot = ca.vertcat(z[nm:], qdd)
    tip = model.head(x, p)[3]
    tip_acc = ca.mtimes(ca.jacobian(tip, z[:nm]), qdd)
    ode = ca.Function("clamped_ode", [z, ang, p], [zdot, tip_acc])
    hs = ca.SX.sym("h")
    k1 = ode(z, ang, p)[0]
    k2 = ode(z + hs / 2 * k1, ang, p)[0]
    k3 = ode(z + hs / 2 * k2, ang, p)[0]
    k4 = ode(z + hs * k3, ang, p)[0]
    step = ca.Function("clamped_rk4", [z, ang, p, hs], [z + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    return step, ca.Function("clamped_tip_accel", [z, ang, p], [ode(z, ang, p)[1]])


def clamped_club_response(
    club_subject, q0: tuple[float, ...], duration_s: float, sample_rate_hz: float, substeps: int,
    p: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Tip acceleration of the clamped club released from modal amplitudes ``q0`` (noise-free).

    Parameters
    ----------
    club_subject : a :class:`~golfswing_ocp.params.Subject` (its club and parameters are used).
    q0 : initial modal amplitudes (m), one per mode of the club, released at rest.
    duration_s, sample_rate_hz : the record; ``substeps`` RK4 steps per sample.
    p : parameter vector (default: the subject's), e.g. with other d1, d2.

    Returns
    -------
    (t, tip_accel) sampled at ``sample_rate_hz``.
    """
    model = paper_model(club_subject, "the clamped-club ring-down")
    lay = model.layout
    if len(q0) != lay.n_modes:
        raise InputError(
            f"q0 has {len(q0)} modal amplitudes; the club's model is of layout {lay.describe()}"
        )
    step, accel = _clamped_functions(model)
    p = parameter_vector(club_subject) if p is None else p
    check_layout(lay, p, "the parameter vector p of the clamped-club ring-down")
    ang = np.array([club_subject.swing.theta0, club_subject.swing.beta0])
    n = int(round(duration_s * sample_rate_hz)) + 1
    h = 1.0 / (sample_rate_hz * substeps)
    z0 = np.r_[np.asarray(q0, dtype=float), np.zeros(lay.n_modes)]
    fine = np.array(step.mapaccum("clamped_record", (n - 1) * substeps)(z0, ang, p, h))
    Z = np.vstack([z0, fine[:, substeps - 1 :: substeps].T])
    acc = np.array(accel.map(n)(Z.T, ang, p)).ravel()
    return np.arange(n) / sample_rate_hz, acc


def synthetic_ringdown_log(
    subject: Subject,
    d: tuple[float, ...],
    q0: tuple[float, ...],
    duration_s: float,
    sample_rate_hz: float,
    substeps: int,
    noise_sigma: float,
    rng: np.random.Generator | None,
) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Columns and metadata of a simulated ring-down of ``subject``'s clamped club.

    The club's modal damping is set to ``d`` (recorded as ``true_d1``, ``true_d2``, with the
    true frequencies and damping ratios); white Gaussian noise of ``noise_sigma`` (m/s^2) is
    added to the tip acceleration when ``rng`` is given.
    """
    p = parameter_vector(subject)
    if len(d) != subject.club.modes:
        raise InputError(
            f"d has {len(d)} modal dampings; club {subject.club.name!r} has {subject.club.modes} modes"
        )
    p = set_parameters(p, **{f"d{i + 1}": v for i, v in enumerate(d)})
    t, acc = clamped_club_response(subject, q0, duration_s, sample_rate_hz, substeps, p=p)
    if rng is not None:
        acc = acc + noise_sigma * rng.standard_normal(acc.size)
    modes = club_modes(subject.club)
    zeta = np.asarray(d) / (2 * modes.omega * np.diag(modes.modal_mass))
    meta: dict[str, object] = {
        "kind": "ringdown",
        "subject": subject.name,
        "sample_rate_hz": sample_rate_hz,
        "tip_accel_unit": "m/s^2",
        **{f"true_d{i + 1}": float(v) for i, v in enumerate(d)},
        **{f"true_f{i + 1}_hz": float(w / (2 * math.pi)) for i, w in enumerate(modes.omega)},
        **{f"true_zeta{i + 1}": float(v) for i, v in enumerate(zeta)},
        "noise_sigma_m_s2": noise_sigma if rng is not None else 0.0,
    }
    return {"t": t, "tip_accel": acc}, meta
