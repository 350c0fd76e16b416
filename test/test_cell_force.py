"""The force node fed by a ros2_control cell (issue #15, state_source joint_states): a test
node publishes sensor_msgs/JointState computed from a known pose with the robot's winch
model (cable_lengths -> joint_from_cable_length, effort_from_tension: the reference), and
the force node's PoseEstimate, setpoints and effort arrays are checked against that pose
and against cdpr_core's controller_step on it. Bad joint states are dropped with a WARN; a
break (tension -> 0, drum running away) is detected with reason "detected" within the
debounce; inconsistent settings are refused with a reason (exit 2)."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("cdpr_msgs")

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from cdpr_core.controller import controller_step
from cdpr_core.forward_kinematics import cable_lengths, length_jacobian
from cdpr_core.robot import (
    effort_from_tension,
    joint_from_cable_length,
    load_robot,
    resolve_robot_file,
)
from cdpr_force_node.params import FORCE_PARAMS, ForceParams, make_distributor, robot_defaults
from cdpr_msgs.msg import CableBreak, PoseEstimate, WinchSetpoint
from cdpr_ros_common import rt_io, topics
from cdpr_tools.procs import NodeProcess

pytestmark = [pytest.mark.ros]

ROBOT = load_robot(resolve_robot_file("paper_r2_frame"))  # the force node's default robot
X_TRUE = np.array([0.55, 0.62])  # m, inside the workspace
XD_TRUE = np.array([0.03, -0.02])  # m/s
TENSIONS = np.array([21.0, 34.0, 18.0, 40.0, 27.0])  # N, what the drives report
ORDER = [3, 0, 4, 1, 2]  # the message's joint order: the node must map by name


def joint_state(
    stamp_ns: int,
    x=X_TRUE,
    xd=XD_TRUE,
    tensions=TENSIONS,
    extra_length: np.ndarray | None = None,
    extra_rate: np.ndarray | None = None,
) -> JointState:
    """The joint state of pose x moving at xd with these cable tensions (reference model)."""
    rho = cable_lengths(ROBOT, x) + (0.0 if extra_length is None else extra_length)
    rho_dot = length_jacobian(ROBOT, x) @ xd + (0.0 if extra_rate is None else extra_rate)
    ws = ROBOT.winches
    q = [joint_from_cable_length(w, r) for w, r in zip(ws, rho, strict=True)]
    qd = [w.sign * rd / w.length_per_rad for w, rd in zip(ws, rho_dot, strict=True)]
    tau = [effort_from_tension(w, f) for w, f in zip(ws, tensions, strict=True)]
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.name = [ws[i].joint for i in ORDER]
    msg.position = [float(q[i]) for i in ORDER]
    msg.velocity = [float(qd[i]) for i in ORDER]
    msg.effort = [float(tau[i]) for i in ORDER]
    return msg


def _paths() -> list[str]:
    return ["rclpy", "compiled"] if rt_io.load()[0] is not None else ["rclpy"]


class Probe:
    """A test node: JointState publisher, collectors of the force node's outputs."""

    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = Node("cell_probe", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.sp: list[WinchSetpoint] = []
        self.eff: list[Float64MultiArray] = []
        self.pose: list[PoseEstimate] = []
        self.breaks: list[CableBreak] = []
        n = self.node
        n.create_subscription(WinchSetpoint, topics.SETPOINT.name, self.sp.append, 5000)
        n.create_subscription(Float64MultiArray, topics.EFFORT_COMMANDS.name, self.eff.append, 5000)
        n.create_subscription(PoseEstimate, topics.POSE_ESTIMATE.name, self.pose.append, 5000)
        n.create_subscription(
            CableBreak, topics.CABLE_BREAK.name, self.breaks.append, topics.CABLE_BREAK.qos
        )
        self.pub = n.create_publisher(JointState, topics.JOINT_STATES.name, topics.JOINT_STATES.qos)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.002)

    def drain(self, last_stamp: int, timeout: float = 20.0) -> None:
        """Spin until the setpoints and pose estimates answering ``last_stamp`` are in (a
        loaded machine's probe lags behind its 5 kHz of input), then a little more."""
        end = time.monotonic() + timeout

        def done() -> bool:
            sp = any(_stamp(s.state_stamp) >= last_stamp for s in self.sp[-50:])
            pose = any(_stamp(p.header.stamp) >= last_stamp for p in self.pose[-50:])
            return sp and pose

        while not done() and time.monotonic() < end:
            self.spin(0.05)
        self.spin(0.2)

    def wait_ready(self, force: NodeProcess) -> None:
        end = time.monotonic() + 30.0
        while (self.pub.get_subscription_count() == 0 or not self.sp) and time.monotonic() < end:
            self.spin(0.05)  # up once it publishes (holds answer stamp 0)
        assert self.sp, force.log()

    def stream(self, n: int, t0: int, **kwargs) -> list[int]:
        """Publish n joint states at ~1 kHz stamped t0 + k ms; returns the stamps."""
        stamps = []
        for k in range(n):
            stamp = t0 + k * 10**6
            self.pub.publish(joint_state(stamp, **kwargs))
            stamps.append(stamp)
            self.spin(0.001)
        return stamps

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _stamp(msg) -> int:
    return msg.sec * 10**9 + msg.nanosec


