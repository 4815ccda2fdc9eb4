"""The head at impact: the shaft's deflection and slope at the head, and the ball's speed.

Beyond the paper (issue 12), which ends the swing at the ball. The impact itself is a collision
of the head with a ball at rest, along the head's velocity, of the momentum + restitution kind:

    v_ball = (1 + e) m_eff / (m_eff + m_ball) v_head.

Effective mass of the head: the head alone, ``m_eff = mR``. A ball's contact lasts about
0.45 ms, far shorter than the shaft's bending periods (the robot club's 5.7 and 47 Hz modes:
176 and 21 ms), so during the contact the shaft transmits next to nothing of the club's and the
arm's momentum: the head collides as a free body. (Oblique impact and spin, which the head's
loft and the shaft's tip slope would bring, are left out: the speed is the centred, square
impact's.) The restitution ``e`` and the ball's mass are the club file's ``[impact]`` keys.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np

from .model import club_modes
from .params import Club

__all__ = ["ball_speed", "head_effective_mass", "tip_slope"]


def head_effective_mass(club: Club) -> float:
    """The mass the ball meets (kg): the head's, see the module docstring."""
    return club.mR


def ball_speed(head_speed: float, club: Club) -> float:
    """Ball speed (m/s) after a square, centred impact of the head at ``head_speed``."""
    m = head_effective_mass(club)
    return (1.0 + club.restitution) * m / (m + club.ball_mass) * head_speed


def tip_slope(club: Club, x: np.ndarray) -> float:
    """The shaft's slope at the head, ``y'(L) = sum_i phi_i'(L) q_i`` (rad), at the state ``x``:
    the head's rotation from the shaft's bend (on loft or face, depending on the swing plane)."""
    slopes = _tip_slopes(club)
    return float(slopes @ np.asarray(x)[2 : 2 + slopes.size])


@lru_cache(maxsize=256)
def _tip_slopes(club: Club) -> np.ndarray:
    """``phi_i'(L)`` of the club's modes (read-only), kept per club: finding them through the
    mode cache is a sizeable part of a compiled swing (`golfswing bench`: its per-call costs)."""
    # The normalised shapes do not depend on EI (a uniform scale of the stiffness, the profile's
    # included, only scales the frequencies), so one mode solve serves every EI of a sweep: the
    # clubs that differ only in EI share an entry (found without building a club).
    key = tuple(v for k, v in vars(club).items() if k != "EI")
    if key not in _UNIT_STIFFNESS_SLOPES:
        slopes = club_modes(replace(club, EI=1.0)).tip_slope
        slopes.flags.writeable = False
        if len(_UNIT_STIFFNESS_SLOPES) >= 64:
            _UNIT_STIFFNESS_SLOPES.clear()
        _UNIT_STIFFNESS_SLOPES[key] = slopes
    return _UNIT_STIFFNESS_SLOPES[key]


_UNIT_STIFFNESS_SLOPES: dict[tuple, np.ndarray] = {}
