"""``golfswing emulate GOLFER``: the robot emulates a golfer under impedance control."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from ..errors import InputError
from ..params import Club, find_problem, kind_of, load_club, load_subject, read_toml
from ._common import add_plot, emit_json, load_robot, plot_file, wrote

#: The numbers printed without --json, in order.
TEXT_KEYS = (
    ("max_abs_error_theta_deg", "max |arm angle error| (deg)"),
    ("rms_error_theta_deg", "RMS arm angle error (deg)"),
    ("max_abs_error_beta_deg", "max |club angle error| (deg)"),
    ("rms_error_beta_deg", "RMS club angle error (deg)"),
    ("max_abs_error_theta_dot_deg_s", "max |arm rate error| (deg/s)"),
    ("max_abs_error_beta_dot_deg_s", "max |club rate error| (deg/s)"),
    ("replay_max_abs_error_theta_deg", "replay: max |arm angle error| (deg)"),
    ("replay_max_abs_error_beta_deg", "replay: max |club angle error| (deg)"),
    ("golfer_head_speed_m_s", "golfer head speed (m/s)"),
    ("robot_head_speed_m_s", "robot head speed (m/s)"),
    ("replay_head_speed_m_s", "replay head speed (m/s)"),
    ("golfer_impact_time_s", "golfer impact time (s)"),
    ("robot_impact_time_s", "robot impact time (s)"),
    ("replay_impact_time_s", "replay impact time (s)"),
)


#: impedance.MAX_SEED, kept here so that --help answers without importing the library (a test
#: checks that the two agree).
SEED_MAX = 2**32 - 1


def seed(text: str) -> int:
    """argparse type: a noise seed, a whole number in 0..2**32-1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if not 0 <= v <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"a seed is a whole number in 0..{SEED_MAX} (2**32-1), got {v}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "emulate",
        help="the robot emulates a golfer under impedance control",
        description="Closed-loop simulation of the robot emulating a golfer's arm (paper Sec. 3-4), "
        "compared with the golfer's own swing and with the golfer's torque replayed on the robot.",
    )
    p.add_argument("golfer", help="a golfer (H1, H2, H3) or a path to a subject TOML file")
    p.add_argument("--robot", default="R", help="the robot; its settings are problems/impedance_ROBOT.toml")
    p.add_argument(
        "--club",
        help="a club file, or a subject file whose club is meant, that the robot and the golfer both hold "
        "for this run (default: their own, which must be the same club)",
    )
    p.add_argument(
        "--noise", action=argparse.BooleanOptionalAction, default=True, help="force-sensor noise (default on)"
    )
    p.add_argument(
        "--friction-comp",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="add the modelled wrist friction to Eq. 35 (default: the impedance file's setting, on)",
    )
    p.add_argument("--seed", type=seed, default=0, help=f"noise seed, 0..{SEED_MAX} (default 0)")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    add_plot(p, "the error curves (Figs. 12-14 style)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    golfer = load_subject(args.golfer)
    robot = load_robot(args.robot)
    if args.club is not None:
        club = held_club(args.club)
        golfer, robot = replace(golfer, club=club), replace(robot, club=club)
    from ..impedance import emulation_report, load_impedance_config, with_options  # after the cheap checks
    from ..params import problems_dir

    name_of_file = f"impedance_{robot.name}"
    if not (problems_dir() / f"{name_of_file}.toml").is_file():  # not "no such problem file; subjects ..."
        shipped = sorted(q.stem for q in problems_dir().glob("impedance_*.toml"))
        # a robot file that is a shipped robot with another club (R_stiffened) names no settings
        # of its own: the settings are the hardware's, and --club swaps the club explicitly
        example = f"--robot {shipped[0].removeprefix('impedance_')} " if shipped else ""
        raise InputError(
            f"--robot {robot.name}: the robot has no impedance settings file {name_of_file}.toml "
            f"(shipped: {', '.join(shipped)}); to run a robot with another club give the robot whose "
            f"settings they are and the club, e.g. {example}--club {robot.name}"
        )
    config = with_options(load_impedance_config(name_of_file), friction_compensation=args.friction_comp)
    name = Path(golfer.source or golfer.name).stem
    plot = plot_file(args.plot, default_name=f"impedance_errors_{name}.png", force=args.force)
    summary, curves = emulation_report(golfer, robot, config, noise=args.noise, seed=args.seed)
    if plot is not None:
        from ..plots.impedance import error_figure

        error_figure(golfer.name, {label_of(summary): curves["errors"]}, plot)
    if args.json:
        emit_json(summary)
    else:
        print(f"{robot.name} emulating {golfer.name} ({label_of(summary)})")
        print(f"  club {summary['club']!r}: {summary['layout']}")
        for key, text in TEXT_KEYS:
            print(f"  {text:<40s} {summary[key]:10.4f}")
    if plot is not None:
        wrote(plot, json_mode=args.json)
    return 0


def held_club(name: str) -> Club:
    """The club ``--club`` names: a club file's, or the club of a subject file (``R_stiffened``)."""
    path = find_problem(name)
    _, data = read_toml(path)
    kind = kind_of(data)
    if kind == "a subject file":
        return load_subject(path).club
    if kind != "a club file":
        raise InputError(f"--club {name}: {path} is {kind or 'no known kind of problem file'}, "
                         "not a club file or a subject file")  # fmt: skip
    return load_club(path)


def label_of(summary: dict) -> str:
    """One line saying which variant of the loop ran."""
    noise = f"noise seed {summary['seed']}" if summary["noise"] else "no noise"
    fc = "friction comp." if summary["friction_compensation"] else "no friction comp."
    return f"{noise}, {fc}, {summary['force_sampling']} forces, {summary['force_sample']} sample"
