"""A tabulated torque history, to replay on a subject: ``golfswing simulate SUBJECT --torque FILE.csv``.

Two kinds of file are read:

* a torque table, such as the ``<problem>.csv`` that ``golfswing optimize`` writes
  (:meth:`golfswing_ocp.ocp.result.OcpResult.save`): ``#`` comment lines first (optional), then
  a header of column names with ``t`` and ``tau1`` (``tau2``, the active wrist torque, if
  present; any other columns, the OCP's states, are ignored), then one row per sample;
* a golfswing-log/1 swing log (its first line is ``# format: golfswing-log/1``), read and
  validated by :func:`golfswing_ocp.logs.read_log`; its ``tau1`` column is taken.

The torque is linear in between samples, except for a log whose ``tau1_sampling`` is
``averaged`` (each row the mean torque over the sample period ending at its time,
:data:`golfswing_ocp.logs.TAU1_SAMPLINGS`): that torque is held over each period, a history
with exactly those means, rather than interpolated through values that are no samples.

Before the first sample there is nothing to replay: a history must start at ``t <= 0``, the
start of every simulated downswing, or it is refused.
After the last sample the last value is held, as the optimiser's own re-simulation does
(:meth:`~golfswing_ocp.ocp.result.OcpResult.torque_function`): an optimum replayed on another
club may reach the ball after the optimum's impact time, where the table ends. How long the
value was held is reported (:meth:`TorqueHistory.held_note`), never silent.

Every defect is a :class:`TorqueHistoryError` (an :class:`~golfswing_ocp.errors.InputError`) that
names the file, the line and the column.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .logs import FORMAT, LogError, read_log

__all__ = ["MAX_HISTORY_BYTES", "TorqueHistory", "TorqueHistoryError", "read_torque_history"]

#: Largest torque file read (bytes): an OCP result of 10,000 nodes is ~2.5 MB; a log is bounded
#: by :data:`golfswing_ocp.logs.MAX_LOG_BYTES` instead.
MAX_HISTORY_BYTES = 50_000_000


class TorqueHistoryError(InputError):
    """A torque history file is defective; the message names the file, line and column."""

    def __init__(self, path: Path, message: str, *, line: int | None = None, column: str | None = None):
        parts = [str(path)]
        if line is not None:
            parts.append(f"line {line}")
        if column is not None:
            parts.append(f"column '{column}'")
        super().__init__(f"{', '.join(parts)}: {message}")


@dataclass(frozen=True)
class TorqueHistory:
    """Sampled torques: ``t`` strictly increasing, starting at or before 0 (s), ``tau1`` and
    ``tau2`` (N m; ``tau2`` None when the file has no wrist torque)."""

    path: Path
    t: np.ndarray
    tau1: np.ndarray
    tau2: np.ndarray | None = None
    #: each tau1 the mean over the period ending at its time (an ``averaged`` log): held, not linear
    averaged: bool = False

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    def shoulder(self, t: np.ndarray) -> np.ndarray:
        """tau1 at the times ``t``: linear in between samples (held over each period for an
        averaged log), the last value after the last."""
        if self.averaged:
            return self.tau1[np.minimum(np.searchsorted(self.t, t, side="left"), self.t.size - 1)]
        return np.interp(t, self.t, self.tau1)

    def wrist(self, t: np.ndarray) -> np.ndarray:
        """tau2 at the times ``t`` (zero when the file has none)."""
        if self.tau2 is None:
            return np.zeros(np.shape(t))
        return np.interp(t, self.t, self.tau2)

    def held_note(self, t_impact: float) -> str | None:
        """The sentence saying that the swing outlasted the table, or None if it did not."""
        if not t_impact > self.t_end:
            return None
        return (
            f"the torque history {self.path} ends at t = {self.t_end:.4f} s; its last value "
            f"tau1 = {self.tau1[-1]:.4g} N m was held for the last {1e3 * (t_impact - self.t_end):.2f} ms "
            "of the swing"
        )


def read_torque_history(path: str | Path, *, max_bytes: int = MAX_HISTORY_BYTES) -> TorqueHistory:
    """Read a torque table or a golfswing-log/1 swing log (see the module docstring).

    Raises
    ------
    TorqueHistoryError, LogError : the file is defective (both name the file, line and column).
    """
    path = Path(path)
    if not path.is_file():
        what = "does not exist" if not path.exists() else "is not a regular file"
        raise TorqueHistoryError(path, f"{what}: --torque takes a CSV file (t, tau1[, tau2]) or a log")
    size = path.stat().st_size
    if size > max_bytes:
        raise TorqueHistoryError(
            path, f"the file has {size:,} bytes, more than the {max_bytes:,} a torque history may have "
            "(MAX_HISTORY_BYTES); decimate it, or raise the bound with "
            "read_torque_history(path, max_bytes=N)",
        )  # fmt: skip
    try:
        text = path.read_text(encoding="utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        raise TorqueHistoryError(path, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:  # unreadable (permissions, a vanished mount): the OS's own reason
        raise TorqueHistoryError(path, f"cannot read: {exc.strerror or exc}") from None
    first = text.split("\n", 1)[0].strip()
    if first.startswith("#") and first.lstrip("# ").replace(" ", "") == f"format:{FORMAT}":
        return _from_log(path)
    return _from_table(path, text)


def _from_log(path: Path) -> TorqueHistory:
    log = read_log(path)
    if log.kind != "swing":
        raise LogError(path, f"a {log.kind} log has no shoulder torque to replay", key="kind")
    tau1 = log["tau1"]  # a LogColumnError naming the header line when absent
    t = log.t
    if t[0] > 0:
        raise LogError(path, _late_start(t[0]), line=log.header_line + 1, column="t")
    return TorqueHistory(path, t, tau1, averaged=log.tau1_sampling == "averaged")


def _late_start(t0: float) -> str:
    return (
        f"the history starts at t = {t0:.6g} s, after the start of the swing (t = 0): the torque "
        "before it is unknown; add a first row at t = 0"
    )


def _from_table(path: Path, text: str) -> TorqueHistory:
    lines = text.splitlines()
    k = 0
    while k < len(lines) and (lines[k].startswith("#") or not lines[k].strip()):
        k += 1  # comment lines: how the table was made
    if k == len(lines):
        raise TorqueHistoryError(path, "no header line (t, tau1[, tau2]) after the comment lines", line=k + 1)
    header_line = k + 1
    names = [name.strip() for name in next(csv.reader([lines[k]]))]
    for name in names:
        if names.count(name) > 1:
            raise TorqueHistoryError(path, f"column '{name}' appears twice in the header", line=header_line)
    for need in ("t", "tau1"):
        if need not in names:
            raise TorqueHistoryError(
                path, f"the header has no column '{need}' (it has {', '.join(names)}); a torque history "
                "needs t (s) and tau1 (N m), and tau2 (N m) optionally", line=header_line, column=need,
            )  # fmt: skip
    wanted = [name for name in ("t", "tau1", "tau2") if name in names]
    cols: dict[str, list[float]] = {name: [] for name in wanted}
    for lineno, row in enumerate(csv.reader(lines[header_line:]), start=header_line + 1):
        if not row:
            raise TorqueHistoryError(path, "empty line among the data rows", line=lineno)
        if len(row) != len(names):
            raise TorqueHistoryError(
                path, f"{len(row)} fields where the header has {len(names)}", line=lineno
            )
        for name in wanted:
            cell = row[names.index(name)].strip()
            try:
                v = float(cell)
            except ValueError:
                raise TorqueHistoryError(path, f"not a number: {cell!r}", line=lineno, column=name) from None
            if not math.isfinite(v):
                raise TorqueHistoryError(path, f"must be finite, got {cell!r}", line=lineno, column=name)
            cols[name].append(v)
    if not text.endswith(("\n", "\r")):
        # a write cut short can leave a whole-looking last row (as logs.py refuses it)
        raise TorqueHistoryError(path, "the last row has no end of line: possibly torn", line=len(lines))
    t = np.array(cols["t"])
    if t.size < 2:
        raise TorqueHistoryError(
            path, f"{t.size} data row(s): a history needs at least two samples", line=header_line
        )
    first = header_line + 1
    if t[0] > 0:
        raise TorqueHistoryError(path, _late_start(t[0]), line=first, column="t")
    steps = np.diff(t)
    if not (steps > 0).all():
        bad = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise TorqueHistoryError(
            path, f"time must increase strictly: {t[bad]!r} s after {t[bad - 1]!r} s",
            line=first + bad, column="t",
        )  # fmt: skip
    tau2 = np.array(cols["tau2"]) if "tau2" in cols else None
    return TorqueHistory(path, t, np.array(cols["tau1"]), tau2)
