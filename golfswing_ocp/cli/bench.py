"""``golfswing bench``: time one H1 swing to impact through the three routes."""

from __future__ import annotations

import argparse

from ._common import emit_json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="time one H1 swing (VM, compiled C, Python loop)",
        description="Benchmark one H1 swing to impact at dt = 1e-4 s.",
    )
    p.add_argument("--repeats", type=int, default=20, help="timed runs per route (median reported)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..benchmark import format_report, run_benchmark
    from ..errors import InputError

    if args.repeats < 1:
        raise InputError(f"--repeats must be >= 1, got {args.repeats}")
    result = run_benchmark(args.repeats)
    if args.json:
        emit_json(result)
    else:
        print(format_report(result))
    return 0
