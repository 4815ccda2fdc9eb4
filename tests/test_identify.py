"""Swing identification: recovery of known parameters, honest intervals, identifiability, CLI."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from golfswing_ocp.cli import main
from golfswing_ocp.errors import InputError
from golfswing_ocp.fit_statistics import ljung_box, newey_west_covariance
from golfswing_ocp.identify import identify_swing, load_identify_settings
from golfswing_ocp.identify_synthetic import load_synthetic_settings, synthetic_log, synthetic_swing_log
from golfswing_ocp.logs import LogValueError, format_log, parse_log, write_log

ANGLES = ("t", "theta", "beta", "tau1")
DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def cfg():
    return load_synthetic_settings()


@pytest.fixture(scope="module")
def settings():
    return load_identify_settings()


def rel_err(fit, truth):
    return {k: abs(fit.fit_values[k] / v - 1) for k, v in truth.items()}


def test_noise_free_recovery_to_1e6(cfg, settings):
    cols, meta = synthetic_swing_log(cfg.subject, cfg.swing_truth, cfg.sensor, None, noise_free=True)
    fit = identify_swing(synthetic_log(cols, meta), settings)
    start = {"c": cfg.subject.wrist.c, "d1": cfg.subject.club.d[0], "d2": cfg.subject.club.d[1]}
    assert all(abs(start[k] / v - 1) > 0.15 for k, v in cfg.swing_truth.items())  # it had to move
    assert max(rel_err(fit, cfg.swing_truth).values()) < 1e-6, rel_err(fit, cfg.swing_truth)
    assert fit.converged and not fit.unidentifiable
    # the arm's initial angle is free: the swing's start (SPEC 4: theta0 = 120 deg) comes out
    assert fit.x0[0] == pytest.approx(np.radians(120.0), abs=1e-9)


def test_truth_inside_95_percent_intervals(cfg, settings):
    """Default sensor noise and quantisation: a small batch of seeds (3 parameters each)."""
    hits = total = 0
    for seed in range(5):
        cols, meta = synthetic_swing_log(
            cfg.subject, cfg.swing_truth, cfg.sensor, np.random.default_rng(seed), dt=cfg.log_dt
        )
        fit = identify_swing(synthetic_log(cols, meta), settings)
        for k, v in cfg.swing_truth.items():
            hits += good(fit, k, v)
            total += 1
        assert fit.s2 == pytest.approx(1.0, abs=0.25)  # the re-estimated sigmas explain the residuals
        assert fit.sigma["TX"] == pytest.approx(cfg.sensor.force_noise_sigma_n, rel=0.2)
    # 15 intervals at 95 %: 12 or fewer hits has probability 3.6 % if they are honest
    assert hits >= 13, f"{hits}/{total}"


def test_angles_only_log_reports_d2_unidentifiable(cfg, settings):
    cols, meta = synthetic_swing_log(cfg.subject, cfg.swing_truth, cfg.sensor, np.random.default_rng(11))
    keep = {k: cols[k] for k in ANGLES}
    meta = {k: v for k, v in meta.items() if k not in ("b_m", "ms_kg")}
    fit = identify_swing(parse_log(format_log(keep, meta)), settings)
    assert fit.channels == ("theta", "beta")
    assert "d2" in fit.unidentifiable and fit.estimates["d2"] is None
    assert "interval spans" in fit.reasons["d2"]
    assert "47" in fit.suggestion and "ring-down" in fit.suggestion  # the second mode's frequency
    out = json.loads(json.dumps(fit.as_dict(), allow_nan=False))  # what --json prints
    assert out["estimates"]["d2"] is None and out["std_errors"]["d2"] is None
    assert out["unidentifiable"] == ["d2"] and out["ci95"]["d2"][1] / out["ci95"]["d2"][0] > 10
    assert fit.estimates["c"] == pytest.approx(cfg.swing_truth["c"], rel=0.01)


def test_collinear_parameters_are_unidentifiable(cfg, settings):
    """EI and f1 would describe one stiffness; asked for both, the fit refuses (InputError)."""
    with pytest.raises(InputError, match="pick one"):
        settings.with_params(["c", "EI", "f1"])
    with pytest.raises(InputError, match="unknown parameter"):
        settings.with_params(["c", "zeta"])


def test_estimating_stiffness_and_inertia(cfg, settings):
    """An EI scale and the arm inertia J1 (problem-file options) are recovered noise-free too."""
    truth = {"c": cfg.swing_truth["c"], "J1": 0.09, "EI": 4.0}
    cols, meta = synthetic_swing_log(cfg.subject, truth, cfg.sensor, None, noise_free=True)
    fit = identify_swing(synthetic_log(cols, meta), settings.with_params(["c", "J1", "EI"]))
    truth = {k: truth[k] for k in ("c", "J1", "EI")}
    assert max(rel_err(fit, truth).values()) < 1e-6, rel_err(fit, truth)


def test_sensor_body_mass_must_match_the_club(cfg, settings):
    cols, meta = synthetic_swing_log(cfg.subject, cfg.swing_truth, cfg.sensor, None, noise_free=True)
    with pytest.raises(LogValueError, match="sensor body mass"):
        identify_swing(synthetic_log(cols, meta | {"ms_kg": 0.0}), settings)


def test_statistics_helpers_against_known_cases():
    rng = np.random.default_rng(0)
    white = rng.standard_normal(4000)
    assert ljung_box(white).white
    ar = np.zeros(4000)
    for k in range(1, ar.size):
        ar[k] = 0.6 * ar[k - 1] + white[k]
    assert not ljung_box(ar).white
    # Newey-West with lag 0 on white residuals is the classical sigma^2 (J^T J)^-1 (N/(N-p) aside)
    J = rng.standard_normal((4000, 3))
    r = 0.5 * white
    nw = newey_west_covariance(J, r, 0)
    classical = (r @ r / r.size) * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(np.diag(nw), np.diag(classical), rtol=0.1)


def test_cli_json_keys_plot_and_bad_input(cfg, tmp_path, capsys):
    cols, meta = synthetic_swing_log(cfg.subject, cfg.swing_truth, cfg.sensor, np.random.default_rng(3))
    path = tmp_path / "swing.csv"
    write_log(path, cols, meta)
    png = tmp_path / "fit.png"
    assert main(["identify", str(path), "--params", "c,d1", "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("estimates", "std_errors", "ci95", "unidentifiable", "cost", "iterations", "solve_time_s"):
        assert key in out
    assert set(out["estimates"]) == {"c", "d1"} and out["unidentifiable"] == []
    assert png.stat().st_size > 0
    assert main(["identify", str(path), "--params", "c,zeta"]) == 2
    assert "unknown parameter" in capsys.readouterr().err
    assert main(["identify", str(tmp_path / "absent.csv")]) == 2
    broken = tmp_path / "broken.csv"
    broken.write_text(path.read_text().replace("\n0.002,", "\n0.002,nan,", 1))
    assert main(["identify", str(broken)]) == 2
    assert "line" in capsys.readouterr().err
    ring = tmp_path / "ring.csv"
    ring.write_text(
        "# format: golfswing-log/1\n# kind: ringdown\n# subject: x\n# sample_rate_hz: 1\nt,tip_accel\n0,1\n"
    )
    assert main(["identify", str(ring)]) == 2
    unknown = tmp_path / "nobody.csv"
    write_log(unknown, cols, meta | {"subject": "nobody"})
    assert main(["identify", str(unknown)]) == 2
    assert "subject" in capsys.readouterr().err


def test_ar1_noise_model_option(cfg, settings):
    """The prewhitening option (noise_model = "ar1") fits and still covers the truth."""
    cols, meta = synthetic_swing_log(cfg.subject, cfg.swing_truth, cfg.sensor, np.random.default_rng(4))
    fit = identify_swing(synthetic_log(cols, meta), dataclasses.replace(settings, prewhiten=True))
    assert fit.converged
    for k in ("c", "d1"):
        lo, hi = fit.ci95[k]
        assert lo <= cfg.swing_truth[k] <= hi


def test_suggested_excitation_determines_d2(cfg):
    """A 2 N m sine at the second mode's frequency (47.3 Hz) on the trapezoid: d2's predicted
    interval (Cramer-Rao, the sensors' sigmas) shrinks several-fold against the trapezoid alone."""
    from golfswing_ocp.identify_synthetic import excitation_study

    tau = cfg.subject.torque
    res = excitation_study(
        cfg.subject, cfg.swing_truth, cfg.sensor,
        {"trapezoid": tau, "sine": lambda t: tau(t) + 2.0 * np.sin(2 * np.pi * 47.3 * t)},
    )  # fmt: skip
    ratio = {k: f.ci95["d2"][1] / f.ci95["d2"][0] for k, f in res.items()}
    assert ratio["trapezoid"] > 2.0 and ratio["sine"] < 1.3, ratio
    for f in res.values():  # fitted from the truth, noise-free: it stays there
        assert f.fit_values["d2"] == pytest.approx(cfg.swing_truth["d2"], rel=1e-6)


def test_shipped_logs_are_reproduced_within_round_off_and_carry_their_truth(cfg):
    # --check compares each value within 1e-9 of its channel's scale (data/regenerate.py's
    # docstring), not byte for byte: the logs' last digits depend on the machine's SIMD paths.
    res = subprocess.run(
        [sys.executable, str(DATA / "regenerate.py"), "--check"], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stdout + res.stderr
    from golfswing_ocp.logs import read_log

    # exact: the truths are inputs written with repr, which round-trips on any machine
    for name in ("swing_R_noise_free.csv", "swing_R_noisy.csv", "swing_R_angles_only.csv"):
        log = read_log(DATA / name)
        assert {k: float(log.meta[f"true_{k}"]) for k in cfg.swing_truth} == cfg.swing_truth
    ring = read_log(DATA / "ringdown_R_synthetic.csv")
    assert (float(ring.meta["true_d1"]), float(ring.meta["true_d2"])) == cfg.ringdown["d"]


# --------------------------------------------------------------------------------------------
# Issue 11: offsets, quantisation-true intervals, adequacy, compile once
# --------------------------------------------------------------------------------------------
def test_rounding_error_kernel_against_monte_carlo():
    """The kernel q^2 (1/12 - d (1 - d) / 2) is the covariance of rounding errors over a
    uniformly random sub-count phase: checked by drawing the phase (an independent route)."""
    from golfswing_ocp.fit_statistics import quadratic_form_quantised, rounding_error_covariance

    q = 2 * np.pi / 9000
    rng = np.random.default_rng(5)
    x = np.cumsum(rng.uniform(0, 3 * q, 12))  # a moving angle, 0-3 counts per sample
    phi = rng.uniform(0, q, 200_000)[:, None]
    e = q * np.round((x + phi) / q) - (x + phi)  # a rounding counter of unknown zero
    empirical = np.cov(e, rowvar=False)
    # 2e5 draws: the standard error of each entry is about q^2 / 12 / sqrt(1e5), below 1e-2 q^2 / 12
    np.testing.assert_allclose(empirical, rounding_error_covariance(x, x, q), atol=1e-2 * q * q / 12)
    # the O(n log n) contraction equals the dense one
    A = rng.standard_normal((12, 3))
    dense = A.T @ (rounding_error_covariance(x, x, q) + 0.3 * q * q * np.eye(12)) @ A
    np.testing.assert_allclose(quadratic_form_quantised(A, x, q, 0.3 * q * q), dense, rtol=1e-12)
    # the sandwich's transpose of the AR(1) prewhitening is the explicit matrix's transpose
    from golfswing_ocp.identify_engine import _whiten, whiten_transpose

    W = _whiten(np.eye(12), 0.6)
    np.testing.assert_allclose(whiten_transpose(A, 0.6), W.T @ A, atol=1e-14)


def test_angle_quantiser_is_read_and_validated(cfg):
    cols, meta = synthetic_swing_log(cfg.subject, cfg.swing_truth, cfg.sensor, None, noise_free=True)
    assert meta["angle_quantiser"] == "floor"  # the generator states what it did
    assert (
        parse_log(format_log(cols, {k: v for k, v in meta.items() if k != "angle_quantiser"})).angle_quantiser
        == "unknown"
    )
    with pytest.raises(LogValueError, match=r"line \d+, key 'angle_quantiser'.*floor.*round.*unknown"):
        parse_log(format_log(cols, meta | {"angle_quantiser": "ceil"}))
    # a zero offset off the counter's nominal zero: the reader cannot know the offset
    offset = dataclasses.replace(cfg.sensor, angle_quantiser="round", angle_offset_counts=(0.3, -0.6))
    assert synthetic_swing_log(cfg.subject, cfg.swing_truth, offset, None)[1]["angle_quantiser"] == "unknown"


def good(fit, name, truth):
    """A verdict that holds: the truth inside an interval reported identifiable, or d2 flagged
    unidentifiable (a wide interval flagged so is no hit for c and d1, which a log determines)."""
    if name in fit.unidentifiable:
        return name == "d2"
    return fit.ci95[name][0] <= truth <= fit.ci95[name][1]


def foreign_log(cfg, rng, sampling="averaged", state_sampling=True):
    """A log like issue 11's foreign ones: rounding counters with a random zero offset within a
    count, no other angle noise, 0.05 N of white force noise, 22 N m, damping truths drawn."""
    truth = {"c": rng.uniform(0.015, 0.06), "d1": rng.uniform(0.1, 0.5), "d2": rng.uniform(0.2, 0.8)}
    sensor = dataclasses.replace(
        cfg.sensor, angle_quantiser="round", angle_offset_counts=tuple(rng.uniform(-1, 1, 2)),
        force_noise_sigma_n=0.05, load_cell_noise_sigma_n=0.05, force_sampling=sampling,
    )  # fmt: skip
    # simulated at 1e-5 s, ten times finer than the fit: the fit meets a model error (issue 20)
    torque = cfg.subject.torque.scaled(22.0)
    cols, meta = synthetic_swing_log(cfg.subject, truth, sensor, rng, torque=torque, dt=cfg.log_dt)
    if not state_sampling:
        meta.pop("force_sampling")
    return cols, meta, truth


def test_intervals_cover_the_truth_on_foreign_logs(cfg, settings):
    """Issue 11's coverage, a few seeds (the full table: benchmarks/bench_identify_coverage.py).

    With the floor offset taken as known, c's interval held the truth in 3 of 20 such logs. The
    fit now estimates beta's zero offset (theta's is the free theta0: a horizontal plane) and
    its sandwich covariance holds the exact quantisation covariance. 12 intervals at 95 %:
    9 or fewer hits has probability 2.0 % if they are honest (binomial).
    """
    hits = 0
    for seed in range(4):
        cols, meta, truth = foreign_log(cfg, np.random.default_rng(100 + seed))
        fit = identify_swing(synthetic_log(cols, meta), settings)
        assert fit.angle_quantiser == "unknown" and fit.nuisance_offsets == ("beta",)
        assert "sandwich" in fit.covariance_method and not fit.warnings
        # the estimated offset is the generator's, within a count
        assert abs(fit.meta["offsets"]["beta"] / (2 * np.pi / 9000) - meta["true_beta_offset_counts"]) < 0.5
        hits += sum(good(fit, k, v) for k, v in truth.items())
    assert hits >= 10, f"{hits}/12"


def test_unstated_point_sampling_warns_in_text_and_json(cfg, tmp_path, capsys):
    """A point-sampled log without `force_sampling` is read as the default (period means); the
    fit compares both conventions, warns and names the key to add. Its forces' residuals are
    then far above their 0.05 N and not white: each is said too."""
    cols, meta, _ = foreign_log(cfg, np.random.default_rng(7), sampling="point", state_sampling=False)
    path = tmp_path / "point.csv"
    write_log(path, cols, meta)
    assert main(["identify", str(path), "--params", "c,d1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    kinds = {(w["kind"], w["channel"]) for w in out["warnings"]}
    assert ("force_sampling", None) in kinds and ("model_misfit", "Fn") in kinds
    assert ("residuals_not_white", "Fn") in kinds
    fs = next(w for w in out["warnings"] if w["kind"] == "force_sampling")
    assert fs["better"] == "point" and fs["cost_assumed"] > 10 * fs["cost_other"]
    assert "# force_sampling: point" in fs["message"]
    fn = next(w for w in out["warnings"] if w["kind"] == "residuals_not_white" and w["channel"] == "Fn")
    assert fn["autocorr_lag1"] > 0.9 and fn["sigma_ratio"] > 5
    assert main(["identify", str(path), "--params", "c,d1"]) == 0
    text = capsys.readouterr().out
    assert "warning: the log does not state force_sampling" in text and "intervals: sandwich" in text
    # stated, the same log fits without a warning
    write_log(path, cols, meta | {"force_sampling": "point"})
    assert main(["identify", str(path), "--params", "c,d1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == []


def test_log_of_another_robot_is_refused(cfg, tmp_path, capsys):
    """R's log relabelled `subject: H1` (issue 10): theta residuals of 0.4 rad. Refused, exit 2."""
    path = tmp_path / "relabelled.csv"
    write_log(path, *synthetic_swing_log(cfg.subject, cfg.swing_truth, cfg.sensor, np.random.default_rng(1)))
    path.write_text(path.read_text().replace("# subject: R\n", "# subject: H1\n"))
    assert main(["identify", str(path), "--json"]) == 2
    captured = capsys.readouterr()
    assert "does not describe this log" in captured.err and "theta residual" in captured.err
    assert "Traceback" not in captured.err


def test_absurd_log_value_is_a_clear_error(tmp_path, capsys):
    """One cell of 1e300 (issue 10): a line and a column, exit 2, not a ZeroDivisionError."""
    lines = (DATA / "swing_R_noisy.csv").read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("t,")) + 40
    fields = lines[k].split(",")
    fields[5] = "1e300"  # TX
    lines[k] = ",".join(fields)
    path = tmp_path / "huge.csv"
    path.write_text("\n".join(lines) + "\n")
    assert main(["identify", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"line {k + 1}, column 'TX'" in err and "1e+300" in err and "Traceback" not in err


def test_compiled_backend_builds_one_interval_for_any_log_length(monkeypatch):
    """The compiled backend compiles the single interval (and the single advance), never a map
    of a given length: one build per settings serves every log (cbuild caches it on disk)."""
    from golfswing_ocp import identify_engine as engine

    built = []
    monkeypatch.setattr(engine, "on_backend", lambda fn, backend: built.append(fn.name()) or fn)
    engine._on_backend.cache_clear()
    graph = engine.interval_graph(("c", "d1"), 2, None)
    for n in (10, 37):
        engine.mapped(graph.interval, n, "compiled")
        engine._rollout_fn(graph.advance, n, "compiled")
    for cache in (engine._on_backend, engine.mapped, engine._rollout_fn):
        cache.cache_clear()  # nothing built under the stand-in stays behind
    assert built == ["ident_interval", "ident_advance"]


def test_data_check_passes_round_off_and_fails_a_real_change():
    """The comparison of regenerate.py --check: a round-off perturbation of every force value
    (2e-12 relative, about what an AVX2-only machine gives) and a metadata key added on both
    sides pass; a change of one force value by 1e-3 of its noise sigma, a changed metadata
    value, or a key on one side only, fails and names the column or key."""
    import runpy

    from golfswing_ocp.logs import format_log, parse_log, read_log

    differences = runpy.run_path(str(DATA / "regenerate.py"))["differences"]
    log = read_log(DATA / "swing_R_noisy.csv")

    def variant(columns=None, **meta):
        return parse_log(format_log(columns or log.columns, {**log.meta, **meta}))

    assert differences(log, log) == []
    rounded = {k: v * (1 + 2e-12) if k in ("Fn", "TX", "TY") else v for k, v in log.columns.items()}
    assert differences(log, variant(rounded)) == []
    assert differences(variant(operator="lab A"), variant(operator="lab A")) == []
    tx = log.columns["TX"].copy()
    tx[100] += 1e-3 * float(log.meta["force_noise_sigma_N"])
    (why,) = differences(log, variant({**log.columns, "TX": tx}))
    assert why.startswith("column 'TX': differs by 0.0002 at row 101"), why
    (why,) = differences(log, variant(true_c=0.0450001))
    assert why.startswith("metadata 'true_c'"), why
    (why,) = differences(log, variant(operator="lab A"))
    assert "only regenerated ['operator']" in why, why
