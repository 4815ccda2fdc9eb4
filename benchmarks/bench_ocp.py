"""Solve time and iterations of every shipped OCP, and a warm-started re-solve after a 1 % change.

Run: ``python benchmarks/bench_ocp.py``. Per problem and Hessian mode (the files' exact Hessian,
the default, and IPOPT's limited-memory quasi-Newton for comparison) it prints IPOPT's own
t_wall (CasADi ``solver.stats()['t_wall_total']``), the Python wall time of ``solve`` (which adds
the initial-guess simulation, the hard-law re-simulation and, on first use, building the NLP),
the iterations, and the same for a primal-dual warm start after the torque bound is lowered
by 1 %. Goal (issue 4): <= 1 s cold and <= 0.2 s warm for 50-100 intervals.
"""

from __future__ import annotations

import time
from dataclasses import replace

from golfswing_ocp.ocp import OcpError, OcpProblem, load_problem, solve
from golfswing_ocp.params import problems_dir

COLD_GOAL_S, WARM_GOAL_S = 1.0, 0.2
COLUMNS = ("problem", "hessian", "N", "it", "t_wall", "python", "| warm it", "t_wall", "python",
           "| v OCP", "v resim", "err %", "cold/goal", "warm/goal")  # fmt: skip


def _timed(problem: OcpProblem, warm=None):
    t0 = time.perf_counter()
    result = solve(problem, warm_start=warm)
    return result, time.perf_counter() - t0


def _row(problem: OcpProblem, goals: list[tuple[str, float, float]]) -> list[str]:
    try:
        cold, py_cold = _timed(problem)
    except OcpError as exc:  # report it in the table rather than stop the benchmark
        r = exc.result
        failed = f"FAILED: {r.status} after {r.iterations} it, {r.solve_time:.3f} s" if r else "FAILED"
        goals.append((f"{problem.name} ({problem.solver.hessian})", None, None))
        return [problem.name, problem.solver.hessian, str(problem.intervals), failed] + [""] * 10
    tighter = problem.with_torque_limits(max_torque=0.99 * problem.torque.max_torque)
    warm, py_warm = _timed(tighter, cold.warm)
    goals.append((f"{problem.name} ({problem.solver.hessian})", cold.solve_time, warm.solve_time))
    return [problem.name, problem.solver.hessian, str(problem.intervals), str(cold.iterations),
            f"{cold.solve_time:.3f}", f"{py_cold:.3f}", f"| {warm.iterations}", f"{warm.solve_time:.3f}",
            f"{py_warm:.3f}", f"| {cold.head_speed:.3f}", f"{cold.resim_head_speed:.3f}",
            f"{100 * cold.resim_error:.3f}", f"{cold.solve_time / COLD_GOAL_S:.2f}",
            f"{warm.solve_time / WARM_GOAL_S:.2f}"]  # fmt: skip


def main() -> None:
    rows, goals = [list(COLUMNS)], []
    for path in sorted((problems_dir() / "ocp").glob("*.toml")):
        problem = load_problem(path)
        for hessian in ("exact", "limited-memory"):
            variant = replace(problem, solver=replace(problem.solver, hessian=hessian))
            rows.append(_row(variant, goals))
            print(" ".join(rows[-1]), flush=True)
    widths = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS))]
    print()
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
    print(
        f"\ngoal (issue 4, 50-100 intervals): cold <= {COLD_GOAL_S} s, warm <= {WARM_GOAL_S} s (IPOPT t_wall)"
    )
    for name, cold, warm in goals:
        if cold is None:
            print(f"  {name}: FAILED, NOT met")
            continue
        print(f"  {name}: cold {cold:.3f} s {'met' if cold <= COLD_GOAL_S else 'NOT met'}, "
              f"warm {warm:.3f} s {'met' if warm <= WARM_GOAL_S else 'NOT met'}")  # fmt: skip
    print("  (numbers on a shared machine are noisy; a failed solve above counts as not met)")


if __name__ == "__main__":
    main()
