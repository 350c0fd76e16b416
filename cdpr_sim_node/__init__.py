"""CDPR simulator: platform dynamics (numpy, :mod:`.dynamics`) and its ROS node (:mod:`.node`).

Importing the package does not import rclpy, so DDS-free tools can use the dynamics.
"""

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

__all__ = [
    "SimState",
    "accelerations",
    "angular_kinematics",
    "break_cable",
    "effective_forces",
    "euler_cromer_step",
    "initial_state",
    "quaternion_from_rpy",
]
