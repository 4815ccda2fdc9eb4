"""The step-size rule of classical fixed-step RK4, one rule for the simulator and the OCP.

One RK4 step of ``x' = lambda x`` multiplies ``x`` by the stability polynomial

    R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24,    z = lambda h.

*Stability.* A vibration mode of angular frequency ``omega`` has ``lambda ~ +-i omega``; on the
imaginary axis ``|R(iy)|^2 = 1 - y^6/72 + y^8/576``, which exceeds 1 exactly when
``y > 2 sqrt 2``. A step with ``omega h >= 2 sqrt 2`` (:data:`RK4_STABILITY`) makes the mode grow
without bound: a "result" is then numerical noise, so such a step is refused. A decaying real
mode (``lambda = -r``, e.g. the stiff, overdamped contact of the wrist stopper) stays bounded
for ``r h <= 2.785`` (:data:`RK4_REAL_STABILITY`, the root of ``R(-x) = 1``).

*Accuracy.* Below the bound, RK4 damps and delays a vibration by ``|R(i omega h)|`` and
``arg R(i omega h) - omega h`` per step: per period (``2 pi / (omega h)`` steps) it loses about
``2 pi (omega h)^5 / 144`` of the amplitude and lags ``(omega h)^4 / 120`` of a period. The
threshold :data:`ACCURACY_OMEGA_H` is where either loss reaches :data:`PERIOD_TOLERANCE`
(0.1 % per period, i.e. ``omega h ~ 0.47``); a longer step gets a warning, not a refusal.
Why 0.1 %: the shaft's own damping takes ``2 pi zeta_2 ~ 3 %`` of its second mode per period
(zeta_2 ~ 0.005 for the robot's club), so at the threshold RK4's artificial damping stays near
a thirtieth of the physical one over the ~20 periods of a swing.

*One rule for every mode.* A linearised model ``x' = A x`` has modes of every kind: vibrations
(``lambda ~ -zeta omega +- i omega``), damping-dominated real modes (a heavily damped shaft mode,
an overdamped contact) and stiff contact oscillations. :func:`stable_steps` gives, per
eigenvalue, the longest step for which RK4 keeps that mode bounded (``|R(lambda h)| <= 1``, found
on the ray of ``lambda``, where the bounds above are the two special cases), and
:func:`accurate_steps` the longest within :data:`PERIOD_TOLERANCE` for the oscillatory ones;
:func:`step_limits` takes the worst of each over all eigenvalues. Callers give the eigenvalues of
what they integrate (the simulator its model's CasADi Jacobian, the OCP may give its clamped
shaft's), and can give a stiffened one (a spinning shaft's first mode rises with speed) without a
change here.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .errors import InputError

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "ACCURACY_OMEGA_H",
    "MAX_STEPS",
    "OSCILLATORY",
    "PERIOD_TOLERANCE",
    "STEP_BYTES",
    "STEP_SECONDS",
    "RK4_REAL_STABILITY",
    "RK4_STABILITY",
    "AccuracyWarning",
    "ModeLimit",
    "StepSizeError",
    "accuracy_omega_h",
    "accurate_steps",
    "amplification",
    "physical_memory",
    "describe_mode",
    "inaccurate",
    "period_errors",
    "stable_steps",
    "step_limits",
    "unstable",
    "unstable_decay",
    "unstable_mode",
]

#: RK4's stability bound on the imaginary axis: ``|R(iy)| = 1`` at y = 2 sqrt 2 (exact, see above).
RK4_STABILITY = 2 * math.sqrt(2)

#: Relative amplitude loss and phase lag per period of a vibration above which a step is
#: inaccurate (the module docstring says why 0.1 %).
PERIOD_TOLERANCE = 1e-3

#: Steps one simulation may take: the paper's swing takes 6,000 (0.6 s at 0.1 ms). A million
#: hold ~300 MB of states and take seconds (H1 at dt = 6e-7 s, 0.64 million steps to impact:
#: +190 MB and +1.5 s on a 2-core laptop-class machine); beyond it a step is a typo, not a choice.
MAX_STEPS = 1_000_000

#: What one step of a traced simulation holds (bytes) and takes (s), measured as above
#: (+190 MB and +1.5 s for 0.64 million steps): the cost a step-count refusal names.
STEP_BYTES, STEP_SECONDS = 300, 2.3e-6


class StepSizeError(InputError):
    """A step that fixed-step RK4 cannot take: unstable, longer than the horizon, or too many."""


class AccuracyWarning(UserWarning):
    """A step that RK4 can take, but whose answer is inaccurate (see :data:`PERIOD_TOLERANCE`)."""


def amplification(z: complex) -> complex:
    """RK4's stability polynomial ``R(z)``: one step's factor on ``x' = lambda x``, ``z = lambda h``."""
    return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


