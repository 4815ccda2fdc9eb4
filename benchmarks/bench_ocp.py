"""Build/load, cold and warm solve times of every shipped OCP with the exact Hessian (issue 14).

Run: ``python benchmarks/bench_ocp.py [--uncompiled] [--json]`` (``--uncompiled``: the fallback
without C). It prints the CPU, its ISA, the load average and the machine gauge
(``benchmark.numpy_gauge_s``: machines differ by 2-3x; the goals assume the reference machine's
``REFERENCE_GAUGE_S``), the time to compile or load the OCP's C pieces,
then per problem: the NLP's build time (the MX graph and IPOPT's setup), the cold solve
(iterations, IPOPT's ``t_wall_total`` and the Python wall time of ``solve``, which adds the
initial-guess simulation and the hard-law re-simulation), the time per exact-Hessian and per
constraint-Jacobian evaluation (CasADi's ``t_wall_nlp_hess_l`` / calls), and a primal-dual warm
re-solve after the first torque bound is lowered by 1 %. Goal: cold <= 0.25 s, warm <= 0.05 s,
judged on t_wall scaled to the reference gauge (raw and scaled both printed; ``gauge/cold`` is
the numpy loop over the cold t_wall).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

COLD_GOAL_S, WARM_GOAL_S = 0.25, 0.05
COLUMNS = ("problem", "N", "build s", "it", "t_wall", "python", "hess ms", "jac_g ms", "| warm it",
           "t_wall", "| objective", "v m/s", "resim %", "gauge/cold", "scaled cold",
           "scaled warm")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uncompiled", action="store_true", help="the fallback without a C compiler")
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON document")
    ap.add_argument("--layouts", action="store_true",
                    help="only issue 19's layout comparison: R_max_head_speed on the paper shaft and "
                         "stiffened with 2, 3 and 4 modes, one grid, cold and warm, ratio to the paper's")
    args = ap.parse_args()
    if args.layouts:
        layouts()
        return
    if args.uncompiled:
        os.environ["GOLFSWING_OCP_COMPILE"] = "0"

    from golfswing_ocp.benchmark import REFERENCE_GAUGE_S, format_machine, goal_verdict, machine_info
    from golfswing_ocp.ocp import OcpError, load_problem, solve, solver
    from golfswing_ocp.ocp.blocks import Variant
    from golfswing_ocp.ocp.compiled import pieces_for
    from golfswing_ocp.params import problems_dir

    machine = machine_info()
    gauge = machine["numpy_gauge_s"]

    def say(*a, **k) -> None:  # --json: stdout is one document, nothing else
        if not args.json:
            print(*a, **k)

    say(f"{format_machine(machine)}; Python {sys.version.split()[0]}")
    t0 = time.perf_counter()
    compiled = pieces_for(2, Variant(gravity=False, diagonal=True)).compiled  # the shipped problems'
    pieces_s = time.perf_counter() - t0
    how = "compiled C pieces" if compiled else "uncompiled pieces (fallback)"
    say(f"{how}: ready in {pieces_s:.3f} s (a first run compiles, later ones load)\n")
    report: dict = {"machine": machine, "compiled": compiled, "pieces_ready_s": pieces_s,
                    "goal_cold_s": COLD_GOAL_S, "goal_warm_s": WARM_GOAL_S, "problems": []}  # fmt: skip

    rows, goals = [list(COLUMNS)], []
    for path in sorted((problems_dir() / "ocp").glob("*.toml")):
        problem = load_problem(path)
        t0 = time.perf_counter()
        try:
            cold = solve(problem)
        except OcpError as exc:  # report it in the table rather than stop the benchmark
            r = exc.result
            failed = f"FAILED: {r.status if r else ''}"
            rows.append([problem.name, str(problem.intervals), failed] + [""] * 13)
            goals.append((problem.name, None, None))
            report["problems"].append({"problem": problem.name, "failed": failed})
            continue
        py_cold = time.perf_counter() - t0
        # a fourth-order solve is a warm start from its second-order optimum: that NLP is the warm one
        refined = "second_order_start" in cold.meta
        st = solver.nlp_for(cold.meta["structure"], problem.solver, refined).solver.stats()

        def per_call(name: str, st=st) -> str:
            n = st.get(f"n_call_nlp_{name}", 0)
            return f"{1e3 * st[f't_wall_nlp_{name}'] / n:.2f}" if n else "-"

        tighter = problem.with_torque_limits(max_torque=0.99 * problem.torque.max_torque)
        warm = solve(tighter, warm_start=cold.warm)
        vc = goal_verdict(cold.solve_time, COLD_GOAL_S, gauge)
        vw = goal_verdict(warm.solve_time, WARM_GOAL_S, gauge)
        # the goals are the paper problems'; a fourth-order shaft (issue 19 section 3) and air
        # drag (issue 21, its step uncompiled: docs/optimize.md) have none
        club = problem.subject.club
        exempt = "fourth" if club.kinematics == "fourth_order" else "aero" if club.aero is not None else None
        goals.append((problem.name, vc, vw) if exempt is None else (problem.name, exempt, None))
        report["problems"].append({"problem": problem.name, "intervals": problem.intervals,
                                   "build_s": cold.setup_time, "iterations": cold.iterations,
                                   "python_cold_s": py_cold, "warm_iterations": warm.iterations,
                                   "objective": cold.objective, "cold": vc, "warm": vw})  # fmt: skip
        rows.append([problem.name, str(problem.intervals), f"{cold.setup_time:.2f}", str(cold.iterations),
                     f"{cold.solve_time:.3f}", f"{py_cold:.2f}", per_call("hess_l"), per_call("jac_g"),
                     f"| {warm.iterations}", f"{warm.solve_time:.3f}", f"| {cold.objective:.6g}",
                     f"{cold.head_speed:.3f}", f"{100 * cold.resim_error:.3f}",
                     f"{vc['ratio_to_gauge']:.1f}", f"{vc['normalised_s']:.3f}",
                     f"{vw['normalised_s']:.3f}"])  # fmt: skip
        say(" ".join(rows[-1]), flush=True)
    if args.json:
        print(json.dumps(report, indent=1))
        return
    widths = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS))]
    print()
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
    print(f"\ngoal (issue 14, exact Hessian): cold <= {COLD_GOAL_S} s, warm <= {WARM_GOAL_S} s (t_wall, "
          f"scaled by {REFERENCE_GAUGE_S:g} s / gauge {gauge:.3f} s to the reference machine)")  # fmt: skip
    for name, c, w in goals:
        if c is None:
            print(f"  {name}: FAILED, NOT met")
            continue
        if c == "fourth":
            print(f"  {name}: fourth-order kinematics, no time goal (uncompiled, from the second order)")
            continue
        if c == "aero":
            print(f"  {name}: air drag, no time goal (its step uncompiled)")
            continue
        print(f"  {name}: cold {c['raw_s']:.3f} s (scaled {c['normalised_s']:.3f} s) "
              f"{'met' if c['met'] else 'NOT met'}, warm {w['raw_s']:.3f} s "
              f"(scaled {w['normalised_s']:.3f} s) {'met' if w['met'] else 'NOT met'}")  # fmt: skip
    print("  (numbers on a shared machine are noisy; a failed solve above counts as not met)")


#: the layout comparison's grid: 8 RK4 steps per interval keep max_omega_h = 2 for the fourth
#: mode of the stiffened robot shaft (the shipped 3-mode problem needs 4 for the third)
LAYOUT_GRID = (50, 8)


def layouts() -> None:
    """Issue 19 section 2: the same problem (R_max_head_speed on :data:`LAYOUT_GRID`) on each
    shaft layout; per layout the pieces' first build (or cache load), the cold solve and the warm
    re-solve after the torque bound is lowered by 1 % (IPOPT's t_wall, best of 3 after a first
    solve), and their ratios to the paper shaft's. The 4-mode club is R_stiffened_3modes's with a
    fourth mode damped as its third (an assumption of this benchmark only)."""
    from dataclasses import replace

    from golfswing_ocp.benchmark import format_machine, machine_info
    from golfswing_ocp.model import parameter_vector
    from golfswing_ocp.ocp import load_problem, solve
    from golfswing_ocp.ocp.blocks import variant_of
    from golfswing_ocp.ocp.compiled import pieces_for
    from golfswing_ocp.params import load_subject, problems_dir

    print(f"{format_machine(machine_info())}; load {os.getloadavg()[0]:.2f}; grid {LAYOUT_GRID}")
    base = load_problem(problems_dir() / "ocp" / "R_max_head_speed.toml").with_grid(*LAYOUT_GRID)
    three = load_subject("R_stiffened_3modes")
    four = replace(three, club=replace(three.club, modes=4, d=(*three.club.d, three.club.d[-1])))
    subjects = {"paper": load_subject("R"), "stiffened 2": load_subject("R_stiffened"),
                "stiffened 3": three, "stiffened 4": four}  # fmt: skip
    ref = None
    for name, subject in subjects.items():
        problem = base.with_subject(subject)
        t0 = time.perf_counter()
        pieces_for(problem.substeps, variant_of(parameter_vector(problem.subject), False))
        build = time.perf_counter() - t0
        first = solve(problem)
        tighter = problem.with_torque_limits(max_torque=0.99 * problem.torque.max_torque)
        cold = min(solve(problem).solve_time for _ in range(3))
        warm = [solve(tighter, warm_start=first.warm) for _ in range(3)]
        warm_s = min(w.solve_time for w in warm)
        ref = ref or (cold, warm_s)
        print(f"  {name:12s} pieces {build:6.1f} s | cold {first.iterations:3d} it {cold:.3f} s "
              f"({cold / ref[0]:.2f}x) | warm {warm[0].iterations:2d} it {warm_s:.3f} s "
              f"({warm_s / ref[1]:.2f}x) | {first.head_speed:.3f} m/s, resim {100 * first.resim_error:.3f} %",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
