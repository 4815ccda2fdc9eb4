"""The generated C on any club, its build cache's key and its templates (issue 20, items 4 and 5).

- SIL on the truer plant: the robot R holding the stiffened 3-mode club, a tapered one, or the
  club with air drag (club_robot_aero, issue 21), its C loop against the Python closed loop on the
  same club, every logged channel to 1e-9 (issue 3's tolerance);
- the tables: the robot's parameter vector and start state as the C holds them, read back from
  the text, are the model's own (any layout);
- the cache key: an entry built for another CPU's instruction sets (or another compiler, casadi,
  or flags) is rebuilt, never loaded; the builds here are fakes whose library says what it was
  built for, so no illegal instruction is needed to tell;
- the templates: a placeholder without a value, or a value without a placeholder, is refused.
"""

import re
import shutil
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from golfswing_ocp import cbuild, codegen
from golfswing_ocp.cbuild import find_compiler
from golfswing_ocp.cli import main
from golfswing_ocp.codegen import LOG_COLUMNS, SilLibrary, cached_build, emulation_log_columns
from golfswing_ocp.codegen.emit import tables_source
from golfswing_ocp.codegen.project import GeneratedCode
from golfswing_ocp.impedance import emulate, load_impedance_config
from golfswing_ocp.logs import read_log
from golfswing_ocp.model import Layout, parameter_vector, set_parameters
from golfswing_ocp.params import find_problem, load_subject
from golfswing_ocp.simulate import initial_state
from golfswing_ocp.templates import render

TOL = 1e-9  # the C loop against the Python closed loop, every logged channel (issue 3)


def _holding(club):
    """H1 and the robot R, both holding ``club`` (Eq. 41 needs the golfer to hold the robot's
    club); R's own target file codegen_R then applies."""
    return replace(load_subject("H1"), club=club), replace(load_subject("R"), club=club)


def _tapered_unstiffened():
    """The tapered example's profile on the linear shaft: the paper's layout, other numbers."""
    return replace(load_subject("R_tapered").club, geometric_stiffening=False)


@pytest.fixture(scope="module")
def three_modes():
    club = load_subject("R_stiffened_3modes").club
    assert (club.modes, club.geometric_stiffening) == (3, True)
    return _holding(club)


# --------------------------------------------------------------------------------------------
# SIL on the truer plant
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("club", [
    pytest.param("R_stiffened_3modes", id="stiffened-3-modes"),
    pytest.param("tapered", id="tapered-profile"),
    pytest.param("R_aero", id="air-drag"),
])  # fmt: skip
def test_sil_equals_python_on_another_club(club, tmp_path):
    """The C loop on the robot's own club against the Python closed loop on it, every logged
    channel and the final state to 1e-9; the plant is that club's (its layout, its numbers)."""
    if find_compiler() is None or shutil.which("make") is None:
        pytest.skip("no C compiler or no make: the generated C cannot be built")
    golfer, robot = _holding(_tapered_unstiffened() if club == "tapered" else load_subject(club).club)
    config = load_impedance_config("impedance_R")
    run = emulate(golfer, robot, config, rng=None)  # the Python closed loop on the same club
    built = cached_build(golfer, robot)
    lay = built.code.layout
    assert lay == Layout.of(parameter_vector(robot))
    lib = SilLibrary(built)
    res = lib.run(run.t_ticks.size, log_path=tmp_path / "sil.csv")
    log = read_log(tmp_path / "sil.csv")
    cols = emulation_log_columns(run, config, robot)
    assert res.reason == "short_run" and log.n == run.t_ticks.size > 300
    for name in LOG_COLUMNS:
        np.testing.assert_allclose(log[name], cols[name], rtol=0, atol=TOL, err_msg=name)
    m = round(config.sensors.sample_time / robot.swing.dt)
    np.testing.assert_allclose(res.x_final, run.x[m * (run.t_ticks.size - 1)], rtol=0, atol=TOL)
    assert res.x_final.size == lay.nx
    # the C plant holds this club, not the paper's: with the paper club's vector passed in, the
    # same build swings otherwise; a third mode is there, and moves; the drag is there, and
    # without it (C_d = 0, no head drag area) the same build swings otherwise
    paper = parameter_vector(load_subject("R"))
    if lay.aero:
        still = set_parameters(parameter_vector(robot), cd=0.0, cdA_head=0.0)
        assert np.max(np.abs(lib.run(run.t_ticks.size, p=still).x_final - res.x_final)) > 1e-3
    elif lay.n_params == paper.size:
        assert np.max(np.abs(lib.run(run.t_ticks.size, p=paper).x_final - res.x_final)) > 1e-4
    else:
        assert abs(res.x_final[lay.q_dot[2]]) > 1e-6


