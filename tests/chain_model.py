"""An independent nonlinear swing model for the tests: the shaft as a chain of rigid segments.

Nothing here comes from the model graph: arm, grip and the ``N`` shaft segments are rigid
bodies of a planar open chain with exact (nonlinear) kinematics, the shaft's bending stiffness
lumped into rotational springs between the segments. The Lagrangian of such a chain is standard:
every body's centre of mass is a sum of link vectors ``l_k e(alpha_k)``, so

    B = A^T (G o cos(alpha_k - alpha_l)) A + sum_b I_b a_b a_b^T,
    h = -A^T (G o sin(alpha_l - alpha_k)) omega^2,

with ``alpha = A q`` the link angles, ``omega = A q'`` their rates and ``G = C^T diag(m) C``
the links' mass coupling (``C[b, k]``: how far body b lies along link k). The wrist has the
same viscous damping and hard stopper law as SPEC 3; the shaft has no damping.

Air drag (a club with ``[shaft.aero]``, issue 21), the law of :mod:`golfswing_ocp.aero` written
again for the chain: on each segment the cross-flow force ``-1/2 rho_air C_d b(x) |v_n| v_n`` per
unit length along the segment's own normal (:data:`DRAG_POINTS` Gauss points per segment), on
the head ``-1/2 rho_air (C_d A) |v| v``; their generalised forces are ``J^T F`` with the chain's
own Jacobians (a point at ``s`` along link j: ``dr/dq = sum_{m<j} l_m n_m A_m + s n_j A_j``).
A club without drag takes none of it: the chain's drag-free results are unchanged.

Spring layout (a Hencky bar chain): joints at ``x = 0, l, ..., (N - 1) l`` with stiffness
``EI / l``, the clamp's ``2 EI / l`` (it carries half a cell), so that the springs' energy is the
midpoint rule of ``1/2 int EI w''^2`` and the chain converges as ``1/N^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg.lapack import dposv as _dposv

#: Gauss points per segment of the drag integral: on a rigid segment ``v_n`` is linear in s, so
#: ``|v_n| v_n`` is a quadratic (with a kink where v_n changes sign, on at most one segment)
DRAG_POINTS = 4


@dataclass(frozen=True)
class ChainImpact:
    """The chain's swing at impact (SPEC 4 conventions)."""

    time: float
    head_speed: float
    theta: float
    beta: float
    tip_deflection: float  # head offset from the grip axis along n_psi (m)
    tip_slope: float  # last segment's angle relative to the grip (rad)
    release_time: float | None
    peak_tip_deflection: float


