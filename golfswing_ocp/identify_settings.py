"""Settings of the swing identification (``problems/identify_swing.toml``) and the unknowns' names."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from .errors import InputError
from .model import Layout, state_names
from .params import MAX_MODES, Club, TableReader, open_problem

__all__ = [
    "DRAG_PARAM",
    "ESTIMABLE",
    "FIT_SECONDS_PER_STEP",
    "IdentifySettings",
    "check_layout_params",
    "check_params",
    "estimable",
    "fit_cost_text",
    "load_identify_settings",
]

#: The air drag's unknown (issue 21): the shaft's cross-flow drag coefficient, the ``cd`` entry
#: of the parameter vector (:func:`golfswing_ocp.aero.param_names`) of a club with ``[shaft.aero]``.
DRAG_PARAM = "cd"


def estimable(n_modes: int, aero: bool = False) -> tuple[str, ...]:
    """What a fit on a club of ``n_modes`` modes can estimate: ``c, J1, EI``, each mode's
    damping ``d<i>``, the clamped club's modal frequencies ``f<i>`` (Hz) and, for a club with
    air drag (``aero``), the shaft's drag coefficient :data:`DRAG_PARAM`."""
    idx = range(1, n_modes + 1)
    drag = (DRAG_PARAM,) if aero else ()
    return ("c", *(f"d{i}" for i in idx), "J1", "EI", *(f"f{i}" for i in idx), *drag)


#: Every name some layout can estimate (a club of :data:`~golfswing_ocp.params.MAX_MODES` modes
#: with air drag); :func:`check_layout_params` narrows it to the club of a log.
ESTIMABLE = estimable(MAX_MODES, aero=True)
#: What a fit costs per logged sample and RK4 substep (s), for the messages of the size guards
#: only: a round figure of the VM fits that benchmarks/bench_identify.py times (docs/speed.md);
#: machines differ 2-3x.
FIT_SECONDS_PER_STEP = 2e-3


def fit_cost_text(samples: int, substeps: int) -> str:
    """The fit's rough time for ``samples`` rows at ``substeps`` per sample, in words."""
    seconds = FIT_SECONDS_PER_STEP * samples * substeps
    when = f"{seconds / 3600:.3g} h" if seconds > 3600 else f"{seconds:.3g} s"
    return (f"about {when} on CasADi's VM (~{FIT_SECONDS_PER_STEP * 1e3:g} ms per sample and substep on "
            "a 2-core machine; about a tenth of that compiled)")  # fmt: skip


@dataclass(frozen=True)
class IdentifySettings:
    """Settings of the swing fit (``problems/identify_swing.toml``)."""

    params: tuple[str, ...]
    substeps: int
    max_substeps: int
    max_samples: int
    max_iterations: int
    step_tolerance: float
    decrease_tolerance: float
    reweight_passes: int
    max_log_step: float
    #: Picard passes of a closed loop's driver torque inside each logged period
    driver_passes: int
    prewhiten: bool
    #: names of the initial-state entries the fit estimates (indices: :meth:`free_state_indices`)
    free_states: tuple[str, ...]
    max_rho: float
    confidence: float
    max_ci_ratio: float
    max_abs_correlation: float
    whiteness_lags: int
    coloured_lag: int
    misfit_ratio: float
    max_angle_residual: float
    sampling_cost_ratio: float
    whiteness_p: float
    noise_floor: dict[str, float]
    max_abs: dict[str, float]
    prior_sigma: dict[str, float]
    source: Path | None = None
    #: where :attr:`params` came from, as messages name it: the settings file's key, or
    #: ``--params`` once :meth:`with_params` replaced them
    params_source: str = "--params"

    def with_params(self, params: Sequence[str]) -> IdentifySettings:
        """The same settings with other free parameters (checked)."""
        return replace(self, params=check_params(params), params_source="--params")

    def free_state_indices(self, layout: Layout) -> tuple[int, ...]:
        """Where the free initial-state entries sit in the state of a model of ``layout``."""
        missing = [n for n in self.free_states if n not in layout.state_names]
        if missing:
            where = f"{self.source}: " if self.source else ""
            raise InputError(
                f"{where}[fit] free_initial_state names {', '.join(missing)}, which the model of "
                f"layout {layout.describe()} does not have (its states: {', '.join(layout.state_names)})"
            )
        return tuple(layout.state_names.index(n) for n in self.free_states)


def check_params(params: Sequence[str], where: str = "--params") -> tuple[str, ...]:
    """Validate a list of parameter names to estimate."""
    params = tuple(p.strip() for p in params)
    for p in params:
        if p not in ESTIMABLE:
            raise InputError(f"{where}: unknown parameter {p!r}; estimable are {list(ESTIMABLE)}")
    if len(set(params)) != len(params):
        raise InputError(f"{where}: a parameter is listed twice: {list(params)}")
    if not params:
        raise InputError(f"{where}: give at least one parameter to estimate")
    freqs = [p for p in params if p.startswith("f")]
    if "EI" in params and freqs:
        raise InputError(
            f"{where}: EI and the modal frequencies {', '.join(freqs)} describe the same stiffness; pick one"
        )
    return params


