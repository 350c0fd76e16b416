"""Tests of the cdpr_sim_node ROS node: run ``sim_node`` as a subprocess on its own domain."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("cdpr_msgs")

from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import UInt16  # noqa: E402

from cdpr_msgs.msg import CableBreak, PlatformState, WinchSetpoint  # noqa: E402
from cdpr_ros_common.topics import CABLE_BREAK, REQUEST_BREAK, SETPOINT, STATE  # noqa: E402
from cdpr_sim_node.node import PARAMS, Params, check_params  # noqa: E402
from cdpr_tools.procs import reserve_domain  # noqa: E402

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
SIM_NODE = ROOT / "install" / "cdpr_control" / "lib" / "cdpr_control" / "sim_node"
_DOMAINS = range(41, 71)  # other suites use low numbers


@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS_DOMAIN_ID in 41..70 reserved with a flock; loopback discovery only."""
    with reserve_domain(_DOMAINS, os.getpid()) as d:
        if d is None:
            pytest.skip("no free ROS domain in 41..70")
        monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield d


class Sim:
    """``sim_node`` subprocess; always stopped (SIGINT, then SIGKILL) by :meth:`close`."""

    def __init__(self, domain: int, log: Path, **params: Any) -> None:
        args = []
        for name, value in params.items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            args += ["-p", f"{name}:={text}"]
        cmd = [str(SIM_NODE)] if SIM_NODE.exists() else [sys.executable, "-m", "cdpr_sim_node.node"]
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        env["PYTHONPATH"] = f"{ROOT}:{env.get('PYTHONPATH', '')}"
        self.log = log
        self._out = log.open("wb")
        self.proc = subprocess.Popen(
            [*cmd, "--ros-args", *args], env=env, stdout=self._out, stderr=subprocess.STDOUT
        )

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def output(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return self.log.read_text(errors="replace")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(3.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(3.0)
        self._out.close()


class Probe:
    """A test-side node in its own context on the sim's domain."""

    def __init__(self, domain: int) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("sim_probe", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.states: list[tuple[float, PlatformState]] = []  # (receive time, msg)
        self.breaks: list[CableBreak] = []
        self.node.create_subscription(PlatformState, STATE.name, self._on_state, STATE.qos)

    def _on_state(self, msg: PlatformState) -> None:
        self.states.append((time.monotonic(), msg))

    def subscribe_breaks(self, into: list[CableBreak]) -> None:
        self.node.create_subscription(CableBreak, CABLE_BREAK.name, into.append, CABLE_BREAK.qos)

    def spin_until(self, cond: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return cond()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def call(self, client: Any, request: Any, timeout: float = 5.0) -> Any:
        assert client.wait_for_service(timeout_sec=timeout), "service not available"
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), "service call timed out"
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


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
        sim = Sim(domain, tmp_path / f"sim{len(sims)}.log", **params)
        sims.append(sim)
        return sim

    try:
        yield start
    finally:
        for sim in sims:
            sim.close()


def _stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


# ------------------------------------------------------------------ parameter table (no DDS)


def test_spec_table_covers_params_and_documents_units() -> None:
    names = [s.name for s in PARAMS]
    assert names == list(Params.__dataclass_fields__)
    for spec in PARAMS:
        assert "[" in spec.description, f"{spec.name}: unit missing"
        d = spec.descriptor()
        assert d.read_only == spec.read_only
        if spec.low is not None and spec.high is not None:
            assert d.floating_point_range or d.integer_range
    assert {s.name for s in PARAMS if s.read_only} >= {"robot_file", "step_size", "initial_pose"}


def test_check_params_reasons() -> None:
    from cdpr_sim_node.params import load as _load

    robot = _load("paper_r2_frame")
    assert check_params({"break_cable": 4, "initial_pose": [0.35, 0.8]}, robot) is None
    assert "break_cable" in check_params({"break_cable": 5}, robot)
    assert "entries" in check_params({"initial_pose": [0.1, 0.2, 0.3]}, robot)
    assert "NaN" in check_params({"initial_velocity": [0.0, math.nan]}, robot)
    assert "not a valid pose" in check_params({"initial_pose": [0.0, 0.0]}, robot)
    assert "finite" in check_params({"realtime_factor": math.nan}, None)
    assert "<= 0.01" in check_params({"step_size": 0.5}, None)


# ------------------------------------------------------------------ the running node


def test_publishes_state_at_1khz_and_exits_after_max_duration(start_sim, probe) -> None:
    # 6 s of motion: the probe must discover the sim before it exits (2.5 s lost that race)
    sim = start_sim(max_duration=6.0, hold_until_first_setpoint=False)
    assert probe.spin_until(lambda: len(probe.states) > 0, 10.0), sim.output()
    rates = []
    for _window in range(3):  # up to three 1 s windows: a shared machine may stall one
        probe.states.clear()
        probe.spin_for(1.0)
        states = probe.states
        assert len(states) > 500, f"received only {len(states)} states in 1 s"
        (t0, first), (t1, last) = states[0], states[-1]
        rates.append((last.step - first.step) / (t1 - t0))
        if 850.0 < rates[-1] < 1150.0:
            break
    assert 850.0 < rates[-1] < 1150.0, f"step rates {[round(r) for r in rates]} Hz"
    for _, msg in states:  # stamps: wall clock at start + exactly 1 ms per step
        assert _stamp_ns(msg) - _stamp_ns(first) == (msg.step - first.step) * 1_000_000
    assert abs(_stamp_ns(last) * 1e-9 - time.time()) < 1.0
    assert last.dof == 2 and len(last.cable_intact) == 5 and all(last.cable_intact)
    assert list(last.applied_forces) == [5.0] * 5  # f_min until the first setpoint
    assert last.pose.position.z == 0.0 and last.pose.orientation.w == 1.0
    assert list(last.rpy) == [0.0, 0.0, 0.0]
    assert sim.wait(timeout=10.0) == 0
    out = sim.output()
    assert "stopped after 6000 steps" in out, out


def test_scheduled_break_is_published_once_and_late_joiners_get_it(
    start_sim, probe, domain: int
) -> None:
    early: list[CableBreak] = []
    probe.subscribe_breaks(early)
    sim = start_sim(
        max_duration=8.0, hold_until_first_setpoint=False, break_time=0.3, break_cable=1
    )
    assert probe.spin_until(lambda: len(early) > 0, 10.0), (len(probe.states), sim.output())
    probe.spin_for(0.3)
    late_probe = Probe(domain)  # a new participant joining after the break
    try:
        late: list[CableBreak] = []
        late_probe.subscribe_breaks(late)
        assert late_probe.spin_until(lambda: len(late) > 0, 5.0), sim.output()
        late_probe.spin_for(0.2)
    finally:
        late_probe.close()
    probe.spin_for(0.1)
    for got in (early, late):
        assert len(got) == 1
        assert got[0].cable_index == 1 and got[0].reason == "scheduled"
    _, state = probe.states[-1]
    assert list(state.cable_intact) == [True, False, True, True, True]
    assert state.applied_forces[1] == 0.0
    stamp0 = _stamp_ns(state) - state.step * 1_000_000
    assert _stamp_ns(early[0]) - stamp0 == 300 * 1_000_000  # at motion time 0.3 s
    assert sim.proc.poll() is None, sim.output()
    sim.close()
    assert "cable 1 broke (scheduled)" in sim.output()


def test_lockstep_waits_only_for_answers_not_yet_in(start_sim, probe) -> None:
    """A controller that answers each state well within its step (5 ms of wall time at
    realtime_factor 0.2) never makes the lockstep wait, so the sim never re-anchors and
    keeps its pace. (With the compiled I/O it took the answer only inside the wait: every
    step "waited" and re-anchored, 0.87-0.91x real time at full speed.)"""
    pub = probe.node.create_publisher(WinchSetpoint, SETPOINT.name, SETPOINT.qos)

    def answer(msg: PlatformState) -> None:
        pub.publish(
            WinchSetpoint(
                state_stamp=msg.header.stamp, forces=[10.0] * 5, cable_active=[True] * 5,
                method=WinchSetpoint.METHOD_PUNCTURE,
            )
        )  # fmt: skip

    probe.node.create_subscription(PlatformState, STATE.name, answer, STATE.qos)
    sim = start_sim(max_duration=0.6, lockstep_timeout=0.05, realtime_factor=0.2)
    end = time.monotonic() + 30.0
    while sim.proc.poll() is None and time.monotonic() < end:
        probe.spin_for(0.05)
    assert sim.wait(timeout=5.0) == 0, sim.output()
    m = re.search(r"stopped after (\d+) steps.* (\d+) lockstep waits", sim.output())
    assert m, sim.output()
    steps, waits = int(m[1]), int(m[2])
    assert steps >= 600
    assert waits < 0.2 * steps, f"{waits} lockstep waits in {steps} steps"


def test_bad_setpoints_and_break_requests_do_not_kill_it(start_sim, probe) -> None:
    breaks: list[CableBreak] = []
    probe.subscribe_breaks(breaks)
    # One setpoint, then none: the drive watchdog trips and keeps applying it (hold_last).
    sim = start_sim(max_duration=8.0, initial_pose="[0.35, 0.8]", fault_reaction="hold_last")
    pub = probe.node.create_publisher(WinchSetpoint, SETPOINT.name, SETPOINT.qos)
    req = probe.node.create_publisher(UInt16, REQUEST_BREAK.name, REQUEST_BREAK.qos)
    assert probe.spin_until(lambda: len(probe.states) > 0, 10.0), sim.output()
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)

    def send(forces: list[float]) -> None:
        probe.spin_for(0.01)  # answer a state just published: fresh by content
        stamp = probe.states[-1][1].header.stamp
        pub.publish(WinchSetpoint(state_stamp=stamp, forces=forces, cable_active=[True] * 5))
        probe.spin_for(0.02)

    def send_until(forces: list[float], done: Callable[[], bool], what: str) -> None:
        """The sim reads setpoints best effort: one sample may be lost, so the same setpoint
        is sent again until its effect shows (a log line, the applied forces)."""
        deadline = time.monotonic() + 10.0
        while not done():
            assert time.monotonic() < deadline and sim.proc.poll() is None, (what, sim.output())
            send(forces)

    send_until([10.0, 10.0, 10.0], lambda: "3 forces for 5 cables" in sim.output(), "length")
    send_until([10.0, math.nan, 10.0, 10.0, 10.0], lambda: "NaN/Inf force" in sim.output(), "NaN")
    send([10.0, math.inf, 10.0, 10.0, 10.0])  # Inf (the same log line as NaN: once is enough)
    probe.spin_for(0.15)
    _, held = probe.states[-1]
    assert sim.proc.poll() is None
    assert (held.pose.position.x, held.pose.position.y) == (0.35, 0.8)  # still held
    assert list(held.applied_forces) == [0.0] * 5
    applied = [20.0, 30.0, 0.0, 40.0, 10.0]
    # valid: releases the hold, -5 N applied as 0 N (the state stream's backlog: by content)
    send_until([20.0, 30.0, -5.0, 40.0, 10.0],
               lambda: list(probe.states[-1][1].applied_forces) == applied, "valid")  # fmt: skip
    _, moving = probe.states[-1]
    assert (moving.pose.position.x, moving.pose.position.y) != (0.35, 0.8)
    send([1.0, 2.0])  # bad again: the previous command is kept
    assert list(probe.states[-1][1].applied_forces) == [20.0, 30.0, 0.0, 40.0, 10.0]

    assert probe.spin_until(lambda: req.get_subscription_count() > 0, 5.0)
    req.publish(UInt16(data=99))  # unknown cable: warning, ignored
    probe.spin_for(0.2)
    assert breaks == [] and all(probe.states[-1][1].cable_intact)
    req.publish(UInt16(data=2))
    assert probe.spin_until(lambda: len(breaks) == 1, 3.0)
    probe.spin_for(0.2)
    assert breaks[0].cable_index == 2 and breaks[0].reason == "requested"
    assert list(probe.states[-1][1].cable_intact) == [True, True, False, True, True]
    req.publish(UInt16(data=2))  # already broken: no second event
    probe.spin_for(0.3)
    assert len(breaks) == 1
    assert sim.proc.poll() is None, sim.output()
    sim.close()
    out = sim.output()
    assert "setpoint rejected: 3 forces for 5 cables" in out
    assert "setpoint rejected: NaN/Inf force" in out
    assert "unknown cable 99" in out


def _value(v: Any) -> ParameterValue:
    if isinstance(v, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=v)
    if isinstance(v, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v)
    if isinstance(v, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)
    if isinstance(v, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=v)
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=list(v))


def test_bad_parameter_sets_are_rejected_with_a_reason(start_sim, probe) -> None:
    sim = start_sim(max_duration=8.0, hold_until_first_setpoint=False)
    set_srv = probe.node.create_client(SetParameters, "/cdpr_sim_node/set_parameters")
    get_srv = probe.node.create_client(GetParameters, "/cdpr_sim_node/get_parameters")

    def set_one(name: str, value: Any) -> Any:
        req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=_value(value))])
        return probe.call(set_srv, req).results[0]

    def get(names: list[str]) -> list[Any]:
        return probe.call(get_srv, GetParameters.Request(names=names)).values

    bad = [
        ("break_cable", 7, "break_cable = 7 is unknown"),
        ("realtime_factor", math.nan, "nan"),  # rclpy's range check catches NaN first
        ("realtime_factor", 500.0, "out of range"),
        ("max_duration", -1.0, "out of range"),
        ("publish_every", 0, "out of range"),
        ("break_time", math.inf, "inf"),
        ("break_time", "soon", "type"),
        ("step_size", 0.002, "read-only"),
        ("initial_pose", [0.1, 0.2, 0.3], "read-only"),
    ]
    for name, value, reason in bad:
        result = set_one(name, value)
        assert not result.successful, (name, value)
        assert reason in result.reason, (name, value, result.reason)
    before = get(["break_cable", "realtime_factor", "max_duration", "step_size", "break_time"])
    assert before[0].integer_value == 1
    assert before[1].double_value == 1.0
    assert before[2].double_value == 8.0
    assert before[3].double_value == 0.001
    assert before[4].double_value == -1.0

    assert set_one("publish_every", 4).successful  # a good one is applied
    probe.states.clear()

    def every_fourth() -> bool:  # older states may still be in flight (deep stream history)
        steps = [m.step for _, m in probe.states[-10:]]
        return len(steps) == 10 and all(s % 4 == 0 for s in steps) and steps == sorted(steps)

    assert probe.spin_until(every_fourth, 10.0), [m.step for _, m in probe.states[-10:]]
    assert set_one("break_cable", 4).successful
    assert get(["break_cable"])[0].integer_value == 4
    assert sim.proc.poll() is None, sim.output()


