"""Argument helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..params import Subject, load_subject

__all__ = [
    "add_force",
    "add_plot",
    "check_link",
    "emit_json",
    "load_robot",
    "output_dir",
    "output_file",
    "plot_file",
    "positive_float",
    "wrote",
]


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
        raise InputError(
            f"--robot {name}: {robot.name} is a {robot.kind}, not a robot; give a robot, e.g. --robot R "
            "(the default)"
        )
    return robot


def output_dir(path: str | Path, *, option: str = "--out") -> Path:
    """Check, before any long work, that ``path`` is a directory we can write into; create it.

    An existing file, a parent that is a file, or a folder we may not write is bad input
    (InputError naming ``option``), not a traceback after the work is done. A symlink to an
    existing folder is that folder (the user named it); a dangling one is refused, since creating
    the folder would create its target wherever it points. The files written into the folder are
    checked by :func:`output_file` (or :func:`check_link`), which refuse links that lead out of it.
    """
    out = Path(path)
    if out.is_symlink() and not out.exists():
        raise InputError(f"{option} {out}: is a dangling symlink to {os.readlink(out)}; "
                         "give the folder it should name, or remove the link")  # fmt: skip
    if out.exists() and not out.is_dir():
        raise InputError(f"{option} {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{option} {out}: cannot create the directory ({exc.strerror})") from exc
    if not os.access(out, os.W_OK | os.X_OK):
        raise InputError(f"{option} {out}: the directory is not writable")
    return out


def output_file(path: str | Path, *, option: str, force: bool = False) -> Path:
    """Check, before any long work, that a file may be written at ``path``.

    Its folder must exist (nothing is created where the user did not ask), and an existing file
    is replaced only with ``force``. A symlink there is followed only if it resolves inside that
    folder, so that nothing lands elsewhere (:func:`check_link`).
    """
    out = Path(path)
    if out.is_dir():
        raise InputError(f"{option} {out}: is a directory, not a file name")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{option} {out}: the folder {parent} does not exist")
    check_link(out, option=option)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option} {out}: the folder {parent} is not writable")
    if out.exists() and not force:
        raise InputError(f"{option} {out}: the file exists (give --force to replace it)")
    return out


def check_link(path: Path, *, option: str) -> None:
    """Refuse a symlink at ``path`` unless it resolves to a file inside ``path``'s folder.

    Writing follows a link, so a link to elsewhere (or a dangling one, which writing would
    create at its target) would put the output outside the folder the user chose.
    """
    if not path.is_symlink():
        return
    folder = path.parent.resolve()
    target = path.resolve()
    if not path.exists():
        raise InputError(
            f"{option} {path}: is a dangling symlink to {os.readlink(path)}; writing through it would "
            "create the file it names, not this one (remove the link or give another name)"
        )
    if not target.is_relative_to(folder):
        raise InputError(f"{option} {path}: is a symlink to {target}, outside the folder {folder}; "
                         "remove the link or give another name")  # fmt: skip


def add_plot(parser: argparse.ArgumentParser, what: str) -> None:
    """The ``--plot FILE|DIR/`` option (``what`` the figure shows) and the ``--force`` it needs."""
    parser.add_argument(
        "--plot", metavar="FILE", help=f"write {what}; the format follows the extension (.png, .pdf, "
        ".svg ...); DIR/ writes a default name into DIR",
    )  # fmt: skip
    add_force(parser)


def add_force(parser: argparse.ArgumentParser) -> None:
    """``--force``: replace files that exist (without it, an existing file is refused)."""
    parser.add_argument("--force", action="store_true", help="replace output files that already exist")


def plot_file(arg: str | None, *, default_name: str, force: bool = False) -> Path | None:
    """Check a ``--plot`` argument before any work; the figure's path, or None without ``--plot``.

    ``DIR/`` (or an existing folder) means ``DIR/default_name``; the folder must exist, the
    extension must be a format matplotlib writes, and an existing file needs ``force``.
    """
    if arg is None:
        return None
    path = Path(arg)
    if arg.endswith(("/", os.sep)) or path.is_dir():
        if path.is_symlink() and not path.exists():
            raise InputError(f"--plot {arg}: is a dangling symlink to {os.readlink(path)}, not a folder")
        if not path.is_dir():
            raise InputError(f"--plot {arg}: the folder {path} does not exist")
        path = path / default_name
    from matplotlib.backend_bases import FigureCanvasBase  # only when a figure is asked for

    formats = FigureCanvasBase.get_supported_filetypes()
    ext = path.suffix.lower().lstrip(".")
    if ext not in formats:
        given = f"'.{ext}' is not a figure format" if ext else "no extension"
        raise InputError(
            f"--plot {arg}: {given}; use one of {', '.join('.' + f for f in sorted(formats))} or DIR/"
        )
    return output_file(path, option="--plot", force=force)


def wrote(path: Path | str, *, json_mode: bool = False) -> None:
    """Say which file a command wrote: on stdout, or on stderr when stdout is one JSON object."""
    print(f"wrote {path}", file=sys.stderr if json_mode else sys.stdout)
