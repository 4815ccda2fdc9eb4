"""The numeric guards of issue 10: no confident wrong answers, no tracebacks from values.

The step rule is checked against facts about RK4 that do not come from golfswing_ocp.stepsize
(the stability polynomial evaluated by numpy, its roots, its series, an oscillator integrated by
the model's own ``rk4``); the commands are checked for exit code 2, one message, no traceback,
and no file changed outside their output folder.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import assert_clean_failure, changed, edited_copy, run_cli, snapshot

from golfswing_ocp import ocp, stepsize
from golfswing_ocp.errors import InputError
from golfswing_ocp.logs import LogSizeError, LogTornRowError, format_log, parse_log, read_log
from golfswing_ocp.model import build_model, club_modes, parameter_vector, rk4
from golfswing_ocp.params import ProblemFileError, load_subject, problems_dir
from golfswing_ocp.simulate import NonFiniteStateError, initial_state, linear_rates, simulate
from golfswing_ocp.swing.stepcheck import _state_jacobian

RK4_POLY = np.array([1 / 24, 1 / 6, 1 / 2, 1, 1])  # z^4/24 + z^3/6 + z^2/2 + z + 1, for np.polyval
PROBLEMS = problems_dir()


def _subject_file(tmp_path: Path, name: str, *edits: tuple[str, str]) -> Path:
    """A copy of a shipped subject file (its club by absolute path) with textual edits."""
    club = ('club = "club_robot.toml"', f'club = "{PROBLEMS / "club_robot.toml"}"')
    return edited_copy(PROBLEMS / f"{name}.toml", tmp_path / f"{name}_edited.toml", club, *edits)


# --------------------------------------------------------------------------------------------
# 1. The step rule itself, against RK4's stability polynomial
# --------------------------------------------------------------------------------------------
def test_rk4_stability_bound_is_where_the_polynomial_leaves_the_unit_circle():
    """|R(iy)| = 1 at y = 2 sqrt 2 (numpy's polyval, not stepsize's polynomial), < 1 below, > 1 above."""
    y = 2 * math.sqrt(2)
    assert stepsize.RK4_STABILITY == pytest.approx(y, rel=1e-15)
    assert abs(np.polyval(RK4_POLY, 1j * y)) == pytest.approx(1.0, abs=1e-12)
    assert abs(np.polyval(RK4_POLY, 1j * 0.999 * y)) < 1 < abs(np.polyval(RK4_POLY, 1j * 1.001 * y))
    # the real-axis end: the negative real root of R(z) - 1 = z (1 + z/2 + z^2/6 + z^3/24)
    roots = np.roots([1 / 24, 1 / 6, 1 / 2, 1])
    real = roots[np.abs(roots.imag) < 1e-12].real
    r = -real[0]
    assert stepsize.RK4_REAL_STABILITY == pytest.approx(r, rel=1e-12)
    assert stepsize.unstable_decay(0.999 * r) is None and stepsize.unstable_decay(1.001 * r) is not None
    assert stepsize.unstable(0.999 * y) is None and stepsize.unstable(y) is not None


def test_per_period_errors_follow_the_series_and_set_the_accuracy_threshold():
    """Small omega h: loss ~ 2 pi (omega h)^5 / 144, lag ~ (omega h)^4 / 120 (Taylor series of R(i y))."""
    th = 0.05
    amp, phase = stepsize.period_errors(th)
    assert amp == pytest.approx(2 * math.pi * th**5 / 144, rel=1e-2)
    assert phase == pytest.approx(th**4 / 120, rel=1e-2)
    limit = stepsize.ACCURACY_OMEGA_H
    assert max(stepsize.period_errors(limit)) == pytest.approx(stepsize.PERIOD_TOLERANCE, rel=1e-6)
    assert stepsize.inaccurate(0.99 * limit) is None and stepsize.inaccurate(1.01 * limit) is not None


def test_the_models_rk4_grows_an_oscillator_exactly_beyond_the_bound():
    """The model's own rk4 on x'' = -omega^2 x: bounded just inside 2 sqrt 2, growing just outside."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1, 3)
    omega = ca.SX.sym("w")
    f = ca.Function("osc", [x, u, omega], [ca.vertcat(x[1], -(omega**2) * x[0])])
    h = ca.SX.sym("h")
    step = ca.Function("step", [x, u, omega, h], [rk4(f, x, u, omega, h)])
    for factor, grows in ((0.99, False), (1.01, True)):
        y = np.array([1.0, 0.0])
        for _ in range(2000):
            y = np.array(step(y, np.zeros((1, 3)), 100.0, factor * stepsize.RK4_STABILITY / 100.0)).ravel()
        assert bool(np.hypot(y[0], y[1] / 100.0) > 10) == grows


