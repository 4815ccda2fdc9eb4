"""Hostile inputs of the OCP (issue 18, items 12, 13, 14, 22, 30, 31, 33, 35, 36).

Each family is one parametrised test where it can be; the hostile inputs are built here (the
fixtures), so the suite replays them. Coarse grids keep the solves to about a second each.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import edited_copy

from golfswing_ocp import ocp
from golfswing_ocp.cli import main
from golfswing_ocp.errors import InputError
from golfswing_ocp.model import PAPER_LAYOUT, ModelValidityError, parameter_vector
from golfswing_ocp.model import Layout as ModelLayout
from golfswing_ocp.ocp import problem as problem_module
from golfswing_ocp.ocp import solver
from golfswing_ocp.ocp.transcription import DecisionLayout
from golfswing_ocp.params import problems_dir
from golfswing_ocp.simulate import NoImpactError
from golfswing_ocp.stepsize import StepSizeError

SHIPPED = problems_dir() / "ocp"
COARSE = (("intervals = 50", "intervals = 24"), ("substeps = 2", "substeps = 3"))


@pytest.fixture(scope="module")
def coarse(tmp_path_factory) -> ocp.OcpProblem:
    """H1's maximum head speed on a coarse grid (about a second a solve)."""
    path = tmp_path_factory.mktemp("h1") / "H1c.toml"
    edited_copy(SHIPPED / "H1_max_head_speed.toml", path, *COARSE)
    return ocp.load_problem(path)


@pytest.fixture(scope="module")
def delayed(tmp_path_factory) -> tuple[ocp.OcpProblem, ocp.OcpResult, Path]:
    """The shipped H1_delayed_release, solved once, and its saved result JSON."""
    problem = ocp.load_problem(SHIPPED / "H1_delayed_release.toml")
    result = ocp.solve(problem)
    _, json_path = result.save(tmp_path_factory.mktemp("dr"))
    return problem, result, json_path


# --------------------------------------------------------------------------------------------
# 12: any refusal of the re-simulation, or a non-finite one, is a failed verification
# --------------------------------------------------------------------------------------------
VERIFY_FAULTS = {
    "non-finite": (None, "non-finite head speed"),
    "validity": (ModelValidityError("the shaft left the linear beam's range"), "linear beam's range"),
    "step size": (StepSizeError("dt_s = 1e-4 is beyond RK4's stability limit"), "stability limit"),
    "no impact": (NoImpactError("the head never reaches the ball"), "misses the ball"),
    "input": (InputError("torque table row 3 is not finite"), "cannot be re-simulated"),
}


def _faulty_simulate(monkeypatch, fault: Exception | None, fail_calls: set[int]):
    """The simulator with its verification calls (the ones given t_max) number ``fail_calls`` faulty."""
    real = solver.simulate
    calls = []

    def fake(*args, **kwargs):
        if "t_max" not in kwargs:  # the initial guess and required speeds: untouched
            return real(*args, **kwargs)
        calls.append(1)
        if len(calls) not in fail_calls:
            return real(*args, **kwargs)
        if fault is None:
            return replace(real(*args, **kwargs), head_speed=math.nan)
        raise fault

    monkeypatch.setattr(solver, "simulate", fake)


@pytest.mark.parametrize("kind", sorted(VERIFY_FAULTS))
def test_a_failed_resimulation_is_a_failed_verification(coarse, monkeypatch, kind):
    fault, reason = VERIFY_FAULTS[kind]
    _faulty_simulate(monkeypatch, fault, {1, 2})
    r = ocp.solve(coarse, raise_on_failure=False)
    assert not r.success and r.status == "Verification_Failed"
    assert reason in r.meta["verification"]
    with pytest.raises(ocp.OcpVerificationError, match=re.escape(reason)):
        ocp.solve(coarse)


def test_solve_starts_goes_on_past_a_failed_verification_and_keeps_the_best(coarse, monkeypatch):
    _faulty_simulate(monkeypatch, ModelValidityError("the shaft left the linear beam's range"), {2})
    best, results = ocp.solve_starts(coarse, 2)
    assert results[0].success and best is results[0]
    assert results[1].status == "Verification_Failed"
    assert "linear beam's range" in results[1].meta["verification"]


