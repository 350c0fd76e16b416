"""Forward kinematics: measured cable lengths -> platform pose (and pose rate).

Inverse kinematics (Boumann & Bruckmann 2020, eq. 1): the length of cable i at pose x is
rho_i(x) = ||l_i(x)||, l_i = b_i - (r_P + R(x) p_i). Its Jacobian follows from eq. 2-3::

    d rho_i = v_i . d l_i = -v_i . (d r_P + omega x R p_i) = -[v_i; R p_i x v_i] . [d r_P; omega]

so d rho / d [r_P; omega] = -A, A = (A^T)^T the transpose of the structure matrix
(:func:`geometry.structure_matrix`). For dof 6 the pose holds roll-pitch-yaw angles phi and
omega = K(phi) phi_dot (:func:`geometry.kardan_matrix`), so

    J(x) = d rho / d x = -A(x) blkdiag(E_3, K(phi))          (dof 2, 3: J = -A)

Forward kinematics solves min_x ||rho(x) - rho_meas||^2 over the intact cables with a
damped Gauss-Newton (Levenberg-Marquardt) iteration, warm-started at the last pose; each
step solves the least-squares problem [J; sqrt(lambda) E] dx = [-res; 0] by SVD
(``numpy.linalg.lstsq``), never the normal equations. The pose rate follows from the
length rates by least squares through the same J (:func:`pose_rate`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError, SingularPoseError
from .geometry import cable_vectors, kardan_matrix, rotation_rpy
from .robot import RobotModel

__all__ = [
    "FkResult",
    "cable_lengths",
    "deleted_residuals",
    "forward_kinematics",
    "forward_kinematics_cold",
    "length_jacobian",
    "lengths_from_joints",
    "pose_rate",
    "pose_rate_from_joint_rates",
    "seed_grid",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class FkResult:
    """Outcome of a forward-kinematics solve.

    Attributes
    ----------
    x : (n,) ndarray
        Pose estimate (the last iterate, also when not converged) [m, rad].
    residual : (m,) ndarray
        rho_i(x) - rho_meas,i for every cable [m] (broken cables included, not fitted;
        NaN where the measured length is NaN).
    cond : float
        2-norm condition number of J over the intact cables at x (inf: rank deficient).
    iterations : int
        Number of LM steps taken.
    converged : bool
        True if the step fell below ``xtol`` at a well-conditioned, consistent pose.
    reason : str
        "" when converged, else why not (fewer cables than dof, singular, inconsistent...).
    """

    x: FloatArray
    residual: FloatArray
    cond: float
    iterations: int
    converged: bool
    reason: str


def cable_lengths(robot: RobotModel, x: ArrayLike) -> FloatArray:
    """Cable lengths rho_i = ||b_i - r_P - R p_i|| [m] at pose x (eq. 1).

    >>> from cdpr_core.robot import robot_from_dict
    >>> rob = robot_from_dict(dict(name="sq", dof=2, base_anchors=[[0, 0], [1, 0], [1, 1],
    ...     [0, 1]], f_min=1, f_max=10, mass=1))
    >>> np.round(cable_lengths(rob, [0.0, 0.0]), 4)
    array([0.    , 1.    , 1.4142, 1.    ])
    """
    l_vec, _ = cable_vectors(robot, np.asarray(x, dtype=float))
    return np.sqrt(np.einsum("ij,ij->i", l_vec, l_vec))


def length_jacobian(robot: RobotModel, x: ArrayLike, min_length: float = 1e-9) -> FloatArray:
    """J = d rho / d x, (m, n): -A for dof 2 and 3, -A blkdiag(E_3, K(phi)) for dof 6.

    Raises SingularPoseError when a cable is shorter than ``min_length`` [m].

    >>> from cdpr_core.robot import robot_from_dict
    >>> rob = robot_from_dict(dict(name="sq", dof=2, base_anchors=[[0, 0], [1, 0], [1, 1],
    ...     [0, 1]], f_min=1, f_max=10, mass=1))
    >>> np.round(length_jacobian(rob, [0.5, 0.5]), 4)
    array([[ 0.7071,  0.7071],
           [-0.7071,  0.7071],
           [-0.7071, -0.7071],
           [ 0.7071, -0.7071]])
    """
    return _lengths_and_jacobian(robot, np.asarray(x, dtype=float), min_length)[1]


def _lengths_and_jacobian(
    robot: RobotModel, x: FloatArray, min_length: float
) -> tuple[FloatArray, FloatArray]:
    """rho(x) (m,) and J(x) (m, n) in one pass over the cable vectors."""
    l_vec, rp = cable_vectors(robot, x)
    rho = np.sqrt(np.einsum("ij,ij->i", l_vec, l_vec))
    if np.any(rho < min_length):
        i = int(np.argmin(rho))
        raise SingularPoseError(f"cable {i} has zero length at pose {x}: platform at its pulley")
    v = l_vec / rho[:, None]
    if robot.dof == 2:
        return rho, -v
    if robot.dof == 3:
        torque = rp[:, 0] * v[:, 1] - rp[:, 1] * v[:, 0]
        return rho, -np.column_stack([v, torque])
    return rho, -np.hstack([v, np.cross(rp, v) @ kardan_matrix(x[3:])])


def forward_kinematics(
    robot: RobotModel,
    lengths: ArrayLike,
    x0: ArrayLike,
    intact: ArrayLike | None = None,
    xtol: float = 1e-10,
    max_iter: int = 30,
    max_cond: float = 1e6,
    max_rms_residual: float = 0.01,
    min_length: float = 1e-9,
) -> FkResult:
    """Pose x with rho(x) = lengths over the intact cables, by LM from the warm start x0.

    Parameters
    ----------
    robot : RobotModel
    lengths : (m,) array_like
        Measured cable lengths rho_meas [m]; entries of broken cables may be NaN.
    x0 : (n,) array_like
        Start pose (the last pose) [m, rad].
    intact : (m,) bool array_like, optional
        Cables used in the fit; default all.
    xtol : float
        Converged when the infinity norm of the step is <= xtol [m, rad].
    max_iter : int
        Maximum number of LM steps.
    max_cond : float
        A J with a larger condition number is a singular pose (not converged).
    max_rms_residual : float
        A fit with a larger RMS residual over the intact cables [m] is inconsistent.
    min_length : float
        A cable shorter than this [m] is at its pulley (singular).

    Returns
    -------
    FkResult

    Raises
    ------
    InputError : wrong sizes, or non-finite x0 or lengths of intact cables.
    """
    rho_meas, x, mask = _inputs(robot, lengths, x0, intact)
    n_used = int(mask.sum())
    if n_used < robot.pose_size:
        reason = f"{n_used} intact cables cannot determine {robot.pose_size} pose coordinates"
        return _result(robot, x, rho_meas, np.inf, 0, reason)
    short = np.flatnonzero(mask & (rho_meas < min_length))
    if short.size:
        i = int(short[0])
        reason = f"singular pose: cable {i} length {rho_meas[i]:.3g} m < {min_length} m"
        return _result(robot, x, rho_meas, np.inf, 0, reason)
    x, s, it, reason = _levenberg_marquardt(robot, rho_meas, x, mask, xtol, max_iter, min_length)
    cond = float(s[0] / s[-1]) if s[-1] > 0.0 else np.inf
    if not reason and cond > max_cond:
        reason = f"singular pose: cond(J) = {cond:.3g} > {max_cond:.3g}"
    res = _result(robot, x, rho_meas, cond, it, reason)
    rms = float(np.sqrt(np.mean(res.residual[mask] ** 2)))
    if not res.reason and rms > max_rms_residual:
        reason = f"inconsistent lengths: rms residual {rms:.3g} m > {max_rms_residual} m"
        return FkResult(res.x, res.residual, cond, it, False, reason)
    return res


def _inputs(
    robot: RobotModel, lengths: ArrayLike, x0: ArrayLike, intact: ArrayLike | None
) -> tuple[FloatArray, FloatArray, BoolArray]:
    rho = np.asarray(lengths, dtype=float)
    x = np.array(x0, dtype=float)
    mask = np.ones(robot.m, bool) if intact is None else np.asarray(intact, dtype=bool)
    if rho.shape != (robot.m,) or mask.shape != (robot.m,):
        raise InputError(f"lengths and intact must have {robot.m} entries, got {rho.shape}")
    if x.shape != (robot.pose_size,) or not np.all(np.isfinite(x)):
        raise InputError(f"start pose must be {robot.pose_size} finite numbers, got {x}")
    if not np.all(np.isfinite(rho[mask])):
        raise InputError(f"lengths of intact cables contain NaN or Inf: {rho}")
    return rho, x, mask


def _levenberg_marquardt(
    robot: RobotModel,
    rho_meas: FloatArray,
    x: FloatArray,
    mask: BoolArray,
    xtol: float,
    max_iter: int,
    min_length: float,
) -> tuple[FloatArray, FloatArray, int, str]:
    """LM on res(x) = rho(x) - rho_meas: dx = argmin ||J dx + res||^2 + lambda ||dx||^2.

    lambda starts at 0 (Gauss-Newton); a step that raises the cost is rejected and lambda
    grows tenfold (at least to 1e-3 max diag(J^T J)); an accepted step shrinks it tenfold.
    Returns the pose, the singular values of J at it, the steps taken and a failure reason.
    """
    n = robot.pose_size
    try:
        rho, J = _lengths_and_jacobian(robot, x, min_length)
    except SingularPoseError as err:
        return x, np.zeros(n), 0, f"singular pose: {err}"
    res, J = rho[mask] - rho_meas[mask], J[mask]
    cost, lam, s = res @ res, 0.0, np.linalg.svd(J, compute_uv=False)
    for it in range(1, max_iter + 1):
        dx, s_step = _lm_step(J, res, lam)
        if lam == 0.0:
            s = s_step
        try:
            rho_new, J_new = _lengths_and_jacobian(robot, x + dx, min_length)
            res_new = rho_new[mask] - rho_meas[mask]
            cost_new = res_new @ res_new
        except SingularPoseError:
            cost_new = np.inf
        small = np.max(np.abs(dx)) <= xtol
        if cost_new <= cost or small:
            if np.isfinite(cost_new):
                x, res, J, cost = x + dx, res_new, J_new[mask], cost_new
            if small:
                return x, s if lam == 0.0 else np.linalg.svd(J, compute_uv=False), it, ""
            lam = 0.0 if lam < 1e-12 else lam / 10.0
        else:
            lam = max(10.0 * lam, 1e-3 * float(np.max(np.einsum("ij,ij->j", J, J))))
    return x, np.linalg.svd(J, compute_uv=False), max_iter, f"no convergence in {max_iter} steps"


def _lm_step(J: FloatArray, res: FloatArray, lam: float) -> tuple[FloatArray, FloatArray]:
    """Least-squares step of [J; sqrt(lam) E] dx = [-res; 0] and the system's singular values."""
    if lam > 0.0:
        n = J.shape[1]
        J = np.vstack([J, np.sqrt(lam) * np.eye(n)])
        res = np.concatenate([res, np.zeros(n)])
    dx, _, _, s = np.linalg.lstsq(J, -res, rcond=None)
    return dx, s


