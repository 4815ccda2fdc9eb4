"""The real-time target: its problem file (``problems/codegen_<robot>.toml``) and the C loop's codes.

The channels, stop reasons, fault kinds and log columns here are the C harness's own
(``csrc/``: ``enum gs_channel``, ``enum gs_reason``, ``enum gs_fault_kind``, SPEC 6); the safety
envelope's thresholds and the run's length and deadline are read from the target file, strictly.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from ..impedance import ImpedanceConfig, load_impedance_config
from ..params import ProblemFileError, Subject, TableReader, line_of, open_problem, problems_dir

__all__ = [
    "CHANNELS",
    "CLEAN_ENDS",
    "FAULT_KINDS",
    "LOG_COLUMNS",
    "MAX_RUN_S",
    "REASONS",
    "REASON_MEANINGS",
    "STUCK_CHANNELS",
    "CodegenConfig",
    "SafetyConfig",
    "check_kinds",
    "load_codegen_config",
    "robot_codegen_config",
    "swing_cost",
]

#: Sample channels of the hardware interface, in the order of ``enum gs_channel``.
CHANNELS = ("theta_counts", "beta_counts", "Fn", "TX", "TY", "tau1")
#: Why the controller stopped commanding, as ``enum gs_reason`` codes them: ``swing_complete``
#: and ``short_run`` end a run without a fault, codes 1-7 are safe stops.
REASONS = {
    "swing_complete": 0,
    "sensor_nan": 1,
    "sensor_range": 2,
    "encoder_jump": 3,
    "sensor_stuck": 4,
    "command_limit": 5,
    "deadline_streak": 6,
    "hw_error": 7,
    "short_run": 8,
}
#: Reasons that end a run without a fault (``gs_sil`` exits 0); every other one is a safe stop.
CLEAN_ENDS = ("swing_complete", "short_run")
#: Injectable sensor faults of the software-in-the-loop backend (``enum gs_fault_kind``).
FAULT_KINDS = {"nan": 1, "offset": 2, "stuck": 3, "io_error": 4}
#: Columns of the C loop's golfswing-log/1 file (SPEC 6).
LOG_COLUMNS = ("t", "theta", "beta", "tau1", "omega_ref", "Fn", "TX", "TY")
#: Channels whose stuck value the envelope detects (a live one always changes under motion;
#: the load cell legitimately reads exactly 0 N while the club is off the stopper).
STUCK_CHANNELS = ("theta_counts", "TX", "TY")
#: The longest run ``gs_sil`` takes: an hour's real-time check at the loop's rate. Each tick
#: costs 24 bytes of timing arrays (86 MB at 1 kHz); the log rows are the swing's only.
MAX_RUN_S = 3600.0
# What a swing costs a tick: its torque-table entry (a double), its log row (gs_row: the tick and
# 7 doubles) and the table entry's text in gs_tables.c (a round-trip double and ", ").
_TABLE_BYTES_PER_TICK, _ROW_BYTES, _TABLE_TEXT_PER_TICK = 8, 64, 24

#: What each stop reason of :data:`REASONS` means (the generated README's table).
REASON_MEANINGS = {
    "swing_complete": "the controller ran the whole swing (run.duration_s); then command 0 with the brake to "
    "the end of the run",
    "sensor_nan": "a channel read NaN or infinity",
    "sensor_range": "a channel left its range (safety.*_min/_max)",
    "encoder_jump": "a counter changed faster than the robot can move (safety.max_*_rate_rad_s)",
    "sensor_stuck": "the resolver, TX or TY bit-identical for safety.stuck_ticks samples under a command",
    "command_limit": "the controller's command beyond safety.omega_ref_max_rad_s (or NaN)",
    "deadline_streak": "deadline.max_missed_streak commands in a row later than deadline.deadline_us",
    "hw_error": "a hardware-interface function reported an I/O error",
    "short_run": "the run's ticks (--ticks) ended before the swing did; no fault, but no whole swing",
}



@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the safety envelope (SI units, radians); see ``problems/codegen_R.toml``."""

    theta_min: float
    theta_max: float
    beta_min: float
    beta_max: float
    fn_min: float
    fn_max: float
    force_max: float
    tau1_max: float
    max_arm_rate: float
    max_club_rate: float
    stuck_ticks: int
    stuck_min_command: float
    omega_ref_max: float


@dataclass(frozen=True)
class CodegenConfig:
    """The real-time target: run length, deadline, safety envelope, and the impedance settings.

    ``notes`` maps each key (``'safety.theta_min_deg'``) to ``(line, comment)`` of the file, so
    that the generated header cites the source of every threshold.
    """

    robot: str
    impedance: ImpedanceConfig
    duration_s: float
    deadline_s: float
    max_missed_streak: int
    safety: SafetyConfig
    source: Path
    notes: dict[str, tuple[int | None, str]] = field(default_factory=dict, compare=False)

    @property
    def run_ticks(self) -> int:
        """Ticks of a run of ``duration_s``."""
        return int(math.ceil(self.duration_s * self.impedance.sensors.sample_rate_hz - 1e-9))


def _read_safety(r: TableReader) -> SafetyConfig:
    deg = {k: math.radians(r.number(f"{k}_deg")) for k in ("theta_min", "theta_max", "beta_min", "beta_max")}
    s = SafetyConfig(
        **deg,
        fn_min=r.number("fn_min_n"),
        fn_max=r.number("fn_max_n", positive=True),
        force_max=r.number("force_max_n", positive=True),
        tau1_max=r.number("tau1_max_n_m", positive=True),
        max_arm_rate=r.number("max_arm_rate_rad_s", positive=True),
        max_club_rate=r.number("max_club_rate_rad_s", positive=True),
        stuck_ticks=r.integer("stuck_ticks"),
        stuck_min_command=r.number("stuck_min_command_rad_s", positive=True),
        omega_ref_max=r.number("omega_ref_max_rad_s", positive=True),
    )
    for lo, hi in (("theta_min", "theta_max"), ("beta_min", "beta_max")):
        if getattr(s, lo) >= getattr(s, hi):
            raise r.error(f"{hi}_deg", f"must be above {lo}_deg")
    if s.fn_min >= s.fn_max:
        raise r.error("fn_max_n", "must be above fn_min_n")
    r.finish()
    return s


