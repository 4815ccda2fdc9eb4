"""The paper's cases (R, H1-H3), the quantities its Sec. 4 talks about, and the data behind
its figures (Figs. 10-14 and the stroboscopic swing pictures).

Everything a figure shows is computed here, from the model graph and the simulations; the
modules in :mod:`golfswing_ocp.plots` only draw what they are given.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .errors import InputError
from .model import Layout, build_model, check_layout, check_state, model_for, shaft_stations
from .params import Subject, load_subject
from .simulate import SwingResult, simulate

__all__ = [
    "EMULATION_CASES",
    "EMULATION_TABLE_COLUMNS",
    "ERROR_FIGURES",
    "ERROR_FIGURE_CASES",
    "GOLFERS",
    "SAMPLING_CASES",
    "STIFFENING_TABLE_COLUMNS",
    "SUBJECTS",
    "EmulationStudy",
    "StiffeningStudy",
    "StrobeFrames",
    "emulate_cases",
    "fig11_observation",
    "format_emulation_table",
    "format_table",
    "head_speed_history",
    "format_stiffening_table",
    "simulate_cases",
    "stiffened",
    "stiffening_study",
    "strobe_frames",
    "summary_rows",
    "tip_deflection_history",
]

GOLFERS = ("H1", "H2", "H3")
SUBJECTS = ("R", *GOLFERS)

#: The paper's figure of the robot's errors when it emulates each golfer.
ERROR_FIGURES = {"H1": 12, "H2": 13, "H3": 14}

#: The loop variants of the emulation study: (label, force noise, options for with_options).
EMULATION_CASES = (
    ("default", True, {}),
    ("no noise", False, {}),
    ("no friction comp.", True, {"friction_compensation": False}),
    ("point-sampled forces", True, {"force_sampling": "point"}),
    ("newest sample in Eq. 35", True, {"force_sample": "newest"}),
)
#: The cases drawn in each golfer's error figure (Figs. 12-14).
ERROR_FIGURE_CASES = ("default", "no noise", "no friction comp.")
#: Point sampling costs degrees where the rest costs tenths: a figure of its own.
SAMPLING_CASES = ("default", "point-sampled forces")

#: Columns of the emulation table: (row key, heading, format).
EMULATION_TABLE_COLUMNS = (
    ("golfer", "golfer", "s"),
    ("case", "case", "s"),
    ("max_abs_error_theta_deg", "max|e_th| deg", ".3f"),
    ("rms_error_theta_deg", "rms e_th", ".3f"),
    ("max_abs_error_beta_deg", "max|e_be| deg", ".3f"),
    ("rms_error_beta_deg", "rms e_be", ".3f"),
    ("max_abs_error_theta_dot_deg_s", "max|e_thd| deg/s", ".2f"),
    ("max_abs_error_beta_dot_deg_s", "max|e_bed| deg/s", ".2f"),
    ("golfer_head_speed_m_s", "v_golfer m/s", ".3f"),
    ("robot_head_speed_m_s", "v_robot m/s", ".3f"),
    ("golfer_impact_time_s", "t_golfer s", ".4f"),
    ("robot_impact_time_s", "t_robot s", ".4f"),
    ("replay_max_abs_error_theta_deg", "replay max|e_th|", ".2f"),
    ("replay_max_abs_error_beta_deg", "replay max|e_be|", ".2f"),
)


# --------------------------------------------------------------------------------------------
# Figs. 10-11: the golfers' swings
# --------------------------------------------------------------------------------------------
def simulate_cases(names: tuple[str, ...] = SUBJECTS, backend: str = "vm") -> dict[str, SwingResult]:
    """Simulate the named shipped subjects with their own torque profiles."""
    return {n: simulate(load_subject(n), backend=backend) for n in names}


def fig11_observation(results: dict[str, SwingResult], dt: float = 1e-3) -> dict:
    """Differences of club and arm motions between the golfers, on their common time span.

    Returns max and RMS differences (deg) of beta (club) and theta (arm) for each pair, and
    whether the paper's Fig. 11 remark holds: H1 and H2 club motions almost the same (max beta
    difference below a third of H1-H3's) while H3's differs.
    """
    t = np.arange(0.0, min(results[g].impact_time for g in GOLFERS), dt)
    beta = {g: np.degrees(np.interp(t, results[g].t, results[g].beta)) for g in GOLFERS}
    theta = {g: np.degrees(np.interp(t, results[g].t, results[g].theta)) for g in GOLFERS}
    pairs = {}
    for a, b in (("H1", "H2"), ("H1", "H3"), ("H2", "H3")):
        db, dth = beta[a] - beta[b], theta[a] - theta[b]
        pairs[f"{a}-{b}"] = {
            "club_max_deg": float(np.abs(db).max()),
            "club_rms_deg": float(np.sqrt(np.mean(db**2))),
            "arm_max_deg": float(np.abs(dth).max()),
        }
    holds = pairs["H1-H2"]["club_max_deg"] < pairs["H1-H3"]["club_max_deg"] / 3
    return {"window_s": [0.0, float(t[-1])], "pairs": pairs, "holds": bool(holds)}


def summary_rows(results: dict[str, SwingResult]) -> list[dict]:
    """The paper's summary table as rows, one per subject (:meth:`SwingResult.summary`: impact
    time, head speed, angles at impact, release, frequencies); :func:`format_table` prints them."""
    return [r.summary() for r in results.values()]


def format_table(rows: list[dict]) -> str:
    """The rows of :func:`summary_rows` as aligned text: the tip deflection both at its peak before impact and
    at impact; a swing whose wrist never rested on the stopper has no release ("no contact")."""
    head = (
        f"{'subject':8}{'impact s':>10}{'head m/s':>10}{'theta deg':>11}{'beta deg':>10}"
        f"{'release s':>11}{'peak tip mm':>13}{'impact tip mm':>15}{'w1 rad/s':>10}{'w2 rad/s':>10}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        rel = r["release_time_s"]
        lines.append(
            f"{r['subject']:8}{r['impact_time_s']:10.5f}{r['head_speed_m_s']:10.3f}"
            f"{r['theta_impact_deg']:11.2f}{r['beta_impact_deg']:10.2f}"
            f"{'no contact' if rel is None else f'{rel:.4f}':>11}{1e3 * r['peak_tip_deflection_m']:13.1f}"
            f"{1e3 * r['tip_deflection_impact_m']:15.1f}"
            f"{r['omega_rad_s'][0]:10.2f}{r['omega_rad_s'][1]:10.1f}"
        )
    return "\n".join(lines)


def head_speed_history(swing: SwingResult) -> np.ndarray:
    """The head's speed (m/s) at every saved time of a swing, from the model's head Function."""
    v = np.array(_swing_model(swing).head.map(swing.t.size)(swing.x.T, swing.p)[1])
    return np.hypot(v[0], v[1])


def tip_deflection_history(swing: SwingResult) -> np.ndarray:
    """The shaft's tip deflection ``y(L)`` (m, SPEC's sign) at every saved time of a swing."""
    return np.array(_swing_model(swing).head.map(swing.t.size)(swing.x.T, swing.p)[3]).ravel()


def _swing_model(swing: SwingResult):
    """The model a swing was simulated on, told by its parameter vector, its states checked."""
    try:
        lay = Layout.of(swing.p)
    except ValueError as exc:
        raise InputError(f"swing {swing.subject!r}: {exc}") from None
    check_state(lay, swing.x.T, f"swing {swing.subject!r}")
    return build_model(
        "hard", n_modes=lay.n_modes, stiffening=lay.stiffening, kinematics=lay.kinematics, aero=lay.aero
    )


# --------------------------------------------------------------------------------------------
# Beyond the paper (issue 12): the paper's linear shaft against centrifugal stiffening
# --------------------------------------------------------------------------------------------
def stiffened(subject: Subject) -> Subject:
    """The same subject with its club's shaft stiffened by the centrifugal tension (SPEC 1):
    ``[shaft] geometric_stiffening = true``, everything else (modes, damping) the file's."""
    return replace(subject, club=replace(subject.club, geometric_stiffening=True))


