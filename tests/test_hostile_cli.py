"""Issue 18, the command line's share of the hostile run: items 14, 21/22 (parts), 30, 31, 33-35.

- 34: with ``--json`` stdout is exactly one JSON document whatever happens (a fake subcommand
  prints half a document and fails, its C library writes to fd 1, it crashes; and the real
  case: LAPACK's DLASCL notes on a constant log);
- 33: a reader that closes stdout early ends the command quietly (no BrokenPipeError);
- 31: outputs through symlinks that lead out of the chosen folder, dangling or not, are refused;
- 35: a folder or a device given as a subject or club file is named for what it is;
- 30: a shaft profile of 20,001 stations is refused with the memory it would cost;
- 14: params' docstring names every default a club file can leave out, and they are those;
- 22: ``golfswing --version``; Fig. 11 calls beta the wrist cock, as the README does.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import REPO, assert_clean_failure, edited_copy, run_cli

from golfswing_ocp import params
from golfswing_ocp.errors import InputError
from golfswing_ocp.params import ProblemFileError, load_club, load_subject

PROBLEMS = REPO / "problems"
CLUB = PROBLEMS / "club_robot.toml"


# --------------------------------------------------------------------------------------------
# 34. --json: one document on stdout, whatever happens
# --------------------------------------------------------------------------------------------
#: A fake ``golfswing fake --json`` whose command misbehaves as BEHAVIOUR says; run in a subprocess
#: so that its writes to file descriptor 1 are the process's own.
FAKE_COMMAND = textwrap.dedent(
    """
    import argparse, ctypes, json, math, os, sys

    from golfswing_ocp import cli
    from golfswing_ocp.cli._common import emit_json
    from golfswing_ocp.errors import InputError

    BEHAVIOUR = sys.argv[1]

    def run(args):
        if BEHAVIOUR == "half_then_input_error":
            sys.stdout.write('{"head_speed_m_s": 16.1')
            raise InputError("f.toml, line 3, key 'x': bad")
        if BEHAVIOUR == "half_then_crash":
            sys.stdout.write('{"head_speed_m_s": 16.1')
            raise RuntimeError("boom")
        if BEHAVIOUR == "c_library_prints":
            libc = ctypes.CDLL(None)
            libc.printf(b" ** On entry to DLASCL parameter number  4 had an illegal value\\n")
            os.write(1, b"raw bytes on fd 1\\n")
            emit_json({"ok": 1})
        if BEHAVIOUR == "nan_result":
            emit_json({"head_speed_m_s": 16.1, "release_time_s": math.nan})
        if BEHAVIOUR == "nan_literal":  # json.dumps' default writes NaN, which is not JSON
            print(json.dumps({"head_speed_m_s": math.nan}))
        if BEHAVIOUR == "two_documents":
            emit_json({"a": 1})
            emit_json({"b": 2})
        if BEHAVIOUR == "exit_3_with_document":
            emit_json({"failed": 1})
            sys.exit(3)
        if BEHAVIOUR == "interrupted_without_document":
            print("interrupted; rerun to resume", file=sys.stderr)
            return 130
        return 0

    original = cli.build_parser

    def build_parser():
        parser = original()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        p = sub.add_parser("fake")
        p.add_argument("--json", action="store_true")
        p.set_defaults(func=run)
        return parser

    cli.build_parser = build_parser
    sys.exit(cli.main(["fake", "--json"]))
    """
)


def cli_env() -> dict[str, str]:
    """The environment of a subprocess that runs this checkout's package."""
    path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return dict(os.environ, PYTHONPATH=path)


def fake(behaviour: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", FAKE_COMMAND, behaviour], env=cli_env(),
                          capture_output=True, text=True, timeout=120)  # fmt: skip


@pytest.mark.parametrize(
    ("behaviour", "code", "document", "on_stderr"),
    [
        ("half_then_input_error", 2, {"error": "f.toml, line 3, key 'x': bad", "kind": "InputError"}, "bad"),
        ("half_then_crash", 1, {"error": "internal error: RuntimeError: boom", "kind": "RuntimeError"},
         "Traceback"),
        ("c_library_prints", 0, {"ok": 1}, "DLASCL"),
        ("nan_result", 2, None, "non-finite"),
        ("nan_literal", 1, None, "not one JSON document"),
        ("two_documents", 1, None, "not one JSON document"),
        ("nothing", 1, None, "no output"),
        ("exit_3_with_document", 3, {"failed": 1}, ""),
        ("interrupted_without_document", 130, None, "rerun to resume"),
    ],
)  # fmt: skip
def test_json_stdout_is_one_document_whatever_the_command_does(behaviour, code, document, on_stderr):
    proc = fake(behaviour)
    assert proc.returncode == code, proc.stderr
    doc = json.loads(proc.stdout)  # the whole of stdout: one document, nothing before or after
    if document is not None:
        assert doc == document
    else:
        assert set(doc) == {"error", "kind"}
    assert on_stderr in proc.stderr


