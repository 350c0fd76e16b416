"""Kernel benchmark: microseconds per force-distribution call, median and p99.

For the shipped robots and random robots with m = 3 ... 12 cables (intact and with one
broken cable), times on the same smoothly varying inputs:
  feasible  - the puncture method (feasibility check + feasible forces)
  NCM       - the nearest corner method alone
  switching - what the force node calls each cycle (puncture, else the exact LP fallback,
              else nearest corner)
  certificate / simplex - the shares of switching's calls where the exact fallback's
              stored separating direction proved the wrench infeasible / the simplex ran
  no LP     - switching without the exact fallback (exact_fallback=False)
  today     - switching on the kernel before the exact fallback existed (BASELINE_COMMIT's
              csrc/distribute.c, built into a temporary directory with setup.py's flags and
              swapped into the same distributor): the baseline of the p99 ratio
              switching / today (issue #16: at most 2x); "-" when git or gcc is missing
  numpy     - the same switching call on the numpy reference backend
  QP        - OSQP's warm-started slack QP (eq. 10), the optimisation baseline
and prints each method's ratio to the QP (QP time / method time) measured in this run.

Run: .venv/bin/python bench/kernel.py [--calls 10000] [--quick] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from cdpr_core.distribution import Backend, DistributorConfig, ForceDistributor, Method
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import load_robot, robot_from_dict

ROOT = Path(__file__).resolve().parent.parent
BASELINE_COMMIT = "9853c03"  # main before the sw16 merge (added5e): no exact fallback yet


def baseline_kernel(commit: str = BASELINE_COMMIT) -> ctypes.PyDLL | None:
    """cdpr_run of csrc/distribute.c at ``commit``, compiled as setup.py does (its
    cdpr_problem_t is today's without the trailing ``exact`` field, so the same struct
    works); None when git or gcc fails."""
    tmp = Path(tempfile.mkdtemp(prefix="cdpr_baseline_"))
    src, so = tmp / "distribute.c", tmp / "distribute_baseline.so"
    try:
        text = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{commit}:cdpr_core/csrc/distribute.c"],
            check=True, capture_output=True, text=True,
        ).stdout  # fmt: skip
        src.write_text(text)
        subprocess.run(
            ["gcc", "-O3", "-fno-math-errno", "-fPIC", "-shared", str(src), "-o", str(so), "-lm"],
            check=True, capture_output=True,
        )  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return None
    lib = ctypes.PyDLL(str(so))
    lib.cdpr_run.argtypes = [ctypes.c_void_p, ctypes.c_int]
    lib.cdpr_run.restype = ctypes.c_int
    return lib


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


def bench_robot(robot, calls: int, broken: bool, rng, old=None) -> dict[str, np.ndarray]:
    data = list(inputs(robot, calls, rng))
    res = {}
    for name, method, backend in (
        ("feasible", Method.AUTO, Backend.AUTO),
        ("NCM", Method.NEAREST_CORNER, Backend.AUTO),
        ("switching", Method.AUTO, Backend.AUTO),
        ("nolp", Method.AUTO, Backend.AUTO),
        ("today", Method.AUTO, Backend.AUTO),
        ("numpy", Method.AUTO, Backend.NUMPY),
        ("QP", Method.SLACK_QP, Backend.AUTO),
    ):
        exact = name not in ("nolp", "today")
        cfg = DistributorConfig(method=method, backend=backend, exact_fallback=exact)
        d = ForceDistributor(robot.n, robot.f_min, robot.f_max, cfg)
        if broken:
            d.remove_cable(0)
        if name == "today":
            if old is None or d.kernel is None:
                continue
            d.kernel._fn = old.cdpr_run  # same buffers and struct, the old code
        fn = d.feasible_forces if name == "feasible" else d.compute
        time_calls(fn, data[: min(200, calls)])  # warm-up
        k0 = d.kernel.fallback_counts if name == "switching" and d.kernel else (0, 0)
        res[name] = time_calls(fn, data)
        if name == "switching" and d.kernel is not None:
            k1 = d.kernel.fallback_counts
            res["fallback"] = np.array([k1[0] - k0[0], k1[1] - k0[1]]) / len(data)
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
    ap.add_argument("--only", nargs="*", default=None, help="robot names to print (all built)")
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
    old = baseline_kernel()
    print(f"today = csrc/distribute.c at {BASELINE_COMMIT}" + ("" if old else ": not built"))
    head = (
        "| robot | m | n | broken | feasible share | puncture | nearest corner | "
        "switching | certificate / simplex | no LP | today | p99 ratio | switching (numpy) | "
        "slack QP (OSQP) | QP/switching |"
    )
    print(head)
    print("|" + "---|" * 15)
    for robot in robots:
        for broken in (False, True):
            if broken and robot.m - 1 < 1:
                continue
            if args.only is not None and robot.name not in args.only:
                rng.uniform(0, 2 * np.pi, robot.m)  # inputs()'s draw: same cases as a full run
                continue
            r = bench_robot(robot, calls, broken, rng, old)
            cell = lambda a: f"{np.median(a):.1f} / {np.percentile(a, 99):.1f}"  # noqa: E731
            ratio = np.median(r["QP"]) / np.median(r["switching"])
            if "today" in r:
                today = cell(r["today"])
                p99 = f"{np.percentile(r['switching'], 99) / np.percentile(r['today'], 99):.2f}x"
            else:
                today = p99 = "-"
            fb = r.get("fallback")
            fb = f"{fb[0]:.2f} / {fb[1]:.2f}" if fb is not None else "-"
            print(
                f"| {robot.name} | {robot.m - broken} | {robot.n} | {'yes' if broken else 'no'} "
                f"| {r['feasible_share'][0]:.2f} | {cell(r['feasible'])} | {cell(r['NCM'])} | "
                f"{cell(r['switching'])} | {fb} | {cell(r['nolp'])} | {today} | {p99} | "
                f"{cell(r['numpy'])} | {cell(r['QP'])} | {ratio:.1f}x |",
                flush=True,
            )


if __name__ == "__main__":
    main()
