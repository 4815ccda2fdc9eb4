"""Ring-down identification: synthetic clamped-club decays (known truth) and the real recording."""

import dataclasses
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from golfswing_ocp.cli import main
from golfswing_ocp.identify_synthetic import load_synthetic_settings
from golfswing_ocp.logs import LogValueError, format_log, parse_log, write_log
from golfswing_ocp.model import club_modes
from golfswing_ocp.params import find_problem
from golfswing_ocp.ringdown import (
    NonUniformSamplingWarning,
    identify_ringdown,
    load_ringdown_settings,
    modal_damping,
    synthetic_ringdown_log,
)

REAL = Path(__file__).resolve().parents[1] / "data" / "ringdown"  # shipped, MIT (its LICENSE.txt)


@pytest.fixture(scope="module")
def cfg():
    return load_synthetic_settings()


@pytest.fixture(scope="module")
def settings():
    # the synthetic decay starts at the release: fit from the first sample (else the shipped fit)
    return dataclasses.replace(load_ringdown_settings(), start=0.0)


def make(cfg, rng, **over):
    r = cfg.ringdown | over
    cols, meta = synthetic_ringdown_log(
        cfg.subject,
        r["d"],
        r["q0"],
        r["duration_s"],
        r["sample_rate_hz"],
        r["substeps"],
        r["noise_sigma"],
        rng,
    )
    return cols, meta


def test_noise_free_recovery_to_1e6(cfg, settings):
    cols, meta = make(cfg, None)
    fit = identify_ringdown(parse_log(format_log(cols, meta)), settings)
    modes = club_modes(cfg.subject.club)
    # frequencies against the assumed-mode solution (SPEC 2: 5.69 Hz and 47.3 Hz for the robot club)
    np.testing.assert_allclose(fit.frequencies_hz, modes.omega / (2 * math.pi), rtol=1e-6)
    np.testing.assert_allclose(fit.frequencies_hz, [5.69, 47.3], rtol=2e-3)
    np.testing.assert_allclose(fit.damping_ratios, [meta["true_zeta1"], meta["true_zeta2"]], rtol=1e-6)
    d = modal_damping(fit, cfg.subject.club)
    np.testing.assert_allclose(d["d_n_s_m"], cfg.ringdown["d"], rtol=1e-6)


def test_damping_ratio_by_an_independent_route(cfg, settings):
    """A single mode: the log decrement of successive peaks gives the same zeta."""
    cols, meta = make(cfg, None, q0=(2e-3, 0.0))
    y = cols["tip_accel"]
    k = np.flatnonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:])) + 1
    k = k[y[k] > 0]
    delta = np.log(y[k[0]] / y[k[-1]]) / (len(k) - 1)
    zeta_dec = delta / math.sqrt(4 * math.pi**2 + delta**2)
    fit = identify_ringdown(parse_log(format_log(cols, meta)), dataclasses.replace(settings, n_modes=1))
    # peak sampling at 1 kHz limits the decrement to ~1e-3 relative
    assert fit.damping_ratios[0] == pytest.approx(zeta_dec, rel=5e-3)
    assert fit.damping_ratios[0] == pytest.approx(meta["true_zeta1"], rel=1e-6)


def test_confidence_intervals_cover_the_truth(cfg, settings):
    hits, total = 0, 0
    for seed in range(12):
        cols, meta = make(cfg, np.random.default_rng(100 + seed))
        fit = identify_ringdown(parse_log(format_log(cols, meta)), settings)
        truth = [meta["true_zeta1"], meta["true_zeta2"]]
        for (lo, hi), z in zip(fit.damping_ci, truth, strict=True):
            hits += lo <= z <= hi
            total += 1
        for (lo, hi), f in zip(fit.frequencies_ci, [meta["true_f1_hz"], meta["true_f2_hz"]], strict=True):
            hits += lo <= f <= hi
            total += 1
    # 48 intervals at 95 %: fewer than 41 hits has probability < 1 % if they are honest
    assert hits >= 41, f"{hits}/{total}"


def test_intervals_are_not_absurdly_wide(cfg, settings):
    cols, meta = make(cfg, np.random.default_rng(7))
    fit = identify_ringdown(parse_log(format_log(cols, meta)), settings)
    rel = (fit.damping_ci[:, 1] - fit.damping_ci[:, 0]) / fit.damping_ratios
    assert np.all(rel < 0.2), rel


