"""Damaged bags: find what is wrong with an MCAP file and keep what is intact.

:func:`scan` walks the records of a file in order, as a streaming reader does (each record
is framed here, parsed by the ``mcap`` package's :class:`~mcap.stream_reader.StreamReader`,
and chunks are decompressed and CRC-checked by its ``breakup_chunk``). It stops at the first
record that runs past the end of the file (**truncated**) or cannot be parsed (**corrupt**);
a chunk that fails its CRC or does not decompress is **corrupt**, skipped, and the scan goes
on (its record length still frames the next record). :func:`diagnose` says, in one
sentence, what the file shows; :func:`recover` writes every complete message into a new
indexed bag (``bagrecover``).

What was lost is counted from what the file still shows: a skipped chunk's message index
records give its messages per channel; a partial chunk at the end gives its time range
(its first 28 bytes); a partial record of another kind gives its byte count.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Header, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from cdpr_tools.bag_format import (
    MCAP_MAGIC,
    PROFILE,
    BagCorruptError,
    BagError,
    BagTruncatedError,
    qos_profiles_from_yaml,
)
from cdpr_tools.bag_writer import BagWriter

__all__ = ["Damage", "RecoverReport", "chunk_records", "diagnose", "recover", "scan"]

_OPCODES = {int(o): o.name.lower() for o in Opcode}
_RECORD_HEAD = 9  # opcode (1) + length (8)
_CHUNK_TIMES = 16  # message_start_time, message_end_time
_LENGTH_LIMIT = 4 << 30  # mcap's StreamReader record_size_limit: a longer one is not data


@dataclass(frozen=True)
class Damage:
    """The first problem of a file: ``kind`` is ``"truncated"`` or ``"corrupt"``."""

    kind: str
    offset: int
    what: str

    def error(self, path: str | os.PathLike[str]) -> BagError:
        """The matching :class:`BagError` with the recovery hint."""
        cls = BagTruncatedError if self.kind == "truncated" else BagCorruptError
        return cls(f"{path}: {self.kind}: {self.what}; {recover_hint(path)}")


def recover_hint(path: str | os.PathLike[str]) -> str:
    """The sentence naming the recovery tool (the same in every tool's error line)."""
    out = Path(path).with_name(Path(path).stem + "_recovered.mcap")
    return f"keep its intact messages with: bagrecover {path} -o {out}"


def _chunk_error(err: Exception) -> str:
    from mcap.stream_reader import CRCValidationError

    if isinstance(err, CRCValidationError):
        return f"CRC mismatch (stored {err.expected:#010x}, computed {err.actual:#010x})"
    return f"does not decompress ({type(err).__name__}: {err})"


def chunk_records(chunk: Chunk, *, validate_crc: bool = True) -> list[Any]:
    """Schemas, channels and messages of a chunk.

    Raises:
        ValueError: the chunk does not decompress, fails its CRC or its records are cut;
            the message says which (the caller adds where).
    """
    try:
        return breakup_chunk(chunk, validate_crc=validate_crc)
    except Exception as err:  # zstd, lz4, struct, CRC: all mean "corrupt"
        raise ValueError(_chunk_error(err)) from err


def _time_range(start_ns: int, end_ns: int) -> str:
    return f"log times {start_ns / 1e9:.3f}..{end_ns / 1e9:.3f} s"


@dataclass
class ScanEvent:
    """One step of :func:`scan`: a record, a bad chunk, or the end (``damage`` or clean)."""

    offset: int
    record: Any = None
    inner: list[Any] = field(default_factory=list)  # a chunk's schemas, channels, messages
    bad_chunk: str = ""  # why a chunk record was skipped
    damage: Damage | None = None
    end: bool = False


def scan(path: str | os.PathLike[str], *, validate_crcs: bool = True) -> Iterator[ScanEvent]:
    """Top-level records of an MCAP file in order, then one end event.

    A chunk that does not decompress (or fails its CRC when ``validate_crcs``) comes as an
    event with ``bad_chunk`` set; every other chunk comes with ``record`` = the chunk and is
    decompressed, its records in ``inner``. The end event carries the
    :class:`Damage` that stopped the scan, or none after the footer and closing magic.
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        magic = f.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            what = "the file is empty" if not magic else f"bad magic {magic[:8]!r}"
            kind = (
                "truncated"
                if len(magic) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(magic)
                else "corrupt"
            )
            yield ScanEvent(0, damage=Damage(kind, 0, f"{what} (not an MCAP start)"), end=True)
            return
        pos = len(MCAP_MAGIC)
        while True:
            head = f.read(_RECORD_HEAD)
            if len(head) < _RECORD_HEAD:
                if not head:
                    what = f"ends after {pos} bytes, without a footer"
                else:
                    what = f"ends inside a record header at byte {pos}"
                yield ScanEvent(pos, damage=Damage("truncated", pos, what), end=True)
                return
            opcode, length = struct.unpack("<BQ", head)
            name = _OPCODES.get(opcode)
            if name is None and opcode < 0x80:
                what = f"byte {pos} starts a record of unknown opcode {opcode:#04x}"
                yield ScanEvent(pos, damage=Damage("corrupt", pos, what), end=True)
                return
            left = size - pos - _RECORD_HEAD
            if length > _LENGTH_LIMIT:
                what = f"the {name or 'unknown'} record at byte {pos} claims {length} bytes"
                yield ScanEvent(pos, damage=Damage("corrupt", pos, what), end=True)
                return
            if length > left:
                yield ScanEvent(pos, damage=_cut_record(f, name, pos, length, left), end=True)
                return
            body = f.read(length)
            if name is None:  # a user record (opcode >= 0x80): skipped, as readers do
                pos += _RECORD_HEAD + length
                continue
            try:
                record = next(
                    StreamReader(
                        io.BytesIO(head + body), skip_magic=True, emit_chunks=True
                    ).records,
                    None,
                )
            except Exception as err:  # any parse failure of framed bytes
                why = str(err) or type(err).__name__
                what = f"the {name or 'unknown'} record at byte {pos} does not parse ({why})"
                yield ScanEvent(pos, damage=Damage("corrupt", pos, what), end=True)
                return
            if isinstance(record, Chunk):
                try:
                    inner = chunk_records(record, validate_crc=validate_crcs)
                    yield ScanEvent(pos, record=record, inner=inner)
                except ValueError as err:
                    times = _time_range(record.message_start_time, record.message_end_time)
                    yield ScanEvent(pos, bad_chunk=f"chunk with {times}: {err}")
            elif record is not None:
                yield ScanEvent(pos, record=record)
            pos += _RECORD_HEAD + length
            if isinstance(record, Footer):
                tail = f.read(len(MCAP_MAGIC) + 1)
                if tail[: len(MCAP_MAGIC)] != MCAP_MAGIC:
                    kind = "truncated" if MCAP_MAGIC.startswith(tail) else "corrupt"
                    what = f"no closing magic after the footer at byte {pos}"
                    yield ScanEvent(pos, damage=Damage(kind, pos, what), end=True)
                else:
                    yield ScanEvent(pos, end=True)
                return


def _cut_record(f: Any, name: str | None, pos: int, length: int, left: int) -> Damage:
    what = f"ends inside a {name or 'unknown'} record at byte {pos} ({left} of {length} bytes)"
    if name == "chunk" and left >= _CHUNK_TIMES:
        t0, t1 = struct.unpack("<QQ", f.read(_CHUNK_TIMES))
        if t0 <= t1:
            what += f", a chunk with {_time_range(t0, t1)}"
    return Damage("truncated", pos, what)


def diagnose(path: str | os.PathLike[str], *, validate_crcs: bool = True) -> Damage | None:
    """The first problem of the file (a bad chunk counts), or None for an intact file."""
    for ev in scan(path, validate_crcs=validate_crcs):
        if ev.bad_chunk:
            return Damage("corrupt", ev.offset, f"the {ev.bad_chunk}")
        if ev.end:
            return ev.damage
    return None  # pragma: no cover - scan always ends with an end event


# --------------------------------------------------------------------------------------------
# bagrecover
# --------------------------------------------------------------------------------------------


@dataclass
class RecoverReport:
    """What :func:`recover` kept and lost."""

    source: Path
    output: Path
    kept: dict[str, int] = field(default_factory=dict)  # messages per topic
    lost: dict[str, int] = field(default_factory=dict)  # counted from message indexes
    bad_chunks: list[str] = field(default_factory=list)
    damage: Damage | None = None
    unknown_channel_messages: int = 0
    kept_start_ns: int = 0
    kept_end_ns: int = 0

    def lines(self) -> list[str]:
        """The report, as ``mcap recover`` prints it: what was kept, what was lost."""
        kept = sum(self.kept.values())
        span = f", {_time_range(self.kept_start_ns, self.kept_end_ns)}" if kept else ""
        out = [
            f"bagrecover: kept {kept} messages on {len(self.kept)} topics{span} -> {self.output}"
        ]
        out += [f"  kept {n:8d}  {t}" for t, n in sorted(self.kept.items())]
        for why in self.bad_chunks:
            out.append(f"  lost: corrupt {why}")
        out += [f"  lost {n:8d}  {t} (in corrupt chunks)" for t, n in sorted(self.lost.items())]
        if self.unknown_channel_messages:
            out.append(
                f"  lost {self.unknown_channel_messages:8d}  messages whose channel record was lost"
            )
        if self.damage is not None:
            out.append(
                f"  lost: {self.damage.kind} at byte {self.damage.offset}: {self.damage.what}"
            )
        else:
            out.append("  the file ends with its footer (the summary was rebuilt)")
        return out


def recover(
    source: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    validate_crcs: bool = True,
) -> RecoverReport:
    """Write every complete message of ``source`` into a new indexed bag ``output``.

    The output has the same profile, schemas, channels (with their QoS and type hash),
    metadata records and writer library; its ``rosbag2`` record is written anew for what was
    kept (naming ``output``). Chunks that fail their CRC (unless ``validate_crcs`` is False)
    or do not decompress are left out; reading stops at the first record cut by the end of
    the file or unparseable.

    Raises:
        BagError: ``source`` is not a ros2 MCAP file, or ``output`` cannot be written.
    """
    source, output = Path(source), Path(output)
    if not source.is_file():
        raise BagError(f"{source}: no such file")
    if source.resolve() == output.resolve():
        raise BagError(f"{output}: is the file being recovered; choose another output")
    report = RecoverReport(source, output)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: list[Metadata] = []
    writer: BagWriter | None = None
    pending_index = False

    def open_writer(header: Header) -> BagWriter:
        if header.profile != PROFILE:
            raise BagError(f"{source}: MCAP profile is {header.profile!r}, not {PROFILE!r}")
        return BagWriter(output, overwrite=overwrite, library=header.library or "bagrecover")

    def take(rec: Any) -> None:
        nonlocal writer
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None or writer is None:
                report.unknown_channel_messages += 1
                return
            if not writer.has_topic(ch.topic):
                schema = schemas.get(ch.schema_id)
                if schema is None:
                    report.unknown_channel_messages += 1
                    return
                writer.add_topic(
                    ch.topic,
                    schema.name,
                    qos_profiles_from_yaml(ch.metadata.get("offered_qos_profiles", "")),
                    definition=schema.data.decode("utf-8", "replace"),
                    topic_type_hash=ch.metadata.get("topic_type_hash", ""),
                )
            writer.write(ch.topic, rec.data, rec.log_time, rec.publish_time)
            report.kept[ch.topic] = report.kept.get(ch.topic, 0) + 1
            if not report.kept_start_ns or rec.log_time < report.kept_start_ns:
                report.kept_start_ns = rec.log_time
            report.kept_end_ns = max(report.kept_end_ns, rec.log_time)

    try:
        for ev in scan(source, validate_crcs=validate_crcs):
            if ev.end:
                report.damage = ev.damage
                break
            rec = ev.record
            if ev.bad_chunk:
                report.bad_chunks.append(f"{ev.bad_chunk} (byte {ev.offset})")
                pending_index = True
                continue
            if isinstance(rec, MessageIndex):
                if pending_index:  # the index of the chunk just skipped: count its loss
                    ch = channels.get(rec.channel_id)
                    topic = ch.topic if ch else f"channel {rec.channel_id}"
                    report.lost[topic] = report.lost.get(topic, 0) + len(rec.records)
                continue
            pending_index = False
            if isinstance(rec, Header):
                writer = open_writer(rec)
            elif isinstance(rec, Chunk):
                for inner in ev.inner:
                    take(inner)
            elif isinstance(rec, Metadata):
                metadata.append(rec)
            elif isinstance(rec, (Schema, Channel, Message)):
                take(rec)
            elif isinstance(rec, Footer):
                break
        if writer is None:
            damage = report.damage or Damage("corrupt", 0, "no header record")
            raise damage.error(source)
        for md in metadata:
            if md.name != "rosbag2":  # written anew by close() for what was kept
                writer.add_metadata(md.name, dict(md.metadata))
        for ch in channels.values():  # channels without a kept message: still in the bag
            schema = schemas.get(ch.schema_id)
            if schema is not None and not writer.has_topic(ch.topic):
                writer.add_topic(
                    ch.topic,
                    schema.name,
                    qos_profiles_from_yaml(ch.metadata.get("offered_qos_profiles", "")),
                    definition=schema.data.decode("utf-8", "replace"),
                    topic_type_hash=ch.metadata.get("topic_type_hash", ""),
                )
        writer.add_metadata("bagrecover", _report_metadata(report))
        writer.close()
    except BaseException:
        if writer is not None and not writer.closed:
            writer.close()
            output.unlink(missing_ok=True)
        raise
    return report


def _report_metadata(report: RecoverReport) -> dict[str, str]:
    return {
        "source": str(report.source),
        "kept": "\n".join(f"{t}: {n}" for t, n in sorted(report.kept.items())),
        "lost_in_corrupt_chunks": "\n".join(f"{t}: {n}" for t, n in sorted(report.lost.items())),
        "bad_chunks": "\n".join(report.bad_chunks),
        "end": (
            f"{report.damage.kind} at byte {report.damage.offset}: {report.damage.what}"
            if report.damage
            else "footer"
        ),
    }
