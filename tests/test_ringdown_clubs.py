"""Ring-down on any club the model supports (issue 20 section 2): a stiffened 3-mode club and a
tapered one ring down on their own model graph, and the fit recovers their modes.

The truth of a synthetic record is the model's linearised clamped club (its metadata); the
independent routes are modes.py's frequency equation (uniform shaft) or beam elements (tapered
shaft), the eigenvalues of the clamped ODE's Jacobian, and the round trip d -> record -> fit -> d.
"""

import dataclasses
import json
import math

import casadi as ca
import numpy as np
import pytest

from golfswing_ocp.cli import main
from golfswing_ocp.errors import InputError
from golfswing_ocp.logs import format_log, parse_log, write_log
from golfswing_ocp.model import club_modes, model_for, parameter_vector, set_parameters
from golfswing_ocp.params import load_subject
from golfswing_ocp.ringdown import (
    clamped_modes,
    identify_ringdown,
    load_ringdown_settings,
    modal_damping,
    settings_for_club,
    synthetic_ringdown_log,
)
from golfswing_ocp.ringdown.clamped import _clamped_ode

#: true modal damping (N s/m), deliberately not the club files' (0.269, 0.49, 0.49), so that a
#: fit that returns the club's values fails; initial modal amplitudes (m), released at rest
CASES = {
    "R_stiffened_3modes": ((0.35, 0.40, 0.60), (2e-3, 2e-4, 2e-5)),
    "R_tapered": ((0.35, 0.40), (2e-3, 2e-4)),
}
#: 2 s at 1 kHz (the robot's rate), 20 RK4 steps per sample: at 143 Hz (omega h = 0.045) the
#: step's relative frequency error is about (omega h)^4 / 120 = 3e-8
RECORD = {"duration_s": 2.0, "sample_rate_hz": 1000.0, "substeps": 20}


@pytest.fixture(scope="module")
def settings():
    # a synthetic decay starts at the release: fit from the first sample
    return dataclasses.replace(load_ringdown_settings(), start=0.0)


def record(name, *, q0=None, noise=0.0, seed=0):
    subject = load_subject(name)
    d, q0_case = CASES[name]
    rng = np.random.default_rng(seed) if noise else None
    return synthetic_ringdown_log(subject, d, q0 or q0_case, **RECORD, noise_sigma=noise, rng=rng)


@pytest.fixture(scope="module", params=sorted(CASES))
def noise_free(request, settings):
    name = request.param
    cols, meta = record(name)
    club = load_subject(name).club
    fit = identify_ringdown(parse_log(format_log(cols, meta)), settings_for_club(settings, club))
    return name, club, meta, fit


def test_the_fit_recovers_the_modes_of_any_club(noise_free):
    name, club, meta, fit = noise_free
    n = club.modes
    assert fit.frequencies_hz.size == n  # as many damped sinusoids as the club has modes
    truth_f = [meta[f"true_f{i + 1}_hz"] for i in range(n)]
    truth_z = [meta[f"true_zeta{i + 1}"] for i in range(n)]
    # noise-free: the RK4 record and the fit's float round-off, far below 1e-6
    np.testing.assert_allclose(fit.frequencies_hz, truth_f, rtol=1e-6)
    np.testing.assert_allclose(fit.damping_ratios, truth_z, rtol=1e-5)


def test_fitted_frequencies_are_modes_py_clamped_frequencies(noise_free):
    """modes.py solves the clamped beam (frequency equation, or beam elements for the tapered
    shaft) without the model graph: the time record of the graph rings at its frequencies."""
    name, club, meta, fit = noise_free
    np.testing.assert_allclose(fit.frequencies_hz, club_modes(club).omega / (2 * math.pi), rtol=1e-6)
    if name == "R_stiffened_3modes":  # SPEC 2: 5.69 and 47.3 Hz for the robot club; a third above
        np.testing.assert_allclose(fit.frequencies_hz[:2], [5.69, 47.3], rtol=2e-3)


def test_modal_damping_round_trip(noise_free):
    """d -> the model's record -> fitted zeta_i -> d through the model's modal masses."""
    name, club, meta, fit = noise_free
    out = modal_damping(fit, club, max_frequency_ratio=1.5)
    assert out["warnings"] == []
    np.testing.assert_allclose(out["d_n_s_m"], CASES[name][0], rtol=1e-5)
    lo, hi = np.array(out["d_ci_n_s_m"]).T
    assert np.all(lo < out["d_n_s_m"]) and np.all(np.array(out["d_n_s_m"]) < hi)


def test_intervals_cover_the_truth_on_the_3_mode_club(settings):
    """0.05 m/s^2 of white noise (the shipped synthetic record's) on the noise-free record."""
    cols, meta = record("R_stiffened_3modes")
    s = settings_for_club(settings, load_subject("R_stiffened_3modes").club)
    hits = 0
    for seed in range(8):
        y = cols["tip_accel"] + 0.05 * np.random.default_rng(200 + seed).standard_normal(cols["t"].size)
        fit = identify_ringdown(parse_log(format_log({"t": cols["t"], "tip_accel": y}, meta)), s)
        for i in range(3):
            hits += fit.frequencies_ci[i, 0] <= meta[f"true_f{i + 1}_hz"] <= fit.frequencies_ci[i, 1]
            hits += fit.damping_ci[i, 0] <= meta[f"true_zeta{i + 1}"] <= fit.damping_ci[i, 1]
    # 48 intervals at 95 %: fewer than 41 hits has probability < 1 % if they are honest
    assert hits >= 41, hits


