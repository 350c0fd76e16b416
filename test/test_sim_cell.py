"""The sim as a ros2_control winch cell (``interface: cell``): /joint_states out, effort
arrays in through the drive model; checked against the PlatformState ground truth of the
same stamps and the analytic lag and runaway."""

from __future__ import annotations

import math
import os
import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("cdpr_msgs")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, UInt16  # noqa: E402
from test_sim_node import _DOMAINS, Probe, Sim, _stamp_ns  # noqa: E402

from cdpr_core.forward_kinematics import cable_lengths  # noqa: E402
from cdpr_core.robot import effort_from_tension, load_robot, resolve_robot_file  # noqa: E402
from cdpr_msgs.msg import PlatformState  # noqa: E402
from cdpr_ros_common import rt_io  # noqa: E402
from cdpr_ros_common.topics import (  # noqa: E402
    DIAGNOSTICS,
    EFFORT_COMMANDS,
    JOINT_STATES,
    REQUEST_BREAK,
)
from cdpr_tools.procs import reserve_domain  # noqa: E402

pytestmark = pytest.mark.ros

ROBOT = load_robot(resolve_robot_file("paper_r2_frame"))
R = np.array([w.length_per_rad for w in ROBOT.winches])  # drums 0.03 m, sign +1
L0 = np.array([w.length_at_zero for w in ROBOT.winches])
MS = 1_000_000


@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """As test_sim_node's: a ROS_DOMAIN_ID in 41..70 reserved with a flock."""
    with reserve_domain(_DOMAINS, os.getpid()) as d:
        if d is None:
            pytest.skip("no free ROS domain in 41..70")
        monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield d


@pytest.fixture
def probe(domain: int) -> Iterator[Probe]:
    p = Probe(domain)
    try:
        yield p
    finally:
        p.close()


@pytest.fixture
def start_sim(domain: int, tmp_path: Path) -> Iterator[Callable[..., Sim]]:
    sims: list[Sim] = []

    def start(**params: Any) -> Sim:
        sims.append(Sim(domain, tmp_path / f"sim{len(sims)}.log", **params))
        return sims[-1]

    try:
        yield start
    finally:
        for sim in sims:
            sim.close()


def _joints(probe: Probe) -> list[JointState]:
    got: list[JointState] = []
    probe.node.create_subscription(JointState, JOINT_STATES.name, got.append, JOINT_STATES.qos)
    return got


def _efforts(tension: float) -> list[float]:
    return [effort_from_tension(w, tension) for w in ROBOT.winches]


_IO = ["rclpy", "compiled"] if rt_io.load()[0] is not None else ["rclpy"]


