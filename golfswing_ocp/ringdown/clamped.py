"""The clamped club on the model graph: its free vibration (synthetic ring-down logs) and its
modes, linearised about the straight shaft (the modal data :mod:`golfswing_ocp.ringdown.modal`
turns fitted damping ratios into the model's ``d_i`` with).

Clamped: theta and beta held, their rates zero, so the flexible rows of
``B Q'' + h + K Q + G + D Q' = 0`` give ``B_qq q'' = -(h + K Q + G + D Q')_q``. Everything here
derives from ``model.terms`` and ``model.head`` of the club's own model
(:func:`~golfswing_ocp.model.model_for`: any number of modes, stiffened or not, tapered or not),
and the record is integrated with the model's RK4 (:func:`~golfswing_ocp.model.rk4`).

The clamp of a :class:`~golfswing_ocp.params.Subject` is its start pose (``theta0``, ``beta0``)
under its in-plane gravity. A :class:`~golfswing_ocp.params.Club` alone has no pose: it is
clamped without gravity, the setting of the assumed modes themselves (:mod:`golfswing_ocp.modes`),
and the arm's and wrist's entries of its parameter vector are zero, since the clamped club's
flexible rows do not read them (a test checks both routes agree).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.linalg import eigh

from ..errors import InputError
from ..model import (
    Model,
    check_layout,
    club_moments,
    drag_free_model,
    layout_for,
    parameter_vector,
    rk4,
    set_parameters,
)
from ..params import Club, Subject

__all__ = [
    "ClampedModes",
    "clamp_point",
    "clamped_club_response",
    "clamped_linearisation",
    "clamped_modes",
    "synthetic_ringdown_log",
]


def _clamped_state(model: Model, q: ca.SX, qd: ca.SX, ang: ca.SX) -> ca.SX:
    """The model's state with theta and beta held at ``ang``, their rates zero."""
    lay = model.layout
    x = ca.SX.zeros(lay.nx)
    x[lay.theta], x[lay.beta] = ang[0], ang[1]
    for i in range(lay.n_modes):
        x[lay.q[i]], x[lay.q_dot[i]] = q[i], qd[i]
    return x


def _clamped_ode(model: Model) -> ca.Function:
    """``(z, ang, p) -> (z', tip acceleration)`` of the clamped club, ``z = (q, q')``."""
    lay = model.layout
    nm = lay.n_modes
    z = ca.SX.sym("z", 2 * nm)  # q_1..q_n, then their rates
    ang = ca.SX.sym("ang", 2)  # theta, beta (held)
    p = ca.SX.sym("p", lay.n_params)
    x = _clamped_state(model, z[:nm], z[nm:], ang)
    B, h, Kq, G, Dqd, _ = model.terms(x, p)
    fl = slice(lay.q[0], lay.nq)  # the flexible rows of the generalised coordinates
    qdd = ca.solve(B[fl, fl], -(h[fl] + Kq[fl] + G[fl] + Dqd[fl]))
    tip = model.head(x, p)[3]
    tip_acc = ca.mtimes(ca.jacobian(tip, z[:nm]), qdd)
    return ca.Function("clamped_ode", [z, ang, p], [ca.vertcat(z[nm:], qdd), tip_acc])


def clamped_linearisation(model: Model) -> ca.Function:
    """``(ang, p) -> (M, K, D, A)`` of the clamped club linearised about the straight shaft.

    ``M q'' + D q' + K q = 0`` with ``M = B_qq``, ``K`` and ``D`` the Jacobians of the flexible
    rows in ``q`` and ``q'`` at ``q = q' = 0`` (the sag under the clamp's gravity is left out: on
    the shipped clubs the record of the full graph, gravity and all, rings at these frequencies
    to the RK4 step's error, tests/test_ringdown_clubs.py), and ``A`` the Jacobian of ``vec(D)``
    (column-major) in ``(d_1, ..., d_n)``: its column ``j`` is ``dD/dd_j``, so the modal damping
    of a mode ``v`` is ``sum_j (v^T dD/dd_j v) d_j``.

    Parameters
    ----------
    model : the club's model graph (any layout).

    Returns
    -------
    casadi.Function
        ``(ang, p) -> (M, K, D, A)``.
    """
    lay = model.layout
    nm = lay.n_modes
    q = ca.SX.sym("q", nm)
    qd = ca.SX.sym("qd", nm)
    ang = ca.SX.sym("ang", 2)
    p = ca.SX.sym("p", lay.n_params)
    B, h, Kq, G, Dqd, _ = model.terms(_clamped_state(model, q, qd, ang), p)
    fl = slice(lay.q[0], lay.nq)
    K = ca.jacobian(h[fl] + Kq[fl] + G[fl], q)
    D = ca.jacobian(h[fl] + Dqd[fl], qd)
    d = ca.vertcat(*[p[lay.param_index(f"d{j + 1}")] for j in range(nm)])
    A = ca.jacobian(ca.vec(D), d)
    rates_and_bend = ca.vertcat(q, qd)
    out = [ca.substitute(e, rates_and_bend, ca.SX.zeros(2 * nm)) for e in (B[fl, fl], K, D, A)]
    return ca.Function("clamped_linear", [ang, p], out, ["ang", "p"], ["M", "K", "D", "A"])


