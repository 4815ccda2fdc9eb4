"""Throughput of population sweeps: full H1-like swings to impact at dt = 1e-4 s.

Routes, all through the same model graph:

- the batch engine (``sweep.simulate_batch``, i.e. ``simulate.run_lanes``): compiled, the lane
  kernel (the event step's C in a vectorised loop over lanes, each block stopping at its lanes'
  impacts), events located for all lanes at once; on 2 threads a batch of 128 lanes or more runs
  as two halves, each the whole engine on its own thread (the kernel releases the GIL, so one
  half's Python overlaps the other's stepping), smaller ones on 2 kernel threads; at 64, 256,
  1,024 and 4,096 lanes for the cost growth;
- a Python loop over the cases calling ``simulate()`` (compiled and virtual-machine backends);
- whole sweeps through ``run_sweep`` (CSV rows written as blocks finish): locally, and on a Dask
  LocalCluster of 2 single-threaded worker processes; the difference is Dask's cost per case.

Beside Python's wall time, CasADi's own ``t_wall`` of one call of its mapped chunk Function
(the virtual machine's route, compiled here) is reported per RK4 step and lane. The machine is
shared: the load average is printed before and after; compare runs by their ratios. First the
CPU, its ISA and the gauge (``benchmark.machine_info``); each rate r also as the gauge's swings
per swing (numpy loop / this = gauge * r, under ``ratios_numpy_loop_over_one_swing``); the rate
goal is judged on the rate scaled to the reference machine (r * gauge / REFERENCE_GAUGE_S).

Run: ``python benchmarks/bench_sweep.py [--cases 1024] [--block 512] [--no-dask] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np

from golfswing_ocp.benchmark import REFERENCE_GAUGE_S, format_machine, machine_info
from golfswing_ocp.leanstep import derive_for
from golfswing_ocp.model import build_model, parameter_vector
from golfswing_ocp.params import load_subject
from golfswing_ocp.simulate import (
    CHUNK,
    ChunkAccumulator,
    chunk_function,
    initial_state,
    simulate,
    stage_inputs,
)
from golfswing_ocp.sweep import case_parameters, load_sweep, run_sweep, simulate_batch
from golfswing_ocp.swing.graph import mapped

SWEEP = """
name = "bench"
description = "H1-like golfers: arm 6.5-7.5 kg, strength +-5 %, shafts around the robot club"
subject = "H1"
arm_inertia_rule = "uniform_rod"
[job]
kind = "simulate"
[outputs]
collect = ["head_speed_m_s", "impact_time_s", "release_time_s"]
[axes.arm_mass_kg]
random = "uniform"
low = 6.5
high = 7.5
[axes.torque_scale]
random = "uniform"
low = 0.95
high = 1.05
[axes.shaft_ei_n_m2]
random = "uniform"
low = 4.0
high = 5.5
[sampling]
seed = 1
samples = {n}
[execution]
block_cases = {block}
"""


#: The user's sweep of issue 22: 8 arm masses x 8 EIs x 4 head masses x DRAWS torque draws of H1
#: (32 clubs); 4 draws are 1,024 cases, 16 are 4,096, 64 are 16,384.
USER_SWEEP = """
name = "user{n}"
description = "issue 22: arm mass 3-8 kg x EI 3-10 N m^2 x head 0.05-0.08 kg x torque draws, H1"
subject = "H1"
arm_inertia_rule = "uniform_rod"
[job]
kind = "simulate"
[outputs]
collect = ["head_speed_m_s", "impact_time_s", "release_time_s", "theta_impact_deg", "beta_impact_deg",
           "peak_tip_deflection_m", "peak_stopper_torque_n_m"]
max_tip_deflection_m = 0.1
[axes.arm_mass_kg]
linspace = [3.0, 8.0, 8]
[axes.shaft_ei_n_m2]
linspace = [3.0, 10.0, 8]
[axes.head_mass_kg]
linspace = [0.05, 0.08, 4]
[axes.torque_scale]
random = "uniform"
low = 0.9
high = 1.1
[sampling]
seed = 1
samples = {draws}
"""
USER_RATIO_GOAL = 3700.0  # swings/s of the user's 1,024-swing sweep over the numpy loop's (issue 22)
USER_WALL_GOAL_S, USER_PLOTS_GOAL_S = 2.5, 0.5  # the whole command, and its figures (issue 22)


def user_sweep(draws: int, workers: int, tmp: str, plots: bool) -> dict:
    """``golfswing sweep`` of the user's sweep in a fresh process: its --json and its wall time."""
    path = Path(tmp) / f"user{draws}.toml"
    path.write_text(USER_SWEEP.format(n=256 * draws, draws=draws), encoding="utf-8")
    out = Path(tmp) / f"user{draws}_{workers}_{int(plots)}"
    cmd = [sys.executable, "-m", "golfswing_ocp.cli", "sweep", str(path), "--out", str(out), "--json",
           "--workers", str(workers), *([] if plots else ["--no-plots"])]  # fmt: skip
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    return json.loads(done.stdout) | {"wall_s": wall}


