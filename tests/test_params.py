"""Problem files load into typed, immutable objects, and every defect is named precisely."""

import dataclasses
import math
import shutil

import pytest

from golfswing_ocp.params import ProblemFileError, load_club, load_subject, problems_dir


@pytest.mark.parametrize("name", ["R", "H1", "H2", "H3"])
def test_shipped_subjects_load(name):
    s = load_subject(name)
    assert s.name == name
    assert s.swing.g0 == 0.0  # the paper's horizontal plane
    assert s.swing.theta0 == pytest.approx(math.radians(120))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.arm.m1 = 1.0  # type: ignore[misc]


def test_golfer_arm_follows_the_uniform_rod_assumption():
    for name, m1, peak in (("H1", 7.0, 25.0), ("H2", 5.0, 20.0), ("H3", 3.0, 17.0)):
        s = load_subject(name)
        assert s.arm.m1 == m1 and s.torque.peak == peak
        assert s.arm.J1 == pytest.approx(m1 * 0.3**2 / 3)
        assert s.arm.l1 == pytest.approx(0.15)


def test_robot_table_1():
    s = load_subject("R")
    assert (s.arm.m1, s.arm.J1, s.arm.a1) == (3.779, 0.082, 0.3)
    c = s.club
    assert c.EI == pytest.approx(7.0e10 * 6.75e-11)
    assert (c.m2, c.J2, c.a2, c.rho, c.a3, c.mR, c.JR, c.R) == (
        0.603,
        6.40e-4,
        0.108,
        0.242,
        0.5,
        0.06,
        6.89e-6,
        0.007,
    )
    assert c.d == (0.269, 0.490) and s.wrist.c == 0.033 and c.ms == 0.2


def test_trapezoid_torque():
    tau = load_subject("H1").torque
    assert tau(0.0) == 0 and tau(0.06) == pytest.approx(12.5)
    assert tau(0.15) == 25.0 and tau(0.23) == pytest.approx(12.5) and tau(0.3) == 0.0


@pytest.fixture
def copy_of(tmp_path):
    """Copy a shipped subject and its club into tmp_path and apply a text edit."""

    def make(name, old, new, file=None):
        for f in (f"{name}.toml", "club_robot.toml"):
            shutil.copy(problems_dir() / f, tmp_path / f)
        target = tmp_path / (file or f"{name}.toml")
        text = target.read_text()
        assert old in text, f"test setup: {old!r} not in {target.name}"
        target.write_text(text.replace(old, new, 1))
        return tmp_path / f"{name}.toml", target

    return make


def _line(path, needle):
    lines = path.read_text().splitlines()
    return next(i for i, ln in enumerate(lines, 1) if ln.split("#")[0].strip() == needle.strip())


@pytest.mark.parametrize(
    ("old", "new", "key", "message"),
    [
        ("mass_kg = 7.0", "mass_kg = -7.0", "arm.mass_kg", "must be positive"),
        ("mass_kg = 7.0", "mass_kg = nan", "arm.mass_kg", "must be finite"),
        ("mass_kg = 7.0", 'mass_kg = "heavy"', "arm.mass_kg", "must be a number"),
        ("length_m = 0.3", "length_m = 0.0", "arm.length_m", "must be positive"),
        ("peak_n_m = 25.0", "peak_n_m = 25.0\nspeed = 3", "torque.speed", "unknown key"),
        ('profile = "trapezoid"', 'profile = "sine"', "torque.profile", "must be one of"),
    ],
)
def test_bad_subject_values_name_file_line_and_key(copy_of, old, new, key, message):
    path, edited = copy_of("H1", old, new)
    with pytest.raises(ProblemFileError, match=message) as err:
        load_subject(path)
    assert err.value.key == key and err.value.path == path
    assert err.value.line == _line(edited, new.splitlines()[-1])
    assert str(path) in str(err.value) and key in str(err.value)


def test_missing_key_is_named(copy_of):
    path, _ = copy_of("H1", "damping_n_m_s_rad = 0.033", "")
    with pytest.raises(ProblemFileError, match="missing key") as err:
        load_subject(path)
    assert err.value.key == "wrist.damping_n_m_s_rad"


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("mass_kg = 0.06", "mass_kg = 0", "head.mass_kg"),
        ("inertia_kg_m2 = 6.40e-4", "inertia_kg_m2 = -1e-4", "grip.inertia_kg_m2"),
        ("length_m = 0.5", "length_m = inf", "shaft.length_m"),
        (
            "mode_damping_n_s_m = [0.269, 0.490]",
            "mode_damping_n_s_m = [0.269]",
            "shaft.mode_damping_n_s_m",
        ),
    ],
)
def test_bad_club_values_are_named(copy_of, old, new, key):
    _, club = copy_of("H1", old, new, file="club_robot.toml")
    with pytest.raises(ProblemFileError) as err:
        load_club(club)
    assert err.value.key == key and err.value.line == _line(club, new)


def test_invalid_toml_reports_the_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nkind = robot\n')
    with pytest.raises(ProblemFileError, match="not valid TOML") as err:
        load_subject(bad)
    assert err.value.line == 2


def test_unknown_subject_name():
    with pytest.raises(ProblemFileError, match="no such problem file"):
        load_subject("H9")