# --------------------------------------------------------------------------------------------
# 13: a subject of another layout swapped in through the Python API
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("shaft", [{"geometric_stiffening": True}, {"modes": 3}, {"modes": 1}])
def test_a_subject_of_another_layout_is_an_input_error_naming_both(coarse, shaft):
    """Issue 19: a swapped-in subject is transcribed on its own layout (no reshape error); the
    paper's structure fed its parameters is an InputError naming both layouts."""
    sub = coarse.subject
    modes = shaft.get("modes", 2)
    d = (tuple(sub.club.d) * modes)[:modes]  # one damping entry per mode
    swapped = replace(coarse, subject=replace(sub, club=replace(sub.club, d=d, **shaft)))
    p = parameter_vector(swapped.subject)
    s = solver._structure(swapped, solver._guess_swing(swapped, p), None)
    wanted = ModelLayout(swapped.subject.club.modes, swapped.subject.club.geometric_stiffening)
    assert s.layout == wanted
    paper = solver._structure(coarse, solver._guess_swing(coarse, parameter_vector(sub)), None)
    with pytest.raises(InputError) as info:
        paper.check_parameters(p, f"subject {sub.name}")
    msg = str(info.value)
    assert PAPER_LAYOUT.describe() in msg and wanted.describe() in msg and f"subject {sub.name}" in msg


# --------------------------------------------------------------------------------------------
# 14: the docstrings say what the code does
# --------------------------------------------------------------------------------------------
def test_the_docstrings_state_the_code_s_defaults():
    stated = re.search(r"mumps_pivot_order \(0, 2-7,\s+default (\d)", problem_module.__doc__)
    assert stated and int(stated.group(1)) == ocp.SolverOptions().mumps_pivot_order
    assert "model.step" not in solver.__doc__ and "lean" in solver.__doc__