def _reference_forces(x: np.ndarray, xd: np.ndarray, removed: set[int]) -> np.ndarray:
    values = {s.name: s.default for s in FORCE_PARAMS()}
    values.update(robot_defaults(ROBOT))
    params = ForceParams.from_values(values)
    dist = make_distributor(ROBOT, params, removed)
    res, _ = controller_step(ROBOT, dist, x, xd, params.goal_pose, params.gains)
    return res.forces


def _start(ros_domain, log_dir, *params: str) -> NodeProcess:
    args = ["--ros-args", "-p", "state_source:=joint_states"]
    for p in params:
        args += ["-p", p]
    return NodeProcess("force_node", args, ros_domain, log_dir)


@pytest.mark.parametrize("io", _paths())
def test_pose_setpoints_and_efforts_follow_the_joint_state(ros_domain, tmp_path, io):
    force = _start(ros_domain, tmp_path / io, f"rt_io:={io}")
    probe = Probe()
    try:
        probe.wait_ready(force)
        sent = probe.stream(300, time.time_ns())
        probe.drain(sent[-1])
        stamps = set(sent)
    finally:
        probe.close()
        force.stop()
    log = force.log()
    poses = [p for p in probe.pose if _stamp(p.header.stamp) in stamps]
    assert len(poses) >= 250, log  # one per joint state used (best effort: a few may drop)
    assert all(p.converged and p.status == "ok" for p in poses), poses[0]
    for p in poses:
        np.testing.assert_allclose(p.pose, X_TRUE, atol=1e-6)
        np.testing.assert_allclose(p.velocity, XD_TRUE, atol=1e-9)
        np.testing.assert_allclose(p.tension, TENSIONS, rtol=1e-12)
    assert poses[0].cold_start and not poses[-1].cold_start
    answered = [s for s in probe.sp if _stamp(s.state_stamp) in stamps]
    assert len(answered) >= 250, log
    want = _reference_forces(X_TRUE, XD_TRUE, set())
    for s in answered:
        np.testing.assert_allclose(s.forces, want, atol=1e-6)
    # the effort array in joint units: tau_i = effort_from_tension(winch_i, f_i) [N m]
    tau = [effort_from_tension(w, f) for w, f in zip(ROBOT.winches, want, strict=True)]
    close = [e for e in probe.eff if np.allclose(e.data, tau, atol=1e-8)]
    assert len(close) >= 250, (probe.eff[-1].data, tau)
    assert not np.allclose(tau, want)  # drum torques, not forces


