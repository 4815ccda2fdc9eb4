"""Hostile inputs of the identification, its logs and sensors (issue 18, items 13, 14, 17, 20,
28, 30, 34, 35): each is refused before any work with a message that names the real cause, the
file, and the line and column or key; the shipped logs are rewritten only where they change."""

import dataclasses
import json
import os
import re
import runpy
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import edited_copy, run_cli

from golfswing_ocp import logs
from golfswing_ocp.cli import main
from golfswing_ocp.errors import InputError
from golfswing_ocp.identify import identify_swing, load_identify_settings
from golfswing_ocp.logs import LogValueError, format_log, read_log
from golfswing_ocp.params import ProblemFileError, load_subject, problems_dir
from golfswing_ocp.sensors import load_sensor_config, sample_swing
from golfswing_ocp.simulate import simulate

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
NOISY = DATA / "swing_R_noisy.csv"


def variant(tmp_path: Path, name: str, columns=None, meta=None) -> Path:
    """The shipped noisy log with some columns or metadata values replaced, written as ``name``."""
    log = read_log(NOISY)
    cols = {k: v.copy() for k, v in log.columns.items()} | (columns or {})
    path = tmp_path / f"{name}.csv"
    path.write_text(format_log(cols, {**log.meta, **(meta or {})}), encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# 14: the public names of logs
# --------------------------------------------------------------------------------------------
def test_logs_all_lists_every_public_function():
    assert {"parse_log", "format_log", "read_log", "write_log"} <= set(logs.__all__)
    assert all(hasattr(logs, name) for name in logs.__all__)


# --------------------------------------------------------------------------------------------
# 13: a swing of another layout at the sensors (issue 20: any layout is sampled, a mismatch named)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "modes, stiffening, layout",
    [(2, True, "8 states (2 modes, stiffened)"), (3, False, "10 states (3 modes, not stiffened)")],
)
def test_sampling_a_swing_of_another_layout_names_both_layouts(modes, stiffening, layout):
    subject = load_subject("R")
    club = dataclasses.replace(
        subject.club, geometric_stiffening=stiffening, modes=modes, d=(subject.club.d + (0.0,))[:modes]
    )
    swing = simulate(dataclasses.replace(subject, club=club))
    paper = simulate(subject)
    cols = sample_swing(swing, load_sensor_config("impedance_R"))
    # the same swing start and torque: the shaft options move the sensed forces, not the angles' start
    assert cols["theta"][0] == sample_swing(paper, load_sensor_config("impedance_R"))["theta"][0]
    assert all(np.all(np.isfinite(v)) for v in cols.values())
    if modes == 2:
        return  # the same 8 states: the stiffened parameters and these states are one model
    mixed = dataclasses.replace(paper, p=swing.p)  # the paper's states, another model's parameters
    with pytest.raises(InputError) as err:
        sample_swing(mixed, load_sensor_config("impedance_R"))
    message = str(err.value)
    assert f"parameter vector is of layout {layout}" in message, message
    assert "states have 8 entries" in message, message


# --------------------------------------------------------------------------------------------
# 28, 34, 35: logs with nothing to identify, or a resolution the data contradict
# --------------------------------------------------------------------------------------------
N_ROWS = read_log(NOISY).n
HOSTILE_LOGS = {
    # name: (columns replaced, metadata replaced, column or key named, words of the message)
    "constant": (
        {k: np.full(N_ROWS, read_log(NOISY)[k][0]) for k in ("theta", "beta", "tau1", "Fn", "TX", "TY")},
        {}, "column 'tau1'", "torque column is all zero",
    ),
    "zero_torque": ({"tau1": np.zeros(N_ROWS)}, {}, "column 'tau1'", "no excitation"),
    "arm_never_moves": (
        {"theta": np.full(N_ROWS, 2.0), "tau1": np.ones(N_ROWS)}, {}, "column 'theta'", "arm never moved",
    ),
    "club_on_stopper": ({"beta": np.full(N_ROWS, np.pi / 2)}, {}, "column 'beta'", "never left its stopper"),
    "dead_force_sensor": ({"TX": np.zeros(N_ROWS)}, {}, "column 'TX'", "not connected"),
    "coarse_theta_count": (
        {}, {"theta_counts_per_rev": "0.5"}, "line 7, key 'theta_counts_per_rev'", "about 51,200 counts/rev",
    ),
    "coarse_beta_count": (
        {}, {"beta_counts_per_rev": "0.5"}, "line 8, key 'beta_counts_per_rev'", "about 9,000 counts/rev",
    ),
    "wrong_theta_count": (
        {}, {"theta_counts_per_rev": "40000"}, "key 'theta_counts_per_rev'", "about 51,200 counts/rev",
    ),
}  # fmt: skip


