"""The impedance controller as C: a 1 kHz real-time loop and its software-in-the-loop twin.

:func:`generate` writes a self-contained C project into a directory:

- ``gs_generated.c/.h``: CasADi's C code of five Functions, exactly the ones the Python closed
  loop (:func:`~golfswing_ocp.impedance.tick_function`) is composed of: the controller step
  and its init (:func:`~golfswing_ocp.impedance.build_controller`), the sensor laws (counts of
  a plant state, angles of counts; :mod:`.sensors`) and, for software in the loop only, one
  controller period of the plant (:func:`~golfswing_ocp.impedance.plant_period_function`:
  the driver's PI loop and ``n`` RK4 steps of the model graph, with force sampling);
- ``gs_config.h`` and ``gs_tables.c``: the numbers of this golfer, robot and problem file;
- the hand-written harness (package data ``csrc/``): the periodic loop with its safety
  envelope (``gs_loop.c``), the hardware interface (``gs_hw.h``), the software-in-the-loop
  backend (``gs_sil.c``), the log writer (``gs_log.c``), the program ``gs_sil``
  (``gs_main.c``) and the step benchmark ``gs_bench`` (``gs_bench.c``);
- a ``Makefile`` for the system C compiler (``-O3``, warnings on, ``-Werror`` on the harness;
  ``make sanitize``: ``gs_sil_san`` under AddressSanitizer and UndefinedBehaviorSanitizer);
- a ``README.md``: the files, how to build and run, what is baked in and what is passed as a
  parameter vector (and why), what a robot's hardware interface implements, the stop reasons;
- a marker (:data:`MARKER`) listing those files with their hashes: :func:`generate` writes only
  into a new or empty folder or one it wrote (unless forced), regenerating removes the earlier
  files, programs and objects, and a file edited since it was written is kept and the
  generation refused (unless forced).

What is baked in, and what is a parameter vector:

- the controller has every number baked in: the golfer's arm (J1h, a1 = L1h, f_gh from its
  mass and the plane's gravity), its wrist damping (the friction compensation), the robot's
  sensor body ms and arm length L1r, the lever arm b, the counts per revolution, the encoder
  zero and the Kalman gain. On the robot's PC the controller is a certified artefact of one
  golfer on one robot, regenerated per golfer; constants let the compiler fold them (57
  operations) and leave no parameter vector for an operator to get wrong. Only its sample
  time is an input (the CasADi Function's signature), and the harness passes the period the
  Kalman gain was designed for (``GS_TS``);
- the golfer's torque profile tau1h is a table of its values at the ticks (``gs_tables.c``);
- the plant (software in the loop only) takes the model's parameter vector ``p``
  (:attr:`~golfswing_ocp.model.Layout.param_names`) as an input, as ``model.step`` does: one build
  serves every robot variant (an identified damping, another EI) without regenerating; the
  robot's own vector and start state are baked as defaults (``gs_robot_p``, ``gs_robot_x0``).
  The driver's gains and torque limit and the plant step are baked into the plant period;
- the safety envelope's thresholds are defaults from ``problems/codegen_<robot>.toml`` in
  ``gs_config.h``; the software-in-the-loop entry point accepts others (tests).

The build's shared library ``libgs_sil.so`` is loaded from Python for tests: the controller
through ``casadi.external`` (:func:`compiled_controller`), the whole loop through ctypes
(:class:`SilLibrary`). The C is compiled as ISO C11 with ``-ffp-contract=off`` so that it
computes what CasADi's virtual machine computes, operation for operation.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from .cbuild import (
    CFLAGS,
    CompilerMissing,
    announce,
    cache_dir,
    entry_lock,
    entry_valid,
    estimate_s,
    find_compiler,
    record_entry,
    toolchain_key,
)
from .errors import InputError
from .impedance import (
    CONTROLLER_STATE,
    EmulationResult,
    ImpedanceConfig,
    build_controller,
    check_velocity_loop,
    load_impedance_config,
    plant_period_function,
)
from .model import PAPER_LAYOUT, Layout, check_layout, paper_model, parameter_vector
from .params import ProblemFileError, Subject, TableReader, find_problem, line_of, problems_dir, read_toml
from .sensors import SensorConfig, sensor_functions
from .simulate import initial_state

__all__ = [
    "CHANNELS",
    "FAULT_KINDS",
    "HARNESS_FILES",
    "LOG_COLUMNS",
    "REASONS",
    "REASON_MEANINGS",
    "Build",
    "CLEAN_ENDS",
    "MARKER",
    "MAX_RUN_S",
    "CodegenConfig",
    "Fault",
    "GeneratedCode",
    "SafetyConfig",
    "SilLibrary",
    "SilRun",
    "angle_quantiser",
    "build",
    "cached_build",
    "check_project_dir",
    "compiled_controller",
    "emulation_log_columns",
    "generate",
    "load_codegen_config",
    "robot_codegen_config",
]

#: The hand-written C harness shipped as package data (golfswing_ocp/csrc).
HARNESS_FILES = (
    "gs_hw.h",
    "gs_loop.h",
    "gs_loop.c",
    "gs_log.c",
    "gs_sil.h",
    "gs_sil.c",
    "gs_main.c",
    "gs_bench.c",
)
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
PRODUCTS = ("gs_sil", "gs_bench", "libgs_sil.so")
#: The sanitizer build of ``gs_sil`` (``make sanitize``): AddressSanitizer (with its leak checker)
#: and UndefinedBehaviorSanitizer, every finding fatal.
SANITIZED_PRODUCTS = ("gs_sil_san",)
#: The longest run ``gs_sil`` takes: an hour's real-time check at the loop's rate. Each tick
#: costs 24 bytes of timing arrays (86 MB at 1 kHz); the log rows are the swing's only.
MAX_RUN_S = 3600.0
# What a swing costs a tick: its torque-table entry (a double), its log row (gs_row: the tick and
# 7 doubles) and the table entry's text in gs_tables.c (a round-trip double and ", ").
_TABLE_BYTES_PER_TICK, _ROW_BYTES, _TABLE_TEXT_PER_TICK = 8, 64, 24
#: The file by which ``generate`` knows a folder as its own: the files it wrote there, one a line,
#: each after the SHA-256 of what it wrote (``sha256sum`` format), so that a file edited since is
#: kept and named instead of replaced.
MARKER = ".golfswing_codegen"
_MARKER_HEAD = "# golfswing codegen project: the files it wrote here. Regenerating replaces them."
#: Every file ``generate`` writes besides its marker, in the marker's order.
_GENERATED = ("gs_generated.c", "gs_generated.h", "gs_config.h", "gs_tables.c", "Makefile", "README.md",
              *HARNESS_FILES)  # fmt: skip


# --------------------------------------------------------------------------------------------
# The problem file (problems/codegen_<robot>.toml)
# --------------------------------------------------------------------------------------------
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


def _swing_cost(duration_s: float, rate_hz: float, *, rows: bool = True) -> str:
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
    path = find_problem(path_or_name)
    text, data = read_toml(path)
    top = TableReader(path, text, data)
    robot = top.string("robot")
    impedance = load_impedance_config(top.string("impedance"))
    if impedance.robot != robot:
        raise top.error("impedance", f"that file is for robot {impedance.robot!r}, this one for {robot!r}")
    run = top.sub("run")
    duration = run.number("duration_s", positive=True)
    if duration > MAX_RUN_S:
        raise run.error("duration_s", _swing_cost(duration, impedance.sensors.sample_rate_hz))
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
    _check_kinds(None, robot)
    name = f"codegen_{robot.name}"
    if not (problems_dir() / f"{name}.toml").is_file():
        shipped = sorted(q.stem for q in problems_dir().glob("codegen_*.toml"))
        raise InputError(
            f"robot {robot.name} has no real-time target file {name}.toml (shipped: {', '.join(shipped)}); "
            "give one (the CLI's --config FILE, generate(..., config=))"
        )
    return load_codegen_config(name)


# --------------------------------------------------------------------------------------------
# Generating the C project
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GeneratedCode:
    """A generated C project: its directory, files and the names of the generated Functions."""

    directory: Path
    files: tuple[str, ...]
    step_name: str
    init_name: str
    plant_name: str
    golfer: str
    robot: str
    run_ticks: int
    baked: tuple[str, ...]
    parameters: tuple[str, ...]
    #: the plant model's layout (GS_NX states, GS_NP parameters)
    layout: Layout = PAPER_LAYOUT


def _c(v: float) -> str:
    """A C double literal that round-trips ``v``."""
    if not math.isfinite(v):
        raise ValueError(f"cannot bake a non-finite number into C: {v}")
    text = repr(float(v))
    return text if any(ch in text for ch in ".en") else text + ".0"


def _c_array(values: Sequence[float]) -> str:
    return "{" + ", ".join(_c(v) for v in values) + "}"


def _cite(cfg: CodegenConfig, key: str) -> str:
    line, comment = cfg.notes.get(key, (None, ""))
    where = f"{cfg.source.name}:{line}" if line else cfg.source.name
    return f"/* {key} ({where}){': ' + comment if comment else ''} */"


def _layout(robot: Subject) -> Layout:
    """The robot's plant layout, told by its parameter vector."""
    return Layout.of(parameter_vector(robot))


