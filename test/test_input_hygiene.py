"""Input hygiene of the force node (issue #14 B), on both state paths (rt_io compiled and
rclpy): states from another frame are dropped with a reason; stamps of 0, stamps more than
1 s ahead of this host's clock and stamps that go back are counted and warned about; every
cable removal is logged once with its source; distinct warnings are not swallowed by one
shared throttle. A test node publishes the states; the force node's setpoints and its log
are the evidence."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("cdpr_msgs")

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from cdpr_core.robot import load_robot, resolve_robot_file
from cdpr_msgs.msg import CableBreak, PlatformState, WinchSetpoint
from cdpr_ros_common import rt_io, topics
from cdpr_tools.procs import NodeProcess

pytestmark = [pytest.mark.ros]

ROBOT = load_robot(resolve_robot_file("paper_r2_frame"))  # the force node's default robot


def _state(stamp_ns: int, frame: str = "base", intact: list[bool] | None = None) -> PlatformState:
    msg = PlatformState(dof=2, cable_intact=intact or [True] * ROBOT.m)
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.pose.position.x, msg.pose.position.y = 0.6, 0.6
    return msg


def _paths() -> list[str]:
    compiled = rt_io.load()[0] is not None
    return ["rclpy", "compiled"] if compiled else ["rclpy"]


@pytest.mark.parametrize("io", _paths())
def test_force_node_checks_frames_stamps_and_logs_removals(ros_domain, tmp_path, io):
    force = NodeProcess(
        "force_node", ["--ros-args", "-p", f"rt_io:={io}"], ros_domain, tmp_path / io
    )
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = Node("hygiene_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    answered: list[int] = []

    def on_setpoint(msg: WinchSetpoint) -> None:
        answered.append(msg.state_stamp.sec * 10**9 + msg.state_stamp.nanosec)

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.005)

    try:
        node.create_subscription(WinchSetpoint, topics.SETPOINT.name, on_setpoint, 1000)
        pub = node.create_publisher(PlatformState, topics.STATE.name, topics.STATE.qos)
        brk = node.create_publisher(CableBreak, topics.CABLE_BREAK.name, topics.CABLE_BREAK.qos)
        end = time.monotonic() + 30.0
        while (pub.get_subscription_count() == 0 or not answered) and time.monotonic() < end:
            spin(0.05)  # the force node is up once it publishes (holds answer stamp 0)
        assert answered, force.log()
        t0 = time.time_ns()
        world = set()
        for k in range(300):  # fresh states in "base", each followed by one in "world"
            stamp = t0 + k * 10**6
            pub.publish(_state(stamp))
            pub.publish(_state(stamp + 500_000, frame="world"))
            world.add(stamp + 500_000)
            spin(0.001)
        base_ok = [a for a in answered if a >= t0]
        for k in range(20):  # stamps that go back by 50 ms
            pub.publish(_state(t0 + (299 - 50) * 10**6 + k))
        for _ in range(10):  # an unset stamp (best effort: a single sample may be lost)
            pub.publish(_state(0))
            spin(0.001)
        intact = [True] * ROBOT.m
        intact[3] = False
        for k in range(50):  # the flag arrives in many states: one log line
            pub.publish(_state(t0 + (300 + k) * 10**6, intact=intact))
            spin(0.001)
        for index in (99, 65535, 2, 2):  # two unknown indices right after another
            brk.publish(CableBreak(cable_index=index, reason="test"))
        spin(0.5)
        for _ in range(10):  # 10 s ahead of this clock
            pub.publish(_state(time.time_ns() + 10 * 10**9))
            spin(0.001)
        spin(1.0)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        force.stop()
    log = force.log()
    assert base_ok, log
    assert not world & set(answered), "a setpoint answered a state of another frame"
    assert "dropped platform state: state in frame 'world', expected 'base'" in log, log
    assert "stamps went back" in log, log
    assert "stamped 0 (unset header.stamp)" in log, log
    assert "ahead of this host's clock" in log, log
    assert log.count("cable 3 removed from the distribution (state flag") == 1, log
    assert log.count("cable 2 removed from the distribution (event") == 1, log
    assert "unknown cable index 99 " in log and "unknown cable index 65535 " in log, log
