"""The text of a generated C project: CasADi's C of the Functions, and the files around it.

CasADi's CodeGenerator writes every number the model and the controller compute
(``gs_generated.c/.h``: :func:`casadi_sources`). The config header, the tables, the Makefile
and the README are templates (``golfswing_ocp/templates/codegen_*.in``) filled here with the
numbers of one golfer, robot and target file: only their values are formatted in Python.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from ..cbuild import CFLAGS
from ..errors import InputError
from ..impedance import CONTROLLER_STATE, ImpedanceConfig, build_controller, plant_period_function
from ..model import PAPER_LAYOUT, Layout, parameter_vector
from ..params import ProblemFileError, Subject, line_of
from ..sensors import SensorConfig, sensor_functions
from ..simulate import initial_state
from ..templates import render
from .config import CHANNELS, MAX_RUN_S, REASON_MEANINGS, REASONS, STUCK_CHANNELS, CodegenConfig, swing_cost

__all__ = [
    "PRODUCTS",
    "SANITIZED_PRODUCTS",
    "Explained",
    "angle_quantiser",
    "baked_and_parameters",
    "casadi_sources",
    "check_torque_table",
    "config_header",
    "functions",
    "makefile",
    "plant_layout",
    "readme",
    "tables_source",
]

#: What ``make`` builds in a generated project.
PRODUCTS = ("gs_sil", "gs_bench", "libgs_sil.so")
#: The sanitizer build of ``gs_sil`` (``make sanitize``): AddressSanitizer (with its leak checker)
#: and UndefinedBehaviorSanitizer, every finding fatal.
SANITIZED_PRODUCTS = ("gs_sil_san",)
#: gs_config.h's macro prefix of each generated Function, and the Function's key in :func:`functions`
_MACROS = (("CTRL_STEP", "step", "GS_CTRL_STEP"), ("CTRL_INIT", "init", "GS_CTRL_INIT"),
           ("COUNTS", "counts", "GS_SENSOR_COUNTS"), ("ANGLES", "angles", "GS_SENSOR_ANGLES"),
           ("PLANT", "plant", "GS_PLANT_PERIOD"))  # fmt: skip

Explained = tuple[tuple[str, str], ...]  # (what, why) pairs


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


def plant_layout(robot: Subject) -> Layout:
    """The robot's plant layout, told by its parameter vector (any club the model supports)."""
    return Layout.of(parameter_vector(robot))


def functions(golfer: Subject, robot: Subject, imp: ImpedanceConfig) -> dict[str, ca.Function]:
    """The five Functions the C holds: controller ``step`` and ``init``, sensor ``counts`` and
    ``angles``, and one controller period of the ``plant`` (robot's model, its own club).

    Raises
    ------
    InputError : a Function's name is no C identifier.
    """
    controller = build_controller(golfer, robot, imp)
    sf = sensor_functions(imp.sensors, plant_layout(robot))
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


def casadi_sources(fns: Mapping[str, ca.Function]) -> dict[str, bytes]:
    """CasADi's C of the Functions (``gs_generated.c/.h``), generated aside and read back, so that
    the marker can record their hashes before anything in the project folder changes."""
    cg = ca.CodeGenerator("gs_generated.c", {"with_header": True})
    for fn in fns.values():
        cg.add(fn)
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + os.sep)
        return {name: (Path(tmp) / name).read_bytes() for name in ("gs_generated.c", "gs_generated.h")}


