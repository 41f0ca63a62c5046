"""The pure control core of casterbrake: numbers in, numbers out.

Modules (paper equation numbers per Saida, Hirata & Kosuge, corrected per derivations.md):

* :mod:`control.parameters` — robot geometry and physical parameters (validated, immutable);
* :mod:`control.kinematics` — caster kinematics (eq. 1–6) and odometry;
* :mod:`control.brakes` — brake constraint (eq. 7), motion types, current ↔ torque map;
* :mod:`control.allocation` — force map A(φ) (eq. 10–14) and optimal allocation (eq. 15–18);
* :mod:`control.laws` — path reference, potential field and the virtual-force mapping
  (eq. 19–30);
* :mod:`control.config` — the one configuration error (:class:`ConfigError`, alias
  ``ParameterError``) and the one reader of configuration tables.

Nothing here imports anything of casterbrake's outside ``control``, reads a clock, or does
I/O beyond reading a parameter file when asked to.
"""

from .allocation import (
    CLIPPED,
    FEASIBLE,
    INVALID_INPUT,
    NEAR_SINGULAR,
    SATURATED,
    AllocationResult,
    BrakeAllocator,
    flag_names,
    force_map,
)
from .brakes import (
    AT_REST,
    MOVING_BACKWARD,
    MOVING_FORWARD,
    BrakeCurve,
    MotionClassifier,
    brake_constraint_holds,
    feasible_box,
    motion_type,
)
from .config import ConfigError
from .errors import ParameterError
from .kinematics import (
    Odometry,
    caster_rates_from_twist,
    integrate_twist,
    kinematic_residual,
    paper_forward_kinematics,
    twist_from_caster_rates,
    wrap_angle,
)
from .parameters import RobotParameters, load_parameters, paper_robot

__all__ = [
    "AT_REST", "CLIPPED", "FEASIBLE", "INVALID_INPUT", "MOVING_BACKWARD", "MOVING_FORWARD",
    "NEAR_SINGULAR", "SATURATED", "AllocationResult", "BrakeAllocator", "BrakeCurve",
    "ConfigError", "MotionClassifier", "Odometry", "ParameterError", "RobotParameters",
    "brake_constraint_holds", "caster_rates_from_twist", "feasible_box", "flag_names",
    "force_map", "integrate_twist",
    "kinematic_residual", "load_parameters", "motion_type", "paper_forward_kinematics",
    "paper_robot", "twist_from_caster_rates", "wrap_angle",
]
