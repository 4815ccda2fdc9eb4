"""The torques of a batch's lanes (:class:`LaneInputs`): trapezoids scaled from one shape,
callables evaluated at the stage times, and the tables the compiled lane kernel reads."""


from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from ..params import TorqueProfile
from .graph import STAGE_FRACTIONS, TRAPEZOID_SIZE, TorqueFn, stage_times, trapezoid_shape

__all__ = [
    "LaneInputs",
]


class LaneInputs:
    """The torques of a batch's lanes.

    Lanes whose shoulder torque is a :class:`~golfswing_ocp.params.TorqueProfile` (and no wrist
    torque) are evaluated together: one unit trapezoid per distinct shape on the shared times,
    scaled by each lane's peak (the trapezoid is linear in its peak). Any other torque callable
    is evaluated on its own, once per distinct pair.
    """

    def __init__(self, torques: Sequence[TorqueFn], wrist_torques: Sequence[TorqueFn | None]):
        self.pairs = list(zip(torques, wrist_torques, strict=True))
        self.peak = np.ones(len(self.pairs))
        groups: dict[Any, list[int]] = {}
        unit: dict[Any, TorqueProfile] = {}  # the shape; the lane's peak scales it
        for lane, (tau1, tau2) in enumerate(self.pairs):
            if isinstance(tau1, TorqueProfile) and tau2 is None:
                key: Any = (tau1.rise_end, tau1.hold_end, tau1.fall_end)  # a trapezoid's shape
                if key not in unit:
                    unit[key] = tau1.scaled(1.0)  # once per shape, not per lane
                self.peak[lane] = tau1.peak
            else:
                key = (tau1, tau2)
            groups.setdefault(key, []).append(lane)
        self.groups = [(unit.get(key, key), np.array(rows)) for key, rows in groups.items()]
        self.group = np.zeros(len(self.pairs), dtype=int)
        for g, (_, rows) in enumerate(self.groups):
            self.group[rows] = g

    @staticmethod
    def _eval(key: Any, ts: np.ndarray, out: np.ndarray, peak: np.ndarray | None) -> None:
        """Write (tau1, tau2) of one group at the times ``ts`` into ``out[..., 0:2]`` (the shoulder
        torque of a trapezoid times each lane's ``peak``; None: the unit trapezoid)."""
        if isinstance(key, TorqueProfile):
            out[..., 0], out[..., 1] = key(ts) if peak is None else peak[:, None] * key(ts), 0.0
            return
        tau1, tau2 = key
        out[..., 0] = tau1(ts)
        out[..., 1] = 0.0 if tau2 is None else tau2(ts)

    def chunk(self, t0: float, dt: float, n: int, idx: np.ndarray, out: np.ndarray) -> None:
        """stage_inputs of lanes ``idx`` for ``n`` steps from ``t0``, written lane after lane into
        ``out``, the (2, 3 n lanes) input buffer in CasADi's column-major order."""
        ts = stage_times(t0, dt, n)  # simulate's stage times, exactly
        U = out.reshape(idx.size, 3 * n, 2)
        if len(self.groups) == 1:
            self._eval(self.groups[0][0], ts[None, :], U, self.peak[idx])
            return
        group = self.group[idx]
        for g in np.unique(group):
            rows = np.flatnonzero(group == g)
            block = np.zeros((rows.size, 3 * n, 2))
            self._eval(self.groups[g][0], ts[None, :], block, self.peak[idx[rows]])
            U[rows] = block

    def table(self, t0: float, dt: float, n: int, idx: np.ndarray) -> tuple[np.ndarray, ...]:
        """The inputs of ``n`` steps from ``t0`` of lanes ``idx`` for the lane kernel: the table
        ``(groups, n, 6)`` of each torque group's U per step (2 x 3, column-major), each lane's
        row in it and its shoulder-torque scale (its peak for a trapezoid, else 1)."""
        if len(self.groups) == 1:
            present, lane_group = np.zeros(1, dtype=int), np.zeros(idx.size, dtype=int)
        else:
            present, lane_group = np.unique(self.group[idx], return_inverse=True)
        keys = [self.groups[g][0] for g in present]
        if all(isinstance(key, TorqueProfile) for key in keys):  # unit trapezoids: tables by value
            tables = [_trapezoid_table(key, t0, dt, n) for key in keys]
            table = tables[0][None] if len(tables) == 1 else np.stack(tables)
            return table, lane_group, self.peak[idx]
        ts = stage_times(t0, dt, n)
        table = np.empty((present.size, 3 * n, 2))
        for row, key in enumerate(keys):
            self._eval(key, ts[None, :], table[row : row + 1], None)
        return table.reshape(present.size, n, 6), lane_group, self.peak[idx]

    def partial(self, lanes: np.ndarray, k: np.ndarray, h: np.ndarray, dt: float) -> np.ndarray:
        """Inputs of partial steps of lengths ``h`` from steps ``k`` of ``lanes``: (lanes, 3, 2).

        The stage times are stage_inputs' for one step of length h from k dt, operation for
        operation."""
        # stage_times(k dt, dt, 1, h) without its generality: the same sums, bit for bit
        ts = (k * dt)[:, None] + h[:, None] * STAGE_FRACTIONS  # the outer product, elementwise
        U = np.zeros((lanes.size, 3, 2))
        if len(self.groups) == 1:  # one torque for every lane (every single swing): no grouping
            self._eval(self.groups[0][0], ts, U, self.peak[lanes])
            return U
        group = self.group[lanes]
        for g in np.unique(group):
            rows = np.flatnonzero(group == g)
            block = np.zeros((rows.size, 3, 2))
            self._eval(self.groups[g][0], ts[rows], block, self.peak[lanes[rows]])
            U[rows] = block
        return U

    def trapezoids(self, lanes: np.ndarray) -> np.ndarray | None:
        """The trapezoid of each of ``lanes``, a row of :func:`~golfswing_ocp.swing.graph.trapezoid_shape`
        each, what :func:`~golfswing_ocp.swing.graph.trapezoid_torque` evaluates in the graph; None
        unless every one of them is a trapezoid with no wrist torque."""
        shapes = np.empty((lanes.size, TRAPEZOID_SIZE))
        group = self.group[lanes]
        for g in np.unique(group):
            key = self.groups[g][0]
            if not isinstance(key, TorqueProfile):
                return None
            rows = np.flatnonzero(group == g)
            shapes[rows] = trapezoid_shape(key, 1.0)
            shapes[rows, 0] = self.peak[lanes[rows]]
        return shapes

    def at(self, lane: int, t: np.ndarray) -> np.ndarray:
        """(tau1, tau2) of one lane at the times ``t``: a (len(t), 2) array."""
        out = np.zeros((1, np.size(t), 2))
        self._eval(self.groups[self.group[lane]][0], np.atleast_1d(t)[None, :], out, self.peak[[lane]])
        return out[0]


@lru_cache(maxsize=16)
def _trapezoid_table(unit: TorqueProfile, t0: float, dt: float, n: int) -> np.ndarray:
    """:meth:`LaneInputs.table`'s rows of one unit trapezoid, (n, 6), read-only: a swing's table
    (4,096 steps, three stages) costs a quarter of its compiled kernel to evaluate, and a single
    swing or a sweep's block asks for the same one call after call."""
    out = np.zeros((3 * n, 2))  # no wrist torque
    out[:, 0] = unit(stage_times(t0, dt, n))
    out.flags.writeable = False
    return out.reshape(n, 6)
