"""Issue #18: config/foxglove/cdpr.json against Foxglove's layout format and our messages.

No Foxglove app here, so the layout is checked against what Foxglove reads (docs/cli.md
names the sources: the open-source Foxglove Studio code, as kept by its fork Lichtblick, and
Foxglove's message path docs):

- the layout file: ``configById``, ``layout`` (a react-mosaic tree of panel ids
  ``<type>!<id>``), ``globalVariables``, ``playbackConfig``, ``userNodes``;
- each panel's config keys and enumerated values against that panel's config type
  (PlotConfig, StateTransitionConfig, DiagnosticSummaryConfig, DiagnosticStatusConfig,
  RendererConfig of the 3D panel); a panel title is ``foxglovePanelTitle``;
- every message path (``/topic.field[i].field``) resolves, field by field, through the
  .msg definitions (msg_defs/msg/ for cdpr_msgs, the installed std packages for the rest) of
  the type our topic table gives that topic, and ends on a value the panel can show: a
  renamed or retyped field fails here;
- and against the committed demo bag: every path yields a value, the diagnostics the status
  panel selects are published, the 3D panel follows the frame the markers are drawn in.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

pytest.importorskip("cdpr_msgs")

from ament_index_python.packages import get_package_share_directory

from cdpr_core.robot import load_robot, resolve_robot_file
from cdpr_ros_common import topics

ROOT = Path(__file__).resolve().parent.parent
LAYOUT = ROOT / "config" / "foxglove" / "cdpr.json"
SAMPLE_BAG = ROOT / "bags" / "sample_rescue_r2.mcap"
RESCUE = ROOT / "config" / "params" / "paper_r2_rescue.yaml"
TITLE = "foxglovePanelTitle"  # Foxglove's PANEL_TITLE_CONFIG_KEY (util/layout.ts)

# -- Foxglove's layout and panel config types (suite-base: context/CurrentLayoutContext,
# panels/Plot/utils/config.ts, panels/StateTransitions/types.ts, panels/DiagnosticSummary,
# panels/DiagnosticStatus/types.ts, panels/ThreeDeeRender/IRenderer.ts, camera.ts) ------------
LAYOUT_KEYS = {"configById", "layout", "globalVariables", "playbackConfig", "userNodes"}
TIMESTAMP_METHODS = {"receiveTime", "headerStamp"}
PLOT_KEYS = {
    "paths", "minXValue", "maxXValue", "minYValue", "maxYValue", "showLegend", "legendDisplay",
    "showPlotValuesInLegend", "showXAxisLabels", "showYAxisLabels", "isSynced", "xAxisVal",
    "xAxisPath", "xAxisLabel", "yAxisLabel", "followingViewWidth", "sidebarDimension",
    "showSidebar", "sidebarWidth", TITLE,
}  # fmt: skip
PLOT_PATH_KEYS = {"value", "enabled", "color", "label", "timestampMethod", "showLine", "lineSize"}
PLOT_ENUMS = {
    "xAxisVal": {"timestamp", "index", "custom", "currentCustom"},
    "legendDisplay": {"floating", "top", "left", "none"},
}
STATE_TRANSITIONS_KEYS = {
    "isSynced", "paths", "xAxisMaxValue", "xAxisMinValue", "xAxisRange", "xAxisLabel",
    "showPoints", TITLE,
}  # fmt: skip
STATE_PATH_KEYS = {"color", "value", "label", "enabled", "timestampMethod"}
DIAG_SUMMARY_KEYS = {
    "minLevel", "pinnedIds", "topicToRender", "hardwareIdFilter", "sortByLevel",
    "secondsUntilStale", TITLE,
}  # fmt: skip
DIAG_STATUS_KEYS = {
    "selectedHardwareId", "selectedName", "splitFraction", "topicToRender", "numericPrecision",
    "secondsUntilStale", TITLE,
}  # fmt: skip
RENDERER_KEYS = {
    "cameraState", "followTf", "followMode", "scene", "publish", "transforms", "topics",
    "layers", "imageMode", TITLE,
}  # fmt: skip
CAMERA_KEYS = {
    "distance", "perspective", "phi", "target", "targetOffset", "targetOrientation",
    "thetaOffset", "fovy", "near", "far",
}  # fmt: skip
SCENE_KEYS = {
    "enableStats", "backgroundColor", "labelScaleFactor", "ignoreColladaUpAxis", "meshUpAxis",
    "transforms", "syncCamera", "topicsVisible",
}  # fmt: skip
FOLLOW_MODES = {"follow-pose", "follow-position", "follow-none"}
POSE_LAYER_KEYS = {
    "visible", "frameLocked", "type", "axisScale", "arrowScale", "color", "showCovariance",
    "covarianceColor",
}  # fmt: skip
GRID_LAYER_KEYS = {
    "visible", "frameLocked", "label", "instanceId", "layerId", "order", "frameId", "size",
    "divisions", "lineWidth", "color", "position", "rotation",
}  # fmt: skip
PANEL_KEYS = {
    "Plot": PLOT_KEYS,
    "StateTransitions": STATE_TRANSITIONS_KEYS,
    "DiagnosticSummary": DIAG_SUMMARY_KEYS,
    "DiagnosticStatusPanel": DIAG_STATUS_KEYS,
    "3D": RENDERER_KEYS,
}
# what each 3D topic setting may be, by the message type on that topic
TOPIC_LAYER_KEYS = {
    "geometry_msgs/msg/PoseStamped": POSE_LAYER_KEYS,
    "visualization_msgs/msg/MarkerArray": {"visible", "frameLocked", "color", "namespaces"},
}

PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
}  # fmt: skip
NUMERIC = PRIMITIVES - {"string", "wstring"}


def layout() -> dict[str, Any]:
    return json.loads(LAYOUT.read_text())


def panel_type(panel_id: str) -> str:
    return panel_id.split("!", 1)[0]


# -- .msg definitions --------------------------------------------------------------------------
@dataclass(frozen=True)
class Field:
    name: str
    type: str  # "float64" or "pkg/Type"
    array: bool


def _msg_file(full_type: str) -> Path:
    pkg, _, name = (
        full_type.partition("/msg/") if "/msg/" in full_type else full_type.partition("/")
    )
    if pkg == "cdpr_msgs":
        return ROOT / "msg_defs" / "msg" / f"{name}.msg"
    return Path(get_package_share_directory(pkg)) / "msg" / f"{name}.msg"


def parse_msg(text: str, package: str) -> dict[str, Field]:
    """The fields of a .msg text (constants and comments left out)."""
    fields: dict[str, Field] = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        words = line.split()
        kind, name = words[0], words[1]
        if "=" in name or (len(words) > 2 and words[2].startswith("=")):
            continue  # a constant, not a field
        array = "[" in kind
        base = re.sub(r"\[.*\]$", "", kind)
        base = re.sub(r"<=\d+$", "", base)  # bounded string
        if base not in PRIMITIVES:
            if base == "Header":
                base = "std_msgs/Header"
            elif "/" not in base:
                base = f"{package}/{base}"
        fields[name] = Field(name, base, array)
    return fields


class Definitions:
    """Message definitions by 'pkg/Type', read from the .msg files (overridable in tests)."""

    def __init__(self, overrides: dict[str, str] | None = None) -> None:
        self.overrides = overrides or {}
        self._cache: dict[str, dict[str, Field]] = {}

    def fields(self, type_name: str) -> dict[str, Field]:
        key = type_name.replace("/msg/", "/")
        if key not in self._cache:
            pkg = key.split("/")[0]
            text = self.overrides.get(key)
            if text is None:
                text = _msg_file(key).read_text()
            self._cache[key] = parse_msg(text, pkg)
        return self._cache[key]


_PATH = re.compile(r"^(?P<topic>(/[A-Za-z_][A-Za-z0-9_]*)+)(?P<rest>(\.[A-Za-z_]\w*(\[\d+\])?)+)$")
_STEP = re.compile(r"\.([A-Za-z_]\w*)(?:\[(\d+)\])?")


def topic_types() -> dict[str, str]:
    return {t.name: t.type_name for t in vars(topics).values() if isinstance(t, topics.TopicSpec)}


def resolve(path: str, defs: Definitions) -> tuple[str, str, list[tuple[str, int | None]]]:
    """(topic, final primitive type, steps) of a message path, or AssertionError saying why.

    The subset of Foxglove's syntax the layout may use: a topic, then .field or
    .field[index] steps (no slices, filters or variables)."""
    m = _PATH.match(path)
    assert m, f"{path}: not /topic.field[i]... (the subset of message path syntax checked here)"
    topic = m["topic"]
    types_ = topic_types()
    assert topic in types_, f"{path}: {topic} is no topic of cdpr_ros_common.topics"
    current = types_[topic]
    steps = []
    for name, index in _STEP.findall(m["rest"]):
        assert "/" in current, f"{path}: .{name} on a {current}"
        fields = defs.fields(current)
        assert name in fields, f"{path}: {current} has no field {name!r} ({sorted(fields)})"
        f = fields[name]
        if index:
            assert f.array, f"{path}: {name} is not an array"
        else:
            assert not f.array, f"{path}: {name} is an array: give an index"
        steps.append((name, int(index) if index else None))
        current = f.type
    assert current in PRIMITIVES, f"{path}: ends on a {current}, not a value"
    return topic, current, steps


def is_reference_line(value: str) -> bool:
    """Foxglove's isReferenceLinePlotPathType: a number is a horizontal line, not a path."""
    try:
        float(value)
    except ValueError:
        return False
    return True


