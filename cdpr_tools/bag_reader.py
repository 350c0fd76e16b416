"""Reading rosbag2 MCAP bags: :class:`BagReader`, :class:`BagMessage`, :class:`TopicInfo`
(see :mod:`cdpr_tools.bag`)."""

from __future__ import annotations

import heapq
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

import yaml
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema
from mcap.stream_reader import CRCValidationError
from mcap.summary import Summary
from rclpy.qos import QoSProfile

from cdpr_tools.bag_format import (
    MCAP_MAGIC,
    MESSAGE_ENCODING,
    PROFILE,
    SCHEMA_ENCODING,
    BagCorruptError,
    BagError,
    BagTruncatedError,
    qos_profiles_from_yaml,
)
from cdpr_tools.bag_recover import Damage, diagnose, recover_hint

__all__ = ["BagMessage", "BagReader", "TopicInfo"]


class BagMessage(NamedTuple):
    """One recorded message; unpacks as (topic, type_name, qos, data, log_time, publish_time)."""

    topic: str
    type_name: str
    qos: list[QoSProfile]
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass
class TopicInfo:
    """A topic of a bag: type, offered QoS profiles, message count, hash and definition."""

    name: str
    type_name: str
    qos: list[QoSProfile]
    message_count: int = 0
    type_hash: str = ""
    definition: str = ""
    schema_encoding: str = SCHEMA_ENCODING


@dataclass
class _OpenFile:
    path: Path
    file: IO[bytes]
    reader: SeekingReader
    summary: Summary
    channels: dict[int, Channel] = field(default_factory=dict)


