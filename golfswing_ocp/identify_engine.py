"""The least-squares engine of the swing fit: multiple shooting on the model graph.

One shooting node per sample, every interval ``substeps`` steps of ``model.step``; the sensor
laws of :mod:`golfswing_ocp.sensors` give the force channels (period means or point samples).
Gauss-Newton on the stacked residuals with continuity constraints, the linearised constraints
eliminated by forward recursion (condensing), so each iteration solves a least-squares problem
in (initial state, unknowns, angle offsets) only. Every trial is the rollout from its initial
state, so the iterates have no continuity defects; Levenberg-Marquardt damping and the cost
``r^T r`` of the trial decide the step. The log set-up, the statistics of the result and the
report are :mod:`golfswing_ocp.identify`'s.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache

import casadi as ca
import numpy as np
import scipy.linalg
from scipy import optimize

from .cbuild import CFLAGS, estimate_s, find_compiler, say_once
from .errors import InputError
from .fit_statistics import inverse_normal_matrix
from .identify_settings import IdentifySettings
from .logs import FORCE_COLUMNS
from .model import PAPER_LAYOUT, Layout, build_model
from .sensors import SensorConfig, sensor_functions
from .simulate import buffered, on_backend

__all__ = [
    "ANGLES",
    "Driver",
    "Graph",
    "Point",
    "Problem",
    "Solution",
    "Weights",
    "apply_unknowns",
    "clamped_modes",
    "modal_input",
    "condensed",
    "sensitivities",
    "whiten_transpose",
    "evaluate",
    "gauss_newton",
    "interval_graph",
    "interval_inputs",
    "mapped",
    "model_outputs",
    "noise_model",
    "nominal_unknowns",
    "residuals",
    "rollout",
    "start_point",
]

#: The angle channels, in the state's order (the layout's ``theta`` and ``beta``).
ANGLES = ("theta", "beta")


def _mode_index(name: str) -> int | None:
    """``i - 1`` for a modal unknown ``d<i>`` or ``f<i>``, else None."""
    return int(name[1:]) - 1 if name[:1] in ("d", "f") and name[1:].isdigit() else None


def clamped_modes(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The clamped club's modes in the model of ``p``: angular frequencies and shapes.

    The model's own linearisation about rest with the grip held (theta, beta fixed, no rates,
    so no geometric stiffening): ``Bq q'' + EI k q = 0``, its flexible mass block and bending
    stiffness as ``p`` holds them. Solved as the generalised eigenproblem, so the frequencies
    hold for coupled assumed modes too (a tapered shaft's Ritz modes need not diagonalise
    ``Bq`` and ``k``), not only where ``omega_i^2 = EI k_ii / Bq_ii``.

    Returns
    -------
    omega : (n,) rad/s, ascending.
    V : (n, n) the modal vectors in the model's coordinates, columns ``Bq``-orthonormal
        (``V^T Bq V = I``, so each mode's modal mass is 1 in these units).
    """
    lay = Layout.of(p)
    n, at = lay.n_modes, lay.param_index

    def sym(prefix: str) -> np.ndarray:
        return np.array([[p[at(f"{prefix}{min(i, j)}{max(i, j)}")] for j in range(1, n + 1)]
                         for i in range(1, n + 1)])  # fmt: skip

    # EI > 0 and the positive definite k and Bq of a checked club give omega^2 > 0
    w2, V = scipy.linalg.eigh(p[at("EI")] * sym("k"), sym("Bq"))
    return np.sqrt(w2), V


def modal_input(p: np.ndarray) -> np.ndarray:
    """The graph's ``modal`` input of ``p``: ``[omega_m^2 (n), W column-major (n x n)]`` with
    ``W = Bq V`` (:func:`clamped_modes`), what a fitted frequency is written through."""
    omega, V = clamped_modes(p)
    lay = Layout.of(p)
    at, n = lay.param_index, lay.n_modes
    Bq = np.array([[p[at(f"Bq{min(i, j)}{max(i, j)}")] for j in range(1, n + 1)] for i in range(1, n + 1)])
    return np.concatenate([omega**2, (Bq @ V).ravel(order="F")])


