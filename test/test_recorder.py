"""cdpr_recorder as a subprocess: every topic, every message, byte for byte, valid on SIGINT."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

import yaml  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import ParameterEvent  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray, String, UInt16  # noqa: E402

from cdpr_msgs.msg import CableBreak, PlatformState, WinchSetpoint  # noqa: E402
from cdpr_ros_common import topics  # noqa: E402
from cdpr_tools.bag import BagReader  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[1]
STREAMS = (
    (topics.STATE, PlatformState),
    (topics.SETPOINT, WinchSetpoint),
    (topics.EFFORT_COMMANDS, Float64MultiArray),
)


# ------------------------------------------------------------------------------- helpers
class Proc:
    """A tool subprocess with its output in files; always killed by :meth:`stop`."""

    def __init__(self, args: list[str], log_dir: Path, name: str) -> None:
        self.out_path = log_dir / f"{name}.out"
        self.err_path = log_dir / f"{name}.err"
        self._out = open(self.out_path, "wb")
        self._err = open(self.err_path, "wb")
        self.popen = subprocess.Popen(
            [sys.executable, *args], stdout=self._out, stderr=self._err, cwd=REPO, env=os.environ
        )

    def output(self) -> str:
        return self.out_path.read_text(errors="replace") + self.err_path.read_text(errors="replace")

    def wait_for_output(self, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.output():
            if self.popen.poll() is not None:
                raise AssertionError(f"exited ({self.popen.returncode}):\n{self.output()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"no {text!r} within {timeout} s:\n{self.output()}")
            time.sleep(0.02)

    def interrupt(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        return self.popen.wait(timeout=timeout)

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(timeout=10)
        self._out.close()
        self._err.close()


@contextmanager
def tool(args: list[str], log_dir: Path, name: str) -> Iterator[Proc]:
    """Run ``python <args>``; kill it on the way out whatever happened."""
    p = Proc(args, log_dir, name)
    try:
        yield p
    finally:
        p.stop()


def start_recorder(out: Path, log_dir: Path, *extra: str, name: str = "recorder") -> Proc:
    """``python -m cdpr_tools.recorder -o out`` (caller must stop it)."""
    args = ["-m", "cdpr_tools.recorder", "-o", str(out), "--discovery-wait", "0.3", *extra]
    return Proc(args, log_dir, name)


@contextmanager
def ros_context(domain: int) -> Iterator[Context]:
    """An rclpy context of the test's own domain, shut down afterwards."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


def wait_matched(pubs: list, timeout: float = 10.0, settle: float = 0.3) -> None:
    """Wait until every publisher sees a subscriber, then let discovery settle both ways."""
    deadline = time.monotonic() + timeout
    while any(p.get_subscription_count() == 0 for p in pubs):
        assert time.monotonic() < deadline, "recorder never subscribed"
        time.sleep(0.01)
    time.sleep(settle)


def paced(n: int, rate_hz: float, fn: Callable[[int], None]) -> float:
    """Call ``fn(i)`` for i < n at ``rate_hz`` on absolute deadlines; returns the duration."""
    period = 1.0 / rate_hz
    start = time.perf_counter()
    for i in range(n):
        deadline = start + i * period
        while (left := deadline - time.perf_counter()) > 0:
            if left > 4e-4:
                time.sleep(left - 3e-4)
        fn(i)
    return time.perf_counter() - start


def stream_payloads(i: int) -> list[bytes]:
    """CDR payloads of message i of the three stream topics (all different)."""
    st = PlatformState(step=i, dof=3, rpy=[0.0, 0.0, i * 1e-3], applied_forces=[1.0 * i] * 4)
    st.cable_intact = [True] * 4
    st.header.frame_id = "B"
    sp = WinchSetpoint(cycle=i, forces=[2.0, 3.0, float(i), 5.0], method_name="puncture")
    ef = Float64MultiArray(data=[float(i), -1.0, 0.5, 2.0])
    return [serialize_message(m) for m in (st, sp, ef)]


def as_on_wire(cdr: bytes) -> bytes:
    """What a subscriber receives for ``cdr``: DDS pads the payload to a multiple of 4 bytes."""
    return cdr + b"\x00" * (-len(cdr) % 4)


