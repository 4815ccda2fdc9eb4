"""The OCP on every model layout (issue 19): the paper's shaft, stiffened with 2 and 3 modes, and a
tapered profile. Small grids and the uncompiled pieces keep each solve to seconds."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from golfswing_ocp import ocp
from golfswing_ocp.errors import InputError
from golfswing_ocp.model import (
    MASS_MARGIN_MIN,
    PAPER_LAYOUT,
    Layout,
    club_modes,
    parameter_vector,
    set_parameters,
)
from golfswing_ocp.ocp import solver
from golfswing_ocp.ocp.blocks import Variant, dynamics_args, interval_fn, model_of, variant_of
from golfswing_ocp.ocp.frequency import phase_frequencies, unit_frequencies
from golfswing_ocp.ocp.result import WarmStart
from golfswing_ocp.ocp.transcription import Structure
from golfswing_ocp.params import load_subject, problems_dir
from golfswing_ocp.simulate import linear_rates

#: the four layouts of issue 19, by the shipped subject that has each
SUBJECTS = {"paper": "R", "stiffened": "R_stiffened", "stiffened_3": "R_stiffened_3modes",
            "tapered": "R_tapered"}  # fmt: skip


def _subject(key: str):
    return load_subject(problems_dir() / f"{SUBJECTS[key]}.toml")


def _zero_damping(p: np.ndarray, n_modes: int) -> np.ndarray:
    return set_parameters(p, c=0.0, k_s=0.0, c_s=0.0, **{f"d{i}": 0.0 for i in range(1, n_modes + 1)})


@pytest.mark.parametrize("key", list(SUBJECTS))
def test_lean_interval_is_rk4_of_the_model(key):
    """The transcription's free interval (2 substeps) equals two RK4 steps of Model.f to 1e-12."""
    s = _subject(key)
    p = set_parameters(parameter_vector(s), k_s=0.0, c_s=0.0)  # the contact is handled by phases
    v = variant_of(p, False)
    lay = v.layout
    assert lay == Layout(s.club.modes, s.club.geometric_stiffening)
    rng = np.random.default_rng(3)
    x = rng.normal(0, 0.3, lay.nx)
    x[lay.beta] = 0.5  # off the stopper
    x[list(lay.q)] *= 0.02
    ua, ub, h = np.array([20.0, 1.0]), np.array([24.0, -2.0]), 4e-3
    got = np.array(interval_fn("free", 2, v)(x, ua, ub, *dynamics_args(v, p), h)).ravel()
    model = model_of(lay)
    ref = x
    for j in range(2):
        U = np.column_stack([ua + s_ * (ub - ua) for s_ in (j / 2, (j + 0.5) / 2, (j + 1) / 2)])
        ref = np.array(model.step(ref, U, p, h / 2)).ravel()
    assert np.max(np.abs(got - ref)) <= 1e-12 * (1 + np.max(np.abs(ref)))


@pytest.mark.parametrize("n_modes", range(1, 7))
@pytest.mark.parametrize("stiffening", [False, True])
def test_phase_frequencies_match_modes_and_linear_rates(n_modes, stiffening):
    """Clamped = modes.py's frequencies; free = the simulator's linear rate (undamped); and
    condensing the rigid coordinates only raises them: clamped <= locked <= free."""
    s = load_subject("R")
    d = tuple(s.club.d) + (s.club.d[-1],) * max(0, n_modes - len(s.club.d))
    s = replace(s, club=replace(s.club, modes=n_modes, d=d[:n_modes], geometric_stiffening=stiffening))
    p = _zero_damping(parameter_vector(s), n_modes)
    f = phase_frequencies(p, [s.swing.beta0])[0]
    np.testing.assert_allclose(f.clamped, club_modes(s.club).omega, rtol=1e-6)
    omega, _ = linear_rates(s, p, model_of(Layout(n_modes, stiffening)))
    assert f.free[-1] == pytest.approx(omega, rel=1e-6)
    assert np.all(f.clamped <= f.locked * (1 + 1e-12)) and np.all(f.locked <= f.free * (1 + 1e-12))
    # omega^2 is EI times the unit values, so a co-design's EI decision scales them by sqrt(EI)
    w_locked, w_free = unit_frequencies(p, s.wrist.beta_s, s.wrist.beta_min)
    assert w_locked * np.sqrt(s.club.EI) == pytest.approx(f.locked[-1], rel=1e-9)
    assert w_free * np.sqrt(s.club.EI) >= f.free[-1] * (1 - 1e-12)  # the max over the wrist's range