def _functions(golfer: Subject, robot: Subject, imp: ImpedanceConfig) -> dict[str, ca.Function]:
    controller = build_controller(golfer, robot, imp)
    sf = sensor_functions(imp.sensors, _layout(robot))
    fns = {
        "step": controller.step,
        "init": controller.init,
        "counts": sf.counts,
        "angles": sf.angles,
        "plant": plant_period_function(imp, robot),
    }
    for fn in fns.values():
        if not fn.name().isidentifier():
            raise InputError(
                f"the Function name {fn.name()!r} is no C identifier (rename the golfer or robot)"
            )
    return fns


def _limits_lines(cfg: CodegenConfig) -> list[str]:
    s, sens = cfg.safety, cfg.impedance.sensors
    nr, ne = sens.resolver_counts_per_rev, sens.encoder_counts_per_rev
    per_rad_r, per_rad_e = nr / (2 * math.pi), ne / (2 * math.pi)
    ch_min = (s.theta_min * per_rad_r, (s.beta_min - sens.encoder_zero) * per_rad_e, s.fn_min,
              -s.force_max, -s.force_max, -s.tau1_max)  # fmt: skip
    ch_max = (s.theta_max * per_rad_r, (s.beta_max - sens.encoder_zero) * per_rad_e, s.fn_max,
              s.force_max, s.force_max, s.tau1_max)  # fmt: skip
    step = (
        s.max_arm_rate * sens.sample_time * per_rad_r,
        s.max_club_rate * sens.sample_time * per_rad_e,
        0,
        0,
        0,
        0,
    )
    mask = sum(1 << CHANNELS.index(c) for c in STUCK_CHANNELS)
    ranges = ("theta_min_deg", "theta_max_deg", "beta_min_deg", "beta_max_deg", "fn_min_n", "fn_max_n",
              "force_max_n", "tau1_max_n_m")  # fmt: skip
    keys = ["safety." + k for k in ranges]
    return [
        "/* ---- safety envelope (channels: " + ", ".join(CHANNELS) + "; counts, N, N m) ---- */",
        *(_cite(cfg, k) for k in keys),
        f"#define GS_CH_MIN {_c_array(ch_min)}",
        f"#define GS_CH_MAX {_c_array(ch_max)}",
        _cite(cfg, "safety.max_arm_rate_rad_s"),
        _cite(cfg, "safety.max_club_rate_rad_s"),
        "/* encoder jump: the largest count change per tick of each counter (0: not checked) */",
        f"#define GS_CH_MAX_STEP {_c_array(step)}",
        _cite(cfg, "safety.stuck_ticks"),
        _cite(cfg, "safety.stuck_min_command_rad_s"),
        f"#define GS_STUCK_MASK {mask} /* {', '.join(STUCK_CHANNELS)} */",
        f"#define GS_STUCK_TICKS {s.stuck_ticks}",
        f"#define GS_STUCK_MIN_COMMAND {_c(s.stuck_min_command)}",
        _cite(cfg, "safety.omega_ref_max_rad_s"),
        f"#define GS_OMEGA_REF_MAX {_c(s.omega_ref_max)}",
        _cite(cfg, "deadline.deadline_us"),
        f"#define GS_DEADLINE_NS {round(cfg.deadline_s * 1e9)}",
        _cite(cfg, "deadline.max_missed_streak"),
        f"#define GS_MAX_MISSED_STREAK {cfg.max_missed_streak}",
    ]


