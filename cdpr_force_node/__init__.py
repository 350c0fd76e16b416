"""CDPR force distribution (plain numpy; the ROS node is :mod:`.node`).

Importing the package does not import rclpy. Sign convention: A^T f = -w
(Boumann & Bruckmann 2020, eq. 3).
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
    "SingularPoseError",
    "SolverError",
    "controller_step",
    "desired_wrench",
    "improved_closed_form",
    "load_robot",
    "nearest_corner",
    "puncture",
    "resolve_robot_file",
    "safe_hold",
    "slack_qp",
    "structure_matrix",
]
