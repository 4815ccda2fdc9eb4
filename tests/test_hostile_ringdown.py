"""Hostile ring-down inputs (issue 18, items 24, 30, 34, 35): each is refused with its real cause,
or gives the same answer as the benign input it is a disguise of."""

import dataclasses
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

import golfswing_ocp.ringdown as rd
from golfswing_ocp.cli import main
from golfswing_ocp.errors import InputError
from golfswing_ocp.logs import LogValueError, format_log, parse_log, read_log, write_log
from golfswing_ocp.params import find_problem
from golfswing_ocp.ringdown import NonUniformSamplingWarning, identify_ringdown, load_ringdown_settings

SYNTHETIC = Path(__file__).resolve().parents[1] / "data" / "ringdown_R_synthetic.csv"
BEAM = {"kind": "ringdown", "subject": "test beam", "sample_rate_hz": 1000.0}


@pytest.fixture(scope="module")
def settings():
    return load_ringdown_settings()


@pytest.fixture(scope="module")
def native():
    return read_log(SYNTHETIC)


@pytest.fixture(scope="module")
def native_fit(native, settings):
    return identify_ringdown(native, settings)


def scaled(log, k: float):
    """The same record in other units: every sample times ``k``."""
    meta = {key: v for key, v in log.meta.items() if key != "format"}
    return parse_log(format_log({"t": log.t, "tip_accel": log["tip_accel"] * k}, meta))


def beam(freqs, zetas, amps, *, rate=1000.0, duration=1.75, noise=0.05, seed=0):
    """A test beam's free decay (damped cosines plus white noise) at ``rate``."""
    t = np.arange(int(round(duration * rate))) / rate
    y = sum(
        a * np.exp(-z * 2 * math.pi * f * t) * np.cos(2 * math.pi * f * math.sqrt(1 - z * z) * t)
        for f, z, a in zip(freqs, zetas, amps, strict=True)
    )
    return t, y + noise * np.random.default_rng(seed).standard_normal(t.size)


def beam_log(*args, **kw):
    t, y = beam(*args, **kw)
    return parse_log(format_log({"t": t, "tip_accel": y}, BEAM | {"sample_rate_hz": kw.get("rate", 1000.0)}))


# item 24: the answer does not depend on the signal's units (a strain record at 1e-6, a record
# in nano-units at 1e-12, an overflow-prone 1e200); the intervals neither collapse nor turn NaN
@pytest.mark.parametrize("k", [1e-200, 1e-12, 1e-6, 1e12, 1e100, 1e200])
def test_fit_is_scale_invariant(native, native_fit, settings, k):
    fit = identify_ringdown(scaled(native, k), settings)
    rtol = 1e-6  # the solver's tolerances act on the normalised signal: far below this
    np.testing.assert_allclose(fit.damping_ratios, native_fit.damping_ratios, rtol=rtol)
    np.testing.assert_allclose(fit.damping_ci, native_fit.damping_ci, rtol=rtol)
    np.testing.assert_allclose(fit.frequencies_hz, native_fit.frequencies_hz, rtol=rtol)
    np.testing.assert_allclose(fit.frequencies_ci, native_fit.frequencies_ci, rtol=rtol)
    np.testing.assert_allclose(fit.amplitudes / k, native_fit.amplitudes, rtol=rtol)
    assert fit.residual_rms / k == pytest.approx(native_fit.residual_rms, rel=rtol)
    assert np.all(fit.damping_ci[:, 1] - fit.damping_ci[:, 0] > 0)


# item 24: modes the data do not contain are refused, naming them and the n_modes to set
@pytest.mark.parametrize(
    ("n_modes", "record", "holds"),
    [
        (5, "synthetic", "holds 2 mode(s)"),  # three invented modes with zeta ~ 1e-50
        (3, "synthetic", "holds 2 mode(s)"),
        (2, "one mode", "holds 1 mode(s)"),  # the real mode beside an invented one
    ],
)
def test_modes_not_in_the_data_are_refused(native, settings, n_modes, record, holds):
    log = native if record == "synthetic" else beam_log([47.3], [0.0047], [7.0])
    with pytest.raises(InputError, match=r"n_modes") as info:
        identify_ringdown(log, dataclasses.replace(settings, n_modes=n_modes))
    msg = str(info.value)
    assert holds in msg and "identify_ringdown.toml" in msg and "Set n_modes" in msg


def test_aliased_or_out_of_band_modes_are_refused(settings):
    """400 and 450 Hz at 1 kHz: outside the search band, the fit invented two others."""
    with pytest.raises(InputError, match=r"aliased or above Nyquist \(f_s/2 = 500 Hz\)"):
        identify_ringdown(beam_log([400.0, 450.0], [0.005, 0.005], [5.0, 5.0]), settings)


def test_a_left_out_mode_is_named(native, settings):
    with pytest.raises(InputError, match=r"a mode at 47.* Hz inside band_hz is left out: raise n_modes"):
        identify_ringdown(native, dataclasses.replace(settings, n_modes=1))


def test_two_records_joined_by_a_gap_are_refused(native, settings):
    t = np.concatenate([native.t, native.t + native.t[-1] + 99.0])
    y = np.concatenate([native["tip_accel"], native["tip_accel"]])
    text = format_log({"t": t, "tip_accel": y}, BEAM | {"sample_rate_hz": "nonuniform"})
    lines = text.splitlines()
    row = lines.index(next(ln for ln in lines if ln.startswith(repr(float(t[native.n])))))
    with pytest.raises(LogValueError, match=rf"line {row + 1}, column 't'.*time jumps by 99") as info:
        identify_ringdown(parse_log(text), settings)
    assert "max_gap_s" in str(info.value)


