"""The simulator: SPEC 4's check value, events located inside the step, errors that say so."""

import math

import numpy as np
import pytest

from golfswing_ocp.cbuild import find_compiler
from golfswing_ocp.model import build_model
from golfswing_ocp.params import load_subject
from golfswing_ocp.simulate import NoImpactError, simulate


@pytest.fixture(scope="module")
def robot_swing():
    return simulate(load_subject("R"))  # the robot replays H1's 25 N m trapezoid


def test_spec_check_value_of_an_independent_derivation(robot_swing):
    r = robot_swing
    assert r.impact_time == pytest.approx(0.30869, abs=1e-5)
    assert r.head_speed == pytest.approx(22.516, abs=1e-3)
    assert math.degrees(r.x[-1, 0]) == pytest.approx(266.78, abs=0.01)
    assert math.degrees(r.x[-1, 1]) == pytest.approx(-6.31, abs=0.01)
    assert r.release_time == pytest.approx(0.1735, abs=5e-4)


def test_impact_is_located_inside_the_step(robot_swing):
    r, model = robot_swing, build_model()
    polar = float(model.head(r.x[-1], r.p)[2]) % (2 * math.pi)
    assert polar == pytest.approx(math.radians(270.0), abs=1e-10)
    steps = r.impact_time / r.meta["dt"]
    assert abs(steps - round(steps)) > 1e-6  # not snapped to the grid
    assert r.t[-2] < r.impact_time < r.t[-2] + r.meta["dt"]


def test_release_is_the_end_of_the_contact_interval(robot_swing):
    r, model = robot_swing, build_model()
    margin = np.array(model.stopper.map(r.t.size)(r.x.T, r.p)[1]).ravel()
    on = r.t[margin > 0]
    assert on.max() <= r.release_time < on.max() + r.meta["dt"]
    assert np.all(margin[r.t > r.release_time] <= 0)  # for good


def test_head_speed_is_the_tip_velocity_with_bending(robot_swing):
    r, model = robot_swing, build_model()
    # second route: finite difference of the head position over the last full steps
    pos = np.array(model.head.map(r.t.size)(r.x.T, r.p)[0]).T
    v_fd = np.linalg.norm((pos[-2] - pos[-4]) / (r.t[-2] - r.t[-4]))
    assert v_fd == pytest.approx(r.head_speed, rel=2e-3)


def test_paper_fig11_observation():
    """H1 and H2 club motions almost the same, H3's different; the arm motions all differ."""
    res = {n: simulate(load_subject(n)) for n in ("H1", "H2", "H3")}
    tc = np.arange(0.0, min(r.impact_time for r in res.values()), 1e-3)
    beta = {n: np.degrees(np.interp(tc, r.t, r.beta)) for n, r in res.items()}
    theta = {n: np.degrees(np.interp(tc, r.t, r.theta)) for n, r in res.items()}
    d12 = np.abs(beta["H1"] - beta["H2"]).max()
    d13 = np.abs(beta["H1"] - beta["H3"]).max()
    assert d12 < 3.0 and d13 > 3 * d12
    assert np.abs(theta["H1"] - theta["H2"]).max() > 5.0
    # the golfers reach the ball about 0.1 s after their torque ended (SPEC 4)
    for r in res.values():
        assert 0.05 < r.impact_time - 0.29 < 0.15


def test_a_swing_that_never_arrives_is_an_error():
    s = load_subject("H3")
    with pytest.raises(NoImpactError, match="never reached the ball angle 270.0 deg"):
        simulate(s, t_max=0.2)
    with pytest.raises(NoImpactError):
        simulate(s, torque=lambda t: 0.0 * t)


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")
def test_compiled_backend_matches_the_virtual_machine(robot_swing):
    c = simulate(load_subject("R"), backend="compiled")
    assert c.x == pytest.approx(robot_swing.x, abs=1e-10)
    assert c.impact_time == pytest.approx(robot_swing.impact_time, abs=1e-12)


