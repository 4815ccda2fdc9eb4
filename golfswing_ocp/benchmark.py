"""Timing of one H1 swing to impact at dt = 1e-4 s (``golfswing bench``).

Routes through the same model: ``simulate()`` on the CasADi virtual machine and on C generated
from it (-O3, cached build), for the paper's shaft and the centrifugally stiffened one; besides
Python's wall time of a whole ``simulate()`` call (and its CPU time, ``*_cpu_ms``, which the
machine's other work inflates less), CasADi's own ``t_wall`` of the chunk calls of one swing
(the virtual machine's route; compiled, the CasADi chunk is the route where the lane kernel does
not build), the C time of the scalar lane kernel that the compiled route steps in
(``kernel_c_ms``) and a compiled swing's CPU time over it, timed in alternation
(``ratio_swing_over_kernel_cpu``: what Python and the root finds add, load cancelled), the
step's size in operations (the lean step of :mod:`.leanstep` and, for
comparison, the model's own), and the per-call costs that the engine's design choices avoid or
pay (``overheads``: cache keys, the lean step's derive, tip slopes, mode solves, buffers, maps),
which the comments at those choices refer to. The machine's speed is measured in the same run by two
yardsticks that do not depend on this package's engine: a plain numpy RK4 loop over the swing's
steps whose stages call ``Model.f`` (``numpy_rk4_loop_ms``), and a Python loop calling the
model's RK4 step Function once per step. Ratios to the first carry across machines; absolute
times do not (machines differ by 2-3x, and a shared machine's load shifts them: the load
average is reported). So issue 13's goals in ms are judged on the time scaled by
``REFERENCE_GAUGE_S`` / the gauge (``goal_verdict``); every benchmark script prints the same
header (``machine_info``: CPU, ISA, load, gauge) and the same ratio convention.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import subprocess
import time

import casadi as ca
import numpy as np

from .cbuild import find_compiler
from .leanstep import derive_for
from .model import model_for, parameter_vector
from .params import Subject, load_subject
from .simulate import (
    CHUNK,
    SCALAR_LANES,
    ChunkAccumulator,
    LaneInputs,
    chunk_function,
    compiled_lane_kernel,
    initial_state,
    simulate,
    stage_inputs,
)

__all__ = [
    "RATIO_CONVENTION",
    "REFERENCE_GAUGE_S",
    "SWING_GOALS_MS",
    "SWING_OVER_KERNEL_GOAL",
    "cpu_isa",
    "cpu_name",
    "cpu_vector_isa",
    "format_machine",
    "format_report",
    "goal_verdict",
    "machine_info",
    "numpy_gauge_s",
    "run_benchmark",
]

#: The gauge (``numpy_gauge_s``) on the machine the issues' absolute goals were set on (issue
#: 14: "about 0.9 s"; docs/optimize.md). A goal in seconds is judged on a time scaled by
#: REFERENCE_GAUGE_S / gauge, i.e. what the run would have taken on that machine, since absolute
#: times vary 2-3x between machines (an AVX2 machine misses goals an AVX-512 one meets).
REFERENCE_GAUGE_S = 0.9

#: Issue 13's goals for one H1 swing to impact (``simulate()``'s wall time), in ms, per backend.
SWING_GOALS_MS = {"vm": 5.0, "compiled": 0.5}

#: Issue 22 section 2's goal for what surrounds the kernel: a compiled swing's CPU time at most
#: this many times its kernel's stepping (``ratio_swing_over_kernel_cpu``).
SWING_OVER_KERNEL_GOAL = 1.15

#: The one ratio convention of every benchmark: ``gauge / this`` (how many of this fit in one
#: numpy RK4 loop of the H1 swing, timed in the same run); a rate r per second is a time 1/r.
RATIO_CONVENTION = "numpy loop / this"


def cpu_name() -> str:
    """The CPU's model name: /proc/cpuinfo's "model name", else lscpu's "Model name"."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    try:  # ARM's /proc/cpuinfo has no model name; lscpu derives one
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10, check=False).stdout
    except (OSError, subprocess.SubprocessError):
        out = ""
    for line in out.splitlines():
        if line.strip().startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine() or "unknown"


