"""What the markers show, as plain numbers (no ROS): cable colours, the world positions of
the anchors, the wrench arrows. :mod:`cdpr_viz_node.node` turns them into messages."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cdpr_core.geometry import cable_vectors
from cdpr_core.robot import RobotModel

__all__ = ["BROKEN_RGBA", "anchor_points", "pose_vector", "tension_rgba", "to_3d"]

FloatArray = NDArray[np.float64]
BROKEN_RGBA = (0.5, 0.5, 0.5, 0.35)  # a broken cable: grey, faint (and drawn dashed)


def tension_rgba(f: float, f_min: float, f_max: float) -> tuple[float, float, float, float]:
    """Colour of a cable carrying ``f`` [N]: green at f_min, red at f_max, linear between
    (t = (f - f_min) / (f_max - f_min), clipped to [0, 1]: r = t, g = 1 - t, b = 0)."""
    span = f_max - f_min
    t = 0.0 if span <= 0.0 or not np.isfinite(f) else float(np.clip((f - f_min) / span, 0, 1))
    return (t, 1.0 - t, 0.0, 1.0)


def to_3d(v: FloatArray) -> FloatArray:
    """Rows of planar points [x, y] as [x, y, 0]; spatial ones unchanged [m]."""
    v = np.atleast_2d(np.asarray(v, dtype=float))
    return v if v.shape[1] == 3 else np.hstack([v, np.zeros((v.shape[0], 1))])


def pose_vector(
    robot: RobotModel, position: tuple[float, float, float], rpy: list[float]
) -> FloatArray:
    """The model's pose x (dof 2: [x, y]; 3: [x, y, yaw]; 6: [x, y, z, roll, pitch, yaw])."""
    x, y, z = position
    if robot.dof == 2:
        return np.array([x, y])
    if robot.dof == 3:
        return np.array([x, y, rpy[2] if len(rpy) >= 3 else 0.0])
    return np.array([x, y, z, *(list(rpy) + [0.0] * 3)[:3]])


def anchor_points(robot: RobotModel, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(base anchors b_i, platform anchors r_P + R_P p_i) in frame B as 3D rows [m] (eq. 1)."""
    cables, _ = cable_vectors(robot, x)
    return to_3d(robot.b), to_3d(robot.b - cables)
