"""cdpr_tools.bag: rosbag2-compatible MCAP written by us, read back by mcap, mcap_ros2, rosbags."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterType, ParameterValue  # noqa: E402
from rclpy.duration import Duration, Infinite  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, UInt16  # noqa: E402

from cdpr_msgs.msg import CableBreak, PlatformState, WinchSetpoint  # noqa: E402
from cdpr_ros_common.topics import TOPICS  # noqa: E402
from cdpr_tools import bag  # noqa: E402

pytestmark = pytest.mark.ros

T0 = 1_700_000_000_000_000_000


def _state(i: int) -> PlatformState:
    m = PlatformState()
    m.header.stamp = Time(sec=1_700_000_000 + i, nanosec=500_000 * i)
    m.header.frame_id = "B"
    m.pose.position.x = 0.1 * i
    m.pose.orientation.w = 1.0
    m.twist.angular.z = -0.5 * i
    m.accel.linear.y = 9.81
    m.rpy = [0.0, 0.0, 0.01 * i]
    m.rpy_rate = [0.0, 0.0, 0.2]
    m.dof = 3
    m.cable_intact = [True, True, i % 2 == 0, True]
    m.applied_forces = [10.0 + i, 20.0, 30.0, 40.5]
    m.step = 1000 + i
    return m


def _setpoint(i: int) -> WinchSetpoint:
    m = WinchSetpoint()
    m.header.stamp = Time(sec=5, nanosec=i)
    m.state_stamp = Time(sec=4, nanosec=i)
    m.forces = [12.5, 13.5, 0.0, 100.0 + i]
    m.cable_active = [True, True, False, True]
    m.method = WinchSetpoint.METHOD_SLACK_QP
    m.method_name = "slack_qp"
    m.wrench_met = True
    m.desired_wrench = [0.0, -9.81, 0.1]
    m.achieved_wrench = [0.0, -9.81, 0.1]
    m.residual_norm = 1e-9
    m.compute_time = 2.5e-5
    m.cycle = i
    return m


def _messages() -> list[tuple[str, object]]:
    """(topic, message) in log order: custom types and std types of topics.TOPICS."""
    diag = DiagnosticArray()
    diag.status = [
        DiagnosticStatus(
            level=DiagnosticStatus.WARN,
            name="force",
            message="slack",
            hardware_id="winch",
            values=[KeyValue(key="cable", value="2")],
        )
    ]
    event = ParameterEvent(node="/cdpr_force_node")
    event.changed_parameters = [
        Parameter(
            name="f_max",
            value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=1500.0),
        )
    ]
    effort = Float64MultiArray(data=[1.0, 2.0, 3.0, 4.0])
    effort.layout.dim = [MultiArrayDimension(label="cables", size=4, stride=4)]
    out: list[tuple[str, object]] = []
    for i in range(50):
        out.append(("/cdpr/platform_state", _state(i)))
        out.append(("/cdpr/winch_setpoint", _setpoint(i)))
        out.append(("/winch_effort_controller/commands", effort))
    out.append(("/cdpr/cable_break", CableBreak(cable_index=2, reason="requested")))
    out.append(("/cdpr/request_break", UInt16(data=2)))
    out.append(("/diagnostics", diag))
    out.append(("/parameter_events", event))
    return out


@pytest.fixture
def written_bag(tmp_path: Path) -> tuple[Path, list[tuple[str, bytes, int, int]]]:
    """A bag of every topic of topics.TOPICS; returns its path and what was written."""
    path = tmp_path / "run.mcap"
    sent: list[tuple[str, bytes, int, int]] = []
    with bag.BagWriter(path) as w:
        for spec in TOPICS:
            w.add_topic(spec.name, spec.type_name, spec.qos)
        for k, (topic, msg) in enumerate(_messages()):
            data = serialize_message(msg)
            log_t = T0 + k * 500_000
            w.write(topic, data, log_t, log_t - 1000)
            sent.append((topic, data, log_t, log_t - 1000))
        w.add_metadata("cdpr_run", {"operator": "test", "parameters": "a: 1\n"})
    return path, sent


def test_message_definition_matches_rosbag2_format() -> None:
    text = bag.message_definition("cdpr_msgs/msg/CableBreak")
    sep = "\n" + "=" * 80 + "\n"
    parts = text.split(sep)
    assert parts[0].startswith("# A cable broke")
    assert [p.splitlines()[0] for p in parts[1:]] == [
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]
    # each dependency once, even when two fields use it
    full = bag.message_definition("cdpr_msgs/msg/WinchSetpoint")
    assert full.count("MSG: builtin_interfaces/Time\n") == 1
    for t in ("std_msgs/msg/Float64MultiArray", "diagnostic_msgs/msg/DiagnosticArray",
              "rcl_interfaces/msg/ParameterEvent", "geometry_msgs/msg/PoseStamped"):  # fmt: skip
        assert bag.message_definition(t)
    assert bag.message_definition("std_msgs/Header") == bag.message_definition(
        "std_msgs/msg/Header"
    )


def test_message_definition_of_unknown_type_raises() -> None:
    with pytest.raises(bag.DefinitionNotFoundError, match="NoSuchType"):
        bag.message_definition("std_msgs/msg/NoSuchType")
    with pytest.raises(bag.BagError, match="not of the form"):
        bag.message_definition("no slash")


def test_type_hash_from_installed_json() -> None:
    h = bag.type_hash("cdpr_msgs/msg/PlatformState")
    assert h.startswith("RIHS01_") and len(h) == 7 + 64
    assert bag.type_hash("std_msgs/msg/NoSuchType") == ""


@pytest.mark.parametrize("spec", TOPICS, ids=[s.name for s in TOPICS])
def test_qos_yaml_round_trip(spec) -> None:
    text = bag.qos_profiles_to_yaml([spec.qos])
    assert "history: keep_last" in text and "reliability: reliable" in text
    assert bag.qos_profiles_from_yaml(text) == [spec.qos]


def test_qos_yaml_reads_infinite_and_old_integer_form() -> None:
    q = QoSProfile(
        history=HistoryPolicy.KEEP_ALL,
        depth=0,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        deadline=Infinite,
        lifespan=Duration(seconds=1, nanoseconds=5),
        liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
        liveliness_lease_duration=Infinite,
    )
    text = bag.qos_profiles_to_yaml([q])
    assert "sec: 9223372036" in text and "nsec: 854775807" in text
    assert bag.qos_profiles_from_yaml(text) == [q]
    old = """- history: 1
  depth: 7
  reliability: 2
  durability: 1
  deadline: {sec: 2147483647, nsec: 4294967295}
  lifespan: {sec: 0, nsec: 0}
  liveliness: 1
  liveliness_lease_duration: {sec: 0, nsec: 0}
  avoid_ros_namespace_conventions: false