def check_layout_params(params: Sequence[str], layout: Layout, club: Club, where: str = "--params") -> None:
    """An InputError naming the club (and its file) and its layout for an unknown it lacks: a modal
    unknown (``d3`` of a two-mode club), or the drag's ``cd`` of a club without ``[shaft.aero]``;
    the fit would otherwise fail on a parameter index."""
    known = estimable(layout.n_modes, layout.aero)
    named = f"club {club.name!r}" + (f" ({club.source})" if club.source else "")
    if DRAG_PARAM in params and not layout.aero:
        raise InputError(
            f"{where}: {DRAG_PARAM} is the shaft's air-drag coefficient, but {named} has no "
            "[shaft.aero]: its model has no air drag to fit; give a log whose subject's club has "
            f"[shaft.aero] (e.g. R_aero), or leave {DRAG_PARAM} out (it can estimate {', '.join(known)})"
        )
    missing = [p for p in params if p not in known]
    if missing:
        raise InputError(
            f"{where}: {', '.join(missing)} not in {named} of layout {layout.describe()}; "
            f"it can estimate {', '.join(known)}"
        )


def _key_place(r: TableReader, key: str) -> str:
    """``file, line N, key 'table.key'``: how a later message (about the log's club) names a key."""
    err = r.error(key, "")
    return f"{err.path}" + (f", line {err.line}" if err.line else "") + f", key '{err.key}'"


def _free_states(r: TableReader) -> tuple[str, ...]:
    # the names of the largest layout: every layout's states are among them, and the subject's
    # own layout (known only from the log) turns them into indices
    known = state_names(MAX_MODES)
    raw = r._get("free_initial_state")
    if not isinstance(raw, list) or not all(isinstance(x, str) and x in known for x in raw):
        raise r.error(
            "free_initial_state", f"must be a list of state names from {list(known)}, got {raw!r}"
        )
    return tuple(raw)


def load_identify_settings(name_or_path: str | Path = "identify_swing") -> IdentifySettings:
    """Read the swing-identification settings (default: the shipped problem file).

    Parameters
    ----------
    name_or_path : str or Path, optional
        A shipped settings file's name or a path (default ``problems/identify_swing.toml``).

    Returns
    -------
    IdentifySettings
        The parameters to estimate (``params``), the fit's sub-steps, iterations and tolerance,
        the report's confidence level, the noise priors and the adequacy thresholds.

    Raises
    ------
    ProblemFileError
        The file is missing or malformed, or names a parameter that is not one of the fit's
        (the message names the file, line and key).

    Examples
    --------
    >>> from golfswing_ocp import load_identify_settings
    >>> settings = load_identify_settings()
    >>> settings.params, settings.confidence
    (('c', 'd1', 'd2'), 0.95)
    """
    top = open_problem(name_or_path, None)
    path = top.path
    e, f, r, n = top.sub("estimate"), top.sub("fit"), top.sub("report"), top.sub("noise")
    a = top.sub("adequacy")
    raw = e._get("params")
    if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
        raise e.error("params", f"must be a list of names, got {raw!r}")
    try:
        params = check_params(raw, where=f"{path}: [estimate] params")
    except InputError as exc:
        raise e.error("params", str(exc).split(": ", 2)[-1]) from None
    conf = r.number("confidence", positive=True)
    if conf >= 1:
        raise r.error("confidence", f"must lie in (0, 1), got {conf}")
    substeps, max_substeps = f.integer("substeps_per_sample"), f.integer("max_substeps_per_sample")
    if substeps > max_substeps:
        # the interval graph unrolls every substep, and each sample's interval evaluates them all
        raise f.error(
            "substeps_per_sample",
            f"{substeps:,} substeps per sample is more than max_substeps_per_sample = "
            f"{max_substeps}: the interval graph would unroll {substeps:,} RK4 steps, and a "
            f"1 s log at 1 kHz would take {fit_cost_text(1000, substeps)}; raise [fit] "
            "max_substeps_per_sample in a copy of this file (--settings) to allow it",
        )
    settings = IdentifySettings(
        params=params,
        substeps=substeps,
        max_substeps=max_substeps,
        max_samples=f.integer("max_samples"),
        max_iterations=f.integer("max_iterations"),
        step_tolerance=f.number("step_tolerance", positive=True),
        decrease_tolerance=f.number("decrease_tolerance", positive=True),
        reweight_passes=int(f.number("reweight_passes", nonneg=True)),
        max_log_step=f.number("max_log_step", positive=True),
        driver_passes=f.integer("driver_passes"),
        prewhiten=f.string("noise_model", ("white", "ar1")) == "ar1",
        free_states=_free_states(f),
        max_rho=f.number("max_rho", positive=True),
        confidence=conf,
        max_ci_ratio=r.number("max_ci_ratio", positive=True),
        max_abs_correlation=r.number("max_abs_correlation", positive=True),
        whiteness_lags=r.integer("whiteness_lags"),
        coloured_lag=r.integer("coloured_lag_samples"),
        misfit_ratio=a.number("misfit_ratio", positive=True),
        max_angle_residual=a.number("max_angle_residual_rad", positive=True),
        sampling_cost_ratio=a.number("sampling_cost_ratio", positive=True),
        whiteness_p=a.number("whiteness_p", positive=True),
        noise_floor={
            "angle": a.number("noise_floor_rad", positive=True),
            "force": a.number("noise_floor_n", positive=True),
        },
        max_abs={
            "angle": a.number("max_abs_angle_rad", positive=True),
            "force": a.number("max_abs_force_n", positive=True),
            "torque": a.number("max_abs_torque_n_m", positive=True),
        },
        prior_sigma={
            "theta": n.number("theta_rad", positive=True),
            "beta": n.number("beta_rad", positive=True),
            "Fn": n.number("load_cell_n", positive=True),
            "TX": n.number("force_n", positive=True),
            "TY": n.number("force_n", positive=True),
        },
        source=path,
        params_source=_key_place(e, "params"),
    )
    for reader in (e, f, r, n, a, top):
        reader.finish()
    return settings