# --------------------------------------------------------------------------------- tests
def test_recorder_records_all_topics_byte_identical(ros_domain: int, tmp_path: Path) -> None:
    out = tmp_path / "rec.mcap"
    n, rate = 6000, 2000.0  # 3 s of 3 streams at 2 kHz
    payloads = [stream_payloads(i) for i in range(n)]
    with ros_context(ros_domain) as ctx:
        # a stand-in for the force node, so the recorder has parameters to store
        node = Node("cdpr_force_node", context=ctx)
        node.declare_parameter("f_min", 10.0)
        node.declare_parameter("cable_ids", [0, 1, 2, 3])
        node.declare_parameter("method", "puncture")
        pubs = [node.create_publisher(t, s.name, s.qos) for s, t in STREAMS]
        events = {
            topics.CABLE_BREAK.name: [CableBreak(cable_index=k, reason="test") for k in range(3)],
            topics.REQUEST_BREAK.name: [UInt16(data=k) for k in range(4)],
            topics.DIAGNOSTICS.name: [
                DiagnosticArray(status=[DiagnosticStatus(name=f"s{k}")]) for k in range(5)
            ],
            "/extra/chatter": [String(data=f"hello {k}") for k in range(7)],
        }
        sent_events = {name: [serialize_message(m) for m in msgs] for name, msgs in events.items()}
        specs = {s.name: s for s in topics.TOPICS}
        event_pubs = {
            name: node.create_publisher(
                type(msgs[0]), name, specs[name].qos if name in specs else QoSProfile(depth=10)
            )
            for name, msgs in events.items()
        }
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        spin = threading.Thread(target=executor.spin, daemon=True)
        spin.start()
        rec = start_recorder(
            out, tmp_path, "--meta", "operator=pytest", "--meta", "run=42",
            "--topics", "/extra/chatter:std_msgs/msg/String",
        )  # fmt: skip
        try:
            wait_matched(pubs + list(event_pubs.values()))
            rec.wait_for_output("recording\n", timeout=15)
            for name, msgs in events.items():
                for m in msgs:  # as bytes: serialize_message leaves padding bytes random
                    event_pubs[name].publish(sent_events[name][msgs.index(m)])
            node.set_parameters([Parameter("f_min", value=12.5)])
            elapsed = paced(
                n, rate, lambda i: [p.publish(d) for p, d in zip(pubs, payloads[i], strict=True)]
            )
            time.sleep(0.5)
            assert rec.interrupt(signal.SIGINT) == 0, rec.output()
        finally:
            rec.stop()
            executor.shutdown(timeout_sec=1)
            node.destroy_node()
    assert elapsed < 3.5, f"test publisher too slow ({elapsed:.2f} s for 3 s)"
    with BagReader(out, validate_crcs=True) as bag:
        counts = bag.message_counts
        assert set(counts) >= {s.name for s in topics.TOPICS} | {"/extra/chatter"}
        for k, (spec, _) in enumerate(STREAMS):
            got = [m.data for m in bag.messages([spec.name])]
            assert len(got) == n, f"{spec.name}: {len(got)} of {n}"
            assert got == [as_on_wire(p[k]) for p in payloads], spec.name
        for name, sent in sent_events.items():
            got = [m.data for m in bag.messages([name])]
            assert [as_on_wire(d) for d in sent] == got, name
        assert (
            bag.topics[topics.CABLE_BREAK.name].qos[0].durability == topics.LATCHED_QOS.durability
        )
        param_events = [
            deserialize_message(m.data, ParameterEvent)
            for m in bag.messages([topics.PARAMETER_EVENTS.name])
        ]
        changed = [
            (e.node, p.name, p.value.double_value)
            for e in param_events
            for p in e.changed_parameters
        ]
        assert ("/cdpr_force_node", "f_min", 12.5) in changed
        run = bag.metadata["cdpr_run"]
        assert run["operator"] == "pytest" and run["run"] == "42"
        params = yaml.safe_load(run["parameters"])
        assert params["/cdpr_force_node"]["f_min"] == 10.0
        assert params["/cdpr_force_node"]["cable_ids"] == [0, 1, 2, 3]
        assert params["/cdpr_force_node"]["method"] == "puncture"
        assert "/cdpr_sim_node: not running" in run["parameter_nodes_missing"]
        loss = bag.metadata["cdpr_loss"]  # every message came (asserted above): none missing
        for spec, _ in STREAMS:  # the effort arrays: against the setpoint cycles
            tail = (
                "of the setpoint cycles recorded"
                if spec is topics.EFFORT_COMMANDS
                else ("in 0 gaps")
            )
            assert loss[spec.name] == f"received {n}, missing 0 {tail}", loss
        info = bag.bag_metadata
        assert info["version"] == 9 and info["message_count"] == bag.message_count
        # the rosbag2 record names the file it is in (a rosbag2 folder built from it works)
        assert info["relative_file_paths"] == [out.name]
        assert [f["path"] for f in info["files"]] == [out.name]


