"""cdpr_replay: bag -> graph -> fresh recorder gives the same bytes, counts and timing."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import ParameterEvent  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Bool, UInt16  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402
from test_recorder import (  # noqa: E402
    as_on_wire,
    ros_context,
    start_recorder,
    stream_payloads,
    tool,
)

from cdpr_msgs.msg import CableBreak, PlatformState  # noqa: E402
from cdpr_ros_common import topics  # noqa: E402
from cdpr_tools.bag import BagReader, BagWriter  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

STREAM_NAMES = [topics.STATE.name, topics.SETPOINT.name, topics.EFFORT_COMMANDS.name]
RATE_HZ = 2000
SECONDS = 2.0
T0 = 1_750_000_000_000_000_000


@pytest.fixture(scope="module")
def original(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2 s bag as the stack would record it: 3 streams at 2 kHz with jitter, plus events."""
    path = tmp_path_factory.mktemp("orig") / "orig.mcap"
    rng = np.random.default_rng(7)
    msgs: list[tuple[int, str, bytes]] = []
    n = int(RATE_HZ * SECONDS)
    for i in range(n):
        t = T0 + i * 500_000 + int(rng.integers(0, 60_000))  # receive jitter
        if i in (1000, 2500):
            t += 3_000_000  # a 3 ms hiccup of the recording
        for k, data in enumerate(stream_payloads(i)):
            msgs.append((t + k * 20_000, STREAM_NAMES[k], as_on_wire(data)))
    for k in range(3):
        cb = serialize_message(CableBreak(cable_index=k, reason="scheduled"))
        msgs.append((T0 + (300 + 500 * k) * 1_000_000, topics.CABLE_BREAK.name, as_on_wire(cb)))
    for k in range(8):
        d = serialize_message(DiagnosticArray(status=[DiagnosticStatus(name=f"d{k}")]))
        msgs.append((T0 + 250_000_000 * k + 1, topics.DIAGNOSTICS.name, as_on_wire(d)))
    for k in range(4):
        r = serialize_message(UInt16(data=k))
        msgs.append((T0 + 400_000_000 * k + 2, topics.REQUEST_BREAK.name, as_on_wire(r)))
    ev = as_on_wire(serialize_message(ParameterEvent(node="/cdpr_force_node")))
    msgs.append((T0 + 700_000_000, topics.PARAMETER_EVENTS.name, ev))
    msgs.sort()
    with BagWriter(path) as w:
        for spec in topics.TOPICS:
            w.add_topic(spec.name, spec.type_name, spec.qos)
        for t, name, data in msgs:
            w.write(name, data, t, t)
    return path


def _replay_into_recorder(
    bag: Path, tmp_path: Path, replay_args: list[str], rec_args: list[str] = (), tag: str = ""
) -> tuple[Path, str]:
    """Replay ``bag`` while a fresh recorder records; returns the new bag and replay output."""
    out = tmp_path / f"replayed{tag}.mcap"
    # the recorder is the measuring instrument here: real-time priority, so that other load on
    # the machine does not show up as replay timing error
    rec = start_recorder(
        out, tmp_path, "--param-nodes", "--fifo-priority", "5", *rec_args, name=f"rec{tag}"
    )
    try:
        rec.wait_for_output("recording\n", timeout=20)
        with tool(
            ["-m", "cdpr_tools.replay", str(bag), "--wait-subscribers", "5", *replay_args],
            tmp_path,
            f"replay{tag}",
        ) as rp:
            assert rp.popen.wait(timeout=30) == 0, rp.output()
            replay_out = rp.output()
        time.sleep(0.3)
        assert rec.interrupt(signal.SIGINT) == 0, rec.output()
    finally:
        rec.stop()
    return out, replay_out


def _intervals(bag: BagReader, topic: str) -> np.ndarray:
    return np.diff([m.log_time_ns for m in bag.messages([topic])]).astype(np.float64)