def _real_root() -> float:
    """The ``x > 0`` with ``R(-x) = 1`` (R(-x) - 1 = x (-1 + x/2 - x^2/6 + x^3/24)), by bisection."""
    lo, hi = 2.0, 3.0  # R(-2) = 1/3 < 1 < R(-3) = 1.375
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if amplification(-mid).real < 1 else (lo, mid)
    return 0.5 * (lo + hi)


#: The end of RK4's stability interval on the negative real axis, ``R(-2.785...) = 1``.
RK4_REAL_STABILITY = _real_root()


def period_errors(omega_h: float) -> tuple[float, float]:
    """RK4's relative amplitude loss and phase lag per period of an undamped vibration.

    Exact, from ``R(i omega h)`` raised to the ``2 pi / (omega h)`` steps of one period; defined
    for ``0 < omega h < RK4_STABILITY``.
    """
    r = amplification(1j * omega_h)
    steps = 2 * math.pi / omega_h
    phase = math.atan2(r.imag, r.real) % (2 * math.pi)  # arg R stays in (0, 2 pi) below the bound
    return 1 - abs(r) ** steps, abs(phase / omega_h - 1)


def accuracy_omega_h(tolerance: float = PERIOD_TOLERANCE) -> float:
    """The largest ``omega h`` whose per-period amplitude loss and phase lag stay within ``tolerance``."""
    lo, hi = 1e-6, 2.0  # both errors grow monotonically on (0, 2]; at 2 the loss is 60 %
    if max(period_errors(hi)) <= tolerance:
        return hi
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if max(period_errors(mid)) <= tolerance else (lo, mid)
    return lo


#: ``omega h`` at which RK4 loses :data:`PERIOD_TOLERANCE` per period (about 0.47).
ACCURACY_OMEGA_H = accuracy_omega_h()


def unstable(omega_h: float) -> str | None:
    """Why ``omega h`` is beyond RK4's stability, or None when RK4 is stable there."""
    if omega_h >= RK4_STABILITY:
        return (
            f"omega h = {omega_h:.3g} is beyond RK4's stability limit 2 sqrt 2 = {RK4_STABILITY:.3f} "
            "(the vibration would grow without bound)"
        )
    return None


def inaccurate(omega_h: float, tolerance: float = PERIOD_TOLERANCE) -> str | None:
    """Why a stable ``omega h`` is inaccurate (errors per period above ``tolerance``), or None."""
    limit = ACCURACY_OMEGA_H if tolerance == PERIOD_TOLERANCE else accuracy_omega_h(tolerance)
    if omega_h <= limit:
        return None
    amp, phase = period_errors(omega_h)
    return (
        f"omega h = {omega_h:.3g}: RK4 loses {100 * amp:.2g} % of the amplitude and lags "
        f"{100 * phase:.2g} % of a period per period (accurate up to omega h = {limit:.3g}, "
        f"{100 * tolerance:g} % per period)"
    )


def unstable_decay(rate_h: float) -> str | None:
    """Why a decaying real mode (``lambda = -r``, ``r h = rate_h``) is beyond RK4's stability, or None."""
    if abs(amplification(-rate_h)) > 1:
        return f"r h = {rate_h:.3g} is beyond RK4's real-axis stability limit {RK4_REAL_STABILITY:.3f}"
    return None


#: An eigenvalue counts as oscillatory where its imaginary part is above this share of its size
#: (the real ones of a Jacobian carry rounding-level imaginary parts).
OSCILLATORY = 1e-9

#: RK4's stability region lies within ``|z| < 3.2`` in the left half-plane (``min |R| = 1.77``
#: on that half-circle), so every ray of a decaying mode leaves it before this radius.
_RAY_END = 3.2