def _config_header(golfer: Subject, robot: Subject, cfg: CodegenConfig, fns: dict[str, ca.Function]) -> str:
    imp, sens = cfg.impedance, cfg.impedance.sensors
    period_ns = sens.sample_time * 1e9
    if abs(period_ns - round(period_ns)) > 1e-6:
        raise ProblemFileError(
            imp.source or "<impedance>", "sensors.sample_rate_hz", "the period is no whole ns"
        )
    max_ticks = math.floor(MAX_RUN_S * sens.sample_rate_hz)
    lines = [
        f"/* Generated by `golfswing codegen {golfer.name} --robot {robot.name}` from {cfg.source.name} and "
        f"{Path(imp.source or '').name}. Do not edit: regenerate. */",
        "/* Every number below is baked in (a constant); run-time inputs are the plant's parameter vector",
        " * p (software in the loop only) and the safety limits gs_sil_run accepts. Why: README.md. */",
        "#ifndef GS_CONFIG_H",
        "#define GS_CONFIG_H",
        "",
        f"#define GS_TS {_c(sens.sample_time)} /* s: the period the Kalman gain was designed for */",
        f"#define GS_PERIOD_NS {round(period_ns)}",
        f'#define GS_SAMPLE_RATE_HZ_TEXT "{sens.sample_rate_hz!r}"',
        _cite(cfg, "run.duration_s"),
        f"#define GS_RUN_TICKS {cfg.run_ticks} /* the swing: the controller's ticks */",
        f"/* the longest run gs_sil takes: codegen.MAX_RUN_S = {MAX_RUN_S:g} s (24 bytes a tick) */",
        f"#define GS_MAX_TICKS {max_ticks}",
        f"#define GS_NX {_layout(robot).nx}",
        f"#define GS_NZ {len(CONTROLLER_STATE)} /* {', '.join(CONTROLLER_STATE)} */",
        f"#define GS_NP {_layout(robot).n_params}",
        "",
        "/* ---- the generated Functions (gs_generated.h) ---- */",
    ]
    for tag, key in (("CTRL_STEP", "step"), ("CTRL_INIT", "init"), ("COUNTS", "counts"), ("ANGLES", "angles"),
                     ("PLANT", "plant")):  # fmt: skip
        name = fns[key].name()
        macro = {"COUNTS": "GS_SENSOR_COUNTS", "ANGLES": "GS_SENSOR_ANGLES", "PLANT": "GS_PLANT_PERIOD"}.get(
            tag, f"GS_{tag}"
        )
        lines.append(f"#define {macro} {name}")
        lines += [f"#define GS_{tag}_SZ_{s} {name}_SZ_{s}" for s in ("ARG", "RES", "IW", "W")]
    lines += [
        f'#define GS_CTRL_STEP_NAME "{fns["step"].name()}"',
        "",
        "/* ---- log metadata (SPEC 6) ---- */",
        f'#define GS_SUBJECT "{robot.name}"',
        f'#define GS_GOLFER "{golfer.name}"',
        f'#define GS_CLUB "{robot.club.name}"',
        f'#define GS_B_M_TEXT "{sens.lever_arm_b_m!r}"',
        f'#define GS_MS_KG_TEXT "{robot.club.ms!r}"',
        f"#define GS_THETA_COUNTS_PER_REV {sens.resolver_counts_per_rev}",
        f"#define GS_BETA_COUNTS_PER_REV {sens.encoder_counts_per_rev}",
        f'#define GS_FORCE_SAMPLING "{sens.force_sampling}" /* the SIL plant period\'s force samples */',
        "/* what the generated sensor_counts does, found by evaluating it (codegen.angle_quantiser) */",
        f'#define GS_SIL_ANGLE_QUANTISER "{angle_quantiser(sens)}"',
        "",
        *_limits_lines(cfg),
        "",
        "/* ---- tables (gs_tables.c) ---- */",
        "#define GS_TORQUE_TABLE_LEN " + str(_torque_ticks(golfer, sens.sample_time, cfg.run_ticks)),
        "extern const double gs_torque_table[GS_TORQUE_TABLE_LEN]; /* tau1h at tick k (N m) */",
        "extern const double gs_robot_p[GS_NP]; /* the plant's model parameter vector */",
        "extern const double gs_robot_x0[GS_NX]; /* the plant's start state */",
        "",
        "#endif /* GS_CONFIG_H */",
    ]
    return "\n".join(lines) + "\n"


def angle_quantiser(sensors: SensorConfig) -> str:
    """What the sensor law's angle counters do, read off the law itself: ``'floor'`` or ``'round'``.

    The counts of angles a quarter and three quarters of a count above a count's edge, and a
    quarter below it, are (0, 0, -1) under floor and (0, 1, 0) under round, on both counters.
    This is the value of the C loop's ``angle_quantiser`` log key (SPEC 6): it states what the
    generated ``sensor_counts`` computes, not what a docstring says it does.

    Raises
    ------
    RuntimeError : the law is neither (a counter this function does not know).
    """
    # the counters read theta and beta only, so any layout's law tells the same: the paper's
    lay = PAPER_LAYOUT
    counts = sensor_functions(sensors, lay).counts
    per_count = (2 * math.pi / sensors.resolver_counts_per_rev, 2 * math.pi / sensors.encoder_counts_per_rev)
    seen = []
    for frac in (0.25, 0.75, -0.25):
        x = np.zeros(lay.nx)
        x[lay.theta] = (7 + frac) * per_count[0]
        x[lay.beta] = sensors.encoder_zero + (7 + frac) * per_count[1]
        seen.append(tuple(round(float(c)) - 7 for c in counts(x)))
    for name, want in (("floor", (0, 0, -1)), ("round", (0, 1, 0))):
        if seen == [(w, w) for w in want]:
            return name
    raise RuntimeError(f"the sensor law's counters are neither floor nor round: {seen}")


def _torque_ticks(golfer: Subject, Ts: float, run_ticks: int) -> int:
    """Ticks of the torque table: the run, or to the profile's end if that is later."""
    return max(run_ticks, int(math.ceil(golfer.torque.fall_end / Ts)) + 1)


def _check_torque_table(golfer: Subject, cfg: CodegenConfig) -> None:
    """A torque profile that ends after the longest run would make a table of that length (a
    golfer's ``fall_end_s = 1e7`` is 1e10 ticks): refuse it before any work, with its cost."""
    rate = cfg.impedance.sensors.sample_rate_hz
    if _torque_ticks(golfer, 1.0 / rate, cfg.run_ticks) > math.floor(MAX_RUN_S * rate) + 1:
        where, line = golfer.source or golfer.name, None
        if golfer.source is not None:
            try:
                line = line_of(Path(golfer.source).read_text(encoding="utf-8"), "torque", "fall_end_s")
            except (OSError, UnicodeDecodeError):  # its file gone since: the key still says where
                pass
        end = golfer.torque.fall_end
        why = f"golfer {golfer.name}'s torque profile ends at {end:g} s; codegen tables it to its end: "
        raise ProblemFileError(where, "torque.fall_end_s", why + _swing_cost(end, rate, rows=False), line)


def _tables_source(golfer: Subject, robot: Subject, cfg: CodegenConfig) -> str:
    Ts = cfg.impedance.sensors.sample_time
    n = _torque_ticks(golfer, Ts, cfg.run_ticks)
    torque = np.asarray(golfer.torque(Ts * np.arange(n)), dtype=float)  # as impedance.emulate samples it
    if torque[-1] != 0.0:
        raise InputError(f"golfer {golfer.name}: the torque table must end at the profile's end (0 N m)")
    p = parameter_vector(robot)
    lay = Layout.of(p)
    rows = [", ".join(_c(v) for v in torque[i : i + 6]) for i in range(0, n, 6)]
    return "\n".join([
        f"/* Generated by golfswing codegen: golfer {golfer.name}, robot {robot.name}. Do not edit. */",
        '#include "gs_config.h"',
        "",
        f"/* golfer {golfer.name}'s shoulder torque at t = k Ts; past the end it is 0 */",
        "const double gs_torque_table[GS_TORQUE_TABLE_LEN] = {",
        *(f"    {r}," for r in rows),
        "};",
        "",
        "/* parameter_vector(robot), in model.param_names order: " + ", ".join(lay.param_names) + " */",
        f"const double gs_robot_p[GS_NP] = {_c_array(p)};",
        "",
        f"/* initial_state(robot): {', '.join(lay.state_names[: lay.nq])} and their rates */",
        f"const double gs_robot_x0[GS_NX] = {_c_array(initial_state(robot))};",
        "",
    ])  # fmt: skip


