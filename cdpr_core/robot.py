"""Robot model: anchors, degrees of freedom, force limits and inertia, loaded from YAML.

A robot file (``config/robots/*.yaml``) has these keys (SI units)::

    name: paper_planar_4          # identifier
    description: free text        # optional
    source: citation              # optional: where the geometry comes from
    dof: 2                        # 2 planar point mass, 3 planar rigid body, 6 spatial
    base_anchors: [[x, y], ...]   # b_i in frame B [m], one row per cable
    platform_anchors: [[x, y], ...]  # p_i in frame P [m]; omitted (zeros) for dof 2
    f_min: 5.0                    # [N], scalar or one value per cable
    f_max: 150.0                  # [N], scalar or one value per cable
    mass: 1.0                     # platform mass m_p [kg]
    inertia: 0.01                 # [kg m^2]: scalar I_zz for dof 3, 3x3 tensor (frame P) for dof 6
    gravity: [0.0, -9.81]         # [m/s^2] in frame B, length 2 (planar) or 3 (spatial)
    workspace: [[xmin, xmax], [ymin, ymax]]  # optional: box used for workspace maps [m]
    winches:                      # optional: one entry per cable, or defaults + cables
      defaults: {drum_radius: 0.04, sign: 1, tension_source: drum_torque}
      cables:
        - {joint: winch_0, length_at_zero: 0.7071}   # [m] cable length at joint position 0
        - ...

A winch entry has ``joint`` (the ros2_control joint name), ``drum_radius`` [m] or
``length_per_rad`` [m/rad] (exactly one: cable length paid out per radian of the joint),
``length_at_zero`` [m], ``sign`` (default +1: a positive joint rotation lengthens the cable, -1:
shortens it) and ``tension_source`` (default ``drum_torque``: the joint effort is the drive torque
[N m]; ``load_cell``: the joint effort is the measured cable force [N]). See :class:`Winch`.
    base_frame: base              # optional: frame B's name (header.frame_id of states)

Every key is checked for type, shape, finiteness and range by the validator of its row in
``SCHEMA`` (the one list of allowed keys: add a row there for a new key); a robot needs
m >= n cables. Errors are one ConfigError naming the key (and, from load_robot, the file).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from .errors import ConfigError

__all__ = [
    "POSE_SIZE",
    "SCHEMA",
    "TENSION_SOURCES",
    "RobotModel",
    "Winch",
    "cable_length_from_joint",
    "effort_from_tension",
    "joint_from_cable_length",
    "load_robot",
    "robot_from_dict",
    "tension_from_effort",
    "winches_from_yaml",
]

FloatArray = NDArray[np.float64]

POSE_SIZE = {2: 2, 3: 3, 6: 6}  # dof -> length of the pose vector x
_SPACE_DIM = {2: 2, 3: 2, 6: 3}  # dof -> dimension of anchor coordinates
TENSION_SOURCES = ("drum_torque", "load_cell")
_WINCH_KEYS = {"joint", "drum_radius", "length_per_rad", "length_at_zero", "sign", "tension_source"}


@dataclass(frozen=True)
class Winch:
    """The drive of one cable: joint position q [rad] <-> cable length l [m].

    l = length_at_zero + sign * length_per_rad * q (a drum of radius r pays out r per
    radian, so length_per_rad = r; the helix pitch of the groove is neglected).

    Attributes
    ----------
    joint : str
        ros2_control joint name.
    length_per_rad : float
        Cable length paid out per radian of the joint [m/rad], > 0.
    length_at_zero : float
        Cable length at joint position 0 [m].
    sign : int
        +1 if a positive joint rotation lengthens the cable, -1 if it shortens it.
    tension_source : str
        ``drum_torque`` (effort = drive torque [N m]) or ``load_cell`` (effort = force [N]).
    """

    joint: str
    length_per_rad: float
    length_at_zero: float
    sign: int
    tension_source: str


@dataclass(frozen=True)
class RobotModel:
    """Immutable description of a CDPR.

    Attributes
    ----------
    name : str
    dof : int
        n, the platform's degrees of freedom (2, 3 or 6).
    b : (m, d) ndarray
        Base anchors b_i in frame B [m], d = 2 (planar) or 3 (spatial).
    p : (m, d) ndarray
        Platform anchors p_i in frame P [m] (zeros for the point mass).
    f_min, f_max : (m,) ndarray
        Cable force limits [N].
    mass : float
        Platform mass m_p [kg].
    inertia : (3, 3) ndarray
        Inertia tensor I about the centre of gravity in frame P [kg m^2]; planar
        robots use I[2, 2].
    gravity : (d,) ndarray
        Gravitational acceleration in frame B [m/s^2].
    """

    name: str
    dof: int
    b: FloatArray
    p: FloatArray
    f_min: FloatArray
    f_max: FloatArray
    mass: float
    inertia: FloatArray
    gravity: FloatArray
    workspace: FloatArray | None = None
    meta: Mapping[str, str] = field(default_factory=dict)
    winches: tuple[Winch, ...] | None = None
    base_frame: str = "base"

    @property
    def m(self) -> int:
        """Number of cables m."""
        return int(self.b.shape[0])

    @property
    def n(self) -> int:
        """Degrees of freedom n (rows of A^T)."""
        return self.dof

    @property
    def pose_size(self) -> int:
        return POSE_SIZE[self.dof]

    def with_limits(self, f_min: float | FloatArray, f_max: float | FloatArray) -> RobotModel:
        """Copy of the robot with new force limits [N] (validated)."""
        lo, hi = _limits(f_min, f_max, self.m)
        return replace(self, f_min=lo, f_max=hi)

    def subset(self, cables: list[int]) -> RobotModel:
        """Copy of the robot keeping only the listed cables (in that order)."""
        idx = np.asarray(cables, dtype=int)
        winches = None if self.winches is None else tuple(self.winches[i] for i in idx)
        return replace(
            self,
            b=self.b[idx],
            p=self.p[idx],
            f_min=self.f_min[idx],
            f_max=self.f_max[idx],
            winches=winches,
        )


def resolve_robot_file(value: str) -> Path:
    """Path of a robot YAML given as a path or a bare name such as ``ipanema1``.

    Relative paths are tried against the working directory, the installed package's share
    directory (share/cdpr_control) and the source tree, in that order.
    """
    value = value or "paper_r2_frame"
    if "/" not in value and not value.endswith((".yaml", ".yml")):
        value = f"config/robots/{value}.yaml"
    path = Path(value).expanduser()
    if path.is_absolute():
        return path
    roots = [Path.cwd(), Path(__file__).resolve().parent.parent]
    try:
        from ament_index_python.packages import get_package_share_directory

        roots.insert(1, Path(get_package_share_directory("cdpr_control")))
    except Exception:
        pass
    for root in roots:
        if (root / path).is_file():
            return root / path
    return path


def read_yaml(path: Path, kind: str) -> Any:
    """The parsed YAML of ``path``; ConfigError naming the file if unreadable or invalid."""
    try:
        return yaml.safe_load(path.read_text())
    except OSError as err:
        raise ConfigError(f"{path}: cannot read {kind} file ({err.strerror})") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: {kind} file is not UTF-8 text ({err.reason})") from err
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML ({_yaml_reason(err)})") from err


def _yaml_reason(err: yaml.YAMLError) -> str:
    """A YAML error on one line: the problem and where (PyYAML's text spans lines)."""
    mark = getattr(err, "problem_mark", None)
    problem = getattr(err, "problem", None) or str(err)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return " ".join(f"{where}{problem}".split())


def load_robot(path: str | Path) -> RobotModel:
    """Load and validate a robot YAML file; raise ConfigError naming the offending key."""
    path = Path(path)
    data = read_yaml(path, "robot")
    try:
        return robot_from_dict(data, min_cables=True)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from err


def robot_from_dict(data: Any, *, min_cables: bool = False) -> RobotModel:
    """Build a RobotModel from a mapping with the keys documented in this module.

    Every key is validated by its row in ``SCHEMA``, in the table's order (later keys see
    the dof and cable count of earlier ones). ``min_cables``: reject m < n (load_robot:
    a robot to run; the maths and its tests also take smaller ones).
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"robot description must be a mapping of keys, got {_show(data)}")
    unknown = sorted(str(k) for k in data if k not in SCHEMA)
    if unknown:
        raise ConfigError(f"unknown key(s) {unknown}; allowed: {sorted(SCHEMA)}")
    ctx: dict[str, Any] = {"min_cables": min_cables}
    for key, (required, parse) in SCHEMA.items():
        value = data.get(key)
        if value is None and required:
            raise ConfigError(f"missing key '{key}'" if key not in data else f"'{key}' is empty")
        ctx[key] = parse(value, ctx)
    meta = {k: ctx[k] for k in ("description", "source", "assumption") if ctx[k] is not None}
    return RobotModel(
        ctx["name"], ctx["dof"], ctx["base_anchors"], ctx["platform_anchors"], *ctx["f_max"],
        ctx["mass"], ctx["inertia"], ctx["gravity"], ctx["workspace"], meta, ctx["winches"],
        ctx["base_frame"],
    )  # fmt: skip


def _show(value: Any, limit: int = 60) -> str:
    """repr of a value for an error line: one line, at most ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_number(v: Any) -> bool:
    if isinstance(v, np.ndarray):
        return v.dtype.kind in "iuf"
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def _all_numbers(v: Any) -> bool:
    if isinstance(v, list | tuple):
        return all(_all_numbers(x) for x in v)
    return _is_number(v)


def _numeric(value: Any, key: str, what: str) -> FloatArray:
    """``value`` (a number or nested lists of numbers, no booleans or text) as a finite
    float array; ConfigError naming ``key`` otherwise."""
    if not _all_numbers(value):
        raise ConfigError(f"'{key}' must be {what}, got {_show(value)}")
    try:
        arr = np.asarray(value, dtype=float)
    except OverflowError as err:
        raise ConfigError(f"'{key}' has a number too large for a double: {_show(value)}") from err
    except (TypeError, ValueError) as err:
        raise ConfigError(
            f"'{key}' must be {what} (rows of equal length), got {_show(value)}"
        ) from err
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"'{key}' contains NaN or Inf")
    return arr


