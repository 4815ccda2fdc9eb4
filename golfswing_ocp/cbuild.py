"""Compile casadi.Functions to C shared libraries with -O3, cached by the source's hash.

The generated C is hashed together with the compiler command; a library with that hash is
reused, so a Function is compiled once per machine. The cache lives in
``$GOLFSWING_CACHE`` or ``~/.cache/golfswing_ocp``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["CompilerMissing", "cache_dir", "compile_function", "compile_source", "find_compiler"]

CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared")


class CompilerMissing(RuntimeError):
    """No C compiler is available on this machine."""


def find_compiler() -> str | None:
    """The C compiler to use (``$CC``, then gcc, then cc), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return cand
    return None


def cache_dir() -> Path:
    root = Path(os.environ.get("GOLFSWING_CACHE", Path.home() / ".cache" / "golfswing_ocp"))
    root.mkdir(parents=True, exist_ok=True)
    return root


def compile_function(fn: ca.Function, *, extra_flags: tuple[str, ...] = ()) -> ca.Function:
    """Generate C for ``fn``, compile it (or reuse the cached build) and load it back.

    Returns a casadi.Function with the same signature that calls the compiled code.
    """
    cc = find_compiler()
    if cc is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(fn)
        src_path = Path(tmp) / f"{name}.c"
        cg.generate(str(Path(tmp)) + os.sep)
        source = src_path.read_bytes()
    return ca.external(name, str(compile_source(name, source.decode(), extra_flags)))


def compile_source(
    name: str, source: str, extra_flags: tuple[str, ...] = (), libs: tuple[str, ...] = ()
) -> Path:
    """Compile C ``source`` to a shared library (or reuse the cached build); its path."""
    cc = find_compiler()
    if cc is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    cmd = (cc, *CFLAGS, *extra_flags)
    digest = hashlib.sha256(source.encode() + " ".join((*cmd, *libs)).encode()).hexdigest()[:16]
    lib = cache_dir() / f"{name}_{digest}.so"
    if not lib.exists():
        with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
            src = Path(tmp) / f"{name}.c"
            src.write_text(source, encoding="utf-8")
            out = Path(tmp) / lib.name
            argv = [*cmd, str(src), "-o", str(out), "-lm", *libs]
            res = subprocess.run(argv, capture_output=True, text=True)
            if res.returncode != 0:
                raise RuntimeError(f"compiling {name} failed:\n{res.stderr[-2000:]}")
            os.replace(out, lib)  # atomic: concurrent builders never see a half-written library
    return lib