def _makefile(golfer: Subject, robot: Subject, cc: str) -> str:
    opt = " ".join(f for f in CFLAGS if f not in ("-fPIC", "-shared"))  # cbuild's optimisation flags
    objs = "gs_generated.o gs_tables.o gs_loop.o gs_log.o gs_sil.o"
    headers = "gs_config.h gs_generated.h gs_hw.h gs_loop.h gs_sil.h"
    return f"""# Generated by `golfswing codegen {golfer.name} --robot {robot.name}`: the system C compiler.
CC = {cc}
# ISO C11 without FMA contraction: the compiled Functions compute what CasADi's VM computes.
STD = -std=c11 -ffp-contract=off
OPT = {opt}
WARN = -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wno-sign-conversion
# The hand-written harness must build warning-free; `make WERROR=` for a compiler whose set differs.
WERROR = -Werror
CFLAGS = $(STD) $(OPT) $(WARN) $(WERROR) -fPIC
# CasADi's generated functions share one signature; some leave its work arguments unused.
GEN_CFLAGS = $(STD) $(OPT) -Wall -Wextra -Wno-unused-parameter -fPIC
LDLIBS = -lm

OBJS = {objs}

all: {" ".join(PRODUCTS)}

gs_generated.o: gs_generated.c gs_generated.h
\t$(CC) $(GEN_CFLAGS) -c gs_generated.c -o $@

%.o: %.c {headers}
\t$(CC) $(CFLAGS) -c $< -o $@

gs_sil: gs_main.o $(OBJS)
\t$(CC) $(CFLAGS) gs_main.o $(OBJS) -o $@ $(LDLIBS)

gs_bench: gs_bench.o $(OBJS)
\t$(CC) $(CFLAGS) gs_bench.o $(OBJS) -o $@ $(LDLIBS)

libgs_sil.so: $(OBJS)
\t$(CC) -shared $(CFLAGS) $(OBJS) -o $@ $(LDLIBS)

# `make sanitize`: gs_sil_san, gs_sil under AddressSanitizer (leaks included) and
# UndefinedBehaviorSanitizer, every finding fatal; its objects are *.san.o beside the others.
SAN = -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g
SAN_OBJS = $(OBJS:.o=.san.o)

sanitize: {" ".join(SANITIZED_PRODUCTS)}

# -O0: the generated Functions are long straight-line code, slow to optimise under sanitizers
gs_generated.san.o: gs_generated.c gs_generated.h
\t$(CC) $(STD) -O0 $(SAN) -Wall -Wextra -Wno-unused-parameter -c gs_generated.c -o $@

%.san.o: %.c {headers}
\t$(CC) $(STD) -O1 $(SAN) $(WARN) $(WERROR) -c $< -o $@

gs_sil_san: gs_main.san.o $(SAN_OBJS)
\t$(CC) $(SAN) gs_main.san.o $(SAN_OBJS) -o $@ $(LDLIBS)

clean:
\trm -f *.o {" ".join(PRODUCTS + SANITIZED_PRODUCTS)}

.PHONY: all sanitize clean
"""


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


Explained = tuple[tuple[str, str], ...]  # (what, why) pairs


def _baked_and_parameters(golfer: Subject, robot: Subject, cfg: CodegenConfig) -> tuple[Explained, Explained]:
    """What the generated C has as constants and what it takes at run time, each with its reason."""
    baked = (
        (
            f"controller: golfer {golfer.name}'s J1h, a1 and f_gh, its wrist damping c; "
            f"robot {robot.name}'s ms and L1r; b, counts per rev, encoder zero, Kalman gain",
            "the controller is a certified artefact of one golfer on one robot, regenerated per golfer and "
            "proven equal to the casadi Function; constants fold at compile time and leave no parameter "
            "vector for an operator to get wrong on the robot's PC",
        ),
        (
            f"golfer {golfer.name}'s torque profile as a table at the ticks",
            "the loop looks up tau1h[k]: no profile law (or its parameters) to evaluate in real time",
        ),
        (
            "plant period: driver PI gains, torque limit, anti-windup, plant step, force sampling",
            "software in the loop only; they are the driver's settings of "
            f"{Path(cfg.impedance.source or '').name} the controller was designed against",
        ),
        (
            f"safety thresholds of {cfg.source.name} (defaults; the SIL entry point takes others)",
            "the envelope of the real loop is fixed at build time, cited line by line in gs_config.h; "
            "tests replace them through gs_sil_run to reach each stop",
        ),
    )
    parameters = (
        (
            "controller input Ts: the Function's signature; the harness passes GS_TS",
            "the casadi Function is the one the Python closed loop runs; the Kalman gain is designed "
            "for GS_TS",
        ),
        (
            f"plant input p ({_layout(robot).n_params} model parameters, default robot {robot.name}'s)",
            "as model.step takes it: one build simulates every robot variant (an identified damping, "
            "another EI) without regenerating; the robot's own vector and start state are the defaults "
            "gs_robot_p, gs_robot_x0",
        ),
    )
    return baked, parameters


