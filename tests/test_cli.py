"""The golfswing command line: JSON contracts, files written, and exit code 2 on bad input."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from golfswing_ocp import paper
from golfswing_ocp.cli import main, reproduce


def run(*args):
    """Run the real console entry point in a subprocess (stdout, stderr, exit code)."""
    p = subprocess.run([sys.executable, "-m", "golfswing_ocp.cli", *args], capture_output=True, text=True)
    return p.stdout, p.stderr, p.returncode


def test_simulate_json_contract():
    out, err, code = run("simulate", "R", "--torque", "H1", "--json")
    assert code == 0, err
    d = json.loads(out)
    for key in ("impact_time_s", "head_speed_m_s", "theta_impact_deg", "beta_impact_deg", "release_time_s"):
        assert isinstance(d[key], float)
    assert d["omega_rad_s"] == pytest.approx([35.73, 297.3], abs=0.01)
    assert d["impact_time_s"] == pytest.approx(0.30869, abs=1e-5)


def test_simulate_torque_peak_changes_the_swing(capsys):
    assert main(["simulate", "H1", "--torque", "30", "--json"]) == 0
    faster = json.loads(capsys.readouterr().out)
    assert main(["simulate", "H1", "--json"]) == 0
    base = json.loads(capsys.readouterr().out)
    assert faster["impact_time_s"] < base["impact_time_s"]
    assert faster["head_speed_m_s"] > base["head_speed_m_s"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("simulate", "H9"), "no such problem file"),
        (("simulate", "H1", "--dt=-1e-4"), "must be a positive finite number"),
        (("simulate", "H1", "--dt", "nan"), "must be a positive finite number"),
        (("simulate", "H1", "--t-max", "0.1"), "never reached the ball angle"),
        (("simulate", "H1", "--torque", "soft"), "neither a number"),
        (("bench", "--repeats", "0"), "--repeats must be >= 1"),
        (("nonsense",), "invalid choice"),
    ],
)
def test_bad_input_exits_2_with_a_message_on_stderr(args, message):
    out, err, code = run(*args)
    assert code == 2
    assert message in err and out == ""


def test_bad_problem_file_names_file_and_key(tmp_path):
    bad = tmp_path / "X.toml"
    bad.write_text('name = "X"\nkind = "golfer"\nclub = "nowhere.toml"\n')
    _, err, code = run("simulate", str(bad))
    assert code == 2 and str(bad) in err and "key 'club'" in err


def test_reproduce_writes_figures_and_tables(tmp_path):
    _, err, code = run("reproduce", "--out", str(tmp_path))
    assert code == 0, err
    for name in ("fig10_torques.png", "fig11_swing_motions.png", "swing_H1.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert "Fig. 11 observation holds" in (tmp_path / "summary.txt").read_text()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [row["subject"] for row in summary["swings"]] == ["R", "H1", "H2", "H3"]
    assert summary["fig11"]["holds"] is True
    assert (tmp_path / "shaft_stiffening.png").stat().st_size > 10_000  # beyond the paper (issue 12)
    stiff = json.loads((tmp_path / "shaft_stiffening.json").read_text())["rows"]
    assert [r["model"] for r in stiff[:3]] == ["paper", "stiffened", "change"]
    assert [r["subject"] for r in stiff[::3]] == ["R", "H1", "H2", "H3"]
    for number, golfer in ((12, "H1"), (13, "H2"), (14, "H3")):  # the impedance-controlled robot
        assert (tmp_path / f"fig{number}_{golfer}_impedance_errors.png").stat().st_size > 10_000
    table = json.loads((tmp_path / "impedance_table.json").read_text())
    assert table  # the emulation error table, written beside the figures
    # what the guard against replacing a user's files checks before the work is what was written
    planned = reproduce.planned_files(paper.SUBJECTS, paper.GOLFERS, paper.ERROR_FIGURES)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*planned, reproduce.MARKER])
    assert sorted(Path(f).name for f in table["files"]) == sorted(planned)


def test_bench_json_keys(capsys):
    assert main(["bench", "--repeats", "1", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("swing_vm_ms", "swing_compiled_ms", "swing_python_loop_ms", "step_ops", "step_ops_stiffened",
                "swing_compiled_ms_stiffened", "numpy_rk4_loop_ms", "cpu"):
        assert key in d
    assert d["swing_vm_ms"] > 0
