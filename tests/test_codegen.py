"""The impedance controller as C (issue 3): the generated code against the casadi graph, the C
loop against the Python closed loop, and the safety envelope under injected faults; the
folder codegen writes into and the generated program's command line (issue 10)."""

import hashlib
import math
import os
import shutil
import subprocess
import time
from dataclasses import replace

import numpy as np
import pytest
from conftest import assert_clean_failure, changed, run_cli, snapshot

from golfswing_ocp.cbuild import find_compiler
from golfswing_ocp.cli import main
from golfswing_ocp.codegen import (
    CHANNELS,
    LOG_COLUMNS,
    MARKER,
    REASONS,
    Fault,
    SilLibrary,
    angle_quantiser,
    cached_build,
    compiled_controller,
    emulation_log_columns,
    generate,
    load_codegen_config,
)
from golfswing_ocp.errors import InputError
from golfswing_ocp.identify import identify_swing
from golfswing_ocp.impedance import build_controller, emulate, load_impedance_config
from golfswing_ocp.logs import LogEmptyError, read_log
from golfswing_ocp.model import parameter_vector
from golfswing_ocp.params import ProblemFileError, find_problem, load_subject
from golfswing_ocp.sensors import force_noise

NO_BUILD = "no C compiler (gcc/cc, or $CC) or no make on this machine: the generated C cannot be built"

TOL = 1e-9  # the C loop against the Python closed loop, every logged channel (issue 3)


@pytest.fixture(scope="module")
def subjects():
    return load_subject("H1"), load_subject("R")


@pytest.fixture(scope="module")
def config():
    return load_impedance_config("impedance_R")


@pytest.fixture(scope="module")
def built(subjects):
    """The C project of R emulating H1, built; every test that needs it skips without a compiler."""
    if find_compiler() is None or shutil.which("make") is None:
        pytest.skip(NO_BUILD)
    return cached_build(*subjects)


@pytest.fixture(scope="module")
def lib(built):
    return SilLibrary(built)


@pytest.fixture(scope="module")
def clean(subjects, config):
    """The Python closed loop of H1, noise off, as log columns."""
    golfer, robot = subjects
    run = emulate(golfer, robot, config, rng=None)
    return run, emulation_log_columns(run, config, robot)


@pytest.fixture(scope="module")
def clean_c(lib, clean, tmp_path_factory):
    """The C loop over the same ticks, its log read back."""
    run, _ = clean
    path = tmp_path_factory.mktemp("sil") / "clean.csv"
    return lib.run(run.t_ticks.size, log_path=path), read_log(path)


def assert_rows_match(log, cols, n):
    """The first n rows of a C log equal the Python closed loop in every channel."""
    assert log.n == n
    for name in LOG_COLUMNS:
        np.testing.assert_allclose(log[name], cols[name][:n], rtol=0, atol=TOL, err_msg=name)


# --------------------------------------------------------------------------------------------
# The generated controller is the casadi Function
# --------------------------------------------------------------------------------------------
def test_compiled_controller_equals_the_function_on_a_recorded_sequence(built, subjects, config):
    golfer, robot = subjects
    ctrl = build_controller(golfer, robot, config)
    c_step = compiled_controller(built)
    assert c_step.name_in() == ctrl.step.name_in() and c_step.name_out() == ctrl.step.name_out()
    run = emulate(golfer, robot, config, rng=np.random.default_rng(7))  # noisy: every input varies
    log, Ts = run.ticks, config.sensors.sample_time
    z_vm = z_c = ctrl.init(log["theta_counts"][0], log["beta_counts"][0])
    worst = 0.0
    for i, t in enumerate(run.t_ticks):
        inputs = (Ts, log["theta_counts"][i], log["beta_counts"][i], log["Fn"][i], log["TX"][i], log["TY"][i],
                  golfer.torque(t))  # fmt: skip
        w_vm, z_next_vm = ctrl.step(*inputs, z_vm)
        w_c, z_next_c = c_step(*inputs, z_vm)  # the same input, state included
        worst = max(worst, abs(float(w_c - w_vm)), float(np.max(np.abs(np.array(z_next_c - z_next_vm)))))
        z_vm, z_c = z_next_vm, c_step(*inputs, z_c)[1]  # and the compiled chain on its own
    assert worst <= 1e-12
    assert float(np.max(np.abs(np.array(z_c - z_vm)))) <= 1e-12
    assert np.ptp(log["omega_ref"]) > 5.0 and np.ptp(log["TX"]) > 20.0  # the sequence exercises it


