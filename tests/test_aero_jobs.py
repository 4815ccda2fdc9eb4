"""The jobs that do not model air drag yet refuse a club with [shaft.aero], naming the job (issue
21: never a graph that drops the drag silently, never a raw CasADi shape error)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import REPO

from golfswing_ocp.cli import main

RINGDOWN_LOG = str(REPO / "data" / "ringdown_R_synthetic.csv")


@pytest.mark.parametrize("argv, job", [
    (["ringdown", RINGDOWN_LOG, "--club", "club_robot_aero"], "the clamped-club ring-down"),
])  # fmt: skip
def test_a_job_without_drag_refuses_a_drag_club(argv, job, workdir: Path, capsys) -> None:
    argv = [a.replace("{tmp}", str(workdir)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{job} does not model air drag yet" in err and "club_robot_aero.toml" in err
    assert not (workdir / "c").exists(), "nothing is written before the refusal"


def test_identification_refuses_a_log_of_a_drag_club(workdir: Path, capsys) -> None:
    """The fit's graph has no drag: a log whose subject has [shaft.aero] is refused at its
    ``subject`` key, on stderr with exit 2, before any fit."""
    src = (REPO / "data" / "swing_R_noisy.csv").read_text(encoding="utf-8")
    assert "# subject: R\n" in src
    log = workdir / "swing_R_aero.csv"
    log.write_text(src.replace("# subject: R\n", "# subject: R_aero\n", 1), encoding="utf-8")
    assert main(["identify", str(log)]) == 2
    err = capsys.readouterr().err
    assert "identification does not model air drag yet" in err and "subject" in err
    assert "swing_R_aero.csv" in err


def test_a_synthetic_log_refuses_a_drag_club() -> None:
    from golfswing_ocp.errors import InputError
    from golfswing_ocp.identify_synthetic import synthetic_swing_log
    from golfswing_ocp.params import load_subject
    from golfswing_ocp.sensors import load_sensor_config

    with pytest.raises(InputError, match="a synthetic identification log does not model air drag"):
        synthetic_swing_log(load_subject("R_aero"), {}, load_sensor_config("impedance_R"), None)
