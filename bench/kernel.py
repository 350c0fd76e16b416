"""Kernel benchmark: microseconds per force-distribution call, median and p99.

For the shipped robots and random robots with m = 3 ... 12 cables (intact and with one
broken cable), times on the same smoothly varying inputs:
  feasible  - the puncture method (feasibility check + feasible forces)
  NCM       - the nearest corner method alone
  switching - what the force node calls each cycle (puncture, else the exact LP fallback,
              else nearest corner)
  no LP     - switching without the exact fallback (exact_fallback=False): the baseline
              of the p99 ratio switching / no LP (issue #16: at most 2x)
  numpy     - the same switching call on the numpy reference backend
  QP        - OSQP's warm-started slack QP (eq. 10), the optimisation baseline
and prints each method's ratio to the QP (QP time / method time) measured in this run.

Run: .venv/bin/python bench/kernel.py [--calls 10000] [--quick]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cdpr_core.distribution import Backend, DistributorConfig, ForceDistributor, Method
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import load_robot, robot_from_dict

ROOT = Path(__file__).resolve().parent.parent


def random_robot(m: int, n: int, rng: np.random.Generator):
    """A random robot with m cables and n DOF (2: point mass, 3: planar body, 6: spatial)."""
    d = 2 if n in (2, 3) else 3
    b = rng.uniform(-1.0, 1.0, (m, d))
    b = b / np.linalg.norm(b, axis=1, keepdims=True) * 2.0
    p = np.zeros((m, d)) if n == 2 else rng.uniform(-0.15, 0.15, (m, d))
    data = dict(
        name=f"random_m{m}_n{n}",
        dof=n,
        base_anchors=b.tolist(),
        platform_anchors=p.tolist(),
        f_min=10.0,
        f_max=500.0,
        mass=5.0,
    )
    if n == 3:
        data["inertia"] = 0.1
    if n == 6:
        data["inertia"] = np.diag([0.1, 0.1, 0.1]).tolist()
    return robot_from_dict(data)


def inputs(robot, calls: int, rng: np.random.Generator):
    """A smooth path of (A^T, w): poses near the centre, wrenches from forces partly outside
    the box, so both the feasible and the infeasible branch are exercised."""
    centre = np.zeros(robot.pose_size)
    if robot.workspace is not None:
        centre[: robot.workspace.shape[0]] = robot.workspace.mean(axis=1)
    t = np.linspace(0.0, 2.0 * np.pi, calls)
    amp = 0.1 if robot.dof != 6 else 0.2
    poses = centre + amp * np.stack(
        [np.sin((k + 1) * t + k) for k in range(robot.pose_size)], axis=1
    )
    if robot.dof >= 3:
        poses[:, robot.pose_size - (1 if robot.dof == 3 else 3) :] *= 0.5
    lo, hi = robot.f_min, robot.f_max
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    phase = rng.uniform(0, 2 * np.pi, robot.m)
    for i, x in enumerate(poses):
        AT = structure_matrix(robot, x)
        f_true = mid + 1.3 * half * np.sin(3 * t[i] + phase)  # partly outside the box
        yield AT, -(AT @ f_true)


def time_calls(fn, data) -> np.ndarray:
    out = np.empty(len(data))
    clock = time.perf_counter_ns
    for i, (AT, w) in enumerate(data):
        t0 = clock()
        fn(AT, w)
        out[i] = clock() - t0
    return out / 1e3


def bench_robot(robot, calls: int, broken: bool, rng) -> dict[str, np.ndarray]:
    data = list(inputs(robot, calls, rng))
    res = {}
    for name, method, backend in (
        ("feasible", Method.AUTO, Backend.AUTO),
        ("NCM", Method.NEAREST_CORNER, Backend.AUTO),
        ("switching", Method.AUTO, Backend.AUTO),
        ("nolp", Method.AUTO, Backend.AUTO),
        ("numpy", Method.AUTO, Backend.NUMPY),
        ("QP", Method.SLACK_QP, Backend.AUTO),
    ):
        cfg = DistributorConfig(method=method, backend=backend, exact_fallback=name != "nolp")
        d = ForceDistributor(robot.n, robot.f_min, robot.f_max, cfg)
        if broken:
            d.remove_cable(0)
        fn = d.feasible_forces if name == "feasible" else d.compute
        time_calls(fn, data[: min(200, calls)])  # warm-up
        res[name] = time_calls(fn, data)
    d = ForceDistributor(robot.n, robot.f_min, robot.f_max)
    if broken:
        d.remove_cable(0)
    res["backend"] = d.backend_note
    res["feasible_share"] = np.array([np.mean([d.compute(AT, w).wrench_met for AT, w in data])])
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--calls", type=int, default=10000, help="calls per case (default 10000)")
    ap.add_argument("--quick", action="store_true", help="1000 calls, fewer robots (smoke run)")
    args = ap.parse_args()
    calls = 1000 if args.quick else args.calls
    rng = np.random.default_rng(1)
    robots = [
        load_robot(ROOT / "config/robots" / f)
        for f in ("paper_planar_3.yaml", "paper_planar_4.yaml", "ipanema1.yaml")
    ]
    ms = [(3, 2), (4, 2), (6, 3), (8, 6), (10, 6), (12, 6)]
    if args.quick:
        ms = [(4, 2), (8, 6)]
    robots += [random_robot(m, n, rng) for m, n in ms]
    print(
        f"{calls} calls per case; times in microseconds (median / p99); "
        f"ratio = QP median / switching median; backend of the first three columns: "
        f"{ForceDistributor(2, [1.0] * 3, [9.0] * 3).backend_note}"
    )
    head = (
        "| robot | m | n | broken | feasible share | puncture | nearest corner | "
        "switching | no LP | p99 ratio | switching (numpy) | slack QP (OSQP) | QP/switching |"
    )
    print(head)
    print("|" + "---|" * 13)
    for robot in robots:
        for broken in (False, True):
            if broken and robot.m - 1 < 1:
                continue
            r = bench_robot(robot, calls, broken, rng)
            cell = lambda a: f"{np.median(a):.1f} / {np.percentile(a, 99):.1f}"  # noqa: E731
            ratio = np.median(r["QP"]) / np.median(r["switching"])
            p99 = np.percentile(r["switching"], 99) / np.percentile(r["nolp"], 99)
            print(
                f"| {robot.name} | {robot.m - broken} | {robot.n} | {'yes' if broken else 'no'} "
                f"| {r['feasible_share'][0]:.2f} | {cell(r['feasible'])} | {cell(r['NCM'])} | "
                f"{cell(r['switching'])} | {cell(r['nolp'])} | {p99:.2f}x | {cell(r['numpy'])} | "
                f"{cell(r['QP'])} | {ratio:.1f}x |",
                flush=True,
            )


if __name__ == "__main__":
    main()
