"""Deterministic, DDS-free scenario runner: simulator dynamics + force node controller step.

Per step k (t_k = k dt), exactly what the two nodes do, without DDS in between:

1. scheduled cable breaks with t_break <= t_k + dt/2 are applied to the simulator state
   (``cdpr_core.dynamics.break_cable``, the sim node's rule), and the distributor drops
   the broken cable (the force node does this when the state message reports it);
2. the controller step of the force node's ``tick``: ``structure_matrix`` ->
   ``desired_wrench`` (eq. 15) -> ``ForceDistributor.compute``;
3. the simulator integrates one Euler-Cromer step (``euler_cromer_step``) with the forces
   computed ``command_delay`` steps earlier. With the default delay of 1 the forces
   computed from state k are applied in step k+1 -> k+2, as in the paper (section 4.1: "the
   according cable forces were set in the next simulation step"); before the first command
   arrives the simulator applies f_min on intact cables (the sim node's default command).

No second implementation of any equation lives here: the runner only sequences the core
(``cdpr_force_node``) and the simulator (``cdpr_core.dynamics``).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr_core.controller import controller_step
from cdpr_core.distribution import (
    DistributionResult,
    DistributorConfig,
    ForceDistributor,
)
from cdpr_core.dynamics import SimState, break_cable, euler_cromer_step, initial_state
from cdpr_core.errors import CdprError
from cdpr_core.robot import RobotModel
from cdpr_core.wrench import FieldGains

from .config import Scenario

__all__ = [
    "ScenarioResult",
    "make_distributor",
    "run_scenario",
    "timed_controller_step",
]

FloatArray = NDArray[np.float64]


def make_distributor(scenario: Scenario) -> ForceDistributor:
    """The force node's distributor for the scenario's robot, method and p."""
    robot = scenario.robot
    cfg = DistributorConfig(
        method=scenario.method,
        feasible_method=scenario.feasible_method,
        p=scenario.p,
        D1=scenario.D1,
        D2=scenario.D2,
        exact_fallback=scenario.exact_fallback,
        max_force_rate=scenario.max_force_rate,
        period=scenario.dt,
        blend_margin=scenario.blend_margin,
    )
    return ForceDistributor(robot.n, robot.f_min, robot.f_max, cfg)


def timed_controller_step(
    robot: RobotModel,
    distributor: ForceDistributor,
    x: FloatArray,
    x_dot: FloatArray,
    x_goal: FloatArray,
    gains: FieldGains,
) -> tuple[DistributionResult, FloatArray, int]:
    """The force node's cycle (cdpr_core.controller.controller_step) and its wall
    time [ns], which the paper's Fig. 7 reports."""
    t0 = time.perf_counter_ns()
    res, w = controller_step(robot, distributor, x, x_dot, x_goal, gains)
    return res, w, time.perf_counter_ns() - t0


@dataclass
class ScenarioResult:
    """Time series of one run; row k is time t_k = k dt.

    x, x_dot : (K, n) state at t_k; x_ddot : (K, n) the acceleration of the step into it.
    forces : (K, m) forces computed from state k (applied ``command_delay`` steps later).
    applied : (K, m) forces the simulator applied in the step t_k -> t_{k+1} (last row 0).
    producer : (K,) Producer value of forces[k].
    wrench_met : (K,) bool.
    w, residual : (K, n) desired wrench and A^T f + w of forces[k].
    compute_ns : (K,) wall time of the distribution call [ns].
    status : "ok", or why the run stopped early.
    """

    scenario: Scenario
    t: FloatArray
    x: FloatArray
    x_dot: FloatArray
    x_ddot: FloatArray
    forces: FloatArray
    applied: FloatArray
    producer: NDArray[np.int64]
    wrench_met: NDArray[np.bool_]
    w: FloatArray
    residual: FloatArray
    compute_ns: NDArray[np.int64]
    intact: NDArray[np.bool_]
    status: str = "ok"
    extra: dict[str, Any] = field(default_factory=dict)


def run_scenario(scenario: Scenario, *, p: float | None = None) -> ScenarioResult:
    """Run a scenario (optionally overriding p) and return its time series."""
    if p is not None:
        scenario = replace(scenario, p=float(p))
    robot, dt, K = scenario.robot, scenario.dt, scenario.steps + 1
    n, m = robot.pose_size, robot.m
    dist = make_distributor(scenario)
    state = initial_state(robot, scenario.start, scenario.start_velocity)
    out = _Buffers(K, n, robot.n, m)
    pending = list(scenario.breaks)
    queue: deque[FloatArray] = deque(
        np.where(state.intact, robot.f_min, 0.0) for _ in range(scenario.command_delay)
    )
    status, k = "ok", 0
    for k in range(K):
        while pending and pending[0].time <= state.t + 0.5 * dt:
            state = break_cable(state, pending.pop(0).cable)
        for i in np.flatnonzero(~state.intact & dist.active):
            dist.remove_cable(int(i))
        res, w, ns = timed_controller_step(
            robot, dist, state.x, state.x_dot, scenario.goal, scenario.gains
        )
        out.record(k, state, res, w, ns)
        if k == K - 1:
            break
        queue.append(res.forces)
        try:
            state = euler_cromer_step(robot, state, queue.popleft(), dt)
        except CdprError as err:
            status = f"stopped at t = {state.t:.4f} s: {err}"
            break
        out.applied[k] = state.applied_forces
    return out.result(scenario, k + 1, status)


class _Buffers:
    """Preallocated arrays of a run."""

    def __init__(self, K: int, n: int, nw: int, m: int) -> None:
        self.t = np.zeros(K)
        self.x, self.x_dot, self.x_ddot = np.zeros((K, n)), np.zeros((K, n)), np.zeros((K, n))
        self.forces, self.applied = np.zeros((K, m)), np.zeros((K, m))
        self.producer = np.zeros(K, dtype=np.int64)
        self.met = np.zeros(K, dtype=bool)
        self.w, self.residual = np.zeros((K, nw)), np.zeros((K, nw))
        self.ns = np.zeros(K, dtype=np.int64)
        self.intact = np.ones((K, m), dtype=bool)

    def record(self, k: int, state: SimState, res: DistributionResult, w: Any, ns: int) -> None:
        self.t[k], self.x[k], self.x_dot[k] = round(state.t, 9), state.x, state.x_dot
        self.x_ddot[k], intact = state.x_ddot, state.intact
        self.forces[k], self.producer[k], self.met[k] = (
            res.forces,
            int(res.producer),
            res.wrench_met,
        )
        self.w[k], self.residual[k], self.ns[k], self.intact[k] = w, res.residual, ns, intact

    def result(self, scenario: Scenario, K: int, status: str) -> ScenarioResult:
        s = slice(0, K)
        return ScenarioResult(
            scenario, self.t[s], self.x[s], self.x_dot[s], self.x_ddot[s], self.forces[s],
            self.applied[s], self.producer[s], self.met[s], self.w[s], self.residual[s], self.ns[s],
            self.intact[s], status,
        )  # fmt: skip
