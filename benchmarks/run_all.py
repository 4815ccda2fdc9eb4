"""Run the commands of the speed table (docs/speed.md) in sequence and write one text report.

Each command is one benchmark of the table (docs/speed.md), run once, one after the other
(never in parallel: the machine's 2 cores are the thing measured). Every one prints its own
machine header first (CPU, ISA, load average and the numpy gauge of the same run, from
``golfswing_ocp.benchmark.machine_info``), so each figure in the report comes with the gauge it
is to be read against. The report starts with the date, the commit and the machine, and gives
each command with its exit status and its wall time.

Run on a quiet machine: ``python benchmarks/run_all.py REPORT.txt [--only ocp,sweep] [--force]``
(``--list`` prints the commands). About 6 minutes on the 2-core machine of docs/speed.md when quiet.
"""

from __future__ import annotations

import argparse
import datetime
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PY = sys.executable

#: name -> the speed table's (docs/speed.md) command (quick options where the full run adds nothing to
#: the table's figures; each still times every row the table quotes)
COMMANDS: dict[str, list[str]] = {
    "bench": [PY, "-m", "golfswing_ocp.cli", "bench", "--repeats", "10"],
    "impedance": [PY, str(HERE / "bench_impedance.py"), "--compiled"],
    "codegen": [PY, str(HERE / "bench_codegen.py")],
    "identify": [PY, str(HERE / "bench_identify.py")],
    "ocp": [PY, str(HERE / "bench_ocp.py")],
    "ocp_uncompiled": [PY, str(HERE / "bench_ocp.py"), "--uncompiled"],
    "sweep": [PY, str(HERE / "bench_sweep.py")],
    "sweep_user": [PY, str(HERE / "bench_sweep.py"), "--user-only"],
    "cli": [PY, str(HERE / "bench_cli.py")],
}
TIMEOUT_S = 900  # one command; a hung benchmark is reported as such and the next one runs


def _commit() -> str:
    res = subprocess.run(["git", "-C", str(HERE), "rev-parse", "--short", "HEAD"],
                         capture_output=True, text=True, check=False)  # fmt: skip
    return res.stdout.strip() or "unknown"


def _shown(cmd: list[str]) -> str:
    """The command as docs/speed.md writes it."""
    return " ".join("python" if c == PY else os.path.relpath(c, HERE.parent) if c.startswith(str(HERE)) else c
                    for c in cmd)  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", nargs="?", type=Path, help="the text report to write")
    ap.add_argument("--only", default="", help=f"comma-separated subset of {', '.join(COMMANDS)}")
    ap.add_argument("--force", action="store_true", help="replace an existing report")
    ap.add_argument("--list", action="store_true", help="print the commands and exit")
    args = ap.parse_args()
    names = [n.strip() for n in args.only.split(",") if n.strip()] or list(COMMANDS)
    unknown = [n for n in names if n not in COMMANDS]
    if unknown:
        ap.error(f"--only: unknown {', '.join(unknown)} (choose from {', '.join(COMMANDS)})")
    if args.list:
        for n in names:
            print(f"{n:15s} {_shown(COMMANDS[n])}")
        return 0
    if args.report is None:
        ap.error("the report's path is required (or --list)")
    if args.report.exists() and not args.force:
        ap.error(f"{args.report} exists; pass --force to replace it")
    from golfswing_ocp.benchmark import cpu_isa, cpu_name

    with args.report.open("w", encoding="utf-8") as out:
        out.write(f"speed report {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, "
                  f"commit {_commit()}, {cpu_name()} ({cpu_isa()}, {os.cpu_count()} logical CPUs), "
                  f"load average {', '.join(f'{v:.2f}' for v in os.getloadavg())}\n"
                  "each section's first line: that run's CPU, load and numpy gauge; ratios are numpy "
                  "loop / this; absolute times vary 2-3x between machines\n")  # fmt: skip
        total, goals = time.perf_counter(), []
        for n in names:
            print(f"running {n}: {_shown(COMMANDS[n])}", file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            try:
                res = subprocess.run(COMMANDS[n], capture_output=True, text=True, timeout=TIMEOUT_S,
                                     check=False)  # fmt: skip
                status, text = f"exit {res.returncode}", res.stdout + res.stderr
            except subprocess.TimeoutExpired as exc:
                status = f"stopped after {TIMEOUT_S} s"
                partial = exc.stdout or ""  # bytes on some Pythons even with text=True
                text = partial.decode(errors="replace") if isinstance(partial, bytes) else partial
            goals += [f"  {n}: {line.strip()}" for line in text.splitlines()
                      if {"met", "met,", "NOT", "MET"} & set(line.split())]  # fmt: skip
            took = time.perf_counter() - t0
            out.write(f"\n== {n}: {_shown(COMMANDS[n])}  ({status}, {took:.0f} s)\n{text}")
            out.flush()
        out.write("\n== the goals' verdicts above, together\n" + "\n".join(goals) + "\n")
        out.write(f"\ntotal {time.perf_counter() - total:.0f} s, load average now "
                  f"{', '.join(f'{v:.2f}' for v in os.getloadavg())}\n")  # fmt: skip
    print(f"wrote {args.report}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
