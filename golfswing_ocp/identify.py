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
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .fit_statistics import Whiteness, inverse_normal_matrix, ljung_box, t_quantile
from .identify_engine import (
    Problem,
    gauss_newton,
    interval_graph,
    mapped,
    model_outputs,
    noise_model,
    nominal_unknowns,
    stage_inputs,
    start_point,
)
from .identify_settings import IdentifySettings, load_identify_settings
from .logs import FORCE_COLUMNS, Log, LogValueError
from .model import NX, STATE_NAMES, parameter_vector
from .params import ProblemFileError, Subject, load_subject
from .sensors import FORCE_SAMPLING, SensorConfig

__all__ = ["SwingFit", "identify_swing", "load_identify_settings"]

_ANGLES = ("theta", "beta")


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
    p0 = parameter_vector(setup.subject)
    th0 = np.log(nominal_unknowns(p0, names) if initial is None else np.array([initial[n] for n in names]))
    t, n = log.t, log.n
    if n < 3:
        raise log.error(LogValueError, "sample_rate_hz", f"only {n} samples: too few to identify anything")
    graph = interval_graph(names, settings.substeps, setup.sensor)
    prob = Problem(
        graph=graph, fn=mapped(graph.interval, n - 1, backend), p0=p0,
        U=stage_inputs(t, log["tau1"], settings.substeps, log.tau1_sampling),
        u0=np.array([log["tau1"][0], 0.0]),
        h=float(1.0 / (log.sample_rate_hz * settings.substeps)),
        y={ch: log[ch] for ch in setup.channels}, bias=setup.bias, channels=setup.channels,
        use={ch: _moving_samples(log[ch]) if setup.bias.get(ch) else np.ones(n) for ch in setup.channels},
        free_states=settings.free_states, n=n, nth=len(names),
    )  # fmt: skip
    s0 = _initial_state(log, setup, settings)
    prior = setup.prior_sigma if known_sigma is None else known_sigma
    w = {ch: (1.0 / prior[ch], 0.0) for ch in setup.channels}
    sol = gauss_newton(prob, start_point(prob, s0, th0), w, settings)
    iterations = sol.iterations
    for _ in range(settings.reweight_passes if known_sigma is None else 0):
        w = noise_model(prob, sol, settings)
        sol = gauss_newton(prob, sol.pt, w, settings)  # already evaluated there
        iterations += sol.iterations
    sigma = {ch: 1.0 / w[ch][0] for ch in setup.channels}
    n_res = sol.r.size
    dof = n_res - len(prob.cols)
    s2 = float(sol.r @ sol.r) / dof if known_sigma is None else 1.0
    cov = s2 * inverse_normal_matrix(sol.J)
    cov_th = cov[-len(names) :, -len(names) :]
    values, se, ci, corr, unident, reasons = _report(names, sol.pt.th, cov_th, dof, settings)
    fitted = model_outputs(prob, sol.pt.S, sol.pt.F)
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