#: Columns of the paper-vs-stiffened table: (row key, heading, format).
STIFFENING_TABLE_COLUMNS = (
    ("subject", "subject", "s"),
    ("model", "model", "s"),
    ("head_speed_m_s", "head m/s", ".3f"),
    ("tip_deflection_impact_mm", "tip@impact mm", ".1f"),
    ("peak_tip_deflection_mm", "peak |tip| mm", ".1f"),
    ("beta_impact_deg", "beta@impact deg", ".2f"),
    ("tip_slope_impact_deg", "slope@impact deg", ".2f"),
    ("release_time_s", "release s", ".4f"),
    ("impact_time_s", "impact s", ".4f"),
    ("ball_speed_m_s", "ball m/s", ".2f"),
)


@dataclass(frozen=True)
class StiffeningStudy:
    """Each subject swung twice: the paper's shaft and the same shaft with centrifugal stiffening.

    ``rows``: per subject a ``paper`` row, a ``stiffened`` row and their difference (``change``,
    stiffened minus paper), keyed as :data:`STIFFENING_TABLE_COLUMNS`. ``curves[name][model]``:
    ``(t, y_tip)``, the tip deflection over time (s, m). ``results[name][model]``: the swings.
    """

    rows: list[dict]
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]
    results: dict[str, dict[str, SwingResult]]

    @property
    def labels(self) -> dict[str, str]:
        """Legend text of the two models."""
        return {"paper": "paper model (linear shaft)", "stiffened": "with centrifugal stiffening"}


