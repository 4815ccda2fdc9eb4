"""Cost of the generated C controller, and the timing of the 1 kHz loop on this machine.

Reported:

- the controller step in C in a tight loop (``gs_bench``: each call timed with
  clock_gettime, median and p99 in ns, beside the timer's own cost, and a batch mean free of
  it), over the samples of one software-in-the-loop swing of R emulating H1;
- the same step called from Python: the casadi VM Function and the compiled one through
  ``casadi.external``, Python wall time per call beside CasADi's own ``t_wall``;
- the loop's timing in real time (``gs_sil --realtime``, 2000 ticks = 2 s at 1 kHz):
  wake-up latency (wake - release) p50/p99/max in us, period jitter (|interval - 1 ms|),
  the work per tick (command written - wake), deadline misses. Run once as a normal process
  and, where permitted, once with ``--mlock --fifo 80 --cpu LAST`` (mlockall, SCHED_FIFO, pinned to
  the last CPU this process may run on: CPU 1 of a 2-core machine, one that exists on any).

The loop runs 2 s; the controller runs the 0.45 s swing of ``codegen_R.toml`` (``swing_complete``)
and the loop then keeps its period, braking, to the end. A run that ends in a safe stop instead
(a streak of missed deadlines on a loaded machine) says so in its ``stop`` field. No PREEMPT_RT
here, 2 cores shared with other jobs: the load average is printed. First the CPU, its ISA and
the gauge (``benchmark.machine_info``); the step goal is judged on the p99 scaled to the reference
machine's gauge (raw and scaled printed), with the step's ratio numpy loop / step.

Run: ``python benchmarks/bench_codegen.py [--repeats 2000] [--ticks 2000] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from golfswing_ocp.benchmark import format_machine, goal_verdict, machine_info
from golfswing_ocp.codegen import cached_build, compiled_controller
from golfswing_ocp.impedance import build_controller, emulate, load_impedance_config
from golfswing_ocp.params import load_subject

STEP_GOAL_NS = 1000.0  # issue 3: the step within 1 us, well under 1 % of the 1 ms period


def c_step_timing(bench: Path, repeats: int) -> dict:
    """Run gs_bench and parse its report."""
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run(
            [str(bench), str(repeats)], capture_output=True, text=True, check=True, cwd=tmp
        ).stdout
    timed = re.search(r"step \(timed\): median (\d+) ns\s+p99 (\d+) ns\s+min (\d+) ns\s+max (\d+) ns", out)
    timer = re.search(r"timer alone \(empty region\): median (\d+) ns\s+p99 (\d+) ns", out)
    batch = re.search(r"batch mean\): ([\d.]+) ns", out)
    return {
        "step_median_ns": int(timed.group(1)),
        "step_p99_ns": int(timed.group(2)),
        "step_min_ns": int(timed.group(3)),
        "step_max_ns": int(timed.group(4)),
        "timer_median_ns": int(timer.group(1)),
        "timer_p99_ns": int(timer.group(2)),
        "step_batch_mean_ns": float(batch.group(1)),
    }


def python_call_timing(fn: ca.Function, args: tuple, repeats: int) -> dict:
    """Python wall per call and CasADi's t_wall of the same call (us)."""
    sym = fn.mx_in()
    timed = ca.Function(f"timed_{fn.name()}", sym, fn.call(sym), {"record_time": True})
    walls, t_walls = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        timed(*args)
        walls.append(time.perf_counter() - t0)
        t_walls.append(timed.stats()["t_wall_total"])
    return {
        "python_wall_us": 1e6 * statistics.median(walls),
        "casadi_t_wall_us": 1e6 * statistics.median(t_walls),
    }


def loop_timing(sil: Path, ticks: int, extra: list[str]) -> dict:
    """One real-time run of gs_sil; latency statistics from its timing file."""
    with tempfile.TemporaryDirectory() as tmp:
        timing = Path(tmp) / "timing.csv"
        res = subprocess.run(
            [str(sil), "--realtime", "--ticks", str(ticks), "--log", str(Path(tmp) / "log.csv"),
             "--timing", str(timing), *extra],
            capture_output=True, text=True,
        )  # fmt: skip
        if res.returncode not in (0, 1):  # 0: the swing completed; 1: a safe stop (still timed)
            return {"refused": res.stderr.strip()}
        rel, wake, done = np.loadtxt(timing, delimiter=",", skiprows=1, dtype=np.int64).T
    latency = (wake - rel) / 1e3
    jitter = np.abs(np.diff(wake) / 1e3 - 1000.0)
    work = (done - wake) / 1e3
    stop = re.search(r": (\w+) \(code (\d+)\) at tick (\d+)", res.stdout)
    misses = re.search(r"deadline misses: (\d+) \(longest streak (\d+)", res.stdout)
    return {
        "ticks": int(rel.size),
        "latency_p50_us": float(np.percentile(latency, 50)),
        "latency_p99_us": float(np.percentile(latency, 99)),
        "latency_max_us": float(latency.max()),
        "period_jitter_p50_us": float(np.percentile(jitter, 50)),
        "period_jitter_p99_us": float(np.percentile(jitter, 99)),
        "period_jitter_max_us": float(jitter.max()),
        "work_p50_us": float(np.percentile(work, 50)),
        "work_max_us": float(work.max()),
        "deadline_misses": int(misses.group(1)),
        "longest_miss_streak": int(misses.group(2)),
        "stop": f"{stop.group(1)} at tick {stop.group(3)}",
    }


