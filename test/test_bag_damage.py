"""Damaged bags (issue #17): CRCs checked, one error line per tool, bagrecover, crash-bounded
writing. References: mcap's own CRC check, rosbags (refuses corrupt chunks, reads what we
recover), and the list of messages the test wrote."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from mcap.reader import make_reader  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from cdpr_ros_common import topics  # noqa: E402
from cdpr_tools import bag, baginfo, bagrecover, replay, whatif  # noqa: E402

pytestmark = pytest.mark.ros

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def _payload(i: int) -> bytes:
    return serialize_message(Float64MultiArray(data=[1000.0 + i, -1.0, 0.5, 2.0]))


def _write(
    path: Path, n: int, *, period_ns: int = MS, close: bool = True, **kw: object
) -> tuple[bag.BagWriter, list[tuple[str, bytes, int]]]:
    """n messages on two topics, 1 ms apart in log time (chunks of 0.1 s unless given)."""
    kw.setdefault("chunk_duration", 0.1)
    w = bag.BagWriter(path, **kw)  # type: ignore[arg-type]
    w.add_topic("/a", "std_msgs/msg/Float64MultiArray", topics.REALTIME_QOS)
    w.add_topic("/b", "std_msgs/msg/Float64MultiArray", topics.LATCHED_QOS)
    w.add_metadata("cdpr_run", {"operator": "test"})
    sent = []
    for i in range(n):
        topic = "/a" if i % 3 else "/b"
        t, data = T0 + i * period_ns, _payload(i)  # once: padding bytes may differ
        w.write(topic, data, t, t - 1000)
        sent.append((topic, data, t))
    if close:
        w.close()
    return w, sent


def _flip(path: Path, needle: bytes, *, value: int = 0xFF) -> None:
    data = bytearray(path.read_bytes())
    at = data.find(needle)
    assert at > 0, "payload not found"
    data[at + len(needle) // 2] ^= value
    path.write_bytes(bytes(data))


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]


def _one_error_line(err: str, tool: str, path: Path, kind: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{tool}: error: {path}: {kind}: "), lines[0]
    assert "Traceback" not in err and "bagrecover" in lines[0]


# --------------------------------------------------------------------------- CRC and errors
def test_bad_crc_is_refused_as_rosbags_and_mcap_refuse_it(tmp_path: Path) -> None:
    p = tmp_path / "crc.mcap"
    _, sent = _write(p, 300, compression="none")
    _flip(p, struct.pack("<d", 1000.0 + 150))  # a payload byte: the chunk still parses
    # the references: mcap's own CRC check and rosbags refuse the file
    with open(p, "rb") as f, pytest.raises(ValueError, match="crc"):
        list(make_reader(f, validate_crcs=True).iter_messages())
    from rosbags.highlevel import AnyReader

    with pytest.raises(Exception, match=r"(?i)checksum|crc"), AnyReader([p]) as r:
        list(r.messages())
    with bag.BagReader(p) as r, pytest.raises(bag.BagCorruptError, match="CRC mismatch"):
        list(r.messages())
    with bag.BagReader(p) as r, pytest.raises(bag.BagCorruptError, match=r"crc\.mcap: corrupt"):
        r.verify()
    with bag.BagReader(p, validate_crcs=False) as r:  # the option to skip the check
        got = [m.data for m in r]
    assert len(got) == len(sent) and sum(g != s[1] for g, s in zip(got, sent, strict=True)) == 1


def _zstd_damaged(tmp_path: Path) -> tuple[Path, list[tuple[str, bytes, int]]]:
    p = tmp_path / "zstd.mcap"
    _, sent = _write(p, 600)
    (start, _), *_ = _chunk_offsets(p)[1:2]
    data = bytearray(p.read_bytes())
    # opcode, length, 3 x u64 + crc, "zstd" (u32 length + 4), data length: the zstd frame
    frame = start + 9 + 28 + 8 + 8
    assert data[frame : frame + 4] == b"\x28\xb5\x2f\xfd"  # the zstd magic number
    data[frame : frame + 4] = b"\x00" * 4
    p.write_bytes(bytes(data))
    return p, sent


def test_damaged_zstd_chunk_is_one_error_line_in_every_tool(tmp_path: Path, capsys) -> None:
    p, _ = _zstd_damaged(tmp_path)
    with bag.BagReader(p) as r, pytest.raises(bag.BagCorruptError):
        list(r.messages())
    with bag.BagReader(p, validate_crcs=False) as r, pytest.raises(bag.BagCorruptError):
        list(r.messages())  # no CRC check, but it does not decompress either
    for tool, main in (("baginfo", baginfo.main), ("replay", replay.main)):
        argv = [str(p)] if tool == "baginfo" else ["replay", str(p)]
        assert main(argv) == 2
        _one_error_line(capsys.readouterr().err, tool, p, "corrupt")
    assert whatif.main([str(p)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"whatif: error: {p}: ") and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("keep", [0.3, 0.7, 0.999])
def test_truncated_bag_says_truncated_and_names_bagrecover(
    tmp_path: Path, capsys, keep: float
) -> None:
    full = tmp_path / "full.mcap"
    _write(full, 600)
    p = tmp_path / "cut.mcap"
    data = full.read_bytes()
    p.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(bag.BagTruncatedError, match=r"cut\.mcap: truncated: ends "):
        bag.BagReader(p)
    for tool, main in (("baginfo", baginfo.main), ("replay", replay.main)):
        assert main([str(p)] if tool == "baginfo" else ["replay", str(p)]) == 2
        err = capsys.readouterr().err
        _one_error_line(err, tool, p, "truncated")
        assert "opcode" not in err and "killed" not in err
    assert whatif.main([str(p)]) == 2
    assert capsys.readouterr().err.startswith(f"whatif: error: {p}: truncated: ")


def test_garbage_record_says_corrupt(tmp_path: Path) -> None:
    p = tmp_path / "g.mcap"
    _write(p, 300)
    start, _ = _chunk_offsets(p)[0]
    data = bytearray(p.read_bytes())
    data[start] = 0x42  # no such opcode
    data[-4] ^= 0xFF  # and no end magic: the reader scans
    p.write_bytes(bytes(data))
    with pytest.raises(bag.BagCorruptError, match=rf"corrupt: byte {start} .*opcode 0x42"):
        bag.BagReader(p)


def test_absurd_record_length_says_corrupt_not_truncated(tmp_path: Path) -> None:
    p = tmp_path / "len.mcap"
    _write(p, 300)
    start, _ = _chunk_offsets(p)[0]
    data = bytearray(p.read_bytes())
    data[start + 1 : start + 9] = struct.pack("<Q", 3152281527657098220)
    data[-1] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(bag.BagCorruptError, match=rf"chunk record at byte {start} claims "):
        bag.BagReader(p)


# --------------------------------------------------------------------------- bagrecover
def _killed_copy(tmp_path: Path, n: int) -> tuple[Path, list, bag.BagWriter]:
    """The bytes a writer left on disk at a kill (no close): copied while it is open."""
    live = tmp_path / "live.mcap"
    w, sent = _write(live, n, close=False)
    killed = tmp_path / "killed.mcap"
    shutil.copy(live, killed)
    return killed, sent, w


def test_bagrecover_keeps_everything_but_the_open_chunk(tmp_path: Path, capsys) -> None:
    killed, sent, w = _killed_copy(tmp_path, 1000)  # 1 s of log time, chunks of 0.1 s
    w.close()
    assert baginfo.main([str(killed)]) == 2
    assert "bagrecover" in capsys.readouterr().err
    out = tmp_path / "recovered.mcap"
    assert bagrecover.main([str(killed), "-o", str(out)]) == 0
    report = capsys.readouterr().out
    assert report.splitlines()[-1].startswith("  lost: truncated at byte")
    with bag.BagReader(out) as r:
        r.verify()
        got = [(m.topic, m.data, m.log_time_ns) for m in r]
        assert r.bag_metadata["relative_file_paths"] == [out.name]
        assert r.metadata["cdpr_run"] == {"operator": "test"}
        assert r.topics["/b"].qos == [topics.LATCHED_QOS]
        assert r.topics["/a"].qos == [topics.REALTIME_QOS]
        assert r.topics["/a"].definition == bag.message_definition("std_msgs/msg/Float64MultiArray")
    assert got == sent[: len(got)]  # a prefix, in order, byte for byte
    lost_ns = sent[-1][2] - got[-1][2]
    assert lost_ns <= 100 * MS, f"lost {lost_ns / 1e6:.1f} ms of log time (chunks of 100 ms)"
    # an independent reader takes the recovered file
    from rosbags.highlevel import AnyReader

    with AnyReader([out]) as reader:
        assert sum(1 for _ in reader.messages()) == len(got)


def test_bagrecover_skips_a_corrupt_chunk_and_counts_its_messages(tmp_path: Path) -> None:
    p, sent = _zstd_damaged(tmp_path)
    ((start, _),) = _chunk_offsets(p)[1:2]
    with open(p, "rb") as f:  # the damaged chunk's message count, from the intact summary
        reader = make_reader(f)
        ci = next(c for c in reader.get_summary().chunk_indexes if c.chunk_start_offset == start)
    in_chunk = [s for s in sent if ci.message_start_time <= s[2] <= ci.message_end_time]
    report = bag.recover(p, tmp_path / "r.mcap")
    assert sum(report.lost.values()) == len(in_chunk) and report.bad_chunks
    assert report.damage is None  # the rest of the file is intact
    with bag.BagReader(tmp_path / "r.mcap") as r:
        got = [(m.topic, m.data, m.log_time_ns) for m in r]
    assert got == [s for s in sent if s not in in_chunk]


def test_bagrecover_refuses_what_it_cannot_write(tmp_path: Path, capsys) -> None:
    text = tmp_path / "t.mcap"
    text.write_text("not a bag")
    assert bagrecover.main([str(text), "-o", str(tmp_path / "o.mcap")]) == 2
    assert capsys.readouterr().err.startswith(f"bagrecover: error: {text}: corrupt: ")
    assert not (tmp_path / "o.mcap").exists()


# --------------------------------------------------------------------------- crash-bounded writer
def _on_disk(path: Path) -> list:
    """Records a streaming reader gets from the file as it is now (stops at the cut)."""
    out = []
    try:
        for rec in StreamReader(str(path)).records:
            out.append(rec)
    except Exception:  # the cut end of an open file
        pass
    return out


def test_writer_puts_header_metadata_and_channels_on_disk_at_once(tmp_path: Path) -> None:
    p = tmp_path / "open.mcap"
    w = bag.BagWriter(p, chunk_duration=0.25)
    kinds = [type(r).__name__ for r in _on_disk(p)]
    assert kinds == ["Header"]
    w.add_metadata("cdpr_run", {"a": "b"})
    assert [type(r).__name__ for r in _on_disk(p)] == ["Header", "Metadata"]
    w.add_topic("/a", "std_msgs/msg/Float64MultiArray", topics.REALTIME_QOS)
    w.write("/a", _payload(0), T0)  # the first message of a topic closes its chunk
    kinds = [type(r).__name__ for r in _on_disk(p)]
    assert {"Schema", "Channel", "Message"} <= set(kinds)
    # the next messages wait in the open chunk until 0.25 s of data or of wall time
    for i in range(1, 100):
        w.write("/a", _payload(i), T0 + i * MS)
    assert sum(type(r).__name__ == "Message" for r in _on_disk(p)) == 1
    w.write("/a", _payload(250), T0 + 250 * MS)  # 249 ms after the chunk's first (1 ms)
    assert sum(type(r).__name__ == "Message" for r in _on_disk(p)) == 1
    w.write("/a", _payload(251), T0 + 251 * MS)  # 250 ms: closes it
    assert sum(type(r).__name__ == "Message" for r in _on_disk(p)) == 102
    w.write("/a", _payload(252), T0 + 252 * MS)
    opened = w._chunk_opened
    assert not w.poll(opened + 200 * MS) and w.poll(opened + 250 * MS)
    assert sum(type(r).__name__ == "Message" for r in _on_disk(p)) == 103
    w.close()
    with bag.BagReader(p) as r:
        assert r.message_count == 103


def test_fsync_option_syncs_each_chunk(tmp_path: Path, monkeypatch) -> None:
    import os

    calls = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append(fd), real(fd)))
    _write(tmp_path / "s.mcap", 500, fsync=True)  # 0.5 s: 5 chunks of 0.1 s + the first
    assert len(calls) >= 6
    calls.clear()
    _write(tmp_path / "n.mcap", 500)
    assert len(calls) == 1  # only close()


def test_sample_bag_names_its_own_file() -> None:
    sample = Path(__file__).resolve().parent.parent / "bags" / "sample_rescue_r2.mcap"
    with bag.BagReader(sample) as r:
        info = r.bag_metadata
    assert info["relative_file_paths"] == [sample.name]
    assert [f["path"] for f in info["files"]] == [sample.name]


# --------------------------------------------------------------------------- loss accounting
def test_counters_read_from_cdr_match_rclpy_decoding() -> None:
    import numpy as np
    from rclpy.serialization import deserialize_message

    from cdpr_msgs.msg import PlatformState, WinchSetpoint
    from cdpr_tools.loss import setpoint_cycle, state_step

    rng = np.random.default_rng(17)

    def n(k: int = 9) -> int:
        return int(rng.integers(0, k))

    for _ in range(200):
        c = int(rng.integers(0, 2**63))
        sp = WinchSetpoint(
            cycle=c, forces=list(rng.normal(size=n())), cable_active=[True] * n(),
            method_name="x" * n(13), desired_wrench=list(rng.normal(size=n(7))),
            achieved_wrench=list(rng.normal(size=n(7))), residual_norm=1.5,
        )  # fmt: skip
        sp.header.frame_id = "f" * n()
        st = PlatformState(
            step=c, rpy=list(rng.normal(size=n(4))), rpy_rate=list(rng.normal(size=n(4))),
            dof=3, cable_intact=[False] * n(), applied_forces=list(rng.normal(size=n())),
            command_age=-1.0, drive_state=2,
        )  # fmt: skip
        st.header.frame_id = "b" * n()
        for msg, walk, field in ((sp, setpoint_cycle, "cycle"), (st, state_step, "step")):
            cdr = serialize_message(msg)
            assert walk(cdr) == getattr(deserialize_message(cdr, type(msg)), field)


def test_gap_count_counts_missing_counters_and_wraps() -> None:
    from cdpr_tools.loss import GapCount

    g = GapCount()
    for v in [5, 6, 7, 10, 11, 11, 20]:
        g.feed(v)
    assert (g.received, g.gaps, g.missing, g.backwards) == (7, 2, 2 + 8, 1)
    w = GapCount(modulus=1 << 32)
    for v in [2**32 - 2, 2**32 - 1, 0, 2]:
        w.feed(v)
    assert (w.gaps, w.missing, w.backwards) == (1, 1, 0)
    assert w.summary() == "received 4, missing 1 in 1 gaps"
