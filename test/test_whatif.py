"""whatif: offline re-evaluation of a recorded run reproduces it, and answers what-ifs.

DDS-free part: a bag built with BagWriter from a closed-loop simulation in this process, its
setpoints computed by controller_step exactly as the node's tick does (a cable break, stale
holds, a lost setpoint and a lost state, two parameter changes that take effect a cycle or
two after their event, the warm-started slack QP). Live part (``ros``): sim + force node +
recorder over localhost DDS, parameters changed mid-run through ParamClient and the param tool.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("cdpr_msgs")

import rclpy
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterEvent
from rclpy.serialization import deserialize_message, serialize_message

from cdpr_core.controller import controller_step, safe_hold
from cdpr_core.distribution import ForceDistributor
from cdpr_core.dynamics import break_cable, euler_cromer_step, initial_state
from cdpr_core.errors import ConfigError
from cdpr_core.robot import load_robot, resolve_robot_file
from cdpr_core.transfer import rate_interval
from cdpr_force_node.params import FORCE_PARAMS, ForceParams
from cdpr_msgs.msg import PlatformState, WinchSetpoint
from cdpr_ros_common import topics
from cdpr_sim_node.node import fill_state_msg
from cdpr_tools.bag import BagReader, BagWriter
from cdpr_tools.param_tool import ParamClient, parse_value
from cdpr_tools.procs import ROOT, NodeProcess, reserve_domain, ros_env
from cdpr_tools.whatif import (
    WhatIfError,
    format_summary,
    main,
    parse_overrides,
    run_whatif,
)

PARAMS = ROOT / "config" / "params" / "paper_r2_rescue.yaml"
T0 = 1_790_000_000_000_000_000
CYCLE_NS = 500_000  # the node's 2 kHz
N_CYCLES = 360
NO_STATE = range(0, 5)  # no state yet: held
STALE = range(150, 153)  # stale state: held
BREAK_CYCLE = 20  # cable 1 breaks (state mask)
LOST_SETPOINT, LOST_STATE = 250, 260
# (effective cycle, delay in cycles after the first setpoint stamped after the event, values)
CHANGES = [(40, 2, {"method": "auto_qp"}), (70, 1, {"zeta": 300.0})]


def _r2_values() -> tuple:
    robot = load_robot(resolve_robot_file("paper_r2_frame"))
    values = {s.name: s.default for s in FORCE_PARAMS()}
    values.update(yaml.safe_load(PARAMS.read_text())["cdpr_force_node"]["ros__parameters"])
    return robot, values


def _dist(robot, params: ForceParams, broken: set[int]) -> ForceDistributor:
    d = ForceDistributor(
        robot.n, np.full(robot.m, params.f_min), np.full(robot.m, params.f_max), params.config
    )
    for i in sorted(broken):
        d.remove_cable(i)
    return d


def _pv(value):
    return parse_value(yaml.safe_dump(value).strip().removesuffix("...").strip())


def _stamp(msg, ns: int) -> None:
    msg.sec, msg.nanosec = divmod(ns, 1_000_000_000)


def build_bag(path: Path) -> dict:
    """A recorded run without DDS; returns what the test needs to know about it."""
    robot, values = _r2_values()
    sim = initial_state(robot, [0.35, 0.8])
    params = ForceParams.from_values(values)
    broken: set[int] = set()
    dist = _dist(robot, params, broken)
    effective = {k: v for k, _, v in CHANGES}
    rows, records = [], []
    limited = blended = 0  # cycles the default force-rate limit / WFW blend changed
    last_ns = None  # stamp of the state the last setpoint was computed from
    for k in range(N_CYCLES):
        if k in effective:  # the tick swaps in the distributor post_set built
            values = {**values, **effective[k]}
            params = ForceParams.from_values(values)
            new = _dist(robot, params, broken)
            new.seed_rate_limit(dist.last_forces)  # the node's swap keeps the rate history
            dist = new
        if k == BREAK_CYCLE:
            sim = break_cable(sim, 1)
        state_ns = T0 + k * CYCLE_NS
        st = PlatformState()
        fill_state_msg(st, robot, sim, k, state_ns)
        st.dof = robot.dof
        if k not in NO_STATE and k != LOST_STATE:
            rows.append((state_ns + 50_000, topics.STATE.name, serialize_message(st)))
        for i, ok in enumerate(sim.intact):
            if not ok and i not in broken:
                broken.add(i)
                dist.remove_cable(i)
        if k in NO_STATE or k in STALE:
            w = np.zeros(robot.n)
            res = safe_hold(dist, w, "stale")
        else:  # the node's rate-limit interval: the state stamps' difference
            dist.set_rate_interval(rate_interval(last_ns, state_ns, params.config.period))
            last_ns = state_ns
            res, w = controller_step(robot, dist, sim.x, sim.x_dot, params.goal_pose, params.gains)
        sp = WinchSetpoint()
        _stamp(sp.header.stamp, state_ns + 200_000)
        if k not in NO_STATE:
            _stamp(sp.state_stamp, state_ns)
        sp.forces = res.forces.tolist()
        sp.cable_active = dist.active.tolist()
        sp.method, sp.method_name = int(res.producer), res.producer.name.lower()
        sp.wrench_met = bool(res.wrench_met)
        sp.desired_wrench = w.tolist()
        sp.achieved_wrench = (w - res.residual).tolist()
        sp.residual_norm = float(np.linalg.norm(res.residual))
        sp.cycle = k
        if k != LOST_SETPOINT:
            rows.append((state_ns + 300_000, topics.SETPOINT.name, serialize_message(sp)))
        records.append(res.forces.copy())
        limited += "rate_limited" in res.extra
        blended += "blend" in res.extra
        if k not in NO_STATE:
            sim = euler_cromer_step(robot, sim, res.forces, 0.001)
    for k, delay, vals in CHANGES:  # event stamped before the post-set callback ran
        ev = ParameterEvent(node="/cdpr_force_node")
        ev.changed_parameters = [ParameterMsg(name=n, value=_pv(v)) for n, v in vals.items()]
        ev_ns = T0 + (k - delay - 1) * CYCLE_NS + 250_000
        _stamp(ev.stamp, ev_ns)
        rows.append((ev_ns + 10_000, topics.PARAMETER_EVENTS.name, serialize_message(ev)))
    ev = ParameterEvent(node="/cdpr_sim_node")  # another node's change: ignored
    ev.changed_parameters = [ParameterMsg(name="zeta", value=_pv(1.0))]
    _stamp(ev.stamp, T0 + 100 * CYCLE_NS)
    rows.append((T0 + 100 * CYCLE_NS, topics.PARAMETER_EVENTS.name, serialize_message(ev)))
    rows.sort(key=lambda r: r[0])
    initial = _r2_values()[1]
    with BagWriter(path, overwrite=True) as bag:
        for spec in (topics.STATE, topics.SETPOINT, topics.PARAMETER_EVENTS):
            bag.add_topic(spec.name, spec.type_name, spec.qos)
        for t, name, data in rows:
            bag.write(name, data, t)
        dump = yaml.safe_dump({"/cdpr_force_node": initial}, sort_keys=True)
        bag.add_metadata("cdpr_run", {"parameters": dump, "parameter_nodes_missing": ""})
    return {"robot": robot, "forces": np.array(records), "limited": limited, "blended": blended}


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("whatif") / "synthetic.mcap"
    return path, build_bag(path)


def _recorded(path: Path) -> dict[int, WinchSetpoint]:
    with BagReader(path) as bag:
        return {
            s.cycle: s
            for s in (
                deserialize_message(m.data, WinchSetpoint)
                for m in bag.messages([topics.SETPOINT.name])
            )
        }


# ------------------------------------------------------------------------------ DDS-free
def test_without_overrides_reproduces_recorded_setpoints(synthetic) -> None:
    path, info = synthetic
    summary, rec, faithful, what_if = run_whatif(path, write_outputs=False)
    assert what_if is faithful
    cycles = [c.cycle for c in rec.cycles]
    assert LOST_SETPOINT not in cycles and len(cycles) == N_CYCLES - 1
    # the run has the defaults' force-rate limit acting, so the replay must carry the
    # limiter's history (issue #16)
    assert info["limited"] > 10, info
    ok = [i for i, k in enumerate(faithful.kind) if k != "no_state"]
    expected = info["forces"][[cycles[i] for i in ok]]
    np.testing.assert_allclose(faithful.forces[ok], expected, rtol=0, atol=1e-12)
    assert summary["faithful_ok"], summary["faithful"]
    assert summary["kinds"] == {"computed": N_CYCLES - 1 - 8 - 1, "held": 8, "no_state": 1}
    # each change found at the cycle it took effect, not at its event, and not forced
    assert [rec.cycles[k].cycle for k in faithful.schedule.switch_cycle] == [40, 70]
    assert faithful.schedule.forced == [False, False]
    assert summary["recorded_methods"].get("slack_qp", 0) > 0  # the warm-started QP ran


def test_overrides_equal_a_direct_core_call(synthetic) -> None:
    path, _ = synthetic
    over = {"p": 50.0, "method": "slack_qp"}
    summary, rec, _, what_if = run_whatif(path, over, write_outputs=False)
    robot, values = _r2_values()
    values = {**values, **over}
    params = ForceParams.from_values(values)
    dist, broken = _dist(robot, params, set()), set()
    effective = {k: v for k, _, v in CHANGES}
    last_ns = None
    for i, c in enumerate(rec.cycles):
        if c.cycle in effective:
            values = {**values, **effective[c.cycle], **over}
            params = ForceParams.from_values(values)
            new = _dist(robot, params, broken)
            new.seed_rate_limit(dist.last_forces)  # as the node's swap
            dist = new
        if c.cycle >= BREAK_CYCLE and 1 not in broken:
            broken.add(1)
            dist.remove_cable(1)
        if what_if.kind[i] == "no_state":
            continue
        if c.cycle in NO_STATE or c.cycle in STALE:
            f = safe_hold(dist, np.zeros(robot.n), "stale").forces
        else:
            period = params.config.period
            if c.cycle == LOST_SETPOINT + 1:  # the node computed the lost setpoint's state too
                lost = T0 + LOST_SETPOINT * CYCLE_NS
                x, xd, _ = rec.states[lost]
                dist.set_rate_interval(rate_interval(last_ns, lost, period))
                controller_step(robot, dist, x, xd, params.goal_pose, params.gains)
                last_ns = lost
            dist.set_rate_interval(rate_interval(last_ns, c.state_ns, period))
            last_ns = c.state_ns
            x, xd, _ = rec.states[c.state_ns]
            f = controller_step(robot, dist, x, xd, params.goal_pose, params.gains)[0].forces
        np.testing.assert_allclose(what_if.forces[i], f, rtol=0, atol=1e-12, err_msg=str(c.cycle))
    assert summary["whatif_methods"]["slack_qp"] == summary["kinds"]["computed"]
    assert summary["whatif"]["max_abs_df_N"] > 1.0
    assert summary["faithful_ok"]


def test_change_spike_equals_what_the_new_parameters_imply(synthetic) -> None:
    path, _ = synthetic
    summary, *_ = run_whatif(path, write_outputs=False)
    zeta = summary["spikes"][1]
    assert zeta["cycle"] == 70 and zeta["delay_cycles"] == 1
    assert zeta["extra_spike_N"] == pytest.approx(0.0, abs=1e-9)
    # with the default force-rate limit both results are within one step of the same
    # previous forces, so they differ by at most two steps
    _, values = _r2_values()
    step = values["max_force_rate"] / values["control_rate"]
    assert step > 0.0
    assert 0.0 <= zeta["param_jump_N"] <= 2.0 * step + 1e-9


def test_cli_writes_bag_csv_png_and_prints_summary(synthetic, tmp_path, capsys) -> None:
    path, _ = synthetic
    pf = tmp_path / "over.yaml"
    pf.write_text("cdpr_force_node:\n  ros__parameters:\n    p: 5.0\n    Dp: 90.0\n")
    out = tmp_path / "p50.mcap"
    rc = main([str(path), "--params-file", str(pf), "-p", "p:=50", "-o", str(out), "--check"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "faithful    : YES" in text and "p=50.0, Dp=90.0" in text and "x real time" in text
    for suffix in (".mcap", ".csv", ".png", ".json"):
        assert out.with_suffix(suffix).stat().st_size > 0
    new = _recorded(out)
    _, rec, _, what_if = run_whatif(path, {"p": 50.0, "Dp": 90.0}, write_outputs=False)
    for i, c in enumerate(rec.cycles):
        if what_if.kind[i] != "no_state":
            assert list(new[c.cycle].forces) == what_if.forces[i].tolist()
    with BagReader(out) as bag:
        assert bag.message_counts[topics.STATE.name] == N_CYCLES - len(NO_STATE) - 1
        assert "cdpr_whatif" in bag.metadata


def test_bad_override_is_rejected_with_the_node_reason(synthetic, capsys) -> None:
    path, _ = synthetic
    assert main([str(path), "-p", "f_min:=200.0"]) == 2
    assert "f_min (200.0 N) must be < f_max (150.0 N)" in capsys.readouterr().err
    with pytest.raises(WhatIfError, match="unknown force-node parameter"):
        parse_overrides(["nope:=1"])
    with pytest.raises(WhatIfError, match="read-only"):
        parse_overrides(["loop_mode:=timer"])
    with pytest.raises(ConfigError, match="method"):
        run_whatif(path, {"method": "magic"}, write_outputs=False)


def test_cables_and_extra_break(synthetic) -> None:
    path, _ = synthetic
    _, rec, _, w = run_whatif(path, breaks=[(3, 0.1)], write_outputs=False)
    t = np.array([(c.state_ns - rec.t0_ns) * 1e-9 for c in rec.cycles])
    computed = np.array([k == "computed" for k in w.kind])
    after = computed & (t >= 0.1)
    assert after.any() and np.all(w.forces[after][:, [1, 3]] == 0.0)
    assert np.all(w.forces[computed & (t < 0.1) & (t > 0.03)][:, 3] > 0.0)
    _, _, _, w = run_whatif(path, cables=[0, 2, 3, 4, 1], write_outputs=False)
    assert np.all(w.forces[computed][:, 1] > 0.0)  # cable 1 kept intact for the whole run


def test_bag_without_recorded_parameters_needs_initial_params(tmp_path) -> None:
    path = tmp_path / "bare.mcap"
    with BagWriter(path) as bag:
        bag.add_topic(topics.SETPOINT.name, topics.SETPOINT.type_name, topics.SETPOINT.qos)
        bag.write(topics.SETPOINT.name, serialize_message(WinchSetpoint()), T0)
    with pytest.raises(WhatIfError, match="--initial-params"):
        run_whatif(path, write_outputs=False)


# ------------------------------------------------------------------------------ live DDS
def _domain():
    """A domain of 101..140 held for the module (procs.reserve_domain)."""
    return reserve_domain(range(101, 141), os.getpid())


def _wait_for(pred, timeout: float, what: str, step: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(step)


@pytest.fixture(scope="module")
def live(tmp_path_factory) -> Iterator[dict]:
    """r2 rescue with zeta 400 -> 300 and p 20 -> 50 while moving, and a rejected f_min."""
    out = tmp_path_factory.mktemp("live")
    bag = out / "live.mcap"
    ros_args = ["--ros-args", "--params-file", str(PARAMS)]
    procs: list[NodeProcess] = []
    with _domain() as domain:
        if domain is None:
            pytest.skip("no free ROS domain in 101..140")
        old_env = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE",)}
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=domain)
        node = rclpy.create_node("whatif_test", context=ctx)
        watch = rclpy.create_node("whatif_watch", context=ctx)
        moving: list[int] = []
        watch.create_subscription(
            PlatformState,
            topics.STATE.name,
            lambda m: moving.append(1) if sum(m.applied_forces) > 0 else None,
            topics.STATE.qos,
        )
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(watch)
        try:
            force = NodeProcess("force_node", ros_args, domain, out)
            procs.append(force)
            client = ParamClient(node, "/cdpr_force_node", timeout=1.0)

            def force_up() -> bool:
                try:
                    return client.get(["zeta"])["zeta"] == 400.0
                except TimeoutError:
                    return False

            _wait_for(force_up, 20.0, "the force node")
            procs.append(NodeProcess("recorder", ["-o", str(bag), "--discovery-wait", "0.5",
                                                 "--param-timeout", "3"],
                                     domain, out))  # fmt: skip
            recording = re.compile(r"\]: recording$", re.M)
            _wait_for(lambda: recording.search(procs[-1].log()), 20.0, "the recorder")

            def recorder_hears_parameter_events() -> bool:  # else the change may go unrecorded
                executor.spin_once(timeout_sec=0.02)
                subs = node.get_subscriptions_info_by_topic("/parameter_events")
                return any(s.node_name == "cdpr_recorder" for s in subs)

            _wait_for(recorder_hears_parameter_events, 20.0, "the recorder's /parameter_events")
            sim_args = [*ros_args, "-p", "max_duration:=1.2", "-p", "wait_for_subscribers:=3"]
            sim = NodeProcess("sim_node", sim_args, domain, out)
            procs.append(sim)

            def released() -> bool:
                executor.spin_once(timeout_sec=0.02)
                return bool(moving)

            _wait_for(released, 20.0, "the platform's release", step=0.0)
            executor.remove_node(watch)
            time.sleep(0.08)  # moving fast, near the nearest corner -> puncture switch
            ok_zeta = client.set("zeta", parse_value("300.0"))
            time.sleep(0.15)
            t_bad = time.time_ns()
            bad = client.set("f_min", parse_value("200.0"))
            after_bad = client.get(["f_min", "zeta"])
            time.sleep(0.15)
            ok_p = client.set("p", parse_value("50.0"))
            t_p = time.monotonic()
            assert sim.wait(20.0) is not None, sim.log()
            # Two CI runs had neither change in the bag when the recorder stopped 2 s after
            # them (the test's own reader had both). Our reading: a reliable sample lost on
            # the way to a loaded recorder is re-sent after the writer's next heartbeat, in
            # Fast DDS every 3 s; so the recorder runs on 3.5 s after the last change.
            time.sleep(max(0.3, t_p + 3.5 - time.monotonic()))
            procs[1].stop()
            yield {
                "bag": bag, "domain": domain, "force": force, "ok_zeta": ok_zeta, "bad": bad,
                "after_bad": after_bad, "ok_p": ok_p, "t_bad": t_bad,
            }  # fmt: skip
        finally:
            for p in reversed(procs):
                p.stop()
            watch.destroy_node()
            node.destroy_node()
            ctx.try_shutdown()
            for k, v in old_env.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


def _events(bag: Path) -> list[ParameterEvent]:
    with BagReader(bag) as reader:
        return [
            deserialize_message(m.data, ParameterEvent)
            for m in reader.messages([topics.PARAMETER_EVENTS.name])
        ]


@pytest.mark.ros
def test_live_change_is_recorded_and_reproduced(live, tmp_path) -> None:
    assert live["ok_zeta"] == (True, "") and live["ok_p"] == (True, "")
    changed = [
        (p.name, p.value.double_value)
        for e in _events(live["bag"])
        if e.node == "/cdpr_force_node"
        for p in e.changed_parameters
    ]
    assert ("zeta", 300.0) in changed and ("p", 50.0) in changed
    assert all(name != "f_min" for name, _ in changed)
    summary, rec, faithful, _ = run_whatif(live["bag"], out=tmp_path / "live_whatif.mcap")
    print("\n" + format_summary(summary))
    assert rec.initial_source == "cdpr_run metadata" and rec.initial["zeta"] == 400.0
    assert summary["faithful"]["max_abs_df_N"] <= 1e-9, summary["faithful"]
    assert summary["faithful_ok"], summary["faithful"]
    assert summary["kinds"]["computed"] > 500
    assert all(k is not None for k in faithful.schedule.switch_cycle)
    assert not any(faithful.schedule.forced)
    zeta = next(s for s in summary["spikes"] if "zeta" in s["values"])
    assert "recorded_jump_N" in zeta, zeta
    assert zeta["extra_spike_N"] == pytest.approx(0.0, abs=1e-9)
    assert zeta["param_jump_N"] > 0.01  # the change really moved the forces
    assert zeta["delay_cycles"] <= 20


@pytest.mark.ros
def test_live_bad_parameter_rejected_node_keeps_publishing(live) -> None:
    ok, reason = live["bad"]
    assert not ok and "f_min (200.0 N) must be < f_max (150.0 N)" in reason
    assert live["after_bad"] == {"f_min": 5.0, "zeta": 300.0}
    with BagReader(live["bag"]) as reader:
        stamps = np.array(
            [
                deserialize_message(m.data, WinchSetpoint).header.stamp.sec * 10**9
                + deserialize_message(m.data, WinchSetpoint).header.stamp.nanosec
                for m in reader.messages([topics.SETPOINT.name])
            ]
        )
    t = live["t_bad"]
    before = int(np.sum((stamps >= t - 100_000_000) & (stamps < t)))
    after = int(np.sum((stamps >= t) & (stamps < t + 100_000_000)))
    print(f"\nsetpoints 100 ms before / after the rejected set: {before} / {after}")
    assert before > 20 and after > 20


def _tool(domain: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "cdpr_tools.param_tool", *args],
        env=ros_env(domain),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(p: subprocess.Popen) -> tuple[int, str, str]:
    try:
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    return p.returncode, out, err


@pytest.mark.ros
def test_param_tool_against_the_live_node(live) -> None:
    d, node = live["domain"], "/cdpr_force_node"
    assert live["force"].running()
    reads = {
        "list": _tool(d, "list", node),
        "get": _tool(d, "get", node, "zeta"),
        "describe": _tool(d, "describe", node, "p"),
        "dump": _tool(d, "dump", node),
    }
    res = {k: _finish(p) for k, p in reads.items()}
    assert all(code == 0 for code, _, _ in res.values()), res
    assert {"p", "zeta", "method", "goal_pose"} <= set(res["list"][1].split())
    assert res["get"][1].strip() == "300.0"
    assert "nearest-corner exponent" in res["describe"][1] and "range" in res["describe"][1]
    dumped = yaml.safe_load(res["dump"][1])["cdpr_force_node"]["ros__parameters"]
    assert dumped["p"] == 50.0 and dumped["zeta"] == 300.0
    good, bad = _tool(d, "set", node, "Dp", "100.0"), _tool(d, "set", node, "f_max", "4.0")
    code, out, _ = _finish(good)
    assert code == 0 and "Set parameter successful" in out
    code, out, _ = _finish(bad)
    assert code == 1 and "Setting parameter failed: f_min (5.0 N) must be < f_max (4.0 N)" in out