def _parameter_expression(pn, th, names: tuple[str, ...], modal):
    """The model's parameter vector with the free entries written in the log-unknowns ``th``.

    A modal frequency ``f<m>`` changes only mode m's eigenvalue of the clamped club and keeps
    every mode shape (``modal``, :func:`modal_input`): ``EI k = EI k0 + sum_m (omega_m^2 -
    omega_m0^2) w_m w_m^T`` with ``w_m = Bq v_m``, since ``V^T Bq V = I`` makes ``w_m^T v_l =
    delta_ml``. Exact for coupled modes; for decoupled ones it is ``k_mm`` alone.
    """
    lay = Layout.of(np.zeros(pn.size1()))
    at, n = lay.param_index, lay.n_modes
    parts = ca.vertsplit(pn)
    w2 = modal[:n]
    W = ca.reshape(modal[n:], n, n)
    shift = {}
    for j, name in enumerate(names):
        v = ca.exp(th[j])
        if name[0] == "f" and _mode_index(name) is not None:
            m = _mode_index(name)
            shift[m] = (2 * math.pi * v) ** 2 - w2[m]
        else:
            parts[at(name)] = v
    pairs = [(a, b) for a in range(n) for b in range(a, n)] if shift else []
    for i, j in pairs:
        dk = sum(d * W[i, m] * W[j, m] for m, d in shift.items())
        parts[at(f"k{i + 1}{j + 1}")] = pn[at(f"k{i + 1}{j + 1}")] + dk / pn[at("EI")]
    return ca.vertcat(*parts)


