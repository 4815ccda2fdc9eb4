"""Hostile inputs of codegen, the SIL harness and emulate (issue 18, items 22, 30-33, 35).

Each family replays the attack that once gave a silent loss, a silently ignored option, a
traceback or a misleading message; the inputs are fixtures of this file.
"""

import argparse
import hashlib
import os
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import assert_clean_failure, changed, snapshot

from golfswing_ocp.cbuild import find_compiler
from golfswing_ocp.cli import main
from golfswing_ocp.cli.emulate import SEED_MAX, seed
from golfswing_ocp.codegen import (
    MARKER,
    MAX_RUN_S,
    Fault,
    SilLibrary,
    cached_build,
    generate,
    load_codegen_config,
)
from golfswing_ocp.errors import InputError
from golfswing_ocp.impedance import MAX_SEED, build_controller, emulation_report, load_impedance_config
from golfswing_ocp.params import ProblemFileError, find_problem, load_subject

REPO = Path(__file__).resolve().parent.parent
NO_BUILD = "no C compiler (gcc/cc, or $CC) or no make on this machine: the generated C cannot be built"


@pytest.fixture(scope="module")
def subjects():
    return load_subject("H1"), load_subject("R")


@pytest.fixture(scope="module")
def built(subjects):
    """The cached build of R emulating H1 (the one tests/test_codegen.py builds)."""
    if find_compiler() is None or shutil.which("make") is None:
        pytest.skip(NO_BUILD)
    return cached_build(*subjects)


