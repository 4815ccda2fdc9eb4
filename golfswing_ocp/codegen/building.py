"""Building a generated C project with its Makefile, and the build cache of :func:`cached_build`."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from ..cbuild import (
    CFLAGS,
    CompilerMissing,
    announce,
    cache_dir,
    entry_lock,
    entry_valid,
    estimate_s,
    find_compiler,
    record_entry,
    toolchain_key,
)
from ..params import Subject
from .config import CodegenConfig
from .project import GeneratedCode, generate

__all__ = ["Build", "build", "cached_build", "compiled_controller"]

#: the environment variables through which make takes variable assignments from its caller
_MAKE_OVERRIDES = ("MAKEFLAGS", "MFLAGS", "MAKEOVERRIDES", "GNUMAKEFLAGS")


@dataclass(frozen=True)
class Build:
    """A built C project: its directory, the products and what the compiler said."""

    code: GeneratedCode
    library: Path
    sil: Path
    bench: Path
    compiler_output: str


def build(code: GeneratedCode, *, jobs: int = 2) -> Build:
    """Run ``make`` in a generated project.

    Raises
    ------
    CompilerMissing : no C compiler, or no ``make``.
    RuntimeError : the build failed (the compiler's output is in the message).
    """
    if find_compiler() is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    make = shutil.which("make")
    if make is None:
        raise CompilerMissing("no make found: the generated project builds with its Makefile")
    # make's variable overrides from the environment (MAKEFLAGS="CC=clang") would change the
    # binary behind the Makefile's back, and so behind cached_build's key: none are passed on
    env = {k: v for k, v in os.environ.items() if k not in _MAKE_OVERRIDES}
    argv = [make, "-C", str(code.directory), f"-j{jobs}"]
    res = subprocess.run(argv, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"building {code.directory} failed:\n{res.stderr[-4000:]}")
    d = code.directory
    return Build(code, d / "libgs_sil.so", d / "gs_sil", d / "gs_bench", res.stderr)


def cached_build(golfer: Subject, robot: Subject, config: CodegenConfig | None = None) -> Build:
    """Generate and build, reusing an earlier build of the very same sources and toolchain.

    The build lives in ``cache_dir()/codegen/<golfer>_<robot>_<hash>``; the hash covers the
    generated files (the Makefile holds the compiler's name and flags) and
    :func:`~golfswing_ocp.cbuild.toolchain_key`: the compiler's version, the architecture, the
    casadi version and, as the Makefile compiles with ``-march=native``, the CPU's instruction
    sets. The compiler's output of the first build is kept beside it (``build.log``); the
    library's size and sha256 are checked before reuse, and a damaged build is rebuilt.
    """
    cc = find_compiler()
    if cc is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    root = cache_dir() / "codegen"
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        code = generate(golfer, robot, tmp, config)
        digest = hashlib.sha256("\0".join(toolchain_key(cc, CFLAGS)).encode())
        for name in sorted(code.files):
            digest.update(name.encode() + b"\0" + (Path(tmp) / name).read_bytes())
        target = root / f"{golfer.name}_{robot.name}_{digest.hexdigest()[:16]}"
        if not _built(target):
            with entry_lock(target):  # concurrent processes: one builds, the others wait for it
                if not _built(target):
                    shutil.rmtree(target, ignore_errors=True)  # a damaged build, or none
                    c_bytes = sum((Path(tmp) / f).stat().st_size for f in code.files if f.endswith(".c"))
                    what = f"the C project of {golfer.name} and {robot.name} (make)"
                    with announce(what, estimate_s(c_bytes, CFLAGS), root):
                        built = build(code)
                    (Path(tmp) / "build.log").write_text(built.compiler_output, encoding="utf-8")
                    record_entry(built.library)
                    os.replace(tmp, target)  # atomic: a reader sees no half-installed build
                    Path(tmp).mkdir(exist_ok=True)  # for TemporaryDirectory's cleanup
    code = GeneratedCode(**{**vars(code), "directory": target})
    log = (target / "build.log").read_text(encoding="utf-8")
    return Build(code, target / "libgs_sil.so", target / "gs_sil", target / "gs_bench", log)


def _built(target: Path) -> bool:
    """Whether ``target`` holds a finished build whose library is the one recorded."""
    return (target / "build.log").exists() and entry_valid(target / "libgs_sil.so")


def compiled_controller(built: Build) -> ca.Function:
    """The generated controller step from the build's library, as a casadi.Function."""
    return ca.external(built.code.step_name, str(built.library))
