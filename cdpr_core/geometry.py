"""Inverse kinematics and the structure matrix A^T (Boumann & Bruckmann 2020, eqs. 1-3).

Pose vectors x by degrees of freedom n:
    n = 2 (planar point mass)  : x = [x, y]
    n = 3 (planar rigid body)  : x = [x, y, theta]
    n = 6 (spatial rigid body) : x = [x, y, z, roll, pitch, yaw]
Orientation is roll-pitch-yaw, R = Rz(yaw) Ry(pitch) Rx(roll).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .errors import InputError, SingularPoseError
from .robot import RobotModel

__all__ = [
    "cable_vectors",
    "kardan_matrix",
    "kardan_rate",
    "rotation_planar",
    "rotation_rpy",
    "structure_matrix",
]

FloatArray = NDArray[np.float64]


def rotation_rpy(phi: FloatArray) -> FloatArray:
    """Rotation matrix ^B R_P of roll-pitch-yaw angles phi = [roll, pitch, yaw] [rad].

    R = Rz(yaw) @ Ry(pitch) @ Rx(roll).

    >>> np.allclose(rotation_rpy(np.array([0.0, 0.0, np.pi / 2])) @ [1, 0, 0], [0, 1, 0])
    True
    """
    cr, sr = np.cos(phi[0]), np.sin(phi[0])
    cp, sp = np.cos(phi[1]), np.sin(phi[1])
    cy, sy = np.cos(phi[2]), np.sin(phi[2])
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rotation_planar(theta: float) -> FloatArray:
    """2x2 rotation matrix of the planar angle theta [rad]."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def kardan_matrix(phi: FloatArray) -> FloatArray:
    """K(phi) with omega = K(phi) @ phi_dot for roll-pitch-yaw angles (used in eq. 4).

    omega is the platform's angular velocity in frame B [rad/s].
    """
    cp, sp = np.cos(phi[1]), np.sin(phi[1])
    cy, sy = np.cos(phi[2]), np.sin(phi[2])
    return np.array([[cy * cp, -sy, 0.0], [sy * cp, cy, 0.0], [-sp, 0.0, 1.0]])


def kardan_rate(phi: FloatArray, phi_dot: FloatArray) -> FloatArray:
    """K_dot(phi, phi_dot) @ phi_dot, the velocity-product term of omega_dot (eq. 4).

    omega_dot = K(phi) phi_ddot + K_dot phi_dot for roll-pitch-yaw angles [rad/s^2].
    """
    cp, sp = np.cos(phi[1]), np.sin(phi[1])
    cy, sy = np.cos(phi[2]), np.sin(phi[2])
    dr, dp, dy = phi_dot
    return np.array(
        [
            (-sy * dy * cp - cy * sp * dp) * dr - cy * dy * dp,
            (cy * dy * cp - sy * sp * dp) * dr - sy * dy * dp,
            -cp * dp * dr,
        ]
    )


def cable_vectors(robot: RobotModel, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cable vectors l_i = b_i - (r_P + R_P p_i) (eq. 1) and rotated anchors R_P p_i.

    Returns
    -------
    l : (m, d) ndarray  cable vectors in frame B [m], pointing from platform to base.
    rp : (m, d) ndarray  platform anchors rotated into frame B [m].
    """
    x = np.asarray(x, dtype=float)
    if x.shape != (robot.pose_size,):
        raise InputError(
            f"pose must have {robot.pose_size} entries for dof {robot.dof}, got shape {x.shape}"
        )
    if not np.all(np.isfinite(x)):
        raise InputError(f"pose contains NaN or Inf: {x}")
    if robot.dof == 2:
        rp = robot.p
        r = x
    elif robot.dof == 3:
        rp = robot.p @ rotation_planar(x[2]).T
        r = x[:2]
    else:
        rp = robot.p @ rotation_rpy(x[3:]).T
        r = x[:3]
    return robot.b - r - rp, rp


def structure_matrix(robot: RobotModel, x: FloatArray, min_length: float = 1e-9) -> FloatArray:
    """Structure matrix A^T(x), n x m (eq. 3): column i is [v_i; (R p_i) x v_i].

    v_i = l_i / ||l_i|| is the unit cable direction (eq. 2), so A^T f is the wrench the
    cables exert on the platform and equilibrium reads A^T f = -w.

    Raises SingularPoseError when a cable is shorter than ``min_length`` [m].

    >>> from cdpr_core.robot import robot_from_dict
    >>> rob = robot_from_dict(dict(name="sq", dof=2, base_anchors=[[0, 0], [1, 0], [1, 1],
    ...     [0, 1]], f_min=1, f_max=10, mass=1))
    >>> np.round(structure_matrix(rob, np.array([0.5, 0.5])), 4)
    array([[-0.7071,  0.7071,  0.7071, -0.7071],
           [-0.7071, -0.7071,  0.7071,  0.7071]])
    """
    l_vec, rp = cable_vectors(robot, x)
    length = np.sqrt(np.einsum("ij,ij->i", l_vec, l_vec))
    if np.any(length < min_length):
        i = int(np.argmin(length))
        raise SingularPoseError(f"cable {i} has zero length at pose {np.asarray(x)}")
    v = l_vec / length[:, None]
    if robot.dof == 2:
        return np.ascontiguousarray(v.T)
    if robot.dof == 3:
        torque = rp[:, 0] * v[:, 1] - rp[:, 1] * v[:, 0]
        return np.vstack([v.T, torque])
    return np.vstack([v.T, np.cross(rp, v).T])