def _result(
    robot: RobotModel,
    x: FloatArray,
    rho_meas: FloatArray,
    cond: float,
    it: int,
    reason: str,
) -> FkResult:
    residual = cable_lengths(robot, x) - rho_meas
    return FkResult(x, residual, cond, it, not reason, reason)


def seed_grid(robot: RobotModel, per_axis: int = 3) -> FloatArray:
    """Seeds for a cold start: a per_axis^k grid over the workspace box (k position axes,
    interior points at (j + 0.5) / per_axis of each side), orientation zero, (s, n).

    Without a ``workspace`` in the robot file the box is that of the base anchors.
    """
    box = robot.workspace
    if box is None:
        box = np.column_stack([robot.b.min(axis=0), robot.b.max(axis=0)])
    frac = (np.arange(per_axis) + 0.5) / per_axis
    axes = [lo + frac * (hi - lo) for lo, hi in box]
    pos = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
    seeds = np.zeros((pos.shape[0], robot.pose_size))
    seeds[:, : pos.shape[1]] = pos
    return seeds


def forward_kinematics_cold(
    robot: RobotModel,
    lengths: ArrayLike,
    intact: ArrayLike | None = None,
    seeds: ArrayLike | None = None,
    solve: Callable[[FloatArray, FloatArray, BoolArray], FkResult] | None = None,
    **options: float,
) -> FkResult:
    """Forward kinematics without a last pose: LM from each seed (default :func:`seed_grid`),
    keeping the converged result with the smallest residual (else the smallest residual),
    its angles in the principal range.

    Planar and spatial rigid bodies can have several exact solutions (assembly modes): the
    cold start returns one of them; only a warm start knows which one the robot is in.

    ``options`` are passed to :func:`forward_kinematics`; ``solve(lengths, x0, intact)``
    replaces that call (a compiled twin, :meth:`compiled.CompiledFk.solve`, with its own
    options). Stops at the first converged seed whose RMS residual is below 1e-9 m (an
    exact fit).
    """
    seeds = seed_grid(robot) if seeds is None else np.atleast_2d(np.asarray(seeds, float))
    mask = np.ones(robot.m, bool) if intact is None else np.asarray(intact, dtype=bool)
    best: FkResult | None = None
    rho = np.asarray(lengths, dtype=float)
    for x0 in seeds:
        if solve is not None:
            res = solve(rho, x0, mask)
        else:
            res = forward_kinematics(robot, rho, x0, mask, **options)  # type: ignore[arg-type]
        key = (not res.converged, _rms(res.residual[mask]))
        if best is None or key < (not best.converged, _rms(best.residual[mask])):
            best = res
        if res.converged and key[1] < 1e-9:
            break
    assert best is not None, "seeds must not be empty"
    return replace(best, x=_principal_angles(robot, best.x))