def test_no_controller_within_hold_timeout_exits_with_code_3(domain: int, tmp_path: Path) -> None:
    sim = Sim(domain, tmp_path / "hold.log", hold_timeout=0.3)
    try:
        assert sim.wait(timeout=15.0) == 3, sim.output()
        assert "no controller setpoint after 0.3 s" in sim.output()
    finally:
        sim.close()


def test_bad_startup_override_fails_fast_with_a_message(domain: int, tmp_path: Path) -> None:
    sim = Sim(domain, tmp_path / "bad.log", initial_pose="[0.1, 0.2, 0.3]")
    try:
        assert sim.wait(timeout=15.0) == 2
        assert "initial_pose has 3 entries" in sim.output()
    finally:
        sim.close()


def test_break_request_from_a_default_qos_publisher_published_once(start_sim, probe) -> None:
    """Issue #18: `ros2 topic pub --once /cdpr/request_break std_msgs/msg/UInt16` (rclpy's
    default QoS: reliable, volatile) must reach the sim; a late joiner of /cdpr/cable_break
    still sees the break (transient local)."""
    sim = start_sim(max_duration=20.0, hold_until_first_setpoint=False)
    req = probe.node.create_publisher(UInt16, REQUEST_BREAK.name, 10)  # as `ros2 topic pub`
    assert probe.spin_until(lambda: req.get_subscription_count() > 0, 10.0), sim.output()
    assert probe.spin_until(lambda: len(probe.states) > 0, 10.0), sim.output()
    req.publish(UInt16(data=2))  # exactly once
    assert probe.spin_until(lambda: not probe.states[-1][1].cable_intact[2], 5.0), sim.output()
    late: list[CableBreak] = []
    probe.subscribe_breaks(late)  # joins after the break
    assert probe.spin_until(lambda: len(late) == 1, 5.0), sim.output()
    assert late[0].cable_index == 2 and late[0].reason == "requested"
    assert "incompatible" not in sim.output().lower()


