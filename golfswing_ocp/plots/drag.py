"""The figure of the paper model against the truer shaft and the truer shaft with air drag
(issue 21, :mod:`golfswing_ocp.dragstudy`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from ..dragstudy import DragStudy

#: The bars' shades per model of :data:`~golfswing_ocp.dragstudy.MODELS`.
_SHADES = ("0.75", "tab:blue", "tab:red")


def drag_figure(study: DragStudy, path: Path | str | None = None) -> Figure:
    """Head speed and wrist angle beta at impact per subject, for each model of the study: the
    drag slows the head by ~5 % and opens beta by ~3.7 deg, three times the truer shaft's effect."""
    from ..dragstudy import MODELS

    names = list(study.results)
    at = {(r["subject"], r["model"]): r for r in study.rows}
    fig = Figure(figsize=(8.0, 6.0), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    x = np.arange(len(names))
    width = 0.8 / len(MODELS)
    for ax, key, label in ((axes[0], "head_speed_m_s", "head speed at impact (m/s)"),
                           (axes[1], "beta_impact_deg", "$\\beta$ at impact (deg)")):  # fmt: skip
        for k, (model, shade) in enumerate(zip(MODELS, _SHADES, strict=True)):
            values = [at[name, model][key] for name in names]
            bars = ax.bar(x + (k - 1) * width, values, width, color=shade, label=model)
            ax.bar_label(bars, fmt="%.2f", fontsize=7)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylim(bottom=min(r["head_speed_m_s"] for r in study.rows) * 0.9)
    axes[0].legend(fontsize=8)
    axes[1].axhline(0.0, color="0.5", lw=0.8)
    axes[1].set_xticks(x, names)
    fig.suptitle("paper model, truer shaft, truer shaft with air drag (beyond the paper)")
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