def test_lapacks_notes_on_a_constant_log_go_to_stderr(tmp_path):
    lines = (REPO / "data" / "swing_R_noise_free.csv").read_text().splitlines()
    header = [ln for ln in lines if ln.startswith("#")] + ["t,theta,beta,tau1,Fn,TX,TY"]
    rows = [f"{1e-3 * i},2.0943951023912906,1.5707963267948966,0.0,0.0,0.0,0.0" for i in range(60)]
    log = tmp_path / "constant.csv"
    log.write_text("\n".join(header + rows) + "\n")
    proc = run_cli("identify", log, "--json")
    assert "Traceback" not in proc.stderr
    doc = json.loads(proc.stdout)  # on main, " ** On entry to DLASCL ..." lines came first
    assert doc["kind"] == "LogValueError" and proc.returncode == 2


# --------------------------------------------------------------------------------------------
# 33. A reader that closes stdout early
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args", [("modes", "R"), ("modes", "R", "--json")], ids=["text", "json"])
def test_a_closed_stdout_pipe_ends_quietly(args):
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before the command writes a byte (as `| head -0`)
    try:
        proc = subprocess.run([sys.executable, "-m", "golfswing_ocp.cli", *args], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, env=cli_env(), timeout=120)  # fmt: skip
    finally:
        os.close(write_end)
    assert proc.stderr == ""  # no BrokenPipeError, no "Exception ignored"
    assert proc.returncode == 1  # the Python docs' exit code for it


