"""Shipped problems and logs are found by name from any folder (issue 23 §4), and listed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import REPO

from golfswing_ocp.cli import main
from golfswing_ocp.cli.listing import _CHOICES
from golfswing_ocp.errors import InputError
from golfswing_ocp.logs import LogError, read_log
from golfswing_ocp.ocp.problem import load_problem
from golfswing_ocp.params import find_problem
from golfswing_ocp.shipped import CATEGORIES, find_log, problems_dir, shipped_files
from golfswing_ocp.sweep import load_sweep


def test_every_shipped_file_is_listed_once_under_a_unique_name() -> None:
    listed = [path for c in CATEGORIES for path in shipped_files(c).values()]
    tomls = sorted(problems_dir().rglob("*.toml"))
    logs = sorted(p for p in (REPO / "data").rglob("*.csv"))
    # an independent walk of the trees: nothing shipped is left out of `golfswing list`
    assert sorted(listed) == sorted(p.resolve() for p in [*tomls, *logs])
    names = [path.stem for path in listed]
    assert len(names) == len(set(names)), "a name must not pick one of two shipped files"
    assert _CHOICES == tuple(CATEGORIES)


def test_problems_and_sweeps_load_by_name_from_another_folder(workdir: Path) -> None:
    assert not (workdir / "R_max_head_speed.toml").exists()
    problem = load_problem("R_max_head_speed")
    assert problem.name == "R_max_head_speed" and problem.subject.name == "R"
    assert load_problem("R_max_head_speed.toml").name == "R_max_head_speed"
    assert load_sweep("demo").name == "demo"
    assert find_problem("identify_swing") == REPO / "problems" / "identify_swing.toml"


def test_a_file_here_wins_over_a_shipped_one_of_the_same_name(workdir: Path) -> None:
    (workdir / "swing_R_noisy.csv").write_text("not a log\n", encoding="utf-8")
    assert find_log("swing_R_noisy.csv") == Path("swing_R_noisy.csv")
    with pytest.raises(LogError):
        read_log(find_log("swing_R_noisy.csv"))


def test_a_path_with_a_folder_is_never_replaced_by_a_shipped_file(workdir: Path) -> None:
    assert find_log("elsewhere/swing_R_noisy.csv") == Path("elsewhere/swing_R_noisy.csv")
    with pytest.raises(InputError, match="elsewhere"):
        load_problem("elsewhere/R_max_head_speed.toml")


def test_logs_by_name_and_an_unknown_name(workdir: Path) -> None:
    log = read_log(find_log("swing_R_noisy"))
    assert log.kind == "swing" and log.t.size > 100
    assert read_log(find_log("emptybox5cm_1.csv")).kind == "ringdown"
    with pytest.raises(InputError, match=r"no_such_log.*shipped logs are .*swing_R_noisy"):
        find_log("no_such_log")


def test_golfswing_list_json_and_text(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert list(doc) == list(CATEGORIES)
    assert doc["problems"]["R_max_head_speed"]["about"].startswith("Robot R: maximum head speed")
    assert doc["logs"]["swing_R_noisy"]["about"] == "swing log of R"
    assert main(["list", "sweeps"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("sweeps:") and "population" in out
    assert main(["list", "nonsense"]) == 2
    assert "invalid choice" in capsys.readouterr().err


def test_ringdown_cli_takes_a_shipped_log_by_name(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["ringdown", "emptybox5cm_1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frequencies_hz"][0] == pytest.approx(3.9185, abs=5e-4)  # as the README quotes


def test_every_settings_reader_names_a_file_of_another_kind(workdir: Path) -> None:
    from golfswing_ocp.codegen import load_codegen_config
    from golfswing_ocp.impedance import load_impedance_config
    from golfswing_ocp.params import load_club
    from golfswing_ocp.ringdown import load_ringdown_settings

    assert load_club("club_robot").name == "robot club"  # a club by its name, as subjects
    for reader, wrong, what in [
        (load_impedance_config, "H1", "an impedance settings file"),
        (load_codegen_config, "impedance_R", "a codegen target file"),
        (load_ringdown_settings, "club_robot", "an identification settings file"),
        (load_club, "R_max_head_speed", "a club file"),
    ]:
        with pytest.raises(InputError, match=f"this is .*, not {what}"):
            reader(wrong)


def test_a_missing_path_is_not_replaced_by_the_shipped_file_of_its_name(workdir: Path) -> None:
    from golfswing_ocp.params import load_subject

    with pytest.raises(InputError, match=r"elsewhere/H1\.toml.*does not exist"):
        load_subject("elsewhere/H1.toml")
