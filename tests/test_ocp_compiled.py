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
from golfswing_ocp.model import NX, PARAM_NAMES, build_model, parameter_vector, rk4
from golfswing_ocp.ocp import compiled, solver
from golfswing_ocp.ocp.blocks import Variant, dynamics_args, interval_fn, mx_pieces, variant_of
from golfswing_ocp.params import load_subject, problems_dir
from golfswing_ocp.simulate import initial_state

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
PAPER = Variant(gravity=False, diagonal=True)  # the shipped problems' variant (no g0, eigenmodes)
SHIPPED = problems_dir() / "ocp"


def _point(seed: int = 3):
    rng = np.random.default_rng(seed)
    x = initial_state(load_subject("H1")) + rng.normal(0, 0.05, NX)
    return x, rng.uniform(-5, 20, 2), rng.uniform(-5, 20, 2), parameter_vector(load_subject("H1")), 0.01


def _dyn_args(v: Variant, p: np.ndarray) -> list:
    """The pieces' numeric inputs between ``u`` and ``h``: ``[pd]`` or ``[pd(EI = 1), EI]``."""
    i_ei = PARAM_NAMES.index("EI")
    args = dynamics_args(v, ca.DM(p), ca.DM(p[i_ei]))
    return [np.array(ca.evalf(a)).ravel() for a in args]


def _model_interval(phase: str, m: int) -> ca.Function:
    """An independent interval from the model graph itself: RK4 of ``Model.f`` (free), or of
    ``Model.f`` with the wrist torque that holds beta'' = 0 (locked), ``(x, ua, ub, p, h)``."""
    f = build_model("hard").f
    sizes = {"x": NX, "ua": 2, "ub": 2, "p": len(PARAM_NAMES), "h": 1}
    x0, ua, ub, p, h = (ca.SX.sym(name, k) for name, k in sizes.items())

    xs, us = ca.SX.sym("xs", NX), ca.SX.sym("us", 2)
    bdd = f(xs, us, p)[5]
    held = ca.Function("held", [xs, us, p], [f(xs, us + ca.vertcat(0, -bdd / ca.jacobian(bdd, us[1])), p)])
    dyn = f if phase == "free" else held

    x = x0
    for j in range(m):
        U = ca.horzcat(*(ua + s * (ub - ua) for s in (j / m, (j + 0.5) / m, (j + 1) / m)))
        x = rk4(dyn, x, U, p, h / m)
    return ca.Function("model_interval", [x0, ua, ub, p, h], [x])


@pytest.mark.parametrize("v", [PAPER, Variant(True, False), Variant(False, True, True)],
                         ids=["paper", "gravity-coupled", "codesign"])  # fmt: skip
