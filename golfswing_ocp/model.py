"""The flexible-club swing dynamics, written once as a CasADi SX graph.

State ``x = (theta, beta, q_1..q_n, theta', beta', q_1'..q_n')``, input ``u = (tau1, tau2_active)``,
parameters ``p`` (see :func:`param_names`; build them with :func:`parameter_vector`). The number
of modes ``n`` (1-6) and the geometric stiffening are the club's shaft options
(``[shaft] modes``, ``geometric_stiffening``): :func:`model_for` builds the graph of a club, and
the built :class:`Model` carries its own state size and parameter layout. The module constants
:data:`NX`, :data:`STATE_NAMES` and :data:`PARAM_NAMES` are those of the paper's model (two
modes, no stiffening).

The Lagrangian of SPEC section 1 is written in terms of the club's *mass moments* about the
wrist, taken in the grip frame ``(e_psi, n_psi)``. A club point at ``xi e_psi + v n_psi`` from
the wrist W, with ``v = sum_i phi_i(x) q_i`` on the shaft, moves with

    r' = W' + (xi' - psi' v) e_psi + (v' + psi' xi) n_psi,

so integrating ``1/2 |r'|^2 dm`` over grip, shaft and head needs only the moments
``M, S_u, I_uu`` and the modal integrals of :mod:`golfswing_ocp.modes`. In the paper's model
``xi = a2 + x`` is fixed: that is the exact assumed-mode Lagrangian, not an approximation of it.

Geometric stiffening adds the shaft's axial shortening ``u(x) = -1/2 q^T S(x) q`` to ``xi``
(and to the head point). ``T`` is then kept to second order in the elastic coordinates
(``q`` and ``q'`` counted alike): the terms that stay are ``W' . e_psi int u' dm`` and
``psi' W' . n_psi int u dm`` (the wrist's acceleration loading the shaft axially) and
``psi'^2 int (a2 + x) u dm`` (the centrifugal tension), all quadratic forms in q whose matrices
(``sa``, ``sc``, ``sL``) are computed once per club. The dropped terms are third and fourth order
(``psi' int (v' u - v u') dm``, ``1/2 int (u'^2 + psi'^2 u^2) dm``): they are of the order of the
error of ``u`` itself, and only they would make ``T`` a sum of squares, so ``B`` stays positive
definite only while the deflection is moderate. The equations of motion are thereby consistent
to first order in q: the linear beam with its geometric stiffness. By default (the
fourth-order terms, tensors of n^4 slope-product integrals, cost ~6.5x the step: the option
below) a stiffened swing is refused where B's Schur complement has
lost half its determinant (:data:`MASS_MARGIN_MIN`, checked on every step inside the
simulator's chunk graph, :mod:`golfswing_ocp.simulate`): for the robot's club at a tip deflection
of about 0.19 m, three times the paper's swings, where the linear beam itself no longer holds.

With ``[shaft] kinematics = "fourth_order"`` (:data:`~golfswing_ocp.params.KINEMATICS`, an
option of the stiffened shaft, default off) ``T`` and ``V`` are complete to fourth order: the
inextensible shaft shortens by ``u = int_0^x (sqrt(1 - v'^2) - 1) ds``, to fourth order
``u2 + u4`` with ``u2 = -1/2 q^T S(x) q`` and ``u4 = -1/8 int_0^x v'^4 ds``; the second-order
terms above are joined by the same terms with ``u4``, the kinetic terms
``psi' int (v' u2 - v u2') dm`` and ``1/2 int (u2'^2 + psi'^2 u2^2) dm``, and in ``V`` the exact
curvature ``v'' / sqrt(1 - v'^2)``, ``1/2 int EI v''^2 v'^2 dx``; their tensors (``uu``, ``vu``,
``ra``, ``rc``, ``rL``, ``kv``: :func:`golfswing_ocp.modes.fourth_order_integrals`) are computed
once per club. All of them are needed: under R's optimal torque (a 95 mm peak tip deflection)
the second-order graph is 0.15 % slow against the exact-kinematics chain of
``tests/chain_model.py``; the kinetic terms alone make it 0.6 % fast, the curvature alone 0.5 %
slow; all together it is within 0.02 % (``tests/test_replay.py``). ``B_qq`` then depends on q
(through ``1/2 int u2'^2 dm``), the step costs ~6.5x the operations (docs/shaft.md), and the
refusal of :data:`MASS_MARGIN_MIN` comes at about 0.29 m. :attr:`Model.points` (drawing only)
keeps the second-order shortening.

With a club's ``[shaft.aero]`` (issue 21) the air's drag on the shaft and the head enters as the
generalised force ``Q = sum J^T F`` of :mod:`golfswing_ocp.aero`, added to the right-hand side
last (so that zero drag is the drag-free graph bit for bit); :attr:`Model.drag` gives it and its
power. Without the keys the graph is the drag-free one, unchanged.

``B``, ``h``, ``K q``, ``G`` and ``D q'`` are obtained from ``T``, ``V`` and the Rayleigh function
by CasADi's differentiation. The forward dynamics solves ``B Q'' = rhs`` by block elimination:
``B_qq`` (the flexible block) is constant (with fourth-order kinematics it depends on q), so
only a 2x2 Schur complement in (theta, beta) is inverted, explicitly. With
common-subexpression elimination that is the whole cost.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache
from typing import Any

import casadi as ca
import numpy as np

from . import aero as _aero
from .errors import InputError
from .modes import (
    ModeSet,
    ProfileModeSet,
    fourth_order_integrals,
    pair_terms,
    quartic_terms,
    shortening_integrals,
    solve_modes,
    solve_profile_modes,
)
from .params import KINEMATICS, MAX_MODES, Club, Subject
from .roots import bracketed_roots

__all__ = [
    "NU",
    "NX",
    "PAPER_LAYOUT",
    "PARAM_NAMES",
    "STATE_NAMES",
    "MASS_MARGIN_MIN",
    "Layout",
    "Model",
    "ModelValidityError",
    "build_model",
    "check_layout",
    "check_state",
    "club_modes",
    "club_moments",
    "layout_for",
    "layout_of",
    "mass_margin_error",
    "model_for",
    "paper_model",
    "drag_free_model",
    "explicit_inverse",
    "require_drag_free",
    "second_order_tip_limit",
    "second_order_tip_limits",
    "within_tip_limit",
    "within_tip_limits",
    "param_names",
    "parameter_block",
    "parameter_vector",
    "rk4",
    "set_parameters",
    "shaft_stations",
    "state_names",
    "stopper_torque",
    "symmetric_matrix",
]

def state_names(n_modes: int = 2) -> tuple[str, ...]:
    """The state of the model with ``n_modes`` modes: angles, modal amplitudes, then their rates."""
    q = tuple(f"q{i}" for i in range(1, n_modes + 1))
    return ("theta", "beta", *q, "theta_dot", "beta_dot", *(f"{v}_dot" for v in q))


def _check_kinematics(stiffening: bool, kinematics: str) -> None:
    if kinematics not in KINEMATICS:
        raise ValueError(f"kinematics must be one of {KINEMATICS}, got {kinematics!r}")
    if kinematics != "second_order" and not stiffening:
        raise ValueError(f"kinematics = {kinematics!r} needs geometric stiffening (what it completes)")


@lru_cache(maxsize=64)
def param_names(
    n_modes: int = 2, stiffening: bool = False, kinematics: str = "second_order", aero: bool = False
) -> tuple[str, ...]:
    """Layout of the parameter vector ``p``. Club moments are about the wrist, in the grip frame.

    ``J1`` arm inertia about the shoulder (kg m^2); ``m1l1`` arm mass times its centre-of-mass
    distance (kg m, gravity only); ``a1`` arm length (m); ``g0`` in-plane gravity (m/s^2);
    ``Mc`` club mass, sensor body + grip + shaft + head (kg); ``ms`` sensor body mass (kg);
    ``Su`` club first moment along the grip axis (kg m); ``Ic`` club rigid inertia about the
    wrist, rotary inertias included (kg m^2); ``s<i>`` int phi_i dm over shaft + head (kg);
    ``r<i>`` int (a2 + x) phi_i dm + JR phi_i'(L) (kg m), the psi'-q_i' coupling;
    ``M<ij>`` int phi_i phi_j dm, shaft + head (kg); ``Bq<ij>`` the flexible mass block, head
    inertia included (kg); ``k<ij>`` int (EI(x)/EI) phi_i'' phi_j'' dx (1/m^3); ``EI`` bending
    stiffness (scale) (N m^2); ``c`` wrist damping (N m s/rad); ``d<i>`` modal damping (N s/m);
    ``k_s, c_s, beta_s`` stopper; ``eps_gap, eps_force`` smoothing widths of the smooth contact
    law (rad, N m); ``a2, a3`` grip and shaft lengths (m); ``phi<i>L`` tip values of the shapes.
    With stiffening (the shortening ``u = -1/2 q^T S(x) q``): ``sa<ij>`` int S_ij dm (kg/m),
    ``sc<ij>`` int (a2 + x) S_ij dm (kg), the centrifugal geometric stiffness, ``sL<ij>`` S_ij(L)
    (1/m). Matrices are listed by their upper triangle, row by row. The paper's model (two modes,
    no stiffening) is :data:`PARAM_NAMES`; the stiffening entries come after the others, so the
    indices of the common names do not depend on it. With ``kinematics = "fourth_order"`` the
    integrals of :func:`~golfswing_ocp.modes.fourth_order_integrals` follow (``uu``, ``vu`` on
    the mode pairs, ``ra, rc, rL, kv`` on the quartic monomials). With ``aero`` (a club with
    ``[shaft.aero]``) the drag's entries of :func:`golfswing_ocp.aero.param_names` come last.
    """
    if not 1 <= n_modes <= MAX_MODES:
        raise ValueError(f"the model has 1 to {MAX_MODES} modes, got {n_modes}")
    _check_kinematics(stiffening, kinematics)
    idx = range(1, n_modes + 1)

    def upper(prefix: str) -> tuple[str, ...]:
        return tuple(f"{prefix}{i}{j}" for i in idx for j in idx if j >= i)

    names = (
        "J1", "m1l1", "a1", "g0", "Mc", "ms", "Su", "Ic",
        *(f"s{i}" for i in idx), *(f"r{i}" for i in idx),
        *upper("M"), *upper("Bq"), *upper("k"),
        "EI", "c", *(f"d{i}" for i in idx),
        "k_s", "c_s", "beta_s", "eps_gap", "eps_force", "a2", "a3",
        *(f"phi{i}L" for i in idx),
    )  # fmt: skip
    drag = _aero.param_names(n_modes, stiffening) if aero else ()
    if not stiffening:
        return names + drag
    if kinematics == "second_order":
        return names + upper("sa") + upper("sc") + upper("sL") + drag
    pairs = [f"{i + 1}{j + 1}" for i, j in pair_terms(n_modes)]
    fourth = (
        *(f"uu{a}{b}" for ia, a in enumerate(pairs) for b in pairs[ia:]),
        *(f"vu{i}{a}" for i in idx for a in pairs),
        *(f"{prefix}{''.join(str(i + 1) for i in c)}" for prefix in ("ra", "rc", "rL", "kv")
          for c in quartic_terms(n_modes)),
    )  # fmt: skip
    return names + upper("sa") + upper("sc") + upper("sL") + fourth + drag


@dataclass(frozen=True)
class Layout:
    """The sizes and indices of one variant of the model graph, in the spirit of acados's ``dims``.

    A job never assumes the paper's two modes: it asks the :class:`Model` it holds for its
    ``layout`` (or builds one with :meth:`of` from a parameter vector) and takes every size,
    name and index from it. :data:`PAPER_LAYOUT` is the paper's instance (SPEC 1).

    Parameters
    ----------
    n_modes : int
        The shaft's assumed modes, 1 to :data:`MAX_MODES`.
    stiffening : bool
        The shaft's geometric stiffening (its shortening under bending).
    kinematics : str
        ``"second_order"`` or, with stiffening, ``"fourth_order"``.
    aero : bool
        Air drag on the shaft and the head.

    Raises
    ------
    ValueError
        ``n_modes`` out of range, an unknown ``kinematics``, or fourth order without stiffening.

    Examples
    --------
    >>> lay = Layout(n_modes=3, stiffening=True)
    >>> lay.nx, lay.theta, lay.beta, lay.q, lay.beta_dot
    (10, 0, 1, (2, 3, 4), 6)
    >>> lay.locked  # the wrist's angle and rate, held while the stopper carries the club
    (1, 6)
    >>> lay.describe()
    '10 states (3 modes, stiffened)'
    """

    n_modes: int = 2
    stiffening: bool = False
    #: ``[shaft] kinematics`` (:data:`~golfswing_ocp.params.KINEMATICS`): the stiffened shaft to
    #: second order (the default) or fourth order, whose parameter vector is longer
    kinematics: str = "second_order"
    #: air drag on the shaft and the head (a club with ``[shaft.aero]``, :mod:`golfswing_ocp.aero`)
    aero: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.n_modes <= MAX_MODES:
            raise ValueError(f"the model has 1 to {MAX_MODES} modes, got {self.n_modes}")
        _check_kinematics(self.stiffening, self.kinematics)

    @classmethod
    def of(cls, p: np.ndarray) -> Layout:
        """The layout of a parameter vector, told by its length (every layout has its own)."""
        found = _LAYOUTS.get(np.size(p))
        if found is None:
            raise ValueError(f"a parameter vector of {np.size(p)} entries matches no model layout")
        return found

    @property
    def state_names(self) -> tuple[str, ...]:
        return state_names(self.n_modes)

    @property
    def param_names(self) -> tuple[str, ...]:
        return param_names(self.n_modes, self.stiffening, self.kinematics, self.aero)

    @property
    def fourth_order(self) -> bool:
        """The stiffened shaft complete to fourth order (``kinematics = "fourth_order"``)."""
        return self.kinematics == "fourth_order"

    @property
    def nx(self) -> int:
        """State size ``2 (2 + n_modes)``: angles, modal amplitudes, then their rates."""
        return 2 * (2 + self.n_modes)

    @property
    def nq(self) -> int:
        """Generalised coordinates ``2 + n_modes``."""
        return 2 + self.n_modes

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    @property
    def theta(self) -> int:
        return 0

    @property
    def beta(self) -> int:
        return 1

    @property
    def q(self) -> tuple[int, ...]:
        """The modal amplitudes' indices in the state."""
        return tuple(range(2, self.nq))

    @property
    def theta_dot(self) -> int:
        return self.nq

    @property
    def beta_dot(self) -> int:
        return self.nq + 1

    @property
    def q_dot(self) -> tuple[int, ...]:
        return tuple(range(self.nq + 2, self.nx))

    @property
    def locked(self) -> tuple[int, int]:
        """The states the stopper holds while it carries the club: the wrist angle and rate."""
        return (self.beta, self.beta_dot)

    def param_index(self, name: str) -> int:
        """Position of the parameter ``name`` in ``p``; a KeyError names the layout."""
        try:
            return self.param_names.index(name)
        except ValueError:
            raise KeyError(f"{self.describe()} has no parameter {name!r}") from None

    def describe(self) -> str:
        """How messages name the layout: ``'8 states (2 modes, not stiffened)'``, ``'8 states
        (2 modes, stiffened, fourth-order kinematics)'``."""
        stiff = "stiffened" if self.stiffening else "not stiffened"
        if self.fourth_order:
            stiff += ", fourth-order kinematics"
        if self.aero:
            stiff += ", air drag"
        return f"{self.nx} states ({self.n_modes} mode{'s' if self.n_modes != 1 else ''}, {stiff})"


