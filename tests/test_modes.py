"""The assumed-mode solver against published roots, its own boundary conditions and SPEC 2."""

import numpy as np
import pytest

from golfswing_ocp.model import club_modes
from golfswing_ocp.modes import solve_modes, wavenumbers
from golfswing_ocp.params import load_subject

# Clamped beam with tip mass ratio mu = M/(rho L), no rotary inertia (textbook tables).
PUBLISHED = [
    (0.0, 1.87510, 4.69409),
    (0.5, 1.41996, 4.11113),
    (1.0, 1.24792, 4.03114),
    (2.0, 1.07620, 3.98257),
]


@pytest.mark.parametrize(("mu", "z1", "z2"), PUBLISHED)
def test_published_roots(mu, z1, z2):
    assert wavenumbers(mu, 0.0) == pytest.approx([z1, z2], abs=6e-6)


def test_tip_inertia_lowers_every_root():
    base = wavenumbers(0.5, 0.0, n=3)
    with_inertia = wavenumbers(0.5, 0.01, n=3)
    assert np.all(with_inertia < base)


@pytest.fixture(scope="module")
def robot_modes():
    return club_modes(load_subject("R").club)


def test_robot_club_frequencies(robot_modes):
    m = robot_modes
    assert m.z == pytest.approx([1.4217, 4.1013], abs=1e-4)
    assert m.omega == pytest.approx([35.73, 297.3], abs=0.01)
    assert m.tip[0] == pytest.approx(2.04, abs=0.005)  # q1 is a modal amplitude, not the tip


def test_boundary_conditions_hold(robot_modes):
    m, L = robot_modes, robot_modes.length
    assert np.abs(m.shape(0.0)).max() < 1e-12
    assert np.abs(m.shape(0.0, 1)).max() < 1e-12
    w2 = m.omega**2
    d1, d2, d3 = (m.shape(L, k)[:, 0] for k in (1, 2, 3))
    assert m.EI * d2 == pytest.approx(m.tip_inertia * w2 * d1, rel=1e-9)
    assert m.EI * d3 == pytest.approx(-m.tip_mass * w2 * m.tip, rel=1e-9)


def test_normalisation_and_the_orthogonality_trap(robot_modes):
    m = robot_modes
    assert np.diag(m.int_rho_phi_phi) == pytest.approx([m.rho * m.length] * 2, rel=1e-12)
    assert m.int_rho_phi_phi[0, 1] == pytest.approx(-0.0698, abs=1e-4)  # NOT orthogonal alone
    full = m.modal_mass
    assert abs(full[0, 1]) < 1e-12 * full[0, 0]  # orthogonal under the full mass operator
    K = m.EI * m.int_ddphi_ddphi
    assert abs(K[0, 1]) < 1e-10 * K[0, 0]


def test_rayleigh_quotient_gives_the_frequencies(robot_modes):
    """Second route to w_i: stiffness over full modal mass, from the integrals alone."""
    m = robot_modes
    K = m.EI * np.diag(m.int_ddphi_ddphi)
    assert np.sqrt(K / np.diag(m.modal_mass)) == pytest.approx(m.omega, rel=1e-10)


def test_roots_do_not_depend_on_EI():
    a = solve_modes(0.5, 0.242, 4.725, 0.06, 6.89e-6)
    b = solve_modes(0.5, 0.242, 47.25, 0.06, 6.89e-6)
    assert a.z == pytest.approx(b.z, rel=1e-13)
    assert b.omega == pytest.approx(a.omega * np.sqrt(10), rel=1e-12)


def test_bad_beam_data_is_refused():
    with pytest.raises(ValueError, match="EI must be positive"):
        solve_modes(0.5, 0.242, 0.0, 0.06, 0.0)
    with pytest.raises(ValueError, match="tip mass"):
        wavenumbers(-1.0, 0.0)
