"""The force node's compiled real-time I/O (csrc/rt_io.c) against rclpy itself.

Messages go over real DDS (own domain, loopback) between rclpy entities of this process:
what the C take decodes must equal node.pose_from_state on the same message (or its
rejection, word for word), and what the C publish sends must arrive in rclpy with every
field the node's rclpy path fills. The publisher thread must keep order and count.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest

pytest.importorskip("cdpr_msgs")

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

from cdpr_core.distribution import DistributionResult, Producer
from cdpr_core.errors import CdprError
from cdpr_core.robot import effort_from_tension, load_robot, resolve_robot_file, robot_from_dict
from cdpr_force_node.node import pose_from_state
from cdpr_msgs.msg import PlatformState, WinchSetpoint
from cdpr_ros_common import rt_io

if rt_io.load()[0] is None:
    pytest.skip(f"real-time I/O not built: {rt_io.load()[1]}", allow_module_level=True)

# deep enough for everything a test sends before it spins (the burst test: ~2 000)
QOS = QoSProfile(depth=8000, reliability=ReliabilityPolicy.RELIABLE)


class Rig:
    """A node with a PlatformState publisher, a raw (executor-free) state subscription,
    setpoint/effort publishers for RtIo and rclpy subscriptions that collect them."""

    def __init__(self, domain: int, name: str) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(f"rt_io_{name}", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        n = self.node
        self.pub_state = n.create_publisher(PlatformState, f"/{name}/state", QOS)
        with n.handle:
            self.raw_sub = _rclpy.Subscription(
                n.handle, PlatformState, f"/{name}/state", QOS.get_c_qos_profile()
            )
        self.pub_sp = n.create_publisher(WinchSetpoint, f"/{name}/sp", QOS)
        self.pub_eff = n.create_publisher(Float64MultiArray, f"/{name}/eff", QOS)
        self.sp: list[WinchSetpoint] = []
        self.eff: list[Float64MultiArray] = []
        n.create_subscription(WinchSetpoint, f"/{name}/sp", self.sp.append, QOS)
        n.create_subscription(Float64MultiArray, f"/{name}/eff", self.eff.append, QOS)
        self.io: rt_io.RtIo | None = None
        pubs = (self.pub_state, self.pub_sp, self.pub_eff)
        assert self.spin_until(lambda: all(p.get_subscription_count() for p in pubs))

    def make_io(self, robot, **kw) -> rt_io.RtIo:
        self.io = rt_io.RtIo(robot, self.raw_sub, self.pub_sp, self.pub_eff, **kw)
        return self.io

    def spin_until(self, cond, timeout: float = 5.0) -> bool:
        end = time.monotonic() + timeout
        while not (done := cond()) and time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)
        return done

    def close(self) -> None:
        if self.io is not None:
            self.io.close()
        self.raw_sub.destroy_when_not_in_use()
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def rig(ros_domain, request):
    r = Rig(ros_domain, request.node.name.split("[")[0][5:])
    yield r
    r.close()


def _robot(dof: int):
    if dof == 2:
        return load_robot(resolve_robot_file("config/robots/paper_r2_frame.yaml"))
    if dof == 6:
        return load_robot(resolve_robot_file("config/robots/ipanema1.yaml"))
    return robot_from_dict(
        dict(name="planar_body", dof=3, base_anchors=[[0, 0], [2, 0], [2, 2], [0, 2]],
             platform_anchors=[[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]],
             f_min=1, f_max=100, mass=1, inertia=0.1)
    )  # fmt: skip


_STAMPS = itertools.count(1_000_000)  # rising: the take keeps no state older than its newest


def _state(robot_dof: int, m: int, rng: np.random.Generator, **bad) -> PlatformState:
    msg = PlatformState(dof=robot_dof)
    msg.header.stamp.sec, msg.header.stamp.nanosec = next(_STAMPS), 123456789
    p, v = msg.pose.position, msg.twist.linear
    p.x, p.y, p.z = rng.normal(size=3)
    v.x, v.y, v.z = rng.normal(size=3)
    msg.rpy = rng.normal(size=3).tolist()
    msg.rpy_rate = rng.normal(size=3).tolist()
    msg.cable_intact = (rng.random(m) > 0.3).tolist()
    for key, value in bad.items():
        if key in ("x", "y", "z"):
            setattr(msg.pose.position, key, value)
        else:
            setattr(msg, key, value)
    return msg


def _cases(dof: int, m: int) -> list[dict]:
    return [
        {},
        {"cable_intact": []},  # a sim that sends no intact flags
        {"x": math.nan},
        {"y": math.inf},
        {"rpy_rate": [0.0, math.nan, 0.0]},
        {"dof": 6 if dof != 6 else 2},
        {"cable_intact": [True] * (m + 1)},
        {"rpy": [0.0, 0.0]},
        {"rpy": [0.0, 0.0, 0.0, 0.0]},
        {"rpy_rate": []},
    ]


@pytest.mark.parametrize("dof", [2, 3, 6])
def test_take_decodes_like_pose_from_state(rig, dof):
    robot = _robot(dof)
    io = rig.make_io(robot)
    rng = np.random.default_rng(dof)
    for case in _cases(dof, robot.m) * 3:
        msg = _state(dof, robot.m, rng, **case)
        rig.pub_state.publish(msg)
        got: list = []

        def taken(got: list = got) -> bool:
            got.append(io.take_states())
            return io.state.taken > 0

        assert rig.spin_until(taken, 2.0), "the state never arrived"
        state = got[-1]
        try:
            x, xd = pose_from_state(msg, robot)
        except CdprError as err:
            assert state is None and io.state.rejected == 1
            assert io.rejection() == str(err)
            continue
        assert state is not None and io.state.rejected == 0
        np.testing.assert_array_equal(state[0], x)
        np.testing.assert_array_equal(state[1], xd)
        assert state[2] == (msg.header.stamp.sec, msg.header.stamp.nanosec)
        assert state[4] == tuple(int(b) for b in msg.cable_intact)
        assert state[5] > 0  # the DDS source timestamp
        assert abs(state[3] - time.monotonic()) < 1.0


def test_take_keeps_the_newest_of_several(rig):
    robot = _robot(2)
    io = rig.make_io(robot)
    rng = np.random.default_rng(1)
    msgs = [_state(2, robot.m, rng) for _ in range(5)]
    msgs[-2].pose.position.x = math.nan  # a bad one in between is counted, not kept
    for msg in msgs:
        rig.pub_state.publish(msg)
    time.sleep(0.2)
    state = io.take_states()
    assert (io.state.taken, io.state.rejected) == (5, 1)
    np.testing.assert_array_equal(state[0], [msgs[-1].pose.position.x, msgs[-1].pose.position.y])
    assert io.take_states() is None and io.state.taken == 0


def _stamped(msg: PlatformState, ns: int) -> PlatformState:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return msg


def test_take_judges_states_by_their_stamps_not_their_arrival(rig):
    """A backlog (older stamps arriving after a newer state) never displaces the newest
    state; older ones are counted, and stale beyond max_lag. After accept_any_stamp (the
    node calls it once it has gone stale) a state whose stamps went back is taken."""
    robot = _robot(2)
    io = rig.make_io(robot)
    io.set_freshness(0.05, 0.0)
    rng = np.random.default_rng(7)
    t = 1_800_000_000 * 10**9
    newest = _stamped(_state(2, robot.m, rng), t)
    rig.pub_state.publish(newest)
    _take(rig, io)
    backlog = [_stamped(_state(2, robot.m, rng), t - k * 10**6) for k in (100, 60, 30, 1)]
    for msg in backlog:  # 100, 60, 30 and 1 ms older than the newest
        rig.pub_state.publish(msg)
    time.sleep(0.2)
    assert io.take_states() is None
    assert (io.state.taken, io.state.older, io.state.stale) == (4, 4, 2)
    newer = _stamped(_state(2, robot.m, rng), t + 10**6)
    rig.pub_state.publish(newer)
    state = _take(rig, io)
    np.testing.assert_array_equal(state[0], [newer.pose.position.x, newer.pose.position.y])
    io.accept_any_stamp()
    restarted = _stamped(_state(2, robot.m, rng), t - 10 * 10**9)
    rig.pub_state.publish(restarted)
    assert _take(rig, io)[2] == (restarted.header.stamp.sec, restarted.header.stamp.nanosec)


def _take(rig, io) -> tuple:
    got: list = []
    assert rig.spin_until(lambda: got.append(io.take_states()) or got[-1] is not None)
    return got[-1]


def test_take_drops_states_that_left_their_publisher_too_long_ago(rig):
    """The source-time check: a state taken more than max_source_age after its DDS source
    timestamp is stale, whatever its header stamp (a backlog looks fresh by arrival)."""
    robot = _robot(2)
    io = rig.make_io(robot)
    io.set_freshness(0.05, 0.05)
    rng = np.random.default_rng(8)
    rig.pub_state.publish(_state(2, robot.m, rng))
    time.sleep(0.15)  # it waits in the reader: older than 50 ms when taken
    assert io.take_states() is None and (io.state.taken, io.state.stale) == (1, 1)
    io.set_freshness(0.05, 0.5)
    rig.pub_state.publish(_state(2, robot.m, rng))
    time.sleep(0.15)
    assert io.take_states() is not None and io.state.stale == 0


def _result(rng, m: int, n: int, producer: Producer) -> DistributionResult:
    return DistributionResult(
        rng.uniform(0, 100, m), producer, producer is Producer.PUNCTURE, rng.normal(size=n), "ok"
    )


@pytest.mark.parametrize("threaded", [False, True])
def test_effort_array_in_joint_units(rig, threaded):
    """With effort gains (a robot with winches) the effort array holds the drum torques
    tau_i = effort_from_tension(winch_i, f_i) [N m]; the setpoint keeps the forces [N]."""
    robot = _robot(6)
    gain = np.array([effort_from_tension(w, 1.0) for w in robot.winches])
    io = rig.make_io(robot, threaded=threaded, effort_gain=gain)
    rng = np.random.default_rng(5)
    sent = []
    for k in range(10):
        res = _result(rng, robot.m, robot.n, Producer.PUNCTURE)
        state = (None, None, (17 + k, 0), 0.0, (), 0)
        io.publish(res, np.zeros(robot.n), np.ones(robot.m, bool), 0.0, state, k, 0, "puncture")
        sent.append(res.forces.copy())
    assert rig.spin_until(lambda: len(rig.sp) == 10 and len(rig.eff) == 10)
    for msg, eff, f in zip(rig.sp, rig.eff, sent, strict=True):
        np.testing.assert_array_equal(msg.forces, f)
        want = [effort_from_tension(w, fi) for w, fi in zip(robot.winches, f, strict=True)]
        np.testing.assert_allclose(eff.data, want, rtol=1e-15)


@pytest.mark.parametrize("threaded", [False, True])
def test_publish_sends_what_the_rclpy_path_sends(rig, threaded):
    robot = _robot(6)
    io = rig.make_io(robot, threaded=threaded)
    rng = np.random.default_rng(3)
    sent = []
    for k, producer in enumerate([Producer.PUNCTURE, Producer.NEAREST_CORNER] * 10):
        res = _result(rng, robot.m, robot.n, producer)
        w = rng.normal(size=robot.n)
        active = rng.random(robot.m) > 0.2
        state = (None, None, (17 + k, 999), 0.0, (), 1_700_000_000_123_456_789 + k)
        io.publish(res, w, active, 1.5e-5 * k, state, 1000 + k, 7, producer.name.lower())
        sent.append((res, w, active, k))
    assert rig.spin_until(lambda: len(rig.sp) == 20 and len(rig.eff) == 20)
    for msg, eff, (res, w, active, k) in zip(rig.sp, rig.eff, sent, strict=True):
        np.testing.assert_array_equal(msg.forces, res.forces)
        np.testing.assert_array_equal(eff.data, res.forces)
        assert eff.layout.dim[0].label == "cables" and eff.layout.dim[0].size == robot.m
        assert eff.layout.data_offset == 0 and msg.cycle == 1000 + k  # a plain layout
        assert list(msg.cable_active) == active.tolist()
        np.testing.assert_array_equal(msg.desired_wrench, w)
        np.testing.assert_array_equal(msg.achieved_wrench, w - res.residual)
        assert msg.residual_norm == pytest.approx(np.linalg.norm(res.residual), rel=1e-15)
        assert (msg.method, msg.method_name) == (int(res.producer), res.producer.name.lower())
        assert msg.wrench_met is res.wrench_met
        assert msg.compute_time == 1.5e-5 * k and msg.cycle == 1000 + k
        assert msg.param_generation == 7 and msg.header.frame_id == "base"
        assert (msg.state_stamp.sec, msg.state_stamp.nanosec) == (17 + k, 999)
        assert msg.state_source_time == 1_700_000_000_123_456_789 + k
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert abs(stamp - time.time_ns()) < 5e9


def test_publisher_thread_keeps_order_and_counts_what_it_drops(rig):
    robot = _robot(2)
    io = rig.make_io(robot, threaded=True)
    rng = np.random.default_rng(4)
    res = _result(rng, robot.m, robot.n, Producer.PUNCTURE)
    w = np.zeros(robot.n)
    active = np.ones(robot.m, bool)
    for k in range(400):  # paced like the loop: nothing may be dropped
        io.publish(res, w, active, 0.0, None, k, 0, "puncture")
        time.sleep(5e-4)
    burst = 5000  # far faster than DDS takes them (~2 us each): the ring of 1024 overflows
    for k in range(400, 400 + burst):
        io.publish(res, w, active, 0.0, None, k, 0, "puncture")
    sent = 400 + burst - io.dropped
    assert io.dropped > 0
    assert rig.spin_until(lambda: len(rig.sp) >= sent and io.queued == 0, 10.0), (
        f"received {len(rig.sp)} of {sent} sent ({io.dropped} dropped, {io.queued} queued)"
    )
    cycles = [m.cycle for m in rig.sp]
    assert len(cycles) == sent
    assert cycles[:400] == list(range(400))  # the paced part, complete
    assert all(b > a for a, b in itertools.pairwise(cycles))  # in order


def test_wait_state_wakes_on_an_arrival_and_sleeps_to_the_deadline(rig):
    robot = _robot(2)
    io = rig.make_io(robot)
    io.watch_states()
    t0 = time.monotonic()
    assert io.wait_state(t0 + 0.05) is False
    assert time.monotonic() - t0 >= 0.05
    # woke(): the C return, between the deadline and the caller's clock after the call
    assert t0 + 0.05 <= io.woke() <= time.monotonic()
    deadline = time.monotonic() + 0.02
    assert io.wait_state(deadline, spin=0.01) is False
    assert deadline <= io.woke() <= time.monotonic()
    rig.pub_state.publish(_state(2, robot.m, np.random.default_rng(5)))
    t0 = time.monotonic()
    assert io.wait_state(t0 + 2.0) is True
    assert t0 <= io.woke() <= time.monotonic() < t0 + 1.0
    assert io.take_states() is not None
    # taken: no second wake-up for the same arrival
    assert io.wait_state(time.monotonic() + 0.02) is False


def _take_one(rig, io) -> tuple | None:
    got: list = []
    assert rig.spin_until(lambda: got.append(io.take_states()) or io.state.taken > 0)
    return got[-1]


def test_take_drops_states_of_another_frame_with_the_rclpy_paths_reason(rig):
    """expected_frame_id: a state in another frame is rejected with the reason the rclpy
    path (ForceNode._on_state) logs, rt_io.frame_rejection; "" accepts any frame."""
    robot = _robot(2)
    io = rig.make_io(robot)
    io.expect_frame("base")
    rng = np.random.default_rng(11)
    for frame in ("world", "", "base_link", "Base", "base"):
        msg = _state(2, robot.m, rng)
        msg.header.frame_id = frame
        rig.pub_state.publish(msg)
        state = _take_one(rig, io)
        if frame == "base":
            assert state is not None and io.state.rejected == 0
            continue
        assert state is None and (io.state.rejected, io.state.wrong_frame) == (1, 1)
        assert io.rejection() == rt_io.frame_rejection(frame, "base")
        assert io.rejection() == f"state in frame '{frame}', expected 'base'"
    io.expect_frame("")
    msg = _state(2, robot.m, rng)
    msg.header.frame_id = "world"
    rig.pub_state.publish(msg)
    assert _take_one(rig, io) is not None and io.state.wrong_frame == 0


def test_take_counts_zero_stamps_and_stamps_ahead_of_the_clock(rig):
    """Counted, not dropped (staleness goes by arrival): a stamp of 0, and a stamp more
    than count_ahead seconds after this host's wall clock at the take."""
    robot = _robot(2)
    io = rig.make_io(robot)
    io.count_ahead(1.0)
    rng = np.random.default_rng(12)
    expected = [
        (0, (1, 0)),
        (time.time_ns() + 5 * 10**8, (0, 0)),
        (time.time_ns() + 10**10, (0, 1)),
    ]
    for stamp, (zero, ahead) in expected:  # 0, 0.5 s ahead, 10 s ahead
        rig.pub_state.publish(_stamped(_state(2, robot.m, rng), stamp))
        assert _take_one(rig, io) is not None
        assert (io.state.zero, io.state.ahead) == (zero, ahead), stamp
