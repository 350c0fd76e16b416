"""Break detector bench (issue #15): false detections on noisy joint states of an intact
robot, and the detection latency of a break, offline (ROS-free), with the force node's
joint_states pipeline: cdpr_core.cell_estimator (JointMap.decode, PoseEstimator, SetpointWindow,
detector_residuals) + BreakDetector, closed through controller_step on the estimated pose.

The cell: the sim's own model, cdpr_core.cell_plant.WinchCell with its CellParams defaults
(drive lag 2 ms, force-rate limit, 1 ms sensor delay, tension noise 0.5 N, 16-bit encoder,
velocity noise, the unloaded drum's runaway under its last torque up to the velocity limit),
coupled with cdpr_core.dynamics.euler_cromer_step at 1 kHz as the sim couples them. The
detector's thresholds are the force node's parameter defaults (cdpr_force_node.params).

Runs, in simulated time (default 10 min in all):
  rescue    the paper's r = 2 rescue (paper_r2_frame, cable 1 broken and known from t = 0,
            start [0.35, 0.8] m -> goal [0.75, 0.75] m), 3 s episodes: half the time
  rest      all cables intact at the goal: the other half
  breaks    at rest, each cable broken in turn at a random time (--breaks trials):
            the latency [ms] from the break to the joint state that completes the debounce

Prints the false detections (count, and per simulated minute) and the latencies. Speed
is not measured (see bench/fk.py, bench/loop.py).

Run: .venv/bin/python bench/detector.py [--minutes 10] [--breaks 20] [--seed 1]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from cdpr_core.break_detector import BreakDetector  # noqa: E402
from cdpr_core.cell_estimator import JointMap, PoseEstimator, SetpointWindow, detector_residuals  # noqa: E402
from cdpr_core.cell_plant import CellParams, WinchCell  # noqa: E402
from cdpr_core.controller import controller_step, safe_hold  # noqa: E402
from cdpr_core.distribution import DistributorConfig, ForceDistributor  # noqa: E402
from cdpr_core.dynamics import break_cable, euler_cromer_step, initial_state  # noqa: E402
from cdpr_core.robot import RobotModel, load_robot, resolve_robot_file  # noqa: E402
from cdpr_core.wrench import FieldGains  # noqa: E402
from cdpr_force_node.params import FORCE_PARAMS  # noqa: E402

DT = 1e-3  # s, the cell's joint-state period
START, GOAL = np.array([0.35, 0.8]), np.array([0.75, 0.75])  # m, the r = 2 rescue
EPISODE = 3.0  # s


@dataclass(frozen=True)
class Thresholds:
    """The detector's thresholds, by default the force node's parameter defaults."""

    tension_low: float
    setpoint_high: float
    setpoint_window: float
    residual_max: float
    runaway_rate: float
    debounce: int
    fk_max_residual: float

    @classmethod
    def node_defaults(cls) -> Thresholds:
        d = {s.name: s.default for s in FORCE_PARAMS()}
        return cls(d["break_tension_low"], d["break_setpoint_high"],
                   d["break_setpoint_window"], d["break_residual_max"],
                   d["break_runaway_rate"], d["break_debounce"], d["fk_max_residual"])  # fmt: skip


@dataclass
class Outcome:
    steps: int = 0
    false: list = field(default_factory=list)  # (t, cable, kinds)
    detected: list = field(default_factory=list)  # (t, cable, kinds)
    fk_failures: int = 0


def _distributor(robot: RobotModel, removed: set[int]) -> ForceDistributor:
    config = DistributorConfig(p=20.0, exact_fallback=True)  # the force node's defaults
    dist = ForceDistributor(robot.n, robot.f_min, robot.f_max, config)
    for i in sorted(removed):
        dist.remove_cable(i)
    return dist


def run(
    robot: RobotModel,
    x0: np.ndarray,
    seconds: float,
    rng: np.random.Generator,
    th: Thresholds,
    known_broken: frozenset[int] = frozenset(),
    break_at: tuple[int, float] | None = None,
) -> Outcome:
    """One closed-loop run; detections of a cable other than ``break_at``'s (or any before
    its time) are false."""
    jm = JointMap(robot)
    est = PoseEstimator(robot, th.fk_max_residual)
    det = BreakDetector(robot.m, th.tension_low, th.setpoint_high, th.residual_max,
                        th.runaway_rate, th.debounce)  # fmt: skip
    window = SetpointWindow(robot.m, th.setpoint_window)
    gains = FieldGains()
    dist = _distributor(robot, set(known_broken))
    fk_intact = np.ones(robot.m, bool)
    fk_intact[list(known_broken)] = False
    state = initial_state(robot, x0)
    for i in known_broken:
        state = break_cable(state, i)
    # the sim holds f_min before the first setpoint; one seed per run from the bench's stream
    cell = WinchCell(robot, CellParams(seed=int(rng.integers(2**63))),
                     np.full(robot.m, robot.f_min), state)  # fmt: skip
    names = jm.names
    out = Outcome()
    broken = False
    for k in range(round(seconds / DT)):
        t = k * DT
        if break_at is not None and not broken and t >= break_at[1]:
            state, broken = break_cable(state, break_at[0]), True
        # --- the cell measures the truth (delayed, noisy), as the sim publishes it ---
        sample = cell.sense(robot, state, DT)
        # --- the force node's pipeline on the joint state ---
        rho_m, rate_m, f_m = jm.decode(names, sample.position, sample.velocity, sample.effort)
        e = est.update(rho_m, rate_m, fk_intact)
        out.fk_failures += not e.ok
        res_e = detector_residuals(robot, e.fk, e.used, 0.5 * th.residual_max, lengths=rho_m)
        found = det.update(f_m, window.minimum(t), res_e, rate_m, fk_intact)
        for ev in found:
            real = break_at is not None and ev.cable == break_at[0] and t >= break_at[1]
            (out.detected if real else out.false).append((t, ev.cable, ev.kinds))
            fk_intact[ev.cable] = False
            est.reset()
            dist.remove_cable(ev.cable)
        if e.ok:
            res, _ = controller_step(robot, dist, e.x, e.x_dot, GOAL, gains)
        else:
            res = safe_hold(dist, np.zeros(robot.n), e.status)
        window.push(t, res.forces)
        # --- drives and platform (the sim's step: drive lag, then eq. 4) ---
        state = euler_cromer_step(robot, state, cell.drive(res.forces, DT), DT)
        out.steps += 1
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="simulated minutes in all")
    ap.add_argument("--breaks", type=int, default=20, help="break trials (at rest)")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    robot = load_robot(resolve_robot_file("paper_r2_frame"))
    rng = np.random.default_rng(a.seed)
    th = Thresholds.node_defaults()
    wall = time.perf_counter()
    half = 30.0 * a.minutes
    false, steps, fk_fail = [], 0, 0
    episodes = max(1, round(half / EPISODE))
    for _ in range(episodes):
        o = run(robot, START, EPISODE, rng, th, known_broken=frozenset({1}))
        false += [("rescue", *f) for f in o.false]
        steps, fk_fail = steps + o.steps, fk_fail + o.fk_failures
    o = run(robot, GOAL, half, rng, th)
    false += [("rest", *f) for f in o.false]
    steps, fk_fail = steps + o.steps, fk_fail + o.fk_failures
    minutes = steps * DT / 60.0
    print(f"false detections: {len(false)} in {minutes:.1f} simulated min "
          f"({episodes} rescue episodes of {EPISODE:.0f} s + {half:.0f} s at rest), "
          f"{len(false) / minutes:.3f} per min; unusable poses: {fk_fail}", flush=True)  # fmt: skip
    for f in false[:10]:
        print("  ", f)
    latencies, missed = [], 0
    for j in range(a.breaks):
        cable = j % robot.m
        tb = 0.3 + rng.uniform(0.0, 0.2)
        o = run(robot, GOAL, tb + 0.05, rng, th, break_at=(cable, tb))
        if o.detected:
            t, c, kinds = o.detected[0]
            latencies.append(((t - tb) * 1e3, cable, kinds))
        else:
            missed += 1
        false += o.false
    lat = np.array([x[0] for x in latencies]) if latencies else np.array([np.nan])
    print(f"breaks at rest: {len(latencies)} of {a.breaks} detected within 50 ms, latency "
          f"mean {np.mean(lat):.2f} ms, max {np.max(lat):.2f} ms (break -> the joint state "
          f"completing the debounce); missed {missed}")  # fmt: skip
    for c in range(robot.m):
        per = [x for x in latencies if x[1] == c]
        if per:
            kinds = sorted({k for x in per for k in x[2]})
            print(f"  cable {c}: max {max(x[0] for x in per):.2f} ms, evidence {kinds}")
    print(f"(wall time {time.perf_counter() - wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
