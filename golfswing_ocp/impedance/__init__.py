"""Impedance control: the robot R emulates a golfer's arm (paper Sec. 3-4, SPEC section 5).

The closed loop is multi-rate and lives entirely in casadi:

- plant: the robot through its club's model graph (``model.step``, RK4 at the robot's ``dt``;
  the paper's shaft or the stiffened, tapered or N-mode one the club file asks for);
- motor driver: a PI velocity loop with a torque limit at the plant rate, its torque held over
  each plant step; its velocity feedback is the true arm rate (assumption: the driver's own
  velocity estimate is fast and clean compared with everything else here);
- sensors (:mod:`golfswing_ocp.sensors`): quantised resolver and encoder, anti-aliased (or
  point) force channels with noise;
- the impedance controller at ``1 / sample_rate_hz``, zero-order hold on its velocity command:
  a constant-gain Kalman filter for the arm rate, the arm acceleration by backward difference,
  the club's reaction on the arm from Eqs. 36 and 41, and Eq. 35 integrating the golfer's
  virtual arm (J1h, f_gh) into the velocity command. Optionally (default on) the modelled wrist
  friction ``-c beta'`` that no sensor sees is added, with ``beta'`` from the club encoder.

One job per module:

- :mod:`.config`: the settings file (sensors, driver, Kalman weights, options);
- :mod:`.design`: the Kalman gain (``control.dlqe``) and the PI velocity loop's design and
  analysis on the model's own linearisation (margins, bandwidth, closed-loop poles);
- :mod:`.controller`: the controller, one ``casadi.Function`` whose inputs are what a real
  controller has, so it can be turned into C as it is;
- :mod:`.loop`: the plant over one controller period and one tick (controller + plant steps);
- :mod:`.run`: the emulation, the tick's ``mapaccum`` up to impact;
- :mod:`.report`: the golfer, the emulating robot and the replay compared.

What depends on the club: the plant, the velocity loop's analysis (the robot's linearisation)
and the golfer's reference swing. The controller does not model the shaft: Eq. 35 integrates
the golfer's arm under the reaction the force sensors measure, and of the club it uses the
sensor body's mass ``ms`` (Eq. 41) only.
"""

from .config import (
    ControllerOptions,
    DriverConfig,
    ImpedanceConfig,
    KalmanConfig,
    load_impedance_config,
    with_options,
)
from .controller import CONTROLLER_STATE, Controller, build_controller
from .design import (
    OPERATING_POINTS,
    KalmanDesign,
    LoopAnalysis,
    analyse_velocity_loop,
    arm_inertia,
    check_velocity_loop,
    design_kalman,
    design_pi,
    linearised_arm_plant,
)
from .loop import TICK_LOG, plant_period_function, tick_function
from .report import ERROR_SIGNALS, MAX_SEED, compare_swings, emulation_report, error_table
from .run import TICK_CHUNK, EmulationResult, emulate, tick_chunk

__all__ = [
    "CONTROLLER_STATE",
    "Controller",
    "ControllerOptions",
    "DriverConfig",
    "ERROR_SIGNALS",
    "EmulationResult",
    "ImpedanceConfig",
    "KalmanConfig",
    "KalmanDesign",
    "LoopAnalysis",
    "MAX_SEED",
    "OPERATING_POINTS",
    "TICK_CHUNK",
    "TICK_LOG",
    "analyse_velocity_loop",
    "arm_inertia",
    "build_controller",
    "check_velocity_loop",
    "compare_swings",
    "design_kalman",
    "design_pi",
    "emulate",
    "emulation_report",
    "error_table",
    "linearised_arm_plant",
    "load_impedance_config",
    "plant_period_function",
    "tick_chunk",
    "tick_function",
    "with_options",
]
