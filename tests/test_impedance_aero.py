"""Impedance control with air drag (issue 21 section 3): the loads the sensors read, the closed loop.

- Newton-Euler on the drag club: the full model's arm acceleration (Lagrange, the drag as
  ``J^T F``) equals the arm alone driven by its shoulder torque and the club's reaction of
  ``model.loads`` (the club's momentum rate less gravity less the drag's resultant and moment);
- with C_d = 0 and no head drag area the loads and the sensors' forces are the drag-free graph's;
- the closed loop on the drag club tracks the golfer holding the same club in the same air, by
  far closer than the drag-free golfer's swing: the plant carries the drag and the wrist sensor
  hands its share to the virtual arm; `golfswing emulate H1 --club club_robot_aero` runs it.
  (SIL equals this loop on the drag club: tests/test_codegen_club.py.)
"""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from golfswing_ocp.cli import main
from golfswing_ocp.errors import InputError
from golfswing_ocp.impedance import build_controller, emulation_report, load_impedance_config
from golfswing_ocp.impedance.report import compare_swings, error_table
from golfswing_ocp.model import model_for, parameter_vector, set_parameters
from golfswing_ocp.params import load_subject
from golfswing_ocp.sensors import sensor_functions

RNG = np.random.default_rng(20261222)
TOL = 1e-9  # two routes of the same graph, round-off only (as tests/test_model.py's two routes)
#: in-plane gravity (m/s^2) of a plane tilted by 35 deg, so that the arm's gravity torque enters too
G_TILTED = 9.81 * math.sin(math.radians(35.0))


@pytest.fixture(scope="module")
def aero():
    """(model, p) of the robot R_aero (club_robot_aero: stiffened shaft, flat bar face-on)."""
    s = load_subject("R_aero")
    return model_for(s), set_parameters(parameter_vector(s), g0=G_TILTED)


def _states(n, lay):
    """Swing-like states: arm and club rates of tens of rad/s (drag of tens of N on the club),
    the shaft bent by centimetres."""
    x = np.zeros((n, lay.nx))
    x[:, lay.theta] = RNG.uniform(-math.pi, 2 * math.pi, n)
    x[:, lay.beta] = RNG.uniform(math.pi / 2 - 0.5, math.pi / 2 + 0.02, n)
    x[:, list(lay.q)] = RNG.normal(0, 0.02, (n, lay.n_modes))
    x[:, [lay.theta_dot, lay.beta_dot]] = RNG.normal(0, 30, (n, 2))
    x[:, list(lay.q_dot)] = RNG.normal(0, 3, (n, lay.n_modes))
    return x


def test_the_arm_alone_under_the_drag_clubs_reaction_moves_as_the_full_model(aero):
    """J1 theta'' = tau1 + f_g + (club's torque on the arm), with the drag in both: the left side
    from the Lagrange equations (drag as Q = J^T F), the right from Newton-Euler on the club's
    momentum with the drag's moment about O; and the same torque from the wrist force and the
    joint torque. The drag's share is checked to be far above the tolerance."""
    model, p = aero
    lay = model.layout
    P = dict(zip(lay.param_names, p, strict=True))
    p_still = set_parameters(p, cd=0.0, cdA_head=0.0)
    shares = []
    for x in _states(40, lay):
        u = RNG.normal(0, 20, 2)
        torque, F_arm, _, _, tau_stop, qdd = (np.array(v).ravel() for v in model.loads(x, u, p))
        f_g = -P["g0"] * P["m1l1"] * math.cos(x[lay.theta])
        assert torque[0] == pytest.approx(P["J1"] * qdd[lay.theta] - u[0] - f_g, rel=TOL, abs=TOL)
        n_th = np.array([-math.sin(x[lay.theta]), math.cos(x[lay.theta])])
        joint = u[1] + tau_stop[0] - P["c"] * x[lay.beta_dot]
        assert torque[0] == pytest.approx(P["a1"] * F_arm @ n_th + joint, rel=TOL, abs=TOL)
        shares.append(abs(torque[0] - float(model.loads(x, u, p_still)[0])))
    assert np.median(shares) > 1e-2  # N m: the drag's share of the reaction, 1e7 times TOL


def test_zero_drag_gives_the_drag_free_loads_and_sensor_forces(aero):
    """C_d = 0 and a zero head drag area: the aero graph's loads and sensor forces are those of
    the drag-free graph of the same club (club_robot_stiffened), bit for bit."""
    model, p = aero
    free_subject = load_subject("R_stiffened")
    free = model_for(free_subject)
    p_free = set_parameters(parameter_vector(free_subject), g0=G_TILTED)
    n = free.layout.n_params
    assert not free.layout.aero and model.layout.aero and p.size > n
    np.testing.assert_array_equal(p[:n], p_free)  # the drag's entries come last
    p0 = set_parameters(p, cd=0.0, cdA_head=0.0)
    sensors = load_impedance_config("impedance_R").sensors
    forces = sensor_functions(sensors, model.layout).forces
    forces_free = sensor_functions(sensors, free.layout).forces
    for x in _states(20, model.layout):
        u = RNG.normal(0, 20, 2)
        for got, want in zip(model.loads(x, u, p0), free.loads(x, u, p_free), strict=True):
            np.testing.assert_array_equal(np.array(got), np.array(want))
        for got, want in zip(forces(x, u, p0), forces_free(x, u, p_free), strict=True):
            np.testing.assert_array_equal(np.array(got), np.array(want))
        drag_share = np.array(model.loads(x, u, p)[1]) - np.array(free.loads(x, u, p_free)[1])
        assert np.max(np.abs(drag_share)) > 1e-3  # N: with its C_d the drag moves the wrist force


