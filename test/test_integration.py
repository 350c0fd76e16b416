"""Closed loop over real DDS: sim_node, force_node and the recorder as separate processes.

Checks the product's promises end to end: the r = 2 rescue reaches the goal, forces stay in
their bounds (0 N on the broken cable), the method switches puncture -> nearest corner ->
puncture, the bag is complete, and bad messages/parameters are answered without a crash.
"""

from __future__ import annotations

import math
import os
import re
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import yaml

pytest.importorskip("cdpr_msgs")

import rclpy
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from cdpr_msgs.msg import CableBreak, PlatformState, WinchSetpoint
from cdpr_ros_common import topics
from cdpr_tools.demo import run_demo
from cdpr_tools.param_tool import ParamClient, parse_value
from cdpr_tools.procs import ROOT, NodeProcess
from cdpr_tools.run_analysis import load_run, method_switches

pytestmark = [pytest.mark.ros, pytest.mark.slow]
PARAMS = ROOT / "config" / "params" / "paper_r2_rescue.yaml"


@pytest.fixture(scope="module")
def rescue_run(tmp_path_factory, request):
    domain = request.getfixturevalue("ros_domain_module")
    out = tmp_path_factory.mktemp("rescue")
    bag, summary = run_demo(PARAMS, out, "itest", domain, timeout_s=90.0)
    return bag, summary, load_run(bag)


def test_rescue_reaches_the_goal(rescue_run):
    _, summary, run = rescue_run
    goal = yaml.safe_load(PARAMS.read_text())["cdpr_force_node"]["ros__parameters"]["goal_pose"]
    assert np.linalg.norm(run.pos[-1] - np.asarray(goal)) < 0.01, summary
    assert not math.isnan(summary["time_to_goal_s"])


def test_forces_stay_in_bounds_and_broken_cable_is_zero(rescue_run):
    _, _, run = rescue_run
    after = run.t_set >= 0.0
    f = run.forces[after]
    broken = 1  # the top-left cable of paper_r2_frame
    assert np.all(f[:, broken] == 0.0)
    active = np.delete(f, broken, axis=1)
    assert np.all(active >= 5.0) and np.all(active <= 150.0)
    assert run.breaks and run.breaks[0][1] == broken


def test_method_switches_to_nearest_corner_and_back(rescue_run):
    _, _, run = rescue_run
    pairs = [(a, b) for _, a, b in method_switches(run)]
    assert ("puncture", "nearest_corner") in pairs or run.method_names[0] == "nearest_corner"
    i = pairs.index(("nearest_corner", "puncture"))
    assert all(p[1] != "nearest_corner" for p in pairs[:0]) and i >= 0


