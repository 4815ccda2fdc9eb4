"""``golfswing simulate SUBJECT``: one swing to impact."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import warnings
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from ..params import ProblemFileError, load_subject, shipped_subjects
from ..stepsize import MAX_STEPS, AccuracyWarning
from ._common import add_plot, plot_file, positive_float, wrote

if TYPE_CHECKING:
    from ..params import Subject, TorqueProfile
    from ..torque_history import TorqueHistory


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate one swing to impact",
        description="Simulate a robot or golfer from the start of the downswing to impact.",
    )
    # argparse takes "-1e-4" for an option (its negative numbers have no exponent): a negative
    # --dt then reaches positive_float, which names the real fault
    p._negative_number_matcher = _NEGATIVE_NUMBER
    p.add_argument(
        "subject", help=f"a shipped subject ({', '.join(shipped_subjects())}) or a path to a TOML file"
    )
    p.add_argument(
        "--torque",
        metavar="PEAK|SUBJECT|FILE.csv",
        help="shoulder torque: a peak in N m for the subject's trapezoid, another subject's "
        "profile (e.g. --torque H1 on R), or a torque history to replay: an OCP result's CSV "
        "(t, tau1[, tau2]) or a swing log's tau1, linear in between, the last value held after its end",
    )
    p.add_argument("--dt", type=positive_float, help="RK4 step in s (default: the subject's dt_s)")
    p.add_argument("--t-max", type=positive_float, help="horizon in s (default: the subject's t_max_s)")
    p.add_argument(
        "--max-steps", type=step_count, default=MAX_STEPS, metavar="N",
        help=f"refuse more than N RK4 steps (t_max / dt; default {MAX_STEPS:,})",
    )  # fmt: skip
    p.add_argument("--backend", choices=("vm", "compiled"), default="vm", help="CasADi VM or generated C")
    p.add_argument("--json", action="store_true", help="print the impact summary as JSON")
    add_plot(p, "a stroboscopic swing picture")
    p.set_defaults(func=run)


_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def step_count(text: str) -> int:
    """argparse type of --max-steps: a positive whole number, also written as 1e6."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v >= 1 and v == int(v)):
        raise argparse.ArgumentTypeError(f"must be a positive whole number of steps, got {text!r}")
    return int(text) if text.strip().lstrip("+").isdigit() else int(v)


def _finite_summary(name: str, summary: dict) -> dict:
    """The summary, refused (before anything is printed) where a number in it is not finite."""
    bad = [k for k, v in summary.items() if isinstance(v, float) and not math.isfinite(v)]
    bad += [k for k, v in summary.items()
            if k != "warnings" and isinstance(v, list) and not all(map(math.isfinite, v))]  # fmt: skip
    if bad:
        raise InputError(
            f"{name}: the simulated swing's {', '.join(bad)} is not finite: the result is numerical "
            "noise, not a swing; check the step (--dt) and the subject's stiffnesses and dampings"
        )
    return summary


def torque_from(arg: str | None, subject: Subject) -> TorqueProfile | TorqueHistory:
    """The shoulder torque named by ``--torque``: a name ending in ``.csv`` is a torque history."""
    if arg is None:
        return subject.torque
    if arg.lower().endswith(".csv"):
        from ..torque_history import read_torque_history

        return read_torque_history(arg)
    try:
        return subject.torque.scaled(float(arg))
    except ValueError:
        pass
    try:
        return load_subject(arg).torque
    except ProblemFileError as exc:
        raise InputError(f"--torque {arg!r}: neither a number (N m) nor a subject ({exc})") from None


def run(args: argparse.Namespace) -> int:
    subject = load_subject(args.subject)
    torque = torque_from(args.torque, subject)
    from ..torque_history import TorqueHistory

    history = torque if isinstance(torque, TorqueHistory) else None
    plot = plot_file(args.plot, default_name=f"swing_{Path(subject.source or subject.name).stem}.png",
                     force=args.force)  # fmt: skip
    from ..paper import format_table  # after the cheap checks
    from ..simulate import simulate

    with warnings.catch_warnings():  # printed once below, as the command's own lines
        warnings.simplefilter("ignore", AccuracyWarning)
        if history is None:
            result = simulate(subject, torque=torque, dt=args.dt, t_max=args.t_max, backend=args.backend,
                              max_steps=args.max_steps)  # fmt: skip
        else:  # a tabulated torque runs on either backend (the lane kernel takes a torque table)
            wrist = history.wrist if history.tau2 is not None and history.tau2.any() else None
            result = simulate(subject, torque=history.shoulder, wrist_torque=wrist, dt=args.dt,
                              t_max=args.t_max, backend=args.backend, max_steps=args.max_steps)  # fmt: skip
            held = history.held_note(result.impact_time)
            if held is not None:
                result = replace(result, warnings=(*result.warnings, held))
    for text in result.warnings:
        print(f"golfswing simulate: warning: {text}", file=sys.stderr)
    summary = _finite_summary(subject.name, result.summary())
    # the whole output is built before any of it is printed: a failure prints nothing
    text = json.dumps(summary, indent=2, allow_nan=False) if args.json else format_table([summary])
    if plot is not None:
        from ..plots.swing import stroboscope

        stroboscope(subject, result, plot)
    print(text)
    if plot is not None:
        wrote(plot, json_mode=args.json)
    return 0
