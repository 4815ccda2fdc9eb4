"""Summaries of the rows: the population's head-speed spread, the best club of each golfer
class, and the (arm mass x shaft EI) grids behind the pictures of :mod:`golfswing_ocp.plots.sweep`."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from ..errors import InputError
from .spec import Sweep


def summarize(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Head-speed spread over the population and the best club per golfer class.

    A golfer class is one value of each *gridded* golfer axis; the random golfer axes are the
    population inside a class (the same draws for every club). A club is one combination of
    club-axis values. Clubs are compared on the same golfers: the class's draws for which every
    club with any success succeeded (``paired``); if there are none, each club's mean runs over
    its own successful cases (``paired`` False). Clubs without any success in the class are
    counted in ``clubs_never_ok``.
    """
    ok = [r for r in rows if r["status"] == "ok"]
    out: dict[str, Any] = {"cases": len(rows), "ok": len(ok), "failed": len(rows) - len(ok)}
    if not ok:
        return out | {"head_speed_m_s": None, "classes": []}
    v = np.array([r["head_speed_m_s"] for r in ok])
    q = np.percentile(v, [0, 10, 50, 90, 100])
    out["head_speed_m_s"] = {"min": q[0], "p10": q[1], "median": q[2], "p90": q[3], "max": q[4],
                             "mean": float(v.mean()), "std": float(v.std())}  # fmt: skip
    golfer = [a.name for a in sweep.axes if a.role == "golfer" and a.values is not None]
    club = [a.name for a in sweep.axes if a.role == "club"]
    all_clubs = set(_group(rows, club))
    classes = []
    for g_key, members in _group(ok, golfer).items():
        by_club = {c: {r["case_id"] % sweep.n_draws: r["head_speed_m_s"] for r in rs}
                   for c, rs in _group(members, club).items()}  # fmt: skip
        common = set.intersection(*(set(d) for d in by_club.values()))
        means = {c: float(np.mean([d[k] for k in (common or d)])) for c, d in by_club.items()}
        best, worst = max(means, key=means.get), min(means, key=means.get)
        classes.append({
            "golfer": dict(zip(golfer, g_key, strict=True)), "cases": len(members),
            "paired": bool(common), "golfers_compared": len(common),
            "clubs_never_ok": len(all_clubs - set(by_club)),
            "best_club": dict(zip(club, best, strict=True)), "best_head_speed_m_s": means[best],
            "worst_club": dict(zip(club, worst, strict=True)), "worst_head_speed_m_s": means[worst],
            "gain_percent": 100.0 * (means[best] / means[worst] - 1.0),
        })  # fmt: skip
    return out | {"classes": classes}


def _group(rows: Iterable[dict[str, Any]], keys: Sequence[str]) -> dict[tuple, list[dict[str, Any]]]:
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    return dict(sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0])))


def summary_table(summary: dict[str, Any]) -> str:
    """The summary as plain text: population spread, then one line per golfer class."""
    lines = [f"cases {summary['cases']}: {summary['ok']} ok, {summary['failed']} failed"]
    hs = summary.get("head_speed_m_s")
    if hs:
        lines.append(
            "head speed over the population (m/s): "
            + ", ".join(f"{k} {hs[k]:.3f}" for k in ("min", "p10", "median", "p90", "max", "mean", "std"))
        )
    if summary.get("classes"):
        lines.append("best club per golfer class (mean head speed over the class):")
        for c in summary["classes"]:
            who = ", ".join(f"{k}={_short(v)}" for k, v in c["golfer"].items()) or "everyone"
            best = ", ".join(f"{k}={_short(v)}" for k, v in c["best_club"].items()) or "the base club"
            basis = (f"same {_count(c['golfers_compared'], 'golfer')} for every club" if c["paired"]
                     else "unpaired: no golfer valid with every club")  # fmt: skip
            never = f"; {_count(c['clubs_never_ok'], 'club')} never valid" if c["clubs_never_ok"] else ""
            lines.append(f"  {who}: {best} -> {c['best_head_speed_m_s']:.3f} m/s "
                         f"(+{c['gain_percent']:.2f} % over the worst; {basis}{never})")  # fmt: skip
    return "\n".join(lines)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _short(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


# ============================================================================================
# Head speed over (arm mass x shaft EI): the data behind the pictures
# ============================================================================================
def head_speed_grid(
    sweep: Sweep, rows: Sequence[dict[str, Any]]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean head speed on the (arm mass x shaft EI) grid, over all other axes.

    Returns (arm masses, EIs, means[mass, EI], failed[mass, EI]). A cell's mean is taken only
    when every one of its cases succeeded, so that all cells average over the same golfers and
    heads; a cell with a failed case (no impact, outside the shaft model's validity) is NaN and
    counts its failures in ``failed``. Needs both axes as grids (``values`` or ``linspace``).
    """
    axes = {a.name: a for a in sweep.axes}
    for name in ("arm_mass_kg", "shaft_ei_n_m2"):
        if name not in axes or axes[name].values is None:
            raise InputError(f"sweep '{sweep.name}': the (arm mass x EI) grid needs a grid axis {name}")
    masses, eis = np.array(axes["arm_mass_kg"].values), np.array(axes["shaft_ei_n_m2"].values)
    total, count, failed = (np.zeros((masses.size, eis.size)) for _ in range(3))
    im, ie = {m: i for i, m in enumerate(masses)}, {e: i for i, e in enumerate(eis)}
    for r in rows:
        cell = im[r["arm_mass_kg"]], ie[r["shaft_ei_n_m2"]]
        if r["status"] == "ok":
            total[cell] += r["head_speed_m_s"]
            count[cell] += 1
        else:
            failed[cell] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return masses, eis, np.where((count > 0) & (failed == 0), total / count, np.nan), failed


def optimal_ei(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Which flex for which golfer: per arm mass, the EI of the highest mean head speed.

    ``ei_grid_n_m2`` is the best grid value; ``ei_refined_n_m2`` the vertex of the parabola in
    log EI through it and its two neighbours (None at the grid's edge: the optimum may lie
    beyond the swept range).
    """
    masses, eis, v, _ = head_speed_grid(sweep, rows)
    out = []
    for i, m in enumerate(masses):
        if np.all(np.isnan(v[i])):
            out.append({"arm_mass_kg": float(m), "ei_grid_n_m2": None, "ei_refined_n_m2": None,
                        "head_speed_m_s": None})  # fmt: skip
            continue
        j = int(np.nanargmax(v[i]))
        refined = None
        if 0 < j < eis.size - 1 and np.all(np.isfinite(v[i, j - 1 : j + 2])):
            x, y = np.log(eis[j - 1 : j + 2]), v[i, j - 1 : j + 2]
            a, b, _ = np.polyfit(x, y, 2)
            refined = float(np.exp(-b / (2 * a))) if a < 0 else None
        out.append({"arm_mass_kg": float(m), "ei_grid_n_m2": float(eis[j]), "ei_refined_n_m2": refined,
                    "head_speed_m_s": float(v[i, j])})  # fmt: skip
    return out
