"""Air drag on the shaft and the head (issue 21): the club keys, the graph's drag law and the
checks that can fail: the energy balance, the independent chain with the same law, the zero drag
that is the drag-free graph bit for bit, and the quadrature's convergence."""

import dataclasses
import json
import math

import casadi as ca
import numpy as np
import pytest
from chain_model import Chain

from golfswing_ocp import aero
from golfswing_ocp.cli import main
from golfswing_ocp.dragstudy import MODELS, drag_study, format_drag_table
from golfswing_ocp.errors import InputError
from golfswing_ocp.model import (
    Layout,
    build_model,
    club_modes,
    layout_for,
    model_for,
    paper_model,
    parameter_vector,
    require_drag_free,
    set_parameters,
)
from golfswing_ocp.params import AIR_DENSITY_KG_M3, ProblemFileError, load_club, load_subject, problems_dir
from golfswing_ocp.plots.drag import drag_figure
from golfswing_ocp.simulate import simulate
from golfswing_ocp.sweep import simulate_batch

AERO_CLUB = problems_dir() / "club_robot_aero.toml"


def test_the_robot_aero_club_loads_with_its_sources():
    club = load_club(AERO_CLUB)
    a = club.aero
    assert a.section == "flat_bar" and a.drag_coefficient == 1.5 and a.air_density == AIR_DENSITY_KG_M3
    # the flat bar of Table 1's section: w t = rho / 2700 kg/m^3, w t^3 / 12 = I
    area = club.rho / 2700.0
    t = math.sqrt(12 * 6.75e-11 / area)
    assert a.width == (0.0298, 0.0298) and abs(area / t - 0.0298) < 5e-5
    assert abs(a.head_drag_area - 0.47 * math.pi * club.R**2) < 1e-7  # a sphere of radius R
    lay = layout_for(club)
    assert (
        lay.aero
        and "air drag" in lay.describe()
        and Layout.of(parameter_vector(load_subject("R_aero"))) == lay
    )
    assert not layout_for(load_club(problems_dir() / "club_robot_stiffened.toml")).aero


def _profile(text, table):
    """The club file with its constant width replaced by the profile ``table``."""
    return text.replace("width_m = 0.0298\n", "").replace(
        "[head]", f"[shaft.aero.profile]\n{table}\n\n[head]"
    )


def _club_file(tmp_path, edit):
    text = edit(AERO_CLUB.read_text())
    path = tmp_path / "club.toml"
    path.write_text(text)
    return path


PROFILE_04 = "[shaft.aero.profile]\nx_m = [0.0, 0.4]\nwidth_m = [0.03, 0.02]\n\n[head]"
PROFILE_05 = "[shaft.aero.profile]\nx_m = [0.0, 0.5]\nwidth_m = [0.03, 0.02]\n\n[head]"


@pytest.mark.parametrize(
    ("old", "new", "key", "words"),
    [
        ("[head.aero]", "[head.other]", "head.aero", "missing table"),
        ('section = "flat_bar"', "section = 3", "shaft.aero.section", "must be a string"),
        ('"flat_bar"', '"rod"', "shaft.aero.section", "must be one of"),
        ("width_m = 0.0298", "diameter_m = 0.0298", "shaft.aero.diameter_m", "width_m"),
        ("drag_coefficient = 1.5", "drag_coefficient = -1.5", "shaft.aero.drag_coefficient", "non-negative"),
        ("width_m = 0.0298", "width_m = 0.0", "shaft.aero.width_m", "positive"),
        ("drag_area_m2", "drag_area", "head.aero.drag_area_m2", "missing key"),
        ("air_density_kg_m3 =", "air_density =", "shaft.aero.air_density", "unknown key"),
        ("width_m = 0.0298\n", "", "shaft.aero.width_m", "missing key"),
        ("[head]", PROFILE_05, "shaft.aero.width_m", "not both"),
    ],
)
def test_bad_aero_keys_name_file_line_and_key(tmp_path, old, new, key, words):
    path = _club_file(tmp_path, lambda t: t.replace(old, new))
    with pytest.raises(ProblemFileError) as err:
        load_club(path)
    assert err.value.key == key and words in str(err.value) and str(path) in str(err.value)


def test_a_width_profile_must_span_the_shaft(tmp_path):
    path = _club_file(tmp_path, lambda t: t.replace("width_m = 0.0298\n", "").replace("[head]", PROFILE_04))
    with pytest.raises(ProblemFileError, match="must end at the shaft's length_m") as err:
        load_club(path)
    assert err.value.key == "shaft.aero.profile.x_m" and err.value.line is not None


