"""The OCP's compiled pieces (golfswing_ocp.ocp.compiled) against the symbolic ones, and the fallback.

Without a C compiler the compiled tests are skipped and the fallback test still runs.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from golfswing_ocp import ocp
from golfswing_ocp.cbuild import find_compiler
from golfswing_ocp.model import NX, PARAM_NAMES, parameter_vector
from golfswing_ocp.ocp import compiled, solver
from golfswing_ocp.ocp.blocks import mx_pieces
from golfswing_ocp.params import load_subject, problems_dir
from golfswing_ocp.simulate import initial_state

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
SHIPPED = problems_dir() / "ocp"


def _point(seed: int = 3):
    rng = np.random.default_rng(seed)
    x = initial_state(load_subject("H1")) + rng.normal(0, 0.05, NX)
    return x, rng.uniform(-5, 20, 2), rng.uniform(-5, 20, 2), parameter_vector(load_subject("H1")), 0.01


@needs_cc
@pytest.mark.parametrize("design", [False, True])
@pytest.mark.parametrize("phase", ["locked", "free"])
def test_a_compiled_interval_and_its_hessian_match_the_symbolic_one(phase, design):
    """m = 3 chained compiled steps = the symbolic 3-substep interval; so are second derivatives in
    (x, ua, ub, h) and, for the co-design pieces, in EI (the one model parameter a problem can make
    a decision)."""
    sym = getattr(mx_pieces(3), f"interval_{phase}")
    pieces = compiled.pieces_for(3, design)
    assert pieces.compiled
    cmp = getattr(pieces, f"interval_{phase}")
    args = _point()
    np.testing.assert_allclose(np.array(cmp(*args)), np.array(sym(*args)), rtol=1e-11, atol=1e-12)
    i_ei = PARAM_NAMES.index("EI")
    z = ca.MX.sym("z", NX + 5 + design)
    z0 = np.concatenate([args[0], args[1], args[2], [args[4]], [args[3][i_ei]][:design]])
    p = ca.vertcat(args[3][:i_ei], z[NX + 5], args[3][i_ei + 1 :]) if design else args[3]
    lam = np.linspace(-1, 1, NX)
    hess = []
    for f in (sym, cmp):
        out = f(z[:NX], z[NX : NX + 2], z[NX + 2 : NX + 4], p, z[NX + 4])
        # the Jacobian of the gradient, not ca.hessian: the latter trips an index assertion of
        # casadi 3.6.1 (our declared lower bound) on the symbolic interval; same matrix
        H = ca.jacobian(ca.gradient(ca.dot(lam, out), z), z)
        hess.append(np.array(ca.Function("H", [z], [H])(z0)))
    assert not design or np.abs(hess[0][-1]).max() > 0  # EI's row is not empty in co-design
    np.testing.assert_allclose(hess[1], hess[0], rtol=1e-8, atol=1e-8 * np.abs(hess[0]).max())


@needs_cc
def test_the_compiled_head_and_stopper_torque_match_in_value_and_ei_derivative():
    x, ua, _, p, _ = _point()
    i_ei = PARAM_NAMES.index("EI")
    for name, extra in (("head", ()), ("locked", (ua,))):
        sym, cmp = getattr(mx_pieces(2), name), getattr(compiled.pieces_for(2, True), name)
        ei = ca.MX.sym("ei")
        pe = ca.vertcat(p[:i_ei], ei, p[i_ei + 1 :])
        for f_out in zip(*(f(x, *extra, pe) for f in (sym, cmp)), strict=True):
            d = [ca.Function("d", [ei], [v, ca.jacobian(v, ei)])(p[i_ei]) for v in f_out]
            for a, b in zip(*d, strict=True):
                np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-10, atol=1e-12)


@needs_cc
def test_compiled_and_uncompiled_solves_agree(tmp_path, monkeypatch):
    text = (SHIPPED / "H1_max_head_speed.toml").read_text()
    path = tmp_path / "H1_coarse.toml"
    path.write_text(text.replace("intervals = 50", "intervals = 24").replace("substeps = 2", "substeps = 3"))
    problem = ocp.load_problem(path)
    fast = ocp.solve(problem, verify=False)
    assert solver.nlp_for(fast.meta["structure"], problem.solver, False).compiled
    monkeypatch.setattr(solver, "pieces_for", mx_pieces)
    monkeypatch.setattr(solver, "_NLP_CACHE", type(solver._NLP_CACHE)())
    slow = ocp.solve(problem, verify=False)
    assert not solver.nlp_for(slow.meta["structure"], problem.solver, False).compiled
    assert fast.objective == pytest.approx(slow.objective, rel=1e-9)
    assert fast.iterations == pytest.approx(slow.iterations, abs=2)


def test_without_a_compiler_the_uncompiled_pieces_are_used_and_it_says_so(monkeypatch, capsys):
    monkeypatch.setattr(compiled, "find_compiler", lambda: None)
    assert compiled._compiled_base.__wrapped__() is None
    assert "no C compiler found" in capsys.readouterr().err
    monkeypatch.setenv(compiled.COMPILE_ENV, "0")
    assert compiled._compiled_base.__wrapped__() is None
    assert "GOLFSWING_OCP_COMPILE=0" in capsys.readouterr().err


@needs_cc
def test_a_new_process_loads_the_libraries_from_the_disk_cache():
    compiled.pieces_for(2)  # built (or loaded) here first
    code = "from golfswing_ocp.ocp.compiled import pieces_for; assert pieces_for(5).compiled"
    env = dict(os.environ, PYTHONPATH=str(Path(ocp.__file__).resolve().parents[2]))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "compiling" not in res.stderr  # a new substep count and process: nothing compiled


def test_a_failing_build_falls_back_with_a_message(monkeypatch, capsys):
    def broken(*args, **kwargs):
        raise RuntimeError("compiling interval_locked_1 failed: cc1: out of memory")

    monkeypatch.setattr(compiled, "find_compiler", lambda: "gcc")
    monkeypatch.setattr(compiled, "compile_library", broken)
    assert compiled._compiled_base.__wrapped__() is None
    err = capsys.readouterr().err
    assert "the C build failed" in err and "out of memory" in err
