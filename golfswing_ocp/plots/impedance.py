"""Impedance-control figures (paper Figs. 12-14) and the golfer-vs-robot table."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..impedance import emulation_report, load_impedance_config, with_options  # noqa: E402
from ..params import load_subject  # noqa: E402

__all__ = ["CASES", "error_figure", "format_table", "motion_figure", "write_reproduction"]

PANELS = (
    ("theta", "(a) arm angle error (deg)"),
    ("beta", "(b) club angle error (deg)"),
    ("theta_dot", "(c) arm rate error (deg/s)"),
    ("beta_dot", "(d) club rate error (deg/s)"),
)

#: The loop variants of the reproduction: (label, noise, options for with_options).
CASES = (
    ("default", True, {}),
    ("no noise", False, {}),
    ("no friction comp.", True, {"friction_compensation": False}),
    ("point-sampled forces", True, {"force_sampling": "point"}),
    ("newest sample in Eq. 35", True, {"force_sample": "newest"}),
)
FIGURE_CASES = ("default", "no noise", "no friction comp.")  # Figs. 12-14 style panels

TABLE_COLUMNS = (
    ("golfer", "golfer", "s"),
    ("case", "case", "s"),
    ("max_abs_error_theta_deg", "max|e_th| deg", ".3f"),
    ("rms_error_theta_deg", "rms e_th", ".3f"),
    ("max_abs_error_beta_deg", "max|e_be| deg", ".3f"),
    ("rms_error_beta_deg", "rms e_be", ".3f"),
    ("max_abs_error_theta_dot_deg_s", "max|e_thd| deg/s", ".2f"),
    ("max_abs_error_beta_dot_deg_s", "max|e_bed| deg/s", ".2f"),
    ("golfer_head_speed_m_s", "v_golfer m/s", ".3f"),
    ("robot_head_speed_m_s", "v_robot m/s", ".3f"),
    ("golfer_impact_time_s", "t_golfer s", ".4f"),
    ("robot_impact_time_s", "t_robot s", ".4f"),
    ("replay_max_abs_error_theta_deg", "replay max|e_th|", ".2f"),
    ("replay_max_abs_error_beta_deg", "replay max|e_be|", ".2f"),
)


def error_figure(golfer: str, runs: Mapping[str, Mapping[str, np.ndarray]], path: Path) -> Path:
    """Robot-minus-golfer errors of arm/club angle and rate against time, one curve per run."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for ax, (name, label) in zip(axes.flat, PANELS, strict=True):
        for run_label, err in runs.items():
            ax.plot(err["t"], np.degrees(err[name]), lw=1, label=run_label)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Robot R emulating {golfer}: errors robot - golfer (cf. paper Figs. 12-14)")
    return _save(fig, path)


def motion_figure(golfer: str, curves: Mapping, path: Path) -> Path:
    """Arm and club angle of the golfer, the emulating robot and the replay baseline."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    runs = (("golfer", curves["golfer"], "k-"), ("robot, impedance control", curves["robot"], "r--"),
            ("robot, golfer's torque replayed", curves["replay"], "b:"))  # fmt: skip
    for ax, (col, label) in zip(axes, ((0, "arm angle (deg)"), (1, "club angle (deg)")), strict=True):
        for name, run, style in runs:
            ax.plot(run.t, np.degrees(run.x[:, col]), style, lw=1.2, label=name)
        ax.set(xlabel="time (s)", ylabel=label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{golfer}: the golfer, the robot emulating it, and the replay baseline")
    return _save(fig, path)


def format_table(rows: list[dict]) -> str:
    """The rows as a fixed-width text table."""
    cells = [[format(row[key], fmt) for key, _, fmt in TABLE_COLUMNS] for row in rows]
    heads = [head for _, head, _ in TABLE_COLUMNS]
    widths = [max(len(c) for c in col) for col in zip(heads, *cells, strict=True)]
    return "\n".join(
        "  ".join(c.rjust(w) for c, w in zip(line, widths, strict=True)) for line in [heads, *cells]
    )


def write_reproduction(
    out_dir: Path, golfers: tuple[str, ...] = ("H1", "H2", "H3"), robot: str = "R"
) -> dict:
    """Run the emulations of :data:`CASES` for each golfer; write figures and the table.

    Writes ``impedance_errors_<golfer>.png`` (Figs. 12-14 style: default, no noise, no friction
    compensation), ``impedance_sampling_<golfer>.png`` (anti-aliased vs point-sampled forces),
    ``impedance_motion_<golfer>.png`` (golfer, robot, replay), ``impedance_table.txt`` and
    ``impedance_table.json`` into ``out_dir``.

    Returns
    -------
    dict with ``rows`` (one per golfer and case: the errors, head speeds, impact times and the
    replay baseline) and ``files`` (the paths written).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot_subject = load_subject(robot)
    base = load_impedance_config(f"impedance_{robot}")
    rows, files = [], []
    for name in golfers:
        golfer = load_subject(name)
        errors = {}
        for label, noise, options in CASES:
            summary, curves = emulation_report(
                golfer, robot_subject, with_options(base, **options), noise=noise
            )
            rows.append({"golfer": name, "case": label, **summary})
            errors[label] = curves["errors"]
            if label == "default":
                files.append(motion_figure(name, curves, out_dir / f"impedance_motion_{name}.png"))
        figure = {label: errors[label] for label in FIGURE_CASES}
        files.append(error_figure(name, figure, out_dir / f"impedance_errors_{name}.png"))
        # point sampling costs degrees where the rest costs tenths: a figure of its own
        sampling = {
            "anti-aliased forces (default)": errors["default"],
            "point-sampled forces": errors["point-sampled forces"],
        }
        files.append(error_figure(name, sampling, out_dir / f"impedance_sampling_{name}.png"))
    text = format_table(rows)
    files += [out_dir / "impedance_table.txt", out_dir / "impedance_table.json"]
    table = {"rows": rows, "files": [str(f) for f in files]}
    (out_dir / "impedance_table.txt").write_text(text + "\n")
    (out_dir / "impedance_table.json").write_text(json.dumps(table, indent=2))
    return table


def _save(fig: plt.Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
