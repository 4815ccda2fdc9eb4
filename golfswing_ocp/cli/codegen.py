"""``golfswing codegen GOLFER --out DIR``: the impedance controller as a C real-time project."""

from __future__ import annotations

import argparse
import sys
from contextlib import suppress
from dataclasses import replace
from pathlib import Path

from ..errors import InputError
from ..params import find_problem, load_club, load_subject
from ._common import load_robot, output_dir


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "codegen",
        help="generate the impedance controller as C with a 1 kHz loop and a software-in-the-loop plant",
        description="Write C for the impedance controller of the robot emulating GOLFER (and, for "
        "software in the loop, for one controller period of the robot's plant), the hand-written "
        "harness (1 kHz loop, hardware interface, safety envelope, log writer) and a Makefile. "
        "Settings: problems/codegen_ROBOT.toml.",
    )
    p.add_argument("golfer", help="a golfer (H1, H2, H3) or a path to a subject TOML file")
    p.add_argument(
        "--out", type=Path, required=True, metavar="DIR",
        help="directory to write the project into: new, empty, or written by codegen before (it holds "
        "codegen's marker file); regenerating there removes the earlier build's programs and objects",
    )  # fmt: skip
    p.add_argument(
        "--force", action="store_true",
        help="also write into a non-empty DIR that codegen did not write (files of the generated names "
        "are replaced)",
    )  # fmt: skip
    p.add_argument(
        "--robot", default="R", help="the robot (default R); its target file is codegen_ROBOT.toml"
    )
    p.add_argument(
        "--config", metavar="FILE", help="another real-time target file instead of codegen_ROBOT.toml"
    )
    p.add_argument(
        "--club", metavar="CLUB",
        help="a club file (name or path) that the robot and the golfer both hold instead of their own "
        "(Eq. 41 needs one club); any the model supports: n modes, stiffened, tapered",
    )  # fmt: skip
    p.add_argument("--build", action="store_true", help="also run make in DIR")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # imported here: casadi is heavy, and `golfswing --help` should not wait for it
    from ..codegen import build, check_project_dir, generate, load_codegen_config, robot_codegen_config

    golfer = load_subject(args.golfer)
    if golfer.kind != "golfer":
        raise InputError(
            f"GOLFER {args.golfer}: {golfer.name} is a {golfer.kind}, not a golfer (the robot is --robot, "
            "default R)"
        )
    robot = load_robot(args.robot)
    if args.club:
        club = load_club(find_problem(args.club))
        golfer, robot = replace(golfer, club=club), replace(robot, club=club)
    config = load_codegen_config(args.config) if args.config else robot_codegen_config(robot)
    # the folder last of the cheap checks: a refused subject or target file leaves no folder behind
    existed = args.out.exists()
    out = output_dir(args.out)
    try:
        check_project_dir(out, force=args.force)  # before the generation's work; generate checks again
        code = generate(golfer, robot, out, config, force=args.force)
    except BaseException:
        if not existed:  # a refused generation (a club the controller refuses) leaves no folder
            with suppress(OSError):
                out.rmdir()  # only if still empty
        raise
    print(f"wrote {len(code.files)} files to {code.directory} ({robot.name} emulating {golfer.name}, "
          f"club {robot.club.name!r}: {code.layout.describe()})")  # fmt: skip
    print(f"  controller: {code.step_name} (+ {code.init_name}); plant period: {code.plant_name}")
    print("  baked in:")
    for line in code.baked:
        print(f"    - {line}")
    print("  inputs:")
    for line in code.parameters:
        print(f"    - {line}")
    if args.build:
        try:
            built = build(code)
        except RuntimeError as exc:  # no compiler or make (CompilerMissing), or the build failed
            print(f"golfswing codegen: {exc}", file=sys.stderr)
            return 1
        print(f"  built {built.sil.name}, {built.bench.name}, {built.library.name}")
    else:
        print(f"  build: make -C {code.directory}")
    print(
        f"  run:   {code.directory}/gs_sil --log swing_log.csv  (the {code.run_ticks}-tick swing; "
        "exit 0 swing_complete, 1 a safe stop)"
    )
    return 0
