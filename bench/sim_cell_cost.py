"""Per-step CPU cost of the sim's cell interface (the sim shares CPU 0 with the recorder).

Two figures:

1. In process, no DDS: microseconds per call of today's plant step (euler_cromer_step)
   and of what ``interface: cell`` adds per step (WinchCell.drive + WinchCell.sense, and
   filling the JointState message), median of many calls; printed with their ratio.
2. The running node: ``sim_node`` as a child process in each interface, with a controller
   stand-in in this process that answers every state it reads (cell: an effort array per
   joint state; platform_state/both: a WinchSetpoint per PlatformState) and reads the other
   stream too, like the recorder. Each run steps from the start and exits by itself after
   its motion time; the child's CPU (user + system, wait4) of a long run minus that of a
   short one, over the steps between, is the CPU per step [us] without the start-up.

Measured 2026-12-21 on the shared 2-core machine (other helpers' loads, so ranges of two
runs at load ~2-3): in process, the plant step 29-44 us, the cell adds 35-56 us (drive
7-11, drums and sensors 26-41, JointState fill 3-4). The node: platform_state 306-414,
cell 508-744, both 458-597 us of CPU per step (all its threads); cell - platform_state
+200-330 us per step, most of it the rclpy JointState publish and the rclpy effort
callback, not the models.

Run: .venv/bin/python bench/sim_cell_cost.py [--robot paper_r2_frame] [--seconds 5]
"""

from __future__ import annotations

import argparse
import array
import os
import signal
import subprocess
import time

import numpy as np

from cdpr_core.cell_plant import CellParams, WinchCell, efforts_from_tensions
from cdpr_core.dynamics import euler_cromer_step, initial_state
from cdpr_core.robot import load_robot, resolve_robot_file
from cdpr_sim_node.params import default_pose
from cdpr_tools.procs import executable, free_domain_id, ros_env

DT = 0.001


def _median_us(fn, calls: int) -> float:
    """Median thread CPU time of a call [us] (preemption by other processes not counted)."""
    times = np.empty(calls)
    for i in range(calls):
        t0 = time.thread_time_ns()
        fn()
        times[i] = time.thread_time_ns() - t0
    return float(np.median(times)) * 1e-3


def in_process(robot_name: str, calls: int) -> None:
    from sensor_msgs.msg import JointState

    robot = load_robot(resolve_robot_file(robot_name))
    state = initial_state(robot, default_pose(robot))
    cell = WinchCell(robot, CellParams(), robot.f_min, state)
    f = np.full(robot.m, 0.5 * (robot.f_min[0] + robot.f_max[0]))
    msg = JointState()
    msg.name = [w.joint for w in robot.winches]
    sample = cell.sense(robot, state, DT)

    def fill() -> None:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        msg.position = array.array("d", sample.position.tobytes())
        msg.velocity = array.array("d", sample.velocity.tobytes())
        msg.effort = array.array("d", sample.effort.tobytes())

    plant = _median_us(lambda: euler_cromer_step(robot, state, f, DT), calls)
    drive = _median_us(lambda: cell.drive(f, DT), calls)
    sense = _median_us(lambda: cell.sense(robot, state, DT), calls)
    msg_us = _median_us(fill, calls)
    added = drive + sense + msg_us
    print(f"in process ({robot.name}, median of {calls} calls):")
    print(f"  plant step (euler_cromer_step)  {plant:7.1f} us")
    print(f"  + drive (WinchCell.drive)       {drive:7.1f} us")
    print(f"  + drums, sensors (sense)        {sense:7.1f} us")
    print(f"  + JointState fill               {msg_us:7.1f} us")
    print(f"  cell adds {added:.1f} us per step = {added / plant:.2f}x the plant step")


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def node_cpu(robot_name: str, interface: str, motion_s: float) -> float:
    """CPU seconds (user + system) of a whole sim_node run of ``motion_s`` of motion
    (hold_until_first_setpoint false: it steps from the start and exits by itself), with
    this process answering what it publishes and reading both streams."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from cdpr_msgs.msg import PlatformState, WinchSetpoint
    from cdpr_ros_common.topics import EFFORT_COMMANDS, JOINT_STATES, SETPOINT, STATE

    robot = load_robot(resolve_robot_file(robot_name))
    domain = free_domain_id()
    cmd = [*executable("sim_node"), "--ros-args", "-p", f"robot_file:={robot_name}",
           "-p", f"interface:={interface}", "-p", "fault_reaction:=hold_last",
           "-p", "hold_until_first_setpoint:=false", "-p", "max_command_age:=5.0",
           "-p", f"max_duration:={motion_s}"]  # fmt: skip
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("cell_cost_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    f = np.full(robot.m, 0.2 * robot.f_max[0])
    efforts = efforts_from_tensions(robot.winches, f).tolist()
    effort_pub = node.create_publisher(Float64MultiArray, EFFORT_COMMANDS.name, 10)
    sp_pub = node.create_publisher(WinchSetpoint, SETPOINT.name, SETPOINT.qos)

    def on_state(msg: PlatformState) -> None:
        if interface != "cell":
            sp_pub.publish(WinchSetpoint(state_stamp=msg.header.stamp, forces=f.tolist(),
                                         cable_active=[True] * robot.m))  # fmt: skip

    def on_joints(_msg: JointState) -> None:
        if interface == "cell":
            effort_pub.publish(Float64MultiArray(data=efforts))

    node.create_subscription(PlatformState, STATE.name, on_state, STATE.qos)
    node.create_subscription(JointState, JOINT_STATES.name, on_joints, JOINT_STATES.qos)
    proc = subprocess.Popen(
        cmd, env=ros_env(domain), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    usage = None
    try:
        end = time.monotonic() + 120.0 + 20 * motion_s
        while usage is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
            pid, _, ru = os.wait4(proc.pid, os.WNOHANG)  # not Popen.poll: keep the rusage
            usage = ru if pid else None
    finally:
        if usage is None:
            proc.send_signal(signal.SIGINT)
            _, _, usage = os.wait4(proc.pid, 0)
        proc.returncode = 0  # reaped here
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="paper_r2_frame")
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--no-node", action="store_true", help="only the in-process figures")
    args = ap.parse_args()
    in_process(args.robot, args.calls)
    if args.no_node:
        return
    short, long_ = 1.0, 1.0 + args.seconds
    steps = round(args.seconds / DT)
    print(f"sim_node CPU per step: (CPU of a {long_:.0f} s run - CPU of a {short:.0f} s run) / "
          f"{steps} steps, answered by this process:")  # fmt: skip
    cost = {}
    for interface in ("platform_state", "cell", "both"):
        us = node_cpu(args.robot, interface, long_) - node_cpu(args.robot, interface, short)
        cost[interface] = us / steps * 1e6
        print(f"  {interface:15s} {cost[interface]:7.1f} us per step")
    print(f"  cell - platform_state: {cost['cell'] - cost['platform_state']:+.1f} us per step")


if __name__ == "__main__":
    main()
