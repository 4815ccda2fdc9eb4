"""``[shaft] kinematics = "second_order" | "fourth_order"`` (issue 19): the fourth-order stiffened
shaft is an option of the one model, default off.

The default (second order) must stay main's graph to the bit: :data:`MAIN` holds the operation
counts and one ``Model.f`` output measured on main (commit a30eb0f, before the option existed)
with the script of :func:`test_the_default_is_mains_graph_to_the_bit`. The fourth-order terms,
their cost and their accuracy against the chain are in tests/test_replay.py and docs/shaft.md.
"""

import dataclasses
import re

import casadi
import numpy as np
import pytest

from golfswing_ocp.cli import main
from golfswing_ocp.errors import InputError
from golfswing_ocp.leanstep import derive_for, lean_step
from golfswing_ocp.model import (
    MAX_MODES,
    Layout,
    ModelValidityError,
    build_model,
    model_for,
    param_names,
    parameter_vector,
    second_order_tip_limit,
)
from golfswing_ocp.params import ProblemFileError, load_club, load_subject, problems_dir
from golfswing_ocp.simulate import simulate

#: Measured on main (a30eb0f) with casadi MAIN_OPS_CASADI: (n_modes, stiffening) -> (Model.f,
#: Model.step, smooth Model.f, lean step with gravity, lean step without gravity and diagonal)
#: instruction counts. CasADi's common-subexpression elimination differs between its versions
#: (3.6.1 counts 195 for the first, not 191), so the counts are held only on that version (the
#: dev install's); the values of f below are held on any.
MAIN_OPS_CASADI = "3.8.2"
MAIN_OPS = {
    (1, False): (191, 703, 204, 472, 394),
    (1, True): (237, 879, 250, 592, 490),
    (2, False): (312, 1124, 325, 674, 551),
    (2, True): (446, 1636, 459, 980, 795),
    (3, False): (509, 1747, 522, 930, 726),
    (3, True): (787, 2808, 800, 1500, 1178),
}
#: Measured on main (a30eb0f): Model.f of the stiffened 2-mode graph at :func:`probe` for R's
#: club (shaft damping 0.3 per mode), u = (20, 1).
MAIN_F_2S = [
    5.571428571428571, 3.3571428571428577, 2.357142857142857, 2.7,
    1385.4631221603713, 22744.375616157187, 6579.252863661058, -3988.507839523024,
]  # fmt: skip


def probe(n: int, stiffening: bool):
    """The subject, parameter vector and state the MAIN numbers were taken at."""
    R = load_subject("R")
    club = dataclasses.replace(R.club, modes=n, d=(0.3,) * n, geometric_stiffening=stiffening)
    s = dataclasses.replace(R, club=club)
    nx = 2 * (2 + n)
    x = np.linspace(0.1, 0.9, nx) * np.array([1, 0.5] + [0.05] * n + [10, 5] + [3] * n)
    return s, parameter_vector(s), x


def fourth(subject, **club):
    c = dataclasses.replace(subject.club, geometric_stiffening=True, kinematics="fourth_order", **club)
    return dataclasses.replace(subject, club=c)


def test_the_default_is_mains_graph_to_the_bit():
    for (n, stiff), ops in MAIN_OPS.items():
        m = build_model(n_modes=n, stiffening=stiff, kinematics="second_order")
        assert m is build_model(n_modes=n, stiffening=stiff)  # the default is that option
        smooth = build_model("smooth", n_modes=n, stiffening=stiff, kinematics="second_order")
        lean = (lean_step(m, True), lean_step(m, False, True))
        got = (m.f.n_instructions(), m.step.n_instructions(), smooth.f.n_instructions(),
               *(v.step.n_instructions() for v in lean))  # fmt: skip
        if casadi.__version__ == MAIN_OPS_CASADI:
            assert got == ops, (n, stiff)
    s, p, x = probe(2, True)
    f = np.array(model_for(s).f(x, [20.0, 1.0], p)).ravel()
    # the same graph on the same machine repeats to the bit; 1e-13 allows another BLAS/libm
    assert np.allclose(f, MAIN_F_2S, rtol=1e-13, atol=0)


# --------------------------------------------------------------------------------------------
# The club file's key
# --------------------------------------------------------------------------------------------
def club_text(**shaft):
    text = (problems_dir() / "club_robot.toml").read_text(encoding="utf-8")
    lines = [ln for ln in text.splitlines() if not ln.startswith("geometric_stiffening")]
    extra = "".join(f"{k} = {v}\n" for k, v in shaft.items())
    return ("\n".join(lines) + "\n").replace("[head]", extra + "\n[head]")


def test_the_key_reaches_the_model(tmp_path):
    path = tmp_path / "club.toml"
    path.write_text(club_text(geometric_stiffening="true", kinematics='"fourth_order"'), encoding="utf-8")
    club = load_club(path)
    assert club.kinematics == "fourth_order"
    lay = model_for(club).layout
    assert lay == Layout(2, True, "fourth_order") and lay.fourth_order
    assert "fourth-order kinematics" in lay.describe()
    path.write_text(club_text(geometric_stiffening="true"), encoding="utf-8")
    assert load_club(path).kinematics == "second_order"  # the default
    assert load_club(problems_dir() / "club_robot.toml").kinematics == "second_order"


