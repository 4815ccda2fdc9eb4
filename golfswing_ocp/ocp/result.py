"""The result of a solve: :class:`OcpResult` (summary, CSV/JSON output) and its warm start."""

from __future__ import annotations

import csv
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..model import Layout
from ..params import KINEMATICS, MAX_MODES
from ..simulate import SwingResult
from .blocks import head_fn

__all__ = ["HORIZON_ACTIVE_RTOL", "LEGACY_STRUCTURE", "OcpResult", "WarmStart", "load_warm_start",
           "result_paths", "torque_costs"]  # fmt: skip


#: Relative distance from a horizon bound within which the impact time is "at" it: IPOPT relaxes
#: bounds by 1e-8 relative (its bound_relax_factor) and the shipped problems stop at tol 1e-8, while
#: an inactive horizon is left by far more (H1_max_head_speed impacts at 0.437 s of 0.6 s).
HORIZON_ACTIVE_RTOL = 1e-6


#: the layout entries of a warm start's structure saved before they were recorded: the paper's
#: layout (issue 18's results), then the second-order kinematics (every result before the OCP
#: ran the fourth order), then no drag (every result before the OCP modelled it, issue 21)
LEGACY_STRUCTURE = {"n_modes": 2, "stiffening": False, "kinematics": "second_order", "aero": False}


@dataclass(frozen=True)
class WarmStart:
    """A previous solution: primal ``w``, bound multipliers ``lam_x``, constraint multipliers ``lam_g``."""

    structure: dict
    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    source: Path | None = None

    def layout(self) -> Layout:
        """The model layout the warm start was saved on: its structure's ``n_modes``,
        ``stiffening``, ``kinematics`` and ``aero`` (a result saved before they were recorded is
        of the layout the OCP then solved, :data:`LEGACY_STRUCTURE`)."""
        saved = LEGACY_STRUCTURE | self.structure
        n, stiff, kin, aero = (saved[k] for k in ("n_modes", "stiffening", "kinematics", "aero"))
        n_ok = isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_MODES
        kin_ok = kin in KINEMATICS and (stiff is True or kin == "second_order")
        if not n_ok or not isinstance(stiff, bool) or not kin_ok or not isinstance(aero, bool):
            src = self.source if self.source is not None else "the warm start"
            raise InputError(
                f"{src}: warm_start.structure has n_modes = {n!r}, stiffening = {stiff!r}, kinematics = "
                f"{kin!r}, aero = {aero!r}; expected an integer 1 to {MAX_MODES}, true/false, one of "
                f"{KINEMATICS} (fourth order only when stiffened) and true/false"
            )
        return Layout(n, stiff, kin, aero)