def test_head_aero_without_shaft_aero_is_refused(tmp_path):
    path = _club_file(tmp_path, lambda t: t.split("[shaft.aero]")[0] + "[head]" + t.split("[head]")[1])
    with pytest.raises(ProblemFileError, match=r"\[head.aero\] needs \[shaft.aero\]") as err:
        load_club(path)
    assert err.value.line is not None


def test_a_width_profile_and_the_round_tube(tmp_path):
    def tube(t):
        return _profile(
            t.replace('"flat_bar"', '"round_tube"'), "x_m = [0.0, 0.5]\ndiameter_m = [0.015, 0.009]"
        )

    club = load_club(_club_file(tmp_path, tube))
    assert club.aero.section == "round_tube" and club.aero.width_at(0.25) == pytest.approx(0.012)


def _zero_drag(subject):
    return set_parameters(parameter_vector(subject), cd=0.0, cdA_head=0.0)


def test_zero_drag_is_the_drag_free_graph_bit_for_bit():
    """C_d = 0 and no drag area: f and the RK4 step equal the drag-free graph's bit for bit (the
    drag is added last), so a swing on either graph's step is the same to the last bit."""
    s_air, s_free = load_subject("R_aero"), load_subject("R_stiffened")
    m_air, m_free = model_for(s_air), model_for(s_free)
    assert m_free.drag is None and m_free is build_model(n_modes=2, stiffening=True)
    p_air, p_free = _zero_drag(s_air), parameter_vector(s_free)
    n_free = m_free.layout.n_params
    assert np.array_equal(p_air[:n_free], p_free)  # the drag's entries come last
    rng = np.random.default_rng(21)
    X = rng.normal(scale=[1, 1, 0.05, 0.05, 30, 30, 20, 20], size=(64, 8)).T
    U = rng.normal(size=(2, 3))
    for j in range(X.shape[1]):
        assert np.array_equal(
            np.asarray(m_air.f(X[:, j], U[:, 0], p_air)), np.asarray(m_free.f(X[:, j], U[:, 0], p_free))
        )
        assert np.array_equal(np.asarray(m_air.step(X[:, j], U, p_air, 1e-4)),
                              np.asarray(m_free.step(X[:, j], U, p_free, 1e-4)))  # fmt: skip
    # through the engine: the drag graph's step against the drag-free lean step (its 1e-12 agreement)
    a, b = simulate(s_air, p=p_air), simulate(s_free)
    assert a.head_speed == pytest.approx(b.head_speed, rel=1e-10)
    assert a.impact_time == pytest.approx(b.impact_time, rel=1e-10)
    assert np.abs(a.x[-1] - b.x[-1]).max() < 1e-9


def test_drag_slows_the_swing_as_the_issue_estimated():
    """R with H1's trapezoid at C_d = 1.5: issue 21's independent estimate is 21.04 m/s (-4.9 %),
    impact 2.8 ms later, beta +3.7 deg. The drag's power is never positive."""
    a, b = simulate(load_subject("R_aero")), simulate(load_subject("R_stiffened"))
    assert a.summary()["aero"] and not b.summary()["aero"]
    assert abs(a.head_speed - 21.04) < 0.02 and -0.051 < a.head_speed / b.head_speed - 1 < -0.047
    assert 2.5e-3 < a.impact_time - b.impact_time < 3.1e-3
    assert 3.4 < math.degrees(a.x[-1, 1] - b.x[-1, 1]) < 4.0
    _, P = model_for(load_subject("R_aero")).drag.map(a.x.shape[0])(a.x.T, a.p)
    assert np.asarray(P).max() <= 0.0


def test_drag_work_is_the_energy_balance_loss():
    """Over the swing, E(end) - E(0) - int P_in + int P_Rayleigh (the energy function's, not f's)
    equals the drag's work int Q_drag . Q' dt to the quadrature of the RK4 states (trapezoid,
    O(dt^2): 7e-7 of the 3.3 J at dt = 1e-4)."""
    s = load_subject("R_aero")
    r, m = simulate(s), model_for(s)
    n = r.x.shape[0]
    T, V, P_in, P_ray = (np.asarray(v).ravel() for v in m.energy.map(n)(r.x.T, r.u.T, r.p))
    P_drag = np.asarray(m.drag.map(n)(r.x.T, r.p)[1]).ravel()

    def integral(f):
        return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(r.t)))

    loss = (T[-1] + V[-1] - T[0] - V[0]) - integral(P_in) + integral(P_ray)
    work = integral(P_drag)
    assert -4.0 < work < -2.5  # joules: the drag takes a tenth of the shoulder's work
    assert abs(loss - work) < 1e-5 * abs(work)