BAD_KEYS = {
    "without_stiffening": ({"geometric_stiffening": "false", "kinematics": '"fourth_order"'},
                           ["'shaft.kinematics'", "geometric_stiffening = true"]),
    "unknown_value": ({"geometric_stiffening": "true", "kinematics": '"third_order"'},
                      ["'shaft.kinematics'", "'second_order'", "'fourth_order'", "'third_order'"]),
    "not_a_string": ({"geometric_stiffening": "true", "kinematics": "4"}, ["'shaft.kinematics'", "string"]),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_KEYS))
def test_bad_kinematics_are_refused_with_file_line_and_key(tmp_path, capsys, case):
    shaft, expected = BAD_KEYS[case]
    club = tmp_path / "club.toml"
    club.write_text(club_text(**shaft), encoding="utf-8")
    with pytest.raises(ProblemFileError) as err:
        load_club(club)
    message = str(err.value)
    assert str(club) in message and re.search(r"line \d+", message), message
    for part in expected:
        assert part in message, message
    # the CLI: exit 2, the message on stderr
    subject = tmp_path / "R.toml"
    text = (problems_dir() / "R.toml").read_text(encoding="utf-8")
    subject.write_text(text.replace('club = "club_robot.toml"', 'club = "club.toml"'), encoding="utf-8")
    assert main(["simulate", str(subject)]) == 2
    assert "kinematics" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# The layout
# --------------------------------------------------------------------------------------------
def test_every_layout_has_its_own_parameter_length():
    """Layout.of tells layouts apart by the length of p: the 18 variants' lengths do not collide
    (measured; were they to, Layout.of would have to carry the layout, not infer it)."""
    shafts = ((False, "second_order"), (True, "second_order"), (True, "fourth_order"))
    layouts = [Layout(n, s, k) for n in range(1, MAX_MODES + 1) for s, k in shafts]
    assert len({lay.n_params for lay in layouts}) == len(layouts) == 18
    for lay in layouts:
        assert Layout.of(np.zeros(lay.n_params)) == lay
    second, four = param_names(2, True), param_names(2, True, "fourth_order")
    assert four[: len(second)] == second and len(four) == len(second) + 32  # the integrals appended
    with pytest.raises(ValueError, match="needs geometric stiffening"):
        Layout(2, False, "fourth_order")
    with pytest.raises(ValueError, match="kinematics must be one of"):
        param_names(2, True, "sixth_order")


def test_a_batch_of_mixed_kinematics_is_refused_naming_both_layouts():
    from golfswing_ocp.sweep import simulate_batch

    R = load_subject("R")
    second = dataclasses.replace(R, club=dataclasses.replace(R.club, geometric_stiffening=True))
    with pytest.raises(InputError, match="fourth-order kinematics"):
        simulate_batch([second, fourth(R)])


# --------------------------------------------------------------------------------------------
# The fourth-order graph
# --------------------------------------------------------------------------------------------
def test_the_fourth_order_step_is_the_graphs_own_and_differs_where_the_shaft_bends():
    R = load_subject("R")
    s4 = fourth(R)
    s2 = dataclasses.replace(s4, club=dataclasses.replace(s4.club, kinematics="second_order"))
    m4, p4 = model_for(s4), parameter_vector(s4)
    lean, pd = derive_for(m4, p4)
    assert np.array_equal(pd, p4)  # nothing derived: Model.f itself
    # its cost (docs/shaft.md): 6193 against the default's 795 for R's plane (g0 = 0)
    default = derive_for(model_for(s2), parameter_vector(s2))[0]
    assert lean.step.n_instructions() > 6 * default.step.n_instructions()
    x = np.array([2.0, 1.0, 0.02, -0.002, 30.0, -10.0, 5.0, 1.0])
    f4 = np.array(lean.f(x, [20.0, 0.0], pd)).ravel()
    assert np.array_equal(f4, np.array(m4.f(x, [20.0, 0.0], p4)).ravel())
    f2 = np.array(model_for(s2).f(x, [20.0, 0.0], parameter_vector(s2))).ravel()
    assert np.abs(f4 - f2).max() > 1e-4 * np.abs(f2).max()  # the fourth-order terms act
    x[2:4] = 0.0
    x[6:8] = 0.0  # a straight, still shaft: the fourth-order terms vanish with their derivatives
    f4 = np.array(m4.f(x, [20.0, 0.0], p4)).ravel()
    f2 = np.array(model_for(s2).f(x, [20.0, 0.0], parameter_vector(s2))).ravel()
    assert np.allclose(f4, f2, rtol=1e-12, atol=1e-12 * np.abs(f2).max())


def test_the_fourth_order_bound_lies_further_out_and_names_its_model():
    R = load_subject("R")
    second = dataclasses.replace(R, club=dataclasses.replace(R.club, geometric_stiffening=True))
    assert 0.17 < second_order_tip_limit(second) < 0.21  # main's bound (tests/test_stiffening.py)
    assert 0.27 < second_order_tip_limit(fourth(R)) < 0.31
    with pytest.raises(ModelValidityError, match="beyond the fourth-order stiffening model"):
        simulate(fourth(R, EI=0.1 * R.club.EI))
