"""``golfswing optimize PROBLEM.toml``: solve, verify and save an optimal-torque problem."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from ..stepsize import AccuracyWarning
from ._common import add_plot, output_dir, output_file, plot_file, wrote

if TYPE_CHECKING:
    from ..ocp import OcpProblem

__all__ = ["register"]

#: Where results go without --out: under the git-ignored out/, like the other commands.
DEFAULT_OUT = Path("out") / "ocp"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "optimize",
        help="optimal shoulder torque by multiple shooting (IPOPT), verified by re-simulation",
        description="Solve an OCP problem file (problems/ocp/*.toml), re-simulate the optimal torque "
        "with the hard-law simulator and save the result (CSV of node trajectories + JSON summary "
        "with the warm start) into --out. A failed or unverified solve exits with code 2.",
    )
    p.add_argument("problem", help="OCP problem file, e.g. problems/ocp/R_max_head_speed.toml")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_plot(p, "a figure of the verified solution")
    p.add_argument("--warm-start", metavar="FILE", help="a result JSON saved by an earlier run")
    p.add_argument(
        "--out", metavar="DIR", type=Path, default=DEFAULT_OUT,
        help=f"directory for <name>.csv and <name>.json (default {DEFAULT_OUT}; created if missing)",
    )  # fmt: skip
    p.add_argument(
        "--starts", metavar="N", type=_positive, default=1,
        help="multi-start check: solve from the trapezoid guess and N-1 perturbed guesses, keep the "
        "best verified optimum and list every start (default 1)",
    )  # fmt: skip
    p.add_argument(
        "--max-starts", metavar="N", type=_positive, default=None,
        help="raise the bound on --starts (default golfswing_ocp.ocp.solver.MAX_STARTS; each start is "
        "a cold solve and its re-simulation, seconds each)",
    )  # fmt: skip
    p.add_argument(
        "--flex-study",
        action="store_true",
        help="co-design problems only: sweep EI over design.sweep_ei_n_m2 and co-optimise EI for each "
        "subject of design.compare_subjects; --plot draws head speed against EI",
    )
    p.set_defaults(func=_run)


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return n


def _outputs(args: argparse.Namespace, stem: str) -> Path | None:
    """Check every path the solve will write, before it starts: the --plot path or None.

    --out is created first (the plot may go into it), and removed again, with any parents this
    call created, when a later check refuses: a refused run leaves no empty folder behind.
    """
    from ..ocp.result import result_paths

    missing = [d for d in (args.out, *args.out.parents) if not d.exists()]
    out = output_dir(args.out)
    try:
        for path in result_paths(out, stem):
            output_file(path, option="--out", force=args.force)
        return plot_file(args.plot, default_name=f"{stem}.png", force=args.force)
    except InputError:
        for d in missing:  # innermost first; each is still empty: nothing was written yet
            d.rmdir()
        raise


def _run(args: argparse.Namespace) -> int:
    from ..ocp import load_problem, load_warm_start, solve, solve_starts
    from ..ocp.solver import MAX_STARTS, check_starts

    problem = load_problem(args.problem)
    if args.flex_study:
        return _run_flex_study(problem, args)
    if args.starts > 1 and args.warm_start:
        raise InputError("--starts perturbs the trapezoid guess; it cannot be combined with --warm-start")
    max_starts = MAX_STARTS if args.max_starts is None else args.max_starts
    check_starts(problem.name, args.starts, max_starts)  # before any folder or work
    warm = load_warm_start(args.warm_start) if args.warm_start else None
    plot = _outputs(args, problem.name)
    with warnings.catch_warnings(record=True) as caught:  # the step rule's, e.g. a coarse dt_s
        warnings.simplefilter("always")
        if args.starts > 1:
            # start 0 raises OcpError on failure
            result, starts = solve_starts(problem, args.starts, max_starts=max_starts)
        else:
            result, starts = solve(problem, warm_start=warm), []  # raises OcpError (exit 2) on failure
    notes = _step_warnings(caught)
    csv_path, json_path = result.save(args.out)
    summary = result.summary() | {"csv": str(csv_path), "json": str(json_path), "warnings": notes}
    if starts:
        summary["starts"] = [{"start": r.meta["start"], "status": r.status, "objective": r.objective,
                              "head_speed_m_s": r.head_speed, "iterations": r.iterations,
                              "best": r is result} for r in starts]  # fmt: skip
    if plot is not None:
        from ..plots.ocp import plot_solution

        plot_solution(result, plot)
        summary["plot"] = str(plot)
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        _print_text(summary)
    if plot is not None:
        wrote(plot, json_mode=args.json)
    return 0


def _step_warnings(caught: list[warnings.WarningMessage]) -> list[str]:
    """The step rule's warnings, once each, on stderr; any other warning is shown as Python would."""
    notes = []
    for w in caught:
        if not issubclass(w.category, AccuracyWarning):
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        elif str(w.message) not in notes:
            notes.append(str(w.message))
            print(f"golfswing optimize: warning: {w.message}", file=sys.stderr)
    return notes


