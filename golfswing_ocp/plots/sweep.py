"""Pictures of a sweep: head speed over (arm mass x shaft EI), and the best EI per arm mass."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ..sweep import Sweep, head_speed_grid, optimal_ei

__all__ = ["heatmap_figure", "optimal_ei_figure", "plottable"]


def plottable(sweep: Sweep) -> bool:
    """Both pictures need arm mass and shaft EI as grid axes."""
    grid = {a.name for a in sweep.axes if a.values is not None}
    return {"arm_mass_kg", "shaft_ei_n_m2"} <= grid


def heatmap_figure(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> Figure:
    """Mean head speed (over all other axes) on the (arm mass x EI) grid, absolute and as a
    percentage of each arm mass's best shaft; star = best EI. Cells with failed cases are blank
    and show how many failed ("x3"): their mean would average over other golfers."""
    masses, eis, v, failed = head_speed_grid(sweep, rows)
    with np.errstate(invalid="ignore"):
        rel = 100.0 * v / np.nanmax(np.where(np.isfinite(v), v, -np.inf), axis=1, keepdims=True)
    fig = Figure(figsize=(12.0, 4.8), layout="constrained")
    best = np.array([np.nanargmax(r) if np.isfinite(r).any() else -1 for r in v])
    for k, (data, label, fmt) in enumerate(
        ((v, "mean head speed at impact (m/s)", "{:.1f}"), (rel, "% of the arm mass's best shaft", "{:.1f}"))
    ):
        ax = fig.add_subplot(1, 2, k + 1)
        im = ax.imshow(np.ma.masked_invalid(data), origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(eis.size), [f"{e:.3g}" for e in eis], rotation=45)
        ax.set_yticks(range(masses.size), [f"{m:.3g}" for m in masses])
        ax.set_xlabel("shaft bending stiffness EI (N m$^2$)")
        ax.set_ylabel("arm mass (kg)")
        if data.size <= 200:
            for (i, j), val in np.ndenumerate(data):
                text = fmt.format(val) if np.isfinite(val) else f"x{failed[i, j]:.0f}"
                ax.text(j, i, text, ha="center", va="center", fontsize=7,
                        color="w" if np.isfinite(val) else "0.3")  # fmt: skip
        rows_with = np.flatnonzero(best >= 0)
        ax.plot(best[rows_with], rows_with, "r*", ms=9, label="best EI of the arm mass")
        ax.legend(loc="upper right", fontsize=8)
        fig.colorbar(im, ax=ax, label=label)
    fig.suptitle(f"sweep '{sweep.name}': head speed over arm mass x shaft EI (mean over the other axes)")
    return fig


def optimal_ei_figure(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> Figure:
    """Which flex for which golfer: the best EI (grid and refined) against arm mass."""
    best = [b for b in optimal_ei(sweep, rows) if b["ei_grid_n_m2"] is not None]
    eis = head_speed_grid(sweep, rows)[1]
    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    ax = fig.add_subplot()
    m = np.array([b["arm_mass_kg"] for b in best])
    ax.plot(m, [b["ei_grid_n_m2"] for b in best], "o", mfc="none", label="best grid EI")
    ref = [(b["arm_mass_kg"], b["ei_refined_n_m2"]) for b in best if b["ei_refined_n_m2"] is not None]
    if ref:
        ax.plot(*zip(*ref, strict=True), "-", marker=".", label="parabola vertex in log EI")
    ax.set_yscale("log")
    ax.set_ylim(eis.min() / 1.2, eis.max() * 1.2)
    ax.set_yticks(eis, [f"{e:.3g}" for e in eis])
    ax.minorticks_off()
    ax.axhspan(eis.min(), eis.max(), color="0.92", zorder=0, label="swept EI range")
    ax.set_xlabel("arm mass (kg)")
    ax.set_ylabel("EI of the highest mean head speed (N m$^2$)")
    ax.text(0.01, 0.01, "only EIs at which every case of the arm mass succeeded compete",
            transform=ax.transAxes, fontsize=7, color="0.4")  # fmt: skip
    ax.set_title("which flex for which golfer")
    ax.legend(fontsize=8)
    return fig