def test_nonuniform_log_is_resampled_with_a_warning(cfg, tmp_path):
    cols, meta = make(cfg, None, sample_rate_hz=5000.0, substeps=4, duration_s=1.0)
    rng = np.random.default_rng(3)
    keep = np.sort(rng.choice(cols["t"].size, size=cols["t"].size * 3 // 5, replace=False))
    cols = {k: v[keep] for k, v in cols.items()}
    meta = meta | {"sample_rate_hz": "nonuniform"}
    path = tmp_path / "jitter.csv"
    write_log(path, cols, meta)
    settings = dataclasses.replace(load_ringdown_settings(), start=0.0, hac_lag_s=0.0)
    with pytest.warns(NonUniformSamplingWarning, match="resampled to 1000 Hz"):
        fit = identify_ringdown(parse_log(path.read_text(), path), settings)
    # bin averaging at 1 kHz of ~3 samples per bin: frequencies to 1e-4, damping to a few %
    np.testing.assert_allclose(fit.frequencies_hz, [meta["true_f1_hz"], meta["true_f2_hz"]], rtol=1e-4)
    np.testing.assert_allclose(fit.damping_ratios, [meta["true_zeta1"], meta["true_zeta2"]], rtol=0.05)


def test_a_swing_log_is_refused():
    text = "# format: golfswing-log/1\n# subject: R\n# sample_rate_hz: 1000\nt,theta,beta,tau1\n0,1,1,0\n"
    with pytest.raises(LogValueError, match="kind: ringdown"):
        identify_ringdown(parse_log(text))


def test_real_recording():
    """The README's rough look: mode 1 near 3.9 Hz, lightly damped; a weak mode 2 near 31 Hz."""
    settings = load_ringdown_settings()
    fits = []
    for name in ("emptybox5cm_1.csv", "emptybox5cm_2.csv"):
        from golfswing_ocp.logs import read_log

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fits.append(identify_ringdown(read_log(REAL / name), settings))
        assert any(issubclass(w.category, NonUniformSamplingWarning) for w in caught)
    for fit in fits:
        assert fit.frequencies_hz[0] == pytest.approx(3.9, abs=0.05)
        assert fit.frequencies_hz[1] == pytest.approx(31.0, abs=1.0)
        assert 0 < fit.damping_ratios[0] < 0.01
        assert not fit.whiteness.white  # real residuals are coloured: the intervals say so
        assert np.all(fit.damping_se_hac > fit.damping_se_white)
        np.testing.assert_array_equal(fit.damping_se, fit.damping_se_hac)  # the same array, chosen
    # two recordings of the same beam agree on the frequencies to 0.1 %
    np.testing.assert_allclose(fits[0].frequencies_hz, fits[1].frequencies_hz, rtol=1e-3)
    assert fits[0].t0 > 0.6  # recording 1 is released at ~0.6 s (README)


def test_cli_json_and_bad_input(cfg, tmp_path, capsys):
    cols, meta = make(cfg, np.random.default_rng(5))
    path = tmp_path / "rd.csv"
    write_log(path, cols, meta)
    assert main(["ringdown", str(path), "--json", "--plot", str(tmp_path / "rd.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["frequencies_hz"]) == 2 and len(out["damping_ratios"]) == 2
    assert len(out["damping_ratios_ci"]) == 2 and len(out["frequencies_ci_hz"]) == 2
    assert out["model"]["d_n_s_m"][0] == pytest.approx(cfg.ringdown["d"][0], rel=0.1)
    assert (tmp_path / "rd.png").stat().st_size > 0
    assert main(["ringdown", str(tmp_path / "absent.csv")]) == 2
    assert "cannot read" in capsys.readouterr().err
    swing = tmp_path / "swing.csv"
    swing.write_text(
        "# format: golfswing-log/1\n# subject: R\n# sample_rate_hz: 1000\nt,theta,beta,tau1\n0,1,1,0\n"
    )
    assert main(["ringdown", str(swing)]) == 2
    assert main(["ringdown", str(path), "--club", "no_such_club"]) == 2


def test_a_frequency_far_from_the_model_gives_no_modal_damping(cfg, settings, tmp_path, capsys):
    """A decay 39x faster than the club model (issue 10 printed d1 = 739 N s/m for such a log):
    no d_i from the model's modal mass, and a warning in text and JSON."""
    cols, meta = make(cfg, np.random.default_rng(3))
    fast = {"t": cols["t"] / 39, "tip_accel": cols["tip_accel"]}
    path = tmp_path / "fast.csv"
    write_log(path, fast, meta | {"sample_rate_hz": 39 * meta["sample_rate_hz"]})
    toml = (find_problem("identify_ringdown").read_text()
            .replace('start = "auto"', "start = 0.0")
            .replace("band_hz = [0.5, 200.0]", "band_hz = [0.5, 5000.0]"))  # fmt: skip
    (tmp_path / "fast.toml").write_text(toml)
    args = ["ringdown", str(path), "--club", "R", "--settings", str(tmp_path / "fast.toml")]
    assert main([*args, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(out["model"]["frequency_ratio_measured_to_model"], [39, 39], rtol=1e-3)
    assert out["model"]["d_n_s_m"] == [None, None]
    assert [w["mode"] for w in out["warnings"]] == [1, 2] and "39x" in out["warnings"][0]["message"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "d1 not derived" in text and "warning: mode 1" in text
    # the club's own decay passes the same check
    fit = identify_ringdown(parse_log(format_log(cols, meta)), settings)
    ok = modal_damping(fit, cfg.subject.club, max_frequency_ratio=settings.max_frequency_ratio)
    assert ok["warnings"] == [] and None not in ok["d_n_s_m"]


def test_amplitude_spectrum_peak_is_the_sinusoids_amplitude():
    """The scaling the ring-down figure states: a steady sinusoid of amplitude A on an FFT bin
    peaks at A (Hann window, coherent gain removed), at its own frequency."""
    from golfswing_ocp.ringdown import amplitude_spectrum

    t = np.arange(4000) / 1000.0  # 4 s at 1 kHz: 0.25 Hz bins
    f, a = amplitude_spectrum(t, 0.7 * np.sin(2 * np.pi * 31.25 * t) + 5.0)
    k = int(np.argmax(a))
    assert f[k] == pytest.approx(31.25, abs=0.25)
    assert a[k] == pytest.approx(0.7, rel=2e-3)  # the window's leakage at the end sample only
