"""The rosbag2 conventions of a bag, without the file I/O: the constants of the ``ros2``
MCAP profile, the bag errors, message definitions and RIHS01 type hashes from the installed
``share/<pkg>/msg`` files, and QoS profiles <-> rosbag2's ``offered_qos_profiles`` YAML.

Used by :mod:`cdpr_tools.bag_writer` and :mod:`cdpr_tools.bag_reader`; import the public
names from :mod:`cdpr_tools.bag`.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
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
    "BagCorruptError",
    "BagError",
    "BagTruncatedError",
    "DefinitionNotFoundError",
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


class BagTruncatedError(BagError):
    """The file ends before its footer: a record is cut (a writer that did not close it)."""


class BagCorruptError(BagError):
    """Bytes of the file are wrong: a CRC mismatch, a chunk that does not decompress, a
    record that does not parse."""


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
