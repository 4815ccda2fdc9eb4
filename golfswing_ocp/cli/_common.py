"""Argument helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from ..errors import InputError
from ..params import Subject, load_subject

__all__ = ["emit_json", "load_robot", "positive_float"]


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return v


def emit_json(obj: Any) -> None:
    """One JSON object on stdout (NaN is not JSON: refuse it rather than print it)."""
    try:
        json.dump(obj, sys.stdout, indent=2, allow_nan=False)
    except ValueError as exc:
        raise InputError(f"result holds a non-finite number: {exc}") from exc
    sys.stdout.write("\n")


def load_robot(name: str) -> Subject:
    """The subject named by ``--robot``; a golfer there is bad input, not a silent mix-up."""
    robot = load_subject(name)
    if robot.kind != "robot":
        raise InputError(f"--robot {name}: {robot.name} is a {robot.kind}, not a robot")
    return robot
