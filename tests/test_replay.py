"""Issue 19, section 3: an aggressive optimal torque replayed on the stiffened graph and on the
independent chain (tests/chain_model.py), and ``golfswing simulate SUBJECT --torque FILE.csv``.

The torque is R's maximum-head-speed optimum solved on the paper's shaft with shaft damping 0
(tests/data/R_max_head_speed_paper_d0.csv, its header says how it was made). It bends R's shaft
to a 95 mm peak tip deflection, where the default second-order kinematics of the shortening are
0.15 % slow in head speed; with ``[shaft] kinematics = "fourth_order"`` the graph is within 0.02 %.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from chain_model import Chain

from golfswing_ocp.cli import main
from golfswing_ocp.errors import InputError
from golfswing_ocp.logs import read_log
from golfswing_ocp.model import model_for
from golfswing_ocp.params import load_subject
from golfswing_ocp.simulate import simulate
from golfswing_ocp.torque_history import read_torque_history

OPTIMUM = Path(__file__).parent / "data" / "R_max_head_speed_paper_d0.csv"
LOG = Path(__file__).parents[1] / "data" / "swing_R_noise_free.csv"


def undamped(subject, *, stiffening, modes=2, kinematics="second_order"):
    club = dataclasses.replace(subject.club, d=(0.0,) * modes, modes=modes, geometric_stiffening=stiffening,
                               kinematics=kinematics)  # fmt: skip
    return dataclasses.replace(subject, club=club)


@pytest.fixture(scope="module")
def chain_replay():
    """The chain under the optimal torque, converged by Richardson extrapolation from 8 and 16
    segments (error ~ 1/N^2): (impact time, head speed, tip deflection at impact) and the size of
    the extrapolation's correction. About 20 s: the chain is the slow, independent reference."""
    torque = read_torque_history(OPTIMUM).shoulder
    s = undamped(load_subject("R"), stiffening=False)
    coarse, fine = (Chain(s, n, torque=torque).swing(rtol=1e-8) for n in (8, 16))
    a = np.array([coarse.time, coarse.head_speed, coarse.tip_deflection])
    b = np.array([fine.time, fine.head_speed, fine.tip_deflection])
    return b + (b - a) / 3.0, np.abs(b - a) / 3.0, fine.peak_tip_deflection


@pytest.mark.parametrize("kinematics", ["fourth_order", "second_order"])
def test_the_optimum_replayed_on_the_stiffened_graph_matches_the_chain(chain_replay, kinematics):
    """With fourth-order kinematics within 0.05 % in head speed and 0.5 mm in tip deflection at
    impact (issue 19's goal); the default second-order graph misses it (0.145 % slow): that is
    why the option exists."""
    ref, correction, peak = chain_replay
    assert peak > 0.09  # the aggressive regime of the optimum: a 95 mm peak deflection
    assert correction[1] < 6e-4 * ref[1]  # the chain itself converged: its correction < 0.06 %
    s = undamped(load_subject("R"), stiffening=True, kinematics=kinematics)
    r = simulate(s, torque=read_torque_history(OPTIMUM).shoulder)
    y_tip = float(model_for(s).head(r.x[-1], r.p)[3])
    if kinematics == "fourth_order":
        assert abs(r.head_speed / ref[1] - 1) < 5e-4, (r.head_speed, ref[1])
        assert abs(y_tip - ref[2]) < 5e-4, (y_tip, ref[2])
    else:  # measured 0.145 % slow: three times the goal's tolerance, beyond the chain's correction
        assert r.head_speed / ref[1] - 1 < -1e-3, (r.head_speed, ref[1])


TRUER_OPTIMUM = Path(__file__).parent / "data" / "R_stiffened_max_head_speed_d0.csv"


def test_the_truer_shafts_optimum_replayed_on_the_chain_matches_the_ocps_own_model():
    """Issue 19's replay: the OCP's optimum computed on the truer (stiffened, second-order) shaft
    itself, shaft damping 0, agrees with the chain within 0.05 % in head speed and 0.5 mm in tip
    deflection at impact (measured 0.007 % and 0.46 mm): the stiffened optimum bends the tip
    61 mm, not the paper optimum's 95 mm, where the second-order kinematics still hold."""
    torque = read_torque_history(TRUER_OPTIMUM).shoulder
    s = undamped(load_subject("R"), stiffening=False)
    coarse, fine = (Chain(s, n, torque=torque).swing(rtol=1e-8) for n in (8, 16))
    a = np.array([coarse.head_speed, coarse.tip_deflection])
    b = np.array([fine.head_speed, fine.tip_deflection])
    ref = b + (b - a) / 3.0  # Richardson: the chain's error ~ 1/N^2
    assert abs(b[0] - a[0]) / 3.0 < 6e-4 * ref[0]  # the chain converged to below the goal
    st = undamped(load_subject("R"), stiffening=True)
    r = simulate(st, torque=torque)
    y_tip = float(model_for(st).head(r.x[-1], r.p)[3])
    assert 0.055 < r.peak_tip_deflection < 0.07
    assert abs(r.head_speed / ref[0] - 1) < 5e-4, (r.head_speed, ref[0])
    assert abs(y_tip - ref[1]) < 5e-4, (y_tip, ref[1])


