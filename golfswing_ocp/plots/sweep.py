"""Pictures of a sweep: head speed over (arm mass x shaft EI), and the best EI per arm mass."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ..sweep import Sweep, head_speed_grid, optimal_ei

__all__ = ["heatmap_figure", "optimal_ei_figure", "plottable"]


def plottable(sweep: Sweep) -> bool:
    """Both pictures need arm mass and shaft EI as grid axes."""
    grid = {a.name for a in sweep.axes if a.values is not None}
    return {"arm_mass_kg", "shaft_ei_n_m2"} <= grid


def heatmap_figure(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> Figure:
    """Mean head speed (over all other axes) on the (arm mass x EI) grid, absolute and as a
    percentage of each arm mass's best shaft; a red frame marks the best EI of each arm mass
    (an outline, so that the value stays readable). A cell with failed cases is blank: its mean
    would average over other golfers. It says how many of its cases failed and why (the error
    kind of its rows, or their status), and the note below the maps gives each kind's message;
    on grids too large for text in the cells a failed cell is crossed."""
    masses, eis, v, failed = head_speed_grid(sweep, rows)
    cell_kinds, totals, notes = _failures(rows, masses, eis)
    with np.errstate(invalid="ignore"):
        rel = 100.0 * v / np.nanmax(np.where(np.isfinite(v), v, -np.inf), axis=1, keepdims=True)
    height = 4.8 + 0.16 * len(notes)
    fig = Figure(figsize=(12.0, height))
    # fixed margins (inches over the figure's size), not constrained layout: that solver costs a
    # second draw of every text, more than the picture itself (issue 22)
    fig.subplots_adjust(left=0.055, right=0.985, top=1.0 - 0.55 / height,
                        bottom=(0.9 + 0.16 * len(notes)) / height, wspace=0.22)  # fmt: skip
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
            small = 6 if eis.size <= 6 else 5
            for (i, j), val in np.ndenumerate(data):
                if np.isfinite(val):  # dark text on the bright end of viridis
                    color = "k" if im.norm(val) > 0.6 else "w"
                    ax.text(j, i, fmt.format(val), ha="center", va="center", fontsize=7, color=color)
                else:
                    text = f"{failed[i, j]:.0f} of {totals.get((i, j), 0)} failed\n" + "\n".join(
                        cell_kinds.get((i, j), ())
                    )
                    ax.text(j, i, text, ha="center", va="center", fontsize=small, color="0.25")
        else:
            i_failed, j_failed = np.nonzero(~np.isfinite(data))
            ax.plot(j_failed, i_failed, "x", color="0.3", ms=4, ls="none")
        for i in np.flatnonzero(best >= 0):
            ax.add_patch(
                Rectangle((best[i] - 0.5, i - 0.5), 1, 1, fill=False, ec="tab:red", lw=2, gid="best")
            )
        ax.set_title("red frame: the best EI of each arm mass", fontsize=8)
        if np.isfinite(data).any():  # a scale of nothing would only mislead
            fig.colorbar(im, ax=ax, label=label)
    fig.suptitle(f"sweep '{sweep.name}': head speed over arm mass x shaft EI (mean over the other axes)")
    if notes:
        fig.supxlabel("failed cases: " + "\n".join(notes), fontsize=7, ha="left", va="bottom", x=0.01, y=0.01)
    return fig


def _failures(
    rows: Sequence[dict[str, Any]], masses: np.ndarray, eis: np.ndarray
) -> tuple[dict[tuple[int, int], list[str]], dict[tuple[int, int], int], list[str]]:
    """Why cells failed: the error kinds of each cell's failed rows, the rows of each cell, and
    one note per kind.

    A row's kind is the exception name its ``error`` starts with (``NoImpactError: ...``),
    shown in the cell without its ``Error`` suffix to fit; a failed row without an error text
    says so, with its ``status``.
    """
    im, ie = {m: i for i, m in enumerate(masses)}, {e: j for j, e in enumerate(eis)}
    cells: dict[tuple[int, int], list[str]] = {}
    totals: dict[tuple[int, int], int] = {}
    kinds: dict[str, list] = {}  # short kind -> [full kind, count, first message]
    for r in rows:
        at = im[r["arm_mass_kg"]], ie[r["shaft_ei_n_m2"]]
        totals[at] = totals.get(at, 0) + 1
        if r["status"] == "ok":
            continue
        error = str(r.get("error") or "").strip()
        head, _, message = error.partition(":")
        if head.isidentifier() and message:
            kind, short, message = head, head.removesuffix("Error") or head, message.strip()
        else:
            kind = short = "no error text" if not error else "error"
            message = error or f"status '{r['status']}'"
        cell = cells.setdefault(at, [])
        if short not in cell:
            cell.append(short)
        entry = kinds.setdefault(short, [kind, 0, message])
        entry[1] += 1
    notes = []
    for short, (kind, n, msg) in kinds.items():
        name = short if short == kind else f"{short} = {kind}"
        notes.append(f"{name} ({n} case{'s' if n > 1 else ''}), first: {_shorten(msg)}")
    return cells, totals, notes


def _shorten(text: str, width: int = 150) -> str:
    return text if len(text) <= width else text[: width - 1] + "…"


def optimal_ei_figure(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> Figure:
    """Which flex for which golfer: the best EI (grid and refined) against arm mass."""
    best = [b for b in optimal_ei(sweep, rows) if b["ei_grid_n_m2"] is not None]
    eis = head_speed_grid(sweep, rows)[1]
    fig = Figure(figsize=(6.4, 4.4))
    fig.subplots_adjust(left=0.13, right=0.97, top=0.92, bottom=0.12)  # fixed: see heatmap_figure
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
