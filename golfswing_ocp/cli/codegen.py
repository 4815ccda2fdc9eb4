"""``golfswing codegen GOLFER --out DIR``: the impedance controller as a C real-time project."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from ..params import load_subject
from ._common import load_robot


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
        "--out", type=Path, required=True, metavar="DIR", help="directory to write the project into"
    )
    p.add_argument(
        "--robot", default="R", help="the robot (default R); its target file is codegen_ROBOT.toml"
    )
    p.add_argument(
        "--config", metavar="FILE", help="another real-time target file instead of codegen_ROBOT.toml"
    )
    p.add_argument("--build", action="store_true", help="also run make in DIR")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..codegen import build, generate, load_codegen_config  # heavy: not for --help

    golfer = load_subject(args.golfer)
    robot = load_robot(args.robot)
    if golfer.kind != "golfer":
        raise InputError(f"GOLFER {args.golfer}: {golfer.name} is a {golfer.kind}, not a golfer")
    config = load_codegen_config(args.config or f"codegen_{robot.name}")
    code = generate(golfer, robot, args.out, config)
    print(f"wrote {len(code.files)} files to {code.directory} ({robot.name} emulating {golfer.name})")
    print(f"  controller: {code.step_name} (+ {code.init_name}); plant period: {code.plant_name}")
    print("  baked in:")
    for line in code.baked:
        print(f"    - {line}")
    print("  inputs:")
    for line in code.parameters:
        print(f"    - {line}")
    if args.build:
        built = build(code)
        print(f"  built {built.sil.name}, {built.bench.name}, {built.library.name}")
    else:
        print(f"  build: make -C {code.directory}")
    print(f"  run:   {code.directory}/gs_sil --log swing_log.csv  ({code.run_ticks} ticks)")
    return 0
