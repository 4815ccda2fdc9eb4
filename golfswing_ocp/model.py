"""The flexible-club swing dynamics, written once as a CasADi SX graph.

State ``x = (theta, beta, q1, q2, theta', beta', q1', q2')``, input ``u = (tau1, tau2_active)``,
parameters ``p`` (see :data:`PARAM_NAMES`; build them with :func:`parameter_vector`).

The Lagrangian of SPEC section 1 is written in terms of the club's *mass moments* about the
wrist, taken in the grip frame ``(e_psi, n_psi)``. A club point at ``u e_psi + v n_psi`` from
the wrist W, with ``v = sum_i phi_i(x) q_i`` on the shaft, moves with

    r' = W' + psi' (u n_psi - v e_psi) + v' n_psi,

so integrating ``1/2 |r'|^2 dm`` over grip, shaft and head needs only the moments
``M, S_u, I_uu`` and the modal integrals of :mod:`golfswing_ocp.modes`. That is the exact
assumed-mode Lagrangian, not an approximation of it, and it keeps the graph small.

``B``, ``h``, ``K q``, ``G`` and ``D q'`` are obtained from ``T``, ``V`` and the Rayleigh function
by CasADi's differentiation. The forward dynamics solves ``B Q'' = rhs`` by block elimination:
``B_qq`` (the flexible block) is constant, so only a 2x2 Schur complement in (theta, beta)
is inverted, explicitly. With common-subexpression elimination that is the whole cost.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from .modes import ModeSet, solve_modes
from .params import Club, Subject

__all__ = [
    "NU",
    "NX",
    "PARAM_NAMES",
    "STATE_NAMES",
    "Model",
    "build_model",
    "club_modes",
    "parameter_vector",
    "rk4",
    "set_parameters",
    "stopper_torque",
]

STATE_NAMES = ("theta", "beta", "q1", "q2", "theta_dot", "beta_dot", "q1_dot", "q2_dot")
NX = len(STATE_NAMES)
NU = 2

#: Layout of the parameter vector ``p``. Club moments are about the wrist, in the grip frame.
PARAM_NAMES = (
    "J1",  # arm inertia about the shoulder (kg m^2)
    "m1l1",  # arm mass times its centre-of-mass distance (kg m), gravity only
    "a1",  # arm length (m)
    "g0",  # in-plane gravity g sin(alpha) (m/s^2)
    "Mc",  # club mass: sensor body + grip + shaft + head (kg)
    "ms",  # sensor body mass at the wrist (kg)
    "Su",  # club first moment along the grip axis (kg m)
    "Ic",  # club rigid inertia about the wrist, rotary inertias included (kg m^2)
    "s1", "s2",  # int phi_i dm over shaft + head (kg)
    "r1", "r2",  # int u phi_i dm + JR phi_i'(L) (kg m): psi'-q_i' coupling
    "M11", "M12", "M22",  # int phi_i phi_j dm, shaft + head (kg)
    "Bq11", "Bq12", "Bq22",  # flexible mass block, head inertia included (kg)
    "k11", "k12", "k22",  # int phi_i'' phi_j'' dx (1/m^3)
    "EI",  # bending stiffness (N m^2)
    "c",  # wrist viscous damping (N m s/rad)
    "d1", "d2",  # modal damping (N s/m)
    "k_s", "c_s", "beta_s",  # stopper stiffness, damping, angle
    "eps_gap", "eps_force",  # smoothing widths of the smooth contact law (rad, N m)
    "a2", "a3",  # grip and shaft lengths (m)
    "phi1L", "phi2L",  # tip values of the mode shapes
)  # fmt: skip
_IDX = {name: i for i, name in enumerate(PARAM_NAMES)}


# --------------------------------------------------------------------------------------------
# Parameters: from a Subject to the numeric vector p
# --------------------------------------------------------------------------------------------
@lru_cache(maxsize=64)
def _modes_cached(a3: float, rho: float, EI: float, mR: float, JR: float) -> ModeSet:
    return solve_modes(a3, rho, EI, mR, JR, n=2)


def club_modes(club: Club) -> ModeSet:
    """The two assumed modes of a club's shaft (cached per club geometry)."""
    return _modes_cached(club.a3, club.rho, club.EI, club.mR, club.JR)


