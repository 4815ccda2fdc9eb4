"""The fit of a sum of damped sinusoids (+ drift) to a free decay.

Each mode of a linear, proportionally damped structure contributes
``exp(-sigma t) (a cos(omega_d t) + b sin(omega_d t))`` to any linear output, with
``omega_n^2 = omega_d^2 + sigma^2`` and ``zeta = sigma / omega_n``. The fit is that sum over
``n_modes`` modes plus an offset and a linear drift, by nonlinear least squares over the whole
free decay (not a log decrement of a few peaks), started from the spectral peaks and an
envelope slope per mode.

The fit runs on the signal divided by its largest deviation from the median, so the answer does
not depend on the signal's units. A fit is refused (:class:`~golfswing_ocp.errors.InputError`
naming the settings key) when its residual rms exceeds ``max_residual_fraction`` of the
signal's (a mode left out, outside ``band_hz``, or aliased).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from ..errors import InputError
from ..fit_statistics import ljung_box, newey_west_covariance
from .result import RingdownFit, ringdown_fit_from_parameters
from .settings import RingdownSettings

__all__ = ["amplitude_spectrum", "fit_damped_sinusoids"]

#: A residual spectral peak above ``band_hz`` this many times the residual spectrum's median is
#: a vibration the fit left out (white residuals: 3.1 to 3.5 on the shipped and synthetic
#: records; an unfitted 400 Hz mode of the synthetic record's amplitude: 7.2).
RESIDUAL_PEAK_FACTOR = 5.0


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
        raise settings.modes_error(
            f"found only {len(chosen)} spectral peaks in band_hz {list(settings.band_hz)} Hz; "
            f"cannot fit {settings.n_modes} modes (widen band_hz if the record holds more)",
            len(chosen) or None,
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
            f"a mode at {f_res:.4g} Hz inside band_hz is left out: raise {settings.modes_knob} "
            f"(now {settings.n_modes})"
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
            f"a mode above the band (widen band_hz and raise {settings.modes_knob}), or {aliasing}",
        })  # fmt: skip
    lag = int(round(settings.hac_lag_s / step))
    cov_hac = newey_west_covariance(J, r, lag) * tt.size / dof
    fitted = scale * _model_and_jacobian(beta, t - t0, settings.n_modes, n_drift)[0]
    return ringdown_fit_from_parameters(
        beta, cov_hac, cov_white, settings, n_drift, t0=t0, residual_rms=scale * math.sqrt(s2),
        whiteness=ljung_box(r), t=t, y=y, mask=mask, fitted=fitted, scale=scale,
        column=column, resampled=resampled, n_iter=int(sol.nfev), dof=dof, origin=origin, warnings=warned,
    )  # fmt: skip
