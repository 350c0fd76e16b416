"""One control cycle of the rescue controller, shared by the force node's tick and the
DDS-free scenario runner, so both run exactly the same code.

On the compiled backend the cycle is compiled too: csrc/controller.c writes A^T(x) and w
straight into the kernel's buffers (geometry.py and wrench.py stay the reference, and
test_compiled holds the two to each other).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from . import compiled as _compiled
from .distribution import DistributionResult, ForceDistributor, Producer
from .errors import CdprError, InputError, SingularPoseError
from .geometry import structure_matrix
from .robot import RobotModel
from .wrench import FieldGains, desired_wrench

__all__ = ["controller_step", "safe_hold"]

FloatArray = NDArray[np.float64]


def safe_hold(distributor: ForceDistributor, w: FloatArray, status: str) -> DistributionResult:
    """f_min on the intact cables and 0 N on removed ones: what a winch can always hold."""
    forces = np.where(distributor.active, distributor.f_min, 0.0)
    return DistributionResult(forces, Producer.SAFE_HOLD, False, w, status)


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