# --------------------------------------------------------------------------------------------
# The C software-in-the-loop swing is the Python closed loop
# --------------------------------------------------------------------------------------------
def test_c_swing_of_h1_matches_the_python_closed_loop(clean, clean_c, config, subjects):
    run, cols = clean
    res, log = clean_c
    # the Python loop ends at the ball, before the target file's 0.45 s swing: a short run
    assert res.reason == "short_run" and res.code == REASONS["short_run"] and res.deadline_misses == 0
    assert res.n_logged == run.t_ticks.size > 300
    assert_rows_match(log, cols, run.t_ticks.size)
    assert np.ptp(log["theta"]) > 2.5 and np.max(log["omega_ref"]) > 10  # a whole swing, to the ball
    m = round(config.sensors.sample_time / subjects[1].swing.dt)
    np.testing.assert_allclose(res.x_final, run.x[m * (run.t_ticks.size - 1)], rtol=0, atol=TOL)


def test_c_log_is_a_golfswing_log(clean_c, config, subjects):
    _, log = clean_c
    robot = subjects[1]
    assert log.subject == "R" and log.meta["golfer"] == "H1"
    assert log.sample_rate_hz == config.sensors.sample_rate_hz
    assert float(log.meta["b_m"]) == config.sensors.lever_arm_b_m
    assert float(log.meta["ms_kg"]) == robot.club.ms
    assert int(log.meta["theta_counts_per_rev"]) == config.sensors.resolver_counts_per_rev
    assert log.meta["stop_reason"] == "short_run" and log.meta["deadline_misses"] == "0"
    assert list(log.columns) == list(LOG_COLUMNS)


def test_identification_recovers_the_robots_damping_from_the_c_log(clean_c, subjects):
    """A log of the C loop is an identification input, read with its own tau1 convention.

    The C harness logs the driver's torque averaged over the period that ends at each row
    (``tau1_sampling: averaged``). Read as point samples, that torque lags by half a sample and
    the fit misses d1 by 47 %; held over its period, R's Table 1 damping comes back.
    """
    _, log = clean_c
    assert log.tau1_sampling == "averaged"
    fit = identify_swing(log)
    robot = subjects[1]
    assert fit.estimates["c"] == pytest.approx(robot.wrist.c, rel=5e-3)
    assert fit.estimates["d1"] == pytest.approx(robot.club.d[0], rel=1e-2)
    assert fit.estimates["d2"] == pytest.approx(robot.club.d[1], rel=5e-2)


def test_c_swing_with_the_same_noise_sequence(lib, subjects, config):
    golfer, robot = subjects
    run = emulate(golfer, robot, config, rng=np.random.default_rng(11))
    n_max = math.ceil(robot.swing.t_max / config.sensors.sample_time - 1e-9)
    noise = force_noise(config.sensors, n_max, np.random.default_rng(11))  # emulate's draw, replayed
    cols = emulation_log_columns(run, config, robot)
    res = lib.run(run.t_ticks.size, noise=noise, log_path=None)
    assert res.reason == "short_run"
    path = lib.build.code.directory.parent / f"noisy_{time.monotonic_ns()}.csv"
    try:
        lib.run(run.t_ticks.size, noise=noise, log_path=path)
        log = read_log(path)
    finally:
        path.unlink(missing_ok=True)
    assert_rows_match(log, cols, run.t_ticks.size)
    assert np.std(np.diff(log["TX"])) > 0.1  # the noise is there


def test_plant_parameter_vector_is_an_input(lib, subjects, config, clean, tmp_path):
    """One build, another robot variant: the plant takes p, the controller is unchanged."""
    golfer, robot = subjects
    variant = replace(robot, wrist=replace(robot.wrist, c=3 * robot.wrist.c))
    run = emulate(golfer, variant, config, rng=None)
    res = lib.run(run.t_ticks.size, p=parameter_vector(variant), log_path=tmp_path / "variant.csv")
    assert res.reason == "short_run"
    log = read_log(tmp_path / "variant.csv")
    assert_rows_match(log, emulation_log_columns(run, config, variant), res.n_logged)
    n = min(log.n, clean[0].t_ticks.size)
    assert np.max(np.abs(log["beta"][:n] - clean[1]["beta"][:n])) > 1e-3  # the variant is another swing


