"""Each OCP constraint is added with its bounds and label (golfswing_ocp.ocp.transcription).

The bound vectors are built from the same blocks as ``g``, so reordering the blocks must leave
the problem unchanged: the same optimum, and the same rows with the same bounds by label.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from golfswing_ocp import ocp
from golfswing_ocp.model import parameter_vector
from golfswing_ocp.ocp import solver
from golfswing_ocp.ocp.blocks import mx_pieces, variant_of
from golfswing_ocp.ocp.transcription import Constraints, DecisionLayout, bound_values
from golfswing_ocp.params import problems_dir

SHIPPED = problems_dir() / "ocp"


def _coarse(tmp_path: Path) -> ocp.OcpProblem:
    text = (SHIPPED / "H1_max_head_speed.toml").read_text()
    for old, new in (("intervals = 50", "intervals = 24"), ("substeps = 2", "substeps = 3")):
        assert old in text
        text = text.replace(old, new, 1)
    path = tmp_path / "H1_coarse.toml"
    path.write_text(text)
    return ocp.load_problem(path)


def _rows(nlp: solver.Nlp, w: np.ndarray, P: np.ndarray, lbg: np.ndarray, ubg: np.ndarray) -> Counter:
    g = np.array(nlp.g_fn(w, P)).ravel()
    rows = zip(nlp.g_names, lbg, ubg, g, strict=True)
    return Counter((n, lo, hi, round(float(v), 6)) for n, lo, hi, v in rows)


def test_reordered_constraint_blocks_give_the_same_problem(tmp_path):
    problem = _coarse(tmp_path)
    p = parameter_vector(problem.subject)
    guess = solver._guess_swing(problem, p)
    s = solver._structure(problem, guess, None)
    lay = DecisionLayout(s)
    P = solver._nlp_parameters(problem, p)
    lbx, ubx = solver._variable_bounds(s, lay, problem)
    x0 = solver._initial_guess(s, lay, guess, problem)
    values = bound_values(problem, None)
    pieces = mx_pieces(s.substeps, s.variant)
    plain = solver.build_nlp(s, problem.solver, False, pieces)
    n = plain.constraints.n_blocks
    order = tuple(np.random.default_rng(14).permutation(n))
    assert order != tuple(range(n))
    shuffled = solver.build_nlp(s, problem.solver, False, pieces, block_order=order)
    sols = []
    for nlp in (plain, shuffled):
        lbg, ubg = nlp.constraints.bounds(values)
        sol = nlp.solver(x0=x0, p=P, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        assert nlp.solver.stats()["success"]
        w = np.array(sol["x"]).ravel()
        sols.append((float(sol["f"]), w, _rows(nlp, x0, P, lbg, ubg)))
    (f_a, w_a, rows_a), (f_b, w_b, rows_b) = sols
    assert plain.g_names != shuffled.g_names  # the rows really moved ...
    assert rows_a == rows_b  # ... each with its own bounds (and the same value at the start)
    assert f_b == pytest.approx(f_a, rel=1e-7)
    np.testing.assert_allclose(w_b, w_a, rtol=1e-5, atol=1e-6)


def test_a_block_needs_one_label_per_row_and_known_bound_names():
    c = Constraints()
    x = ca.MX.sym("x", 3)
    with pytest.raises(ValueError, match="2 labels for 3 rows"):
        c.add(x, 0.0, 1.0, ["a", "b"])
    with pytest.raises(ValueError, match="unknown bound value 'ball'"):
        c.add(x, "ball", 1.0, "x")
    c.add(x, "-max_tip_deflection", "max_tip_deflection", "tip")
    c.add(x[0], "t_min", np.inf, "start")
    lbg, ubg = c.bounds({"max_tip_deflection": 0.2, "t_min": 0.1})
    np.testing.assert_array_equal(lbg, [-0.2, -0.2, -0.2, 0.1])
    np.testing.assert_array_equal(ubg, [0.2, 0.2, 0.2, np.inf])
    assert c.names == ["tip"] * 3 + ["start"]
    with pytest.raises(KeyError):
        c.bounds({"t_min": 0.1})  # a missing value is an error, never a silent default


def test_the_solver_cache_is_bounded(monkeypatch, tmp_path):
    """A sweep over many structures keeps at most NLP_CACHE_SIZE solvers, most recent first."""
    built = []
    monkeypatch.setattr(solver, "build_nlp", lambda s, *a, **k: built.append(s) or object())
    monkeypatch.setattr(solver, "_NLP_CACHE", type(solver._NLP_CACHE)())
    problem = _coarse(tmp_path)
    v = variant_of(parameter_vector(problem.subject), False)  # the shipped pieces: no extra build
    s0 = solver.Structure(10, 14, 3, True, False, (True, False), False, v)
    structures = [replace(s0, n1=n1, n2=24 - n1) for n1 in range(2, 2 + 3 * solver.NLP_CACHE_SIZE)]
    for s in structures:
        solver.nlp_for(s, problem.solver, False)
    assert len(solver._NLP_CACHE) == solver.NLP_CACHE_SIZE
    solver.nlp_for(structures[-1], problem.solver, False)  # a hit: nothing rebuilt
    assert len(built) == len(structures)
