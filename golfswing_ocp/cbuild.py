"""Compile casadi.Functions to C shared libraries, cached on disk.

The cache lives in ``$GOLFSWING_CACHE`` or ``~/.cache/golfswing_ocp`` (:func:`cache_dir`; a
variable that is empty, names a file or a directory this process cannot write is a
:class:`CacheError`, never a library written somewhere else). Every entry's key holds
everything that changes its binary: :func:`compile_source` (and :func:`compile_function`, which
feeds it the generated C) hashes the C text itself, :func:`compile_library` a cheap key given by
the caller (``ocp.compiled``: the functions' serialised graphs, so no C is generated to look a
library up); both add :func:`toolchain_key`: the compiler's path and version, its flags, the
machine's architecture, the casadi version and, for ``-march=native``, the CPU's instruction
sets (:func:`cpu_isa`): sessions on different machines may share one cache directory, and a
library built for AVX-512 dies of an illegal instruction on an AVX2 CPU.

Each library ``<name>_<hash>.so`` has a sidecar ``.so.sha256`` (its size and sha256, written at
build time) that is checked before it is loaded: a truncated or corrupted entry is rebuilt, as
is one that fails to load (:func:`load`). A build holds the lock file ``.so.lock``
(``fcntl.flock``): concurrent processes on a cold cache compile a library once, the others wait
for it. A build works in a temporary directory inside the cache, removed (and its compiler
killed) however the build ends. Every first build says on stderr what it compiles and roughly
how long it takes (:func:`announce`).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import TypeVar

import casadi as ca

from .errors import InputError

__all__ = [
    "CACHE_ENV",
    "CacheError",
    "CompilerMissing",
    "PendingBuild",
    "announce",
    "cache_dir",
    "compile_function",
    "compile_library",
    "compile_source",
    "compiler_id",
    "cpu_isa",
    "entry_lock",
    "entry_valid",
    "estimate_s",
    "find_compiler",
    "library_path",
    "load",
    "record_entry",
    "say_once",
    "toolchain_key",
]

CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared")
#: the environment variable naming the cache directory
CACHE_ENV = "GOLFSWING_CACHE"
#: bytes of generated C compiled a second on an idle core, to say roughly how long a first build
#: takes: the identification interval, 5.35 MB at -O3, in 70 s (issue 18's report); the OCP's
#: largest library, 0.67 MB at -O1, in 6.7 s (docs/optimize.md). On this 2-core machine shared by
#: 8 sessions the same builds took 232 s and 33 s: the message says "on an idle machine"
_C_BYTES_PER_S = {"-O3": 76_000, "-O1": 100_000}

T = TypeVar("T")


class CompilerMissing(RuntimeError):
    """No C compiler is available on this machine."""


class CacheError(InputError):
    """The cache directory cannot be used as given (``$GOLFSWING_CACHE``)."""


def find_compiler() -> str | None:
    """The C compiler to use (``$CC``, then gcc, then cc), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return cand
    return None


def compiler_id(cc: str) -> str:
    """The compiler ``cc`` as a key: its resolved path and the first line of its ``--version``."""
    return _compiler_version(os.path.realpath(shutil.which(cc) or cc))


@lru_cache(maxsize=8)
def _compiler_version(path: str) -> str:
    """``path`` and its ``--version``'s first line, asked once per process and compiler path."""
    try:
        res = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=60)
        version = res.stdout.splitlines()[0] if res.returncode == 0 and res.stdout else "no --version"
    except (OSError, subprocess.TimeoutExpired):
        version = "no --version"
    return f"{path} {version}"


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


def toolchain_key(cc: str, flags: Sequence[str]) -> tuple[str, ...]:
    """Everything besides the source that changes a binary: the compiler and its version, the
    flags, the architecture, the casadi version (its runtime headers are in the generated C) and,
    for ``-march=native``, the CPU's instruction sets."""
    arch = f"machine={platform.machine() or 'unknown'}"
    return (compiler_id(cc), *flags, arch, f"casadi={ca.__version__}", *_isa_key(flags))


@lru_cache(maxsize=8)
def _usable(root: Path, shown: str) -> None:
    """Refuse a cache directory this process cannot write (probed once per process and path)."""
    try:
        fd, probe = tempfile.mkstemp(dir=root, prefix=".probe-")
    except OSError as exc:
        raise CacheError(
            f"{shown}: cannot write there ({exc.strerror}): point {CACHE_ENV} at a writable directory"
        ) from exc
    os.close(fd)
    os.unlink(probe)