ARM_BOUND_DEG, CLUB_BOUND_DEG = 1.0, 2.0  # SPEC 5's bounds, as tests/test_impedance_truer.py
#: The emulation on the drag club is as accurate as on the same club without drag, within this
#: factor on the club angle's max and RMS errors (drag club 0.080 / 0.024 deg against 0.066 /
#: 0.025 deg). A wrist sensor that missed the drag's share (the club's momentum rate less gravity
#: only) gives 0.254 / 0.065 deg, and a plant without the drag follows the drag-free golfer, 7 deg off.
ACCURACY_FACTOR = 1.5


def _emulation(club):
    """R emulating H1, both holding ``club``, as `golfswing emulate H1 --club` runs it."""
    robot, golfer = replace(load_subject("R"), club=club), replace(load_subject("H1"), club=club)
    return emulation_report(golfer, robot, load_impedance_config("impedance_R"), seed=0)


@pytest.fixture(scope="module")
def drag_emulation():
    """(summary, curves) of R emulating H1 on club_robot_aero, noise on, seed 0."""
    return _emulation(load_subject("R_aero").club)


def test_emulation_on_the_drag_club_tracks_the_golfer_in_the_same_air(drag_emulation):
    """R emulating H1, both holding the drag club: within SPEC 5's bounds of the golfer's own
    swing (open loop, ``simulate``, no sensor or controller in it), at the golfer's head speed
    and impact time, and as accurate as the same emulation on the club without drag. The
    drag-free golfer's swing is far further away (the drag slows the head): a plant without the
    drag, or a wrist sensor without its share, could not pass."""
    summary, curves = drag_emulation
    still, still_curves = _emulation(load_subject("R_stiffened").club)
    assert "air drag" in summary["layout"] and "air drag" not in still["layout"]
    club_err = summary["max_abs_error_beta_deg"]
    assert summary["max_abs_error_theta_deg"] < ARM_BOUND_DEG and club_err < CLUB_BOUND_DEG
    for key in ("max_abs_error_beta_deg", "rms_error_beta_deg", "max_abs_error_theta_deg"):
        assert summary[key] < ACCURACY_FACTOR * still[key], key
    speed = summary["golfer_head_speed_m_s"]
    assert abs(summary["robot_head_speed_m_s"] - speed) < 0.01 * speed
    assert abs(summary["robot_impact_time_s"] - summary["golfer_impact_time_s"]) < 2e-3
    assert still["golfer_head_speed_m_s"] > speed + 0.3  # m/s: the drag slows the golfer's head
    golfer_free, robot_run = still_curves["golfer"], curves["robot"]
    off = error_table(compare_swings(golfer_free.t, golfer_free.x, robot_run.t, robot_run.x))
    assert off["max_abs_error_beta_deg"] > 10 * club_err


def test_the_emulate_command_runs_on_the_drag_club(drag_emulation, capsys):
    """`golfswing emulate H1 --club club_robot_aero --json` (refused before issue 21 section 3):
    exit 0, the drag layout named, and the library's numbers for the same club and seed."""
    assert main(["emulate", "H1", "--club", "club_robot_aero", "--json"]) == 0
    said = json.loads(capsys.readouterr().out)
    summary, _ = drag_emulation
    assert said["layout"] == "8 states (2 modes, stiffened, air drag)" == summary["layout"]
    for key in ("max_abs_error_beta_deg", "robot_head_speed_m_s", "golfer_head_speed_m_s"):
        assert said[key] == pytest.approx(summary[key], rel=1e-12), key


def test_a_golfer_holding_another_clubs_drag_is_refused_naming_its_keys():
    """Eq. 41 needs the robot's club in the golfer's hands: a golfer whose club has no drag, or
    another C_d, is refused, the message giving both clubs' drag keys."""
    config = load_impedance_config("impedance_R")
    club = load_subject("R_aero").club
    robot = replace(load_subject("R"), club=club)
    bare = replace(load_subject("H1"), club=replace(club, aero=None))
    with pytest.raises(InputError) as e:
        build_controller(bare, robot, config)
    said = str(e.value)
    assert "shaft.aero and head.aero = none (no drag)" in said
    assert "section 'flat_bar', width_m 0.0298, drag_coefficient 1.5" in said
    thinner = replace(load_subject("H1"), club=replace(club, aero=replace(club.aero, drag_coefficient=1.2)))
    with pytest.raises(InputError, match="drag_coefficient 1.2") as e:
        build_controller(thinner, robot, config)
    assert "drag_coefficient 1.5" in str(e.value)
