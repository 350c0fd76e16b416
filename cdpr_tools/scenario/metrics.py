"""Figures of merit of a scenario run (t_end, overshoot, switches, bounds, compute time).

Definitions (stated in docs/results.md):

* **t_end** (time to reach the goal): the earliest t_k from which on, until the end of the
  run, the platform stays within ``tol_position`` of the goal position AND moves slower than
  ``tol_speed``. NaN if the last sample is not settled. The speed condition keeps a fly-through
  during an overshoot from counting; "stays" makes it a settling time, not a first crossing.
* **t_first**: the first t_k within ``tol_position`` of the goal (speed not considered).
* **overshoot**: max_k (r_k - r_f) . u, clipped at 0, with u the unit vector from start to
  goal: how far the platform travels beyond the goal along the rescue direction [m].
* **switch**: a step whose producing method differs from the previous step's; its force
  jump is max_i |f_k,i - f_k-1,i| over the cables intact at both steps [N]; its wrench
  error is the integral of ||A^T f + w|| from 10 steps before to 50 steps after it [N s].
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr_core.distribution import Producer

from .run import ScenarioResult

__all__ = [
    "bounds_check",
    "compute_time_stats",
    "overshoot",
    "phases",
    "settling_time",
    "summarize",
    "switches",
]

FloatArray = NDArray[np.float64]


def _translation_dim(res: ScenarioResult) -> int:
    return 3 if res.scenario.robot.dof == 6 else 2


def settling_time(
    t: FloatArray, dist: FloatArray, speed: FloatArray, tol_position: float, tol_speed: float
) -> float:
    """Earliest t_k after which dist <= tol_position and speed <= tol_speed hold to the end.

    >>> settling_time(np.arange(4.0), np.array([1.0, 0.0, 1.0, 0.0]), np.zeros(4), 0.5, 0.1)
    3.0
    """
    ok = (dist <= tol_position) & (speed <= tol_speed)
    if ok.size == 0 or not ok[-1]:
        return math.nan
    bad = np.flatnonzero(~ok)
    return float(t[0] if bad.size == 0 else t[bad[-1] + 1])


def overshoot(r: FloatArray, start: FloatArray, goal: FloatArray) -> float:
    """max_k (r_k - goal) . u, clipped at 0; u = (goal - start)/|goal - start| [m].

    >>> overshoot(np.array([[0.0, 0.0], [1.2, 0.1], [1.0, 0.0]]), np.zeros(2), np.array([1.0, 0]))
    0.2
    """
    u = goal - start
    norm = float(np.linalg.norm(u))
    if norm == 0.0:
        return 0.0
    return round(max(0.0, float(np.max((r - goal) @ (u / norm)))), 12)


def phases(t: FloatArray, producer: NDArray[np.int64]) -> list[dict[str, Any]]:
    """Consecutive runs of one producing method: [{method, t_start, t_end, steps}]."""
    if producer.size == 0:
        return []
    edges = np.flatnonzero(np.diff(producer)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [producer.size]])
    return [
        {
            "method": Producer(int(producer[a])).name.lower(),
            "t_start": float(t[a]),
            "t_end": float(t[b - 1]),
            "steps": int(b - a),
        }
        for a, b in zip(starts, ends, strict=True)
    ]


def switches(res: ScenarioResult) -> list[dict[str, Any]]:
    """Method switches with the force jump they cause (see module docstring)."""
    out = []
    df = np.abs(np.diff(res.forces, axis=0))
    both = res.intact[1:] & res.intact[:-1]
    jumps = np.where(both, df, 0.0).max(axis=1) if df.size else np.zeros(0)
    for k in np.flatnonzero(np.diff(res.producer)) + 1:
        lo, hi = max(1, k - 10), min(jumps.size, k + 10)
        near = np.delete(jumps[lo - 1 : hi], k - lo)  # neighbours, not the switch itself
        out.append(
            {
                "t": float(res.t[k]),
                "from": Producer(int(res.producer[k - 1])).name.lower(),
                "to": Producer(int(res.producer[k])).name.lower(),
                "force_jump_N": float(jumps[k - 1]),
                "typical_step_change_N": float(np.median(near)) if near.size else 0.0,
                "wrench_error_Ns": _integrated_error(res, k),
            }
        )
    return out


def _integrated_error(res: ScenarioResult, k: int, before: int = 10, after: int = 50) -> float:
    """The integral of ||A^T f + w|| over steps k - before .. k + after [N s]: what the
    wrench error around a switch costs (a rate limit trades it for continuity)."""
    lo, hi = max(0, k - before), min(res.t.size, k + after + 1)
    return float(np.linalg.norm(res.residual[lo:hi], axis=1).sum() * res.scenario.dt)


def bounds_check(res: ScenarioResult, tol: float = 1e-6) -> dict[str, Any]:
    """Commanded forces against [f_min, f_max] on intact cables; 0 N on broken ones."""
    r = res.scenario.robot
    f, ok = res.forces, res.intact
    lo = np.where(ok, f - r.f_min, np.inf).min()
    hi = np.where(ok, f - r.f_max, -np.inf).max()
    broken_zero = bool(np.all(np.where(ok, 0.0, np.abs(f)) == 0.0))
    return {
        "f_min_N": float(np.where(ok, f, np.inf).min()),
        "f_max_N": float(np.where(ok, f, -np.inf).max()),
        "within_bounds": bool(lo >= -tol and hi <= tol),
        "f_max_reached": bool(hi >= -1e-3),
        "f_min_reached": bool(lo <= 1e-3),
        "broken_cables_zero": broken_zero,
    }


def compute_time_stats(res: ScenarioResult, skip: int = 5) -> dict[str, dict[str, float]]:
    """Per producing method: mean, median, p95 and count of the distribution time [us].

    The first ``skip`` steps are left out (warm-up, as the paper's Fig. 7 remarks).
    """
    us = res.compute_ns[skip:] * 1e-3
    prod = res.producer[skip:]
    out: dict[str, dict[str, float]] = {}
    for p in np.unique(prod):
        v = us[prod == p]
        out[Producer(int(p)).name.lower()] = {
            "mean_us": float(v.mean()),
            "median_us": float(np.median(v)),
            "p95_us": float(np.percentile(v, 95)),
            "steps": int(v.size),
        }
    return out


def summarize(res: ScenarioResult) -> dict[str, Any]:
    """JSON-able summary of a run: scenario, t_end, overshoot, phases, switches, bounds."""
    sc = res.scenario
    d = _translation_dim(res)
    r, v = res.x[:, :d], res.x_dot[:, :d]
    dist = np.linalg.norm(r - sc.goal[:d], axis=1)
    speed = np.linalg.norm(v, axis=1)
    inside = np.flatnonzero(dist <= sc.tol_position)
    not_met = ~res.wrench_met
    res_norm = np.linalg.norm(res.residual, axis=1)
    return {
        "scenario": sc.name,
        "robot": sc.robot.name,
        "robot_file": str(sc.robot_file),
        "method": str(sc.method),
        "feasible_method": str(sc.feasible_method),
        "p": sc.p,
        "dt": sc.dt,
        "duration": float(res.t[-1]),
        "command_delay_steps": sc.command_delay,
        "status": res.status,
        "tol_position_m": sc.tol_position,
        "tol_speed_mps": sc.tol_speed,
        "t_end_s": settling_time(res.t, dist, speed, sc.tol_position, sc.tol_speed),
        "t_first_s": float(res.t[inside[0]]) if inside.size else math.nan,
        "overshoot_m": overshoot(r, sc.start[:d], sc.goal[:d]),
        "peak_speed_mps": float(speed.max()),
        "final_error_m": float(dist[-1]),
        "final_speed_mps": float(speed[-1]),
        "wrench_met_fraction": float(res.wrench_met.mean()),
        "residual_max": float(res_norm[not_met].max()) if not_met.any() else 0.0,
        "residual_rms": float(np.sqrt(np.mean(res_norm[not_met] ** 2))) if not_met.any() else 0.0,
        "bounds": bounds_check(res),
        "phases": phases(res.t, res.producer),
        "switches": switches(res),
        "compute_time": compute_time_stats(res),
    }