def nominal_unknowns(p: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """The unknowns' values in a parameter vector ``p`` (the starting point of the fit); a
    modal frequency ``f<m>`` (Hz) is the clamped club's (:func:`clamped_modes`)."""
    at, out = Layout.of(p).param_index, []
    omega = clamped_modes(p)[0] if any(n[0] == "f" for n in names) else None
    for name in names:
        m = _mode_index(name)
        out.append(omega[m] / (2 * math.pi) if name[0] == "f" and m is not None else float(p[at(name)]))
    return np.array(out)


def apply_unknowns(p: np.ndarray, names: Sequence[str], values: Sequence[float]) -> np.ndarray:
    """``p`` with the unknowns set to ``values`` (the inverse of :func:`nominal_unknowns`)."""
    pn, th = ca.SX.sym("p", p.size), ca.SX.sym("th", len(names))
    modal = ca.SX.sym("modal", modal_input(p).size)
    f = ca.Function("apply_unknowns", [pn, th, modal], [_parameter_expression(pn, th, tuple(names), modal)])
    return np.array(f(p, np.log(np.asarray(values, dtype=float)), modal_input(p))).ravel()


@dataclass(frozen=True)
class Graph:
    interval: ca.Function  # (s, th, U, p, h, modal) -> (out = [x_next; F], d out / d [s; th])
    point: ca.Function | None  # (s, th, u, p, modal) -> (F, dF / d [s; th]) at a sample instant
    n_out: int
    advance: ca.Function  # (s, th, U, p, h, modal) -> (x_next, F): one interval, values only


#: A closed loop's motor driver inside each logged period (:func:`interval_graph`): its PI
#: velocity gains ``(kp, ki)`` and the Picard passes that make its torque consistent with the
#: interval's own arm rate.
Driver = tuple[float, float, int]


def _driver_torques(model, s, p, h, tau_bar, omega, substeps: int, driver: Driver) -> list:
    """The driver's torque at each sub-step of one logged period, from what the log holds.

    The driver (a PI velocity loop at the sub-step rate, its torque held over each sub-step)
    gives ``tau_j = kp e_j + I_j``, ``e_j = omega - theta_dot_j``, ``I_{j+1} = I_j + ki h e_j``
    with ``omega`` the command held over the period. Its integrator at the period's start is
    not logged, but the period's mean torque ``tau_bar`` is, and it fixes it:
    ``tau_j = tau_bar + kp (e_j - mean e) + ki h (E_j - mean E)``, ``E_j = sum_{i<j} e_i``.
    The arm rates ``theta_dot_j`` are the interval's own, so the torques are found by Picard
    passes from the held mean (the loop gain over a period, ``kp T / J`` ~ 0.3, makes each pass
    about three times more accurate); the period's torque impulse is ``tau_bar`` exactly.
    """
    kp, ki, passes = driver
    lay = model.layout
    tau = [tau_bar] * substeps
    for _ in range(passes):
        x, e = s, []
        for j in range(substeps):
            e.append(omega - x[lay.theta_dot])
            x = model.step(x, ca.repmat(ca.vertcat(tau[j], 0), 1, 3), p, h)
        E = [sum(e[:j], ca.MX(0)) for j in range(substeps)]
        e_mean, E_mean = sum(e[1:], e[0]) / substeps, sum(E[1:], E[0]) / substeps
        tau = [tau_bar + kp * (e[j] - e_mean) + ki * h * (E[j] - E_mean) for j in range(substeps)]
    return tau


@lru_cache(maxsize=16)
def interval_graph(
    names: tuple[str, ...], substeps: int, sensor: SensorConfig | None, layout: Layout = PAPER_LAYOUT,
    driver: Driver | None = None,
) -> Graph:  # fmt: skip
    """The identification interval of the hard-contact model of ``layout`` (the paper's by default),
    with the air drag of :mod:`golfswing_ocp.aero` where ``layout.aero`` (a club with
    ``[shaft.aero]``: its ``cd`` is then an unknown like the others).

    ``driver`` (gains and passes): the log's ``tau1`` is a closed loop's period-mean motor torque
    and ``U``'s third row the velocity command ``omega_ref`` held over the period; the torque
    inside the period is the driver's (:func:`_driver_torques`), not the held mean.
    """
    model = build_model(
        "hard", n_modes=layout.n_modes, stiffening=layout.stiffening, kinematics=layout.kinematics,
        aero=layout.aero,
    )  # fmt: skip
    nth, nx = len(names), model.layout.nx
    s, th = ca.MX.sym("s", nx), ca.MX.sym("th", nth)
    rows = 2 if driver is None else 3
    U, pn, h = ca.MX.sym("U", rows, 3 * substeps), ca.MX.sym("p", model.layout.n_params), ca.MX.sym("h")
    modal = ca.MX.sym("modal", layout.n_modes * (layout.n_modes + 1))  # see modal_input
    p = _parameter_expression(pn, th, names, modal)
    z = ca.vertcat(s, th)
    if driver is None:
        inputs = [(U[:2, 3 * j : 3 * j + 3], U[:2, 3 * j + 2]) for j in range(substeps)]
    else:
        tau = _driver_torques(model, s, p, h, U[0, 0], U[2, 0], substeps, driver)
        inputs = [(ca.repmat(ca.vertcat(t, 0), 1, 3), ca.vertcat(t, 0)) for t in tau]
    x, forces = s, []
    law = sensor_functions(sensor, model.layout).forces if sensor is not None else None
    for stages, end in inputs:
        x = model.step(x, stages, p, h)
        if law is not None:
            forces.append(ca.vertcat(*law(x, end, p)))
    point = None
    if law is None:
        out = x
    else:
        u = ca.MX.sym("u", 2)
        F0 = ca.vertcat(*law(s, u, p))
        if sensor.force_sampling == "averaged":
            # the period's mean force by the trapezoid rule on the sub-steps, second order in
            # the step: a right-endpoint sum lags the mean by half a sub-step, which a log of
            # a finer simulation (or of a robot) shows as coloured force residuals
            start = ca.vertcat(*law(s, inputs[0][0][:, 0], p))
            F = sum(forces[:-1], 0.5 * (start + forces[-1])) / substeps
        else:
            F = forces[-1]
        out = ca.vertcat(x, F)
        point = ca.Function("ident_point", [s, th, u, pn, modal], [F0, ca.jacobian(F0, z)]).expand()
    # expanded to SX: one flat instruction list, about 1.4x faster in the VM than the MX calls
    interval = ca.Function("ident_interval", [s, th, U, pn, h, modal], [out, ca.jacobian(out, z)]).expand()
    advance = ca.Function(
        "ident_advance", [s, th, U, pn, h, modal], [x, out[nx:, :] if law is not None else ca.MX(0, 1)]
    ).expand()
    return Graph(interval, point, int(out.size1()), advance)


def _timed(fn: ca.Function) -> ca.Function:
    """``fn`` wrapped so that CasADi records its own wall time (``stats()['t_wall_total']``)."""
    args = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    return ca.Function(f"{fn.name()}_timed", args, fn.call(args), {"record_time": True})


#: ``backend="auto"`` compiles a fit's interval where gcc takes at most this long on an idle core
#: by :func:`golfswing_ocp.cbuild.estimate_s` (the paper's shaft: about 70 s, once, then cached);
#: a larger graph (a stiffened three-mode club's, about 3 min; the drag club's, which took 34 min
#: under load) is fitted on the VM unless ``compiled`` is asked for: a first fit should not wait
#: longer for its compiler than the VM takes to fit
AUTO_BUILD_MAX_S = 120.0
#: the environment variable that sets what ``"auto"`` means: ``vm``, ``compiled`` or ``auto``
BACKEND_ENV = "GOLFSWING_IDENTIFY_BACKEND"
BACKENDS = ("auto", "vm", "compiled")
#: bytes of generated C per instruction of an expanded interval (CasADi's code generator: 23.1
#: on the paper's, the stiffened three-mode and the drag intervals), to estimate a build before
#: generating its C (which takes seconds for the larger graphs)
C_BYTES_PER_INSTRUCTION = 23.1


def resolve_backend(backend: str, fn: ca.Function) -> str:
    """``'vm'`` or ``'compiled'``: ``backend`` itself, or for ``'auto'`` (the default of
    :func:`~golfswing_ocp.identify.identify_swing`) the compiled interval where a C compiler is
    found and its first build (announced on stderr while it runs; later runs load it from the
    cache) is estimated to take at most :data:`AUTO_BUILD_MAX_S`, else the VM.
    :data:`BACKEND_ENV` replaces ``'auto'`` by its value (the test suite sets ``vm``)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "auto":
        backend = os.environ.get(BACKEND_ENV, "auto").strip() or "auto"
        if backend not in BACKENDS:
            raise InputError(f"{BACKEND_ENV}={backend!r}: must be one of {', '.join(BACKENDS)}")
    if backend != "auto":
        return backend
    if find_compiler() is None:
        say_once("no C compiler found (set $CC or install gcc): fitting on CasADi's virtual machine")
        return "vm"
    build_s = estimate_s(int(C_BYTES_PER_INSTRUCTION * fn.n_instructions()), CFLAGS)
    if build_s > AUTO_BUILD_MAX_S:
        say_once(f"the compiled fit of this graph ({fn.n_instructions():,} operations) would take "
                  f"about {build_s / 60:.0f} min to build: fitting on CasADi's virtual machine "
                  "(--backend compiled builds it once)")  # fmt: skip
        return "vm"
    return "compiled"


@lru_cache(maxsize=32)
def _on_backend(fn: ca.Function, backend: str) -> ca.Function:
    """One interval (or one advance) on ``backend``: for ``'compiled'``, the C of the single
    interval, built once per settings (names, substeps, sensor) and cached on disk across
    processes by :mod:`golfswing_ocp.cbuild`; the map over a log's samples is then CasADi's
    own loop over that library, so no log length ever compiles again."""
    return on_backend(fn, backend)


@lru_cache(maxsize=32)
def mapped(fn: ca.Function, n: int, backend: str) -> ca.Function:
    """``fn`` mapped over ``n`` intervals, evaluated on ``backend`` (through buffers: the fit times
    its calls, :func:`evaluate`): the node states (input 0) and the inputs ``U`` (2) are mapped,
    the unknowns, parameters, step and modal data are shared (given once, not repeated n times)."""
    return _on_backend(fn, backend).map(f"{fn.name()}_map", "serial", n, [1, 3, 4, 5], [])


def interval_inputs(
    t: np.ndarray, tau1: np.ndarray, substeps: int, sampling: str = "point",
    omega_ref: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """The inputs of a log's intervals: at the RK4 stage times of every sub-step (tau2 = 0),
    interval after interval, ``3 substeps`` columns each (the mapped interval's ``U``).

    Not :func:`golfswing_ocp.simulate.stage_inputs`, which evaluates torque laws at the stages of
    a swing's steps: these are a log's sampled torques, held or joined between its rows.
    ``sampling`` is the log's ``tau1_sampling``: point samples are joined by a first-order hold;
    a period mean (the row at t_k holds the mean over (t_{k-1}, t_k]) is held over the period it
    averages, which keeps each period's torque impulse exact. Reading a period mean as a point
    sample shifts the torque by half a sample: on a closed-loop log that biased d1 by 47 %.
    ``omega_ref`` (a closed loop's command, row k held over the period after it) adds a third
    row for the driver's graph (:func:`interval_graph` with ``driver``).
    """
    T = np.diff(t)
    frac = (np.arange(substeps)[:, None] + np.array([0.0, 0.5, 1.0])[None, :]).ravel() / substeps
    U = np.zeros((2 if omega_ref is None else 3, T.size * frac.size))
    if sampling == "averaged":
        U[0] = np.repeat(tau1[1:], frac.size)
    else:
        U[0] = np.interp((t[:-1, None] + T[:, None] * frac[None, :]).ravel(), t, tau1)
    if omega_ref is not None:
        U[2] = np.repeat(omega_ref[:-1], frac.size)
    return U


# --------------------------------------------------------------------------------------------
# Gauss-Newton with condensing
# --------------------------------------------------------------------------------------------
@dataclass
class Problem:
    graph: Graph
    fn: ca.Function  # mapped interval
    p0: np.ndarray
    U: np.ndarray
    u0: np.ndarray
    h: float
    y: dict[str, np.ndarray]  # measured channels
    bias: dict[str, float]
    channels: tuple[str, ...]
    use: dict[str, np.ndarray]  # 1.0 for the samples a channel contributes, 0.0 for dwells
    free_states: tuple[int, ...]
    n: int
    nth: int
    #: angle channels whose zero offset is a nuisance unknown (the log does not state it)
    offsets: tuple[str, ...] = ()
    backend: str = "vm"
    t_wall: float = 0.0  # CasADi's own wall time, summed over calls
    n_eval: int = 0

    @cached_property
    def modal(self) -> np.ndarray:
        """The clamped club's modes of ``p0``, the graph's ``modal`` input (:func:`modal_input`)."""
        return modal_input(self.p0)

    @property
    def nx(self) -> int:
        """The state size of the model's layout (told by the parameter vector)."""
        return Layout.of(self.p0).nx

    @property
    def ng(self) -> int:
        """Size of the graph's variables (initial state, unknowns): what the dynamics see."""
        return self.nx + self.nth

    @property
    def nz(self) -> int:
        """Size of z = (initial state, unknowns, angle offsets)."""
        return self.ng + len(self.offsets)

    @property
    def cols(self) -> np.ndarray:
        """Indices of the free variables in z."""
        return np.r_[np.asarray(self.free_states, dtype=int), self.nx + np.arange(self.nz - self.nx)]

    @property
    def th_cols(self) -> slice:
        """Where the unknowns sit among the free variables ``z[cols]``."""
        k = len(self.free_states)
        return slice(k, k + self.nth)


@dataclass
class Point:
    S: np.ndarray  # (n, nx) node states
    th: np.ndarray
    off: np.ndarray  # the angle offsets of prob.offsets (rad)
    F: np.ndarray  # (n, 3) model forces at the samples (empty without force channels)
    #: ((n-1) ng, n_out): the intervals' Jacobians, transposed, one (ng, n_out) block after the
    #: other (the memory of CasADi's column-major n_out x (n-1) ng output, not copied)
    JT: np.ndarray
    J0: np.ndarray  # (3, ng) point forces at sample 0


def evaluate(prob: Problem, S: np.ndarray, th: np.ndarray, off: np.ndarray) -> Point:
    # through bound buffers: converting the Jacobians of a 20,000-sample log to and from DMs took
    # longer than CasADi's evaluation of them
    # (CasADi records no stats of a buffer's evaluation: its time is taken here, with the copies
    # of the inputs into the buffers, a memcpy each)
    t0 = time.perf_counter()
    out, JT = buffered(prob.fn)(S[:-1].T, th, prob.U, prob.p0, prob.h, prob.modal)
    prob.t_wall += time.perf_counter() - t0
    prob.n_eval += 1
    F = np.zeros((prob.n, 3))
    J0 = np.zeros((3, prob.ng))
    if prob.graph.point is not None:
        F0, J0 = prob.graph.point(S[0], th, prob.u0, prob.p0, prob.modal)
        F[0], J0 = np.array(F0).ravel(), np.array(J0)
        F[1:] = out[:, prob.nx :]
    return Point(S, th, np.asarray(off, dtype=float), F, JT, J0)


def model_outputs(prob: Problem, S: np.ndarray, F: np.ndarray, off: np.ndarray) -> dict[str, np.ndarray]:
    """The modelled channels from node states ``S``, model forces ``F`` and angle offsets ``off``."""
    out, names = {}, Layout.of(prob.p0).state_names
    for ch in ANGLES:
        o = off[prob.offsets.index(ch)] if ch in prob.offsets else 0.0
        out[ch] = S[:, names.index(ch)] + prob.bias[ch] + o
    for j, ch in enumerate(FORCE_COLUMNS):
        if ch in prob.channels:
            out[ch] = F[:, j]
    return out


#: Channel weighting: name -> (1 / sigma_j, rho_j), the marginal sigma and lag-1 correlation.
Weights = dict[str, tuple[float, float]]


def _whiten(v: np.ndarray, rho: float) -> np.ndarray:
    """AR(1) prewhitening of a residual sequence (rows of ``v``): innovations of unit variance."""
    if rho == 0.0:
        return v
    out = v.copy()
    out[1:] = (v[1:] - rho * v[:-1]) / math.sqrt(1.0 - rho * rho)
    return out


def whiten_transpose(v: np.ndarray, rho: float) -> np.ndarray:
    """The transpose of :func:`_whiten`'s matrix applied to ``v`` (rows): for sandwich terms."""
    if rho == 0.0:
        return v
    s = math.sqrt(1.0 - rho * rho)
    out = v.copy()
    out[1:] = v[1:] / s
    out[:-1] -= rho * v[1:] / s
    return out


def residuals(prob: Problem, S: np.ndarray, F: np.ndarray, off: np.ndarray, w: Weights) -> np.ndarray:
    mod = model_outputs(prob, S, F, off)
    return np.concatenate(
        [_whiten((mod[ch] - prob.y[ch]) * (w[ch][0] * prob.use[ch]), w[ch][1]) for ch in prob.channels]
    )


def sensitivities(prob: Problem, pt: Point) -> dict[str, np.ndarray]:
    """Each channel's unweighted sensitivity (n, nz) to z = (initial state, unknowns, offsets),
    condensed through the node sensitivities ``dS_k = M_k dz`` (the iterates are rollouts: no
    continuity defects), the recursion ``M_{k+1} = A_k M_k + [0 B_k]`` in one call of
    :func:`chain_function` (a Python loop over the samples took a third of a long log's fit)."""
    n, nz, nx, n_out = prob.n, prob.ng, prob.nx, prob.graph.n_out
    chain = _chain_mapped(nx, nz, n_out, n - 1, prob.backend)
    M0 = np.hstack([np.eye(nx), np.zeros((nx, nz - nx))])
    t0 = time.perf_counter()
    MT, JFT = buffered(chain)(M0, pt.JT.T)
    prob.t_wall += time.perf_counter() - t0
    M = np.empty((n, nx, nz))
    M[0] = M0
    M[1:] = MT.reshape(n - 1, nz, nx).transpose(0, 2, 1)
    out, names = {}, Layout.of(prob.p0).state_names
    JF = None
    for ch in prob.channels:
        sens = np.zeros((n, prob.nz))
        if ch in ANGLES:
            sens[:, :nz] = M[:, names.index(ch), :]
        else:
            if JF is None:
                JF = np.empty((n, n_out - nx, nz))
                JF[0] = pt.J0
                JF[1:] = JFT.reshape(n - 1, nz, n_out - nx).transpose(0, 2, 1)
            sens[:, :nz] = JF[:, FORCE_COLUMNS.index(ch), :]
        if ch in prob.offsets:
            sens[:, nz + prob.offsets.index(ch)] = 1.0
        out[ch] = sens
    return out


def chain_function(nx: int, ng: int, n_out: int) -> ca.Function:
    """One step of the condensing recursion: ``(M_k, J_k) -> (M_{k+1}, JF_{k+1})`` with the
    interval's Jacobian ``J_k = [[A, B], [C, D]]`` (rows: the ``nx`` states, then the
    ``n_out - nx`` forces; columns: the initial state, then the unknowns),
    ``M_{k+1} = A M_k + [0 B]`` and the forces' sensitivity ``JF_{k+1} = C M_k + [0 D]``."""
    M, J = ca.SX.sym("M", nx, ng), ca.SX.sym("J", n_out, ng)
    grow = ca.horzcat(ca.SX(nx, nx), J[:nx, nx:])
    M_next = J[:nx, :nx] @ M + grow
    JF = J[nx:, :nx] @ M + ca.horzcat(ca.SX(n_out - nx, nx), J[nx:, nx:])
    return ca.Function("ident_chain", [M, J], [M_next, JF], {"cse": True})


@lru_cache(maxsize=32)
def _chain_mapped(nx: int, ng: int, n_out: int, n: int, backend: str) -> ca.Function:
    return _on_backend(chain_function(nx, ng, n_out), backend).mapaccum("ident_chain_roll", n)


def condensed(prob: Problem, pt: Point, w: Weights) -> np.ndarray:
    """The weighted residuals' Jacobian in z (all of it; :attr:`Problem.cols` picks the free)."""
    sens = sensitivities(prob, pt)
    return np.vstack(
        [_whiten((w[ch][0] * prob.use[ch])[:, None] * sens[ch], w[ch][1]) for ch in prob.channels]
    )


@lru_cache(maxsize=32)
def _rollout_fn(fn: ca.Function, n: int, backend: str) -> ca.Function:
    return _timed(_on_backend(fn, backend).mapaccum(f"{fn.name()}_roll", n))


def rollout(prob: Problem, s0: np.ndarray, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Node states and model forces of the continuous trajectory from ``s0`` (values only)."""
    roll = _rollout_fn(prob.graph.advance, prob.n - 1, prob.backend)
    X, F = roll(s0, th, prob.U, prob.p0, prob.h, prob.modal)
    prob.t_wall += float(roll.stats().get("t_wall_total", 0.0))
    prob.n_eval += 1
    S = np.vstack([s0, np.array(X).T])
    Fm = np.zeros((prob.n, 3))
    if prob.graph.point is not None:
        Fm[0] = np.array(prob.graph.point(s0, th, prob.u0, prob.p0, prob.modal)[0]).ravel()
        Fm[1:] = np.array(F).T
    return S, Fm


@dataclass
class Solution:
    pt: Point
    J: np.ndarray
    r: np.ndarray
    iterations: int
    converged: bool


def _require_finite(J: np.ndarray, r: np.ndarray) -> None:
    """A non-finite sensitivity or residual stops the fit here, as a FloatingPointError that
    :func:`~golfswing_ocp.identify.identify_swing` reports: handed on to LAPACK it would make
    DLASCL print its own errors on the terminal (the process's stdout) ahead of any result."""
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
        raise FloatingPointError("a sensitivity or residual of the fit is not finite")


def _lm_step(
    Js: np.ndarray, r: np.ndarray, scale: np.ndarray, mu: float, th: slice, cap: float
) -> np.ndarray:
    """Damped Gauss-Newton step by least squares on ``[J_s; sqrt(mu) I]`` (no normal equations:
    the channels' weights differ by many orders, and ``J^T J`` would square the condition).

    Each unknown's (log) step is at most ``cap``: where the free step exceeds it, the step is
    the minimiser of the same damped linear model inside that box (bounded least squares),
    not the free step scaled down. Scaling would tie every variable's step to the largest: an
    unknown the log hardly determines (a mode's damping running to zero, whose sensitivity
    vanishes on the way) would then freeze the well-determined ones, and the small steps would
    pass the step test as convergence far from the minimum (issue 20).
    """
    A = np.vstack([Js, math.sqrt(mu) * np.eye(Js.shape[1])])
    b = np.concatenate([-r, np.zeros(Js.shape[1])])
    dz = np.linalg.lstsq(A, b, rcond=None)[0]
    if not dz[th].size or float(np.max(np.abs(dz[th] / scale[th]))) <= cap:
        return dz / scale
    bound = np.full(dz.size, np.inf)
    bound[th] = cap * scale[th]  # the box in the scaled variables
    return optimize.lsq_linear(A, b, bounds=(-bound, bound), method="bvls").x / scale


def start_point(prob: Problem, s0: np.ndarray, th: np.ndarray, off: np.ndarray) -> Point:
    """The rollout from ``s0`` with its interval Jacobians: a starting point of the fit."""
    return evaluate(prob, rollout(prob, s0, th)[0], th, off)


def gauss_newton(prob: Problem, pt: Point, w: Weights, settings: IdentifySettings) -> Solution:
    """Levenberg-Marquardt on the condensed problem, iterates kept continuous.

    Each iteration evaluates the interval Jacobians at the nodes of the current trajectory
    (in parallel, one ``map`` call), condenses them into the sensitivity of every residual to
    (initial state, unknowns, angle offsets), and tries the damped Gauss-Newton step on the rollout from the
    new initial state: a trial is accepted when it lowers the cost.
    """
    r = residuals(prob, pt.S, pt.F, pt.off, w)
    phi = float(r @ r)
    mu, stalls, converged, it = 1e-6, 0, False, 0
    while it < settings.max_iterations:
        it += 1
        J = condensed(prob, pt, w)[:, prob.cols]
        _require_finite(J, r)
        scale = np.linalg.norm(J, axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        Js = J / scale
        accepted, rejected = False, 0
        while rejected < 30:
            dz = np.zeros(prob.nz)
            dz[prob.cols] = _lm_step(Js, r, scale, mu, prob.th_cols, settings.max_log_step)
            s_new, th_new = pt.S[0] + dz[: prob.nx], pt.th + dz[prob.nx : prob.ng]
            off_new = pt.off + dz[prob.ng :]
            S_new, F_new = rollout(prob, s_new, th_new)
            r_new = residuals(prob, S_new, F_new, off_new, w)
            phi_new = float(r_new @ r_new)
            if np.isfinite(phi_new) and phi_new <= phi:
                accepted = True
                break
            mu *= 10.0
            rejected += 1
        if not accepted:
            break
        gained = phi - phi_new
        pt = evaluate(prob, S_new, th_new, off_new)
        r, phi = residuals(prob, pt.S, pt.F, pt.off, w), float(r_new @ r_new)
        mu = max(mu / 10.0, 1e-12)
        # the step measured in standard errors: once it is a tiny fraction of the uncertainty,
        # further digits are noise (and, noise-free, round-off and the contact's kinks)
        se = np.sqrt(
            max(phi, 1e-300) / max(r.size - len(prob.cols), 1) * np.abs(np.diag(inverse_normal_matrix(J)))
        )
        if float(np.max(np.abs(dz[prob.cols]) / np.maximum(se, 1e-300))) < settings.step_tolerance:
            converged = True
            break
        if gained <= settings.decrease_tolerance * (phi + gained):
            converged = True  # at the floor of round-off and of the contact law's kinks
            break
        # damped steps that gain little: the linearisation no longer predicts the cost, the
        # non-smooth floor of the hard contact law (reached only far below the sensor noise)
        stalls = stalls + 1 if rejected > 0 and gained < 1e-3 * (phi + gained) else 0
        if stalls >= 3:
            converged = True
            break
    J = condensed(prob, pt, w)[:, prob.cols]
    _require_finite(J, r)
    return Solution(pt, J, r, it, converged)


def noise_model(prob: Problem, sol: Solution, settings: IdentifySettings) -> Weights:
    """Each channel's sigma and lag-1 correlation, from the residuals of a fit.

    ``sigma_j^2 = ||e_j||^2 / (N_j - n_z N_j / N)``; ``rho_j`` is the lag-1 autocorrelation of
    ``e_j`` (clipped to [0, max_rho]): quantisation errors of a slowly moving angle are not white.
    """
    mod = model_outputs(prob, sol.pt.S, sol.pt.F, sol.pt.off)
    out: Weights = {}
    n_tot = sum(float(prob.use[ch].sum()) for ch in prob.channels)
    for ch in prob.channels:
        used = prob.use[ch] > 0
        e = (mod[ch] - prob.y[ch])[used]
        dof = used.sum() * (1.0 - len(prob.cols) / n_tot)
        # a floor far below any sensor keeps a noise-free log's weights finite
        sigma = max(math.sqrt(float(e @ e) / dof), 1e-14)
        ec = e - e.mean()
        rho = float(ec[:-1] @ ec[1:]) / max(float(ec @ ec), 1e-300)
        out[ch] = (1.0 / sigma, min(max(rho, 0.0), settings.max_rho) if settings.prewhiten else 0.0)
    return out
