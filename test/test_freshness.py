"""Never act on old data: the closed loop over real DDS, attacked with old samples.

The 0.3.2 defect: a reliable real-time reader could be fed ~1 s old setpoints from the
writer's history, the sim applied them, and the loop fell into a limit cycle far outside the
frame while every status said ok. Here the same class of input is produced on purpose:

* a replayer re-publishes the controller's own setpoints 50 ms late (answers to states 50
  steps old, arriving beside the fresh ones): the sim must never apply them, say so, and
  the rescue must still end at the goal inside the frame;
* the sim's process is stopped for 1 s mid-motion (SIGSTOP): after it resumes, the applied
  setpoints must be fresh again within 50 ms;
* states with old stamps injected beside a fresh stream: the force node must never answer
  an older state than one it has answered, and must report the backlog;
* the force node is SIGKILLed: the sim's drive watchdog must brake within command_timeout.

Independent reference: the sim's ground truth (PlatformState pose, command_age,
drive_state) against the workspace box and the goal of the robot and params files.
"""

from __future__ import annotations

import itertools
import os
import re
import signal
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import yaml

pytest.importorskip("cdpr_msgs")

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from cdpr_core.robot import load_robot, resolve_robot_file
from cdpr_msgs.msg import PlatformState, WinchSetpoint
from cdpr_ros_common import topics
from cdpr_tools.procs import ROOT, NodeProcess

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PARAMS = ROOT / "config" / "params" / "paper_r2_rescue.yaml"
_YAML = yaml.safe_load(PARAMS.read_text())
GOAL = np.asarray(_YAML["cdpr_force_node"]["ros__parameters"]["goal_pose"])
ROBOT = load_robot(resolve_robot_file(_YAML["cdpr_force_node"]["ros__parameters"]["robot_file"]))
MAX_AGE = 0.02  # the sim's default max_command_age [s]
DT = 0.001


