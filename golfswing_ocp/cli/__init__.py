"""The ``golfswing`` command line.

Each subcommand lives in its own module of this package and exposes
``register(subparsers) -> None``, which adds its parser and sets ``func`` (a callable taking the
parsed namespace and returning the exit code). Modules are discovered, so adding a command
means adding a file. ``register`` stays import-light (argparse and ``_common`` only; the library
is imported inside ``func``), so that ``--help`` and usage errors answer at once.

Bad input (:class:`~golfswing_ocp.errors.InputError`) goes to stderr with exit code 2; argparse's
own usage errors exit 2 as well. With ``--json``, stdout is exactly one JSON document whatever
happens: the command's own, or on any error only ``{"error": MESSAGE, "kind": CLASS}`` (an
unexpected exception also prints its traceback on stderr and exits 1). To keep it so, the command
runs with file descriptor 1 pointed at stderr (C and Fortran libraries print there, e.g. LAPACK's
``DLASCL`` notes) and with Python's ``sys.stdout`` captured, and its document is written at the end.

A reader that closes stdout early (``golfswing ... | head``) ends the command quietly, as the
Python docs' note on SIGPIPE prescribes.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib
import io
import json
import os
import pkgutil
import select
import sys
import traceback
from collections.abc import Callable, Sequence
from importlib.metadata import PackageNotFoundError, version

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


def _version() -> str:
    try:
        return version("golfswing_ocp")
    except PackageNotFoundError:  # a source tree on PYTHONPATH that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="golfswing",
        description="Flexible-club golf swing robot toolkit (Chen, Inoue & Shibata 2008).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for mod in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if not mod.name.startswith("_"):
            importlib.import_module(f"{__name__}.{mod.name}").register(sub)
    return parser


def _usage_error(prefix: str, message: str, json_mode: bool) -> int:
    print(f"{prefix}: error: {message}", file=sys.stderr)
    if json_mode:
        print(json.dumps({"error": message, "kind": "UsageError"}))
    return 2


def _flush_c_stdio() -> None:
    """Flush C's stdio buffers, so that what a C library printed leaves while fd 1 is redirected."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library to reach (not on a POSIX libc)
        pass


def _refuse_constant(name: str) -> None:
    """``json.loads`` hook: Python's NaN, Infinity and -Infinity literals are not JSON."""
    raise ValueError(f"{name} is not JSON")


def _run_json(command: str, func: Callable[[], int]) -> int:
    """Run ``func`` so that stdout receives exactly one JSON document.

    While it runs, fd 1 is a duplicate of stderr and ``sys.stdout`` a buffer. Its buffer is
    written only if it is one JSON document; otherwise (an error, an exception, or output that is
    not one document) only the error object is, and the cause goes to stderr.
    """
    sys.stdout.flush()
    _flush_c_stdio()
    real_stdout, saved_fd = sys.stdout, os.dup(1)
    buffer = io.StringIO()
    os.dup2(2, 1)
    sys.stdout = buffer
    error: tuple[str, str] | None = None
    code = 0
    try:
        code = int(func() or 0)
    except InputError as exc:
        print(f"golfswing {command}: error: {exc}", file=sys.stderr)
        error, code = (str(exc), type(exc).__name__), 2
    except KeyboardInterrupt:
        print(f"golfswing {command}: interrupted", file=sys.stderr)
        error, code = ("interrupted", "KeyboardInterrupt"), 130
    except SystemExit as exc:  # a command that exits itself: keep its code, check its output below
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except Exception as exc:  # noqa: BLE001 - a bug: its traceback on stderr, still one document
        traceback.print_exc()
        error, code = (f"internal error: {type(exc).__name__}: {exc}", type(exc).__name__), 1
    finally:
        _flush_c_stdio()
        sys.stdout = real_stdout
        os.dup2(saved_fd, 1)
        os.close(saved_fd)
    text = buffer.getvalue()
    if error is None:
        try:
            json.loads(text, parse_constant=_refuse_constant)  # NaN and Infinity are not JSON
        except ValueError:
            if text.strip():  # shown, not lost: it is the command's only output
                sys.stderr.write(text if text.endswith("\n") else text + "\n")
                what = f"{len(text)} characters that are not one JSON document"
            else:
                what = "no output"
            if code == 0:
                print(f"golfswing {command}: error: with --json it wrote {what} (a bug)", file=sys.stderr)
                error, code = (f"internal error: the command wrote {what}", "OutputError"), 1
            else:  # it failed and said why on stderr (an interrupted sweep, say)
                error = (f"the command ended with exit code {code} and {what} (its messages are on stderr)",
                         "CommandFailed")  # fmt: skip
    if error is not None:
        text = json.dumps({"error": error[0], "kind": error[1]}) + "\n"
    real_stdout.write(text)
    real_stdout.flush()
    return code


def _stdout_reader_gone() -> bool:
    """Whether stdout is a pipe whose reader has closed it (its write end then polls as an error)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))
    except (AttributeError, OSError, ValueError):
        return False


def main(argv: Sequence[str] | None = None) -> int:
    try:
        try:
            code = _main(argv)
        except SystemExit:  # --help and --version print, then exit
            sys.stdout.flush()
            raise
        sys.stdout.flush()  # here, not at exit, so that a closed pipe is caught below
        return code
    except BrokenPipeError:
        if not _stdout_reader_gone():
            raise
        # Python docs, "Note on SIGPIPE": point stdout at devnull so that the flush at exit is quiet
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 1


def _main(argv: Sequence[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as exc:
        exc.parser.print_usage(sys.stderr)
        return _usage_error(exc.parser.prog, str(exc), "--json" in argv)
    if getattr(args, "json", False):
        return _run_json(args.command, lambda: args.func(args))
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"golfswing {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