def _print_text(s: dict) -> None:
    print(f"{s['problem']} ({s['subject']}): {s['status']} in {s['iterations']} iterations, "
          f"{s['solve_time_s']:.3f} s (IPOPT t_wall)")  # fmt: skip
    print(f"  objective {s['objective']:.6g} ({s['objective_kind']})")
    print(f"  head speed {s['head_speed_m_s']:.4f} m/s at {s['impact_time_s']:.4f} s (OCP); "
          f"re-simulated {s['resim_head_speed_m_s']:.4f} m/s at {s['resim_impact_time_s']:.4f} s "
          f"({100 * s['resim_relative_error']:.3f} %)")  # fmt: skip
    print(f"  paper trapezoid (clipped to the bound): {s['trapezoid_head_speed_m_s']:.4f} m/s; "
          f"EI {s['EI_n_m2']:.4g} N m^2")  # fmt: skip
    print(f"  {_release_text(s)}")
    if s["horizon_bound_active"] is not None:
        key = s["horizon_bound_active"]
        bound = s["horizon_s"][key == "t_max_s"]
        way = "longer" if key == "t_max_s" else "shorter"
        print(f"  the impact time is at its horizon bound [horizon] {key} = {bound:g} s: the optimum is "
              f"limited by it (a {way} horizon lets the swing take {way})")  # fmt: skip
    for row in s.get("starts", []):
        mark = "  <- best, saved" if row["best"] else ""
        print(f"  start {row['start']}: {row['status']}, objective {row['objective']:.6g}, head speed "
              f"{row['head_speed_m_s']:.4f} m/s, {row['iterations']} iterations{mark}")  # fmt: skip
    print(f"  saved {s['csv']} and {s['json']}")


def _release_text(s: dict) -> str:
    """The re-simulation's release time, and why it differs from the OCP's when it does.

    The OCP's release ends its locked phase (the stopper's torque reaches zero); the re-simulation
    reports the end of the last contact before impact (SPEC 3), later when the wrist touches
    the stopper again after the release. Closer than one phase-2 shooting interval is agreement.
    """
    t_ocp, t_sim = s["release_time_s"], s["resim_release_time_s"]
    text = f"release {t_ocp:.4f} s (OCP: end of the locked phase), "
    if t_sim is None:
        return text + "none in the re-simulation"
    text += f"{t_sim:.4f} s (re-sim: end of the last stopper contact before impact)"
    interval = (s["impact_time_s"] - t_ocp) / s["intervals"][1]
    if t_sim - t_ocp > interval:
        text += "; the re-simulated wrist touches the stopper after the OCP's release"
    return text


def _run_flex_study(problem: OcpProblem, args: argparse.Namespace) -> int:
    from ..ocp import flex_study

    if args.warm_start:
        raise InputError("--flex-study warm-starts along its own sweep; drop --warm-start")
    plot = _outputs(args, f"{problem.name}_flex_study")
    study = flex_study(problem)  # every solve verified; a failure raises OcpError (exit 2)
    csv_path, json_path = study.save(args.out)
    summary = study.summary() | {"csv": str(csv_path), "json": str(json_path)}
    if plot is not None:
        from ..plots.ocp import plot_ei_sweep

        plot_ei_sweep(study.sweeps, study.optima, plot)
        summary["plot"] = str(plot)
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        for name, sweep in study.sweeps.items():
            best = study.optima[name]
            line = ", ".join(f"{r.EI:g}: {r.resim_head_speed:.3f}" for r in sweep)
            print(f"{name}: co-optimised EI {best.EI:.4g} N m^2 -> {best.head_speed:.3f} m/s (re-simulated "
                  f"{best.resim_head_speed:.3f}); sweep EI [N m^2]: v [m/s] {line}")  # fmt: skip
        print(f"saved {csv_path} and {json_path}")
    if plot is not None:
        wrote(plot, json_mode=args.json)
    return 0
