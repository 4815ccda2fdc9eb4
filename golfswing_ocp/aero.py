"""Air drag on the club (issue 21): its generalised force, in the model's one graph.

The paper neglects the air's drag on the club and blames its experiment's club-angle errors on
it. With a club file's ``[shaft.aero]`` and ``[head.aero]`` (:class:`~golfswing_ocp.params.Aero`)
the model adds

* on every piece of shaft the cross-flow force per unit length
  ``f = -1/2 rho_air C_d b(x) |v_n| v_n n``, ``n`` the unit normal to the *deflected* shaft's
  local axis ``dr/dx``, ``v_n = v . n`` the velocity across it, ``b(x)`` the width facing the
  flow (a flat bar's width, a round tube's diameter); the flow along the axis is not resisted
  (skin friction, two orders smaller, is neglected, as in the issue's estimate);
* on the head, a sphere, ``F = -1/2 rho_air (C_d A)_head |v| v``.

They enter the equations of motion as the generalised force ``Q = sum_k J_k^T F_k`` with
``J_k = dr_k / dQ`` the Jacobian of the point's position in the model's own kinematics (the
shaft point of :attr:`Model.points`: bending and, with stiffening, the second-order shortening),
obtained by CasADi's differentiation, so the point's velocity ``J_k Q'`` includes the
deflection's rate and the shortening's. The shaft's integral is a Gauss-Legendre quadrature of
:data:`AERO_NODES` nodes over the shaft's length, chosen by convergence (docs/aero.md,
``tests/test_aero.py``). With ``kinematics = "fourth_order"`` the stations keep the second-order
shortening (the fourth-order term moves a station by ``1/8 int v'^4``, ~1e-4 m at the paper's
deflections, where the drag's lever arm is ~0.5 m).

``|v_n| v_n`` is C^1 (CasADi's derivative of ``|v_n|`` at 0 is 0). ``|v| v`` is C^1 too, but
its square root has no derivative at ``v = 0``, and CasADi's chain rule makes that ``0 * inf``:
the Jacobian of ``f`` at rest, which the step rule takes at the swing's start, would be NaN.
The head's ``|v|`` is therefore ``sqrt(v . v + eps_drag^2)``, ``eps_drag`` (m/s) a parameter
(:func:`golfswing_ocp.model.parameter_vector`'s default :data:`EPS_DRAG`): it changes the
head's force by at most ``eps_drag / |v|`` of itself, and the swing's summaries by less than
1e-9 (``tests/test_aero.py``), and makes the force's Jacobian at rest exactly zero, as the law's.

The parameter vector carries the drag's scalars ``rho_air``, ``cd`` (the shaft's ``C_d``),
``cdA_head`` and ``eps_drag`` and, per node ``k``, the quadrature weight times the width ``aw<k>`` (m^2), the
node ``ax<k>`` (m from the grip end), the shapes ``aphi<i>_<k>``, their slopes ``adphi<i>_<k>``
and, with stiffening, ``aS<ij>_<k>`` (the upper triangle of ``S(x_k)``): :func:`param_names`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .modes import ModeSet, ProfileModeSet
from .params import Club

__all__ = [
    "AERO_NODES", "EPS_DRAG", "aero_scalars", "drag_loads", "param_names", "station_values",
]  # fmt: skip

#: Gauss-Legendre nodes of the shaft's drag integral, chosen by convergence on R_aero's swing
#: (tests/test_aero.py::test_quadrature_converges, docs/aero.md): the largest error of the
#: shaft's generalised force over the swing, relative to its 96-node value, is 3.8e-4 with 4
#: nodes, 1.2e-7 with 6, 1e-9 with 8 and 1e-10 with 12. ``|v_n| v_n`` has a kink where the shaft's
#: normal velocity changes sign, so past 8 nodes the convergence is algebraic; 8 put the force's
#: error seven orders below the drag's 5 % effect on the head speed. (The parameter vector's
#: length must differ from every other layout's: model._LAYOUTS checks that at import.)
AERO_NODES = 8
#: Default of the head's speed regularisation ``eps_drag`` (m/s, module docstring): a millionth
#: of a metre per second, far below any speed of a swing, far above the rounding of the head's squared speed.
EPS_DRAG = 1e-6


def _require_aero(club: Club) -> None:
    if club.aero is None:
        raise ValueError(f"club '{club.name}' has no [shaft.aero]: no drag parameters to give")


def _upper_pairs(n: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(n) for j in range(i, n)]


def param_names(n_modes: int, stiffening: bool, nodes: int = AERO_NODES) -> tuple[str, ...]:
    """The drag's entries of the parameter vector (they follow all others): see the module.
    ``nodes`` other than :data:`AERO_NODES` serve the convergence study only."""
    names = ["rho_air", "cd", "cdA_head", "eps_drag"]
    for k in range(1, nodes + 1):
        names += [f"aw{k}", f"ax{k}"]
        names += [f"aphi{i + 1}_{k}" for i in range(n_modes)]
        names += [f"adphi{i + 1}_{k}" for i in range(n_modes)]
        if stiffening:
            names += [f"aS{i + 1}{j + 1}_{k}" for i, j in _upper_pairs(n_modes)]
    return tuple(names)


def _nodes(length: float, nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on the shaft ``[0, length]``."""
    t, w = np.polynomial.legendre.leggauss(nodes)
    return 0.5 * length * (t + 1.0), 0.5 * length * w