def _stiffening_row(name: str, model: str, r: SwingResult) -> dict:
    s = r.summary()
    return {
        "subject": name,
        "model": model,
        "head_speed_m_s": s["head_speed_m_s"],
        "tip_deflection_impact_mm": 1e3 * s["tip_deflection_impact_m"],
        "peak_tip_deflection_mm": 1e3 * s["peak_tip_deflection_m"],
        "beta_impact_deg": s["beta_impact_deg"],
        "tip_slope_impact_deg": s["tip_slope_impact_deg"],
        "release_time_s": s["release_time_s"],
        "impact_time_s": s["impact_time_s"],
        "ball_speed_m_s": s["ball_speed_m_s"],
    }


def stiffening_study(
    names: Sequence[str] = SUBJECTS,
    paper_results: dict[str, SwingResult] | None = None,
    backend: str = "vm",
) -> StiffeningStudy:
    """Swing the named shipped subjects with the paper's shaft and with :func:`stiffened`.

    ``paper_results`` (e.g. :func:`simulate_cases`'s) are reused where given. The shipped
    subjects' clubs are the paper's (``geometric_stiffening = false``); a subject whose club is
    already stiffened is refused, since its "paper" swing would not be the paper's.
    """
    rows: list[dict] = []
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    results: dict[str, dict[str, SwingResult]] = {}
    subjects = {name: load_subject(name) for name in names}  # every one checked before any swing
    for name, subject in subjects.items():
        if subject.club.geometric_stiffening:
            raise InputError(f"{name}: its club is already stiffened; the study needs the paper's shaft")
    for name, subject in subjects.items():
        paper_run = (paper_results or {}).get(name) or simulate(subject, backend=backend)
        runs = {"paper": paper_run, "stiffened": simulate(stiffened(subject), backend=backend)}
        pair = [_stiffening_row(name, model, r) for model, r in runs.items()]
        change = {
            k: None if pair[0][k] is None or pair[1][k] is None else pair[1][k] - pair[0][k]
            for k, _, fmt in STIFFENING_TABLE_COLUMNS if fmt != "s"
        }  # fmt: skip
        rows += [*pair, {"subject": name, "model": "change", **change}]
        curves[name] = {model: (r.t, tip_deflection_history(r)) for model, r in runs.items()}
        results[name] = runs
    return StiffeningStudy(rows=rows, curves=curves, results=results)


def format_stiffening_table(rows: list[dict]) -> str:
    """The paper-vs-stiffened rows as a fixed-width text table."""
    return _fixed_width(rows, STIFFENING_TABLE_COLUMNS)


# --------------------------------------------------------------------------------------------
# Stroboscopic swing pictures
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StrobeFrames:
    """The geometry of a stroboscopic swing picture, in the swing plane (m, origin O).

    Frame ``k`` is the arm from O to ``wrist[k]``, the grip to ``grip_end[k]`` and the shaft
    through ``shaft[k]`` (grip end to head, the last point being the head). The frames before
    impact have their bending multiplied by ``bending_scale`` so that it can be seen; the last
    frame is the located impact state at true scale, so its head lies on the ball line.
    """

    times: np.ndarray
    wrist: np.ndarray
    grip_end: np.ndarray
    shaft: np.ndarray
    bending_scale: float
    impact_point: np.ndarray
    ball_angle: float

    @property
    def head(self) -> np.ndarray:
        """The head of every frame, (n, 2)."""
        return self.shaft[:, -1, :]


