"""The ROS-free core of the stack: robot model, geometry, wrench, force distribution (the
puncture, improved closed form, nearest corner and slack QP methods), the controller step and
the simulator's platform dynamics (eq. 4).

numpy (and osqp/scipy for the slack QP) plus the compiled kernel (``csrc/``, loaded with
ctypes by :mod:`.compiled`); nothing here imports rclpy or a ROS message package
(test/test_layers.py checks it). Sign convention: A^T f = -w (Boumann & Bruckmann 2020,
eq. 3).
"""

from .controller import controller_step, safe_hold
from .distribution import (
    DistributionResult,
    DistributorConfig,
    FeasibleMethod,
    ForceDistributor,
    Method,
    Producer,
    improved_closed_form,
    nearest_corner,
    puncture,
    slack_qp,
)
from .dynamics import (
    SimState,
    accelerations,
    angular_kinematics,
    break_cable,
    effective_forces,
    euler_cromer_step,
    initial_state,
    quaternion_from_rpy,
)
from .errors import CdprError, ConfigError, InputError, SingularPoseError, SolverError
from .geometry import structure_matrix
from .robot import RobotModel, load_robot, resolve_robot_file
from .wrench import FieldGains, desired_wrench

__all__ = [
    "CdprError",
    "ConfigError",
    "DistributionResult",
    "DistributorConfig",
    "FeasibleMethod",
    "FieldGains",
    "ForceDistributor",
    "InputError",
    "Method",
    "Producer",
    "RobotModel",
    "SimState",
    "SingularPoseError",
    "SolverError",
    "accelerations",
    "angular_kinematics",
    "break_cable",
    "controller_step",
    "desired_wrench",
    "effective_forces",
    "euler_cromer_step",
    "improved_closed_form",
    "initial_state",
    "load_robot",
    "nearest_corner",
    "puncture",
    "quaternion_from_rpy",
    "resolve_robot_file",
    "safe_hold",
    "slack_qp",
    "structure_matrix",
]