def user_rates(gauge_s: float) -> dict:
    """The user's sweep from a fresh process: swings/s at 1,024, 4,096 and 16,384 cases (the cost
    per swing must not grow), 1 and 2 threads at 1,024, the whole command and its figures."""
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        user_sweep(1, 2, tmp, plots=False)  # builds the kernel once if the cache lacks it, untimed
        for draws in (4, 16, 64):
            r = user_sweep(draws, 2, tmp, plots=draws == 4)
            out[f"user_{256 * draws}_cases_2_threads_swings_per_s"] = r["swings_per_s"]
            if draws == 4:
                out["user_1024_cases_command_wall_s"] = r["wall_s"]
                out["user_1024_cases_plots_s"] = r["plots_s"]
        one = user_sweep(4, 1, tmp, plots=False)
        out["user_1024_cases_1_thread_swings_per_s"] = one["swings_per_s"]
    rate = out["user_1024_cases_2_threads_swings_per_s"]
    out["user_thread_speedup"] = rate / out["user_1024_cases_1_thread_swings_per_s"]
    out["user_1024_ratio_numpy_loop"] = gauge_s * rate
    out["goal_user_ratio_met"] = out["user_1024_ratio_numpy_loop"] >= USER_RATIO_GOAL
    out["goal_user_wall_met"] = out["user_1024_cases_command_wall_s"] <= USER_WALL_GOAL_S
    out["goal_user_plots_met"] = out["user_1024_cases_plots_s"] <= USER_PLOTS_GOAL_S
    return out


def h1_like(n: int, seed: int = 0) -> list:
    """n H1-like golfers: arm mass, strength and shaft EI spread around H1's."""
    H1 = load_subject("H1")
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        s = H1.with_arm_mass(rng.uniform(6.5, 7.5))
        out.append(replace(s, name=f"g{i}", club=replace(s.club, EI=rng.uniform(4.0, 5.5)),
                           torque=H1.torque.scaled(25.0 * rng.uniform(0.95, 1.05))))  # fmt: skip
    return out


RATE_GOAL = 4000.0  # swings/s of a 1,024-swing sweep on 2 cores (issue 13)
SPEEDUP_GOAL = 1.8  # 2 threads against 1 (issue 13)
LANES = (64, 256, 1024, 4096)  # the cost growth with the batch size (issue 13)
CPU: dict[str, float] = {}  # process CPU seconds of the last best_of, all threads


def best_of(fn, repeats: int) -> float:
    """Median wall time of ``repeats`` calls after one warm-up call (CPU time into CPU['last'])."""
    fn()
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    CPU["last"] = statistics.median(cpu)
    return statistics.median(times)


def batch_rate(subjects: list, threads: int, block: int, repeats: int) -> float:
    base_ei = load_subject("H1").club.EI

    def run() -> None:
        for i in range(0, len(subjects), block):
            group = subjects[i : i + block]
            ps = [case_parameters(s, base_ei) for s in group]  # as run_task does
            simulate_batch(group, ps=ps, threads=threads, omega=False)

    return len(subjects) / best_of(run, repeats)


def lane_rates(repeats: int) -> dict:
    """Swings/s of one batch of L lanes (one block), 1 and 2 threads, for L in LANES."""
    out: dict = {}
    for lanes in LANES:
        subjects = h1_like(lanes, seed=lanes)
        for threads in (1, 2):
            out[f"batch_{lanes}_lanes_{threads}_threads_swings_per_s"] = batch_rate(
                subjects, threads, lanes, repeats
            )
        one, two = (out[f"batch_{lanes}_lanes_{t}_threads_swings_per_s"] for t in (1, 2))
        out[f"batch_{lanes}_lanes_thread_speedup"] = two / one
    return out


def loop_rate(subjects: list, backend: str) -> float:
    return len(subjects) / best_of(lambda: [simulate(s, backend=backend) for s in subjects], 1)


