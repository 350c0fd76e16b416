"""``whatif``'s input: the recorded run (:func:`load_recording`) and the parameters
(:func:`parse_overrides`, :func:`check_values`, the force node's own validation).

The rules are in :mod:`cdpr_tools.whatif`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from cdpr_core.distribution import Producer
from cdpr_core.errors import CdprError, ConfigError
from cdpr_core.robot import RobotModel, load_robot, resolve_robot_file
from cdpr_force_node.node import check_values as node_check_values
from cdpr_force_node.node import pose_from_state as node_pose_from_state
from cdpr_force_node.params import FORCE_PARAMS, ForceParams, robot_defaults
from cdpr_ros_common import topics
from cdpr_tools.bag import BagError, BagReader

__all__ = [
    "FORCE_NODE",
    "Cycle",
    "ParamChange",
    "Recording",
    "WhatIfError",
    "check_values",
    "load_recording",
    "parse_overrides",
    "pose_from_state",
]

FloatArray = NDArray[np.float64]
FORCE_NODE = "/cdpr_force_node"


class WhatIfError(ValueError):
    """The bag or the command line cannot be used (the message says why)."""


# ---------------------------------------------------------------------------- the recording
@dataclass
class Cycle:
    """One recorded setpoint (times in ns since the epoch)."""

    cycle: int
    stamp_ns: int  # header stamp: the force node's wall clock after the computation
    state_ns: int  # stamp of the PlatformState it used (0: none yet)
    log_ns: int  # when the recorder received it
    forces: FloatArray
    active: NDArray[np.bool_]
    method: int
    desired: FloatArray
    residual_norm: float
    held: bool  # safe hold with w = 0: stale state, no state, or an error before compute


@dataclass(frozen=True)
class ParamChange:
    """Accepted parameter change(s) of the force node, from one /parameter_events message."""

    stamp_ns: int  # the node's clock when it accepted the change
    log_ns: int
    values: dict[str, Any]


@dataclass
class Recording:
    path: Path
    robot: RobotModel
    initial: dict[str, Any]
    initial_source: str
    cycles: list[Cycle]
    states: dict[int, tuple[FloatArray, FloatArray, tuple[bool, ...]]]
    changes: list[ParamChange]
    t0_ns: int  # release of the platform (the run_analysis time origin)
    state_msgs: list[Any] = field(default_factory=list)  # raw BagMessages, re-written as is
    other_msgs: list[Any] = field(default_factory=list)  # cable breaks, parameter events
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    qos: dict[str, list[Any]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def pose_from_state(msg: Any, robot: RobotModel) -> tuple[FloatArray, FloatArray] | None:
    """(x, x_dot) of a PlatformState exactly as the force node reads it, or None where the
    node would drop the message."""
    try:
        return node_pose_from_state(msg, robot)
    except CdprError:
        return None


def _specs() -> dict[str, Any]:
    return {s.name: s for s in FORCE_PARAMS()}


def _node_section(data: Any, node: str) -> dict[str, Any]:
    """The parameters of ``node`` in a params YAML (ros__parameters layout) or a flat mapping."""
    if not isinstance(data, Mapping):
        raise WhatIfError("a params file must be a mapping")
    name = node.lstrip("/")
    out: dict[str, Any] = {}
    for key in ("/**", name, "/" + name):
        sec = data.get(key)
        if isinstance(sec, Mapping) and isinstance(sec.get("ros__parameters"), Mapping):
            out.update(sec["ros__parameters"])
    if not out and not any(isinstance(v, Mapping) for v in data.values()):
        out = dict(data)  # flat: name: value
    return out


def _param_event_values(msg: Any) -> dict[str, Any]:
    from rclpy.parameter import parameter_value_to_python

    values = {}
    for p in [*msg.new_parameters, *msg.changed_parameters]:
        v = parameter_value_to_python(p.value)
        values[p.name] = list(v) if hasattr(v, "tolist") or isinstance(v, tuple | list) else v
    return values


def load_recording(
    path: str | Path,
    *,
    initial_params: Mapping[str, Any] | None = None,
    node: str = FORCE_NODE,
    validate_crcs: bool = True,
) -> Recording:
    """Read setpoints, states, parameter events and the starting parameters of a bag.

    Raises WhatIfError when the bag has no setpoints or no starting parameters, or is
    truncated or corrupt (a chunk CRC is checked unless ``validate_crcs`` is False).
    """
    from rcl_interfaces.msg import ParameterEvent
    from rclpy.serialization import deserialize_message

    from cdpr_msgs.msg import PlatformState, WinchSetpoint

    path = Path(path)
    try:
        reader = BagReader(path, validate_crcs=validate_crcs)
    except BagError as err:
        raise WhatIfError(str(err)) from err
    notes: list[str] = []
    run = reader.metadata.get("cdpr_run", {})
    recorded = yaml.safe_load(run.get("parameters", "") or "{}") or {}
    start = dict(recorded.get(node, {}))
    source = "cdpr_run metadata" if start else ""
    if initial_params:
        start.update(initial_params)
        source = (source + " + " if source else "") + "--initial-params"
    if not start:
        missing = run.get("parameter_nodes_missing", "").replace("\n", "; ")
        raise WhatIfError(
            f"{path}: no recorded parameters of {node} (cdpr_run says: {missing or 'nothing'});"
            " pass --initial-params FILE (e.g. the params YAML the run used)"
        )
    robot = load_robot(resolve_robot_file(str(start.get("robot_file", ""))))
    specs = _specs()
    initial = {s.name: s.default for s in specs.values()}
    initial.update(robot_defaults(robot))
    initial.update({k: v for k, v in start.items() if k in specs})

    cycles: list[Cycle] = []
    states: dict[int, tuple[FloatArray, FloatArray, tuple[bool, ...]]] = {}
    changes: list[ParamChange] = []
    state_msgs, other_msgs, applied = [], [], []
    wanted = [
        topics.SETPOINT.name,
        topics.STATE.name,
        topics.CABLE_BREAK.name,
        topics.PARAMETER_EVENTS.name,
    ]
    try:
        for m in reader.messages(wanted):
            if m.topic == topics.SETPOINT.name:
                s = deserialize_message(m.data, WinchSetpoint)
                w = np.array(s.desired_wrench)
                held = s.method == Producer.SAFE_HOLD and not np.any(w)
                cycles.append(
                    Cycle(
                        int(s.cycle),
                        _ns(s.header.stamp),
                        _ns(s.state_stamp),
                        m.log_time_ns,
                        np.array(s.forces),
                        np.array(s.cable_active, dtype=bool),
                        int(s.method),
                        w,
                        float(s.residual_norm),
                        bool(held),
                    )
                )
            elif m.topic == topics.STATE.name:
                st = deserialize_message(m.data, PlatformState)
                pose = pose_from_state(st, robot)
                if pose is not None:
                    states[_ns(st.header.stamp)] = (*pose, tuple(st.cable_intact))
                state_msgs.append(m)
                applied.append((_ns(st.header.stamp), float(np.sum(st.applied_forces))))
            else:
                other_msgs.append(m)
                if m.topic == topics.PARAMETER_EVENTS.name:
                    ev = deserialize_message(m.data, ParameterEvent)
                    vals = {k: v for k, v in _param_event_values(ev).items() if k in specs}
                    if ev.node == node and vals:
                        changes.append(ParamChange(_ns(ev.stamp), m.log_time_ns, vals))
    except BagError as err:
        raise WhatIfError(str(err)) from err
    qos = {name: info.qos for name, info in reader.topics.items()}
    metadata = reader.metadata
    reader.close()
    if not cycles:
        raise WhatIfError(f"{path}: no messages on {topics.SETPOINT.name}")
    cycles.sort(key=lambda c: c.cycle)
    changes.sort(key=lambda c: c.stamp_ns)
    gaps = int(np.sum(np.diff([c.cycle for c in cycles]) > 1))
    if gaps:
        notes.append(f"{gaps} gap(s) in the recorded cycle numbers (setpoints the recorder lost)")
    moving = [i for i, (_, f) in enumerate(applied) if f > 0]
    if applied:
        t0 = applied[max(moving[0] - 1, 0) if moving else 0][0]
    else:
        t0 = cycles[0].stamp_ns
    return Recording(
        path,
        robot,
        initial,
        source,
        cycles,
        states,
        changes,
        t0,
        state_msgs,
        other_msgs,
        metadata,
        qos,
        notes,
    )


# ------------------------------------------------------------------------------ parameters
def parse_overrides(
    pairs: Sequence[str] = (),
    params_file: str | Path | None = None,
    node: str = FORCE_NODE,
    *,
    initial: bool = False,
) -> dict[str, Any]:
    """Override values from ``--params-file`` then ``-p name:=value`` (YAML-typed values).

    ``initial``: the values are starting parameters (--initial-params): read-only ones such
    as robot_file are allowed, names of other nodes' parameters are ignored.

    Raises WhatIfError for an unknown or read-only parameter or a malformed pair.
    """
    specs = _specs()
    out: dict[str, Any] = {}
    if params_file:
        try:
            data = yaml.safe_load(Path(params_file).read_text())
        except (OSError, yaml.YAMLError) as err:
            raise WhatIfError(f"{params_file}: {err}") from err
        out.update(_node_section(data, node))
    for pair in pairs:
        name, sep, text = pair.partition(":=")
        if not sep or not name:
            raise WhatIfError(f"-p needs name:=value, got {pair!r}")
        out[name.strip()] = yaml.safe_load(text) if text.strip() else ""
    for name, value in list(out.items()):
        spec = specs.get(name)
        if spec is None and initial:
            del out[name]
            continue
        if spec is None:
            raise WhatIfError(f"unknown force-node parameter {name!r}; known: {sorted(specs)}")
        if spec.read_only and initial:
            pass
        elif spec.read_only and name != "robot_file":
            raise WhatIfError(f"{name} is read-only on the node (it does not change a cycle)")
        elif name == "robot_file":
            raise WhatIfError(
                "robot_file cannot be overridden: the recorded states are of the recorded robot"
            )
        if spec.type == "double" and isinstance(value, int) and not isinstance(value, bool):
            out[name] = float(value)
        if spec.type == "double_array" and isinstance(value, list):
            out[name] = [float(v) for v in value]
    return out


def check_values(values: Mapping[str, Any], robot: RobotModel) -> ForceParams:
    """The node's on-set validation of a full parameter set; returns its ForceParams.

    Raises ConfigError with the node's reason (mirror of ForceNode._on_set).
    """
    reason = node_check_values(dict(values), robot, _specs())
    if reason:
        raise ConfigError(reason)
    return ForceParams.from_values(dict(values))
