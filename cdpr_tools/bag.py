"""Reading and writing rosbag2-compatible MCAP files without rosbag2.

The files this module writes are what ``ros2 bag record -s mcap`` (Jazzy) writes: profile
``ros2``, one ``ros2msg`` schema per type (the .msg text plus its dependencies, rosbag2's
``====``/``MSG:`` format), ``cdr`` channels whose metadata carries ``offered_qos_profiles``
(Jazzy string-enum YAML) and ``topic_type_hash`` (RIHS01), ZSTD chunks of 1 MiB, a summary
section with Statistics, and a ``rosbag2`` metadata record holding ``serialized_metadata``.

Sources: ros2/rosbag2@jazzy ``rosbag2_storage_mcap/src/mcap_storage.cpp``,
``rosbag2_cpp/.../local_message_definition_source.cpp``, ``rosbag2_storage/src/.../qos.cpp``,
``rosbag2_storage/include/rosbag2_storage/yaml.hpp``; the MCAP ros2 profile
(foxglove/mcap ``docs/specification/profiles/ros2.md``).

Only the library layer: no node, no executor. Payloads are CDR bytes as they travel on the
wire (``publisher.publish(bytes)`` / ``create_subscription(..., raw=True)``), never decoded here.

>>> from rclpy.qos import QoSProfile
>>> with BagWriter("/tmp/example.mcap", overwrite=True) as bag:  # doctest: +SKIP
...     bag.add_topic("/chatter", "std_msgs/msg/String", QoSProfile(depth=10))
...     bag.write("/chatter", cdr_bytes, log_time_ns=t, publish_time_ns=t)
>>> for m in BagReader("/tmp/example.mcap").messages():  # doctest: +SKIP
...     print(m.topic, m.log_time_ns, len(m.data))
"""

from __future__ import annotations

import heapq
import json
import os
import re
import struct
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

import yaml
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer
from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

__all__ = [
    "BAG_METADATA_VERSION",
    "DEFAULT_QOS",
    "PROFILE",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "DefinitionNotFoundError",
    "TopicInfo",
    "message_definition",
    "normalize_type_name",
    "qos_from_dict",
    "qos_profiles_from_yaml",
    "qos_profiles_to_yaml",
    "qos_to_dict",
    "type_hash",
]

PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
BAG_METADATA_VERSION = 9  # rosbag2 Jazzy
ROS_DISTRO = "jazzy"
MCAP_MAGIC = b"\x89MCAP0\r\n"
DELIMITER = "=" * 80 + "\n"
LIBRARY = "cdpr_tools.bag"
# What rosbag2 offers when a bag has no usable QoS for a topic (rclcpp default: keep_last 10).
DEFAULT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


class BagError(ValueError):
    """A bag cannot be opened, read or written; the message names the file and the problem."""


class DefinitionNotFoundError(BagError, LookupError):
    """No installed .msg file for a type (or one of its field types)."""


# --------------------------------------------------------------------------------------------
# Message definitions and type hashes from the installed share/<pkg>/msg files
# --------------------------------------------------------------------------------------------

_TYPE_RE = re.compile(
    r"^([A-Za-z][A-Za-z0-9_]*)/(?:([A-Za-z][A-Za-z0-9_]*)/)?([A-Za-z][A-Za-z0-9_]*)$"
)
# rosbag2's MSG_FIELD_TYPE_REGEX: the first word of a line is a field (or constant) type.
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)  # fmt: skip


