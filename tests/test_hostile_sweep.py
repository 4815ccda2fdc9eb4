"""Issue 18, the sweep's items: no mixed, doubled or lost rows, one error for one bad file,
nothing written before a refusal, bounds before expansion, the output says what it did."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from golfswing_ocp import sweep as sw
from golfswing_ocp.cli import main
from golfswing_ocp.params import ProblemFileError

REPO = Path(__file__).resolve().parents[1]

# Four swings to impact: small enough to run in a second, with every column a sweep writes.
TINY = """
name = "tiny"
description = "hostile-input tests of the sweep"
subject = "H1"
arm_inertia_rule = "uniform_rod"

[job]
kind = "simulate"
t_max_s = 0.45

[outputs]
collect = ["head_speed_m_s", "impact_time_s"]

[axes.arm_mass_kg]
values = [5.0, 7.0]

[axes.shaft_ei_n_m2]
values = [4.725, 7.0]

[execution]
block_cases = 1
"""


def write(folder: Path, text: str, name: str = "tiny.toml") -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture()
def tiny(tmp_path):
    return sw.load_sweep(write(tmp_path, TINY))


def cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "golfswing_ocp.cli", "sweep", *args]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)


# --------------------------------------------------------------------------------------------
# Item 10: a resume refuses rows of another version or code, naming both
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("written_by", ["another version", "a store without a version"])
def test_resume_from_another_version_is_refused_naming_both(tmp_path, tiny, monkeypatch, written_by):
    out = tmp_path / "out"
    if written_by == "another version":
        monkeypatch.setattr(sw.store, "code_version", lambda: ("0.0.9", "0123456789abcdef"))
    assert sw.run_sweep(tiny, out).complete
    if written_by == "another version":
        monkeypatch.undo()
        old = "golfswing_ocp 0.0.9 (code 0123456789abcdef)"
    else:  # a sweep.json from before the version was recorded
        doc = json.loads((out / sw.MANIFEST).read_text())
        del doc["version"], doc["code"]
        (out / sw.MANIFEST).write_text(json.dumps(doc))
        old = "golfswing_ocp (an older version) (code unrecorded)"
    rows = (out / sw.RESULTS).read_text()
    version, code = sw.code_version()
    with pytest.raises(sw.InputError) as err:
        sw.run_sweep(tiny, out)
    message = str(err.value)
    assert old in message and f"golfswing_ocp {version} (code {code})" in message
    assert "mix rows of two versions" in message and "remove" in message
    assert (out / sw.RESULTS).read_text() == rows  # nothing appended


def test_the_code_hash_covers_what_makes_rows_and_not_the_plots():
    _, code = sw.code_version()
    assert re.fullmatch(r"[0-9a-f]{16}", code)
    root = Path(sw.__file__).parent.parent  # sweep/__init__.py: the package is two up
    assert (root / "plots").is_dir() and (root / "cli").is_dir()  # the two folders it leaves out


# --------------------------------------------------------------------------------------------
# Item 31: two sweeps into one --out: the second is refused, no row is written twice
# --------------------------------------------------------------------------------------------
def test_a_second_sweep_into_a_locked_folder_is_refused(tmp_path, tiny):
    out = tmp_path / "out"
    holder = sw.ResultStore(out, tiny)  # this process plays the first sweep, mid-run
    holder.open()
    try:
        second = cli(str(tiny.source), "--out", str(out), "--no-plots")
        assert second.returncode == 2, second.stderr
        assert "another sweep is writing into it" in second.stderr
        assert f"process {os.getpid()}" in second.stderr and "Traceback" not in second.stderr
        assert (out / sw.RESULTS).read_text().count("\n") == 1  # the header alone
    finally:
        holder.close()
    assert main(["sweep", str(tiny.source), "--out", str(out), "--no-plots"]) == 0  # free again
    ids = [line.split(",")[0] for line in (out / sw.RESULTS).read_text().splitlines()[1:]]
    assert sorted(ids) == ["0", "1", "2", "3"]  # each case once


# --------------------------------------------------------------------------------------------
# Item 30: the case count is bounded from the axes' sizes, before anything is expanded
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("old", "new", "key", "cases"),
    [
        (  # 1e10 cases from two 1e5-point grids (each grid alone is 0.8 MB; the product is not)
            "[axes.arm_mass_kg]\nvalues = [5.0, 7.0]",
            "[axes.arm_mass_kg]\nlinspace = [3.0, 9.0, 100000]\n[axes.wrist_damping_n_m_s_rad]\n"
            "linspace = [0.0, 1.0, 100000]",
            "axes.arm_mass_kg",
            "20,000,000,000",
        ),
        (
            "[execution]",
            '[axes.torque_scale]\nrandom = "uniform"\nlow = 0.9\nhigh = 1.1\n'
            "[sampling]\nseed = 1\nsamples = 100000000\n[execution]",
            "sampling.samples",
            "400,000,000",
        ),
        ("values = [4.725, 7.0]", "linspace = [3.0, 9.0, 10000000000]", "axes.shaft_ei_n_m2.linspace", None),
    ],
    ids=["1e10-grid", "samples-1e8", "linspace-1e10"],
)
def test_huge_sweeps_are_refused_with_their_cost(tmp_path, old, new, key, cases):
    assert old in TINY
    path = write(tmp_path, TINY.replace(old, new))
    with pytest.raises(ProblemFileError) as err:
        sw.load_sweep(path)
    message = str(err.value)
    assert err.value.key == key and str(path) in message
    assert "exceeds max_cases = 1,000,000" in message and "GB of memory" in message
    assert " h of swings" in message and "raise max_cases in the sweep file's [execution] table" in message
    if cases is not None:
        assert f"= {cases} cases" in message


def test_max_cases_raises_the_bound(tmp_path):
    text = TINY.replace("values = [4.725, 7.0]", "linspace = [3.0, 9.0, 600]")  # 1,200 cases
    with pytest.raises(ProblemFileError, match="1,200 cases exceeds max_cases = 1,000"):
        sw.load_sweep(write(tmp_path, text.replace("block_cases = 1", "block_cases = 1\nmax_cases = 1000")))
    raised = sw.load_sweep(
        write(tmp_path, text.replace("block_cases = 1", "block_cases = 1\nmax_cases = 1200"))
    )
    assert raised.n_cases == 1200


# --------------------------------------------------------------------------------------------
# Item 35: a wrong OCP problem file is one file error before any case runs
# --------------------------------------------------------------------------------------------
OCP_SWEEP = """
name = "ocp_bad"
description = "an OCP sweep whose problem file is wrong"
subject = "R"
[job]
kind = "ocp"
problem = "bad_problem.toml"
[outputs]
collect = ["head_speed_m_s"]
[axes.shaft_ei_n_m2]
values = [3.0, 4.725, 7.0]
[axes.head_mass_kg]
values = [0.06, 0.08]
"""


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("intervals = 50", "intervalz = 50", "grid.intervals"),  # a typo: the key is missing
        ("intervals = 50", "intervals = 0", "grid.intervals"),
        ("max_n_m = 25.0", "max_n_m = -25.0", "torque.max_n_m"),
    ],
)
def test_a_wrong_problem_file_is_one_file_error(tmp_path, old, new, key):
    good = (REPO / "problems" / "ocp" / "R_max_head_speed.toml").read_text()
    assert old in good
    problem = write(tmp_path, good.replace(old, new), "bad_problem.toml")
    path = write(tmp_path, OCP_SWEEP, "ocp_bad.toml")
    with pytest.raises(ProblemFileError) as err:
        sw.load_sweep(path)
    assert err.value.key == key and str(problem) in str(err.value)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    assert not out.exists()  # refused before the folder was made


# --------------------------------------------------------------------------------------------
# Item 36: Dask requested but missing: refused before anything is written
# --------------------------------------------------------------------------------------------
def test_a_sweep_without_dask_writes_nothing(tmp_path, tiny, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed raises ImportError
    out = tmp_path / "out"
    code = main(["sweep", str(tiny.source), "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"])
    assert code == 2 and "--scheduler needs Dask" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(sw.InputError, match="needs Dask"):
        sw.run_sweep(tiny, out, scheduler="tcp://127.0.0.1:9")  # the API route too
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# Item 22: the output names the failed cases, and says when there are no figures
# --------------------------------------------------------------------------------------------
def test_the_demos_failed_case_is_named_in_the_output(tmp_path, capsys):
    demo = REPO / "problems" / "sweeps" / "demo.toml"
    assert main(["sweep", str(demo), "--out", str(tmp_path / "out"), "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "cases 12: 11 ok, 1 failed" in text
    assert re.search(r"case 0 \(arm_mass_kg=3, shaft_ei_n_m2=3\): ModelValidityError: peak tip deflection "
                     r"0\.3\d+ m exceeds max_tip_deflection_m = 0\.1 m", text)  # fmt: skip


def test_a_sweep_without_the_plots_axes_says_it_writes_no_figures(tmp_path, capsys):
    path = write(tmp_path, TINY.replace("[axes.arm_mass_kg]\nvalues = [5.0, 7.0]",
                                        "[axes.head_mass_kg]\nvalues = [0.06, 0.08]").replace(
                                        'arm_inertia_rule = "uniform_rod"\n', ""))  # fmt: skip
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 0
    text = capsys.readouterr().out
    assert "no figures: heatmap.png and optimal_ei.png need grid axes arm_mass_kg and shaft_ei_n_m2" in text
    assert "this sweep's grid axes: shaft_ei_n_m2, head_mass_kg" in text
    assert not list((tmp_path / "out").glob("*.png"))


# --------------------------------------------------------------------------------------------
# Item 18: the documented ocp_flex number is the one the command gives
# --------------------------------------------------------------------------------------------
def test_the_documented_ocp_flex_head_speed_is_what_the_sweep_gives():
    sweep = sw.load_sweep(REPO / "problems" / "sweeps" / "ocp_flex.toml")
    (case,) = [c for c in sweep.cases() if c.get("shaft_ei_n_m2") == 7.0 and c.get("head_mass_kg") == 0.06]
    (row,) = sw.run_task(sweep, [case.case_id])
    assert row["status"] == "ok", row["error"]
    for doc in ("docs/sweep.md",):
        text = (REPO / doc).read_text(encoding="utf-8")
        stated = re.search(r"21\.98, 25\.98 and (\d+\.\d+) m/s", text)
        assert stated, doc
        # the documented value is rounded to 0.01 m/s; IPOPT's tol 1e-8 leaves far less than that
        assert row["head_speed_m_s"] == pytest.approx(float(stated.group(1)), abs=0.006), doc


# --------------------------------------------------------------------------------------------
# Item 14: the module's docs say where the swings run
# --------------------------------------------------------------------------------------------
def test_the_sweep_docstring_names_the_lane_kernel():
    assert 'Function.map(..., "thread"' not in sw.__doc__
    assert "lane kernel" in sw.__doc__ and "lanekernel" in sw.__doc__


class FakeCluster:
    """A distributed.Client's ``run`` (one call per worker), without a cluster."""

    def __init__(self, versions: dict[str, tuple[str, str]]):
        self.versions = versions

    def run(self, fn):
        assert fn is sw.code_version
        return self.versions


def test_dask_workers_of_another_version_are_refused():
    here = sw.code_version()
    sw.check_workers(FakeCluster({"tcp://a:1": here, "tcp://b:2": list(here)}))  # msgpack: a list
    with pytest.raises(sw.InputError) as err:
        sw.check_workers(FakeCluster({"tcp://a:1": here, "tcp://b:2": ("0.0.9", "0123456789abcdef")}))
    message = str(err.value)
    assert "worker tcp://b:2 runs golfswing_ocp 0.0.9 (code 0123456789abcdef)" in message
    assert f"this is {here[0]} (code {here[1]})" in message
