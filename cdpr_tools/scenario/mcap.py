"""Write a scenario run as a rosbag2 MCAP in the recorder's format (optional).

Uses :class:`cdpr_tools.bag.BagWriter` and the topic table of :mod:`cdpr_ros_common.topics`; the
messages are the nodes' own (``cdpr_msgs``), serialised with ``rclpy.serialization``, so this
module needs the ROS environment (``source scripts/env.sh``). The runner itself does not.
Stamps are simulated time (t_k in ns), published at the step the message describes.
"""

from __future__ import annotations

import array
import math
from pathlib import Path

import numpy as np

from cdpr_core.distribution import Producer
from cdpr_core.dynamics import SimState

from .run import ScenarioResult

__all__ = ["write_mcap"]


def write_mcap(res: ScenarioResult, path: Path) -> Path:
    """Write /cdpr/platform_state and /cdpr/winch_setpoint of every step to ``path``."""
    from rclpy.serialization import serialize_message

    from cdpr_msgs.msg import PlatformState, WinchSetpoint
    from cdpr_ros_common.topics import SETPOINT, STATE
    from cdpr_sim_node.node import fill_state_msg
    from cdpr_tools.bag import BagWriter

    robot = res.scenario.robot
    state_msg, sp = PlatformState(), WinchSetpoint()
    state_msg.header.frame_id = sp.header.frame_id = "base"
    state_msg.dof = robot.dof
    with BagWriter(path, overwrite=True) as bag:
        bag.add_topic(STATE.name, STATE.type_name, STATE.qos)
        bag.add_topic(SETPOINT.name, SETPOINT.type_name, SETPOINT.qos)
        for k in range(res.t.size):
            ns = round(res.t[k] * 1e9)
            applied = res.applied[k - 1] if k else np.zeros(robot.m)
            st = SimState(res.x[k], res.x_dot[k], res.x_ddot[k], res.t[k], res.intact[k], applied)
            fill_state_msg(state_msg, robot, st, k, ns)
            bag.write(STATE.name, serialize_message(state_msg), ns, ns)
            sp.header.stamp.sec, sp.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            sp.state_stamp = state_msg.header.stamp
            sp.forces = array.array("d", res.forces[k].tobytes())
            sp.cable_active = res.intact[k].tolist()
            sp.method = int(res.producer[k])
            sp.method_name = Producer(int(res.producer[k])).name.lower()
            sp.wrench_met = bool(res.wrench_met[k])
            sp.desired_wrench = array.array("d", res.w[k].tobytes())
            sp.achieved_wrench = array.array("d", (res.w[k] - res.residual[k]).tobytes())
            sp.residual_norm = math.sqrt(float(res.residual[k] @ res.residual[k]))
            sp.compute_time = res.compute_ns[k] * 1e-9
            sp.cycle = k
            bag.write(SETPOINT.name, serialize_message(sp), ns, ns)
    return path
