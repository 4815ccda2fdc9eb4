"""The ``golfswing`` command line.

Each subcommand lives in its own module of this package and exposes
``register(subparsers) -> None``, which adds its parser and sets ``func`` (a callable taking the
parsed namespace and returning the exit code). Modules are discovered, so adding a command
means adding a file. ``register`` stays import-light (argparse and ``_common`` only; the library
is imported inside ``func``), so that ``--help`` and usage errors answer at once.

Bad input (:class:`~golfswing_ocp.errors.InputError`) goes to stderr with exit code 2; argparse's
own usage errors exit 2 as well. With ``--json``, either error is also one JSON object on stdout,
``{"error": MESSAGE, "kind": CLASS}``, so that a script reading stdout sees it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
from collections.abc import Sequence

from ..errors import InputError

__all__ = ["main"]


class _UsageError(Exception):
    """argparse's refusal, raised instead of its exit so that ``main`` reports it once."""

    def __init__(self, parser: argparse.ArgumentParser, message: str):
        super().__init__(message)
        self.parser = parser


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # type: ignore[override]
        raise _UsageError(self, message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="golfswing",
        description="Flexible-club golf swing robot toolkit (Chen, Inoue & Shibata 2008).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for mod in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if not mod.name.startswith("_"):
            importlib.import_module(f"{__name__}.{mod.name}").register(sub)
    return parser


def _fail(prefix: str, message: str, kind: str, json_mode: bool) -> int:
    print(f"{prefix}: error: {message}", file=sys.stderr)
    if json_mode:
        print(json.dumps({"error": message, "kind": kind}))
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as exc:
        exc.parser.print_usage(sys.stderr)
        return _fail(exc.parser.prog, str(exc), "UsageError", "--json" in argv)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        return _fail(f"golfswing {args.command}", str(exc), type(exc).__name__, getattr(args, "json", False))


if __name__ == "__main__":
    sys.exit(main())