def _limits(cfg: CodegenConfig) -> dict[str, str]:
    """The safety envelope's placeholders of gs_config.h: thresholds in counts, N, N m."""
    s, sens = cfg.safety, cfg.impedance.sensors
    per_rad_r = sens.resolver_counts_per_rev / (2 * math.pi)
    per_rad_e = sens.encoder_counts_per_rev / (2 * math.pi)
    ch_min = (s.theta_min * per_rad_r, (s.beta_min - sens.encoder_zero) * per_rad_e, s.fn_min,
              -s.force_max, -s.force_max, -s.tau1_max)  # fmt: skip
    ch_max = (s.theta_max * per_rad_r, (s.beta_max - sens.encoder_zero) * per_rad_e, s.fn_max,
              s.force_max, s.force_max, s.tau1_max)  # fmt: skip
    step = (s.max_arm_rate * sens.sample_time * per_rad_r, s.max_club_rate * sens.sample_time * per_rad_e,
            0, 0, 0, 0)  # fmt: skip
    ranges = ("theta_min_deg", "theta_max_deg", "beta_min_deg", "beta_max_deg", "fn_min_n", "fn_max_n",
              "force_max_n", "tau1_max_n_m")  # fmt: skip
    cites = {
        name: _cite(cfg, key)
        for name, key in (
            ("cite_max_arm_rate", "safety.max_arm_rate_rad_s"),
            ("cite_max_club_rate", "safety.max_club_rate_rad_s"),
            ("cite_stuck_ticks", "safety.stuck_ticks"),
            ("cite_stuck_min_command", "safety.stuck_min_command_rad_s"),
            ("cite_omega_ref_max", "safety.omega_ref_max_rad_s"),
            ("cite_deadline", "deadline.deadline_us"),
            ("cite_max_missed_streak", "deadline.max_missed_streak"),
        )
    }
    return {
        "channels": ", ".join(CHANNELS),
        "cite_ranges": "\n".join(_cite(cfg, "safety." + k) for k in ranges),
        "ch_min": _c_array(ch_min),
        "ch_max": _c_array(ch_max),
        "ch_max_step": _c_array(step),
        "stuck_mask": str(sum(1 << CHANNELS.index(c) for c in STUCK_CHANNELS)),
        "stuck_channels": ", ".join(STUCK_CHANNELS),
        "stuck_ticks": str(s.stuck_ticks),
        "stuck_min_command": _c(s.stuck_min_command),
        "omega_ref_max": _c(s.omega_ref_max),
        "deadline_ns": str(round(cfg.deadline_s * 1e9)),
        "max_missed_streak": str(cfg.max_missed_streak),
        **cites,
    }


def config_header(golfer: Subject, robot: Subject, cfg: CodegenConfig, fns: Mapping[str, ca.Function]) -> str:
    """``gs_config.h``: every number of this golfer, robot and target file, each threshold cited.

    Raises
    ------
    ProblemFileError : the loop's period is no whole number of nanoseconds.
    """
    imp, sens = cfg.impedance, cfg.impedance.sensors
    period_ns = sens.sample_time * 1e9
    if abs(period_ns - round(period_ns)) > 1e-6:
        raise ProblemFileError(
            imp.source or "<impedance>", "sensors.sample_rate_hz", "the period is no whole ns"
        )
    lay = plant_layout(robot)
    macros = []
    for tag, key, macro in _MACROS:
        name = fns[key].name()
        macros.append(f"#define {macro} {name}")
        macros += [f"#define GS_{tag}_SZ_{s} {name}_SZ_{s}" for s in ("ARG", "RES", "IW", "W")]
    return render(
        "codegen_config.h.in",
        golfer=golfer.name,
        robot=robot.name,
        config_file=cfg.source.name,
        impedance_file=Path(imp.source or "").name,
        ts=_c(sens.sample_time),
        period_ns=round(period_ns),
        rate_text=repr(sens.sample_rate_hz),
        cite_duration=_cite(cfg, "run.duration_s"),
        run_ticks=cfg.run_ticks,
        max_run_s=f"{MAX_RUN_S:g}",
        max_ticks=math.floor(MAX_RUN_S * sens.sample_rate_hz),
        nx=lay.nx,
        nz=len(CONTROLLER_STATE),
        controller_state=", ".join(CONTROLLER_STATE),
        np=lay.n_params,
        function_macros="\n".join(macros),
        step_name=fns["step"].name(),
        club=robot.club.name,
        b_text=repr(sens.lever_arm_b_m),
        ms_text=repr(robot.club.ms),
        theta_counts_per_rev=sens.resolver_counts_per_rev,
        beta_counts_per_rev=sens.encoder_counts_per_rev,
        force_sampling=sens.force_sampling,
        angle_quantiser=angle_quantiser(sens),
        torque_table_len=_torque_ticks(golfer, sens.sample_time, cfg.run_ticks),
        **_limits(cfg),
    )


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