def gs_sil(built, *args, cwd):
    return subprocess.run(
        [str(built.sil), *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=120
    )


# --------------------------------------------------------------------------------------------
# 31: codegen into its own earlier output kept a user's edits only by luck
# --------------------------------------------------------------------------------------------
def _edit_makefile_and_hw_header(out: Path) -> None:
    for name in ("Makefile", "gs_hw.h"):
        (out / name).write_text((out / name).read_text() + "# the user's change\n")


def _drop_hw_header_from_marker(out: Path) -> None:
    """A marker that lost a line: the gs_hw.h there is not known as codegen's."""
    lines = (out / MARKER).read_text().splitlines()
    (out / MARKER).write_text("".join(f"{line}\n" for line in lines if not line.endswith("  gs_hw.h")))


def _legacy_marker(out: Path) -> None:
    """The marker as an older codegen wrote it: the names without their hashes."""
    head, *lines = (out / MARKER).read_text().splitlines()
    (out / MARKER).write_text("".join(f"{line}\n" for line in [head, *(x.split("  ", 1)[1] for x in lines)]))


#: (what the user did to an earlier generation, the files the refusal must name, its words)
EDITS = {
    "makefile_and_hw_header_edited": (
        _edit_makefile_and_hw_header,
        ("Makefile", "gs_hw.h"),
        "changed since codegen wrote them",
    ),
    "generated_name_not_in_marker": (_drop_hw_header_from_marker, ("gs_hw.h",), "edited, or not codegen's"),
    "older_marker_without_hashes": (
        _legacy_marker,
        ("Makefile", "gs_hw.h", "gs_loop.c"),
        "records no hashes",
    ),
}


@pytest.mark.parametrize("case", sorted(EDITS))
def test_regenerating_keeps_edited_files_unless_forced(tmp_path, subjects, capsys, case):
    edit, named, words = EDITS[case]
    out = tmp_path / "proj"
    generate(*subjects, out)
    edit(out)
    before = snapshot(tmp_path)
    with pytest.raises(InputError, match=words) as exc:  # the library refuses before any change
        generate(load_subject("H2"), subjects[1], out)
    assert all(n in str(exc.value) for n in named) and "--force" in str(exc.value)
    assert main(["codegen", "H2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert words in err and all(n in err for n in named) and "Traceback" not in err
    assert changed(before, snapshot(tmp_path)) == []  # every edit kept, nothing written
    assert main(["codegen", "H2", "--out", str(out), "--force"]) == 0
    capsys.readouterr()
    assert '#define GS_GOLFER "H2"' in (out / "gs_config.h").read_text()
    assert "the user's change" not in (out / "Makefile").read_text()
    generate(*subjects, out)  # the forced generation recorded its own hashes: no refusal now


def test_marker_records_the_hash_of_every_written_file(tmp_path, subjects):
    out = tmp_path / "proj"
    code = generate(*subjects, out)
    lines = (out / MARKER).read_text().splitlines()[1:]
    recorded = dict(reversed(line.split("  ", 1)) for line in lines)
    assert sorted(recorded) == sorted(n for n in code.files if n != MARKER)
    for name, digest in recorded.items():  # sha256sum's format: `sha256sum -c` checks the folder
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == digest, name


# --------------------------------------------------------------------------------------------
# 32: a fault beyond the run was silently never injected
# --------------------------------------------------------------------------------------------
#: (gs_sil's arguments, the refusal): ticks the envelope never checks
LATE_FAULTS = [
    (["--fault", "nan:TX:999999"], "tick 999999 is beyond the run: the envelope checks ticks 0..449"),
    (
        ["--fault", "stuck:theta_counts:450", "--ticks", "2000"],
        "tick 450 is beyond the run",
    ),  # past the swing
    (["--fault", "io_error:TX:150", "--ticks", "100"], "checks ticks 0..99"),  # --ticks after --fault
]


@pytest.mark.parametrize("case", range(len(LATE_FAULTS)))
def test_gs_sil_refuses_a_fault_beyond_the_run(built, workdir, case):
    args, message = LATE_FAULTS[case]
    assert built.code.run_ticks == 450  # the messages' numbers: codegen_R's 0.45 s swing
    proc = gs_sil(built, "--log", "swing_log.csv", *args, cwd=workdir)
    assert_clean_failure(proc, match=message)
    assert snapshot(workdir) == {}  # refused before the run: no log


def test_sil_library_refuses_a_fault_beyond_the_run(built):
    lib = SilLibrary(built)
    with pytest.raises(InputError, match=r"tick 999999 is beyond the run.*0\.\.449"):
        lib.run(450, faults=[Fault("nan", "TX", 999999)])
    with pytest.raises(InputError, match=r"tick 300 is beyond the run.*0\.\.299"):
        lib.run(300, faults=[Fault("nan", "TX", 300)])
    with pytest.raises(InputError, match="whole number >= 0"):
        Fault("nan", "TX", -1)
    assert lib.run(300, faults=[Fault("nan", "TX", 299)]).reason == "sensor_nan"  # the last checked tick


# --------------------------------------------------------------------------------------------
# 30: run.duration_s = 1e9 asked for terabytes
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("duration", ["1e9", "3600.5"])
def test_swing_longer_than_the_longest_run_is_refused_with_its_cost(tmp_path, subjects, capsys, duration):
    text = find_problem("codegen_R").read_text()
    bad = tmp_path / "codegen_long.toml"
    bad.write_text(text.replace("duration_s = 0.45 ", f"duration_s = {duration} "))
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("duration_s"))
    where = rf"line {line}, key 'run.duration_s'.*MAX_RUN_S = 3600 s"
    with pytest.raises(ProblemFileError, match=where) as exc:
        load_codegen_config(bad)  # on main this loaded, and generating then wanted TiB
    assert "of memory" in str(exc.value) and "raise that constant" in str(exc.value)
    if duration == "1e9":  # 8 bytes a tick: 8e12 B = 7.28 TiB, the figure
        assert "1e+12 ticks" in str(exc.value) and "torque table would take 7.28 TiB" in str(exc.value)
    cfg = replace(load_codegen_config("codegen_R"), duration_s=float(duration))  # a Python user's config
    with pytest.raises(ProblemFileError, match="run.duration_s"):
        generate(*subjects, tmp_path / "lib_out", cfg)
    assert main(["codegen", "H1", "--out", str(tmp_path / "out"), "--config", str(bad)]) == 2
    assert "MAX_RUN_S" in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "lib_out").exists()
    assert float(duration) > MAX_RUN_S


def test_torque_profile_past_the_longest_run_is_refused_with_its_cost(tmp_path, subjects):
    text = find_problem("H1").read_text()
    assert "fall_end_s = 0.29" in text
    (tmp_path / "H1.toml").write_text(text.replace("fall_end_s = 0.29", "fall_end_s = 1.0e7"))
    (tmp_path / "club_robot.toml").write_text(find_problem("club_robot").read_text())
    golfer = load_subject(tmp_path / "H1.toml")  # a valid subject: simulate stops at t_max
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("fall_end_s"))
    where = rf"line {line}, key 'torque.fall_end_s'.*1e\+10 ticks.*74.5 GiB of memory.*gs_tables.c; it must"
    with pytest.raises(ProblemFileError, match=where):  # main: allocated the 1e10-tick table
        generate(golfer, subjects[1], tmp_path / "out")
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------------------------
# 35: messages that named the wrong cause
# --------------------------------------------------------------------------------------------
def test_golfer_as_the_robot_is_named_as_such(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["codegen", "H1", "--out", str(out), "--robot", "H2"]) == 2
    err = capsys.readouterr().err
    assert "H2 is a golfer, not a robot; give a robot, e.g. --robot R" in err
    assert main(["codegen", "H1", "--out", str(out), "--robot", "R_tapered"]) == 2
    assert "robot R_tapered has no real-time target file codegen_R_tapered.toml (shipped: codegen_R)" in (
        capsys.readouterr().err
    )
    assert not out.exists()  # refused before the folder is made
    h1, h2, r = load_subject("H1"), load_subject("H2"), load_subject("R")
    with pytest.raises(InputError, match="H2 is a golfer, not a robot"):  # main: "no such problem file"
        generate(h1, h2, out)
    with pytest.raises(InputError, match="R is a robot, not a golfer"):  # main: R emulating R
        generate(r, r, out)
    assert not out.exists()


