"""Cost of the closed-loop impedance emulation (R emulating H1, to impact).

Reported, beside Python's wall time:

- the open-loop golfer swing (``simulate``) as the yardstick;
- ``emulate`` cold (loop analysis with python-control, Kalman design, controller and tick built)
  and warm (everything cached: the run alone);
- the building blocks: the controller Function and the tick Function (1 controller tick + 10 RK4
  plant steps with the PI driver, all in one SX graph);
- CasADi's own ``t_wall`` of one 50-tick ``mapaccum`` chunk call, per tick and per plant step;
- the same ticks as a Python loop calling the tick Function once per tick (what mapaccum saves),
  against the chunk calls alone (``emulate_warm_s`` adds impact location and bookkeeping);
- optionally (``--compiled``) the chunk as generated C (gcc -O3, cached by cbuild).

Run: ``python benchmarks/bench_impedance.py [--repeats 5] [--compiled] [--json] [--club CLUB]``
(``--club R_stiffened_3modes``: the loop on the truer plant).
The machine is shared: the load average is printed before and after. First the CPU, its ISA and
the gauge (``benchmark.machine_info``); each time in s also as numpy loop / this
(``ratios_numpy_loop_over``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from dataclasses import replace

import casadi as ca
import numpy as np

from golfswing_ocp.benchmark import format_machine, machine_info
from golfswing_ocp.impedance import (
    TICK_CHUNK,
    build_controller,
    emulate,
    load_impedance_config,
    tick_chunk,
    tick_function,
)
from golfswing_ocp.model import layout_for, parameter_vector
from golfswing_ocp.params import load_subject
from golfswing_ocp.sensors import sensor_functions
from golfswing_ocp.simulate import initial_state, simulate


def median_wall(fn, repeats: int) -> float:
    """Median wall time of ``repeats`` calls after one warm-up call."""
    fn()
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls)


def once(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def start_accumulator(controller, config, robot) -> np.ndarray:
    x0 = initial_state(robot)
    tc, bc = sensor_functions(config.sensors, layout_for(robot)).counts(x0)
    return np.concatenate([x0, [0.0], np.array(controller.init(tc, bc)).ravel(), np.zeros(3)])


def chunk_t_wall(chunk: ca.Function, acc, golfer, p, repeats: int) -> float:
    """CasADi's t_wall of one chunk call (s), median over ``repeats``."""
    args = chunk.mx_in()
    timed = ca.Function("timed_chunk", args, chunk.call(args), {"record_time": True})
    tau1h = golfer.torque(1e-3 * np.arange(TICK_CHUNK))[None, :]
    noise = np.zeros((3, TICK_CHUNK))
    walls = []
    for _ in range(repeats + 1):
        timed(acc, tau1h, noise, p)
        walls.append(timed.stats()["t_wall_total"])
    return statistics.median(walls[1:])


def python_tick_loop(tick: ca.Function, acc, golfer, p, n_ticks: int) -> None:
    """The run as a Python loop over ticks (no mapaccum), for comparison only."""
    for k in range(n_ticks):
        acc = tick(acc, float(golfer.torque(1e-3 * k)), np.zeros(3), p)[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--compiled", action="store_true", help="also time the chunk as generated C")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--club", help="a subject file whose club R and H1 both hold (default: their own)")
    args = ap.parse_args()
    load_before = os.getloadavg()[0]
    machine = machine_info()
    if not args.json:
        print(format_machine(machine), flush=True)

    config = load_impedance_config("impedance_R")
    robot, golfer = load_subject("R"), load_subject("H1")
    if args.club is not None:
        club = load_subject(args.club).club
        robot, golfer = replace(robot, club=club), replace(golfer, club=club)
    n_sub = round(config.sensors.sample_time / robot.swing.dt)  # plant steps per tick
    p = parameter_vector(robot)
    r: dict = {"club": robot.club.name, "layout": layout_for(robot).describe()}
    r["open_loop_simulate_s"] = median_wall(lambda: simulate(golfer), args.repeats)
    r["emulate_cold_s"] = once(lambda: emulate(golfer, robot, config))
    run = emulate(golfer, robot, config)
    n_ticks = run.t_ticks.size
    r["ticks_to_impact"] = n_ticks
    r["emulate_warm_s"] = median_wall(lambda: emulate(golfer, robot, config), args.repeats)
    r["build_controller_s"] = median_wall(lambda: build_controller(golfer, robot, config), args.repeats)
    controller = build_controller(golfer, robot, config)
    r["build_tick_s"] = median_wall(lambda: tick_function(controller, config, robot), args.repeats)
    tick = tick_function(controller, config, robot)
    r["tick_instructions"] = tick.n_instructions()
    acc = start_accumulator(controller, config, robot)
    chunk = tick_chunk(tick, TICK_CHUNK)
    t_chunk = chunk_t_wall(chunk, acc, golfer, p, args.repeats)
    r["casadi_t_wall_us_per_tick"] = 1e6 * t_chunk / TICK_CHUNK
    r["casadi_t_wall_us_per_plant_step"] = 1e6 * t_chunk / (TICK_CHUNK * n_sub)
    r["python_tick_loop_s"] = median_wall(lambda: python_tick_loop(tick, acc, golfer, p, n_ticks), 1)
    r["mapaccum_ticks_to_impact_s"] = t_chunk * n_ticks / TICK_CHUNK
    r["ratio_python_loop_over_mapaccum"] = r["python_tick_loop_s"] / r["mapaccum_ticks_to_impact_s"]
    r["ratio_emulate_warm_over_open_loop"] = r["emulate_warm_s"] / r["open_loop_simulate_s"]
    if args.compiled:
        from golfswing_ocp.cbuild import compile_function

        r["compile_chunk_s"] = once(lambda: compile_function(chunk))
        compiled = compile_function(chunk)
        t_c = chunk_t_wall(compiled, acc, golfer, p, args.repeats)
        r["compiled_t_wall_us_per_tick"] = 1e6 * t_c / TICK_CHUNK
        r["compiled_ticks_to_impact_s"] = t_c * n_ticks / TICK_CHUNK
        r["ratio_vm_over_compiled_per_tick"] = t_chunk / t_c
    r["load_average_before_after"] = [load_before, os.getloadavg()[0]]
    gauge = machine["numpy_gauge_s"]
    # the times in s (whole runs; the per-tick figures as mapaccum_ticks_to_impact_s)
    r["ratios_numpy_loop_over"] = {k: gauge / v for k, v in r.items() if k.endswith("_s")}
    r["machine"] = machine
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        for k, v in r.items():
            if k in ("machine", "ratios_numpy_loop_over"):
                continue
            ratio = r["ratios_numpy_loop_over"].get(k)
            extra = f"   (numpy loop / this {ratio:.3g})" if ratio else ""
            print(f"{k:>40s}: {v:.4g}{extra}" if isinstance(v, float) else f"{k:>40s}: {v}")


if __name__ == "__main__":
    main()