def test_the_engine_steps_the_model_graph(robot_swing):
    """Second route: the model's own RK4 step (model.step, not the lean one) iterated in Python
    over the same inputs reaches the same states; and the impact lies inside the last step."""
    r, model = robot_swing, build_model()
    s = load_subject("R")
    dt, x = r.meta["dt"], r.x[0]
    for k in range(r.t.size - 2):
        U = np.zeros((2, 3))
        U[0] = s.torque(k * dt + np.array([0.0, dt / 2, dt]))
        x = np.asarray(model.step(x, U, r.p, dt)).ravel()
    assert np.abs(x - r.x[-2]).max() <= 1e-10 * np.abs(r.x[-2]).max()


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")
def test_the_compiled_lane_kernel_is_simulate_lane_by_lane():
    """A batch split between two threads (two parts of 65 lanes), each part more lanes than a
    kernel block, trapezoids of several peaks and a torque that is no trapezoid (its own group):
    each lane is simulate() of its case."""
    from golfswing_ocp.lanekernel import BLOCK
    from golfswing_ocp.model import model_for, parameter_vector
    from golfswing_ocp.simulate import SPLIT_LANES, run_lanes

    assert 65 >= max(SPLIT_LANES, BLOCK + 1)  # two parts, each of two blocks
    s = load_subject("H1")
    torques = [s.torque.scaled(22.0 + 0.05 * i) for i in range(130)]
    torques[1] = lambda t: 24.0 * np.clip(t / 0.12, 0.0, 1.0) * (t < 0.29)  # noqa: E731
    model = model_for(s)
    p = parameter_vector(s)
    out = run_lanes(model, [s] * 130, np.tile(p[:, None], (1, 130)), torques=torques, dt=s.swing.dt,
                    t_max=s.swing.t_max, backend="compiled", threads=2, modes=False)  # fmt: skip
    for i in (0, 1, 64, 65, 66, 129):
        ref = simulate(s, torque=torques[i])
        assert out[i].impact_time == pytest.approx(ref.impact_time, rel=1e-12)
        assert out[i].head_speed == pytest.approx(ref.head_speed, rel=1e-12)
        assert out[i].release_time == pytest.approx(ref.release_time, rel=1e-12)
        assert out[i].peak_tip_deflection == pytest.approx(ref.peak_tip_deflection, rel=1e-12)


def test_a_swing_does_not_inherit_the_inputs_of_the_one_before(robot_swing):
    """The engine's bound buffers outlive a swing: a wrist torque of one swing must not leak into
    the next swing that has none (nor its parameters into one of another club)."""
    s = load_subject("R")
    wrist = simulate(s, wrist_torque=lambda t: 0.5 + 0.0 * t)
    assert abs(wrist.impact_time - robot_swing.impact_time) > 1e-4  # the wrist torque matters
    simulate(load_subject("H3"))
    assert simulate(s).summary() == robot_swing.summary()


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")
def test_a_library_for_the_native_cpu_is_cached_per_instruction_set(tmp_path, monkeypatch):
    """Sessions on different CPUs may share a cache directory: a -march=native build made on an
    AVX-512 machine must not be loaded on an AVX2 one, so the key holds the CPU's ISA."""
    from golfswing_ocp import cbuild

    monkeypatch.setenv("GOLFSWING_CACHE", str(tmp_path))
    source = "int one(void) { return 1; }\n"
    here = cbuild.compile_source("one", source)
    portable = cbuild.library_path("one", ("k",), ("-O1",))
    native = cbuild.library_path("one", ("k",), ("-O3", "-march=native"))
    monkeypatch.setattr(cbuild, "cpu_isa", lambda: "another-cpu")
    assert cbuild.compile_source("one", source) != here  # CFLAGS hold -march=native
    assert cbuild.library_path("one", ("k",), ("-O3", "-march=native")) != native
    assert cbuild.library_path("one", ("k",), ("-O1",)) == portable
