"""The assumed-mode solver against published roots, its own boundary conditions and SPEC 2."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp, trapezoid  # np.trapezoid needs numpy >= 2
from scipy.optimize import brentq

from golfswing_ocp.model import club_modes
from golfswing_ocp.modes import shortening_integrals, solve_modes, solve_profile_modes, wavenumbers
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


# --------------------------------------------------------------------------------------------
# Tapered shafts: Hermite-cubic elements against the closed form and an independent shooting
# --------------------------------------------------------------------------------------------
ROBOT = dict(length=0.5, rho=0.242, EI=0.4725, tip_mass=0.06, tip_inertia=6.89e-6)


@pytest.mark.parametrize(
    ("tip_mass", "tip_inertia", "z_spec"),
    [(0.06, 6.89e-6, (1.4217, 4.1013)), (0.0, 0.0, (1.8751, 4.6941))],
)
def test_uniform_profile_gives_the_closed_form_roots(tip_mass, tip_inertia, z_spec):
    L, rho, EI = ROBOT["length"], ROBOT["rho"], ROBOT["EI"]
    fe = solve_profile_modes([0.0, L], [EI, EI], [rho, rho], tip_mass, tip_inertia, n=4)
    exact = solve_modes(L, rho, EI, tip_mass, tip_inertia, n=4)
    assert fe.z[:2] == pytest.approx(z_spec, abs=1e-4)  # SPEC 2
    assert np.abs(fe.z - exact.z).max() < 1e-6
    assert fe.omega == pytest.approx(exact.omega, rel=1e-6)
    x = np.linspace(0, L, 11)
    assert np.abs(fe.shape(x) - exact.shape(x)).max() < 1e-6  # same normalisation and sign
    for name in ("int_rho_phi", "int_rho_x_phi", "int_rho_phi_phi", "modal_mass", "tip"):
        assert getattr(fe, name) == pytest.approx(getattr(exact, name), rel=1e-6, abs=1e-9)
    for key, value in shortening_integrals(exact, 0.108).items():
        assert shortening_integrals(fe, 0.108)[key] == pytest.approx(value, rel=1e-5, abs=1e-9)


def shooting_frequencies(x_p, ei_p, rho_p, tip_mass, tip_inertia, n):
    """Independent route: integrate (EI w'')'' = rho omega^2 w from the clamp, root-find omega
    on the tip conditions M(L) = JR omega^2 w'(L), V(L) = -mR omega^2 w(L)."""
    L = x_p[-1]

    def rhs(x, y, w2):
        ei, rho = np.interp(x, x_p, ei_p), np.interp(x, x_p, rho_p)
        return [y[1], y[2] / ei, y[3], rho * w2 * y[0]]

    def residual(omega):
        w2 = omega**2
        cols = []
        for y0 in ([0, 0, 1, 0], [0, 0, 0, 1]):
            yL = solve_ivp(rhs, (0, L), y0, args=(w2,), method="DOP853", rtol=1e-11, atol=1e-13,
                           t_eval=[L]).y[:, -1]  # fmt: skip
            cols.append([yL[2] - tip_inertia * w2 * yL[1], yL[3] + tip_mass * w2 * yL[0]])
        return np.linalg.det(np.array(cols).T)

    grid = np.linspace(5.0, 600.0, 40)  # the roots lie far apart (about 40 and 330 rad/s)
    vals = [residual(w) for w in grid]
    roots = [brentq(residual, grid[k], grid[k + 1], xtol=1e-12)
             for k in range(len(grid) - 1) if np.sign(vals[k]) != np.sign(vals[k + 1])]  # fmt: skip
    return np.array(roots[:n])


TAPER = dict(x=[0.0, 0.2, 0.5], ei=[8.0, 5.0, 3.0], rho=[0.30, 0.26, 0.20])


def test_tapered_profile_agrees_with_an_independent_shooting_solution():
    fe = solve_profile_modes(TAPER["x"], TAPER["ei"], TAPER["rho"], 0.06, 6.89e-6, n=2)
    ref = shooting_frequencies(TAPER["x"], TAPER["ei"], TAPER["rho"], 0.06, 6.89e-6, 2)
    assert fe.omega == pytest.approx(ref, rel=1e-8)  # the issue asks 1e-4; they agree to 1e-10
    # and the taper matters: the uniform shaft of the same mean EI and rho is clearly off
    mean = solve_profile_modes([0, 0.5], [fe.EI] * 2, [fe.rho] * 2, 0.06, 6.89e-6, n=2)
    assert np.abs(mean.omega / fe.omega - 1).max() > 0.05


def test_tapered_modes_are_normalised_and_orthogonal():
    m = solve_profile_modes(TAPER["x"], TAPER["ei"], TAPER["rho"], 0.06, 6.89e-6, n=3)
    m3 = m.rigid_moment(0.0, 0)
    assert m3 == pytest.approx(0.2 * 0.28 + 0.3 * 0.23)  # trapezoids of the profile
    assert np.diag(m.int_rho_phi_phi) == pytest.approx([m3] * 3, rel=1e-12)
    assert np.all(m.tip > 0)
    full, K = m.modal_mass, m.EI * m.int_ddphi_ddphi
    off = ~np.eye(3, dtype=bool)
    assert np.abs(full[off]).max() < 1e-9 * full.diagonal().min()
    assert np.abs(K[off]).max() < 1e-7 * K.diagonal().min()  # the eigen-solve's round-off
    # the tension integrals: exact piecewise cubics against plain quadrature
    x = np.linspace(0, 0.5, 20001)
    n0, n1 = m._tension(np.array([0.1, 0.3]))
    rho = np.interp(x, TAPER["x"], TAPER["rho"])
    for k, s in enumerate((0.1, 0.3)):
        sel = x >= s
        assert n0[k] == pytest.approx(trapezoid(rho[sel], x[sel]), rel=1e-6)
        assert n1[k] == pytest.approx(trapezoid(rho[sel] * x[sel], x[sel]), rel=1e-6)


def test_shortening_matrix_is_the_integral_of_slope_products():
    m = club_modes(load_subject("R").club)
    S = m.shortening(np.array([0.5]))[:, :, 0]
    x = np.linspace(0, 0.5, 40001)
    d = m.shape(x, 1)
    assert S == pytest.approx(trapezoid(d[:, None, :] * d[None, :, :], x, axis=-1), rel=1e-7)
    assert shortening_integrals(m, 0.108)["tip"] == pytest.approx(S, rel=1e-12)


def test_a_profile_solve_is_repeatable():
    """Two solves of one tapered shaft give the same modes to the bit (same code, same process):
    the sparse eigen-solve starts from a fixed vector, not ARPACK's random one."""
    args = (np.array([0.0, 0.5]), np.array([8.0, 3.0]), np.array([0.3, 0.2]), 0.06, 6.89e-6, 3)
    a, b = solve_profile_modes(*args), solve_profile_modes(*args)
    assert np.array_equal(a.dofs, b.dofs) and np.array_equal(a.omega, b.omega)
