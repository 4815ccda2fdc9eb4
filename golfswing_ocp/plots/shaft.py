"""Shaft figures (beyond the paper, issue 12): the assumed mode shapes and the paper's linear
shaft against the shaft with centrifugal stiffening."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from .swing import COLORS

if TYPE_CHECKING:
    from ..modes import ModeSet, ProfileModeSet
    from ..paper import StiffeningStudy

__all__ = ["mode_shapes", "stiffening_figure"]

MODE_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def mode_shapes(
    modes: ModeSet | ProfileModeSet, path: Path | str | None = None, *, title: str | None = None
) -> Figure:
    """The normalised mode shapes ``phi_i(x)`` of a clamped shaft, and its EI and mass profiles.

    Each legend entry gives the mode's natural frequency; a tapered shaft (a
    :class:`~golfswing_ocp.modes.ProfileModeSet`) shows its piecewise-linear EI(x) and rho(x),
    a uniform one its constants.
    """
    x = np.linspace(0.0, modes.length, 301)
    phi = modes.shape(x)
    fig = Figure(figsize=(7.5, 6.2), layout="constrained")
    ax, ax_p = fig.subplots(2, 1, sharex=True, height_ratios=(2.2, 1))
    for i in range(modes.n):
        w = modes.omega[i]
        ax.plot(x, phi[i], color=MODE_COLORS[i % len(MODE_COLORS)],
                label=f"mode {i + 1}: {w:.4g} rad/s ({w / (2 * math.pi):.4g} Hz)")  # fmt: skip
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set(ylabel="$\\phi_i(x)$  ($\\int\\rho\\phi_i^2 dx = \\int\\rho\\, dx$)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    if hasattr(modes, "profile_x"):
        ei, rho = modes.ei_at(x), modes.rho_at(x)
    else:
        ei, rho = np.full_like(x, modes.EI), np.full_like(x, modes.rho)
    ax_p.plot(x, ei, color="k", label="EI(x)")
    ax_p.set(xlabel="x along the shaft from the grip end (m)", ylabel="EI (N m$^2$)")
    ax_p.set_ylim(0.0, 1.15 * ei.max())
    ax_r = ax_p.twinx()
    ax_r.plot(x, rho, color="tab:gray", ls="--", label="mass per length")
    ax_r.set(ylabel="$\\rho$ (kg/m)")
    ax_r.set_ylim(0.0, 1.15 * rho.max())
    ax_p.grid(alpha=0.3)
    lines = ax_p.get_lines() + ax_r.get_lines()
    ax_p.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="lower left")
    fig.suptitle(title or "assumed modes of the clamped shaft (head mass and inertia at the tip)")
    return _saved(fig, path)


def stiffening_figure(study: StiffeningStudy, path: Path | str | None = None) -> Figure:
    """Tip deflection over time, paper model against centrifugal stiffening, one panel per subject;
    each legend entry gives that swing's head speed, tip deflection and beta at impact."""
    names = list(study.curves)
    at_impact = {(r["subject"], r["model"]): r for r in study.rows}
    cols = 2 if len(names) > 1 else 1
    rows = math.ceil(len(names) / cols)
    fig = Figure(figsize=(5.2 * cols, 3.4 * rows + 0.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True, squeeze=False)).ravel()
    for ax, name in zip(axes, names, strict=False):
        color = COLORS.get(name, "k")
        for model, style in (("paper", ":"), ("stiffened", "-")):
            t, y = study.curves[name][model]
            r = at_impact[name, model]
            label = (
                f"{study.labels[model]}\n{r['head_speed_m_s']:.3f} m/s, "
                f"tip {r['tip_deflection_impact_mm']:+.1f} mm, $\\beta$ {r['beta_impact_deg']:.2f}°"
            )
            ax.plot(t, 1e3 * y, style, color=color, label=label)
            ax.plot(t[-1], 1e3 * y[-1], "o", color=color, ms=4, mfc="w" if model == "paper" else color)
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_title(name, fontsize=10)
        ax.set_ylabel("tip deflection $y(L)$ (mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, title="dots: impact", title_fontsize=8)
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    for ax in axes[-cols:]:
        ax.set_xlabel("time (s)")
    fig.suptitle("paper model vs with centrifugal stiffening: the shaft's tip deflection (beyond the paper)")
    return _saved(fig, path)


def _saved(fig: Figure, path: Path | str | None) -> Figure:
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