def test_simulator_frequency_comes_from_the_linearised_model():
    """Wrist on the stopper, the club's top vibration is the clamped shaft's (modes.py, another route)."""
    s = load_subject("H1")
    p = parameter_vector(s)
    x = initial_state(s)
    x[1] = s.wrist.beta_s + 1e-3  # pressed on the stopper
    ev = np.linalg.eigvals(np.array(_state_jacobian(build_model("hard"))(x, p)))
    top = np.abs(ev.imag).max()
    assert top == pytest.approx(club_modes(s.club).omega[-1], rel=0.01)
    omega, rate = linear_rates(s, p, build_model("hard"))
    assert omega > top  # a free wrist lets the club vibrate faster than a clamped one


def test_simulate_refuses_an_unstable_step_and_warns_where_accuracy_is_poor():
    s = load_subject("H1")
    omega, _ = linear_rates(s, parameter_vector(s), build_model("hard"))
    with pytest.raises(stepsize.StepSizeError, match="stability"):
        simulate(s, dt=1.01 * stepsize.RK4_STABILITY / omega)
    with pytest.warns(stepsize.AccuracyWarning):
        r = simulate(s, dt=0.005)
    assert r.warnings and any("vibration" in w for w in r.warnings)
    with warnings.catch_warnings():
        warnings.simplefilter("error", stepsize.AccuracyWarning)
        assert simulate(s).warnings == ()  # the paper's step is fine: no false alarm
    # the stopper contact: stable on both sides of its bound r dt = 2.785 (r ~ 6156 1/s for H1)
    _, rate = linear_rates(s, parameter_vector(s), build_model("hard"))
    assert simulate(s, dt=0.99 * stepsize.RK4_REAL_STABILITY / rate).warnings == ()
    with pytest.warns(stepsize.AccuracyWarning, match="stopper's contact"):
        simulate(s, dt=1.01 * stepsize.RK4_REAL_STABILITY / rate)


def test_simulate_refuses_too_many_steps_before_stepping():
    s = load_subject("H1")
    with pytest.raises(stepsize.StepSizeError, match="max_steps"):
        simulate(s, dt=1e-6, max_steps=1000)  # 600,000 steps asked, 1000 allowed


