"""Swing figures: the paper's Figs. 10 and 11 and a stroboscopic stick figure."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from ..paper import strobe_frames
from ..params import Subject
from ..simulate import SwingResult

__all__ = ["fig10_torques", "fig11_motions", "stroboscope"]

COLORS = {"R": "k", "H1": "tab:red", "H2": "tab:blue", "H3": "tab:green"}


def fig10_torques(subjects: Sequence[Subject], path: Path | str | None = None, t_end: float = 0.4) -> Figure:
    """Shoulder torque profiles (paper Fig. 10); written to ``path`` when given."""
    t = np.linspace(0.0, t_end, 801)
    fig = Figure(figsize=(6, 3.6), layout="constrained")
    ax = fig.subplots()
    for s in subjects:
        ax.plot(t, s.torque(t), color=COLORS.get(s.name), label=f"{s.name} ({s.arm.m1:g} kg arm)")
    ax.set(xlabel="time (s)", ylabel="shoulder torque $\\tau_1$ (N m)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.suptitle("Fig. 10: shoulder torques of the golfers")
    return _saved(fig, path)


def fig11_motions(results: Mapping[str, SwingResult], path: Path | str | None = None) -> Figure:
    """Arm angle, wrist cock, and their rates against time (paper Fig. 11).

    The paper calls its second panel the club angle; here, as in the README and SPEC, ``beta`` is
    the wrist cock (how far the grip lags the arm; the grip's absolute angle is ``theta - beta``).
    """
    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    panels = [
        ("theta", "(a) arm angle $\\theta$ (deg)"),
        ("beta", "(b) wrist cock $\\beta$ (deg)"),
        ("theta_dot", "(c) arm rate $\\dot\\theta$ (deg/s)"),
        ("beta_dot", "(d) wrist-cock rate $\\dot\\beta$ (deg/s)"),
    ]
    for ax, (state, label) in zip(axes.flat, panels, strict=True):
        for name, r in results.items():
            col = r.layout.state_names.index(state)  # each swing's own layout
            ax.plot(r.t, np.degrees(r.x[:, col]), color=COLORS.get(name), label=name)
            ax.plot(r.t[-1], np.degrees(r.x[-1, col]), "o", color=COLORS.get(name), ms=4)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(title="dots: impact")
    fig.suptitle("Fig. 11: swing motions of different-arm-mass golfers")
    return _saved(fig, path)


def stroboscope(
    subject: Subject,
    result: SwingResult,
    path: Path | str | None = None,
    every: float = 0.01,
    exaggeration: float = 5.0,
) -> Figure:
    """Arm, grip and shaft every ``every`` seconds, coloured by time, and the impact frame.

    The shaft's bending is drawn ``exaggeration`` times its size in every frame before impact;
    the impact frame (black) is the located impact state at true scale, so its head sits on the
    ball (:func:`~golfswing_ocp.paper.strobe_frames`).
    """
    frames = strobe_frames(subject, result, every=every, bending_scale=exaggeration)
    norm = Normalize(0.0, result.impact_time)
    cmap = mpl.colormaps["viridis"]
    fig = Figure(figsize=(7.4, 6.6), layout="constrained")
    ax = fig.subplots()
    n = frames.times.size
    for k in range(n - 1):
        color = cmap(norm(frames.times[k]))
        _draw_frame(ax, frames, k, color, alpha=0.8)
    _draw_frame(ax, frames, n - 1, "k", alpha=1.0, label="impact, true-scale bending", gid="impact_head")
    r = 1.08 * float(np.linalg.norm(frames.impact_point))
    ang = frames.ball_angle
    ax.plot([0, r * math.cos(ang)], [0, r * math.sin(ang)], ":", color="0.5", lw=0.8,
            label=f"ball line ({math.degrees(ang) % 360:g}°)")  # fmt: skip
    ax.plot(*frames.impact_point, "o", mfc="none", mec="tab:red", ms=11, mew=1.5, label="ball (impact point)")
    ax.plot(0, 0, "ks", ms=6, label="shoulder O")
    ax.set_aspect("equal")
    ax.set(xlabel="X (m), toward the target", ylabel="Y (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    ax.text(0.99, 0.01, f"shaft bending drawn ×{exaggeration:g}\n(impact frame: true scale)",
            transform=ax.transAxes, ha="right", va="bottom", fontsize=9,
            bbox={"boxstyle": "round", "fc": "w", "ec": "0.7"})  # fmt: skip
    fig.colorbar(
        ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="time from the start of the downswing (s)"
    )
    fig.suptitle(
        f"{subject.name}: arm and club every {1e3 * every:g} ms to impact at {result.impact_time:.3f} s "
        f"(bending ×{exaggeration:g})"
    )
    return _saved(fig, path)


def _draw_frame(
    ax, frames, k: int, color, alpha: float, label: str | None = None, gid: str | None = None
) -> None:
    W, G, S = frames.wrist[k], frames.grip_end[k], frames.shaft[k]
    ax.plot([0, W[0]], [0, W[1]], color=color, lw=2.5, alpha=alpha)
    ax.plot([W[0], G[0]], [W[1], G[1]], color=color, lw=4, alpha=alpha)
    ax.plot(S[:, 0], S[:, 1], color=color, lw=1.2, alpha=alpha, label=label)
    ax.plot(S[-1, 0], S[-1, 1], "o", color=color, ms=3, gid=gid)


def _saved(fig: Figure, path: Path | str | None) -> Figure:
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
