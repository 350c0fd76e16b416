"""Campaign of issue #14: random finite extreme inputs through controller_step and the
distributor, every robot in config/robots, every method, both backends, with and without
breaks. Counts what the methods themselves returned out of bounds or non-finite, what the
output guard replaced, and what would have left the node after the guard (must be 0).

    python bench/extreme_campaign.py [cases per (robot, backend, method)] [seed]
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

from cdpr_core.controller import controller_step, guard_forces
from cdpr_core.distribution import DistributorConfig, ForceDistributor, Method
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import load_robot
from cdpr_core.wrench import FieldGains

ROBOTS = sorted((Path(__file__).resolve().parents[1] / "config" / "robots").glob("*.yaml"))


def _extreme(rng: np.random.Generator, size: int) -> np.ndarray:
    mag = 10.0 ** rng.uniform(-300.0, 300.0, size)
    v = rng.choice([-1.0, 1.0], size) * mag
    ordinary = rng.random(size) < 0.3
    v[ordinary] = rng.uniform(-1.0, 1.0, ordinary.sum())
    return v


def _bad(f: np.ndarray, dist: ForceDistributor) -> bool:
    return not (
        np.isfinite(f).all()
        and np.all(f[~dist.active] == 0.0)
        and np.all(f[dist.active] >= dist.f_min[dist.active])
        and np.all(f[dist.active] <= dist.f_max[dist.active])
    )


def main(cases: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    warnings.simplefilter("ignore")  # overflow warnings of absurd states are expected
    total = method_bad = trips = leaked = 0
    for path in ROBOTS:
        robot = load_robot(path)
        centre = np.zeros(robot.pose_size)
        if robot.workspace is not None:
            centre[: robot.workspace.shape[0]] = robot.workspace.mean(axis=1)
        for backend in ("compiled", "numpy"):
            for method in Method:
                n_cases = cases if method not in (Method.SLACK_QP, Method.AUTO_QP) else cases // 4
                for _ in range(n_cases):
                    cfg = DistributorConfig(
                        method=method, backend=backend, p=float(rng.choice([2.0, 20.0, 200.0]))
                    )
                    dist = ForceDistributor(robot.n, robot.f_min, robot.f_max, cfg)
                    if rng.random() < 0.5:
                        for i in rng.choice(robot.m, rng.integers(1, robot.m + 1), replace=False):
                            dist.remove_cable(int(i))
                    if rng.random() < 0.5:
                        x = centre + _extreme(rng, robot.pose_size)
                        xd = _extreme(rng, robot.pose_size)
                        res, w = controller_step(robot, dist, x, xd, centre, FieldGains())
                    else:
                        w = _extreme(rng, robot.n)
                        res = dist.compute(structure_matrix(robot, centre), w)
                    total += 1
                    bad = _bad(res.forces, dist) or not np.isfinite(res.residual).all()
                    method_bad += bad
                    out, w_out, cause = guard_forces(res, w, dist)
                    trips += bool(cause)
                    if bad and method_bad <= 5:
                        print(f"  {path.stem} {backend} {method} {res.status!r}: {cause}")
                    leaked += _bad(out.forces, dist) or not (
                        np.isfinite(w_out).all() and np.isfinite(out.residual).all()
                    )
    print(
        f"{total} cases ({len(ROBOTS)} robots x 2 backends x {len(Method)} methods, seed {seed}): "
        f"{method_bad} bad results from the methods, {trips} guard trips, "
        f"{leaked} bad setpoints after the guard"
    )
    return int(leaked > 0)


if __name__ == "__main__":
    args = sys.argv[1:]
    sys.exit(main(int(args[0]) if args else 400, int(args[1]) if len(args) > 1 else 14))