@lru_cache(maxsize=256)
def club_moments(club: Club) -> dict[str, float]:
    """Mass moments of the club about the wrist and the modal integrals, as named numbers."""
    m = club_modes(club)
    a2, L, rho = club.a2, club.a3, club.rho
    uc = club.grip_com_fraction * a2
    uL = a2 + L  # head distance from the wrist along the grip axis
    tip, tip_slope = m.tip, m.tip_slope
    Mqq = m.int_rho_phi_phi + club.mR * np.outer(tip, tip)
    Bqq = m.modal_mass
    s = m.int_rho_phi + club.mR * tip
    r = a2 * m.int_rho_phi + m.int_rho_x_phi + club.mR * uL * tip + club.JR * tip_slope
    k = m.int_ddphi_ddphi
    return {
        "Mc": club.ms + club.m2 + rho * L + club.mR,
        "ms": club.ms,
        "Su": club.m2 * uc + rho * (uL**2 - a2**2) / 2 + club.mR * uL,
        "Ic": club.J2 + club.m2 * uc**2 + rho * (uL**3 - a2**3) / 3 + club.mR * uL**2 + club.JR,
        "s1": s[0], "s2": s[1], "r1": r[0], "r2": r[1],
        "M11": Mqq[0, 0], "M12": Mqq[0, 1], "M22": Mqq[1, 1],
        "Bq11": Bqq[0, 0], "Bq12": Bqq[0, 1], "Bq22": Bqq[1, 1],
        "k11": k[0, 0], "k12": k[0, 1], "k22": k[1, 1],
        "EI": club.EI, "d1": club.d[0], "d2": club.d[1],
        "a2": a2, "a3": L, "phi1L": tip[0], "phi2L": tip[1],
    }  # fmt: skip


def parameter_vector(subject: Subject, *, eps_gap: float = 1e-4, eps_force: float = 0.05) -> np.ndarray:
    """The numeric parameter vector ``p`` of a subject.

    ``eps_gap`` (rad) and ``eps_force`` (N m) are the smoothing widths used only by the
    smooth contact model (optimisation); the hard model ignores them.
    """
    values = dict(club_moments(subject.club)) | {
        "J1": subject.arm.J1,
        "m1l1": subject.arm.m1 * subject.arm.l1,
        "a1": subject.arm.a1,
        "g0": subject.swing.g0,
        "c": subject.wrist.c,
        "k_s": subject.wrist.k_s,
        "c_s": subject.wrist.c_s,
        "beta_s": subject.wrist.beta_s,
        "eps_gap": eps_gap,
        "eps_force": eps_force,
    }
    return np.array([float(values[n]) for n in PARAM_NAMES])


def set_parameters(p: np.ndarray, **values: float) -> np.ndarray:
    """A copy of ``p`` with named entries replaced (``set_parameters(p, c=0.0, EI=10.0)``)."""
    out = np.array(p, dtype=float, copy=True)
    for name, v in values.items():
        if name not in _IDX:
            raise KeyError(f"unknown model parameter '{name}'; known: {', '.join(PARAM_NAMES)}")
        out[_IDX[name]] = v
    return out


# --------------------------------------------------------------------------------------------
# The contact law of the wrist stopper (SPEC section 3)
# --------------------------------------------------------------------------------------------
def _softplus(z: ca.SX, w: ca.SX) -> ca.SX:
    """w log(1 + exp(z/w)) without overflow."""
    return ca.fmax(z, 0) + w * ca.log1p(ca.exp(-ca.fabs(z) / w))