@pytest.mark.parametrize("io", _IO)
def test_cell_joint_states_follow_the_lengths_and_the_lagged_efforts_then_a_break(
    start_sim, probe, io
) -> None:
    """Effort arrays from a default-QoS publisher (as `ros2 topic pub`): the joint states
    name the winches in cable order, their positions are the cable lengths of the
    PlatformState one step (the sensor delay) earlier, the produced tension follows
    f_c + (f_min - f_c) exp(-t / T), the measured one is it plus the noise. After a break
    that drum reels in at the velocity limit and its tension reads ~0."""
    T, noise, vmax = 0.02, 0.2, 60.0
    res = 2 * math.pi / 2**16
    joints = _joints(probe)
    sim = start_sim(
        interface="cell", max_duration=20.0, drive_time_constant=T, tension_noise=noise,
        drum_velocity_limit=vmax, sensor_delay=0.001, fault_reaction="hold_last",
        max_command_age=5.0, command_timeout=1.0, rt_io=io,
    )  # fmt: skip
    pub = probe.node.create_publisher(Float64MultiArray, EFFORT_COMMANDS.name, 10)
    req = probe.node.create_publisher(UInt16, REQUEST_BREAK.name, 10)
    assert probe.spin_until(lambda: len(joints) > 200 and len(probe.states) > 200, 15.0), (
        sim.output()
    )
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
    # held, before any command: the drives hold f_min (no fake slack cable)
    before = np.array([-np.array(j.effort) / R for j in joints[-100:]])
    assert np.all(abs(before.mean(axis=0) - ROBOT.f_min) < 5 * noise / 10)
    assert all(list(m.applied_forces) == list(ROBOT.f_min) for _, m in probe.states[-100:])
    fc = 20.0
    for _ in range(100):  # 0.5-1 s of commands
        pub.publish(Float64MultiArray(data=_efforts(fc)))
        probe.spin_for(0.005)
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
    assert probe.spin_until(lambda: req.get_subscription_count() > 0, 5.0)
    req.publish(UInt16(data=1))

    def after_break() -> int:  # joint states whose (delayed) truth has the cable broken
        broken = {_stamp_ns(m) for _, m in probe.states if not m.cable_intact[1]}
        return sum(_stamp_ns(j) - MS in broken for j in joints[-400:])

    end = time.monotonic() + 20.0
    while after_break() < 300 and time.monotonic() < end:
        pub.publish(Float64MultiArray(data=_efforts(fc)))
        probe.spin_for(0.005)
    assert sim.proc.poll() is None, sim.output()

    states = {_stamp_ns(m): m for _, m in probe.states}
    js = [j for j in joints if _stamp_ns(j) - MS in states]
    assert len(js) > 500
    assert all(list(j.name) == [w.joint for w in ROBOT.winches] for j in js)
    assert all(j.header.frame_id == "" for j in joints)
    # positions: the lengths of the state one step earlier, quantised to the encoder
    moving = 0
    for j in js:
        truth = cable_lengths(ROBOT, [states[_stamp_ns(j) - MS].pose.position.x,
                                      states[_stamp_ns(j) - MS].pose.position.y])  # fmt: skip
        intact = np.array(states[_stamp_ns(j) - MS].cable_intact)
        measured = L0 + R * np.array(j.position)  # l = l_0 + sign r q, sign +1
        np.testing.assert_allclose(measured[intact], truth[intact], atol=R[0] * res / 2 + 1e-9)
        if _stamp_ns(j) in states:  # the delay: the same stamp's lengths differ while moving
            now = states[_stamp_ns(j)]
            same = cable_lengths(ROBOT, [now.pose.position.x, now.pose.position.y])
            moving += bool(np.max(abs(same - truth)) > R[0] * res)
    assert moving > 100

    # the produced tension after the first applied command: the analytic first-order lag
    seq = sorted(states.values(), key=_stamp_ns)
    first = next(i for i, m in enumerate(seq) if m.drive_state != PlatformState.DRIVE_WAITING)
    for k in range(1, 40):
        m = seq[first + k - 1]
        if not all(m.cable_intact):
            break
        expect = fc + (ROBOT.f_min[0] - fc) * math.exp(-k * 0.001 / T)
        np.testing.assert_allclose(list(m.applied_forces), expect, atol=1e-9)
    # measured tension = the produced tension one step earlier plus N(0, noise)
    err = []
    for j in js:
        s = states[_stamp_ns(j) - MS]
        err.append(-np.array(j.effort) / R - np.array(s.applied_forces))
    err = np.array(err)
    assert abs(err.mean()) < 4 * noise / math.sqrt(err.size)
    assert abs(err.std() - noise) < 0.1 * noise

    # the break: the drum reels in at the velocity limit, its tension reads ~0
    broken = [j for j in js if not states[_stamp_ns(j) - MS].cable_intact[1]]
    assert len(broken) > 100, sim.output()
    later = broken[30:]  # 0.6 N m / 1e-4 kg m^2: v_max in 10 ms
    assert all(j.velocity[1] == pytest.approx(-vmax, abs=5 * 0.01) for j in later)
    assert all(abs(j.effort[1] / R[1]) < 5 * noise for j in later)
    assert np.mean([j.effort[1] for j in later]) == pytest.approx(0.0, abs=5 * noise * R[1] / 10)
    shrink = R[1] * (later[0].position[1] - later[-1].position[1])  # v_max r = 1.8 m/s
    span = (_stamp_ns(later[-1]) - _stamp_ns(later[0])) * 1e-9
    assert shrink == pytest.approx(vmax * R[1] * span, rel=0.02)
    assert all(s.applied_forces[1] == 0.0 for s in seq if not s.cable_intact[1])
    sim.close()
    assert "cable 1 broke (requested)" in sim.output()
    assert "incompatible" not in sim.output().lower()