@pytest.fixture(scope="module")
def chain_with_drag():
    """The chain's swing with the same drag law on R_aero (shaft damping off: the chain has none),
    converged in its segments by Richardson extrapolation from 8 and 16, and that correction."""
    s = _undamped(load_subject("R_aero"))

    def impact(segments):
        c = Chain(s, segments).swing(rtol=1e-8)
        return np.array([c.head_speed, c.beta, c.time])

    coarse, fine = impact(8), impact(16)
    return fine + (fine - coarse) / 3.0, np.abs(fine - coarse) / 3.0


def _undamped(s):
    return dataclasses.replace(s, club=dataclasses.replace(s.club, d=(0.0,) * s.club.modes))


def test_the_graph_with_drag_matches_the_nonlinear_chain_with_drag(chain_with_drag):
    """Issue 21's independent check: head speed within 0.05 %, beta at impact within 0.1 deg
    (measured 0.010 % and 0.024 deg); the drag-free graph misses the same chain by 5 %."""
    ref, correction = chain_with_drag
    assert correction[0] < 2e-4 * ref[0]  # the chain itself is converged well below the tolerance
    s = _undamped(load_subject("R_aero"))
    r = simulate(s)
    assert abs(r.head_speed / ref[0] - 1) < 5e-4
    assert abs(math.degrees(r.x[-1, 1] - ref[1])) < 0.1
    free = simulate(_undamped(load_subject("R_stiffened")))
    assert free.head_speed / ref[0] - 1 > 0.04


def _shaft_drag(subject, nodes):
    """The graph's shaft drag law (:func:`aero.drag_loads`, head drag off) with ``nodes`` nodes,
    as a function of the states (columns)."""
    club = subject.club
    n, stiff = club.modes, club.geometric_stiffening
    names = ("a1", "a2") + aero.param_names(n, stiff, nodes)
    p = ca.SX.sym("p", len(names))
    P = {k: p[i] for i, k in enumerate(names)}
    x = ca.SX.sym("x", 2 * (2 + n))
    Q, Qd = x[: 2 + n], x[2 + n :]
    th, psi = Q[0], Q[0] - Q[1]
    W = P["a1"] * ca.vertcat(ca.cos(th), ca.sin(th))
    e_ps, n_ps = ca.vertcat(ca.cos(psi), ca.sin(psi)), ca.vertcat(-ca.sin(psi), ca.cos(psi))
    F = ca.Function("shaft_drag", [x, p], [aero.drag_loads(P, Q, Qd, W, e_ps, n_ps, W, n, stiff, nodes)[0]])
    values = {"a1": subject.arm.a1, "a2": club.a2} | aero.station_values(club, club_modes(club), nodes)
    values |= aero.aero_scalars(club) | {"cdA_head": 0.0}
    pv = np.array([values[k] for k in names])
    return lambda X: np.asarray(F.map(X.shape[1])(X, pv))


def test_quadrature_converges():
    """The shaft's generalised force over R_aero's swing against 96 nodes: the error falls by
    orders from 4 to 8 nodes and is 1e-9 of the force at :data:`aero.AERO_NODES` = 8."""
    s = load_subject("R_aero")
    X = simulate(s).x.T[:, ::20]
    ref = _shaft_drag(s, 96)(X)
    scale = np.abs(ref).max(axis=1)
    errors = {
        n: (np.abs(_shaft_drag(s, n)(X) - ref).max(axis=1) / scale).max() for n in (4, 6, aero.AERO_NODES)
    }
    assert errors[4] > 1e-4 and errors[6] > 1e-8
    assert errors[aero.AERO_NODES] < 5e-9
    # the graph's own drag is the 8-node law plus the head's
    m, p = model_for(s), parameter_vector(s)
    p_shaft = set_parameters(p, cdA_head=0.0)
    graph = np.asarray(m.drag.map(X.shape[1])(X, p_shaft)[0])
    assert np.abs(graph - _shaft_drag(s, aero.AERO_NODES)(X)).max() < 1e-12 * scale.max()


