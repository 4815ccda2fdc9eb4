"""Club-flex co-design: head speed against shaft stiffness EI, swept and co-optimised per subject."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..params import load_subject
from .problem import OcpError, OcpProblem
from .result import OcpResult, WarmStart
from .solver import failure_message, solve

__all__ = ["FlexStudy", "codesign_ei", "ei_sweep", "flex_study"]


def ei_sweep(problem: OcpProblem, ei_values: np.ndarray) -> list[OcpResult]:
    """Solve ``problem`` with the shaft stiffness fixed at each ``EI`` (N m^2), warm-started in turn.

    Each solve is verified; the structure (intervals) is kept from the first solve so that the
    previous solution is a valid warm start.
    """
    out: list[OcpResult] = []
    warm = None
    for EI in np.asarray(ei_values, dtype=float):
        res = solve(problem.with_ei(float(EI)), warm_start=warm)
        out.append(res)
        warm = res.warm
    return out


def codesign_ei(problem: OcpProblem, ei_values: np.ndarray) -> tuple[OcpResult, list[OcpResult]]:
    """Club-flex co-design, robust to the local optima of the max-speed problem.

    Solves the sweep :func:`ei_sweep` at ``ei_values``, then the co-design problem (EI free
    within ``problem.ei_bounds``) twice: from the trapezoid guess and from the best point of the
    sweep. The better verified optimum is returned, so the answer is never worse than the sweep.
    Returns ``(co-optimised result, sweep results)``.
    """
    if problem.ei_bounds is None:
        raise InputError(f"{problem.name}: no [design] table, EI is not a design variable")
    sweep = ei_sweep(problem, ei_values)
    start = max(sweep, key=lambda r: r.head_speed)
    candidates = [
        solve(problem, raise_on_failure=False),
        solve(problem, warm_start=_with_free_ei(start.warm, start.EI), raise_on_failure=False),
    ]
    verified = [r for r in candidates if r.success]
    if not verified:
        raise OcpError(failure_message(candidates[-1]), candidates[-1])
    return max(verified, key=lambda r: r.head_speed), sweep


def _with_free_ei(warm: WarmStart, EI: float) -> WarmStart:
    """A fixed-EI solution as the start of the co-design problem (EI inserted, its multiplier 0)."""
    structure = dict(warm.structure, design_ei=True)
    return WarmStart(
        structure, np.insert(warm.w, 2, EI), np.insert(warm.lam_x, 2, 0.0), warm.lam_g, warm.source
    )


@dataclass
class FlexStudy:
    """Maximum head speed against shaft stiffness EI, per subject, under the same torque bounds.

    ``sweeps[name]``: verified results at the fixed EIs of the sweep; ``optima[name]``: the
    verified co-optimum (torque and EI together, :func:`codesign_ei`).
    """

    problem: str
    sweeps: dict[str, list[OcpResult]]
    optima: dict[str, OcpResult]

    def rows(self) -> list[dict]:
        """One row per solve: subject, kind (``sweep`` / ``co-optimised``), EI and head speeds."""
        out = []
        for name, sweep in self.sweeps.items():
            for kind, r in [("sweep", r) for r in sweep] + [("co-optimised", self.optima[name])]:
                out.append({"subject": name, "kind": kind, "EI_n_m2": r.EI, "head_speed_m_s": r.head_speed,
                            "resim_head_speed_m_s": r.resim_head_speed, "impact_time_s": r.impact_time,
                            "iterations": r.iterations, "solve_time_s": r.solve_time})  # fmt: skip
        return out

    def summary(self) -> dict:
        """The co-optimised answer per subject, and every row."""
        return {
            "problem": self.problem,
            "co_optimised": {
                name: {
                    "EI_n_m2": r.EI,
                    "head_speed_m_s": r.head_speed,
                    "resim_head_speed_m_s": r.resim_head_speed,
                }
                for name, r in self.optima.items()
            },
            "rows": self.rows(),
        }

    def save(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write ``<problem>_flex_study.csv`` (one row per solve) and ``.json`` (summary)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        csv_path, json_path = out / f"{self.problem}_flex_study.csv", out / f"{self.problem}_flex_study.json"
        rows = self.rows()
        with csv_path.open("w", newline="", encoding="utf-8") as fh:
            wr = csv.DictWriter(fh, fieldnames=list(rows[0]))
            wr.writeheader()
            wr.writerows(rows)
        json_path.write_text(json.dumps(self.summary(), indent=1), encoding="utf-8")
        return csv_path, json_path


def flex_study(
    problem: OcpProblem,
    subjects: tuple[str, ...] | None = None,
    ei_values: np.ndarray | None = None,
) -> FlexStudy:
    """Which flex gives the highest head speed? Sweep EI and co-optimise, for each subject.

    Parameters
    ----------
    problem : a co-design problem (a ``[design]`` table); its torque bounds hold for every subject.
    subjects : robot or golfer names or files (default ``design.compare_subjects``).
    ei_values : the sweep grid in N m^2 (default ``design.sweep_ei_n_m2``).
    """
    if problem.ei_bounds is None:
        raise InputError(f"{problem.name}: no [design] table, EI is not a design variable")
    names = problem.compare_subjects if subjects is None else subjects
    grid = np.asarray(problem.sweep_ei if ei_values is None else ei_values, dtype=float)
    sweeps, optima = {}, {}
    for name in names:
        best, sweeps[name] = codesign_ei(problem.with_subject(load_subject(name)), grid)
        optima[name] = best
    return FlexStudy(problem.name, sweeps, optima)