"""
    (p,) = bag.qos_profiles_from_yaml(old)
    assert p.history == HistoryPolicy.KEEP_LAST and p.depth == 7
    assert p.reliability == ReliabilityPolicy.BEST_EFFORT
    assert p.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert p.deadline == Infinite  # Foxy Fast DDS "infinity"
    assert bag.qos_profiles_from_yaml("") == []
    with pytest.raises(bag.BagError, match="offered_qos_profiles"):
        bag.qos_profiles_from_yaml("just a string")


def test_mcap_structure_is_what_rosbag2_writes(written_bag) -> None:
    path, sent = written_bag
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(sent)
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        specs = {s.name: s for s in TOPICS}
        assert {c.topic for c in summary.channels.values()} == set(specs)
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "cdr"
            assert schema.encoding == "ros2msg"
            assert schema.name == specs[ch.topic].type_name
            assert schema.data.decode() == bag.message_definition(schema.name)
            assert bag.qos_profiles_from_yaml(ch.metadata["offered_qos_profiles"]) == [
                specs[ch.topic].qos
            ]
            assert ch.metadata["topic_type_hash"] == bag.type_hash(schema.name)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["cdpr_run"] == {"operator": "test", "parameters": "a: 1\n"}
    import yaml

    info = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["message_count"] == len(sent)
    assert info["starting_time"]["nanoseconds_since_epoch"] == sent[0][2]
    assert info["duration"]["nanoseconds"] == sent[-1][2] - sent[0][2]
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
    }
    assert counts["/cdpr/platform_state"] == 50 and counts["/parameter_events"] == 1
    tm = info["topics_with_message_count"][0]["topic_metadata"]
    assert tm["offered_qos_profiles"][0]["history"] == "keep_last"
    assert tm["type_description_hash"].startswith("RIHS01_")


def test_mcap_ros2_decoder_reads_field_values(written_bag) -> None:
    path, sent = written_bag
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages())
    assert [(c.topic, m.log_time, m.publish_time, m.data) for _, c, m, _ in decoded] == [
        (t, lt, pt, d) for t, d, lt, pt in sent
    ]
    states = [r for _, c, _, r in decoded if c.topic == "/cdpr/platform_state"]
    assert states[7].step == 1007 and states[7].header.frame_id == "B"
    assert list(states[7].cable_intact) == [True, True, False, True]
    assert math.isclose(states[7].pose.position.x, 0.7)
    sp = [r for _, c, _, r in decoded if c.topic == "/cdpr/winch_setpoint"][3]
    assert sp.method_name == "slack_qp" and list(sp.forces) == [12.5, 13.5, 0.0, 103.0]
    diag = next(r for _, c, _, r in decoded if c.topic == "/diagnostics")
    assert diag.status[0].values[0].value == "2"


def test_rosbags_anyreader_reads_field_values(written_bag) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    path, sent = written_bag
    store = get_typestore(Stores.ROS2_JAZZY)
    with bag.BagReader(path) as r:
        for t in r.topics.values():
            if t.type_name.startswith("cdpr_msgs/"):
                store.register(get_types_from_msg(t.definition, t.type_name))
    with AnyReader([path], default_typestore=store) as reader:
        got = []
        for conn, timestamp, raw in reader.messages():
            # rosbags rejects Fast CDR's ParameterEvent (8 bytes of trailing alignment for the
            # empty arrays: "CDR message size mismatch"); mcap_ros2 and rclpy decode it.
            skip = conn.topic == "/parameter_events"
            msg = None if skip else reader.deserialize(raw, conn.msgtype)
            got.append((conn.topic, raw, timestamp, msg))
        conns = {c.topic: c for c in reader.connections}
    assert [(t, bytes(d), ts) for t, d, ts, _ in got] == [(t, d, lt) for t, d, lt, _ in sent]
    rclpy_state = deserialize_message(sent[0][1], PlatformState)
    rb_state = got[0][3]
    assert rb_state.step == rclpy_state.step == 1000
    assert list(rb_state.applied_forces) == list(rclpy_state.applied_forces)
    assert rb_state.header.stamp.sec == rclpy_state.header.stamp.sec
    sp = next(m for t, _, _, m in got if t == "/cdpr/winch_setpoint")
    assert sp.method == WinchSetpoint.METHOD_SLACK_QP and sp.method_name == "slack_qp"
    diag = next(m for t, _, _, m in got if t == "/diagnostics")
    assert diag.status[0].name == "force" and diag.status[0].values[0].key == "cable"
    qos = conns["/cdpr/cable_break"].ext.offered_qos_profiles[0]
    assert qos.depth == 16 and qos.durability.name == "TRANSIENT_LOCAL"


def test_bag_reader_round_trip_and_filters(written_bag) -> None:
    path, sent = written_bag
    with bag.BagReader(path, validate_crcs=True) as r:
        assert r.message_count == len(sent)
        assert r.message_counts["/cdpr/winch_setpoint"] == 50
        assert r.start_time_ns == sent[0][2] and r.end_time_ns == sent[-1][2]
        assert r.metadata["cdpr_run"]["operator"] == "test"
        assert r.bag_metadata["version"] == 9
        msgs = list(r)
        assert [(m.topic, m.data, m.log_time_ns, m.publish_time_ns) for m in msgs] == sent
        _topic, type_name, qos, _data, _log_t, _pub_t = msgs[0]
        assert type_name == "cdpr_msgs/msg/PlatformState" and qos == [TOPICS[0].qos]
        only = list(r.messages(["/cdpr/cable_break", "/diagnostics"]))
        assert [m.topic for m in only] == ["/cdpr/cable_break", "/diagnostics"]
        assert list(r.messages(["/not/recorded"])) == []
        later = list(r.messages(start_time_ns=sent[-2][2]))
        assert [m.log_time_ns for m in later] == [s[2] for s in sent[-2:]]


def test_bag_reader_opens_rosbag2_directory(written_bag, tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    path, sent = written_bag
    store = get_typestore(Stores.ROS2_JAZZY)
    out = tmp_path / "rosbags_dir"
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/cdpr/request_break", "std_msgs/msg/UInt16", typestore=store)
        w.write(conn, T0, serialize_message(UInt16(data=3)))
    with bag.BagReader(out) as r:
        assert r.message_counts == {"/cdpr/request_break": 1}
        (m,) = list(r)
        assert deserialize_message(m.data, UInt16).data == 3
    # a directory holding only our .mcap
    d = tmp_path / "plain_dir"
    d.mkdir()
    shutil.copy(path, d / "x.mcap")
    with bag.BagReader(d) as r:
        assert r.message_count == len(sent)


def test_missing_file_raises_bag_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.mcap"
    with pytest.raises(bag.BagError, match=r"nope\.mcap: no such file"):
        bag.BagReader(missing)


def test_text_file_raises_bag_error(tmp_path: Path) -> None:
    p = tmp_path / "notes.mcap"
    p.write_text("hello, this is not a bag\n")
    with pytest.raises(bag.BagError, match=r"notes\.mcap: not an MCAP file \(bad magic"):
        bag.BagReader(p)
    e = tmp_path / "empty.mcap"
    e.write_bytes(b"")
    with pytest.raises(bag.BagError, match="empty file"):
        bag.BagReader(e)


@pytest.mark.parametrize("keep", [0.5, 0.9, 0.999])
def test_truncated_file_raises_bag_error(written_bag, tmp_path: Path, keep: float) -> None:
    path, _ = written_bag
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(bag.BagError, match=r"cut\.mcap: .*(truncated|unfinished)"):
        bag.BagReader(cut)


def test_unfinished_writer_file_raises_bag_error(tmp_path: Path) -> None:
    p = tmp_path / "killed.mcap"
    w = bag.BagWriter(p)
    w.add_topic("/cdpr/request_break", "std_msgs/msg/UInt16")
    w.write("/cdpr/request_break", serialize_message(UInt16(data=1)), T0)
    w._file.flush()  # the process dies here: no summary, no footer
    with pytest.raises(bag.BagError, match=r"killed\.mcap"):
        bag.BagReader(p)
    w.close()
    assert bag.BagReader(p).message_count == 1


def test_non_ros2_profile_raises_bag_error(tmp_path: Path) -> None:
    from mcap.writer import Writer

    p = tmp_path / "json.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        w.add_message(cid, T0, b"{}", T0)
        w.finish()
    with pytest.raises(bag.BagError, match=r"json\.mcap: MCAP profile is '', expected 'ros2'"):
        bag.BagReader(p)
    p2 = tmp_path / "json2.mcap"
    with open(p2, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("x/msg/Y", "ros2msg", b"int32 a")
        w.register_channel("/x", "json", sid)
        w.finish()
    with pytest.raises(bag.BagError, match="message encoding 'json', expected 'cdr'"):
        bag.BagReader(p2)


def test_writer_errors(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    w = bag.BagWriter(p)
    with pytest.raises(bag.BagError, match="was not added"):
        w.write("/x", b"", T0)
    w.add_topic("/x", "std_msgs/msg/UInt16")
    with pytest.raises(bag.BagError, match="already has type"):
        w.add_topic("/x", "std_msgs/msg/String")
    with pytest.raises(bag.DefinitionNotFoundError):
        w.add_topic("/y", "std_msgs/msg/Nope")
    w.close()
    w.close()
    with pytest.raises(bag.BagError, match="closed"):
        w.write("/x", b"", T0)
    with pytest.raises(bag.BagError, match="file exists"):
        bag.BagWriter(p)