def casadi_t_wall(lanes: int, threads: int, repeats: int = 5) -> float:
    """CasADi's own t_wall of one mapped 500-step chunk call, per step and lane (microseconds)."""
    H1 = load_subject("H1")
    model, p = build_model(), parameter_vector(H1)
    lean, pd = derive_for(model, p)
    fn = mapped(chunk_function(model, CHUNK, "compiled", False, lean), lanes, threads)
    args = fn.mx_in()
    timed = ca.Function("timed", args, fn.call(args), {"record_time": True})
    layout = ChunkAccumulator(model.nx, model.stiffening)
    z0 = np.zeros(layout.nz)
    z0[layout["x"]], z0[layout["k_hit"]], z0[layout["last"]] = initial_state(H1), -1, -1
    Z0 = np.tile(z0[:, None], (1, lanes))
    U = np.tile(stage_inputs(H1.torque, None, 0.0, 1e-4, CHUNK), (1, lanes))
    P, PD = np.tile(p[:, None], (1, lanes)), np.tile(pd[:, None], (1, lanes))
    h, ball = np.full((1, lanes), 1e-4), np.full((1, lanes), H1.swing.ball_angle)
    walls = []
    for _ in range(repeats + 1):
        timed(Z0, U, P, PD, h, ball)
        walls.append(timed.stats()["t_wall_total"])
    return 1e6 * statistics.median(walls[1:]) / (CHUNK * lanes)


def sweep_rates(n: int, block: int, dask: bool = True) -> dict:
    """Whole sweeps (rows written) locally on 2 threads and on a 2-worker Dask LocalCluster."""
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(SWEEP.format(n=n, block=block), encoding="utf-8")
        sweep = load_sweep(path)
        run_sweep(load_sweep(_small(path, tmp)), Path(tmp) / "warm")  # compile/load outside timing
        local = run_sweep(sweep, Path(tmp) / "local", workers=2)
        out["sweep_local_2_threads_swings_per_s"] = local.swings_per_s
        one = run_sweep(sweep, Path(tmp) / "local1", workers=1)
        out["sweep_local_1_thread_swings_per_s"] = one.swings_per_s
        if not dask:
            return out
        try:
            from distributed import LocalCluster
        except ImportError:
            out["dask"] = "not installed (pip install '.[cluster]')"
            return out
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=logging.CRITICAL) as cl:  # fmt: skip
            t0 = time.perf_counter()
            # the whole sweep once, untimed: each worker process loads the compiled chunk and
            # builds its map widths once, as the local process did in the runs above
            warm = run_sweep(sweep, Path(tmp) / "dwarm", scheduler=cl.scheduler_address, workers=1)
            out["dask_warmup_sweep_s"] = time.perf_counter() - t0
            assert warm.complete
            dask = run_sweep(sweep, Path(tmp) / "dask", scheduler=cl.scheduler_address, workers=1)
            out["dask_task_roundtrip_ms"] = _roundtrip_ms(cl.scheduler_address)
        out["sweep_dask_2_workers_swings_per_s"] = dask.swings_per_s
        out["dask_overhead_ms_per_case_vs_local"] = 1e3 * (1 / dask.swings_per_s - 1 / local.swings_per_s)
        out["dask_overhead_ms_per_case_from_roundtrip"] = out["dask_task_roundtrip_ms"] / block
        out["dask_rows_equal_local"] = _rows(Path(tmp) / "dask", sweep) == _rows(Path(tmp) / "local", sweep)
    return out


def _roundtrip_ms(address: str, n: int = 200) -> float:
    """Median time of submitting one no-op task and getting its result: Dask's cost per task."""
    from distributed import Client

    with Client(address) as client:
        client.submit(abs, -1, pure=False).result()
        times = []
        for i in range(n):
            t0 = time.perf_counter()
            client.submit(abs, -i, pure=False).result()
            times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _small(path: Path, tmp: str) -> Path:
    small = Path(tmp) / "small.toml"
    small.write_text(path.read_text().replace("samples = ", "samples = 2 #"), encoding="utf-8")
    return small


