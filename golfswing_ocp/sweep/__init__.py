"""Population x club sweeps: many golfers, many shafts, one sweep file, nothing lost.

A *sweep file* (``problems/sweeps/*.toml``) names a base subject (and optionally a club file
replacing the subject's own), the axes to vary (grids or seeded random samples over arm mass,
arm inertia, torque scale and profile, shaft EI, head mass and wrist damping), the job (a
simulation with the subject's torque, or an OCP problem file) and the outputs to collect.
:func:`load_sweep` reads it strictly (file, line and key in every error); :meth:`Sweep.cases`
expands it into numbered cases.

Execution (:func:`run_sweep`): simulation cases run in *blocks*; a block is one batch of the
simulator's own engine (:func:`~golfswing_ocp.simulate.run_lanes`). Compiled (the default),
a block runs in the lane kernel (:mod:`golfswing_ocp.lanekernel`: CasADi's C of the RK4 step
with its events in a loop over the lanes; a batch of at least 64 lanes per thread is split
into one part per kernel thread); on the virtual machine (``backend = "vm"``) it is the RK4
chunk Function mapped over the lanes. A batch row is :func:`~golfswing_ocp.simulate.simulate`'s
summary of that case because it is the same code (bit for bit on the virtual machine). OCP
cases run one per process in a process pool. With a scheduler address the same tasks go to a Dask
distributed cluster; a task is a block, so the rows do not depend on where it ran.

Results (:class:`ResultStore`) are appended to ``results.csv`` as each task finishes, one row per
case with its parameters, outputs, status and error text. Running the same command again skips
every case that has a row and redoes only the rest: a killed sweep or a lost worker costs only
the unfinished tasks. A case that fails (no impact, non-finite state, failed OCP, or a shaft
bent beyond the sweep's ``max_tip_deflection_m``) is a row with its error; it never aborts the
sweep. :func:`summarize` gives the head-speed spread and the best club of each golfer class,
clubs compared on the same golfers; :func:`head_speed_grid` and :func:`optimal_ei` are the data
of the pictures in :mod:`golfswing_ocp.plots.sweep`.
"""


from __future__ import annotations

from ..errors import InputError
from .batch import CASE_ERRORS, case_parameters, case_subject, run_task, simulate_batch, sweep_row
from .executors import KILL_AFTER_ENV, SweepReport, check_workers, dask_client, run_sweep
from .spec import (
    AXES,
    DEFAULT_BLOCK,
    MAX_CASES,
    OCP_OUTPUTS,
    SIM_OUTPUTS,
    Axis,
    Case,
    Job,
    Sweep,
    load_sweep,
)
from .store import LOCK, MANIFEST, RESULTS, ResultStore, code_version
from .summary import head_speed_grid, optimal_ei, summarize, summary_table

__all__ = [
    "AXES",
    "Axis",
    "Case",
    "Job",
    "ResultStore",
    "Sweep",
    "SweepReport",
    "case_subject",
    "check_workers",
    "code_version",
    "dask_client",
    "load_sweep",
    "run_sweep",
    "run_task",
    "simulate_batch",
    "sweep_row",
    "summarize",
    "CASE_ERRORS",
    "DEFAULT_BLOCK",
    "InputError",
    "KILL_AFTER_ENV",
    "LOCK",
    "MANIFEST",
    "MAX_CASES",
    "OCP_OUTPUTS",
    "RESULTS",
    "SIM_OUTPUTS",
    "case_parameters",
    "head_speed_grid",
    "optimal_ei",
    "summary_table",
]