def _c_array(text: str, name: str) -> np.ndarray:
    body = re.search(rf"const double {name}\[[A-Z_]+\] = \{{([^}}]*)\}};", text).group(1)
    return np.array([float(v) for v in body.split(",")])


def test_tables_hold_the_model_vector_of_a_3mode_club(three_modes):
    """The C's default plant vector and start state are the model's own, whatever the layout:
    read back from the C text they round-trip exactly (34 paper parameters would be the wrong
    count here)."""
    golfer, robot = three_modes
    text = tables_source(golfer, robot, codegen.robot_codegen_config(robot))
    p, lay = parameter_vector(robot), Layout.of(parameter_vector(robot))
    assert p.size == lay.n_params != 34
    np.testing.assert_array_equal(_c_array(text, "gs_robot_p"), p)
    np.testing.assert_array_equal(_c_array(text, "gs_robot_x0"), initial_state(robot))
    assert ", ".join(lay.param_names) in text


# --------------------------------------------------------------------------------------------
# The build cache's key
# --------------------------------------------------------------------------------------------
def _what_was_built() -> str:
    """What a build on this toolchain is for: the fake library's whole content."""
    return "built for " + "|".join(cbuild.toolchain_key(cbuild.find_compiler() or "cc", cbuild.CFLAGS))


@pytest.fixture
def fake_toolchain(tmp_path, monkeypatch):
    """cached_build with a fake generation (two fixed files) and a fake make whose library holds
    what it was built for; the list of builds done."""
    monkeypatch.setenv("GOLFSWING_CACHE", str(tmp_path))
    monkeypatch.setattr(cbuild, "find_compiler", lambda: "cc")
    monkeypatch.setattr(codegen.building, "find_compiler", lambda: "cc")
    monkeypatch.setattr(cbuild, "compiler_id", lambda cc: f"/usr/bin/{cc} 13.2")
    builds: list[str] = []

    def generate(golfer, robot, out, config=None):
        for name in ("gs_generated.c", "Makefile"):
            (Path(out) / name).write_text(f"{name} of {golfer.name} on {robot.name}\n")
        return GeneratedCode(Path(out), ("gs_generated.c", "Makefile"), "s", "i", "pl", golfer.name,
                             robot.name, 1, (), (), Layout.of(parameter_vector(robot)))  # fmt: skip

    def build(code, *, jobs=2):
        builds.append(_what_was_built())
        d = code.directory
        (d / "libgs_sil.so").write_text(builds[-1])
        return codegen.Build(code, d / "libgs_sil.so", d / "gs_sil", d / "gs_bench", "ok")

    monkeypatch.setattr(codegen.building, "generate", generate)
    monkeypatch.setattr(codegen.building, "build", build)
    return builds


@pytest.fixture(scope="module")
def h1_r():
    return load_subject("H1"), load_subject("R")


def test_an_entry_built_for_another_isa_is_rebuilt_not_loaded(fake_toolchain, h1_r, monkeypatch):
    """A cache shared by an AVX-512 machine and an AVX2 one: each loads only its own build."""
    monkeypatch.setattr(cbuild, "cpu_isa", lambda: "avx512-machine")
    wide = cached_build(*h1_r)
    assert "isa=avx512-machine" in wide.library.read_text() and len(fake_toolchain) == 1
    monkeypatch.setattr(cbuild, "cpu_isa", lambda: "avx2-machine")
    narrow = cached_build(*h1_r)
    assert len(fake_toolchain) == 2 and narrow.library != wide.library  # rebuilt beside it
    assert "isa=avx2-machine" in narrow.library.read_text()  # what is loaded is its own build
    assert "avx512" not in narrow.library.read_text()
    again = cached_build(*h1_r)  # and reused on that machine
    assert again.library == narrow.library and len(fake_toolchain) == 2
    monkeypatch.setattr(cbuild, "cpu_isa", lambda: "avx512-machine")
    assert cached_build(*h1_r).library == wide.library and len(fake_toolchain) == 2  # kept for its CPU