def check_torque_table(golfer: Subject, cfg: CodegenConfig) -> None:
    """Refuse, before any work, a torque profile that ends after the longest run: it would make a
    table of that length (a golfer's ``fall_end_s = 1e7`` is 1e10 ticks); the message says its cost.

    Raises
    ------
    ProblemFileError : the profile's ``torque.fall_end_s`` is beyond :data:`MAX_RUN_S`.
    """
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
        raise ProblemFileError(where, "torque.fall_end_s", why + swing_cost(end, rate, rows=False), line)


def tables_source(golfer: Subject, robot: Subject, cfg: CodegenConfig) -> str:
    """``gs_tables.c``: the golfer's torque at the ticks, the robot's parameter vector and start state.

    Raises
    ------
    InputError : the torque table does not end at the profile's end (0 N m).
    """
    Ts = cfg.impedance.sensors.sample_time
    n = _torque_ticks(golfer, Ts, cfg.run_ticks)
    torque = np.asarray(golfer.torque(Ts * np.arange(n)), dtype=float)  # as impedance.emulate samples it
    if torque[-1] != 0.0:
        raise InputError(f"golfer {golfer.name}: the torque table must end at the profile's end (0 N m)")
    p = parameter_vector(robot)
    lay = Layout.of(p)
    return render(
        "codegen_tables.c.in",
        golfer=golfer.name,
        robot=robot.name,
        torque_rows="\n".join(f"    {', '.join(_c(v) for v in torque[i : i + 6])}," for i in range(0, n, 6)),
        param_names=", ".join(lay.param_names),
        robot_p=_c_array(p),
        coordinates=", ".join(lay.state_names[: lay.nq]),
        robot_x0=_c_array(initial_state(robot)),
    )


def makefile(golfer: Subject, robot: Subject, cc: str) -> str:
    """The project's Makefile for the system C compiler ``cc`` (cbuild's optimisation flags)."""
    return render(
        "codegen_Makefile.in",
        golfer=golfer.name,
        robot=robot.name,
        cc=cc,
        opt=" ".join(f for f in CFLAGS if f not in ("-fPIC", "-shared")),
        products=" ".join(PRODUCTS),
        sanitized_products=" ".join(SANITIZED_PRODUCTS),
    )


def baked_and_parameters(golfer: Subject, robot: Subject, cfg: CodegenConfig) -> tuple[Explained, Explained]:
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
            f"plant input p ({plant_layout(robot).n_params} model parameters, default robot {robot.name}'s)",
            "as model.step takes it: one build simulates every robot variant (an identified damping, "
            "another EI) without regenerating; the robot's own vector and start state are the defaults "
            "gs_robot_p, gs_robot_x0",
        ),
    )
    return baked, parameters


def readme(
    golfer: Subject,
    robot: Subject,
    cfg: CodegenConfig,
    fns: Mapping[str, ca.Function],
    explained: tuple[Explained, Explained],
    marker: str,
) -> str:
    """The generated project's README: what is in it, how to build and run, what is baked in
    (``explained``: :func:`baked_and_parameters`), and the folder's ``marker`` file."""
    sens = cfg.impedance.sensors
    baked, parameters = explained
    return render(
        "codegen_README.md.in",
        golfer=golfer.name,
        robot=robot.name,
        config_file=cfg.source.name,
        impedance_file=Path(cfg.impedance.source or "").name,
        step_name=fns["step"].name(),
        step_operations=fns["step"].n_instructions(),
        init_name=fns["init"].name(),
        counts_name=fns["counts"].name(),
        angles_name=fns["angles"].name(),
        plant_name=fns["plant"].name(),
        period_ms=f"{sens.sample_time * 1e3:g}",
        plant_steps=fns["plant"].size2_out(5),
        run_ticks=cfg.run_ticks,
        max_ticks=math.floor(MAX_RUN_S * sens.sample_rate_hz),
        max_run_s=f"{MAX_RUN_S:g}",
        marker=marker,
        baked="\n".join(f"- {what}. *Why:* {why}." for what, why in baked),
        parameters="\n".join(f"- {what}. *Why:* {why}." for what, why in parameters),
        reasons="\n".join(f"| {c} | `{name}` | {REASON_MEANINGS[name]} |" for name, c in REASONS.items()),
    )
