"""Physics of the model graph, each claim checked against something independent of it."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from golfswing_ocp.model import (
    PARAM_NAMES,
    build_model,
    model_for,
    parameter_vector,
    set_parameters,
)
from golfswing_ocp.params import load_subject
from golfswing_ocp.simulate import initial_state, integrate, simulate

RNG = np.random.default_rng(20080229)
MODEL = build_model("hard")
STIFF = build_model("hard", stiffening=True)


def tilted(subject, alpha_deg):
    """The subject swinging in a plane inclined by alpha (gravity g sin(alpha) in-plane)."""
    return dataclasses.replace(
        subject, swing=dataclasses.replace(subject.swing, plane_inclination=math.radians(alpha_deg))
    )


def stiffened(subject, n_modes=None):
    """The subject with geometric stiffening on (and optionally another number of modes)."""
    n = subject.club.modes if n_modes is None else n_modes
    d = (subject.club.d + (0.5,) * n)[:n]
    club = dataclasses.replace(subject.club, geometric_stiffening=True, modes=n, d=d)
    return dataclasses.replace(subject, club=club)


def random_states(n, q_scale=0.05, n_modes=2):
    x = np.zeros((n, 2 * (2 + n_modes)))
    nq = 2 + n_modes
    x[:, 0] = RNG.uniform(-np.pi, 2 * np.pi, n)
    x[:, 1] = RNG.uniform(-np.pi / 2, np.pi / 2, n)
    x[:, 2:nq] = RNG.normal(0, q_scale, (n, n_modes))
    x[:, nq : nq + 2] = RNG.normal(0, 30, (n, 2))
    x[:, nq + 2 :] = RNG.normal(0, 3, (n, n_modes))
    return x


@pytest.fixture(scope="module")
def p_grav():
    return parameter_vector(tilted(load_subject("H1"), 35.0))


@pytest.fixture(scope="module", params=["paper", "stiffened", "stiffened-4-modes"])
def graph(request):
    """(model, p) of H1 on a tilted plane: the paper's graph and the stiffened ones."""
    s = tilted(load_subject("H1"), 35.0)
    if request.param != "paper":
        s = stiffened(s, 4 if request.param.endswith("4-modes") else 2)
    return model_for(s), parameter_vector(s)


def test_mass_matrix_is_symmetric_positive_definite(p_grav):
    for x in random_states(200, q_scale=0.2):
        B = np.array(MODEL.terms(x, p_grav)[0])
        assert np.allclose(B, B.T, rtol=0, atol=1e-14)
        assert np.linalg.eigvalsh(B).min() > 0


def test_stiffened_mass_matrix_is_positive_definite_at_moderate_deflection(graph):
    """Truncated at second order, B stays positive definite for tip deflections of 0.1 m.

    The higher modes are an order of magnitude stiffer (omega_2 / omega_1 = 8.3): a load that
    bends mode 1 by q1 bends them by far less, so they are drawn ten times smaller.
    """
    model, p = graph
    states = random_states(200, q_scale=0.025, n_modes=model.n_modes)
    states[:, 3 : 2 + model.n_modes] *= 0.1
    for x in states:
        B = np.array(model.terms(x, p)[0])
        assert np.allclose(B, B.T, rtol=0, atol=1e-14)
        assert np.linalg.eigvalsh(B).min() > 0
        assert float(model.mass_margin(x, p)) > 0.5


def test_mass_matrix_depends_only_on_beta_and_q(graph):
    model, p = graph
    x = random_states(1, n_modes=model.n_modes)[0]
    B0 = np.array(model.terms(x, p)[0])
    x2 = x.copy()
    rest = [0, *range(2 + model.n_modes, model.nx)]
    x2[rest] = RNG.normal(size=len(rest))
    assert np.array(model.terms(x2, p)[0]) == pytest.approx(B0, abs=1e-15)


def test_modes_decouple_only_with_the_head_terms(p_grav):
    """B34 = 0 and K34 = 0 in the graph (SPEC 2), though int rho phi1 phi2 is not zero."""
    x = random_states(1)[0]
    B, _, Kq, *_ = MODEL.terms(x, p_grav)
    B = np.array(B)
    assert abs(B[2, 3]) < 1e-12 * B[2, 2]
    x_unit = np.zeros(8)
    x_unit[2] = 1.0
    Kq = np.array(MODEL.terms(x_unit, p_grav)[2]).ravel()
    assert abs(Kq[3]) < 1e-10 * Kq[2]
    P = dict(zip(PARAM_NAMES, p_grav, strict=True))
    # without the head's rotary inertia term (JR phi1' phi2') the modes would stay coupled
    assert abs(P["M12"]) > 1e6 * abs(B[2, 3])


def test_power_balance_is_an_identity_of_the_graph(graph):
    """d(T + V)/dt along f equals input power minus Rayleigh dissipation, at any state."""
    model, p = graph
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", 2)
    T, V, P_in, P_diss = model.energy(x, u, p)
    dE = ca.jtimes(T + V, x, model.f(x, u, p))
    check = ca.Function("check", [x, u], [dE, P_in - P_diss])
    for xs in random_states(100, n_modes=model.n_modes):
        xs[1] = RNG.uniform(np.pi / 2 - 0.01, np.pi / 2 + 0.02)  # often on the stopper
        us = RNG.normal(0, 20, 2)
        lhs, rhs = (float(v) for v in check(xs, us))
        assert lhs == pytest.approx(rhs, rel=1e-9, abs=1e-9)


