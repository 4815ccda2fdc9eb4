"""Population x club sweeps: batch = simulate, nothing lost on interruption, strict sweep files."""

import json
import logging
import math
import os
import signal
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq
from varied_swings import h1_variants

from golfswing_ocp import sweep as sw
from golfswing_ocp.cli import main
from golfswing_ocp.model import layout_for, parameter_vector
from golfswing_ocp.params import ProblemFileError, load_subject
from golfswing_ocp.simulate import newton_lanes, simulate

REPO = Path(__file__).resolve().parents[1]

SMALL = """
name = "small"
description = "test sweep"
subject = "H1"
arm_inertia_rule = "uniform_rod"

[job]
kind = "simulate"
t_max_s = 0.45

[outputs]
collect = ["head_speed_m_s", "impact_time_s", "release_time_s", "peak_stopper_torque_n_m",
           "ball_speed_m_s", "tip_deflection_impact_m", "tip_slope_impact_deg"]

[axes.arm_mass_kg]
values = [3.0, 7.0]

[axes.torque_scale]
values = [0.2, 1.0]          # 0.2 x 25 N m cannot reach the ball within 0.45 s

[axes.shaft_ei_n_m2]
linspace = [3.0, 9.0, 3]

[execution]
block_cases = {block}
backend = "{backend}"
"""


def write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture()
def small(tmp_path):
    return sw.load_sweep(write(tmp_path, SMALL.format(block=4, backend="compiled")))


@pytest.fixture(scope="module")
def reference_rows(tmp_path_factory):
    """The small sweep run once, uninterrupted, locally."""
    d = tmp_path_factory.mktemp("ref")
    sweep = sw.load_sweep(write(d, SMALL.format(block=4, backend="compiled")))
    report = sw.run_sweep(sweep, d / "out")
    assert report.complete and report.ran == 12
    return sw.ResultStore(d / "out", sweep).rows()


# --------------------------------------------------------------------------------------------
# The batch is simulate(), lane by lane
# --------------------------------------------------------------------------------------------
def test_newton_lanes_finds_scipys_roots_on_every_lane_and_alone():
    """Newton/secant in a bracket against scipy's brentq; with an approximate slope (as the
    in-step root finds give), and one lane alone (the floats path) as in the batch, bit for bit."""
    rng = np.random.default_rng(1)
    c, r0 = rng.normal(size=(200, 3)), rng.uniform(0.05, 0.95, 200)

    def g(x, c=c, r0=r0):
        return (x - r0) * (1 + c[:, 0] * x + c[:, 1] * x**2) + c[:, 2] * np.sin(7 * x) * (x - r0) ** 2

    def g_slope(x, c=c, r0=r0):  # 10 % off, as the rate along the dynamics is off a partial step's
        h = 1e-7
        return g(x, c, r0), 1.1 * (g(x + h, c, r0) - g(x - h, c, r0)) / (2 * h)

    lo, hi = g(np.zeros(200)), g(np.ones(200))
    ok = np.sign(lo) != np.sign(hi)
    c, r0, n, rising = c[ok], r0[ok], int(ok.sum()), hi[ok] > 0
    neg, pos = np.where(rising, 0.0, 1.0), np.where(rising, 1.0, 0.0)
    lanes = newton_lanes(lambda x: g_slope(x, c, r0), neg, pos, np.full(n, 0.5), xtol=1e-14, rtol=1e-15)
    ref = [
        brentq(lambda x, i=i: float(g(np.array([x]), c[i : i + 1], r0[i : i + 1])[0]), 0.0, 1.0,
               xtol=1e-14, rtol=1e-15)
        for i in range(n)
    ]  # fmt: skip
    assert n > 100
    # Each root is within scipy's contract, xtol + rtol |x| of the true root, so the two are
    # within twice that of each other (2e-14 here, ~100 ulp at 0.5).
    np.testing.assert_allclose(lanes, np.array(ref), rtol=2 * 1e-15, atol=2 * 1e-14)
    for i in (0, 7, n - 1):
        alone = newton_lanes(lambda x, i=i: g_slope(x, c[i : i + 1], r0[i : i + 1]), neg[i : i + 1],
                             pos[i : i + 1], np.full(1, 0.5), xtol=1e-14, rtol=1e-15)  # fmt: skip
        assert alone[0] == lanes[i]