# item 35: a resampling rate too low for the record says so, with the minimum that makes sense
@pytest.mark.parametrize("rate", [1e-9, 300.0])
def test_too_low_a_resampling_rate_is_refused(native, settings, rate):
    text = format_log(
        {"t": native.t, "tip_accel": native["tip_accel"]}, BEAM | {"sample_rate_hz": "nonuniform"}
    )
    with pytest.raises(InputError, match=r"key 'fit.resample_rate_hz'.*too low.*resample_rate_hz > 400"):
        identify_ringdown(parse_log(text), dataclasses.replace(settings, resample_rate_hz=rate))


# item 30: a record beyond the bound is refused before the work, with its cost and the key
def test_a_fit_beyond_max_samples_is_refused(native, settings):
    with pytest.raises(
        InputError, match=r"key 'fit.max_samples'.*1751 samples \(bound 1000\), about 0 s and 2 MB"
    ):
        identify_ringdown(native, dataclasses.replace(settings, max_samples=1000))


def test_shipped_settings_bound_the_samples(settings):
    assert settings.max_samples == 500000 and settings.max_gap_s == 0.5


# item 34: a non-finite result is one error, not a truncated JSON document followed by it
def test_non_finite_result_prints_no_partial_json(monkeypatch, capsys):
    real = rd.identify_ringdown

    def degenerate(log, settings=None):
        fit = real(log, settings)
        return dataclasses.replace(fit, damping_ci=np.full_like(fit.damping_ci, np.nan))

    monkeypatch.setattr(rd, "identify_ringdown", degenerate)
    assert main(["ringdown", str(SYNTHETIC), "--json"]) == 2
    # exactly one JSON document on stdout: the error, naming the key that is not finite
    assert "damping_ratios_ci[0][0] is nan" in json.loads(capsys.readouterr().out)["error"]


def test_cli_refuses_an_aliased_record(tmp_path, capsys):
    t, y = beam([400.0, 450.0], [0.005, 0.005], [5.0, 5.0])
    path = tmp_path / "alias.csv"
    write_log(path, {"t": t, "tip_accel": y}, BEAM)
    assert main(["ringdown", str(path), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert str(path) in err and "aliased or above Nyquist" in err
    assert main(["ringdown", str(path)]) == 2
    assert "aliased or above Nyquist" in capsys.readouterr().err


# item 30: the Newey-West sum over lags is one FFT convolution; it equals the definition,
# also for a window longer than the record
@pytest.mark.parametrize(("n", "lag"), [(300, 1), (300, 40), (300, 1000)])
def test_newey_west_by_convolution_is_the_definition(n, lag):
    from golfswing_ocp.fit_statistics import newey_west_covariance

    rng = np.random.default_rng(n + lag)
    J = rng.standard_normal((n, 4))
    r = np.convolve(rng.standard_normal(n), np.ones(5), "same")  # coloured
    g = J * r[:, None]
    S = g.T @ g
    for k in range(1, min(lag, n - 1) + 1):
        S += (1 - k / (lag + 1)) * (g[:-k].T @ g[k:] + g[k:].T @ g[:-k])
    H = np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(newey_west_covariance(J, r, lag), H @ S @ H, rtol=1e-10, atol=1e-14)


def test_a_record_without_mode_1_is_not_blamed_on_the_club(native, settings):
    """Only the club's 47.3 Hz mode rings: with n_modes = 1 it is fitted as mode 1; the warning
    says it is the model's mode 2 (the real cause), not 'check --club'."""
    from golfswing_ocp.ringdown import modal_damping, resolve_club

    fit = identify_ringdown(beam_log([47.3167], [0.00474], [7.0]), dataclasses.replace(settings, n_modes=1))
    out = modal_damping(fit, resolve_club("R"), max_frequency_ratio=settings.max_frequency_ratio)
    assert out["d_n_s_m"] == [None]
    msg = out["warnings"][0]["message"]
    assert (
        "matches the model's mode 2 (47.32 Hz)" in msg
        and "as its mode 1" in msg
        and "check --club" not in msg
    )


def test_a_vibration_above_the_band_is_warned(tmp_path, capsys):
    """A third mode at 400 Hz beside 5.7 and 47.3 Hz: the fit of the two is fine, but its residual
    is 10x the noise; the warning names 400 Hz and the Nyquist frequency (text and JSON)."""
    t, y = beam([5.7, 47.3, 400.0], [0.005] * 3, [5.0] * 3)
    path = tmp_path / "third.csv"
    write_log(path, {"t": t, "tip_accel": y}, BEAM)
    toml = tmp_path / "from0.toml"
    toml.write_text(find_problem("identify_ringdown").read_text().replace('start = "auto"', "start = 0.0"))
    assert main(["ringdown", str(path), "--json", "--settings", str(toml)]) == 0
    warned = json.loads(capsys.readouterr().out)["warnings"]
    assert [w["kind"] for w in warned] == ["residual_vibration"]
    assert warned[0]["frequency_hz"] == pytest.approx(400.0, abs=1.0)
    assert "f_s/2 = 500 Hz" in warned[0]["message"]
    assert main(["ringdown", str(path), "--settings", str(toml)]) == 0
    assert "warning: " + str(path) in capsys.readouterr().err


@pytest.mark.parametrize("path", [SYNTHETIC, *sorted((SYNTHETIC.parent / "ringdown").glob("*.csv"))])
def test_the_shipped_records_pass_every_check(path, settings):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonUniformSamplingWarning)  # the real ones are resampled
        fit = identify_ringdown(read_log(path), settings)
    assert fit.warnings == []
