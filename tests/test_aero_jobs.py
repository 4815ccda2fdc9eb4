"""The jobs that do not model air drag yet refuse a club with [shaft.aero], naming the job (issue
21: never a graph that drops the drag silently, never a raw CasADi shape error)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import REPO

from golfswing_ocp.cli import main

RINGDOWN_LOG = str(REPO / "data" / "ringdown_R_synthetic.csv")


@pytest.mark.parametrize("argv, job", [
    (["emulate", "H1", "--club", "club_robot_aero"], "impedance control"),
    (["ringdown", RINGDOWN_LOG, "--club", "club_robot_aero"], "the clamped-club ring-down"),
    (["codegen", "H1", "--club", "club_robot_aero", "--out", "{tmp}/c"], "code generation"),
])  # fmt: skip
def test_a_job_without_drag_refuses_a_drag_club(argv, job, workdir: Path, capsys) -> None:
    argv = [a.replace("{tmp}", str(workdir)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{job} does not model air drag yet" in err and "club_robot_aero.toml" in err
    assert not (workdir / "c").exists(), "nothing is written before the refusal"


def test_the_ocp_refuses_a_drag_club_at_its_subject_key(workdir: Path, capsys) -> None:
    src = (REPO / "problems" / "ocp" / "R_max_head_speed.toml").read_text(encoding="utf-8")
    problem = workdir / "R_aero_max.toml"
    problem.write_text(src.replace('subject = "R"', 'subject = "R_aero"', 1), encoding="utf-8")
    assert main(["optimize", str(problem), "--out", str(workdir / "ocp")]) == 2
    err = capsys.readouterr().err
    assert "key 'subject': optimal control does not model air drag yet" in err
    assert not (workdir / "ocp").exists()


def test_the_transcription_refuses_drag_parameters() -> None:
    from golfswing_ocp.errors import InputError
    from golfswing_ocp.model import parameter_vector
    from golfswing_ocp.ocp.blocks import variant_of
    from golfswing_ocp.params import load_subject

    with pytest.raises(InputError, match="optimal control does not model air drag yet"):
        variant_of(parameter_vector(load_subject("R_aero")), design=False)
