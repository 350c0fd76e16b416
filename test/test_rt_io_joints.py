"""The compiled take of JointState and publish of PoseEstimate (csrc/rt_io.c) against the
Python reference of the same step.

Messages go over real DDS (own domain, loopback) between rclpy entities of this process.
What the C take returns must equal ``cell_estimator.JointMap.decode`` on the same message:
the same lengths, rates and tensions (bit for bit: the same double operations), or the same
rejection, word for word. A PoseEstimate published from C must arrive with the fields the
node's rclpy path fills, behind the setpoints and in order.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

pytest.importorskip("cdpr_msgs")

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from cdpr_core.cell_estimator import JointMap
from cdpr_core.distribution import DistributionResult, Producer
from cdpr_core.errors import InputError
from cdpr_core.robot import load_robot, resolve_robot_file, robot_from_dict
from cdpr_msgs.msg import PoseEstimate, WinchSetpoint
from cdpr_ros_common import rt_io

if rt_io.load()[0] is None:
    pytest.skip(f"real-time I/O not built: {rt_io.load()[1]}", allow_module_level=True)

QOS = QoSProfile(depth=4000, reliability=ReliabilityPolicy.RELIABLE)


def _robot(name: str):
    if name == "no_winches":  # the joints are the cables: q = rho [m], effort = f [N]
        return robot_from_dict(
            dict(name="planar_body", dof=3, base_anchors=[[0, 0], [2, 0], [2, 2], [0, 2]],
                 platform_anchors=[[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]],
                 f_min=1, f_max=100, mass=1, inertia=0.1)
        )  # fmt: skip
    return load_robot(resolve_robot_file(name))


class Rig:
    """JointState publisher + an executor-free JointState subscription for RtIo, and
    rclpy subscriptions collecting the setpoints and PoseEstimates RtIo publishes."""

    def __init__(self, domain: int, robot, threaded: bool) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        n = self.node = rclpy.create_node("rt_io_joints", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(n)
        self.pub_js = n.create_publisher(JointState, "/t/joint_states", QOS)
        with n.handle:
            self.raw_sub = _rclpy.Subscription(
                n.handle, JointState, "/t/joint_states", QOS.get_c_qos_profile()
            )
        pub_sp = n.create_publisher(WinchSetpoint, "/t/sp", QOS)
        pub_eff = n.create_publisher(Float64MultiArray, "/t/eff", QOS)
        pub_pose = n.create_publisher(PoseEstimate, "/t/pose", QOS)
        self.sp: list[WinchSetpoint] = []
        self.pose: list[PoseEstimate] = []
        n.create_subscription(WinchSetpoint, "/t/sp", self.sp.append, QOS)
        n.create_subscription(PoseEstimate, "/t/pose", self.pose.append, QOS)
        self.jm = JointMap(robot)
        a = self.jm.arrays
        self.io = rt_io.RtIo(robot, self.raw_sub, pub_sp, pub_eff, threaded=threaded)
        self.io.set_joints(a.names, a.gain, a.l0, a.tension_gain, self.jm.raw_bound, pub_pose,
                           "cell_base")  # fmt: skip
        pubs = (self.pub_js, pub_sp, pub_pose)
        assert self.spin_until(lambda: all(p.get_subscription_count() for p in pubs))

    def spin_until(self, cond, timeout: float = 5.0) -> bool:
        end = time.monotonic() + timeout
        while not (done := cond()) and time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)
        return done

    def take(self, timeout: float = 2.0):
        """The next joint state as the C take returns it."""
        end = time.monotonic() + timeout
        while (j := self.io.take_joint()) is None and time.monotonic() < end:
            time.sleep(1e-3)
        assert j is not None, "no joint state arrived"
        return j

    def close(self) -> None:
        self.io.close()
        self.raw_sub.destroy_when_not_in_use()
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def rig_for(ros_domain):
    made = []

    def make(robot_name: str, threaded: bool = False) -> Rig:
        made.append(Rig(ros_domain, _robot(robot_name), threaded))
        return made[-1]

    yield make
    for r in made:
        r.close()


def _msg(names, pos, vel, eff, stamp: int) -> JointState:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 10**9)
    m.name = list(names)
    m.position, m.velocity, m.effort = (list(map(float, a)) for a in (pos, vel, eff))
    return m


def _cases(jm: JointMap, rng: np.random.Generator) -> list[JointState]:
    """Valid joint states in shuffled orders and every way JointMap.decode rejects one."""
    names, m = list(jm.names), len(jm.names)
    a = jm.arrays
    q = (rng.uniform(0.5, 2.0, m) - a.l0) / a.gain  # plausible lengths
    qd = rng.normal(0.0, 3.0, m)
    e = rng.uniform(5.0, 90.0, m) / a.tension_gain
    out = []
    for k in range(6):  # orders change between messages: the name cache must follow
        perm = rng.permutation(m) if k % 2 else np.arange(m)
        out.append((
            [names[i] for i in perm], q[perm] * (1 + 1e-3 * k), qd[perm], e[perm]
        ))  # fmt: skip
    bad_q = q.copy()
    bad_q[1] = math.nan
    bad_e = e.copy()
    bad_e[-1] = math.inf
    huge = qd.copy()
    huge[0] = 1e12
    extra, pad = [f"extra_joint_{i}" for i in range(2000)], [0.0] * 2000
    out += [
        (names[:-1], q[:-1], qd[:-1], e[:-1]),  # a missing joint
        ([*names, "tool_joint"], [*q, 0], [*qd, 0], [*e, 0]),  # an unknown extra joint
        (["motor_0", *names[1:]], q, qd, e),  # an unknown name instead of one
        ([names[0], *names[:-1]], q, qd, e),  # a repeated name
        (names, q, qd[:2], e),  # wrong sizes
        (names, q, qd, []),  # no efforts
        (names, bad_q, qd, e),  # NaN
        (names, q, qd, bad_e),  # Inf
        (names, q, huge, e),  # absurd
        ([], [], [], []),  # empty
        (["x" * 300, *names[1:]], q, qd, e),  # a name longer than the C buffer
        (names + extra, [*q, *pad], [*qd, *pad], [*e, *pad]),  # 2000 more: names cut in C
        (names, q, qd, e),  # valid again after all that
        (names[::-1], q[::-1], qd[::-1], e[::-1]),
    ]
    return [_msg(*c, stamp=1_700_000_000_000_000_000 + i * 10**6) for i, c in enumerate(out)]


@pytest.mark.parametrize("robot_name", ["paper_r2_frame", "ipanema1", "no_winches"])
def test_take_joint_decodes_like_joint_map(rig_for, robot_name):
    rig = rig_for(robot_name)
    rng = np.random.default_rng(11)
    for msg in _cases(rig.jm, rng):
        rig.pub_js.publish(msg)
        j = rig.take()
        assert (j.stamp_sec, j.stamp_nanosec) == (msg.header.stamp.sec, msg.header.stamp.nanosec)
        assert j.source_ns > 0 and j.received_ns >= j.source_ns - 10**9
        try:
            want = rig.jm.decode(tuple(msg.name), msg.position, msg.velocity, msg.effort)
        except InputError as err:
            assert j.error != rt_io.JOINT_OK, f"C accepted what JointMap refused: {err}"
            assert rig.io.joint_rejection(rig.jm) == str(err)
            continue
        assert j.error == rt_io.JOINT_OK, rig.io.joint_rejection(rig.jm)
        for got, ref in zip(rig.io.joint_arrays(), want, strict=True):
            np.testing.assert_array_equal(got, ref)


def test_take_joint_takes_one_message_per_call(rig_for):
    """Every joint state feeds the detector: a backlog comes out one by one, in order."""
    rig = rig_for("paper_r2_frame")
    jm, m = rig.jm, len(rig.jm.names)
    for k in range(50):
        rho = np.full(m, 1.0 + 1e-3 * k)
        q = (rho - jm.arrays.l0) / jm.arrays.gain
        rig.pub_js.publish(_msg(jm.names, q, np.zeros(m), np.zeros(m), 10**18 + k))
    time.sleep(0.3)
    got = []
    while (j := rig.io.take_joint()) is not None:
        assert j.error == rt_io.JOINT_OK
        got.append((j.stamp_nanosec, rig.io.joint_arrays()[0][0]))
    assert [g[0] for g in got] == [(10**18 + k) % 10**9 for k in range(50)]
    np.testing.assert_allclose([g[1] for g in got], 1.0 + 1e-3 * np.arange(50), rtol=1e-12)


def _result(rng, m: int, n: int) -> DistributionResult:
    return DistributionResult(rng.uniform(0, 100, m), Producer.PUNCTURE, True, np.zeros(n), "ok")


@pytest.mark.parametrize("threaded", [False, True])
def test_publish_pose_sends_every_field_behind_the_setpoints(rig_for, threaded):
    rig = rig_for("ipanema1", threaded)
    robot = rig.io._robot
    rng = np.random.default_rng(2)
    sent = []
    for k in range(40):
        res = _result(rng, robot.m, robot.n)
        rig.io.publish(res, np.zeros(robot.n), np.ones(robot.m, bool), 0.0, None, k, 0, "p")
        x, xd = rng.normal(size=robot.pose_size), rng.normal(size=robot.pose_size)
        used, f = rng.random(robot.m) > 0.2, rng.uniform(0, 100, robot.m)
        status = "ok" if k % 3 else f"not converged after {k} iterations"
        fields = ((k, 7), x, xd, used, f, 1e-4 * k, 10.0 + k, k % 3 != 0, k, k % 5 == 0)
        rig.io.publish_pose(*fields, status.encode())
        sent.append((*fields, status))
    assert rig.spin_until(lambda: len(rig.pose) == 40 and len(rig.sp) == 40)
    assert rig.io.poses_dropped == 0
    for msg, (stamp, x, xd, used, f, rms, cond, conv, it, cold, status) in zip(
        rig.pose, sent, strict=True
    ):
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == stamp
        assert msg.header.frame_id == "cell_base"
        np.testing.assert_array_equal(msg.pose, x)
        np.testing.assert_array_equal(msg.velocity, xd)
        assert list(msg.cable_used) == used.tolist()
        np.testing.assert_array_equal(msg.tension, f)
        assert (msg.residual_norm, msg.condition) == (rms, cond)
        assert (msg.converged, msg.iterations, msg.cold_start) == (conv, it, cold)
        assert msg.status == status
    assert [s.cycle for s in rig.sp] == list(range(40))  # the setpoints kept their order
