"""Sensor models: file loading, quantisation, sampling of a simulated swing (SPEC 5, 6)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from golfswing_ocp.model import build_model
from golfswing_ocp.params import ProblemFileError, find_problem, load_subject
from golfswing_ocp.sensors import (
    CHANNELS,
    load_sensor_config,
    quantize_angle,
    sample_swing,
    sensor_functions,
)
from golfswing_ocp.simulate import simulate


@pytest.fixture(scope="module")
def config():
    return load_sensor_config("impedance_R")


@pytest.fixture(scope="module")
def swing():
    return simulate(load_subject("R"))


def test_config_holds_the_papers_sensors(config):
    assert config.resolver_counts_per_rev == 51200
    assert config.encoder_counts_per_rev == 9000
    assert config.sample_rate_hz == 1000.0
    assert config.sample_time == pytest.approx(1e-3)
    assert config.encoder_zero == pytest.approx(math.pi / 2)


def _broken_copy(tmp_path, old, new):
    text = find_problem("impedance_R").read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("old", "new", "key", "words"),
    [
        ("encoder_counts_per_rev = 9000", "encoder_counts_per_rev = 9000.5", "encoder_counts", "integer"),
        ("resolver_counts_per_rev = 51200", "resolver_counts_per_rev = -1", "resolver_counts", "positive"),
        ("lever_arm_b_m = 0.03", "lever_arm_b_m = 0.0", "lever_arm_b_m", "positive"),
        ("force_noise_sigma_n = 0.2", "force_noise_sigma_n = 'x'", "force_noise_sigma_n", "number"),
        ('force_sampling = "averaged"', 'force_sampling = "mean"', "force_sampling", "one of"),
        ("lever_arm_b_m = 0.03", "lever_arm_bm = 0.03", "lever_arm_b", "missing"),
        ("sample_rate_hz = 1000.0", "sample_rate_hz = 1000.0\nnoise = 1", "noise", "unknown"),
    ],
)
def test_bad_config_names_file_line_key(tmp_path, old, new, key, words):
    path = _broken_copy(tmp_path, old, new)
    with pytest.raises(ProblemFileError) as info:
        load_sensor_config(path)
    msg = str(info.value)
    assert str(path) in msg and key in msg and words in msg
    if words != "missing":
        assert "line" in msg


def test_missing_file_is_an_input_error():
    with pytest.raises(ProblemFileError, match="no such problem file"):
        load_sensor_config("impedance_nobody")


def test_quantize_floors_like_a_counter():
    step = 2 * math.pi / 9000
    k = np.arange(-5, 6)
    for frac in (0.0, 0.3, 0.999):
        got = quantize_angle((k + frac) * step, 9000)
        np.testing.assert_allclose(got, k * step, atol=1e-12)
    assert quantize_angle(-1e-12, 9000) == pytest.approx(-step)  # just below zero reads -1 count
    with pytest.raises(ValueError):
        quantize_angle(0.1, 0)


def test_sampled_channels_and_quantisation(config, swing):
    d = sample_swing(swing, config)
    assert tuple(d) == CHANNELS
    n = d["t"].size
    np.testing.assert_allclose(d["t"], np.arange(n) * 1e-3, atol=1e-12)
    assert d["t"][-1] <= swing.impact_time < d["t"][-1] + 1e-3
    idx = np.rint(d["t"] / swing.meta["dt"]).astype(int)
    true_theta, true_beta = swing.x[idx, 0], swing.x[idx, 1]
    d_th = 2 * math.pi / 51200
    d_be = 2 * math.pi / 9000
    err_th, err_be = true_theta - d["theta"], true_beta - d["beta"]
    assert np.all(err_th >= -1e-12) and np.all(err_th < d_th)
    assert np.all(err_be >= -1e-12) and np.all(err_be < d_be)
    assert err_th.max() > 0.5 * d_th  # truly quantised, not passed through
    np.testing.assert_allclose(d["tau1"], swing.u[idx, 0])


def test_load_cell_reads_stopper_torque_as_compression(config, swing):
    d = sample_swing(swing, replace(config, force_sampling="point"))
    idx = np.rint(d["t"] / swing.meta["dt"]).astype(int)
    tau_stop = np.array(build_model("hard").stopper.map(idx.size)(swing.x[idx].T, swing.p)[0]).ravel()
    assert np.all(d["Fn"] >= 0)
    np.testing.assert_allclose(d["Fn"] * config.lever_arm_b_m, -tau_stop, atol=1e-9)
    assert d["Fn"].max() > 50.0  # the stopper does carry the club early on
    assert np.all(d["Fn"][d["t"] > swing.release_time + 1e-3] == 0)


def test_wrist_identity_from_sensor_signs(config, swing):
    """F_r L1 + N_r (Eq. 41, 36) = J1 theta'' - tau1 - f_g + c beta' (SPEC 5), from the arm equation."""
    d = sample_swing(swing, replace(config, force_sampling="point"))
    idx = np.rint(d["t"] / swing.meta["dt"]).astype(int)
    R = load_subject("R")
    x = swing.x[idx]
    xdot = np.array(build_model("hard").f.map(idx.size)(x.T, swing.u[idx].T, swing.p)).T
    alpha, beta = xdot[:, 4], x[:, 1]  # true angles: this checks signs, not quantisation
    L1, ms = R.arm.a1, R.club.ms
    F_r = -ms * alpha * L1 + d["TX"] * np.sin(beta) - d["TY"] * np.cos(beta)
    N_r = -d["Fn"] * config.lever_arm_b_m
    lhs = F_r * L1 + N_r
    rhs = R.arm.J1 * alpha - d["tau1"] - 0.0 + R.wrist.c * x[:, 5]  # f_g = 0: horizontal plane
    assert np.abs(lhs).max() > 5.0
    np.testing.assert_allclose(lhs, rhs, atol=1e-8 * np.abs(lhs).max())