def clamp_point(club_or_subject: Club | Subject) -> tuple[np.ndarray, np.ndarray]:
    """The clamp's held angles ``(theta, beta)`` and the parameter vector (module docstring).

    Parameters
    ----------
    club_or_subject : a subject (clamped at its start pose, under its gravity) or a club alone
        (no pose, no gravity).

    Returns
    -------
    (ang, p) : the held ``(theta, beta)`` (rad) and the parameter vector of the club's layout.
    """
    if isinstance(club_or_subject, Subject):
        s = club_or_subject
        return np.array([s.swing.theta0, s.swing.beta0]), parameter_vector(s)
    club = club_or_subject
    values = club_moments(club)
    # the arm's and wrist's entries are not read by the clamped club's flexible rows; g0 = 0 is
    # the clamp without gravity
    p = np.array([float(values.get(name, 0.0)) for name in layout_for(club).param_names])
    return np.zeros(2), p


@dataclass(frozen=True)
class ClampedModes:
    """The modes of the model's linearised clamped club (lowest first).

    Attributes
    ----------
    omega : undamped natural angular frequencies (rad/s).
    vectors : (n, n), column ``k`` the mode in the assumed-mode coordinates, largest entry +1.
    modal_mass : ``v_k^T M v_k`` (kg).
    coupling : (n, n), ``C_kj = v_k^T (dD/dd_j) v_k``: mode ``k``'s modal damping per unit ``d_j``.
    modal_damping : ``v_k^T D v_k`` (N s/m) with the parameter vector's ``d``.
    """

    omega: np.ndarray
    vectors: np.ndarray
    modal_mass: np.ndarray
    coupling: np.ndarray
    modal_damping: np.ndarray

    @property
    def n(self) -> int:
        """Number of modes."""
        return self.omega.size

    @property
    def damping_ratios(self) -> np.ndarray:
        """``zeta_k = c_k / (2 omega_k m_k)``."""
        return self.modal_damping / (2 * self.omega * self.modal_mass)


def clamped_modes(club: Club | Subject, *, p: np.ndarray | None = None) -> ClampedModes:
    """The modes of ``club``'s clamped model (module docstring), from its own model graph.

    Parameters
    ----------
    club : a club (clamped without gravity) or a subject (clamped at its start pose under its
        gravity), of any layout the model supports.
    p : the parameter vector (default: the club's or subject's), e.g. with other ``d_i``.

    Returns
    -------
    ClampedModes
    """
    model = drag_free_model(club, "the clamped-club ring-down")
    lay = model.layout
    ang, p_club = clamp_point(club)
    p = p_club if p is None else p
    check_layout(lay, p, "the parameter vector of the clamped club's modes")
    M, K, D, A = (np.array(v) for v in clamped_linearisation(model)(ang, p))
    n = lay.n_modes
    # K is the Hessian of the potential and M of the kinetic energy: symmetric to round-off
    lam, V = eigh(0.5 * (K + K.T), 0.5 * (M + M.T))
    big = np.argmax(np.abs(V), axis=0)
    V = V / V[big, np.arange(n)]
    mass = np.einsum("ik,ij,jk->k", V, M, V)
    dD = A.reshape(n, n, n, order="F")  # dD/dd_j as dD[:, :, j] (casadi's vec is column-major)
    coupling = np.einsum("ik,ijl,jk->kl", V, dD, V)
    return ClampedModes(np.sqrt(lam), V, mass, coupling, np.einsum("ik,ij,jk->k", V, D, V))


