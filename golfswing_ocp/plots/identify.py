"""Identification figures: measured against fitted channels with residuals; ring-down fits."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..identify import SwingFit
from ..logs import COLUMN_UNITS
from ..ringdown import RingdownFit, amplitude_spectrum

__all__ = ["ringdown_figure", "swing_fit_figure"]

_UNITS = {
    "theta": ("deg", 180 / math.pi),
    "beta": ("deg", 180 / math.pi),
    "Fn": ("N", 1.0),
    "TX": ("N", 1.0),
    "TY": ("N", 1.0),
}
_RES_UNITS = {
    "theta": ("mrad", 1e3),
    "beta": ("mrad", 1e3),
    "Fn": ("N", 1.0),
    "TX": ("N", 1.0),
    "TY": ("N", 1.0),
}


def swing_fit_figure(fit: SwingFit, path: Path | str | None = None) -> Figure:
    """Each channel: measured and fitted (left), residual with its sigma band (right)."""
    n = len(fit.channels)
    fig = Figure(figsize=(11, 2.2 * n + 0.8))
    axes = fig.subplots(n, 2, sharex=True, squeeze=False)
    for row, ch in enumerate(fit.channels):
        unit, k = _UNITS[ch]
        runit, rk = _RES_UNITS[ch]
        a, b = axes[row]
        a.plot(fit.t, k * fit.measured[ch], ".", ms=2, color="0.5", label="measured")
        a.plot(fit.t, k * fit.fitted[ch], "-", lw=1.2, color="tab:red", label="fitted")
        a.set_ylabel(f"{ch} ({unit})")
        a.grid(alpha=0.3)
        e = fit.residuals(ch)
        used = fit.used_mask.get(ch, np.ones(e.size, dtype=bool))
        b.plot(fit.t, np.where(used, rk * e, np.nan), lw=0.7, color="tab:blue")
        if not used.all():  # dwells on one count: a deterministic sub-count error, not fitted
            b.plot(fit.t[~used], rk * e[~used], ".", ms=1.5, color="0.6", label="not fitted (dwell)")
            b.legend(fontsize=7, loc="lower left")
        s = rk * fit.sigma[ch]
        b.axhspan(-2 * s, 2 * s, color="tab:blue", alpha=0.12, label="±2σ")
        w = fit.whiteness[ch]
        b.set_ylabel(f"residual ({runit})")
        b.set_title(f"{ch}: σ = {fit.sigma[ch]:.3g}, Ljung-Box p = {w.p_value:.2g}", fontsize=9)
        b.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    est = ", ".join(
        f"{n} = unidentifiable"
        if n in fit.unidentifiable
        else f"{n} = {fit.fit_values[n]:.4g} [{lo:.4g}, {hi:.4g}]"
        for n, (lo, hi) in fit.ci95.items()
    )
    fig.suptitle(f"{fit.subject}: {est} ({int(100 * fit.confidence)} % CI)", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def ringdown_figure(
    fit: RingdownFit, path: Path | str | None = None, zoom_s: float = 1.0, *, unit: str | None = None
) -> Figure:
    """The free decay and the fit, a zoom at the start, the residual, and the spectrum.

    ``unit`` is the signal's unit as the log declares it (``Log.units[fit.column]``; a
    ring-down log may declare any unit for its signal, even a sentence, which is then stated
    once below the panels); by default the column's SI unit.
    The spectrum is the Hann-windowed amplitude spectrum, scaled so that a steady sinusoid of
    amplitude A shows a peak of height A (a decaying mode shows less: its mean amplitude).
    """
    unit = COLUMN_UNITS.get(fit.column, "unit not declared") if unit is None else unit.strip()
    fig = Figure(figsize=(11, 7), layout="constrained")
    if len(unit) > 16:  # a sentence, not a symbol: say it once, below the panels
        fig.supxlabel(f"{fit.column}: unit as the log declares it: {unit}", fontsize=8)
        unit = "log's unit"
    signal = f"{fit.column} ({unit})"
    ax = fig.subplots(2, 2)
    m = fit.mask
    t, y, yf = fit.t, fit.y, fit.fitted
    ax[0, 0].plot(t, y, lw=0.4, color="0.5", label="measured")
    ax[0, 0].plot(t[m], yf[m], lw=0.4, color="tab:red", label="fit")
    ax[0, 0].axvline(fit.t0, color="k", ls="--", lw=0.8, label="fit start")
    ax[0, 0].set(xlabel="time (s)", ylabel=signal, title="free decay")
    ax[0, 0].legend(fontsize=8)
    z = m & (t <= fit.t0 + zoom_s)
    ax[0, 1].plot(t[z], y[z], ".", ms=2, color="0.5")
    ax[0, 1].plot(t[z], yf[z], lw=1, color="tab:red")
    ax[0, 1].set(xlabel="time (s)", ylabel=signal, title=f"first {zoom_s:g} s of the fit")
    ax[1, 0].plot(t[m], (y - yf)[m], lw=0.4, color="tab:blue")
    ax[1, 0].set(
        xlabel="time (s)",
        ylabel=f"residual ({unit})",
        title=f"residual (Ljung-Box p = {fit.whiteness.p_value:.2g})",
    )
    f, spec = amplitude_spectrum(t[m], y[m])
    ax[1, 1].semilogy(f, spec + 1e-300, lw=0.6, color="0.3")
    for fi, zi in zip(fit.frequencies_hz, fit.damping_ratios, strict=True):
        ax[1, 1].axvline(fi, color="tab:red", lw=0.8, ls=":")
        ax[1, 1].annotate(f"{fi:.3f} Hz\nζ = {zi:.2e}", (fi, spec.max()), fontsize=8, va="top")
    ax[1, 1].set(
        xlabel="frequency (Hz)",
        ylabel=f"amplitude spectrum ({unit})",
        title="spectrum of the fitted window (Hann)",
        xlim=(0, 2.5 * fit.frequencies_hz.max()),
    )
    for a in ax.ravel():
        a.grid(alpha=0.3)
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
