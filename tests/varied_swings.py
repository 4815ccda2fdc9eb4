"""Swings of H1 varied in arm, club and torque, one of which never reaches the ball: the shared
cases of the batch tests (tests/test_sweep.py, tests/test_locate.py)."""

from __future__ import annotations

from dataclasses import replace

from golfswing_ocp.params import Subject, load_subject


def h1_variants() -> list[Subject]:
    """A light golfer with a soft shaft, H1 itself, a heavy strong one and a weak one that never
    reaches the ball (so that a batch pads its lanes)."""
    H1 = load_subject("H1")
    return [
        replace(H1.with_arm_mass(3.0), name="light", club=replace(H1.club, EI=3.0)),
        replace(H1, name="robot-club"),
        replace(H1.with_arm_mass(9.0), name="heavy", torque=H1.torque.scaled(30.0)),
        replace(H1, name="weak", torque=H1.torque.scaled(2.0)),  # never reaches the ball
    ]
