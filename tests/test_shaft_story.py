"""Beyond the paper's shaft, told (issue 12, sections 3 and 6): the paper-vs-stiffened study,
EI scaling of a tapered shaft (sweeps and co-design), and the illustrative tapered club.

Independent routes: the paper rows are SPEC's check value and the plain ``simulate`` of the
shipped files; the study's curves end where the swing's located impact puts the tip; a scaled
profile's frequencies are those of the profile re-solved at the scaled EI(x), of ``sqrt(s)``
times the unscaled ones (EI(x) -> s EI(x) leaves the shapes alone), and of the eigenvalues of
the parameter vector's ``Bqq^-1 EI k`` (the co-design's route); the tapered club's first
frequency lies below the Rayleigh quotient of a trial shape (the uniform club's mode), as
Rayleigh's principle demands.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from matplotlib.figure import Figure

from golfswing_ocp import paper
from golfswing_ocp import sweep as sw
from golfswing_ocp.model import club_modes, param_names, parameter_vector, set_parameters
from golfswing_ocp.modes import solve_profile_modes
from golfswing_ocp.params import load_club, load_subject, problems_dir
from golfswing_ocp.plots.shaft import mode_shapes, stiffening_figure
from golfswing_ocp.simulate import simulate

TAPERED = problems_dir() / "club_tapered_example.toml"


@pytest.fixture(scope="module")
def study():
    return paper.stiffening_study(("R", "H1"))


def test_stiffened_changes_the_stiffening_only():
    r = load_subject("R")
    s = paper.stiffened(r)
    assert s.club.geometric_stiffening and not r.club.geometric_stiffening
    assert replace(s.club, geometric_stiffening=False) == r.club
    assert (s.arm, s.wrist, s.swing, s.torque) == (r.arm, r.wrist, r.swing, r.torque)


def test_study_rows_are_the_two_swings_and_their_difference(study):
    rows = {(row["subject"], row["model"]): row for row in study.rows}
    # SPEC's check value: R with H1's torque, paper model
    assert rows["R", "paper"]["head_speed_m_s"] == pytest.approx(22.516, abs=5e-4)
    stiff = simulate(paper.stiffened(load_subject("H1"))).summary()
    h1 = rows["H1", "stiffened"]
    assert h1["head_speed_m_s"] == stiff["head_speed_m_s"]
    assert h1["tip_deflection_impact_mm"] == pytest.approx(1e3 * stiff["tip_deflection_impact_m"], rel=1e-12)
    assert h1["release_time_s"] == stiff["release_time_s"]
    for name in ("R", "H1"):
        a, b, d = rows[name, "paper"], rows[name, "stiffened"], rows[name, "change"]
        for key in ("head_speed_m_s", "beta_impact_deg", "tip_deflection_impact_mm", "release_time_s"):
            assert d[key] == pytest.approx(b[key] - a[key], abs=1e-12)
        # the tension stiffens the shaft: less bending, a slower head (issue 12's independent chain)
        assert b["peak_tip_deflection_mm"] < a["peak_tip_deflection_mm"]
        assert b["head_speed_m_s"] < a["head_speed_m_s"]
        assert b["release_time_s"] < a["release_time_s"]
    # R's deflection at impact changes sign (issue 12): -15.9 mm linear, +3.5 mm stiffened
    assert (
        rows["R", "paper"]["tip_deflection_impact_mm"]
        < -10
        < 0
        < rows["R", "stiffened"]["tip_deflection_impact_mm"]
    )


def test_study_curves_end_at_the_located_impact(study):
    rows = {(row["subject"], row["model"]): row for row in study.rows}
    for name, by_model in study.curves.items():
        for model, (t, y) in by_model.items():
            r = study.results[name][model]
            assert t[-1] == r.impact_time
            assert 1e3 * y[-1] == pytest.approx(rows[name, model]["tip_deflection_impact_mm"], rel=1e-12)
            assert 1e3 * np.abs(y).max() <= rows[name, model]["peak_tip_deflection_mm"] * (1 + 1e-12)


def test_study_reuses_given_paper_swings_and_refuses_a_stiffened_base():
    given = paper.simulate_cases(("H2",))
    s = paper.stiffening_study(("H2",), paper_results=given)
    assert s.results["H2"]["paper"] is given["H2"]
    text = paper.format_stiffening_table(s.rows)
    assert len(text.splitlines()) == 4 and "stiffened" in text and "change" in text
    with pytest.raises(ValueError, match="already stiffened"):
        paper.stiffening_study(("R_tapered",))


def test_figures_draw(study, tmp_path):
    fig = stiffening_figure(study, tmp_path / "s.png")
    assert isinstance(fig, Figure) and (tmp_path / "s.png").stat().st_size > 10_000
    assert sum(ax.get_visible() for ax in fig.axes) == 2
    m = club_modes(replace(load_club(TAPERED), modes=3))
    fig = mode_shapes(m)
    assert len(fig.axes[0].get_lines()) == 3 + 1  # the shapes and the zero line


# --------------------------------------------------------------------------------------------
# EI of a tapered shaft: one number that scales the whole profile
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scale", [0.5, 2.0])
def test_a_scaled_profile_is_the_profile_solved_at_the_scaled_EI(scale):
    club = replace(load_club(TAPERED), modes=3)
    pr = club.profile
    assert club.EI == pytest.approx(pr.mean_ei, rel=1e-15)
    scaled = club_modes(replace(club, EI=scale * club.EI))
    direct = solve_profile_modes(pr.x, [scale * e for e in pr.ei], pr.rho, club.mR, club.JR, 3)
    assert scaled.omega == pytest.approx(direct.omega, rel=1e-10)
    assert scaled.omega == pytest.approx(np.sqrt(scale) * club_modes(club).omega, rel=1e-10)
    K, K_direct = scaled.EI * scaled.int_ddphi_ddphi, direct.EI * direct.int_ddphi_ddphi
    # off the diagonal both are round-off of an orthogonality (~1e-8 of the diagonal)
    assert K == pytest.approx(K_direct, abs=1e-7 * np.abs(K_direct).max())


@pytest.mark.parametrize("stiffening", [False, True])
def test_EI_in_the_parameter_vector_scales_the_profile(stiffening):
    """The sweep and the co-design set EI in p without re-solving the modes: the same model."""
    subject = load_subject("R_tapered")
    subject = replace(subject, club=replace(subject.club, geometric_stiffening=stiffening))
    EI = 1.7 * subject.club.EI
    p_set = set_parameters(parameter_vector(subject), EI=EI)
    p_new = parameter_vector(replace(subject, club=replace(subject.club, EI=EI)))
    names = param_names(2, stiffening)
    k = [i for i, n in enumerate(names) if n.startswith("k")]
    # K = EI k is the one stiffness; each of its factors is the modes' business
    K_set, K_new = p_set[names.index("EI")] * p_set[k], p_new[names.index("EI")] * p_new[k]
    assert K_set == pytest.approx(K_new, abs=1e-7 * np.abs(K_new).max())
    # the rest (masses, shapes, shortening integrals) does not depend on EI's scale
    rest = [i for i in range(len(names)) if i not in k and names[i] != "EI"]
    assert p_set[rest] == pytest.approx(p_new[rest], rel=1e-7, abs=1e-9)
    # the clamped club's frequencies from the parameter vector (the co-design's frequency bound)
    P = dict(zip(names, p_set, strict=True))
    Bq = np.array([[P["Bq11"], P["Bq12"]], [P["Bq12"], P["Bq22"]]])
    K = P["EI"] * np.array([[P["k11"], P["k12"]], [P["k12"], P["k22"]]])
    w = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(Bq, K)).real))
    pr = subject.club.profile
    direct = solve_profile_modes(pr.x, [1.7 * e for e in pr.ei], pr.rho, subject.club.mR, subject.club.JR, 2)
    assert w == pytest.approx(direct.omega, rel=1e-9)


def test_the_sweeps_EI_axis_scales_a_tapered_base(tmp_path):
    path = tmp_path / "tapered.toml"
    path.write_text(
        'name = "tapered"\ndescription = "EI axis on a tapered shaft"\nsubject = "R_tapered"\n'
        '[job]\nkind = "simulate"\n[outputs]\ncollect = ["head_speed_m_s", "omega1_rad_s"]\n'
        '[axes.shaft_ei_n_m2]\nvalues = [3.0, 7.0]\n[execution]\nbackend = "vm"\n'
    )
    sweep = sw.load_sweep(path)
    rows = sw.run_task(sweep, [0, 1])
    pr = sweep.base.club.profile
    for row in rows:
        scale = row["shaft_ei_n_m2"] / pr.mean_ei
        club = sw.case_subject(sweep, sweep.case(row["case_id"])).club
        assert club.profile == pr and club.EI == row["shaft_ei_n_m2"]
        direct = solve_profile_modes(pr.x, [scale * e for e in pr.ei], pr.rho, club.mR, club.JR, 2)
        assert row["omega1_rad_s"] == pytest.approx(direct.omega[0], rel=1e-10)
        alone = simulate(sw.case_subject(sweep, sweep.case(row["case_id"])))
        assert row["head_speed_m_s"] == pytest.approx(alone.head_speed, rel=1e-9)


# --------------------------------------------------------------------------------------------
# The illustrative tapered club
# --------------------------------------------------------------------------------------------
def test_tapered_example_keeps_the_robot_shafts_means_and_obeys_rayleigh():
    tapered, robot = load_club(TAPERED), load_club(problems_dir() / "club_robot.toml")
    assert tapered.EI == pytest.approx(robot.EI, rel=1e-12)
    assert tapered.m3 == pytest.approx(robot.m3, rel=1e-12)
    assert (tapered.a3, tapered.mR, tapered.JR) == (robot.a3, robot.mR, robot.JR)
    # Rayleigh: any admissible shape's quotient bounds omega_1^2 from above; the uniform
    # club's first mode is admissible (clamped) and near the tapered one's
    trial = club_modes(robot)
    g, gw = np.polynomial.legendre.leggauss(100)
    pr = tapered.profile
    num = den = 0.0
    for a, b in zip(pr.x[:-1], pr.x[1:], strict=True):  # Gauss on each linear piece of the profile
        xs, ws = a + (b - a) * (g + 1) / 2, (b - a) * gw / 2
        e, r = np.interp(xs, pr.x, pr.ei), np.interp(xs, pr.x, pr.rho)
        num += np.sum(ws * e * trial.shape(xs, 2)[0] ** 2)
        den += np.sum(ws * r * trial.shape(xs)[0] ** 2)
    den += tapered.mR * trial.tip[0] ** 2 + tapered.JR * trial.tip_slope[0] ** 2
    w1 = club_modes(tapered).omega[0]
    assert w1**2 <= num / den
    assert np.sqrt(num / den) == pytest.approx(w1, rel=0.05)  # a near shape gives a near bound


def test_codesign_of_a_tapered_shaft_is_verified_by_the_resolved_profile(tmp_path):
    """The OCP optimises EI in the parameter vector (the profile scaled, the modes of the base
    EI) and verifies on that vector; the club at the optimum simulated from its own file data
    has the profile re-solved at the scaled EI(x). The two swings agree: the scaling holds
    where the co-design uses it.

    Only the paper's shaft options pass the OCP for now (two modes, no stiffening), so the
    example's profile is taken with ``geometric_stiffening = false``.
    """
    from golfswing_ocp import ocp

    text = (problems_dir() / "ocp" / "H1_flex_codesign.toml").read_text(encoding="utf-8")
    path = tmp_path / "codesign.toml"
    path.write_text(text.replace("intervals = 40", "intervals = 30"), encoding="utf-8")  # ~5 s
    club = replace(load_club(TAPERED), geometric_stiffening=False)
    problem = ocp.load_problem(path).with_subject(replace(load_subject("H1"), club=club))
    # the best of three starts: the co-design has local optima, and casadi 3.6.1's IPOPT (our
    # lower bound) stops from the trapezoid guess at a worse one (22.17 m/s, re-simulation off
    # by 0.41 %) where today's reaches 23.78 m/s; every start is verified (0.5 %) by solve
    result, _ = ocp.solve_starts(problem, 3)
    s = result.summary()
    assert 1.0 < s["EI_n_m2"] < 20.0  # an interior optimum: the EI bounds do not decide it
    alone = simulate(
        problem.with_ei(s["EI_n_m2"]).subject, torque=result.torque_function(1),
        wrist_torque=result.torque_function(2), dt=problem.verify_dt, t_max=result.resim.t[-1] + 0.1,
    )  # fmt: skip
    assert alone.head_speed == pytest.approx(result.resim.head_speed, rel=1e-8)
    assert alone.impact_time == pytest.approx(result.resim.impact_time, rel=1e-8)
    assert s["resim_relative_error"] < 2e-3