#: The paper's layout (SPEC 1: two modes, the linear shaft); the constants below are its names,
#: kept for SPEC and the paper's tables only: every other module reads ``model.layout`` or
#: :meth:`Layout.of` (tests/test_layout.py holds them to it, the ocp/ package allow-listed).
PAPER_LAYOUT = Layout(2, False)
STATE_NAMES = PAPER_LAYOUT.state_names
NX = PAPER_LAYOUT.nx
NU = 2

#: Layout of the parameter vector ``p`` of the paper's model (see :func:`param_names`).
PARAM_NAMES = PAPER_LAYOUT.param_names
_IDX = {name: i for i, name in enumerate(PARAM_NAMES)}
# every layout has its own length, so a parameter vector tells which layout it has
_LAYOUTS = {len(lay.param_names): lay for lay in (
    Layout(n, s, k, a) for n in range(1, MAX_MODES + 1) for a in (False, True) for s, k in
    ((False, "second_order"), (True, "second_order"), (True, "fourth_order")))}  # fmt: skip
# (an AERO_NODES that made two lengths equal would fail here, at import, not in a job)
assert len(_LAYOUTS) == 6 * 3 * 2, "two model layouts have parameter vectors of the same length"


def check_layout(expected: Layout, got: Layout | np.ndarray, what: str) -> Layout:
    """``got`` (a layout, or a parameter vector whose length tells its layout) as a
    :class:`Layout`, if it is ``expected``; otherwise an InputError that names both layouts.

    ``what`` names the thing checked and where it is used ("the parameter vector p of
    sample_swing"), so a subject swapped in through the Python API is told what does not fit
    instead of failing later on a CasADi shape error.
    """
    if not isinstance(got, Layout):
        size = np.size(got)
        found = _LAYOUTS.get(size)
        if found is None:
            raise InputError(
                f"{what} has {size} entries, which is no model layout's parameter vector; "
                f"expected {expected.describe()}, {expected.n_params} parameters"
            )
        got = found
    if got != expected:
        raise InputError(f"{what} is of layout {got.describe()}, expected {expected.describe()}")
    return got


