"""Forward-kinematics benchmark: microseconds per warm forward_kinematics call, median and p99.

For the shipped robots, the platform follows a smooth path at 2 kHz (about 0.1 m/s and
0.2 rad/s, so the warm start is the last cycle's pose, ~0.05 mm away); the lengths are its
cable lengths plus N(0, 1e-5 m) encoder noise. Timed in the same process on the same poses:
  FK        - forward_kinematics(robot, lengths, x_last) (LM, numpy), all cables intact
  FK (C)    - compiled.CompiledFk(robot).solve(lengths, x_last) (csrc/fk.c, same maths)
  C broken  - the same with cable 0 left out
  A^T       - geometry.structure_matrix(robot, x), the baseline (one numpy evaluation)
  deleted   - forward_kinematics.deleted_residuals (the detector's per-cable residual)
and prints FK / A^T (how many structure-matrix evaluations a numpy FK call costs), the
numpy / C ratio, the mean LM steps, and the compiled FK against the issue's targets
(20 us for ipanema1, 10 us for the planar robots).

Run: .venv/bin/python bench/fk.py [--calls 5000]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cdpr_core.compiled import CompiledFk
from cdpr_core.forward_kinematics import cable_lengths, deleted_residuals, forward_kinematics
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import load_robot

ROOT = Path(__file__).resolve().parent.parent
DT = 0.0005  # [s]
TARGET_US = {2: 10.0, 3: 10.0, 6: 20.0}


def path(robot, calls: int) -> np.ndarray:
    """Poses on a slow Lissajous path around the workspace centre, one per 2 kHz cycle."""
    centre = np.zeros(robot.pose_size)
    centre[: robot.workspace.shape[0]] = robot.workspace.mean(axis=1)
    t = np.arange(calls) * DT
    amp = np.full(robot.pose_size, 0.15)
    if robot.dof == 6:
        amp[3:] = 0.1
    w = 1.0 + 0.3 * np.arange(robot.pose_size)  # [rad/s]: ~0.1-0.2 m/s
    return centre + amp * np.sin(np.outer(t, w) + np.arange(robot.pose_size))


def time_it(fn, args: list[tuple]) -> tuple[np.ndarray, list]:
    out, results = np.empty(len(args)), []
    clock = time.perf_counter_ns
    for i, a in enumerate(args):
        t0 = clock()
        r = fn(*a)
        out[i] = clock() - t0
        results.append(r)
    return out / 1e3, results


def warm_fk(solve, lengths: np.ndarray, x_true: np.ndarray, intact) -> tuple[np.ndarray, list]:
    """Time FK calls, each warm-started at the previous call's result (as the node will)."""
    times, results = np.empty(len(lengths)), []
    x = x_true[0].copy()
    clock = time.perf_counter_ns
    for i, rho in enumerate(lengths):
        t0 = clock()
        r = solve(rho, x, intact)
        times[i] = clock() - t0
        x = r.x
        results.append(r)
    return times / 1e3, results


def bench(robot, calls: int, rng) -> str:
    x_true = path(robot, calls)
    lengths = np.array([cable_lengths(robot, x) for x in x_true])
    lengths += rng.normal(0.0, 1e-5, lengths.shape)
    numpy_fk = lambda rho, x, intact: forward_kinematics(robot, rho, x, intact)  # noqa: E731
    c_fk = CompiledFk(robot).solve
    for solve in (numpy_fk, c_fk):
        warm_fk(solve, lengths[:200], x_true[:200], None)  # warm-up
    t_at, _ = time_it(lambda x: structure_matrix(robot, x), [(x,) for x in x_true])
    t_fk, res = warm_fk(numpy_fk, lengths, x_true, None)
    t_c, res_c = warm_fk(c_fk, lengths, x_true, None)
    broken = np.arange(robot.m) != 0
    t_br, _ = warm_fk(c_fk, lengths, x_true, broken)
    t_del, _ = time_it(
        lambda r: deleted_residuals(robot, r.x, r.residual), [(r,) for r in res[: calls // 5]]
    )
    err = max(np.max(np.abs(r.x - x)) for r, x in zip(res_c, x_true, strict=True))
    same = max(np.max(np.abs(r.x - q.x)) for r, q in zip(res_c, res, strict=True))
    steps = np.mean([r.iterations for r in res_c])
    ok = all(r.converged for r in res_c)
    cell = lambda a: f"{np.median(a):.1f} / {np.percentile(a, 99):.1f}"  # noqa: E731
    target = TARGET_US[robot.dof]
    return (
        f"| {robot.name} | {robot.m} | {robot.dof} | {cell(t_fk)} | {cell(t_c)} | "
        f"{cell(t_br)} | {cell(t_at)} | {np.median(t_fk) / np.median(t_at):.1f} | "
        f"{np.median(t_fk) / np.median(t_c):.1f} | {cell(t_del)} | {steps:.2f} | "
        f"{'yes' if ok else 'NO'} | {err:.1e} | {same:.0e} | {target:.0f} "
        f"({'met' if np.median(t_c) <= target else 'missed'}) |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--calls", type=int, default=5000, help="calls per robot (default 5000)")
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    print(f"{args.calls} warm calls per robot; times in microseconds (median / p99)")
    print(
        "| robot | m | dof | FK (numpy) | FK (C) | C, cable 0 broken | A^T (baseline) | "
        "numpy FK / A^T | numpy / C | deleted residuals | LM steps | all converged | "
        "max error [m, rad] | C - numpy | target, C median |"
    )
    print("|" + "---|" * 15)
    for name in ("paper_planar_3", "paper_planar_4", "paper_r2_frame", "ipanema1"):
        print(bench(load_robot(ROOT / "config/robots" / f"{name}.yaml"), args.calls, rng))


if __name__ == "__main__":
    main()