def _rows(out: Path, sweep) -> list:
    from golfswing_ocp.sweep import ResultStore

    return ResultStore(out, sweep).rows()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=1024)
    ap.add_argument("--block", type=int, default=512)
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster runs")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--user-only", action="store_true",
                    help="only the user's sweep of issue 22 (fresh processes), with the gauge")  # fmt: skip
    args = ap.parse_args()
    load0 = os.getloadavg()
    machine = machine_info()
    if not args.json:
        print(format_machine(machine), flush=True)
    if args.user_only:
        r = user_rates(machine["numpy_gauge_s"]) | {"loadavg_before_after": [load0[0], os.getloadavg()[0]],
                                                    "machine": machine}  # fmt: skip
        print(json.dumps(r, indent=1) if args.json else "\n".join(f"{k:45s} {v}" for k, v in r.items()))
        return
    subjects = h1_like(args.cases)
    ref = simulate(subjects[0])
    r: dict = {"cases": args.cases, "block": args.block, "dt_s": 1e-4,
               "steps_to_impact_first_case": int(ref.impact_time / 1e-4) + 1}  # fmt: skip
    r["batch_1_thread_swings_per_s"] = batch_rate(subjects, 1, args.block, 2)
    r["batch_1_thread_cpu_ms_per_swing"] = 1e3 * CPU["last"] / args.cases
    r["batch_2_threads_swings_per_s"] = batch_rate(subjects, 2, args.block, 2)
    r["batch_2_threads_cpu_ms_per_swing"] = 1e3 * CPU["last"] / args.cases
    # CPU seconds over wall seconds of the 2-thread batch: 2 where both cores were free for it,
    # less on a machine shared with other work (then the thread speed-up cannot reach 2 either)
    r["batch_2_threads_cpu_over_wall"] = CPU["last"] * r["batch_2_threads_swings_per_s"] / args.cases
    r["thread_speedup"] = r["batch_2_threads_swings_per_s"] / r["batch_1_thread_swings_per_s"]
    r |= lane_rates(2)
    # CasADi's own map of the chunk Function (the VM-side route; the compiled batch is the lane kernel)
    r["casadi_map_t_wall_us_per_step_lane_1_thread"] = casadi_t_wall(args.block, 1)
    r["casadi_map_t_wall_us_per_step_lane_2_threads"] = casadi_t_wall(args.block, 2)
    r["loop_simulate_compiled_swings_per_s"] = loop_rate(subjects[:64], "compiled")
    r["loop_simulate_compiled_cpu_ms_per_swing"] = 1e3 * CPU["last"] / 64
    r["loop_simulate_vm_swings_per_s"] = loop_rate(subjects[:16], "vm")
    r["batch_vs_loop_compiled"] = r["batch_2_threads_swings_per_s"] / r["loop_simulate_compiled_swings_per_s"]
    r |= sweep_rates(args.cases, args.block, dask=not args.no_dask)
    r["loadavg_before_after"] = [load0[0], os.getloadavg()[0]]
    rate, speedup = r["sweep_local_2_threads_swings_per_s"], r["thread_speedup"]
    gauge = machine["numpy_gauge_s"]
    r["ratios_numpy_loop_over_one_swing"] = {
        k: gauge * v for k, v in r.items() if k.endswith("_swings_per_s") and isinstance(v, float)
    }
    r["machine"] = machine
    r["sweep_local_2_threads_swings_per_s_scaled_to_reference"] = scaled = rate * gauge / REFERENCE_GAUGE_S
    r["goal_rate_met"] = scaled >= RATE_GOAL
    r["goal_speedup_met"] = speedup >= SPEEDUP_GOAL
    if args.json:
        print(json.dumps(r, indent=1))
        return
    for k, v in r.items():
        if k in ("machine", "ratios_numpy_loop_over_one_swing"):
            continue
        ratio = r["ratios_numpy_loop_over_one_swing"].get(k)
        extra = f"   (numpy loop / one swing {ratio:.0f})" if ratio else ""
        print(f"{k:45s} {v:.4g}{extra}" if isinstance(v, float) else f"{k:45s} {v}")
    print(f"goal: >= {RATE_GOAL:.0f} swings/s, a {args.cases}-swing sweep on 2 threads, scaled to the "
          f"reference gauge: {'met' if r['goal_rate_met'] else 'NOT MET'} ({rate:.0f} swings/s raw, "
          f"{scaled:.0f} scaled by gauge {gauge:.3f} s / {REFERENCE_GAUGE_S:g} s)")  # fmt: skip
    print(f"goal: >= {SPEEDUP_GOAL}x on 2 threads: {'met' if r['goal_speedup_met'] else 'NOT MET'} "
          f"({speedup:.2f}x whole batch; load average {r['loadavg_before_after']})")  # fmt: skip


if __name__ == "__main__":
    main()