def check_state(expected: Layout, x: np.ndarray, what: str) -> None:
    """An InputError naming the layout if the state ``x`` (first axis) is not ``expected.nx`` long."""
    n = np.shape(x)[0] if np.ndim(x) else 1
    if n != expected.nx:
        raise InputError(
            f"{what} has {n} state entries; the model is of layout {expected.describe()}, "
            f"{expected.nx} states ({', '.join(expected.state_names)})"
        )


def layout_of(p: np.ndarray) -> tuple[int, bool]:
    """``(n_modes, stiffening)`` of a parameter vector, told by its length (:meth:`Layout.of`)."""
    lay = Layout.of(p)
    return lay.n_modes, lay.stiffening


# --------------------------------------------------------------------------------------------
# Parameters: from a Subject to the numeric vector p
# --------------------------------------------------------------------------------------------
@lru_cache(maxsize=64)
def _modes_cached(a3: float, rho: float, EI: float, mR: float, JR: float, n: int = 2) -> ModeSet:
    return solve_modes(a3, rho, EI, mR, JR, n=n)


@lru_cache(maxsize=64)
def _profile_modes_cached(
    x: tuple[float, ...],
    ei: tuple[float, ...],
    rho: tuple[float, ...],
    mR: float,
    JR: float,
    n: int,
    EI: float,
) -> ProfileModeSet:
    return solve_profile_modes(x, ei, rho, mR, JR, n, EI=EI)


def club_modes(club: Club) -> ModeSet | ProfileModeSet:
    """The assumed modes of a club's shaft, ``club.modes`` of them (cached per club geometry).

    A tapered shaft's stiffness profile is scaled by ``club.EI`` over its mean, so that changing
    ``EI`` (a sweep's or the co-design's axis) scales the whole profile.

    Parameters
    ----------
    club : Club
        The club (:func:`~golfswing_ocp.params.load_club`, or ``subject.club``).

    Returns
    -------
    ModeSet or ProfileModeSet
        The clamped club's modes (natural angular frequencies ``omega`` in rad/s, shapes, modal
        integrals): analytic for a uniform shaft, finite elements for a stiffness profile.

    Raises
    ------
    ValueError
        A shaft too coarse for its modes (a profile with fewer elements than ``club.modes``).

    Examples
    --------
    >>> from golfswing_ocp import club_modes, load_club
    >>> modes = club_modes(load_club("club_robot"))
    >>> [round(float(w), 1) for w in modes.omega]   # rad/s, the robot's clamped shaft with its head
    [35.7, 297.3]
    """
    pr = club.profile
    if pr is None:
        return _modes_cached(club.a3, club.rho, club.EI, club.mR, club.JR, club.modes)
    ei = tuple(e * club.EI / pr.mean_ei for e in pr.ei)
    return _profile_modes_cached(pr.x, ei, pr.rho, club.mR, club.JR, club.modes, club.EI)


def _upper(prefix: str, A: np.ndarray) -> dict[str, float]:
    n = A.shape[0]
    return {f"{prefix}{i + 1}{j + 1}": A[i, j] for i in range(n) for j in range(i, n)}


def _fourth_order(four: dict[str, np.ndarray], n: int) -> dict[str, float]:
    """The named entries of :func:`~golfswing_ocp.modes.fourth_order_integrals` (see :func:`param_names`)."""
    pairs = [f"{i + 1}{j + 1}" for i, j in pair_terms(n)]
    out = {f"uu{a}{pairs[b]}": four["uu"][ia, b] for ia, a in enumerate(pairs) for b in range(ia, len(pairs))}
    out |= {f"vu{i + 1}{a}": four["vu"][i, ia] for i in range(n) for ia, a in enumerate(pairs)}
    for prefix in ("ra", "rc", "rL", "kv"):
        out |= {f"{prefix}{''.join(str(i + 1) for i in c)}": v
                for c, v in zip(quartic_terms(n), four[prefix], strict=True)}  # fmt: skip
    return out


def _vec(prefix: str, v: np.ndarray, suffix: str = "") -> dict[str, float]:
    return {f"{prefix}{i + 1}{suffix}": v[i] for i in range(v.size)}


@lru_cache(maxsize=256)
def club_moments(club: Club) -> dict[str, float]:
    """Mass moments of the club about the wrist and the modal integrals, as named numbers."""
    m = club_modes(club)
    a2, L = club.a2, club.a3
    uc = club.grip_com_fraction * a2
    uL = a2 + L  # head distance from the wrist along the grip axis
    if club.profile is None:
        rho = club.rho
        m3, first, second = rho * L, rho * (uL**2 - a2**2) / 2, rho * (uL**3 - a2**3) / 3
    else:
        m3, first, second = (m.rigid_moment(a2, k) for k in (0, 1, 2))
    tip, tip_slope = m.tip, m.tip_slope
    Mqq = m.int_rho_phi_phi + club.mR * np.outer(tip, tip)
    Bqq = m.modal_mass
    s = m.int_rho_phi + club.mR * tip
    r = a2 * m.int_rho_phi + m.int_rho_x_phi + club.mR * uL * tip + club.JR * tip_slope
    k = m.int_ddphi_ddphi
    out = {
        "Mc": club.ms + club.m2 + m3 + club.mR,
        "ms": club.ms,
        "Su": club.m2 * uc + first + club.mR * uL,
        "Ic": club.J2 + club.m2 * uc**2 + second + club.mR * uL**2 + club.JR,
        **_vec("s", s), **_vec("r", r),
        **_upper("M", Mqq), **_upper("Bq", Bqq), **_upper("k", k),
        "EI": club.EI, **_vec("d", np.asarray(club.d)),
        "a2": a2, "a3": L, **_vec("phi", tip, "L"),
    }  # fmt: skip
    if club.geometric_stiffening:
        sh = shortening_integrals(m, a2)
        out |= _upper("sa", sh["mass"]) | _upper("sc", sh["moment"]) | _upper("sL", sh["tip"])
    if club.kinematics == "fourth_order":
        out |= _fourth_order(fourth_order_integrals(m, a2), m.n)
    if club.aero is not None:
        out |= _aero.station_values(club, m)
    return out


