"""Beyond the paper (issue 21): the paper's model, the truer shaft, and the truer shaft with drag.

The paper says its simulation neglected the air's drag on the club and blames its experiment's
club-angle errors on it. :func:`drag_study` swings each shipped subject three times: with the
paper's linear shaft (its club file as shipped), with the truer shaft (the same club,
``geometric_stiffening = true``) and with the truer shaft and the drag of
``problems/club_robot_aero.toml`` (the robot's flat bar, face-on, C_d 1.5, and the head as a
sphere; :mod:`golfswing_ocp.aero`). The golfers H1-H3 hold the robot's club (SPEC 4), so one
``[shaft.aero]`` serves all four. ``golfswing reproduce`` writes the table as
``shaft_drag.txt`` and ``.json`` and the figure as ``shaft_drag.png``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from .errors import InputError
from .params import Aero, Subject, load_club, load_subject, problems_dir
from .simulate import SwingResult, simulate

__all__ = ["DRAG_TABLE_COLUMNS", "MODELS", "DragStudy", "drag_study", "format_drag_table", "with_drag"]

#: The three models of the study, in the table's order.
MODELS = ("paper", "truer shaft", "truer shaft + drag")
#: Columns of the table: (row key, heading, format).
DRAG_TABLE_COLUMNS = (
    ("subject", "subject", "s"),
    ("model", "model", "s"),
    ("head_speed_m_s", "head m/s", ".3f"),
    ("impact_time_s", "impact s", ".4f"),
    ("beta_impact_deg", "beta@impact deg", ".2f"),
    ("tip_deflection_impact_mm", "tip@impact mm", ".1f"),
)
#: The club whose ``[shaft.aero]`` and ``[head.aero]`` the study takes (its sources are there).
AERO_CLUB = "club_robot_aero.toml"


def with_drag(subject: Subject, aero: Aero) -> Subject:
    """The subject on the truer shaft (``geometric_stiffening = true``) with the drag ``aero``."""
    return replace(subject, club=replace(subject.club, geometric_stiffening=True, aero=aero))


@dataclass(frozen=True)
class DragStudy:
    """``rows``: per subject one row per model of :data:`MODELS`, keyed as
    :data:`DRAG_TABLE_COLUMNS`; ``results[name][model]``: the swings."""

    rows: list[dict]
    results: dict[str, dict[str, SwingResult]]


def _row(name: str, model: str, r: SwingResult) -> dict:
    s = r.summary()
    return {
        "subject": name,
        "model": model,
        "head_speed_m_s": s["head_speed_m_s"],
        "impact_time_s": s["impact_time_s"],
        "beta_impact_deg": s["beta_impact_deg"],
        "tip_deflection_impact_mm": 1e3 * s["tip_deflection_impact_m"],
        "aero": s["aero"],
    }


def drag_study(
    names: Sequence[str] = ("R", "H1", "H2", "H3"),
    aero_club: str | Path | None = None,
    paper_results: dict[str, SwingResult] | None = None,
) -> DragStudy:
    """Swing the named subjects on the three models of :data:`MODELS`.

    ``aero_club`` is the club file whose drag is added (default :data:`AERO_CLUB`);
    ``paper_results`` (e.g. :func:`golfswing_ocp.paper.simulate_cases`'s) are reused where given.
    A subject whose club is already stiffened or has drag is refused, since its "paper" swing
    would not be the paper's.
    """
    aero = load_club(problems_dir() / AERO_CLUB if aero_club is None else Path(aero_club)).aero
    if aero is None:
        raise InputError(f"{aero_club}: the club has no [shaft.aero], so no drag to add")
    subjects = {name: load_subject(name) for name in names}  # every one checked before any swing
    for name, subject in subjects.items():
        if subject.club.geometric_stiffening or subject.club.aero is not None:
            raise InputError(f"{name}: its club is not the paper's (stiffened or with drag); the study "
                             "needs the paper's")
    rows: list[dict] = []
    results: dict[str, dict[str, SwingResult]] = {}
    for name, subject in subjects.items():
        runs = {
            MODELS[0]: (paper_results or {}).get(name) or simulate(subject),
            MODELS[1]: simulate(replace(subject, club=replace(subject.club, geometric_stiffening=True))),
            MODELS[2]: simulate(with_drag(subject, aero)),
        }
        rows += [_row(name, model, r) for model, r in runs.items()]
        results[name] = runs
    return DragStudy(rows=rows, results=results)


def format_drag_table(rows: list[dict]) -> str:
    """The study's rows as a fixed-width text table."""
    cells = [[format(row[key], fmt) for key, _, fmt in DRAG_TABLE_COLUMNS] for row in rows]
    heads = [head for _, head, _ in DRAG_TABLE_COLUMNS]
    widths = [max(len(c) for c in col) for col in zip(heads, *cells, strict=True)]
    lines = [heads, *cells]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(line, widths, strict=True)) for line in lines)