def test_vm_batch_is_bit_identical_to_simulate():
    """simulate() is the batch engine's batch of one: both sides run the same code in this process,
    on this machine, so bit identity is the claim (no cross-machine comparison is made here)."""
    subjects = h1_variants()
    out = sw.simulate_batch(subjects, t_max=0.5, backend="vm", threads=1)
    for s, got in zip(subjects, out, strict=True):
        try:
            ref = simulate(s, t_max=0.5).summary()
        except Exception as exc:  # the batch returns what simulate raises
            assert type(got) is type(exc) and str(got) == str(exc)
            continue
        for key, value in got.items():
            expected = ref["omega_rad_s"][int(key[5]) - 1] if key.startswith("omega") else ref[key]
            assert value == expected, (s.name, key)
    assert "never reached the ball" in str(out[-1])


def test_compiled_batch_agrees_with_simulate(small):
    cases = small.cases()[::3]
    subjects = [sw.case_subject(small, c) for c in cases]
    out = sw.simulate_batch(subjects, t_max=0.45, backend="compiled", threads=2)
    for s, got in zip(subjects, out, strict=True):
        if isinstance(got, Exception):
            with pytest.raises(type(got)):
                simulate(s, t_max=0.45)
            continue
        ref = simulate(s, t_max=0.45, backend="compiled").summary()
        for key in ("head_speed_m_s", "impact_time_s", "release_time_s", "peak_stopper_torque_n_m"):
            assert got[key] == pytest.approx(ref[key], rel=1e-12), (s.name, key)


def test_case_subjects_and_their_parameters(small):
    case = small.cases()[-1]  # 7 kg, scale 1.0, EI 9
    s = sw.case_subject(small, case)
    assert s.arm.J1 == pytest.approx(7.0 * 0.3**2 / 3)  # uniform rod, a1 = 0.3 m
    assert s.club.EI == 9.0 and s.torque.peak == 25.0
    # EI enters K linearly: one mode solve per head mass gives parameter_vector's numbers exactly
    # (both sides are parameter_vector's code on the same machine in one process)
    assert np.array_equal(sw.case_parameters(s, small.base.club.EI), parameter_vector(s))


def test_every_axis_reaches_the_subject(tmp_path):
    path = write(
        tmp_path,
        """
name = "all"
description = "one value per axis"
subject = "H1"
[profiles.fast]
peak_n_m = 30.0
rise_end_s = 0.1
hold_end_s = 0.15
fall_end_s = 0.25
[job]
kind = "simulate"
[outputs]
collect = ["head_speed_m_s"]
[axes.arm_mass_kg]
values = [6.0]
[axes.arm_inertia_kg_m2]
values = [0.2]
[axes.torque_profile]
values = ["fast", "H3"]
[axes.torque_scale]
values = [0.5]
[axes.wrist_damping_n_m_s_rad]
values = [0.0]
[axes.shaft_ei_n_m2]
values = [6.0]
[axes.head_mass_kg]
values = [0.07]
""",
    )
    sweep = sw.load_sweep(path)
    fast, h3 = (sw.case_subject(sweep, c) for c in sweep.cases())
    assert (fast.arm.m1, fast.arm.J1, fast.wrist.c, fast.club.EI, fast.club.mR) == (6.0, 0.2, 0.0, 6.0, 0.07)
    assert (fast.torque.peak, fast.torque.fall_end) == (15.0, 0.25)
    assert h3.torque == load_subject("H3").torque.scaled(0.5 * 17.0)
    # exact: both sides are parameter_vector's code on the same machine in one process; the modes'
    # integrals never read EI, which enters p as itself
    assert np.array_equal(sw.case_parameters(fast, sweep.base.club.EI), parameter_vector(fast))


