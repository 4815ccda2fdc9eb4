"""The command line's edges (issue 10, sections 2, 4 and 5): what a new user meets first.

Each command-line test runs the real entry point in a subprocess and asserts the exit code,
that no traceback reached stderr, and that no file changed outside the output the command was
given (the test's temporary tree, the shipped problems and data, and the repository's top level
are watched); two unit tests pin the name rule itself. Each bad input is caught before any
long work, so the failures here take about a second each; the few successful runs use a coarse
OCP grid or a one-parameter fit.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, assert_clean_failure, changed, run_cli, snapshot

from golfswing_ocp.params import ProblemFileError, TableReader

PROBLEMS = REPO / "problems"
DATA = REPO / "data"
RINGDOWN_LOG = DATA / "ringdown_R_synthetic.csv"
SWING_LOG = DATA / "swing_R_noise_free.csv"
#: H1's fastest swing on a coarse grid (30 intervals of 3 RK4 steps): solved and verified in ~3 s.
COARSE = (("intervals = 50", "intervals = 30"), ("substeps = 2", "substeps = 3"))


@pytest.fixture
def watch(tmp_path, workdir):
    """``check = watch()`` once the inputs are in place; ``check(allowed)`` after the command.

    ``check`` asserts that nothing changed outside ``allowed`` (a path relative to tmp_path).
    """

    def start():
        roots = [tmp_path, PROBLEMS, DATA]
        before = [snapshot(r) for r in roots]
        top = sorted(p.name for p in REPO.iterdir())

        def check(allowed: str | None = None) -> None:
            for root, snap in zip(roots, before, strict=True):
                assert changed(snap, snapshot(root), allowed=allowed if root == tmp_path else None) == []
            assert sorted(p.name for p in REPO.iterdir()) == top

        return check

    return start


def ocp_problem(tmp_path: Path, *edits: tuple[str, str], name: str = "H1_max_head_speed") -> Path:
    """A coarse copy of a shipped OCP problem in tmp_path, with textual edits."""
    text = (PROBLEMS / "ocp" / f"{name}.toml").read_text()
    for old, new in (*COARSE, *edits):
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


# --------------------------------------------------------------------------------------------
# 2. Names are file-name stems; outputs go only where the user said
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("stem", ["H1_max_head_speed", "demo", "a.b-c", "x" * 100])
def test_plain_stems_are_accepted(stem):
    assert TableReader(Path("f.toml"), f'name = "{stem}"\n', {"name": stem}).stem("name") == stem


@pytest.mark.parametrize("bad", ["", ".", "..", "../x", "/tmp/x", "a/b", "a\\b", ".hidden", "a b", "x" * 101])
def test_names_that_are_not_stems_are_refused_with_file_line_and_key(bad):
    text = f"# a comment\nname = {json.dumps(bad)}\n"
    with pytest.raises(ProblemFileError, match="plain file-name stem") as info:
        TableReader(Path("f.toml"), text, {"name": bad}).stem("name")
    assert "f.toml, line 2, key 'name'" in str(info.value)


def test_an_absolute_ocp_name_does_not_overwrite_a_file_elsewhere(tmp_path, workdir, watch):
    victim = tmp_path / "victim.csv"
    victim.write_text("the user's data\n")
    problem = ocp_problem(tmp_path, ('name = "H1_max_head_speed"', f'name = "{tmp_path / "victim"}"'))
    check = watch()
    proc = run_cli("optimize", problem, "--out", "results", cwd=workdir)
    assert_clean_failure(proc, match="key 'name'")
    assert f"{problem}, line 2" in proc.stderr
    assert victim.read_text() == "the user's data\n"
    check()


def test_a_sweep_name_cannot_climb_out_of_out_sweeps(tmp_path, workdir, watch):
    text = (PROBLEMS / "sweeps" / "demo.toml").read_text()
    text = text.replace('name = "demo"', 'name = "../../../escaped"')
    sweep = tmp_path / "escape.toml"
    sweep.write_text(text)
    check = watch()
    proc = run_cli("sweep", sweep, "--no-plots", cwd=workdir)
    assert_clean_failure(proc, match="key 'name'")
    assert not (tmp_path / "escaped").exists() and not (workdir / "out").exists()
    check()


def test_optimize_writes_under_out_by_default_and_plot_dir_gets_a_default_name(tmp_path, workdir, watch):
    """No --out: results under ./out/ocp (git-ignored), not in the current directory."""
    problem = ocp_problem(tmp_path)
    (workdir / "figs").mkdir()
    check = watch()
    proc = run_cli("optimize", problem, "--plot", "figs/", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    for name in ("H1_max_head_speed.csv", "H1_max_head_speed.json"):
        assert (workdir / "out" / "ocp" / name).stat().st_size > 0
    assert "wrote figs/H1_max_head_speed.png" in proc.stdout
    assert (workdir / "figs" / "H1_max_head_speed.png").stat().st_size > 0
    assert sorted(p.name for p in workdir.iterdir()) == ["figs", "out"]
    check(allowed="cwd")


def test_optimize_does_not_overwrite_results_without_force(tmp_path, workdir, watch):
    problem = ocp_problem(tmp_path)
    results = workdir / "results"
    results.mkdir()
    (results / "H1_max_head_speed.json").write_text("an earlier, precious result\n")
    check = watch()
    proc = run_cli("optimize", problem, "--out", results, cwd=workdir)
    assert_clean_failure(proc, match="--force")
    assert proc.stdout == ""  # refused before the solve, not after it
    check()


@pytest.mark.parametrize("where", ["file", "under_file"])
@pytest.mark.parametrize("command", ["optimize", "sweep", "reproduce"])
def test_out_that_is_a_file_is_refused_before_work(tmp_path, workdir, watch, command, where):
    blocker = workdir / "blocker"
    blocker.write_text("not a folder\n")
    out = blocker if where == "file" else blocker / "sub"
    args = {
        "optimize": ("optimize", ocp_problem(tmp_path)),
        "sweep": ("sweep", PROBLEMS / "sweeps" / "demo.toml"),
        "reproduce": ("reproduce",),
    }[command]
    check = watch()
    proc = run_cli(*args, "--out", out, cwd=workdir)
    assert_clean_failure(proc, match=f"--out {out}")
    assert proc.stdout == ""
    check()


def test_reproduce_does_not_replace_a_users_file_of_its_names(workdir, watch):
    """A folder that reproduce did not write (no marker) keeps the user's summary.txt: exit 2 before
    any work; reproduce's own folders (the marker) are rewritten, which test_cli runs."""
    theirs = workdir / "paper"
    theirs.mkdir()
    (theirs / "summary.txt").write_text("the user's notes\n")
    check = watch()
    proc = run_cli("reproduce", "--out", theirs, cwd=workdir)
    assert_clean_failure(proc, match="summary.txt")
    assert "--force" in proc.stderr and proc.stdout == ""
    check()