# --------------------------------------------------------------------------------------------
# The safety envelope: fault injection ends in a safe stop, the log before it intact
# --------------------------------------------------------------------------------------------
def check_safe_stop(res, log_path, cols, *, reason, tick, channel, logged, matched=None):
    """The stop and its report; the log has ``logged`` rows, the first ``matched`` of them (all by
    default) equal to the fault-free Python closed loop."""
    assert (res.reason, res.stop_tick, res.channel) == (reason, tick, channel)
    assert res.code == REASONS[reason] and res.safe_stop
    assert res.ticks_run == cols["t"].size  # the loop kept its period, braking, to the end
    assert abs(res.x_final[4]) < 0.05 * np.max(np.abs(cols["omega_ref"]))  # command 0: the arm has stopped
    log = read_log(log_path)
    assert log.meta["stop_reason"] == reason and int(log.meta["stop_tick"]) == tick
    assert log.meta["stop_channel"] == (channel or "none")
    assert log.n == logged
    matched = logged if matched is None else matched
    for name in LOG_COLUMNS:
        np.testing.assert_allclose(log[name][:matched], cols[name][:matched], rtol=0, atol=TOL, err_msg=name)
    return log


@pytest.mark.parametrize(
    ("fault", "reason", "delay"),
    [
        (Fault("nan", "TX", 200), "sensor_nan", 0),
        (Fault("nan", "theta_counts", 120), "sensor_nan", 0),
        (Fault("offset", "beta_counts", 150, -200.0), "encoder_jump", 0),  # 200 counts in 1 ms: 140 rad/s
        (Fault("offset", "theta_counts", 150, -400.0), "encoder_jump", 0),
        (Fault("offset", "Fn", 100, 600.0), "sensor_range", 0),  # beyond the 500 N load cell
        (Fault("stuck", "theta_counts", 150), "sensor_stuck", 10),  # stuck_ticks samples later
        (Fault("stuck", "TX", 180), "sensor_stuck", 10),
    ],
    ids=lambda v: v.kind + "-" + v.channel if isinstance(v, Fault) else None,
)
def test_sensor_fault_ends_in_a_safe_stop(lib, clean, tmp_path, fault, reason, delay):
    run, cols = clean
    path = tmp_path / "fault.csv"
    res = lib.run(run.t_ticks.size, faults=[fault], log_path=path)
    tick = fault.tick + delay
    # the stopping tick's command is never sent: the log ends with the tick before it. A stuck
    # value is the true one at its first tick; until detected the log shows what the loop saw.
    matched = fault.tick + 1 if fault.kind == "stuck" else tick
    log = check_safe_stop(res, path, cols, reason=reason, tick=tick, channel=fault.channel, logged=tick,
                          matched=matched)  # fmt: skip
    if fault.kind == "stuck":
        column = {"theta_counts": "theta"}.get(fault.channel, fault.channel)
        assert np.all(log[column][fault.tick :] == log[column][fault.tick])


def test_io_error_ends_in_a_safe_stop(lib, clean, tmp_path):
    run, cols = clean
    path = tmp_path / "io.csv"
    res = lib.run(run.t_ticks.size, faults=[Fault("io_error", "TX", 120)], log_path=path)
    check_safe_stop(res, path, cols, reason="hw_error", tick=120, channel=None, logged=120)


def test_stop_before_the_first_command_leaves_a_header_only_log(lib, clean, tmp_path):
    """A fault in the sample the controller starts from: no command is sent, the log says why, and
    it has no rows, which the log reader refuses by name (SPEC 6: nothing silently accepted)."""
    run, _ = clean
    path = tmp_path / "empty.csv"
    res = lib.run(run.t_ticks.size, faults=[Fault("nan", "beta_counts", 0)], log_path=path)
    assert (res.reason, res.stop_tick, res.channel, res.n_logged) == ("sensor_nan", 0, "beta_counts", 0)
    text = path.read_text()
    assert "# stop_reason: sensor_nan" in text and text.rstrip().endswith(",".join(LOG_COLUMNS))
    with pytest.raises(LogEmptyError, match="no data rows"):
        read_log(path)