def parameter_vector(
    subject: Subject, *, eps_gap: float = 1e-4, eps_force: float = 0.05, eps_drag: float = _aero.EPS_DRAG
) -> np.ndarray:
    """The numeric parameter vector ``p`` of a subject.

    ``eps_gap`` (rad) and ``eps_force`` (N m) are the smoothing widths used only by the
    smooth contact model (optimisation); the hard model ignores them. ``eps_drag`` (m/s) is the
    head speed's regularisation of a club with air drag (:mod:`golfswing_ocp.aero`).

    Parameters
    ----------
    subject : Subject
        The robot or golfer (:func:`~golfswing_ocp.params.load_subject`).
    eps_gap : float
        The smooth stopper's gap smoothing width (rad).
    eps_force : float
        The smooth stopper's force smoothing width (N m).
    eps_drag : float
        The drag's head-speed regularisation (m/s); unused without air drag.

    Returns
    -------
    numpy.ndarray
        ``p``, in the order of ``layout_for(subject).param_names`` (its length is the layout's
        ``n_params``: each layout has its own).

    Examples
    --------
    >>> from golfswing_ocp import load_subject, model_for, parameter_vector
    >>> h1 = load_subject("H1")
    >>> p = parameter_vector(h1)
    >>> lay = model_for(h1).layout
    >>> p.size == lay.n_params, float(p[lay.param_index("EI")])
    (True, 4.725)
    """
    values = _club_entries(subject.club, eps_drag) | _body_entries(subject, eps_gap, eps_force)
    names = layout_for(subject.club).param_names
    return np.array([float(values[n]) for n in names])


def _club_entries(club: Club, eps_drag: float) -> dict[str, float]:
    """The club's entries of ``p``: its shaft's moments and, with ``[shaft.aero]``, the drag's
    scalars (not shape entries: a fit may change them, club_moments' are fixed)."""
    out = dict(club_moments(club))
    if club.aero is not None:
        out |= _aero.aero_scalars(club, eps_drag)
    return out


def _body_entries(subject: Any, eps_gap: Any, eps_force: Any) -> dict[str, Any]:
    """The entries of ``p`` that are not the club's: arm, swing, wrist and smoothing widths. Written
    once for :func:`parameter_vector` (a Subject) and :func:`parameter_block` (a :class:`_Columns`,
    whose fields are arrays over the subjects, so each entry is the same expression elementwise)."""
    arm, wrist = subject.arm, subject.wrist
    return {
        "J1": arm.J1,
        "m1l1": arm.m1 * arm.l1,
        "a1": arm.a1,
        "g0": subject.swing.g0,
        "c": wrist.c,
        "k_s": wrist.k_s,
        "c_s": wrist.c_s,
        "beta_s": wrist.beta_s,
        "eps_gap": eps_gap,
        "eps_force": eps_force,
    }


class _Columns:
    """A field of many objects as an array (``_Columns(subjects).arm.m1``), built on first use."""

    def __init__(self, objects: Sequence[Any]):
        self._objects = objects

    def __getattr__(self, name: str) -> Any:
        values = [getattr(o, name) for o in self._objects]
        if values and all(isinstance(v, float | int) and not isinstance(v, bool) for v in values):
            out: Any = np.array(values, dtype=float)
        else:
            out = _Columns(values)
        setattr(self, name, out)
        return out


def parameter_block(
    subjects: Sequence[Subject], *, shared_ei: float | None = None, eps_gap: float = 1e-4,
    eps_force: float = 0.05, eps_drag: float = _aero.EPS_DRAG,
) -> np.ndarray:
    """``parameter_vector`` of each subject, as the columns of one array, built row by row.

    The arm, swing and wrist entries are :func:`parameter_vector`'s own expressions evaluated on
    arrays over the subjects (the same numbers elementwise); the club's entries come from one
    :func:`club_moments` per distinct club.

    Parameters
    ----------
    subjects : the subjects; their clubs must share one layout.
    shared_ei : if given, the clubs' moments are taken at this EI and the ``EI`` entry is each
        club's own: clubs differing only in EI then share one modal solve. That holds where EI
        scales the stiffness alone: a uniform shaft (its shapes and integrals do not read EI) or a
        tapered one whose EI(x) profile the EI scales (the shapes of a scaled profile are the
        same; only the frequencies scale, by sqrt of the ratio). Head mass and inertia change the
        tip's boundary condition and so the shapes: each head is its own solve.
    eps_gap, eps_force, eps_drag : as for :func:`parameter_vector`.

    Returns
    -------
    ``(n_p, len(subjects))`` array; column i equals ``parameter_vector(subjects[i])`` (with
    ``shared_ei``: that of the club at ``shared_ei`` with its EI entry replaced).
    """
    layout = layout_for(subjects[0].club)
    for s in subjects:
        if layout_for(s.club) != layout:
            raise InputError(f"{s.name}: a parameter block needs one layout: its club's is "
                             f"{layout_for(s.club).describe()}, the block's {layout.describe()}")  # fmt: skip
    names = layout.param_names
    P = np.empty((len(names), len(subjects)))
    body = _body_entries(_Columns(subjects), eps_gap, eps_force)
    groups: dict[Club, list[int]] = {}
    at_shared: dict[int, Club] = {}  # by the club object: a sweep's cases share a few clubs
    for i, s in enumerate(subjects):
        club = s.club
        if shared_ei is not None and club.EI != shared_ei:
            if id(club) not in at_shared:
                at_shared[id(club)] = replace(club, EI=shared_ei)
            club = at_shared[id(club)]
        groups.setdefault(club, []).append(i)
    for club, idx in groups.items():
        entries = _club_entries(club, eps_drag)
        P[:, idx] = np.array([float(entries[n]) if n in entries else 0.0 for n in names])[:, None]
    for row, n in enumerate(names):
        if n in body:
            P[row] = body[n]
    if shared_ei is not None:
        P[names.index("EI")] = _Columns(subjects).club.EI
    return P


def set_parameters(p: np.ndarray, **values: float) -> np.ndarray:
    """A copy of ``p`` with named entries replaced (``set_parameters(p, c=0.0, EI=10.0)``).

    The layout (number of modes, stiffening) is the one of ``p``: each has its own length.

    Parameters
    ----------
    p : numpy.ndarray
        A parameter vector (:func:`parameter_vector`); it is not modified.
    **values : float
        New values by parameter name (:attr:`Layout.param_names`).

    Returns
    -------
    numpy.ndarray
        The copy, of the same layout.

    Raises
    ------
    KeyError
        A name that is not a parameter of ``p``'s layout (the message lists the known ones).
    ValueError
        ``p`` has a length that matches no model layout.

    Examples
    --------
    >>> from golfswing_ocp import load_subject, parameter_vector, set_parameters
    >>> from golfswing_ocp.model import Layout
    >>> p = parameter_vector(load_subject("H1"))
    >>> stiff = set_parameters(p, EI=10.0, c=0.0)
    >>> i = Layout.of(p).param_index("EI")
    >>> float(stiff[i]), float(p[i])   # a copy: p keeps the robot shaft's 4.725 N m^2
    (10.0, 4.725)
    """
    out = np.array(p, dtype=float, copy=True)
    names = Layout.of(out).param_names
    index = _IDX if names == PARAM_NAMES else {name: i for i, name in enumerate(names)}
    for name, v in values.items():
        if name not in index:
            raise KeyError(f"unknown model parameter '{name}'; known: {', '.join(names)}")
        out[index[name]] = v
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