@pytest.mark.parametrize("io", _paths())
def test_bad_joint_states_are_dropped_with_a_warning(ros_domain, tmp_path, io):
    force = _start(ros_domain, tmp_path / io, f"rt_io:={io}")
    probe = Probe()
    names = [w.joint for w in ROBOT.winches]
    bad = []
    m = JointState(name=names[:-1], position=[0.0] * 4, velocity=[0.0] * 4, effort=[0.0] * 4)
    bad.append(m)  # a missing joint
    m = joint_state(0)
    m.position[2] = float("nan")
    bad.append(m)  # NaN
    m = joint_state(0)
    m.velocity = [0.0, 0.0]
    bad.append(m)  # wrong size
    m = joint_state(0)
    m.name = [f"motor_{i}" for i in range(ROBOT.m)]
    bad.append(m)  # unknown names
    m = joint_state(0)
    m.effort[0] = 1e300
    bad.append(m)  # huge
    try:
        probe.wait_ready(force)
        t0 = time.time_ns()
        for k, msg in enumerate(bad * 20):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t0 + k * 10**6, 10**9)
            probe.pub.publish(msg)
            probe.spin(0.001)
        probe.spin(0.3)
        sent = probe.stream(100, time.time_ns())  # still alive and answering
        probe.drain(sent[-1])
        good = set(sent)
    finally:
        probe.close()
        code = force.stop()
    log = force.log()
    bad_stamps = {t0 + k * 10**6 for k in range(len(bad) * 20)}
    assert not bad_stamps & {_stamp(s.state_stamp) for s in probe.sp}, log
    assert {_stamp(s.state_stamp) for s in probe.sp} & good, log
    assert "dropped joint state: missing joints ['winch_4']" in log, log
    assert "dropped joint state: joint state contains NaN or Inf" in log, log
    assert "dropped joint state: 5 joint names but 5 positions, 2 velocities" in log, log
    assert "dropped joint state: unknown joints ['motor_0'" in log, log
    assert "dropped joint state: joint state out of bounds" in log, log
    assert code == 0, log


@pytest.mark.parametrize("io", _paths())
def test_a_break_is_detected_within_the_debounce(ros_domain, tmp_path, io):
    force = _start(ros_domain, tmp_path / io, f"rt_io:={io}", "break_source:=detector")
    probe = Probe()
    want = _reference_forces(X_TRUE, XD_TRUE, set())
    k = int(np.argmax(want))  # a cable that pulls hard: its slack shows
    assert want[k] > 10.0
    runaway = 3.0  # m/s: the drum pays out cable without load
    try:
        probe.wait_ready(force)
        # detector only: the node does not subscribe to /cdpr/cable_break (the probe does)
        assert probe.node.count_subscribers(topics.CABLE_BREAK.name) == 1
        t0 = time.time_ns()
        probe.stream(200, t0)
        tensions = TENSIONS.copy()
        tensions[k] = 0.0
        broken = []
        for j in range(30):
            extra_l, extra_r = np.zeros(ROBOT.m), np.zeros(ROBOT.m)
            extra_l[k], extra_r[k] = runaway * (j + 1) * 1e-3, runaway
            broken += probe.stream(
                1, t0 + (200 + j) * 10**6, tensions=tensions, extra_length=extra_l,
                extra_rate=extra_r,
            )  # fmt: skip
        probe.drain(broken[-1])
    finally:
        probe.close()
        force.stop()
    log = force.log()
    assert [b.cable_index for b in probe.breaks] == [k], log
    brk = probe.breaks[0]
    assert brk.reason == "detected"
    # debounce 3: the third broken joint state completes it (a later one if one was lost)
    assert broken[2] <= _stamp(brk.header.stamp) <= broken[5], (brk, broken[:6])
    assert f"cable {k} break detected" in log and "tension 0.00 N" in log, log
    assert f"cable {k} removed from the distribution (detector" in log, log
    after = [s for s in probe.sp if _stamp(s.state_stamp) >= broken[10]]
    poses = [(p.status, p.cold_start, list(p.cable_used)) for p in probe.pose
             if _stamp(p.header.stamp) >= broken[3]]  # fmt: skip
    assert after and all(not s.cable_active[k] and s.forces[k] == 0.0 for s in after), poses


