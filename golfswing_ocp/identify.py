"""Swing identification: output-error least squares by multiple shooting on the model graph.

The unknowns (``c, d1, d2`` by default; optionally ``J1``, ``EI`` or the clamped club's modal
frequencies ``f1, f2``; see ``problems/identify_swing.toml``) and the initial state are estimated
from a logged swing (SPEC section 6): the measured arm and club angles and, where the log has
them, the force channels Fn, TX, TY, with the logged shoulder torque ``tau1`` as the input
(first-order hold between samples). Positive quantities are estimated by their logarithms.

Model of the measurements (the sensor laws of :mod:`golfswing_ocp.sensors`, written once):
``theta_k = theta(t_k) - delta_theta / 2`` (a floor-quantising counter of step ``delta`` is
biased by half a count, and its error has variance ``delta^2 / 12``), likewise ``beta_k``; each
force sample is the mean of the sensor forces at the ``substeps_per_sample`` RK4 sub-steps of
the period before it (``force_sampling: averaged``, SPEC 5) or the value at ``t_k`` (``point``).
The input ``tau1`` is read the same way (``tau1_sampling``, see :data:`golfswing_ocp.logs.TAU1_SAMPLINGS`):
point samples joined by a first-order hold, or period means held over their periods.

Method (Bock's multiple shooting with condensing): one shooting node per sample, every
interval ``substeps_per_sample`` steps of ``model.step``; Gauss-Newton on the stacked residuals
with continuity constraints, the linearised constraints eliminated by forward recursion, so each
iteration solves a least-squares problem in (initial state, unknowns) only. Every trial is the
rollout from its initial state, so the iterates have no continuity defects; Levenberg-Marquardt
damping and the cost ``r^T r`` of the trial decide the step.

Contact: the hard stopper law of SPEC 3 (the generator's law). Near a fit the contact sequence
is fixed, the model is piecewise smooth in the unknowns, and Gauss-Newton with the hard law
converges; a smoothed law would bias the estimates against logs of the real (hard) robot.

Statistics: the channels are weighted by ``1 / sigma_j``; after a first fit each sigma_j is
re-estimated as ``sigma_j^2 = ||e_j||^2 / (N_j - n_z N_j / N)`` (``e_j`` the channel's residuals,
``n_z`` the free variables: 8 initial states + unknowns) and the fit repeated. Then

    s^2 = r_w^T r_w / (N - n_z),    Cov(z) = s^2 (J_w^T J_w)^-1,

with ``J_w`` the weighted sensitivity of all residuals to ``z`` (the condensed multiple-shooting
Jacobian, equal to the single-shooting one at convergence). Standard errors of the log
parameters give intervals ``exp(log p +- t_{0.975} se)``; the reported standard error of p is
``p se_log`` (delta method). A parameter whose interval is wider than ``max_ci_ratio`` or whose
correlation with another estimated parameter exceeds ``max_abs_correlation`` is reported as
unidentifiable, with no estimate.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np
from scipy import stats

from .errors import InputError
from .logs import FORCE_COLUMNS, Log, LogValueError, format_log, parse_log
from .model import NX, PARAM_NAMES, STATE_NAMES, build_model, paper_model, parameter_vector
from .params import ProblemFileError, Subject, TableReader, find_problem, load_subject, read_toml
from .sensors import FORCE_SAMPLING, SensorConfig, sample_swing, sensor_functions
from .simulate import on_backend, simulate

__all__ = [
    "ESTIMABLE",
    "IdentifySettings",
    "SwingFit",
    "Whiteness",
    "excitation_study",
    "identify_swing",
    "ljung_box",
    "load_identify_settings",
    "load_synthetic_settings",
    "SyntheticSettings",
    "newey_west_covariance",
    "synthetic_swing_log",
    "t_quantile",
]

#: Parameters the swing fit can estimate (all positive, all by their logarithms).
ESTIMABLE = ("c", "d1", "d2", "J1", "EI", "f1", "f2")
_IDX = {name: i for i, name in enumerate(PARAM_NAMES)}
_ANGLES = ("theta", "beta")


# --------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IdentifySettings:
    """Settings of the swing fit (``problems/identify_swing.toml``)."""

    params: tuple[str, ...]
    substeps: int
    max_iterations: int
    step_tolerance: float
    decrease_tolerance: float
    reweight_passes: int
    max_log_step: float
    prewhiten: bool
    free_states: tuple[int, ...]
    max_rho: float
    confidence: float
    max_ci_ratio: float
    max_abs_correlation: float
    whiteness_lags: int
    prior_sigma: dict[str, float]
    source: Path | None = None

    def with_params(self, params: Sequence[str]) -> IdentifySettings:
        """The same settings with other free parameters (checked)."""
        return replace(self, params=check_params(params))


def check_params(params: Sequence[str], where: str = "--params") -> tuple[str, ...]:
    """Validate a list of parameter names to estimate."""
    params = tuple(p.strip() for p in params)
    for p in params:
        if p not in ESTIMABLE:
            raise InputError(f"{where}: unknown parameter {p!r}; estimable are {list(ESTIMABLE)}")
    if len(set(params)) != len(params):
        raise InputError(f"{where}: a parameter is listed twice: {list(params)}")
    if not params:
        raise InputError(f"{where}: give at least one parameter to estimate")
    if "EI" in params and ({"f1", "f2"} & set(params)):
        raise InputError(
            f"{where}: EI and the modal frequencies f1, f2 describe the same stiffness; pick one"
        )
    return params


def _free_states(r: TableReader) -> tuple[int, ...]:
    raw = r._get("free_initial_state")
    if not isinstance(raw, list) or not all(isinstance(x, str) and x in STATE_NAMES for x in raw):
        raise r.error(
            "free_initial_state", f"must be a list of state names from {list(STATE_NAMES)}, got {raw!r}"
        )
    return tuple(STATE_NAMES.index(x) for x in raw)


def load_identify_settings(name_or_path: str | Path = "identify_swing") -> IdentifySettings:
    """Read the swing-identification settings (default: the shipped problem file)."""
    path = find_problem(name_or_path)
    text, data = read_toml(path)
    top = TableReader(path, text, data)
    e, f, r, n = top.sub("estimate"), top.sub("fit"), top.sub("report"), top.sub("noise")
    raw = e._get("params")
    if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
        raise e.error("params", f"must be a list of names, got {raw!r}")
    try:
        params = check_params(raw, where=f"{path}: [estimate] params")
    except InputError as exc:
        raise e.error("params", str(exc).split(": ", 2)[-1]) from None
    conf = r.number("confidence", positive=True)
    if conf >= 1:
        raise r.error("confidence", f"must lie in (0, 1), got {conf}")
    settings = IdentifySettings(
        params=params,
        substeps=f.integer("substeps_per_sample"),
        max_iterations=f.integer("max_iterations"),
        step_tolerance=f.number("step_tolerance", positive=True),
        decrease_tolerance=f.number("decrease_tolerance", positive=True),
        reweight_passes=int(f.number("reweight_passes", nonneg=True)),
        max_log_step=f.number("max_log_step", positive=True),
        prewhiten=f.string("noise_model", ("white", "ar1")) == "ar1",
        free_states=_free_states(f),
        max_rho=f.number("max_rho", positive=True),
        confidence=conf,
        max_ci_ratio=r.number("max_ci_ratio", positive=True),
        max_abs_correlation=r.number("max_abs_correlation", positive=True),
        whiteness_lags=r.integer("whiteness_lags"),
        prior_sigma={
            "theta": n.number("theta_rad", positive=True),
            "beta": n.number("beta_rad", positive=True),
            "Fn": n.number("load_cell_n", positive=True),
            "TX": n.number("force_n", positive=True),
            "TY": n.number("force_n", positive=True),
        },
        source=path,
    )
    for reader in (e, f, r, n, top):
        reader.finish()
    return settings


# --------------------------------------------------------------------------------------------
# Statistics shared by the swing and the ring-down fits
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Whiteness:
    """Ljung-Box portmanteau test of a residual sequence.

    ``q`` is ``n (n + 2) sum_k rho_k^2 / (n - k)`` over ``lags`` lags, chi-square with ``lags``
    degrees of freedom under whiteness; ``white`` is ``p_value >= 0.05``. ``autocorr`` holds
    rho_1 .. rho_lags.
    """

    q: float
    lags: int
    p_value: float
    autocorr: np.ndarray

    @property
    def white(self) -> bool:
        return bool(self.p_value >= 0.05)

    def as_dict(self) -> dict:
        return {
            "ljung_box_q": self.q,
            "lags": self.lags,
            "p_value": self.p_value,
            "white": self.white,
            "autocorr_lag1": float(self.autocorr[0]),
        }


def ljung_box(residual: np.ndarray, lags: int = 20) -> Whiteness:
    """Ljung-Box test of ``residual`` (1-D) over ``lags`` lags."""
    e = np.asarray(residual, dtype=float) - np.mean(residual)
    n = e.size
    lags = int(min(lags, n - 1))
    denom = float(e @ e)
    if denom == 0.0:
        return Whiteness(0.0, lags, 1.0, np.zeros(lags))
    rho = np.array([float(e[:-k] @ e[k:]) / denom for k in range(1, lags + 1)])
    q = n * (n + 2) * float(np.sum(rho**2 / (n - np.arange(1, lags + 1))))
    return Whiteness(q, lags, float(stats.chi2.sf(q, lags)), rho)


def newey_west_covariance(J: np.ndarray, r: np.ndarray, lag: int) -> np.ndarray:
    """Heteroscedasticity- and autocorrelation-consistent covariance of a least-squares fit.

    ``cov = (J^T J)^-1 S (J^T J)^-1`` with ``S = sum_{|l| <= lag} (1 - |l|/(lag+1)) sum_t g_t
    g_{t+l}^T`` and ``g_t = J_t r_t`` (Bartlett kernel, Newey & West 1987). With ``lag = 0`` and
    white residuals it reduces to the usual ``sigma^2 (J^T J)^-1``.
    """
    g = J * r[:, None]
    S = g.T @ g
    for k in range(1, lag + 1):
        G = g[:-k].T @ g[k:]
        S += (1.0 - k / (lag + 1.0)) * (G + G.T)
    H_inv = np.linalg.pinv(J.T @ J)
    return H_inv @ S @ H_inv


def t_quantile(confidence: float, dof: int) -> float:
    """Two-sided Student-t quantile for a ``confidence`` interval with ``dof`` degrees of freedom."""
    return float(stats.t.ppf(0.5 + confidence / 2.0, max(dof, 1)))


def _json_number(v: float) -> float | None:
    """``v``, or None where it is not finite (JSON has no infinity; an unbounded CI end)."""
    return float(v) if math.isfinite(v) else None


# --------------------------------------------------------------------------------------------
# What the log brings: subject, sensors, channels, prior sigmas
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _LogSetup:
    subject: Subject
    sensor: SensorConfig | None  # None: no force channels
    channels: tuple[str, ...]  # measured outputs used, in residual order
    bias: dict[str, float]  # quantisation bias of the angle channels (rad)
    prior_sigma: dict[str, float]
    unused: tuple[str, ...]  # logged columns that are not outputs of the open-loop model


def _log_subject(log: Log) -> Subject:
    try:
        subject = load_subject(log.subject)
    except ProblemFileError as exc:
        raise log.error(
            LogValueError, "subject", f"the subject is not a usable problem file: {exc}"
        ) from None
    return subject


def _count_step(log: Log, key: str) -> float | None:
    counts = log.meta_float_or_none(key, positive=True)
    return None if counts is None else 2 * math.pi / counts


def _log_setup(log: Log, settings: IdentifySettings) -> _LogSetup:
    if log.kind != "swing":
        raise log.error(
            LogValueError, "kind", f"swing identification needs a swing log, this is {log.kind!r}"
        )
    subject = _log_subject(log)
    rate = log.sample_rate_hz
    channels = list(_ANGLES)
    bias: dict[str, float] = {}
    prior = dict(settings.prior_sigma)
    for ch, key in (("theta", "theta_counts_per_rev"), ("beta", "beta_counts_per_rev")):
        step = _count_step(log, key)
        bias[ch] = -step / 2 if step is not None else 0.0
        if step is not None:
            prior[ch] = max(step / math.sqrt(12.0), 1e-3 * settings.prior_sigma[ch])
    sensor = None
    forces = tuple(c for c in FORCE_COLUMNS if log.has(c))
    if forces:
        ms = log.meta_float("ms_kg", nonneg=True)
        if abs(ms - subject.club.ms) > 1e-9 * max(1.0, ms):
            raise log.error(
                LogValueError, "ms_kg",
                f"the log's sensor body mass {ms} kg differs from the club of subject "
                f"{subject.name!r} ({subject.club.ms} kg); the force channels would not fit",
            )  # fmt: skip
        sampling = log.meta.get("force_sampling", "averaged")
        if sampling not in FORCE_SAMPLING:
            raise log.error(
                LogValueError, "force_sampling", f"must be 'averaged' or 'point', got {sampling!r}"
            )
        sensor = SensorConfig(
            sample_rate_hz=float(rate),
            resolver_counts_per_rev=1,  # counts are not used by the force law
            encoder_counts_per_rev=1,
            encoder_zero=0.0,
            force_noise_sigma_n=0.0,
            load_cell_noise_sigma_n=0.0,
            lever_arm_b_m=log.meta_float("b_m", positive=True),
            force_sampling=sampling,
        )
        for ch, key in (
            ("TX", "force_noise_sigma_N"),
            ("TY", "force_noise_sigma_N"),
            ("Fn", "load_cell_noise_sigma_N"),
        ):
            v = log.meta_float_or_none(key)
            if v is not None and v > 0:
                prior[ch] = v
        channels += list(forces)
    unused = tuple(c for c in log.columns if c not in ("t", "tau1", *channels))
    return _LogSetup(subject, sensor, tuple(channels), bias, prior, unused)


# --------------------------------------------------------------------------------------------
# The shooting intervals on the graph
# --------------------------------------------------------------------------------------------
def _parameter_expression(pn, th, names: tuple[str, ...]):
    """The model's parameter vector with the free entries written in the log-unknowns ``th``."""
    parts = ca.vertsplit(pn)
    for j, name in enumerate(names):
        v = ca.exp(th[j])
        if name in ("f1", "f2"):
            i = name[1]
            # omega_i^2 = EI k_ii / Bq_ii for the decoupled clamped modes (SPEC 2)
            parts[_IDX[f"k{i}{i}"]] = (2 * math.pi * v) ** 2 * pn[_IDX[f"Bq{i}{i}"]] / pn[_IDX["EI"]]
        else:
            parts[_IDX[name]] = v
    return ca.vertcat(*parts)