@pytest.mark.parametrize("name", sorted(CASES))
def test_clamped_modes_are_the_eigenvalues_of_the_clamped_ode(name):
    """A second route: the eigenvalues of the clamped ODE's Jacobian, -zeta w +- i w sqrt(1 - zeta^2)."""
    subject = load_subject(name)
    d = CASES[name][0]
    p = set_parameters(parameter_vector(subject), **{f"d{i + 1}": v for i, v in enumerate(d)})
    cm = clamped_modes(subject, p=p)
    ode = _clamped_ode(model_for(subject))
    n = subject.club.modes
    z = ca.SX.sym("z", 2 * n)
    jac = ca.Function("J", [z], [ca.jacobian(ode(z, [subject.swing.theta0, subject.swing.beta0], p)[0], z)])
    lam = np.linalg.eigvals(np.array(jac(np.zeros(2 * n))))
    lam = lam[lam.imag > 0]
    lam = lam[np.argsort(np.abs(lam))]
    np.testing.assert_allclose(np.abs(lam), cm.omega, rtol=1e-9)
    np.testing.assert_allclose(-lam.real / np.abs(lam), cm.damping_ratios, rtol=1e-9)
    # the club alone (no pose, no gravity) and the subject's clamp give the same modes
    alone = clamped_modes(subject.club)
    np.testing.assert_allclose(alone.omega, clamped_modes(subject).omega, rtol=1e-12)
    np.testing.assert_allclose(alone.modal_mass, cm.modal_mass, rtol=1e-12)


def test_settings_for_club_fits_the_clubs_modes_or_fewer(settings):
    club = load_subject("R_stiffened_3modes").club
    assert settings_for_club(settings, club).n_modes == 3
    assert settings_for_club(settings, club, 1).n_modes == 1
    assert settings_for_club(settings, None).n_modes == settings.n_modes  # a test beam: the file's
    assert settings_for_club(settings, None, 4).n_modes == 4
    with pytest.raises(InputError, match=r"--modes 4: club 'robot club.*has 3 modes"):
        settings_for_club(settings, club, 4)
    for bad in (0, -1, True, 2.0):
        with pytest.raises(InputError, match="--modes must be a whole number >= 1"):
            settings_for_club(settings, club, bad)


@pytest.fixture(scope="module")
def two_of_three(tmp_path_factory):
    """The 3-mode club plucked in its first two modes only: the record shows two."""
    cols, meta = record("R_stiffened_3modes", q0=(2e-3, 2e-4, 0.0), noise=0.05, seed=4)
    path = tmp_path_factory.mktemp("rd") / "two_of_three.csv"
    write_log(path, cols, meta)
    toml = path.with_name("from0.toml")
    toml.write_text(load_ringdown_settings().source.read_text().replace('start = "auto"', "start = 0.0"))
    return path, toml, meta


def test_modes_k_fits_a_record_that_shows_fewer(two_of_three, capsys):
    path, toml, meta = two_of_three
    # the club's three modes: the third is not in the record, and the refusal says --modes 2
    assert main(["ringdown", str(path), "--settings", str(toml)]) == 2
    err = capsys.readouterr().err
    assert "holds 2 mode(s)" in err and "Fit --modes 2" in err and "robot club" in err
    assert main(["ringdown", str(path), "--settings", str(toml), "--modes", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["frequencies_hz"]) == 2 and len(out["model"]["d_n_s_m"]) == 2
    for i in range(2):
        lo, hi = out["frequencies_ci_hz"][i]
        assert lo <= meta[f"true_f{i + 1}_hz"] <= hi
        lo, hi = out["model"]["d_ci_n_s_m"][i]
        assert lo <= meta[f"true_d{i + 1}"] <= hi


def test_more_modes_than_the_band_holds_names_modes_k(settings):
    """A 6-mode model of the club: its modes 4-6 (289-703 Hz) lie above band_hz and Nyquist."""
    subject = load_subject("R_stiffened_3modes")
    six = dataclasses.replace(subject, club=dataclasses.replace(subject.club, modes=6, d=(0.35,) * 6))
    cols, meta = synthetic_ringdown_log(
        six, (0.35,) * 6, (2e-3, 2e-4, 2e-5, 0, 0, 0), 0.5, 1000.0, 20, 0.0, None
    )
    with pytest.raises(
        InputError, match=r"holds 3 mode\(s\).*6 modes fitted: the modes of club 'robot.*Fit --modes 3$"
    ):
        identify_ringdown(parse_log(format_log(cols, meta)), settings_for_club(settings, six.club))


@pytest.mark.parametrize(("k", "said"), [("4", "has 3 modes"), ("0", "whole number >= 1")])
def test_a_bad_modes_k_is_refused(two_of_three, capsys, k, said):
    path, toml, _ = two_of_three
    assert main(["ringdown", str(path), "--settings", str(toml), "--modes", k]) == 2
    err = capsys.readouterr().err
    assert said in err and "Traceback" not in err