def run_benchmark(repeats: int, ticks: int, machine: dict) -> dict:
    golfer, robot = load_subject("H1"), load_subject("R")
    config = load_impedance_config("impedance_R")
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    built = cached_build(golfer, robot)
    build_s = time.perf_counter() - t0
    ctrl = build_controller(golfer, robot, config)
    run = emulate(golfer, robot, config, rng=None)
    k = run.t_ticks.size // 2  # a mid-swing input
    log = run.ticks
    z = ctrl.init(log["theta_counts"][0], log["beta_counts"][0])
    samples = tuple(log[name][k] for name in ("theta_counts", "beta_counts", "Fn", "TX", "TY"))
    args = (config.sensors.sample_time, *samples, golfer.torque(run.t_ticks[k]), z)
    cpu = str(max(os.sched_getaffinity(0)))  # the last CPU this process may use: one that exists here
    report = {
        "machine": {
            **machine,
            "cpus": os.cpu_count(),
            "kernel": os.uname().release,
            "load_before": load_before,
            "pin_cpu": cpu,
        },  # fmt: skip
        "build_or_cache_s": build_s,
        "c_step": c_step_timing(built.bench, repeats),
        "python_vm_step": python_call_timing(ctrl.step, args, 2000),
        "python_external_step": python_call_timing(compiled_controller(built), args, 2000),
        "loop_normal": loop_timing(built.sil, ticks, []),
        "loop_fifo_pinned_mlock": loop_timing(built.sil, ticks, ["--mlock", "--fifo", "80", "--cpu", cpu]),
    }
    report["machine"]["load_after"] = os.getloadavg()
    step = goal_verdict(1e-9 * report["c_step"]["step_p99_ns"], 1e-9 * STEP_GOAL_NS, machine["numpy_gauge_s"])
    report["step_p99_goal"] = step
    report["step_goal_met"] = step["met"]
    return report


def format_report(r: dict) -> str:
    c = r["c_step"]
    lines = [
        f"machine: {r['machine']['cpus']} CPUs, kernel {r['machine']['kernel']}, load "
        f"{r['machine']['load_before'][0]:.2f} -> {r['machine']['load_after'][0]:.2f}",
        f"controller step in C (tight loop): median {c['step_median_ns']} ns, p99 {c['step_p99_ns']} ns "
        f"(timer alone {c['timer_median_ns']} ns; batch mean {c['step_batch_mean_ns']:.1f} ns); "
        f"goal <= {STEP_GOAL_NS:.0f} ns: {'met' if r['step_goal_met'] else 'NOT met'}",
    ]
    for key, label in (("python_vm_step", "casadi VM"), ("python_external_step", "casadi.external (C)")):
        v = r[key]
        lines.append(f"step from Python, {label}: wall {v['python_wall_us']:.2f} us, "
                     f"casadi t_wall {v['casadi_t_wall_us']:.2f} us")  # fmt: skip
    for key, label in (
        ("loop_normal", "normal process"),
        ("loop_fifo_pinned_mlock", f"SCHED_FIFO 80, CPU {r['machine']['pin_cpu']}, mlockall"),
    ):
        v = r[key]
        if "refused" in v:
            lines.append(f"1 kHz loop, {label}: not permitted here ({v['refused']})")
            continue
        lines.append(
            f"1 kHz loop, {label}, {v['ticks']} ticks: wake-up latency p50 {v['latency_p50_us']:.1f} / "
            f"p99 {v['latency_p99_us']:.1f} / max {v['latency_max_us']:.1f} us; period jitter p50 "
            f"{v['period_jitter_p50_us']:.1f} / p99 {v['period_jitter_p99_us']:.1f} / max "
            f"{v['period_jitter_max_us']:.1f} us; work p50 {v['work_p50_us']:.1f} / max "
            f"{v['work_max_us']:.1f} us; "
            f"deadline misses {v['deadline_misses']} (longest streak {v['longest_miss_streak']}); {v['stop']}"
        )
    g = r["step_p99_goal"]
    lines.append(
        f"goal: controller step p99 {c['step_p99_ns']} ns <= {STEP_GOAL_NS:.0f} ns (0.1 % of the period) on "
        f"the reference machine: {'met' if r['step_goal_met'] else 'NOT met'} (scaled "
        f"{1e9 * g['normalised_s']:.0f} ns; numpy loop / step {g['ratio_to_gauge']:.3g})  "
        f"(loop timings: see the kernel and load above)"
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2000, help="replays of the swing's samples in gs_bench")
    ap.add_argument("--ticks", type=int, default=2000, help="ticks of each real-time run (1 kHz)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    machine = machine_info()
    if not args.json:  # the header first, before the build and the 2 s loops
        print(format_machine(machine), flush=True)
    r = run_benchmark(args.repeats, args.ticks, machine)
    print(json.dumps(r, indent=2) if args.json else format_report(r))


if __name__ == "__main__":
    main()