@pytest.mark.parametrize("name", list(HOSTILE_LOGS))
def test_log_with_nothing_to_identify_is_refused_before_the_fit(tmp_path, name):
    columns, meta, where, words = HOSTILE_LOGS[name]
    path = variant(tmp_path, name, columns, meta)
    with pytest.raises(LogValueError) as err:
        identify_swing(read_log(path), load_identify_settings())
    message = str(err.value)
    assert message.startswith(str(path)) and where in message and words in message, message
    assert "subject" not in message.split(":", 1)[0], message  # not blamed on the subject


def test_constant_log_json_is_one_document_with_no_lapack_lines(tmp_path):
    """The constant log once made LAPACK print DLASCL errors on stdout ahead of the JSON."""
    columns, meta, _, words = HOSTILE_LOGS["constant"]
    proc = run_cli("identify", variant(tmp_path, "constant", columns, meta), "--json", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert words in json.loads(proc.stdout)["error"]
    assert "DLASCL" not in proc.stdout + proc.stderr and "Traceback" not in proc.stderr


# --------------------------------------------------------------------------------------------
# 30: size guards
# --------------------------------------------------------------------------------------------
def test_log_beyond_max_samples_is_refused_with_its_cost(tmp_path):
    settings = load_identify_settings()
    n = settings.max_samples + 1
    log = read_log(NOISY)
    t = np.arange(n) / log.sample_rate_hz
    reps = -(-n // log.n)
    columns = {k: np.tile(v, reps)[:n] for k, v in log.columns.items()} | {"t": t}
    path = tmp_path / "long.csv"
    path.write_text(format_log(columns, dict(log.meta)), encoding="utf-8")
    with pytest.raises(LogValueError) as err:
        identify_swing(read_log(path), settings)
    message = str(err.value)
    assert f"line {read_log(path).header_line + 1 + settings.max_samples}, column 't'" in message
    assert f"{n:,} samples, more than [fit] max_samples" in message and "about" in message, message


def test_absurd_substeps_are_refused_with_the_key_and_how_to_raise_the_bound(tmp_path, capsys):
    path = edited_copy(
        problems_dir() / "identify_swing.toml", tmp_path / "fine.toml",
        ("substeps_per_sample = 10 ", "substeps_per_sample = 100000 "),
    )  # fmt: skip
    with pytest.raises(ProblemFileError) as err:
        load_identify_settings(path)
    message = str(err.value)
    assert "substeps_per_sample" in message and "max_substeps_per_sample" in message, message
    assert re.search(r"line \d+", message), message
    in_code = dataclasses.replace(load_identify_settings(), substeps=100000)
    with pytest.raises(InputError, match="max_substeps_per_sample"):
        identify_swing(read_log(NOISY), in_code)
    assert main(["identify", str(NOISY), "--settings", str(path), "--json"]) == 2
    assert "max_substeps_per_sample" in json.loads(capsys.readouterr().out)["error"]


# --------------------------------------------------------------------------------------------
# 20: regenerating the shipped logs
# --------------------------------------------------------------------------------------------
def test_regenerate_writes_only_logs_that_differ_beyond_round_off(tmp_path, capsys):
    """Another CPU's last digits (here 2e-14 relative on every force value) leave a log
    untouched; a missing log, or one changed beyond the tolerance, is written."""
    data = tmp_path / "data"
    data.mkdir()
    exact = data / "swing_R_noise_free.csv"
    shutil.copy(DATA / exact.name, exact)
    noisy = read_log(NOISY)
    roundoff = {k: v * (1 + 2e-14) if k in ("Fn", "TX", "TY") else v for k, v in noisy.columns.items()}
    other_cpu = data / NOISY.name
    other_cpu.write_text(format_log(roundoff, dict(noisy.meta)), encoding="utf-8")
    angles = read_log(DATA / "swing_R_angles_only.csv")
    tau = angles.columns["tau1"].copy()
    tau[50] += 1e-3
    changed = data / "swing_R_angles_only.csv"
    changed.write_text(format_log(angles.columns | {"tau1": tau}, dict(angles.meta)), encoding="utf-8")
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in data.iterdir()}
    for p in data.iterdir():  # an mtime in the past, so a rewrite shows whatever the clock's grain
        os.utime(p, ns=(before[p.name][1] - 10**9, before[p.name][1] - 10**9))
    script = runpy.run_path(str(DATA / "regenerate.py"))
    assert script["main"]([], directory=data) == 0
    out = capsys.readouterr().out
    for p in (exact, other_cpu):
        assert p.read_bytes() == before[p.name][0] and p.stat().st_mtime_ns == before[p.name][1] - 10**9
        assert f"unchanged: data/{p.name}" in out
    for name in (changed.name, "ringdown_R_synthetic.csv"):  # rewritten: the shipped log again
        assert script["differences"](read_log(DATA / name), read_log(data / name)) == []
    assert "wrote data/swing_R_angles_only.csv (column 'tau1'" in out
    assert "wrote data/ringdown_R_synthetic.csv (missing)" in out


# --------------------------------------------------------------------------------------------
# 17: the documented SIL identification is what its command prints
# --------------------------------------------------------------------------------------------
SIL_COMMAND = "`golfswing codegen H1 --out gs --build; gs/gs_sil --log sil.csv; golfswing identify sil.csv`"
QUOTED = re.compile(
    r"c (\S+) \[(\S+),\s+(\S+)\], d1 (\S+)\s+\[(\S+),\s+(\S+)\] and d2 (\S+) \[(\S+),\s+(\S+)\]", re.S
)


def quoted_sil_fit(path: Path) -> list[float]:
    """c, d1, d2 and their intervals as ``path`` quotes them for the documented SIL command."""
    text = path.read_text(encoding="utf-8")
    after = text[text.index(SIL_COMMAND) :]
    assert "angle_quantiser: floor" in after[:400], f"{path.name} must say the log states floor"
    return [float(v) for v in QUOTED.search(after[:800]).groups()]


def test_readme_and_docs_quote_what_the_sil_command_prints(tmp_path):
    """One log (the C loop's 450 ticks), one command, one set of numbers in every document.
    Needs a C compiler; the build is the cached one of the codegen tests."""
    import subprocess

    from golfswing_ocp.cbuild import CompilerMissing
    from golfswing_ocp.codegen import cached_build

    quoted = quoted_sil_fit(REPO / "docs" / "identify.md")  # the one document that quotes it
    try:
        built = cached_build(load_subject("H1"), load_subject("R"))
    except CompilerMissing as exc:
        pytest.skip(str(exc))
    log_path = tmp_path / "sil.csv"
    subprocess.run([str(built.sil), "--log", str(log_path)], cwd=tmp_path, check=True, capture_output=True)
    log = read_log(log_path)
    assert log.angle_quantiser == "floor" and log.n == 450
    fit = identify_swing(log, load_identify_settings())
    got = [v for k in ("c", "d1", "d2") for v in (fit.fit_values[k], *fit.ci95[k])]
    # the documents print 6 significant digits; 1e-4 leaves room for another CPU's round-off
    np.testing.assert_allclose(got, quoted, rtol=1e-4)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy's, on the singular fit it stops
def test_a_non_finite_fit_stops_before_lapack_prints(tmp_path, monkeypatch, capfd):
    """Behind the refusal above, the engine's own guard: with the pre-fit check switched off,
    the constant log's singular fit is still an InputError, and LAPACK prints nothing on the
    process's stdout or stderr (capfd reads the file descriptors, where Fortran writes)."""
    import golfswing_ocp.identify as identify

    monkeypatch.setattr(identify, "_check_excitation", lambda log, setup: None, raising=False)
    columns, meta, _, _ = HOSTILE_LOGS["constant"]
    with pytest.raises(InputError, match="failed numerically"):
        identify_swing(read_log(variant(tmp_path, "constant", columns, meta)), load_identify_settings())
    out, err = capfd.readouterr()
    assert "DLASCL" not in out + err


# --------------------------------------------------------------------------------------------
# 35: a log argument that is not a file is named for what it is (a device was read for ever)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["identify", "ringdown"])
@pytest.mark.parametrize(("path", "match"), [("/dev/zero", "not a regular file"), (".", "is a directory")])
def test_a_log_that_is_not_a_file_is_named_for_what_it_is(command, path, match):
    proc = run_cli(command, path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and match in proc.stderr, proc.stderr