class Chain:
    """The subject's arm, wrist and club with the shaft as ``segments`` rigid links."""

    def __init__(self, subject, segments: int, torque=None):
        """``torque``: the shoulder torque tau1(t) (N m) of a replay; default the subject's trapezoid."""
        arm, club, wrist = subject.arm, subject.club, subject.wrist
        N = segments
        ell = club.a3 / N
        n_links, n_q = N + 2, N + 2  # links: arm, grip, N shaft segments; q = (theta, beta, phi)
        # link angles: arm theta; grip psi = theta - beta; segment k psi + phi_1 + ... + phi_k
        A = np.zeros((n_links, n_q))
        A[0, 0] = 1.0
        A[1:, 0], A[1:, 1] = 1.0, -1.0
        for k in range(N):
            A[2 + k, 2 : 3 + k] = 1.0
        lengths = np.array([arm.a1, club.a2] + [ell] * N)
        bodies = []  # (mass, inertia about the centre, C row, angle link or None)
        c_arm = np.zeros(n_links)
        c_arm[0] = arm.l1
        bodies.append((arm.m1, arm.J1 - arm.m1 * arm.l1**2, c_arm, 0))
        c_w = np.zeros(n_links)
        c_w[0] = arm.a1
        bodies.append((club.ms, 0.0, c_w, None))
        c_g = c_w.copy()
        c_g[1] = club.grip_com_fraction * club.a2
        bodies.append((club.m2, club.J2, c_g, 1))
        for k, (m_seg, at, inertia) in enumerate(_segments(club, N)):
            c = np.zeros(n_links)
            c[:2 + k] = lengths[:2 + k]
            c[2 + k] = at
            bodies.append((m_seg, inertia, c, 2 + k))
        c_head = lengths.copy()
        bodies.append((club.mR, club.JR, c_head, 1 + N))
        m = np.array([b[0] for b in bodies])
        C = np.array([b[2] for b in bodies])
        self.G = C.T @ (m[:, None] * C)
        self.Cm = C.T @ m  # first moments per link, for gravity
        rot = np.zeros((n_q, n_q))
        for _, inertia, _, link in bodies:
            if link is not None:
                rot += inertia * np.outer(A[link], A[link])
        self.B_rot = rot
        self.A, self.lengths, self.N, self.ell = A, lengths, N, ell
        self.k = _joint_ei(club, N) / ell
        self.k[0] *= 2.0
        self.c, self.k_s, self.c_s, self.beta_s = wrist.c, wrist.k_s, wrist.c_s, wrist.beta_s
        self.g0, self.torque, self.table = subject.swing.g0, subject.torque, subject.swing
        self.replay = torque
        self.aero = None if club.aero is None else _drag_table(club, N)
        self.before = np.arange(n_links)[None, :] < np.arange(2, n_links)[:, None]  # link m before 2 + k

    def stopper(self, beta: float, beta_dot: float) -> float:
        delta = beta - self.beta_s
        return -max(0.0, self.k_s * delta + self.c_s * beta_dot) if delta > 0 else 0.0

    def shoulder_torque(self, t: float) -> float:
        if self.replay is not None:
            return float(self.replay(t))
        tp = self.torque
        if t <= 0.0 or t >= tp.fall_end:
            return 0.0
        if t < tp.rise_end:
            return tp.peak * t / tp.rise_end
        if t <= tp.hold_end:
            return tp.peak
        return tp.peak * (tp.fall_end - t) / (tp.fall_end - tp.hold_end)

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        n = self.N + 2
        q, qd = y[:n], y[n:]
        alpha, omega = self.A @ q, self.A @ qd
        c, s = np.cos(alpha), np.sin(alpha)
        cos_kl = np.outer(c, c) + np.outer(s, s)  # cos(alpha_l - alpha_k)
        sin_kl = np.outer(c, s) - np.outer(s, c)  # sin(alpha_l - alpha_k)
        B = self.A.T @ (self.G * cos_kl) @ self.A + self.B_rot
        h = -self.A.T @ ((self.G * sin_kl) @ omega**2)
        Q = np.zeros(n)
        Q[0] = self.shoulder_torque(t)
        Q[1] = self.stopper(q[1], qd[1]) - self.c * qd[1]
        Q[2:] = -self.k * q[2:]
        Q -= self.g0 * self.A.T @ (self.Cm * c)
        if self.aero is not None:
            Q += self.drag(alpha, omega, c, s)
        _, qdd, info = _dposv(B, Q - h)
        if info != 0:
            raise np.linalg.LinAlgError(f"chain mass matrix not positive definite (info {info})")
        return np.concatenate([qd, qdd])

    def drag(self, alpha: np.ndarray, omega: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The air drag's generalised force on q (module docstring), from the link angles, their
        rates and cosines and sines."""
        at, width_w, k_shaft, k_head = self.aero
        L, A = self.lengths, self.A
        # lever[k, m] = l_m n_m . n_j = l_m cos(alpha_m - alpha_j) for the links m before the
        # segment's link j = 2 + k, zero from j on
        lever = self.before * L[None, :] * (np.outer(c[2:], c) + np.outer(s[2:], s))
        v_n = (lever @ omega)[:, None] + at[None, :] * omega[2:, None]  # (segments, points)
        f = -k_shaft * width_w * np.abs(v_n) * v_n  # the force along each segment's normal
        Q = A.T @ (lever.T @ f.sum(axis=1)) + A[2:].T @ (f @ at)
        n_vec = np.stack([-s, c])  # n(alpha_m), one column a link
        v = n_vec @ (L * omega)
        F = -k_head * math.hypot(v[0], v[1]) * v
        return Q + A.T @ (L * (F @ n_vec))

    def head(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Head position and velocity, tip deflection along n_psi and tip slope."""
        n = self.N + 2
        alpha, omega = self.A @ y[:n], self.A @ y[n:]
        e = np.stack([np.cos(alpha), np.sin(alpha)])
        nrm = np.stack([-np.sin(alpha), np.cos(alpha)])
        r = e @ self.lengths
        v = nrm @ (self.lengths * omega)
        grip_end = e[:, :2] @ self.lengths[:2]
        y_tip = float((r - grip_end) @ nrm[:, 1])
        return r, v, y_tip, float(alpha[-1] - alpha[1])

    def swing(self, rtol: float = 1e-10) -> ChainImpact:
        n = self.N + 2
        y0 = np.zeros(2 * n)
        y0[0], y0[1] = self.table.theta0, self.table.beta0
        ball = self.table.ball_angle
        b = np.array([math.cos(ball), math.sin(ball)])

        def at_ball(t, y):  # the head's direction crosses the ball's, counter-clockwise
            r = self.head(y)[0]
            return r[0] * b[1] - r[1] * b[0]

        at_ball.terminal, at_ball.direction = True, -1

        def contact(t, y):
            delta = y[1] - self.beta_s
            return min(self.k_s * delta, self.k_s * delta + self.c_s * y[n + 1])

        sol = solve_ivp(self.rhs, (0.0, self.table.t_max), y0, method="DOP853", rtol=rtol,
                        atol=rtol * 1e-2, events=(at_ball, contact), dense_output=True)  # fmt: skip
        if sol.status != 1 or not sol.t_events[0].size:
            raise RuntimeError(f"the chain never reached the ball: {sol.message}")
        t_hit, y_hit = sol.t_events[0][0], sol.y_events[0][0]
        r, v, y_tip, slope = self.head(y_hit)
        if r @ b <= 0:
            raise RuntimeError("the head crossed the ball's line on the wrong side")
        ends = [t for t in sol.t_events[1] if t < t_hit and contact(t - 1e-7, sol.sol(t - 1e-7)) > 0]
        peak = max(abs(self.head(sol.sol(t))[2]) for t in np.linspace(0, t_hit, 600))
        return ChainImpact(t_hit, float(np.linalg.norm(v)), float(y_hit[0]), float(y_hit[1]),
                           y_tip, slope, ends[-1] if ends else None, max(peak, abs(y_tip)))  # fmt: skip


def _trapezoid(f: np.ndarray, s: np.ndarray) -> float:
    """The trapezoid rule (numpy 2 renamed trapz; the declared lower bound, 1.24, lacks the new name)."""
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(s)))