def test_hold_names_the_missing_subscribers_and_exit_names_the_reason(start_sim, probe) -> None:
    """Issue #18: setpoints arrive, but wait_for_subscribers expects more listeners than
    run (the README's commands without the recorder): the hold says so, and so does exit 3."""
    sim = start_sim(wait_for_subscribers=3, hold_timeout=8.0, max_command_age=5.0)
    pub = probe.node.create_publisher(WinchSetpoint, SETPOINT.name, SETPOINT.qos)
    assert probe.spin_until(lambda: len(probe.states) > 0, 10.0), sim.output()
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
    sent = 0
    while sim.proc.poll() is None and sent < 2000:
        probe.spin_for(0.005)
        stamp = probe.states[-1][1].header.stamp
        pub.publish(WinchSetpoint(state_stamp=stamp, forces=[10.0] * 5, cable_active=[True] * 5))
        sent += 1
    assert sim.wait(timeout=15.0) == 3, sim.output()
    out = sim.output()
    waiting = "waiting for 3 subscribers on /cdpr/platform_state (1 matched)"
    assert re.search(rf"INFO.*{re.escape(waiting)}", out), out  # while holding
    assert re.search(
        rf"ERROR.*no controller setpoint applied after 8.0 s.*{re.escape(waiting)}", out
    )
    x0 = probe.states[0][1].pose.position
    assert all(m.pose.position == x0 for _, m in probe.states)  # never released
    assert "outcome: no motion (held, no setpoint applied)" in out


