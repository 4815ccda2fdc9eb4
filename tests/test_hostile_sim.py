"""Issue 18, the simulator's items: hostile inputs that gave wrong numbers, misleading messages or
work before a refusal (items 1-4, 22, 25-27, 30, 35, 36).

Every expected value comes from another route than the code under test: the closed-form
sqrt(EI) scaling of the clamped modes and modes.py on the scaled club, a run at a 10x finer
step, RK4's stability polynomial evaluated by numpy, the problem file's own text.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_clean_failure, edited_copy, run_cli

from golfswing_ocp import paper, params, stepsize
from golfswing_ocp import sweep as sw
from golfswing_ocp.errors import InputError
from golfswing_ocp.model import club_modes, model_for, parameter_vector, set_parameters
from golfswing_ocp.params import ProblemFileError, load_subject, problems_dir
from golfswing_ocp.simulate import simulate

PROBLEMS = problems_dir()
HOSTILE = Path(__file__).parent / "hostile" / "sim"
RK4_POLY = np.array([1 / 24, 1 / 6, 1 / 2, 1, 1])  # R(z) for np.polyval, not stepsize's polynomial

# the hostile problem-file edits of the hostile run (issue 18), each applied to H1 or its club
STOPPER = {ks: ("stopper_stiffness_n_m_rad = 1.0e4", f"stopper_stiffness_n_m_rad = {ks:g}")
           for ks in (5e6, 1e7, 1e8, 1e9)}  # fmt: skip
OVERDAMPED = ("mode_damping_n_s_m = [0.269, 0.490]", "mode_damping_n_s_m = [4000, 0.49]")
BALL_BEHIND = ("ball_angle_deg = 270.0", "ball_angle_deg = 40.0")


def _h1_file(tmp_path: Path, *edits: tuple[str, str], club_edits: tuple[tuple[str, str], ...] = ()) -> Path:
    """H1's file with textual edits; its club (by absolute path) with ``club_edits``."""
    club = PROBLEMS / "club_robot.toml"
    if club_edits:
        club = edited_copy(club, tmp_path / "club_edited.toml", *club_edits)
    return edited_copy(PROBLEMS / "H1.toml", tmp_path / "H1_edited.toml",
                       ('club = "club_robot.toml"', f'club = "{club}"'), *edits)  # fmt: skip


# --------------------------------------------------------------------------------------------
# 1. Every field of a result comes from the parameters simulated
# --------------------------------------------------------------------------------------------
def test_result_fields_come_from_the_parameters_simulated():
    s = load_subject("H1")
    club2 = replace(s.club, EI=2 * s.club.EI)
    r = simulate(s, p=set_parameters(parameter_vector(s), EI=2 * s.club.EI))
    # the clamped modes scale as sqrt(EI) (closed form), and modes.py on the stiffer club agrees
    np.testing.assert_allclose(r.omega, math.sqrt(2) * club_modes(s.club).omega, rtol=1e-9)
    np.testing.assert_allclose(r.omega, club_modes(club2).omega, rtol=1e-9)
    np.testing.assert_allclose(r.omega, [50.52, 420.44], atol=0.01)  # the true values
    # the swing of the stiffer club itself: every field the same as through p
    ref = simulate(replace(s, club=club2))
    for key in ("head_speed_m_s", "tip_slope_impact_deg", "ball_speed_m_s", "tip_deflection_impact_m"):
        assert r.summary()[key] == pytest.approx(ref.summary()[key], rel=1e-9), key
    # a p that changes what the club's shapes fix: the shape-based fields are not guessed
    with pytest.warns(UserWarning, match="Mc"):
        odd = simulate(s, p=set_parameters(parameter_vector(s), Mc=1.1 * parameter_vector(s)[4]))
    assert math.isnan(odd.tip_slope_impact) and math.isnan(odd.ball_speed) and odd.warnings