def nominal_unknowns(p: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """The unknowns' values in a parameter vector ``p`` (the starting point of the fit)."""
    out = []
    for name in names:
        if name in ("f1", "f2"):
            i = name[1]
            out.append(math.sqrt(p[_IDX["EI"]] * p[_IDX[f"k{i}{i}"]] / p[_IDX[f"Bq{i}{i}"]]) / (2 * math.pi))
        else:
            out.append(float(p[_IDX[name]]))
    return np.array(out)


def apply_unknowns(p: np.ndarray, names: Sequence[str], values: Sequence[float]) -> np.ndarray:
    """``p`` with the unknowns set to ``values`` (the inverse of :func:`nominal_unknowns`)."""
    pn, th = ca.SX.sym("p", p.size), ca.SX.sym("th", len(names))
    f = ca.Function("apply_unknowns", [pn, th], [_parameter_expression(pn, th, tuple(names))])
    return np.array(f(p, np.log(np.asarray(values, dtype=float)))).ravel()


@dataclass(frozen=True)
class _Graph:
    interval: ca.Function  # (s, th, U, p, h) -> (out = [x_next; F], d out / d [s; th])
    point: ca.Function | None  # (s, th, u, p) -> (F, dF / d [s; th]) at a sample instant
    n_out: int
    advance: ca.Function  # (s, th, U, p, h) -> (x_next, F): one interval, values only


@lru_cache(maxsize=16)
def _graph(names: tuple[str, ...], substeps: int, sensor: SensorConfig | None) -> _Graph:
    model = build_model("hard")
    nth = len(names)
    s, th = ca.MX.sym("s", NX), ca.MX.sym("th", nth)
    U, pn, h = ca.MX.sym("U", 2, 3 * substeps), ca.MX.sym("p", len(PARAM_NAMES)), ca.MX.sym("h")
    p = _parameter_expression(pn, th, names)
    z = ca.vertcat(s, th)
    x, forces = s, []
    law = sensor_functions(sensor).forces if sensor is not None else None
    for j in range(substeps):
        x = model.step(x, U[:, 3 * j : 3 * j + 3], p, h)
        if law is not None:
            forces.append(ca.vertcat(*law(x, U[:, 3 * j + 2], p)))
    point = None
    if law is None:
        out = x
    else:
        F = sum(forces[1:], forces[0]) / substeps if sensor.force_sampling == "averaged" else forces[-1]
        out = ca.vertcat(x, F)
        u = ca.MX.sym("u", 2)
        F0 = ca.vertcat(*law(s, u, p))
        point = ca.Function("ident_point", [s, th, u, pn], [F0, ca.jacobian(F0, z)]).expand()
    # expanded to SX: one flat instruction list, about 1.4x faster in the VM than the MX calls
    interval = ca.Function("ident_interval", [s, th, U, pn, h], [out, ca.jacobian(out, z)]).expand()
    advance = ca.Function(
        "ident_advance", [s, th, U, pn, h], [x, out[NX:, :] if law is not None else ca.MX(0, 1)]
    ).expand()
    return _Graph(interval, point, int(out.size1()), advance)


def _timed(fn: ca.Function) -> ca.Function:
    """``fn`` wrapped so that CasADi records its own wall time (``stats()['t_wall_total']``)."""
    args = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    return ca.Function(f"{fn.name()}_timed", args, fn.call(args), {"record_time": True})


@lru_cache(maxsize=32)
def _mapped(fn: ca.Function, n: int, backend: str) -> ca.Function:
    return _timed(on_backend(fn.map(n), backend))


def _stage_inputs(t: np.ndarray, tau1: np.ndarray, substeps: int, sampling: str = "point") -> np.ndarray:
    """Inputs at the RK4 stage times of every sub-step (tau2 = 0).

    ``sampling`` is the log's ``tau1_sampling``: point samples are joined by a first-order hold;
    a period mean (the row at t_k holds the mean over (t_{k-1}, t_k]) is held over the period it
    averages, which keeps each period's torque impulse exact. Reading a period mean as a point
    sample shifts the torque by half a sample: on a closed-loop log that biased d1 by 47 %.
    """
    T = np.diff(t)
    frac = (np.arange(substeps)[:, None] + np.array([0.0, 0.5, 1.0])[None, :]).ravel() / substeps
    U = np.zeros((2, T.size * frac.size))
    if sampling == "averaged":
        U[0] = np.repeat(tau1[1:], frac.size)
    else:
        U[0] = np.interp((t[:-1, None] + T[:, None] * frac[None, :]).ravel(), t, tau1)
    return U


# --------------------------------------------------------------------------------------------
# Gauss-Newton with condensing
# --------------------------------------------------------------------------------------------
@dataclass
class _Problem:
    graph: _Graph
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
    t_wall: float = 0.0  # CasADi's own wall time, summed over calls
    n_eval: int = 0

    @property
    def nz(self) -> int:
        return NX + self.nth

    @property
    def cols(self) -> np.ndarray:
        """Indices of the free variables in z = (initial state, unknowns)."""
        return np.r_[np.asarray(self.free_states, dtype=int), NX + np.arange(self.nth)]


@dataclass
class _Point:
    S: np.ndarray  # (n, NX) node states
    th: np.ndarray
    F: np.ndarray  # (n, 3) model forces at the samples (empty without force channels)
    Jk: np.ndarray  # (n-1, n_out, nz)
    J0: np.ndarray  # (3, nz) point forces at sample 0


def _evaluate(prob: _Problem, S: np.ndarray, th: np.ndarray) -> _Point:
    out, J = prob.fn(S[:-1].T, th, prob.U, prob.p0, prob.h)
    prob.t_wall += float(prob.fn.stats().get("t_wall_total", 0.0))
    prob.n_eval += 1
    out = np.array(out).T
    Jk = np.array(J).reshape(prob.graph.n_out, prob.n - 1, prob.nz).transpose(1, 0, 2)
    F = np.zeros((prob.n, 3))
    J0 = np.zeros((3, prob.nz))
    if prob.graph.point is not None:
        F0, J0 = prob.graph.point(S[0], th, prob.u0, prob.p0)
        F[0], J0 = np.array(F0).ravel(), np.array(J0)
        F[1:] = out[:, NX:]
    return _Point(S, th, F, Jk, J0)


def _model_outputs(prob: _Problem, S: np.ndarray, F: np.ndarray) -> dict[str, np.ndarray]:
    """The modelled channels from node states ``S`` and model forces ``F``."""
    out = {"theta": S[:, 0] + prob.bias["theta"], "beta": S[:, 1] + prob.bias["beta"]}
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


def _residuals(prob: _Problem, S: np.ndarray, F: np.ndarray, w: Weights) -> np.ndarray:
    mod = _model_outputs(prob, S, F)
    return np.concatenate(
        [_whiten((mod[ch] - prob.y[ch]) * (w[ch][0] * prob.use[ch]), w[ch][1]) for ch in prob.channels]
    )


def _condensed(prob: _Problem, pt: _Point, w: Weights) -> np.ndarray:
    """The residuals' Jacobian in z = (initial state, unknowns), condensed through the node
    sensitivities ``dS_k = M_k dz`` (the iterates are rollouts: no continuity defects)."""
    n, nz = prob.n, prob.nz
    M = np.zeros((n, NX, nz))
    M[0, :, :NX] = np.eye(NX)
    has_f = prob.graph.point is not None
    JF = np.zeros((n, 3, nz))
    if has_f:
        JF[0] = pt.J0
    for k in range(n - 1):
        A, B = pt.Jk[k, :NX, :NX], pt.Jk[k, :NX, NX:]
        M[k + 1] = A @ M[k]
        M[k + 1, :, NX:] += B
        if has_f:
            JF[k + 1] = pt.Jk[k, NX:, :NX] @ M[k]
            JF[k + 1, :, NX:] += pt.Jk[k, NX:, NX:]
    rows = []
    for ch in prob.channels:
        wk = w[ch][0] * prob.use[ch]
        sens = M[:, _ANGLES.index(ch), :] if ch in _ANGLES else JF[:, FORCE_COLUMNS.index(ch), :]
        rows.append(_whiten(wk[:, None] * sens, w[ch][1]))
    return np.vstack(rows)


@lru_cache(maxsize=32)
def _rollout_fn(fn: ca.Function, n: int) -> ca.Function:
    return _timed(fn.mapaccum(f"{fn.name()}_roll", n))


def _rollout(prob: _Problem, s0: np.ndarray, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Node states and model forces of the continuous trajectory from ``s0`` (values only)."""
    roll = _rollout_fn(prob.graph.advance, prob.n - 1)
    X, F = roll(s0, th, prob.U, prob.p0, prob.h)
    prob.t_wall += float(roll.stats().get("t_wall_total", 0.0))
    prob.n_eval += 1
    S = np.vstack([s0, np.array(X).T])
    Fm = np.zeros((prob.n, 3))
    if prob.graph.point is not None:
        Fm[0] = np.array(prob.graph.point(s0, th, prob.u0, prob.p0)[0]).ravel()
        Fm[1:] = np.array(F).T
    return S, Fm


@dataclass
class _Solution:
    pt: _Point
    J: np.ndarray
    r: np.ndarray
    iterations: int
    converged: bool


def _lm_step(Js: np.ndarray, r: np.ndarray, scale: np.ndarray, mu: float, nth: int, cap: float) -> np.ndarray:
    """Damped Gauss-Newton step by least squares on ``[J_s; sqrt(mu) I]`` (no normal equations:
    the channels' weights differ by many orders, and ``J^T J`` would square the condition)."""
    A = np.vstack([Js, math.sqrt(mu) * np.eye(Js.shape[1])])
    b = np.concatenate([-r, np.zeros(Js.shape[1])])
    dz = np.linalg.lstsq(A, b, rcond=None)[0] / scale
    big = float(np.max(np.abs(dz[-nth:]))) if nth else 0.0
    return dz * (cap / big) if big > cap else dz


def inverse_normal_matrix(J: np.ndarray) -> np.ndarray:
    """``(J^T J)^-1`` from the SVD of the column-scaled ``J`` (pseudo-inverse if singular)."""
    scale = np.linalg.norm(J, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    _, sv, Vt = np.linalg.svd(J / scale, full_matrices=False)
    inv_sv2 = np.where(sv > sv[0] * 1e-14, 1.0 / np.maximum(sv, 1e-300) ** 2, np.inf)
    with np.errstate(invalid="ignore"):
        core = (Vt.T * inv_sv2) @ Vt
    # a null direction (singular value ~ 0) has unbounded variance: infinite, never a number
    return core / np.outer(scale, scale)


def _start(prob: _Problem, s0: np.ndarray, th: np.ndarray) -> _Point:
    """The rollout from ``s0`` with its interval Jacobians: a starting point of the fit."""
    return _evaluate(prob, _rollout(prob, s0, th)[0], th)


def _gauss_newton(prob: _Problem, pt: _Point, w: Weights, settings: IdentifySettings) -> _Solution:
    """Levenberg-Marquardt on the condensed problem, iterates kept continuous.

    Each iteration evaluates the interval Jacobians at the nodes of the current trajectory
    (in parallel, one ``map`` call), condenses them into the sensitivity of every residual to
    (initial state, unknowns), and tries the damped Gauss-Newton step on the rollout from the
    new initial state: a trial is accepted when it lowers the cost.
    """
    r = _residuals(prob, pt.S, pt.F, w)
    phi = float(r @ r)
    mu, stalls, converged, it = 1e-6, 0, False, 0
    while it < settings.max_iterations:
        it += 1
        J = _condensed(prob, pt, w)[:, prob.cols]
        scale = np.linalg.norm(J, axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        Js = J / scale
        accepted, rejected = False, 0
        while rejected < 30:
            dz = np.zeros(prob.nz)
            dz[prob.cols] = _lm_step(Js, r, scale, mu, prob.nth, settings.max_log_step)
            s_new, th_new = pt.S[0] + dz[:NX], pt.th + dz[NX:]
            S_new, F_new = _rollout(prob, s_new, th_new)
            r_new = _residuals(prob, S_new, F_new, w)
            phi_new = float(r_new @ r_new)
            if np.isfinite(phi_new) and phi_new <= phi:
                accepted = True
                break
            mu *= 10.0
            rejected += 1
        if not accepted:
            break
        gained = phi - phi_new
        pt = _evaluate(prob, S_new, th_new)
        r, phi = _residuals(prob, pt.S, pt.F, w), float(r_new @ r_new)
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
    return _Solution(pt, _condensed(prob, pt, w)[:, prob.cols], r, it, converged)


# --------------------------------------------------------------------------------------------
# The result
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SwingFit:
    """Estimates of a swing fit with their uncertainty (see the module docstring for formulas).

    ``estimates`` holds None for an unidentifiable parameter; ``fit_values`` holds the number
    the optimiser stopped at for every parameter (not an estimate when unidentifiable).
    """

    names: tuple[str, ...]
    fit_values: dict[str, float]
    std_errors: dict[str, float]
    ci95: dict[str, tuple[float, float]]
    correlation: np.ndarray
    unidentifiable: tuple[str, ...]
    reasons: dict[str, str]
    cost: float
    s2: float
    sigma: dict[str, float]
    iterations: int
    converged: bool
    solve_time_s: float
    casadi_t_wall_s: float
    x0: np.ndarray
    t: np.ndarray
    measured: dict[str, np.ndarray]
    fitted: dict[str, np.ndarray]
    whiteness: dict[str, Whiteness]
    channels: tuple[str, ...]
    unused_columns: tuple[str, ...]
    confidence: float
    suggestion: str
    subject: str
    used_samples: dict[str, int]
    #: per channel, True for the samples the fit uses (False where a quantised angle dwells)
    used_mask: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def estimates(self) -> dict[str, float | None]:
        return {n: (None if n in self.unidentifiable else self.fit_values[n]) for n in self.names}

    def residuals(self, channel: str) -> np.ndarray:
        return self.measured[channel] - self.fitted[channel]

    def as_dict(self) -> dict:
        """JSON-ready summary (the keys of issue 5 and more)."""
        return {
            "subject": self.subject,
            "params": list(self.names),
            "estimates": self.estimates,
            # no standard error for what is not determined: its interval says how little is known
            "std_errors": {
                k: None if k in self.unidentifiable else _json_number(v) for k, v in self.std_errors.items()
            },
            "ci95": {k: [_json_number(x) for x in v] for k, v in self.ci95.items()},
            "confidence": self.confidence,
            "unidentifiable": list(self.unidentifiable),
            "unidentifiable_reasons": dict(self.reasons),
            "fit_values": dict(self.fit_values),
            "correlation": self.correlation.tolist(),
            "cost": self.cost,
            "s2": self.s2,
            "sigma": dict(self.sigma),
            "channels": list(self.channels),
            "used_samples": dict(self.used_samples),
            "unused_columns": list(self.unused_columns),
            "whiteness": {k: v.as_dict() for k, v in self.whiteness.items()},
            "iterations": self.iterations,
            "converged": self.converged,
            "solve_time_s": self.solve_time_s,
            "casadi_t_wall_s": self.casadi_t_wall_s,
            "initial_state": self.x0.tolist(),
            "suggestion": self.suggestion,
        }


def _suggestion(unidentifiable: Sequence[str], subject: Subject) -> str:
    """Which excitation would determine the parameters this log does not."""
    if not unidentifiable:
        return ""
    from .model import club_modes

    f = club_modes(subject.club).omega / (2 * math.pi)
    tips = []
    for name in unidentifiable:
        if name in ("d2", "f2"):
            tips.append(
                f"{name}: the second mode ({f[1]:.1f} Hz) barely moves theta, beta or the forces "
                "in this swing; "
                f"add shoulder torque at {f[1]:.0f} Hz (e.g. a 2 N m sine or a chirp through {f[1]:.0f} Hz "
                "on top of the trapezoid) or measure it in a ring-down test (golfswing ringdown)"
            )
        elif name in ("d1", "f1", "EI"):
            tips.append(
                f"{name}: excite the first mode ({f[0]:.1f} Hz): a torque step or a sine at "
                f"{f[0]:.1f} Hz after the release, or a ring-down test"
            )
        elif name == "c":
            tips.append(
                "c: the wrist must move fast for long: a larger peak torque and a longer log "
                "after the release"
            )
        else:
            tips.append(f"{name}: vary the shoulder acceleration more (a torque with several levels)")
    return "; ".join(tips)


def _report(
    names: tuple[str, ...], th: np.ndarray, cov_th: np.ndarray, dof: int, settings: IdentifySettings
) -> tuple[dict, dict, dict, np.ndarray, tuple[str, ...], dict]:
    q = t_quantile(settings.confidence, dof)
    se_log = np.sqrt(np.clip(np.diag(cov_th), 0.0, np.inf))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_th / np.outer(se_log, se_log)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    values = {n: float(math.exp(v)) for n, v in zip(names, th, strict=True)}
    se = {n: values[n] * float(s) for n, s in zip(names, se_log, strict=True)}
    ci = {}
    reasons: dict[str, str] = {}
    for j, n in enumerate(names):
        half = q * se_log[j]
        ci[n] = (math.exp(th[j] - half), math.exp(th[j] + half)) if half < 700 else (0.0, math.inf)
        ratio = math.exp(min(2 * half, 700.0))
        others = [abs(corr[j, k]) for k in range(len(names)) if k != j]
        worst = max(others) if others else 0.0
        if not math.isfinite(se_log[j]) or ratio > settings.max_ci_ratio:
            pct = int(round(100 * settings.confidence))
            reasons[n] = f"{pct} % interval spans a factor {ratio:.3g} (> {settings.max_ci_ratio:g})"
        elif worst > settings.max_abs_correlation:
            partner = names[[k for k in range(len(names)) if k != j][int(np.argmax(others))]]
            reasons[n] = f"|correlation| with {partner} is {worst:.4f} (> {settings.max_abs_correlation:g})"
    return values, se, ci, corr, tuple(n for n in names if n in reasons), reasons


def identify_swing(
    log: Log,
    settings: IdentifySettings | None = None,
    *,
    backend: str = "vm",
    initial: dict[str, float] | None = None,
    known_sigma: dict[str, float] | None = None,
) -> SwingFit:
    """Estimate ``settings.params`` and the initial state from a swing log.

    Parameters
    ----------
    log : a validated swing log (:func:`~golfswing_ocp.logs.read_log`).
    settings : fit settings (default ``problems/identify_swing.toml``).
    backend : ``'vm'`` or ``'compiled'`` (C of the mapped interval Jacobian, cached).
    initial : starting values of the unknowns (default: the log subject's problem-file values).
    known_sigma : the channels' noise sigmas, if known (e.g. for a predicted covariance of a
        noise-free log): then the weights are ``1 / sigma`` throughout and ``s^2 = 1``.
    """
    settings = load_identify_settings() if settings is None else settings
    t_start = time.perf_counter()
    setup = _log_setup(log, settings)
    names = settings.params
    paper_model(setup.subject, "identification")
    p0 = parameter_vector(setup.subject)
    th0 = np.log(nominal_unknowns(p0, names) if initial is None else np.array([initial[n] for n in names]))
    t, n = log.t, log.n
    if n < 3:
        raise log.error(LogValueError, "sample_rate_hz", f"only {n} samples: too few to identify anything")
    graph = _graph(names, settings.substeps, setup.sensor)
    prob = _Problem(
        graph=graph, fn=_mapped(graph.interval, n - 1, backend), p0=p0,
        U=_stage_inputs(t, log["tau1"], settings.substeps, log.tau1_sampling),
        u0=np.array([log["tau1"][0], 0.0]),
        h=float(1.0 / (log.sample_rate_hz * settings.substeps)),
        y={ch: log[ch] for ch in setup.channels}, bias=setup.bias, channels=setup.channels,
        use={ch: _moving_samples(log[ch]) if setup.bias.get(ch) else np.ones(n) for ch in setup.channels},
        free_states=settings.free_states, n=n, nth=len(names),
    )  # fmt: skip
    s0 = _initial_state(log, setup, settings)
    prior = setup.prior_sigma if known_sigma is None else known_sigma
    w = {ch: (1.0 / prior[ch], 0.0) for ch in setup.channels}
    sol = _gauss_newton(prob, _start(prob, s0, th0), w, settings)
    iterations = sol.iterations
    for _ in range(settings.reweight_passes if known_sigma is None else 0):
        w = _noise_model(prob, sol, settings)
        sol = _gauss_newton(prob, sol.pt, w, settings)  # already evaluated there
        iterations += sol.iterations
    sigma = {ch: 1.0 / w[ch][0] for ch in setup.channels}
    n_res = sol.r.size
    dof = n_res - len(prob.cols)
    s2 = float(sol.r @ sol.r) / dof if known_sigma is None else 1.0
    cov = s2 * inverse_normal_matrix(sol.J)
    cov_th = cov[-len(names) :, -len(names) :]
    values, se, ci, corr, unident, reasons = _report(names, sol.pt.th, cov_th, dof, settings)
    fitted = _model_outputs(prob, sol.pt.S, sol.pt.F)
    resid = {ch: prob.y[ch] - fitted[ch] for ch in setup.channels}
    return SwingFit(
        names=names, fit_values=values, std_errors=se, ci95=ci, correlation=corr,
        unidentifiable=unident, reasons=reasons, cost=0.5 * float(sol.r @ sol.r), s2=s2, sigma=sigma,
        iterations=iterations, converged=sol.converged,
        solve_time_s=time.perf_counter() - t_start,
        casadi_t_wall_s=prob.t_wall, x0=sol.pt.S[0].copy(), t=t.copy(),
        measured={ch: prob.y[ch].copy() for ch in setup.channels},
        fitted={ch: fitted[ch] for ch in setup.channels},
        whiteness={ch: ljung_box(resid[ch][prob.use[ch] > 0], settings.whiteness_lags) for ch in resid},
        used_samples={ch: int(prob.use[ch].sum()) for ch in setup.channels},
        used_mask={ch: prob.use[ch] > 0 for ch in setup.channels},
        channels=setup.channels, unused_columns=setup.unused, confidence=settings.confidence,
        suggestion=_suggestion(unident, setup.subject), subject=setup.subject.name,
        meta={"n_evaluations": prob.n_eval, "backend": backend, "covariance": cov_th},
    )  # fmt: skip


def _noise_model(prob: _Problem, sol: _Solution, settings: IdentifySettings) -> Weights:
    """Each channel's sigma and lag-1 correlation, from the residuals of a fit.

    ``sigma_j^2 = ||e_j||^2 / (N_j - n_z N_j / N)``; ``rho_j`` is the lag-1 autocorrelation of
    ``e_j`` (clipped to [0, max_rho]): quantisation errors of a slowly moving angle are not white.
    """
    mod = _model_outputs(prob, sol.pt.S, sol.pt.F)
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


def _moving_samples(y: np.ndarray) -> np.ndarray:
    """1.0 where a quantised angle differs from both neighbours, 0.0 where the counter dwells.

    While an angle moves by a count or more per sample, its floor-quantisation error is close
    to independent and uniform on (-delta, 0]: the measurement model ``angle - delta / 2`` with
    variance ``delta^2 / 12`` holds. While it dwells on one count (the wrist on the stopper, the
    arm at rest) the error is a deterministic function of the unknown sub-count position, not
    noise; those samples are left out of that channel (counted in ``SwingFit.used_samples``).
    """
    same_prev = np.r_[False, y[1:] == y[:-1]]
    same_next = np.r_[y[:-1] == y[1:], False]
    return (~(same_prev | same_next)).astype(float)


def _initial_state(log: Log, setup: _LogSetup, settings: IdentifySettings) -> np.ndarray:
    """Where the search for the initial state begins (SPEC 4: at rest, no bending).

    The arm angle from the first sample (bias removed); the wrist on its stopper when its
    angle is not free, else from the first sample too.
    """
    x0 = np.zeros(NX)
    x0[0] = log["theta"][0] - setup.bias["theta"]
    beta_free = STATE_NAMES.index("beta") in settings.free_states
    x0[1] = log["beta"][0] - setup.bias["beta"] if beta_free else setup.subject.wrist.beta_s
    return x0


# --------------------------------------------------------------------------------------------
# Synthetic logs (the simulator and the sensor models of golfswing_ocp.sensors) and excitation
# --------------------------------------------------------------------------------------------
#: Counts per revolution that make the floor quantiser exact to ~1e-12 rad: a noise-free log.
NOISE_FREE_COUNTS = 2**40


def synthetic_swing_log(
    subject: Subject,
    truth: dict[str, float],
    sensor: SensorConfig,
    rng: np.random.Generator | None,
    *,
    torque: Callable[[np.ndarray], np.ndarray] | None = None,
    noise_free: bool = False,
    note: str = "",
) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Columns and metadata of a simulated, sensed swing (write it with ``logs.write_log``).

    Parameters
    ----------
    subject : the robot (its problem file's name goes into the log's ``subject``).
    truth : values of estimable parameters (see :data:`ESTIMABLE`) that differ from the subject's;
        they are recorded in the metadata as ``true_<name>``.
    sensor : the sensor models (``sensors.load_sensor_config('impedance_R')``).
    rng : noise source of the force channels (None: noise-free forces).
    torque : shoulder torque tau1(t) (default: the subject's trapezoid).
    noise_free : also no quantisation (the counters get :data:`NOISE_FREE_COUNTS` counts/rev).
    """
    names = tuple(truth)
    check_params(names, where="truth")
    paper_model(subject, "synthetic swing logs")
    p = apply_unknowns(parameter_vector(subject), names, [truth[n] for n in names])
    result = simulate(subject, torque=torque, p=p)
    if noise_free:
        sensor = replace(
            sensor, resolver_counts_per_rev=NOISE_FREE_COUNTS, encoder_counts_per_rev=NOISE_FREE_COUNTS
        )
        rng = None
    columns = sample_swing(result, sensor, rng)
    noisy = rng is not None
    meta: dict[str, object] = {
        "kind": "swing",
        "subject": subject.name,
        "sample_rate_hz": sensor.sample_rate_hz,
        "b_m": sensor.lever_arm_b_m,
        "ms_kg": subject.club.ms,
        "theta_counts_per_rev": sensor.resolver_counts_per_rev,
        "beta_counts_per_rev": sensor.encoder_counts_per_rev,
        "force_noise_sigma_N": sensor.force_noise_sigma_n if noisy else 0.0,
        "load_cell_noise_sigma_N": sensor.load_cell_noise_sigma_n if noisy else 0.0,
        "force_sampling": sensor.force_sampling,
    }
    meta |= {f"true_{n}": float(truth[n]) for n in names}
    meta["impact_time_s"] = result.impact_time
    if note:
        meta["note"] = note
    return columns, meta


def synthetic_log(columns: dict[str, np.ndarray], meta: dict[str, object]) -> Log:
    """A validated in-memory :class:`~golfswing_ocp.logs.Log` (no file)."""
    return parse_log(format_log(columns, meta))


def sensor_sigmas(sensor: SensorConfig) -> dict[str, float]:
    """Noise sigmas of the channels: one count / sqrt(12) for the angles, the force sigmas."""
    return {
        "theta": 2 * math.pi / sensor.resolver_counts_per_rev / math.sqrt(12.0),
        "beta": 2 * math.pi / sensor.encoder_counts_per_rev / math.sqrt(12.0),
        "Fn": sensor.load_cell_noise_sigma_n,
        "TX": sensor.force_noise_sigma_n,
        "TY": sensor.force_noise_sigma_n,
    }


def _first_order_hold(grid: np.ndarray, values: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    def held(t: np.ndarray) -> np.ndarray:
        return np.interp(t, grid, values)

    return held


def excitation_study(
    subject: Subject,
    truth: dict[str, float],
    sensor: SensorConfig,
    torques: dict[str, Callable[[np.ndarray], np.ndarray]],
    settings: IdentifySettings | None = None,
) -> dict[str, SwingFit]:
    """Predicted uncertainty of ``settings.params`` for candidate shoulder-torque profiles.

    Each profile (sampled at the sensor rate with first-order hold, which is what a log carries
    and what the fit reconstructs) is simulated noise-free, fitted from the truth, and its
    covariance evaluated with the sensor's noise sigmas (:func:`sensor_sigmas`): the
    Cramer-Rao bound of that experiment. Compare ``fit.ci95`` and ``fit.unidentifiable``.
    """
    settings = load_identify_settings() if settings is None else settings
    start = parameter_vector(subject)
    full = dict(zip(settings.params, nominal_unknowns(start, settings.params), strict=True)) | truth
    out = {}
    grid = np.arange(0.0, subject.swing.t_max + sensor.sample_time, sensor.sample_time)
    for name, torque in torques.items():
        # the profile as the log can carry it: samples at the sensor rate, first-order hold
        held = _first_order_hold(grid, np.asarray(torque(grid), dtype=float))
        cols, meta = synthetic_swing_log(subject, truth, sensor, None, torque=held, noise_free=True)
        out[name] = identify_swing(
            synthetic_log(cols, meta), settings, initial=full, known_sigma=sensor_sigmas(sensor)
        )
    return out


@dataclass(frozen=True)
class SyntheticSettings:
    """The synthetic test logs' truth and noise (``problems/identify_synthetic.toml``)."""

    subject: Subject
    sensor: SensorConfig
    swing_truth: dict[str, float]
    swing_seed: int
    ringdown: dict


def load_synthetic_settings(name_or_path: str | Path = "identify_synthetic") -> SyntheticSettings:
    """Read the synthetic-log settings (used by data/regenerate.py and the tests)."""
    from .sensors import load_sensor_config

    path = find_problem(name_or_path)
    text, data = read_toml(path)
    top = TableReader(path, text, data)
    subject = load_subject(top.string("subject"))
    sensor = load_sensor_config(top.string("sensors"))
    s, r = top.sub("swing"), top.sub("ringdown")
    truth = {
        "c": s.number("true_c_n_m_s_rad", positive=True),
        "d1": s.number("true_d1_n_s_m", positive=True),
        "d2": s.number("true_d2_n_s_m", positive=True),
    }
    ring = {
        "d": (r.number("true_d1_n_s_m", positive=True), r.number("true_d2_n_s_m", positive=True)),
        "q0": r.numbers("q0_m", 2),
        "duration_s": r.number("duration_s", positive=True),
        "sample_rate_hz": r.number("sample_rate_hz", positive=True),
        "substeps": r.integer("substeps"),
        "noise_sigma": r.number("noise_sigma_m_s2", nonneg=True),
        "seed": r.integer("seed"),
    }
    out = SyntheticSettings(subject, sensor, truth, s.integer("seed"), ring)
    for reader in (s, r, top):
        reader.finish()
    return out