def test_a_base_club_file_replaces_the_subjects_club(tmp_path):
    robot = (REPO / "problems" / "club_robot.toml").read_text(encoding="utf-8")
    assert "mass_kg = 0.06 " in robot
    write(tmp_path, robot.replace("mass_kg = 0.06 ", "mass_kg = 0.09 "), "heavy_head.toml")
    text = SMALL.format(block=4, backend="compiled").replace(
        'subject = "H1"', 'subject = "H1"\nclub = "heavy_head.toml"')  # fmt: skip
    sweep = sw.load_sweep(write(tmp_path, text))
    s = sw.case_subject(sweep, sweep.cases()[0])
    assert sweep.base.club.mR == s.club.mR == 0.09 and s.club.EI == 3.0
    # exact: both sides are parameter_vector's code on the same machine in one process; the modes'
    # integrals never read EI, which enters p as itself
    assert np.array_equal(sw.case_parameters(s, sweep.base.club.EI), parameter_vector(s))


# --------------------------------------------------------------------------------------------
# Rows, failures, resume
# --------------------------------------------------------------------------------------------
def test_every_case_has_a_row_and_failures_carry_their_error(reference_rows, small):
    assert [r["case_id"] for r in reference_rows] == list(range(12))
    failed = [r for r in reference_rows if r["status"] == "failed"]
    assert {r["torque_scale"] for r in failed} == {0.2} and len(failed) == 6
    assert all(r["error"].startswith("NoImpactError:") and "never reached" in r["error"] for r in failed)
    assert all(r["head_speed_m_s"] is None for r in failed)
    ok = [r for r in reference_rows if r["status"] == "ok"]
    r = ok[0]
    s = sw.case_subject(small, small.cases()[r["case_id"]])
    ref = simulate(s, t_max=0.45).summary()
    for key in ("head_speed_m_s", "ball_speed_m_s", "tip_deflection_impact_m", "tip_slope_impact_deg"):
        assert r[key] == pytest.approx(ref[key], rel=1e-12), key  # the summary is defined once


def test_cases_beyond_the_shaft_models_validity_fail_with_their_numbers(tmp_path):
    text = (
        SMALL.format(block=4, backend="compiled")
        .replace('"tip_slope_impact_deg"]', '"peak_tip_deflection_m"]\nmax_tip_deflection_m = 0.1')
        .replace("[0.2, 1.0]", "[1.0]")
    )
    sweep = sw.load_sweep(write(tmp_path, text))
    sw.run_sweep(sweep, tmp_path / "out")
    for r in sw.ResultStore(tmp_path / "out", sweep).rows():
        s = sw.case_subject(sweep, sweep.cases()[r["case_id"]])
        y = simulate(s, t_max=0.45, backend="compiled").peak_tip_deflection
        assert r["peak_tip_deflection_m"] == pytest.approx(y, rel=1e-12)
        assert (r["status"] == "failed") == (y > 0.1)
        assert (r["error"].startswith("ModelValidityError")) == (y > 0.1)
    assert {r["status"] for r in sw.ResultStore(tmp_path / "out", sweep).rows()} == {"ok", "failed"}


def test_a_task_raising_loses_only_its_cases_and_resume_redoes_them(
    tmp_path, small, reference_rows, monkeypatch
):
    real = sw.run_task

    def flaky(sweep, ids, threads=1):
        if 4 in ids:
            raise MemoryError("worker died")
        return real(sweep, ids, threads)

    monkeypatch.setattr(sw.executors, "run_task", flaky)
    first = sw.run_sweep(small, tmp_path / "out")
    assert not first.complete and first.missing == 4 and "MemoryError" in first.lost[0]
    monkeypatch.setattr(sw.executors, "run_task", real)
    second = sw.run_sweep(small, tmp_path / "out")
    assert second.complete and second.ran == 4  # only the lost task's cases
    # bit for bit: the same code on the same machine in one process (no other library's internals)
    assert sw.ResultStore(tmp_path / "out", small).rows() == reference_rows