def _principal_angles(robot: RobotModel, x: FloatArray) -> FloatArray:
    """The same pose with theta in (-pi, pi] (dof 3) or roll, yaw in (-pi, pi] and pitch in
    [-pi/2, pi/2] (dof 6, read back from R = Rz(yaw) Ry(pitch) Rx(roll))."""
    x = x.copy()
    if robot.dof == 3:
        x[2] = np.arctan2(np.sin(x[2]), np.cos(x[2]))
    elif robot.dof == 6:
        R = rotation_rpy(x[3:])
        x[3:] = [
            np.arctan2(R[2, 1], R[2, 2]),
            np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)),
            np.arctan2(R[1, 0], R[0, 0]),
        ]
    return x


def _rms(r: FloatArray) -> float:
    return float(np.sqrt(np.mean(r**2))) if r.size else np.inf


def deleted_residuals(
    robot: RobotModel,
    x: ArrayLike,
    residual: ArrayLike,
    intact: ArrayLike | None = None,
    min_redundancy: float = 0.05,
) -> FloatArray:
    """Per-cable residual with the cable left out of the fit, e_i / (1 - h_ii) [m].

    h_ii is the leverage of cable i, the diagonal of the hat matrix H = J J^+ (from a QR of
    J over the intact cables: h_ii = ||Q_i||^2). For the linearised fit, e_i / (1 - h_ii) is
    exactly cable i's length minus the length the other cables predict: a cable that
    disagrees shows its full error instead of spreading it over the others.

    Length noise of std sigma gives the deleted residual a std of sigma / sqrt(1 - h_ii):
    cables with 1 - h_ii < ``min_redundancy`` (the others barely check them; m = n gives 0)
    are NaN, as are broken cables.
    """
    mask = np.ones(robot.m, bool) if intact is None else np.asarray(intact, dtype=bool)
    e = np.asarray(residual, dtype=float)
    J = length_jacobian(robot, x)[mask]
    q, _ = np.linalg.qr(J)
    h = np.einsum("ij,ij->i", q, q)
    out = np.full(robot.m, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        out[mask] = np.where(1.0 - h >= min_redundancy, e[mask] / (1.0 - h), np.nan)
    return out


def pose_rate(
    robot: RobotModel, x: ArrayLike, length_rates: ArrayLike, intact: ArrayLike | None = None
) -> FloatArray:
    """Pose rate x_dot = J^+ rho_dot by least squares over the intact cables [m/s, rad/s].

    rho_dot = J x_dot (for dof 6, x_dot holds the RPY rates). Solved with
    ``numpy.linalg.lstsq`` (SVD), not the normal equations.
    """
    mask = np.ones(robot.m, bool) if intact is None else np.asarray(intact, dtype=bool)
    rate = np.asarray(length_rates, dtype=float)
    if rate.shape != (robot.m,) or not np.all(np.isfinite(rate[mask])):
        raise InputError(f"length rates must be {robot.m} numbers (finite where intact)")
    J = length_jacobian(robot, x)[mask]
    return np.linalg.lstsq(J, rate[mask], rcond=None)[0]


def _winch_arrays(robot: RobotModel) -> tuple[FloatArray, FloatArray]:
    if robot.winches is None:
        raise InputError(f"robot '{robot.name}' has no 'winches' section")
    gain = np.array([w.sign * w.length_per_rad for w in robot.winches])
    return gain, np.array([w.length_at_zero for w in robot.winches])


def lengths_from_joints(robot: RobotModel, q: ArrayLike) -> FloatArray:
    """Cable lengths rho = l_0 + sign * length_per_rad * q [m] of joint positions q [rad]."""
    gain, l0 = _winch_arrays(robot)
    return l0 + gain * np.asarray(q, dtype=float)


def pose_rate_from_joint_rates(
    robot: RobotModel, x: ArrayLike, q_dot: ArrayLike, intact: ArrayLike | None = None
) -> FloatArray:
    """Pose rate from joint velocities q_dot [rad/s]: rho_dot = sign * length_per_rad * q_dot,
    then :func:`pose_rate`."""
    gain, _ = _winch_arrays(robot)
    return pose_rate(robot, x, gain * np.asarray(q_dot, dtype=float), intact)
