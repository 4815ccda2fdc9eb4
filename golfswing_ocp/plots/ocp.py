"""Figures of verified optimal swings and of the club-flex sweep."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..ocp import OcpResult
from ..paper import head_speed_history

__all__ = ["plot_ei_sweep", "plot_solution"]


def _require_verified(result: OcpResult) -> None:
    if not result.success or result.resim is None:
        raise ValueError(
            f"{result.problem}: refusing to plot an unverified or failed solution ({result.status})"
        )


def plot_solution(result: OcpResult, path: str | Path | None = None, *, trapezoid=None) -> Figure:
    """Torque, joint angles and head speed of a verified solution (OCP nodes and re-simulation).

    ``trapezoid`` (a callable tau(t), e.g. ``subject.torque``) is drawn beside the optimal torque.
    """
    _require_verified(result)
    r = result.resim
    fig = Figure(figsize=(10, 7), layout="constrained")
    ax = fig.subplots(2, 2)
    ax[0, 0].plot(r.t, r.u[:, 0], label="optimal tau1 (re-simulated input)")
    ax[0, 0].plot(result.t, _nodes(result.tau1, result.t.size), ".", ms=3, label="OCP nodes")
    if trapezoid is not None:
        ax[0, 0].plot(r.t, trapezoid(r.t), "--", label="paper trapezoid")
    if result.tau2 is not None:
        ax[0, 0].plot(r.t, r.u[:, 1], label="optimal wrist torque")
    ax[0, 0].set(xlabel="t [s]", ylabel="torque [N m]", title=f"{result.problem}")
    ax[0, 0].legend(fontsize=8)
    lay = r.layout  # the OCP's nodes are states of the same model as its re-simulation
    for i, name in ((lay.theta, "theta"), (lay.beta, "beta")):
        ax[0, 1].plot(r.t, np.degrees(r.x[:, i]), label=f"{name} (hard-law re-sim)")
        ax[0, 1].plot(result.t, np.degrees(result.x[:, i]), ".", ms=3, label=f"{name} (OCP)")
    ax[0, 1].axvline(result.release_time, color="0.6", lw=0.8)
    ax[0, 1].set(xlabel="t [s]", ylabel="angle [deg]", title="arm and wrist")
    ax[0, 1].legend(fontsize=8)
    ax[1, 0].plot(r.t, head_speed_history(r), label="re-simulated")
    ax[1, 0].plot([result.impact_time], [result.head_speed], "o", label="OCP at impact")
    ax[1, 0].set(xlabel="t [s]", ylabel="head speed [m/s]",
                 title=f"impact {result.resim.head_speed:.3f} m/s (OCP {result.head_speed:.3f})")  # fmt: skip
    ax[1, 0].legend(fontsize=8)
    for i in lay.q:
        ax[1, 1].plot(r.t, 1e3 * r.x[:, i], label=lay.state_names[i])
    ax[1, 1].set(xlabel="t [s]", ylabel="modal amplitude [mm]", title=f"shaft, EI = {result.EI:.3g} N m^2")
    ax[1, 1].legend(fontsize=8)
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def _nodes(values: np.ndarray, n: int) -> np.ndarray:
    return np.append(values, values[-1]) if values.size < n else values


def plot_ei_sweep(
    sweeps: dict[str, Sequence[OcpResult]],
    optima: dict[str, OcpResult] | None = None,
    path: str | Path | None = None,
) -> Figure:
    """Re-simulated optimal head speed against shaft stiffness EI, one line per subject.

    ``optima`` marks each subject's co-optimised EI (torque and EI optimised together).
    """
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.subplots()
    for name, results in sweeps.items():
        for r in results:
            _require_verified(r)
        ei = [r.EI for r in results]
        line = ax.semilogx(ei, [r.resim_head_speed for r in results], "o-", ms=3, label=name)[0]
        if optima and name in optima:
            o = optima[name]
            _require_verified(o)
            ax.plot([o.EI], [o.resim_head_speed], "*", ms=14, color=line.get_color(),
                    label=f"{name} co-optimised: EI {o.EI:.3g}, {o.resim_head_speed:.2f} m/s")  # fmt: skip
    ax.set(xlabel="shaft stiffness EI [N m^2]", ylabel="max head speed at impact [m/s]",
           title="club flex vs maximum head speed (same torque bounds)")  # fmt: skip
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
