"""Geometric stiffening (SPEC 1, issue 12): the shortening of the bent shaft in the one graph.

Checked against an independent rotating-beam eigenproblem (Hermite elements written here, with
the centrifugal tension's geometric stiffness), the club-file keys, and where the second-order
truncation stops describing the shaft.
"""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import eigh

from golfswing_ocp.model import (
    MASS_MARGIN_MIN,
    ModelValidityError,
    model_for,
    param_names,
    parameter_vector,
    set_parameters,
)
from golfswing_ocp.params import ProblemFileError, load_club, load_subject, problems_dir
from golfswing_ocp.simulate import simulate


def with_shaft(subject, *, stiffening=True, modes=None, **club):
    n = subject.club.modes if modes is None else modes
    d = (subject.club.d + (0.0,) * n)[:n]
    c = dataclasses.replace(subject.club, geometric_stiffening=stiffening, modes=n, d=d, **club)
    return dataclasses.replace(subject, club=c)


# --------------------------------------------------------------------------------------------
# An independent route: the clamped club spinning about the wrist at a constant rate
# --------------------------------------------------------------------------------------------
def rotating_beam_frequencies(club, spin, elements=80, n=2):
    """In-plane bending frequencies of the club's shaft spinning at ``spin`` about the wrist.

    Linearised about the straight shaft in the spinning frame: bending stiffness, plus the
    geometric stiffness of the centrifugal tension N(x) = spin^2 (int_x^L rho (a2 + s) ds +
    mR (a2 + L)), minus the centrifugal softening spin^2 (int rho w^2 + mR w(L)^2).
    """
    L, rho, EI, mR, JR, a2 = club.a3, club.rho, club.EI, club.mR, club.JR, club.a2
    h = L / elements
    g, w = np.polynomial.legendre.leggauss(5)
    g, w = 0.5 * (g + 1), 0.5 * w
    nd = 2 * elements + 2
    K, M, G = (np.zeros((nd, nd)) for _ in range(3))
    for e in range(elements):
        for s, ws in zip(g, w, strict=True):
            xg = (e + s) * h
            N = np.array([1 - 3 * s**2 + 2 * s**3, h * (s - 2 * s**2 + s**3), 3 * s**2 - 2 * s**3,
                          h * (-(s**2) + s**3)])  # fmt: skip
            dN = np.array([-6 * s + 6 * s**2, h * (1 - 4 * s + 3 * s**2), 6 * s - 6 * s**2,
                           h * (-2 * s + 3 * s**2)]) / h  # fmt: skip
            ddN = np.array([-6 + 12 * s, h * (-4 + 6 * s), 6 - 12 * s, h * (-2 + 6 * s)]) / h**2
            tension = rho * ((a2 + L) ** 2 - (a2 + xg) ** 2) / 2 + mR * (a2 + L)
            sl = slice(2 * e, 2 * e + 4)
            K[sl, sl] += ws * h * EI * np.outer(ddN, ddN)
            M[sl, sl] += ws * h * rho * np.outer(N, N)
            G[sl, sl] += ws * h * tension * np.outer(dN, dN)
    soft = M.copy()
    soft[-2, -2] += mR
    inertia = M.copy()
    inertia[-2, -2] += mR
    inertia[-1, -1] += JR
    lam = eigh((K + spin**2 * (G - soft))[2:, 2:], inertia[2:, 2:], eigvals_only=True)[:n]
    return np.sqrt(lam.astype(complex)).real  # an unstable mode shows as 0


def graph_frozen_frequencies(subject, spin):
    """The graph's modal frequencies with the wrist held at the shoulder (a1 = 0), spinning."""
    model = model_for(subject)
    p = set_parameters(parameter_vector(subject), a1=0.0)
    nq = 2 + model.n_modes
    x = ca.SX.sym("x", model.nx)
    B, h, Kq, *_ = model.terms(x, p)
    fn = ca.Function("frozen", [x], [ca.jacobian((h + Kq)[2:], x[2:nq]), B[2:, 2:]])
    x0 = np.zeros(model.nx)
    x0[nq] = spin  # theta' = psi' = spin, beta' = 0
    K_eff, B_qq = (np.array(v) for v in fn(x0))
    lam = np.sort(np.linalg.eigvals(np.linalg.solve(B_qq, K_eff)).real)[:2]
    return np.sqrt(np.maximum(lam, 0.0))


