"""Figures a reader understands without the code (issue 10, section 6).

Each paper figure states its number in its title; the strobe picture draws the impact frame
where the located impact state puts the head (on the ball line); axes carry units; a failed
sweep cell says why; and ``golfswing_ocp.plots`` only draws: no pyplot, no backend switch.
"""

from __future__ import annotations

import ast
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from golfswing_ocp import paper
from golfswing_ocp import sweep as sw
from golfswing_ocp.logs import read_log
from golfswing_ocp.model import build_model
from golfswing_ocp.params import load_subject
from golfswing_ocp.plots import identify as identify_plots
from golfswing_ocp.plots import impedance as impedance_plots
from golfswing_ocp.plots import swing as swing_plots
from golfswing_ocp.plots.sweep import heatmap_figure
from golfswing_ocp.ringdown import identify_ringdown

REPO = Path(__file__).resolve().parents[1]
PLOTS = REPO / "golfswing_ocp" / "plots"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: How far the drawn impact head may lie from the simulation's impact point. The two come by
#: different routes through the model graph (the drawing's shaft stations, the head Function),
#: so they agree to rounding; 1 mm is what a reader could see on a 0.9 m swing.
HEAD_TOLERANCE_M = 1e-3


@pytest.fixture(scope="module")
def swings():
    return {n: (load_subject(n), r) for n, r in paper.simulate_cases(("R", "H1")).items()}


def titles(fig: Figure) -> str:
    """Every title of a figure: its suptitle and each axes' title."""
    parts = [fig._suptitle.get_text()] if fig._suptitle is not None else []
    return " | ".join(parts + [ax.get_title() for ax in fig.axes])


def fake_errors(t_end: float = 0.3) -> dict[str, np.ndarray]:
    t = np.linspace(0.0, t_end, 301)
    return {
        "t": t,
        **{k: 1e-3 * np.sin(7 * t + i) for i, k in enumerate(("theta", "beta", "theta_dot", "beta_dot"))},
    }


# --------------------------------------------------------------------------------------------
# Figure numbers
# --------------------------------------------------------------------------------------------
def test_paper_figures_state_their_number(swings, tmp_path):
    golfers = [load_subject(g) for g in paper.GOLFERS]
    fig10 = swing_plots.fig10_torques(golfers, tmp_path / "fig10.png")
    assert "Fig. 10" in titles(fig10)
    assert (tmp_path / "fig10.png").read_bytes()[:8] == PNG_MAGIC
    fig11 = swing_plots.fig11_motions({"H1": swings["H1"][1]})
    assert "Fig. 11" in titles(fig11)
    for golfer, number in paper.ERROR_FIGURES.items():
        runs = {"default": fake_errors(), "no noise": fake_errors(0.2)}
        fig = impedance_plots.error_figure(golfer, runs, number=number)
        assert isinstance(fig, Figure)
        assert f"Fig. {number}:" in titles(fig) and golfer in titles(fig)
    assert paper.ERROR_FIGURES == {"H1": 12, "H2": 13, "H3": 14}  # the paper's numbering
    run = swings["H1"][1]
    motion = impedance_plots.motion_figure("H1", {"golfer": run, "robot": run, "replay": run}, number=12)
    assert "Fig. 12" in titles(motion)  # the paper figure of the same golfer's errors


def test_error_figure_without_a_number_claims_none():
    fig = impedance_plots.error_figure("H1", {"default": fake_errors()})
    assert "Fig." not in titles(fig)


# --------------------------------------------------------------------------------------------
# The strobe picture
# --------------------------------------------------------------------------------------------
def test_strobe_impact_head_lies_on_the_ball(swings, tmp_path):
    for name, (subject, result) in swings.items():
        fig = swing_plots.stroboscope(subject, result, tmp_path / f"swing_{name}.png")
        assert (tmp_path / f"swing_{name}.png").read_bytes()[:8] == PNG_MAGIC
        ax = fig.axes[0]
        (head_line,) = [ln for ln in ax.get_lines() if ln.get_gid() == "impact_head"]
        drawn = np.array([head_line.get_xdata()[0], head_line.get_ydata()[0]])
        r_head, _, polar, _ = build_model().head(result.impact_state, result.p)
        impact = np.array(r_head).ravel()
        assert np.linalg.norm(drawn - impact) < HEAD_TOLERANCE_M, name
        # on the ball line: the angular miss times the radius is a distance on the picture
        miss = math.remainder(math.atan2(drawn[1], drawn[0]) - subject.swing.ball_angle, 2 * math.pi)
        assert abs(miss) * np.linalg.norm(drawn) < HEAD_TOLERANCE_M, name
        # the impact frame is the last head drawn (the ball's ring excepted): none past the ball
        heads = [ln for ln in ax.get_lines() if ln.get_marker() == "o" and ln.get_markerfacecolor() != "none"]
        assert heads[-1] is head_line and len(heads) == result.impact_time // 0.01 + 2


