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

__all__ = ["POSE_SIZE", "SCHEMA", "RobotModel", "load_robot", "robot_from_dict"]

FloatArray = NDArray[np.float64]

POSE_SIZE = {2: 2, 3: 3, 6: 6}  # dof -> length of the pose vector x
_SPACE_DIM = {2: 2, 3: 2, 6: 3}  # dof -> dimension of anchor coordinates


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
        return replace(
            self, b=self.b[idx], p=self.p[idx], f_min=self.f_min[idx], f_max=self.f_max[idx]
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
        ctx["mass"], ctx["inertia"], ctx["gravity"], ctx["workspace"], meta, ctx["base_frame"],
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