def _text(key: str, required: bool = False) -> Callable[[Any, dict], str | None]:
    def parse(value: Any, ctx: dict) -> str | None:
        if value is None:
            return None
        if not isinstance(value, str) or (required and not value.strip()):
            raise ConfigError(f"'{key}' must be a non-empty string, got {_show(value)}")
        return value

    return parse


def _dof(value: Any, ctx: dict) -> int:
    if not (isinstance(value, int) and not isinstance(value, bool)) or value not in POSE_SIZE:
        raise ConfigError(f"'dof' must be 2, 3 or 6, got {_show(value)}")
    ctx["d"] = _SPACE_DIM[value]
    return value


def _base_anchors(value: Any, ctx: dict) -> FloatArray:
    b = _matrix(value, "base_anchors", ctx["d"])
    m, n = b.shape[0], ctx["dof"]
    if m < 1:
        raise ConfigError("'base_anchors' needs at least one cable")
    if ctx["min_cables"] and m < n:
        raise ConfigError(
            f"'base_anchors' has {m} cable(s); a dof-{n} robot needs at least {n} (m >= n)"
        )
    ctx["m"] = m
    return b


def _platform_anchors(value: Any, ctx: dict) -> FloatArray:
    m, d = ctx["m"], ctx["d"]
    if value is None:
        p = np.zeros((m, d))
    else:
        p = _matrix(value, "platform_anchors", d)
        if p.shape[0] != m:
            raise ConfigError(f"'platform_anchors' has {p.shape[0]} rows, 'base_anchors' has {m}")
        if ctx["dof"] == 2 and np.any(p != 0.0):
            raise ConfigError("'platform_anchors' must be zero or omitted for dof 2")
    _check_coincident(ctx["base_anchors"], p)
    return p


