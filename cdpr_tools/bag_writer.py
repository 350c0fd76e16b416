"""Writing rosbag2-compatible MCAP files: :class:`BagWriter` (see :mod:`cdpr_tools.bag`)."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import yaml
from mcap.writer import CompressionType, Writer
from rclpy.qos import QoSProfile

from cdpr_tools.bag_format import (
    BAG_METADATA_VERSION,
    LIBRARY,
    MESSAGE_ENCODING,
    PROFILE,
    ROS_DISTRO,
    SCHEMA_ENCODING,
    BagError,
    message_definition,
    normalize_type_name,
    qos_profiles_to_yaml,
    qos_to_dict,
    type_hash,
)

__all__ = ["BagWriter"]


@dataclass
class _TopicState:
    name: str
    type_name: str
    qos: list[QoSProfile]
    type_hash: str
    channel_id: int
    count: int = 0


class BagWriter:
    """Write CDR payloads into one rosbag2-compatible MCAP file.

    Crash-bounded: the header is on disk when the constructor returns, a metadata record
    when :meth:`add_metadata` returns, and a topic's schema and channel with its first
    message (that message closes the chunk). A chunk closes at ``chunk_size`` bytes or when
    it holds ``chunk_duration`` of data (log time, or time since its first message arrived;
    :meth:`poll` closes it on time when no message comes), and is flushed to the OS, so a
    killed process loses at most the open chunk. ``fsync`` also syncs each chunk to the disk
    (power loss). What is on disk is a valid prefix for ``bagrecover``.

    Args:
        path: the ``.mcap`` file to create (its directory is created).
        chunk_size: chunk size in bytes (MCAP/rosbag2 default 1 MiB).
        chunk_duration: longest span of one chunk in seconds (0: by size only).
        fsync: ``os.fsync`` after each chunk and metadata record.
        compression: ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
        overwrite: replace an existing file instead of raising.
        library: the writer name stored in the MCAP header.

    Raises:
        BagError: the file exists (without ``overwrite``) or cannot be created.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = 1024 * 1024,
        chunk_duration: float = 0.2,
        fsync: bool = False,
        compression: str = "zstd",
        overwrite: bool = False,
        library: str = LIBRARY,
    ) -> None:
        self.path = Path(path)
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
        kinds["none"] = CompressionType.NONE
        if compression not in kinds:
            raise BagError(f"{self.path}: unknown compression {compression!r} (zstd, lz4, none)")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[bytes] = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError as err:
            raise BagError(f"{self.path}: file exists (pass overwrite=True)") from err
        except OSError as err:
            raise BagError(f"{self.path}: cannot create: {err.strerror or err}") from err
        self._writer = Writer(
            self._file, chunk_size=chunk_size, compression=kinds[compression], enable_crcs=True
        )
        self._writer.start(profile=PROFILE, library=library)
        self._fsync = fsync
        self._chunk_ns = max(0, int(chunk_duration * 1e9))
        self._chunk_first_log = 0  # log time of the open chunk's first message
        self._chunk_opened = 0  # monotonic ns when it arrived; 0: no open chunk
        self.chunks_flushed = 0
        self._sync()
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _TopicState] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._count = 0
        self._closed = False

    # -- topics ---------------------------------------------------------------------------
    def add_topic(
        self,
        name: str,
        type_name: str,
        qos: QoSProfile | Sequence[QoSProfile] | None = None,
        *,
        definition: str | None = None,
        topic_type_hash: str | None = None,
    ) -> int:
        """Register a topic (schema + channel); returns its MCAP channel id.

        Args:
            name: topic name, e.g. ``/cdpr/platform_state``.
            type_name: ``pkg/msg/Type``.
            qos: the offered QoS profile(s) of the topic's publishers (one or a list).
            definition: message definition text; default: built from the installed .msg files.
            topic_type_hash: RIHS01 hash; default: from the installed .json type description.

        Raises:
            BagError: the topic is already registered with another type, the type is unknown,
                or the writer is closed.
        """
        self._check_open()
        full_type = normalize_type_name(type_name)
        if name in self._topics:
            known = self._topics[name]
            if known.type_name != full_type:
                raise BagError(
                    f"{self.path}: topic {name} already has type {known.type_name}, not {full_type}"
                )
            return known.channel_id
        if qos is None:
            profiles: list[QoSProfile] = []
        elif isinstance(qos, QoSProfile):
            profiles = [qos]
        else:
            profiles = list(qos)
        schema_id = self._schemas.get(full_type)
        if schema_id is None:
            text = message_definition(full_type) if definition is None else definition
            schema_id = self._writer.register_schema(full_type, SCHEMA_ENCODING, text.encode())
            self._schemas[full_type] = schema_id
        digest = type_hash(full_type) if topic_type_hash is None else topic_type_hash
        channel_id = self._writer.register_channel(
            name,
            MESSAGE_ENCODING,
            schema_id,
            metadata={
                "offered_qos_profiles": qos_profiles_to_yaml(profiles),
                "topic_type_hash": digest,
            },
        )
        self._topics[name] = _TopicState(name, full_type, profiles, digest, channel_id)
        return channel_id

    def has_topic(self, name: str) -> bool:
        """True once :meth:`add_topic` registered ``name``."""
        return name in self._topics

    # -- messages -------------------------------------------------------------------------
    def write(
        self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Append one CDR payload (as received) on a registered topic.

        ``log_time_ns`` is the receive time, ``publish_time_ns`` the send time (both ns since
        the epoch); publish time defaults to the log time.

        Raises:
            BagError: unknown topic or closed writer.
        """
        try:
            state = self._topics[topic]
        except KeyError:
            raise BagError(f"{self.path}: topic {topic} was not added (add_topic first)") from None
        if self._closed:
            self._check_open()
        self._writer.add_message(
            state.channel_id,
            log_time_ns,
            data,
            log_time_ns if publish_time_ns is None else publish_time_ns,
        )
        if not self._chunk_opened:
            self._chunk_opened = time.monotonic_ns()
            self._chunk_first_log = log_time_ns
        if state.count == 0 or (
            self._chunk_ns and log_time_ns - self._chunk_first_log >= self._chunk_ns
        ):
            self.flush()  # a new topic's schema and channel go to disk at once
        else:
            self.poll()
        state.count += 1
        self._count += 1
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if self._end_ns is None or log_time_ns > self._end_ns:
            self._end_ns = log_time_ns

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add an MCAP metadata record (string keys and values); ``rosbag2`` is reserved."""
        self._check_open()
        if name == "rosbag2":
            raise BagError(f"{self.path}: metadata name 'rosbag2' is written by close()")
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise BagError(f"{self.path}: metadata {name!r} needs str keys and values: {bad}")
        self._writer.add_metadata(name, dict(data))
        self._sync()

    def poll(self, now_ns: int | None = None) -> bool:
        """Close and flush the open chunk when its first message came ``chunk_duration`` ago
        (``now_ns``: monotonic ns). Call it from a timer so that a quiet stream is written
        too. Returns True when it flushed."""
        if not self._chunk_opened or not self._chunk_ns or self._closed:
            return False
        now = time.monotonic_ns() if now_ns is None else now_ns
        if now - self._chunk_opened < self._chunk_ns:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Close the open chunk (if any) and write everything to the OS (and the disk with
        ``fsync``)."""
        self._check_open()
        if self._chunk_opened:
            self.chunks_flushed += 1
        self._chunk_opened = 0
        self._writer.flush()  # mcap >= 1.3: finishes the chunk, flushes the stream
        self._sync()

    def _sync(self) -> None:
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {t.name: t.count for t in self._topics.values()}

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._count

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    # -- closing --------------------------------------------------------------------------
    def serialized_metadata(self) -> str:
        """The rosbag2 ``BagMetadata`` YAML (version 9) of what was written so far."""
        start = self._start_ns or 0
        duration = (self._end_ns - start) if self._end_ns is not None else 0
        info = {
            "version": BAG_METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self._count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type_name,
                        "serialization_format": MESSAGE_ENCODING,
                        "offered_qos_profiles": [qos_to_dict(q) for q in t.qos],
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.path.name],
            "files": [
                {
                    "path": self.path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": self._count,
                }
            ],
            "custom_data": None,
            "ros_distro": ROS_DISTRO,
        }
        return yaml.safe_dump(info, sort_keys=False, default_flow_style=False)

    def close(self) -> None:
        """Write the ``rosbag2`` metadata record and the summary, and close the file.

        Idempotent; after it the file is complete even if the process dies.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.add_metadata(
                "rosbag2", {"serialized_metadata": self.serialized_metadata()}
            )
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path}: writer is closed")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