# --------------------------------------------------------------------------------------------
# 2. A release inside the impact step is root-found
# --------------------------------------------------------------------------------------------
def test_release_inside_the_impact_step_is_located():
    s = load_subject("H1")
    dt = s.swing.dt
    base = simulate(s)
    model, p = model_for(s.club), parameter_vector(s)
    k = int(base.release_time // dt)  # the step in which the wrist leaves the stopper
    frac = base.release_time / dt - k
    polar = np.unwrap([float(model.head(x, p)[2]) for x in base.x[k : k + 2]])
    # the ball half-way between the release and the end of that step: the impact step holds both
    ball = polar[0] + (polar[1] - polar[0]) * (frac + (1 - frac) / 2)
    case = replace(s, swing=replace(s.swing, ball_angle=float(ball)))
    coarse, fine = simulate(case), simulate(case, dt=dt / 10)
    assert math.floor(coarse.impact_time / dt) == k  # the construction holds
    assert coarse.release_time == pytest.approx(fine.release_time, abs=1e-8)  # main: off by ~9e-5 s
    assert coarse.release_time < coarse.impact_time


# --------------------------------------------------------------------------------------------
# 25, 26. The step rule sees every mode: the contact's and damping-dominated ones
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("lam", [370j, -6.45 + 370.2j, -6156.0, -3354 + 40750j, -1e3 + 50j, -2e4 + 3e4j])
def test_stable_step_is_where_rk4s_polynomial_leaves_the_unit_disc(lam):
    h = float(stepsize.stable_steps([lam])[0])
    inside = abs(np.polyval(RK4_POLY, lam * 0.999 * h))
    assert inside <= 1 + 1e-12
    if abs(lam.imag) > abs(lam.real):  # a lightly damped vibration: held to the undamped bound
        assert h == pytest.approx(min(h, stepsize.RK4_STABILITY / abs(lam)), rel=1e-12)
    else:
        assert abs(np.polyval(RK4_POLY, lam * 1.001 * h)) > 1


@pytest.mark.parametrize("ks", sorted(STOPPER))
def test_a_stiff_stopper_is_named_as_the_cause(tmp_path, ks):
    """Each of these contacts is beyond RK4's stability at the default step: refused, naming
    the stopper's keys and a step that resolves it (main gave 14-57 m/s with a shaft warning)."""
    s = load_subject(_h1_file(tmp_path, STOPPER[ks]))
    with pytest.raises(stepsize.StepSizeError) as info:
        simulate(s)
    msg = str(info.value)
    assert "stopper_stiffness_n_m_rad" in msg and f"{ks:g}" in msg and "use dt <" in msg, msg
    assert "shaft mode" not in msg, msg


def test_a_stiff_stopper_at_the_refusals_step_swings_like_the_papers_stopper(tmp_path):
    """The refusal's own remedy works: at its dt the same stopper swings (at most an accuracy
    warning is left), and the head speed is that of the paper's stopper within 1 % (a stiffer
    stopper barely changes the swing: the issue's dt = 1e-6 s run gave 16.194 against 16.191)."""
    s = load_subject(_h1_file(tmp_path, STOPPER[min(STOPPER)]))
    try:
        simulate(s)
    except stepsize.StepSizeError as exc:
        dt = float(str(exc).split("use dt < ")[1].split(" s")[0]) * 0.9
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = simulate(s, dt=dt)
    assert not [w for w in caught if "too long" in str(w.message)]
    ref = simulate(load_subject("H1"), dt=dt)
    assert r.head_speed == pytest.approx(ref.head_speed, rel=0.01)


def test_an_overdamped_mode_is_refused_naming_its_damping(tmp_path, workdir):
    path = _h1_file(tmp_path, club_edits=(OVERDAMPED,))
    with pytest.raises(stepsize.StepSizeError, match="mode_damping_n_s_m") as info:
        simulate(load_subject(path))
    assert "damping-dominated" in str(info.value) and "stopper" not in str(info.value)
    text = run_cli("simulate", path, cwd=workdir)
    assert_clean_failure(text, match="mode_damping_n_s_m")
    assert text.stdout == ""  # no garbled table before the refusal
    doc = run_cli("simulate", path, "--json", cwd=workdir)
    assert_clean_failure(doc, match="mode_damping_n_s_m")
    assert "error" in json.loads(doc.stdout)  # exactly one JSON document


def test_text_mode_refuses_a_non_finite_result(monkeypatch, capsys):
    from golfswing_ocp import cli
    from golfswing_ocp import simulate as simulate_module

    real = simulate_module.simulate

    def nan_speed(*args, **kwargs):
        return replace(real(*args, **kwargs), head_speed=math.nan)

    monkeypatch.setattr(simulate_module, "simulate", nan_speed)
    for extra in ([], ["--json"]):
        assert cli.main(["simulate", "H1", *extra]) == 2
        out, err = capsys.readouterr()
        assert "head_speed_m_s" in err and "not finite" in err
        assert out == "" if not extra else "error" in json.loads(out)


# --------------------------------------------------------------------------------------------
# 27. A ball behind the start
# --------------------------------------------------------------------------------------------
def test_a_ball_behind_the_start_is_refused_naming_file_and_key(tmp_path, workdir):
    path = _h1_file(tmp_path, BALL_BEHIND)
    line = next(i for i, t in enumerate(path.read_text().splitlines(), 1) if t.startswith("ball_angle_deg"))
    with pytest.raises(ProblemFileError, match="ball_angle_deg") as info:
        simulate(load_subject(path))
    assert str(path) in str(info.value) and f"line {line}" in str(info.value)
    err = assert_clean_failure(run_cli("simulate", path, cwd=workdir), match="ball_angle_deg")
    assert "56.3" in err  # where the head starts (the number)


# --------------------------------------------------------------------------------------------
# 3, 4. Batch rows carry simulate()'s warnings and refusals
# --------------------------------------------------------------------------------------------
def test_batch_rows_carry_simulates_warnings_and_refusals(tmp_path):
    H1 = load_subject("H1")
    subjects = [
        load_subject(_h1_file(tmp_path, STOPPER[5e6])),
        load_subject(_h1_file(tmp_path, club_edits=(OVERDAMPED,))),
        replace(H1, club=replace(H1.club, EI=1.0)),  # the linear shaft far beyond its range
        H1,
    ]
    out = sw.simulate_batch(subjects, backend="vm", threads=1)
    for s, got in zip(subjects, out, strict=True):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                ref = simulate(s)
            except InputError as exc:
                assert type(got) is type(exc) and str(got) == str(exc)
                continue
        assert got["warnings"] == list(ref.warnings), s.name
    assert isinstance(out[0], stepsize.StepSizeError) and isinstance(out[1], stepsize.StepSizeError)
    assert out[2]["warnings"] and out[3]["warnings"] == []


def test_sweep_rows_on_a_shaft_beyond_its_range_carry_the_warning():
    sweep = sw.load_sweep(HOSTILE / "soft_shaft_sweep.toml")
    soft, robot = sw.run_task(sweep, [0, 1])
    assert soft["status"] == "ok" and "linear shaft" in soft["warnings"] and "0.179" in soft["warnings"]
    assert robot["warnings"] == ""


# --------------------------------------------------------------------------------------------
# 22, 30, 35. The simulate command's small things
# --------------------------------------------------------------------------------------------
def test_simulate_table_says_what_its_columns_are(workdir):
    proc = run_cli("simulate", "H1", "--dt", "0.005", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    assert "nan" not in proc.stdout and "no contact" in proc.stdout
    assert "peak tip mm" in proc.stdout and "impact tip mm" in proc.stdout


def test_simulate_help_lists_the_subjects_its_error_lists(workdir):
    shipped = ", ".join(params.shipped_subjects())
    kinds = ('kind = "robot"', 'kind = "golfer"')
    files = sorted(p.stem for p in PROBLEMS.glob("*.toml") if any(k in p.read_text() for k in kinds))
    assert params.shipped_subjects() == files
    helptext = " ".join(run_cli("simulate", "--help", cwd=workdir).stdout.split())
    assert shipped in helptext
    assert shipped in assert_clean_failure(run_cli("simulate", "nosuch", cwd=workdir))


@pytest.mark.parametrize(
    "args, match",
    [
        (("--dt", "-1e-4"), "must be a positive"),
        (("--max-steps", "1e23", "--dt", "1e-12"), "of memory"),
        (("--dt", "1e-9"), "GB of states"),
        (("--max-steps", "1.5"), "whole number"),
    ],
)
def test_simulate_step_options_name_the_real_cause(workdir, args, match):
    err = assert_clean_failure(run_cli("simulate", "H1", *args, cwd=workdir), match=match)
    assert "expected one argument" not in err and "invalid int" not in err


# --------------------------------------------------------------------------------------------
# 36. A stiffened subject among several is refused before any work
# --------------------------------------------------------------------------------------------
def test_a_stiffened_subject_is_refused_before_any_work(monkeypatch):
    from golfswing_ocp import ocp
    from golfswing_ocp.ocp import codesign

    def no_work(*args, **kwargs):
        raise AssertionError("work started before the refusal")

    monkeypatch.setattr(paper, "simulate", no_work)
    with pytest.raises(InputError, match="already stiffened"):
        paper.stiffening_study(("H2", "R_tapered"))
    monkeypatch.setattr(codesign, "codesign_ei", no_work)
    problem = ocp.load_problem(PROBLEMS / "ocp" / "H1_flex_codesign.toml")
    # issue 19: the OCP takes a stiffened club (R_tapered); a subject it cannot load is still
    # refused before the first sweep
    with pytest.raises(InputError):
        codesign.flex_study(problem, subjects=("R_tapered", "no_such_subject"))


def test_the_ocp_refuses_a_step_its_damping_dominated_mode_cannot_take(tmp_path):
    from golfswing_ocp import ocp

    golfer = _h1_file(tmp_path, club_edits=(OVERDAMPED,))
    path = edited_copy(PROBLEMS / "ocp" / "H1_max_head_speed.toml", tmp_path / "ocp.toml",
                       ('subject = "H1"', f'subject = "{golfer}"'))  # fmt: skip
    with pytest.raises(ProblemFileError, match="max_omega_h") as info:
        ocp.load_problem(path)
    assert "damping-dominated" in str(info.value) and "mode_damping_n_s_m" in str(info.value)
    ocp.load_problem(PROBLEMS / "ocp" / "H1_max_head_speed.toml")  # the shipped one stays fine


@pytest.mark.parametrize("subject", ["H1", "R"])
def test_the_one_call_range_check_agrees_with_the_bisected_limit(subject):
    """A sweep row asks ``within_tip_limit`` (one margin call) instead of bisecting the limit for
    every case (8 ms each: a 1,024-case sweep spent 90 % of its time there); both routes agree on
    either side of the limit."""
    from golfswing_ocp.model import second_order_tip_limit, within_tip_limit

    s = load_subject(subject)
    limit = second_order_tip_limit(s)
    assert 0.05 < limit < s.club.a3
    assert within_tip_limit(s, 0.999 * limit) and within_tip_limit(s, -0.5 * limit)
    assert not within_tip_limit(s, 1.001 * limit) and not within_tip_limit(s, 3 * s.club.a3)
