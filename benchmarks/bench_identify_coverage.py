"""Benchmark: do the swing fit's 95 % intervals contain the truth on logs like a real robot's?

Logs as issue 11 describes the foreign ones, made with the project's generator
(``identify_synthetic.synthetic_swing_log``): robot R open loop under a 22 N m trapezoid,
damping truths drawn per seed (c 0.015-0.06, d1 0.1-0.5, d2 0.2-0.8), angles rounded to the
nearest of 51,200 and 9,000 counts/rev with a random zero offset within +-1 count and no other
angle noise, white force noise of 0.05 N, the quantiser not stated (``angle_quantiser:
unknown``). Cases:

- ``round-averaged``: force samples are period means (``force_sampling: averaged``);
- ``round-point``: point samples (``force_sampling: point``);
- ``stiffened-3modes``: as ``round-averaged`` on the stiffened three-mode club
  (``problems/R_stiffened_3modes.toml``), fitting c, d1, d2, d3 (d3's truth 0.2-0.8 too);
- ``aero``: as ``round-averaged`` on the robot's club with air drag (``problems/R_aero.toml``,
  issue 21), the shaft's drag coefficient's truth drawn in 1.2-2.0 (the plate C_d range of
  ``club_robot_aero.toml``), fitted with the drag in the fit's graph: c, d1, d2 and cd;
- ``aero-nodrag``: the same logs fitted with the model without the drag (``R_stiffened``: the
  same robot and club without ``[shaft.aero]``, ``identify_swing(..., subject=...)``), c, d1, d2:
  the bias study, whose ``median bias`` column is the median of (estimate - truth) / truth;
- ``closed-loop``: the C loop's log, noise-free and quantised by its floor counters, made by the
  Python closed loop that the C loop equals to 1e-9 (``impedance.emulate`` of R emulating H1,
  ``codegen.emulation_log_columns``), with a random zero offset within +-1 count per seed (its
  truth is R's Table 1 damping).

The open-loop logs are simulated at ``[swing] log_dt_s`` of ``problems/identify_synthetic.toml``
(1e-5 s), ten times finer than the fit's RK4, so the fit meets a model error as on a robot. For
each case it prints the hits per parameter (the truth inside a 95 % interval that is also
reported identifiable: a covered interval flagged unidentifiable is no hit), the unidentifiable
verdicts, the rms of (estimate - truth) / se, the median interval width (hi/lo), the median
relative bias (estimate - truth) / truth and the fit time. After the closed-loop case it fits two
single logs with zero offsets and ``angle_quantiser: floor`` stated, as the C harness knows them:
the README's log (``golfswing codegen H1 --out gs --build; gs/gs_sil --log sil.csv``, the C
loop's 450 ticks to 0.45 s, which run on past the ball; a cached build of the same sources, so it
needs a C compiler), the one whose numbers README.md and docs/identify.md quote; and the Python
closed loop's log, which ends at the ball (387 rows, the same rows as the first 387 of sil.csv),
the closed-loop case's log without the offsets. The closed loop's logs state the driver's gains
and rate (``logs.DRIVER_KEYS``), so that the fit models the driver's torque inside each period;
the README's log is fitted as the C loop writes it today and with those three header lines added.
Goal (issues 11, 20): c and d1 covered in >= 90 % of the logs of every case, the higher modes'
damping d2, d3 too or flagged unidentifiable. ``aero-nodrag`` is a study, not a case with a goal:
a model without the drag is expected to miss (its line says ``bias study``).

    python benchmarks/bench_identify_coverage.py [--seeds 50] [--cases round-averaged,...]
        [--backend vm|compiled] [--first-seed 0]    (cases: see CASES)
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from golfswing_ocp.cbuild import CompilerMissing
from golfswing_ocp.codegen import cached_build, emulation_log_columns
from golfswing_ocp.identify import identify_swing, load_identify_settings
from golfswing_ocp.identify_synthetic import load_synthetic_settings, synthetic_log, synthetic_swing_log
from golfswing_ocp.impedance import emulate, load_impedance_config
from golfswing_ocp.logs import Log, read_log
from golfswing_ocp.params import load_subject

PARAMS = ("c", "d1", "d2")
CASES = ("round-averaged", "round-point", "stiffened-3modes", "aero", "aero-nodrag", "closed-loop")
#: each case's subject (the closed loop's robot is R), the truths its logs draw and the
#: parameters the fit estimates (default: PARAMS for both)
CASE_SUBJECT = {"stiffened-3modes": "R_stiffened_3modes", "aero": "R_aero", "aero-nodrag": "R_aero"}
CASE_TRUTH = {"stiffened-3modes": ("c", "d1", "d2", "d3"), "aero": ("c", "d1", "d2", "cd"),
              "aero-nodrag": ("c", "d1", "d2", "cd")}  # fmt: skip
CASE_PARAMS = {"stiffened-3modes": ("c", "d1", "d2", "d3"), "aero": ("c", "d1", "d2", "cd")}
#: the model a case fits with, where it is not the log's subject (the bias study: no drag)
CASE_FIT_SUBJECT = {"aero-nodrag": "R_stiffened"}
#: the cases that measure a bias rather than hold a goal
STUDIES = ("aero-nodrag",)
GOAL = 0.90
#: the foreign logs' damping truths (issue 11) and their force noise; the drag coefficient's is
#: the flat plate's range of club_robot_aero.toml (Hoerner 1965; issue 21: 1.2-2.0)
TRUTH_RANGE = {"c": (0.015, 0.06), "d1": (0.1, 0.5), "d2": (0.2, 0.8), "d3": (0.2, 0.8), "cd": (1.2, 2.0)}
FORCE_SIGMA_N = 0.05
TORQUE_N_M = 22.0


def open_loop_log(cfg, subject, params, sampling: str, rng: np.random.Generator):
    truth = {k: float(rng.uniform(*TRUTH_RANGE[k])) for k in params}
    sensor = replace(
        cfg.sensor, angle_quantiser="round", angle_offset_counts=tuple(rng.uniform(-1, 1, 2)),
        force_noise_sigma_n=FORCE_SIGMA_N, load_cell_noise_sigma_n=FORCE_SIGMA_N, force_sampling=sampling,
    )  # fmt: skip
    torque = subject.torque.scaled(TORQUE_N_M)
    cols, meta = synthetic_swing_log(subject, truth, sensor, rng, torque=torque, dt=cfg.log_dt)
    return synthetic_log(cols, meta), truth


def closed_loop_log(rng: np.random.Generator | None, golfer, robot, config, driver: bool = True):
    """The closed loop's log; with ``rng`` None its own (zero offsets, the floor counters stated);
    ``driver``: with the driver's keys (:data:`~golfswing_ocp.logs.DRIVER_KEYS`)."""
    offsets = (0.0, 0.0) if rng is None else tuple(rng.uniform(-1, 1, 2))
    sensors = replace(config.sensors, angle_offset_counts=offsets)
    config = replace(config, sensors=sensors)
    run = emulate(golfer, robot, config, rng=None)
    cols = emulation_log_columns(run, config, robot)
    meta = {
        "subject": robot.name, "sample_rate_hz": sensors.sample_rate_hz, "b_m": sensors.lever_arm_b_m,
        "ms_kg": robot.club.ms, "theta_counts_per_rev": sensors.resolver_counts_per_rev,
        "beta_counts_per_rev": sensors.encoder_counts_per_rev, "tau1_sampling": "averaged",
        "angle_quantiser": "unknown" if rng is not None else "floor",
    }  # fmt: skip
    if driver:
        # what the fit needs to model the driver's torque inside each period (logs.DRIVER_KEYS)
        meta |= {"driver_kp_n_m_s_rad": config.driver.kp, "driver_ki_n_m_rad": config.driver.ki,
                 "driver_rate_hz": 1.0 / robot.swing.dt}  # fmt: skip
    truth = {"c": robot.wrist.c, "d1": robot.club.d[0], "d2": robot.club.d[1]}
    return synthetic_log(cols, meta), truth