@dataclass
class OcpResult:
    """A solved (or failed) OCP. Angles in radians, SI units; node arrays have one row per node."""

    problem: str
    subject: str
    status: str
    success: bool
    iterations: int
    solve_time: float
    setup_time: float
    objective: float
    objective_kind: str
    head_speed: float
    impact_time: float
    release_time: float
    effort: float
    torque_change: float
    EI: float
    t: np.ndarray
    x: np.ndarray
    tau1: np.ndarray
    tau2: np.ndarray | None
    parameterisation: str
    trapezoid_head_speed: float
    required_head_speed: float | None
    violations: list[tuple[str, float]]
    warm: WarmStart
    resim: SwingResult | None = None
    meta: dict = field(default_factory=dict)
    #: the problem's ``[horizon] (t_min_s, t_max_s)``, to tell whether the impact time sits at a bound
    horizon: tuple[float, float] | None = None

    @property
    def horizon_bound(self) -> str | None:
        """``'t_max_s'`` or ``'t_min_s'`` when the impact time is at that horizon bound, else None.

        An active bound limits the optimum: with a longer (shorter) horizon it would swing longer
        (shorter). At a bound means within :data:`HORIZON_ACTIVE_RTOL` of it.
        """
        if self.horizon is None:
            return None
        for key, bound in zip(("t_min_s", "t_max_s"), self.horizon, strict=True):
            if abs(self.impact_time - bound) <= HORIZON_ACTIVE_RTOL * bound:
                return key
        return None

    @property
    def resim_head_speed(self) -> float | None:
        return None if self.resim is None else self.resim.head_speed

    @property
    def resim_error(self) -> float | None:
        """Relative difference of the re-simulated head speed from the OCP's prediction."""
        return None if self.resim is None else abs(self.resim.head_speed / self.head_speed - 1)

    def torque_function(self, which: int = 1):
        """The optimal torque (1: shoulder, 2: wrist) as a vectorised function of time."""
        values = self.tau1 if which == 1 else self.tau2
        if values is None:
            return None
        return _torque_callable(self.t, values, self.parameterisation)

    def summary(self) -> dict:
        """JSON-ready numbers of the solution and of its verification."""
        r = self.resim
        return {
            "problem": self.problem,
            "subject": self.subject,
            "status": self.status,
            "success": self.success,
            "objective": self.objective,
            "objective_kind": self.objective_kind,
            "head_speed_m_s": self.head_speed,
            "impact_time_s": self.impact_time,
            "release_time_s": self.release_time,
            "horizon_s": None if self.horizon is None else list(self.horizon),
            "horizon_bound_active": self.horizon_bound,
            "resim_head_speed_m_s": None if r is None else r.head_speed,
            "resim_impact_time_s": None if r is None else r.impact_time,
            "resim_release_time_s": None if r is None else r.release_time,
            "resim_relative_error": self.resim_error,
            "resim_beta_impact_deg": None if r is None else r.summary()["beta_impact_deg"],
            "resim_tip_deflection_impact_m": None if r is None else r.tip_deflection_impact,
            "trapezoid_head_speed_m_s": self.trapezoid_head_speed,
            "required_head_speed_m_s": self.required_head_speed,
            "effort_n2_m2_s": self.effort,
            "torque_change_n2_m2_per_s": self.torque_change,
            "peak_torque_n_m": float(np.max(np.abs(self.tau1))),
            "EI_n_m2": self.EI,
            "iterations": self.iterations,
            "solve_time_s": self.solve_time,
            "setup_time_s": self.setup_time,
            "intervals": [int(self.warm.structure["n1"]), int(self.warm.structure["n2"])],
            "layout": Layout.of(self.meta["p"]).describe() if "p" in self.meta else None,
            # air drag on the club ([shaft.aero]): the transcription's step then holds it (blocks.py)
            "aero": Layout.of(self.meta["p"]).aero if "p" in self.meta else None,
            "most_violated": [{"constraint": n, "violation": v} for n, v in self.violations[:5]],
        }

    def save(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write ``<problem>.csv`` (node trajectories) and ``<problem>.json`` (summary + warm start)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        csv_path, json_path = result_paths(out, self.problem)
        layout = Layout.of(self.meta["p"])
        head = head_fn(layout).map(self.t.size)
        phi, v2, _ = (np.array(v).ravel() for v in head(self.x.T, self.meta["p"]))
        speed = np.sqrt(v2)
        with csv_path.open("w", newline="", encoding="utf-8") as fh:
            wr = csv.writer(fh)
            wr.writerow(["t", *layout.state_names, "tau1", "tau2", "head_polar_angle", "head_speed"])
            for k in range(self.t.size):
                wr.writerow([repr(float(v)) for v in (self.t[k], *self.x[k], _node_value(self.tau1, k),
                             _node_value(self.tau2, k), phi[k], speed[k])])  # fmt: skip
        doc = self.summary() | {
            "format": "golfswing-ocp/1",
            "parameterisation": self.parameterisation,
            "warm_start": {
                "structure": self.warm.structure,
                "w": self.warm.w.tolist(),
                "lam_x": self.warm.lam_x.tolist(),
                "lam_g": self.warm.lam_g.tolist(),
            },
        }
        json_path.write_text(json.dumps(doc, indent=1), encoding="utf-8")
        return csv_path, json_path


def result_paths(
    out_dir: str | Path, stem: str, suffixes: tuple[str, ...] = (".csv", ".json")
) -> tuple[Path, ...]:
    """The files ``out_dir/<stem><suffix>`` a result writes, refusing any that would land outside.

    A symbolic link there (dangling or not) is followed by the write; one that leads out of
    ``out_dir`` would put the result elsewhere than the user said, so it is an InputError.
    """
    out = Path(out_dir)
    root = out.resolve()
    paths = tuple(out / f"{stem}{suffix}" for suffix in suffixes)
    for path in paths:
        target = path.resolve()
        if path.is_symlink() and not target.is_relative_to(root):
            raise InputError(
                f"{path}: is a symbolic link to {target}, outside the output folder {out}, where the "
                "result would land: remove the link or choose another output folder (--out)"
            )
    return paths


def _node_value(values: np.ndarray | None, k: int) -> float:
    """Torque at node k (piecewise constant: the interval starting there; the last holds)."""
    if values is None:
        return 0.0
    return float(values[min(k, values.size - 1)])


def _torque_callable(t_nodes: np.ndarray, values: np.ndarray, parameterisation: str):
    if parameterisation == "piecewise_linear":
        return lambda t: np.interp(t, t_nodes, values)

    def pwc(t):
        k = np.clip(np.searchsorted(t_nodes, t, side="right") - 1, 0, values.size - 1)
        return values[k]

    return pwc


def load_warm_start(path: str | Path) -> WarmStart:
    """Read the warm-start block of a result JSON written by :meth:`OcpResult.save`."""
    path = Path(path)
    try:
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read a saved OCP result: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise InputError(
            f"{path}: not a saved OCP result: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at "
            f"offset {exc.start}); give the .json an earlier optimize run wrote"
        ) from exc
    except RecursionError as exc:  # json's decoder recurses once per nested list or object
        raise InputError(
            f"{path}: not a saved OCP result: its JSON nests deeper than Python's reader follows "
            f"(recursion limit {sys.getrecursionlimit()}); a saved result nests a few levels"
        ) from exc
    block = doc.get("warm_start") if isinstance(doc, dict) else None
    if not isinstance(block, dict) or not {"structure", "w", "lam_x", "lam_g"} <= block.keys():
        raise InputError(
            f"{path}: not a saved OCP result (no 'warm_start' block with structure, w, lam_x, lam_g)"
        )
    if not isinstance(block["structure"], dict):
        raise InputError(f"{path}: warm_start.structure must be an object, got {block['structure']!r}")
    arrays = {key: _finite_list(block[key], path, f"warm_start.{key}") for key in ("w", "lam_x", "lam_g")}
    return WarmStart(block["structure"], arrays["w"], arrays["lam_x"], arrays["lam_g"], path)


def _finite_list(values: Any, path: Path, key: str) -> np.ndarray:
    """A JSON list of finite numbers as an array; anything else names the file, key and entry."""
    if not isinstance(values, list):
        raise InputError(f"{path}: {key} must be a list of finite numbers, got {type(values).__name__}")
    out = np.empty(len(values))
    for i, v in enumerate(values):
        number = not isinstance(v, bool) and isinstance(v, int | float)
        out[i] = float(v) if number and abs(v) <= sys.float_info.max else math.nan  # ints beyond a double too
        if not math.isfinite(out[i]):
            raise InputError(f"{path}: {key}[{i}] must be a finite number, got {v!r}")
    return out




def torque_costs(t: np.ndarray, tau: np.ndarray) -> tuple[float, float]:
    """``(int tau^2 dt, int (dtau/dt)^2 dt)`` of a sampled torque (trapezoid rule, finite differences).

    The objectives of ``min_effort`` and ``min_torque_change``, for comparing any torque (e.g. the
    paper's trapezoid sampled finely) with an optimum's ``effort`` and ``torque_change``.
    """
    t, tau = np.asarray(t, dtype=float), np.asarray(tau, dtype=float)
    dt = np.diff(t)
    effort = float(np.sum(0.5 * (tau[1:] ** 2 + tau[:-1] ** 2) * dt))
    change = float(np.sum(np.diff(tau) ** 2 / dt))
    return effort, change
