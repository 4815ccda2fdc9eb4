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

The robot may hold any club the model supports (modes, geometric stiffening, a tapered
profile): the plant period is its own model graph, sized by its layout (``GS_NX``, ``GS_NP``).
CasADi's CodeGenerator writes every number; the config header, tables, Makefile and README are
templates (``golfswing_ocp/templates/codegen_*.in``).

One job a module: :mod:`.config` (the target file and the C loop's codes), :mod:`.emit` (the
project's text), :mod:`.project` (the folder, its marker, :func:`generate`), :mod:`.building`
(``make`` and the build cache), :mod:`.sil` (the C loop from Python).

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

from .building import Build, build, cached_build, compiled_controller
from .config import (
    CHANNELS,
    CLEAN_ENDS,
    FAULT_KINDS,
    LOG_COLUMNS,
    MAX_RUN_S,
    REASON_MEANINGS,
    REASONS,
    CodegenConfig,
    SafetyConfig,
    load_codegen_config,
    robot_codegen_config,
)
from .emit import angle_quantiser
from .project import HARNESS_FILES, MARKER, GeneratedCode, check_project_dir, generate
from .sil import Fault, SilLibrary, SilRun, emulation_log_columns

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