def test_stuck_threshold_is_the_problem_files(lib, clean):
    """A stuck resolver is tolerated for stuck_ticks - 1 samples, not one more."""
    cfg = load_codegen_config("codegen_R")
    run, _ = clean
    limits = lib.default_limits()
    assert limits["stuck_ticks"] == cfg.safety.stuck_ticks
    res = lib.run(run.t_ticks.size, faults=[Fault("stuck", "theta_counts", 150)],
                  limits={"stuck_ticks": cfg.safety.stuck_ticks + 5})  # fmt: skip
    assert (res.reason, res.stop_tick) == ("sensor_stuck", 150 + cfg.safety.stuck_ticks + 5)


def test_small_encoder_offset_is_no_jump(lib, clean):
    """50 counts in one tick (35 rad/s of club rate) is below the 50 rad/s jump threshold."""
    run, _ = clean
    res = lib.run(run.t_ticks.size, faults=[Fault("offset", "beta_counts", 150, -50.0)])
    assert res.reason == "short_run"
    step = lib.default_limits()["max_step"][CHANNELS.index("beta_counts")]
    assert 50.0 < step < 200.0


def test_deadline_streak_ends_in_a_safe_stop(lib, clean, tmp_path):
    run, cols = clean
    cfg = load_codegen_config("codegen_R")
    deadline = round(cfg.deadline_s * 1e9)
    late = np.full(run.t_ticks.size, 20_000, dtype=np.int64)  # 20 us of work: in time
    late[50] = deadline + 1  # an isolated miss
    late[[100, 101]] = 2 * deadline  # a streak of 2 < max_missed_streak = 3
    late[200:203] = deadline + 100_000  # a streak of 3: stop at 202
    path = tmp_path / "late.csv"
    res = lib.run(run.t_ticks.size, late_ns=late, log_path=path)
    assert cfg.max_missed_streak == 3
    log = check_safe_stop(res, path, cols, reason="deadline_streak", tick=202, channel=None, logged=203)
    assert res.deadline_misses == 6 and res.max_streak == 3
    assert int(log.meta["deadline_misses"]) == 6
    lateness = res.done_ns - res.release_ns
    np.testing.assert_array_equal(lateness[:203], late[:203])  # the virtual clock is the injected one


def test_command_beyond_its_limit_ends_in_a_safe_stop(lib, clean, tmp_path):
    run, cols = clean
    limit = 5.0
    first = int(np.argmax(np.abs(cols["omega_ref"]) > limit))
    path = tmp_path / "cmd.csv"
    res = lib.run(run.t_ticks.size, limits={"omega_ref_max": limit}, log_path=path)
    check_safe_stop(res, path, cols, reason="command_limit", tick=first, channel=None, logged=first)


def test_reason_and_channel_names_agree_with_the_c_library(lib):
    assert {lib.reason_name(code): code for code in REASONS.values()} == REASONS
    assert [lib.channel_name(i) for i in range(len(CHANNELS))] == list(CHANNELS)


# --------------------------------------------------------------------------------------------
# The build and the real-time loop
# --------------------------------------------------------------------------------------------
def test_build_is_warning_free_and_the_loop_allocates_nothing(built):
    assert "warning" not in built.compiler_output.lower()
    makefile = (built.code.directory / "Makefile").read_text()
    for flag in ("-O3", "-Wall", "-Wextra", "WERROR = -Werror", "-ffp-contract=off"):
        assert flag in makefile, flag
    loop_c = (built.code.directory / "gs_loop.c").read_text()
    assert "clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME" in loop_c
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm to list the loop object's undefined symbols")

    def undefined(obj):
        return subprocess.run([nm, "-u", str(built.code.directory / obj)], capture_output=True, text=True,
                              check=True).stdout.split()  # fmt: skip

    assert "clock_nanosleep" in undefined("gs_loop.o")  # the real-time sleep is this object's
    for obj in ("gs_loop.o", "gs_generated.o"):  # the loop and the generated code it calls
        for sym in ("malloc", "calloc", "realloc", "free", "fopen", "fprintf", "printf"):
            assert sym not in undefined(obj), f"{obj} calls {sym}"


