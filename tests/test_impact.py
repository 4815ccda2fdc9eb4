"""The head at impact: the shaft's tip deflection and slope, and the ball's speed."""

import dataclasses
import math

import numpy as np
import pytest

from golfswing_ocp.impact import ball_speed, head_effective_mass, tip_slope
from golfswing_ocp.model import model_for, shaft_stations
from golfswing_ocp.params import ProblemFileError, load_club, load_subject, problems_dir
from golfswing_ocp.simulate import simulate


def test_ball_speed_conserves_momentum_and_has_the_restitution():
    club = load_subject("R").club
    v = 22.5
    vb = ball_speed(v, club)
    m, mb, e = head_effective_mass(club), club.ball_mass, club.restitution
    assert (m, mb, e) == (0.06, 0.04593, 0.83)
    v_head_after = (m * v - mb * vb) / m  # momentum
    assert (vb - v_head_after) / v == pytest.approx(e, rel=1e-12)  # restitution
    elastic_equal = dataclasses.replace(club, restitution=1.0, ball_mass=club.mR)
    assert ball_speed(v, elastic_equal) == pytest.approx(v, rel=1e-15)  # Newton's cradle
    feather = dataclasses.replace(club, restitution=1.0, ball_mass=1e-12)
    assert ball_speed(v, feather) == pytest.approx(2 * v, rel=1e-9)


@pytest.mark.parametrize("stiffening", [False, True])
def test_impact_summary_reports_the_tip_and_the_ball(stiffening):
    s = load_subject("R")
    s = dataclasses.replace(s, club=dataclasses.replace(s.club, geometric_stiffening=stiffening))
    r = simulate(s)
    d = r.summary()
    model = model_for(s)
    assert d["tip_deflection_impact_m"] == float(model.head(r.x[-1], r.p)[3])
    assert d["ball_speed_m_s"] == pytest.approx(ball_speed(r.head_speed, s.club), rel=1e-15)
    # the tip slope by a second route: the graph's own shaft points near the tip
    L, eps = s.club.a3, 1e-6
    st = shaft_stations(s.club, np.array([L - eps, L]))
    pts = np.array(model.points.map(2)(r.x[-1], r.p, st)[2])
    psi = r.x[-1, 0] - r.x[-1, 1]
    n_psi = np.array([-math.sin(psi), math.cos(psi)])
    e_psi = np.array([math.cos(psi), math.sin(psi)])
    chord = pts[:, 1] - pts[:, 0]
    slope_fd = (chord @ n_psi) / (chord @ e_psi)
    assert math.radians(d["tip_slope_impact_deg"]) == pytest.approx(slope_fd, abs=1e-5)
    assert tip_slope(s.club, r.x[-1]) == pytest.approx(math.radians(d["tip_slope_impact_deg"]), rel=1e-14)


def test_impact_keys_are_checked(tmp_path):
    text = (problems_dir() / "club_robot.toml").read_text(encoding="utf-8")
    path = tmp_path / "club.toml"
    path.write_text(text.replace("restitution = 0.83", "restitution = 1.2"), encoding="utf-8")
    with pytest.raises(ProblemFileError, match="impact.restitution.*must lie in"):
        load_club(path)
    path.write_text(text.split("[impact]")[0], encoding="utf-8")
    club = load_club(path)  # the table is optional: the Rules' limits
    assert (club.ball_mass, club.restitution) == (0.04593, 0.83)


@pytest.mark.parametrize("club_file", ["club_robot.toml", "club_tapered_example.toml"])
def test_tip_slope_is_the_club_modes_slope_at_any_stiffness(club_file):
    """tip_slope solves the shapes once at EI = 1: the normalised shapes must not depend on EI
    (checked against the shapes solved at the club's own and a scaled EI)."""
    from golfswing_ocp.model import club_modes

    club = load_club(problems_dir() / club_file)
    x = np.zeros(4 + 2 * club.modes)
    x[2 : 2 + club.modes] = np.linspace(0.01, -0.004, club.modes)
    for scale in (1.0, 0.37, 2.5):
        c = dataclasses.replace(club, EI=scale * club.EI)
        expected = float(club_modes(c).tip_slope @ x[2 : 2 + c.modes])
        # 1e-6: the tapered shaft's shapes come from an iterative (shift-invert) eigen-solve whose
        # results at two stiffness scales differ by ~1e-7 relative; the uniform shaft's closed
        # form agrees to round-off
        assert tip_slope(c, x) == pytest.approx(expected, rel=1e-6, abs=1e-15)