def clamped_club_response(
    club_subject: Subject, q0: tuple[float, ...], duration_s: float, sample_rate_hz: float, substeps: int,
    p: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Tip acceleration of the clamped club released from modal amplitudes ``q0`` (noise-free).

    Parameters
    ----------
    club_subject : a :class:`~golfswing_ocp.params.Subject` (its club, start pose and parameters).
    q0 : initial modal amplitudes (m), one per mode of the club, released at rest.
    duration_s, sample_rate_hz : the record; ``substeps`` RK4 steps per sample.
    p : parameter vector (default: the subject's), e.g. with other d_i.

    Returns
    -------
    (t, tip_accel) sampled at ``sample_rate_hz``.
    """
    model = drag_free_model(club_subject, "the clamped-club ring-down")
    lay = model.layout
    if len(q0) != lay.n_modes:
        raise InputError(f"q0 has {len(q0)} modal amplitudes; the club's model is of layout {lay.describe()}")
    p = parameter_vector(club_subject) if p is None else p
    check_layout(lay, p, "the parameter vector p of the clamped-club ring-down")
    ode = _clamped_ode(model)
    z = ca.SX.sym("z", 2 * lay.n_modes)
    ang = ca.SX.sym("ang", 2)
    ps = ca.SX.sym("p", lay.n_params)
    hs = ca.SX.sym("h")
    # the model's RK4; the clamped club has no input, so its input samples are zeros
    z_next = rk4(lambda zz, _u, pp: ode(zz, ang, pp)[0], z, ca.DM.zeros(2, 3), ps, hs)
    step = ca.Function("clamped_rk4", [z, ang, ps, hs], [z_next])
    accel = ca.Function("clamped_tip_accel", [z, ang, ps], [ode(z, ang, ps)[1]])
    ang0 = np.array([club_subject.swing.theta0, club_subject.swing.beta0])
    n = int(round(duration_s * sample_rate_hz)) + 1
    h = 1.0 / (sample_rate_hz * substeps)
    z0 = np.r_[np.asarray(q0, dtype=float), np.zeros(lay.n_modes)]
    fine = np.array(step.mapaccum("clamped_record", (n - 1) * substeps)(z0, ang0, p, h))
    Z = np.vstack([z0, fine[:, substeps - 1 :: substeps].T])
    acc = np.array(accel.map(n)(Z.T, ang0, p)).ravel()
    return np.arange(n) / sample_rate_hz, acc


def synthetic_ringdown_log(
    subject: Subject,
    d: tuple[float, ...],
    q0: tuple[float, ...],
    duration_s: float,
    sample_rate_hz: float,
    substeps: int,
    noise_sigma: float,
    rng: np.random.Generator | None,
) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Columns and metadata of a simulated ring-down of ``subject``'s clamped club.

    The club's modal damping is set to ``d`` (recorded as ``true_d1``... ``true_dN``, with the
    true frequencies and damping ratios of the model's linearised clamped club,
    :func:`clamped_modes`); white Gaussian noise of
    ``noise_sigma`` (m/s^2) is added to the tip acceleration when ``rng`` is given.

    Parameters
    ----------
    subject : the subject whose club is clamped (any layout the model supports).
    d : modal damping (N s/m), one per mode of the club.
    q0, duration_s, sample_rate_hz, substeps : as for :func:`clamped_club_response`.
    noise_sigma : white noise on the tip acceleration (m/s^2); rng : its generator, or None.

    Returns
    -------
    (columns, metadata) : ``t`` and ``tip_accel``, and the log's metadata with the truth.
    """
    if len(d) != subject.club.modes:
        raise InputError(
            f"d has {len(d)} modal dampings; club {subject.club.name!r} has {subject.club.modes} modes"
        )
    p = set_parameters(parameter_vector(subject), **{f"d{i + 1}": v for i, v in enumerate(d)})
    t, acc = clamped_club_response(subject, q0, duration_s, sample_rate_hz, substeps, p=p)
    if rng is not None:
        acc = acc + noise_sigma * rng.standard_normal(acc.size)
    modes = clamped_modes(subject, p=p)
    meta: dict[str, object] = {
        "kind": "ringdown",
        "subject": subject.name,
        "sample_rate_hz": sample_rate_hz,
        "tip_accel_unit": "m/s^2",
        **{f"true_d{i + 1}": float(v) for i, v in enumerate(d)},
        **{f"true_f{i + 1}_hz": float(w / (2 * math.pi)) for i, w in enumerate(modes.omega)},
        **{f"true_zeta{i + 1}": float(v) for i, v in enumerate(modes.damping_ratios)},
        "noise_sigma_m_s2": noise_sigma if rng is not None else 0.0,
    }
    return {"t": t, "tip_accel": acc}, meta
