"""Issue 19 section 1, one layout read from the model: a parameter vector, a state or a model of
another layout than the structure it is used with is an InputError naming both layouts (or,
where a module was written for the paper's two modes, now simply works on another layout)."""

import dataclasses
import re
import shutil

import numpy as np
import pytest

from golfswing_ocp.cbuild import find_compiler
from golfswing_ocp.codegen import SilLibrary, cached_build
from golfswing_ocp.errors import InputError
from golfswing_ocp.identify_engine import apply_unknowns, nominal_unknowns
from golfswing_ocp.identify_settings import load_identify_settings
from golfswing_ocp.impedance import compare_swings, load_impedance_config, plant_period_function
from golfswing_ocp.leanstep import derive_for
from golfswing_ocp.model import PAPER_LAYOUT, Layout, build_model, parameter_vector, set_parameters
from golfswing_ocp.paper import head_speed_history
from golfswing_ocp.params import load_subject
from golfswing_ocp.ringdown import clamped_club_response
from golfswing_ocp.sensors import load_sensor_config, sample_swing
from golfswing_ocp.simulate import (
    EVENT_MARGIN,
    EVENT_MARGIN_RATE,
    EVENT_POLAR,
    initial_state,
    integrate,
    probe_function,
    simulate,
)
from golfswing_ocp.sweep import simulate_batch

PAPER = PAPER_LAYOUT.describe()  # "8 states (2 modes, not stiffened)"


def said(words: str) -> str:
    """``pytest.raises`` pattern of a message containing ``words`` as written."""
    return re.escape(words)


def with_shaft(subject, modes: int, stiffening: bool):
    """``subject`` with its club's shaft options replaced (modal damping padded with zeros)."""
    club = dataclasses.replace(
        subject.club, modes=modes, geometric_stiffening=stiffening, d=(*subject.club.d, 0.0, 0.0)[:modes]
    )
    return dataclasses.replace(subject, club=club)


@pytest.fixture(scope="module")
def robot():
    return load_subject("R")


@pytest.fixture(scope="module")
def p3(robot):
    """A parameter vector of another layout than the paper's: 3 modes, stiffened."""
    return parameter_vector(with_shaft(robot, 3, True))


# --------------------------------------------------------------------------------------------
# identification: the unknowns are read at the layout's own indices
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("modes", "stiffening"), [(3, False), (1, True), (4, True)])
def test_unknowns_are_read_and_written_at_the_layouts_indices(robot, modes, stiffening):
    p = parameter_vector(with_shaft(robot, modes, stiffening))
    p = set_parameters(p, c=0.125, d1=0.375, EI=9.5, J1=0.8)
    names = ("c", "d1", "EI", "J1")
    assert np.allclose(nominal_unknowns(p, names), [0.125, 0.375, 9.5, 0.8], rtol=1e-14, atol=0)
    q = apply_unknowns(p, names, [0.25, 0.5, 11.0, 0.9])
    lay = Layout.of(q)
    assert [q[lay.param_index(n)] for n in names] == pytest.approx([0.25, 0.5, 11.0, 0.9], rel=1e-12)


def test_a_free_state_the_layout_lacks_is_named():
    settings = dataclasses.replace(load_identify_settings(), free_states=("theta", "q3"))
    assert settings.free_state_indices(Layout(3)) == (0, 4)
    want = f"free_initial_state names q3, which the model of layout {PAPER}"
    with pytest.raises(InputError, match=said(want)):
        settings.free_state_indices(PAPER_LAYOUT)


# --------------------------------------------------------------------------------------------
# the simulator, the paper's histories and the batch: a mismatch names both layouts
# --------------------------------------------------------------------------------------------
def test_integrate_with_another_layouts_parameters_names_both(robot, p3):
    model = build_model()
    want = f"parameter vector p is of layout 10 states (3 modes, stiffened), expected {PAPER}"
    with pytest.raises(InputError, match=said(want)):
        integrate(model, initial_state(robot), p3, robot.torque, robot.swing.dt, 3)
    want = f"start state x0 has 10 state entries; the model is of layout {PAPER}"
    with pytest.raises(InputError, match=said(want)):
        integrate(model, np.zeros(10), parameter_vector(robot), robot.torque, robot.swing.dt, 3)


def test_simulate_with_another_layouts_parameters_names_both(robot, p3):
    with pytest.raises(InputError, match=said(f"of layout 10 states (3 modes, stiffened), expected {PAPER}")):
        simulate(robot, p=p3)


