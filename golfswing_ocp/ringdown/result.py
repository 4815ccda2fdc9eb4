"""The result of a ring-down fit: modal frequencies and damping ratios with their uncertainty.

Uncertainty: two covariances of the fitted parameters, the white-noise formula
``Cov = s^2 (J^T J)^-1`` with ``s^2 = r^T r / (N - n_par)`` (``r`` the residuals, ``J`` their
Jacobian, ``N`` the samples fitted, ``n_par`` the parameters) and the Newey-West sandwich
:func:`~golfswing_ocp.fit_statistics.newey_west_covariance` with a Bartlett window of ``hac_lag_s``
(real residuals are coloured: drift, amplitude-dependent damping, timing jitter). The
reported standard error of each frequency and damping ratio (delta method) is the larger of
the two: the sandwich is the honest one for coloured residuals, but with a window that is a
sizeable part of a short record it is biased low (on white noise it covered the truth in only
75-90 % of 20 synthetic seeds, against 95-100 % for the white formula). Intervals are
``estimate +- t_{0.975, N - n_par} se``.

A fit is refused (:class:`~golfswing_ocp.errors.InputError` naming the settings key) when a
fitted mode is not in the data (:func:`_check_modes_in_data`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..fit_statistics import Whiteness, t_quantile
from .settings import RingdownSettings

__all__ = ["RingdownFit", "ringdown_fit_from_parameters"]


@dataclass(frozen=True)
class RingdownFit:
    """Frequencies and damping ratios of the fitted modes (lowest first) with their uncertainty.

    Attributes
    ----------
    frequencies_hz, damping_ratios : undamped natural frequency f_n = omega_n / 2 pi and zeta.
    frequencies_ci, damping_ci : ``confidence`` intervals.
    frequencies_se, damping_se : their standard errors, the larger of the Newey-West and the
        white-noise values (module docstring).
    damping_se_white, frequencies_se_white : by the white-noise formula alone.
    damping_se_hac, frequencies_se_hac : by the Newey-West sandwich alone.
    amplitudes : initial amplitude of each mode at the start of the fit (signal units).
    amplitudes_se : their standard errors (the larger of the two formulas).
    t0 : the start of the fit (s); t, y, fitted, mask : the data and the model on the grid.
    residual_rms : ``sqrt(r^T r / (N - n_par))`` (signal units).
    warnings : what the fit suspects but does not refuse (``kind``, ``message``), e.g. a
        vibration in the residual above ``band_hz``.
    """

    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    frequencies_se: np.ndarray
    damping_se: np.ndarray
    frequencies_ci: np.ndarray
    damping_ci: np.ndarray
    damping_se_white: np.ndarray
    frequencies_se_white: np.ndarray
    damping_se_hac: np.ndarray
    frequencies_se_hac: np.ndarray
    amplitudes: np.ndarray
    amplitudes_se: np.ndarray
    t0: float
    residual_rms: float
    whiteness: Whiteness
    t: np.ndarray
    y: np.ndarray
    fitted: np.ndarray
    mask: np.ndarray
    column: str
    resampled: bool
    confidence: float
    n_iterations: int
    meta: dict = field(default_factory=dict)
    warnings: list[dict] = field(default_factory=list)

    def as_dict(self) -> dict:
        """JSON-ready summary (lists lowest mode first)."""
        return {
            "frequencies_hz": self.frequencies_hz.tolist(),
            "damping_ratios": self.damping_ratios.tolist(),
            "frequencies_se_hz": self.frequencies_se.tolist(),
            "damping_ratios_se": self.damping_se.tolist(),
            "frequencies_ci_hz": self.frequencies_ci.tolist(),
            "damping_ratios_ci": self.damping_ci.tolist(),
            "damping_ratios_se_white_noise": self.damping_se_white.tolist(),
            "damping_ratios_se_newey_west": self.damping_se_hac.tolist(),
            "confidence": self.confidence,
            "amplitudes": self.amplitudes.tolist(),
            "amplitudes_se": self.amplitudes_se.tolist(),
            "fit_start_s": self.t0,
            "n_samples": int(self.mask.sum()),
            "residual_rms": self.residual_rms,
            "whiteness": self.whiteness.as_dict(),
            "signal": self.column,
            "resampled": self.resampled,
            "iterations": self.n_iterations,
        }


def ringdown_fit_from_parameters(
    beta, cov_hac, cov_white, settings, n_drift, *, dof, n_iter, scale, origin, **kw
) -> RingdownFit:
    """The :class:`RingdownFit` of fitted damped-sinusoid parameters: frequencies, damping
    ratios and their delta-method uncertainty, lowest mode first.

    The least-squares fit (:func:`~golfswing_ocp.ringdown.fit.fit_damped_sinusoids`) ends here;
    the modes are checked to be in the data (module docstring) before the result is built.

    Parameters
    ----------
    beta : numpy.ndarray
        The fitted parameters: ``n_drift`` offset and drift terms, then per mode
        ``(a, b, log sigma, omega_d)`` (the cosine and sine amplitudes, the log of the decay
        rate, the damped angular frequency).
    cov_hac, cov_white : numpy.ndarray
        Their Newey-West and white-noise covariances.
    settings : RingdownSettings
        The fit's settings (``n_modes``, ``confidence`` and the checks' bounds).
    n_drift : int
        The number of offset and drift terms ahead of the modes in ``beta``.
    dof : int
        The residual degrees of freedom ``N - n_par`` (for the t quantile).
    n_iter : int
        The solver's iterations, kept in the result.
    scale : float
        The signal was divided by it for the fit: ``beta`` and the covariances are of the
        scaled signal, and the amplitudes are scaled back.
    origin : str
        What the data are (a log's path), for the refusal's message.
    **kw
        The remaining :class:`RingdownFit` fields (``t0``, ``t``, ``mask``, ``y``, ``fitted``,
        ``residual_rms``, ``whiteness``, ``column``, ``resampled``, ``warnings``).

    Returns
    -------
    RingdownFit

    Raises
    ------
    InputError
        A fitted mode is not in the data (``n_modes`` above the record's modes).
    """
    n = settings.n_modes
    f, z, amp = np.empty(n), np.empty(n), np.empty(n)
    se_f, se_z, se_f_w, se_z_w, se_a, se_ls, decay = (np.empty(n) for _ in range(7))
    duration = float(kw["t"][kw["mask"]][-1] - kw["t0"])
    for i in range(n):
        j = n_drift + 4 * i
        a, b, ls, wd = beta[j : j + 4]
        sig = math.exp(ls)
        wn = math.hypot(wd, sig)
        f[i], z[i], amp[i] = wn / (2 * math.pi), sig / wn, scale * math.hypot(a, b)
        decay[i] = sig * duration
        # gradients of (f_n, zeta) in (log sigma, omega_d)
        g_f = np.array([sig * sig / wn, wd / wn]) / (2 * math.pi)
        g_z = np.array([sig / wn - sig**3 / wn**3, -sig * wd / wn**3])
        block = slice(j + 2, j + 4)
        for cov, out_f, out_z in ((cov_hac, se_f, se_z), (cov_white, se_f_w, se_z_w)):
            C = cov[block, block]
            out_f[i] = math.sqrt(max(float(g_f @ C @ g_f), 0.0))
            out_z[i] = math.sqrt(max(float(g_z @ C @ g_z), 0.0))
        # the amplitude hypot(a, b): its gradient is the unit vector (a, b) / hypot(a, b)
        g_a = np.array([a, b]) / max(math.hypot(a, b), np.finfo(float).tiny)
        se_ls[i] = math.sqrt(max(cov_hac[j + 2, j + 2], cov_white[j + 2, j + 2], 0.0))
        se_a[i] = scale * max(
            math.sqrt(max(float(g_a @ cov[j : j + 2, j : j + 2] @ g_a), 0.0)) for cov in (cov_hac, cov_white)
        )
    # the conservative of the two (module docstring): HAC is biased low on short records
    sf, sz = np.maximum(se_f, se_f_w), np.maximum(se_z, se_z_w)
    order = np.argsort(f)
    q = t_quantile(settings.confidence, dof)
    by_f = (f[order], z[order], amp[order], se_a[order], se_ls[order], decay[order])
    _check_modes_in_data(origin, settings, *by_f, q)
    cols = dict(f=f, z=z, sf=sf, sz=sz, sfw=se_f_w, szw=se_z_w, sfh=se_f, szh=se_z, a=amp, sa=se_a)
    pick = {k: v[order] for k, v in cols.items()}
    return RingdownFit(
        frequencies_hz=pick["f"], damping_ratios=pick["z"],
        frequencies_se=pick["sf"], damping_se=pick["sz"],
        frequencies_ci=np.column_stack([pick["f"] - q * pick["sf"], pick["f"] + q * pick["sf"]]),
        damping_ci=np.column_stack([pick["z"] - q * pick["sz"], pick["z"] + q * pick["sz"]]),
        damping_se_white=pick["szw"], frequencies_se_white=pick["sfw"],
        damping_se_hac=pick["szh"], frequencies_se_hac=pick["sfh"], amplitudes=pick["a"],
        amplitudes_se=pick["sa"],
        confidence=settings.confidence, n_iterations=n_iter, **kw,
    )  # fmt: skip


#: A mode whose decay rate's interval spans more than this factor is not measured by the data
#: (the factor-10 rule of :mod:`golfswing_ocp.identify` for an unidentifiable parameter).
UNRESOLVED_FACTOR = 10.0
#: A mode whose envelope falls by less than this fraction over the fitted record does not
#: decay: the solver drove its sigma to 0 (zeta 1e-49 and below, the Jacobian column of its
#: decay rate exactly zero, so its interval has zero width). The shipped records: 0.8 to 2.5.
MIN_DECAY = 1e-6


def _check_modes_in_data(
    origin: str, settings: RingdownSettings, f: np.ndarray, z: np.ndarray, amp: np.ndarray, se_a: np.ndarray,
    se_ls: np.ndarray, decay: np.ndarray, q: float,
) -> None:  # fmt: skip
    """Refuse a fit with modes the data do not contain (``n_modes`` above the record's modes).

    A mode is invented when its amplitude is within ``q`` standard errors of zero, when it does
    not decay over the record (``decay`` = sigma T below :data:`MIN_DECAY`: a steady noise peak
    fitted with zeta -> 0, whose interval is degenerate), when its decay rate's interval spans
    more than :data:`UNRESOLVED_FACTOR`, or when it lies within ``min_peak_separation_hz`` of a
    stronger mode.
    """
    why: dict[int, str] = {}
    for i in range(f.size):
        if not amp[i] > q * se_a[i]:
            why[i] = f"its amplitude {amp[i]:.3g} is within {q:.3g} standard errors ({se_a[i]:.2g}) of zero"
        elif decay[i] < MIN_DECAY:
            why[i] = (f"it does not decay over the record (zeta {z[i]:.2g}, envelope falls by "
                      f"{decay[i]:.2g} of itself): a steady noise peak, its interval degenerate")  # fmt: skip
        elif math.exp(2 * q * se_ls[i]) > UNRESOLVED_FACTOR:
            why[i] = (f"its damping ratio {z[i]:.3g} is unresolved (its {settings.confidence:.0%} interval "
                      f"spans a factor {math.exp(min(2 * q * se_ls[i], 700.0)):.2g})")  # fmt: skip
    for i in range(f.size):
        for j in range(i + 1, f.size):
            if abs(f[j] - f[i]) < settings.min_peak_separation_hz and not {i, j} & why.keys():
                weak = i if amp[i] < amp[j] else j
                why[weak] = (f"it duplicates the mode at {f[i + j - weak]:.4g} Hz (closer than "
                             f"min_peak_separation_hz = {settings.min_peak_separation_hz:g})")  # fmt: skip
    if not why:
        return
    real = [i for i in range(f.size) if i not in why]
    kept = ", ".join(f"{f[i]:.4g}" for i in real)
    lines = "; ".join(f"mode {i + 1} at {f[i]:.4g} Hz: {why[i]}" for i in sorted(why))
    renumbered = "".join(
        f"; the real mode at {f[i]:.4g} Hz would be filed as mode {i + 1}"
        for k, i in enumerate(real)
        if i != k
    )
    band = f"band_hz {list(settings.band_hz)} Hz"
    if not real:
        msg = f"{origin}: {lines}. The record holds no mode the fit resolves in {band}"
        raise settings.modes_error(msg)
    raise settings.modes_error(
        f"{origin}: n_modes = {settings.n_modes}, but the record holds {len(real)} mode(s) in {band} "
        f"({kept} Hz): {lines}{renumbered}",
        len(real),
    )