def cpu_vector_isa() -> str:
    """The widest x86 vector extension the CPU reports (what the lane kernel can use)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            flags = next((line.split(":", 1)[1].split() for line in fh if line.startswith("flags")), [])
    except OSError:
        return "unknown"
    return next((isa for isa in ("avx512f", "avx2", "avx", "sse2") if isa in flags), "none")


def cpu_isa() -> str:
    """The vector class the speed figures depend on: "AVX-512", "AVX2" or "other"."""
    return {"avx512f": "AVX-512", "avx2": "AVX2"}.get(cpu_vector_isa(), "other")


def numpy_gauge_s(repeats: int = 1) -> float:
    """The machine gauge in seconds: the numpy RK4 loop of H1's paper swing to impact at
    dt = 1e-4 s, each stage one call of ``Model.f`` (median of ``repeats`` after a warm-up).

    It depends on neither of this package's engines, so every benchmark times it in its own
    run and reports its timings as ratios to it (``RATIO_CONVENTION``)."""
    subject = load_subject("H1")
    n_steps = int(simulate(subject).impact_time / 1e-4) + 1
    return _numpy_rk4_ms(subject, n_steps, repeats) / 1e3


def machine_info(gauge_s: float | None = None) -> dict:
    """What every benchmark prints first and puts in its --json: the CPU, its ISA, the load
    average and the gauge (timed here unless given), with the reference and the convention."""
    load = os.getloadavg()
    gauge = numpy_gauge_s() if gauge_s is None else gauge_s
    return {"cpu": cpu_name(), "isa": cpu_isa(), "cpu_count": os.cpu_count(),
            "loadavg": [round(v, 2) for v in load], "numpy_gauge_s": gauge,
            "reference_gauge_s": REFERENCE_GAUGE_S, "ratio": RATIO_CONVENTION}  # fmt: skip


def format_machine(m: dict) -> str:
    """``machine_info`` as one line."""
    return (
        f"CPU: {m['cpu']} ({m['isa']}, {m['cpu_count']} logical CPUs), load average "
        f"{', '.join(f'{v:.2f}' for v in m['loadavg'])}; gauge (numpy RK4 loop of an H1 swing) "
        f"{m['numpy_gauge_s']:.3f} s, reference machine {m['reference_gauge_s']:g} s; ratios are "
        f"{m['ratio']}; absolute times vary 2-3x between machines"
    )


def goal_verdict(raw_s: float, goal_s: float, gauge_s: float) -> dict:
    """A goal stated in seconds, judged on the time scaled to the reference machine's gauge."""
    normalised = raw_s * REFERENCE_GAUGE_S / gauge_s
    return {"raw_s": raw_s, "normalised_s": normalised, "goal_s": goal_s,
            "ratio_to_gauge": gauge_s / raw_s if raw_s > 0 else None,
            "met": normalised <= goal_s}  # fmt: skip


def _median_ms(fn, repeats: int) -> float:
    return _medians_ms(fn, repeats)[0]


def _medians_ms(fn, repeats: int) -> tuple[float, float]:
    """Median wall time and median CPU time of this thread (which the machine's other work
    inflates far less than the wall time), in ms."""
    fn()  # warm-up: builds, compiles or loads what is cached
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return 1e3 * statistics.median(wall), 1e3 * statistics.median(cpu)