@pytest.mark.parametrize("change", ["compiler version", "casadi version", "flags", "golfer"])
def test_everything_that_changes_the_binary_changes_the_entry(fake_toolchain, h1_r, monkeypatch, change):
    first = cached_build(*h1_r)
    golfer = h1_r[0]
    with monkeypatch.context() as m:
        if change == "compiler version":
            m.setattr(cbuild, "compiler_id", lambda cc: f"/usr/bin/{cc} 14.1")
        elif change == "casadi version":
            m.setattr(ca, "__version__", ca.__version__ + ".post1")
        elif change == "flags":
            m.setattr(codegen.building, "CFLAGS", (*cbuild.CFLAGS, "-fno-math-errno"))
        else:
            golfer = load_subject("H2")
        second = cached_build(golfer, h1_r[1])
    assert second.library != first.library and len(fake_toolchain) == 2
    assert cached_build(*h1_r).library == first.library and len(fake_toolchain) == 2  # still its own


def test_the_machine_isa_is_in_the_key_under_march_native_only():
    assert any(f.startswith("-march=native") for f in cbuild.CFLAGS)  # what the Makefile compiles with
    key = cbuild.toolchain_key("cc", cbuild.CFLAGS)
    assert f"isa={cbuild.cpu_isa()}" in key and f"casadi={ca.__version__}" in key
    assert not any(k.startswith("isa=") for k in cbuild.toolchain_key("cc", ("-O3", "-march=x86-64")))


# --------------------------------------------------------------------------------------------
# Templates
# --------------------------------------------------------------------------------------------
def test_a_template_refuses_a_missing_or_an_unused_value():
    values = {"golfer": "H1", "robot": "R", "cc": "gcc", "opt": "-O3", "products": "a",
              "sanitized_products": "b"}  # fmt: skip
    text = render("codegen_Makefile.in", **values)
    assert text.startswith("# Generated by `golfswing codegen H1 --robot R`") and "\nCC = gcc\n" in text
    assert "\t$(CC) $(CFLAGS) -c $< -o $@\n" in text  # Make's own $ is text
    with pytest.raises(KeyError, match=r"no value for \['cc'\]"):
        render("codegen_Makefile.in", **{k: v for k, v in values.items() if k != "cc"})
    with pytest.raises(KeyError, match=r"no placeholder for \['extra'\]"):
        render("codegen_Makefile.in", **values, extra="x")


# --------------------------------------------------------------------------------------------
# The command: --club
# --------------------------------------------------------------------------------------------
def test_codegen_command_generates_for_the_club_given(tmp_path, capsys):
    """`golfswing codegen H1 --club FILE`: R and H1 hold that club; the C says so and holds its
    numbers, and the command names the club and its layout."""
    text = find_problem("club_tapered_example").read_text()
    assert "geometric_stiffening = true" in text
    club_file = tmp_path / "tapered_linear.toml"
    club_file.write_text(text.replace("geometric_stiffening = true", "geometric_stiffening = false"))
    out = tmp_path / "gs"
    assert main(["codegen", "H1", "--club", str(club_file), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    club = _tapered_unstiffened()
    assert f"club '{club.name}': 8 states (2 modes, not stiffened)" in said
    assert f'#define GS_CLUB "{club.name}"' in (out / "gs_config.h").read_text()
    p = parameter_vector(_holding(club)[1])
    np.testing.assert_array_equal(_c_array((out / "gs_tables.c").read_text(), "gs_robot_p"), p)
    assert np.max(np.abs(p - parameter_vector(load_subject("R")))) > 1.0  # not the paper club's


def test_codegen_command_refuses_a_club_that_is_no_club_and_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "gs"
    assert main(["codegen", "H1", "--club", "R", "--out", str(out)]) == 2
    assert "this is a subject file, not a club file" in capsys.readouterr().err
    assert not out.exists()


def test_a_generation_refused_after_the_folder_check_leaves_no_folder(tmp_path, capsys):
    """The command creates --out before generating; a refusal inside the generation (here a torque
    table past the longest run) removes it again, as it is still empty."""
    text = find_problem("H1").read_text()
    (tmp_path / "H1.toml").write_text(text.replace("fall_end_s = 0.29", "fall_end_s = 1.0e7"))
    (tmp_path / "club_robot.toml").write_text(find_problem("club_robot").read_text())
    out = tmp_path / "new" / "gs"
    assert main(["codegen", str(tmp_path / "H1.toml"), "--out", str(out)]) == 2
    assert "torque.fall_end_s" in capsys.readouterr().err
    assert not out.exists()
