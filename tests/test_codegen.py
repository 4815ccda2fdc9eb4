"""The impedance controller as C (issue 3): the generated code against the casadi graph, the C
loop against the Python closed loop, and the safety envelope under injected faults."""

import math
import shutil
import subprocess
import time
from dataclasses import replace

import numpy as np
import pytest

from golfswing_ocp.cbuild import find_compiler
from golfswing_ocp.cli import main
from golfswing_ocp.codegen import (
    CHANNELS,
    LOG_COLUMNS,
    REASONS,
    Fault,
    SilLibrary,
    cached_build,
    compiled_controller,
    emulation_log_columns,
    load_codegen_config,
)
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
    assert res.reason == "completed" and res.code == 0 and res.deadline_misses == 0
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
    assert log.meta["stop_reason"] == "completed" and log.meta["deadline_misses"] == "0"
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
    assert res.reason == "completed"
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
    assert res.reason == "completed"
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
    assert res.code == REASONS[reason]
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
    assert res.reason == "completed"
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