def _casadi_wall_ms(subject: Subject, backend: str, n_steps: int, repeats: int) -> float:
    """Median over repeats of the summed CasADi t_wall of the chunk calls of ``n_steps`` steps."""
    model, p = model_for(subject), parameter_vector(subject)
    lean, pd = derive_for(model, p)
    fn = chunk_function(model, CHUNK, backend, True, lean)
    args = fn.mx_in()
    timed = ca.Function("timed", args, fn.call(args), {"record_time": True})
    U = stage_inputs(subject.torque, None, 0.0, 1e-4, n_steps)
    L = ChunkAccumulator(model.nx, model.stiffening)
    walls = []
    for _ in range(repeats + 1):
        z = np.zeros(L.nz)
        z[L["x"]], z[L["k_hit"]], z[L["last"]] = initial_state(subject), -1, -1
        total = 0.0
        for k in range(0, n_steps - CHUNK + 1, CHUNK):
            Z = timed(z, U[:, 3 * k : 3 * (k + CHUNK)], p, pd, 1e-4, np.inf)
            z = np.array(Z)[:, -1]
            total += timed.stats()["t_wall_total"]
        walls.append(total)
    return 1e3 * statistics.median(walls[1:])


def _kernel_call(subject: Subject, n_steps: int):
    """One run of the compiled route's stepping as a call: ``n_steps`` steps of one lane in the
    scalar lane kernel (what ``simulate(backend='compiled')`` calls; its torque table built
    beforehand, no ball to stop at). None where the kernel does not build."""
    model, p = model_for(subject), parameter_vector(subject)
    lean, pd = derive_for(model, p)
    kernel = compiled_lane_kernel(model, lean, 1 < SCALAR_LANES)
    if kernel is None:
        return None
    table, group, scale = LaneInputs([subject.torque], [None]).table(0.0, 1e-4, n_steps, np.array([0]))
    L = ChunkAccumulator(model.nx, model.stiffening)
    z = np.zeros(L.nz)
    z[L["x"]], z[L["k_hit"]], z[L["last"]] = initial_state(subject), -1, -1
    if model.stiffening:
        z[L["k_bad"]] = -1
    rest = [p[:, None], pd[:, None], np.full((1, 1), 1e-4), np.full((1, 1), np.inf)]  # no ball: all steps

    def run() -> None:
        kernel.run(z[:, None].copy(), table, group, scale, rest, 1)

    return run


def _kernel_ms(subject: Subject, n_steps: int, repeats: int) -> float | None:
    """Median C time of :func:`_kernel_call` (``kernel_c_ms``); None where the kernel does not build."""
    run = _kernel_call(subject, n_steps)
    if run is None:
        return None
    walls = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        run()
        walls.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(walls[1:])


def _swing_over_kernel(subject: Subject, n_steps: int, repeats: int) -> float | None:
    """Issue 22's gauge of what surrounds the kernel: the median over ``repeats`` pairs of the CPU
    time of one compiled ``simulate()`` over that of the kernel's stepping (:func:`_kernel_call`),
    the two timed one after the other, so that a shared machine's changing load cancels."""
    run = _kernel_call(subject, n_steps)
    if run is None:
        return None
    simulate(subject, backend="compiled")  # warm-up: builds or loads what is cached
    ratios = []
    for _ in range(repeats):
        c0 = time.thread_time()
        simulate(subject, backend="compiled")
        c1 = time.thread_time()
        run()
        ratios.append((c1 - c0) / (time.thread_time() - c1))
    return statistics.median(ratios)


def _per_call_us(fn, calls: int, repeats: int = 5) -> float:
    """Median over ``repeats`` of the mean wall time of ``calls`` calls of ``fn``, in us."""
    fn()  # warm-up
    means = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        means.append((time.perf_counter() - t0) / calls)
    return 1e6 * statistics.median(means)


