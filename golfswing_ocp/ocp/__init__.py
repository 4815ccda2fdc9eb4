"""Optimal shoulder (and wrist) torques by multiple shooting with IPOPT, verified by re-simulation.

Public entry points (stable; the population sweeps call them):

- :func:`load_problem` reads an OCP problem file (``problems/ocp/*.toml``) into an
  :class:`OcpProblem`; ``problem.with_subject(subject)``, ``problem.with_torque_limits(...)`` and
  ``problem.with_ei(EI)``, ``problem.with_grid(...)`` give variants without touching the file.
- :func:`solve` transcribes, solves and verifies a problem and returns an :class:`OcpResult`
  (``.status``, ``.success``, ``.objective``, ``.head_speed``, ``.impact_time``,
  ``.resim_head_speed``, ``.summary()``, ``.save(dir)``). A failed or unverified solve raises
  :class:`OcpError` (an :class:`~golfswing_ocp.errors.InputError`) naming IPOPT's status, the
  most violated constraints and a hint.
- :func:`load_warm_start` reads a saved result for a primal-dual warm start.
- :class:`TorqueProblem` composes a problem in Python (rockit's style): named expressions (head
  and ball speed, release and impact time, states and torques by name at a node, over the path,
  at impact), ``minimize``/``maximize`` and ``subject_to``; it is solved by :func:`solve`, a
  problem file being its front end (:meth:`TorqueProblem.from_problem`). :class:`SharedTorque`
  finds one torque profile best for the weighted sum of several subjects' composed objectives.

The package has one module per job, importing toward the model: :mod:`.problem` (the problem
file's schema and reader), :mod:`.blocks` (graph pieces from model.py, on the layout of the
subject's shaft: any modes, stiffening, profile, air drag), :mod:`.frequency` (each phase's highest
frequency, for the RK4 step bound), :mod:`.compiled` (those pieces compiled to C once per layout,
cached on disk), :mod:`.transcription` (layout, NLP expressions, each
constraint with its bounds), :mod:`.result` (output, warm start), :mod:`.solver` (build, cache,
IPOPT call, diagnostics, verification), :mod:`.compose` (problems composed in Python),
:mod:`.shared` (one torque for several subjects) and :mod:`.codesign` (EI studies).
"""

from ..errors import InputError
from .codesign import FlexStudy, codesign_ei, ei_sweep, flex_study
from .compose import TorqueProblem
from .problem import (
    MAX_RK4_STEPS,
    InputBounds,
    Objective,
    OcpError,
    OcpProblem,
    OcpVerificationError,
    SolverOptions,
    load_problem,
)
from .result import OcpResult, WarmStart, load_warm_start, torque_costs
from .shared import SharedResult, SharedTorque
from .solver import solve, solve_starts

__all__ = [
    "MAX_RK4_STEPS",
    "FlexStudy",
    "InputBounds",
    "InputError",
    "Objective",
    "OcpError",
    "OcpProblem",
    "OcpResult",
    "OcpVerificationError",
    "SharedResult",
    "SharedTorque",
    "SolverOptions",
    "TorqueProblem",
    "WarmStart",
    "codesign_ei",
    "ei_sweep",
    "flex_study",
    "load_problem",
    "load_warm_start",
    "solve",
    "solve_starts",
    "torque_costs",
]