def test_a_paper_structure_refuses_stiffened_parameters():
    """Negative control: a transcription built for the paper's layout fed a stiffened subject's
    parameters is an InputError naming both layouts."""
    s = Structure(20, 20, 2, True, False, (True, False), False, Variant())
    p = parameter_vector(_subject("stiffened"))
    with pytest.raises(InputError) as err:
        s.check_parameters(p, "test")
    assert PAPER_LAYOUT.describe() in str(err.value) and Layout(2, True).describe() in str(err.value)


def test_a_warm_start_of_another_layout_is_refused():
    problem = ocp.load_problem(problems_dir() / "ocp" / "R_max_head_speed.toml")
    problem = problem.with_subject(_subject("stiffened"))
    p = parameter_vector(problem.subject)
    guess = solver._guess_swing(problem, p)
    paper = Structure(20, 20, 2, True, False, (True, False), False, Variant())
    warm = WarmStart(paper.key(), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(InputError) as err:
        solver._structure(problem, guess, warm)
    assert PAPER_LAYOUT.describe() in str(err.value) and Layout(2, True).describe() in str(err.value)


@pytest.mark.parametrize("key", list(SUBJECTS))
def test_optimum_on_every_layout(key, monkeypatch):
    """The maximum head speed on each layout: IPOPT converges, the KKT residual is small, the
    hard-law re-simulation agrees within the problem's 0.5 %, the RK4 bound holds in both phases
    and (stiffened) the mass margin stays above its minimum at every node."""
    monkeypatch.setenv("GOLFSWING_OCP_COMPILE", "0")  # no C build per layout in the suite
    problem = ocp.load_problem(problems_dir() / "ocp" / "R_max_head_speed.toml")
    # the third mode (957 rad/s) needs steps under 2.1 ms for max_omega_h = 2
    substeps = 8 if key == "stiffened_3" else 3
    problem = problem.with_subject(_subject(key)).with_grid(intervals=24, substeps=substeps)
    r = ocp.solve(problem, raise_on_failure=False)
    assert r.status == "Solve_Succeeded", r.meta.get("verification")
    assert r.resim_error < problem.verify_tolerance
    s = r.meta["structure"]
    assert s.layout == Layout(problem.subject.club.modes, problem.subject.club.geometric_stiffening)
    nlp = solver.nlp_for(s, problem.solver, False)
    P = r.meta["nlp_parameters"]
    w, lam_x, lam_g = r.warm.w, r.warm.lam_x, r.warm.lam_g
    ws = ca.MX.sym("w", w.size)
    grad = ca.Function("gf", [ws], [ca.gradient(nlp.f_fn(ws, P), ws)])
    jac = ca.Function("jg", [ws], [ca.jacobian(nlp.g_fn(ws, P), ws)])
    stationarity = np.array(grad(w)).ravel() + np.array(jac(w).T @ lam_g).ravel() + lam_x
    assert np.max(np.abs(stationarity)) < 1e-5
    g = np.array(nlp.g_fn(w, P)).ravel()
    names = nlp.g_names
    for phase in ("locked", "free"):
        assert g[names.index(f"RK4 step (omega_max h), {phase} phase")] <= problem.max_omega_h * (1 + 1e-6)
    margins = [g[i] for i, n in enumerate(names) if n.startswith("mass-matrix margin")]
    assert len(margins) == (s.n if s.layout.stiffening else 0)
    assert all(m >= MASS_MARGIN_MIN - 1e-6 for m in margins)


def test_compiled_pieces_are_keyed_per_layout():
    """Each layout's compiled libraries have their own names and keys (the serialized graph), so
    one layout's cached C is never loaded for another; the paper's keep their names."""
    from golfswing_ocp.ocp.compiled import _key  # the cache key of one compiled Function

    variants = {key: variant_of(parameter_vector(_subject(key)), False) for key in SUBJECTS}
    names = {key: interval_fn("free", 1, v).name() for key, v in variants.items()}
    assert names["paper"] == "interval_free_1_g0d1"
    assert names["stiffened_3"] == "interval_free_1_g0d1_m3s1"
    assert len(set(names.values())) == 4  # the tapered profile's modes are coupled: its own variant
    keys = {key: _key(interval_fn("free", 1, v)) for key, v in variants.items()}
    assert len({k[1] for k in keys.values()}) == 4


def test_replay_on_another_layout(tmp_path, capsys):
    """``--replay-on``: the paper-shaft optimum re-simulated on the stiffened club, in the JSON."""
    import json

    from golfswing_ocp.cli import main

    path = problems_dir() / "ocp" / "R_max_head_speed.toml"
    assert main(["optimize", str(path), "--out", str(tmp_path), "--replay-on", "R_stiffened", "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)["replay"]
    assert replayed["subject"] == "R_stiffened" and replayed["layout"] == Layout(2, True).describe()
    # the stiffened shaft answers the same torque differently (issue 19: by about a per cent)
    assert 1e-3 < abs(replayed["relative_to_resim"]) < 0.1


def test_the_mass_margin_rows_bound_the_stiffened_shaft():
    """A node bent past the second-order model's range (margin < 0.5) violates its row; the paper's
    shaft (margin identically 1) has none."""
    from golfswing_ocp.model import second_order_tip_limit
    from golfswing_ocp.ocp.blocks import mx_pieces
    from golfswing_ocp.ocp.transcription import DecisionLayout, transcribe

    problem = ocp.load_problem(problems_dir() / "ocp" / "R_max_head_speed.toml")
    for key, rows in (("paper", 0), ("stiffened", 8)):
        sub = _subject(key)
        p = parameter_vector(sub)
        s = Structure(4, 4, 1, True, False, (True, False), False, variant_of(p, False))
        tr = transcribe(s, mx_pieces(1, s.variant))
        names = tr.constraints.names
        margin_rows = [i for i, n in enumerate(names) if n.startswith("mass-matrix margin")]
        assert len(margin_rows) == rows
        if not rows:
            continue
        lay = DecisionLayout(s)
        w = np.zeros(lay.size)
        w[:2] = 0.2, 0.1
        X = np.zeros((s.n + 1, s.layout.nx))
        X[:, s.layout.beta] = sub.wrist.beta_s
        # node 3 bent along mode 1 to twice the tip deflection where the margin reaches 0.5
        tip = float(club_modes(sub.club).tip[0])
        X[3, s.layout.q[0]] = 2 * second_order_tip_limit(sub) / abs(tip)
        w[lay.i_x : lay.i_u1] = X.ravel()
        P = solver._nlp_parameters(problem.with_subject(sub), p)
        g = np.array(ca.Function("g", [tr.w, tr.P], [tr.constraints.g])(w, P)).ravel()
        at = {names[i]: g[i] for i in margin_rows}
        assert at[f"mass-matrix margin >= {MASS_MARGIN_MIN} (stiffened shaft), node 3"] < MASS_MARGIN_MIN
        assert at[f"mass-matrix margin >= {MASS_MARGIN_MIN} (stiffened shaft), node 2"] == pytest.approx(1.0)


def test_a_paper_warm_start_saved_without_the_layout_still_starts(tmp_path):
    """A result JSON written before the structure recorded the layout (issue 18's) is the paper's."""
    import json

    from golfswing_ocp.ocp.result import load_warm_start

    problem = ocp.load_problem(problems_dir() / "ocp" / "R_max_head_speed.toml").with_grid(24, 3)
    r = ocp.solve(problem)
    _, path = r.save(tmp_path)
    doc = json.loads(path.read_text())
    for key in ("n_modes", "stiffening"):
        del doc["warm_start"]["structure"][key]
    path.write_text(json.dumps(doc))
    warm = load_warm_start(path)
    assert warm.layout() == PAPER_LAYOUT
    assert ocp.solve(problem, warm_start=warm).success


def test_a_grid_too_coarse_for_the_shaft_is_named():
    """16 intervals x 2 RK4 steps cannot hold R's 0.31 s swing at omega_max h <= 2 in the free
    phase's 381 rad/s: the failure's hint says so and how many substeps would."""
    problem = ocp.load_problem(problems_dir() / "ocp" / "R_max_head_speed.toml").with_grid(16, 2)
    with pytest.raises(ocp.OcpError, match=r"RK4 step bound .* raise grid\.substeps \(to about 4\)"):
        ocp.solve(problem)


def test_the_paper_vs_truer_shaft_comparison():
    """``golfswing reproduce``'s table: both optima verified, the paper optimum replayed on the
    stiffened club reaches no more than the stiffened optimum (to the re-simulation tolerance)."""
    from golfswing_ocp.ocp.shaftcompare import compare_shafts, format_comparison

    (c,) = compare_shafts(pairs=(("R", "R_max_head_speed", "R_stiffened_max_head_speed"),), grid=(24, 3))
    row = c.row()
    assert c.paper.success and c.stiffened.success
    assert Layout.of(c.stiffened.meta["p"]) == Layout(2, True)
    assert row["speed_lost"] > -c.stiffened.resim_error - 0.005
    assert row["max_torque_difference_n_m"] > 0
    assert format_comparison([row]).splitlines()[1].startswith("R ")
