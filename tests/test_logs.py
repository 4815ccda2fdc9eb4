"""golfswing-log/1: round trip, and every defect of SPEC section 6 gets its own, precise error."""

import math

import numpy as np
import pytest

from golfswing_ocp import logs
from golfswing_ocp.logs import read_log, write_log

HEADER = """# format: golfswing-log/1
# kind: swing
# subject: R
# sample_rate_hz: 1000
# b_m: 0.03
# ms_kg: 0.2
t,theta,beta,tau1,Fn
"""
ROWS = ["0.000,2.0,1.5,0.0,1.0", "0.001,2.1,1.5,0.5,2.0", "0.002,2.2,1.4,1.0,3.0"]
FIRST_ROW_LINE = 8  # the header is line 7


def write(tmp_path, text, name="log.csv"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def good_text():
    return HEADER + "\n".join(ROWS) + "\n"


def test_good_log_reads(tmp_path):
    log = read_log(write(tmp_path, good_text()))
    assert log.kind == "swing" and log.subject == "R" and log.n == 3
    assert log.sample_rate_hz == 1000.0
    np.testing.assert_array_equal(log["Fn"], [1.0, 2.0, 3.0])
    assert log.meta_lines["subject"] == 3


def test_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(50) / 1000.0
    cols = {"t": t, "theta": rng.normal(size=50), "beta": rng.normal(size=50), "tau1": rng.normal(size=50)}
    log = write_log(tmp_path / "x.csv", cols, {"subject": "R", "sample_rate_hz": 1000.0, "note": "a: b"})
    again = read_log(tmp_path / "x.csv")
    for k, v in cols.items():
        np.testing.assert_array_equal(again[k], v)  # bit for bit: repr round-trips on any IEEE machine
    assert again.meta["note"] == "a: b" and log.meta == again.meta


def test_writer_refuses_what_the_reader_refuses(tmp_path):
    cols = {
        "t": np.array([0.0, 0.001, 0.001]),
        "theta": np.zeros(3),
        "beta": np.zeros(3),
        "tau1": np.zeros(3),
    }
    with pytest.raises(logs.LogTimeOrderError):
        write_log(tmp_path / "x.csv", cols, {"subject": "R", "sample_rate_hz": 1000.0})
    assert not (tmp_path / "x.csv").exists()


def sub(old, new):
    return good_text().replace(old, new)


E = logs
R0 = FIRST_ROW_LINE
NO_TAU = (
    HEADER.replace(",tau1,", ",")
    + "\n".join(",".join(r.split(",")[:3] + r.split(",")[4:]) for r in ROWS)
    + "\n"
)


def row(i, text):
    rows = list(ROWS)
    rows[i] = text
    return HEADER + "\n".join(rows) + "\n"


# (name, text, error class, line, column, key)
CASES = [
    ("no format line", sub("# format: golfswing-log/1\n", ""), E.LogHeaderError, 1, None, None),
    ("other format", sub("golfswing-log/1", "golfswing-log/2"), E.LogHeaderError, 1, None, "format"),
    ("bad metadata line", sub("# kind: swing", "# kind swing"), E.LogMetadataError, 2, None, None),
    ("repeated key", sub("# b_m: 0.03", "# subject: R"), E.LogDuplicateError, 5, None, "subject"),
    ("missing subject", sub("# subject: R\n", ""), E.LogKeyError, None, None, "subject"),
    ("missing rate", sub("# sample_rate_hz: 1000\n", ""), E.LogKeyError, None, None, "sample_rate_hz"),
    ("rate not a number", sub(": 1000", ": 1 kHz"), E.LogValueError, 4, None, "sample_rate_hz"),
    ("unknown kind", sub("kind: swing", "kind: putt"), E.LogValueError, 2, None, "kind"),
    ("nonuniform swing", sub(": 1000", ": nonuniform"), E.LogValueError, 4, None, "sample_rate_hz"),
    ("missing b_m", sub("# b_m: 0.03\n", ""), E.LogKeyError, None, None, "b_m"),
    ("bad tau1 sampling", sub("# b_m", "# tau1_sampling: x\n# b_m"), E.LogValueError, 5, None,
     "tau1_sampling"),
    ("missing column", NO_TAU, E.LogColumnError, 7, "tau1", None),
    ("unknown column", sub(",Fn\n", ",Fz\n"), E.LogColumnError, 7, "Fz", None),
    ("repeated column", sub(",Fn\n", ",theta\n"), E.LogDuplicateError, 7, "theta", None),
    ("unit in name", sub("t,theta,", "t,theta_deg,"), E.LogUnitError, 7, "theta_deg", None),
    ("unit in brackets", sub("t,theta,", "t,theta [deg],"), E.LogUnitError, 7, "theta [deg]", None),
    ("declared unit", sub("# b_m", "# beta_unit: deg\n# b_m"), E.LogUnitError, 5, None, "beta_unit"),
    ("non-number", row(1, "0.001,2.1,abc,0.5,2.0"), E.LogNumberError, R0 + 1, "beta", None),
    ("empty field", row(1, "0.001,2.1,,0.5,2.0"), E.LogNumberError, R0 + 1, "beta", None),
    ("NaN", row(2, "0.002,nan,1.4,1.0,3.0"), E.LogNaNError, R0 + 2, "theta", None),
    ("infinity", row(0, "0.000,2.0,1.5,0.0,inf"), E.LogNaNError, R0, "Fn", None),
    ("short row", row(1, "0.001,2.1,1.5,0.5"), E.LogRaggedRowError, R0 + 1, None, None),
    ("long row", row(1, "0.001,2.1,1.5,0.5,2.0,7"), E.LogRaggedRowError, R0 + 1, None, None),
    ("blank line inside", row(1, ""), E.LogRaggedRowError, R0 + 1, None, None),
    ("time repeats", row(1, "0.000,2.1,1.5,0.5,2.0"), E.LogTimeOrderError, R0 + 1, "t", None),
    ("time goes back", row(2, "0.0005,2.2,1.4,1.0,3.0"), E.LogTimeOrderError, R0 + 2, "t", None),
    ("time off the rate", row(2, "0.003,2.2,1.4,1.0,3.0"), E.LogSampleRateError, R0 + 2, "t", None),
    ("no rows", HEADER, E.LogEmptyError, None, None, None),
]  # fmt: skip


@pytest.mark.parametrize(("name", "text", "cls", "line", "column", "key"), CASES, ids=[c[0] for c in CASES])
def test_each_defect_has_its_own_error(tmp_path, name, text, cls, line, column, key):
    path = write(tmp_path, text, "defect.csv")
    with pytest.raises(cls) as info:
        read_log(path)
    err = info.value
    assert type(err) is cls, f"{name}: got {type(err).__name__}"
    assert isinstance(err, logs.InputError) if hasattr(logs, "InputError") else True
    msg = str(err)
    assert "defect.csv" in msg
    if line is not None:
        assert err.line == line and f"line {line}" in msg
    if column is not None:
        assert err.column == column and f"column '{column}'" in msg
    if key is not None:
        assert err.key == key and f"key '{key}'" in msg


def test_error_classes_are_distinct_input_errors():
    from golfswing_ocp.errors import InputError

    classes = {c[2] for c in CASES}
    assert len(classes) >= 12
    assert all(issubclass(c, InputError) for c in classes)


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(logs.LogError, match="cannot read"):
        read_log(tmp_path / "absent.csv")


def test_ringdown_log_may_be_nonuniform_and_keeps_its_signal_unit(tmp_path):
    text = (
        "# format: golfswing-log/1\n# kind: ringdown\n# subject: a beam\n# sample_rate_hz: nonuniform\n"
        "# tip_accel_unit: g, probably\nt,tip_accel\n0.0,1.0\n0.0011,0.5\n0.0019,-0.2\n"
    )
    log = read_log(write(tmp_path, text))
    assert log.sample_rate_hz is None and log.units["tip_accel"] == "g, probably"
    with pytest.raises(logs.LogColumnError, match="needs one of"):
        read_log(write(tmp_path, text.replace("t,tip_accel", "t,theta"), "b.csv"))


def test_declared_si_units_are_accepted(tmp_path):
    text = good_text().replace("# b_m", "# tau1_unit: N m\n# theta_unit: rad\n# b_m")
    log = read_log(write(tmp_path, text))
    assert log.units["tau1"] == "N m" and math.isclose(log["theta"][2], 2.2)