@pytest.mark.parametrize("spin", [20.0, 40.0])
def test_stiffened_graph_has_the_rotating_beams_frequencies(spin):
    """The club's peak angular speed is about 40 rad/s (22 m/s at 0.6 m from the wrist).

    Six modes reproduce the converged rotating beam to 2e-5, two modes to 2e-3 (the Ritz
    basis of the non-rotating shapes, an upper bound); the paper's graph keeps the softening
    without the tension: at 40 rad/s its first mode is no longer even stable.
    """
    s = load_subject("R")
    ref = rotating_beam_frequencies(s.club, spin)
    six = graph_frozen_frequencies(with_shaft(s, modes=6), spin)
    two = graph_frozen_frequencies(with_shaft(s, modes=2), spin)
    paper = graph_frozen_frequencies(with_shaft(s, stiffening=False), spin)
    assert six == pytest.approx(ref, rel=2e-5)
    assert two == pytest.approx(ref, rel=2e-3)
    assert np.all(two >= ref * (1 - 1e-9))  # Rayleigh-Ritz bounds from above
    assert ref[0] > 1.07 * 35.7257  # the tension stiffens the first mode
    assert paper[0] < 0.85 * 35.7257


def test_rotating_beam_reference_is_converged_and_the_non_rotating_limit_holds():
    club = load_subject("R").club
    coarse, fine = (rotating_beam_frequencies(club, 40.0, elements=e) for e in (40, 80))
    assert np.abs(coarse / fine - 1).max() < 1e-6
    assert rotating_beam_frequencies(club, 0.0) == pytest.approx([35.7257, 297.2994], abs=1e-4)


# --------------------------------------------------------------------------------------------
# Where the second-order truncation stops
# --------------------------------------------------------------------------------------------
def test_mass_matrix_loses_definiteness_only_far_beyond_the_swing():
    """Along the first mode B stays positive definite up to a tip deflection of about 0.25 m
    (half the shaft's length); the refusal (margin 0.5) comes at about 0.19 m. The paper's
    swings bend the tip by 0.04-0.07 m."""
    s = with_shaft(load_subject("R"))
    model, p = model_for(s), parameter_vector(s)
    P = dict(zip(model.param_names, p, strict=True))
    tips = np.linspace(0.0, 0.32, 65)
    for beta in (-1.5, 0.0, 1.0, math.pi / 2):
        margins, min_eig = [], []
        for tip in tips:
            x = np.zeros(model.nx)
            x[1], x[2] = beta, tip / P["phi1L"]
            margins.append(float(model.mass_margin(x, p)))
            min_eig.append(np.linalg.eigvalsh(np.array(model.terms(x, p)[0])).min())
        margins, min_eig = np.array(margins), np.array(min_eig)
        assert margins[0] == pytest.approx(1.0, abs=1e-12)  # a straight shaft: the rigid B
        assert np.all(np.diff(margins[2:]) < 0)  # then falls monotonically as the shaft bends
        assert np.all((margins > 0) == (min_eig > 0))  # the margin's sign is B's definiteness
        assert 0.17 < tips[np.argmax(margins < MASS_MARGIN_MIN)] < 0.21
        assert 0.23 < tips[np.argmax(margins < 0)] < 0.28


def test_a_swing_beyond_the_truncation_is_refused():
    s = load_subject("R")
    soft = with_shaft(s, EI=0.15 * s.club.EI)
    with pytest.raises(ModelValidityError, match="second-order stiffening model"):
        simulate(soft)
    # the same soft shaft in the paper's model runs (its B has no such terms), but not silently:
    # bent beyond the second-order bound, it comes with a warning that its numbers are not physical
    from golfswing_ocp.simulate import ModelRangeWarning

    with pytest.warns(ModelRangeWarning):
        assert simulate(with_shaft(s, stiffening=False, EI=0.3 * s.club.EI)).head_speed > 0


# --------------------------------------------------------------------------------------------
# The club file's keys
# --------------------------------------------------------------------------------------------
def club_text(**shaft):
    text = (problems_dir() / "club_robot.toml").read_text(encoding="utf-8")
    lines = [ln for ln in text.splitlines() if not ln.startswith(("modes", "geometric_stiffening"))]
    text = "\n".join(lines) + "\n"
    extra = "".join(f"{k} = {v}\n" for k, v in shaft.items())
    return text.replace("[head]", extra + "\n[head]")


def test_shipped_club_is_the_papers_model_and_a_bare_file_gets_the_physics(tmp_path):
    robot = load_club(problems_dir() / "club_robot.toml")
    assert robot.geometric_stiffening is False and robot.modes == 2
    bare = tmp_path / "club.toml"
    bare.write_text(club_text(), encoding="utf-8")
    club = load_club(bare)
    assert club.geometric_stiffening is True and club.modes == 2
    assert dataclasses.replace(club, geometric_stiffening=False, source=robot.source) == robot


