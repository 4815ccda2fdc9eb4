"""Swing figures: the paper's Figs. 10 and 11 and a stroboscopic stick figure."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..model import model_for, shaft_stations  # noqa: E402
from ..params import Subject  # noqa: E402
from ..simulate import SwingResult  # noqa: E402

__all__ = ["fig10_torques", "fig11_motions", "stroboscope"]

COLORS = {"R": "k", "H1": "tab:red", "H2": "tab:blue", "H3": "tab:green"}


def fig10_torques(subjects: Sequence[Subject], path: Path, t_end: float = 0.4) -> Path:
    """Shoulder torque profiles (paper Fig. 10)."""
    t = np.linspace(0.0, t_end, 801)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for s in subjects:
        ax.plot(t, s.torque(t), color=COLORS.get(s.name), label=f"{s.name} ({s.arm.m1:g} kg arm)")
    ax.set(xlabel="time (s)", ylabel="shoulder torque $\\tau_1$ (N m)", title="Fig. 10: shoulder torques")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def fig11_motions(results: Mapping[str, SwingResult], path: Path) -> Path:
    """Arm angle, club angle, arm rate and club rate against time (paper Fig. 11)."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    panels = [
        (0, "(a) arm angle $\\theta$ (deg)"),
        (1, "(b) club angle $\\beta$ (deg)"),
        (4, "(c) arm rate $\\dot\\theta$ (deg/s)"),
        (5, "(d) club rate $\\dot\\beta$ (deg/s)"),
    ]
    for ax, (col, label) in zip(axes.flat, panels, strict=True):
        for name, r in results.items():
            ax.plot(r.t, np.degrees(r.x[:, col]), color=COLORS.get(name), label=name)
            ax.plot(r.t[-1], np.degrees(r.x[-1, col]), "o", color=COLORS.get(name), ms=4)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(title="dots: impact")
    fig.suptitle("Fig. 11: swing motions of different-arm-mass golfers")
    return _save(fig, path)


def stroboscope(
    subject: Subject, result: SwingResult, path: Path, every: float = 0.01, exaggeration: float = 5.0
) -> Path:
    """Arm, grip and bent shaft drawn every ``every`` seconds, bending scaled by ``exaggeration``."""
    model = model_for(subject)
    xs = np.linspace(0.0, subject.club.a3, 25)
    stations = shaft_stations(subject.club, xs)
    points = model.points.map(xs.size)
    times = np.append(np.arange(0.0, result.impact_time, every), result.impact_time)
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    cmap = plt.get_cmap("viridis")
    for i, t in enumerate(times):
        x = np.array([np.interp(t, result.t, result.x[:, j]) for j in range(result.x.shape[1])])
        x[2 : 2 + model.n_modes] *= exaggeration
        W, G, S = (np.array(v) for v in points(x, result.p, stations))
        color = cmap(i / max(len(times) - 1, 1))
        ax.plot([0, W[0, 0]], [0, W[1, 0]], color=color, lw=2.5, alpha=0.8)
        ax.plot([W[0, 0], G[0, 0]], [W[1, 0], G[1, 0]], color=color, lw=4, alpha=0.8)
        ax.plot(S[0], S[1], color=color, lw=1.2)
        ax.plot(S[0, -1], S[1, -1], "o", color=color, ms=3)
    r_ball = subject.club.a3 + subject.club.a2 + subject.arm.a1
    ang = subject.swing.ball_angle
    ax.plot(0.98 * r_ball * np.cos(ang), 0.98 * r_ball * np.sin(ang), "o", mfc="w", mec="k", ms=8)
    ax.plot(0, 0, "ks", ms=6)
    ax.set_aspect("equal")
    ax.set(
        xlabel="X (m), toward the target",
        ylabel="Y (m)",
        title=f"{subject.name}: every {1e3 * every:g} ms to impact at {result.impact_time:.3f} s\n"
        f"shaft bending exaggerated x{exaggeration:g}",
    )
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