def _readme(
    golfer: Subject,
    robot: Subject,
    cfg: CodegenConfig,
    fns: dict[str, ca.Function],
    baked: Explained,
    parameters: Explained,
) -> str:
    """The generated project's README: what is in it, how to build and run, what is baked in."""
    imp, sens = cfg.impedance, cfg.impedance.sensors
    reasons = "\n".join(f"| {code} | `{name}` | {REASON_MEANINGS[name]} |" for name, code in REASONS.items())
    return f"""# Impedance controller of {robot.name} emulating {golfer.name}, as C (1 kHz)

Generated by `golfswing codegen {golfer.name} --robot {robot.name}` from `{cfg.source.name}` and
`{Path(imp.source or "").name}`. Do not edit: regenerate.

| file | what |
|---|---|
| `gs_generated.c/.h` | CasADi's C of `{fns["step"].name()}` (the controller step, \
{fns["step"].n_instructions()} operations) and `{fns["init"].name()}`, the sensor laws \
`{fns["counts"].name()}`/`{fns["angles"].name()}`, \
and, for software in the loop only, `{fns["plant"].name()}` (one {sens.sample_time * 1e3:g} ms period of \
the plant: driver PI loop and {fns["plant"].size2_out(5)} RK4 steps of the model graph) |
| `gs_config.h`, `gs_tables.c` | the numbers of this golfer, robot and target file, each threshold \
citing its line of `{cfg.source.name}` |
| `gs_hw.h` | the hardware interface: three functions |
| `gs_loop.c/.h` | the periodic loop (clock_nanosleep, CLOCK_MONOTONIC, TIMER_ABSTIME), safety envelope, \
deadline-miss counting; allocates nothing |
| `gs_sil.c/.h`, `gs_main.c` | the software-in-the-loop backend on the generated plant, and the \
program `gs_sil` |
| `gs_log.c` | the run's golfswing-log/1 CSV, written after the loop |
| `gs_bench.c` | `gs_bench`: the controller step timed in a tight loop |

## Build and run

    make             # gs_sil, gs_bench, libgs_sil.so: -O3, -Wall -Wextra ..., -Werror on the harness
    ./gs_sil --log swing_log.csv     # virtual clock: the {cfg.run_ticks}-tick swing as fast as it computes
    ./gs_sil --realtime --ticks 2000 --log rt_log.csv --timing timing.csv --mlock --fifo 80 \\
        --cpu $(( $(nproc --all) - 1 ))   # the last CPU: one that exists; gs_sil names those it has
    ./gs_sil --log fault.csv --fault nan:TX:200     # a sensor fault of the SIL backend: a safe stop
    ./gs_bench 2000
    make sanitize    # gs_sil_san: gs_sil under AddressSanitizer and UndefinedBehaviorSanitizer

The controller runs the swing ({cfg.run_ticks} ticks, `run.duration_s` of `{cfg.source.name}`),
then commands 0 with the brake; the loop keeps its period to the end of `--ticks` (default the
swing, at most {math.floor(MAX_RUN_S * sens.sample_rate_hz)}: {MAX_RUN_S:g} s), so that a longer run
measures the timing. `--log FILE` is required (nothing is written where you did not say), and
an existing `--log` or `--timing` file is replaced only with `--force`. `gs_sil` exits 0 when
the run ended without a fault (`swing_complete`, or `short_run` if `--ticks` ends before the
swing), 1 after a safe stop, 2 on bad usage or a failed set-up, with a message on stderr.
`{MARKER}` lists the files `golfswing codegen` wrote here with their SHA-256: it regenerates
into this folder (removing the built programs and objects first), but refuses, naming them,
files edited since (keep your changes elsewhere, or give `--force`), and refuses a non-empty
folder without it unless given `--force`.

## Baked in, and passed as a parameter vector

Baked in (constants the compiler folds):

{chr(10).join(f"- {what}. *Why:* {why}." for what, why in baked)}

Passed at run time:

{chr(10).join(f"- {what}. *Why:* {why}." for what, why in parameters)}

## On the robot

Implement the three functions of `gs_hw.h` over the robot's I/O: `read_sensors` (latch the
resolver and encoder counts, the load cell, TX and TY of the 6-D sensor averaged over the period
before the sample, and the driver's torque monitor), `write_command` (the velocity command in
rad/s, and the brake flag), `read_time_ns` (CLOCK_MONOTONIC). None of them may block, allocate or
take a lock. Then, as `gs_sil_run` in `gs_sil.c` does: allocate and touch the log rows
(`gs_row[GS_RUN_TICKS]`: the swing), `gs_limits_default`, `gs_loop_run` with `period_ns = GS_PERIOD_NS` and
`sleep_until = NULL` (the loop sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`),
`swing_ticks = GS_RUN_TICKS`, and `gs_log_write` after the run, with your counters' quantiser
(`"floor"` or `"round"`; NULL writes `angle_quantiser: unknown`). Lock memory (`mlockall`), run
under SCHED_FIFO on an isolated CPU of a PREEMPT_RT kernel, and check the wake-up latency
`gs_sil --realtime` reports there.

## Stop reasons

Codes 1-7 are safe stops: from that tick on the command is 0 with the brake flag, the
controller no longer runs, the loop keeps its period to the end of the run, and the log holds
every tick whose command was sent (its metadata: `stop_reason`, `stop_code`, `stop_tick`,
`stop_channel`, `deadline_misses`). The end of the swing does the same without a fault (code 0).

| code | reason | meaning |
|---|---|---|
{reasons}
"""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _read_marker(out: Path) -> dict[str, set[str | None]] | None:
    """What an earlier :func:`generate` recorded in ``out``'s marker: each file's name and the
    hashes of what it wrote (None for a line of an older marker, which recorded names only), or
    None if no generation marked the folder."""
    try:
        lines = (out / MARKER).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return None
    if not lines or lines[0] != _MARKER_HEAD:
        return None
    marked: dict[str, set[str | None]] = {}
    for line in lines[1:]:
        m = re.fullmatch(r"([0-9a-f]{64})  (.+)", line)
        digest, name = (m.group(1), m.group(2)) if m else (None, line)
        # plain names only: a marker cannot make generate remove anything outside its folder
        if name and name not in (".", "..") and "/" not in name and os.sep not in name:
            marked.setdefault(name, set()).add(digest)
    return marked


def _marker_text(entries: Sequence[tuple[str, str]]) -> bytes:
    return ("\n".join((_MARKER_HEAD, *(f"{digest}  {name}" for name, digest in entries))) + "\n").encode()


def _edited(out: Path, marked: Mapping[str, set[str | None]]) -> tuple[list[str], list[str]]:
    """The files of ``out`` that regenerating would replace but codegen did not write as they are:
    ``(edited, unverifiable)``. Edited: a marked file whose content matches none of its recorded
    hashes, or a file of a generated name that the marker does not list (a user's). Unverifiable:
    a marked file that an older marker recorded without a hash."""
    edited, unverifiable = [], []
    for name in sorted({*marked, *_GENERATED}):
        path = out / name
        if name == MARKER or not (path.is_file() or path.is_symlink()):
            continue  # a missing file loses nothing; regenerating writes it again
        digests = marked.get(name, set())
        if None in digests:
            unverifiable.append(name)
            continue
        try:
            digest = _sha256(path.read_bytes())
        except OSError:
            digest = ""  # unreadable (a dangling symlink): not what codegen wrote
        if digest not in digests:
            edited.append(name)
    return edited, unverifiable