class Watcher:
    """A test node in a context of its own: collects the sim's states, its /diagnostics
    and the force node's setpoints."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.states: list[tuple[float, PlatformState]] = []  # (receive time, msg)
        self.sent: list[int] = []  # per state: its DDS source timestamp [ns, wall clock]
        self.setpoints: list[WinchSetpoint] = []
        self.diags: list[DiagnosticStatus] = []
        node.create_subscription(PlatformState, topics.STATE.name, self._on_state, 2000)
        node.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS.name, self._on_diag, topics.DIAGNOSTICS.qos
        )
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)

    def _on_state(self, msg: PlatformState, info: dict) -> None:
        self.states.append((time.monotonic(), msg))
        self.sent.append(info["source_timestamp"])

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.diags.extend(msg.status)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def spin_while(self, cond, timeout: float) -> None:
        end = time.monotonic() + timeout
        while cond() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def drain(self, quiet: float = 0.5, timeout: float = 30.0) -> None:
        """Spin until nothing arrived for ``quiet`` seconds: a loaded machine delays this
        Python reader by seconds, and the tests judge the run by its last states."""
        end = time.monotonic() + timeout
        n, last = -1, time.monotonic()
        while time.monotonic() < end and time.monotonic() - last < quiet:
            self.executor.spin_once(timeout_sec=0.01)
            if len(self.states) != n:
                n, last = len(self.states), time.monotonic()


@contextmanager
def _watcher(name: str) -> Iterator[Watcher]:
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = Node(name, context=ctx)
    try:
        yield Watcher(node)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def _args(*extra: str) -> list[str]:
    # wait_for_subscribers 2: the force node and the watcher (no recorder here)
    return ["--ros-args", "--params-file", str(PARAMS), *extra]


def _moving(states: list[tuple[float, PlatformState]]) -> list[PlatformState]:
    return [m for _, m in states if m.drive_state != PlatformState.DRIVE_WAITING]


def _assert_inside_and_at_goal(states: list[PlatformState]) -> None:
    pos = np.array([[m.pose.position.x, m.pose.position.y] for m in states])
    box = ROBOT.workspace
    assert np.all(pos >= box[:, 0]) and np.all(pos <= box[:, 1]), (pos.min(0), pos.max(0))
    assert np.linalg.norm(pos[-1] - GOAL) < 0.01, pos[-1]


def _assert_ages(states: list[PlatformState]) -> None:
    """Every applied setpoint answers a state at most max_command_age old, or the drives
    are in their fault reaction (reported as ERROR: checked by the callers)."""
    for m in states:
        if m.drive_state == PlatformState.DRIVE_ACTIVE:
            assert 0.0 <= m.command_age <= MAX_AGE + 1e-9, (m.step, m.command_age)


def test_setpoints_answering_old_states_are_never_applied(ros_domain, tmp_path):
    """An attacker answers every state with the forces applied 50 steps earlier, stamped as
    the answer to that old state: what a backlog in a writer's history delivered. The sim
    applies none of them, reports them, and the rescue ends at the goal inside the frame."""
    force = NodeProcess("force_node", _args(), ros_domain, tmp_path)
    sim = NodeProcess("sim_node", _args("-p", "max_duration:=3.0"), ros_domain, tmp_path)
    try:
        with _watcher("fresh_replayer") as w:
            pub = w.node.create_publisher(WinchSetpoint, topics.SETPOINT.name, 2000)
            history: deque[PlatformState] = deque(maxlen=51)
            replayed = [0]

            def replay(msg: PlatformState) -> None:
                history.append(msg)
                old = history[0]
                if len(history) == history.maxlen and any(old.applied_forces):
                    pub.publish(
                        WinchSetpoint(
                            state_stamp=old.header.stamp, forces=old.applied_forces,
                            cable_active=[True] * ROBOT.m, method=WinchSetpoint.METHOD_PUNCTURE,
                        )
                    )  # fmt: skip
                    replayed[0] += 1

            w.node.create_subscription(PlatformState, topics.STATE.name, replay, 2000)
            w.spin_while(lambda: sim.running(), 90.0)
            w.drain()
        assert sim.wait(10.0) == 0, sim.log()[-3000:]
    finally:
        for p in (sim, force):
            p.stop()
    assert replayed[0] > 200, replayed  # the attack was real (a Python reader: load-bound)
    moving = _moving(w.states)
    assert len(moving) > 300, (len(moving), sim.log()[-2000:])
    _assert_ages(moving)
    _assert_inside_and_at_goal(moving)
    log = sim.log()
    assert "stale setpoints:" in log, log[-3000:]  # reported when it started
    stale = int(re.search(r"(\d+) stale setpoints", log)[1])
    assert stale > 50, (stale, replayed)  # they reached the sim (DDS drops some of a burst)
    assert any(d.level == DiagnosticStatus.WARN and "max_command_age" in d.message for d in w.diags)


def test_after_a_1_s_stall_of_the_sim_the_applied_setpoints_are_fresh_within_50_ms(
    ros_domain, tmp_path
):
    force = NodeProcess("force_node", _args(), ros_domain, tmp_path)
    sim = NodeProcess("sim_node", _args("-p", "max_duration:=4.0"), ros_domain, tmp_path)
    try:
        with _watcher("fresh_stall") as w:
            w.spin_while(lambda: len(_moving(w.states)) < 300 and sim.running(), 60.0)
            os.killpg(sim.proc.pid, signal.SIGSTOP)
            time.sleep(1.0)
            os.killpg(sim.proc.pid, signal.SIGCONT)
            resumed = time.time_ns()
            w.spin_while(lambda: sim.running(), 60.0)
            w.drain()
        assert sim.wait(10.0) == 0, sim.log()[-3000:]
    finally:
        for p in (sim, force):
            p.stop()
    moving = _moving(w.states)
    # what the sim published after it resumed (by its own publish time: this Python reader
    # may lag by seconds on a loaded machine)
    after = [m for (_, m), sent in zip(w.states, w.sent, strict=True) if sent > resumed]
    assert len(after) > 300, len(after)
    # within 50 steps (50 ms of simulated time) of the resume, the drives apply setpoints
    # answering a state at most 3 steps old again. (Held across the stall, the controller's
    # holds answer no state: the watchdog brakes until then, as a cell's drives would.)
    # (The first applied one may be older, within max_command_age: on a loaded host the
    # answer to the first state after the resume took 4 ms once.)
    active = [i for i, m in enumerate(after) if m.drive_state == PlatformState.DRIVE_ACTIVE]
    assert active and after[active[0]].command_age <= MAX_AGE, after[active[0]] if active else None
    fresh = next(i for i in active if after[i].command_age <= 3 * DT)
    assert fresh < 50, (fresh, after[fresh], [after[i].command_age for i in active[:10]])
    _assert_ages(moving)  # then never older than max_command_age unless in a fault (ERROR)
    _assert_inside_and_at_goal(moving)
    assert "drive watchdog tripped ended" in sim.log() or "drive watchdog" not in sim.log()


def test_the_force_node_never_answers_an_older_state_than_it_has_answered(ros_domain, tmp_path):
    """Fresh states at 1 kHz, and between them bursts of states stamped 30-200 ms earlier
    (a backlog arriving late): no setpoint answers one of them, and /diagnostics warns."""
    force = NodeProcess("force_node", _args(), ros_domain, tmp_path)
    try:
        with _watcher("fresh_states") as w:
            w.node.create_subscription(
                WinchSetpoint, topics.SETPOINT.name, w.setpoints.append, topics.SETPOINT.qos
            )
            pub = w.node.create_publisher(PlatformState, topics.STATE.name, topics.STATE.qos)

            def state(stamp_ns: int, x: float) -> PlatformState:
                msg = PlatformState(dof=2, cable_intact=[True] * ROBOT.m)
                msg.header.frame_id = "base"
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
                msg.pose.position.x, msg.pose.position.y = x, 0.6
                return msg

            t0 = time.time_ns()
            w.spin_while(lambda: pub.get_subscription_count() == 0, 20.0)
            injected = set()
            for k in range(3000):
                stamp = t0 + k * 10**6
                pub.publish(state(stamp, 0.6))
                if k % 100 == 50:
                    for lag_ms in (200, 100, 30):
                        old = stamp - lag_ms * 10**6 - 500_000  # between two fresh ones
                        injected.add(old)
                        pub.publish(state(old, 0.2))  # far from the fresh pose
                w.spin_for(0.0008)
            w.spin_for(1.5)  # the last /diagnostics window
        assert force.running(), force.log()[-2000:]
    finally:
        force.stop()
    answered = [m.state_stamp.sec * 10**9 + m.state_stamp.nanosec for m in w.setpoints]
    answered = [a for a in answered if a >= t0]
    # a third of the 3000 states answered as seen by this Python reader (beside its own
    # 1 kHz publishing, a loaded host let it take 1945 of the setpoints once)
    assert len(set(answered)) > 1000, len(set(answered))
    assert not injected & set(answered), sorted(injected & set(answered))[:5]
    assert all(b >= a for a, b in itertools.pairwise(answered))
    warned = [d for d in w.diags if "older than the newest" in d.message]
    assert warned and all(d.level == DiagnosticStatus.WARN for d in warned), [
        d.message for d in w.diags
    ]
    assert "old states dropped:" in force.log()


def test_a_killed_controller_trips_the_drive_watchdog_within_command_timeout(ros_domain, tmp_path):
    """SIGKILL of the force node mid-motion: the sim brakes (drive_state FAULT, the platform
    held still) within command_timeout (25 ms) and says so as an ERROR, in its log and on
    /diagnostics; with the defaults it used to apply the last setpoint forever."""
    force = NodeProcess("force_node", _args(), ros_domain, tmp_path)
    sim = NodeProcess("sim_node", _args("-p", "max_duration:=0.0"), ros_domain, tmp_path)
    try:
        with _watcher("fresh_kill") as w:
            w.spin_while(lambda: len(_moving(w.states)) < 200 and sim.running(), 60.0)
            os.killpg(force.proc.pid, signal.SIGKILL)
            killed = time.time_ns()
            w.spin_for(1.5)
            w.drain()
            assert sim.running(), sim.log()[-2000:]
    finally:
        sim.stop()
        force.stop()
    after = [(t, m) for (_, m), t in zip(w.states, w.sent, strict=True) if t > killed]
    fault = [(t, m) for t, m in after if m.drive_state == PlatformState.DRIVE_FAULT]
    assert fault, sim.log()[-2000:]
    first_t, first = fault[0]
    # published by the sim within command_timeout (25 ms) of the kill, by its DDS source
    # time (+10 ms for the kill to take effect and the step's own period)
    assert (first_t - killed) * 1e-9 < 0.025 + 0.01, (first_t - killed) * 1e-9
    # once braked, held: the drives stay in the fault reaction, the platform does not move
    last = [m for _, m in after if m.step >= first.step]
    assert len(last) > 300, len(last)
    assert all(m.drive_state == PlatformState.DRIVE_FAULT for m in last)
    pos = np.array([[m.pose.position.x, m.pose.position.y] for m in last])
    assert np.ptp(pos, axis=0).max() == 0.0
    assert all(m.twist.linear.x == 0.0 == m.twist.linear.y for m in last)
    assert "drive watchdog tripped: 'brake' applied" in sim.log()
    assert any(d.level == DiagnosticStatus.ERROR and "watchdog" in d.message for d in w.diags)