@pytest.mark.parametrize("io", _IO)
def test_cell_bad_effort_arrays_are_dropped_and_the_watchdog_brakes(start_sim, probe, io) -> None:
    diags: list[DiagnosticArray] = []
    probe.node.create_subscription(DiagnosticArray, DIAGNOSTICS.name, diags.append, DIAGNOSTICS.qos)
    joints = _joints(probe)
    sim = start_sim(
        interface="cell", max_duration=20.0, command_timeout=0.1, tension_noise=0.0, rt_io=io
    )
    pub = probe.node.create_publisher(Float64MultiArray, EFFORT_COMMANDS.name, 10)
    assert probe.spin_until(lambda: len(joints) > 0 and len(probe.states) > 0, 15.0), sim.output()
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
    # Each bad array goes once (the count is checked): give the sim's best-effort reader
    # time to match this writer too (discovery completes on each side on its own).
    probe.spin_for(0.5)
    bad = [
        [-0.3] * 3,  # 3 for 5 cables
        [-0.3, math.nan, -0.3, -0.3, -0.3],
        [-0.3, -0.3, 0.3, -0.3, -0.3],  # +0.3 N m with sign +1: a tension of -10 N
        [-0.3, -0.3, -0.3, -0.3, -9.0],  # 300 N > f_max 150 N
    ]
    for data in bad:
        pub.publish(Float64MultiArray(data=data))
        probe.spin_for(0.1)
    probe.spin_for(1.2)
    _, held = probe.states[-1]
    assert held.drive_state == PlatformState.DRIVE_WAITING  # none applied
    assert (held.pose.position.x, held.pose.position.y) == (0.5, 0.5)
    for _ in range(40):  # valid: 10 N each, then silence
        pub.publish(Float64MultiArray(data=_efforts(10.0)))
        probe.spin_for(0.005)
    assert probe.spin_until(
        lambda: probe.states[-1][1].drive_state == PlatformState.DRIVE_FAULT, 5.0
    )

    def braked() -> dict[int, PlatformState]:
        """The last braked episode (a loaded probe's sends can be > command_timeout apart,
        so the watchdog may brake and release during them too)."""
        fault = PlatformState.DRIVE_FAULT
        states = {_stamp_ns(m): m for _, m in probe.states}
        free = max((t for t, m in states.items() if m.drive_state != fault), default=-1)
        return {t: m for t, m in states.items() if m.drive_state == fault and t > free}

    assert probe.spin_until(lambda: len(braked()) > 100, 20.0), len(braked())
    faults = braked()
    assert all((m.twist.linear.x, m.twist.linear.y) == (0.0, 0.0) for m in faults.values())

    # the drums stand (the platform held by the brake): the delayed joint velocities ~0.
    # Within the braked episode (the silence goes on), from two steps after its first state
    # on (the sensor delay): by stamp range, as the probe may miss some of the 1 kHz states.
    first, last = min(faults), max(faults)

    def locked_joints() -> list[JointState]:
        return [j for j in joints if first + 2 * MS <= _stamp_ns(j) <= last]

    assert probe.spin_until(lambda: len(locked_joints()) > 50, 20.0), len(locked_joints())
    locked = locked_joints()
    assert all(max(abs(v) for v in j.velocity) < 5 * 0.01 for j in locked)
    probe.spin_for(1.2)
    sim.close()
    out = sim.output()
    assert "effort array rejected: 3 efforts for 5 cables" in out
    assert "effort array rejected: NaN/Inf effort" in out
    assert re.search(
        r"effort array rejected: cable 2 \(winch_2\): effort 0.3 is a tension of -10 N", out
    )
    values = [
        {kv.key: kv.value for kv in s.values}
        for a in diags for s in a.status if s.name == "cdpr_sim_node: drives"
    ]  # fmt: skip
    assert values and values[-1]["rejected_commands"] == "4"
    assert values[-1]["interface"] == "cell"
    warned = [s for a in diags for s in a.status if "malformed commands" in s.message]
    assert warned and warned[0].level == DiagnosticStatus.WARN
    # the log is throttled per kind (1 s): the second range error is in the WARN's "last"
    assert any(
        re.search(r"last: cable 4 \(winch_4\): effort -9 is a tension of 300 N", w.message)
        for w in warned
    )
    assert "drive watchdog tripped" in out