class BagReader:
    """Read a rosbag2 MCAP bag: a bare ``.mcap`` file or a rosbag2 directory.

    Opening checks everything that would otherwise fail half-way: the file exists, starts and
    ends with the MCAP magic, has profile ``ros2``, ``cdr`` channels and a summary section (a
    file whose writer was killed has none). A file without its end is scanned to say where it
    is cut or corrupt (:class:`BagTruncatedError`, :class:`BagCorruptError`; the message names
    ``bagrecover``). :meth:`verify` checks every chunk before reading.

    Args:
        path: ``.mcap`` file, or a directory with ``metadata.yaml`` (or a single ``.mcap``).
        validate_crcs: check chunk CRCs while reading (default; False skips the check).

    Raises:
        BagError: missing, truncated, corrupt, not MCAP, not profile ros2, or not CDR.
    """

    def __init__(self, path: str | os.PathLike[str], *, validate_crcs: bool = True) -> None:
        self.path = Path(path)
        self._validate_crcs = validate_crcs
        self._files: list[_OpenFile] = []
        self.topics: dict[str, TopicInfo] = {}
        self.metadata_records: list[tuple[str, dict[str, str]]] = []
        self.bag_metadata: dict[str, Any] = {}
        try:
            for file_path in self._storage_files():
                self._open_file(file_path)
        except BaseException:
            self.close()
            raise
        self._qos_by_topic = {t.name: t.qos for t in self.topics.values()}

    # -- opening --------------------------------------------------------------------------
    def _storage_files(self) -> list[Path]:
        p = self.path
        if not p.exists():
            raise BagError(f"{p}: no such file or directory")
        if p.is_file():
            return [p]
        if not p.is_dir():
            raise BagError(f"{p}: not a regular file or directory")
        meta = p / "metadata.yaml"
        if meta.is_file():
            try:
                doc = yaml.safe_load(meta.read_text("utf-8"))
                info = doc["rosbag2_bagfile_information"]
                rel = [str(x) for x in info["relative_file_paths"]]
            except (yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError) as err:
                raise BagError(f"{meta}: not a rosbag2 metadata.yaml ({err!r})") from err
            storage = info.get("storage_identifier", "mcap")
            if storage != "mcap":
                raise BagError(f"{p}: storage {storage!r} is not supported (only mcap)")
            if info.get("compression_mode"):
                raise BagError(
                    f"{p}: rosbag2 file compression ({info.get('compression_format')}) "
                    "is not supported"
                )
            self.bag_metadata = info
            files = [p / r for r in rel]
            missing = [str(f) for f in files if not f.is_file()]
            if missing:
                raise BagError(f"{p}: files named in metadata.yaml are missing: {missing}")
            if not files:
                raise BagError(f"{meta}: names no storage files")
            return files
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise BagError(f"{p}: directory has neither metadata.yaml nor a .mcap file")
        return files

    def _open_file(self, path: Path) -> None:
        try:
            f = open(path, "rb")
        except OSError as err:
            raise BagError(f"{path}: cannot open: {err.strerror or err}") from err
        try:
            magic = f.read(len(MCAP_MAGIC))
            if magic != MCAP_MAGIC:
                what = "empty file" if not magic else f"bad magic {magic[:8]!r}"
                raise BagError(f"{path}: not an MCAP file ({what})")
            f.seek(-min(len(MCAP_MAGIC), path.stat().st_size), os.SEEK_END)
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise self._damage(path, "the file does not end with the MCAP magic")
            try:
                f.seek(0)
                reader = SeekingReader(f, validate_crcs=self._validate_crcs)
                header = reader.get_header()
            except (McapError, struct.error, EOFError, ValueError) as err:
                raise self._damage(path, f"unreadable MCAP header ({err})") from err
            if header.profile != PROFILE:
                raise BagError(
                    f"{path}: MCAP profile is {header.profile!r}, expected {PROFILE!r} "
                    "(not a ROS 2 bag)"
                )
            try:
                summary = reader.get_summary()
            except (McapError, struct.error, EOFError, ValueError, OSError) as err:
                raise self._damage(path, f"the summary section does not parse ({err})") from err
            if summary is None or summary.statistics is None:
                raise BagError(
                    f"{path}: MCAP has no summary section with statistics "
                    "(unfinished or truncated file)"
                )
            opened = _OpenFile(path, f, reader, summary, dict(summary.channels))
            self._index(opened)
            self._read_metadata_records(opened)
            self._files.append(opened)
        except BaseException:
            f.close()
            raise

    @staticmethod
    def _damage(path: Path, fallback: str) -> BagError:
        """What the file shows (a scan of its records), as the error to raise."""
        found = diagnose(path, validate_crcs=False)
        return (found or Damage("corrupt", 0, fallback)).error(path)

    def verify(self) -> None:
        """Read every chunk of every file (decompress, check the CRC unless the reader was
        opened with ``validate_crcs=False``) before any message is used.

        Raises:
            BagCorruptError, BagTruncatedError: the first damaged record, named.
        """
        for of in self._files:
            found = diagnose(of.path, validate_crcs=self._validate_crcs)
            if found is not None:
                raise found.error(of.path)

    def _index(self, of: _OpenFile) -> None:
        counts = of.summary.statistics.channel_message_counts if of.summary.statistics else {}
        for cid, ch in of.channels.items():
            if ch.message_encoding != MESSAGE_ENCODING:
                raise BagError(
                    f"{of.path}: channel {ch.topic} has message encoding "
                    f"{ch.message_encoding!r}, expected {MESSAGE_ENCODING!r}"
                )
            schema: Schema | None = of.summary.schemas.get(ch.schema_id)
            if schema is None:
                raise BagError(f"{of.path}: channel {ch.topic} has no schema (ros2 needs one)")
            try:
                qos = qos_profiles_from_yaml(ch.metadata.get("offered_qos_profiles", ""))
            except BagError as err:
                raise BagError(f"{of.path}: channel {ch.topic}: {err}") from err
            info = self.topics.get(ch.topic)
            if info is None:
                info = TopicInfo(
                    name=ch.topic,
                    type_name=schema.name,
                    qos=qos,
                    type_hash=ch.metadata.get("topic_type_hash", ""),
                    definition=schema.data.decode("utf-8", "replace"),
                    schema_encoding=schema.encoding,
                )
                self.topics[ch.topic] = info
            elif info.type_name != schema.name:
                raise BagError(
                    f"{of.path}: topic {ch.topic} has types {info.type_name} and {schema.name}"
                )
            info.message_count += counts.get(cid, 0)

    def _read_metadata_records(self, of: _OpenFile) -> None:
        try:
            for rec in of.reader.iter_metadata():
                data = dict(rec.metadata)
                self.metadata_records.append((rec.name, data))
                if rec.name == "rosbag2" and not self.bag_metadata:
                    try:
                        doc = yaml.safe_load(data.get("serialized_metadata", "") or "")
                    except yaml.YAMLError:
                        doc = None
                    if isinstance(doc, dict):
                        self.bag_metadata = doc
        except (McapError, struct.error, EOFError, ValueError) as err:
            raise BagError(f"{of.path}: unreadable metadata records ({err})") from err

    # -- summary --------------------------------------------------------------------------
    @property
    def files(self) -> list[Path]:
        """The storage files of the bag."""
        return [f.path for f in self._files]

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages per topic (from the summary statistics)."""
        return {name: t.message_count for name, t in self.topics.items()}

    @property
    def message_count(self) -> int:
        """Messages in the bag."""
        return sum(self.message_counts.values())

    @property
    def start_time_ns(self) -> int:
        """Earliest log time (ns since epoch); 0 for an empty bag."""
        times = [
            f.summary.statistics.message_start_time
            for f in self._files
            if f.summary.statistics and f.summary.statistics.message_count
        ]
        return min(times) if times else 0

    @property
    def end_time_ns(self) -> int:
        """Latest log time (ns since epoch); 0 for an empty bag."""
        times = [
            f.summary.statistics.message_end_time
            for f in self._files
            if f.summary.statistics and f.summary.statistics.message_count
        ]
        return max(times) if times else 0

    @property
    def uncompressed_size(self) -> int:
        """Bytes of all chunks after decompression (an upper bound of the payload bytes)."""
        return sum(c.uncompressed_size for f in self._files for c in f.summary.chunk_indexes)

    @property
    def duration_ns(self) -> int:
        """Latest minus earliest log time."""
        return self.end_time_ns - self.start_time_ns

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (the last record wins for a repeated name)."""
        return dict(self.metadata_records)

    # -- messages -------------------------------------------------------------------------
    def messages(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_time_ns: int | None = None,
        end_time_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Messages in log-time order, optionally only some topics and ``[start, end)``.

        Raises:
            BagError: a chunk is corrupt.
        """
        wanted = None if topics is None else [t for t in topics if t in self.topics]
        if wanted is not None and not wanted:
            return
        iters = [self._iter_file(f, wanted, start_time_ns, end_time_ns) for f in self._files]
        if len(iters) == 1:
            yield from iters[0]
        else:
            yield from heapq.merge(*iters, key=lambda m: m.log_time_ns)

    def _iter_file(
        self,
        of: _OpenFile,
        topics: list[str] | None,
        start: int | None,
        end: int | None,
    ) -> Iterator[BagMessage]:
        qos_by_topic = self._qos_by_topic
        types = {t.name: t.type_name for t in self.topics.values()}
        try:
            for _schema, channel, msg in of.reader.iter_messages(
                topics=topics, starting_at=start, ending_before=end, log_time_order=True
            ):
                name = channel.topic
                yield BagMessage(
                    name, types[name], qos_by_topic[name], msg.data, msg.log_time, msg.publish_time
                )
        except BagError:
            raise
        except CRCValidationError as err:
            chunk = err.record
            raise BagCorruptError(
                f"{of.path}: corrupt: the chunk with log times "
                f"{chunk.message_start_time / 1e9:.3f}..{chunk.message_end_time / 1e9:.3f} s: "
                f"CRC mismatch (stored {err.expected:#010x}, computed {err.actual:#010x}); "
                f"{recover_hint(of.path)}"
            ) from err
        except EOFError as err:
            raise BagTruncatedError(
                f"{of.path}: truncated: a record runs past the end of the file; "
                f"{recover_hint(of.path)}"
            ) from err
        except Exception as err:  # zstd, lz4, struct, mcap: bad bytes
            raise BagCorruptError(
                f"{of.path}: corrupt: a chunk does not decompress or parse "
                f"({type(err).__name__}: {err}); {recover_hint(of.path)}"
            ) from err

    def __iter__(self) -> Iterator[BagMessage]:
        return self.messages()

    def close(self) -> None:
        """Close the files."""
        for f in self._files:
            f.file.close()
        self._files = []

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