def test_sweep_does_not_write_into_a_folder_of_other_files(tmp_path, workdir, watch):
    theirs = workdir / "figures"
    theirs.mkdir()
    (theirs / "heatmap.png").write_bytes(b"the user's heat map")
    check = watch()
    proc = run_cli("sweep", PROBLEMS / "sweeps" / "demo.toml", "--out", theirs, cwd=workdir)
    assert_clean_failure(proc, match="holds other files")
    check()


def plot_command(command: str, tmp_path: Path) -> tuple[str, ...]:
    """A quick run of each command that takes --plot."""
    return {
        "simulate": ("simulate", "H1"),
        "emulate": ("emulate", "H1", "--no-noise"),
        "identify": ("identify", str(SWING_LOG), "--params", "c"),
        "ringdown": ("ringdown", str(RINGDOWN_LOG)),
        "optimize": ("optimize", str(ocp_problem(tmp_path)), "--out", "results"),
        "modes": ("modes", "club_robot"),
    }[command]


PLOT_COMMANDS = ["simulate", "emulate", "identify", "ringdown", "optimize", "modes"]


BAD_PLOTS = {
    "missing-folder": ("nowhere/fig.png", "does not exist"),
    "unknown-extension": ("fig.xyz", "'.xyz' is not a figure"),
    "missing-dir": ("nowhere/", "does not exist"),
    "no-extension": ("fig", "no extension"),
}
#: Every command with --plot meets the first two; the other two take the same path in the helper.
BAD_PLOT_CASES = [(c, b) for c in PLOT_COMMANDS for b in list(BAD_PLOTS)[:2]] + [
    ("simulate", b) for b in list(BAD_PLOTS)[2:]
]