# eq=False: identity hash and equality. A Model is built only by the cached build_model, so an
# equal one is the same object; hashing its casadi Functions field by field would be paid on
# every cache lookup keyed by it, several per simulate() (`golfswing bench`: its per-call costs).
@dataclass(frozen=True, eq=False)
class Model:
    """The casadi.Functions of the swing model. All take the parameter vector ``p``.

    Attributes
    ----------
    f : ``(x, u, p) -> xdot``, the forward dynamics.
    terms : ``(x, p) -> (B, h, Kq, G, Dqd, tau_stop)``, the pieces of
        ``B Q'' + h + K Q + G + D Q' = (tau1, tau2 + tau_stop, 0, ..., 0)``.
    step : ``(x, U, p, h) -> x_next``, one RK4 step; ``U`` (2x3) holds u at t, t+h/2, t+h.
    head : ``(x, p) -> (r_head, v_head, polar_angle, y_tip)``: the head point (shaft tip, bending
        and, with stiffening, shortening included), its velocity, its polar angle from O
        (wrapped) and the tip deflection ``sum_i phi_i(L) q_i`` along n_psi.
    stopper : ``(x, p) -> (tau_stop, margin)``; ``margin = min(k_s delta, k_s delta + c_s delta')``
        is positive exactly while the hard stopper transmits torque (for event location).
    energy : ``(x, u, p) -> (T, V, P_in, P_diss)``: kinetic and potential energy, the power of
        the non-conservative generalised forces (torques, stopper) and the Rayleigh dissipation.
    loads : ``(x, u, p) -> (club_torque_on_arm, F_wrist_on_arm, TX, TY, tau_stop, qdd)``:
        the club assembly's torque about O and force at the wrist on the arm (Newton-Euler, from
        the club's momentum, less the air's drag with [shaft.aero]), the sensor-face force on the
        club in grip axes, the stopper torque.
    points : ``(x, p, station) -> (wrist, grip_end, shaft_point)`` for drawing, where
        ``station`` is one point along the shaft (a column of :func:`shaft_stations`; map it).
    n_modes, stiffening, kinematics : the shaft options the graph was built for.
    mass_margin : ``(x, p) -> margin``, ``det S(x) / det S(x with q = 0)`` for the 2x2 Schur
        complement ``S`` of ``B`` in (theta, beta): 1 for a straight shaft, and ``B`` is positive
        definite exactly while it is positive (``B_qq`` is constant and positive definite; with
        fourth-order kinematics ``B_qq(q)``, positive definite at any bend of the swing). It
        stays 1 without stiffening; with it see :data:`MASS_MARGIN_MIN`.
    drag : with air drag (:mod:`golfswing_ocp.aero`) ``(x, p) -> (Q_drag, P_drag)``, the drag's
        generalised force (in ``f``: ``B Q'' + ... = tau + Q_drag``) and its power ``Q_drag . Q'``
        (never positive; not in ``energy``'s ``P_diss``, the Rayleigh function's); None without.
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
    n_modes: int = 2
    stiffening: bool = False
    mass_margin: ca.Function | None = None
    kinematics: str = "second_order"
    drag: ca.Function | None = None

    @cached_property  # frozen: built once per graph (a swing reads it a dozen times)
    def layout(self) -> Layout:
        """The graph's sizes, names and indices (:class:`Layout`)."""
        return Layout(self.n_modes, self.stiffening, self.kinematics, self.drag is not None)

    @property
    def nx(self) -> int:
        """State size ``2 (2 + n_modes)``."""
        return self.layout.nx

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.layout.state_names

    @property
    def param_names(self) -> tuple[str, ...]:
        return self.layout.param_names


class ModelValidityError(InputError):
    """The swing left the range where the model holds (the shaft bent too far)."""


#: Below this :attr:`Model.mass_margin` the second-order shaft is refused. Where the dropped
#: fourth-order terms of T are of the square of the kept second-order ones, a margin of 0.5
#: (the bent shaft's terms have halved the rigid-body inertia determinant) leaves them at ~25 %:
#: no longer a small correction. For the robot's club the margin reaches 0.5 at a tip
#: deflection of about 0.19 m and 0 (B singular) at about 0.25 m (tests/test_stiffening.py).
#: With ``kinematics = "fourth_order"`` the bound is kept (T is still not a sum of squares):
#: there the margin reaches 0.5 at about 0.29 m and 0 at about 0.35 m.
MASS_MARGIN_MIN = 0.5


def mass_margin_error(
    name: str, t: float, margin: float, y_tip: float, kinematics: str = "second_order"
) -> ModelValidityError:
    """The refusal of a stiffened swing whose mass-matrix margin fell to ``margin`` at ``t``
    (tip deflection ``y_tip``), below :data:`MASS_MARGIN_MIN`; ``kinematics`` names the model."""
    order = kinematics.replace("_", "-")
    return ModelValidityError(
        f"{name}: the shaft bends beyond the {order} stiffening model at t = "
        f"{t:.4f} s (mass-matrix margin {margin:.3f} < {MASS_MARGIN_MIN}; tip "
        f"deflection {y_tip:.3g} m): the bent shaft's inertia terms are no longer a small correction"
    )


#: Wrist angles (rad) over which :func:`second_order_tip_limit` takes its minimum: the mass
#: margin depends on beta (and on q), not on theta.
_LIMIT_BETAS = np.linspace(-np.pi / 2, np.pi / 2, 13)


def second_order_tip_limit(subject: Subject) -> float:
    """The tip deflection (m) along the first mode at which the second-order shaft's mass margin
    falls to :data:`MASS_MARGIN_MIN`, the least over the wrist angles of :data:`_LIMIT_BETAS`
    (the club's own kinematics: with ``fourth_order`` that shaft's margin).

    The stiffened model refuses swings beyond it (:func:`mass_margin_error`); the paper's linear
    shaft has no such bound of its own, and this is where it has certainly left its range: the
    shortening it neglects is then no longer a small correction even to second order. ``inf``
    where the margin stays above the limit up to a tip deflection of the shaft's length. The
    margin involves the masses and the mode shapes only, not EI.
    """
    return second_order_tip_limits([subject])[0]


def second_order_tip_limits(subjects: Sequence[Subject]) -> list[float]:
    """:func:`second_order_tip_limit` of each subject, the clubs not yet known bisected together
    (one mapped margin call per bisection step for all of them, column for column the numbers
    of one club's bisection)."""
    # one solve serves every stiffness of a club (an EI sweep re-simulates the same masses), and
    # every name, torque and wrist (a sweep's cases differ in them; the margin does not): the
    # key is the arm and the club without EI, found without building a subject
    keys = [_limit_key(s) for s in subjects]
    if len(_TIP_LIMITS | dict.fromkeys(keys)) > 256:
        _TIP_LIMITS.clear()
    by_model: dict[Model, dict[tuple, tuple[np.ndarray, float, float]]] = {}
    for k, s in zip(keys, subjects, strict=True):
        if k not in _TIP_LIMITS:
            model, *parts = _margin_parts(k, s)
            by_model.setdefault(model, {})[k] = tuple(parts)
    for model, group in by_model.items():
        _TIP_LIMITS.update(zip(group, _tip_limits(model, list(group.values())), strict=True))
    return [_TIP_LIMITS[k] for k in keys]


_TIP_LIMITS: dict[tuple, float] = {}


def within_tip_limit(subject: Subject, deflection: float) -> bool:
    """Whether a tip deflection (m) is inside :func:`second_order_tip_limit` (strictly: NaN is
    not), by :func:`within_tip_limits`."""
    return bool(within_tip_limits([subject], [deflection])[0])


#: A club (arm and club without EI) with at least this many deflections to check has its limit
#: found (:func:`second_order_tip_limits`: about a dozen margin evaluations, then cached); one
#: with fewer has the margin evaluated at each deflection instead (one evaluation each)
LIMIT_FIND_LANES = 12


def within_tip_limits(subjects: Sequence[Subject], deflections: Sequence[float]) -> np.ndarray:
    """:func:`within_tip_limit` of each (subject, deflection) pair, as a boolean array.

    Where a club's limit is known (cached) the deflection is compared with it; a club with
    :data:`LIMIT_FIND_LANES` deflections or more has its limit found, all such clubs in one root
    find; the others have the margin evaluated at their deflections, all in one call (the margin
    falls as the shaft bends, so it is above :data:`MASS_MARGIN_MIN` at every wrist angle exactly
    while the deflection is below the limit). A sweep of a few clubs and many swings each finds
    a few limits; one of a new arm or club per swing pays one evaluation per swing."""
    d = np.abs(np.asarray(deflections, dtype=float))
    keys = [_limit_key(s) for s in subjects]
    groups: dict[tuple, list[int]] = {}
    for i, k in enumerate(keys):
        groups.setdefault(k, []).append(i)
    many = [idx[0] for k, idx in groups.items() if k not in _TIP_LIMITS and len(idx) >= LIMIT_FIND_LANES]
    second_order_tip_limits([subjects[i] for i in many])
    out = np.zeros(d.size, dtype=bool)
    direct: dict[Model, list[int]] = {}
    for k, idx in groups.items():
        if k in _TIP_LIMITS:
            with np.errstate(invalid="ignore"):
                out[idx] = d[idx] < _TIP_LIMITS[k]
        else:
            direct.setdefault(_margin_parts(k, subjects[idx[0]])[0], []).extend(idx)
    for model, idx in direct.items():
        parts = [_margin_parts(keys[i], subjects[i]) for i in idx]
        P = np.stack([p for _, p, _, _ in parts], 1)
        tip, q_max = np.array([abs(t) for _, _, t, _ in parts]), np.array([q for _, _, _, q in parts])
        q1 = np.minimum(d[idx] / tip, q_max)  # past the shaft's length: inside where the limit is inf
        n = 2 * _LIMIT_BETAS.size
        out[idx] = (_excess(model, P, np.repeat(q1, n)).reshape(len(idx), n) > 0).all(axis=1)
    return out


