"""The simulator's lean RK4 step: the model's dynamics with its structure put to use.

:func:`golfswing_ocp.model.build_model` differentiates ``T`` and ``V`` as written and lets
common-subexpression elimination find the savings; its RK4 step is 1,124 operations for the
paper's shaft. CSE cannot see three things, which this module builds in:

* *Parameter-only work.* ``derive : p -> pd`` evaluates everything that depends only on the
  parameters once per swing: the inverse of the constant flexible mass block ``E = B_qq``, the
  products ``E^-1 s``, ``E^-1 r``, ``s^T E^-1 s``, ``s^T E^-1 r``, ``r^T E^-1 r``, the stiffness
  ``EI k``, the gravity moments. The step takes ``pd`` instead of ``p``.
* *Coordinates.* In ``(theta, psi, q)`` with ``psi = theta - beta`` the mass matrix depends on
  ``beta`` only through ``cos beta`` and ``sin beta`` and its first row couples to ``q`` through
  ``a1 (cos beta s + sin beta Sa q)``, so the 2x2 Schur complement
  ``S = A - C E^-1 C^T`` is a few products of the constants above. ``cos psi`` and ``sin psi``
  (gravity) come from those of ``theta`` and ``beta`` by the angle-sum identities, and those of
  the RK4 stages from the step's start by the same identities with a short polynomial of the
  stage's small increment (:func:`_rk4_turned`): one sin/cos pair of beta (and one of theta,
  with gravity) per step instead of per stage.
* *The solve.* ``B`` = [[A, C], [C^T, E]] with ``E`` constant: ``Q''`` by block elimination
  with ``E^-1`` from ``pd``.
* *Orthogonal modes.* The assumed modes are eigenmodes of the shaft with its head, so ``E`` and
  the stiffness ``k`` are diagonal up to quadrature rounding (~1e-14 of their diagonal).
  :func:`derive_for` detects that from ``p`` (:func:`orthogonal_modes`) and takes the variant
  that applies ``E^-1`` and ``EI k`` elementwise (612 instead of 648 operations for the paper's
  shaft); modes that are coupled take the general step.

The kinetic energy is the model's (module docstring of :mod:`golfswing_ocp.model`) rewritten in
those coordinates,

    T = 1/2 A0 theta'^2 + b12 theta' psi' + 1/2 Ic(q) psi'^2 + theta' c_theta . q' + psi' r . q'
        + 1/2 q'^T E q',   b12 = a1 (Su(q) cos beta + a1 s.q sin beta),

and its Coriolis and centrifugal terms ``h = d/dt(dT/dQ') - dT/dQ`` are worked out by hand
(:func:`_dynamics`): with ``X = d b12 / d beta`` they are ``h_theta = 2 Y psi' - X psi'^2``,
``h_psi = X theta'^2 + Ic' psi'`` and ``h_q = theta'^2 d c_theta/d beta - psi'^2 N q``. With
geometric stiffening ``B_qq`` stays constant (``T`` has no other ``q' q'`` term); what is no
longer constant is the coupling ``c_theta`` (``Sa q``) and ``Su(q)``, ``Ic(q)``. With
``[shaft] kinematics = "fourth_order"`` ``B_qq`` depends on q (``1/2 int u'^2 dm``) and the
premise of this step fails: that model's "lean" step is the graph's own ``Model.f`` with
``pd = p`` (:func:`_graph_step`). The state,
input and results are the model's. Being written by hand, the step is held against the graph:
``tests/test_leanstep.py`` checks :attr:`LeanStep.f` and :attr:`LeanStep.step` against
``Model.f`` and ``Model.step`` to 1e-12 on random states and parameters, for 1-3 modes, with
and without stiffening, gravity and the smooth stopper law. It is a second route to the model's
numbers, checked, never a second physics: a change to :func:`~golfswing_ocp.model.build_model`
that is not mirrored here fails that test.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from .model import NU, Layout, Model, explicit_inverse, param_names, rk4, stopper_torque, symmetric_matrix

__all__ = ["ORTHOGONAL_RTOL", "LeanStep", "derive_for", "lean_step", "orthogonal_modes"]


@dataclass(frozen=True, eq=False)  # identity hash, as Model's: built only by the cached lean_step
class LeanStep:
    """The lean dynamics of one model graph.

    Attributes
    ----------
    derive : ``p -> pd``, the parameter-only quantities, once per swing.
    f : ``(x, u, pd) -> xdot``, the forward dynamics of :attr:`Model.f`.
    step : ``(x, U, pd, h) -> x_next``, one RK4 step, as :attr:`Model.step` with ``pd``.
    """

    derive: ca.Function
    f: ca.Function
    step: ca.Function
    gravity: bool = True
    diagonal: bool = False
    #: ``(name, start, stop)`` of each derived quantity in ``pd`` (e.g. ``"K"``, the stiffness
    #: ``EI k``, which a co-design transcription rescales by its EI decision)
    pd_layout: tuple[tuple[str, int, int], ...] = ()

    @property
    def n_pd(self) -> int:
        return self.derive.nnz_out(0)

    def pd_slice(self, name: str) -> slice:
        """Where the derived quantity ``name`` sits in ``pd``."""
        for key, start, stop in self.pd_layout:
            if key == name:
                return slice(start, stop)
        raise KeyError(f"{name!r} is not a derived quantity of this step")


#: off-diagonal entries of the flexible mass block and the stiffness, relative to the geometric
#: mean of their diagonal entries, below which the modes count as orthogonal (the assumed modes
#: are eigenmodes of the shaft with its head: their off-diagonal entries are quadrature rounding,
#: ~1e-15; dropping them changes a swing by as little)
ORTHOGONAL_RTOL = 1e-12


@lru_cache(maxsize=32)
def lean_step(model: Model, gravity: bool = True, diagonal: bool = False, turned: bool = False) -> LeanStep:
    """The lean step of ``model`` (hard or smooth stopper law, any modes, stiffening or not).

    ``gravity=False`` drops the gravity terms: exact for the swings whose in-plane gravity
    ``g0`` is zero (the paper's horizontal plane), whose step then needs no sin/cos of theta.
    ``diagonal=True`` takes the flexible mass block ``Bq`` and the stiffness ``k`` as diagonal
    (their off-diagonal parameters are ignored): for modes orthogonal under both, as the
    eigenmodes are. ``turned=True`` takes the stages' sin and cos of the angles from the step's
    start (:func:`_rk4_turned`): the simulator's step, whose compiled kernel is latency-bound; the
    OCP keeps the classic stages (``turned=False``: fewer operations for its derivatives, and its
    steps are longer than the increments :func:`_turned` is exact for). :func:`derive_for` picks
    the variant from ``p``, turned. A fourth-order shaft's
    step, and a step with air drag (whose quadrature the hand-worked terms do not hold), is the
    graph's own (:func:`_graph_step`).
    """
    if model.layout.fourth_order or model.layout.aero:
        return _graph_step(model, gravity, diagonal)
    n, stiff = model.n_modes, model.stiffening
    names = param_names(n, stiff)
    p = ca.SX.sym("p", len(names))
    P = {name: p[i] for i, name in enumerate(names)}
    s = ca.vertcat(*(P[f"s{i}"] for i in range(1, n + 1)))
    r = ca.vertcat(*(P[f"r{i}"] for i in range(1, n + 1)))
    E = symmetric_matrix(P, "Bq", n)
    if diagonal:
        E = ca.diag(ca.diag(E))
        Ei = ca.diag(1.0 / ca.diag(E))
    else:
        Ei = explicit_inverse(E)
    Es, Er = Ei @ s, Ei @ r
    a1, g0 = P["a1"], P["g0"]
    Mq = symmetric_matrix(P, "M", n)
    # name -> expression in p; the step reads them back by name, with their shapes
    terms: dict[str, ca.SX] = {
        "A0": P["J1"] + P["Mc"] * a1**2,
        "a1Su": a1 * P["Su"],
        "a1sEs": a1 * a1 * ca.dot(s, Es),
        "a1sEr": a1 * ca.dot(s, Er),
        "c": P["c"], "k_s": P["k_s"], "c_s": P["c_s"], "beta_s": P["beta_s"],
        "eps_gap": P["eps_gap"], "eps_force": P["eps_force"],
        "a1s": a1 * s, "r": r, "d": ca.vertcat(*(P[f"d{i}"] for i in range(1, n + 1))),
        "Er": Er, "a1Es": a1 * Es,
        # diagonal: E^-1 and K as their diagonals, applied elementwise in the step
        "Ei": ca.diag(Ei) if diagonal else Ei,
        "K": P["EI"] * (ca.diag(symmetric_matrix(P, "k", n)) if diagonal else symmetric_matrix(P, "k", n)),
        "N": Mq - symmetric_matrix(P, "sc", n) if stiff else Mq,
        # the constant parts of S01 (without stiffening) and of S11 = Ic(q) - r.E^-1 r, summed once
        "a1Su_sEr": a1 * P["Su"] - a1 * ca.dot(s, Er), "Ic_rEr": P["Ic"] - ca.dot(r, Er),
    }  # fmt: skip
    if stiff:
        Sa = symmetric_matrix(P, "sa", n)
        terms |= {"a1Sa": a1 * Sa, "a1EiSa": a1 * (Ei @ Sa), "a1SaEr": a1 * (Sa @ Er)}
    if gravity:
        terms |= {"g_arm": g0 * (P["m1l1"] + P["Mc"] * a1), "g0Su": g0 * P["Su"], "g0_a1": g0 / a1,
                  "g0s": g0 * s}  # fmt: skip
        if stiff:
            terms |= {"g0Sa": g0 * symmetric_matrix(P, "sa", n)}
    flat = ca.vertcat(*(ca.vec(v) for v in terms.values()))
    derive = ca.Function("swing_derive", [p], [flat], ["p"], ["pd"], {"cse": True})

    pd = ca.SX.sym("pd", flat.numel())
    D, k, layout = {}, 0, []
    for key, v in terms.items():
        D[key] = ca.reshape(pd[k : k + v.numel()], *v.shape)
        layout.append((key, k, k + v.numel()))
        k += v.numel()
    x, u = ca.SX.sym("x", 2 * (2 + n)), ca.SX.sym("u", NU)
    f_expr = _dynamics(x, u, D, n, stiff, gravity, model.contact, diagonal)
    f = ca.Function("swing_lean_f", [x, u, pd], [f_expr], ["x", "u", "pd"], ["xdot"], {"cse": True})
    U, h = ca.SX.sym("U", NU, 3), ca.SX.sym("h")
    if turned:
        x_next = _rk4_turned(x, U, D, h, n, stiff, gravity, model.contact, diagonal)
    else:
        x_next = rk4(f, x, U, pd, h, paired=True)
    names = ["x", "U", "pd", "h"]
    step = ca.Function("swing_lean_rk4", [x, U, pd, h], [x_next], names, ["x_next"], {"cse": True})
    return LeanStep(derive, f, step, gravity, diagonal, tuple(layout))


def _turned(cs: tuple[ca.SX, ca.SX], d: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(cos, sin)`` of ``a + d`` from those of ``a``: the angle-sum identities with the Taylor
    polynomials of ``cos d`` (to ``d^6``) and ``sin d`` (to ``d^7``). Within a step the increment
    is ``d = h x rate``: ~3e-3 rad in the shipped swings (dt = 1e-4 s, rates below 30 rad/s), where
    the truncation (``d^8 / 8!``) is ~1e-25; it stays below double rounding up to |d| ~ 0.04 and
    below RK4's own error in the stage (order ``d^5``) for any |d| < 1."""
    c0, s0 = cs
    d2 = d * d
    cd = 1 - d2 * (1 / 2 - d2 * (1 / 24 - d2 / 720))
    sd = d * (1 - d2 * (1 / 6 - d2 * (1 / 120 - d2 / 5040)))
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


def _rk4_turned(
    x: ca.SX, U: ca.SX, D: dict, h: ca.SX, n: int, stiff: bool, gravity: bool, contact: str, diagonal: bool
) -> ca.SX:
    """:func:`~golfswing_ocp.model.rk4` (``paired``) of :func:`_dynamics`, with sin and cos of beta
    (and theta, with gravity) evaluated once, at the step's start: each later stage's, at the
    angle plus its increment ``c h k``, by :func:`_turned`. A stage's trigonometric calls are then
    a few products on a short chain from the start's instead of libm's (or libmvec's) sincos
    behind the stage's increment: more operations (612 against 551 for the paper's shaft, no
    gravity) but two sin/cos calls a step instead of eight, and the compiled kernel measured
    10-20 % faster a step (`golfswing
    bench`'s ``kernel_c_ms``; the VM's swing the same within the machine's noise), and no shipped
    swing's summary moved by more than 5e-14 relative (``tests/test_leanstep.py`` holds the step
    against ``Model.step`` to 1e-12)."""
    lay = Layout(n, stiff)
    angles = {"beta": lay.beta, "theta": lay.theta} if gravity else {"beta": lay.beta}
    start = {name: (ca.cos(x[i]), ca.sin(x[i])) for name, i in angles.items()}

    def stage(xs: ca.SX, u: ca.SX, fraction: ca.SX | None = None, k: ca.SX | None = None) -> ca.SX:
        # the stage's angle is x[i] + fraction k[i]: k's entry i is that angle's rate
        if k is None:
            return _dynamics(xs, u, D, n, stiff, gravity, contact, diagonal, start)
        trig = {name: _turned(start[name], fraction * k[i]) for name, i in angles.items()}
        return _dynamics(xs, u, D, n, stiff, gravity, contact, diagonal, trig)

    k1 = stage(x, U[:, 0])
    k2 = stage(x + h / 2 * k1, U[:, 1], h / 2, k1)
    k3 = stage(x + h / 2 * k2, U[:, 1], h / 2, k2)
    k4 = stage(x + h * k3, U[:, 2], h, k3)
    return x + h / 6 * ((k1 + k4) + 2 * (k2 + k3))


def _graph_step(model: Model, gravity: bool, diagonal: bool) -> LeanStep:
    """The fourth-order shaft's step, and air drag's: the graph's own ``Model.f`` with ``pd = p``.

    A fourth-order shaft's flexible mass block ``B_qq(q)`` is not constant (the term
    ``1/2 int u'^2 dm``), so the lean step's premise (``E^-1`` once per swing) fails; CSE on the
    differentiated ``T`` is then the whole saving. Air drag's generalised force
    (:mod:`golfswing_ocp.aero`) is a quadrature the hand-worked terms do not hold. ``gravity``
    and ``diagonal`` name the variant for the caches only: the graph holds every term.
    """
    p = ca.SX.sym("p", model.layout.n_params)
    derive = ca.Function("swing_derive", [p], [p], ["p"], ["pd"], {"cse": True})
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", NU)
    U, h = ca.SX.sym("U", NU, 3), ca.SX.sym("h")
    f = ca.Function("swing_lean_f", [x, u, p], [model.f(x, u, p)], ["x", "u", "pd"], ["xdot"], {"cse": True})
    x_next = rk4(model.f, x, U, p, h, paired=True)
    step = ca.Function("swing_lean_rk4", [x, U, p, h], [x_next], ["x", "U", "pd", "h"], ["x_next"],
                       {"cse": True})  # fmt: skip
    i_ei = model.layout.param_index("EI")  # "K": the stiffness scale a co-design's ei replaces
    return LeanStep(derive, f, step, gravity, diagonal, (("p", 0, p.numel()), ("K", i_ei, i_ei + 1)))


def _dynamics(
    x: ca.SX, u: ca.SX, D: dict, n: int, stiff: bool, gravity: bool, contact: str, diagonal: bool = False,
    trig: dict | None = None,
) -> ca.SX:
    """``xdot`` in the model's state (theta, beta, q, rates), solved in (theta, psi, q); ``trig``
    the (cos, sin) of ``"beta"`` (and ``"theta"``) at ``x`` where known (:func:`_rk4_turned`)."""
    lay = Layout(n, stiff)
    q, qd = x[lay.q[0] : lay.nq], x[lay.q_dot[0] :]
    be, thd, bed = x[lay.beta], x[lay.theta_dot], x[lay.beta_dot]
    psid = thd - bed
    cb, sb = (ca.cos(be), ca.sin(be)) if trig is None else trig["beta"]

    # B Q'' + h: B from T in these coordinates (module docstring); h = d/dt(dT/dQ') - dT/dQ
    # worked out by hand, with X = d b12 / d beta
    a1s = D["a1s"]
    Sv1, Svd1 = ca.dot(a1s, q), ca.dot(a1s, qd)  # a1 s.q, a1 s.q'
    Nq = D["N"] @ q
    vt2, vp2, psid2 = thd * thd, psid * psid, 2 * psid
    if stiff:
        a1Su = D["a1Su"] - 0.5 * ca.dot(q, D["a1Sa"] @ q)
        Y = sb * Svd1 - cb * ca.dot(D["a1Sa"] @ q, qd)
        h_q_arm = vt2 * (cb * (D["a1Sa"] @ q) - sb * a1s)
    else:
        a1Su = D["a1Su"]
        Y = sb * Svd1
        h_q_arm = -(vt2 * sb) * a1s  # theta'^2 (-sb a1 s), one product fewer per mode
    X = Sv1 * cb - a1Su * sb
    h_t = Y * psid2 - X * vp2
    if stiff:
        h_t = h_t + sb * ca.bilin(D["a1Sa"], qd, qd)
    h_p = X * vt2 + ca.dot(Nq, qd) * psid2
    h_q = h_q_arm - vp2 * Nq

    # generalised forces in (theta, psi, q): the wrist's torques act on beta = theta - psi
    tau_stop = stopper_torque(
        be - D["beta_s"], bed, D["k_s"], D["c_s"],
        smooth=contact == "smooth", eps_gap=D["eps_gap"], eps_force=D["eps_force"],
    )  # fmt: skip
    F_be = u[1] + tau_stop - D["c"] * bed
    rhs_t = u[0] + F_be - h_t
    rhs_p = -F_be - h_p
    rhs_q = -h_q - (D["K"] * q if diagonal else D["K"] @ q) - D["d"] * qd
    if gravity:
        cth, sth = (ca.cos(x[lay.theta]), ca.sin(x[lay.theta])) if trig is None else trig["theta"]
        cps, sps = cth * cb + sth * sb, sth * cb - cth * sb  # psi = theta - beta
        g_Su = D["g0Su"]  # g0 Su(q)
        rhs_q = rhs_q - D["g0s"] * cps
        if stiff:
            gw = D["g0Sa"] @ q
            g_Su = g_Su - 0.5 * ca.dot(q, gw)
            rhs_q = rhs_q + gw * sps
        rhs_t = rhs_t - D["g_arm"] * cth
        rhs_p = rhs_p - (g_Su * cps - D["g0_a1"] * Sv1 * sps)

    # block solve with E^-1 constant: the Schur complement of E in (theta, psi)
    if stiff:
        Ei_c = cb * D["a1Es"] + sb * (D["a1EiSa"] @ q)  # E^-1 c_theta
        c_th = cb * a1s + sb * (D["a1Sa"] @ q)
        S00 = D["A0"] - ca.dot(c_th, Ei_c)
        S01 = a1Su * cb + Sv1 * sb - cb * D["a1sEr"] - sb * ca.dot(D["a1SaEr"], q)  # b12 - ...
    else:
        Ei_c = cb * D["a1Es"]
        S00 = D["A0"] - D["a1sEs"] * cb**2
        S01 = D["a1Su_sEr"] * cb + Sv1 * sb  # b12 - a1 s.E^-1 r cos beta, the constants summed
    S11 = D["Ic_rEr"] + ca.dot(q, Nq)  # Ic(q) - r.E^-1 r
    r_t = rhs_t - ca.dot(Ei_c, rhs_q)
    r_p = rhs_p - ca.dot(D["Er"], rhs_q)
    det = S00 * S11 - S01 * S01
    thdd = (S11 * r_t - S01 * r_p) / det
    psdd = (S00 * r_p - S01 * r_t) / det
    qdd = (D["Ei"] * rhs_q if diagonal else D["Ei"] @ rhs_q) - Ei_c * thdd - D["Er"] * psdd
    return ca.vertcat(thd, bed, qd, thdd, thdd - psdd, qdd)


def derive_for(model: Model, p: np.ndarray) -> tuple[LeanStep, np.ndarray]:
    """The lean step for the parameters ``p`` and their derived vectors ``pd``.

    ``p`` is one parameter vector or a matrix of them (one column a lane; ``pd`` alike). The
    gravity-free variant is taken exactly when every ``g0`` is zero, where its dropped terms are.
    """
    p = np.asarray(p, dtype=float)
    P = p.reshape(model.layout.n_params, -1)
    if P.shape[1] == 1:  # one swing: p derived once, not per call (`golfswing bench`)
        lean, pd = _derive_one(model, P.tobytes())
        pd = pd.copy()
        return lean, pd if p.ndim == 1 else pd[:, None]
    lean = _variant_for(model, P)
    pd = np.asarray(lean.derive.map(P.shape[1])(P)).reshape(lean.n_pd, P.shape[1])
    return lean, pd


def orthogonal_modes(model: Model, P: np.ndarray) -> bool:
    """Whether the flexible mass block and the stiffness are diagonal (to :data:`ORTHOGONAL_RTOL`)
    for every column of the parameter matrix ``P``."""
    n = model.n_modes
    idx = {name: i for i, name in enumerate(model.layout.param_names)}
    for prefix in ("Bq", "k"):
        diag = [P[idx[f"{prefix}{i}{i}"]] for i in range(1, n + 1)]
        for i in range(n):
            for j in range(i + 1, n):
                off = np.abs(P[idx[f"{prefix}{i + 1}{j + 1}"]])
                if np.any(~(off <= ORTHOGONAL_RTOL * np.sqrt(np.abs(diag[i] * diag[j])))):
                    return False
    return True


def _variant_for(model: Model, P: np.ndarray) -> LeanStep:
    g0 = P[model.layout.param_index("g0")]
    return lean_step(model, bool(np.any(g0 != 0.0)), orthogonal_modes(model, P), turned=True)


@lru_cache(maxsize=64)
def _derive_one(model: Model, p_bytes: bytes) -> tuple[LeanStep, np.ndarray]:
    P = np.frombuffer(p_bytes).reshape(-1, 1)
    lean = _variant_for(model, P)
    return lean, np.asarray(lean.derive(P)).ravel()
