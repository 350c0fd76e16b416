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

The code: :mod:`cdpr_tools.bag_format` (constants, errors, definitions, type hashes, QoS
YAML), :mod:`cdpr_tools.bag_writer`, :mod:`cdpr_tools.bag_reader` and
:mod:`cdpr_tools.bag_recover` (diagnosis and recovery of truncated or corrupt files); this
module is their public face (import from here).
"""

from __future__ import annotations

from cdpr_tools.bag_format import (
    BAG_METADATA_VERSION,
    DEFAULT_QOS,
    PROFILE,
    BagCorruptError,
    BagError,
    BagTruncatedError,
    DefinitionNotFoundError,
    message_definition,
    normalize_type_name,
    qos_from_dict,
    qos_profiles_from_yaml,
    qos_profiles_to_yaml,
    qos_to_dict,
    type_hash,
)
from cdpr_tools.bag_reader import BagMessage, BagReader, TopicInfo
from cdpr_tools.bag_recover import Damage, RecoverReport, diagnose, recover, recover_hint
from cdpr_tools.bag_writer import BagWriter

__all__ = [
    "BAG_METADATA_VERSION",
    "DEFAULT_QOS",
    "PROFILE",
    "BagCorruptError",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagTruncatedError",
    "BagWriter",
    "Damage",
    "DefinitionNotFoundError",
    "RecoverReport",
    "TopicInfo",
    "diagnose",
    "message_definition",
    "normalize_type_name",
    "qos_from_dict",
    "qos_profiles_from_yaml",
    "qos_profiles_to_yaml",
    "qos_to_dict",
    "recover",
    "recover_hint",
    "type_hash",
]