@pytest.mark.parametrize("io", _IO)
def test_cell_lockstep_waits_only_for_answers_not_yet_in(start_sim, probe, io) -> None:
    """Answered within its step (10 ms of wall time at realtime_factor 0.1), the lockstep
    in cell mode waits only for answers not yet in (the bug it guards against: a wait and
    a re-anchor on every step). The bound is loose: this probe is Python on a shared CPU."""
    pub = probe.node.create_publisher(Float64MultiArray, EFFORT_COMMANDS.name, 10)

    def answer(msg: JointState) -> None:
        pub.publish(Float64MultiArray(data=_efforts(12.0)))

    probe.node.create_subscription(JointState, JOINT_STATES.name, answer, JOINT_STATES.qos)
    sim = start_sim(
        interface="cell", max_duration=0.5, lockstep_timeout=0.05, realtime_factor=0.1, rt_io=io
    )
    end = time.monotonic() + 40.0
    while sim.proc.poll() is None and time.monotonic() < end:
        probe.spin_for(0.05)
    assert sim.wait(timeout=5.0) == 0, sim.output()
    m = re.search(
        r"stopped after (\d+) steps.* (\d+) lockstep waits, (\d+) lockstep timeouts", sim.output()
    )
    assert m, sim.output()
    steps, waits, timeouts = int(m[1]), int(m[2]), int(m[3])
    assert steps >= 500
    assert waits < 0.5 * steps, f"{waits} lockstep waits in {steps} steps"
    assert timeouts < 0.1 * steps


def test_cell_needs_the_robots_winches(domain: int, tmp_path: Path) -> None:
    text = Path(resolve_robot_file("paper_r2_frame")).read_text()
    robot_file = tmp_path / "no_winches.yaml"
    robot_file.write_text(text.split("\nwinches:")[0] + "\n")
    sim = Sim(domain, tmp_path / "nw.log", interface="cell", robot_file=str(robot_file))
    try:
        assert sim.wait(timeout=20.0) == 2, sim.output()
        lines = [ln for ln in sim.output().splitlines() if "winches" in ln]
        assert len(lines) == 1 and str(robot_file) in lines[0], sim.output()
    finally:
        sim.close()


def test_both_keeps_todays_plant_and_adds_joint_states(start_sim, probe) -> None:
    """interface both: WinchSetpoint forces applied at once (no drive lag), as today; the
    joint states measure that plant (effort = -r f of the applied forces, plus noise)."""
    from cdpr_msgs.msg import WinchSetpoint
    from cdpr_ros_common.topics import SETPOINT

    joints = _joints(probe)
    sim = start_sim(interface="both", max_duration=20.0, fault_reaction="hold_last",
                    max_command_age=5.0, tension_noise=0.0)  # fmt: skip
    pub = probe.node.create_publisher(WinchSetpoint, SETPOINT.name, SETPOINT.qos)
    assert probe.spin_until(lambda: len(joints) > 0 and len(probe.states) > 0, 15.0), sim.output()
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
    forces = [20.0, 30.0, 25.0, 30.0, 20.0]
    for _ in range(50):
        stamp = probe.states[-1][1].header.stamp
        pub.publish(WinchSetpoint(state_stamp=stamp, forces=forces, cable_active=[True] * 5))
        probe.spin_for(0.005)
    probe.spin_for(0.3)
    active = {
        _stamp_ns(m): m for _, m in probe.states if m.drive_state == PlatformState.DRIVE_ACTIVE
    }
    assert active, sim.output()
    assert all(list(m.applied_forces) == forces for m in active.values())  # no lag
    js = [j for j in joints if _stamp_ns(j) - MS in active]
    assert len(js) > 20
    for j in js:
        np.testing.assert_allclose(-np.array(j.effort) / R, forces, atol=1e-9)
        assert list(j.name) == [w.joint for w in ROBOT.winches]
    assert sim.proc.poll() is None, sim.output()


def test_cell_parameters_are_validated_with_reasons(tmp_path: Path) -> None:
    from cdpr_core.robot import load_robot as _load
    from cdpr_sim_node.params import check_params

    assert check_params({"interface": "cell"}, ROBOT) is None
    assert "must be one of" in check_params({"interface": "ros2_control"}, ROBOT)
    assert "drum_inertia must be > 0.0" in check_params({"drum_inertia": 0.0}, ROBOT)
    assert "tension_noise must be >= 0.0" in check_params({"tension_noise": -0.1}, ROBOT)
    assert "finite" in check_params({"sensor_delay": math.nan}, ROBOT)
    assert "noise_seed must be >= -1" in check_params({"noise_seed": -2}, ROBOT)
    text = Path(resolve_robot_file("paper_r2_frame")).read_text()
    bare = tmp_path / "bare.yaml"
    bare.write_text(text.split("\nwinches:")[0] + "\n")
    reason = check_params({"interface": "both", "robot_file": str(bare)}, _load(bare))
    assert reason and str(bare) in reason and "winches" in reason
    assert check_params({"interface": "platform_state"}, _load(bare)) is None
