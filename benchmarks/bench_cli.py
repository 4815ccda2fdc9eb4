"""How fast the command line answers before any work: ``--help`` and a usage error.

Each subcommand imports its numerical modules (casadi, numpy, scipy, matplotlib, control)
inside its ``run``, so that building the parsers costs argparse only. Reported, as medians over
``--repeats`` fresh interpreters: wall and CPU time of ``golfswing --help``, of ``golfswing
simulate --help``, of a usage error (``simulate H1 --dt soon``), and of ``python -c pass`` (the
interpreter's own start, which no change here can remove), with the load average, since the
2 cores are shared. First the CPU, its ISA and the gauge (``benchmark.machine_info``); each wall
time also as numpy loop / this, and the goal (<= 0.5 s for ``--help`` and a usage error) judged
on the wall time scaled to the reference machine's gauge.

Run: ``python benchmarks/bench_cli.py [--repeats 10] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

from golfswing_ocp.benchmark import format_machine, goal_verdict, machine_info

GOAL_S = 0.5  # the command line's answer before any work (the speed table of docs/speed.md)
CASES = {
    "help": ["-m", "golfswing_ocp.cli", "--help"],
    "simulate_help": ["-m", "golfswing_ocp.cli", "simulate", "--help"],
    "usage_error": ["-m", "golfswing_ocp.cli", "simulate", "H1", "--dt", "soon"],
    "python_start": ["-c", "pass"],
}


def _once(args: list[str]) -> tuple[float, float]:
    """Wall and CPU (user + sys of the child) seconds of one run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], capture_output=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def run(repeats: int, machine: dict) -> dict:
    out: dict = {"machine": machine, "repeats": repeats, "load_average": os.getloadavg()}
    gauge = machine["numpy_gauge_s"]
    for name, args in CASES.items():
        runs = [_once(args) for _ in range(repeats)]
        out[f"{name}_wall_s"] = statistics.median(w for w, _ in runs)
        out[f"{name}_cpu_s"] = statistics.median(c for _, c in runs)
        out[f"{name}_ratio_numpy_loop_over_wall"] = gauge / out[f"{name}_wall_s"]
    for name in ("help", "usage_error"):
        out[f"{name}_goal"] = goal_verdict(out[f"{name}_wall_s"], GOAL_S, gauge)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    machine = machine_info()
    if not a.json:
        print(format_machine(machine), flush=True)
    r = run(a.repeats, machine)
    if a.json:
        print(json.dumps(r, indent=1))
        return
    print(f"median of {r['repeats']} runs, load average {', '.join(f'{v:.2f}' for v in r['load_average'])}")
    for name in CASES:
        print(f"  {name:<14} wall {r[f'{name}_wall_s']:.3f} s   cpu {r[f'{name}_cpu_s']:.3f} s   "
              f"numpy loop / this {r[f'{name}_ratio_numpy_loop_over_wall']:.1f}")  # fmt: skip
    for name in ("help", "usage_error"):
        v = r[f"{name}_goal"]
        print(f"goal: {name} <= {GOAL_S:g} s on the reference machine: {'met' if v['met'] else 'NOT met'} "
              f"({v['raw_s']:.3f} s raw, {v['normalised_s']:.3f} s scaled)")  # fmt: skip


if __name__ == "__main__":
    main()
