"""Identification with air drag (issue 21, section 3): a log of a club with [shaft.aero] is fitted
with the drag in the fit's graph, ``cd`` is an unknown like the others, and a fit that leaves the
drag out is biased.

The log is made by a different computation from the fit (the model's RK4 at 1e-5 s, ten times
finer than the fit's step: ``[swing] log_dt_s`` of problems/identify_synthetic.toml), and its
truth (C_d = 1.8, the club file's 1.5 + 20 %) is not the fit's starting point, so a fit that
returns its start, or drops the drag, fails. The fits weight the channels by the noise the log
states (a count / sqrt(12) for the angles, 0.05 N for the forces: the generator's own) and skip
the settings' re-weighting pass, which would re-estimate those sigmas and double the fit's time.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import REPO, edited_copy

from golfswing_ocp.cli import main
from golfswing_ocp.identify import identify_swing, load_identify_settings
from golfswing_ocp.identify_synthetic import load_synthetic_settings, synthetic_log, synthetic_swing_log
from golfswing_ocp.params import load_subject

#: the shipped settings without the re-weighting pass (module docstring)
SETTINGS = replace(load_identify_settings(), reweight_passes=0)

#: the log's drag coefficient: 20 % above club_robot_aero.toml's 1.5, inside the flat plate's
#: 1.2-2.0 of Hoerner (1965) that the club file cites
TRUE_CD = 1.8
#: the benchmark's force noise and shoulder torque (benchmarks/bench_identify_coverage.py)
FORCE_SIGMA_N = 0.05
TORQUE_N_M = 22.0


@pytest.fixture(scope="module")
def drag_log():
    """A noisy, rounded log of R_aero with the synthetic settings' damping truth and C_d = 1.8."""
    cfg = load_synthetic_settings()
    subject = load_subject("R_aero")
    truth = dict(cfg.swing_truth) | {"cd": TRUE_CD}
    sensor = replace(
        cfg.sensor, angle_quantiser="round", force_noise_sigma_n=FORCE_SIGMA_N,
        load_cell_noise_sigma_n=FORCE_SIGMA_N,
    )  # fmt: skip
    torque = subject.torque.scaled(TORQUE_N_M)
    cols, meta = synthetic_swing_log(
        subject, truth, sensor, np.random.default_rng(7), torque=torque, dt=cfg.log_dt
    )
    return synthetic_log(cols, meta), truth


def test_cd_is_recovered_within_its_interval(drag_log):
    """``cd`` and ``c`` fitted together (the damping's d1, d2 at their truth, to keep the fit
    short; cd alone, with c held at the club's 0.033, absorbs c's error: 2.20 [2.15, 2.25]):
    the truth inside the 95 % intervals, both identifiable; cd's interval a few per mille wide
    (measured hi/lo 1.0025), not collapsed to a point."""
    log, truth = drag_log
    settings = SETTINGS.with_params(("c", "cd"))
    fit = identify_swing(log, settings, initial={"c": 0.033, "cd": 1.5}, subject=_with_damping(truth))
    assert fit.converged and not fit.unidentifiable
    for k in ("c", "cd"):
        lo, hi = fit.ci95[k]
        assert lo <= truth[k] <= hi, (k, fit.fit_values[k], fit.ci95[k])
    lo, hi = fit.ci95["cd"]
    assert 1.0 + 1e-5 < hi / lo < 1.05
    assert abs(fit.fit_values["cd"] / TRUE_CD - 1.0) < 0.01
    assert not [w for w in fit.warnings if w["kind"] == "model_misfit"], fit.warnings


def test_a_fit_without_the_drag_is_biased(drag_log):
    """The same log fitted with R_stiffened, the same robot and club without [shaft.aero]: the
    drag's loss goes into the wrist damping, c comes out high and its interval misses the truth
    (measured: 0.088 [0.080, 0.097] against 0.045), and the adequacy check names the misfit of
    the angle channels (measured: every channel's residual sigma beyond 3x its noise)."""
    log, truth = drag_log
    settings = SETTINGS.with_params(("c", "d1", "d2"))
    fit = identify_swing(log, settings, subject=load_subject("R_stiffened"))
    assert fit.subject == "R_stiffened"
    lo, hi = fit.ci95["c"]
    assert fit.fit_values["c"] > truth["c"] and not lo <= truth["c"] <= hi, (fit.fit_values, fit.ci95)
    misfit = {w["channel"] for w in fit.warnings if w["kind"] == "model_misfit"}
    assert {"theta", "beta"} <= misfit, fit.warnings


def test_cd_of_a_drag_free_club_exits_2_naming_the_club(capsys):
    """``--params cd`` on a log of R (club_robot.toml, no [shaft.aero]): exit 2, before any fit,
    with one message naming the club's file and the missing table."""
    assert main(["identify", "swing_R_noisy", "--params", "c,cd"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "club_robot.toml" in captured.err and "has no [shaft.aero]" in captured.err
    assert "Traceback" not in captured.err


def test_cd_in_a_settings_file_names_its_key_and_the_club(tmp_path, capsys):
    """The same refusal for ``[estimate] params`` of a settings file (--settings): the message
    names that file, its line and key, and the log's club."""
    settings = edited_copy(
        REPO / "problems" / "identify_swing.toml", tmp_path / "with_cd.toml",
        ('params = ["c", "d1", "d2"]', 'params = ["c", "d1", "d2", "cd"]'),
    )  # fmt: skip
    assert main(["identify", "swing_R_noisy", "--settings", str(settings)]) == 2
    err = capsys.readouterr().err
    assert f"{settings}, line " in err and "key 'estimate.params'" in err
    assert "club_robot.toml" in err and "has no [shaft.aero]" in err


def _with_damping(truth: dict[str, float]):
    """R_aero with the log's true d1, d2 (the fit of ``c, cd`` holds them at these)."""
    subject = load_subject("R_aero")
    return replace(subject, club=replace(subject.club, d=(truth["d1"], truth["d2"])))