def test_real_time_mode_sleeps_to_absolute_releases(lib):
    res = lib.run(30, realtime=True)
    np.testing.assert_array_equal(np.diff(res.release_ns), 1_000_000)  # absolute: t0 + k * period
    assert np.all(res.wake_ns >= res.release_ns)  # TIMER_ABSTIME never wakes early
    assert res.done_ns[-1] - res.release_ns[0] >= 29_000_000


# --------------------------------------------------------------------------------------------
# The command line and the problem file
# --------------------------------------------------------------------------------------------
def test_cli_writes_the_project(tmp_path, built, capsys):
    assert main(["codegen", "H1", "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert "impedance_H1" in out and "baked in" in out
    for name in built.code.files:  # bytes: the same generator on the same machine in one process
        assert (tmp_path / "c" / name).read_bytes() == (built.code.directory / name).read_bytes(), name
    header = (tmp_path / "c" / "gs_config.h").read_text()
    assert "codegen_R.toml:" in header and "safety.theta_max_deg" in header  # thresholds cite their source
    readme = (tmp_path / "c" / "README.md").read_text()
    assert "## Baked in, and passed as a parameter vector" in readme and readme.count("*Why:*") == 6
    assert all(f"| {code} | `{name}` |" in readme for name, code in REASONS.items())


def test_cli_refuses_a_golfer_as_robot(tmp_path, capsys):
    assert main(["codegen", "H1", "--out", str(tmp_path), "--robot", "H2"]) == 2
    assert "not a robot" in capsys.readouterr().err


def test_target_file_is_strict(tmp_path):
    text = find_problem("codegen_R").read_text()
    bad = tmp_path / "codegen_bad.toml"
    bad.write_text(text.replace("tau1_max_n_m = 105.0", "tau1_max_n_m = 50.0"))
    with pytest.raises(ProblemFileError, match=r"tau1_max_n_m.*torque limit"):
        load_codegen_config(bad)
    bad.write_text(text.replace("stuck_ticks = 10 ", "stuck_ticks = 10.5 "))
    with pytest.raises(ProblemFileError, match="stuck_ticks"):
        load_codegen_config(bad)
    bad.write_text(text + "\n[extra]\nx = 1\n")
    with pytest.raises(ProblemFileError, match="extra"):
        load_codegen_config(bad)


# --------------------------------------------------------------------------------------------
# The folder codegen writes into (issue 10, section 2)
# --------------------------------------------------------------------------------------------
def test_codegen_refuses_a_non_empty_folder_it_did_not_write(tmp_path, workdir, subjects):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "Makefile").write_text("all:\n\techo the user's own\n")
    (out / "README.md").write_text("the user's notes\n")
    before = snapshot(tmp_path)
    proc = run_cli("codegen", "H1", "--out", out, cwd=workdir)
    err = assert_clean_failure(proc, match="codegen did not write it")
    assert "--force" in err and "Makefile" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(InputError, match="codegen did not write it"):  # a Python user: the same protection
        generate(*subjects, out)
    assert changed(before, snapshot(tmp_path)) == []


def test_codegen_force_writes_into_a_foreign_folder_and_keeps_its_other_files(tmp_path, workdir):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "Makefile").write_text("the user's own\n")
    (out / "notes.txt").write_text("keep me\n")
    before = snapshot(tmp_path)
    proc = run_cli("codegen", "H1", "--out", out, "--force", cwd=workdir)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert f"wrote 15 files to {out}" in proc.stdout
    assert changed(before, snapshot(tmp_path), allowed="mine") == []
    assert (out / "notes.txt").read_text() == "keep me\n"
    assert "Generated by `golfswing codegen H1" in (out / "Makefile").read_text()
    listed = [line.split("  ", 1)[1] for line in (out / MARKER).read_text().splitlines()[1:]]  # HASH  NAME
    assert len(listed) == 14 and all((out / n).is_file() for n in listed) and "notes.txt" not in listed


