"""Optimal torque on the paper's shaft against the truer (stiffened) one (issue 19).

For each pair of problem files, the same bounds on the paper's linear shaft and on the stiffened
shaft: both optima (head speed, release), the largest difference of their shoulder torques, and
the paper optimum's torque replayed on the stiffened subject by the hard-law simulator, which
says whether the paper model's optimal torque is still optimal on the truer shaft (the speed it
loses against the stiffened optimum).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import problems_dir
from .problem import OcpProblem, load_problem
from .result import OcpResult
from .solver import replay, solve

__all__ = ["PAIRS", "ShaftComparison", "compare_shafts", "format_comparison"]

#: (subject, paper-shaft problem, stiffened problem), all shipped in problems/ocp/
PAIRS = (("R", "R_max_head_speed", "R_stiffened_max_head_speed"),
         ("H1", "H1_max_head_speed", "H1_stiffened_max_head_speed"))  # fmt: skip
#: Points on which the two torque histories are compared (over the shorter swing)
_TORQUE_POINTS = 400


@dataclass
class ShaftComparison:
    """Both optima of one subject and the paper optimum replayed on the stiffened shaft."""

    subject: str
    paper: OcpResult
    stiffened: OcpResult
    replayed_head_speed: float
    max_torque_difference: float

    def row(self) -> dict:
        p, s = self.paper, self.stiffened
        return {
            "subject": self.subject,
            "paper_head_speed_m_s": p.head_speed, "paper_resim_m_s": p.resim.head_speed,
            "paper_release_s": p.release_time,
            "stiffened_head_speed_m_s": s.head_speed, "stiffened_resim_m_s": s.resim.head_speed,
            "stiffened_release_s": s.release_time,
            "paper_torque_on_stiffened_m_s": self.replayed_head_speed,
            "speed_lost": 1 - self.replayed_head_speed / s.resim.head_speed,
            "max_torque_difference_n_m": self.max_torque_difference,
        }  # fmt: skip


def _grid(problem: OcpProblem, grid: tuple[int, int] | None) -> OcpProblem:
    return problem if grid is None else problem.with_grid(*grid)


def compare_shafts(pairs=PAIRS, grid: tuple[int, int] | None = None) -> list[ShaftComparison]:
    """Solve each pair (:data:`PAIRS`; ``grid = (intervals, substeps)`` overrides the files')
    and replay the paper optimum on the stiffened subject."""
    out = []
    for name, paper_file, stiff_file in pairs:
        paper_problem = _grid(load_problem(problems_dir() / "ocp" / f"{paper_file}.toml"), grid)
        stiff_problem = _grid(load_problem(problems_dir() / "ocp" / f"{stiff_file}.toml"), grid)
        paper, stiff = solve(paper_problem), solve(stiff_problem)
        swing = replay(paper_problem, paper, stiff_problem.subject)
        t = np.linspace(0.0, min(paper.impact_time, stiff.impact_time), _TORQUE_POINTS)
        diff = float(np.max(np.abs(paper.torque_function(1)(t) - stiff.torque_function(1)(t))))
        out.append(ShaftComparison(name, paper, stiff, swing.head_speed, diff))
    return out


def format_comparison(rows: list[dict]) -> str:
    """The table of :meth:`ShaftComparison.row` values, one line per subject."""
    head = (f"{'subject':8s} {'paper OCP/resim m/s':>20s} {'release s':>9s} {'stiffened OCP/resim m/s':>24s} "
            f"{'release s':>9s} {'paper torque on stiffened':>26s} {'max |dtau1| N m':>16s}")  # fmt: skip
    lines = [head]
    for r in rows:
        lines.append(
            f"{r['subject']:8s} {r['paper_head_speed_m_s']:>10.3f}/{r['paper_resim_m_s']:<9.3f} "
            f"{r['paper_release_s']:>9.4f} {r['stiffened_head_speed_m_s']:>12.3f}/"
            f"{r['stiffened_resim_m_s']:<11.3f} "
            f"{r['stiffened_release_s']:>9.4f} {r['paper_torque_on_stiffened_m_s']:>11.3f} m/s "
            f"({-100 * r['speed_lost']:+.2f} %)  {r['max_torque_difference_n_m']:>16.2f}"
        )
    return "\n".join(lines)
