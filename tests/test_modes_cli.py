"""``golfswing modes``: the shaft's modes on the command line (issue 12, section 3).

The printed numbers are checked against what they must equal by other routes: SPEC 2's
published frequencies of the robot's club, ``omega = z^2 / L^2 sqrt(EI / rho)`` from the file's
own E and I, the orthogonality of the full modal mass, and the library's mode set of the same
club. The edges: bad --modes, a file of another kind, --plot's folder and --force rules.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import REPO, assert_clean_failure, run_cli, snapshot
from scipy.optimize import brentq

from golfswing_ocp.model import club_modes
from golfswing_ocp.params import load_club

PROBLEMS = REPO / "problems"


def modes_json(*args: str) -> dict:
    proc = run_cli("modes", *args, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_robot_club_modes_are_specs_and_the_frequency_equation():
    out = modes_json("club_robot")
    assert out["shaft"] == "uniform" and out["n_modes"] == 2
    # SPEC 2: w1 = 35.73 rad/s (5.69 Hz), w2 = 297.3 rad/s (47.3 Hz): to half its last digit
    w, f = out["omega_rad_s"], out["frequencies_hz"]
    assert abs(w[0] - 35.73) <= 0.005 and abs(w[1] - 297.3) <= 0.05
    assert abs(f[0] - 5.69) <= 0.005 and abs(f[1] - 47.3) <= 0.05
    assert np.allclose(out["frequencies_hz"], np.array(out["omega_rad_s"]) / (2 * math.pi), rtol=1e-14)
    # the uniform beam's dispersion relation, from Table 1's E and I (not from the solver)
    EI, rho, L = 6.75e-11 * 7.00e10, 0.242, 0.5
    assert out["omega_rad_s"] == pytest.approx(
        np.array(out["z"]) ** 2 / L**2 * math.sqrt(EI / rho), rel=1e-12
    )
    # the full operator (shaft + head mass + head inertia) is diagonal in the true modes
    assert out["modal_mass_max_offdiagonal_kg"] < 1e-9 * min(out["modal_mass_kg"])
    assert all(v > 0 for v in out["phi_tip"])


def test_a_subject_gives_its_clubs_modes_and_more_modes_nest():
    two, six = modes_json("R"), modes_json("R", "--modes", "6")
    assert two["omega_rad_s"] == pytest.approx(modes_json("club_robot")["omega_rad_s"], rel=1e-15)
    assert six["n_modes"] == 6 and np.all(np.diff(six["omega_rad_s"]) > 0)
    # more modes do not move the first ones (the clamped shaft's modes are exact, not Ritz)
    assert six["omega_rad_s"][:2] == pytest.approx(two["omega_rad_s"], rel=1e-9)
    assert six["phi_tip"][:2] == pytest.approx(two["phi_tip"], rel=1e-9)


def test_tapered_club_prints_the_library_modes():
    out = modes_json(str(PROBLEMS / "club_tapered_example.toml"), "--modes", "3")
    club = load_club(PROBLEMS / "club_tapered_example.toml")
    m = club_modes(replace(club, modes=3))
    assert out["shaft"] == "tapered" and out["n_modes"] == 3
    # another process: the sparse eigen-solver's start vector differs, its round-off with it
    assert out["omega_rad_s"] == pytest.approx(m.omega, rel=1e-10)
    assert out["modal_mass_kg"] == pytest.approx(np.diag(m.modal_mass), rel=1e-8)
    assert out["phi_tip_slope_1_m"] == pytest.approx(m.tip_slope, rel=1e-8)
    assert out["EI_n_m2"] == pytest.approx(4.725, rel=1e-12)  # the profile's mean, as documented
    assert out["modal_mass_max_offdiagonal_kg"] < 1e-8 * min(out["modal_mass_kg"])


def tip_mass_roots(mu: float, eta: float, n: int) -> list[float]:
    """The first ``n`` roots z = lam L of the clamped beam with a tip mass and rotary inertia.

    The textbook frequency equation (Laura, Pombo & Susemihl, J. Sound Vib. 37, 1974), written
    here apart from the library: ``mu = mR / (rho L)``, ``eta = JR / (rho L^3)``; at
    ``mu = eta = 0`` it is the cantilever's ``1 + cos z cosh z = 0`` (z1 = 1.8751040687).
    """

    def f(z: float) -> float:
        s, c, sh, ch = math.sin(z), math.cos(z), math.sinh(z), math.cosh(z)
        return (1 + c * ch + mu * z * (c * sh - s * ch) - eta * z**3 * (ch * s + sh * c)
                + mu * eta * z**4 * (1 - c * ch))  # fmt: skip

    grid = np.linspace(0.05, 3.2 * (n + 1), 4000)
    values = [f(z) for z in grid]
    brackets = zip(grid[:-1], grid[1:], values[:-1], values[1:], strict=True)
    roots = [brentq(f, a, b, xtol=1e-14) for a, b, fa, fb in brackets if fa * fb < 0]
    return roots[:n]


def test_the_cantilever_roots_are_the_textbook_ones():
    assert tip_mass_roots(0.0, 0.0, 2) == pytest.approx([1.8751040687, 4.6940911330], abs=1e-9)


def test_text_output_has_one_row_per_mode():
    proc = run_cli("modes", "H1", "--modes", "3")
    assert proc.returncode == 0, proc.stderr
    rows = [ln for ln in proc.stdout.splitlines() if ln.strip()[:1].isdigit()]
    assert [r.split()[0] for r in rows] == ["1", "2", "3"]
    # H1 holds the robot's club (Table 1): omega from the frequency equation, not from the code
    rho, L, EI, mR, JR = 0.242, 0.5, 6.75e-11 * 7.00e10, 0.06, 6.89e-6
    z = tip_mass_roots(mR / (rho * L), JR / (rho * L**3), 3)
    omega = [zi**2 / L**2 * math.sqrt(EI / rho) for zi in z]
    # the table prints omega to 4 decimals and z to 5: half a unit of the last digit
    assert [float(r.split()[1]) for r in rows] == pytest.approx(omega, abs=0.5e-4 + 1e-12)
    assert [float(r.split()[3]) for r in rows] == pytest.approx(z, abs=0.5e-5 + 1e-12)


@pytest.mark.parametrize("n", ["0", "7", "-1"])
def test_bad_mode_counts_are_refused(n):
    assert_clean_failure(run_cli("modes", "R", "--modes", n), match=f"--modes {n}")


def test_a_file_of_another_kind_or_no_file_is_refused(tmp_path):
    err = assert_clean_failure(run_cli("modes", str(PROBLEMS / "sweeps" / "demo.toml")))
    assert "sweep file" in err
    assert_clean_failure(run_cli("modes", "nowhere"), match="no such problem file")
    proc = run_cli("modes", "nowhere", "--json")
    assert json.loads(proc.stdout)["kind"] == "ProblemFileError"


def test_plot_writes_the_figure_and_nothing_else(tmp_path):
    before = snapshot(PROBLEMS)
    proc = run_cli("modes", "club_tapered_example", "--plot", f"{tmp_path}/")
    assert proc.returncode == 0, proc.stderr
    figure = tmp_path / "modes_club_tapered_example.png"
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [figure.name]
    assert snapshot(PROBLEMS) == before
    again = run_cli("modes", "club_tapered_example", "--plot", str(figure))
    assert_clean_failure(again, match="--force")
    assert again.stdout == ""  # refused before anything was printed
    assert run_cli("modes", "club_tapered_example", "--plot", str(figure), "--force").returncode == 0