def test_regenerating_removes_the_earlier_golfers_build_products(tmp_path, workdir, subjects):
    """H1's programs must not survive `codegen H2` and then run as H1."""
    out = tmp_path / "proj"
    generate(*subjects, out)
    products = ("gs_sil", "gs_bench", "libgs_sil.so", "gs_sil_san", "gs_main.o", "gs_generated.o",
                "gs_loop.san.o")  # fmt: skip
    for name in products:  # as `make` and `make sanitize` leave them
        (out / name).write_bytes(b"built for H1\n")
    marker = out / MARKER  # an older generation's source that this one no longer writes
    (tmp_path / "victim.txt").write_text("outside the project\n")  # a marker names no path outside
    retired = hashlib.sha256(b"/* H1 */\n").hexdigest()  # as the marker records what it wrote
    marker.write_text(marker.read_text() + f"{retired}  gs_retired.c\n{retired}  ../victim.txt\n")
    (out / "gs_retired.c").write_text("/* H1 */\n")
    (out / "swing_log.csv").write_text("the user's log of H1\n")  # not codegen's: kept
    before = snapshot(tmp_path)
    proc = run_cli("codegen", "H2", "--out", out, cwd=workdir)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert [n for n in (*products, "gs_retired.c") if (out / n).exists()] == []
    assert (out / "swing_log.csv").read_text() == "the user's log of H1\n"
    assert '#define GS_GOLFER "H2"' in (out / "gs_config.h").read_text()
    assert "gs_retired.c" not in marker.read_text()
    assert changed(before, snapshot(tmp_path), allowed="proj") == []


@pytest.mark.parametrize(
    ("where", "message"),
    [("file", "exists and is not a directory"), ("under_a_file", "cannot create the directory")],
)
def test_codegen_out_that_is_a_file_or_cannot_be_created(tmp_path, workdir, where, message):
    afile = tmp_path / "afile"
    afile.write_text("a user's file\n")
    out = afile if where == "file" else afile / "sub"
    before = snapshot(tmp_path)
    proc = run_cli("codegen", "H1", "--out", out, cwd=workdir)
    err = assert_clean_failure(proc, match=message)
    assert f"--out {out}" in err and len(err.strip().splitlines()) == 1
    assert proc.stdout == ""  # refused before the work: nothing generated, nothing printed
    with pytest.raises(InputError, match="directory"):  # the library checks before its work too
        generate(load_subject("H1"), load_subject("R"), out)
    assert changed(before, snapshot(tmp_path)) == []


# --------------------------------------------------------------------------------------------
# The generated program's command line (issue 10, sections 2 and 5)
# --------------------------------------------------------------------------------------------
def gs_sil(built, *args, cwd, program=None, env=None):
    cmd = [str(program or built.sil), *map(str, args)]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=120, env=env)


def bad_options(max_ticks):
    """(arguments after --log, the message): every refusal of gs_sil's parser."""
    return [
        (["--ticks", "12abc"], "--ticks '12abc': not a whole number"),
        (["--ticks", "4000000000"], f"--ticks 4000000000: out of range 1..{max_ticks}"),
        (["--ticks", "99999999999999999999"], f"--ticks 99999999999999999999: out of range 1..{max_ticks}"),
        (["--ticks", "0"], "out of range"),
        (["--ticks", " 5"], "not a whole number"),
        (["--ticks"], "--ticks needs a value"),
        (["--fifo", "999"], "--fifo 999: out of range 1..99"),
        (["--cpu", "1x"], "--cpu '1x': not a whole number"),
        (["--fault", "nan:TX"], "expected KIND:CHANNEL:TICK"),
        (["--fault", "zap:TX:3"], "unknown kind 'zap'"),
        (["--fault", "nan:XX:3"], "unknown channel 'XX'"),
        (["--fault", "offset:TX:3"], "an offset needs its VALUE"),
        (["--fault", "offset:TX:3:inf"], "is not a finite number"),
        (["--timing", "swing_log.csv"], "the same file as --log"),
        (["--bogus"], "unknown argument '--bogus'"),
    ]


@pytest.mark.parametrize("case", range(len(bad_options(0))))
def test_gs_sil_refuses_every_bad_option_with_a_message(built, lib, workdir, case):
    args, message = bad_options(lib.max_ticks)[case]
    proc = gs_sil(built, "--log", "swing_log.csv", *args, cwd=workdir)
    assert_clean_failure(proc, match=message)
    assert snapshot(workdir) == {}  # nothing written: not even the log


