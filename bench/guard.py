"""Cost of the output guard on the 2 kHz path: controller_step alone against
controller_step + guard_forces, in the same process, interleaved (best of several runs).

    python bench/guard.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cdpr_core.controller import controller_step, guard_forces
from cdpr_core.distribution import DistributorConfig, ForceDistributor
from cdpr_core.robot import load_robot
from cdpr_core.wrench import FieldGains

ROBOTS = Path(__file__).resolve().parents[1] / "config" / "robots"


def _best(fns, n: int = 100, runs: int = 200) -> list[float]:
    """Per-call time of each function: the minimum over ``runs`` interleaved batches of
    ``n`` calls (the minimum filters out a shared, loaded machine's preemptions)."""
    best = [np.inf] * len(fns)
    for _ in range(runs):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best[i] = min(best[i], (time.perf_counter() - t0) / n)
    return best


def _case(name: str, backend: str) -> None:
    robot = load_robot(ROBOTS / f"{name}.yaml")
    x = np.zeros(robot.pose_size)
    x[: robot.workspace.shape[0]] = robot.workspace.mean(axis=1)
    xd, goal, gains = np.full(robot.pose_size, 0.1), x + 0.05, FieldGains()
    dist = ForceDistributor(robot.n, robot.f_min, robot.f_max, DistributorConfig(backend=backend))

    def step():
        return controller_step(robot, dist, x, xd, goal, gains)

    def guarded():
        res, w = controller_step(robot, dist, x, xd, goal, gains)
        return guard_forces(res, w, dist)

    res, w = step()
    a, b, guard = _best([step, guarded, lambda: guard_forces(res, w, dist)])
    print(
        f"{name:15s} {backend:8s} step {a * 1e6:7.2f} us, step + guard {b * 1e6:7.2f} us, "
        f"ratio {b / a:5.3f}; guard alone {guard * 1e6:5.2f} us ({res.producer.name})"
    )


def main() -> None:
    for name in ("paper_r2_frame", "ipanema1"):
        for backend in ("compiled", "numpy"):
            _case(name, backend)


if __name__ == "__main__":
    main()
