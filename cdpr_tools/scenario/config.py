"""Scenario files (``config/scenarios/*.yaml``) for the DDS-free scenario runner.

A scenario file has these keys (SI units; only ``robot``, ``start`` and ``goal`` are
required)::

    name: r1_rescue                    # default: the file name without .yaml
    description: free text
    robot: config/robots/paper_r1_frame.yaml   # relative to the scenario file, the
                                       # working directory or the repository root
    limits: {f_min: 5.0, f_max: 150.0} # optional override of the robot's limits [N]
    start: {pose: [0.35, 0.5], velocity: [0.0, 0.0]}   # velocity optional (rest)
    goal: [0.65, 0.5]                  # goal pose x_f (origin of the potential field)
    break: {time: 0.0, cable: 1}       # or a list of such mappings, or null (no break)
    method: auto                       # auto | auto_qp | nearest_corner | slack_qp
    feasible_method: puncture          # puncture | improved_closed_form
    p: 20                              # nearest-corner exponent (eq. 12)
    max_force_rate: 3000               # force-rate limit [N/s] (step: rate * dt); 0: off
    blend_margin: 10                   # WFW blend band [N] (cdpr_core/transfer.py); 0: off
    exact_fallback: true               # exact LP feasibility test when puncture misses
    gains: {zeta: 400, rho0: 0.2, Dp: 110}   # eq. 14/15 (+ zeta_rot, rho0_rot, Dp_rot)
    qp: {D1: 1.0, D2: 0.001}           # slack-QP weights (eq. 10)
    duration: 1.0                      # simulated time [s]
    dt: 0.001                          # Euler-Cromer step [s]
    command_delay: 1                   # steps between computing forces and applying them
    goal_tolerance: {position: 0.005, speed: 0.05}   # defines t_end [m, m/s]
    sweep: {p: [4, 8, 10]}             # default values of ``scenario sweep``
    workspace: {grid: [41, 41], box: [[0, 1], [0, 1]], pose: [..]}   # static workspace map
    timing: {repeats: 5}               # ``scenario timing``
    paper: {...}                       # free mapping: the paper's numbers, for reports

Unknown keys, wrong sizes and a missing or unreadable robot raise
:class:`cdpr_core.errors.ConfigError` with the offending key in the message.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr_core.distribution import FeasibleMethod, Method
from cdpr_core.errors import ConfigError
from cdpr_core.robot import RobotModel, load_robot, read_yaml
from cdpr_core.transfer import BLEND_MARGIN, MAX_FORCE_RATE
from cdpr_core.wrench import FieldGains

__all__ = [
    "REPO_ROOT",
    "CableBreakEvent",
    "Scenario",
    "load_scenario",
    "scenario_from_dict",
]

FloatArray = NDArray[np.float64]

REPO_ROOT = Path(__file__).resolve().parents[2]

_KEYS = {
    "name",
    "description",
    "robot",
    "limits",
    "start",
    "goal",
    "break",
    "method",
    "feasible_method",
    "p",
    "max_force_rate",
    "blend_margin",
    "exact_fallback",
    "gains",
    "qp",
    "duration",
    "dt",
    "command_delay",
    "goal_tolerance",
    "sweep",
    "workspace",
    "timing",
    "paper",
}
_GAIN_KEYS = {"zeta", "rho0", "Dp", "zeta_rot", "rho0_rot", "Dp_rot"}
_WORKSPACE_KEYS = {"grid", "box", "pose", "axes"}


@dataclass(frozen=True)
class CableBreakEvent:
    """Cable ``cable`` (0-based) breaks at simulated time ``time`` [s]."""

    time: float
    cable: int


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module docstring for the file format).

    workspace_grid : points per axis of the static-workspace map.
    workspace_box : (2, 2) [[lo, hi], [lo, hi]] of the two mapped pose coordinates [m].
    workspace_pose : (pose_size,) pose whose ``workspace_axes`` coordinates are varied.
    workspace_axes : the two pose coordinates mapped (default (0, 1): x and y).
    """

    name: str
    robot: RobotModel
    robot_file: Path
    start: FloatArray
    start_velocity: FloatArray
    goal: FloatArray
    breaks: tuple[CableBreakEvent, ...] = ()
    method: Method = Method.AUTO
    feasible_method: FeasibleMethod = FeasibleMethod.PUNCTURE
    p: float = 20.0
    max_force_rate: float = MAX_FORCE_RATE
    blend_margin: float = BLEND_MARGIN
    exact_fallback: bool = True
    gains: FieldGains = field(default_factory=FieldGains)
    D1: float = 1.0
    D2: float = 1e-3
    duration: float = 1.0
    dt: float = 1e-3
    command_delay: int = 1
    tol_position: float = 0.005
    tol_speed: float = 0.05
    sweep_p: tuple[float, ...] = ()
    workspace_grid: tuple[int, int] = (41, 41)
    workspace_box: FloatArray | None = None
    workspace_pose: FloatArray | None = None
    workspace_axes: tuple[int, int] = (0, 1)
    timing_repeats: int = 5
    description: str = ""
    paper: Mapping[str, Any] = field(default_factory=dict)
    source_file: Path | None = None

    @property
    def steps(self) -> int:
        """Number of integration steps, round(duration / dt)."""
        return round(self.duration / self.dt)

    @property
    def broken_cables(self) -> tuple[int, ...]:
        return tuple(b.cable for b in self.breaks)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario YAML file; raise ConfigError naming the offending key."""
    path = Path(path)
    data = read_yaml(path, "scenario")
    try:
        return scenario_from_dict(data, base_dir=path.parent, default_name=path.stem, source=path)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from err


def scenario_from_dict(
    data: Any,
    base_dir: Path | None = None,
    default_name: str = "scenario",
    source: Path | None = None,
) -> Scenario:
    """Build a Scenario from a mapping with the keys of the module docstring."""
    if not isinstance(data, Mapping):
        raise ConfigError("a scenario must be a mapping of keys")
    _no_unknown(data, _KEYS, "")
    for key in ("robot", "start", "goal"):
        if key not in data or data[key] is None:
            raise ConfigError(f"missing key '{key}'")
    robot_file = _resolve(data["robot"], base_dir)
    robot = load_robot(robot_file)
    if "limits" in data and data["limits"] is not None:
        lim = _mapping(data["limits"], "limits", {"f_min", "f_max"})
        try:
            robot = robot.with_limits(lim.get("f_min", robot.f_min), lim.get("f_max", robot.f_max))
        except (ConfigError, ValueError) as err:
            raise ConfigError(f"'limits': {err}") from err
    n = robot.pose_size
    start = data["start"]
    if isinstance(start, Mapping):
        _no_unknown(start, {"pose", "velocity"}, "start.")
        if "pose" not in start:
            raise ConfigError("missing key 'start.pose'")
        x0 = _vector(start["pose"], n, "start.pose")
        v0 = _vector(start.get("velocity", [0.0] * n), n, "start.velocity")
    else:
        x0, v0 = _vector(start, n, "start"), np.zeros(n)
    goal = _vector(data["goal"], n, "goal")
    ws = _mapping(data.get("workspace") or {}, "workspace", _WORKSPACE_KEYS)
    return Scenario(
        name=str(data.get("name", default_name)),
        robot=robot,
        robot_file=robot_file,
        start=x0,
        start_velocity=v0,
        goal=goal,
        breaks=_breaks(data.get("break"), robot.m),
        method=_enum(Method, data.get("method", "auto"), "method"),
        feasible_method=_enum(
            FeasibleMethod, data.get("feasible_method", "puncture"), "feasible_method"
        ),
        p=_positive(data.get("p", 20.0), "p"),
        max_force_rate=_rate(data.get("max_force_rate", MAX_FORCE_RATE)),
        blend_margin=_nonneg(data.get("blend_margin", BLEND_MARGIN), "blend_margin", "N"),
        exact_fallback=_flag(data.get("exact_fallback", True), "exact_fallback"),
        gains=_gains(data.get("gains") or {}),
        D1=_positive(_mapping(data.get("qp") or {}, "qp", {"D1", "D2"}).get("D1", 1.0), "qp.D1"),
        D2=_positive(_mapping(data.get("qp") or {}, "qp", {"D1", "D2"}).get("D2", 1e-3), "qp.D2"),
        duration=_positive(data.get("duration", 1.0), "duration"),
        dt=_positive(data.get("dt", 1e-3), "dt"),
        command_delay=_count(data.get("command_delay", 1), "command_delay", 0),
        tol_position=_positive(_tol(data).get("position", 0.005), "goal_tolerance.position"),
        tol_speed=_positive(_tol(data).get("speed", 0.05), "goal_tolerance.speed"),
        sweep_p=_sweep(data.get("sweep")),
        workspace_grid=_grid(ws.get("grid", [41, 41])),
        workspace_box=_box(ws.get("box"), robot),
        workspace_pose=None if ws.get("pose") is None else _vector(ws["pose"], n, "workspace.pose"),
        workspace_axes=_axes(ws.get("axes", [0, 1]), n),
        timing_repeats=_count(
            _mapping(data.get("timing") or {}, "timing", {"repeats"}).get("repeats", 5),
            "timing.repeats",
            1,
        ),
        description=str(data.get("description", "")),
        paper=dict(_mapping(data.get("paper") or {}, "paper", None)),
        source_file=source,
    )


# ---- validation helpers ---------------------------------------------------------------------


def _no_unknown(data: Mapping[str, Any], allowed: set[str], prefix: str) -> None:
    unknown = sorted(str(k) for k in set(data) - allowed)
    if unknown:
        names = [prefix + k for k in unknown]
        raise ConfigError(f"unknown key(s) {names}; allowed: {sorted(prefix + k for k in allowed)}")


def _mapping(value: Any, key: str, allowed: set[str] | None) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"'{key}' must be a mapping, got {value!r}")
    if allowed is not None:
        _no_unknown(value, allowed, key + ".")
    return value


def _resolve(value: Any, base_dir: Path | None) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"'robot' must be the path of a robot YAML file, got {value!r}")
    p = Path(value)
    candidates = [p] if p.is_absolute() else [Path.cwd() / p, REPO_ROOT / p]
    if base_dir is not None and not p.is_absolute():
        candidates.insert(0, base_dir / p)
    for c in candidates:
        if c.is_file():
            return c
    tried = ", ".join(str(c) for c in candidates)
    raise ConfigError(f"'robot': robot file {value!r} not found (tried {tried})")


def _vector(value: Any, size: int, key: str) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"'{key}' must be a list of {size} numbers, got {value!r}") from err
    if arr.shape != (size,):
        raise ConfigError(f"'{key}' must have {size} entries for this robot, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"'{key}' contains NaN or Inf: {value!r}")
    return arr


def _number(value: Any, key: str) -> float:
    if isinstance(value, bool):
        raise ConfigError(f"'{key}' must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"'{key}' must be a number, got {value!r}") from err
    if not np.isfinite(v):
        raise ConfigError(f"'{key}' must be finite, got {value!r}")
    return v


def _positive(value: Any, key: str) -> float:
    v = _number(value, key)
    if v <= 0.0:
        raise ConfigError(f"'{key}' must be > 0, got {value!r}")
    return v


def _rate(value: Any) -> float:
    v = _number(value, "max_force_rate")
    if v < 0.0:
        raise ConfigError(f"'max_force_rate' must be >= 0 N/s (0: off), got {value!r}")
    return v


def _nonneg(value: Any, key: str, unit: str) -> float:
    v = _number(value, key)
    if v < 0.0:
        raise ConfigError(f"'{key}' must be >= 0 {unit} (0: off), got {value!r}")
    return v


def _flag(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"'{key}' must be true or false, got {value!r}")
    return value


def _count(value: Any, key: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"'{key}' must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _enum(cls: Any, value: Any, key: str) -> Any:
    try:
        return cls(value)
    except ValueError as err:
        allowed = [m.value for m in cls]
        raise ConfigError(f"'{key}' must be one of {allowed}, got {value!r}") from err


def _breaks(value: Any, m: int) -> tuple[CableBreakEvent, ...]:
    if value is None:
        return ()
    items = [value] if isinstance(value, Mapping) else value
    if not isinstance(items, list):
        raise ConfigError(f"'break' must be a mapping {{time, cable}} or a list, got {value!r}")
    events = []
    for item in items:
        ev = _mapping(item, "break", {"time", "cable"})
        if "cable" not in ev:
            raise ConfigError("missing key 'break.cable'")
        cable = ev["cable"]
        if isinstance(cable, bool) or not isinstance(cable, int) or not 0 <= cable < m:
            raise ConfigError(f"'break.cable' must be a cable index 0 .. {m - 1}, got {cable!r}")
        t = _number(ev.get("time", 0.0), "break.time")
        if t < 0.0:
            raise ConfigError(f"'break.time' must be >= 0 s, got {t}")
        events.append(CableBreakEvent(t, cable))
    return tuple(sorted(events, key=lambda e: e.time))


def _gains(value: Any) -> FieldGains:
    g = _mapping(value, "gains", _GAIN_KEYS)
    kw = {k: _number(v, f"gains.{k}") for k, v in g.items()}
    for k, v in kw.items():
        if v < 0.0 or (k.startswith("rho0") and v == 0.0):
            raise ConfigError(f"'gains.{k}' must be {'>' if k.startswith('rho0') else '>='} 0")
    return FieldGains(**kw)


def _tol(data: Mapping[str, Any]) -> Mapping[str, Any]:
    return _mapping(data.get("goal_tolerance") or {}, "goal_tolerance", {"position", "speed"})


def _sweep(value: Any) -> tuple[float, ...]:
    if value is None:
        return ()
    s = _mapping(value, "sweep", {"p"})
    ps = s.get("p", [])
    if not isinstance(ps, list):
        raise ConfigError(f"'sweep.p' must be a list of numbers, got {ps!r}")
    return tuple(_positive(v, "sweep.p") for v in ps)


def _grid(value: Any) -> tuple[int, int]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 2 for v in value)
    ):
        raise ConfigError(f"'workspace.grid' must be two integers >= 2, got {value!r}")
    return int(value[0]), int(value[1])


def _box(value: Any, robot: RobotModel) -> FloatArray | None:
    if value is None:
        return None if robot.workspace is None else np.asarray(robot.workspace[:2], dtype=float)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"'workspace.box' must be [[lo, hi], [lo, hi]], got {value!r}") from err
    if arr.shape != (2, 2) or not np.all(np.isfinite(arr)) or np.any(arr[:, 0] >= arr[:, 1]):
        raise ConfigError(f"'workspace.box' must be [[lo, hi], [lo, hi]] with lo < hi: {value!r}")
    return arr


def _axes(value: Any, n: int) -> tuple[int, int]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and 0 <= v < n for v in value)
        or value[0] == value[1]
    ):
        raise ConfigError(f"'workspace.axes' must be two distinct pose indices < {n}: {value!r}")
    return int(value[0]), int(value[1])