@pytest.mark.parametrize(
    ("shaft", "match"),
    [
        ({"modes": 0}, "must be positive"),
        ({"modes": 7}, "1..6"),
        ({"modes": 2.0}, "must be an integer"),
        ({"modes": 3}, "list of 3 numbers"),  # the damping list has two entries
        ({"geometric_stiffening": '"yes"'}, "true or false"),
    ],
)
def test_bad_shaft_options_are_refused_with_file_line_and_key(tmp_path, shaft, match):
    path = tmp_path / "club.toml"
    path.write_text(club_text(**shaft), encoding="utf-8")
    with pytest.raises(ProblemFileError, match=match) as err:
        load_club(path)
    assert str(path) in str(err.value) and "line" in str(err.value)


def test_stiffened_layout_appends_to_the_papers():
    paper, stiff = param_names(2, False), param_names(2, True)
    assert stiff[: len(paper)] == paper
    assert stiff[len(paper) :] == ("sa11", "sa12", "sa22", "sc11", "sc12", "sc22", "sL11", "sL12", "sL22")
    assert len({len(param_names(n, st)) for n in range(1, 7) for st in (False, True)}) == 12


def profile_club_text(x, ei, rho, *, uniform_keys=False):
    text = club_text()
    for key in ("mass_per_length_kg_m", "area_moment_m4", "youngs_modulus_pa"):
        if not uniform_keys:
            text = "\n".join(ln for ln in text.splitlines() if not ln.startswith(key)) + "\n"
    table = f"[shaft.profile]\nx_m = {x}\nei_n_m2 = {ei}\nmass_per_length_kg_m = {rho}\n"
    return text.replace("\n[head]", "\n" + table + "\n[head]")


def test_a_uniform_profile_swings_as_the_uniform_shaft(tmp_path):
    """The profile route (finite elements, quadrature) against the closed form, in a swing."""
    path = tmp_path / "club.toml"
    EI = 7.0e10 * 6.75e-11
    path.write_text(profile_club_text([0.0, 0.25, 0.5], [EI] * 3, [0.242] * 3), encoding="utf-8")
    club = load_club(path)
    assert club.profile is not None and club.EI == pytest.approx(EI) and club.rho == pytest.approx(0.242)
    s = load_subject("R")
    for stiffening in (False, True):
        a = simulate(with_shaft(s, stiffening=stiffening)).summary()
        b = simulate(dataclasses.replace(s, club=dataclasses.replace(
            club, geometric_stiffening=stiffening, source=None))).summary()  # fmt: skip
        for key in ("impact_time_s", "head_speed_m_s", "beta_impact_deg", "peak_tip_deflection_m"):
            assert b[key] == pytest.approx(a[key], rel=1e-6)


def test_a_tapered_shaft_swings_and_its_ei_scales_the_profile(tmp_path):
    path = tmp_path / "club.toml"
    path.write_text(profile_club_text([0.0, 0.5], [6.0, 3.0], [0.30, 0.20]), encoding="utf-8")
    club = load_club(path)
    assert (club.EI, club.rho, club.m3) == pytest.approx((4.5, 0.25, 0.125))
    r = simulate(dataclasses.replace(load_subject("R"), club=club))
    assert 15 < r.head_speed < 30
    stiffer = dataclasses.replace(club, EI=2 * club.EI)
    from golfswing_ocp.model import club_modes

    assert club_modes(stiffer).omega == pytest.approx(club_modes(club).omega * math.sqrt(2), rel=1e-9)


@pytest.mark.parametrize(
    ("x", "uniform_keys", "match"),
    [
        ([0.0, 0.5], True, "not both"),
        ([0.0, 0.4], False, "must end at the shaft's length_m"),
        ([0.1, 0.5], False, "must start at 0"),
    ],
)
def test_bad_profiles_are_refused(tmp_path, x, uniform_keys, match):
    path = tmp_path / "club.toml"
    path.write_text(profile_club_text(x, [6.0, 3.0], [0.3, 0.2], uniform_keys=uniform_keys), encoding="utf-8")
    with pytest.raises(ProblemFileError, match=match) as err:
        load_club(path)
    assert "line" in str(err.value)


