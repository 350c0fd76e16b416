"""One control cycle of the rescue controller, shared by the force node's tick and the
DDS-free scenario runner, so both run exactly the same code.

On the compiled backend the cycle is compiled too: csrc/controller.c writes A^T(x) and w
straight into the kernel's buffers (geometry.py and wrench.py stay the reference, and
test_compiled holds the two to each other).
"""

from __future__ import annotations

import math
from operator import le as _le

import numpy as np
from numpy.typing import NDArray

from . import compiled as _compiled
from .distribution import DistributionResult, ForceDistributor, Producer
from .errors import CdprError, InputError, SingularPoseError
from .geometry import structure_matrix
from .robot import RobotModel
from .wrench import FieldGains, desired_wrench

__all__ = ["controller_step", "guard_forces", "safe_hold"]

FloatArray = NDArray[np.float64]


def safe_hold(distributor: ForceDistributor, w: FloatArray, status: str) -> DistributionResult:
    """f_min on the intact cables and 0 N on removed ones: what a winch can always hold."""
    forces = np.where(distributor.active, distributor.f_min, 0.0)
    return DistributionResult(forces, Producer.SAFE_HOLD, False, w, status)


def guard_forces(
    res: DistributionResult, w: FloatArray, distributor: ForceDistributor
) -> tuple[DistributionResult, FloatArray, str]:
    """The output guard, the last step before a setpoint is published: whatever produced
    ``res``, every force is finite, an intact cable's force is in [f_min, f_max] and a
    removed cable's is exactly 0 N; the wrench w and the residual are finite.

    Returns (res, w, "") when they are; otherwise the safe hold (f_min on the intact cables,
    0 N on removed ones, status "output guard: <cause>"), a finite w and the cause.

    >>> d = ForceDistributor(1, [0.0, 0.0], [10.0, 10.0])
    >>> nc = Producer.NEAREST_CORNER
    >>> bad = DistributionResult(np.array([np.nan, 5.0]), nc, False, np.zeros(1))
    >>> held, w, cause = guard_forces(bad, np.zeros(1), d)
    >>> held.forces, held.producer.name, cause
    (array([0., 0.]), 'SAFE_HOLD', 'nearest_corner commanded nan N on cable 0')

    # called from the 2 kHz tick
    """
    # Plain Python on m <= 20 floats: ~1 us, a quarter of the same checks in numpy calls.
    # NaN fails every comparison, +-Inf one of two: lo <= f <= hi checks it all.
    f, (lo, hi) = res.forces.tolist(), distributor.out_bounds
    if len(f) == len(lo) and all(map(_le, lo, f)) and all(map(_le, f, hi)):
        if _all_finite(w) and _all_finite(res.residual):
            return res, w, ""
        cause = f"{res.producer.name.lower()} gave a non-finite wrench or residual"
    else:
        cause = _force_fault(res, distributor.out_lo, distributor.out_hi, distributor.active)
    w = w if w.shape == (distributor.n,) and _all_finite(w) else np.zeros(distributor.n)
    return safe_hold(distributor, w, f"output guard: {cause}"), w, cause


def _all_finite(a: FloatArray) -> bool:
    # called from the 2 kHz tick (a sum would be cheaper, but may overflow and warn)
    return all(map(math.isfinite, a.tolist()))


def _force_fault(res: DistributionResult, lo: FloatArray, hi: FloatArray, active) -> str:
    """What is wrong with the forces, for the log and /diagnostics (the first bad cable)."""
    who = res.producer.name.lower()
    f = np.asarray(res.forces, dtype=float)
    if f.shape != lo.shape:
        return f"{who} gave {f.shape} forces for {lo.shape[0]} cables"
    bad = np.flatnonzero(~((f >= lo) & (f <= hi)))
    i = int(bad[0])
    if not active[i]:
        return f"{who} commanded {f[i]:.6g} N on removed cable {i}"
    if not math.isfinite(f[i]):
        return f"{who} commanded {f[i]} N on cable {i}"
    return f"{who} commanded {f[i]:.6g} N on cable {i}, outside [{lo[i]:.6g}, {hi[i]:.6g}] N"


def controller_step(
    robot: RobotModel,
    distributor: ForceDistributor,
    x: FloatArray,
    x_dot: FloatArray,
    x_goal: FloatArray,
    gains: FieldGains,
) -> tuple[DistributionResult, FloatArray]:
    """A^T(x) (eq. 3), the desired wrench w (eq. 15) and its distribution over the cables.

    A singular pose or a bad state yields the safe hold instead of an exception: the 2 kHz
    loop must always publish bounded forces.

    # called from the 2 kHz tick
    """
    w = np.zeros(robot.n)
    try:
        kernel = distributor.kernel
        if kernel is not None:
            return _compiled_step(robot, distributor, kernel, x, x_dot, x_goal, gains)
        AT = structure_matrix(robot, x)
        w = desired_wrench(robot, x, x_dot, x_goal, gains)
        return distributor.compute(AT, w), w
    except CdprError as err:
        if not _all_finite(w):  # an absurd state (|v| ~ 1e155) overflows the wrench
            w = np.zeros(robot.n)
        return safe_hold(distributor, w, str(err)), w


# The compiled controllers of the (robot, goal, gains) in use: a node has one or two
# (a parameter change), a scenario sweep a few.
_controllers: dict[tuple, tuple[RobotModel, _compiled.CompiledController]] = {}


def _compiled_step(
    robot: RobotModel,
    distributor: ForceDistributor,
    kernel: _compiled.CompiledKernel,
    x: FloatArray,
    x_dot: FloatArray,
    x_goal: FloatArray,
    gains: FieldGains,
) -> tuple[DistributionResult, FloatArray]:
    # called from the 2 kHz tick
    x, x_dot = np.asarray(x, dtype=float), np.asarray(x_dot, dtype=float)
    goal = np.asarray(x_goal, dtype=float)
    if x.shape != (robot.pose_size,) or x_dot.shape != (robot.pose_size,):
        raise InputError(
            f"pose and rate must have {robot.pose_size} entries for dof {robot.dof}, "
            f"got shapes {x.shape} and {x_dot.shape}"
        )
    key = (id(robot), goal.tobytes(), gains)
    entry = _controllers.get(key)
    if entry is None or entry[0] is not robot:
        if len(_controllers) > 16:
            _controllers.clear()
        entry = _controllers[key] = (robot, _compiled.CompiledController(robot, goal, gains))
    code = entry[1].wrench_into(x, x_dot, kernel)
    if code == _compiled.WRENCH_BAD_POSE:
        raise InputError(f"pose contains NaN or Inf: {x}")
    if code > 0:
        raise SingularPoseError(f"cable {code - 1} has zero length at pose {x}")
    return distributor.compute_loaded(), kernel.w.copy()
