"""Impedance control on the truer plant (issue 20 section 3): any robot club, any golfer club.

The plant in the closed loop and the golfer's reference swing run on their club's model (the
stiffened, tapered or N-mode shaft the club file asks for); the controller (Eq. 35) does not model
the shaft at all. Each claim against a check that does not go through the code it tests.
"""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from golfswing_ocp.cli import main
from golfswing_ocp.impedance import (
    arm_inertia,
    build_controller,
    emulate,
    emulation_report,
    load_impedance_config,
    plant_period_function,
)
from golfswing_ocp.model import MASS_MARGIN_MIN, ModelValidityError, model_for, parameter_vector
from golfswing_ocp.params import load_subject
from golfswing_ocp.simulate import simulate
from golfswing_ocp.stepsize import StepSizeError

ARM_BOUND_DEG = 1.0  # SPEC 5, as tests/test_impedance.py: the paper's club reaches 0.26 deg
CLUB_BOUND_DEG = 2.0  # twice the arm's, as there
#: The robot's head speed follows the stiffening's effect on the golfer's within this (m/s); the
#: effect itself is ~0.14 m/s for H1 (16.19 -> 16.05 m/s) and the noise moves it by < 0.005 m/s.
SHIFT_TOL_M_S = 0.01


@pytest.fixture(scope="module")
def config():
    return load_impedance_config("impedance_R")


def holding(subject, club_of: str):
    """``subject`` holding the club of the subject file ``club_of``."""
    return replace(subject, club=load_subject(club_of).club)


@pytest.fixture(scope="module")
def runs(config):
    """H1 on the paper's club, the tapered one and the stiffened 3-mode one (noise, seed 1)."""
    R, H1 = load_subject("R"), load_subject("H1")
    out = {}
    for club in ("R", "R_tapered", "R_stiffened_3modes"):
        out[club] = emulation_report(holding(H1, club), holding(R, club), config, noise=True, seed=1)
    return out


# --------------------------------------------------------------------------------------------
# the closed loop on the truer plant
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("club", "layout"), [
    ("R_tapered", "8 states (2 modes, stiffened)"),
    ("R_stiffened_3modes", "10 states (3 modes, stiffened)"),
])  # fmt: skip
def test_emulation_on_a_truer_club_follows_the_golfer(runs, club, layout):
    s, curves = runs[club]
    assert s["layout"] == layout
    assert curves["robot"].x.shape[1] == curves["golfer"].x.shape[1] == int(layout.split()[0])
    numbers = [v for v in s.values() if isinstance(v, float)]
    assert all(math.isfinite(v) for v in numbers)
    assert s["max_abs_error_theta_deg"] <= ARM_BOUND_DEG
    assert s["max_abs_error_beta_deg"] <= CLUB_BOUND_DEG
    assert s["robot_head_speed_m_s"] == pytest.approx(s["golfer_head_speed_m_s"], rel=0.02)
    assert s["robot_impact_time_s"] == pytest.approx(s["golfer_impact_time_s"], abs=2e-3)
    assert s["replay_max_abs_error_theta_deg"] > 10 * s["max_abs_error_theta_deg"]  # H1's heavy arm


@pytest.mark.parametrize("club", ["R_tapered", "R_stiffened_3modes"])
def test_the_robot_carries_the_shafts_effect_on_the_head_speed(runs, club):
    """The golfer's reference swing is on the truer shaft and so is the plant: the robot's head
    speed moves from the paper's club to this one as the golfer's does."""
    paper, truer = runs["R"][0], runs[club][0]
    golfer_shift = truer["golfer_head_speed_m_s"] - paper["golfer_head_speed_m_s"]
    robot_shift = truer["robot_head_speed_m_s"] - paper["robot_head_speed_m_s"]
    assert abs(golfer_shift) > 10 * SHIFT_TOL_M_S  # there is an effect to carry
    assert robot_shift == pytest.approx(golfer_shift, abs=SHIFT_TOL_M_S)
    golfer_own = simulate(holding(load_subject("H1"), club))  # the golfer's swing, on its own
    assert truer["golfer_head_speed_m_s"] == pytest.approx(golfer_own.head_speed, rel=1e-12)