def _overheads(subject: Subject, has_cc: bool) -> dict[str, float]:
    """What the engine's design choices avoid or pay per call, in us (``_ms``: ms), to be read
    against the swing itself: the comments at those choices point here instead of quoting
    numbers that go stale.

    - ``model_hash_fields_us`` / ``model_hash_identity_us``: a cache lookup keyed by a Model
      hashing its casadi Functions field by field, against its identity hash (``Model``,
      ``eq=False``);
    - ``derive_call_us`` / ``derive_cached_us``: one SWIG call of the lean step's ``derive``,
      against the per-swing cache of :func:`~golfswing_ocp.leanstep.derive_for`;
    - ``tip_slopes_mode_cache_us`` / ``tip_slopes_shared_ei_us`` / ``tip_slopes_cached_us``: a
      club's tip slopes through the mode cache, through the entry shared by the clubs that differ
      only in EI, and from the per-club cache (:func:`~golfswing_ocp.impact.tip_slope`);
    - ``mode_solve_ms``: the mode solve of a new EI (what a sweep's ``tip_limits`` pay per EI);
    - ``buffered_build_us``: binding a :class:`~golfswing_ocp.simulate.BufferedFunction` to the
      chunk Function (hence one per thread and Function, :func:`~golfswing_ocp.simulate.buffered`);
    - ``map_build_ms``: mapping the chunk Function over a new number of lanes (compiled where a
      C compiler is, else the virtual machine's; hence map widths in steps of ``LANE_STEP``).
    """
    from . import impact
    from .model import club_modes
    from .simulate import BufferedFunction

    model, p = model_for(subject), parameter_vector(subject)
    lean, _ = derive_for(model, p)
    club = subject.club
    fields = dataclasses.fields(model)
    fresh = iter(range(1, 1_000_000))
    fn = chunk_function(model, CHUNK, "compiled" if has_cc else "vm", True, lean)
    return {
        "model_hash_fields_us": _per_call_us(
            lambda: hash(tuple(getattr(model, f.name) for f in fields)), 200),
        "model_hash_identity_us": _per_call_us(lambda: hash(model), 200),
        "derive_call_us": _per_call_us(lambda: lean.derive(p), 200),
        "derive_cached_us": _per_call_us(lambda: derive_for(model, p), 200),
        "tip_slopes_mode_cache_us": _per_call_us(
            lambda: club_modes(dataclasses.replace(club, EI=1.0)).tip_slope, 100),
        "tip_slopes_shared_ei_us": _per_call_us(lambda: impact._tip_slopes.__wrapped__(club), 100),  # noqa: SLF001
        "tip_slopes_cached_us": _per_call_us(lambda: impact._tip_slopes(club), 200),  # noqa: SLF001
        "mode_solve_ms": 1e-3 * _per_call_us(
            lambda: club_modes(dataclasses.replace(club, EI=club.EI * (1 + 1e-9 * next(fresh)))), 1, 3),
        "buffered_build_us": _per_call_us(lambda: BufferedFunction(fn), 20),
        "map_build_ms": 1e-3 * _per_call_us(lambda: fn.map(2 + next(fresh)), 1, 3),
    }


def _numpy_rk4_ms(subject: Subject, n_steps: int, repeats: int) -> float:
    """The yardstick: classical RK4 in numpy, each stage one call of ``Model.f``."""
    model, p = model_for(subject), parameter_vector(subject)
    U = stage_inputs(subject.torque, None, 0.0, 1e-4, n_steps)
    f, h = model.f, 1e-4

    def loop() -> None:
        x = initial_state(subject)
        for k in range(n_steps):
            u0, u1, u2 = U[:, 3 * k], U[:, 3 * k + 1], U[:, 3 * k + 2]
            k1 = np.asarray(f(x, u0, p)).ravel()
            k2 = np.asarray(f(x + h / 2 * k1, u1, p)).ravel()
            k3 = np.asarray(f(x + h / 2 * k2, u1, p)).ravel()
            k4 = np.asarray(f(x + h * k3, u2, p)).ravel()
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    return _median_ms(loop, repeats)


def stiffened(subject: Subject) -> Subject:
    """The subject with its club's centrifugal stiffening switched on."""
    return dataclasses.replace(subject, club=dataclasses.replace(subject.club, geometric_stiffening=True))