def test_replay_is_byte_identical_with_original_timing(
    original: Path, ros_domain: int, tmp_path: Path
) -> None:
    out, log = _replay_into_recorder(original, tmp_path, [])
    with BagReader(original) as a, BagReader(out) as b:
        for name in a.topics:
            if name == topics.PARAMETER_EVENTS.name:
                continue
            assert [m.data for m in b.messages([name])] == [m.data for m in a.messages([name])], (
                name
            )
        # /parameter_events is not replayed by default (only the replay node's own events)
        nodes = [
            deserialize_message(m.data, ParameterEvent).node
            for m in b.messages([topics.PARAMETER_EVENTS.name])
        ]
        assert "/cdpr_force_node" not in nodes
        errors_us = np.concatenate(
            [np.abs(_intervals(b, t) - _intervals(a, t)) / 1e3 for t in STREAM_NAMES]
        )
        # The timing is replayed, not dropped: the replayed span of each stream is the
        # original's (a replay as fast as possible would take a fraction of it). How
        # closely each interval follows is a figure, not a pass mark: it is the machine's
        # scheduling (p99 0.3-3.8 ms on this shared 2-core VM), printed for the record.
        for t in STREAM_NAMES:
            ta = [m.log_time_ns for m in a.messages([t])]
            tb = [m.log_time_ns for m in b.messages([t])]
            ratio = (tb[-1] - tb[0]) / (ta[-1] - ta[0])
            assert 0.97 < ratio < 1.05, (t, ratio)
    p50, p99 = np.percentile(errors_us, [50, 99])
    print(f"interval error p50 {p50:.1f} us, p99 {p99:.1f} us\n{log}")


def test_replay_rate_exclude_remap_and_parameter_events(
    original: Path, ros_domain: int, tmp_path: Path
) -> None:
    remapped = "/replayed/winch_setpoint"
    out, _ = _replay_into_recorder(
        original,
        tmp_path,
        ["--rate", "2.0", "--exclude", "^/diag", "--remap", f"{topics.SETPOINT.name}:={remapped}",
         "--include-parameter-events"],
        ["--topics", f"{remapped}:cdpr_msgs/msg/WinchSetpoint"],
    )  # fmt: skip
    with BagReader(original) as a, BagReader(out) as b:
        counts = b.message_counts
        assert counts[topics.DIAGNOSTICS.name] == 0
        assert counts[topics.SETPOINT.name] == 0
        assert [m.data for m in b.messages([remapped])] == [
            m.data for m in a.messages([topics.SETPOINT.name])
        ]
        assert counts[topics.STATE.name] == a.message_counts[topics.STATE.name]
        state_a = [m.log_time_ns for m in a.messages([topics.STATE.name])]
        state_b = [m.log_time_ns for m in b.messages([topics.STATE.name])]
        ratio = (state_b[-1] - state_b[0]) / (state_a[-1] - state_a[0])
        assert 0.48 < ratio < 0.52, ratio
        nodes = [
            deserialize_message(m.data, ParameterEvent).node
            for m in b.messages([topics.PARAMETER_EVENTS.name])
        ]
        assert "/cdpr_force_node" in nodes


def test_replay_topics_and_start_offset(original: Path, ros_domain: int, tmp_path: Path) -> None:
    out, _ = _replay_into_recorder(
        original,
        tmp_path,
        ["--topics", topics.CABLE_BREAK.name, topics.REQUEST_BREAK.name, "--start-offset", "0.5"],
    )
    with BagReader(original) as a, BagReader(out) as b:
        start = a.start_time_ns + 500_000_000
        for name in (topics.CABLE_BREAK.name, topics.REQUEST_BREAK.name):
            want = [m.data for m in a.messages([name]) if m.log_time_ns >= start]
            assert [m.data for m in b.messages([name])] == want, name
        assert all(b.message_counts[n] == 0 for n in STREAM_NAMES)


class _Counter:
    """Receive times of a raw subscription in the test process."""

    def __init__(self) -> None:
        self.times: list[float] = []

    def __call__(self, _data: bytes) -> None:
        self.times.append(time.monotonic())