def run_case(case: str, seeds: int, backend: str, first: int = 0) -> dict:
    cfg = load_synthetic_settings()
    params = CASE_PARAMS.get(case, PARAMS)
    settings = load_identify_settings().with_params(params)
    subject = load_subject(CASE_SUBJECT[case]) if case in CASE_SUBJECT else cfg.subject
    model = load_subject(CASE_FIT_SUBJECT[case]) if case in CASE_FIT_SUBJECT else None
    if case == "closed-loop":
        golfer, robot, config = load_subject("H1"), load_subject("R"), load_impedance_config("impedance_R")
    hits = dict.fromkeys(params, 0)
    unident = dict.fromkeys(params, 0)
    z2 = {k: [] for k in params}
    width = {k: [] for k in params}
    bias = {k: [] for k in params}
    times, warned = [], 0
    for seed in range(first, first + seeds):
        rng = np.random.default_rng(1000 + seed)
        if case == "closed-loop":
            log, truth = closed_loop_log(rng, golfer, robot, config)
        else:
            sampling = "point" if case == "round-point" else "averaged"
            log, truth = open_loop_log(cfg, subject, CASE_TRUTH.get(case, params), sampling, rng)
        t0 = time.perf_counter()
        fit = identify_swing(log, settings, backend=backend, subject=model)
        times.append(time.perf_counter() - t0)
        warned += bool(fit.warnings)
        for k in params:
            bias[k].append(fit.fit_values[k] / truth[k] - 1.0)
            if k in fit.unidentifiable:
                unident[k] += 1
                continue
            lo, hi = fit.ci95[k]
            hits[k] += lo <= truth[k] <= hi
            se_log = fit.std_errors[k] / fit.fit_values[k]
            z2[k].append((math.log(fit.fit_values[k] / truth[k]) / se_log) ** 2)
            width[k].append(hi / lo)
    return {
        "params": params, "hits": hits, "unident": unident, "z2": z2, "width": width, "bias": bias,
        "times": times, "warned": warned,
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first..first+seeds-1 (split a run)")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--backend", choices=("vm", "compiled"), default="vm")
    args = ap.parse_args()
    settings = load_identify_settings()
    print(f"{args.seeds} logs per case, {int(100 * settings.confidence)} % intervals, backend {args.backend}")
    print(
        f"{'case':<15} {'param':<5} {'hits':>7} {'unident':>8} {'rate':>6} {'rms z':>6} "
        f"{'median hi/lo':>12} {'median bias':>11}  goal"
    )
    all_met = True
    for case in args.cases.split(","):
        t0 = time.perf_counter()
        res = run_case(case, args.seeds, args.backend, args.first_seed)
        for k in res["params"]:
            n_id = args.seeds - res["unident"][k]
            # covered and identifiable, or (the higher modes only) flagged unidentifiable
            good = res["hits"][k] + (res["unident"][k] if k in ("d2", "d3") else 0)
            rate = good / args.seeds
            met = rate >= GOAL
            all_met &= met or case in STUDIES
            rms = math.sqrt(statistics.fmean(res["z2"][k])) if res["z2"][k] else float("nan")
            wid = statistics.median(res["width"][k]) if res["width"][k] else float("nan")
            verdict = "bias study" if case in STUDIES else "met" if met else "NOT met"
            print(
                f"{case:<15} {k:<5} {res['hits'][k]:>3}/{n_id:<3} {res['unident'][k]:>8} {rate:>6.2f} "
                f"{rms:>6.2f} {wid:>12.5g} {statistics.median(res['bias'][k]):>+11.3%}  {verdict}"
            )
        print(
            f"{case:<15} fit time median {statistics.median(res['times']):.2f} s, logs with a warning "
            f"{res['warned']}/{args.seeds}, case wall {time.perf_counter() - t0:.0f} s"
        )
    verdict = "met" if all_met else "NOT met"
    print(f"goal (>= {GOAL:.0%} per parameter and case, the studies aside): {verdict}")
    if "closed-loop" in args.cases:
        # single logs, not cases: the C loop's own, as its harness writes it (floor counters,
        # zero offsets known), where the error that remains is the model's, not the counters'
        golfer, robot, config = load_subject("H1"), load_subject("R"), load_impedance_config("impedance_R")
        truth = {"c": robot.wrist.c, "d1": robot.club.d[0], "d2": robot.club.d[1]}
        with tempfile.TemporaryDirectory() as tmp:
            try:
                log = readme_log(golfer, robot, Path(tmp))
            except CompilerMissing as exc:
                print(f"the README's log (gs/gs_sil --log sil.csv): not made, {exc}")
            else:
                title = "the README's log (gs/gs_sil --log sil.csv, 450 ticks)"
                print_fit(title, log, truth, settings, args.backend)
                # the same log with the three header lines the C loop must add (logs.DRIVER_KEYS)
                title = "the README's log with the driver's keys in its header"
                print_fit(title, with_driver_keys(log, robot, config), truth, settings, args.backend)
        log, _ = closed_loop_log(None, golfer, robot, config)
        title = f"the Python closed loop's log, to the ball ({log.n} rows)"
        print_fit(title, log, truth, settings, args.backend)