@pytest.mark.parametrize("phase", ["locked", "free"])
def test_the_lean_interval_is_rk4_of_the_model_graph(phase, v):
    """The OCP's interval (lean step, pd derived once, EI scaling for co-design) = RK4 of
    Model.f over the same substeps, to 1e-12, in the paper's plane and with gravity and
    coupled modes (the general variant, evaluated with g0 != 0)."""
    x, ua, ub, p, h = _point()
    if v.gravity:
        p = p.copy()
        p[PARAM_NAMES.index("g0")] = 9.81 * np.sin(np.radians(30))
    ref = np.array(_model_interval(phase, 3)(x, ua, ub, p, h)).ravel()
    lean = np.array(interval_fn(phase, 3, v)(x, ua, ub, *_dyn_args(v, p), h)).ravel()
    np.testing.assert_allclose(lean, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_the_variant_follows_the_parameters():
    p = parameter_vector(load_subject("H1"))
    assert variant_of(p, False) == PAPER  # the paper's plane, eigenmodes
    p_g = p.copy()
    p_g[PARAM_NAMES.index("g0")] = 1.0
    p_g[PARAM_NAMES.index("Bq12")] = 1e-3 * p[PARAM_NAMES.index("Bq11")]
    assert variant_of(p_g, True) == Variant(True, False, True)


@needs_cc
@pytest.mark.parametrize("design", [False, True])
@pytest.mark.parametrize("phase", ["locked", "free"])
def test_a_compiled_interval_and_its_hessian_match_the_symbolic_one(phase, design):
    """m = 3 chained compiled steps = the symbolic 3-substep interval; so are second derivatives in
    (x, ua, ub, h) and, for the co-design pieces, in EI (the one model parameter a problem can make
    a decision). The compiled forward derivatives come from dense Jacobians (compiled._LOAD_OPTIONS)."""
    v = Variant(False, True, design)
    sym = getattr(mx_pieces(3, v), f"interval_{phase}")
    pieces = compiled.pieces_for(3, v)
    assert pieces.compiled
    cmp = getattr(pieces, f"interval_{phase}")
    x, ua, ub, p, h = _point()
    dyn = _dyn_args(v, p)
    np.testing.assert_allclose(np.array(cmp(x, ua, ub, *dyn, h)), np.array(sym(x, ua, ub, *dyn, h)),
                               rtol=1e-11, atol=1e-12)  # fmt: skip
    z = ca.MX.sym("z", NX + 5 + design)
    z0 = np.concatenate([x, ua, ub, [h], *dyn[1:]])
    lam = np.linspace(-1, 1, NX)
    hess = []
    for f in (sym, cmp):
        ei = [z[NX + 5]] if design else []
        out = f(z[:NX], z[NX : NX + 2], z[NX + 2 : NX + 4], dyn[0], *ei, z[NX + 4])
        # the Jacobian of the gradient, not ca.hessian: the latter trips an index assertion of
        # casadi 3.6.1 (our declared lower bound) on the symbolic interval; same matrix
        H = ca.jacobian(ca.gradient(ca.dot(lam, out), z), z)
        hess.append(np.array(ca.Function("H", [z], [H])(z0)))
    assert not design or np.abs(hess[0][-1]).max() > 0  # EI's row is not empty in co-design
    np.testing.assert_allclose(hess[1], hess[0], rtol=1e-8, atol=1e-8 * np.abs(hess[0]).max())


@needs_cc
def test_the_compiled_stopper_torque_and_head_match_in_value_and_second_derivatives():
    """Values, and the Hessians of a weighted sum of the outputs in (x, u, EI) for the stopper
    torque and in x for the head: the compiled second derivatives are built from a symmetric
    Hessian (compiled._jacobian_of_adjoint), not CasADi's own Jacobian of the adjoint."""
    x, ua, _, p, _ = _point()
    v = Variant(False, True, True)
    pd, ei0 = _dyn_args(v, p)
    sym, cmp = mx_pieces(2, v), compiled.pieces_for(2, v)
    z = ca.MX.sym("z", NX + 3)
    z0 = np.concatenate([x, ua, ei0])
    for name in ("locked", "head"):
        hess = []
        for pieces in (sym, cmp):
            if name == "locked":
                outs = pieces.locked(z[:NX], z[NX : NX + 2], pd, z[NX + 2])
            else:
                outs = pieces.head(z[:NX], p)
            weights = np.linspace(0.5, 2.0, len(outs))
            lag = sum(w * ca.sum1(o) for w, o in zip(weights, outs, strict=True))
            H = ca.jacobian(ca.gradient(lag, z), z)
            hess.append([np.array(v) for v in ca.Function("H", [z], [H, *outs])(z0)])
        for a, b in zip(*hess, strict=True):
            np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-10 * max(np.abs(a).max(), 1.0))
        assert np.abs(hess[0][0]).max() > 0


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
    assert compiled._compiled_base.__wrapped__(PAPER) is None
    assert "no C compiler found" in capsys.readouterr().err
    monkeypatch.setenv(compiled.COMPILE_ENV, "0")
    compiled._say_once.cache_clear()
    assert not compiled.pieces_for(2, PAPER).compiled
    assert "GOLFSWING_OCP_COMPILE=0" in capsys.readouterr().err


@needs_cc
def test_a_new_process_loads_the_libraries_from_the_disk_cache():
    compiled.pieces_for(2, PAPER)  # built (or loaded) here first
    code = ("from golfswing_ocp.ocp.blocks import Variant; from golfswing_ocp.ocp.compiled import "
            "pieces_for; assert pieces_for(5, Variant(False, True)).compiled")
    env = dict(os.environ, PYTHONPATH=str(Path(ocp.__file__).resolve().parents[2]))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "compiling" not in res.stderr  # a new substep count and process: nothing compiled


def test_a_failing_build_falls_back_with_a_message(monkeypatch, capsys):
    def broken(*args, **kwargs):
        raise RuntimeError("compiling interval_locked_1 failed: cc1: out of memory")

    monkeypatch.setattr(compiled, "find_compiler", lambda: "gcc")
    monkeypatch.setattr(compiled, "compile_library", broken)
    assert compiled._compiled_base.__wrapped__(PAPER) is None
    err = capsys.readouterr().err
    assert "the C build failed" in err and "out of memory" in err