def message_paths(data: dict[str, Any]) -> list[tuple[str, str]]:
    """(panel id, path) of every message path the Plot and State Transitions panels read."""
    out = []
    for pid, cfg in data["configById"].items():
        if panel_type(pid) in ("Plot", "StateTransitions"):
            out += [(pid, p["value"]) for p in cfg["paths"] if not is_reference_line(p["value"])]
    return out


# -- the layout file ------------------------------------------------------------------------
def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) <= {"direction", "first", "second", "splitPercentage"}, node
    assert node["direction"] in ("row", "column")
    assert 0 <= node.get("splitPercentage", 50) <= 100
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_file_is_a_foxglove_layout() -> None:
    data = layout()
    assert set(data) <= LAYOUT_KEYS, set(data) - LAYOUT_KEYS
    assert {"configById", "layout", "globalVariables", "playbackConfig"} <= set(data)
    assert isinstance(data["playbackConfig"]["speed"], (int, float))
    leaves = _leaves(data["layout"])
    assert sorted(leaves) == sorted(data["configById"]), "panels in the tree != configs"
    assert len(set(leaves)) == len(leaves)


def test_every_panel_config_uses_its_panels_keys() -> None:
    for pid, cfg in layout()["configById"].items():
        kind = panel_type(pid)
        assert kind in PANEL_KEYS, f"{pid}: panel type {kind} is not checked here"
        assert set(cfg) <= PANEL_KEYS[kind], f"{pid}: unknown keys {set(cfg) - PANEL_KEYS[kind]}"
        if kind in ("Plot", "StateTransitions"):
            path_keys = PLOT_PATH_KEYS if kind == "Plot" else STATE_PATH_KEYS
            assert cfg["paths"], pid
            for p in cfg["paths"]:
                assert set(p) <= path_keys, f"{pid}: {set(p) - path_keys}"
                assert p["timestampMethod"] in TIMESTAMP_METHODS, p
        if kind == "Plot":
            for key, allowed in PLOT_ENUMS.items():
                assert cfg.get(key, next(iter(allowed))) in allowed, (pid, key)
        if kind.startswith("Diagnostic"):
            assert cfg["topicToRender"] == topics.DIAGNOSTICS.name