def _f_min(value: Any, ctx: dict) -> Any:
    return value  # checked with f_max (one per cable, f_min < f_max)


def _f_max(value: Any, ctx: dict) -> tuple[FloatArray, FloatArray]:
    return _limits(ctx["f_min"], value, ctx["m"])


def _mass(value: Any, ctx: dict) -> float:
    return _positive(value, "mass")


def _gravity(value: Any, ctx: dict) -> FloatArray:
    d = ctx["d"]
    g = [0.0, -9.81] if d == 2 else [0.0, 0.0, -9.81]
    return _vector(g if value is None else value, "gravity", d)


def _workspace(value: Any, ctx: dict) -> FloatArray | None:
    """The box [[lo, hi] per coordinate of the anchors' space] [m]."""
    if value is None:
        return None
    d = ctx["d"]
    ws = _numeric(value, "workspace", f"{d} rows [min, max] of numbers [m]")
    if ws.shape != (d, 2):
        raise ConfigError(
            f"'workspace' must be {d} rows [min, max] (one per coordinate of a dof-"
            f"{ctx['dof']} robot), got shape {ws.shape}"
        )
    bad = np.flatnonzero(ws[:, 0] >= ws[:, 1])
    if bad.size:
        i = int(bad[0])
        raise ConfigError(f"'workspace' row {i}: min {ws[i, 0]} m must be < max {ws[i, 1]} m")
    return ws