#: A golfer whose club file differs from the robot's in geometric_stiffening only (same name).
STIFF_CLUB = ("geometric_stiffening = false", "geometric_stiffening = true")


def test_another_club_names_the_fields_that_differ(tmp_path):
    club = find_problem("club_robot").read_text()
    assert STIFF_CLUB[0] in club
    (tmp_path / "club_robot.toml").write_text(club.replace(*STIFF_CLUB))
    (tmp_path / "H1.toml").write_text(find_problem("H1").read_text())
    golfer, robot = load_subject(tmp_path / "H1.toml"), load_subject("R")
    assert golfer.club.name == robot.club.name  # the old message showed the same name twice
    config = load_impedance_config("impedance_R")
    with pytest.raises(InputError) as exc:
        build_controller(golfer, robot, config)
    msg = str(exc.value)
    assert "club of R ('robot club'): shaft.geometric_stiffening = false" in msg
    assert "club of H1 ('robot club'): shaft.geometric_stiffening = true" in msg and "same club" in msg
    other = replace(robot.club, d=(0.3, 0.5), ms=0.0, source=None)
    with pytest.raises(InputError, match=r"mode_damping_n_s_m = \[0\.269, 0\.49\]; sensor\.mass_kg = 0\.2;"):
        build_controller(replace(robot, kind="golfer", name="G", club=other), robot, config)
    same = replace(golfer, club=replace(robot.club, source=None))  # the same physics, another file
    assert build_controller(same, robot, config) is not None


# --------------------------------------------------------------------------------------------
# 33: emulate --seed=-1 gave a traceback
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text", ["-1", "4294967296", "1.5", "x"])
def test_emulate_refuses_a_seed_outside_its_range(capsys, text):
    assert main(["emulate", "H1", f"--seed={text}"]) == 2
    err = capsys.readouterr().err
    assert "argument --seed" in err and "Traceback" not in err
    assert ("0..4294967295" in err) or ("not a whole number" in err)


def test_seed_range_is_one_range(subjects):
    assert SEED_MAX == MAX_SEED == 2**32 - 1 and seed(str(MAX_SEED)) == MAX_SEED
    with pytest.raises(argparse.ArgumentTypeError):
        seed("-1")
    config = load_impedance_config("impedance_R")
    with pytest.raises(InputError, match=r"seed -1: a noise seed is a whole number in 0\.\.4294967295"):
        emulation_report(*subjects, config, seed=-1)  # refused before the swings run


# --------------------------------------------------------------------------------------------
# 22: --cpu 3 on a 2-core machine, and cyclictest without its package
# --------------------------------------------------------------------------------------------
def test_gs_sil_names_the_cpus_a_machine_has(built, workdir):
    n = os.sysconf("SC_NPROCESSORS_CONF")
    proc = gs_sil(built, "--log", "swing_log.csv", "--cpu", n, cwd=workdir)
    assert_clean_failure(proc, match=f"--cpu {n}: no such CPU: this machine has {n} (0..{n - 1})")
    assert f"--cpu {n - 1}" in proc.stderr and "leave --cpu out" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1  # one message, not a bare range and then the why
    negative = gs_sil(built, "--log", "swing_log.csv", "--cpu", -1, cwd=workdir)
    assert_clean_failure(negative, match="--cpu -1: no such CPU")
    assert snapshot(workdir) == {}


def test_real_time_docs_use_a_cpu_that_exists_and_name_cyclictests_package():
    for doc in (REPO / "README.md", REPO / "docs" / "codegen.md", REPO / "docs" / "robot.md"):
        text = doc.read_text()
        assert "--cpu 3" not in text and "isolcpus=3" not in text, doc
        if "cyclictest" in text:
            assert "rt-tests" in text, doc
