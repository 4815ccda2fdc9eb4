"""Benchmark: identify c, d1, d2 from one 0.3 s, 1 kHz swing log (goal: <= 2 s on the reference machine).

Prints Python wall time beside CasADi's own t_wall (summed over the mapped interval Jacobians
and the rollouts), for the CasADi VM and for the compiled (C, -O3, cached) backend, the first
fit (which builds, and compiles or loads the cached library) and a fit of a shorter log (no new
compile: one library per settings serves every length), and the ring-down fit of the real
recording when ../shared/data/ringdown is present. First the CPU, its ISA, the load average and
the gauge (``benchmark.machine_info``); each fit's wall time also as numpy loop / this, and the
goal judged on the wall time scaled to the reference machine's gauge (raw and scaled printed).

    python benchmarks/bench_identify.py [--repeat N] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from golfswing_ocp.benchmark import format_machine, goal_verdict, machine_info
from golfswing_ocp.fit_statistics import quadratic_form_quantised, rounding_error_covariance
from golfswing_ocp.identify import identify_swing, load_identify_settings
from golfswing_ocp.identify_synthetic import load_synthetic_settings, synthetic_log, synthetic_swing_log
from golfswing_ocp.logs import read_log
from golfswing_ocp.ringdown import identify_ringdown, load_ringdown_settings

GOAL_S = 2.0  # issue 11: one fit of a 0.3 s log
WARM_GOAL_S = 0.5  # issue 22: the same log, compiled, in a warm process (wall time)
LONG_GOAL_S, LONG_SAMPLES = 10.0, 20_000  # issue 22: a log of 20,000 samples or more
LONG_RATE_HZ = 80_000.0  # the swing sampled at 80 kHz (~24,700 samples), one RK4 step per sample
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "ringdown" / "emptybox5cm_1.csv"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON document")
    args = ap.parse_args()
    machine = machine_info()
    gauge = machine["numpy_gauge_s"]
    report: dict = {"machine": machine, "goal_s": GOAL_S}

    def say(text: str) -> None:  # --json: stdout is one document, nothing else
        if not args.json:
            print(text, flush=True)

    say(format_machine(machine))
    cfg = load_synthetic_settings()
    settings = load_identify_settings()
    cols, meta = synthetic_swing_log(cfg.subject, cfg.swing_truth, cfg.sensor, np.random.default_rng(1))
    log = synthetic_log(cols, meta)
    short = synthetic_log({k: v[: log.n * 2 // 3] for k, v in cols.items()}, meta)
    say(
        f"log: {log.n} samples at {log.sample_rate_hz:g} Hz ({log.t[-1]:.3f} s), channels "
        f"{', '.join(c for c in log.columns if c != 't')}; estimating {', '.join(settings.params)}"
    )
    for backend in ("vm", "compiled"):
        t0 = time.perf_counter()
        identify_swing(log, settings, backend=backend)  # build (and compile) once
        first = time.perf_counter() - t0
        # the compiled backend builds one interval per settings, for any log length, and keeps
        # it on disk: a second log length, or another process, loads it instead of compiling
        t0 = time.perf_counter()
        identify_swing(short, settings, backend=backend)
        other = time.perf_counter() - t0
        built = "graph build" + (" + C compile or disk cache" if backend == "compiled" else "")
        say(f"{backend:>8}: first fit {first:.2f} s ({built}), then a {short.n}-sample log {other:.2f} s")
        walls, casadi, iters = [], [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            fit = identify_swing(log, settings, backend=backend)
            walls.append(time.perf_counter() - t0)
            casadi.append(fit.casadi_t_wall_s)
            iters.append(fit.iterations)
        w, c = statistics.median(walls), statistics.median(casadi)
        v = goal_verdict(w, GOAL_S, gauge)
        report[backend] = {"first_fit_s": first, "short_log_fit_s": other, "casadi_t_wall_s": c,
                           "iterations": iters[-1], "evaluations": fit.meta["n_evaluations"],
                           "wall": v}  # fmt: skip
        say(
            f"{backend:>8}: Python wall {w:.3f} s (min {min(walls):.3f}; numpy loop / this "
            f"{v['ratio_to_gauge']:.2f}), CasADi t_wall {c:.3f} s ({100 * c / w:.0f} %), {iters[-1]} "
            f"iterations, {fit.meta['n_evaluations']} evaluations, goal {GOAL_S:g} s on the reference "
            f"machine: {'met' if v['met'] else 'NOT met'} (scaled {v['normalised_s']:.3f} s)"
        )
    warm = report["compiled"]["wall"]
    report["compiled"]["goal_warm_met"] = warm["normalised_s"] <= WARM_GOAL_S
    say(f"compiled, warm process: goal <= {WARM_GOAL_S:g} s scaled: "
        f"{'met' if report['compiled']['goal_warm_met'] else 'NOT met'}")  # fmt: skip
    report["long_log"] = _long_log(say, cfg, settings, gauge)
    report["rounding_kernel"] = _rounding_kernel(say)
    if REAL.is_file():
        rlog = read_log(REAL)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            rfit = identify_ringdown(rlog, load_ringdown_settings())
        ring = time.perf_counter() - t0
        report["ringdown_s"], report["ringdown_ratio_to_gauge"] = ring, gauge / ring
        say(
            f"ring-down of {REAL.name} ({rlog.n} samples, resampled): {ring:.3f} s (numpy loop / this "
            f"{gauge / ring:.1f}), f = {', '.join(f'{f:.4f}' for f in rfit.frequencies_hz)} Hz"
        )
    if args.json:
        print(json.dumps(report, indent=1))


def _long_log(say, cfg, settings, gauge: float) -> dict:
    """A long log: the synthetic swing sampled at :data:`LONG_RATE_HZ` (simulated at half the
    sample period), fitted with one RK4 step per sample (the 1e-4 s step of a 1 kHz log's 10
    substeps is coarser than such a log's period) on the compiled backend, twice (the first
    builds its interval)."""
    sensor = replace(cfg.sensor, sample_rate_hz=LONG_RATE_HZ)
    cols, meta = synthetic_swing_log(cfg.subject, cfg.swing_truth, sensor, np.random.default_rng(1),
                                     dt=0.5 / LONG_RATE_HZ)  # fmt: skip
    log = synthetic_log(cols, meta)
    assert log.n >= LONG_SAMPLES, log.n
    long_settings = replace(settings, substeps=1, max_samples=max(settings.max_samples, log.n))
    identify_swing(log, long_settings, backend="compiled")
    t0 = time.perf_counter()
    fit = identify_swing(log, long_settings, backend="compiled")
    wall = time.perf_counter() - t0
    v = goal_verdict(wall, LONG_GOAL_S, gauge)
    verdict = "met" if v["met"] else "NOT met"
    say(f"a {log.n:,}-sample log ({LONG_RATE_HZ / 1e3:g} kHz, 1 substep), compiled: Python wall "
        f"{wall:.2f} s, CasADi {fit.casadi_t_wall_s:.2f} s, numpy loop / this {v['ratio_to_gauge']:.2f}; "
        f"goal {LONG_GOAL_S:g} s: {verdict} (scaled {v['normalised_s']:.2f} s)")  # fmt: skip
    return {"samples": log.n, "wall": v, "casadi_t_wall_s": fit.casadi_t_wall_s,
            "estimates": fit.estimates}  # fmt: skip


def _rounding_kernel(say, n: int = 20_000, p: int = 4, block: int = 1024) -> dict:
    """The rounding-error contraction ``A^T Omega A`` of one ``n``-sample channel: the sorted
    O(n log n) form the fit uses, against the dense O(n^2) form built in row blocks (the
    reference route, as the fit computed it before issue 22), with their largest difference."""
    rng = np.random.default_rng(0)
    q = 2 * np.pi / 9000  # an encoder of 9,000 counts a turn
    x = np.cumsum(rng.uniform(0, 3 * q, n))
    A = rng.standard_normal((n, p))
    t0 = time.perf_counter()
    fast = quadratic_form_quantised(A, x, q)
    t_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    dense = np.zeros((p, p))
    for i in range(0, n, block):
        dense += A[i : i + block].T @ (rounding_error_covariance(x[i : i + block], x, q) @ A)
    t_dense = time.perf_counter() - t0
    rel = float(np.max(np.abs(fast - dense)) / np.max(np.abs(dense)))
    say(f"rounding-error contraction, {n:,} samples x {p} columns: sorted {1e3 * t_fast:.1f} ms, dense "
        f"O(n^2) {t_dense:.2f} s ({t_dense / t_fast:,.0f}x), largest difference {rel:.1e}")  # fmt: skip
    return {"n": n, "sorted_s": t_fast, "dense_s": t_dense, "max_rel_difference": rel}


if __name__ == "__main__":
    main()