def cache_dir() -> Path:
    """The cache directory (created if missing); :class:`CacheError` if it cannot be used."""
    raw = os.environ.get(CACHE_ENV)
    if raw is None:
        root = Path.home() / ".cache" / "golfswing_ocp"
        shown = f"the build cache {root} (set {CACHE_ENV} to use another directory)"
    elif not raw.strip():
        raise CacheError(
            f"{CACHE_ENV} is set but empty: set it to a directory for the compiled libraries, "
            f"or unset it to use ~/.cache/golfswing_ocp"
        )
    else:
        root = Path(raw).expanduser().absolute()
        shown = f"{CACHE_ENV}={raw}"
    if root.exists() and not root.is_dir():
        raise CacheError(f"{shown}: is not a directory: point {CACHE_ENV} at a directory")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CacheError(f"{shown}: cannot create the directory ({exc.strerror})") from exc
    _usable(root, shown)
    return root


def _say(message: str) -> None:
    print(f"golfswing_ocp: {message}", file=sys.stderr, flush=True)


@lru_cache(maxsize=64)
def say_once(message: str) -> None:
    """Say ``message`` on stderr (``golfswing_ocp: ...``, as the build's own notices) the first
    time only: a choice of backend that every later call of the process would repeat."""
    _say(message)


def estimate_s(c_bytes: int, flags: Sequence[str]) -> float:
    """Roughly how long compiling ``c_bytes`` of generated C takes with ``flags`` on an idle core."""
    level = next((f for f in reversed(flags) if f.startswith("-O")), "-O0")
    return c_bytes / _C_BYTES_PER_S.get(level, _C_BYTES_PER_S["-O1"])


def _rough(seconds: float) -> str:
    if seconds < 2:
        return "a second or two"
    if seconds < 10:
        return f"about {seconds:.0f} s"
    if seconds < 90:
        return f"about {round(seconds / 5) * 5:.0f} s"
    return f"about {seconds / 60:.0f} min"


@contextmanager
def announce(what: str, seconds: float, where: Path) -> Iterator[None]:
    """Say on stderr that ``what`` is compiled now (roughly ``seconds``), then how long it took."""
    _say(f"compiling {what} once ({_rough(seconds)} on an idle machine; cached in {where}) ...")
    t0 = time.perf_counter()
    yield
    _say(f"compiled {what} in {time.perf_counter() - t0:.1f} s; later runs load it from the cache")