def stopper_torque(delta, delta_dot, k_s, c_s, *, smooth: bool = False, eps_gap=None, eps_force=None):
    """Generalised torque of the stopper on beta; ``delta = beta - beta_s``.

    Hard law: ``-max(0, k_s delta + c_s delta')`` in contact (``delta > 0``), else 0.
    Smooth law: both switches are smoothed, the gap by a logistic gate of width ``eps_gap`` and
    the force sign by a softplus of width ``eps_force``; the residual torque on a free wrist is
    at most ``eps_force log 2 / 2`` at ``delta = 0`` and decays exponentially away from contact.
    """
    force = k_s * delta + c_s * delta_dot
    if not smooth:
        return ca.if_else(delta > 0, -ca.fmax(force, 0), 0)
    gate = 0.5 * (1 + ca.tanh(delta / (2 * eps_gap)))
    return -gate * _softplus(force, eps_force)


# --------------------------------------------------------------------------------------------
# The graph
# --------------------------------------------------------------------------------------------
def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


@dataclass(frozen=True)
class Model:
    """The casadi.Functions of the swing model. All take the parameter vector ``p``.

    Attributes
    ----------
    f : ``(x, u, p) -> xdot``, the forward dynamics.
    terms : ``(x, p) -> (B, h, Kq, G, Dqd, tau_stop)``, the pieces of
        ``B Q'' + h + K Q + G + D Q' = (tau1, tau2 + tau_stop, 0, 0)``.
    step : ``(x, U, p, h) -> x_next``, one RK4 step; ``U`` (2x3) holds u at t, t+h/2, t+h.
    head : ``(x, p) -> (r_head, v_head, polar_angle, y_tip)``: the head point (shaft tip, bending
        included), its velocity, its polar angle from O (wrapped) and the tip deflection.
    stopper : ``(x, p) -> (tau_stop, margin)``; ``margin = min(k_s delta, k_s delta + c_s delta')``
        is positive exactly while the hard stopper transmits torque (for event location).
    energy : ``(x, u, p) -> (T, V, P_in, P_diss)``: kinetic and potential energy, the power of
        the non-conservative generalised forces (torques, stopper) and the Rayleigh dissipation.
    loads : ``(x, u, p) -> (club_torque_on_arm, F_wrist_on_arm, TX, TY, tau_stop, qdd)``:
        the club assembly's torque about O and force at the wrist on the arm (Newton-Euler, from
        the club's momentum), the sensor-face force on the club in grip axes, the stopper torque.
    points : ``(x, p, station) -> (wrist, grip_end, shaft_point)`` for drawing, where
        ``station = (x_k, phi_1(x_k), phi_2(x_k))`` is one point along the shaft (map it).
    """

    contact: str
    f: ca.Function
    terms: ca.Function
    step: ca.Function
    head: ca.Function
    stopper: ca.Function
    energy: ca.Function
    loads: ca.Function
    points: ca.Function


