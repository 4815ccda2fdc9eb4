"""The ring-down fit of a log: how many modes, the free-decay window, and the fit itself.

A club's model has ``club.modes`` assumed modes, so a record of a known club is fitted with as
many damped sinusoids; ``modes`` (``golfswing ringdown --modes K``) fits fewer, for a record
that shows fewer (a weak or filtered upper mode). A record of no known club (a test beam) is
fitted with the settings' ``n_modes``.
"""

from __future__ import annotations

import dataclasses

from ..errors import InputError
from ..logs import Log, LogValueError
from ..params import Club
from .fit import fit_damped_sinusoids
from .result import RingdownFit
from .settings import RingdownSettings, load_ringdown_settings
from .signal import (
    BYTES_PER_SAMPLE,
    SECONDS_PER_SAMPLE,
    check_resampling,
    free_decay_window,
    uniform_signal,
)

__all__ = ["identify_ringdown", "settings_for_club"]


def settings_for_club(
    settings: RingdownSettings, club: Club | None, modes: int | None = None
) -> RingdownSettings:
    """The settings with ``n_modes`` set for ``club``: its number of modes, or ``modes`` if given.

    Parameters
    ----------
    settings : the fit's settings; their ``n_modes`` is kept when there is no club and no ``modes``.
    club : the club the record is of, or None (a test beam: no model to say how many modes).
    modes : the modes to fit (``--modes``), at least 1 and at most the club's.

    Returns
    -------
    RingdownSettings
        A copy with ``n_modes`` replaced.

    Raises
    ------
    InputError
        ``modes`` below 1, or above the club's modes (the model has no mode to compare with).
    """
    if modes is not None and (isinstance(modes, bool) or not isinstance(modes, int) or modes < 1):
        raise InputError(f"--modes must be a whole number >= 1, got {modes!r}")
    if club is None:
        return (
            settings
            if modes is None
            else dataclasses.replace(settings, n_modes=modes, n_modes_from="--modes")
        )
    where = f" ({club.source})" if club.source else ""
    if modes is not None and modes > club.modes:
        raise InputError(
            f"--modes {modes}: club {club.name!r}{where} has {club.modes} modes ([shaft] modes), so at most "
            f"{club.modes} can be fitted and compared with its model; fit {club.modes} or fewer, or name "
            "another club with --club"
        )
    if modes is not None:
        return dataclasses.replace(
            settings, n_modes=modes, n_modes_from=f"--modes, club {club.name!r} has {club.modes}"
        )
    source = f"the modes of club {club.name!r}{where}, [shaft] modes"
    return dataclasses.replace(settings, n_modes=club.modes, n_modes_from=source)


def identify_ringdown(log: Log, settings: RingdownSettings | None = None) -> RingdownFit:
    """Fit the modes of a ring-down log (resampling a non-uniform one, with a warning).

    Parameters
    ----------
    log : Log
        A ``kind: ringdown`` log (:func:`~golfswing_ocp.logs.read_log`).
    settings : RingdownSettings, optional
        The fit's settings (default: the shipped ones); their ``n_modes`` modes are fitted
        (:func:`settings_for_club` sets them to a club's).

    Returns
    -------
    RingdownFit
        The modes' natural frequencies and damping ratios, lowest first, with their standard
        errors and confidence intervals.

    Raises
    ------
    LogValueError
        The log is not a ring-down log, or a non-uniform one has gaps too long to resample.
    ProblemFileError
        The fit would use more than the settings' ``max_samples``, or its modes do not describe
        the signal (``max_residual_fraction``); named by the settings file and key.
    InputError
        Too few samples in the free decay, or a constant signal.

    Examples
    --------
    >>> import numpy as np
    >>> from golfswing_ocp import club_modes, find_log, identify_ringdown, load_club
    >>> from golfswing_ocp.logs import read_log
    >>> fit = identify_ringdown(read_log(find_log("ringdown_R_synthetic")))
    >>> [round(float(f), 1) for f in fit.frequencies_hz]   # Hz: a synthetic free decay of R's club
    [5.7, 47.3]
    >>> model_hz = club_modes(load_club("club_robot")).omega / (2 * np.pi)
    >>> bool(np.allclose(fit.frequencies_hz, model_hz, rtol=1e-3))   # the club model's own modes
    True
    """
    if log.kind != "ringdown":
        raise log.error(
            LogValueError, "kind", f"a ring-down fit needs 'kind: ringdown', this log is {log.kind!r}"
        )
    settings = load_ringdown_settings() if settings is None else settings
    if log.sample_rate_hz is None:
        check_resampling(log, settings)
    sig = uniform_signal(log, settings.resample_rate_hz)
    mask = free_decay_window(sig, settings)
    n_fit = int(mask.sum())
    if n_fit > settings.max_samples:
        raise settings.error(
            "max_samples",
            f"{log.path}: the fit would use {n_fit} samples (bound {settings.max_samples}), about "
            f"{n_fit * SECONDS_PER_SAMPLE:.0f} s and {n_fit * BYTES_PER_SAMPLE / 1e6:.0f} MB; raise "
            "max_samples, or fit a shorter window (duration_s)",
        )
    return fit_damped_sinusoids(
        sig.t, sig.y, settings, column=sig.column, resampled=sig.resampled, mask=mask,
        origin=str(log.path) if log.path is not None else "the log",
    )  # fmt: skip
