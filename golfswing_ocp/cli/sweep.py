"""``golfswing sweep``: run or resume a population x club sweep, locally or on a Dask cluster."""

from __future__ import annotations

import argparse
import json
import sys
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
                   help="local: CasADi map threads per simulation block (default 2) or OCP processes; "
                   "with --scheduler: map threads inside each Dask task (default 1)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    p.add_argument("--no-plots", action="store_true", help="do not draw the heat map and optimal-EI plots")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ..sweep import MANIFEST, load_sweep, run_sweep, summary_table

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    sweep = load_sweep(args.sweep)
    out = output_dir(args.out if args.out is not None else Path("out") / "sweeps" / sweep.name)
    if not (out / MANIFEST).exists() and any(out.iterdir()):  # its heat map would replace theirs
        raise InputError(f"--out {out}: holds other files and no {MANIFEST}; choose a new or empty folder")
    try:
        report = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers, progress=sys.stderr)
    except KeyboardInterrupt:
        print(f"golfswing sweep: interrupted; the finished rows are in {out / 'results.csv'}, "
              "rerun the same command to resume", file=sys.stderr)  # fmt: skip
        return 130
    plots = [] if args.no_plots else _plots(sweep, out)
    for w in report.warnings:
        print(f"golfswing sweep: warning: {w}", file=sys.stderr)
    for lost in report.lost:
        print(f"golfswing sweep: lost task ({lost}); rerun the same command to redo it", file=sys.stderr)
    if args.json:
        print(json.dumps(report.as_dict() | {"plots": [str(p) for p in plots]}, indent=1, default=float))
    else:
        print(summary_table(report.summary))
        print(f"{report.done}/{report.cases} cases have rows in {out / 'results.csv'} "
              f"({report.ran} run now at {report.swings_per_s:.3g} per second)")  # fmt: skip
        for p in plots:
            print(f"wrote {p}")
    return 0 if report.complete else 1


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
