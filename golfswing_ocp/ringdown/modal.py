"""From fitted modal parameters to the model's modal damping, through the model's modal solve.

The clamped club linearised about the straight shaft is ``M q'' + D q' + K q = 0``
(:func:`~golfswing_ocp.ringdown.clamped.clamped_modes`, from the model graph of the club's own
layout). Its modes solve ``K v = omega^2 M v``; each ``v`` is scaled so that its
largest entry is +1 (for uncoupled assumed modes ``v`` is a unit vector, mode ``i`` is
coordinate ``q_i``), with modal mass ``m = v^T M v``. The model's damping ``D = diag(d)`` gives
mode ``k`` the modal damping ``c_k = sum_j C_kj d_j`` with ``C_kj = v_k^T (dD/dd_j) v_k``, and
(lightly damped, first order in the off-diagonal modal damping) ``2 zeta_k omega_k m_k = c_k``.
For uncoupled modes ``C`` is the identity and ``d_k = 2 zeta_k omega_k m_k``.

The fit numbers the record's modes from the lowest, and mode ``k`` of the fit is compared with
mode ``k`` of the model; a mode whose frequency is beyond ``max_frequency_ratio`` of the model's
gets no ``d_k`` (a warning says why), and the modes not fitted (``--modes K`` below the club's)
keep the club file's ``d``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..logs import Log
from ..params import Club, ProblemFileError, Subject, find_problem, load_club, load_subject, read_toml
from .clamped import ClampedModes, clamped_modes
from .result import RingdownFit

__all__ = ["log_club", "modal_damping", "resolve_club"]


def resolve_club(name_or_path: str | Path) -> Club:
    """The club of a club problem file, or of a subject problem file (``'R'``, ``'club_robot'``)."""
    path = find_problem(name_or_path)
    _, data = read_toml(path)
    return load_club(path) if "shaft" in data else load_subject(path).club


def log_club(log: Log) -> Club | None:
    """The club a ring-down log's ``subject`` names (a club or subject problem file), if any."""
    try:
        return resolve_club(log.subject)
    except ProblemFileError:
        return None  # free text (a test beam): nothing to compare with


def _mismatch_warning(
    fit: RingdownFit, club: Club, cm: ClampedModes, i: int, ratio: float, limit: float
) -> dict:
    """The warning for fitted mode ``i`` whose frequency is not the model's mode ``i``."""
    f_model = cm.omega / (2 * math.pi)
    # the real cause: another of the model's modes (the fit numbers the record's modes from its
    # lowest, and a record may lack one of the model's), or another club
    other = [j for j in range(cm.n) if j != i and 1 / limit <= fit.frequencies_hz[i] / f_model[j] <= limit]
    cause = (
        f"it matches the model's mode {other[0] + 1} ({f_model[other[0]]:.4g} Hz): the fit numbers the "
        f"record's modes from its lowest, and this record holds that mode as its mode {i + 1}"
        if other
        else "check --club or the log's subject"
    )
    return {
        "kind": "frequency_mismatch", "mode": i + 1, "ratio": float(ratio),
        "message": f"mode {i + 1}: measured {fit.frequencies_hz[i]:.4g} Hz is {ratio:.3g}x "
        f"the model's {f_model[i]:.4g} Hz of club {club.name!r} (limit {limit:g}x): "
        f"the log is not of this club's mode {i + 1}, so no d{i + 1} is derived from its modal "
        f"mass; {cause}",
    }  # fmt: skip


def modal_damping(
    fit: RingdownFit, club: Club | Subject, *, max_frequency_ratio: float | None = None
) -> dict:
    """The model's modal damping ``d_i`` from the fitted ``zeta_i`` (module docstring).

    The measured omega_i is used (not the model's), so ``d_i`` reproduces the measured decay
    rate ``sigma_i = c_i / (2 m_i)`` exactly. Intervals by the delta method at ``fit.confidence``.
    With ``max_frequency_ratio`` (settings ``max_frequency_ratio``), a mode whose measured
    frequency is beyond that factor of the model's is not that mode of this club: its ``d_i``
    and interval are None, and ``warnings`` says why (the model's modal mass would turn its
    damping ratio into a confident wrong number).

    Parameters
    ----------
    fit : the ring-down fit.
    club : the club (or subject) the record is of.
    max_frequency_ratio : the bound on measured / model frequency, or None for no check.

    Returns
    -------
    dict
        JSON-ready: the model's modal masses and frequencies, ``d_i`` with standard errors and
        intervals (None where not derived), and the warnings.
    """
    cm = clamped_modes(club)
    club = club.club if isinstance(club, Subject) else club
    n = min(fit.frequencies_hz.size, cm.n)
    f_model = cm.omega[:n] / (2 * math.pi)
    ratio = fit.frequencies_hz[:n] / f_model
    limit = max_frequency_ratio
    ok = [i for i in range(n) if limit is None or 1 / limit <= ratio[i] <= limit]
    warn = [_mismatch_warning(fit, club, cm, i, ratio[i], limit) for i in range(n) if i not in ok]
    z, se_z = fit.damping_ratios[:n], fit.damping_se[:n]
    w = 2 * math.pi * fit.frequencies_hz[:n]
    c = 2 * z * w * cm.modal_mass[:n]  # the measured modal damping of each fitted mode
    se_c = c * np.hypot(se_z / z, fit.frequencies_se[:n] / fit.frequencies_hz[:n])
    # the modes not derived here keep the club file's d: they enter the fitted modes' c_k only
    # through the coupling, zero for uncoupled assumed modes
    held = [j for j in range(cm.n) if j not in ok]
    d_held = np.asarray(club.d, dtype=float)[held]
    Cinv = np.linalg.inv(cm.coupling[np.ix_(ok, ok)])  # n x n at most (6 modes): inverted outright
    d_ok = Cinv @ (c[ok] - cm.coupling[np.ix_(ok, held)] @ d_held)
    se_ok = np.sqrt(np.einsum("ij,j,ij->i", Cinv, se_c[ok] ** 2, Cinv))
    q = (fit.damping_ci[:n, 1] - z) / np.where(se_z > 0, se_z, 1.0)
    d_out: list[float | None] = [None] * n
    se_out: list[float | None] = [None] * n
    ci: list[list[float] | None] = [None] * n
    for k, i in enumerate(ok):
        d_out[i], se_out[i] = float(d_ok[k]), float(se_ok[k])
        ci[i] = [float(d_ok[k] - q[i] * se_ok[k]), float(d_ok[k] + q[i] * se_ok[k])]
    return {
        "club": club.name,
        "modal_mass_kg": cm.modal_mass[:n].tolist(),
        "d_n_s_m": d_out,
        "d_se_n_s_m": se_out,
        "d_ci_n_s_m": ci,
        "model_frequencies_hz": f_model.tolist(),
        "frequency_ratio_measured_to_model": ratio.tolist(),
        "model_d_n_s_m": list(club.d[:n]),
        "warnings": warn,
    }