def test_a_batch_of_two_shafts_names_both_layouts(robot):
    want = f"its club's is of layout 8 states (2 modes, stiffened), the batch's {PAPER}"
    with pytest.raises(InputError, match=said(want)):
        simulate_batch([robot, with_shaft(robot, 2, True)], model=build_model())


def test_a_swing_whose_states_and_parameters_disagree_is_refused(robot):
    swing = simulate(robot)
    mixed = dataclasses.replace(swing, p=parameter_vector(with_shaft(robot, 3, False)))
    want = "has 8 state entries; the model is of layout 10 states (3 modes"
    with pytest.raises(InputError, match=said(want)):
        head_speed_history(mixed)
    want = "states have 8 entries, but its parameter vector is of layout 10 states"
    with pytest.raises(InputError, match=said(want)):
        sample_swing(mixed, load_sensor_config("impedance_R"))


# --------------------------------------------------------------------------------------------
# ring-down and impedance run on any club; parameters of another layout are named with both
# --------------------------------------------------------------------------------------------
def test_ringdown_with_another_layouts_parameters_names_both(robot, p3):
    want = f"ring-down is of layout 10 states (3 modes, stiffened), expected {PAPER}"
    with pytest.raises(InputError, match=said(want)):
        clamped_club_response(robot, (0.01, 0.0), 0.05, 1000.0, 2, p=p3)
    want = f"q0 has 3 modal amplitudes; the club's model is of layout {PAPER}"
    with pytest.raises(InputError, match=said(want)):
        clamped_club_response(robot, (0.01, 0.0, 0.0), 0.05, 1000.0, 2)


def test_the_ringdown_runs_on_another_shaft(robot):
    """No paper_model guard (issue 20): a 3-mode club rings down on its own layout's graph
    (tests/test_ringdown.py fits its modes)."""
    t, acc = clamped_club_response(with_shaft(robot, 3, False), (0.01, 0.0, 0.0), 0.05, 1000.0, 2)
    assert t.size == acc.size == 51 and np.all(np.isfinite(acc)) and abs(acc[0]) > 0


def test_impedance_plant_on_another_layouts_model_names_both(robot):
    config = load_impedance_config("impedance_R")
    want = f"plant is of layout 10 states (3 modes, not stiffened), expected {PAPER}"
    with pytest.raises(InputError, match=said(want)):
        plant_period_function(config, robot, build_model(n_modes=3))


def test_comparing_swings_of_two_layouts_is_refused():
    t = np.linspace(0.0, 0.1, 5)
    with pytest.raises(InputError, match="golfer's run has 8 states and the robot's 10"):
        compare_swings(t, np.zeros((5, 8)), t, np.zeros((5, 10)))
    errors = compare_swings(t, np.zeros((5, 10)), t, np.ones((5, 10)))  # any layout compares
    assert set(errors) == {"t", "theta", "beta", "theta_dot", "beta_dot"}


# --------------------------------------------------------------------------------------------
# codegen: the SIL plant's layout is the generated code's, and a p of another one is named
# --------------------------------------------------------------------------------------------
def test_the_sil_plant_refuses_a_parameter_vector_of_another_layout(robot, p3):
    if find_compiler() is None or shutil.which("make") is None:
        pytest.skip("no C compiler or no make: the generated C cannot be built")
    lib = SilLibrary(cached_build(load_subject("H1"), robot))
    assert lib.build.code.layout == PAPER_LAYOUT
    want = f"the plant's parameter vector p is of layout 10 states (3 modes, stiffened), expected {PAPER}"
    with pytest.raises(InputError, match=said(want)):
        lib.run(1, p=p3)


def test_the_event_indices_name_the_probes_entries(robot):
    """The in-step root finds read the probe's events by name: polar angle and stopper margin."""
    model, p = build_model(), parameter_vector(robot)
    lean, pd = derive_for(model, p)
    x = initial_state(robot)
    probe = probe_function(model, "vm", lean)
    x_next, events = (np.array(v).ravel() for v in probe(x, np.zeros((2, 3)), p, pd, 0.0))
    _, _, polar, _ = model.head(x_next, p)
    _, margin = model.stopper(x_next, p)
    assert events[EVENT_POLAR] == pytest.approx(float(polar), rel=1e-14)
    assert events[EVENT_MARGIN] == pytest.approx(float(margin), rel=1e-14)
    assert events.size == EVENT_MARGIN_RATE + 1