def _base_frame(value: Any, ctx: dict) -> str:
    if value is None:
        return "base"
    if not isinstance(value, str) or not value or any(c.isspace() for c in value):
        raise ConfigError(f"'base_frame' must be a frame name without spaces, got {_show(value)}")
    return value


# The allowed keys of a robot file, in validation order: key -> (required, parser).
# A parser gets the value (None when absent) and what the rows above it produced.
SCHEMA: dict[str, tuple[bool, Callable[[Any, dict], Any]]] = {
    "name": (True, _text("name", required=True)),
    "description": (False, _text("description")),
    "source": (False, _text("source")),
    "assumption": (False, _text("assumption")),
    "dof": (True, _dof),
    "base_anchors": (True, _base_anchors),
    "platform_anchors": (False, _platform_anchors),
    "f_min": (True, _f_min),
    "f_max": (True, _f_max),
    "mass": (True, _mass),
    "inertia": (False, lambda v, ctx: _inertia(v, ctx["dof"])),
    "gravity": (False, _gravity),
    "workspace": (False, _workspace),
    "base_frame": (False, _base_frame),
    "winches": (False, lambda v, ctx: winches_from_yaml(v, ctx["base_anchors"].shape[0])),
}


def _matrix(value: Any, key: str, cols: int) -> FloatArray:
    arr = _numeric(value, key, "a list of numeric rows")
    if arr.ndim != 2 or arr.shape[1] != cols:
        if arr.size == 0:
            raise ConfigError(f"'{key}' needs at least one cable")
        raise ConfigError(f"'{key}' must have shape (rows, {cols}), got {arr.shape}")
    return arr


def _vector(value: Any, key: str, size: int) -> FloatArray:
    arr = _numeric(value, key, f"{size} finite numbers")
    if arr.shape != (size,):
        raise ConfigError(f"'{key}' must be {size} finite numbers, got {_show(value)}")
    return arr


def _positive(value: Any, key: str) -> float:
    arr = _numeric(value, key, "a number")
    if arr.ndim != 0 or arr <= 0.0:
        raise ConfigError(f"'{key}' must be a number > 0, got {_show(value)}")
    return float(arr)


