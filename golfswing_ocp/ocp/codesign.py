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
from .result import OcpResult, WarmStart, result_paths
from .solver import failure_message, solve

__all__ = ["CODESIGN_PERTURBED_STARTS", "FlexStudy", "codesign_ei", "ei_sweep", "flex_study"]

#: Extra perturbed starts of each co-design solve. Its optimum depends on the path: rounding-level
#: differences (compiled vs uncompiled pieces, identical to 1e-16) moved H1's answer between
#: 23.567 and 23.592 m/s; from perturbed starts 1-4 it reached 23.592-23.594 (issue 14).
CODESIGN_PERTURBED_STARTS = 4


def ei_sweep(problem: OcpProblem, ei_values: np.ndarray) -> list[OcpResult]:
    """Solve ``problem`` with the shaft stiffness fixed at each ``EI`` (N m^2), the faster of two starts.

    Each point is solved warm-started from the previous point's solution (the structure is kept
    from the first solve, so the warm start stays valid) and from its own trapezoid guess; the
    faster verified optimum is kept. Either start alone can stop at a slower local optimum: on
    H1's flex problem the warm-started chain alone reached 23.225 m/s at EI = 4.725, the cold
    start 23.243 (issue 14).
    """
    out: list[OcpResult] = []
    warm = None
    for EI in np.asarray(ei_values, dtype=float):
        fixed = problem.with_ei(float(EI))
        chained = solve(fixed, warm_start=warm)
        candidates = [chained] if warm is None else [chained, solve(fixed, raise_on_failure=False)]
        out.append(max((r for r in candidates if r.success), key=lambda r: r.head_speed))
        warm = chained.warm
    return out


def codesign_ei(problem: OcpProblem, ei_values: np.ndarray) -> tuple[OcpResult, list[OcpResult]]:
    """Club-flex co-design, robust to the local optima of the max-speed problem.

    Solves the sweep :func:`ei_sweep` at ``ei_values``, then the co-design problem (EI free
    within ``problem.ei_bounds``) from the trapezoid guess, from the best point of the sweep and
    from :data:`CODESIGN_PERTURBED_STARTS` perturbed guesses (``solve(..., start=k)``). The best
    verified optimum is returned, so the answer is never worse than the sweep.
    Returns ``(co-optimised result, sweep results)``.
    """
    if problem.ei_bounds is None:
        raise InputError(f"{problem.name}: no [design] table, EI is not a design variable")
    sweep = ei_sweep(problem, ei_values)
    start = max(sweep, key=lambda r: r.head_speed)
    candidates = [
        solve(problem, raise_on_failure=False),
        solve(problem, warm_start=_with_free_ei(start.warm, start.EI), raise_on_failure=False),
    ] + [solve(problem, raise_on_failure=False, start=k) for k in range(1, CODESIGN_PERTURBED_STARTS + 1)]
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
        csv_path, json_path = result_paths(out, f"{self.problem}_flex_study")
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
    # every subject is loaded and checked (a stiffened club is refused) before any solve
    posed = {name: problem.with_subject(load_subject(name)) for name in names}
    sweeps, optima = {}, {}
    for name, subject_problem in posed.items():
        best, sweeps[name] = codesign_ei(subject_problem, grid)
        optima[name] = best
    return FlexStudy(problem.name, sweeps, optima)