def test_strobe_scales_the_bending_it_states(swings):
    subject, result = swings["H1"]
    true, scaled = (paper.strobe_frames(subject, result, bending_scale=k) for k in (1.0, 5.0))
    k = true.times.size // 2  # mid-swing, before impact
    y_tip = float(build_model().head(np.array([np.interp(true.times[k], result.t, c) for c in result.x.T]),
                                     result.p)[3])  # fmt: skip
    assert abs(y_tip) > 1e-3  # the shaft is bent there, so the check can fail
    # the arm and grip do not depend on the bending; the head moves by (5 - 1) y_tip across the shaft
    np.testing.assert_allclose(scaled.grip_end[k], true.grip_end[k], atol=1e-12)
    assert np.linalg.norm(scaled.head[k] - true.head[k]) == pytest.approx(4 * abs(y_tip), rel=1e-9)
    np.testing.assert_allclose(scaled.head[-1], true.head[-1], atol=1e-12)  # impact: true scale in both
    for factor in (5.0, 3.0):
        fig = swing_plots.stroboscope(subject, result, exaggeration=factor)
        ax, cbar = fig.axes
        assert any(f"×{factor:g}" in t.get_text() for t in ax.texts)
        assert "time" in cbar.get_ylabel() and "(s)" in cbar.get_ylabel()
        lo, hi = cbar.get_ylim()
        assert lo == pytest.approx(0.0) and hi == pytest.approx(result.impact_time)


# --------------------------------------------------------------------------------------------
# Units on the ring-down figure
# --------------------------------------------------------------------------------------------
def test_ringdown_axes_carry_units():
    log = read_log(REPO / "data" / "ringdown_R_synthetic.csv")
    fit = identify_ringdown(log)
    fig = identify_plots.ringdown_figure(fit, unit=log.units[fit.column])
    for ax in fig.axes:
        assert ax.get_xlabel() in ("time (s)", "frequency (Hz)")
        assert ax.get_ylabel().endswith("(m/s^2)"), ax.get_ylabel()
    # a unit the log declares as a sentence is stated once, not squeezed into every axis
    fig = identify_plots.ringdown_figure(fit, unit="as recorded by the logger (probably g)")
    assert "probably g" in fig._supxlabel.get_text()
    assert all(ax.get_ylabel().endswith("(log's unit)") for ax in fig.axes)


# --------------------------------------------------------------------------------------------
# The sweep heat map
# --------------------------------------------------------------------------------------------
SWEEP = """
name = "figure_test"
description = "a 3 x 4 grid for the heat map"
subject = "H1"
arm_inertia_rule = "uniform_rod"

[job]
kind = "simulate"
t_max_s = 0.45

[outputs]
collect = ["head_speed_m_s"]

[axes.arm_mass_kg]
values = [3.0, 5.0, 7.0]

[axes.shaft_ei_n_m2]
values = [2.0, 4.0, 8.0, 16.0]
"""
NO_IMPACT = "NoImpactError: H1: the club head never reached the ball angle within t_max = 0.45 s"


def test_heatmap_failed_cells_say_why_and_best_marks_hide_nothing(tmp_path):
    (tmp_path / "sweep.toml").write_text(SWEEP, encoding="utf-8")
    sweep = sw.load_sweep(tmp_path / "sweep.toml")
    rows = []
    for c in sweep.cases():
        m, ei = c.get("arm_mass_kg"), c.get("shaft_ei_n_m2")
        v = 20.0 - (math.log(ei) - math.log(2.0 * m)) ** 2  # best EI 2 m: 8, 8 or 16, 16
        rows.append(
            {"case_id": c.case_id, **dict(c.params), "status": "ok", "head_speed_m_s": v, "error": ""}
        )
    failed_at = {(3.0, 2.0): NO_IMPACT, (7.0, 4.0): ""}
    for r in rows:
        if (r["arm_mass_kg"], r["shaft_ei_n_m2"]) in failed_at:
            r |= {
                "status": "failed",
                "head_speed_m_s": None,
                "error": failed_at[r["arm_mass_kg"], r["shaft_ei_n_m2"]],
            }
    fig = heatmap_figure(sweep, rows)
    masses, eis, v, _ = sw.head_speed_grid(sweep, rows)
    for ax in fig.axes[::2]:  # the two maps (the others are their colour bars)
        texts = {(round(t.get_position()[1]), round(t.get_position()[0])): t.get_text() for t in ax.texts}
        assert "1 of 1 failed" in texts[(0, 0)] and "NoImpact" in texts[(0, 0)]
        assert "1 of 1 failed" in texts[(2, 1)] and "no error text" in texts[(2, 1)]
        frames = [p for p in ax.patches if p.get_gid() == "best"]
        assert len(frames) == masses.size
        for p in frames:
            assert isinstance(p, Rectangle) and not p.get_fill()  # an outline: the value shows through
            i, j = round(p.get_y() + 0.5), round(p.get_x() + 0.5)
            assert j == int(np.nanargmax(v[i]))
            assert texts[(i, j)] not in ("", None) and "failed" not in texts[(i, j)]
    note = fig._supxlabel.get_text()
    assert "NoImpactError (1 case)" in note and "never reached the ball" in note


# --------------------------------------------------------------------------------------------
# plots/ only draws
# --------------------------------------------------------------------------------------------
def test_plots_use_no_pyplot_and_set_no_backend():
    # the whole package: the figures are drawn on Figure objects, the backend is the user's
    for path in sorted((REPO / "golfswing_ocp").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        imported += [
            f"{n.module}.{a.name}" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names
        ]
        assert not [m for m in imported if "pyplot" in m], path
        calls = [
            n.func for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
        ]
        assert not [f for f in calls if f.attr == "use" and ast.unparse(f.value) in ("matplotlib", "mpl")], (
            path
        )
    modules = ", ".join(
        f"golfswing_ocp.plots.{p.stem}" for p in sorted(PLOTS.glob("*.py")) if p.stem != "__init__"
    )
    code = (
        "import sys, matplotlib\n"
        f"import {modules}\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported (python-control imports it)'\n"
        "print(matplotlib.rcParams['backend'])\n"
    )
    env = os.environ | {"PYTHONPATH": str(REPO), "MPLBACKEND": "svg"}
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "svg"  # the user's backend is left alone