def stable_steps(eigenvalues: np.ndarray) -> np.ndarray:
    """Per eigenvalue ``lambda``, the longest step ``h`` with ``|R(lambda h)| <= 1`` (s).

    Infinite for a mode that does not decay (``Re lambda >= 0`` off the imaginary axis, or 0): its
    exact solution grows or stays, so stability sets no bound. Bisection on the ray of
    ``lambda`` (the region is crossed once there): ``2 sqrt 2 / omega`` on the imaginary axis,
    ``2.785 / r`` on the negative real axis, and never more than ``2 sqrt 2 / |lambda|`` for a
    lightly damped vibration.
    """
    import numpy as np  # on use: the CLI's parsers read this module and must not load numpy

    lam = np.atleast_1d(np.asarray(eigenvalues, dtype=complex))
    size = np.abs(lam)
    decaying = (lam.real < 0) | ((lam.real == 0) & (size > 0))
    unit = np.where(size > 0, lam / np.where(size > 0, size, 1.0), -1.0)
    lo, hi = np.zeros(lam.shape), np.full(lam.shape, _RAY_END)
    for _ in range(40):  # 3.2 / 2^40 ~ 3e-12 of the bound: far below any step's meaning
        mid = 0.5 * (lo + hi)
        inside = np.abs(amplification(mid * unit)) <= 1
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    # a lightly damped vibration (|Im| > |Re|, damping ratio below 1/sqrt 2) is held to the undamped
    # bound 2 sqrt 2 / |lambda|: its damping is the least known part of it (a shaft's zeta is
    # identified to a few %, and a spinning shaft's modes move), its frequency is not
    lo = np.where(np.abs(lam.imag) > np.abs(lam.real), np.minimum(lo, RK4_STABILITY), lo)
    with np.errstate(divide="ignore"):
        return np.where(decaying, lo / np.where(decaying, size, 1.0), math.inf)


def accurate_steps(eigenvalues: np.ndarray, tolerance: float = PERIOD_TOLERANCE) -> np.ndarray:
    """Per eigenvalue, the longest step within ``tolerance`` per period (s): ``omega h`` up to
    :func:`accuracy_omega_h` with ``omega = |lambda|`` for an oscillatory one, infinite for a real one."""
    import numpy as np  # on use: the CLI's parsers read this module and must not load numpy

    lam = np.atleast_1d(np.asarray(eigenvalues, dtype=complex))
    limit = ACCURACY_OMEGA_H if tolerance == PERIOD_TOLERANCE else accuracy_omega_h(tolerance)
    size = np.abs(lam)
    oscillating = np.abs(lam.imag) > OSCILLATORY * size
    with np.errstate(divide="ignore"):
        return np.where(oscillating, limit / np.where(oscillating, size, 1.0), math.inf)


@dataclass(frozen=True)
class ModeLimit:
    """The mode that bounds a step: its eigenvalue, the longest step it allows (s; inf: none),
    and the index of the eigenvalue in the array given."""

    eigenvalue: complex
    h: float
    index: int


def step_limits(eigenvalues: np.ndarray, tolerance: float = PERIOD_TOLERANCE) -> tuple[ModeLimit, ModeLimit]:
    """The step rule over every mode: ``(stability, accuracy)``, each the mode allowing the shortest step.

    A step above ``stability.h`` makes that mode grow without bound (refuse, or warn where a
    one-sided contact bounds it); above ``accuracy.h`` it is resolved poorly (warn).
    """
    import numpy as np  # on use: the CLI's parsers read this module and must not load numpy

    lam = np.atleast_1d(np.asarray(eigenvalues, dtype=complex))
    if lam.size == 0:
        return ModeLimit(0j, math.inf, -1), ModeLimit(0j, math.inf, -1)
    out = []
    for h in (stable_steps(lam), accurate_steps(lam, tolerance)):
        i = int(np.argmin(h))
        out.append(ModeLimit(complex(lam[i]), float(h[i]), i))
    return out[0], out[1]


def describe_mode(eigenvalue: complex) -> str:
    """A mode in words: a vibration (its frequency and damping ratio) or a damping-dominated one."""
    size = abs(eigenvalue)
    if abs(eigenvalue.imag) > OSCILLATORY * size:
        return f"a vibration of {size:.4g} rad/s (damping ratio {-eigenvalue.real / size:.2g})"
    return f"a damping-dominated (real) mode decaying at {-eigenvalue.real:.4g} 1/s"


def unstable_mode(eigenvalue: complex, h: float) -> str:
    """Why the step ``h`` is beyond RK4's stability for the mode ``eigenvalue`` (see :func:`stable_steps`)."""
    z = complex(eigenvalue) * h
    if abs(z.imag) <= OSCILLATORY * abs(z):
        return unstable_decay(-z.real) or f"r h = {-z.real:.3g} is at RK4's real-axis stability limit"
    return (
        f"omega h = {abs(z):.3g} (lambda h = {z.real:.3g}{z.imag:+.3g}i) is beyond RK4's stability "
        f"region, |R(lambda h)| = {abs(amplification(z)):.4g} > 1 (on the imaginary axis the limit is "
        f"2 sqrt 2 = {RK4_STABILITY:.3f}): the mode would grow without bound"
    )


def physical_memory() -> int | None:
    """This machine's physical memory (bytes), or None where the OS does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # no sysconf (Windows) or no such name
        return None