def test_killed_sweep_resumes_with_the_same_command(tmp_path):
    """A real SIGKILL at a known point: the sweep's test hook kills the process right after the
    third task's rows are written (no polling, no timing: the same rows on any machine)."""
    path = write(tmp_path, SMALL.format(block=1, backend="compiled"))  # 12 tasks of one case
    clean = sw.run_sweep(sw.load_sweep(path), tmp_path / "clean")
    assert clean.complete
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "golfswing_ocp.cli", "sweep", str(path), "--out", str(out), "--no-plots"]
    env = os.environ | {sw.KILL_AFTER_ENV: "3"}
    proc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    sweep = sw.load_sweep(path)
    before = len(sw.ResultStore(out, sweep).rows())
    assert before == 3
    results = out / "results.csv"
    with results.open("a") as fh:  # a torn write: half a row without its newline
        fh.write("11,7.0,1.0,9.0,o")
    report = sw.run_sweep(sweep, out)  # the dead process's lock went with it
    assert report.complete and report.ran == 12 - before
    assert any("torn last line" in w for w in report.warnings)
    # bit for bit: the same code (run_task) on the same machine; the other processes run the same
    # interpreter and libraries, and each row is a deterministic function of its case
    assert sw.ResultStore(out, sweep).rows() == sw.ResultStore(tmp_path / "clean", sweep).rows()


def test_results_of_another_sweep_are_refused(tmp_path, small):
    sw.run_sweep(small, tmp_path / "out")
    other = sw.load_sweep(write(tmp_path, SMALL.format(block=4, backend="compiled").replace(
        "[3.0, 7.0]", "[3.0, 6.0]"), "other.toml"))  # fmt: skip
    with pytest.raises(sw.InputError, match="another sweep"):
        sw.run_sweep(other, tmp_path / "out")


# --------------------------------------------------------------------------------------------
# Dask: the same rows from a LocalCluster
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cluster():
    """One LocalCluster of two single-threaded worker processes for every Dask test (startup is slow)."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=logging.ERROR) as c:  # fmt: skip
        yield c


def test_dask_local_cluster_gives_the_same_rows(tmp_path, small, reference_rows, cluster):
    report = sw.run_sweep(small, tmp_path / "out", scheduler=cluster.scheduler_address)
    assert report.complete and report.ran == 12
    # bit for bit: the same code (run_task) on the same machine; the other processes run the same
    # interpreter and libraries, and each row is a deterministic function of its case
    assert sw.ResultStore(tmp_path / "out", small).rows() == reference_rows


def test_dask_worker_raising_then_resume_with_the_same_command(
    tmp_path, small, reference_rows, monkeypatch, cluster, capsys
):
    real = sw.run_task

    def flaky(sweep, ids, threads=1):  # shipped to the workers by value
        if 0 in ids:
            raise RuntimeError("worker lost")
        return real(sweep, ids, threads)

    monkeypatch.setattr(sw.executors, "run_task", flaky)
    first = sw.run_sweep(small, tmp_path / "out", scheduler=cluster.scheduler_address)
    monkeypatch.setattr(sw.executors, "run_task", real)
    assert first.missing == 4 and "worker lost" in first.lost[0]
    cmd = ["sweep", str(small.source), "--out", str(tmp_path / "out"), "--json", "--no-plots"]
    assert main([*cmd, "--scheduler", cluster.scheduler_address]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["cases"], doc["done"], doc["ran"]) == (12, 12, 4)  # only the lost task's cases
    # bit for bit: the same code (run_task) on the same machine; the other processes run the same
    # interpreter and libraries, and each row is a deterministic function of its case
    assert sw.ResultStore(tmp_path / "out", small).rows() == reference_rows


def test_ocp_cases_run_in_a_process_pool_and_infeasible_ones_are_rows(tmp_path):
    path = write(
        tmp_path,
        f"""