# --------------------------------------------------------------------------------------------
# 2-3. The simulate command: a bad step or an overflowing input is one line and exit 2
# --------------------------------------------------------------------------------------------
def test_cli_simulate_coarse_step_warns_on_stderr_and_in_json(workdir):
    before = snapshot(workdir)
    proc = run_cli("simulate", "H1", "--dt", "0.005", "--json", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    assert "warning:" in proc.stderr and "Traceback" not in proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["warnings"] and "vibration" in doc["warnings"][0]
    assert changed(before, snapshot(workdir)) == []
    proc = run_cli("simulate", "H1", "--json", cwd=workdir)
    assert json.loads(proc.stdout)["warnings"] == [] and "warning" not in proc.stderr


@pytest.mark.parametrize(
    "args, match",
    [
        (("--dt", "0.5"), "stability"),
        (("--dt", "1e-9"), "RK4 steps, beyond the bound"),
        (("--dt", "0.02", "--t-max", "0.01"), "not shorter than the horizon"),
    ],
)
def test_cli_simulate_bad_step_is_one_line_and_exit_2(workdir, args, match):
    before = snapshot(workdir)
    err = assert_clean_failure(run_cli("simulate", "H1", *args, cwd=workdir), match=match)
    assert len(err.strip().splitlines()) == 1
    assert changed(before, snapshot(workdir)) == []


def test_cli_simulate_overflowing_torque_is_a_clear_error(tmp_path, workdir):
    path = _subject_file(tmp_path, "H1", ("peak_n_m = 25.0", "peak_n_m = 1e300"))
    before = snapshot(tmp_path)
    err = assert_clean_failure(run_cli("simulate", str(path), cwd=workdir), match="non-finite")
    assert "H1" in err and "peak_n_m" in err
    assert changed(before, snapshot(tmp_path)) == []
    with pytest.raises(NonFiniteStateError) as info:
        simulate(load_subject(path))
    assert isinstance(info.value, InputError) and isinstance(info.value, FloatingPointError)


def test_cli_emulate_overflowing_torque_is_a_clear_error(tmp_path, workdir):
    """An overflowing golfer is one line and exit 2 in emulate too (the golfer's own swing, which
    emulate simulates first, overflows; the closed loop raises the same NonFiniteStateError)."""
    path = _subject_file(tmp_path, "H1", ("peak_n_m = 25.0", "peak_n_m = 1e300"))
    before = snapshot(tmp_path)
    err = assert_clean_failure(run_cli("emulate", str(path), "--no-noise", cwd=workdir), match="non-finite")
    assert "H1" in err and "peak_n_m" in err
    assert changed(before, snapshot(tmp_path)) == []


# --------------------------------------------------------------------------------------------
# 4. OCP guards
# --------------------------------------------------------------------------------------------
def _ocp_variant(tmp_path: Path, name: str, *edits: tuple[str, str]) -> Path:
    return edited_copy(PROBLEMS / "ocp" / f"{name}.toml", tmp_path / f"{name}.toml", *edits)


def test_warm_start_with_strings_names_the_file_and_entry(tmp_path, workdir):
    bad = tmp_path / "warm.json"
    bad.write_text(json.dumps({"warm_start": {"structure": {}, "w": [0.1, "abc"], "lam_x": [], "lam_g": []}}))
    with pytest.raises(InputError, match=r"warm_start\.w\[1\] must be a finite number, got 'abc'"):
        ocp.load_warm_start(bad)
    out = tmp_path / "out"
    before = snapshot(tmp_path)
    problem = PROBLEMS / "ocp" / "H1_max_head_speed.toml"
    err = assert_clean_failure(
        run_cli("optimize", str(problem), "--warm-start", str(bad), "--out", str(out), cwd=workdir),
        match="warm_start.w[1]",
    )
    assert str(bad) in err
    assert changed(before, snapshot(tmp_path), allowed="out") == []
    assert snapshot(workdir) == {}


def test_grid_no_user_means_is_refused_with_the_limit_and_the_key(tmp_path, workdir):
    path = _ocp_variant(tmp_path, "H1_max_head_speed", ("intervals = 50", "intervals = 1000000"))
    with pytest.raises(ProblemFileError, match="max_rk4_steps") as info:
        ocp.load_problem(path)
    assert "grid.intervals" in str(info.value) and f"{ocp.MAX_RK4_STEPS:,}" in str(info.value)
    before = snapshot(tmp_path)
    assert_clean_failure(run_cli("optimize", str(path), "--out", str(tmp_path / "out"), cwd=workdir))
    assert changed(before, snapshot(tmp_path), allowed="out") == []
    # a variant made in code is held to the same bound
    problem = ocp.load_problem(PROBLEMS / "ocp" / "H1_max_head_speed.toml").with_grid(intervals=10**6)
    with pytest.raises(InputError, match="max_rk4_steps"):
        ocp.solve(problem)


def test_unreachable_head_speed_fails_against_the_fastest_swing_first(tmp_path):
    """The error comes from the maximum-speed optimum, before any solve at the requirement."""
    path = _ocp_variant(
        tmp_path, "H1_min_effort",
        ('required_head_speed_m_s = "paper_swing"', "required_head_speed_m_s = 60.0"),
        ("intervals = 50", "intervals = 30"),
    )  # fmt: skip
    with pytest.raises(ocp.OcpError, match="required head speed 60 m/s is unreachable") as info:
        ocp.solve(ocp.load_problem(path))
    best = info.value.result
    assert best.objective_kind == "max_head_speed" and best.success
    assert best.trapezoid_head_speed < best.head_speed < 60.0
    assert f"{best.head_speed:.4g} m/s" in str(info.value)


def test_cli_optimize_reports_the_step_rules_warnings(tmp_path, workdir):
    """A verification step that under-resolves the stopper contact: the answer comes with a warning."""
    path = _ocp_variant(
        tmp_path, "H1_max_head_speed",
        ("intervals = 50", "intervals = 30"), ("substeps = 2", "substeps = 3"),
        ("dt_s = 1.0e-4", "dt_s = 1.0e-3"),
    )  # fmt: skip
    proc = run_cli("optimize", str(path), "--out", str(tmp_path / "out"), "--json", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    notes = json.loads(proc.stdout)["warnings"]
    assert len(notes) == 1 and "stopper's contact" in notes[0]  # the guess and the re-simulation: once
    assert proc.stderr.count("warning:") == 1 and "Traceback" not in proc.stderr
    assert snapshot(workdir) == {}


# --------------------------------------------------------------------------------------------
# 5. Logs: one row rule for every kind, a BOM, a size bound
# --------------------------------------------------------------------------------------------
def _log_text(kind: str) -> str:
    t = np.arange(5) * 1e-3
    if kind == "ringdown":
        cols, meta = {"t": t, "tip_accel": np.cos(t)}, {"kind": "ringdown"}
    else:
        cols = {"t": t, "theta": 2.0 + t, "beta": np.full(5, 1.5), "tau1": np.full(5, 0.5)}
        meta = {}
    return format_log(cols, meta | {"subject": "R", "sample_rate_hz": 1000.0})


@pytest.mark.parametrize("kind", ["ringdown", "swing"])
def test_torn_last_row_is_refused_by_the_same_rule_for_every_kind(tmp_path, kind):
    text = _log_text(kind)
    lines = text.splitlines()
    torn = "\n".join(lines[:-1]) + "\n" + lines[-1][:9]  # the writer stopped mid-number
    path = tmp_path / "torn.csv"
    path.write_text(torn)
    with pytest.raises(LogTornRowError) as info:
        read_log(path)
    e = info.value
    assert e.path == path and e.line == len(lines) and e.column is not None
    assert parse_log(text).n == 5  # the same rows, each ended, are fine


def test_cli_ringdown_torn_log_is_one_line_and_exit_2(tmp_path, workdir):
    lines = _log_text("ringdown").splitlines()
    path = tmp_path / "torn.csv"
    path.write_text("\n".join(lines[:-1]) + "\n2.0,1.8")  # the torn line, 2 fields like the header
    before = snapshot(tmp_path)
    err = assert_clean_failure(run_cli("ringdown", str(path), cwd=workdir), match="no end of line")
    assert f"line {len(lines)}" in err and "column 'tip_accel'" in err
    assert changed(before, snapshot(tmp_path)) == [] and snapshot(workdir) == {}


def test_utf8_bom_is_accepted(tmp_path):
    text = _log_text("swing")
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode("utf-8"))
    log = read_log(path)
    assert log.meta["format"] == "golfswing-log/1"
    np.testing.assert_array_equal(log["theta"], parse_log(text)["theta"])


def test_oversized_log_is_refused_before_reading(tmp_path, workdir):
    path = tmp_path / "huge.csv"
    with path.open("wb") as fh:  # sparse: 50 MB on paper, nothing to read but zeros
        fh.truncate(50_000_000)
    with pytest.raises(LogSizeError, match="max_bytes"):
        read_log(path)  # reading it would have said "not a golfswing log" (or not UTF-8)
    before = snapshot(workdir)
    assert_clean_failure(run_cli("ringdown", str(path), cwd=workdir), match="50,000,000 bytes")
    assert changed(before, snapshot(workdir)) == []
