"""Compile casadi.Functions to C shared libraries, cached on disk.

:func:`compile_function` hashes the generated C together with the compiler command; a library
with that hash is reused, so a Function is compiled once per machine. :func:`compile_library`
puts several Functions (e.g. one and its derivatives) in one library under a cheap key given
by the caller (no C is generated to look a library up): the functions' structure, the casadi
version, :func:`source_hash` of this package and the compiler command. The cache lives in
``$GOLFSWING_CACHE`` or ``~/.cache/golfswing_ocp``. A command with ``-march=native`` also keys
on the CPU's instruction sets (:func:`cpu_isa`): sessions on different machines may share one
cache directory, and a library built for AVX-512 dies of an illegal instruction on an AVX2 CPU.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import casadi as ca

__all__ = [
    "CompilerMissing",
    "cache_dir",
    "compile_function",
    "compile_library",
    "compile_source",
    "cpu_isa",
    "finish_library",
    "find_compiler",
    "library_path",
    "source_hash",
]

CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared")


class CompilerMissing(RuntimeError):
    """No C compiler is available on this machine."""


def find_compiler() -> str | None:
    """The C compiler to use (``$CC``, then gcc, then cc), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return cand
    return None


@lru_cache(maxsize=1)
def cpu_isa() -> str:
    """What ``-march=native`` compiles for on this CPU, as a short hash: its instruction-set flags.

    From ``/proc/cpuinfo`` where there is one (the flags the compiler's native detection reads);
    else the compiler's own answer (``-march=native -Q --help=target``), else the machine name.
    """
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            found = [line.split(":", 1)[1] for line in fh if line.startswith(("flags", "Features"))]
        if found:
            text = " ".join(sorted(set(found[0].split())))
            return hashlib.sha256(text.encode()).hexdigest()[:16]
    except OSError:
        pass
    cc = find_compiler()
    if cc is not None:
        res = subprocess.run([cc, "-march=native", "-Q", "--help=target"], capture_output=True, text=True)
        if res.returncode == 0:
            return hashlib.sha256(res.stdout.encode()).hexdigest()[:16]
    return platform.machine() or "unknown"


def _isa_key(flags: Sequence[str]) -> tuple[str, ...]:
    """The CPU's ISA where ``flags`` compile for this CPU's own instruction sets, else nothing."""
    native = any(f.startswith(("-march=native", "-mcpu=native")) for f in flags)
    return (f"isa={cpu_isa()}",) if native else ()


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
    key = " ".join((*cmd, *libs, *_isa_key(cmd)))
    digest = hashlib.sha256(source.encode() + key.encode()).hexdigest()[:16]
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


@lru_cache(maxsize=1)
def source_hash() -> str:
    """A hash of this package's Python source: any change to the model rebuilds cached libraries."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def library_path(name: str, key: Sequence[str], flags: Sequence[str]) -> Path:
    """Where :func:`compile_library` keeps ``name`` for this key, casadi version, source and flags."""
    cc = find_compiler() or "none"
    parts = (*key, ca.__version__, source_hash(), cc, *flags, *_isa_key(flags))
    digest = hashlib.sha256("\0".join(parts).encode()).hexdigest()[:16]
    return cache_dir() / f"{name}_{digest}.so"


def compile_library(
    name: str, fns: Sequence[ca.Function], key: Sequence[str], flags: Sequence[str]
) -> tuple[Path, subprocess.Popen | None]:
    """Start building the library ``name`` holding ``fns`` unless the cache has it.

    Returns ``(path, process)``: ``process`` is None on a cache hit, else the running compiler,
    which :func:`finish_library` waits for (several libraries then compile in parallel).
    """
    cc = find_compiler()
    if cc is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    lib = library_path(name, key, flags)
    if lib.exists():
        return lib, None
    tmp = Path(tempfile.mkdtemp(dir=cache_dir()))
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for fn in fns:
        cg.add(fn)
    cg.generate(str(tmp) + os.sep)
    out = tmp / lib.name
    cmd = [cc, *flags, "-fPIC", "-shared", str(tmp / f"{name}.c"), "-o", str(out), "-lm"]
    return lib, subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def finish_library(lib: Path, proc: subprocess.Popen | None) -> Path:
    """Wait for a build started by :func:`compile_library` and move the library into the cache."""
    if proc is None:
        return lib
    _, err = proc.communicate()
    src = Path(proc.args[-4])
    try:
        if proc.returncode != 0:
            raise RuntimeError(f"compiling {lib.name} failed:\n{err[-2000:]}")
        os.replace(src.parent / lib.name, lib)  # atomic: concurrent builders never see a half-written library
    finally:
        shutil.rmtree(src.parent, ignore_errors=True)
    return lib
