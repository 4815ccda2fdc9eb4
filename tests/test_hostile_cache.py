"""Hostile inputs to the build cache (issue 18, items 5-9, 11, 19, 29).

Each test builds tiny C libraries in its own cache directory (``tmp_path``), most through a fake
``$CC``: a shell script that appends one line to a log per compile and then runs the real
compiler, so a test counts the compiler runs instead of timing anything.
"""

from __future__ import annotations

import os
import resource
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import REPO, run_cli

from golfswing_ocp import cbuild, codegen
from golfswing_ocp.cbuild import CacheError, find_compiler
from golfswing_ocp.ocp import compiled
from golfswing_ocp.ocp.blocks import Variant, head_fn

CC = find_compiler()
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler on this machine")

#: a C library small enough to compile in a fraction of a second
SOURCE = "int one(void) { return 1; }\n"

#: the unusable values of $GOLFSWING_CACHE, as (id, value builder); each must be one InputError
BAD_CACHES = {
    "empty": lambda tmp: "",
    "blank": lambda tmp: "   ",
    "a file": lambda tmp: _touch(tmp / "a_file"),
    "below a file": lambda tmp: str(Path(_touch(tmp / "a_file")) / "cache"),
    "unwritable": lambda tmp: _unwritable(tmp),
}


def _touch(path: Path) -> str:
    path.write_text("not a directory\n")
    return str(path)


def _unwritable(tmp: Path) -> str:
    """A directory this process cannot create files in: mode 0500, or (as root, whom modes do
    not stop) a directory of /proc."""
    if os.geteuid() == 0:
        return "/proc/self"
    d = tmp / "read_only"
    d.mkdir()
    d.chmod(0o500)
    return str(d)


def _fake_cc(tmp: Path, *, sleep: float = 0.0, fail: bool = False) -> tuple[str, Path]:
    """A $CC that logs each compile (not ``--version`` or ISA queries) to the returned log."""
    log = tmp / "cc.log"
    script = tmp / "fake-cc"
    real = shutil.which(CC) if CC else "false"
    script.write_text(textwrap.dedent(f"""\
        #!/bin/sh
        case "$1" in --version|-march=native) exec {real} "$@";; esac
        echo "$$" >> {log}
        sleep {sleep}
        {"exit 1" if fail else f'exec {real} "$@"'}
        """))  # fmt: skip
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    log.touch()
    return str(script), log


def _runs(log: Path) -> int:
    return len(log.read_text().split())


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    """An empty cache of the test's own, and a counting $CC."""
    root = tmp_path / "cache"
    monkeypatch.setenv("GOLFSWING_CACHE", str(root))
    cc, log = _fake_cc(tmp_path)
    monkeypatch.setenv("CC", cc)
    return root, log


def _leftovers(root: Path) -> list[str]:
    """What a finished build must not leave in the cache: build directories, probes."""
    return sorted(p.name for p in root.iterdir() if p.is_dir() or p.name.startswith("."))


# ----------------------------------------------------------------------------------------------
# items 5 and 6: every key holds the toolchain
# ----------------------------------------------------------------------------------------------
@needs_cc
@pytest.mark.parametrize("change", ["isa", "compiler version", "machine", "casadi"])
def test_an_entry_of_another_toolchain_is_rebuilt_not_loaded(cache, monkeypatch, change):
    root, log = cache
    here = cbuild.compile_source("one", SOURCE)
    portable = cbuild.library_path("one", ("k",), ("-O1",))
    assert cbuild.compile_source("one", SOURCE) == here and _runs(log) == 1  # a hit
    if change == "isa":
        monkeypatch.setattr(cbuild, "cpu_isa", lambda: "another-cpu")
    elif change == "compiler version":
        monkeypatch.setattr(cbuild, "compiler_id", lambda cc: f"{cc} gcc (Other) 99.1")
    elif change == "machine":
        monkeypatch.setattr(cbuild.platform, "machine", lambda: "riscv64")
    else:
        monkeypatch.setattr(cbuild.ca, "__version__", "0.0.0")
    assert cbuild.compile_source("one", SOURCE) != here  # CFLAGS hold -march=native
    assert _runs(log) == 2
    # the -O1 libraries of the OCP: keyed on everything but the ISA, which -O1 does not use
    assert (cbuild.library_path("one", ("k",), ("-O1",)) == portable) == (change == "isa")


