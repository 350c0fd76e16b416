"""PlatformState messages from the simulator's state (the rclpy path; csrc/rt_io.c fills
the same fields from C)."""

from __future__ import annotations

import array
from typing import Any

from cdpr_core.dynamics import SimState, angular_kinematics, quaternion_from_rpy
from cdpr_core.robot import RobotModel
from cdpr_msgs.msg import PlatformState

__all__ = ["DRIVE_STATES", "fill_state_msg", "state_fields"]


def state_fields(robot: RobotModel, state: SimState) -> dict[str, Any]:
    """The vectors of a PlatformState [SI]: r, q (x, y, z, w), v, omega, a, omega_dot,
    rpy, rpy_rate (planar: z = 0, quaternion from theta)."""
    x, v, a = state.x, state.x_dot, state.x_ddot
    if robot.dof == 6:
        r, rd, rdd, rpy, rpy_rate = x[:3], v[:3], a[:3], x[3:], v[3:]
    else:
        r, rd, rdd = (*x[:2], 0.0), (*v[:2], 0.0), (*a[:2], 0.0)
        theta, theta_dot = (x[2], v[2]) if robot.dof == 3 else (0.0, 0.0)
        rpy, rpy_rate = (0.0, 0.0, theta), (0.0, 0.0, theta_dot)
    omega, omega_dot = angular_kinematics(robot, state)
    return dict(
        r=r, q=quaternion_from_rpy(*rpy), v=rd, omega=omega, a=rdd, omega_dot=omega_dot,
        rpy=rpy, rpy_rate=rpy_rate,
    )  # fmt: skip


DRIVE_STATES = {
    PlatformState.DRIVE_WAITING: "waiting",
    PlatformState.DRIVE_ACTIVE: "active",
    PlatformState.DRIVE_FAULT: "fault",
}


def fill_state_msg(
    msg: PlatformState,
    robot: RobotModel,
    state: SimState,
    step: int,
    stamp_ns: int,
    command_age: float = -1.0,
    drive_state: int = PlatformState.DRIVE_WAITING,
) -> None:
    """Write ``state`` into a PlatformState (the fields of state_fields, and the drive
    side: the applied setpoint's age [s], -1 for none, and the DRIVE_* state)."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    f = state_fields(robot, state)
    _set_xyz(msg.pose.position, f["r"])
    q = msg.pose.orientation
    q.x, q.y, q.z, q.w = (float(c) for c in f["q"])
    _set_xyz(msg.twist.linear, f["v"])
    _set_xyz(msg.twist.angular, f["omega"])
    _set_xyz(msg.accel.linear, f["a"])
    _set_xyz(msg.accel.angular, f["omega_dot"])
    msg.rpy = array.array("d", map(float, f["rpy"]))
    msg.rpy_rate = array.array("d", map(float, f["rpy_rate"]))
    msg.cable_intact = state.intact.tolist()
    msg.applied_forces = array.array("d", state.applied_forces.tobytes())
    msg.step = step
    msg.command_age = float(command_age)
    msg.drive_state = int(drive_state)


def _set_xyz(vec: Any, values: Any) -> None:
    vec.x, vec.y, vec.z = float(values[0]), float(values[1]), float(values[2])
