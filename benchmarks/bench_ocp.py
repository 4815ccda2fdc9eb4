"""Build/load, cold and warm solve times of every shipped OCP with the exact Hessian (issue 14).

Run: ``python benchmarks/bench_ocp.py`` (``--uncompiled`` for the fallback without C). It prints
the CPU, the time of a plain numpy RK4 loop of an H1 swing (a machine gauge: machines differ by
2-3x; the issue's goals assume about 0.9 s), the time to compile or load the OCP's C pieces,
then per problem: the NLP's build time (the MX graph and IPOPT's setup), the cold solve
(iterations, IPOPT's ``t_wall_total`` and the Python wall time of ``solve``, which adds the
initial-guess simulation and the hard-law re-simulation), the time per exact-Hessian and per
constraint-Jacobian evaluation (CasADi's ``t_wall_nlp_hess_l`` / calls), and a primal-dual warm
re-solve after the first torque bound is lowered by 1 %. Goal: cold <= 0.25 s, warm <= 0.05 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

COLD_GOAL_S, WARM_GOAL_S = 0.25, 0.05
COLUMNS = ("problem", "N", "build s", "it", "t_wall", "python", "hess ms", "jac_g ms", "| warm it",
           "t_wall", "| objective", "v m/s", "resim %", "cold/goal", "warm/goal")  # fmt: skip


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} logical CPUs)"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def numpy_rk4_swing() -> float:
    """Seconds for a plain Python/numpy RK4 loop of H1's paper swing at dt = 1e-4 s (a gauge).

    The right-hand side is the model's own casadi Function called on numpy arrays per stage,
    so no dynamics are copied here; it runs for the paper swing's impact time.
    """
    import numpy as np

    from golfswing_ocp.model import build_model, parameter_vector
    from golfswing_ocp.params import load_subject
    from golfswing_ocp.simulate import initial_state, simulate

    subject = load_subject("H1")
    model, p = build_model("hard"), parameter_vector(subject)
    x, dt, t = initial_state(subject), 1e-4, 0.0
    tau, t_end = subject.torque, simulate(subject).impact_time
    t0 = time.perf_counter()
    while t < t_end:
        u0, um, u1 = (np.array([float(tau(s)), 0.0]) for s in (t, t + dt / 2, t + dt))
        k1 = np.asarray(model.f(x, u0, p)).ravel()
        k2 = np.asarray(model.f(x + dt / 2 * k1, um, p)).ravel()
        k3 = np.asarray(model.f(x + dt / 2 * k2, um, p)).ravel()
        k4 = np.asarray(model.f(x + dt * k3, u1, p)).ravel()
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uncompiled", action="store_true", help="the fallback without a C compiler")
    args = ap.parse_args()
    if args.uncompiled:
        os.environ["GOLFSWING_OCP_COMPILE"] = "0"

    from golfswing_ocp.ocp import OcpError, load_problem, solve, solver
    from golfswing_ocp.ocp.blocks import Variant
    from golfswing_ocp.ocp.compiled import pieces_for
    from golfswing_ocp.params import problems_dir

    print(f"CPU: {cpu_name()}; Python {sys.version.split()[0]}")
    print(f"numpy RK4 loop of an H1 swing (dt = 1e-4 s, the model's f per stage): {numpy_rk4_swing():.2f} s")
    t0 = time.perf_counter()
    compiled = pieces_for(2, Variant(gravity=False, diagonal=True)).compiled  # the shipped problems'
    how = "compiled C pieces" if compiled else "uncompiled pieces (fallback)"
    print(f"{how}: ready in {time.perf_counter() - t0:.3f} s (a first run compiles, later ones load)\n")

    rows, goals = [list(COLUMNS)], []
    for path in sorted((problems_dir() / "ocp").glob("*.toml")):
        problem = load_problem(path)
        t0 = time.perf_counter()
        try:
            cold = solve(problem)
        except OcpError as exc:  # report it in the table rather than stop the benchmark
            r = exc.result
            failed = f"FAILED: {r.status if r else ''}"
            rows.append([problem.name, str(problem.intervals), failed] + [""] * 12)
            goals.append((problem.name, None, None))
            continue
        py_cold = time.perf_counter() - t0
        st = solver.nlp_for(cold.meta["structure"], problem.solver, False).solver.stats()

        def per_call(name: str, st=st) -> str:
            n = st.get(f"n_call_nlp_{name}", 0)
            return f"{1e3 * st[f't_wall_nlp_{name}'] / n:.2f}" if n else "-"

        tighter = problem.with_torque_limits(max_torque=0.99 * problem.torque.max_torque)
        warm = solve(tighter, warm_start=cold.warm)
        goals.append((problem.name, cold.solve_time, warm.solve_time))
        rows.append([problem.name, str(problem.intervals), f"{cold.setup_time:.2f}", str(cold.iterations),
                     f"{cold.solve_time:.3f}", f"{py_cold:.2f}", per_call("hess_l"), per_call("jac_g"),
                     f"| {warm.iterations}", f"{warm.solve_time:.3f}", f"| {cold.objective:.6g}",
                     f"{cold.head_speed:.3f}", f"{100 * cold.resim_error:.3f}",
                     f"{cold.solve_time / COLD_GOAL_S:.2f}",
                     f"{warm.solve_time / WARM_GOAL_S:.2f}"])  # fmt: skip
        print(" ".join(rows[-1]), flush=True)
    widths = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS))]
    print()
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
    print(f"\ngoal (issue 14, exact Hessian): cold <= {COLD_GOAL_S} s, warm <= {WARM_GOAL_S} s (t_wall)")
    for name, c, w in goals:
        if c is None:
            print(f"  {name}: FAILED, NOT met")
            continue
        print(f"  {name}: cold {c:.3f} s {'met' if c <= COLD_GOAL_S else 'NOT met'}, "
              f"warm {w:.3f} s {'met' if w <= WARM_GOAL_S else 'NOT met'}")  # fmt: skip
    print("  (numbers on a shared machine are noisy; a failed solve above counts as not met)")


if __name__ == "__main__":
    main()