@lru_cache(maxsize=4)
def build_model(contact: str = "hard") -> Model:
    """Build the model's Functions; ``contact`` is ``'hard'`` (simulation) or ``'smooth'``."""
    if contact not in ("hard", "smooth"):
        raise ValueError(f"contact must be 'hard' or 'smooth', got {contact!r}")
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    P = {name: p[i] for i, name in enumerate(PARAM_NAMES)}

    Q, Qd = x[:4], x[4:]
    th, be, q = Q[0], Q[1], Q[2:4]
    thd, bed, qd = Qd[0], Qd[1], Qd[2:4]
    psi, psid = th - be, thd - bed
    a1 = P["a1"]
    s = ca.vertcat(P["s1"], P["s2"])
    r = ca.vertcat(P["r1"], P["r2"])
    Mqq = ca.blockcat([[P["M11"], P["M12"]], [P["M12"], P["M22"]]])
    Bqq = ca.blockcat([[P["Bq11"], P["Bq12"]], [P["Bq12"], P["Bq22"]]])
    Kqq = P["EI"] * ca.blockcat([[P["k11"], P["k12"]], [P["k12"], P["k22"]]])

    # frames and the wrist
    e_th = ca.vertcat(ca.cos(th), ca.sin(th))
    n_th = ca.vertcat(-ca.sin(th), ca.cos(th))
    e_ps = ca.vertcat(ca.cos(psi), ca.sin(psi))
    n_ps = ca.vertcat(-ca.sin(psi), ca.cos(psi))
    W = a1 * e_th
    Wd = a1 * thd * n_th
    w_e, w_n = -a1 * thd * ca.sin(be), a1 * thd * ca.cos(be)  # W' in grip axes
    Sv, Svd = ca.dot(s, q), ca.dot(s, qd)

    # kinetic energy: arm + club (sensor body, grip, shaft, head) from the club's moments
    L_rel = psid * (P["Ic"] + ca.bilin(Mqq, q, q)) + ca.dot(r, qd)  # club ang. mom. about W
    T = (
        0.5 * P["J1"] * thd**2
        + 0.5 * P["Mc"] * a1**2 * thd**2
        + w_e * (-psid * Sv)
        + w_n * (psid * P["Su"] + Svd)
        + 0.5 * psid**2 * (P["Ic"] + ca.bilin(Mqq, q, q))
        + psid * ca.dot(r, qd)
        + 0.5 * ca.bilin(Bqq, qd, qd)
    )
    # potential energy: gravity g = (0, -g0) and bending; Rayleigh dissipation
    S_vec = P["Su"] * e_ps + Sv * n_ps  # club first moment about W, world frame
    V_grav = P["g0"] * (P["m1l1"] * e_th[1] + P["Mc"] * W[1] + S_vec[1])
    V_el = 0.5 * ca.bilin(Kqq, q, q)
    Rayleigh = 0.5 * P["c"] * bed**2 + 0.5 * (P["d1"] * qd[0] ** 2 + P["d2"] * qd[1] ** 2)

    # Euler-Lagrange by differentiation
    dT_dQd = ca.gradient(T, Qd)
    B = ca.jacobian(dT_dQd, Qd)
    h = ca.jtimes(dT_dQd, Q, Qd) - ca.gradient(T, Q)
    G = ca.gradient(V_grav, Q)
    Kq = ca.gradient(V_el, Q)
    Dqd = ca.gradient(Rayleigh, Qd)

    delta, delta_dot = be - P["beta_s"], bed
    tau_stop = stopper_torque(
        delta, delta_dot, P["k_s"], P["c_s"],
        smooth=contact == "smooth", eps_gap=P["eps_gap"], eps_force=P["eps_force"],
    )  # fmt: skip
    tau = ca.vertcat(u[0], u[1] + tau_stop, 0, 0)
    rhs = tau - h - Kq - G - Dqd

    # block solve: B = [[A, C], [C^T, E]] with E = B_qq constant
    A, C, E = B[:2, :2], B[:2, 2:], B[2:, 2:]
    Einv = _inv2(E)
    CEi = ca.mtimes(C, Einv)
    S_schur = A - ca.mtimes(CEi, C.T)
    qdd_r = ca.mtimes(_inv2(S_schur), rhs[:2] - ca.mtimes(CEi, rhs[2:]))
    qdd_q = ca.mtimes(Einv, rhs[2:] - ca.mtimes(C.T, qdd_r))
    Qdd = ca.vertcat(qdd_r, qdd_q)
    xdot = ca.vertcat(Qd, Qdd)

    opts = {"cse": True}
    f = ca.Function("swing_f", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"], opts)
    terms = ca.Function(
        "swing_terms", [x, p], [B, h, Kq, G, Dqd, tau_stop],
        ["x", "p"], ["B", "h", "Kq", "G", "Dqd", "tau_stop"], opts,
    )  # fmt: skip

    # one RK4 step, inlined in SX so that CSE sees all four stages
    U = ca.SX.sym("U", NU, 3)
    hs = ca.SX.sym("h")
    x_next = rk4(f, x, U, p, hs)
    step = ca.Function("swing_rk4", [x, U, p, hs], [x_next], ["x", "U", "p", "h"], ["x_next"], opts)

    # head: the shaft tip, bending included
    y_tip = P["phi1L"] * q[0] + P["phi2L"] * q[1]
    r_head = W + (P["a2"] + P["a3"]) * e_ps + y_tip * n_ps
    v_head = ca.jtimes(r_head, Q, Qd)
    head = ca.Function(
        "swing_head", [x, p], [r_head, v_head, ca.atan2(r_head[1], r_head[0]), y_tip],
        ["x", "p"], ["r_head", "v_head", "polar_angle", "y_tip"], opts,
    )  # fmt: skip

    margin = ca.fmin(P["k_s"] * delta, P["k_s"] * delta + P["c_s"] * delta_dot)
    stopper = ca.Function(
        "swing_stopper", [x, p], [tau_stop, margin], ["x", "p"], ["tau_stop", "margin"], opts
    )

    P_in = u[0] * thd + (u[1] + tau_stop) * bed
    P_diss = ca.dot(Qd, Dqd)
    energy = ca.Function(
        "swing_energy", [x, u, p], [T, V_grav + V_el, P_in, P_diss],
        ["x", "u", "p"], ["T", "V", "P_in", "P_diss"], opts,
    )  # fmt: skip

    # Newton-Euler on the club from its momentum: the route independent of the arm equation
    P_rel = psid * (P["Su"] * n_ps - Sv * e_ps) + Svd * n_ps  # club momentum relative to W
    P_club = P["Mc"] * Wd + P_rel
    L_O = P["Mc"] * _cross(W, Wd) + _cross(W, P_rel) + _cross(S_vec, Wd) + L_rel
    g_vec = ca.vertcat(0, -P["g0"])
    grav_torque_club = _cross(P["Mc"] * W + S_vec, g_vec)

    def ddt(expr):
        return ca.jtimes(expr, x, xdot)

    F_arm_on_club = ddt(P_club) - P["Mc"] * g_vec
    club_torque_on_arm = -(ddt(L_O) - grav_torque_club)
    # sensor face on the rest of the club (grip, shaft, head): the sensor body excluded
    P_rest = P_club - P["ms"] * Wd
    F_face = ddt(P_rest) - (P["Mc"] - P["ms"]) * g_vec
    loads = ca.Function(
        "swing_loads", [x, u, p],
        [club_torque_on_arm, -F_arm_on_club, ca.dot(F_face, e_ps), ca.dot(F_face, n_ps),
         tau_stop, Qdd],
        ["x", "u", "p"], ["club_torque_on_arm", "F_wrist_on_arm", "TX", "TY", "tau_stop", "Qdd"],
        opts,
    )  # fmt: skip

    shape = ca.SX.sym("shape", 3, 1)
    G_end = W + P["a2"] * e_ps
    station = G_end + shape[0] * e_ps + (shape[1] * q[0] + shape[2] * q[1]) * n_ps
    points = ca.Function(
        "swing_points", [x, p, shape], [W, G_end, station],
        ["x", "p", "station"], ["wrist", "grip_end", "shaft_point"], opts,
    )  # fmt: skip
    return Model(contact, f, terms, step, head, stopper, energy, loads, points)


def rk4(dyn, x, U, p, h):
    """One classical RK4 step of ``xdot = dyn(x, u, p)``; ``U`` (2x3) holds u at t, t+h/2, t+h.

    ``dyn`` is any callable of that signature (a casadi.Function, or a lambda that picks one of
    its outputs); called on SX it is inlined, so CSE sees all four stages.
    """
    k1 = dyn(x, U[:, 0], p)
    k2 = dyn(x + h / 2 * k1, U[:, 1], p)
    k3 = dyn(x + h / 2 * k2, U[:, 1], p)
    k4 = dyn(x + h * k3, U[:, 2], p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _inv2(M):
    """Explicit inverse of a 2x2 symbolic matrix."""
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return ca.blockcat([[M[1, 1], -M[0, 1]], [-M[1, 0], M[0, 0]]]) / det
