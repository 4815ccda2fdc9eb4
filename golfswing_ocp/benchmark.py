"""Timing of one H1 swing to impact at dt = 1e-4 s (``golfswing bench``).

Three routes through the same model Function: the CasADi virtual machine, C generated from it
(-O3, cached build), and a plain Python loop calling the RK4 step once per step. Besides Python's
wall time of a whole ``simulate()`` call, CasADi's own ``t_wall`` of the integration calls is
reported, and the graph's size in operations.
"""

from __future__ import annotations

import statistics
import time

import casadi as ca
import numpy as np

from .cbuild import find_compiler
from .model import model_for, parameter_vector
from .params import load_subject
from .simulate import CHUNK, chunk_function, initial_state, simulate, stage_inputs

__all__ = ["format_report", "run_benchmark"]


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up: builds, compiles or loads what is cached
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _casadi_wall_ms(backend: str, n_steps: int, repeats: int) -> float:
    """Median over repeats of the summed CasADi t_wall of the chunk calls of one swing."""
    subject = load_subject("H1")
    model, p = model_for(subject), parameter_vector(subject)
    fn = chunk_function(model, CHUNK, backend)
    args = fn.mx_in()
    timed = ca.Function("timed", args, fn.call(args), {"record_time": True})
    U = stage_inputs(subject.torque, None, 0.0, 1e-4, n_steps)
    walls = []
    for _ in range(repeats + 1):
        x, total = initial_state(subject), 0.0
        for k in range(0, n_steps - CHUNK + 1, CHUNK):
            x = np.array(timed(x, U[:, 3 * k : 3 * (k + CHUNK)], p, 1e-4)[0])[:, -1]
            total += timed.stats()["t_wall_total"]
        walls.append(total)
    return 1e3 * statistics.median(walls[1:])


def run_benchmark(repeats: int = 20) -> dict:
    """Time the three routes; returns the figures and ratios as a dict (milliseconds)."""
    subject = load_subject("H1")
    model = model_for(subject)
    p = parameter_vector(subject)
    ref = simulate(subject)
    n_steps = int(ref.impact_time / 1e-4) + 1
    has_cc = find_compiler() is not None

    vm_ms = _median_ms(lambda: simulate(subject, backend="vm"), repeats)
    cc_ms = _median_ms(lambda: simulate(subject, backend="compiled"), repeats) if has_cc else None

    U = stage_inputs(subject.torque, None, 0.0, 1e-4, n_steps)
    step = model.step

    def python_loop() -> None:
        x = initial_state(subject)
        for k in range(n_steps):
            x = step(x, U[:, 3 * k : 3 * k + 3], p, 1e-4)

    loop_ms = _median_ms(python_loop, max(3, repeats // 5))
    full = (n_steps // CHUNK) * CHUNK
    out = {
        "subject": "H1",
        "steps_to_impact": n_steps,
        "dt_s": 1e-4,
        "swing_vm_ms": vm_ms,
        "swing_compiled_ms": cc_ms,
        "swing_python_loop_ms": loop_ms,
        "casadi_t_wall_vm_ms": _casadi_wall_ms("vm", full, repeats) * n_steps / full,
        "casadi_t_wall_compiled_ms": (
            _casadi_wall_ms("compiled", full, repeats) * n_steps / full if has_cc else None
        ),
        "n_instructions_f": model.f.n_instructions(),
        "n_instructions_rk4_step": model.step.n_instructions(),
        "ratio_python_loop_over_vm": loop_ms / vm_ms,
        "ratio_vm_over_compiled": vm_ms / cc_ms if cc_ms else None,
        "repeats": repeats,
    }
    return out


def format_report(r: dict) -> str:
    """The benchmark as readable text."""

    def ms(v: float | None) -> str:
        return "   n/a (no C compiler)" if v is None else f"{v:10.3f} ms"

    lines = [
        f"One H1 swing to impact: {r['steps_to_impact']} RK4 steps of {r['dt_s']:g} s "
        f"(median of {r['repeats']} runs, graph built beforehand)",
        f"  graph size: f {r['n_instructions_f']} ops, one RK4 step {r['n_instructions_rk4_step']} ops",
        "                         Python wall (simulate)   CasADi t_wall (integration)",
        f"  CasADi VM            {ms(r['swing_vm_ms'])}          {ms(r['casadi_t_wall_vm_ms'])}",
        f"  compiled C (-O3)     {ms(r['swing_compiled_ms'])}          {ms(r['casadi_t_wall_compiled_ms'])}",
        f"  Python loop of steps {ms(r['swing_python_loop_ms'])}",
        f"  ratios: Python loop / VM = {r['ratio_python_loop_over_vm']:.1f}x"
        + (f", VM / compiled = {r['ratio_vm_over_compiled']:.1f}x" if r["ratio_vm_over_compiled"] else ""),
    ]
    return "\n".join(lines)