@pytest.mark.parametrize(("command", "bad"), BAD_PLOT_CASES, ids=[f"{c}-{b}" for c, b in BAD_PLOT_CASES])
def test_bad_plot_path_is_one_line_before_work(tmp_path, workdir, watch, command, bad):
    plot, words = BAD_PLOTS[bad]
    args = plot_command(command, tmp_path)
    check = watch()
    proc = run_cli(*args, "--plot", plot, cwd=workdir)
    err = assert_clean_failure(proc, match=words)
    assert err.count("\n") == 1 and f"--plot {plot}" in err
    assert proc.stdout == ""
    check()


@pytest.mark.parametrize("command", PLOT_COMMANDS)
def test_every_plot_says_what_it_wrote_and_a_dir_gets_a_default_name(tmp_path, workdir, watch, command):
    figs = workdir / "figs"
    figs.mkdir()
    args = plot_command(command, tmp_path)
    check = watch()
    proc = run_cli(*args, "--plot", "figs/", "--json", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    json.loads(proc.stdout)  # "wrote" goes to stderr when stdout is one JSON object
    [figure] = list(figs.iterdir())
    assert figure.suffix == ".png" and figure.stat().st_size > 0
    assert f"wrote figs/{figure.name}" in proc.stderr
    results = {f"results/H1_max_head_speed.{ext}" for ext in ("csv", "json") if command == "optimize"}
    written = {str(p.relative_to(workdir)) for p in workdir.rglob("*") if p.is_file()}
    assert written == {f"figs/{figure.name}"} | results  # the figure (and optimize's --out), nothing else
    check(allowed="cwd")


def test_an_existing_figure_is_replaced_only_with_force(tmp_path, workdir, watch):
    mine = workdir / "mine.png"
    mine.write_bytes(b"the user's picture")
    check = watch()
    assert_clean_failure(run_cli("simulate", "H1", "--plot", mine, cwd=workdir), match="--force")
    assert mine.read_bytes() == b"the user's picture"
    check()
    proc = run_cli("simulate", "H1", "--plot", mine, "--force", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {mine}" in proc.stdout and mine.read_bytes().startswith(b"\x89PNG")


def test_identify_help_shows_a_plain_percent():
    proc = run_cli("identify", "--help")
    text = " ".join(proc.stdout.split())  # argparse wraps to the terminal's width
    assert proc.returncode == 0 and "95 % intervals" in text and "%%" not in text


# --------------------------------------------------------------------------------------------
# 4. One line and exit 2, never a traceback; the same error as JSON with --json
# --------------------------------------------------------------------------------------------
UNREADABLE = {
    "binary": bytes(range(256)) * 4,
    "latin-1": 'name = "Müller"\n'.encode("latin-1"),
}


@pytest.mark.parametrize("content", UNREADABLE, ids=list(UNREADABLE))
@pytest.mark.parametrize("command", ["simulate", "optimize", "sweep"])
def test_a_file_that_is_not_utf8_text_is_one_line(tmp_path, workdir, watch, command, content):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(UNREADABLE[content])
    check = watch()
    err = assert_clean_failure(run_cli(command, bad, cwd=workdir), match="is not UTF-8 text")
    assert str(bad) in err and err.count("\n") == 1
    check()


def test_a_utf8_bom_problem_file_is_read(tmp_path, workdir, watch):
    subject = tmp_path / "R.toml"
    subject.write_bytes(b"\xef\xbb\xbf" + (PROBLEMS / "R.toml").read_bytes().replace(
        b'club = "club_robot.toml"', f'club = "{PROBLEMS / "club_robot.toml"}"'.encode()))  # fmt: skip
    check = watch()
    proc = run_cli("simulate", subject, "--json", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    # SPEC 4's check value from an independent derivation (R driven by H1's 25 N m trapezoid:
    # 0.30869 s, 22.516 m/s), to half a unit of its last digit
    out = json.loads(proc.stdout)
    assert out["head_speed_m_s"] == pytest.approx(22.516, abs=0.5e-3)
    assert out["impact_time_s"] == pytest.approx(0.30869, abs=0.5e-5)
    check()


JSON_ERRORS = [
    (("simulate", "H9"), "ProblemFileError"),
    (("simulate", "H1", "--dt", "soon"), "UsageError"),
    (("emulate", "H9"), "ProblemFileError"),
    (("optimize", str(PROBLEMS / "H1.toml")), "ProblemFileError"),
    (("identify", "no_such_log.csv"), None),
    (("ringdown", "no_such_log.csv"), None),
    (("sweep", "no_such_sweep.toml"), "ProblemFileError"),
    (("bench", "--repeats", "0"), "InputError"),
]  # fmt: skip


@pytest.mark.parametrize(("args", "kind"), JSON_ERRORS, ids=[" ".join(a[:2]) for a, _ in JSON_ERRORS])
def test_with_json_an_error_is_also_json_on_stdout(workdir, watch, args, kind):
    check = watch()
    proc = run_cli(*args, "--json", cwd=workdir)
    err = assert_clean_failure(proc)
    doc = json.loads(proc.stdout)
    assert set(doc) == {"error", "kind"} and doc["error"] in err
    if kind is not None:
        assert doc["kind"] == kind
    check()


# --------------------------------------------------------------------------------------------
# 5. A newcomer's first hour
# --------------------------------------------------------------------------------------------
def test_the_command_list_imports_no_numerical_library():
    """--help and usage errors build every parser: that must not import the library's weight.

    (How fast --help is lives in the benchmarks, not here; this is the property that makes it fast.)
    """
    heavy = ("casadi", "numpy", "scipy", "matplotlib", "control", "golfswing_ocp.model")
    code = (
        "import json, sys\nfrom golfswing_ocp.cli import build_parser\nbuild_parser()\n"
        f"print(json.dumps([m for m in {heavy!r} if m in sys.modules]))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == []
    assert run_cli("--help").returncode == 0


WRONG_FILES = [
    (("simulate", str(REPO / "README.md")), "is not a TOML problem file"),
    (("optimize", str(REPO / "README.md")), "not a TOML problem file"),
    (("simulate", str(PROBLEMS)), "is a directory, not a problem file"),
    (("optimize", str(PROBLEMS / "ocp")), "is a directory, not a problem file"),
    (("sweep", str(PROBLEMS / "sweeps")), "is a directory, not a problem file"),
    (("optimize", str(PROBLEMS / "H1.toml")), "this is a subject file, not an OCP problem"),
    (("sweep", str(PROBLEMS / "H1.toml")), "this is a subject file, not a sweep file"),
    (("optimize", str(PROBLEMS / "sweeps" / "demo.toml")), "this is a sweep file, not an OCP problem"),
    (("simulate", str(PROBLEMS / "ocp" / "H1_max_head_speed.toml")), "this is an OCP problem, not a subject"),
    (("simulate", str(PROBLEMS / "club_robot.toml")), "this is a club file, not a subject file"),
    (("modes", str(REPO / "README.md")), "is not a TOML problem file"),
    (("modes", str(PROBLEMS / "ocp" / "H1_min_effort.toml")), "an OCP problem, not a club or subject"),
    (("emulate", str(PROBLEMS / "impedance_R.toml")), "this is an impedance settings file, not a subject"),
]  # fmt: skip


WRONG_IDS = [f"{a} {Path(b).name}" for (a, b), _ in WRONG_FILES]


@pytest.mark.parametrize(("args", "words"), WRONG_FILES, ids=WRONG_IDS)
def test_a_file_of_the_wrong_kind_is_named_for_what_it_is(workdir, watch, args, words):
    check = watch()
    err = assert_clean_failure(run_cli(*args, cwd=workdir), match=words)
    assert "missing key" not in err and "no such problem file" not in err
    check()
