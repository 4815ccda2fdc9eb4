"""Regenerate the synthetic logs in data/ through the library (simulator + sensor models).

Run from anywhere: ``python data/regenerate.py`` (writes the logs that differ beyond round-off)
or ``python data/regenerate.py --check`` (exit 1 unless every log in data/ is reproduced within
round-off; tests/test_identify.py runs this). Writing leaves a log that ``--check`` finds the
same untouched, so that regenerating on another CPU, whose last digits differ, changes no
tracked file; a log that differs beyond the tolerance, or is missing, is written whole. The
true values and noise settings come from ``problems/identify_synthetic.toml``; each log records
its true parameters in its metadata.

What ``--check`` compares, and why not byte for byte: the logs come out of thousands of RK4
steps and the sensor models, so their last digits depend on the machine's SIMD paths (numpy's
AVX-512 and AVX2 kernels round differently) and on library versions. With numpy's AVX-512
kernels off (``NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR"``, as on an AVX2-only
machine) the force channels differ from the shipped ones by up to 2.9e-12 N (scale 148 N), the
ring-down ``tip_accel`` by 4.7e-13 m/s^2 (scale 15 m/s^2): about 2e-14 of each channel's scale.
So the check parses both logs with the log reader and asks for

- the same metadata keys (a key added to the generator and to the shipped logs passes) and the
  same column names, in the same order, with the same number of rows;
- each value of a channel within ``REL_TOL`` (1e-9) times that channel's scale (its largest
  magnitude in the shipped log): 5e4 times the round-off above. That is more than 1e6 times
  below the noise the logs state (0.2 N on TX, TY, 0.5 N on Fn, 0.05 m/s^2 on tip_accel) and
  1e4 times below one count of the angle counters, so a change of seed, noise, truth or model
  still fails;
- a numeric metadata value within ``REL_TOL`` of the shipped one (``impact_time_s`` and the
  ring-down's true frequencies are computed), any other value as the same text.

A quantised angle could in principle flip by one count where the simulated angle lies within
round-off (about 1e-13 rad) of a count's edge: with 51,200 counts/rev that has a probability of
about 1e-9 per sample, and the noise-free log's 2**40 counts/rev make one count 5.7e-12 rad,
inside the tolerance.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from golfswing_ocp.identify_synthetic import load_synthetic_settings, synthetic_swing_log
from golfswing_ocp.logs import Log, LogError, format_log, parse_log, read_log
from golfswing_ocp.ringdown import synthetic_ringdown_log

HERE = Path(__file__).resolve().parent
#: --check: allowed difference of a value, as a fraction of its channel's scale (see the docstring)
REL_TOL = 1e-9
#: metadata keys that only a log with force channels carries (SPEC 6)
FORCE_META = ("b_m", "ms_kg", "force_noise_sigma_N", "load_cell_noise_sigma_N", "force_sampling")


def build() -> dict[str, str]:
    """File name -> text of every shipped synthetic log (validated by the log reader)."""
    cfg = load_synthetic_settings()
    out: dict[str, tuple[dict, dict]] = {}
    out["swing_R_noise_free.csv"] = synthetic_swing_log(
        cfg.subject, cfg.swing_truth, cfg.sensor, None, noise_free=True,
        note="noise-free: no force noise, counters of 2**40 counts/rev",
    )  # fmt: skip
    cols, meta = synthetic_swing_log(
        cfg.subject, cfg.swing_truth, cfg.sensor, np.random.default_rng(cfg.swing_seed),
        note=f"default sensor noise and quantisation, seed {cfg.swing_seed}",
    )  # fmt: skip
    out["swing_R_noisy.csv"] = cols, meta
    angles = {k: cols[k] for k in ("t", "theta", "beta", "tau1")}
    meta_a = {k: v for k, v in meta.items() if k not in FORCE_META}
    meta_a["note"] = f"the noisy log's angles and torque only (no force channels), seed {cfg.swing_seed}"
    out["swing_R_angles_only.csv"] = angles, meta_a
    r = cfg.ringdown
    out["ringdown_R_synthetic.csv"] = synthetic_ringdown_log(
        cfg.subject, r["d"], r["q0"], r["duration_s"], r["sample_rate_hz"], r["substeps"],
        r["noise_sigma"], np.random.default_rng(r["seed"]),
    )  # fmt: skip
    texts = {}
    for name, (c, m) in out.items():
        texts[name] = format_log(c, m)
        parse_log(texts[name], HERE / name)  # never ship what the reader would refuse
    return texts


def differences(shipped: Log, rebuilt: Log) -> list[str]:
    """What differs between a shipped log and its regeneration beyond round-off (empty: same).

    The tolerances are those of the module docstring: each value within ``REL_TOL`` times its
    channel's largest magnitude, numeric metadata within ``REL_TOL`` relative, the rest exact.
    """
    out = []
    if set(shipped.meta) != set(rebuilt.meta):
        only_s = sorted(set(shipped.meta) - set(rebuilt.meta))
        only_r = sorted(set(rebuilt.meta) - set(shipped.meta))
        out.append(f"metadata keys differ: only shipped {only_s}, only regenerated {only_r}")
    for key in sorted(set(shipped.meta) & set(rebuilt.meta)):
        a, b = shipped.meta[key], rebuilt.meta[key]
        try:
            fa, fb = float(a), float(b)
        except ValueError:
            same = a == b
        else:
            same = math.isclose(fa, fb, rel_tol=REL_TOL, abs_tol=0.0)
        if not same:
            out.append(f"metadata '{key}': shipped {a!r}, regenerated {b!r}")
    if list(shipped.columns) != list(rebuilt.columns):
        out.append(f"columns differ: shipped {list(shipped.columns)}, regenerated {list(rebuilt.columns)}")
        return out
    for name, a in shipped.columns.items():
        b = rebuilt.columns[name]
        if a.shape != b.shape:
            out.append(f"column '{name}': {a.size} rows shipped, {b.size} regenerated")
            continue
        tol = REL_TOL * float(np.max(np.abs(a)))
        worst = float(np.max(np.abs(a - b)))
        if not worst <= tol:
            row = int(np.argmax(np.abs(a - b)))
            out.append(
                f"column '{name}': differs by {worst:.3g} at row {row + 1} (tolerance {tol:.3g}, "
                f"{REL_TOL:g} of the channel's scale)"
            )
    return out


def _why_different(path: Path, text: str) -> list[str]:
    """What differs between the log at ``path`` and ``text`` beyond round-off (empty: same)."""
    if not path.is_file():
        return ["missing"]
    try:
        shipped = read_log(path)
    except LogError as exc:
        return [f"unreadable: {exc}"]
    return differences(shipped, parse_log(text, path))


def main(argv: list[str] | None = None, directory: Path = HERE) -> int:
    """The command line; ``directory`` holds the logs (``data/``; another one for tests)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--check", action="store_true", help="compare with data/ (within round-off) instead of writing"
    )
    args = ap.parse_args(argv)
    bad = 0
    for name, text in build().items():
        path = directory / name
        shown = path.relative_to(directory.parent)
        why = _why_different(path, text)
        if args.check:
            print(f"{'DIFFERS' if why else 'same'}: {shown}" + "".join(f"\n  {w}" for w in why))
            bad += bool(why)
        elif why:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {shown} ({why[0]})")
        else:
            print(f"unchanged: {shown} (the same within round-off, REL_TOL {REL_TOL:g})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