def test_recorder_duration_and_ros_parameters(ros_domain: int, tmp_path: Path) -> None:
    """--duration stops by itself; --ros-args -p prefix:=… names the file; argparse ignores it."""
    with tool(
        ["-m", "cdpr_tools.recorder", "--output-dir", str(tmp_path), "--duration", "1.0",
         "--discovery-wait", "0.2", "--ros-args", "-p", "prefix:=rosparam_prefix"],
        tmp_path, "rec_duration",
    ) as rec:  # fmt: skip
        assert rec.popen.wait(timeout=20) == 0, rec.output()
    (path,) = tmp_path.glob("rosparam_prefix_*.mcap")
    assert len(path.stem.split("_")[-2]) == 8 and len(path.stem.split("_")[-1]) == 6
    with BagReader(path) as bag:
        assert set(bag.message_counts) == {s.name for s in topics.TOPICS}
        assert bag.message_count == 0
        assert bag.bag_metadata["relative_file_paths"] == [path.name]


def test_recorder_sigterm_closes_valid_file(ros_domain: int, tmp_path: Path) -> None:
    out = tmp_path / "term.mcap"
    with ros_context(ros_domain) as ctx:
        node = Node("talker", context=ctx)
        pub = node.create_publisher(UInt16, topics.REQUEST_BREAK.name, topics.REQUEST_BREAK.qos)
        untyped = node.create_publisher(String, "/extra/untyped", 10)  # type from the graph
        # The untyped topic's type comes from the graph: the recorder must discover this
        # node's publisher within its discovery wait (0.3 s was a race, lost ~half the time
        # once the topic table had 11 topics to subscribe).
        rec = start_recorder(
            out, tmp_path, "--param-nodes", "--topics", "/extra/untyped", "--discovery-wait", "3.0"
        )
        try:
            wait_matched([pub, untyped])
            for k in range(10):
                pub.publish(UInt16(data=k))
                untyped.publish(String(data=str(k)))
            time.sleep(0.3)
            assert rec.interrupt(signal.SIGTERM) == 0, rec.output()
        finally:
            rec.stop()
            node.destroy_node()
    with BagReader(out) as bag:
        assert bag.message_counts[topics.REQUEST_BREAK.name] == 10
        assert bag.message_counts["/extra/untyped"] == 10
        assert bag.topics["/extra/untyped"].type_name == "std_msgs/msg/String"


def test_recorder_bad_output_exits_2(ros_domain: int, tmp_path: Path) -> None:
    existing = tmp_path / "exists.mcap"
    existing.write_bytes(b"keep me")
    with tool(["-m", "cdpr_tools.recorder", "-o", str(existing)], tmp_path, "rec_bad") as rec:
        assert rec.popen.wait(timeout=20) == 2
        assert "file exists" in rec.output()
    assert existing.read_bytes() == b"keep me"


