"""``golfswing sweep``: run or resume a population x club sweep, locally or on a Dask cluster."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..errors import InputError
from ._common import output_dir

__all__ = ["register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="run a population x club sweep (resumes: only cases without a row are run)",
        description="Run the cases of SWEEP.toml, appending one row per case to OUT/results.csv. "
        "Rerunning the same command resumes: finished cases are skipped. Exit code 0 when every "
        "case has a row (some may have failed: see their error column), 1 when cases are still "
        "missing (a lost task; rerun to finish), 2 for bad input.",
    )
    p.add_argument("sweep", type=Path, help="the sweep file (see problems/sweeps/)")
    p.add_argument("--out", type=Path, default=None, help="results directory (default: out/sweeps/<name>)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (tcp://host:8786); default: run locally")  # fmt: skip
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local: threads per simulation block (lane kernel threads; CasADi map threads "
                   "on the VM; default 2) or OCP processes; with --scheduler: threads inside each "
                   "Dask task (default 1)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    p.add_argument("--no-plots", action="store_true", help="do not draw the heat map and optimal-EI plots")
    p.set_defaults(func=_run)


#: Failed cases listed by name in the text output; the rest are counted (all are in the CSV).
SHOWN_FAILURES = 5


def _run(args: argparse.Namespace) -> int:
    from ..sweep import LOCK, MANIFEST, dask_client, load_sweep, run_sweep, summary_table

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    sweep = load_sweep(args.sweep)
    # Dask missing or unreachable is refused before --out is created or anything written in it
    client = None if args.scheduler is None else dask_client(args.scheduler)
    try:
        out = output_dir(args.out if args.out is not None else Path("out") / "sweeps" / sweep.name)
        # its heat map would replace theirs (a lock file alone is an earlier refused run's)
        if not (out / MANIFEST).exists() and any(f.name != LOCK for f in out.iterdir()):
            raise InputError(
                f"--out {out}: holds other files and no {MANIFEST}; choose a new or empty folder"
            )
        try:
            report = run_sweep(sweep, out, scheduler=client, workers=args.workers, progress=sys.stderr)
        except KeyboardInterrupt:
            print(f"golfswing sweep: interrupted; the finished rows are in {out / 'results.csv'}, "
                  "rerun the same command to resume", file=sys.stderr)  # fmt: skip
            return 130
    finally:
        if client is not None:
            client.close()
    t0 = time.perf_counter()
    plots = [] if args.no_plots else _plots(sweep, out)
    plots_s = time.perf_counter() - t0  # the figures' share of the command (issue 22)
    for w in report.warnings:
        print(f"golfswing sweep: warning: {w}", file=sys.stderr)
    for lost in report.lost:
        print(f"golfswing sweep: lost task ({lost}); rerun the same command to redo it", file=sys.stderr)
    if args.json:
        extra = {"plots": [str(p) for p in plots], "plots_s": plots_s}
        print(json.dumps(report.as_dict() | extra, indent=1, default=float))
    else:
        print(summary_table(report.summary))
        for line in _failures(sweep, out):
            print(line)
        print(f"{report.done}/{report.cases} cases have rows in {out / 'results.csv'} "
              f"({report.ran} run now at {report.swings_per_s:.3g} per second)")  # fmt: skip
        for p in plots:
            print(f"wrote {p}")
        if not plots and not args.no_plots:
            grid = ", ".join(a.name for a in sweep.axes if a.values is not None) or "none"
            print("no figures: heatmap.png and optimal_ei.png need grid axes arm_mass_kg and "
                  f"shaft_ei_n_m2 (this sweep's grid axes: {grid}); the rows are the results")  # fmt: skip
    return 0 if report.complete else 1


def _failures(sweep, out: Path) -> list[str]:
    """The failed cases, each with its axis values and error (a failed row is a result too: a
    swing beyond the sweep's max_tip_deflection_m or without impact fails by design)."""
    from ..sweep import ResultStore

    failed = [r for r in ResultStore(out, sweep).rows() if r["status"] == "failed"]
    if not failed:
        return []
    lines = [f"failed cases (their rows keep the numbers; see the error column of {out / 'results.csv'}):"]
    for r in failed[:SHOWN_FAILURES]:
        where = ", ".join(f"{n}={r[n]:.4g}" if isinstance(r[n], float) else f"{n}={r[n]}"
                          for n in sweep.axis_names)  # fmt: skip
        lines.append(f"  case {r['case_id']} ({where}): {r['error']}")
    if len(failed) > SHOWN_FAILURES:
        lines.append(f"  ... and {len(failed) - SHOWN_FAILURES} more")
    return lines


def _plots(sweep, out: Path) -> list[Path]:
    """The heat map and the optimal-EI curve, when the sweep has the axes they need."""
    from ..plots.sweep import heatmap_figure, optimal_ei_figure, plottable
    from ..sweep import ResultStore

    rows = ResultStore(out, sweep).rows()
    written = []
    if plottable(sweep):
        for name, make in (("heatmap.png", heatmap_figure), ("optimal_ei.png", optimal_ei_figure)):
            fig = make(sweep, rows)
            fig.savefig(out / name, dpi=120)
            written.append(out / name)
    return written