def _notes(path: Path, text: str) -> dict[str, tuple[int | None, str]]:
    """Every ``key = value  # comment`` of the file, keyed ``table.key``, with its line."""
    out, table = {}, ""
    for i, line in enumerate(text.splitlines(), start=1):
        head = re.match(r"\s*\[([^\]]+)\]", line)
        if head:
            table = head.group(1).strip()
            continue
        m = re.match(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*=[^#]*(?:#\s*(.*))?$", line)
        if m:
            key = f"{table}.{m.group(1)}" if table else m.group(1)
            out[key] = (i, (m.group(2) or "").strip())
    return out


def swing_cost(duration_s: float, rate_hz: float, *, rows: bool = True) -> str:
    """Why a swing (or a torque table, without ``rows``) of ``duration_s`` is refused: what its
    tables would take, and the bound."""
    ticks = duration_s * rate_hz

    def size(n: float) -> str:
        return f"{n / 2**40:.3g} TiB" if n >= 2**40 else f"{n / 2**30:.3g} GiB"

    cost = [
        f"its torque table would take {size(ticks * _TABLE_BYTES_PER_TICK)} of memory "
        f"({_TABLE_BYTES_PER_TICK} bytes a tick) and {size(ticks * _TABLE_TEXT_PER_TICK)} of C in gs_tables.c"
    ]
    if rows:
        cost.append(f"gs_sil's log rows {size(ticks * _ROW_BYTES)} ({_ROW_BYTES} bytes a tick)")
    return (
        f"{duration_s:g} s is {ticks:.3g} ticks at {rate_hz:g} Hz: {', '.join(cost)}; it must fit in "
        f"the longest run gs_sil takes, codegen.MAX_RUN_S = {MAX_RUN_S:g} s (raise that constant for a "
        "longer one)"
    )


def load_codegen_config(path_or_name: str | Path) -> CodegenConfig:
    """Read a real-time target file by name (``'codegen_R'``) or path, strictly.

    Raises
    ------
    ProblemFileError : a missing, unknown or malformed key, an empty range, a deadline beyond
        the period, a torque-monitor range that the driver's own limit would trip, or a swing
        (``run.duration_s``) longer than the longest run, :data:`MAX_RUN_S`.
    """
    top = open_problem(path_or_name, "a codegen target file")
    path, text = top.path, top.text
    robot = top.string("robot")
    impedance = load_impedance_config(top.string("impedance"))
    if impedance.robot != robot:
        raise top.error("impedance", f"that file is for robot {impedance.robot!r}, this one for {robot!r}")
    run = top.sub("run")
    duration = run.number("duration_s", positive=True)
    if duration > MAX_RUN_S:
        raise run.error("duration_s", swing_cost(duration, impedance.sensors.sample_rate_hz))
    dl = top.sub("deadline")
    deadline = dl.number("deadline_us", positive=True) * 1e-6
    if deadline > impedance.sensors.sample_time:
        raise dl.error(
            "deadline_us", f"must not exceed the period ({impedance.sensors.sample_time * 1e6:g} us)"
        )
    streak = dl.integer("max_missed_streak")
    safety = _read_safety(top.sub("safety"))
    if safety.tau1_max < impedance.driver.torque_limit:
        raise ProblemFileError(
            path, "safety.tau1_max_n_m",
            f"{safety.tau1_max} N m is below the driver's torque limit {impedance.driver.torque_limit} N m "
            f"({impedance.source}): every saturated tick would stop the robot",
            line_of(text, "safety", "tau1_max_n_m"),
        )  # fmt: skip
    for r in (run, dl, top):
        r.finish()
    return CodegenConfig(robot, impedance, duration, deadline, streak, safety, path, _notes(path, text))


def robot_codegen_config(robot: Subject) -> CodegenConfig:
    """The shipped real-time target of ``robot``: ``problems/codegen_<robot>.toml``.

    Raises
    ------
    InputError : ``robot`` is no robot, or has no shipped target file (then the message lists
        the shipped ones and says to give a file).
    """
    check_kinds(None, robot)
    name = f"codegen_{robot.name}"
    if not (problems_dir() / f"{name}.toml").is_file():
        shipped = sorted(q.stem for q in problems_dir().glob("codegen_*.toml"))
        raise InputError(
            f"robot {robot.name} has no real-time target file {name}.toml (shipped: {', '.join(shipped)}); "
            "give one (the CLI's --config FILE, generate(..., config=))"
        )
    return load_codegen_config(name)


def check_kinds(golfer: Subject | None, robot: Subject) -> None:
    """The golfer is a golfer and the robot a robot: swapped or doubled subjects are bad input, named
    as such (not a missing ``codegen_<golfer>.toml``, nor a project for a robot emulating a robot)."""
    if robot.kind != "robot":
        raise InputError(
            f"{robot.name} is a {robot.kind}, not a robot: give a robot as the robot (the CLI's --robot, "
            "default R), the golfer it emulates as the golfer"
        )
    if golfer is not None and golfer.kind != "golfer":
        raise InputError(
            f"{golfer.name} is a {golfer.kind}, not a golfer: give a golfer (H1, H2, H3) to emulate"
        )
