"""Fixed-step RK4 simulation of swings to impact, on the model graph: one batch engine.

The integrator is the lean RK4 step of :mod:`golfswing_ocp.leanstep` (the model's dynamics,
held against :attr:`Model.f` by a test) in an event step that carries each lane's events in
the graph (:class:`ChunkAccumulator`): the first step whose end is at or past the ball angle,
the last state in contact with the stopper, the peaks before impact and, for a stiffened shaft, the
first state beyond its validity. A chunk of steps is one call, over the *lanes* of a batch
(subjects, parameter vectors, torques), never a Python loop per step or per lane-step: into
CasADi's virtual machine (``Function.mapaccum``, mapped), or compiled, into the lane kernel
(:mod:`.lanekernel`: the event step's generated C in a loop over lanes that stops at each
block's events). Chunks are evaluated until every lane has hit or failed; then only the impact
(SPEC section 4) and the wrist release (SPEC section 3) are located *inside* their steps, for all
lanes at once, by root finding on a partial RK4 step from the step's start (Newton and secant
steps from the step's end values, :func:`newton_lanes`), so both are as accurate as the
integration itself. Compiled, for a trapezoid torque (every subject's own), both root finds are
one call of compiled C (:func:`~golfswing_ocp.swing.graph.locate_function`: the same iterations
in the graph, a lane that has converged skipping the rest), so a single swing is the kernel's
call, that call and the Python that assembles the result; any other torque, and the virtual
machine, take one probe call per iteration from Python (the same roots: ``tests/test_locate.py``).

:func:`run_lanes` is that engine; :func:`simulate` is its batch of one, the sweep's
``simulate_batch`` its batch of many, and the impedance plant's impact uses its in-step
location (:func:`locate_impact`). What a swing's result holds is :class:`SwingResult`.

The engine lives in rooms of :mod:`golfswing_ocp.swing`, one job each, their imports flowing
toward the model: :mod:`~golfswing_ocp.swing.result` (the result, the errors and warnings),
:mod:`~golfswing_ocp.swing.stepcheck` (the start state and the step check),
:mod:`~golfswing_ocp.swing.graph` (the CasADi Functions and backends),
:mod:`~golfswing_ocp.swing.events` (the in-step root finds), :mod:`~golfswing_ocp.swing.lanes`
(the lanes' torques) and :mod:`~golfswing_ocp.swing.engine` (:func:`run_lanes`). This module is
the front: :func:`simulate`, :func:`integrate` and :func:`locate_impact`, and the names of the
rooms a user or another job of the package calls, re-exported so that ``golfswing_ocp.simulate``
stays the one place to import the simulator from.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from .model import (
    Model,
    check_layout,
    check_state,
    model_for,
    parameter_vector,
)
from .params import Subject
from .stepsize import (
    MAX_STEPS,
    AccuracyWarning,
)
from .swing.engine import advance_lanes, run_lanes, shape_warning
from .swing.events import crossing_step, impact_in_step, newton_lanes, release_times
from .swing.graph import (
    CHUNK,
    EVENT_MARGIN,
    EVENT_MARGIN_RATE,
    EVENT_POLAR,
    EVENT_POLAR_RATE,
    SCALAR_LANES,
    SPLIT_LANES,
    BufferedFunction,
    ChunkAccumulator,
    TorqueFn,
    buffered,
    chunk_function,
    compiled_lane_kernel,
    derive_step,
    on_backend,
    probe_function,
    stage_inputs,
    stage_times,
)
from .swing.lanes import LaneInputs
from .swing.result import (
    ModelRangeWarning,
    NoImpactError,
    NonFiniteStateError,
    ResultFieldWarning,
    SwingResult,
    ball_behind_error,
    no_impact_error,
    non_finite_error,
    unwrap_near,
)
from .swing.stepcheck import (
    LinearModes,
    check_horizon,
    check_step,
    clamped_omega,
    initial_state,
    lane_modes,
    lane_step_rule,
    linear_modes,
    linear_rates,
    phase_step_check,
    with_notes,
)

__all__ = [
    "BufferedFunction",
    "CHUNK",
    "ChunkAccumulator",
    "EVENT_MARGIN",
    "EVENT_MARGIN_RATE",
    "EVENT_POLAR",
    "EVENT_POLAR_RATE",
    "LaneInputs",
    "LinearModes",
    "ModelRangeWarning",
    "NoImpactError",
    "NonFiniteStateError",
    "ResultFieldWarning",
    "SCALAR_LANES",
    "SPLIT_LANES",
    "SwingResult",
    "ball_behind_error",
    "check_horizon",
    "check_step",
    "chunk_function",
    "clamped_omega",
    "compiled_lane_kernel",
    "crossing_step",
    "impact_in_step",
    "initial_state",
    "integrate",
    "lane_modes",
    "lane_step_rule",
    "linear_modes",
    "linear_rates",
    "locate_impact",
    "newton_lanes",
    "no_impact_error",
    "non_finite_error",
    "on_backend",
    "phase_step_check",
    "probe_function",
    "release_times",
    "run_lanes",
    "shape_warning",
    "simulate",
    "stage_inputs",
    "stage_times",
    "with_notes",
]



def locate_impact(
    model: Model, x_k: np.ndarray, k: int, polar_k: float, p: np.ndarray, torque: TorqueFn,
    dt: float, ball: float, backend: str = "vm",
) -> tuple[float, np.ndarray]:  # fmt: skip
    """The impact inside the step ``k`` from the state ``x_k`` (unwrapped head angle
    ``polar_k``) under ``torque``: the engine's in-step location for a trajectory computed
    elsewhere (the impedance plant). Returns the time into the step and the impact state."""
    lean, pd = derive_step(model, p)
    inputs = LaneInputs([torque], [None])
    probe = buffered(probe_function(model, backend, lean))
    lane, kk = np.array([0]), np.array([k])

    def step(h: np.ndarray):
        U = inputs.partial(lane, kk, h, dt)
        return probe(x_k, U.reshape(-1, 2).T, p, pd, h)

    end = step(np.array([dt]))[1][0, EVENT_POLAR]  # the step's end: the first guess
    polar_and_rate = [EVENT_POLAR, EVENT_POLAR_RATE]
    h_hit = impact_in_step(lambda h: tuple(step(h)[1][:, polar_and_rate].T), np.array([polar_k]),
                           np.array([unwrap_near(end, polar_k)]), ball, dt)  # fmt: skip
    return float(h_hit[0]), step(h_hit)[0].ravel()


def integrate(
    model: Model,
    x0: np.ndarray,
    p: np.ndarray,
    tau1: TorqueFn,
    dt: float,
    n_steps: int,
    tau2: TorqueFn | None = None,
    t0: float = 0.0,
    backend: str = "vm",
) -> np.ndarray:
    """States after each of ``n_steps`` RK4 steps from ``x0``: an (n_steps + 1, model.nx) array
    (the engine's loop with no ball to stop at)."""
    p = np.asarray(p, dtype=float)
    check_layout(model.layout, p, "the parameter vector p")
    check_state(model.layout, np.asarray(x0), "the start state x0")
    lean, pd = derive_step(model, p)
    run = advance_lanes(model, np.asarray(x0, dtype=float)[None, :], p[:, None], pd.reshape(-1, 1),
                   lean, LaneInputs([tau1], [tau2]), dt, n_steps, math.inf,
                   backend=backend, threads=1, trace=True, t0=t0)  # fmt: skip
    return np.vstack([np.asarray(x0, dtype=float)[None, :], *run.traces[0]])


def simulate(
    subject: Subject,
    *,
    torque: TorqueFn | None = None,
    wrist_torque: TorqueFn | None = None,
    p: np.ndarray | None = None,
    dt: float | None = None,
    t_max: float | None = None,
    model: Model | None = None,
    backend: str = "vm",
    max_steps: int = MAX_STEPS,
) -> SwingResult:
    """Simulate ``subject`` from the start of the downswing to impact: a batch of one lane.

    Parameters
    ----------
    subject : Subject
        The robot or golfer (problem file data, :func:`~golfswing_ocp.params.load_subject`).
    torque : callable, optional
        Shoulder torque tau1(t), vectorised; default the subject's trapezoid.
    wrist_torque : callable, optional
        Active wrist torque tau2(t); default none.
    p : numpy.ndarray, optional
        Model parameter vector; default :func:`parameter_vector` of the subject.
    dt, t_max : float, optional
        Step and horizon; default from the subject's [swing] table.
    model : Model, optional
        The model Functions; default the hard-contact model of the subject's club.
    backend : str
        ``'vm'`` (CasADi virtual machine) or ``'compiled'`` (generated C, -O3, cached).
    max_steps : int
        The most RK4 steps ``t_max / dt`` may take (:data:`.stepsize.MAX_STEPS`).

    Returns
    -------
    SwingResult
        The trajectory to impact (times, states, torques), the impact time, head speed and
        ball speed, the release and the warnings (``summary()`` gives its numbers).

    Warns
    -----
    AccuracyWarning
        The step resolves the club's vibration or the stopper contact poorly (also in
        ``result.warnings``).
    ResultFieldWarning
        A field of the result that the given parameters cannot give (it is NaN).
    ModelRangeWarning
        The paper's linear shaft bent beyond the range of any shaft model here (also in
        ``result.warnings``).

    Raises
    ------
    StepSizeError
        A step RK4 cannot take (see :func:`check_step`).
    NoImpactError
        The head does not reach the ball angle within ``t_max``.
    NonFiniteStateError
        The state overflowed (inputs far beyond the model's range).
    ModelValidityError
        A stiffened shaft bent beyond its second-order model.
    InputError
        ``p`` of another layout than the model's.

    Examples
    --------
    >>> from golfswing_ocp import load_subject
    >>> from golfswing_ocp.simulate import simulate
    >>> swing = simulate(load_subject("H1"))   # the paper's golfer H1 with its trapezoid torque
    >>> round(swing.head_speed, 2), round(swing.impact_time, 3)   # m/s, s
    (16.19, 0.386)
    """
    model = model_for(subject.club) if model is None else model
    given = p is not None  # the subject's own p holds its club's shapes by construction
    p = parameter_vector(subject) if p is None else np.asarray(p, dtype=float)
    check_layout(model.layout, p, "the parameter vector p")
    dt = subject.swing.dt if dt is None else dt
    t_max = subject.swing.t_max if t_max is None else t_max
    step_warnings = check_step(subject, p, model, dt, t_max, max_steps=max_steps)
    for text in step_warnings:
        warnings.warn(text, AccuracyWarning, stacklevel=2)
    (result,) = run_lanes(
        model, [subject], p[:, None], torques=[subject.torque if torque is None else torque],
        wrist_torques=[wrist_torque], dt=dt, t_max=t_max, backend=backend, trace=True, check_shapes=given,
    )  # fmt: skip
    if isinstance(result, Exception):
        raise result
    noted = with_notes(subject, model, result, step_warnings)
    for text in result.warnings:
        warnings.warn(text, ResultFieldWarning, stacklevel=2)
    for text in noted.warnings[len(step_warnings) + len(result.warnings) :]:
        warnings.warn(text, ModelRangeWarning, stacklevel=2)
    return noted
