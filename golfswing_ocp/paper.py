"""The paper's cases (R, H1-H3) and the quantities its Sec. 4 talks about."""

from __future__ import annotations

import math

import numpy as np

from .params import load_subject
from .simulate import SwingResult, simulate

__all__ = ["GOLFERS", "SUBJECTS", "fig11_observation", "format_table", "simulate_cases", "summary_table"]

GOLFERS = ("H1", "H2", "H3")
SUBJECTS = ("R", *GOLFERS)


def simulate_cases(names: tuple[str, ...] = SUBJECTS, backend: str = "vm") -> dict[str, SwingResult]:
    """Simulate the named shipped subjects with their own torque profiles."""
    return {n: simulate(load_subject(n), backend=backend) for n in names}


def fig11_observation(results: dict[str, SwingResult], dt: float = 1e-3) -> dict:
    """Differences of club and arm motions between the golfers, on their common time span.

    Returns max and RMS differences (deg) of beta (club) and theta (arm) for each pair, and
    whether the paper's Fig. 11 remark holds: H1 and H2 club motions almost the same (max beta
    difference below a third of H1-H3's) while H3's differs.
    """
    t = np.arange(0.0, min(results[g].impact_time for g in GOLFERS), dt)
    beta = {g: np.degrees(np.interp(t, results[g].t, results[g].beta)) for g in GOLFERS}
    theta = {g: np.degrees(np.interp(t, results[g].t, results[g].theta)) for g in GOLFERS}
    pairs = {}
    for a, b in (("H1", "H2"), ("H1", "H3"), ("H2", "H3")):
        db, dth = beta[a] - beta[b], theta[a] - theta[b]
        pairs[f"{a}-{b}"] = {
            "club_max_deg": float(np.abs(db).max()),
            "club_rms_deg": float(np.sqrt(np.mean(db**2))),
            "arm_max_deg": float(np.abs(dth).max()),
        }
    holds = pairs["H1-H2"]["club_max_deg"] < pairs["H1-H3"]["club_max_deg"] / 3
    return {"window_s": [0.0, float(t[-1])], "pairs": pairs, "holds": bool(holds)}


def summary_table(results: dict[str, SwingResult]) -> list[dict]:
    """One row per subject: impact time, head speed, angles at impact, release, frequencies."""
    return [r.summary() for r in results.values()]


def format_table(rows: list[dict]) -> str:
    """The summary table as aligned text."""
    head = (
        f"{'subject':8}{'impact s':>10}{'head m/s':>10}{'theta deg':>11}{'beta deg':>10}"
        f"{'release s':>11}{'tip defl mm':>13}{'w1 rad/s':>10}{'w2 rad/s':>10}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        rel = r["release_time_s"]
        lines.append(
            f"{r['subject']:8}{r['impact_time_s']:10.5f}{r['head_speed_m_s']:10.3f}"
            f"{r['theta_impact_deg']:11.2f}{r['beta_impact_deg']:10.2f}"
            f"{(rel if rel is not None else math.nan):11.4f}{1e3 * r['peak_tip_deflection_m']:13.1f}"
            f"{r['omega_rad_s'][0]:10.2f}{r['omega_rad_s'][1]:10.1f}"
        )
    return "\n".join(lines)
