"""Ring-down identification: natural frequencies and damping ratios of a clamped club.

A ring-down log (SPEC section 6, ``kind: ringdown``) records the free vibration of a clamped
club or beam: tip acceleration or strain. The fit is a sum of damped sinusoids, one per mode,
plus an offset and a drift; the fitted damping ratios become the model's modal damping ``d_i``
through the modes of the model's own clamped club. One job per module:

- :mod:`.settings`: the fit's settings (``problems/identify_ringdown.toml``);
- :mod:`.signal`: the log's signal on a uniform grid (resampling) and the free-decay window;
- :mod:`.fit`: the least-squares fit of the damped sinusoids;
- :mod:`.result`: the fitted modes, their uncertainty and the checks that they are in the data;
- :mod:`.log_fit`: the fit of a log, with as many modes as its club has (or ``--modes``);
- :mod:`.clamped`: the clamped club on the model graph (its modes and its free vibration);
- :mod:`.modal`: from fitted ``zeta_i`` to the model's ``d_i``.
"""

from __future__ import annotations

from .clamped import ClampedModes, clamped_club_response, clamped_modes, synthetic_ringdown_log
from .fit import amplitude_spectrum, fit_damped_sinusoids
from .log_fit import identify_ringdown, settings_for_club
from .modal import log_club, modal_damping, resolve_club
from .result import RingdownFit
from .settings import RingdownSettings, load_ringdown_settings
from .signal import NonUniformSamplingWarning, UniformSignal, uniform_signal

__all__ = [
    "ClampedModes",
    "NonUniformSamplingWarning",
    "RingdownFit",
    "RingdownSettings",
    "UniformSignal",
    "amplitude_spectrum",
    "clamped_club_response",
    "clamped_modes",
    "fit_damped_sinusoids",
    "identify_ringdown",
    "load_ringdown_settings",
    "log_club",
    "modal_damping",
    "resolve_club",
    "settings_for_club",
    "synthetic_ringdown_log",
    "uniform_signal",
]