def _sidecar(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def entry_valid(lib: Path) -> bool:
    """Whether ``lib`` is the file its build recorded (size and sha256 in its sidecar)."""
    try:
        size, digest = _sidecar(lib).read_text(encoding="utf-8").split()
        return lib.stat().st_size == int(size) and _digest(lib) == digest
    except (OSError, ValueError):
        return False


def record_entry(lib: Path) -> None:
    """Write the sidecar of a freshly built ``lib``: its size and sha256."""
    _sidecar(lib).write_text(f"{lib.stat().st_size} {_digest(lib)}\n", encoding="utf-8")


def _install(built: Path, lib: Path) -> None:
    """Move a finished build into the cache, its sidecar after it (a reader that sees the new
    library before its sidecar finds it invalid, takes the lock and waits for this build)."""
    record_entry(built)
    os.replace(built, lib)  # atomic: a reader never sees a half-written library
    os.replace(_sidecar(built), _sidecar(lib))


def _discard(lib: Path) -> None:
    for path in (_sidecar(lib), lib):
        path.unlink(missing_ok=True)


class _Lock:
    """The lock file of one cache entry, held with ``fcntl.flock`` while it is built."""

    def __init__(self, lib: Path):
        self.fd: int | None = os.open(lib.with_name(lib.name + ".lock"), os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            _say(f"waiting for another process that is compiling {lib.name} ...")
            fcntl.flock(self.fd, fcntl.LOCK_EX)

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing releases the flock
            self.fd = None


@contextmanager
def entry_lock(entry: Path) -> Iterator[None]:
    """Hold the lock file of the cache entry ``entry`` (a library or a directory) while building it."""
    lock = _Lock(entry)
    try:
        yield
    finally:
        lock.release()


class PendingBuild:
    """A library of :func:`compile_library`: already in the cache (``proc`` None) or being
    compiled by ``proc`` in ``tmp`` under the entry's lock. :meth:`finish` waits and installs it;
    :meth:`cancel` kills the compiler and removes the temporary directory (a no-op once done)."""

    def __init__(self, lib: Path, proc: subprocess.Popen | None = None, tmp: Path | None = None,
                 lock: _Lock | None = None):  # fmt: skip
        self.lib, self.proc, self.tmp, self._lock = lib, proc, tmp, lock
        self.c_bytes = 0  # of generated C, for the estimate of how long the build takes

    @property
    def building(self) -> bool:
        return self.proc is not None

    def finish(self) -> Path:
        if self.proc is None:
            return self.lib
        try:
            _, err = self.proc.communicate()
            if self.proc.returncode != 0:
                raise RuntimeError(f"compiling {self.lib.name} failed:\n{err[-2000:]}")
            _install(self.tmp / self.lib.name, self.lib)  # type: ignore[operator]
        finally:
            self.cancel()
        self.proc = None
        return self.lib

    def cancel(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None


def _entry(lib: Path) -> _Lock | None:
    """None if ``lib`` is a valid entry, else the entry's lock, held (a bad entry removed)."""
    if entry_valid(lib):
        return None
    lock = _Lock(lib)
    if entry_valid(lib):  # another process built it while this one waited
        lock.release()
        return None
    _discard(lib)
    return lock


def compile_function(fn: ca.Function, *, extra_flags: tuple[str, ...] = ()) -> ca.Function:
    """Generate C for ``fn``, compile it (or reuse the cached build) and load it back.

    Returns a casadi.Function with the same signature that calls the compiled code.
    """
    if find_compiler() is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(fn)
        cg.generate(str(Path(tmp)) + os.sep)
        source = (Path(tmp) / f"{name}.c").read_text(encoding="utf-8")

    def build() -> Path:
        return compile_source(name, source, extra_flags)

    return load(build(), lambda lib: ca.external(name, str(lib)), build)


def compile_source(
    name: str, source: str, extra_flags: tuple[str, ...] = (), libs: tuple[str, ...] = ()
) -> Path:
    """Compile C ``source`` to a shared library (or reuse the cached build); its path."""
    cc = find_compiler()
    if cc is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    flags = (*CFLAGS, *extra_flags)
    key = "\0".join((*toolchain_key(cc, flags), *libs))
    digest = hashlib.sha256(source.encode() + b"\0" + key.encode()).hexdigest()[:16]
    root = cache_dir()
    lib = root / f"{name}_{digest}.so"
    lock = _entry(lib)
    if lock is None:
        return lib
    try:
        with tempfile.TemporaryDirectory(dir=root, prefix=".build-") as tmp:
            src = Path(tmp) / f"{name}.c"
            src.write_text(source, encoding="utf-8")
            out = Path(tmp) / lib.name
            argv = [cc, *flags, str(src), "-o", str(out), "-lm", *libs]
            level = next((f for f in reversed(flags) if f.startswith("-O")), "-O0")
            what = f"{name} ({len(source) / 1e6:.2g} MB of C, {level})"
            with announce(what, estimate_s(len(source), flags), root):
                # run() kills the compiler if this process is interrupted while it waits
                res = subprocess.run(argv, capture_output=True, text=True)
                if res.returncode != 0:
                    raise RuntimeError(f"compiling {name} failed:\n{res.stderr[-2000:]}")
            _install(out, lib)
    finally:
        lock.release()
    return lib


def load(lib: Path, loader: Callable[[Path], T], rebuild: Callable[[], Path]) -> T:
    """``loader(lib)``; a library that fails to load is discarded and rebuilt once (it can pass
    its checksum and still not load, e.g. built by a foreign toolchain), never skipped forever."""
    try:
        return loader(lib)
    except (OSError, RuntimeError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        _say(f"the cached {lib.name} does not load ({first}): rebuilding it")
        _discard(lib)
        return loader(rebuild())


def library_path(name: str, key: Sequence[str], flags: Sequence[str]) -> Path:
    """Where :func:`compile_library` keeps ``name`` for this key and toolchain."""
    cc = find_compiler() or "none"
    parts = (*key, *toolchain_key(cc, flags))
    digest = hashlib.sha256("\0".join(parts).encode()).hexdigest()[:16]
    return cache_dir() / f"{name}_{digest}.so"


def compile_library(
    name: str, fns: Sequence[ca.Function], key: Sequence[str], flags: Sequence[str]
) -> PendingBuild:
    """Start building the library ``name`` holding ``fns`` unless the cache has it.

    ``key`` must determine the generated code (the caller's cheap stand-in for the C text, e.g.
    the serialised graphs); the toolchain is added here. Returns a :class:`PendingBuild`: the
    compiler runs in the background (several libraries then compile in parallel) until
    :meth:`PendingBuild.finish`.
    """
    cc = find_compiler()
    if cc is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    lib = library_path(name, key, flags)
    lock = _entry(lib)
    if lock is None:
        return PendingBuild(lib)
    tmp = Path(tempfile.mkdtemp(dir=lib.parent, prefix=".build-"))
    job = PendingBuild(lib, None, tmp, lock)
    try:  # whatever fails from here on, the temporary directory goes and the lock is released
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for fn in fns:
            cg.add(fn)
        cg.generate(str(tmp) + os.sep)
        src = tmp / f"{name}.c"
        cmd = [cc, *flags, "-fPIC", "-shared", str(src), "-o", str(tmp / lib.name), "-lm"]
        job.c_bytes = src.stat().st_size
        job.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    except BaseException:
        job.cancel()
        raise
    return job