def test_a_sweep_batch_refuses_the_too_soft_lane_and_keeps_the_others():
    from golfswing_ocp.sweep import simulate_batch

    s = load_subject("R")
    ok, soft = with_shaft(s), with_shaft(s, EI=0.15 * s.club.EI)
    rows = simulate_batch([ok, soft, ok])
    assert isinstance(rows[1], ModelValidityError)
    single = simulate(ok)
    for row in (rows[0], rows[2]):
        assert row["head_speed_m_s"] == pytest.approx(single.head_speed, rel=1e-12)
        assert row["impact_time_s"] == pytest.approx(single.impact_time, rel=1e-12)


@pytest.mark.parametrize("modes", [1, 3])
def test_simulate_and_sweep_batches_run_any_number_of_modes(modes):
    from golfswing_ocp.sweep import simulate_batch

    s = with_shaft(load_subject("H1"), modes=modes)
    single = simulate(s)
    assert single.x.shape[1] == 2 * (2 + modes) and single.omega.size == modes
    (row,) = simulate_batch([s])
    assert row["head_speed_m_s"] == pytest.approx(single.head_speed, rel=1e-12)
    assert row["omega1_rad_s"] == pytest.approx(single.omega[0])


def test_the_paper_model_guard_refuses_other_shafts():
    """(Impedance control no longer needs it: tests/test_impedance_truer.py.)"""
    from golfswing_ocp.errors import InputError
    from golfswing_ocp.model import paper_model

    s = load_subject("R")
    for other in (with_shaft(s), with_shaft(s, stiffening=False, modes=3)):
        with pytest.raises(InputError, match="supports the paper's shaft only.*club_robot.toml"):
            paper_model(other, "optimal control")


def test_second_order_tip_limit_is_where_the_margin_reaches_its_bound():
    """The limit the paper's linear shaft is warned at: below it every wrist angle keeps the
    second-order margin above MASS_MARGIN_MIN, at it one angle reaches it; EI plays no part."""
    from golfswing_ocp.model import (
        _LIMIT_BETAS,
        MASS_MARGIN_MIN,
        club_modes,
        model_for,
        parameter_vector,
        second_order_tip_limit,
    )

    R = load_subject("R")
    limit = second_order_tip_limit(R)
    assert 0.1 < limit < R.club.a3  # of the order the stiffening tests find (~0.19 m on one axis)
    stiff = dataclasses.replace(R, club=dataclasses.replace(R.club, geometric_stiffening=True))
    model, p = model_for(stiff), parameter_vector(stiff)
    tip = club_modes(stiff.club).tip[0]

    def margins(y_tip: float) -> list[float]:
        out = []
        for beta in _LIMIT_BETAS:
            for sign in (1.0, -1.0):
                x = np.zeros(model.nx)
                x[1], x[2] = beta, sign * y_tip / tip
                out.append(float(model.mass_margin(x, p)))
        return out

    assert min(margins(0.99 * limit)) > MASS_MARGIN_MIN
    assert min(margins(limit)) == pytest.approx(MASS_MARGIN_MIN, abs=1e-4)
    softer = dataclasses.replace(R, club=dataclasses.replace(R.club, EI=0.5 * R.club.EI))
    assert second_order_tip_limit(softer) == pytest.approx(limit, rel=1e-9)


def test_a_linear_shaft_bent_beyond_the_second_order_limit_warns():
    """No confident wrong answer: H1 with a 3 kg arm and EI = 3 N m^2 bends the paper's linear
    shaft to ~0.31 m at impact (62 % of its length). That swing runs, with a warning naming the
    limit; the shipped swings stay far below it and carry none. With the centrifugal tension the
    same club holds the shaft to ~0.1 m, inside its own range: the linear model's missing
    stiffness is the very reason it left its range."""
    from golfswing_ocp.model import second_order_tip_limit
    from golfswing_ocp.simulate import ModelRangeWarning

    h = load_subject("H1").with_arm_mass(3.0)
    soft = dataclasses.replace(h, club=dataclasses.replace(h.club, EI=3.0))
    with pytest.warns(ModelRangeWarning, match="not physical"):
        result = simulate(soft, t_max=0.45)
    assert result.peak_tip_deflection > second_order_tip_limit(soft)
    assert len(result.warnings) == 1 and "paper's linear shaft" in result.warnings[0]
    for name in ("R", "H1"):
        subject = load_subject(name)
        swing = simulate(subject)
        assert swing.warnings == ()
        assert swing.peak_tip_deflection < 0.5 * second_order_tip_limit(subject), name
    stiff = dataclasses.replace(soft, club=dataclasses.replace(soft.club, geometric_stiffening=True))
    held = simulate(stiff, t_max=0.45)
    assert held.warnings == () and held.peak_tip_deflection < 0.5 * result.peak_tip_deflection