# --------------------------------------------------------------------------------------------
# 31. Outputs through symlinks
# --------------------------------------------------------------------------------------------
@pytest.fixture
def links(tmp_path, workdir):
    """In the working folder: a dangling link, a link out of the folder and one inside it."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (workdir / "dangling.png").symlink_to(elsewhere / "x.png")
    (elsewhere / "y.png").write_bytes(b"not mine")
    (workdir / "outside.png").symlink_to(elsewhere / "y.png")
    (workdir / "mine.png").write_bytes(b"mine")
    (workdir / "inside.png").symlink_to("mine.png")
    (workdir / "gone").symlink_to(elsewhere / "no-such-folder")
    return elsewhere


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("simulate", "R", "--plot", "dangling.png"), "is a dangling symlink to "),
        (("simulate", "R", "--plot", "outside.png", "--force"), "outside the folder"),
        (("simulate", "R", "--plot", "gone/"), "is a dangling symlink to "),
        (("reproduce", "--out", "gone"), "is a dangling symlink to "),
    ],
)  # fmt: skip
def test_outputs_through_links_out_of_the_folder_are_refused(links, args, match):
    assert_clean_failure(run_cli(*args), match=match)
    assert sorted(p.name for p in links.iterdir()) == ["y.png"]
    assert (links / "y.png").read_bytes() == b"not mine"


def test_a_link_inside_the_folder_is_followed_with_force(links, workdir):
    from golfswing_ocp.cli._common import output_file

    assert output_file(workdir / "inside.png", option="--plot", force=True) == workdir / "inside.png"
    with pytest.raises(InputError, match="the file exists"):
        output_file(workdir / "inside.png", option="--plot")


def test_reproduce_refuses_a_dangling_link_among_its_files(tmp_path):
    from golfswing_ocp.cli.reproduce import check_out

    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").symlink_to(tmp_path / "elsewhere.json")
    with pytest.raises(InputError, match=r"summary\.json: is a dangling symlink"):
        check_out(out, ["summary.txt", "summary.json"], force=True)


# --------------------------------------------------------------------------------------------
# 35. A folder or a device as the subject or club file
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("club", "match"),
    [
        ("{tmp}", "is a directory"),
        ("/dev/zero", "is not a regular file"),
        ("{tmp}/missing.toml", "does not exist"),
        ("{tmp}/dangling.toml", "is a dangling symlink to"),
    ],
)
def test_a_club_file_that_is_not_a_file_is_named_for_what_it_is(tmp_path, club, match):
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero")
    (tmp_path / "dangling.toml").symlink_to(tmp_path / "nowhere.toml")
    subject = edited_copy(PROBLEMS / "R.toml", tmp_path / "R.toml",
                          ('club = "club_robot.toml"', f'club = "{club.format(tmp=tmp_path)}"'))  # fmt: skip
    with pytest.raises(ProblemFileError, match=match) as info:
        load_subject(subject)
    assert "R.toml, line 4, key 'club'" in str(info.value)


@pytest.mark.parametrize(("path", "match"), [("/dev/zero", "is not a regular file"), (".", "is a directory")])
@pytest.mark.parametrize("command", ["simulate", "modes"])
def test_a_subject_or_club_argument_that_is_not_a_file_is_named(command, path, match):
    if not Path(path).exists():
        pytest.skip(f"no {path}")
    assert_clean_failure(run_cli(command, path), match=match)


# --------------------------------------------------------------------------------------------
# 30. A shaft profile too fine to solve
# --------------------------------------------------------------------------------------------
def test_a_profile_of_20001_stations_is_refused_with_its_cost(tmp_path):
    n = 20_001  # the hostile run's profile: the mode solve's dense matrices took 24 GB and more
    x = [0.5 * i / (n - 1) for i in range(n)]  # the example's shaft is 0.5 m long
    path = edited_copy(PROBLEMS / "club_tapered_example.toml", tmp_path / "club.toml",
                       ("x_m = [0.0, 0.1, 0.4, 0.5]", f"x_m = {x}"),
                       ("ei_n_m2 = [6.6, 6.6, 2.85, 2.85]", f"ei_n_m2 = {[4.7] * n}"),
                       ("mass_per_length_kg_m = [0.29, 0.29, 0.194, 0.194]",
                        f"mass_per_length_kg_m = {[0.24] * n}"))  # fmt: skip
    cost = r"20,001 stations is more than 1,000.* 39\.\d GB of memory"
    with pytest.raises(ProblemFileError, match=cost) as info:
        load_club(path)
    assert "line 28, key 'shaft.profile.x_m'" in str(info.value) and "MAX_PROFILE_STATIONS" in str(info.value)


def test_a_profile_at_the_bound_is_accepted(tmp_path):
    n = params.MAX_PROFILE_STATIONS
    x = [0.5 * i / (n - 1) for i in range(n)]
    path = edited_copy(PROBLEMS / "club_tapered_example.toml", tmp_path / "club.toml",
                       ("x_m = [0.0, 0.1, 0.4, 0.5]", f"x_m = {x}"),
                       ("ei_n_m2 = [6.6, 6.6, 2.85, 2.85]", f"ei_n_m2 = {[4.7] * n}"),
                       ("mass_per_length_kg_m = [0.29, 0.29, 0.194, 0.194]",
                        f"mass_per_length_kg_m = {[0.24] * n}"))  # fmt: skip
    assert len(load_club(path).profile.x) == n


# --------------------------------------------------------------------------------------------
# 14. The defaults params' docstring promises are the ones the code applies
# --------------------------------------------------------------------------------------------
def test_the_documented_club_defaults_are_the_applied_ones(tmp_path):
    text = CLUB.read_text()
    stripped = "\n".join(
        ln for ln in text.splitlines()
        if not ln.startswith(("modes =", "geometric_stiffening =", "ball_mass_kg =", "restitution ="))
    )  # fmt: skip
    path = tmp_path / "club.toml"
    path.write_text(stripped)
    club = load_club(path)
    doc = params.__doc__
    assert "nothing here supplies a default" not in doc
    for key in ("modes", "geometric_stiffening", "ball_mass_kg", "restitution"):
        assert f"] {key}``" in doc, key  # as ``[table] key``
    assert (club.modes, club.geometric_stiffening) == (2, True)
    assert (club.ball_mass, club.restitution) == (params.BALL_MASS_KG, params.RESTITUTION) == (0.04593, 0.83)


# --------------------------------------------------------------------------------------------
# 22. --version; beta is the wrist cock in Fig. 11
# --------------------------------------------------------------------------------------------
def test_version_is_the_installed_packages():
    from importlib.metadata import version

    proc = run_cli("--version")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"golfswing {version('golfswing_ocp')}"


def test_fig11_calls_beta_the_wrist_cock():
    from golfswing_ocp import paper
    from golfswing_ocp.plots.swing import fig11_motions

    results = paper.simulate_cases(("H1",))
    labels = [ax.get_ylabel() for ax in fig11_motions({"H1": results["H1"]}).axes]
    assert not any("club" in label for label in labels), labels
    assert sum("wrist cock" in label for label in labels) == 1