def _drag_table(club, N: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The chain's drag data: the Gauss points along a segment, per segment the weights times the
    width facing the flow (an (N, points) array), 1/2 rho C_d and 1/2 rho (C_d A)_head."""
    a, ell = club.aero, club.a3 / N
    t, w = np.polynomial.legendre.leggauss(DRAG_POINTS)
    at, weight = 0.5 * ell * (t + 1.0), 0.5 * ell * w
    x = np.arange(N)[:, None] * ell + at[None, :]
    width_w = weight[None, :] * np.interp(x, a.x, a.width)
    half_rho = 0.5 * a.air_density
    return at, width_w, half_rho * a.drag_coefficient, half_rho * a.head_drag_area


def _segments(club, N: int) -> list[tuple[float, float, float]]:
    """Each shaft segment's mass, centre of mass from its grip-side end and inertia about it:
    a uniform shaft's ``rho l``, ``l / 2``, ``rho l^3 / 12``; a tapered one's (``[shaft.profile]``,
    rho linear between its stations) integrated on a fine grid, independently of modes.py."""
    ell = club.a3 / N
    pr = club.profile
    if pr is None:
        m = club.rho * ell
        return [(m, 0.5 * ell, m * ell**2 / 12.0)] * N
    out = []
    for k in range(N):
        s = np.linspace(0.0, ell, 201)
        rho = np.interp(k * ell + s, pr.x, pr.rho)
        m = _trapezoid(rho, s)
        at = _trapezoid(rho * s, s) / m
        inertia = _trapezoid(rho * (s - at) ** 2, s)
        out.append((float(m), float(at), float(inertia)))
    return out


def _joint_ei(club, N: int) -> np.ndarray:
    """EI at the chain's joints ``x = 0, l, ..., (N - 1) l``: the club's, or its profile's scaled
    by ``club.EI`` over the profile's mean, as the club file defines a tapered shaft's EI."""
    pr = club.profile
    if pr is None:
        return np.full(N, club.EI)
    x = np.arange(N) * club.a3 / N
    return np.interp(x, pr.x, pr.ei) * club.EI / pr.mean_ei