def readme_log(golfer, robot, directory: Path) -> Log:
    """The log of the README's command (``golfswing codegen H1 --out gs --build; gs/gs_sil --log
    sil.csv``), from a cached build of the same generated sources."""
    built = cached_build(golfer, robot)
    path = directory / "sil.csv"
    subprocess.run([str(built.sil), "--log", str(path)], cwd=directory, check=True, capture_output=True)
    return read_log(path)


def with_driver_keys(log: Log, robot, config) -> Log:
    """``log`` with the driver's gains and rate in its header (what ``gs_log.c`` must write)."""
    meta = dict(log.meta) | {
        "driver_kp_n_m_s_rad": config.driver.kp, "driver_ki_n_m_rad": config.driver.ki,
        "driver_rate_hz": 1.0 / robot.swing.dt,
    }  # fmt: skip
    return synthetic_log(dict(log.columns), meta)


def print_fit(title: str, log: Log, truth: dict[str, float], settings, backend: str) -> None:
    """One log's fit: each estimate, its interval and its z against the truth."""
    fit = identify_swing(log, settings, backend=backend)
    print(f"{title}, angle_quantiser: {log.angle_quantiser}, zero offsets:")
    for k in PARAMS:
        lo, hi = fit.ci95[k]
        z = math.log(fit.fit_values[k] / truth[k]) / (fit.std_errors[k] / fit.fit_values[k])
        print(
            f"  {k:<3} {fit.fit_values[k]:.6g} [{lo:.6g}, {hi:.6g}] truth {truth[k]:.5g}: "
            f"z {z:+.2f}, {'covered' if lo <= truth[k] <= hi else 'MISSED'}"
        )
    print(f"  warnings: {', '.join(sorted({w['kind'] + ' ' + str(w['channel']) for w in fit.warnings}))}")


if __name__ == "__main__":
    main()