def _limits(f_min: Any, f_max: Any, m: int) -> tuple[FloatArray, FloatArray]:
    lo, hi = _limit(f_min, "f_min", m), _limit(f_max, "f_max", m)
    bad = np.flatnonzero(lo >= hi)
    if bad.size:
        i = int(bad[0])
        raise ConfigError(f"'f_min' ({lo[i]} N) must be < 'f_max' ({hi[i]} N) for cable {i}")
    if np.any(lo < 0.0):
        raise ConfigError("'f_min' must be >= 0 N: cables can only pull")
    return lo, hi


def _limit(value: Any, key: str, m: int) -> FloatArray:
    arr = _numeric(value, key, f"a number [N] or {m} numbers")
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != m):
        raise ConfigError(
            f"'{key}' must be a scalar or have one value per cable ({m}), got shape {arr.shape}"
        )
    return np.broadcast_to(arr, (m,)).copy()


def _inertia(value: Any, dof: int) -> FloatArray:
    if value is None:
        if dof == 2:
            return np.zeros((3, 3))
        raise ConfigError(f"missing key 'inertia' (needed for dof {dof})")
    arr = _numeric(value, "inertia", "a number or a 3x3 tensor [kg m^2]")
    if dof == 3 and arr.ndim == 0:
        if arr <= 0:
            raise ConfigError(f"'inertia' must be > 0 kg m^2, got {_show(value)}")
        return np.diag([0.0, 0.0, float(arr)])
    if dof == 2 and arr.ndim == 0:
        return np.zeros((3, 3))
    if arr.shape != (3, 3):
        raise ConfigError(f"'inertia' must be a 3x3 tensor [kg m^2] for dof {dof}")
    if not np.allclose(arr, arr.T) or np.linalg.eigvalsh(arr).min() <= 0:
        raise ConfigError("'inertia' must be symmetric positive definite")
    return arr


def _check_coincident(b: FloatArray, p: FloatArray, tol: float = 1e-9) -> None:
    """Two cables with the same base and platform anchors are one cable counted twice."""
    m = b.shape[0]
    for i in range(m):
        for j in range(i + 1, m):
            if np.allclose(b[i], b[j], atol=tol) and np.allclose(p[i], p[j], atol=tol):
                raise ConfigError(
                    f"'base_anchors'/'platform_anchors': cables {i} and {j} are coincident"
                )


def cable_length_from_joint(winch: Winch, q: float) -> float:
    """Cable length l = l_0 + sign * length_per_rad * q [m] of joint position q [rad].

    >>> w = Winch("winch_0", 0.04, 1.0, -1, "drum_torque")
    >>> round(cable_length_from_joint(w, 2.5), 12)
    0.9
    """
    return winch.length_at_zero + winch.sign * winch.length_per_rad * q


def joint_from_cable_length(winch: Winch, length: float) -> float:
    """Joint position q = sign * (l - l_0) / length_per_rad [rad] of cable length l [m].

    >>> w = Winch("winch_0", 0.04, 1.0, -1, "drum_torque")
    >>> round(joint_from_cable_length(w, 0.9), 12)
    2.5
    """
    return winch.sign * (length - winch.length_at_zero) / winch.length_per_rad


def tension_from_effort(winch: Winch, effort: float) -> float:
    """Cable tension f [N] from the joint effort.

    ``load_cell``: f = effort [N]. ``drum_torque``: the drive torque tau [N m] holds the
    cable statically, and by virtual work tau dq + f dl = 0 with dl = sign *
    length_per_rad * dq, so f = -sign * tau / length_per_rad (a drive holding a cable whose
    sign is +1 pulls it in with a negative torque).

    >>> w = Winch("winch_0", 0.04, 1.0, 1, "drum_torque")
    >>> round(tension_from_effort(w, -2.0), 12)
    50.0
    """
    if winch.tension_source == "load_cell":
        return effort
    return -winch.sign * effort / winch.length_per_rad