def test_the_compiler_version_is_asked_once_per_compiler_path():
    cbuild._compiler_version.cache_clear()
    ident = cbuild.compiler_id(sys.executable)
    assert ident.startswith(os.path.realpath(sys.executable)) and "Python 3" in ident
    assert cbuild.compiler_id(os.path.realpath(sys.executable)) is ident  # the same path: asked once
    assert cbuild._compiler_version.cache_info().misses == 1


def _fake_build(calls: list[Path]):
    """codegen.building.build without make: the products are files whose content is the call's number."""

    def build(code, *, jobs=2):
        calls.append(code.directory)
        d = code.directory
        for name in ("libgs_sil.so", "gs_sil", "gs_bench"):
            (d / name).write_text(f"build {len(calls)}\n")
        return codegen.Build(code, d / "libgs_sil.so", d / "gs_sil", d / "gs_bench", "ok")

    return build


@needs_cc
def test_codegen_cached_build_keys_on_the_isa_and_rebuilds_a_damaged_library(tmp_path, monkeypatch):
    from golfswing_ocp.params import load_subject

    monkeypatch.setenv("GOLFSWING_CACHE", str(tmp_path))
    calls: list[Path] = []
    monkeypatch.setattr(codegen.building, "build", _fake_build(calls))
    golfer, robot = load_subject("H1"), load_subject("R")
    first = codegen.cached_build(golfer, robot)
    assert codegen.cached_build(golfer, robot).library == first.library and len(calls) == 1
    monkeypatch.setattr(cbuild, "cpu_isa", lambda: "another-cpu")  # a shared cache, another CPU
    other = codegen.cached_build(golfer, robot)
    assert other.library != first.library and len(calls) == 2
    monkeypatch.undo()
    monkeypatch.setenv("GOLFSWING_CACHE", str(tmp_path))
    monkeypatch.setattr(codegen.building, "build", _fake_build(calls))
    first.library.write_text("truncat")  # damaged: its recorded size and sha256 no longer hold
    again = codegen.cached_build(golfer, robot)
    assert again.library == first.library and len(calls) == 3
    assert cbuild.entry_valid(again.library)


# ----------------------------------------------------------------------------------------------
# item 7: concurrent builds, and no leftovers when a build fails
# ----------------------------------------------------------------------------------------------
_BUILD_ONE = """
import casadi as ca
from golfswing_ocp.cbuild import compile_function
x = ca.SX.sym("x")
f = compile_function(ca.Function("twice_x", [x], [2 * x]))
assert float(f(21.0)) == 42.0
"""


