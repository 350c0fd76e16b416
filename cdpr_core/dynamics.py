"""Platform dynamics of the CDPR simulator (Boumann & Bruckmann 2020, eq. 4 and section 4.1).

Plain numpy, no ROS: the simulator node and the DDS-free scenario runner both use it.

Equation of motion (eq. 4), solved for the pose acceleration::

    M_p(x) x_ddot + w_C(x, x_dot) - w_E = A^T(x) f

* dof 2, planar point mass      : m_p r_ddot = A^T f + m_p g
* dof 3, planar rigid body      : [m_p r_ddot; I_zz theta_ddot] = A^T f + [m_p g; 0]
* dof 6, spatial, roll-pitch-yaw: M_p = blkdiag(m_p E, I K), I = R I_P R^T in frame B,
  w_C = [0; I (K_dot phi_dot) + (K phi_dot) x (I K phi_dot)], w_E = [m_p g; 0]

The cables pull along their *current* directions (A^T at the current pose x). A broken
cable pulls nothing; a commanded force that is negative is clipped to 0 N (cables cannot
push) and one that is NaN/Inf counts as 0 N. There is no upper clip: the simulator applies
what the controller commands (the controller is responsible for f_max).

Integration is semi-implicit (Euler–Cromer) with a fixed step, as in the paper (section 4.1,
dt = 1 ms)::

    v_{k+1} = v_k + a_k dt,    x_{k+1} = x_k + v_{k+1} dt

Example (a 1 kg point mass on four cables, all broken: free fall)::

    >>> from cdpr_core.robot import robot_from_dict
    >>> rob = robot_from_dict(dict(name="sq", dof=2, base_anchors=[[0, 0], [1, 0], [1, 1],
    ...     [0, 1]], f_min=1, f_max=10, mass=1))
    >>> s = initial_state(rob, [0.5, 0.5])
    >>> for i in range(4):
    ...     s = break_cable(s, i)
    >>> s = euler_cromer_step(rob, s, np.full(4, 5.0), 0.001)
    >>> s.x_ddot, s.applied_forces
    (array([ 0.  , -9.81]), array([0., 0., 0., 0.]))
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr_core.errors import InputError, SingularPoseError
from cdpr_core.geometry import kardan_matrix, kardan_rate, rotation_rpy, structure_matrix
from cdpr_core.robot import RobotModel
from cdpr_core.wrench import gravity_wrench, gyroscopic_wrench

__all__ = [
    "SimState",
    "accelerations",
    "angular_kinematics",
    "braked_step",
    "break_cable",
    "effective_forces",
    "euler_cromer_step",
    "initial_state",
    "quaternion_from_rpy",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class SimState:
    """State of the simulated platform after an integration step (all in frame B, SI units).

    Attributes
    ----------
    x : (n,) ndarray
        Pose vector: dof 2 [x, y] [m]; dof 3 [x, y, theta] [m, rad];
        dof 6 [x, y, z, roll, pitch, yaw] [m, rad].
    x_dot : (n,) ndarray
        Its time derivative [m/s, rad/s] (for dof 6 the RPY rates, not omega).
    x_ddot : (n,) ndarray
        The acceleration a_k used by the step that produced this state [m/s^2, rad/s^2].
    t : float
        Simulated time [s] (k dt after k steps from t = 0).
    intact : (m,) bool ndarray
        False for a broken cable.
    applied_forces : (m,) ndarray
        Cable forces actually applied in the last step [N] (clipped, 0 for broken cables).
    """

    x: FloatArray
    x_dot: FloatArray
    x_ddot: FloatArray
    t: float
    intact: BoolArray
    applied_forces: FloatArray


def initial_state(
    robot: RobotModel, x: ArrayLike, x_dot: ArrayLike | None = None, t: float = 0.0
) -> SimState:
    """State at rest (or with velocity x_dot) at pose x, all cables intact, no force applied.

    Raises InputError for a wrong size or non-finite entries, SingularPoseError when a
    cable has zero length at x.

    >>> from cdpr_core.robot import robot_from_dict
    >>> rob = robot_from_dict(dict(name="sq", dof=2, base_anchors=[[0, 0], [1, 0], [1, 1],
    ...     [0, 1]], f_min=1, f_max=10, mass=1))
    >>> initial_state(rob, [0.5, 0.5]).intact
    array([ True,  True,  True,  True])
    """
    n = robot.pose_size
    pose = _vector(x, n, "initial pose")
    vel = np.zeros(n) if x_dot is None else _vector(x_dot, n, "initial velocity")
    structure_matrix(robot, pose)  # raises on a singular pose
    zeros = np.zeros(n)
    return SimState(pose, vel, zeros, float(t), np.ones(robot.m, dtype=bool), np.zeros(robot.m))


def effective_forces(forces: ArrayLike, intact: BoolArray) -> FloatArray:
    """Forces the cables can really exert [N]: NaN/Inf -> 0, negative -> 0, broken -> 0.

    >>> effective_forces([5.0, -2.0, np.nan, 7.0], np.array([True, True, True, False]))
    array([5., 0., 0., 0.])
    """
    f = np.array(forces, dtype=float)
    if f.shape != intact.shape:
        raise InputError(f"forces must have {intact.shape[0]} entries, got shape {f.shape}")
    f[~np.isfinite(f) | ~intact] = 0.0
    return np.maximum(f, 0.0)


def accelerations(
    robot: RobotModel,
    x: FloatArray,
    x_dot: FloatArray,
    forces: ArrayLike,
    intact: BoolArray | None = None,
    min_cos_pitch: float = 1e-6,
) -> FloatArray:
    """Pose acceleration x_ddot from eq. (4) with the cable wrench A^T(x) f (eq. 3).

    Parameters
    ----------
    robot : RobotModel
    x, x_dot : (n,) ndarray
        Pose and pose rate (see SimState).
    forces : (m,) array_like
        Commanded cable forces [N]; passed through :func:`effective_forces`.
    intact : (m,) bool ndarray, optional
        Cable mask; default all intact.
    min_cos_pitch : float
        dof 6 only: |cos(pitch)| below this is the RPY singularity (K not invertible).

    Returns
    -------
    (n,) ndarray  [m/s^2, rad/s^2]

    Raises
    ------
    InputError : wrong sizes or non-finite pose/velocity.
    SingularPoseError : a cable of zero length, or pitch at +-90 deg for dof 6.
    """
    mask = np.ones(robot.m, dtype=bool) if intact is None else np.asarray(intact, dtype=bool)
    f = effective_forces(forces, mask)
    x_dot = _vector(x_dot, robot.pose_size, "velocity")
    wrench = structure_matrix(robot, x) @ f + gravity_wrench(robot)  # A^T f + w_E
    if robot.dof == 2:
        return wrench / robot.mass
    if robot.dof == 3:
        return wrench / np.array([robot.mass, robot.mass, robot.inertia[2, 2]])
    return _spatial_accelerations(robot, x, x_dot, wrench, min_cos_pitch)


def _spatial_accelerations(
    robot: RobotModel, x: FloatArray, x_dot: FloatArray, wrench: FloatArray, min_cos_pitch: float
) -> FloatArray:
    """Solve eq. (4) for dof 6: m_p r_ddot = F; I K phi_ddot = tau - w_C,rot."""
    phi, phi_dot = x[3:], x_dot[3:]
    if abs(np.cos(phi[1])) < min_cos_pitch:
        raise SingularPoseError(f"pitch {phi[1]} rad is at the roll-pitch-yaw singularity")
    R = rotation_rpy(phi)
    IK = (R @ robot.inertia @ R.T) @ kardan_matrix(phi)
    torque = wrench[3:] - gyroscopic_wrench(robot, phi, phi_dot)
    return np.concatenate([wrench[:3] / robot.mass, np.linalg.solve(IK, torque)])


def euler_cromer_step(robot: RobotModel, state: SimState, forces: ArrayLike, dt: float) -> SimState:
    """One semi-implicit Euler step of length dt [s] (section 4.1).

    a_k = x_ddot(x_k, v_k, f) (eq. 4), v_{k+1} = v_k + a_k dt, x_{k+1} = x_k + v_{k+1} dt.
    The returned state carries a_k as x_ddot and the forces really applied. Raises like
    :func:`accelerations`; the input state is never modified.
    """
    if not (np.isfinite(dt) and dt > 0.0):
        raise InputError(f"step size dt must be > 0 s, got {dt}")
    f = effective_forces(forces, state.intact)
    a = accelerations(robot, state.x, state.x_dot, f, state.intact)
    v = state.x_dot + a * dt
    return SimState(state.x + v * dt, v, a, state.t + dt, state.intact, f)


def break_cable(state: SimState, index: int) -> SimState:
    """Copy of state with cable ``index`` (zero-based) broken; breaking it again is a no-op.

    Raises InputError for an index outside 0 .. m-1 (or not an integer).
    """
    m = state.intact.shape[0]
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or not 0 <= index < m:
        raise InputError(f"cable index {index!r} is unknown: the robot has cables 0 .. {m - 1}")
    intact = state.intact.copy()
    intact[index] = False
    forces = state.applied_forces.copy()
    forces[index] = 0.0
    return replace(state, intact=intact, applied_forces=forces)


def braked_step(state: SimState, dt: float) -> SimState:
    """One step with the drums locked (a drive's holding brake): the cable lengths are
    frozen, so the platform, held by its taut cables, stays where it is. Modelled
    kinematically: same pose, zero rate and acceleration; applied_forces keeps the last
    forces (the brake's reaction forces are not modelled).

    >>> from cdpr_core.robot import robot_from_dict
    >>> rob = robot_from_dict(dict(name="sq", dof=2, base_anchors=[[0, 0], [1, 0], [1, 1],
    ...     [0, 1]], f_min=1, f_max=10, mass=1))
    >>> s = braked_step(initial_state(rob, [0.4, 0.5], [1.0, 0.0]), 0.001)
    >>> s.x, s.x_dot, round(s.t, 6)
    (array([0.4, 0.5]), array([0., 0.]), 0.001)
    """
    zero = np.zeros_like(state.x_dot)
    return replace(state, x_dot=zero, x_ddot=zero.copy(), t=state.t + dt)


def angular_kinematics(robot: RobotModel, state: SimState) -> tuple[FloatArray, FloatArray]:
    """Angular velocity omega and acceleration omega_dot in frame B [rad/s, rad/s^2].

    dof 6: omega = K phi_dot, omega_dot = K phi_ddot + K_dot phi_dot (eq. 4's Kardan
    relation); dof 3: about z; dof 2: zeros.
    """
    if robot.dof == 2:
        return np.zeros(3), np.zeros(3)
    if robot.dof == 3:
        return np.array([0.0, 0.0, state.x_dot[2]]), np.array([0.0, 0.0, state.x_ddot[2]])
    phi, phi_dot = state.x[3:], state.x_dot[3:]
    K = kardan_matrix(phi)
    return K @ phi_dot, K @ state.x_ddot[3:] + kardan_rate(phi, phi_dot)


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll) (geometry.rotation_rpy).

    >>> np.round(quaternion_from_rpy(0.0, 0.0, np.pi / 2), 4)
    array([0.    , 0.    , 0.7071, 0.7071])
    """
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return (
        float(sr * cp * cy - cr * sp * sy),
        float(cr * sp * cy + sr * cp * sy),
        float(cr * cp * sy - sr * sp * cy),
        float(cr * cp * cy + sr * sp * sy),
    )


def _vector(value: ArrayLike, size: int, what: str) -> FloatArray:
    arr = np.array(value, dtype=float)
    if arr.shape != (size,):
        raise InputError(f"{what} must have {size} entries, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what} contains NaN or Inf: {arr}")
    return arr