def normalize_type_name(type_name: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``.

    Raises:
        BagError: the name is not of either form.

    >>> normalize_type_name("std_msgs/Header")
    'std_msgs/msg/Header'
    """
    m = _TYPE_RE.match(type_name)
    if not m:
        raise BagError(f"type name {type_name!r} is not of the form 'pkg/msg/Type'")
    pkg, ns, name = m.groups()
    return f"{pkg}/{ns or 'msg'}/{name}"


def _prefixes(prefixes: Sequence[str] | None) -> list[str]:
    if prefixes is not None:
        return list(prefixes)
    return [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]


def _find_interface_file(type_name: str, suffix: str, prefixes: Sequence[str] | None) -> Path:
    pkg, ns, name = normalize_type_name(type_name).split("/")
    searched = _prefixes(prefixes)
    for prefix in searched:
        candidate = Path(prefix, "share", pkg, ns, name + suffix)
        if candidate.is_file():
            return candidate
    raise DefinitionNotFoundError(
        f"no {ns}/{name}{suffix} of package {pkg!r} under share/ of AMENT_PREFIX_PATH "
        f"({os.pathsep.join(searched) or 'empty'}); is the package installed and sourced?"
    )


def _msg_dependencies(text: str, package: str) -> list[str]:
    """Field types of a .msg text as rosbag2 finds them, sorted (rosbag2 uses a std::set)."""
    deps: set[str] = set()
    for m in _FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVE_TYPES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


def message_definition(type_name: str, *, prefixes: Sequence[str] | None = None) -> str:
    """Complete ``ros2msg`` definition of a type, as rosbag2 stores it in a schema record.

    The type's own .msg text comes first; every type it uses (recursively, each once, depth
    first, in sorted order) follows after a line of 80 ``=`` and a line ``MSG: pkg/Type``
    (ros2/rosbag2 ``docs/message_definition_encoding.md``).

    Args:
        type_name: ``pkg/msg/Type`` (or ``pkg/Type``).
        prefixes: install prefixes to search; default: ``AMENT_PREFIX_PATH``.

    Raises:
        DefinitionNotFoundError: a .msg file is not installed.

    >>> print(message_definition("std_msgs/msg/Header"))  # doctest: +SKIP
    """
    seen: set[str] = set()
    cache: dict[str, str] = {}

    def load(name: str) -> str:
        if name not in cache:
            cache[name] = _find_interface_file(name, ".msg", prefixes).read_text("utf-8")
        return cache[name]

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"message definition of {type_name} nests too deeply")
        text = load(name)
        package = name.split("/", 1)[0]
        out = text
        for dep in _msg_dependencies(text, package):
            key = normalize_type_name(dep)
            if key in seen:
                continue
            seen.add(key)
            out += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(normalize_type_name(type_name), 50)


def type_hash(type_name: str, *, prefixes: Sequence[str] | None = None) -> str:
    """RIHS01 type hash from the installed ``share/<pkg>/msg/<Type>.json``, or ``''``.

    >>> type_hash("std_msgs/msg/Header")[:7]  # doctest: +SKIP
    'RIHS01_'
    """
    full = normalize_type_name(type_name)
    try:
        path = _find_interface_file(full, ".json", prefixes)
        doc = json.loads(path.read_text("utf-8"))
    except (DefinitionNotFoundError, OSError, ValueError):
        return ""
    for entry in doc.get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""


# --------------------------------------------------------------------------------------------
# QoS <-> rosbag2 YAML
# --------------------------------------------------------------------------------------------

_NS = 1_000_000_000
_INFINITE_NS = 0x7FFF_FFFF_FFFF_FFFF
# "Infinity" of older RMWs (rosbag2 qos.cpp): read back as infinite.
_FOXY_INFINITE = {
    (_INFINITE_NS // _NS, _INFINITE_NS % _NS),  # Cyclone DDS
    (0x7FFFFFFF, 0xFFFFFFFF),  # Fast DDS
    (0x7FFFFFFF, 0x7FFFFFFF),  # Connext
}


def _duration_to_dict(d: Duration) -> dict[str, int]:
    ns = d.nanoseconds
    return {"sec": ns // _NS, "nsec": ns % _NS}


def _duration_from_dict(d: Mapping[str, Any] | None) -> Duration:
    if not d:
        return Duration()
    sec, nsec = int(d.get("sec", 0)), int(d.get("nsec", 0))
    if (sec, nsec) in _FOXY_INFINITE:
        return Duration(nanoseconds=_INFINITE_NS)
    return Duration(nanoseconds=min(sec * _NS + nsec, _INFINITE_NS))


def _policy_name(policy: Any) -> str:
    return str(policy.name).lower()


def _policy_from(enum: Any, value: Any, what: str) -> Any:
    if isinstance(value, bool):
        raise BagError(f"QoS {what}: {value!r} is neither a policy name nor its number")
    if isinstance(value, int):
        try:
            return enum(value)
        except ValueError:
            return enum.UNKNOWN
    try:
        return enum[str(value).strip().upper()]
    except KeyError:
        return enum.UNKNOWN


def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """One QoS profile as rosbag2 (metadata version 9, Jazzy) writes it: string enums."""
    return {
        "history": _policy_name(qos.history),
        "depth": int(qos.depth),
        "reliability": _policy_name(qos.reliability),
        "durability": _policy_name(qos.durability),
        "deadline": _duration_to_dict(qos.deadline),
        "lifespan": _duration_to_dict(qos.lifespan),
        "liveliness": _policy_name(qos.liveliness),
        "liveliness_lease_duration": _duration_to_dict(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def qos_from_dict(d: Mapping[str, Any]) -> QoSProfile:
    """Inverse of :func:`qos_to_dict`; also reads the integer form of metadata version <= 8."""
    try:
        return QoSProfile(
            history=_policy_from(HistoryPolicy, d["history"], "history"),
            depth=int(d.get("depth", 0)),
            reliability=_policy_from(ReliabilityPolicy, d["reliability"], "reliability"),
            durability=_policy_from(DurabilityPolicy, d["durability"], "durability"),
            deadline=_duration_from_dict(d.get("deadline")),
            lifespan=_duration_from_dict(d.get("lifespan")),
            liveliness=_policy_from(LivelinessPolicy, d.get("liveliness", 0), "liveliness"),
            liveliness_lease_duration=_duration_from_dict(d.get("liveliness_lease_duration")),
            avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)),
        )
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise BagError(f"QoS profile {dict(d)!r} is not understood: {err}") from err


def qos_profiles_to_yaml(profiles: Iterable[QoSProfile]) -> str:
    """The ``offered_qos_profiles`` YAML text of an MCAP channel (``''`` for no profiles)."""
    items = [qos_to_dict(q) for q in profiles]
    if not items:
        return ""
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False).rstrip("\n")


def qos_profiles_from_yaml(text: str | Sequence[Mapping[str, Any]] | None) -> list[QoSProfile]:
    """Parse ``offered_qos_profiles`` (YAML text, or the list of metadata.yaml v9).

    Raises:
        BagError: not YAML, or not a list of QoS mappings.
    """
    if not text:
        return []
    if isinstance(text, str):
        try:
            items = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise BagError(f"offered_qos_profiles is not YAML: {err}") from err
    else:
        items = text
    if items is None:
        return []
    if not isinstance(items, list) or not all(isinstance(i, Mapping) for i in items):
        raise BagError(f"offered_qos_profiles is not a list of QoS profiles: {items!r}")
    return [qos_from_dict(i) for i in items]


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------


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

    Args:
        path: the ``.mcap`` file to create (its directory is created).
        chunk_size: chunk size in bytes (MCAP/rosbag2 default 1 MiB).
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


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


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

    Opening checks everything that would otherwise fail half-way: the file exists, starts with
    the MCAP magic, has profile ``ros2``, ``cdr`` channels and a summary section (a file whose
    writer was killed has none).

    Args:
        path: ``.mcap`` file, or a directory with ``metadata.yaml`` (or a single ``.mcap``).
        validate_crcs: check chunk CRCs while reading.

    Raises:
        BagError: missing, truncated, not MCAP, not profile ros2, or not CDR.
    """

    def __init__(self, path: str | os.PathLike[str], *, validate_crcs: bool = False) -> None:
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
            try:
                f.seek(0)
                reader = SeekingReader(f, validate_crcs=self._validate_crcs)
                header = reader.get_header()
            except (McapError, struct.error, EOFError, ValueError) as err:
                raise BagError(f"{path}: unreadable MCAP header ({err})") from err
            if header.profile != PROFILE:
                raise BagError(
                    f"{path}: MCAP profile is {header.profile!r}, expected {PROFILE!r} "
                    "(not a ROS 2 bag)"
                )
            try:
                summary = reader.get_summary()
            except (McapError, struct.error, EOFError, ValueError, OSError) as err:
                raise BagError(
                    f"{path}: truncated or unfinished MCAP (no valid footer/summary: {err}); "
                    "was the recorder killed before it closed the file?"
                ) from err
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
        except (McapError, struct.error, EOFError, ValueError, OSError) as err:
            raise BagError(
                f"{of.path}: corrupt message data ({type(err).__name__}: {err})"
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