def free_club(subject, **overrides):
    """Stopper out of reach; everything else as in the subject unless overridden."""
    return set_parameters(parameter_vector(subject), beta_s=100.0, **overrides)


@pytest.mark.parametrize("stiff", [False, True], ids=["paper", "stiffened"])
def test_energy_is_conserved_without_damping_torque_or_stopper(stiff):
    s = tilted(load_subject("R"), 30.0)
    s = stiffened(s) if stiff else s
    model = model_for(s)
    p = free_club(s, c=0.0, d1=0.0, d2=0.0)
    x0 = np.array([2.0, 1.2, 0.01, -0.002, 8.0, -15.0, 0.5, 0.3])
    zero = lambda t: 0.0 * t  # noqa: E731

    def drift(dt):
        X = integrate(model, x0, p, zero, dt, int(round(0.3 / dt)))
        T, V = (np.array(v).ravel() for v in model.energy.map(X.shape[0])(X.T, np.zeros(2), p)[:2])
        E = T + V
        return np.abs(E - E[0]).max() / np.abs(E[0])

    d1, d2 = drift(1e-4), drift(2e-4)
    assert d1 < 1e-7
    assert d2 / d1 > 8  # the drift is RK4 truncation, shrinking with dt, not a model leak


def test_energy_budget_along_a_damped_swing_with_the_stopper():
    s = load_subject("H1")
    r = simulate(s)
    p = r.p
    T, V, P_in, P_diss = (np.array(v).ravel() for v in MODEL.energy.map(r.t.size)(r.x.T, r.u.T, p))
    net = np.concatenate(
        [[0.0], np.cumsum(np.diff(r.t) * 0.5 * ((P_in - P_diss)[1:] + (P_in - P_diss)[:-1]))]
    )
    E = T + V
    assert np.abs(E - E[0] - net).max() < 2e-4 * E.max()


def test_rk4_error_shrinks_sixteen_fold_when_dt_halves():
    s = load_subject("H1")
    p = free_club(s)
    x0 = initial_state(s)
    end = {dt: integrate(MODEL, x0, p, s.torque, dt, int(round(0.24 / dt)))[-1] for dt in (4e-4, 2e-4, 1e-4)}
    e1 = np.abs(end[4e-4] - end[2e-4]).max()
    e2 = np.abs(end[2e-4] - end[1e-4]).max()
    assert 12 < e1 / e2 < 20


def rigid_double_pendulum(subject, t_end):
    """Independent rigid arm + rigid club (theta, psi), written by hand from the Club data."""
    a, c, g0 = subject.arm, subject.club, subject.swing.g0
    L0, L1 = c.a2, c.a2 + c.a3
    Mc = c.ms + c.m2 + c.rho * c.a3 + c.mR
    Su = c.m2 * c.grip_com_fraction * c.a2 + c.rho * (L1**2 - L0**2) / 2 + c.mR * L1
    Ic = (c.J2 + c.m2 * (c.grip_com_fraction * c.a2) ** 2 + c.rho * (L1**3 - L0**3) / 3
          + c.mR * L1**2 + c.JR)  # fmt: skip
    A = a.J1 + Mc * a.a1**2

    def rhs(t, y):
        th, ps, thd, psd = y
        cs, sn = math.cos(ps - th), math.sin(ps - th)
        friction = subject.wrist.c * (thd - psd)  # c * beta_dot
        M = np.array([[A, a.a1 * Su * cs], [a.a1 * Su * cs, Ic]])
        f = np.array([
            float(subject.torque(t)) - friction + a.a1 * Su * sn * psd**2
            - g0 * (a.m1 * a.l1 + Mc * a.a1) * math.cos(th),
            friction - a.a1 * Su * sn * thd**2 - g0 * Su * math.cos(ps),
        ])  # fmt: skip
        return [thd, psd, *np.linalg.solve(M, f)]

    y0 = [subject.swing.theta0, subject.swing.theta0 - subject.swing.beta0, 0.0, 0.0]
    return solve_ivp(rhs, (0, t_end), y0, method="DOP853", rtol=1e-11, atol=1e-11, dense_output=True)


@pytest.mark.parametrize("stiff", [False, True], ids=["paper", "stiffened"])
def test_stiff_shaft_tends_to_an_independent_rigid_double_pendulum(stiff):
    s = tilted(load_subject("H1"), 40.0)
    s = stiffened(s) if stiff else s
    model = model_for(s)
    t_end, dt = 0.25, 5e-5
    ref = rigid_double_pendulum(s, t_end)
    n = int(round(t_end / dt))
    t = dt * np.arange(n + 1)
    y = ref.sol(t)
    errors = []
    for factor in (10.0, 100.0, 1000.0):
        p = free_club(s, EI=s.club.EI * factor)
        X = integrate(model, initial_state(s), p, s.torque, dt, n)
        beta_rigid = y[0] - y[1]
        errors.append(max(np.abs(X[:, 0] - y[0]).max(), np.abs(X[:, 1] - beta_rigid).max()))
    assert errors[2] < 2e-4  # rad
    assert errors[0] > errors[1] > errors[2]  # converging as the shaft stiffens


