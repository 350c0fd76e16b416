"""A stand-in ros2_control cell for bench/loop.py --state-source joint_states: publishes
sensor_msgs/JointState on /joint_states at 1 kHz (absolute deadlines, the last 200 us
busy-waited) for a platform moving on a slow circle (r 5 cm, 4 s) around the rescue goal,
with the robot's winch model (cable_lengths -> joint_from_cable_length; efforts of 20 N
per cable through effort_from_tension). No dynamics: the loop's timing is what is measured.

Run by bench/loop.py; alone: .venv/bin/python bench/joint_publisher.py --seconds 10
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import rclpy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cdpr_core.forward_kinematics import cable_lengths, length_jacobian  # noqa: E402
from cdpr_core.robot import (  # noqa: E402
    effort_from_tension,
    joint_from_cable_length,
    load_robot,
    resolve_robot_file,
)
from cdpr_ros_common import topics  # noqa: E402

GOAL = np.array([0.75, 0.75])  # m
RADIUS, PERIOD = 0.05, 4.0  # m, s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--robot", default="paper_r2_frame")
    ap.add_argument("--wait-subscribers", type=int, default=2, help="force node + recorder")
    ap.add_argument("--cpu", type=int, default=0)
    ap.add_argument("--fifo", type=int, default=30, help="SCHED_FIFO priority (0: normal)")
    a = ap.parse_args()
    robot = load_robot(resolve_robot_file(a.robot))
    ws = robot.winches
    try:
        os.sched_setaffinity(0, {a.cpu})
        if a.fifo > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.fifo))
    except (OSError, AttributeError) as err:
        print(f"joint_publisher: real-time settings refused ({err})", flush=True)
    rclpy.init()
    node = rclpy.create_node("cell_joint_publisher")
    pub = node.create_publisher(JointState, topics.JOINT_STATES.name, topics.JOINT_STATES.qos)
    end = time.monotonic() + 30.0
    while pub.get_subscription_count() < a.wait_subscribers and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(0.5)
    msg = JointState()
    msg.name = [w.joint for w in ws]
    tau = [effort_from_tension(w, 20.0) for w in ws]
    period = 1e-3
    t0 = deadline = time.monotonic()
    n = round(a.seconds / period)
    for k in range(n):
        t = k * period
        ang = 2 * math.pi * t / PERIOD
        x = GOAL + RADIUS * np.array([math.cos(ang), math.sin(ang)])
        xd = RADIUS * 2 * math.pi / PERIOD * np.array([-math.sin(ang), math.cos(ang)])
        rho = cable_lengths(robot, x)
        rate = length_jacobian(robot, x) @ xd
        msg.position = [joint_from_cable_length(w, r) for w, r in zip(ws, rho, strict=True)]
        msg.velocity = [w.sign * rd / w.length_per_rad for w, rd in zip(ws, rate, strict=True)]
        msg.effort = tau
        now = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
        pub.publish(msg)
        deadline += period
        left = deadline - time.monotonic()
        if left > 2e-4:
            time.sleep(left - 2e-4)
        while time.monotonic() < deadline:
            pass
        if time.monotonic() - deadline > 0.01:
            deadline = time.monotonic()  # far behind: resynchronise
    print(f"joint_publisher: {n} joint states in {time.monotonic() - t0:.2f} s", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