def test_recorder_sigkill_loses_at_most_a_chunk(ros_domain: int, tmp_path: Path) -> None:
    """kill -9: what is on disk is recoverable and ends <= 0.3 s before the kill (#17); a
    kill right after 'recording' leaves header and run metadata, not an empty file."""
    from cdpr_tools.bag import BagTruncatedError, recover

    early = tmp_path / "early.mcap"
    rec = start_recorder(early, tmp_path, "--param-nodes", name="rec_early")
    try:
        rec.wait_for_output("recording\n", timeout=15)
        rec.popen.send_signal(signal.SIGKILL)
        rec.popen.wait(timeout=10)
    finally:
        rec.stop()
    with pytest.raises(BagTruncatedError):
        BagReader(early)
    report = recover(early, tmp_path / "early_rec.mcap")
    with BagReader(tmp_path / "early_rec.mcap") as bag:
        assert "cdpr_run" in bag.metadata and report.output.exists()

    out = tmp_path / "killed.mcap"
    with ros_context(ros_domain) as ctx:
        node = Node("talker", context=ctx)
        pubs = [node.create_publisher(t, s.name, s.qos) for s, t in STREAMS]
        rec = start_recorder(out, tmp_path, "--param-nodes", name="rec_kill")
        try:
            wait_matched(pubs)
            rec.wait_for_output("recording\n", timeout=15)
            payloads = [stream_payloads(i) for i in range(3000)]
            paced(
                3000,
                2000.0,
                lambda i: [p.publish(d) for p, d in zip(pubs, payloads[i], strict=True)],
            )
            t_kill = time.time_ns()
            rec.popen.send_signal(signal.SIGKILL)
            rec.popen.wait(timeout=10)
        finally:
            rec.stop()
            node.destroy_node()
    report = recover(out, tmp_path / "recovered.mcap")
    assert report.damage is not None and report.damage.kind == "truncated"
    with BagReader(tmp_path / "recovered.mcap") as bag:
        counts = bag.message_counts
        end = bag.end_time_ns
    lag = (t_kill - end) / 1e9
    assert lag <= 0.3, f"recovered data ends {lag:.3f} s before the kill; {report.lines()}"
    # what reached the recorder is there (counts under load: its own losses, not the kill's)
    assert all(counts[spec.name] > 0 for spec, _ in STREAMS), counts


def test_recorder_retries_parameter_capture_until_a_late_node_answers(
    ros_domain: int, tmp_path: Path
) -> None:
    """Issue #18: a node started after the recorder's first queries timed out still gets
    its parameters into the bag; one that had not answered when the recorder was stopped is
    named in a WARN and in the record."""
    out = tmp_path / "late.mcap"
    rec = start_recorder(
        out, tmp_path, "--param-nodes", "/late_node", "/never_node", "--param-timeout", "0.5",
        "--param-wait", "60",
    )  # fmt: skip
    try:
        rec.wait_for_output("recording\n", timeout=15)
        time.sleep(1.5)  # the first queries have timed out by now
        with ros_context(ros_domain) as ctx:
            node = Node("late_node", context=ctx)
            node.declare_parameter("gain", 2.5)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(node)
            end = time.monotonic() + 30
            while time.monotonic() < end and "parameters of /late_node stored" not in rec.output():
                executor.spin_once(timeout_sec=0.05)
            executor.shutdown(timeout_sec=1)
            node.destroy_node()
        assert rec.interrupt() == 0, rec.output()
    finally:
        rec.stop()
    assert re.search(r"WARN.*parameters not stored: /never_node: not running", rec.output())
    with BagReader(out) as bag:
        run = bag.metadata["cdpr_run"]
        params = yaml.safe_load(run["parameters"])
        assert set(params) == {"/late_node"} and params["/late_node"]["gain"] == 2.5
        assert run["parameter_nodes_missing"].startswith("/never_node: not running")
        assert "before the recorder stopped" in run["parameter_nodes_missing"]


def test_recorder_warns_naming_a_node_that_never_answers(ros_domain: int, tmp_path: Path) -> None:
    out = tmp_path / "never.mcap"
    rec = start_recorder(
        out, tmp_path, "--param-nodes", "/never_node", "--param-timeout", "0.3", "--param-wait", "1"
    )
    try:
        rec.wait_for_output("parameters not stored", timeout=30)
        assert rec.interrupt() == 0, rec.output()
    finally:
        rec.stop()
    text = rec.output()
    assert re.search(r"WARN.*parameters not stored: /never_node: not running.* within 1.0 s", text)
    with BagReader(out) as bag:
        assert "/never_node: not running" in bag.metadata["cdpr_run"]["parameter_nodes_missing"]