def strobe_frames(
    subject: Subject,
    result: SwingResult,
    every: float = 0.01,
    bending_scale: float = 5.0,
    stations: int = 25,
) -> StrobeFrames:
    """Frames every ``every`` seconds from the start of the downswing, and the impact frame.

    The frames between saved steps are interpolated linearly in the state (at 0.1 ms steps far
    below what a drawing resolves); the impact frame is ``result.impact_state`` itself.
    """
    if not (every > 0 and math.isfinite(every)):
        raise ValueError(f"every = {every!r}: the frame interval must be a positive number of seconds")
    if not (bending_scale > 0 and math.isfinite(bending_scale)):
        raise ValueError(f"bending_scale = {bending_scale!r}: must be a positive finite number")
    model = model_for(subject)
    lay = check_layout(model.layout, result.p, f"the swing drawn for subject {subject.name!r}")
    xs = np.linspace(0.0, subject.club.a3, stations)
    shape = shaft_stations(subject.club, xs)
    points = model.points.map(xs.size)
    times = np.arange(0.0, result.impact_time, every)
    states = [np.array([np.interp(t, result.t, col) for col in result.x.T]) for t in times]
    for x in states:
        x[list(lay.q)] *= bending_scale
    states.append(np.array(result.impact_state))
    wrist, grip, shaft = [], [], []
    for x in states:
        W, G, S = (np.array(v) for v in points(x, result.p, shape))
        wrist.append(W[:, 0])
        grip.append(G[:, 0])
        shaft.append(S.T)
    impact_point = np.array(model.head(result.impact_state, result.p)[0]).ravel()
    return StrobeFrames(
        times=np.append(times, result.impact_time),
        wrist=np.array(wrist),
        grip_end=np.array(grip),
        shaft=np.array(shaft),
        bending_scale=float(bending_scale),
        impact_point=impact_point,
        ball_angle=subject.swing.ball_angle,
    )


# --------------------------------------------------------------------------------------------
# Figs. 12-14: the robot emulating the golfers
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EmulationStudy:
    """The emulation runs of :data:`EMULATION_CASES` for each golfer.

    ``rows``: one per golfer and case, :func:`~golfswing_ocp.impedance.emulation_report`'s
    summary with ``golfer`` and ``case``. ``curves[golfer][case]``: that report's curves (the
    errors, the replay's errors and the runs).
    """

    robot: str
    rows: list[dict]
    curves: dict[str, dict[str, dict]]

    def errors(self, golfer: str, cases: Sequence[str]) -> dict[str, dict[str, np.ndarray]]:
        """The error curves of ``golfer`` for ``cases``, by case label."""
        return {case: self.curves[golfer][case]["errors"] for case in cases}


def emulate_cases(golfers: Sequence[str] = GOLFERS, robot: str = "R") -> EmulationStudy:
    """Run the robot ``robot`` emulating each golfer, once per loop variant of :data:`EMULATION_CASES`."""
    # imported here: python-control (under impedance) imports pyplot, which the figures of the
    # swings, and anyone importing this module for them, should not get
    from .impedance import emulation_report, load_impedance_config, with_options

    robot_subject = load_subject(robot)
    base = load_impedance_config(f"impedance_{robot}")
    rows: list[dict] = []
    curves: dict[str, dict[str, dict]] = {}
    for name in golfers:
        golfer = load_subject(name)
        curves[name] = {}
        for label, noise, options in EMULATION_CASES:
            summary, run = emulation_report(golfer, robot_subject, with_options(base, **options), noise=noise)
            rows.append({"golfer": name, "case": label, **summary})
            curves[name][label] = run
    return EmulationStudy(robot=robot_subject.name, rows=rows, curves=curves)


def format_emulation_table(rows: list[dict]) -> str:
    """The emulation rows as a fixed-width text table."""
    return _fixed_width(rows, EMULATION_TABLE_COLUMNS)


def _fixed_width(rows: list[dict], columns: tuple[tuple[str, str, str], ...]) -> str:
    cells = [["-" if row[key] is None else format(row[key], fmt) for key, _, fmt in columns] for row in rows]
    heads = [head for _, head, _ in columns]
    widths = [max(len(c) for c in col) for col in zip(heads, *cells, strict=True)]
    return "\n".join(
        "  ".join(c.rjust(w) for c, w in zip(line, widths, strict=True)) for line in [heads, *cells]
    )