def check_project_dir(out_dir: str | Path, *, force: bool = False) -> tuple[str, ...]:
    """Check, before any work, that :func:`generate` may write into ``out_dir``.

    A missing or empty folder, or one that ``generate`` wrote (it holds :data:`MARKER`) and whose
    files are still what it wrote, may be written; any other non-empty folder, and a folder of
    codegen's whose files were edited since, only with ``force`` (its files of the generated
    names are then replaced, the others kept).

    Returns
    -------
    The files an earlier generation wrote there (empty if none).

    Raises
    ------
    InputError : ``out_dir`` is a file or under one, a non-empty folder that codegen did not
        write, or a folder of codegen's whose files it would replace were edited since (each
        named; their hashes are in the marker).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory")
    if not out.is_dir():
        ancestor = next(p for p in out.absolute().parents if p.exists())
        if not ancestor.is_dir():
            raise InputError(f"{out}: cannot be created ({ancestor} is not a directory)")
        return ()
    marked = _read_marker(out)
    if marked is not None:
        edited, unverifiable = _edited(out, marked)
        if (edited or unverifiable) and not force:
            why = []
            if edited:
                why.append(f"{', '.join(edited)} changed since codegen wrote them (their content matches "
                           f"no hash in {MARKER}; edited, or not codegen's)")  # fmt: skip
            if unverifiable:
                why.append(f"{', '.join(unverifiable)} may have been edited ({MARKER} of an older codegen "
                           "records no hashes)")  # fmt: skip
            raise InputError(
                f"{out}: {'; '.join(why)}: regenerating would replace them, so they are kept and "
                "nothing is written; copy your changes elsewhere, or give --force to replace them"
            )
        return tuple(marked)
    foreign = sorted(p.name for p in out.iterdir())
    if foreign and not force:
        shown = ", ".join(foreign[:4]) + (", ..." if len(foreign) > 4 else "")
        raise InputError(
            f"{out}: the folder is not empty ({shown}) and codegen did not write it (no {MARKER}); "
            "choose a new or empty folder, or give --force to write into it (files of the generated "
            "names are replaced)"
        )
    return ()


def _casadi_sources(fns: Mapping[str, ca.Function]) -> dict[str, bytes]:
    """CasADi's C of the Functions (``gs_generated.c/.h``), generated aside and read back, so that
    the marker can record their hashes before anything in the project folder changes."""
    cg = ca.CodeGenerator("gs_generated.c", {"with_header": True})
    for fn in fns.values():
        cg.add(fn)
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + os.sep)
        return {name: (Path(tmp) / name).read_bytes() for name in ("gs_generated.c", "gs_generated.h")}


def _remove_stale(out: Path, previous: Sequence[str], current: Sequence[str]) -> None:
    """Remove what an earlier generation and its builds left in ``out``: its files, the
    programs and libraries, the objects of every source, so that no product of another golfer
    survives (``make`` would rebuild it, but a program run without ``make`` would not be)."""
    sources = [n for n in (*previous, *current) if n.endswith(".c")]
    objects = (n[:-2] + ext for n in sources for ext in (".o", ".san.o"))
    stale = {*previous, *PRODUCTS, *SANITIZED_PRODUCTS, *objects}
    stale.discard(MARKER)
    for name in sorted(stale):
        path = out / name
        if path.is_file() or path.is_symlink():
            path.unlink()


def _check_kinds(golfer: Subject | None, robot: Subject) -> None:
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


def generate(
    golfer: Subject,
    robot: Subject,
    out_dir: str | Path,
    config: CodegenConfig | None = None,
    *,
    force: bool = False,
) -> GeneratedCode:
    """Write the C project of ``robot`` emulating ``golfer`` into ``out_dir`` (created).

    The folder gets a marker (:data:`MARKER`: the files written and the hash of each), by which
    a later generation knows it as its own; regenerating there first removes the earlier files,
    the built programs and the objects, but refuses (unless ``force``) when a file it would
    replace is no longer what it wrote (a user's edited Makefile or gs_hw.h is kept and named).

    Parameters
    ----------
    golfer, robot : the subjects (``robot`` is the plant of the software in the loop).
    out_dir : a new or empty folder, or one that ``generate`` wrote (see :func:`check_project_dir`).
    config : the real-time target; default ``problems/codegen_<robot>.toml``.
    force : also write into a non-empty folder that codegen did not write, or over files of its
        own edited since (files of the generated names are replaced, the stale build products
        removed, the rest kept).

    Raises
    ------
    InputError : ``out_dir`` is a file, a foreign non-empty folder or one whose generated files
        were edited (without ``force``), a golfer as the robot or a robot as the golfer, a config
        for another robot, a swing or a torque profile longer than :data:`MAX_RUN_S`, unstable
        driver gains, a golfer the controller refuses (see
        :func:`~golfswing_ocp.impedance.build_controller`).
    """
    out = Path(out_dir)
    previous = check_project_dir(out, force=force)
    _check_kinds(golfer, robot)
    cfg = robot_codegen_config(robot) if config is None else config
    if cfg.duration_s > MAX_RUN_S:
        line = cfg.notes.get("run.duration_s", (None, ""))[0]
        why = _swing_cost(cfg.duration_s, cfg.impedance.sensors.sample_rate_hz)
        raise ProblemFileError(cfg.source, "run.duration_s", why, line)
    _check_torque_table(golfer, cfg)
    layout = paper_model(robot, "code generation").layout
    if cfg.robot != robot.name:
        raise ProblemFileError(
            cfg.source, "robot", f"this file is for robot {cfg.robot!r}, not {robot.name!r}"
        )
    check_velocity_loop(robot, cfg.impedance)
    cc = find_compiler() or "cc"
    fns = _functions(golfer, robot, cfg.impedance)
    baked, parameters = _baked_and_parameters(golfer, robot, cfg)
    texts = {
        "gs_config.h": _config_header(golfer, robot, cfg, fns),
        "gs_tables.c": _tables_source(golfer, robot, cfg),
        "Makefile": _makefile(golfer, robot, cc),
        "README.md": _readme(golfer, robot, cfg, fns, baked, parameters),
    }
    src = resources.files("golfswing_ocp") / "csrc"
    for name in HARNESS_FILES:
        texts[name] = (src / name).read_text(encoding="utf-8")
    parts = {**_casadi_sources(fns), **{name: text.encode() for name, text in texts.items()}}
    contents = {name: parts[name] for name in _GENERATED}  # the names the check knew before the work
    files = tuple(contents)
    entries = [(name, _sha256(data)) for name, data in contents.items()]
    out.mkdir(parents=True, exist_ok=True)
    # The marker first, with the hashes of the earlier generation's files and of this one's: a
    # generation that fails half-way leaves a folder still known as its own, each file either
    # the earlier one or this one's (a user's edit, kept under --force, is still detected).
    earlier = [(n, d) for n, ds in (_read_marker(out) or {}).items() for d in sorted(ds - {None})]
    (out / MARKER).write_bytes(_marker_text([*earlier, *entries]))
    _remove_stale(out, previous, files)
    for name, data in contents.items():
        path = out / name
        if path.is_symlink():  # a link (forced over a user's) is replaced, never written through
            path.unlink()
        path.write_bytes(data)
    (out / MARKER).write_bytes(_marker_text(entries))
    return GeneratedCode(
        directory=out,
        files=(*files, MARKER),
        step_name=fns["step"].name(),
        init_name=fns["init"].name(),
        plant_name=fns["plant"].name(),
        golfer=golfer.name,
        robot=robot.name,
        run_ticks=cfg.run_ticks,
        baked=tuple(what for what, _ in baked),
        parameters=tuple(what for what, _ in parameters),
        layout=layout,
    )


# --------------------------------------------------------------------------------------------
# Building
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Build:
    """A built C project: its directory, the products and what the compiler said."""

    code: GeneratedCode
    library: Path
    sil: Path
    bench: Path
    compiler_output: str


def build(code: GeneratedCode, *, jobs: int = 2) -> Build:
    """Run ``make`` in a generated project.

    Raises
    ------
    CompilerMissing : no C compiler, or no ``make``.
    RuntimeError : the build failed (the compiler's output is in the message).
    """
    if find_compiler() is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    make = shutil.which("make")
    if make is None:
        raise CompilerMissing("no make found: the generated project builds with its Makefile")
    res = subprocess.run([make, "-C", str(code.directory), f"-j{jobs}"], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"building {code.directory} failed:\n{res.stderr[-4000:]}")
    d = code.directory
    return Build(code, d / "libgs_sil.so", d / "gs_sil", d / "gs_bench", res.stderr)


def cached_build(golfer: Subject, robot: Subject, config: CodegenConfig | None = None) -> Build:
    """Generate and build, reusing an earlier build of the very same sources and toolchain.

    The build lives in ``cache_dir()/codegen/<golfer>_<robot>_<hash>``; the hash covers the
    generated files (the Makefile holds the compiler's name and flags) and
    :func:`~golfswing_ocp.cbuild.toolchain_key`: the compiler's version, the architecture, the
    casadi version and, as the Makefile compiles with ``-march=native``, the CPU's instruction
    sets. The compiler's output of the first build is kept beside it (``build.log``); the
    library's size and sha256 are checked before reuse, and a damaged build is rebuilt.
    """
    cc = find_compiler()
    if cc is None:
        raise CompilerMissing("no C compiler found (set $CC or install gcc)")
    root = cache_dir() / "codegen"
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        code = generate(golfer, robot, tmp, config)
        digest = hashlib.sha256("\0".join(toolchain_key(cc, CFLAGS)).encode())
        for name in sorted(code.files):
            digest.update(name.encode() + b"\0" + (Path(tmp) / name).read_bytes())
        target = root / f"{golfer.name}_{robot.name}_{digest.hexdigest()[:16]}"
        if not _built(target):
            with entry_lock(target):  # concurrent processes: one builds, the others wait for it
                if not _built(target):
                    shutil.rmtree(target, ignore_errors=True)  # a damaged build, or none
                    c_bytes = sum((Path(tmp) / f).stat().st_size for f in code.files if f.endswith(".c"))
                    what = f"the C project of {golfer.name} and {robot.name} (make)"
                    with announce(what, estimate_s(c_bytes, CFLAGS), root):
                        built = build(code)
                    (Path(tmp) / "build.log").write_text(built.compiler_output, encoding="utf-8")
                    record_entry(built.library)
                    os.replace(tmp, target)  # atomic: a reader sees no half-installed build
                    Path(tmp).mkdir(exist_ok=True)  # for TemporaryDirectory's cleanup
    code = GeneratedCode(**{**vars(code), "directory": target})
    log = (target / "build.log").read_text(encoding="utf-8")
    return Build(code, target / "libgs_sil.so", target / "gs_sil", target / "gs_bench", log)


def _built(target: Path) -> bool:
    """Whether ``target`` holds a finished build whose library is the one recorded."""
    return (target / "build.log").exists() and entry_valid(target / "libgs_sil.so")


def compiled_controller(built: Build) -> ca.Function:
    """The generated controller step from the build's library, as a casadi.Function."""
    return ca.external(built.code.step_name, str(built.library))


# --------------------------------------------------------------------------------------------
# The software-in-the-loop library through ctypes
# --------------------------------------------------------------------------------------------
_NCH = len(CHANNELS)
_I64P, _F64P = ctypes.POINTER(ctypes.c_int64), ctypes.POINTER(ctypes.c_double)


class _Fault(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int64), ("channel", ctypes.c_int64), ("tick", ctypes.c_int64),
                ("value", ctypes.c_double)]  # fmt: skip


class _Limits(ctypes.Structure):
    _fields_ = [
        ("ch_min", ctypes.c_double * _NCH), ("ch_max", ctypes.c_double * _NCH),
        ("max_step", ctypes.c_double * _NCH), ("stuck_mask", ctypes.c_int64), ("stuck_ticks", ctypes.c_int64),
        ("stuck_min_command", ctypes.c_double), ("omega_ref_max", ctypes.c_double),
        ("deadline_ns", ctypes.c_int64), ("max_missed_streak", ctypes.c_int64),
    ]  # fmt: skip


class _Report(ctypes.Structure):
    _fields_ = [
        (n, ctypes.c_int64)
        for n in ("reason", "channel", "stop_tick", "n_logged", "ticks_run", "deadline_misses", "max_streak")
    ]


class _Options(ctypes.Structure):
    _fields_ = [
        ("n_ticks", ctypes.c_int64), ("realtime", ctypes.c_int64),
        ("noise", _F64P), ("n_noise", ctypes.c_int64),
        ("late_ns", _I64P), ("n_late", ctypes.c_int64), ("faults", ctypes.POINTER(_Fault)),
        ("n_faults", ctypes.c_int64), ("p", _F64P), ("limits", ctypes.POINTER(_Limits)),
        ("log_path", ctypes.c_char_p), ("wake_ns", _I64P), ("done_ns", _I64P), ("release_ns", _I64P),
        ("x_final", _F64P), ("rows", ctypes.c_void_p),
    ]  # fmt: skip


@dataclass(frozen=True)
class Fault:
    """A sensor fault to inject: ``kind`` in :data:`FAULT_KINDS`, ``channel`` in :data:`CHANNELS`,
    from ``tick`` on (``'nan'``: at that tick only); ``value`` is the offset of ``'offset'``.
    ``'io_error'``: ``read_sensors`` fails (the device of ``channel``); the loop sees only the
    failure, so the stop reports no channel."""

    kind: str
    channel: str
    tick: int
    value: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise InputError(f"fault kind must be one of {list(FAULT_KINDS)}, got {self.kind!r}")
        if self.channel not in CHANNELS:
            raise InputError(f"fault channel must be one of {list(CHANNELS)}, got {self.channel!r}")
        if isinstance(self.tick, bool) or not isinstance(self.tick, int | np.integer) or self.tick < 0:
            raise InputError(f"fault tick must be a whole number >= 0, got {self.tick!r}")


@dataclass(frozen=True)
class SilRun:
    """What one software-in-the-loop run of the C loop did (times in ns)."""

    reason: str
    code: int
    channel: str | None
    stop_tick: int
    n_logged: int
    ticks_run: int
    deadline_misses: int
    max_streak: int
    log_path: Path | None
    release_ns: np.ndarray = field(repr=False)
    wake_ns: np.ndarray = field(repr=False)
    done_ns: np.ndarray = field(repr=False)
    x_final: np.ndarray = field(repr=False)

    @property
    def safe_stop(self) -> bool:
        """The envelope stopped the run (``gs_sil`` exits 1); else the swing completed or the
        run was shorter than the swing."""
        return self.reason not in CLEAN_ENDS


def _pointer(a: np.ndarray | None, ctype: type) -> ctypes._Pointer | None:
    return None if a is None else a.ctypes.data_as(ctypes.POINTER(ctype))


class SilLibrary:
    """The C loop on the generated plant, from a build's ``libgs_sil.so`` (ctypes)."""

    def __init__(self, built: Build):
        self.build = built
        self._lib = ctypes.CDLL(str(built.library))
        self._lib.gs_sil_run.argtypes = [ctypes.POINTER(_Options), ctypes.POINTER(_Report)]
        self._lib.gs_sil_run.restype = ctypes.c_int
        self._lib.gs_sil_abi.argtypes = [ctypes.c_int64]
        self._lib.gs_sil_abi.restype = ctypes.c_int64
        self._lib.gs_reason_name.argtypes = [ctypes.c_int64]
        self._lib.gs_reason_name.restype = ctypes.c_char_p
        self._lib.gs_channel_name.argtypes = [ctypes.c_int64]
        self._lib.gs_channel_name.restype = ctypes.c_char_p
        self._lib.gs_limits_default.argtypes = [ctypes.POINTER(_Limits)]
        self._check_abi()
        #: The most ticks one run takes (GS_MAX_TICKS: :data:`MAX_RUN_S` at the loop's rate).
        self.max_ticks = int(self._lib.gs_sil_abi(7))

    def _check_abi(self) -> None:
        sizes = [ctypes.sizeof(s) for s in (_Options, _Report, _Limits, _Fault)]
        lay = self.build.code.layout
        want = [*sizes, lay.nx, lay.n_params, _NCH]
        got = [self._lib.gs_sil_abi(i) for i in range(len(want))]
        if got != want:
            raise RuntimeError(
                f"{self.build.library}: its structs or sizes {got} are not this loader's {want}"
            )

    def reason_name(self, code: int) -> str:
        """The C library's name of a stop-reason code."""
        return self._lib.gs_reason_name(code).decode()

    def channel_name(self, channel: int) -> str:
        """The C library's name of a channel index."""
        return self._lib.gs_channel_name(channel).decode()

    def default_limits(self) -> dict[str, object]:
        """The safety thresholds baked from the problem file (channel arrays in counts, N, N m)."""
        lim = _Limits()
        self._lib.gs_limits_default(ctypes.byref(lim))
        return {name: (np.array(v[:]) if name.startswith(("ch_", "max_step")) else v)
                for name, v in ((n, getattr(lim, n)) for n, _ in _Limits._fields_)}  # fmt: skip

    def run(
        self,
        n_ticks: int,
        *,
        realtime: bool = False,
        noise: np.ndarray | None = None,
        late_ns: np.ndarray | None = None,
        faults: Sequence[Fault] = (),
        limits: Mapping[str, object] | None = None,
        p: np.ndarray | None = None,
        log_path: str | Path | None = None,
    ) -> SilRun:
        """Run ``n_ticks`` ticks of the C loop on the generated plant.

        Parameters
        ----------
        n_ticks : ticks to run, at most :attr:`max_ticks`. The controller runs the swing's first
            ``run_ticks`` of them (``swing_complete``), or all of fewer (``short_run``); the
            loop keeps its period to the end, braking after the swing or a safe stop.
        realtime : sleep on CLOCK_MONOTONIC (default: the virtual clock, no sleeping).
        noise : (3, n) noise of (Fn, TX, TY), as :func:`~golfswing_ocp.sensors.force_noise`.
        late_ns : virtual clock: how long each tick's work takes until its command (ns).
        faults : sensor faults to inject, each at a tick the envelope checks (below
            ``min(n_ticks, run_ticks)``; a later one is refused, as it would never happen).
        limits : thresholds replacing the problem file's (names of :meth:`default_limits`).
        p : the plant's model parameter vector (default: the robot's).
        log_path : where the C loop writes its golfswing-log/1 file.
        """
        if not 1 <= n_ticks <= self.max_ticks:
            raise InputError(
                f"n_ticks must be in 1..{self.max_ticks} (GS_MAX_TICKS, {MAX_RUN_S:g} s at the loop's rate), "
                f"got {n_ticks}"
            )
        # the envelope checks the controller's ticks only: a later fault would silently not happen
        checked = min(n_ticks, self.build.code.run_ticks)
        for f in faults:
            if f.tick >= checked:
                raise InputError(
                    f"fault {f.kind}:{f.channel}:{f.tick}: tick {f.tick} is beyond the run: the envelope "
                    f"checks ticks 0..{checked - 1} (the swing is {self.build.code.run_ticks} ticks, "
                    f"GS_RUN_TICKS; this run {n_ticks}, n_ticks)"
                )
        lim = _Limits()
        self._lib.gs_limits_default(ctypes.byref(lim))
        for name, value in (limits or {}).items():
            if name not in dict(_Limits._fields_):
                raise InputError(f"unknown safety limit {name!r}; known: {[n for n, _ in _Limits._fields_]}")
            if isinstance(value, np.ndarray | list | tuple):
                getattr(lim, name)[:] = [float(v) for v in value]
            else:
                setattr(lim, name, value)
        noise_c = None if noise is None else np.ascontiguousarray(np.asarray(noise, dtype=float).T)
        late_c = None if late_ns is None else np.ascontiguousarray(late_ns, dtype=np.int64)
        p_c = None if p is None else np.ascontiguousarray(p, dtype=float)
        if p_c is not None:
            check_layout(self.build.code.layout, p_c, "the plant's parameter vector p")
        faults_c = (_Fault * max(len(faults), 1))(
            *(_Fault(FAULT_KINDS[f.kind], CHANNELS.index(f.channel), f.tick, f.value) for f in faults)
        )
        times = [np.zeros(n_ticks, dtype=np.int64) for _ in range(3)]
        x_final = np.zeros(self.build.code.layout.nx)
        opt = _Options(
            n_ticks=n_ticks, realtime=int(realtime),
            noise=_pointer(noise_c, ctypes.c_double), n_noise=0 if noise_c is None else noise_c.shape[0],
            late_ns=_pointer(late_c, ctypes.c_int64), n_late=0 if late_c is None else late_c.size,
            faults=faults_c, n_faults=len(faults), p=_pointer(p_c, ctypes.c_double),
            limits=ctypes.pointer(lim),
            log_path=None if log_path is None else str(log_path).encode(),
            release_ns=_pointer(times[0], ctypes.c_int64), wake_ns=_pointer(times[1], ctypes.c_int64),
            done_ns=_pointer(times[2], ctypes.c_int64), x_final=_pointer(x_final, ctypes.c_double), rows=None,
        )  # fmt: skip
        rep = _Report()
        if self._lib.gs_sil_run(ctypes.byref(opt), ctypes.byref(rep)) < 0:
            raise OSError(f"the SIL run failed (out of memory, or cannot write {log_path})")
        n = rep.ticks_run
        return SilRun(
            reason=self.reason_name(rep.reason), code=rep.reason,
            channel=None if rep.channel < 0 else CHANNELS[rep.channel], stop_tick=rep.stop_tick,
            n_logged=rep.n_logged, ticks_run=n,
            deadline_misses=rep.deadline_misses, max_streak=rep.max_streak,
            log_path=None if log_path is None else Path(log_path),
            release_ns=times[0][:n], wake_ns=times[1][:n], done_ns=times[2][:n], x_final=x_final,
        )  # fmt: skip


# --------------------------------------------------------------------------------------------
# The Python closed loop in the log's channels
# --------------------------------------------------------------------------------------------
def emulation_log_columns(
    run: EmulationResult, config: ImpedanceConfig, robot: Subject
) -> dict[str, np.ndarray]:
    """The Python closed loop (:func:`~golfswing_ocp.impedance.emulate`) as the C loop logs it.

    Channels of :data:`LOG_COLUMNS` at each tick: the angles the controller reconstructs from
    the counts, the motor torque averaged over the period before the tick (0 at the first),
    the command, and the force samples the controller was given.
    """
    sf = sensor_functions(config.sensors, _layout(robot))
    n = run.t_ticks.size
    theta, beta = (
        np.array(a).ravel() for a in sf.angles.map(n)(run.ticks["theta_counts"], run.ticks["beta_counts"])
    )
    m = round(config.sensors.sample_time / robot.swing.dt)
    tau1 = np.zeros(n)
    tau1[1:] = run.tau[: m * (n - 1)].reshape(n - 1, m).mean(axis=1)
    return {
        "t": run.t_ticks, "theta": theta, "beta": beta, "tau1": tau1, "omega_ref": run.ticks["omega_ref"],
        "Fn": run.ticks["Fn"], "TX": run.ticks["TX"], "TY": run.ticks["TY"],
    }  # fmt: skip