def station_values(club: Club, modes: ModeSet | ProfileModeSet, nodes: int = AERO_NODES) -> dict[str, float]:
    """The club's quadrature stations (``aw``, ``ax``, ``aphi``, ``adphi``, ``aS``) as named numbers."""
    _require_aero(club)
    x, w = _nodes(club.a3, nodes)
    weight = w * club.aero.width_at(x)
    phi, dphi = modes.shape(x), modes.shape(x, 1)
    S = modes.shortening(x) if club.geometric_stiffening else None
    out: dict[str, float] = {}
    for k in range(nodes):
        out[f"aw{k + 1}"], out[f"ax{k + 1}"] = float(weight[k]), float(x[k])
        for i in range(modes.n):
            out[f"aphi{i + 1}_{k + 1}"] = float(phi[i, k])
            out[f"adphi{i + 1}_{k + 1}"] = float(dphi[i, k])
        if S is not None:
            for i, j in _upper_pairs(modes.n):
                out[f"aS{i + 1}{j + 1}_{k + 1}"] = float(S[i, j, k])
    return out


def aero_scalars(club: Club, eps_drag: float = EPS_DRAG) -> dict[str, float]:
    """The drag's scalars of a club with ``[shaft.aero]``: air density, the shaft's C_d, the
    head's drag area, and the head speed's regularisation ``eps_drag`` (m/s)."""
    _require_aero(club)
    a = club.aero
    return {"rho_air": a.air_density, "cd": a.drag_coefficient, "cdA_head": a.head_drag_area,
            "eps_drag": eps_drag}  # fmt: skip


def drag_loads(
    P: dict[str, ca.SX],
    Q: ca.SX,
    Qd: ca.SX,
    W: ca.SX,
    e_ps: ca.SX,
    n_ps: ca.SX,
    r_head: ca.SX,
    n_modes: int,
    stiffening: bool,
    nodes: int = AERO_NODES,
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """The drag's generalised force ``Q = sum_k J_k^T F_k`` on the coordinates ``Q``, and its
    resultant on the club, from the same point forces.

    Newton-Euler on the club needs the resultant and its moment: the club's momentum changes
    under the wrist's force, gravity and the drag, so the loads the wrist and its sensor carry
    (:attr:`golfswing_ocp.model.Model.loads`) are the momentum's rate less gravity less the drag.

    Parameters
    ----------
    P : the model's parameters by name (with :func:`param_names`).
    Q, Qd : generalised coordinates ``(theta, beta, q)`` and their rates.
    W, e_ps, n_ps : the wrist and the grip frame, as the model builds them.
    r_head : the head point of the model (shaft tip, bending and shortening included).
    n_modes, stiffening : the shaft options of the graph.
    nodes : the quadrature's nodes (:data:`AERO_NODES`; others for the convergence study).

    Returns
    -------
    ``(Q_drag, F, M_O)``: the ``2 + n_modes`` generalised forces (N m on the angles, N on the
    modal amplitudes), the sum of the drag forces on the club (world frame, N) and their moment
    about the shoulder O, the origin (N m).
    """
    q = Q[2:]
    half_rho = 0.5 * P["rho_air"]
    total = ca.SX.zeros(Q.numel())
    resultant, moment = ca.SX.zeros(2), ca.SX.zeros(1)
    for k in range(1, nodes + 1):
        phi = ca.vertcat(*(P[f"aphi{i + 1}_{k}"] for i in range(n_modes)))
        dphi = ca.vertcat(*(P[f"adphi{i + 1}_{k}"] for i in range(n_modes)))
        v, slope = ca.dot(phi, q), ca.dot(dphi, q)
        along, axial = P["a2"] + P[f"ax{k}"], 1.0
        if stiffening:
            S = ca.SX(n_modes, n_modes)
            for i, j in _upper_pairs(n_modes):
                S[i, j] = S[j, i] = P[f"aS{i + 1}{j + 1}_{k}"]
            along = along - 0.5 * ca.bilin(S, q, q)
            axial = 1.0 - 0.5 * slope**2  # d/dx of x - 1/2 q^T S(x) q, with S' = phi' phi'^T
        r = W + along * e_ps + v * n_ps  # the shaft point of Model.points
        tangent = axial * e_ps + slope * n_ps  # dr/dx: the deflected shaft's local axis
        normal = ca.vertcat(-tangent[1], tangent[0]) / ca.norm_2(tangent)
        J = ca.jacobian(r, Q)
        v_n = ca.dot(ca.mtimes(J, Qd), normal)
        force = -half_rho * P["cd"] * P[f"aw{k}"] * ca.fabs(v_n) * v_n * normal
        total = total + ca.mtimes(J.T, force)
        resultant, moment = resultant + force, moment + _cross(r, force)
    J = ca.jacobian(r_head, Q)
    v_head = ca.mtimes(J, Qd)
    speed = ca.sqrt(ca.dot(v_head, v_head) + P["eps_drag"] ** 2)  # module docstring: why eps_drag
    force = -half_rho * P["cdA_head"] * speed * v_head
    return total + ca.mtimes(J.T, force), resultant + force, moment + _cross(r_head, force)


def _cross(a: ca.SX, b: ca.SX) -> ca.SX:
    """The z-component of the planar cross product ``a x b``."""
    return a[0] * b[1] - a[1] * b[0]