def _limit_key(subject: Subject) -> tuple:
    """What the mass margin depends on: the arm, the swing and the club without EI."""
    return (subject.arm, subject.swing, tuple(v for k, v in vars(subject.club).items() if k != "EI"))


def _margin_parts(key: tuple, subject: Subject) -> tuple[Model, np.ndarray, float, float]:
    """The stiffened club's model and parameters at EI = 1 (the margin does not involve EI, so
    every stiffness alike), the first mode's tip value and the amplitude of a tip deflection of
    the shaft's length; cached by ``key`` (:func:`_limit_key`)."""
    if key not in _PARTS:
        if len(_PARTS) >= 256:
            _PARTS.clear()
        club = replace(subject.club, EI=1.0, geometric_stiffening=True)
        stiff = replace(subject, name="", club=club)
        tip = float(club_modes(club).tip[0])
        _PARTS[key] = (model_for(stiff), parameter_vector(stiff), tip, club.a3 / abs(tip))
    return _PARTS[key]


_PARTS: dict[tuple, tuple[Model, np.ndarray, float, float]] = {}


@lru_cache(maxsize=8)
def _margin_map(model: Model) -> ca.Function:
    """The margin at every (wrist angle, sign) of :data:`_LIMIT_BETAS` for one parameter column:
    called with k such blocks and k columns, CasADi maps it again, converting k columns of
    parameters rather than one per point (which cost more than the margin itself)."""
    n = 2 * _LIMIT_BETAS.size
    x, p = ca.SX.sym("x", model.nx, n), ca.SX.sym("p", model.mass_margin.size1_in(1))
    # in SX, with common subexpressions: the parameters' share of the margin is evaluated once
    margin = ca.horzcat(*(model.mass_margin(x[:, j], p) for j in range(n)))
    return ca.Function("mass_margin_block", [x, p], [ca.cse(margin)])


