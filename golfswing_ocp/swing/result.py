"""What a simulated swing gives: :class:`SwingResult`, and the errors and warnings of a swing
that fails or leaves the model's range (no impact, a non-finite state, the ball behind the head,
the linear shaft bent beyond its range)."""


from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..model import (
    Layout,
    Model,
    second_order_tip_limit,
    within_tip_limit,
)
from ..params import ProblemFileError, Subject, line_of
from ..stepsize import (
    AccuracyWarning,
)

__all__ = [
    "ModelRangeWarning",
    "NoImpactError",
    "NonFiniteStateError",
    "ResultFieldWarning",
    "SwingResult",
    "ball_behind_error",
    "linear_range_warnings",
    "no_impact_error",
    "non_finite_error",
    "unwrap_near",
]


class NoImpactError(InputError):
    """The head never reached the ball within t_max: the subject or its torque cannot hit."""


def no_impact_error(name: str, ball: float, t_max: float, reached: float) -> NoImpactError:
    """The error of a swing whose head got only to the unwrapped polar angle ``reached``."""
    return NoImpactError(
        f"{name}: the club head never reached the ball angle "
        f"{math.degrees(ball):.1f} deg within t_max = {t_max} s "
        f"(it got to {math.degrees(reached):.1f} deg)"
    )


class NonFiniteStateError(InputError, FloatingPointError):
    """The simulated state overflowed (inf or NaN): inputs far beyond what the model describes.

    Also a ``FloatingPointError``, so code that caught the old arithmetic error still does.
    """


def non_finite_error(
    name: str, t: float, *, dt: float | None = None, peak_torque: float | None = None
) -> NonFiniteStateError:
    """The error of a swing whose state stopped being finite in the chunk starting at ``t``.

    ``dt`` and ``peak_torque`` (the largest ``|input torque|`` of that chunk, N m), when known, are
    named in the message: they are the usual causes.
    """
    run = f"RK4 at dt = {dt:g} s, " if dt is not None else ""
    torque = f"torques up to {peak_torque:.3g} N m, " if peak_torque is not None else ""
    return NonFiniteStateError(
        f"{name}: the simulated swing ({run}{torque}from t = {t:.4f} s) reached a non-finite state "
        "(inf or NaN): the inputs are beyond what the model can describe; check the torque "
        "(peak_n_m) and the subject's masses, lengths and stiffnesses for a typo"
    )


def ball_behind_error(subject: Subject, polar0: float) -> InputError:
    """The error of a ball angle at or behind the club head's start (polar angle ``polar0``):
    the first step would "hit" it at rest. Names the subject file's key where there is one."""
    sw = subject.swing
    message = (
        f"{subject.name}: the ball angle {math.degrees(sw.ball_angle):.1f} deg is not ahead of the club "
        f"head's start, at a polar angle of {math.degrees(polar0):.1f} deg about the shoulder "
        f"(theta0 = {math.degrees(sw.theta0):.1f} deg, beta0 = {math.degrees(sw.beta0):.1f} deg): "
        "the swing would 'hit' it at rest in its first step; put the ball ahead of the start"
    )
    source = subject.source
    if source is None or not Path(source).is_file():
        return InputError(f"{message} ([swing] ball_angle_deg)")
    line = line_of(Path(source).read_text(encoding="utf-8-sig"), "swing", "ball_angle_deg")
    return ProblemFileError(source, "swing.ball_angle_deg", message, line)

@dataclass(frozen=True)
class SwingResult:
    """A simulated swing up to impact (SPEC section 4).

    ``t`` and ``x`` end at the impact instant (located inside its step). ``u`` holds
    (tau1, tau2_active) at those times. Angles in radians, SI throughout.
    """

    subject: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    p: np.ndarray
    impact_time: float
    head_speed: float
    release_time: float | None
    peak_tip_deflection: float
    omega: np.ndarray  # the clamped shaft's frequencies (rad/s) of ``p``, :func:`clamped_omega`
    peak_stopper_torque: float
    meta: dict = field(default_factory=dict)
    #: the step rule's warnings (:func:`check_step`): where they are, the numbers are inaccurate
    warnings: tuple[str, ...] = ()
    tip_deflection_impact: float = math.nan  # y(L) along n_psi at impact (m)
    tip_slope_impact: float = math.nan  # y'(L) at impact (rad), see golfswing_ocp.impact
    ball_speed: float = math.nan  # after a square impact (m/s), see golfswing_ocp.impact

    @property
    def layout(self) -> Layout:
        """The layout of the model the swing ran on, told by its parameter vector."""
        return Layout.of(self.p)

    @property
    def theta(self) -> np.ndarray:
        return self.x[:, self.layout.theta]

    @property
    def beta(self) -> np.ndarray:
        return self.x[:, self.layout.beta]

    @property
    def impact_state(self) -> np.ndarray:
        return self.x[-1]

    def summary(self) -> dict:
        """The impact summary as plain JSON-ready numbers, and the result's warnings (texts)."""
        return {
            "subject": self.subject,
            "impact_time_s": self.impact_time,
            "head_speed_m_s": self.head_speed,
            "theta_impact_deg": math.degrees(self.x[-1, 0]),
            "beta_impact_deg": math.degrees(self.x[-1, 1]),
            "release_time_s": self.release_time,
            "peak_tip_deflection_m": self.peak_tip_deflection,
            "peak_stopper_torque_n_m": self.peak_stopper_torque,
            "omega_rad_s": [float(w) for w in self.omega],
            "tip_deflection_impact_m": self.tip_deflection_impact,
            "tip_slope_impact_deg": math.degrees(self.tip_slope_impact),
            "ball_speed_m_s": self.ball_speed,
            "aero": self.layout.aero,  # air drag on the club ([shaft.aero])
            "warnings": list(self.warnings),
        }


def unwrap_near(angle: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``angle`` shifted by whole turns to lie within half a turn of ``reference``."""
    return angle + 2 * math.pi * np.round((reference - angle) / (2 * math.pi))

class ResultFieldWarning(AccuracyWarning):
    """A field of a result that the parameters simulated cannot give (see :func:`shape_warning`):
    it is NaN."""


class ModelRangeWarning(AccuracyWarning):
    """The paper's linear shaft bent beyond any range it can describe (see
    :func:`~golfswing_ocp.model.second_order_tip_limit`): its numbers are not physical."""


def linear_range_warnings(
    subject: Subject, model: Model, result: SwingResult, inside: bool | None = None
) -> list[str]:
    """The linear shaft has no guard of its own (the stiffened one refuses such swings): warn where
    its peak tip deflection passes the bound of the second-order model of the same club."""
    if inside is None and not model.stiffening:
        inside = within_tip_limit(subject, result.peak_tip_deflection)
    if model.stiffening or inside:
        return []
    limit = second_order_tip_limit(subject)  # for the message: found only where it is passed
    return [
        f"{subject.name}: the paper's linear shaft bends to a tip deflection of "
        f"{result.peak_tip_deflection:.3g} m ({100 * result.peak_tip_deflection / subject.club.a3:.0f} % "
        f"of the shaft's length), beyond {limit:.3g} m, where even the second-order shaft with "
        "centrifugal stiffening stops being valid: the linear beam's head speed, deflection and "
        "slope here are not physical (geometric_stiffening = true refuses such a swing)"
    ]