def test_a_shaft_bent_beyond_its_model_is_refused_in_the_closed_loop(config):
    """A shaft 10x softer than the robot's bends past the stiffened model's range: the closed loop
    refuses it where the open-loop simulator does, not with a non-finite state after it."""
    soft = load_subject("R_stiffened").club
    soft = replace(soft, EI=soft.EI / 10)
    R, H1 = load_subject("R"), load_subject("H1")
    with pytest.raises(ModelValidityError, match=f"mass-matrix margin 0.4\\d+ < {MASS_MARGIN_MIN}") as closed:
        emulate(replace(H1, club=soft), replace(R, club=soft), config)
    with pytest.raises(ModelValidityError) as open_loop:
        simulate(replace(H1, club=soft))
    t_closed, t_open = (float(str(e.value).split("at t = ")[1].split(" s")[0]) for e in (closed, open_loop))
    assert t_closed == pytest.approx(t_open, abs=2e-3)  # the robot follows the golfer up to there


# --------------------------------------------------------------------------------------------
# the plant's step is the model's RK4, by an independent route
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["tracking", "saturated"])
def test_plant_period_is_rk4_of_the_model_under_the_pi_driver(config, command):
    """One controller period of the stiffened 3-mode plant from a bent mid-swing state equals RK4
    written out here on the model's ``f`` with the PI law, torque limit and anti-windup by hand;
    the force sample is the period mean of the model's loads (Eq. 36 for Fn)."""
    robot = load_subject("R_stiffened_3modes")
    model, p = model_for(robot), parameter_vector(robot)
    lay, drv, h = model.layout, config.driver, robot.swing.dt
    x0 = simulate(robot).x[2000]  # 0.2 s: the shaft bent, the wrist off the stopper (0.17 s)
    assert np.abs(x0[list(lay.q)]).max() > 1e-3 and x0[lay.beta] < robot.wrist.beta_s - 0.05
    integ0 = 0.7
    omega_ref = x0[lay.theta_dot] + (0.5 if command == "tracking" else 50.0)
    out = plant_period_function(config, replace(robot, name="R"), model)(x0, integ0, omega_ref, p)
    x_next, integ_next, F_next, tau_mean, x_fine, tau_fine = (np.array(v) for v in out)

    def f(x, tau):
        return np.array(model.f(x, [tau, 0.0], p)).ravel()

    x, integ, taus, forces = x0.copy(), integ0, [], []
    n_sub = round(config.sensors.sample_time / h)
    for k in range(n_sub):
        err = omega_ref - x[lay.theta_dot]
        free = drv.kp * err + integ
        tau = min(max(free, -drv.torque_limit), drv.torque_limit)
        k1 = f(x, tau)
        k2 = f(x + h / 2 * k1, tau)
        k3 = f(x + h / 2 * k2, tau)
        k4 = f(x + h * k3, tau)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        integ += drv.ki * h * err * (abs(free) < drv.torque_limit)
        taus.append(tau)
        loads = model.loads(x, [tau, 0.0], p)
        forces.append([-float(loads[4]) / config.sensors.lever_arm_b_m, float(loads[2]), float(loads[3])])
        np.testing.assert_allclose(x_fine[:, k], x, rtol=1e-11, atol=1e-12)
    saturated = sum(abs(t) == drv.torque_limit for t in taus)
    assert (saturated == n_sub) if command == "saturated" else (saturated == 0)
    np.testing.assert_allclose(x_next.ravel(), x, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(tau_fine.ravel(), taus, rtol=1e-12)
    assert integ_next.item() == pytest.approx(integ, rel=1e-12)
    assert tau_mean.item() == pytest.approx(np.mean(taus), rel=1e-12)
    np.testing.assert_allclose(F_next.ravel(), np.mean(forces, axis=0), rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------------------------------------
# what of the controller depends on the club
# --------------------------------------------------------------------------------------------
def test_the_controller_does_not_model_the_shaft(config):
    """Eq. 35 with its reaction (Eqs. 36, 41), arm gravity and friction: the same Function
    values for the paper's shaft and the stiffened 3-mode one (same sensor mass ms), on a tilted
    plane so that the golfer's arm gravity f_gh is not zero; only ms changes it."""
    R, H2 = load_subject("R"), load_subject("H2")
    tilted = replace(H2, swing=replace(H2.swing, plane_inclination=math.radians(30.0)))
    rng = np.random.default_rng(7)
    inputs = [(config.sensors.sample_time, int(rng.integers(0, 51200)), int(rng.integers(-2000, 2000)),
               *rng.normal(0.0, 50.0, 3), float(rng.normal(0.0, 10.0)), rng.normal(0.0, 1.0, 5))
              for _ in range(20)]  # fmt: skip

    def commands(club_of, **club_changes):
        club = replace(load_subject(club_of).club, **club_changes)
        ctrl = build_controller(replace(tilted, club=club), replace(R, club=club), config)
        return np.array([np.array(ctrl.step(*args)[1]).ravel() for args in inputs])

    paper = commands("R")
    np.testing.assert_array_equal(commands("R_stiffened_3modes"), paper)
    np.testing.assert_array_equal(commands("R_tapered"), paper)  # a profile, but the same ms
    assert np.abs(commands("R", ms=0.3) - paper).max() > 1e-6  # ms does enter (Eq. 41)


def test_the_inertia_the_motor_drives_at_rest_is_the_rigid_bodys(config):
    """At rest with the shaft straight, the shortening and the extra modes add nothing to the
    arm's inertia (the stiffening is quadratic in q): the loop design sees the paper's numbers."""
    R = load_subject("R")
    for club in ("R_stiffened", "R_stiffened_3modes"):
        for point in ("locked", "free"):
            assert arm_inertia(holding(R, club), point) == pytest.approx(arm_inertia(R, point), rel=1e-12)


# --------------------------------------------------------------------------------------------
# the command
# --------------------------------------------------------------------------------------------
def test_cli_emulates_with_any_club(capsys):
    assert main(["emulate", "H2", "--club", "R_stiffened_3modes", "--no-noise", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["layout"] == "10 states (3 modes, stiffened)" and out["robot"] == "R"
    assert out["club"] == load_subject("R_stiffened_3modes").club.name
    assert out["max_abs_error_theta_deg"] <= ARM_BOUND_DEG
    assert main(["emulate", "H1_tapered", "--club", "club_tapered_example", "--no-noise"]) == 0
    assert "8 states (2 modes, stiffened)" in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "words"), [
    (["emulate", "H1_stiffened"], "--club CLUB gives both one"),  # the golfer's club is not R's
    (["emulate", "H1_stiffened", "--robot", "R_stiffened"], "--robot R --club R_stiffened"),
    (["emulate", "H1", "--club", "impedance_R"], "--club impedance_R: "),
])  # fmt: skip
def test_cli_names_what_to_give_for_another_club(capsys, argv, words):
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def test_a_plant_step_the_clubs_modes_cannot_take_is_refused(config):
    """Six modes at a 1 ms plant step: the sixth (4446 rad/s) is beyond RK4's stability, and the
    closed loop refuses the step by simulate's rule before running."""
    R, H1 = load_subject("R_stiffened"), load_subject("H1")
    club = replace(R.club, modes=6, d=(*R.club.d, *[R.club.d[-1]] * 4))
    robot = replace(R, name="R", club=club, swing=replace(R.swing, dt=1e-3))
    with pytest.raises(StepSizeError, match=r"shaft mode 6\).*beyond RK4's stability"):
        emulate(replace(H1, club=club), robot, config)