def test_3d_panel_settings() -> None:
    data = layout()
    (cfg,) = [c for pid, c in data["configById"].items() if panel_type(pid) == "3D"]
    assert set(cfg["cameraState"]) == CAMERA_KEYS
    assert set(cfg["scene"]) <= SCENE_KEYS
    assert cfg["followMode"] in FOLLOW_MODES
    types_ = topic_types()
    assert set(cfg["topics"]) == {topics.MARKERS.name, topics.PLATFORM_POSE.name}
    for name, settings in cfg["topics"].items():
        allowed = TOPIC_LAYER_KEYS[types_[name]]
        assert set(settings) <= allowed, f"{name}: {set(settings) - allowed}"
        if types_[name] == "geometry_msgs/msg/PoseStamped":
            assert settings.get("type", "axis") in ("axis", "arrow")
    for layer in cfg["layers"].values():
        assert layer["layerId"] == "foxglove.Grid"
        assert set(layer) <= GRID_LAYER_KEYS, set(layer) - GRID_LAYER_KEYS


def test_every_message_path_resolves_to_a_field_of_our_messages() -> None:
    defs = Definitions()
    data = layout()
    paths = message_paths(data)
    assert len(paths) >= 10
    m = load_robot(resolve_robot_file("paper_r2_frame")).m
    for pid, path in paths:
        _topic, final, steps = resolve(path, defs)
        if panel_type(pid) == "Plot":
            assert final in NUMERIC, f"{path}: a plot needs a number, not a {final}"
        for name, index in steps:
            if name in ("forces", "applied_forces", "cable_intact", "cable_active"):
                assert index is not None and index < m, f"{path}: the demo robot has {m} cables"