def test_the_head_speed_regularisation_changes_nothing_measurable():
    """eps_drag (m/s) makes the head's |v| v differentiable at rest (the step rule's linearisation
    at the start is finite); 1e-6 against 1e-9: the summaries agree within 1e-9."""
    s = load_subject("R_aero")
    m = model_for(s)
    x0 = np.zeros(m.nx)
    x0[:2] = s.swing.theta0, s.swing.beta0
    J = ca.Function("J", [m.f.sx_in(0), m.f.sx_in(2)], [ca.jacobian(m.f(m.f.sx_in(0), [0, 0], m.f.sx_in(2)),
                                                                     m.f.sx_in(0))])  # fmt: skip
    assert np.isfinite(np.asarray(J(x0, parameter_vector(s)))).all()
    a = simulate(s).summary()
    b = simulate(s, p=parameter_vector(s, eps_drag=1e-9)).summary()
    for key in ("head_speed_m_s", "impact_time_s", "beta_impact_deg", "tip_deflection_impact_m"):
        assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-12)


def test_the_jobs_that_do_not_model_drag_refuse_it():
    club = load_club(AERO_CLUB)
    with pytest.raises(InputError, match=r"identification does not model air drag.*\[shaft.aero\]"):
        require_drag_free(club, "identification")
    with pytest.raises(InputError, match=r"\[shaft.aero\]"):
        paper_model(club, "the paper's figures")
    require_drag_free(load_club(problems_dir() / "club_robot.toml"), "identification")


def test_cli_says_whether_there_is_drag(capsys):
    assert main(["modes", "club_robot.toml", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["aero"] is False
    assert main(["modes", str(AERO_CLUB), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["aero"] is True
    assert main(["simulate", "R", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["aero"] is False


def test_the_three_model_table_and_figure(tmp_path):
    """reproduce's table (issue 21, section 5) for R: the drag costs three times what the truer
    shaft does in head speed and opens beta at impact by ~3.6 deg."""
    study = drag_study(("R",))
    rows = {r["model"]: r for r in study.rows}
    assert list(rows) == list(MODELS) and [r["aero"] for r in study.rows] == [False, False, True]
    paper, truer, drag = (rows[m]["head_speed_m_s"] for m in MODELS)
    assert drag < truer < paper and (truer - drag) > 2.5 * (paper - truer)
    assert 3.0 < rows[MODELS[2]]["beta_impact_deg"] - rows[MODELS[1]]["beta_impact_deg"] < 4.5
    assert "truer shaft + drag" in format_drag_table(study.rows)
    drag_figure(study, tmp_path / "drag.png")
    assert (tmp_path / "drag.png").stat().st_size > 10_000
    with pytest.raises(InputError, match="not the paper's"):
        drag_study(("R_aero",))


def test_a_batch_of_lanes_with_drag_is_simulate_lane_by_lane():
    """The sweeps' batch engine takes the drag from the base subject's club, lane by lane."""
    s = load_subject("R_aero")
    stiff = dataclasses.replace(s, name="stiff", club=dataclasses.replace(s.club, EI=7.0))
    rows = simulate_batch([s, stiff], backend="vm")
    for row, subject in zip(rows, (s, stiff), strict=True):
        assert row["aero"] is True
        assert row["head_speed_m_s"] == pytest.approx(simulate(subject).head_speed, rel=1e-12)


@pytest.mark.parametrize("omega", [-40.0, 25.0])
def test_a_straight_club_spinning_about_the_still_wrist_feels_the_analytic_drag_torque(omega):
    """q = 0, theta' = 0, beta' = omega: a shaft point at rho from the wrist crosses the air at
    rho |omega|, so Q_beta = -omega |omega| (1/2 rho_air C_d b [(a2 + L)^4 - a2^4] / 4
    + 1/2 rho_air (C_d A)_head (a2 + L)^3); the quadrature is exact on that quartic."""
    s = load_subject("R_aero")
    m, p, club = model_for(s), parameter_vector(s), s.club
    lay = m.layout
    x = np.zeros(m.nx)
    x[lay.theta], x[lay.beta], x[lay.beta_dot] = 2.0, 0.7, omega
    Q = np.asarray(m.drag(x, p)[0]).ravel()
    a, reach = club.aero, club.a2 + club.a3
    shaft = 0.5 * a.air_density * a.drag_coefficient * a.width[0] * (reach**4 - club.a2**4) / 4
    head = 0.5 * a.air_density * a.head_drag_area * reach**3
    assert Q[lay.beta] == pytest.approx(-omega * abs(omega) * (shaft + head), rel=1e-9)