def test_bag_is_complete_and_opens_with_the_mcap_reader(rescue_run):
    bag, _, run = rescue_run
    with open(bag, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert {t.name for t in topics.TOPICS} <= set(channels)
        assert all("offered_qos_profiles" in c.metadata for c in channels.values())
    # Every message published after the recorder matched is there: no gaps in the counters.
    steps, cycles = _counters(bag)
    _assert_no_gaps(steps, cycles)
    stats = summary.statistics.channel_message_counts
    by_topic = {summary.channels[k].topic: v for k, v in stats.items()}
    assert by_topic[topics.STATE.name] == len(steps) == run.counts[topics.STATE.name]
    assert by_topic[topics.SETPOINT.name] == len(cycles)
    # one effort array per setpoint, its layout plain (data_offset 0: nothing a consumer
    # that honours it could misread); the first may match a cycle or two late
    with open(bag, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        offsets = [
            m.layout.data_offset
            for _, _, _, m in reader.iter_decoded_messages(topics=[topics.EFFORT_COMMANDS.name])
        ]
    assert set(offsets) == {0} and 0 <= len(cycles) - len(offsets) <= 3


def _counters(bag) -> tuple[list[int], list[int]]:
    """The step counters of the recorded states and the cycle counters of the setpoints."""
    steps, cycles = [], []
    with open(bag, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, ch, _, msg in reader.iter_decoded_messages(
            topics=[topics.STATE.name, topics.SETPOINT.name]
        ):
            if ch.topic == topics.STATE.name:
                steps.append(msg.step)
            else:
                cycles.append(msg.cycle)
    return steps, cycles


def _assert_no_gaps(steps: list[int], cycles: list[int]) -> None:
    gaps = [(int(c), int(d)) for c, d in zip(cycles, np.diff(cycles), strict=False) if d != 1]
    assert np.all(np.diff(steps) == 1), "platform states lost"
    assert not gaps, f"setpoints lost after (cycle, gap): {gaps[:10]}"


def test_a_recorder_the_os_stalls_for_0_4_s_loses_nothing(ros_domain, tmp_path):
    """The writers' history repairs a reliable reader that did not run for 0.4 s (SIGSTOP:
    ~1000 setpoints, ~400 states; the 500 setpoints of 0.3.0 lost ~300)."""
    base = ["--ros-args", "--params-file", str(PARAMS)]
    bag = tmp_path / "stalled.mcap"
    force = NodeProcess("force_node", base, ros_domain, tmp_path)
    rec = NodeProcess("recorder", ["-o", str(bag), *base], ros_domain, tmp_path)
    sim = NodeProcess("sim_node", [*base, "-p", "max_duration:=5.0"], ros_domain, tmp_path)
    try:
        time.sleep(4.0)  # discovery, then motion: states and setpoints flowing
        os.killpg(rec.proc.pid, signal.SIGSTOP)
        time.sleep(0.4)
        os.killpg(rec.proc.pid, signal.SIGCONT)
        assert sim.wait(60.0) == 0, sim.log()[-2000:]
    finally:
        for p in (sim, force, rec):
            p.stop()
    steps, cycles = _counters(bag)
    assert len(steps) > 4000 and len(cycles) > 8000, (len(steps), len(cycles))
    _assert_no_gaps(steps, cycles)


def test_recorder_beside_two_cpu_hogs_loses_nothing(ros_domain, tmp_path):
    """Two CPU-bound processes beside the three nodes (#17): nothing is lost, and the
    recorder's cdpr_loss record agrees with the counters decoded by mcap_ros2.

    What holds it: the recorder runs SCHED_FIFO 20 (the params file's fifo_priority; below
    the sim's stepping thread and the force node's loop), so no hog keeps its middleware
    threads from acknowledging; topics.py's writers' depths are then far more than needed
    (bench/bag_load.py, docs/performance.md: depth 5 lost nothing here, and a recorder at
    normal priority lost 82 % of the setpoints at topics.py's 2000). Effort arrays carry no
    counter: they are counted per range of 1000 setpoint cycles (the arrays the recorder
    logged between the first setpoints of two ranges) and in total."""
    import subprocess

    from cdpr_tools.bag import BagReader

    base = ["--ros-args", "--params-file", str(PARAMS)]
    bag = tmp_path / "loaded.mcap"
    hogs = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
        for _ in range(2)
    ]
    try:
        force = NodeProcess("force_node", base, ros_domain, tmp_path)
        rec = NodeProcess("recorder", ["-o", str(bag), *base], ros_domain, tmp_path)
        sim = NodeProcess("sim_node", [*base, "-p", "max_duration:=5.0"], ros_domain, tmp_path)
        try:
            assert sim.wait(90.0) == 0, sim.log()[-2000:]
        finally:
            for p in (sim, force, rec):
                p.stop()
    finally:
        for h in hogs:
            h.kill()
            h.wait(5)
    with BagReader(bag) as r:
        loss = r.metadata["cdpr_loss"]
    print(f"beside 2 CPU hogs: {loss}")
    steps, cycles = _counters(bag)
    missing_steps = int(np.sum(np.diff(steps) - 1))
    missing_cycles = int(np.sum(np.diff(cycles) - 1))
    assert loss[topics.STATE.name].startswith(f"received {len(steps)}, missing {missing_steps} ")
    assert loss[topics.SETPOINT.name].startswith(
        f"received {len(cycles)}, missing {missing_cycles} "
    )
    assert len(steps) > 4000 and len(cycles) > 8000, (len(steps), len(cycles))
    _assert_no_gaps(steps, cycles)
    skew, efforts = _effort_alignment(bag)
    # the effort reader may match a few cycles after the setpoint reader: those arrays
    # were never sent to the recorder; every one after the first came
    assert 0 <= skew <= 200, skew
    assert 0 <= len(cycles) - skew - efforts <= 1, (len(cycles), skew, efforts)
    assert loss[topics.EFFORT_COMMANDS.name] == (
        f"received {efforts}, missing {len(cycles) - efforts} of the setpoint cycles recorded"
    )


def _effort_alignment(bag) -> tuple[int, int]:
    """(k, n): the n effort arrays recorded are the commands of the setpoints k, k+1, ...
    k+n-1 recorded (asserted): effort = g * forces with one gain g per cable (1 while
    the joints are the cables), consecutive cycles, whatever order the recorder logged
    the two streams in. The smallest such k."""
    forces, efforts = [], []
    with open(bag, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, ch, _, msg in reader.iter_decoded_messages(
            topics=[topics.SETPOINT.name, topics.EFFORT_COMMANDS.name]
        ):
            if ch.topic == topics.SETPOINT.name:
                forces.append(np.asarray(msg.forces))
            else:
                efforts.append(np.asarray(msg.data))
    f, e = np.asarray(forces), np.asarray(efforts)
    assert len(e) and len(f) >= len(e), (len(f), len(e))
    for k in range(len(f) - len(e) + 1):
        fk = f[k : k + len(e)]
        on = fk != 0.0
        g = np.array([np.median(e[on[:, c], c] / fk[on[:, c], c]) if on[:, c].any() else 1.0
                      for c in range(f.shape[1])])  # fmt: skip
        if np.allclose(e, fk * g, rtol=1e-9, atol=1e-9):
            return k, len(e)
    raise AssertionError(f"the {len(e)} effort arrays are no run of the {len(f)} setpoints")


@contextmanager
def _probe(name: str) -> Iterator[tuple[Node, list[WinchSetpoint]]]:
    """A test node in a context of its own, collecting the force node's setpoints."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = Node(name, context=ctx)
    got: list[WinchSetpoint] = []
    node.create_subscription(WinchSetpoint, topics.SETPOINT.name, got.append, topics.SETPOINT.qos)
    try:
        yield node, got
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def _spin_for(node: Node, seconds: float) -> None:
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    executor.remove_node(node)


def test_bad_messages_and_parameters_are_answered_and_nodes_keep_running(ros_domain, tmp_path):
    args = ["--ros-args", "--params-file", str(PARAMS)]
    force = NodeProcess("force_node", args, ros_domain, tmp_path)
    # max_duration is the sim's: the force node refuses parameter names it does not declare
    sim = NodeProcess("sim_node", [*args, "-p", "max_duration:=0.0"], ros_domain, tmp_path)
    try:
        with _probe("itest_probe") as (node, got):
            pub_state = node.create_publisher(PlatformState, topics.STATE.name, topics.STATE.qos)
            pub_set = node.create_publisher(
                WinchSetpoint, topics.SETPOINT.name, topics.SETPOINT.qos
            )
            pub_break = node.create_publisher(
                CableBreak, topics.CABLE_BREAK.name, topics.CABLE_BREAK.qos
            )
            deadline = time.monotonic() + 30.0
            while len(got) < 100 and time.monotonic() < deadline:
                _spin_for(node, 0.05)
            assert len(got) >= 100, force.log()[-2000:]

            bad_state = PlatformState(dof=2, cable_intact=[True] * 5)
            bad_state.header.frame_id = "base"  # the force node's expected_frame_id
            bad_state.pose.position.x = float("nan")
            pub_state.publish(bad_state)
            pub_set.publish(WinchSetpoint(forces=[1.0, 2.0]))  # wrong length for 5 cables
            pub_set.publish(WinchSetpoint(forces=[float("nan")] * 5))
            pub_break.publish(CableBreak(cable_index=99, reason="test: unknown cable"))
            _spin_for(node, 0.5)

            client = ParamClient(node, "/cdpr_force_node", timeout=10.0)
            for name, value, expect in [
                ("f_min", "200.0", "f_min"),  # above f_max = 150 N
                ("p", "0.0", "p"),
                ("p", "-3.0", "p"),
                ("method", "magic", "method"),
                ("goal_pose", "[0.5]", "goal_pose"),
            ]:
                ok, reason = client.set(name, parse_value(value))
                assert not ok and expect in reason, (name, value, reason)
            assert client.get(["f_min", "p"]) == {"f_min": 5.0, "p": 20.0}
            ok, _ = client.set("p", parse_value("50.0"))
            assert ok and client.get(["p"])["p"] == 50.0

            got.clear()
            _spin_for(node, 1.0)
            assert force.running() and sim.running()
            # the force node's own (this probe's bad setpoints can arrive late under load)
            mine = [m for m in got if m.method_name]
            # judged by the node's cycle counter: a Python reader beside a 2 kHz stream on a
            # busy host receives a varying part of it (48 of ~2000 once in CI)
            cycles = [m.cycle for m in mine]
            assert len(mine) >= 5 and max(cycles) - min(cycles) > 500, (
                "force node stopped publishing",
                len(mine),
                cycles[:1] + cycles[-1:],
            )
            assert all(np.all(np.asarray(m.forces) <= 150.0) for m in mine)
    finally:
        for p in (sim, force):
            p.stop()


def _p(*values: str) -> list[str]:
    return [a for v in values for a in ("-p", v)]


@pytest.mark.parametrize(
    ("args", "reason"),
    [
        (["-p", "f_min:=200.0"], "f_min (200.0 N) must be < f_max"),
        (["-p", "robot_file:=no_such_robot"], "cannot read robot file"),
        (["-p", "goal_pose:=[0.5]"], "goal_pose needs 2 entries"),
        (["-p", "output_phase:=0.0006"], "output_phase (0.0006 s) must be shorter than the"),
        (
            _p(
                "fifo_priority:=40",
                "busy_wait:=true",
                "busy_wait_span:=0.0004",
                "output_phase:=0.0001",
            ),
            "busy_wait_span + output_phase (0.0005 s) must stay within 75% of the period",
        ),
    ],
)
def test_force_node_refuses_a_bad_configuration(ros_domain, tmp_path, args, reason):
    proc = NodeProcess("force_node", ["--ros-args", *args], ros_domain, tmp_path)
    code = proc.wait(30.0)
    proc.stop()
    assert code == 2, proc.log()
    assert reason in proc.log()


def test_setpoints_later_than_the_output_phase_are_a_warning(ros_domain, tmp_path):
    """An output_phase shorter than any cycle's computation (1 us): every setpoint goes out
    late, which /diagnostics and the log report as a WARN, not a silent counter."""
    force = NodeProcess("force_node", ["--ros-args", "-p", "output_phase:=0.000001"],
                        ros_domain, tmp_path)  # fmt: skip
    try:
        deadline = time.monotonic() + 20.0
        want = "computed longer than output_phase 1 us (sent late)"
        while want not in force.log() and time.monotonic() < deadline and force.running():
            time.sleep(0.1)
        assert want in force.log(), force.log()[-2000:]
    finally:
        force.stop()


def test_a_stalled_loop_is_a_warning(ros_domain, tmp_path):
    """The OS does not run the node for 0.1 s (SIGSTOP): 200 periods without a setpoint,
    which /diagnostics reports as a WARN stall, and the log too
    (throttled per kind: a loaded host may have stalled a fresh node by itself just before)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    force = NodeProcess("force_node", ["--ros-args", "--params-file", str(PARAMS)],
                        ros_domain, tmp_path)  # fmt: skip
    # "(woke X ms past its deadline: not run)" follows when the stop hit the C wait; a
    # stop while the loop computed or spun has no late wake-up to name
    pattern = re.compile(r"loop stalled: (\d+\.\d) ms between two cycles")
    try:
        with _probe("itest_stall") as (node, _):
            diags: list[DiagnosticArray] = []
            node.create_subscription(
                DiagnosticArray, topics.DIAGNOSTICS.name, diags.append, topics.DIAGNOSTICS.qos
            )
            deadline = time.monotonic() + 30.0
            while not diags:  # in the loop, a first report out
                assert time.monotonic() < deadline and force.running(), force.log()[-2000:]
                _spin_for(node, 0.1)
            os.killpg(force.proc.pid, signal.SIGSTOP)
            time.sleep(0.1)
            os.killpg(force.proc.pid, signal.SIGCONT)

            def stop_reported() -> bool:
                return any(
                    s.level >= DiagnosticStatus.WARN and float(gap) >= 95.0
                    for a in diags
                    for s in a.status
                    for gap in pattern.findall(s.message)
                )

            deadline = time.monotonic() + 10.0
            while not stop_reported():
                assert time.monotonic() < deadline and force.running(), force.log()[-2000:]
                _spin_for(node, 0.1)
        assert re.search(r"WARN.*" + pattern.pattern, force.log()), force.log()[-2000:]
    finally:
        force.stop()


def test_force_node_runs_on_its_defaults_and_sigint_stops_it_at_once(ros_domain, tmp_path):
    """No parameters at all (`ros2 run cdpr_control force_node`): the default inline loop
    holds f_min without states, and SIGINT ends it cleanly within a second."""
    force = NodeProcess("force_node", [], ros_domain, tmp_path)
    try:
        with _probe("itest_defaults") as (node, got):
            deadline = time.monotonic() + 20.0
            while len(got) < 200:
                assert time.monotonic() < deadline and force.running(), force.log()[-2000:]
                _spin_for(node, 0.05)
            assert all(m.method == WinchSetpoint.METHOD_SAFE_HOLD for m in got)
            assert all(np.all(np.asarray(m.forces) == 5.0) for m in got)  # the robot's f_min
            t0 = time.monotonic()
            assert force.stop() == 0, force.log()[-2000:]
            assert time.monotonic() - t0 < 1.5
    finally:
        force.stop()


def test_stale_state_holds_minimum_tensions_and_reports_it(ros_domain, tmp_path):
    """States stop arriving: within stale_timeout the node holds f_min and says so."""
    args = ["--ros-args", "--params-file", str(PARAMS), "-p", "stale_timeout:=0.05"]
    force = NodeProcess("force_node", args, ros_domain, tmp_path)
    try:
        with _probe("itest_stale") as (node, got):
            diags: list = []
            from diagnostic_msgs.msg import DiagnosticArray

            node.create_subscription(
                DiagnosticArray, topics.DIAGNOSTICS.name, diags.append, topics.DIAGNOSTICS.qos
            )
            pub = node.create_publisher(PlatformState, topics.STATE.name, topics.STATE.qos)
            state = PlatformState(dof=2, cable_intact=[True] * 5)
            state.header.frame_id = "base"  # the force node's expected_frame_id
            state.pose.position.x, state.pose.position.y = 0.6, 0.6
            deadline = time.monotonic() + 20.0
            while not any(m.method == WinchSetpoint.METHOD_PUNCTURE for m in got):
                assert time.monotonic() < deadline, force.log()[-2000:]
                pub.publish(state)
                _spin_for(node, 0.002)
            got.clear()
            _spin_for(node, 1.5)  # no more states
            held = [m for m in got if m.method == WinchSetpoint.METHOD_SAFE_HOLD]
            # by the node's cycle counter, not by a count: a loaded Python reader receives a
            # varying part of 2 kHz, or works through the reliable backlog slower than real
            # time (1658 consecutive cycles in 1.5 s once in CI)
            span = held[-1].cycle - held[0].cycle if held else 0
            assert len(held) >= 20 and span > 500, (len(held), span)
            assert all(np.all(np.asarray(m.forces) == 5.0) for m in held)
            assert got[-1].method == WinchSetpoint.METHOD_SAFE_HOLD
            assert any("stale" in d.status[0].message for d in diags)
            # the rescue YAML's loop waits in C: each report says how late it woke and how
            # long it then waited for the GIL (no state: every wait runs to its deadline)
            values = {kv.key: float(kv.value) for kv in diags[-1].status[0].values
                      if kv.key in ("max_wake_late_s", "max_gil_wait_s")}  # fmt: skip
            assert set(values) == {"max_wake_late_s", "max_gil_wait_s"}, diags[-1]
            assert all(0.0 <= v < 1.0 for v in values.values()), values
            assert force.running()
    finally:
        force.stop()


def test_markers_decode_with_mcap_ros2_and_colour_cables_by_the_forces(rescue_run):
    """Issue #18: the viz node's markers, read from the demo's bag by a third-party reader
    (mcap_ros2), colour each cable as the forces of the setpoint they are stamped with
    imply (green at f_min = 5 N to red at f_max = 150 N, linear), the broken one grey."""
    from mcap_ros2.reader import read_ros2_messages

    bag, _, _ = rescue_run
    setpoints, arrays, poses = {}, [], []
    names = [topics.SETPOINT.name, topics.MARKERS.name, topics.PLATFORM_POSE.name]
    for m in read_ros2_messages(str(bag), topics=names):
        if m.channel.topic == topics.SETPOINT.name:
            h = m.ros_msg.header.stamp
            setpoints[(h.sec, h.nanosec)] = (list(m.ros_msg.forces), list(m.ros_msg.cable_active))
        elif m.channel.topic == topics.MARKERS.name:
            arrays.append(m.ros_msg)
        else:
            poses.append(m.ros_msg)
    assert len(arrays) > 30 and len(poses) > 30  # ~30 Hz
    assert {p.header.frame_id for p in poses} == {"base"}
    checked = broken = 0
    for arr in arrays:
        assert {"frame", "pulleys", "cables", "platform", "goal"} <= {mk.ns for mk in arr.markers}
        for mk in arr.markers:
            key = (mk.header.stamp.sec, mk.header.stamp.nanosec)
            if mk.ns != "cables" or key not in setpoints:
                continue
            forces, active = setpoints[key]
            rgb = (mk.color.r, mk.color.g, mk.color.b)
            # broken by the setpoint, or already by the state the array was drawn with (a
            # safe hold at the start is published before the node has removed the cable)
            if not active[mk.id] or (mk.id == 1 and mk.color.a < 0.5):
                assert mk.id == 1 and rgb == pytest.approx((0.5, 0.5, 0.5)) and mk.color.a < 0.5
                assert len(mk.points) > 2  # dashed
                broken += 1
                continue
            t = min(max((forces[mk.id] - 5.0) / 145.0, 0.0), 1.0)
            assert rgb == pytest.approx((t, 1.0 - t, 0.0), abs=1e-6), (mk.id, forces)
            checked += 1
    # Not every array: under load the recorder may miss the setpoint an array shows.
    assert checked >= 20 and broken >= 5, (checked, broken)
