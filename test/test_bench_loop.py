"""bench/loop.py's bag analysis against a synthetic run whose figures are known by design.

The case that once made the latency p99 bimodal: the recorder receives some setpoints
before the states they answer, and the analysis then paired those states with their
second setpoint (half a state period later)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
from rclpy.serialization import serialize_message

from cdpr_msgs.msg import PlatformState, WinchSetpoint
from cdpr_ros_common import topics
from cdpr_tools.bag import BagWriter
from cdpr_tools.procs import ROOT

T0 = 1_700_000_000_000_000_000  # ns since epoch
STATES = 2000  # 2 s at 1 kHz, each state used by two 2 kHz cycles
FIRST_US, SECOND_US = 100, 600  # setpoint stamps after the state's source time
REVERSED_EVERY = 20  # every 20th state reaches the recorder after its first setpoint
DROPPED_CYCLE = 1001  # one second use lost on the way (a gap in the cycle counter)


def _loop_module():
    spec = importlib.util.spec_from_file_location("bench_loop", ROOT / "bench" / "loop.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _stamp(msg_stamp, ns: int) -> None:
    msg_stamp.sec, msg_stamp.nanosec = divmod(ns, 1_000_000_000)


def _synthetic_bag(path: Path, stale: range = range(0)) -> Path:
    """``stale``: states that never come; the node holds f_min meanwhile (setpoints of
    state stamp 0 on the same grid), as it does before the first state."""
    msgs = []  # (recorder receive time, topic, cdr)
    for k in range(-20 if stale else 0, 0):  # holds before the first state: not counted
        sp = WinchSetpoint(cycle=0)
        _stamp(sp.header.stamp, T0 + k * 500_000)
        msgs.append((T0 + k * 500_000 + 30_000, topics.SETPOINT.name, sp))
    for k in range(STATES):
        t = T0 + k * 1_000_000
        if k in stale:
            for after_us in (FIRST_US, SECOND_US):
                sp = WinchSetpoint(cycle=2 * k + (after_us == SECOND_US))
                _stamp(sp.header.stamp, t + after_us * 1000)
                msgs.append((t + after_us * 1000 + 30_000, topics.SETPOINT.name, sp))
            continue
        st = PlatformState(step=k)
        _stamp(st.header.stamp, t)
        late = k % REVERSED_EVERY == 0
        msgs.append((t + (200_000 if late else 50_000), topics.STATE.name, st))
        for use, after_us in enumerate((FIRST_US, SECOND_US)):
            cycle = 2 * k + use
            if cycle == DROPPED_CYCLE:
                continue
            sp = WinchSetpoint(cycle=cycle, compute_time=20e-6, state_source_time=t)
            _stamp(sp.header.stamp, t + after_us * 1000)
            _stamp(sp.state_stamp, t)
            msgs.append((t + after_us * 1000 + 30_000, topics.SETPOINT.name, sp))
    msgs.sort(key=lambda m: m[0])
    with BagWriter(path) as w:
        for spec in (topics.STATE, topics.SETPOINT):
            w.add_topic(spec.name, spec.type_name, spec.qos)
        for t, name, msg in msgs:
            w.write(name, serialize_message(msg), t, t)
    return path


def test_latency_pairs_each_state_with_its_first_setpoint_in_any_recording_order(
    tmp_path: Path,
) -> None:
    r = _loop_module().analyse(_synthetic_bag(tmp_path / "run.mcap"))
    assert r["e2e_p50_us"] == pytest.approx(FIRST_US)
    assert r["e2e_p99_us"] == pytest.approx(FIRST_US)  # the old pairing gave SECOND_US
    assert r["rec_reversed_pct"] == pytest.approx(100.0 / REVERSED_EVERY)
    # at the recorder: 130 - 50 us normally, 130 - 200 us for the reversed states
    assert r["lat_p50_us"] == pytest.approx(80.0)
    assert np.isclose(r["compute_us"], 20.0)


def test_periods_count_every_setpoint_and_the_gaps(tmp_path: Path) -> None:
    r = _loop_module().analyse(_synthetic_bag(tmp_path / "run.mcap"))
    assert r["setpoints"] == 2 * STATES - 1
    assert r["lost_setpoints"] == 1 and r["lost_states"] == 0
    assert r["p50_us"] == pytest.approx(500.0)
    assert r["max_us"] == pytest.approx(1000.0)  # the dropped cycle's hole
    # 1999 ms simulated; received from 200 us after the first state to 50 us after the last
    assert r["sim_rtf"] == pytest.approx(1999.0 / (1999.0 - 0.15))
    assert r["late_pct"] == pytest.approx(100.0 / (2 * STATES - 2))
    span_s = ((STATES - 1) * 1000 + SECOND_US - FIRST_US) * 1e-6
    assert r["rate_hz"] == pytest.approx((2 * STATES - 2) / span_s)


def test_a_stale_episode_s_holds_are_setpoints_not_a_gap(tmp_path: Path) -> None:
    """100 ms without states (the sim's end, a stall): the node held f_min on the grid, so
    the drives' stream has no gap; holds before the first state are not counted."""
    r = _loop_module().analyse(_synthetic_bag(tmp_path / "run.mcap", stale=range(1500, 1600)))
    assert r["p50_us"] == pytest.approx(500.0)
    assert r["max_us"] == pytest.approx(1000.0)  # still only the dropped cycle's hole
    span_s = ((STATES - 1) * 1000 + SECOND_US - FIRST_US) * 1e-6
    assert r["rate_hz"] == pytest.approx((2 * STATES - 2) / span_s)