name = "ocp"
description = "two shafts, R's arm and one too heavy to reach the ball"
subject = "R"
[job]
kind = "ocp"
problem = "{REPO / "problems" / "ocp" / "R_max_head_speed.toml"}"
[outputs]
collect = ["head_speed_m_s", "resim_head_speed_m_s", "trapezoid_head_speed_m_s"]
[axes.arm_inertia_kg_m2]
values = [0.082, 5.0]        # R's J1 (Table 1); 60 x that: the guess swing cannot reach the ball
[axes.shaft_ei_n_m2]
values = [4.725, 7.0]
""",
    )
    sweep = sw.load_sweep(path)
    report = sw.run_sweep(sweep, tmp_path / "out", workers=2)
    rows = sw.ResultStore(tmp_path / "out", sweep).rows()
    assert report.complete and [r["status"] for r in rows] == ["ok", "ok", "failed", "failed"]
    # the robot club's row: its trapezoid is the SPEC 4 check swing, and the optimum beats it
    assert rows[0]["trapezoid_head_speed_m_s"] == pytest.approx(22.516, abs=1e-3)
    for r in rows[:2]:
        assert r["head_speed_m_s"] > r["trapezoid_head_speed_m_s"]
        assert r["resim_head_speed_m_s"] == pytest.approx(r["head_speed_m_s"], rel=5e-3)
    for r in rows[2:]:
        assert r["error"].startswith("OcpError:") and "never reached the ball" in r["error"]
        assert r["head_speed_m_s"] is None


# --------------------------------------------------------------------------------------------
# Bad sweep files
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("old", "new", "key", "message"),
    [
        ("[axes.torque_scale]", "[axes.torque_scal]", "axes.torque_scal", "unknown axis 'torque_scal'"),
        ("values = [3.0, 7.0]", "values = []", "axes.arm_mass_kg.values", "is empty"),
        ("linspace = [3.0, 9.0, 3]", "linspace = [3.0, 9.0, 0]", "axes.shaft_ei_n_m2.linspace", "is empty"),
        ("values = [3.0, 7.0]", "values = [3.0, -7.0]", "axes.arm_mass_kg.values", "must be positive"),
        ("linspace = [3.0, 9.0, 3]", "linspace = [0.0, 9.0, 3]", "axes.shaft_ei_n_m2.linspace", "positive"),
        ('"release_time_s"', '"release_s"', "outputs.collect", "unknown output 'release_s'"),
        ('arm_inertia_rule = "uniform_rod"\n', "", "arm_inertia_rule", "missing key"),
        ("t_max_s = 0.45", "t_max_s = 0.45\nspeed = 3", "job.speed", "unknown key"),
        ('subject = "H1"', 'subject = "H1"\nclub = "no_club.toml"', "club", "does not exist"),
    ],
)
def test_bad_sweep_files_name_file_line_and_key(tmp_path, old, new, key, message):
    text = SMALL.format(block=4, backend="compiled")
    assert old in text
    path = write(tmp_path, text.replace(old, new))
    with pytest.raises(ProblemFileError, match=message) as err:
        sw.load_sweep(path)
    assert err.value.key == key and str(path) in str(err.value)
    if key != "arm_inertia_rule":
        line = err.value.line
        assert line is not None and key.split(".")[-1] in path.read_text().splitlines()[line - 1]


def test_random_axes_are_seeded(tmp_path):
    random_axis = '[axes.torque_scale]\nrandom = "uniform"\nlow = 0.9\nhigh = 1.1'
    text = (
        SMALL.format(block=4, backend="compiled").replace(
            "[axes.torque_scale]\nvalues = [0.2, 1.0]", random_axis
        )
        + "\n[sampling]\nseed = 5\nsamples = 3\n"
    )
    a = sw.load_sweep(write(tmp_path, text)).cases()
    b = sw.load_sweep(write(tmp_path, text, "b.toml")).cases()
    assert a == b and len(a) == 2 * 3 * 3
    scales = {c.get("torque_scale") for c in a}
    assert len(scales) == 3 and all(0.9 <= s <= 1.1 for s in scales)  # one population, every grid point
    sweep = sw.load_sweep(write(tmp_path, text))
    assert sweep.n_cases == len(a) and [sweep.case(i) for i in range(len(a))] == a  # tasks' route
    with pytest.raises(ProblemFileError, match="sampling"):
        sw.load_sweep(write(tmp_path, text.replace("[sampling]\nseed = 5\nsamples = 3\n", ""), "c.toml"))


# --------------------------------------------------------------------------------------------
# Summary and pictures, on rows whose answer is known
# --------------------------------------------------------------------------------------------
def synthetic_rows(sweep):
    """Head speed = 20 - (log EI - log EI*(m))^2 with EI*(m) = 2 m: the best EI is known."""
    rows = []
    for c in sweep.cases():
        m, ei = c.get("arm_mass_kg"), c.get("shaft_ei_n_m2")
        v = 20.0 - (math.log(ei) - math.log(2.0 * m)) ** 2
        rows.append({"case_id": c.case_id, **dict(c.params), "status": "ok", "head_speed_m_s": v})
    return rows


def test_summary_and_optimal_ei_on_a_known_surface(tmp_path):
    text = SMALL.format(block=4, backend="compiled").replace("[0.2, 1.0]", "[1.0]").replace(
        "linspace = [3.0, 9.0, 3]", "values = [2.0, 4.0, 8.0, 16.0, 32.0]")  # fmt: skip
    sweep = sw.load_sweep(write(tmp_path, text))
    rows = synthetic_rows(sweep)
    rows[0] |= {"status": "failed", "head_speed_m_s": None}
    summary = sw.summarize(sweep, rows)
    assert summary["failed"] == 1
    speeds = [r["head_speed_m_s"] for r in rows[1:]]
    assert summary["head_speed_m_s"]["median"] == pytest.approx(np.median(speeds))
    best = {c["golfer"]["arm_mass_kg"]: c["best_club"]["shaft_ei_n_m2"] for c in summary["classes"]}
    assert best == {3.0: 8.0, 7.0: 16.0}  # nearest grid EI to 6 and 14 in log EI
    assert [c["clubs_never_ok"] for c in summary["classes"]] == [1, 0]  # the failed row's club
    opt = {o["arm_mass_kg"]: o["ei_refined_n_m2"] for o in sw.optimal_ei(sweep, rows)}
    assert opt[3.0] == pytest.approx(6.0) and opt[7.0] == pytest.approx(14.0)  # the parabola is exact
    from golfswing_ocp.plots.sweep import heatmap_figure, optimal_ei_figure, plottable

    assert plottable(sweep)
    for make in (heatmap_figure, optimal_ei_figure):
        make(sweep, rows).savefig(tmp_path / f"{make.__name__}.png")
    assert "best club per golfer class" in sw.summary_table(summary)


# --------------------------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------------------------
def test_cli_json_report(tmp_path, capsys):
    path = write(tmp_path, SMALL.format(block=6, backend="compiled"))
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"cases", "done", "failed", "swings_per_s", "out"} <= set(doc)
    assert (doc["cases"], doc["done"], doc["failed"]) == (12, 12, 6) and doc["swings_per_s"] > 0
    assert (tmp_path / "out" / "heatmap.png").is_file() and (tmp_path / "out" / "optimal_ei.png").is_file()


def test_cli_bad_sweep_file_exits_2(tmp_path, capsys):
    path = write(tmp_path, SMALL.format(block=4, backend="compiled").replace("[3.0, 7.0]", "[]"))
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "is empty" in capsys.readouterr().err


def test_shipped_sweep_files_load():
    for name in ("demo", "population"):
        sweep = sw.load_sweep(REPO / "problems" / "sweeps" / f"{name}.toml")
        assert len(sweep.cases()) > 0


# --------------------------------------------------------------------------------------------
# Issue 22: nothing changes but the speed (block-wise parameters, one range check per club)
# --------------------------------------------------------------------------------------------
def _varied(name: str) -> list:
    """Subjects of one club layout differing in arm, wrist, head, EI and torque."""
    base = load_subject(name)
    out = []
    for i, (m1, c, mR, ei) in enumerate([(3.0, 0.0, 0.05, 3.0), (7.0, 0.2, 0.06, 9.5), (5.5, 0.1, 0.05, 4.0),
                                         (8.0, 0.0, 0.08, 3.0)]):  # fmt: skip
        s = base.with_arm_mass(m1)
        out.append(replace(s, name=f"v{i}", wrist=replace(s.wrist, c=c), torque=base.torque.scaled(20.0 + i),
                           club=replace(s.club, mR=mR, EI=ei)))  # fmt: skip
    return out


@pytest.mark.parametrize("name", ["H1", "H1_tapered", "R_stiffened_3modes", "R_aero"])  # R_aero: drag entries
def test_parameter_block_is_parameter_vector_per_subject(name):
    from golfswing_ocp.model import parameter_block

    subjects = _varied(name)
    P = parameter_block(subjects)
    # exact: the block evaluates parameter_vector's own expressions, elementwise, in this process
    for i, s in enumerate(subjects):
        assert np.array_equal(P[:, i], parameter_vector(s)), (name, s.name)
    # one modal solve per head at the sweep's EI: parameter_vector's numbers with each club's EI.
    # Uniform shafts: exact (their shapes and integrals never read EI). A tapered shaft's scaled
    # profile has the same shapes in exact arithmetic; its FE eigen-solve at another EI agrees to
    # its own round-off (measured ~2e-8 relative; the modal off-diagonals, zero in exact
    # arithmetic, against the diagonal's scale)
    shared = parameter_block(subjects, shared_ei=subjects[0].club.EI)
    names = list(layout_for(subjects[0].club).param_names)
    for i, s in enumerate(subjects):
        p = parameter_vector(s)
        if s.club.profile is None:
            assert np.array_equal(shared[:, i], p), (name, s.name)
            continue
        scale = np.abs(p).copy()
        for j, n in enumerate(names):
            if n[:-2] in ("k", "Bq", "M") and n[-2:].isdigit() and n[-2] != n[-1]:  # off-diagonal ij
                ii, jj = (names.index(n[:-2] + 2 * c) for c in n[-2:])
                scale[j] = math.sqrt(abs(p[ii] * p[jj]))
        assert np.all(np.abs(shared[:, i] - p) <= 1e-7 * scale), (name, s.name)


def test_a_parameter_block_of_two_layouts_names_both():
    from golfswing_ocp.model import parameter_block

    with pytest.raises(sw.InputError, match="one layout") as err:
        parameter_block([load_subject("H1"), load_subject("R_stiffened_3modes")])
    assert str(err.value).count("modes") >= 2


def test_the_blockwise_range_check_is_the_scalar_one_per_lane():
    from golfswing_ocp.model import second_order_tip_limit, within_tip_limit, within_tip_limits

    subjects = _varied("H1")
    limits = [second_order_tip_limit(s) for s in subjects]
    lanes, peaks = [], []
    for s, limit in zip(subjects, limits, strict=True):  # either side of the limit, and beyond the shaft
        for d in (0.0, 0.5 * limit, -0.999 * limit, 1.001 * limit, 3.0 * s.club.a3, math.nan):
            lanes.append(s)
            peaks.append(d)
    got = within_tip_limits(lanes, peaks)
    assert got.dtype == bool and got.shape == (len(lanes),)
    assert got.tolist() == [within_tip_limit(s, d) for s, d in zip(lanes, peaks, strict=True)]
    assert got.any() and not got.all()  # both verdicts occur: the comparison can fail


def test_the_vectorised_root_scan_is_the_scalar_determinant():
    from golfswing_ocp.modes import _determinant, frequency_determinant, wavenumbers

    z = np.linspace(1e-3, 16.0, 2001)
    for mu, eta in ((0.0, 0.0), (0.3, 0.0), (1.7, 0.02)):
        scalar = np.array([frequency_determinant(v, mu, eta) for v in z])
        assert np.allclose(_determinant(z, mu, eta), scalar, rtol=1e-12, atol=1e-300)
    # the classic cantilever (mu = eta = 0): 1 + cos z cosh z = 0, found by an independent bracket
    first = brentq(lambda v: 1.0 + math.cos(v) * math.cosh(v), 1.0, 3.0, xtol=1e-15)
    assert wavenumbers(0.0, 0.0, 1)[0] == pytest.approx(first, rel=1e-12)


def test_block_rows_are_simulate_per_case(small):
    """A task's rows (subjects shared per block, parameters block-wise, one range check per club)
    against simulate() case by case (parameter_vector and the scalar range check), to 1e-12."""
    rows = sw.run_task(small, list(range(small.n_cases)), threads=2)
    assert {r["status"] for r in rows} == {"ok", "failed"}
    assert any(r["warnings"] for r in rows)  # the range warning is compared too
    for r in rows:
        s = sw.case_subject(small, small.case(r["case_id"]))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the row carries them as text; compared below
                ref = simulate(s, t_max=0.45, backend="compiled").summary()
        except Exception as exc:
            assert r["status"] == "failed" and r["error"].startswith(type(exc).__name__), r
            continue
        for key in small.outputs:
            assert r[key] == pytest.approx(ref[key], rel=1e-12, abs=1e-15), (r["case_id"], key)
        assert r["warnings"] == " | ".join(" ".join(w.split()) for w in ref["warnings"]), r["case_id"]


def test_the_pipelined_batch_gives_the_rows_of_one_part_in_order():
    """256 lanes on 2 threads run as pipeline parts (step checks and rows in this thread, kernels on
    the others); one thread runs them as one part. Same rows, same order, same errors."""
    from golfswing_ocp.sweep.batch import _parts

    H1 = load_subject("H1")
    rng = np.random.default_rng(22)
    n = 256
    draws = zip(rng.uniform(3, 8, n), rng.uniform(2, 10, n), rng.choice([0.2, 1.0, 1.1], n), strict=True)
    subjects = [replace(H1.with_arm_mass(float(m)), name=f"g{i}", club=replace(H1.club, EI=float(e)),
                        torque=H1.torque.scaled(float(25.0 * k)))
                for i, (m, e, k) in enumerate(draws)]  # fmt: skip
    assert len(_parts(256, 2, "compiled")) >= 4 and len(_parts(256, 1, "compiled")) == 1
    two = sw.simulate_batch(subjects, t_max=0.45, threads=2, omega=False)
    one = sw.simulate_batch(subjects, t_max=0.45, threads=1, omega=False)
    assert any(isinstance(r, Exception) for r in one) and not all(isinstance(r, Exception) for r in one)
    for a, b in zip(two, one, strict=True):
        if isinstance(b, Exception):
            assert type(a) is type(b) and str(a) == str(b)
            continue
        assert a["warnings"] == b["warnings"]
        for key, value in b.items():
            if isinstance(value, float):
                assert a[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
