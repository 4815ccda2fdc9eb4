"""Regenerate the synthetic logs in data/ through the library (simulator + sensor models).

Run from anywhere: ``python data/regenerate.py`` (writes the logs) or
``python data/regenerate.py --check`` (exit 1 unless every log in data/ is reproduced byte for
byte; tests/test_identify.py runs this). The true values and noise settings come from
``problems/identify_synthetic.toml``; each log records its true parameters in its metadata.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from golfswing_ocp.identify_synthetic import load_synthetic_settings, synthetic_swing_log
from golfswing_ocp.logs import format_log, parse_log
from golfswing_ocp.ringdown import synthetic_ringdown_log

HERE = Path(__file__).resolve().parent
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with data/ instead of writing")
    args = ap.parse_args(argv)
    bad = 0
    for name, text in build().items():
        path = HERE / name
        if args.check:
            same = path.is_file() and path.read_text(encoding="utf-8") == text
            print(f"{'same' if same else 'DIFFERS'}: {path.relative_to(HERE.parent)}")
            bad += not same
        else:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path.relative_to(HERE.parent)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