def _diag_values(msgs: list[Any]) -> list[dict[str, str]]:
    return [
        {kv.key: kv.value for kv in s.values}
        for a in msgs
        for s in a.status
        if s.name == "cdpr_sim_node: drives"
    ]


@pytest.mark.parametrize("tolerance, reached", [(5.0, True), (0.001, False)])
def test_outcome_in_the_final_log_line_and_on_diagnostics(
    start_sim, probe, tolerance, reached
) -> None:
    """Released by one setpoint of 5 N per cable (kept: hold_last), the platform moves for
    0.4 s from [0.35, 0.8] m: it stays within 5 m of the goal [0.75, 0.75] m (inside the
    1 m frame), not within 1 mm; the distance of its last state to the goal decides."""
    goal = "[0.75, 0.75]"
    from diagnostic_msgs.msg import DiagnosticArray

    from cdpr_ros_common.topics import DIAGNOSTICS

    diags: list[DiagnosticArray] = []
    probe.node.create_subscription(DiagnosticArray, DIAGNOSTICS.name, diags.append, DIAGNOSTICS.qos)
    sim = start_sim(
        max_duration=0.4, wait_for_subscribers=1, initial_pose="[0.35, 0.8]", goal_pose=goal,
        goal_tolerance=tolerance, fault_reaction="hold_last", max_command_age=5.0,
    )  # fmt: skip
    pub = probe.node.create_publisher(WinchSetpoint, SETPOINT.name, SETPOINT.qos)
    assert probe.spin_until(lambda: len(probe.states) > 0, 10.0), sim.output()
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
    # The sim reads setpoints best effort: one sample can be lost (or sent before its reader
    # matched), so the same setpoint is repeated until a state shows it applied.
    deadline = time.monotonic() + 20.0
    while not any(sum(m.applied_forces) > 0.0 for _, m in probe.states):
        assert sim.proc.poll() is None and time.monotonic() < deadline, sim.output()
        stamp = probe.states[-1][1].header.stamp
        pub.publish(WinchSetpoint(state_stamp=stamp, forces=[5.0] * 5, cable_active=[True] * 5))
        probe.spin_for(0.01)
    while sim.proc.poll() is None:
        assert time.monotonic() < deadline, sim.output()
        probe.spin_for(0.05)
    probe.spin_for(0.5)
    assert sim.wait(timeout=15.0) == 0, sim.output()
    last = probe.states[-1][1]
    g = [float(v) for v in goal.strip("[]").split(",")]
    d = math.hypot(last.pose.position.x - g[0], last.pose.position.y - g[1])
    assert (d <= tolerance) == reached, d
    final = _diag_values(diags)[-1]  # published on exit, after the last step
    assert final["goal_reached"] == str(reached).lower()
    assert float(final["goal_distance_m"]) == pytest.approx(d, abs=1e-4)
    lines = [ln for ln in sim.output().splitlines() if "outcome:" in ln]
    assert len(lines) == 1, sim.output()
    if reached:
        assert float(final["time_to_goal_s"]) == 0.0  # within 5 m from the start
        assert f"final distance {d * 1e3:.2f} mm" in lines[0] and "reached" in lines[0]
    else:
        assert final["time_to_goal_s"] == ""
        assert f"NOT reached: final distance {d:.4f} m" in lines[0]