def test_the_chains_tapered_route_matches_the_simulator_on_a_tapered_trapezoid():
    """The chain takes a ``[shaft.profile]`` (segment masses and joint stiffnesses from the
    tables, integrated independently of modes.py): on H1's tapered club, undamped, the stiffened
    simulator and the chain agree within 0.02 % (measured 0.005 %), so the chain can check the
    tapered co-design's optima (README: 0.29 % at its softest optimum)."""
    h = load_subject("H1_tapered")
    s = dataclasses.replace(h, club=dataclasses.replace(h.club, d=(0.0,) * h.club.modes))
    assert s.club.profile is not None and s.club.geometric_stiffening
    r = simulate(s)
    linear = dataclasses.replace(s, club=dataclasses.replace(s.club, geometric_stiffening=False))
    coarse, fine = (Chain(linear, n).swing(rtol=1e-8) for n in (8, 16))
    ref = fine.head_speed + (fine.head_speed - coarse.head_speed) / 3.0
    assert abs(r.head_speed / ref - 1) < 2e-4, (r.head_speed, ref)


def run_json(capsys, *args):
    code = main(["simulate", *args, "--json"])
    out = capsys.readouterr()
    return code, json.loads(out.out), out.err


def test_cli_replays_an_optimum_csv_a_result_table_and_a_log(capsys, tmp_path):
    history = read_torque_history(OPTIMUM)
    code, doc, _ = run_json(capsys, "R", "--torque", str(OPTIMUM))
    assert code == 0
    direct = simulate(load_subject("R"), torque=history.shoulder)
    assert doc["head_speed_m_s"] == pytest.approx(direct.head_speed, rel=1e-12)
    # an OCP result's CSV (ocp/result.py: t, the states, tau1, tau2, head columns): t and tau1 taken
    result = tmp_path / "R_max_head_speed.csv"
    rows = ["t,theta,beta,q1,q2,theta_dot,beta_dot,q1_dot,q2_dot,tau1,tau2,head_polar_angle,head_speed"]
    pairs = zip(history.t.tolist(), history.tau1.tolist(), strict=True)
    rows += [f"{t!r},0,0,0,0,0,0,0,0,{v!r},0.0,0,0" for t, v in pairs]
    result.write_text("\n".join(rows) + "\n", encoding="utf-8")
    code, doc2, _ = run_json(capsys, "R", "--torque", str(result))
    assert code == 0 and doc2["head_speed_m_s"] == doc["head_speed_m_s"]
    # a swing log's tau1: R's own trapezoid sampled at 1 kHz, so close to R's default swing
    code, doc3, _ = run_json(capsys, "R", "--torque", str(LOG))
    assert code == 0
    assert doc3["head_speed_m_s"] == pytest.approx(simulate(load_subject("R")).head_speed, rel=2e-3)
    assert read_log(LOG)["tau1"].size == read_torque_history(LOG).tau1.size


def test_an_averaged_log_holds_each_mean_over_its_period(tmp_path):
    text = LOG.read_text(encoding="utf-8")
    text = text.replace("# kind: swing\n", "# kind: swing\n# tau1_sampling: averaged\n")
    path = tmp_path / "averaged.csv"
    path.write_text(text, encoding="utf-8")
    history, samples = read_torque_history(path), read_log(LOG)
    assert history.averaged and not read_torque_history(LOG).averaged
    k = 100  # the period (t_99, t_100] carries row 100's mean
    inside = np.linspace(samples.t[k - 1] + 1e-9, samples.t[k], 5)
    assert np.all(history.shoulder(inside) == samples["tau1"][k])


def test_a_swing_that_outlasts_the_history_holds_its_last_value_and_says_so(capsys, tmp_path):
    short = tmp_path / "short.csv"
    short.write_text("t,tau1\n0.0,0.0\n0.05,20.0\n0.1,20.0\n", encoding="utf-8")
    code, doc, err = run_json(capsys, "R", "--torque", str(short))
    assert code == 0
    assert any("ends at t = 0.1000 s" in w and "held" in w for w in doc["warnings"])
    assert "held for the last" in err


def test_a_subject_name_still_names_a_trapezoid(capsys):
    code, doc, _ = run_json(capsys, "R", "--torque", "H1")
    assert code == 0 and doc["head_speed_m_s"] > 0


#: (file text, what the message must name): each a defect refused with file, line and column
BAD = {
    "no_tau1": ("t,torque\n0,1\n0.1,2\n", ["line 1", "column 'tau1'"]),
    "not_a_number": ("# made by hand\nt,tau1\n0,1\n0.1,abc\n", ["line 4", "column 'tau1'", "'abc'"]),
    "nan": ("t,tau1\n0,1\n0.1,nan\n", ["line 3", "column 'tau1'", "finite"]),
    "time_back": ("t,tau1\n0,1\n0.2,2\n0.1,3\n", ["line 4", "column 't'", "increase"]),
    "late_start": ("t,tau1\n0.05,1\n0.1,2\n", ["line 2", "column 't'", "after the start"]),
    "ragged": ("t,tau1\n0,1\n0.1\n", ["line 3", "1 fields where the header has 2"]),
    "torn": ("t,tau1\n0,1\n0.1,2", ["line 3", "no end of line"]),
    "one_row": ("t,tau1\n0,1\n", ["line 1", "at least two samples"]),
    "comments_only": ("# nothing\n", ["line 2", "no header"]),
    "twice": ("t,tau1,tau1\n0,1,1\n0.1,2,2\n", ["line 1", "twice"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_torque_files_are_refused_clearly(case, tmp_path, capsys):
    text, expected = BAD[case]
    path = tmp_path / f"{case}.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputError) as exc:
        read_torque_history(path)
    message = str(exc.value)
    assert str(path) in message
    for part in expected:
        assert part in message, message
    assert main(["simulate", "R", "--torque", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_a_missing_torque_file_and_a_ringdown_log_are_refused(tmp_path, capsys):
    assert main(["simulate", "R", "--torque", str(tmp_path / "none.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err
    ring = Path(__file__).parents[1] / "data" / "ringdown_R_synthetic.csv"
    assert main(["simulate", "R", "--torque", str(ring)]) == 2
    assert "no shoulder torque" in capsys.readouterr().err
