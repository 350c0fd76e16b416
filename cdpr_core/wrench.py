"""Desired platform wrench of the rescue controller (Boumann & Bruckmann 2020, eqs. 4, 14, 15).

The controller asks the cables for a virtual force: an attractive potential field towards
the goal (eq. 14) plus damping, and for compensation of gravity and, for a rigid body, of
the gyroscopic terms w_C of eq. (4). With the paper's sign A^T f = -w this gives

    w = w_E - w_C - (F_att + F_D)                                        (eq. 15)

where w_E is gravity (the only external wrench here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .geometry import kardan_matrix, kardan_rate, rotation_rpy
from .robot import RobotModel

__all__ = [
    "FieldGains",
    "attractive_force",
    "desired_wrench",
    "gravity_wrench",
    "gyroscopic_wrench",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FieldGains:
    """Gains of the attractive field and damping.

    zeta : field scaling [N/m] (translation); the paper uses 400.
    rho0 : switch from quadratic to conic potential [m]; the paper uses 0.2.
    Dp : translational damping [N s/m]; the paper uses 110.
    zeta_rot : rotational field scaling [N m/rad] (rigid bodies only).
    rho0_rot : conic switch of the rotational field [rad].
    Dp_rot : rotational damping [N m s/rad].
    """

    zeta: float = 400.0
    rho0: float = 0.2
    Dp: float = 110.0
    zeta_rot: float = 20.0
    rho0_rot: float = 0.2
    Dp_rot: float = 4.0


def attractive_force(r: FloatArray, r_goal: FloatArray, zeta: float, rho0: float) -> FloatArray:
    """F_att of eq. (14): -zeta (r - r_f) within rho0 of the goal, conic (|F| = zeta rho0) outside.

    >>> attractive_force(np.array([0.35, 0.5]), np.array([0.65, 0.5]), 400.0, 0.2)
    array([80., -0.])
    """
    e = r - r_goal
    rho = float(np.sqrt(e @ e))
    if rho <= rho0:
        return -zeta * e
    return -(rho0 * zeta / rho) * e


def gravity_wrench(robot: RobotModel) -> FloatArray:
    """w_E of gravity acting at the platform origin (the centre of gravity, eq. 4)."""
    g = robot.mass * robot.gravity
    if robot.dof == 2:
        return g.copy()
    if robot.dof == 3:
        return np.array([g[0], g[1], 0.0])
    return np.concatenate([g, np.zeros(3)])


def gyroscopic_wrench(
    robot: RobotModel, phi: FloatArray, phi_dot: FloatArray, dt_K: FloatArray | None = None
) -> FloatArray:
    """Rotational part of w_C in eq. (4): I (K_dot phi_dot) + (K phi_dot) x (I K phi_dot).

    I is the inertia tensor in frame B (R I_P R^T); K_dot phi_dot is computed analytically
    unless dt_K is given. Returns the 3 torques [N m].
    """
    R = rotation_rpy(phi)
    inertia = R @ robot.inertia @ R.T
    K = kardan_matrix(phi)
    omega = K @ phi_dot
    K_dot_phi_dot = kardan_rate(phi, phi_dot) if dt_K is None else dt_K
    return inertia @ K_dot_phi_dot + np.cross(omega, inertia @ omega)


def desired_wrench(
    robot: RobotModel, x: FloatArray, x_dot: FloatArray, x_goal: FloatArray, gains: FieldGains
) -> FloatArray:
    """w of eq. (15) at pose x and velocity x_dot, towards x_goal (pose vectors of the robot).

    Translation: w = m g - F_att(r) + Dp r_dot. Rigid bodies add an attractive field and
    damping on the orientation coordinates and compensate the gyroscopic terms of eq. (4).
    """
    d = 2 if robot.dof in (2, 3) else 3
    f_virtual = attractive_force(x[:d], x_goal[:d], gains.zeta, gains.rho0) - gains.Dp * x_dot[:d]
    w = gravity_wrench(robot)
    w[:d] -= f_virtual
    if robot.dof == 3:
        t = attractive_force(x[2:3], x_goal[2:3], gains.zeta_rot, gains.rho0_rot)
        w[2] -= t[0] - gains.Dp_rot * x_dot[2]
    elif robot.dof == 6:
        t = attractive_force(x[3:], x_goal[3:], gains.zeta_rot, gains.rho0_rot)
        w[3:] -= t - gains.Dp_rot * x_dot[3:]
        w[3:] -= gyroscopic_wrench(robot, x[3:], x_dot[3:])
    return w