def test_averaging_window_lies_before_the_sample(config, swing):
    """An averaged sample is the mean over [t - T, t] (the trapezoid rule on the fine grid): for a
    smooth signal that is its value at the window's centre t - T/2 to second order, and not its
    value at t."""
    avg = sample_swing(swing, config)
    pt = sample_swing(swing, replace(config, force_sampling="point"))
    assert avg["TX"][0] == pt["TX"][0]  # no period before the first sample: the same value, copied
    early = slice(1, 150)  # smooth part of the swing, before the release
    dt = swing.meta["dt"]
    idx = np.rint(pt["t"][early] / dt).astype(int) - round(0.5e-3 / dt)
    centre = np.array(
        sensor_functions(config).forces.map(idx.size)(swing.x[idx].T, swing.u[idx].T, swing.p)[1]
    ).ravel()
    off_centre = np.abs(avg["TX"][early] - pt["TX"][early]).max()
    at_centre = np.abs(avg["TX"][early] - centre).max()
    assert off_centre > 0.05  # N: the window's lag is visible
    assert at_centre < 0.2 * off_centre  # curvature and the 47 Hz mode leave a few percent


def test_noise_is_seeded_and_of_the_configured_size(config, swing):
    clean = sample_swing(swing, config)
    a = sample_swing(swing, config, np.random.default_rng(7))
    b = sample_swing(swing, config, np.random.default_rng(7))
    # bit for bit: the same code, seed and machine in one process (the angles and torque never
    # draw from the generator)
    for ch in CHANNELS:
        np.testing.assert_array_equal(a[ch], b[ch])
    for ch in ("t", "theta", "beta", "tau1"):
        np.testing.assert_array_equal(a[ch], clean[ch])
    n = clean["t"].size
    tol = 4 / math.sqrt(2 * n)  # 4 standard errors of a sample sigma
    assert np.std(a["TX"] - clean["TX"]) == pytest.approx(config.force_noise_sigma_n, rel=tol)
    assert np.std(a["TY"] - clean["TY"]) == pytest.approx(config.force_noise_sigma_n, rel=tol)
    assert np.std(a["Fn"] - clean["Fn"]) == pytest.approx(config.load_cell_noise_sigma_n, rel=tol)


def test_period_must_be_a_multiple_of_the_step(config, swing):
    with pytest.raises(ValueError, match="whole multiple"):
        sample_swing(swing, replace(config, sample_rate_hz=3000.0))