@needs_cc
def test_two_processes_on_an_empty_cache_build_once_and_both_succeed(tmp_path):
    root = tmp_path / "cache"
    cc, log = _fake_cc(tmp_path, sleep=1.0)  # the second process arrives while the first compiles
    env = dict(os.environ, GOLFSWING_CACHE=str(root), CC=cc, PYTHONPATH=str(REPO))
    procs = [subprocess.Popen([sys.executable, "-c", _BUILD_ONE], env=env, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]  # fmt: skip
    errs = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    assert _runs(log) == 1
    assert sum("compiling twice_x (" in e for e in errs) == 1
    assert sum("waiting for another process that is compiling twice_x" in e for e in errs) == 1
    assert _leftovers(root) == []
    assert [p.name for p in root.glob("*.so")] and all(cbuild.entry_valid(p) for p in root.glob("*.so"))


@needs_cc
def test_a_failing_compiler_leaves_no_temporary_directory(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("GOLFSWING_CACHE", str(root))
    cc, log = _fake_cc(tmp_path, fail=True)
    monkeypatch.setenv("CC", cc)
    with pytest.raises(RuntimeError, match="compiling one failed"):
        cbuild.compile_source("one", SOURCE)
    with pytest.raises(RuntimeError, match="failed"):
        cbuild.compile_library("head", [head_fn()], ("k",), ("-O1",)).finish()
    assert _runs(log) == 2 and _leftovers(root) == [] and not list(root.glob("*.so"))


@needs_cc
def test_a_cancelled_build_kills_its_compiler_and_removes_its_directory(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("GOLFSWING_CACHE", str(root))
    cc, _ = _fake_cc(tmp_path, sleep=60.0)
    monkeypatch.setenv("CC", cc)
    job = cbuild.compile_library("head", [head_fn()], ("k",), ("-O1",))
    assert job.building and job.tmp is not None and job.tmp.is_dir()
    proc = job.proc
    job.cancel()
    assert proc.poll() is not None and _leftovers(root) == []


def test_the_ocp_build_cancels_every_started_compiler_when_one_fails(monkeypatch):
    started: list[object] = []

    class Job:
        building, c_bytes = True, 0

        def __init__(self):
            self.cancelled = False
            started.append(self)

        def cancel(self):
            self.cancelled = True

    def compile_library(name, fns, key, flags):
        if len(started) == 2:
            raise RuntimeError(f"compiling {name} failed: cc1: out of memory")
        return Job()

    monkeypatch.setattr(compiled, "compile_library", compile_library)
    with pytest.raises(RuntimeError, match="out of memory"):
        compiled._build({"a": head_fn(), "b": head_fn(), "c": head_fn()})
    assert len(started) == 2 and all(job.cancelled for job in started)


# ----------------------------------------------------------------------------------------------
# item 8: GOLFSWING_OCP_COMPILE is read where it is used
# ----------------------------------------------------------------------------------------------
@needs_cc
def test_the_compile_switch_is_read_at_each_use(monkeypatch):
    v = Variant(False, True)
    monkeypatch.delenv(compiled.COMPILE_ENV, raising=False)
    assert compiled.pieces_for(1, v).compiled
    monkeypatch.setenv(compiled.COMPILE_ENV, "0")
    assert not compiled.pieces_for(1, v).compiled  # the same process, the switch now off
    monkeypatch.setenv(compiled.COMPILE_ENV, "1")
    assert compiled.pieces_for(1, v).compiled


# ----------------------------------------------------------------------------------------------
# item 9: the OCP's key is what the generated code depends on, not every module
# ----------------------------------------------------------------------------------------------
_HEAD_PATH = """
from golfswing_ocp.cbuild import library_path
from golfswing_ocp.ocp import compiled
from golfswing_ocp.ocp.blocks import head_fn
fn = head_fn()
print(library_path(fn.name(), compiled._key(fn), compiled.FLAGS).name)
"""


def test_an_unrelated_module_does_not_change_the_ocp_key(tmp_path):
    copy = tmp_path / "tree"
    skip = shutil.ignore_patterns("__pycache__")
    shutil.copytree(REPO / "golfswing_ocp", copy / "golfswing_ocp", ignore=skip)
    plots = copy / "golfswing_ocp" / "plots"
    (plots / "a_new_figure.py").write_text('"""A plot nobody compiles."""\n')
    for py in plots.glob("*.py"):  # an edited plot module too
        py.write_text(py.read_text() + "\n# edited\n")
    names = []
    for root in (REPO, copy):
        env = dict(os.environ, PYTHONPATH=str(root), GOLFSWING_CACHE=str(tmp_path / "cache"))
        res = subprocess.run([sys.executable, "-c", _HEAD_PATH], env=env, capture_output=True, text=True,
                             timeout=120)  # fmt: skip
        assert res.returncode == 0, res.stderr
        names.append(res.stdout.strip())
    assert names[0] == names[1]


def test_the_ocp_key_changes_with_the_graph():
    x = ca.SX.sym("x")
    one, other = ca.Function("f", [x], [2 * x]), ca.Function("f", [x], [3 * x])
    assert compiled._key(one) != compiled._key(other)  # same name and signature
    assert compiled._key(one) == compiled._key(ca.Function("f", [x], [2 * x]))


# ----------------------------------------------------------------------------------------------
# item 11: the lane kernel's return code
# ----------------------------------------------------------------------------------------------
_LANES = """
import casadi as ca, numpy as np
from golfswing_ocp.lanekernel import LaneKernel
z, u, a = ca.SX.sym("z", 2), ca.SX.sym("u", 2), ca.SX.sym("a", 1)
k = LaneKernel(ca.Function("toy_step", [z, u, a], [z + u * a]), block=1)
Z, group = np.zeros((2, 50)), np.zeros(50, dtype=np.int64)
try:
    k.run(Z, np.ones((1, 3, 2)), group, np.ones(50), [np.full((1, 50), 2.0)], threads=4)
finally:
    print(Z.min(), Z.max())
"""


def _huge_stack() -> None:
    """A default thread stack of 2 TiB: glibc's pthread_create cannot map it (EAGAIN)."""
    hard = resource.getrlimit(resource.RLIMIT_STACK)[1]
    want = 1 << 41 if hard == resource.RLIM_INFINITY else min(1 << 41, hard)
    resource.setrlimit(resource.RLIMIT_STACK, (want, hard))


@needs_cc
def test_a_thread_the_system_refuses_is_an_error_after_every_lane_ran(tmp_path):
    env = dict(os.environ, GOLFSWING_CACHE=str(tmp_path), PYTHONPATH=str(REPO), OPENBLAS_NUM_THREADS="1",
               OMP_NUM_THREADS="1")  # fmt: skip
    ok = subprocess.run([sys.executable, "-c", _LANES], env=env, capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and ok.stdout.split() == ["6.0", "6.0"], ok.stderr
    res = subprocess.run([sys.executable, "-c", _LANES], env=env, capture_output=True, text=True, timeout=120,
                         preexec_fn=_huge_stack)  # fmt: skip
    if res.returncode == 0 and res.stdout.split() == ["6.0", "6.0"] and not res.stderr:
        pytest.skip("this system starts threads with a 2 TiB stack")
    assert "the system refused thread 2 of 4" in res.stderr and "fewer threads" in res.stderr, res.stderr
    assert res.stdout.split() == ["6.0", "6.0"]  # joined: the threads that ran finished every lane


# ----------------------------------------------------------------------------------------------
# item 19: every first build says so
# ----------------------------------------------------------------------------------------------
@needs_cc
def test_a_first_build_says_what_it_compiles_and_roughly_how_long(cache, capsys):
    x = ca.SX.sym("x")
    f = cbuild.compile_function(ca.Function("ident_toy", [x], [ca.sin(x)]))
    err = capsys.readouterr().err
    assert "compiling ident_toy (" in err and "MB of C, -O3) once (a second or two" in err
    assert "compiled ident_toy (" in err
    assert float(f(0.0)) == 0.0
    cbuild.compile_function(ca.Function("ident_toy", [x], [ca.sin(x)]))
    assert capsys.readouterr().err == ""  # a cache hit is silent
    assert cbuild.estimate_s(10**6, ("-O3",)) > cbuild.estimate_s(10**6, ("-O1",)) > 1


# ----------------------------------------------------------------------------------------------
# item 29: a damaged entry is rebuilt; an unusable cache is one InputError
# ----------------------------------------------------------------------------------------------
def _truncate(data: bytes) -> bytes:
    return data[: len(data) // 3]


def _corrupt(data: bytes) -> bytes:
    middle = len(data) // 2
    return data[:middle] + b"\xff" * 64 + data[middle + 64 :]


def _replace(lib: Path, data: bytes) -> None:
    """A new file in place of ``lib`` (never rewritten in place: a loaded library is mapped)."""
    lib.unlink()
    lib.write_bytes(data)


def _loads_badly(lib: Path) -> None:
    """Not an ELF file, its sidecar rewritten to match: the checksum passes, dlopen fails."""
    _replace(lib, b"garbage" * 100)
    cbuild.record_entry(lib)


DAMAGES = {
    "truncated": lambda lib: _replace(lib, _truncate(lib.read_bytes())),
    "corrupted": lambda lib: _replace(lib, _corrupt(lib.read_bytes())),
    "does not load": _loads_badly,
    "no sidecar": lambda lib: cbuild._sidecar(lib).unlink(),
}


def _c_of(fn: ca.Function, tmp: Path) -> str:
    """The C compile_function generates for ``fn``: to build it here without loading it."""
    cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
    cg.add(fn)
    cg.generate(str(tmp) + os.sep)
    return (tmp / f"{fn.name()}.c").read_text(encoding="utf-8")


@needs_cc
@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_entry_is_rebuilt(cache, tmp_path, damage):
    root, log = cache
    x = ca.SX.sym("x")
    fn = ca.Function(f"twice_{len(damage)}", [x], [2 * x])  # a name per case: dlopen keeps names
    lib = cbuild.compile_source(fn.name(), _c_of(fn, tmp_path))
    assert _runs(log) == 1 and cbuild.entry_valid(lib)
    DAMAGES[damage](lib)
    assert not cbuild.entry_valid(lib) or damage == "does not load"
    assert float(cbuild.compile_function(fn)(4.0)) == 8.0
    assert _runs(log) == 2 and cbuild.entry_valid(lib)


@needs_cc
def test_an_ocp_library_that_does_not_load_is_rebuilt_not_skipped(cache, capsys):
    root, log = cache
    fn = head_fn()
    lib = compiled.compile_library(fn.name(), compiled._with_derivatives(fn), compiled._key(fn),
                                   compiled.FLAGS).finish()  # fmt: skip
    _loads_badly(lib)  # e.g. built for another architecture by a toolchain the key did not tell
    loaded = compiled._load(fn, lib)
    assert "does not load" in capsys.readouterr().err and _runs(log) == 2
    assert cbuild.entry_valid(lib) and loaded.name() == fn.name()


@needs_cc
def test_a_lane_kernel_that_does_not_load_is_rebuilt(cache):
    from golfswing_ocp import lanekernel

    root, log = cache
    z, u, a = ca.SX.sym("z", 2), ca.SX.sym("u", 2), ca.SX.sym("a", 1)
    fn = ca.Function("toy_reload", [z, u, a], [z + u * a])
    name = "toy_reload_lanes1"
    _loads_badly(cbuild.compile_source(name, lanekernel._source(fn, name, 1, (), 0), lanekernel.SCALAR_FLAGS))
    kernel = lanekernel.LaneKernel(fn, block=1)
    Z = np.zeros((2, 3))
    kernel.run(Z, np.ones((1, 2, 2)), np.zeros(3, dtype=np.int64), np.ones(3), [np.ones((1, 3))], threads=1)
    assert np.allclose(Z, 2.0, rtol=0, atol=1e-15) and _runs(log) == 2


@pytest.mark.parametrize("bad", list(BAD_CACHES))
def test_an_unusable_cache_is_one_input_error(tmp_path, monkeypatch, bad):
    value = BAD_CACHES[bad](tmp_path)
    monkeypatch.setenv("GOLFSWING_CACHE", value)
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(CacheError, match="GOLFSWING_CACHE"):
        cbuild.cache_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, not into the cwd


@needs_cc
@pytest.mark.parametrize(
    "argv, bad",
    [
        (("identify", REPO / "data" / "swing_R_noisy.csv", "--backend", "compiled"), "a file"),
        (("simulate", "R", "--backend", "compiled"), "empty"),
        (("sweep", REPO / "problems" / "sweeps" / "demo.toml", "--out", "{tmp}/sweep"), "unwritable"),
        (("optimize", REPO / "problems/ocp/R_max_head_speed.toml", "--out", "{tmp}/ocp"), "below a file"),
    ],
    ids=["identify", "simulate", "sweep", "optimize"],
)
def test_every_command_refuses_an_unusable_cache_with_exit_2(tmp_path, monkeypatch, argv, bad):
    monkeypatch.setenv("GOLFSWING_CACHE", BAD_CACHES[bad](tmp_path))
    res = run_cli(*(str(a).replace("{tmp}", str(tmp_path)) for a in argv), cwd=tmp_path, timeout=300)
    assert res.returncode == 2, res.stderr
    assert "GOLFSWING_CACHE" in res.stderr and "Traceback" not in res.stderr
    assert not list(tmp_path.glob("*.so"))
    assert not list(tmp_path.glob("sweep/*"))  # refused before a sweep writes its manifest or rows