def test_replay_pause_topic_and_service(original: Path, ros_domain: int, tmp_path: Path) -> None:
    with ros_context(ros_domain) as ctx:
        node = Node("pause_tester", context=ctx)
        got = _Counter()
        node.create_subscription(
            PlatformState, topics.STATE.name, got, QoSProfile(depth=5000), raw=True
        )
        pause_pub = node.create_publisher(Bool, "/cdpr_replay/pause", 10)
        client = node.create_client(SetBool, "/cdpr_replay/set_paused")
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        spin = threading.Thread(target=executor.spin, daemon=True)
        spin.start()
        args = ["-m", "cdpr_tools.replay", str(original), "--topics", topics.STATE.name]
        try:
            with tool(args, tmp_path, "replay_pause") as rp:
                deadline = time.monotonic() + 20
                while len(got.times) < 1000:
                    assert time.monotonic() < deadline, rp.output()
                    time.sleep(0.005)
                while pause_pub.get_subscription_count() == 0:
                    assert time.monotonic() < deadline, rp.output()
                    time.sleep(0.005)
                pause_pub.publish(Bool(data=True))
                time.sleep(0.3)
                n_paused = len(got.times)
                time.sleep(0.5)
                assert len(got.times) == n_paused, "still publishing while paused"
                assert n_paused < int(RATE_HZ * SECONDS)
                assert client.wait_for_service(timeout_sec=5)
                future = client.call_async(SetBool.Request(data=False))
                while not future.done():
                    assert time.monotonic() < deadline, rp.output()
                    time.sleep(0.01)
                assert future.result().success
                assert rp.popen.wait(timeout=20) == 0, rp.output()
                assert "paused" in rp.output() and "resumed" in rp.output()
            # every message was published after the resume (the replay's own count); a
            # Python reader on a busy host loses part of a 2 kHz stream, so its count is
            # only checked for the pause, not for completeness
            n = int(RATE_HZ * SECONDS)
            assert f"replay: published {n} messages" in rp.output(), rp.output()
            end = time.monotonic() + 5.0
            while len(got.times) < n and time.monotonic() < end:
                time.sleep(0.05)
            assert n_paused < len(got.times) <= n
            gaps = np.diff(got.times)
            assert gaps.max() > 0.5  # the pause (>= 0.8 s) is one gap ...
            # ... next to which a scheduling hiccup of this test's executor is small (one of
            # 0.145 s was seen on a loaded CI run: receive times are callback times here)
            assert np.sort(gaps)[-2] < 0.5
            # ... and not a burst afterwards: the rest keeps the recorded pace
            after = np.asarray(got.times[int(np.argmax(gaps)) + 1 :])
            assert after[-1] - after[0] >= 0.8 * (len(after) - 1) / RATE_HZ
        finally:
            executor.shutdown(timeout_sec=1)
            node.destroy_node()


def test_replay_loop(ros_domain: int, tmp_path: Path) -> None:
    bag = tmp_path / "small.mcap"
    with BagWriter(bag) as w:
        w.add_topic(topics.REQUEST_BREAK.name, topics.REQUEST_BREAK.type_name, topics.STATE.qos)
        for k in range(5):
            w.write(topics.REQUEST_BREAK.name, as_on_wire(serialize_message(UInt16(data=k))),
                    T0 + k * 20_000_000)  # fmt: skip
    with ros_context(ros_domain) as ctx:
        node = Node("loop_tester", context=ctx)
        got = _Counter()
        node.create_subscription(
            UInt16, topics.REQUEST_BREAK.name, got, QoSProfile(depth=5000), raw=True
        )
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        spin = threading.Thread(target=executor.spin, daemon=True)
        spin.start()
        try:
            with tool(["-m", "cdpr_tools.replay", str(bag), "--loop"], tmp_path, "loop") as rp:
                deadline = time.monotonic() + 20
                while len(got.times) < 16:
                    assert time.monotonic() < deadline, rp.output()
                    time.sleep(0.01)
                assert rp.interrupt(signal.SIGINT) == 0, rp.output()
        finally:
            executor.shutdown(timeout_sec=1)
            node.destroy_node()


@pytest.mark.parametrize("kind", ["missing", "text", "truncated", "unknown_topic"])
def test_replay_bad_input_exits_2(original: Path, tmp_path: Path, kind: str) -> None:
    path = tmp_path / f"{kind}.mcap"
    extra: list[str] = []
    if kind == "text":
        path.write_text("not a bag\n")
    elif kind == "truncated":
        path.write_bytes(original.read_bytes()[:5000])
    elif kind == "unknown_topic":
        path = original
        extra = ["--topics", "/no/such/topic"]
    with tool(["-m", "cdpr_tools.replay", str(path), *extra], tmp_path, f"bad_{kind}") as rp:
        assert rp.popen.wait(timeout=20) == 2
        text = rp.output()
    expected = {
        "missing": "no such file",
        "text": "not an MCAP file",
        "truncated": "truncated",
        "unknown_topic": "topics not in the bag",
    }[kind]
    assert f"replay: error: {path}" in text and expected in text, text