def _excess(model: Model, P: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """The stiffened club's mass margin less :data:`MASS_MARGIN_MIN` at first-mode amplitudes
    ``q1``: k blocks of every (wrist angle, sign), block j with parameter column j of ``P``."""
    beta = np.repeat(_LIMIT_BETAS, 2)
    sign = np.tile([1.0, -1.0], _LIMIT_BETAS.size)
    k = q1.size // beta.size
    x = np.zeros((model.nx, q1.size))
    x[1], x[2] = np.tile(beta, k), np.tile(sign, k) * q1
    return np.array(_margin_map(model)(x, P)).ravel() - MASS_MARGIN_MIN


def _tip_limits(model: Model, parts: Sequence[tuple[np.ndarray, float, float]]) -> list[float]:
    """The limits of clubs ``parts`` = (p, tip, q_max) of one model, all at once: per club, each
    (wrist angle, sign) where the margin crosses its bound before q_max has its crossing found by
    one bracketed root find over all of them (the margin falls as the shaft bends)."""
    n, k = 2 * _LIMIT_BETAS.size, len(parts)
    P = np.stack([p for p, _, _ in parts], 1)
    q_max = np.repeat([q for _, _, q in parts], n)
    crossing = _excess(model, P, q_max) < 0  # the margin falls below the limit there
    found = np.full(n * k, np.inf)
    c = np.flatnonzero(crossing)

    def excess_at(q: np.ndarray) -> np.ndarray:  # every block is evaluated: one call, k columns of P
        full = q_max.copy()
        full[c] = q
        return _excess(model, P, full)[c]

    if c.size:  # to 1e-10 of each amplitude: near its bound the margin's rounding noise is ~1e-7
        found[c] = bracketed_roots(excess_at, np.zeros(c.size), q_max[c], xtol=0.0, rtol=1e-10)
    tip = np.abs([t for _, t, _ in parts])
    return [float(found.reshape(k, n)[j].min() * tip[j]) for j in range(k)]


def require_drag_free(club: Club | Subject, what: str) -> None:
    """An InputError naming ``what`` (the job) and the club's ``[shaft.aero]`` if the club has air
    drag: for the jobs that do not model it yet (their graphs or fits would drop it silently)."""
    club = club.club if isinstance(club, Subject) else club
    if club.aero is not None:
        where = f" ({club.source})" if club.source else ""
        raise InputError(
            f"{what} does not model air drag yet; club '{club.name}'{where} has [shaft.aero] "
            f"(section = {club.aero.section!r}, drag_coefficient = {club.aero.drag_coefficient}): "
            "give a club file without [shaft.aero] and [head.aero]"
        )


def paper_model(club: Club | Subject, what: str, contact: str = "hard") -> Model:
    """The paper's graph (two modes, no stiffening, no drag), for the jobs that support only the
    paper's shaft (:data:`PAPER_LAYOUT`); a club with other shaft options is an InputError."""
    club = club.club if isinstance(club, Subject) else club
    require_drag_free(club, what)
    if club.modes != 2 or club.geometric_stiffening:
        where = f" ({club.source})" if club.source else ""
        raise InputError(
            f"{what} supports the paper's shaft only ([shaft] modes = 2, geometric_stiffening = "
            f"false); club '{club.name}'{where} has modes = {club.modes}, geometric_stiffening = "
            f"{str(club.geometric_stiffening).lower()}"
        )
    return build_model(contact)


def layout_for(club: Club | Subject) -> Layout:
    """The layout of a club's model (or a subject's club), without building the graph."""
    club = club.club if isinstance(club, Subject) else club
    return Layout(club.modes, club.geometric_stiffening, club.kinematics, club.aero is not None)


def model_for(club: Club | Subject, contact: str = "hard") -> Model:
    """The model graph of a club's shaft options (or a subject's club), cached.

    Parameters
    ----------
    club : Club or Subject
        The club, or a subject whose club it is; its ``modes``, ``geometric_stiffening``,
        ``kinematics`` and air drag choose the graph.
    contact : str
        ``'hard'`` (simulation) or ``'smooth'`` (optimisation), as for :func:`build_model`.

    Returns
    -------
    Model
        The cached graph of :func:`build_model` for those options.

    Raises
    ------
    ValueError
        ``contact`` is neither ``'hard'`` nor ``'smooth'``.

    Examples
    --------
    >>> from golfswing_ocp import build_model, load_subject, model_for
    >>> model_for(load_subject("R_stiffened")).layout.describe()
    '8 states (2 modes, stiffened)'
    >>> model_for(load_subject("H1")) is build_model()   # the paper's club: the paper's graph
    True
    """
    club = club.club if isinstance(club, Subject) else club
    return build_model(
        contact, n_modes=club.modes, stiffening=club.geometric_stiffening, kinematics=club.kinematics,
        aero=club.aero is not None,
    )  # fmt: skip


def drag_free_model(club: Club | Subject, what: str, contact: str = "hard") -> Model:
    """:func:`model_for`, for a job (``what``) that does not model air drag yet: a club with
    ``[shaft.aero]`` is an InputError naming the job (:func:`require_drag_free`), not a graph
    that the job would use without its drag."""
    require_drag_free(club, what)
    return model_for(club, contact)


def shaft_stations(club: Club, xs: np.ndarray) -> np.ndarray:
    """The ``station`` columns of :attr:`Model.points` for the shaft positions ``xs`` (m):
    ``x_k``, the shapes ``phi_i(x_k)`` and, with stiffening, the upper triangle of ``S(x_k)``."""
    m = club_modes(club)
    xs = np.atleast_1d(np.asarray(xs, dtype=float))
    rows = [xs[None, :], m.shape(xs)]
    if club.geometric_stiffening:
        S = m.shortening(xs)
        rows.append(np.array([S[i, j] for i in range(m.n) for j in range(i, m.n)]))
    return np.vstack(rows)


def symmetric_matrix(P: dict, prefix: str, n: int) -> ca.SX:
    """The symmetric ``n x n`` matrix of the parameters ``<prefix><ij>``.

    Parameters
    ----------
    P : dict
        Parameter name -> its symbol (or value), as the graph builders hold them; only the
        upper triangle's names ``<prefix><ij>`` with ``i <= j`` (1-based) are read.
    prefix : str
        The matrix's name in :func:`param_names`, e.g. ``"Bq"`` (the flexible mass block),
        ``"k"`` (the stiffness per unit EI), ``"M"``, ``"sc"``, ``"sa"``.
    n : int
        The number of modes.

    Returns
    -------
    casadi.SX
        Entry ``(i, j)`` is ``P[f"{prefix}{min(i, j) + 1}{max(i, j) + 1}"]``.
    """
    return ca.blockcat([[P[f"{prefix}{min(i, j) + 1}{max(i, j) + 1}"] for j in range(n)] for i in range(n)])


def _pair(pair: tuple[int, int]) -> str:
    return f"{pair[0] + 1}{pair[1] + 1}"


def _quartic(P: dict, prefix: str, q: ca.SX, n: int) -> ca.SX:
    """The quartic form of the coefficients ``<prefix><ijkl>`` (on :func:`quartic_terms`) in q."""
    return _sum([P[prefix + "".join(str(i + 1) for i in c)] * q[c[0]] * q[c[1]] * q[c[2]] * q[c[3]]
                 for c in quartic_terms(n)])  # fmt: skip


def _sum(terms: list) -> ca.SX:
    total = terms[0]
    for t in terms[1:]:
        total = total + t
    return total


def build_model(
    contact: str = "hard",
    *,
    n_modes: int = 2,
    stiffening: bool = False,
    kinematics: str = "second_order",
    aero: bool = False,
) -> Model:
    """Build the model's Functions; ``contact`` is ``'hard'`` (simulation) or ``'smooth'``.

    ``n_modes`` (1-6), ``stiffening`` and ``kinematics`` (``"second_order"`` or, with
    stiffening, ``"fourth_order"``) are the shaft options; ``aero`` adds the air drag of
    :mod:`golfswing_ocp.aero`; the default is the paper's model. :func:`model_for` picks them
    from a club. Cached on the options' values, however they are passed, so one layout has one
    graph.

    Parameters
    ----------
    contact : str
        The stopper law: ``'hard'`` (simulation) or ``'smooth'`` (optimisation).
    n_modes : int
        The shaft's assumed modes, 1 to :data:`MAX_MODES`.
    stiffening : bool
        The shaft's geometric stiffening.
    kinematics : str
        ``"second_order"`` or, with stiffening, ``"fourth_order"``.
    aero : bool
        Air drag on the shaft and the head.

    Returns
    -------
    Model
        The Functions (``f``, ``step``, ``head``, ``energy`` ...) of that variant; its
        ``layout`` gives every size and index.

    Raises
    ------
    ValueError
        An unknown ``contact`` or ``kinematics``, ``n_modes`` out of range, or fourth order
        without stiffening.

    Examples
    --------
    >>> from golfswing_ocp import build_model
    >>> model = build_model()
    >>> model.layout.describe()
    '8 states (2 modes, not stiffened)'
    >>> model.f.size1_in(0), model.f.size1_in(2)   # the states x and the parameters p of xdot = f(x, u, p)
    (8, 34)
    >>> build_model(n_modes=3, stiffening=True).layout.describe()
    '10 states (3 modes, stiffened)'
    """
    return _build_model(contact, n_modes, stiffening, kinematics, aero)


@lru_cache(maxsize=32)
def _build_model(contact: str, n_modes: int, stiffening: bool, kinematics: str, aero: bool) -> Model:
    if contact not in ("hard", "smooth"):
        raise ValueError(f"contact must be 'hard' or 'smooth', got {contact!r}")
    names = param_names(n_modes, stiffening, kinematics, aero)
    n, nq = n_modes, 2 + n_modes
    x = ca.SX.sym("x", 2 * nq)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", len(names))
    P = {name: p[i] for i, name in enumerate(names)}

    Q, Qd = x[:nq], x[nq:]
    th, be, q = Q[0], Q[1], Q[2:]
    thd, bed, qd = Qd[0], Qd[1], Qd[2:]
    psi, psid = th - be, thd - bed
    a1 = P["a1"]
    s = ca.vertcat(*(P[f"s{i}"] for i in range(1, n + 1)))
    r = ca.vertcat(*(P[f"r{i}"] for i in range(1, n + 1)))
    Mqq, Bqq = symmetric_matrix(P, "M", n), symmetric_matrix(P, "Bq", n)
    Kqq = P["EI"] * symmetric_matrix(P, "k", n)

    # frames and the wrist
    e_th = ca.vertcat(ca.cos(th), ca.sin(th))
    n_th = ca.vertcat(-ca.sin(th), ca.cos(th))
    e_ps = ca.vertcat(ca.cos(psi), ca.sin(psi))
    n_ps = ca.vertcat(-ca.sin(psi), ca.cos(psi))
    W = a1 * e_th
    Wd = a1 * thd * n_th
    w_e, w_n = -a1 * thd * ca.sin(be), a1 * thd * ca.cos(be)  # W' in grip axes
    Sv, Svd = ca.dot(s, q), ca.dot(s, qd)
    fourth = kinematics == "fourth_order"
    if stiffening and not fourth:
        # int xi dm along the grip axis and its rate, with int u dm = -1/2 q^T sa q; the
        # centrifugal tension lowers the spin inertia by q^T sc q (2 int (a2 + x) u dm)
        Sa = symmetric_matrix(P, "sa", n)
        Su = P["Su"] - 0.5 * ca.bilin(Sa, q, q)
        Sud = -ca.bilin(Sa, q, qd)
        Ic = P["Ic"] + ca.bilin(Mqq - symmetric_matrix(P, "sc", n), q, q)
    elif stiffening:
        # as above with int u dm = -1/2 q^T sa q + int u4 dm; then 1/2 psi'^2 int u^2 dm,
        # psi' int (v' u - v u') dm and 1/2 int u'^2 dm complete T to fourth order
        # (u = u2 + u4, u2 = -1/2 q^T S q, u4 = -1/8 int v'^4: module docstring)
        pairs = pair_terms(n)
        sig = ca.vertcat(*(q[i] * q[j] for i, j in pairs))  # q_i q_j: u2 = -1/2 s(x) . sig
        sigd = ca.jtimes(sig, q, qd)
        UU = ca.blockcat([[P[f"uu{_pair(pairs[min(a, b)])}{_pair(pairs[max(a, b)])}"]
                           for b in range(len(pairs))] for a in range(len(pairs))])  # fmt: skip
        VU = ca.blockcat([[P[f"vu{i + 1}{_pair(pr)}"] for pr in pairs] for i in range(n)])
        u4_mass, u4_moment = -_quartic(P, "ra", q, n) / 8, -_quartic(P, "rc", q, n) / 8
        Sa = symmetric_matrix(P, "sa", n)
        Su = P["Su"] - 0.5 * ca.bilin(Sa, q, q) + u4_mass
        Sud = -ca.bilin(Sa, q, qd) + ca.jtimes(u4_mass, q, qd)
        Ic = (P["Ic"] + ca.bilin(Mqq - symmetric_matrix(P, "sc", n), q, q) + 2 * u4_moment
              + 0.25 * ca.bilin(UU, sig, sig))  # fmt: skip
        # psi' int (v' u2 - v u2') dm, the Coriolis coupling of bending and shortening
        spin_q = 0.5 * (ca.bilin(VU, q, sigd) - ca.bilin(VU, qd, sig))
        T_q = 0.125 * ca.bilin(UU, sigd, sigd)  # 1/2 int u2'^2 dm
    else:
        Su, Sud, Ic = P["Su"], None, P["Ic"] + ca.bilin(Mqq, q, q)

    # kinetic energy: arm + club (sensor body, grip, shaft, head) from the club's moments
    L_rel = psid * Ic + ca.dot(r, qd)  # club ang. mom. about W
    if fourth:
        L_rel = L_rel + spin_q
    T = (
        0.5 * P["J1"] * thd**2
        + 0.5 * P["Mc"] * a1**2 * thd**2
        + w_e * (-psid * Sv if Sud is None else Sud - psid * Sv)
        + w_n * (psid * Su + Svd)
        + 0.5 * psid**2 * Ic
        + psid * ca.dot(r, qd)
        + 0.5 * ca.bilin(Bqq, qd, qd)
    )
    if fourth:
        T = T + psid * spin_q + T_q
    # potential energy: gravity g = (0, -g0) and bending; Rayleigh dissipation
    S_vec = Su * e_ps + Sv * n_ps  # club first moment about W, world frame
    V_grav = P["g0"] * (P["m1l1"] * e_th[1] + P["Mc"] * W[1] + S_vec[1])
    V_el = 0.5 * ca.bilin(Kqq, q, q)
    if fourth:  # the exact curvature v'' / sqrt(1 - v'^2), squared, to fourth order
        V_el = V_el + 0.5 * P["EI"] * _quartic(P, "kv", q, n)
    Rayleigh = 0.5 * P["c"] * bed**2 + 0.5 * _sum([P[f"d{i + 1}"] * qd[i] ** 2 for i in range(n)])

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
    tau = ca.vertcat(u[0], u[1] + tau_stop, ca.SX.zeros(n))
    rhs = tau - h - Kq - G - Dqd
    # head: the shaft tip, bending (and shortening) included
    y_tip = _sum([P[f"phi{i + 1}L"] * q[i] for i in range(n)])
    reach = P["a2"] + P["a3"]
    if stiffening:
        reach = reach - 0.5 * ca.bilin(symmetric_matrix(P, "sL", n), q, q)
    if fourth:
        reach = reach - _quartic(P, "rL", q, n) / 8
    r_head = W + reach * e_ps + y_tip * n_ps
    if aero:  # added last, so that with C_d = 0 and no drag area rhs is the drag-free one bit for bit
        Q_drag, F_drag, M_drag = _aero.drag_loads(P, Q, Qd, W, e_ps, n_ps, r_head, n, stiffening)
        rhs = rhs + Q_drag

    # block solve: B = [[A, C], [C^T, E]] with E = B_qq constant
    A, C, E = B[:2, :2], B[:2, 2:], B[2:, 2:]
    Einv = explicit_inverse(E)
    CEi = ca.mtimes(C, Einv)
    S_schur = A - ca.mtimes(CEi, C.T)
    qdd_r = ca.mtimes(explicit_inverse(S_schur), rhs[:2] - ca.mtimes(CEi, rhs[2:]))
    qdd_q = ca.mtimes(Einv, rhs[2:] - ca.mtimes(C.T, qdd_r))
    schur_det = S_schur[0, 0] * S_schur[1, 1] - S_schur[0, 1] * S_schur[1, 0]
    mass_margin = ca.Function(
        "swing_mass_margin", [x, p], [schur_det / ca.substitute(schur_det, q, ca.SX.zeros(n))],
        ["x", "p"], ["margin"], {"cse": True},
    )  # fmt: skip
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

    # Newton-Euler on the club from its momentum: the route independent of the arm equation.
    # With stiffening these are the momenta of the truncated T (dT/dW', and W x dT/dW' + dT/dpsi'),
    # which T's invariance under rigid motions of the club makes obey Newton-Euler exactly.
    P_rel = psid * (Su * n_ps - Sv * e_ps) + Svd * n_ps  # club momentum relative to W
    if Sud is not None:
        P_rel = P_rel + Sud * e_ps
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
    if aero:  # the air pushes on the shaft and head too: the wrist and its sensor carry the rest
        F_arm_on_club, F_face = F_arm_on_club - F_drag, F_face - F_drag
        club_torque_on_arm = club_torque_on_arm + M_drag
    loads = ca.Function(
        "swing_loads", [x, u, p],
        [club_torque_on_arm, -F_arm_on_club, ca.dot(F_face, e_ps), ca.dot(F_face, n_ps),
         tau_stop, Qdd],
        ["x", "u", "p"], ["club_torque_on_arm", "F_wrist_on_arm", "TX", "TY", "tau_stop", "Qdd"],
        opts,
    )  # fmt: skip

    n_station = 1 + n + (n * (n + 1) // 2 if stiffening else 0)
    shape = ca.SX.sym("shape", n_station, 1)
    G_end = W + P["a2"] * e_ps
    along = shape[0]
    if stiffening:
        S_k = ca.SX(n, n)
        pairs = [(i, j) for i in range(n) for j in range(i, n)]
        for k, (i, j) in enumerate(pairs):
            S_k[i, j] = S_k[j, i] = shape[1 + n + k]
        along = along - 0.5 * ca.bilin(S_k, q, q)
    station = G_end + along * e_ps + _sum([shape[1 + i] * q[i] for i in range(n)]) * n_ps
    points = ca.Function(
        "swing_points", [x, p, shape], [W, G_end, station],
        ["x", "p", "station"], ["wrist", "grip_end", "shaft_point"], opts,
    )  # fmt: skip
    drag = None
    if aero:
        drag = ca.Function("swing_drag", [x, p], [Q_drag, ca.dot(Qd, Q_drag)], ["x", "p"],
                           ["Q_drag", "P_drag"], opts)  # fmt: skip
    return Model(
        contact, f, terms, step, head, stopper, energy, loads, points, n_modes, stiffening, mass_margin,
        kinematics, drag,
    )


def rk4(dyn, x, U, p, h, *, paired: bool = False):
    """One classical RK4 step of ``xdot = dyn(x, u, p)``; ``U`` (2x3) holds u at t, t+h/2, t+h.

    ``dyn`` is any callable of that signature (a casadi.Function, or a lambda that picks one of
    its outputs); called on SX it is inlined, so CSE sees all four stages. ``paired`` sums the
    weights as ``(k1 + k4) + 2 (k2 + k3)``, one operation fewer per state and the same step to
    rounding: the simulator's lean step takes it; the OCP's intervals keep the plain sum, whose
    compiled derivatives measured 5 % faster (benchmarks/bench_ocp.py, same machine, alternated).
    """
    k1 = dyn(x, U[:, 0], p)
    k2 = dyn(x + h / 2 * k1, U[:, 1], p)
    k3 = dyn(x + h / 2 * k2, U[:, 1], p)
    k4 = dyn(x + h * k3, U[:, 2], p)
    if paired:
        return x + h / 6 * ((k1 + k4) + 2 * (k2 + k3))
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def explicit_inverse(M):
    """The inverse of a square symbolic matrix, by its formula where it is small.

    A 1x1 matrix is inverted as ``1 / M`` and a 2x2 one by its adjugate over its determinant,
    so that the graph holds a few products instead of a general LU solve; larger ones by
    ``casadi.inv``. The model's block solve and the lean step (:mod:`golfswing_ocp.leanstep`)
    invert the same blocks with it.

    Parameters
    ----------
    M : casadi.SX or casadi.MX
        A square matrix.

    Returns
    -------
    casadi.SX or casadi.MX
        ``M^-1`` (no check that ``M`` is regular: a singular 2x2 block divides by zero).
    """
    n = M.shape[0]
    if n == 1:
        return 1.0 / M
    if n != 2:
        return ca.inv(M)
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return ca.blockcat([[M[1, 1], -M[0, 1]], [-M[1, 0], M[0, 0]]]) / det
