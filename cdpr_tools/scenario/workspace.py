"""Static (wrench-feasible) workspace maps before and after a cable break (paper Fig. 5).

A pose is in the static workspace when A^T(x) f = -w_E (gravity only, no motion) has a
solution f in [f_min, f_max] (eqs. 3, 8). The map is computed with the scenario's feasible
method (puncture or improved closed form, as the controller uses) and cross-checked against
a linear-programming feasibility test (``scipy.optimize.linprog``, HiGHS), which decides
the question exactly. scipy is an experiment/test-only dependency: it is imported inside
:func:`lp_feasible` only, never by the runtime code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr_core.distribution import FeasibleMethod, improved_closed_form, puncture
from cdpr_core.errors import CdprError
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import RobotModel
from cdpr_core.wrench import gravity_wrench

from .config import Scenario

__all__ = ["WorkspaceMap", "lp_feasible", "scenario_workspaces", "static_workspace"]

FloatArray = NDArray[np.float64]


@dataclass
class WorkspaceMap:
    """Feasibility on a grid of two pose coordinates.

    xs, ys : (nx,), (ny,) grid coordinates; feasible, lp : (ny, nx) bool maps (the feasible
    method's and the LP's verdict).
    """

    label: str
    robot: RobotModel
    xs: FloatArray
    ys: FloatArray
    feasible: NDArray[np.bool_]
    lp: NDArray[np.bool_] | None

    def stats(self) -> dict[str, Any]:
        """Coverage fractions and the agreement with the LP."""
        out: dict[str, Any] = {
            "label": self.label,
            "cables": self.robot.m,
            "points": int(self.feasible.size),
            "feasible_fraction": float(self.feasible.mean()),
        }
        if self.lp is not None:
            out["lp_fraction"] = float(self.lp.mean())
            out["agree_fraction"] = float((self.lp == self.feasible).mean())
            out["feasible_not_lp"] = int((self.feasible & ~self.lp).sum())
            out["lp_not_feasible"] = int((self.lp & ~self.feasible).sum())
        return out


def lp_feasible(AT: FloatArray, w: FloatArray, f_min: FloatArray, f_max: FloatArray) -> bool:
    """Exact test: is there f with A^T f = -w, f_min <= f <= f_max (eq. 8)? (LP, HiGHS)."""
    from scipy.optimize import linprog  # experiment-only dependency

    res = linprog(
        np.zeros(AT.shape[1]),
        A_eq=AT,
        b_eq=-w,
        bounds=list(zip(f_min, f_max, strict=True)),
        method="highs",
    )
    return bool(res.status == 0)


def static_workspace(
    robot: RobotModel,
    pose: FloatArray,
    axes: tuple[int, int],
    box: FloatArray,
    grid: tuple[int, int],
    feasible_method: FeasibleMethod = FeasibleMethod.PUNCTURE,
    with_lp: bool = True,
    label: str = "",
) -> WorkspaceMap:
    """Map the static workspace of ``robot`` over ``box`` (pose coordinates ``axes``)."""
    xs = np.linspace(box[0, 0], box[0, 1], grid[0])
    ys = np.linspace(box[1, 0], box[1, 1], grid[1])
    feas = np.zeros((ys.size, xs.size), dtype=bool)
    lp = np.zeros_like(feas) if with_lp else None
    w = gravity_wrench(robot)
    method = puncture if feasible_method is FeasibleMethod.PUNCTURE else improved_closed_form
    x = np.array(pose, dtype=float)
    for j, y in enumerate(ys):
        for i, xv in enumerate(xs):
            x[axes[0]], x[axes[1]] = xv, y
            try:
                AT = structure_matrix(robot, x)
            except CdprError:
                continue  # on an anchor: not in the workspace
            feas[j, i] = method(AT, w, robot.f_min, robot.f_max) is not None
            if lp is not None:
                lp[j, i] = lp_feasible(AT, w, robot.f_min, robot.f_max)
    return WorkspaceMap(label, robot, xs, ys, feas, lp)


def scenario_workspaces(
    scenario: Scenario, grid: tuple[int, int] | None = None, with_lp: bool = True
) -> tuple[WorkspaceMap, WorkspaceMap]:
    """Static workspace of the scenario's robot before and after its cable breaks."""
    robot = scenario.robot
    box = scenario.workspace_box
    if box is None:
        lo = np.minimum(robot.b.min(axis=0), 0.0)[:2]
        box = np.array([[lo[0], robot.b[:, 0].max()], [lo[1], robot.b[:, 1].max()]])
    pose = scenario.workspace_pose if scenario.workspace_pose is not None else scenario.goal
    keep = [i for i in range(robot.m) if i not in scenario.broken_cables]
    g = grid or scenario.workspace_grid
    args = (pose, scenario.workspace_axes, box, g, scenario.feasible_method, with_lp)
    before = static_workspace(robot, *args, label=f"before break ({robot.m} cables)")
    after_robot = robot.subset(keep)
    after = static_workspace(after_robot, *args, label=f"after break ({after_robot.m} cables)")
    return before, after
