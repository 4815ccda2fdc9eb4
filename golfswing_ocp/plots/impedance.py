"""Impedance-control figures: the robot's errors (paper Figs. 12-14) and its motion.

The runs they draw come from :func:`golfswing_ocp.paper.emulate_cases` or
:func:`golfswing_ocp.impedance.emulation_report`; nothing is simulated here.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..model import state_names

__all__ = ["error_figure", "motion_figure"]

PANELS = (
    ("theta", "(a) arm angle error (deg)"),
    ("beta", "(b) wrist cock $\\beta$ error (deg)"),
    ("theta_dot", "(c) arm rate error (deg/s)"),
    ("beta_dot", "(d) wrist-cock rate error (deg/s)"),
)


def error_figure(
    golfer: str,
    runs: Mapping[str, Mapping[str, np.ndarray]],
    path: Path | str | None = None,
    *,
    robot: str = "R",
    number: int | None = None,
    subject: str = "errors robot - golfer",
) -> Figure:
    """Robot-minus-golfer errors of arm angle, wrist cock and their rates, one curve per run.

    ``runs`` maps a label to :func:`~golfswing_ocp.impedance.compare_swings` errors. ``number``
    is the paper's figure this one reproduces (12-14), stated in the title; ``subject`` is the
    rest of the title.
    """
    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    for ax, (name, label) in zip(axes.flat, PANELS, strict=True):
        for run_label, err in runs.items():
            ax.plot(err["t"], np.degrees(err[name]), lw=1, label=run_label)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{_prefix(number)}robot {robot} emulating {golfer}: {subject}")
    return _saved(fig, path)


def motion_figure(
    golfer: str,
    curves: Mapping,
    path: Path | str | None = None,
    *,
    robot: str = "R",
    number: int | None = None,
) -> Figure:
    """Arm angle and wrist cock of the golfer, the emulating robot and the replay baseline.

    ``curves`` is :func:`~golfswing_ocp.impedance.emulation_report`'s second result. Not a
    figure of the paper; ``number`` names the paper figure of the same golfer's errors.
    """
    fig = Figure(figsize=(10, 3.8), layout="constrained")
    axes = fig.subplots(1, 2, sharex=True)
    runs = (("golfer", curves["golfer"], "k-"), (f"robot {robot}, impedance control", curves["robot"], "r--"),
            (f"robot {robot}, golfer's torque replayed", curves["replay"], "b:"))  # fmt: skip
    panels = (("theta", "arm angle (deg)"), ("beta", "wrist cock $\\beta$ (deg)"))
    for ax, (state, label) in zip(axes, panels, strict=True):
        for name, run, style in runs:
            col = state_names(run.x.shape[1] // 2 - 2).index(state)  # nx = 2 (2 + n_modes)
            ax.plot(run.t, np.degrees(run.x[:, col]), style, lw=1.2, label=name)
        ax.set(xlabel="time (s)", ylabel=label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    errors = f" (its errors: Fig. {number})" if number is not None else ""
    fig.suptitle(f"{golfer}: the golfer, robot {robot} emulating it, and the replay baseline{errors}")
    return _saved(fig, path)


def _prefix(number: int | None) -> str:
    return f"Fig. {number}: " if number is not None else ""


def _saved(fig: Figure, path: Path | str | None) -> Figure:
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