# --------------------------------------------------------------------------------------------
# 22: the two release times say what they are; a horizon bound that limits the optimum is said
# --------------------------------------------------------------------------------------------
def test_the_release_times_and_an_active_horizon_are_explained(delayed, tmp_path, capsys):
    problem, result, _ = delayed
    assert result.horizon_bound == "t_max_s"
    assert result.summary()["horizon_bound_active"] == "t_max_s"
    # the wrist comes back to the stopper after the OCP's release (at 0.26 s; contact ends at 0.49 s)
    assert result.resim.release_time > result.release_time + 0.1
    assert main(["optimize", str(SHIPPED / "H1_delayed_release.toml"), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "(OCP: end of the locked phase)" in out
    assert "(re-sim: end of the last stopper contact before impact)" in out
    assert "touches the stopper after the OCP's release" in out
    assert "at its horizon bound [horizon] t_max_s = 0.6 s: the optimum is limited by it" in out


def test_an_inactive_horizon_is_not_reported(coarse):
    r = ocp.solve(coarse)
    assert r.horizon_bound is None and r.impact_time < 0.9 * coarse.t_max


# --------------------------------------------------------------------------------------------
# 30: a number of starts beyond the bound says what it would cost, before any work
# --------------------------------------------------------------------------------------------
def test_a_million_starts_is_refused_with_its_cost(coarse, tmp_path, capsys):
    with pytest.raises(InputError, match=r"1,000,000 starts is beyond the bound of 100: .* ~556 hours"):
        ocp.solve_starts(coarse, 1_000_000)
    solver.check_starts("x", 150, max_starts=200)  # the bound can be raised
    out = tmp_path / "o"
    assert main(["optimize", str(coarse.source), "--starts", "1000000", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--max-starts" in err and "hours" in err and not out.exists()


# --------------------------------------------------------------------------------------------
# 33 and 35: warm starts that cannot be read or cannot start a solve name the file and field
# --------------------------------------------------------------------------------------------
def _deep(path: Path) -> None:
    path.write_text("[" * 100_000 + "]" * 100_000)


def _binary(path: Path) -> None:
    path.write_bytes(bytes(range(256)) * 4)


@pytest.mark.parametrize(
    ("make", "expected"),
    [(_deep, "its JSON nests deeper than Python's reader follows"),
     (_binary, "not UTF-8 text (byte 0x80 at offset 128)")],  # fmt: skip
)
def test_an_unreadable_warm_start_is_an_input_error_naming_the_file(tmp_path, capsys, make, expected):
    path = tmp_path / "warm.json"
    make(path)
    with pytest.raises(InputError, match=re.escape(f"{path}: not a saved OCP result: {expected}")):
        ocp.load_warm_start(path)
    args = ["optimize", str(SHIPPED / "H1_max_head_speed.toml"), "--warm-start", str(path)]
    assert main([*args, "--out", str(tmp_path / "o")]) == 2
    assert expected in capsys.readouterr().err


# entry edited in the saved warm start -> what the message must name
WARM_EDITS = {
    "huge torque node": ("w", "shoulder torque", 1e308, "beyond 1e+20, where IPOPT declares iterates"),
    "huge state": ("w", "theta", 1e300, "is beyond 1e+20"),
    "huge multiplier": ("lam_g", None, 1e308, "is beyond 1e+20"),
    "overflowing release time": ("w", "release time", 1e19, "furthest outside their bounds: warm_start.w[0] "
                                 "(release time T1) = 1e+19 outside [0, 0.6]"),
}


@pytest.mark.parametrize("case", sorted(WARM_EDITS))
def test_a_warm_start_out_of_range_names_the_file_and_field(delayed, tmp_path, case):
    problem, result, json_path = delayed
    key, name, value, expected = WARM_EDITS[case]
    doc = json.loads(json_path.read_text())
    names = DecisionLayout(result.meta["structure"]).names()
    i = 5 if name is None else next(k for k, n in enumerate(names) if n.startswith(name))
    doc["warm_start"][key][i] = value
    path = tmp_path / "warm.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError) as info:
        ocp.solve(problem, warm_start=ocp.load_warm_start(path))
    msg = str(info.value)
    assert msg.startswith(f"{path}: warm_start.") and expected in msg and "IPOPT returned" not in msg
    assert f"warm_start.{key}[{i}]" in msg
    assert "torque-rate" not in msg
    if name == "release time":  # only the culprit is listed, not the optimum's torques at their bound
        assert "shoulder torque" not in msg


def test_a_too_short_horizon_names_the_horizon_not_max_iter(tmp_path):
    # t_max 0.3 s: H1's trapezoid needs 0.386 s to reach the ball; IPOPT ends at max_iter 10 with
    # only shooting gaps among the worst violations, which once gave the hint "raise solver.max_iter"
    path = edited_copy(SHIPPED / "H1_max_head_speed.toml", tmp_path / "short.toml", *COARSE,
                       ("t_max_s = 0.6 ", "t_max_s = 0.3 "), ("max_iter = 500", "max_iter = 10"))  # fmt: skip
    with pytest.raises(ocp.OcpError) as info:
        ocp.solve(ocp.load_problem(path))
    hint = str(info.value).split("Hint: ", 1)[1]
    assert hint.startswith("the initial-guess trapezoid reaches the ball only at 0.386")
    assert "after t_max_s = 0.3 s" in hint and "raise horizon.t_max_s" in hint


# --------------------------------------------------------------------------------------------
# 31 and 36: outputs are checked before any folder or work, and never land outside --out
# --------------------------------------------------------------------------------------------
def test_a_refused_plot_leaves_no_empty_out_folder(coarse, tmp_path, capsys):
    plot = tmp_path / "fig.png"
    plot.write_text("the user's figure")
    out = tmp_path / "new" / "out"
    assert main(["optimize", str(coarse.source), "--out", str(out), "--plot", str(plot)]) == 2
    assert "the file exists" in capsys.readouterr().err
    assert not (tmp_path / "new").exists() and plot.read_text() == "the user's figure"


def test_a_result_is_never_written_through_a_link_out_of_the_folder(delayed, coarse, tmp_path, capsys):
    _, result, _ = delayed
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / f"{result.problem}.json").symlink_to(elsewhere / "stolen.json")  # dangling
    with pytest.raises(InputError, match="is a symbolic link to .* outside the output folder"):
        result.save(out)
    (out / f"{coarse.name}.csv").symlink_to(elsewhere / "stolen.csv")
    assert main(["optimize", str(coarse.source), "--out", str(out)]) == 2
    assert "outside the output folder" in capsys.readouterr().err
    assert list(elsewhere.iterdir()) == []
    inside = tmp_path / "inside"
    inside.mkdir()
    (inside / "target.json").write_text("{}")
    (inside / f"{result.problem}.json").symlink_to(inside / "target.json")  # a link within is fine
    result.save(inside)
    assert json.loads((inside / "target.json").read_text())["problem"] == result.problem
