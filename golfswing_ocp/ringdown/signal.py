"""The ring-down signal on a uniform grid, and the window of its free decay.

Non-uniform logs are resampled to ``resample_rate_hz`` by averaging the samples inside each
grid period (an anti-aliasing mean), with a :class:`NonUniformSamplingWarning`. Grid periods
that hold no sample (gaps of the recording host's clock) are not interpolated across: they are
left out of the fit, and the warning says how many. A non-uniform log is refused when its time
jumps by more than ``max_gap_s`` or ``resample_rate_hz`` is too low for it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..logs import RINGDOWN_SIGNALS, Log, LogValueError
from .settings import RingdownSettings

__all__ = [
    "BYTES_PER_SAMPLE",
    "SECONDS_PER_SAMPLE",
    "NonUniformSamplingWarning",
    "UniformSignal",
    "check_resampling",
    "free_decay_window",
    "uniform_signal",
]


class NonUniformSamplingWarning(UserWarning):
    """A non-uniformly sampled log was resampled to a uniform grid."""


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


def check_resampling(log: Log, settings: RingdownSettings) -> None:
    """Refuse a non-uniform log the resampling grid cannot represent, before any allocation.

    Parameters
    ----------
    log : Log
        A ring-down log without a stated sample rate (its times are resampled).
    settings : RingdownSettings
        The fit's ``max_gap_s``, ``resample_rate_hz``, ``band_hz``, ``n_modes`` and
        ``max_samples``.

    Raises
    ------
    LogValueError
        The log's time jumps by more than ``max_gap_s`` (two records joined?).
    InputError
        ``resample_rate_hz`` is too low for ``band_hz`` or for the modes, or its grid holds
        more than ``max_samples`` samples (naming the settings key).
    """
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


def free_decay_window(sig: UniformSignal, settings: RingdownSettings) -> np.ndarray:
    """Mask of the grid points used by the fit: from the start of the free decay on.

    Parameters
    ----------
    sig : UniformSignal
        The signal on its uniform grid.
    settings : RingdownSettings
        ``start`` (the window's start in s; None: ``start_after_peak_s`` after the largest
        deviation from the median, the strike) and ``duration_s`` (0: to the end).

    Returns
    -------
    numpy.ndarray
        Boolean, one per grid point: valid samples inside the window.
    """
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