def effort_from_tension(winch: Winch, tension: float) -> float:
    """The joint effort that commands cable tension f [N]: the inverse of
    :func:`tension_from_effort` (``drum_torque``: tau = -sign * f * length_per_rad [N m];
    ``load_cell``: the effort is f).

    >>> w = Winch("winch_0", 0.04, 1.0, 1, "drum_torque")
    >>> round(effort_from_tension(w, 50.0), 12)
    -2.0
    """
    if winch.tension_source == "load_cell":
        return tension
    return -winch.sign * tension * winch.length_per_rad


def winches_from_yaml(value: Any, m: int) -> tuple[Winch, ...] | None:
    """The validated ``winches`` section: a list of m entries, or ``{defaults, cables}``
    where each of the m ``cables`` entries overrides the ``defaults``. None if absent."""
    if value is None:
        return None
    defaults: Mapping[str, Any] = {}
    entries = value
    if isinstance(value, Mapping):
        extra = sorted(set(value) - {"defaults", "cables"})
        if extra or "cables" not in value:
            got = extra or sorted(value)
            raise ConfigError(f"'winches' must be a list or a mapping {{defaults, cables}}: {got}")
        defaults = value.get("defaults") or {}
        entries = value["cables"]
        if not isinstance(defaults, Mapping):
            raise ConfigError("'winches.defaults' must be a mapping")
    if not isinstance(entries, list) or len(entries) != m:
        n = len(entries) if isinstance(entries, list) else type(entries).__name__
        raise ConfigError(f"'winches' must have one entry per cable ({m}), got {n}")
    winches = tuple(_winch(_merged(defaults, _entry(e, i)), i) for i, e in enumerate(entries))
    joints = [w.joint for w in winches]
    dup = sorted({j for j in joints if joints.count(j) > 1})
    if dup:
        raise ConfigError(f"'winches': joint name(s) {dup} used by more than one cable")
    return winches


def _merged(defaults: Mapping[str, Any], entry: Mapping[str, Any]) -> dict[str, Any]:
    """defaults overridden by entry; a cable's drum_radius or length_per_rad replaces both."""
    merged = dict(defaults)
    if "drum_radius" in entry or "length_per_rad" in entry:
        merged.pop("drum_radius", None)
        merged.pop("length_per_rad", None)
    merged.update(entry)
    return merged


def _entry(value: Any, i: int) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"'winches[{i}]' must be a mapping, got {value!r}")
    return value


def _winch(e: Mapping[str, Any], i: int) -> Winch:
    key = f"winches[{i}]"
    unknown = sorted(set(e) - _WINCH_KEYS)
    if unknown:
        raise ConfigError(f"'{key}': unknown key(s) {unknown}; allowed: {sorted(_WINCH_KEYS)}")
    for k in ("joint", "length_at_zero"):
        if k not in e:
            raise ConfigError(f"'{key}': missing key '{k}'")
    if not isinstance(e["joint"], str) or not e["joint"]:
        raise ConfigError(f"'{key}.joint' must be a non-empty string, got {e['joint']!r}")
    if ("drum_radius" in e) == ("length_per_rad" in e):
        raise ConfigError(
            f"'{key}': give exactly one of 'drum_radius' [m], 'length_per_rad' [m/rad]"
        )
    k = "drum_radius" if "drum_radius" in e else "length_per_rad"
    per_rad = _positive(e[k], f"{key}.{k}")
    l0 = _finite(e["length_at_zero"], f"{key}.length_at_zero")
    sign = e.get("sign", 1)
    if isinstance(sign, bool) or sign not in (1, -1):
        raise ConfigError(f"'{key}.sign' must be +1 or -1, got {sign!r}")
    source = e.get("tension_source", "drum_torque")
    if source not in TENSION_SOURCES:
        raise ConfigError(
            f"'{key}.tension_source' must be one of {TENSION_SOURCES}, got {source!r}"
        )
    return Winch(e["joint"], per_rad, l0, int(sign), str(source))


def _finite(value: Any, key: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"'{key}' must be a number, got {value!r}") from err
    if not np.isfinite(v) or isinstance(value, bool):
        raise ConfigError(f"'{key}' must be a finite number, got {value!r}")
    return v
