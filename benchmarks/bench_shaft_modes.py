"""Convergence of the swing in the number of assumed modes, with and without stiffening.

For R (H1's 25 N m trapezoid, as R.toml) and H1, the swing to impact with n = 1..6 modes, the
paper's linear shaft (``geometric_stiffening = false``) and the stiffened one (``true``): head
speed, tip deflection at impact and wrist angle beta at impact, and their change from n = 6.

Shaft damping is off in every mode, since a club file's ``mode_damping_n_s_m`` holds one value
per mode and the robot's Table 1 gives two: with it off the comparison across n changes the
truncation alone (issue 12's chain comparison was made the same way). ``--dt`` halves the step
to show that the figures are the truncation's, not RK4's.

The swing's wall time is a timing: it comes with the CPU, its ISA, the load average and the
gauge (``benchmark.machine_info``) and as numpy loop / this; ``--json`` gives
``{"machine": ..., "rows": [...]}``.

Run: ``python benchmarks/bench_shaft_modes.py [--subjects R H1] [--dt 1e-4] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from dataclasses import replace

from golfswing_ocp.benchmark import format_machine, machine_info
from golfswing_ocp.params import MAX_MODES, load_subject
from golfswing_ocp.simulate import simulate
from golfswing_ocp.stepsize import AccuracyWarning


def swing(name: str, n: int, stiffening: bool, dt: float | None) -> dict:
    s = load_subject(name)
    club = replace(s.club, modes=n, d=(0.0,) * n, geometric_stiffening=stiffening)
    subject = replace(s, club=club)
    simulate(subject, dt=dt)  # builds (and caches) the graph of n modes: not timed
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", AccuracyWarning)
        t0 = time.perf_counter()
        r = simulate(subject, dt=dt)
        wall = time.perf_counter() - t0
    s = r.summary()
    return {
        "subject": name,
        "stiffening": stiffening,
        "n_modes": n,
        "head_speed_m_s": s["head_speed_m_s"],
        "tip_deflection_impact_mm": 1e3 * s["tip_deflection_impact_m"],
        "beta_impact_deg": s["beta_impact_deg"],
        "omega_max_rad_s": float(r.omega[-1]),
        "swing_s": wall,
        "step_warnings": len(caught),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", nargs="+", default=["R", "H1"])
    ap.add_argument("--dt", type=float, default=None, help="RK4 step (default: the subject's dt_s)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    machine = machine_info()
    if not args.json:
        print(format_machine(machine), flush=True)
    rows = [
        swing(name, n, stiff, args.dt)
        for name in args.subjects
        for stiff in (False, True)
        for n in range(1, MAX_MODES + 1)
    ]
    ref = {(r["subject"], r["stiffening"]): r for r in rows if r["n_modes"] == MAX_MODES}
    for r in rows:
        base = ref[r["subject"], r["stiffening"]]
        r["d_head_speed_m_s"] = r["head_speed_m_s"] - base["head_speed_m_s"]
        r["d_tip_mm"] = r["tip_deflection_impact_mm"] - base["tip_deflection_impact_mm"]
        r["d_beta_deg"] = r["beta_impact_deg"] - base["beta_impact_deg"]
        r["swing_ratio_numpy_loop_over_this"] = machine["numpy_gauge_s"] / r["swing_s"]
    if args.json:
        print(json.dumps({"machine": machine, "rows": rows}, indent=2))
        return
    dt = f"dt = {args.dt:g} s" if args.dt else "the subjects' dt_s"
    print(f"swing to impact against the number of modes (shaft damping off, {dt}); d = change from n = 6")
    print("| subject | stiffening | n | head m/s | d head | tip@impact mm | d tip | beta@impact deg | d beta "
          "| omega_n rad/s | swing s | numpy loop / swing |")  # fmt: skip
    print("|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|")
    for r in rows:
        warn = " (step warning)" if r["step_warnings"] else ""
        print(
            f"| {r['subject']} | {'on' if r['stiffening'] else 'off'} | {r['n_modes']} | "
            f"{r['head_speed_m_s']:.4f} | {r['d_head_speed_m_s']:+.4f} | "
            f"{r['tip_deflection_impact_mm']:.2f} | {r['d_tip_mm']:+.2f} | "
            f"{r['beta_impact_deg']:.3f} | {r['d_beta_deg']:+.3f} | "
            f"{r['omega_max_rad_s']:.0f} | {r['swing_s']:.2f}{warn} | "
            f"{r['swing_ratio_numpy_loop_over_this']:.0f} |"
        )


if __name__ == "__main__":
    main()