def test_force_plot_shows_every_cable_and_the_limits() -> None:
    data = layout()
    forces = data["configById"]["Plot!forces"]["paths"]
    cables = {p["value"] for p in forces if p["value"].startswith(topics.SETPOINT.name)}
    m = load_robot(resolve_robot_file("paper_r2_frame")).m
    assert cables == {f"{topics.SETPOINT.name}.forces[{i}]" for i in range(m)}
    lines = sorted(float(p["value"]) for p in forces if is_reference_line(p["value"]))
    force = yaml.safe_load(RESCUE.read_text())["cdpr_force_node"]["ros__parameters"]
    assert lines == [force["f_min"], force["f_max"]]


@pytest.mark.parametrize(
    "path",
    [
        "/cdpr/winch_setpoint.force[0]",  # renamed field
        "/cdpr/winch_setpoint.forces",  # an array without an index
        "/cdpr/winch_setpoint.method[0]",  # a scalar indexed
        "/cdpr/platform_state.pose.position",  # ends on a message
        "/cdpr/platform_state.pose.position.w",  # no such field in Point
        "/cdpr/platform_sate.step",  # no such topic
        "/cdpr/winch_setpoint.forces[0:2]",  # slices are outside the checked subset
    ],
)
def test_a_wrong_path_is_caught(path: str) -> None:
    with pytest.raises(AssertionError):
        resolve(path, Definitions())


def test_a_renamed_msg_field_breaks_the_layout() -> None:
    """The layout's paths are read through the .msg text: rename WinchSetpoint.forces (as a
    changed msg_defs/msg/WinchSetpoint.msg would) and they no longer resolve."""
    text = (ROOT / "msg_defs" / "msg" / "WinchSetpoint.msg").read_text()
    renamed = re.sub(r"^(float64\[\]\s+)forces\b", r"\1cable_forces", text, flags=re.M)
    assert renamed != text
    defs = Definitions({"cdpr_msgs/WinchSetpoint": renamed})
    broken = []
    for _pid, path in message_paths(layout()):
        try:
            resolve(path, defs)
        except AssertionError:
            broken.append(path)
    assert any(".forces[" in p for p in broken), broken


# -- against the recorded demo ---------------------------------------------------------------
def _value(msg: Any, steps: list[tuple[str, int | None]]) -> Any:
    for name, index in steps:
        msg = getattr(msg, name)
        if index is not None:
            msg = msg[index]
    return msg


def test_layout_shows_data_of_the_sample_bag() -> None:
    mcap_ros2 = pytest.importorskip("mcap_ros2.reader")
    defs = Definitions()
    data = layout()
    wanted: dict[str, list[tuple[str, list[tuple[str, int | None]]]]] = {}
    for _pid, path in message_paths(data):
        topic, _final, steps = resolve(path, defs)
        wanted.setdefault(topic, []).append((path, steps))
    seen: set[str] = set()
    statuses: set[tuple[str, str]] = set()
    frames: set[str] = set()
    names = [*wanted, topics.DIAGNOSTICS.name, topics.MARKERS.name, topics.PLATFORM_POSE.name]
    for m in mcap_ros2.read_ros2_messages(str(SAMPLE_BAG), topics=names):
        topic, msg = m.channel.topic, m.ros_msg
        for path, steps in wanted.get(topic, []):
            value = _value(msg, steps)
            if isinstance(value, str) or math.isfinite(float(value)):
                seen.add(path)
        if topic == topics.DIAGNOSTICS.name:
            statuses |= {(s.hardware_id, s.name) for s in msg.status}
        elif topic == topics.MARKERS.name:
            frames |= {mk.header.frame_id for mk in msg.markers}
        elif topic == topics.PLATFORM_POSE.name:
            frames.add(msg.header.frame_id)
    missing = {p for paths in wanted.values() for p, _ in paths} - seen
    assert not missing, f"no value in the sample bag for {missing}"
    for pid, cfg in data["configById"].items():
        if panel_type(pid) == "DiagnosticStatusPanel":
            pick = (cfg["selectedHardwareId"], cfg["selectedName"])
            assert pick in statuses, f"{pid} selects {pick}; published: {statuses}"
        if panel_type(pid) == "3D":
            assert frames == {cfg["followTf"]}, frames
