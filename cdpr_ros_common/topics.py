"""Topic names and QoS profiles shared by every node and tool of the stack.

One table, so the nodes, the recorder and the replayer cannot disagree about a topic.
"""

from __future__ import annotations

from dataclasses import dataclass

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

__all__ = [
    "CABLE_BREAK",
    "DIAGNOSTICS",
    "EFFORT_COMMANDS",
    "EVENT_QOS",
    "FAST_STREAM_QOS",
    "JOINT_STATES",
    "LATCHED_QOS",
    "MARKERS",
    "PARAMETER_EVENTS",
    "PLATFORM_POSE",
    "POSE_ESTIMATE",
    "REALTIME_QOS",
    "REQUEST_BREAK",
    "SETPOINT",
    "STATE",
    "STREAM_QOS",
    "TOPICS",
    "TopicSpec",
]


def _reliable(depth: int, durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=durability,
    )


# Streams: reliable so a recorder sees every message, keep_last so no publisher blocks. A
# reliable reader that the OS stalls (a recorder on a busy CPU) is repaired from the
# writer's history, so the history is a time budget: 500 states are 0.5 s at 1 kHz.
STREAM_QOS = _reliable(500)
# The force node's setpoint and effort streams (2-2.5 kHz): 2000 samples, 0.8 s. Measured
# with a recorder stopped by SIGSTOP: with 500, 0.4 s lost 315 setpoints; with 2000, 0.6 s
# lost none of them. Not for the states: with a 2000-deep state writer too, bench/loop.py
# gave a latency p50 of 103-130 instead of 77-95 us and 23-36 instead of 21-23 us per cycle
# (6 runs; the cause is not traced). Beside two CPU hogs (bench/bag_load.py) a SCHED_FIFO
# recorder lost nothing with every writer at depth 5, 20, 100 or these; at normal priority
# it lost 82 % at these depths (its executor too slow: no depth covers that), so the
# recorder runs FIFO (rescue YAML) and the depths stay a budget for whole-process stalls.
FAST_STREAM_QOS = _reliable(2000)
# The real-time readers of a stream (the force node's states, the sim's setpoints) want the
# newest sample and nothing else: best effort, keep last 16. They match the reliable writers,
# but the writers' history never repairs them, so no stall (theirs, a recorder's, a slow
# `ros2 topic echo`'s) can feed them a backlog of old samples; a lost sample is replaced by
# the next one, 0.5-1 ms later. 16, not 1: a burst of stray old samples arriving after a fresh one
# must not push it out (the take keeps the newest by stamp, not by arrival). Until 0.3.2 a
# reliable reader (16 deep) of the 2000-deep setpoint writer could be fed setpoints ~1 s old
# for minutes (a limit cycle). The readers still judge freshness by content (stamps).
REALTIME_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=16,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
# Events a late joiner must still see (cable breaks).
LATCHED_QOS = _reliable(16, DurabilityPolicy.TRANSIENT_LOCAL)
# Events anyone may send, e.g. `ros2 topic pub --once` (reliable + volatile by default): a
# transient-local reader does not match a volatile writer ("offering incompatible QoS ...
# DURABILITY"), so input topics are read reliable + volatile.
EVENT_QOS = _reliable(16)


@dataclass(frozen=True)
class TopicSpec:
    name: str
    type_name: str  # "pkg/msg/Type"
    qos: QoSProfile


STATE = TopicSpec("/cdpr/platform_state", "cdpr_msgs/msg/PlatformState", STREAM_QOS)
CABLE_BREAK = TopicSpec("/cdpr/cable_break", "cdpr_msgs/msg/CableBreak", LATCHED_QOS)
REQUEST_BREAK = TopicSpec("/cdpr/request_break", "std_msgs/msg/UInt16", EVENT_QOS)
SETPOINT = TopicSpec("/cdpr/winch_setpoint", "cdpr_msgs/msg/WinchSetpoint", FAST_STREAM_QOS)
# ros2_control forward_command_controller convention: /<controller>/commands.
EFFORT_COMMANDS = TopicSpec(
    "/winch_effort_controller/commands", "std_msgs/msg/Float64MultiArray", FAST_STREAM_QOS
)
# ros2_control joint_state_broadcaster convention; the sim's cell interface publishes it,
# the force node reads it with state_source joint_states.
JOINT_STATES = TopicSpec("/joint_states", "sensor_msgs/msg/JointState", STREAM_QOS)
# The force node's forward-kinematics pose (state_source joint_states), one per joint state.
POSE_ESTIMATE = TopicSpec("/cdpr/pose_estimate", "cdpr_msgs/msg/PoseEstimate", STREAM_QOS)
DIAGNOSTICS = TopicSpec("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", STREAM_QOS)
PARAMETER_EVENTS = TopicSpec(
    "/parameter_events",
    "rcl_interfaces/msg/ParameterEvent",
    QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1000,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    ),
)

# The display stream (cdpr_viz_node, ~30 Hz): RViz, Foxglove, the recorder.
MARKERS = TopicSpec("/cdpr/markers", "visualization_msgs/msg/MarkerArray", _reliable(10))
PLATFORM_POSE = TopicSpec("/cdpr/platform_pose", "geometry_msgs/msg/PoseStamped", _reliable(10))

TOPICS: tuple[TopicSpec, ...] = (
    STATE,
    CABLE_BREAK,
    REQUEST_BREAK,
    SETPOINT,
    EFFORT_COMMANDS,
    DIAGNOSTICS,
    PARAMETER_EVENTS,
    MARKERS,
    PLATFORM_POSE,
    JOINT_STATES,
    POSE_ESTIMATE,
)