def run_benchmark(repeats: int = 20) -> dict:
    """Time the routes; returns the figures and ratios as a dict (milliseconds)."""
    load0 = os.getloadavg()[0]
    subject = load_subject("H1")
    shafts = {"paper": subject, "stiffened": stiffened(subject)}
    has_cc = find_compiler() is not None
    out: dict = {"subject": "H1", "cpu": cpu_name(), "isa": cpu_isa(), "cpu_vector_isa": cpu_vector_isa(),
                 "cpu_count": os.cpu_count(), "dt_s": 1e-4, "repeats": repeats}  # fmt: skip
    ref = simulate(subject)
    n_steps = int(ref.impact_time / 1e-4) + 1
    out["steps_to_impact"] = n_steps
    out["numpy_rk4_loop_ms"] = _numpy_rk4_ms(subject, n_steps, max(1, repeats // 10))
    for key, s in shafts.items():
        suffix = "" if key == "paper" else "_stiffened"
        model = model_for(s)
        lean, _ = derive_for(model, parameter_vector(s))
        out[f"step_ops{suffix}"] = lean.step.n_instructions()
        out[f"model_step_ops{suffix}"] = model.step.n_instructions()
        vm = _medians_ms(lambda s=s: simulate(s, backend="vm"), repeats)
        out[f"swing_vm_ms{suffix}"], out[f"swing_vm_cpu_ms{suffix}"] = vm
        compiled = (None, None)
        if has_cc:
            compiled = _medians_ms(lambda s=s: simulate(s, backend="compiled"), repeats)
        out[f"swing_compiled_ms{suffix}"], out[f"swing_compiled_cpu_ms{suffix}"] = compiled
        full = (n_steps // CHUNK) * CHUNK
        out[f"casadi_t_wall_vm_ms{suffix}"] = _casadi_wall_ms(s, "vm", full, repeats) * n_steps / full
        out[f"casadi_t_wall_compiled_ms{suffix}"] = (
            _casadi_wall_ms(s, "compiled", full, repeats) * n_steps / full if has_cc else None
        )
        out[f"kernel_c_ms{suffix}"] = _kernel_ms(s, n_steps, repeats) if has_cc else None
        out[f"ratio_swing_over_kernel_cpu{suffix}"] = (
            _swing_over_kernel(s, n_steps, 5 * repeats) if has_cc else None
        )
    model, p = model_for(subject), parameter_vector(subject)
    U = stage_inputs(subject.torque, None, 0.0, 1e-4, n_steps)

    def python_loop() -> None:
        x = initial_state(subject)
        for k in range(n_steps):
            x = model.step(x, U[:, 3 * k : 3 * k + 3], p, 1e-4)

    out["swing_python_loop_ms"] = _median_ms(python_loop, max(3, repeats // 5))
    out["overheads"] = _overheads(subject, has_cc)
    base = out["numpy_rk4_loop_ms"]
    out["ratio_numpy_loop_over_vm"] = base / out["swing_vm_ms"]
    out["ratio_numpy_loop_over_compiled"] = base / out["swing_compiled_ms"] if has_cc else None
    out["ratio_vm_over_compiled"] = out["swing_vm_ms"] / out["swing_compiled_ms"] if has_cc else None
    out["ratio_stiffened_over_paper_compiled"] = (
        out["swing_compiled_ms_stiffened"] / out["swing_compiled_ms"] if has_cc else None
    )
    out["ratio_stiffened_over_paper_vm"] = out["swing_vm_ms_stiffened"] / out["swing_vm_ms"]
    out["loadavg_before_after"] = [load0, os.getloadavg()[0]]
    out["reference_gauge_ms"] = 1e3 * REFERENCE_GAUGE_S
    for backend, goal_ms in SWING_GOALS_MS.items():
        raw = out[f"swing_{backend}_ms"]
        out[f"goal_swing_{backend}"] = (
            None if raw is None else goal_verdict(raw / 1e3, goal_ms / 1e3, base / 1e3)
        )
    return out


def format_report(r: dict) -> str:
    """The benchmark as readable text."""

    def ms(v: float | None) -> str:
        return "   n/a (no C compiler)" if v is None else f"{v:10.3f} ms"

    lines = [
        f"One H1 swing to impact: {r['steps_to_impact']} RK4 steps of {r['dt_s']:g} s "
        f"(median of {r['repeats']} runs, graph built beforehand) on {r['cpu']} "
        f"({r['cpu_count']} CPUs, {r['isa']}: {r['cpu_vector_isa']}), load average "
        f"{r['loadavg_before_after'][0]:.2f} -> {r['loadavg_before_after'][1]:.2f}; gauge (numpy RK4 "
        f"loop, below) {r['numpy_rk4_loop_ms']:.0f} ms, reference machine {r['reference_gauge_ms']:.0f} ms; "
        f"ratios are {RATIO_CONVENTION}; absolute times vary 2-3x between machines",
        f"  one RK4 step: {r['step_ops']} ops (the model's own {r['model_step_ops']}); stiffened "
        f"{r['step_ops_stiffened']} ({r['model_step_ops_stiffened']})",
        "                          Python wall (simulate)   its CPU time    CasADi t_wall (integration)"
        "   lane kernel C",
    ]
    for suffix, label in (("", "paper's shaft"), ("_stiffened", "stiffened shaft")):
        lines += [
            f"  {label}",
            f"    CasADi VM           {ms(r['swing_vm_ms' + suffix])}          "
            f"{ms(r['swing_vm_cpu_ms' + suffix])}  {ms(r['casadi_t_wall_vm_ms' + suffix])}",
            f"    compiled C (-O3)    {ms(r['swing_compiled_ms' + suffix])}          "
            f"{ms(r['swing_compiled_cpu_ms' + suffix])}  {ms(r['casadi_t_wall_compiled_ms' + suffix])}"
            f"  {ms(r['kernel_c_ms' + suffix])}",
        ]
        if r["ratio_swing_over_kernel_cpu" + suffix] is not None:
            ratio = r["ratio_swing_over_kernel_cpu" + suffix]
            lines.append(f"    compiled swing / its kernel (CPU time, paired): {ratio:.2f} "
                         f"(goal <= {SWING_OVER_KERNEL_GOAL:g})")
    lines += [
        f"  yardsticks: numpy RK4 loop over Model.f {ms(r['numpy_rk4_loop_ms'])}, "
        f"Python loop of RK4 step calls {ms(r['swing_python_loop_ms'])}",
        f"  ratios: numpy loop / VM = {r['ratio_numpy_loop_over_vm']:.0f}x"
        + (
            f", numpy loop / compiled = {r['ratio_numpy_loop_over_compiled']:.0f}x, VM / compiled = "
            f"{r['ratio_vm_over_compiled']:.1f}x, stiffened / paper compiled = "
            f"{r['ratio_stiffened_over_paper_compiled']:.2f}x"
            if r["ratio_vm_over_compiled"]
            else ""
        ),
    ]
    o = r["overheads"]
    lines += [
        "  per-call costs behind the engine's design choices (read against the swings above):",
        f"    cache key: a Model hashed by its fields {o['model_hash_fields_us']:.2f} us, by identity "
        f"{o['model_hash_identity_us']:.2f} us; lean derive: one call {o['derive_call_us']:.1f} us, "
        f"cached per swing {o['derive_cached_us']:.1f} us",
        f"    tip slopes: through the mode cache {o['tip_slopes_mode_cache_us']:.1f} us, shared across "
        f"EI {o['tip_slopes_shared_ei_us']:.1f} us, cached per club {o['tip_slopes_cached_us']:.1f} us; "
        f"a new EI's mode solve {o['mode_solve_ms']:.1f} ms",
        f"    binding a BufferedFunction {o['buffered_build_us']:.0f} us; mapping the chunk Function "
        f"over a new lane count {o['map_build_ms']:.1f} ms",
    ]
    for backend, goal_ms in SWING_GOALS_MS.items():
        v = r[f"goal_swing_{backend}"]
        if v is not None:
            lines.append(
                f"  goal: {backend} swing <= {goal_ms:g} ms on the reference machine (gauge "
                f"{r['reference_gauge_ms']:.0f} ms): {'met' if v['met'] else 'NOT met'} "
                f"({1e3 * v['raw_s']:.3f} ms raw, {1e3 * v['normalised_s']:.3f} ms scaled)"
            )
    return "\n".join(lines)