@pytest.mark.parametrize("io", _paths())
def test_output_phase_holds_each_setpoint_after_its_cycle_start(ros_domain, tmp_path, io):
    """output_phase 5 ms at 100 Hz: a setpoint answering a joint state goes out no sooner
    than 5 ms after that state was stamped (its cycle starts after the arrival, its output
    5 ms later); the joint states come every 30 ms, so no arrival releases one early."""
    force = _start(
        ros_domain, tmp_path / io, f"rt_io:={io}", "loop_mode:=thread", "control_rate:=100.0",
        "output_phase:=0.005",
    )  # fmt: skip
    probe = Probe()
    sent = []
    try:
        probe.wait_ready(force)
        for _ in range(15):
            stamp = time.time_ns()
            probe.pub.publish(joint_state(stamp))
            sent.append(stamp)
            probe.spin(0.03)
        probe.drain(sent[-1])
    finally:
        probe.close()
        force.stop()
    first: dict[int, int] = {}
    for s in probe.sp:
        first.setdefault(_stamp(s.state_stamp), _stamp(s.header.stamp))
    delays = [first[t] - t for t in sent if t in first]
    assert len(delays) >= 12, force.log()
    assert min(delays) >= 5_000_000, (delays, force.log())


@pytest.mark.parametrize(
    "params,reason",
    [
        (["break_source:=detector"], "break_source 'detector' needs state_source"),
        (["break_source:=both"], "break_source 'both' needs state_source"),
        (["state_source:=joint_states", "break_tension_low:=20.0"], "must be < break_setpoint"),
        (["state_source:=joint_states", "break_residual_max:=0.5"], "must be <= fk_max_res"),
        (["state_source:=cell"], "state_source"),
    ],
)
def test_inconsistent_cell_settings_are_refused(ros_domain, tmp_path, params, reason):
    args = ["--ros-args"]
    for p in params:
        args += ["-p", p]
    proc = NodeProcess("force_node", args, ros_domain, tmp_path)
    code = proc.wait(60.0)
    assert code == 2, proc.log()
    assert reason in proc.log(), proc.log()


def test_an_unusable_pose_holds_f_min_with_an_error(ros_domain, tmp_path):
    """Lengths no pose fits (one cable 5 cm too long: RMS residual > fk_max_residual) are
    not used: PoseEstimate converged false with the reason, setpoints at f_min, an ERROR in
    the log; consistent lengths again: control resumes (cold start)."""
    force = _start(ros_domain, tmp_path)
    probe = Probe()
    extra = np.zeros(ROBOT.m)
    extra[2] = 0.05
    try:
        probe.wait_ready(force)
        bad = set(probe.stream(100, time.time_ns(), extra_length=extra))
        probe.spin(0.2)
        sent = probe.stream(100, time.time_ns())
        probe.drain(sent[-1])
        good = set(sent)
    finally:
        probe.close()
        force.stop()
    log = force.log()
    poses = [p for p in probe.pose if _stamp(p.header.stamp) in bad]
    assert poses and all(not p.converged for p in poses), log
    assert "inconsistent lengths" in poses[0].status
    held = [s for s in probe.sp if _stamp(s.state_stamp) in bad]
    assert held and all(np.allclose(s.forces, ROBOT.f_min) for s in held), held[0].forces
    assert "pose from forward kinematics not usable, holding f_min: inconsistent" in log, log
    assert "[ERROR]" in log, log
    recovered = [p for p in probe.pose if _stamp(p.header.stamp) in good]
    assert recovered[0].cold_start and recovered[-1].converged, recovered[0]
    want = _reference_forces(X_TRUE, XD_TRUE, set())
    answered = [s for s in probe.sp if _stamp(s.state_stamp) in good]
    np.testing.assert_allclose(answered[-1].forces, want, atol=1e-6)