def test_gs_sil_writes_only_the_log_it_is_given_and_replaces_it_only_with_force(built, workdir, tmp_path):
    (workdir / "swing_log.csv").write_text("an earlier log\n")
    before = snapshot(tmp_path)
    assert_clean_failure(gs_sil(built, cwd=workdir), match="give --log FILE")
    assert_clean_failure(gs_sil(built, "--log", "swing_log.csv", cwd=workdir),
                         match="swing_log.csv: the file exists (give --force to replace it)")  # fmt: skip
    assert_clean_failure(gs_sil(built, "--log", "missing/x.csv", cwd=workdir),
                         match="the folder missing does not exist")  # fmt: skip
    assert_clean_failure(gs_sil(built, "--log", ".", cwd=workdir), match="is a directory")
    assert_clean_failure(gs_sil(built, "--log", "new.csv", "--timing", "missing/t.csv", cwd=workdir),
                         match="--timing missing/t.csv: the folder missing does not exist")  # fmt: skip
    assert changed(before, snapshot(tmp_path)) == []
    proc = gs_sil(built, "--log", "swing_log.csv", "--force", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    assert changed(before, snapshot(tmp_path)) == ["cwd/swing_log.csv"]
    assert read_log(workdir / "swing_log.csv").meta["stop_reason"] == "swing_complete"


def test_gs_sil_ends_cleanly_at_the_end_of_the_swing(built, lib, workdir):
    """The README's longer run: the swing completes (exit 0), the loop then brakes to --ticks; a
    safe stop stays exit 1; fewer ticks than the swing are a short run."""
    swing = built.code.run_ticks
    proc = gs_sil(built, "--ticks", 2000, "--log", "long.csv", cwd=workdir)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"swing_complete (code 0) at tick {swing}" in proc.stdout and "2000 ticks run" in proc.stdout
    log = read_log(workdir / "long.csv")
    m = log.meta
    assert (m["stop_reason"], int(m["stop_tick"]), m["ticks_run"]) == ("swing_complete", swing, "2000")
    assert log.n == swing
    proc = gs_sil(built, "--fault", "nan:TX:200", "--log", "fault.csv", cwd=workdir)
    assert proc.returncode == 1 and "sensor_nan (code 1) at tick 200, channel TX" in proc.stdout
    res = lib.run(2000)
    assert (res.reason, res.code, res.stop_tick, res.n_logged, res.ticks_run) == ("swing_complete", 0, swing,
                                                                                  swing, 2000)  # fmt: skip
    assert not res.safe_stop
    peak = np.max(np.abs(log["omega_ref"]))
    assert abs(res.x_final[4]) < 1e-3 * peak  # braked after the swing: the arm is at rest
    short = lib.run(100)
    assert (short.reason, short.code, short.stop_tick) == ("short_run", REASONS["short_run"], 100)
    assert not short.safe_stop
    with pytest.raises(InputError, match="GS_MAX_TICKS"):  # refused before anything is allocated
        lib.run(lib.max_ticks + 1)


# --------------------------------------------------------------------------------------------
# The sanitizer build (issue 10, section 2)
# --------------------------------------------------------------------------------------------
SAN_ENV = {
    "ASAN_OPTIONS": "detect_leaks=1:exitcode=99",
    "UBSAN_OPTIONS": "halt_on_error=1:exitcode=99:print_stacktrace=1",
}
SAN_FINDINGS = ("AddressSanitizer", "LeakSanitizer", "runtime error:", "UndefinedBehaviorSanitizer")


def sanitizer_missing(tmp) -> str | None:
    """Why this machine cannot run the sanitizer test, or None: a leaking probe must build with
    -fsanitize=address,undefined and its leak be found (else a clean run would prove nothing)."""
    cc = find_compiler()
    probe = tmp / "probe.c"
    probe.write_text("#include <stdlib.h>\nint main(void) { return malloc(16) == 0; }\n")
    res = subprocess.run([cc, "-fsanitize=address,undefined", "-g", str(probe), "-o", str(tmp / "probe")],
                         capture_output=True, text=True)  # fmt: skip
    if res.returncode != 0:
        return f"{cc} cannot build with -fsanitize=address,undefined here: {res.stderr.strip()[-300:]}"
    env = {**os.environ, **SAN_ENV}
    res = subprocess.run([str(tmp / "probe")], capture_output=True, text=True, env=env)
    if res.returncode != 99 or "LeakSanitizer" not in res.stderr:
        return f"the sanitizer runtime finds no leak (exit {res.returncode}): {res.stderr.strip()[-300:]}"
    return None


def test_sil_and_its_fault_cases_run_clean_under_sanitizers(built, lib, tmp_path, workdir):
    why = sanitizer_missing(tmp_path)
    if why:
        pytest.skip(why)
    d = tmp_path / "san"
    products = shutil.ignore_patterns("*.o", "*.so", "gs_sil", "gs_bench")
    shutil.copytree(built.code.directory, d, ignore=products)
    res = subprocess.run(["make", "-C", str(d), "-j2", "sanitize"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    env = {**os.environ, **SAN_ENV}
    cases = [  # (arguments, exit status, what stdout or stderr says)
        (["--log", "clean.csv"], 0, "swing_complete"),
        (["--ticks", "2000", "--log", "long.csv"], 0, "swing_complete"),
        (["--ticks", "100", "--log", "short.csv"], 0, "short_run"),
        (["--fault", "nan:TX:200", "--log", "f1.csv"], 1, "sensor_nan"),
        (["--fault", "nan:beta_counts:0", "--log", "f2.csv"], 1, "sensor_nan"),
        (["--fault", "offset:beta_counts:150:-200", "--log", "f3.csv"], 1, "encoder_jump"),
        (["--fault", "offset:Fn:100:600", "--log", "f4.csv"], 1, "sensor_range"),
        (["--fault", "stuck:theta_counts:150", "--log", "f5.csv"], 1, "sensor_stuck"),
        (["--fault", "io_error:TX:120", "--log", "f6.csv"], 1, "hw_error"),
        (["--realtime", "--ticks", "20", "--log", "rt.csv", "--timing", "rt.txt"], None, "wake-up latency"),
        *((["--log", "bad.csv", *args], 2, message) for args, message in bad_options(lib.max_ticks)[:8]),
        (["--log", "missing/x.csv"], 2, "does not exist"),
        (["--log", "clean.csv"], 2, "the file exists"),
    ]
    for args, status, says in cases:
        proc = gs_sil(built, *args, cwd=workdir, program=d / "gs_sil_san", env=env)
        out = proc.stdout + proc.stderr
        assert not any(f in out for f in SAN_FINDINGS), f"{args}:\n{out[-3000:]}"
        allowed = (0, 1) if status is None else (status,)  # real time on a shared VM may miss deadlines
        assert proc.returncode in allowed, f"{args}: exit {proc.returncode}\n{out}"
        assert says in out, f"{args}:\n{out}"
    assert not (workdir / "bad.csv").exists()
    assert read_log(workdir / "f3.csv").meta["stop_reason"] == "encoder_jump"
    # the sanitized program computes the swing the -O3 one does (both -ffp-contract=off)
    assert gs_sil(built, "--log", "o3.csv", cwd=workdir).returncode == 0
    san, o3 = read_log(workdir / "clean.csv"), read_log(workdir / "o3.csv")
    assert san.n == o3.n == built.code.run_ticks
    for name in LOG_COLUMNS:
        np.testing.assert_allclose(san[name], o3[name], rtol=0, atol=TOL, err_msg=name)


# --------------------------------------------------------------------------------------------
# The C log's angle quantiser (issue 11, section 1)
# --------------------------------------------------------------------------------------------
def test_c_log_states_the_angle_quantiser_its_counters_apply(clean, clean_c, config, subjects):
    """``angle_quantiser: floor`` because it is true: the true angles of the Python closed loop at
    each tick lie within [logged, logged + one count), and often more than half a count above it
    (which rounding would never give)."""
    run, _ = clean
    _, log = clean_c
    sens = config.sensors
    assert log.meta["angle_quantiser"] == angle_quantiser(sens) == "floor"
    assert log.meta["force_sampling"] == sens.force_sampling
    m = round(sens.sample_time / subjects[1].swing.dt)
    true = run.x[m * np.arange(log.n)]
    for col, i, n in (("theta", 0, sens.resolver_counts_per_rev), ("beta", 1, sens.encoder_counts_per_rev)):
        frac = (true[:, i] - log[col]) / (2 * math.pi / n)  # sub-count position of the truth
        assert frac.min() >= -1e-6 and frac.max() < 1 + 1e-6, col
        assert frac.max() > 0.75 and np.mean(frac > 0.5) > 0.2, col  # not a rounding quantiser
        assert np.ptp(log[col]) > 50 * (2 * math.pi / n), col  # over many counts