def test_club_torque_on_arm_two_routes(graph):
    """Newton-Euler on the club's momentum = the arm's own equation J1 th'' - tau1 - f_g.

    With stiffening the momenta are those of the truncated T; its invariance under rigid motions
    of the club makes Newton-Euler hold exactly, so the two routes still agree to round-off.
    """
    model, p_grav = graph
    P = dict(zip(model.param_names, p_grav, strict=True))
    for x in random_states(50, n_modes=model.n_modes):
        x[1] = RNG.uniform(np.pi / 2 - 0.01, np.pi / 2 + 0.02)
        u = RNG.normal(0, 20, 2)
        torque, F_arm, TX, TY, tau_stop, qdd = (np.array(v).ravel() for v in model.loads(x, u, p_grav))
        f_g = -P["g0"] * P["m1l1"] * math.cos(x[0])
        assert torque[0] == pytest.approx(P["J1"] * qdd[0] - u[0] - f_g, rel=1e-9, abs=1e-9)
        # the same torque from the wrist force and the joint torque on the arm
        n_th = np.array([-math.sin(x[0]), math.cos(x[0])])
        joint = u[1] + tau_stop[0] - P["c"] * x[3 + model.n_modes]
        assert torque[0] == pytest.approx(P["a1"] * F_arm @ n_th + joint, rel=1e-9, abs=1e-9)


def test_sensor_face_force_excludes_the_sensor_body(graph):
    """Force on the arm = -(ms a_W - ms g + face force): the sensor body sits between them."""
    model, p_grav = graph
    P = dict(zip(model.param_names, p_grav, strict=True))
    for x in random_states(20, n_modes=model.n_modes):
        u = RNG.normal(0, 20, 2)
        _, F_arm, TX, TY, _, qdd = (np.array(v).ravel() for v in model.loads(x, u, p_grav))
        th, psi = x[0], x[0] - x[1]
        e_th, n_th = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
        e_ps, n_ps = (
            np.array([math.cos(psi), math.sin(psi)]),
            np.array([-math.sin(psi), math.cos(psi)]),
        )
        a_W = P["a1"] * (qdd[0] * n_th - x[2 + model.n_modes] ** 2 * e_th)
        g = np.array([0.0, -P["g0"]])
        expected = -(P["ms"] * (a_W - g) + TX[0] * e_ps + TY[0] * n_ps)
        assert F_arm == pytest.approx(expected, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("stiff", [False, True], ids=["paper", "stiffened"])
def test_hanging_club_is_an_equilibrium(stiff):
    s = tilted(load_subject("H2"), 90.0)
    s = stiffened(s) if stiff else s
    model, p = model_for(s), parameter_vector(s)
    x = np.zeros(8)
    x[0] = -math.pi / 2  # arm straight down, club in line (beta = 0, far from the stopper)
    assert np.abs(np.array(model.f(x, [0, 0], p))).max() < 1e-12
    x[0] += 0.1
    assert float(model.f(x, [0, 0], p)[4]) < 0  # displaced up to the left, it falls back


def test_smooth_stopper_converges_to_the_hard_law():
    s = load_subject("H1")
    hard = simulate(s)
    smooth_model = build_model("smooth")
    errs = []
    for eps_gap, eps_force in ((1e-3, 1.0), (1e-4, 0.1), (1e-5, 0.01)):
        p = parameter_vector(s, eps_gap=eps_gap, eps_force=eps_force)
        r = simulate(s, p=p, model=smooth_model)
        errs.append((abs(r.impact_time - hard.impact_time), abs(r.head_speed - hard.head_speed)))
    errs = np.array(errs)
    assert np.all(np.diff(errs, axis=0) < 0)
    assert errs[-1, 0] < 1e-5 and errs[-1, 1] < 1e-3 * hard.head_speed


def test_smooth_stopper_residual_is_bounded():
    s = load_subject("H1")
    eps_force = 0.05
    p = parameter_vector(s, eps_gap=1e-4, eps_force=eps_force)
    stop = build_model("smooth").stopper
    x = initial_state(s)
    at_contact = abs(float(stop(x, p)[0]))
    assert at_contact <= 0.5 * eps_force * math.log(2) * (1 + 1e-12)
    x[1] -= 0.01  # a free wrist 0.6 deg off the stopper
    assert abs(float(stop(x, p)[0])) < 1e-12
    assert at_contact < 0.01 * simulate(s).peak_stopper_torque  # SPEC 3: below 1 % of the peak


def test_stopper_penetration_stays_within_its_static_deflection():
    for name in ("R", "H1", "H3"):
        s = load_subject(name)
        r = simulate(s)
        depth = (r.beta - s.wrist.beta_s).max()
        assert 0 < depth <= r.peak_stopper_torque / s.wrist.k_s * (1 + 1e-9)
