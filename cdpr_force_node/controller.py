"""One control cycle of the rescue controller, shared by the force node's tick and the
DDS-free scenario runner, so both run exactly the same code.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .distribution import DistributionResult, ForceDistributor, Producer
from .errors import CdprError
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
        AT = structure_matrix(robot, x)
        w = desired_wrench(robot, x, x_dot, x_goal, gains)
        return distributor.compute(AT, w), w
    except CdprError as err:
        return safe_hold(distributor, w, str(err)), w
