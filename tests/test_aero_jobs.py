"""The one job that does not model air drag, the clamped-club ring-down (a sum of damped
sinusoids: linear damping), refuses a club with [shaft.aero], naming the job and the club file:
never a fit that drops the drag silently (issue 21)."""

from __future__ import annotations

from pathlib import Path

from conftest import REPO

from golfswing_ocp.cli import main

RINGDOWN_LOG = str(REPO / "data" / "ringdown_R_synthetic.csv")


def test_the_ring_down_refuses_a_drag_club(workdir: Path, capsys) -> None:
    assert main(["ringdown", RINGDOWN_LOG, "--club", "club_robot_aero"]) == 2
    err = capsys.readouterr().err
    assert "the clamped-club ring-down does not model air drag yet" in err
    assert "club_robot_aero.toml" in err
