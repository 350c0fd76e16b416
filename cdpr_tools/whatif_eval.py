"""``whatif``'s computation: the force node's cycle re-run on every recorded cycle
(:func:`reevaluate`, which also finds when each recorded change took effect), and its
comparison with the recording (:func:`diff_stats`, :func:`spikes`).

The rules are in :mod:`cdpr_tools.whatif`.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr_core.controller import controller_step, safe_hold
from cdpr_core.distribution import DistributionResult, ForceDistributor, Producer
from cdpr_force_node.params import ForceParams, make_distributor
from cdpr_tools.whatif_recording import Cycle, Recording, check_values

__all__ = [
    "METHOD_NAMES",
    "Schedule",
    "WhatIf",
    "diff_stats",
    "method_counts",
    "reevaluate",
    "residual_norms",
    "spikes",
]

FloatArray = NDArray[np.float64]
METHOD_NAMES = {p: p.name.lower() for p in Producer}


# ------------------------------------------------------------------------------ evaluation
@dataclass
class Schedule:
    """When what took effect, per recorded cycle (found by the faithful pass).

    gains_gen / dist_gen : generation (number of recorded changes applied) of the goal/gains
        and of the distributor used; equal except in a cycle hit by the node's swap race.
    fresh : a new distributor was swapped in at this cycle.
    """

    gains_gen: NDArray[np.int_]
    dist_gen: NDArray[np.int_]
    fresh: NDArray[np.bool_]
    switch_cycle: list[int | None]  # per change: index into cycles where it took effect
    forced: list[bool]  # per change: no candidate matched; applied when --max-delay expired


@dataclass
class WhatIf:
    """Per-cycle outcome of a re-evaluation (index = position in Recording.cycles)."""

    forces: FloatArray  # (k, m), NaN where no state
    method: NDArray[np.int_]  # Producer, -1 where no state
    wrench: FloatArray  # (k, n) desired wrench
    residual: FloatArray  # (k, n)
    active: NDArray[np.bool_]  # (k, m)
    kind: list[str]  # "computed", "held", "no_state"
    schedule: Schedule
    eval_s: float
    values: list[dict[str, Any]]  # parameter values of each generation


def _removal_schedule(
    rec: Recording, cables: Sequence[int] | None, breaks: Sequence[tuple[int, float]]
) -> list[frozenset[int]]:
    """Removed cables per cycle: recorded (state mask, setpoint mask) or --cables; + --break."""
    out, removed = [], set()
    fixed = None if cables is None else set(range(rec.robot.m)) - set(cables)
    for c in rec.cycles:
        if fixed is not None:
            removed = set(fixed)
        else:
            st = rec.states.get(c.state_ns)
            if st is not None and st[2]:
                removed |= {i for i, ok in enumerate(st[2]) if not ok}
            if c.active.size == rec.robot.m:
                removed |= set(np.flatnonzero(~c.active).tolist())
        t = (c.state_ns - rec.t0_ns) * 1e-9 if c.state_ns else -math.inf
        removed |= {i for i, tb in breaks if t >= tb}
        out.append(frozenset(removed))
    return out


def _generations(rec: Recording, overrides: Mapping[str, Any]) -> list[dict[str, Any]]:
    values = [{**rec.initial, **overrides}]
    for ch in rec.changes:
        values.append({**values[-1], **ch.values, **overrides})
    return values


@dataclass
class _Prior:
    """What the node's force-rate limiter had seen before cycle k (max_force_rate > 0):
    the forces it last produced (``seed``: the setpoint of the last cycle that was not a
    hold) and the recorded states the node computed in between whose setpoints were lost
    (``gap``, oldest first). With them each cycle replays from the recording itself, so a
    lost state, a lost setpoint, a hold or a candidate tried twice cannot shift the
    limiter's history. ``cache``: (state_ns, distributor, gains generation, result) of the
    last cycle: the node reuses a result for the same state and snapshot."""

    seed: FloatArray | None = None
    gap: tuple[int, ...] = ()
    cache: tuple | None = None


def _step(
    rec: Recording,
    dist: ForceDistributor,
    params: ForceParams,
    k: int,
    kind: str,
    prior: _Prior | None = None,
    gains_gen: int = -1,
) -> tuple[DistributionResult, FloatArray]:
    if kind == "held":
        w = np.zeros(rec.robot.n)
        return safe_hold(dist, w, "held (as recorded)"), w
    c = rec.cycles[k]
    if prior is not None:
        ca = prior.cache
        if ca is not None and ca[0] == c.state_ns and ca[1] is dist and ca[2] == gains_gen:
            return ca[3]  # the node's cache: same state, same snapshot, same forces
        if params.config.max_force_rate > 0:
            dist.seed_rate_limit(prior.seed)
            for ns in prior.gap:
                x, xd, _ = rec.states[ns]
                controller_step(rec.robot, dist, x, xd, params.goal_pose, params.gains)
    x, xd, _ = rec.states[c.state_ns]
    return controller_step(rec.robot, dist, x, xd, params.goal_pose, params.gains)


def _prior(
    rec: Recording, k: int, j: int | None, own: FloatArray | None, state_keys: NDArray[np.int_]
) -> _Prior:
    """The limiter's history before cycle k, j the last cycle before it that was not a hold;
    ``own``: this pass's forces (a what-if seeds from its own past, the faithful pass from
    the recording)."""
    if j is None:
        return _Prior()
    prev, c, before = rec.cycles[j], rec.cycles[k], rec.cycles[k - 1]
    seed = prev.forces
    if own is not None:  # a what-if: its own last forces (a lost state has none: skip it)
        i = j
        while i >= 0 and not (rec.cycles[i].held is False and np.all(np.isfinite(own[i]))):
            i -= 1
        seed = own[i] if i >= 0 else None
    if seed is None:
        return _Prior()
    gap: tuple[int, ...] = ()
    # setpoints lost just before k: the node computed the states after the last one seen
    since = max(before.state_ns, prev.state_ns)
    if c.cycle > before.cycle + 1 and since and c.state_ns > since:
        a, b = np.searchsorted(state_keys, [since, c.state_ns], side="right")
        gap = tuple(int(ns) for ns in state_keys[a:b] if ns != c.state_ns)
    return _Prior(np.array(seed, dtype=float), gap)


def _matches(res: DistributionResult, w: FloatArray, c: Cycle, tol: float) -> bool:
    return bool(
        res.forces.shape == c.forces.shape
        and np.max(np.abs(res.forces - c.forces), initial=0.0) <= tol
        and (c.held or (w.shape == c.desired.shape and np.max(np.abs(w - c.desired)) <= tol))
    )


def reevaluate(
    rec: Recording,
    overrides: Mapping[str, Any] | None = None,
    *,
    schedule: Schedule | None = None,
    cables: Sequence[int] | None = None,
    breaks: Sequence[tuple[int, float]] = (),
    tol: float = 1e-9,
    max_delay_s: float = 0.5,
) -> WhatIf:
    """Run controller_step on every recorded cycle.

    Without ``schedule`` (the faithful pass) the cycle at which each recorded change took
    effect is found by matching the candidates against the recorded setpoint (``tol`` [N]),
    preferring the new parameters on a tie; a change that matches nothing within
    ``max_delay_s`` of its event is applied then. With ``schedule`` (a what-if) the changes
    take effect at those cycles, with the overridden values.

    Raises ConfigError when a generation's parameter set is invalid.
    """
    overrides = dict(overrides or {})
    robot, cycles = rec.robot, rec.cycles
    values = _generations(rec, overrides)
    params = [check_values(v, robot) for v in values]
    removal = _removal_schedule(rec, cables, breaks)
    k_n, m, n = len(cycles), robot.m, robot.n
    forces, wrench = np.full((k_n, m), np.nan), np.full((k_n, n), np.nan)
    residual, method = np.full((k_n, n), np.nan), np.full(k_n, -1, dtype=int)
    active = np.zeros((k_n, m), dtype=bool)
    kinds: list[str] = []
    align = schedule is None
    g_gain = np.zeros(k_n, dtype=int)
    g_dist = np.zeros(k_n, dtype=int)
    fresh = np.zeros(k_n, dtype=bool)
    switch: list[int | None] = [None] * len(rec.changes)
    forced = [False] * len(rec.changes)
    g = 0  # generation of the distributor in use
    dist = make_distributor(robot, params[0], set(removal[0]) if removal else set())
    state_keys = np.array(sorted(rec.states), dtype=np.int64)
    last, cache = None, None  # the last cycle that was not a hold; the node's result cache
    t_start = time.perf_counter()
    for k, c in enumerate(cycles):
        kind = "held" if c.held else ("computed" if c.state_ns in rec.states else "no_state")
        kinds.append(kind)
        removed = removal[k]
        for i in sorted(removed):
            if dist.active[i]:
                dist.remove_cable(i)
                cache = None
        prior = _prior(rec, k, last, None if align else forces, state_keys)
        prior.cache = cache
        gg, done = g, None
        if align:
            due = sum(1 for ch in rec.changes if ch.stamp_ns < c.stamp_ns)
            if due > g and kind != "no_state":
                g, gg, dist, fresh[k], done = _align(
                    rec, params, g, due, dist, k, kind, removed, switch, forced, tol,
                    max_delay_s, prior,
                )  # fmt: skip
        else:
            gd, gg = int(schedule.dist_gen[k]), int(schedule.gains_gen[k])
            if schedule.fresh[k]:
                dist, g = make_distributor(robot, params[gd], set(removed)), gd
        g_gain[k], g_dist[k] = gg, g
        if kind != "held":
            last = k
        if kind == "no_state":
            cache = None
            continue
        res, w = done if done is not None else _step(rec, dist, params[gg], k, kind, prior, gg)
        if kind == "computed":
            cache = (c.state_ns, dist, gg, (res, w))
        forces[k], method[k], wrench[k], residual[k] = res.forces, res.producer, w, res.residual
        active[k] = dist.active
    eval_s = time.perf_counter() - t_start
    if align:
        schedule = Schedule(g_gain, g_dist, fresh, switch, forced)
    return WhatIf(forces, method, wrench, residual, active, kinds, schedule, eval_s, values)


def _align(rec, params, g, due, dist, k, kind, removed, switch, forced, tol, max_delay_s, prior):
    """Decide which generation the node used at cycle k, with recorded changes g..due-1 due.

    Returns (distributor generation, gains generation, distributor, fresh, (result, w)).
    Each candidate runs on its own distributor so the one kept has seen exactly the calls the
    node's had (the slack QP warm-starts from its previous solve).
    """
    c, robot = rec.cycles[k], rec.robot

    def take(h: int, forced_switch: bool = False) -> None:
        for j in range(g, h):
            switch[j], forced[j] = k, forced_switch

    for h in range(due, g, -1):  # newest first: a tie goes to the new parameters
        cand = make_distributor(robot, params[h], set(removed))
        done = _step(rec, cand, params[h], k, kind, prior, h)
        if _matches(*done, c, tol):
            take(h)
            return h, h, cand, True, done
    done = _step(rec, dist, params[g], k, kind, prior, g)  # old parameters, node's distributor
    if _matches(*done, c, tol):
        return g, g, dist, False, done
    # the node's swap race: new distributor with the old gains, or the reverse (the old
    # distributor has been stepped once already: exact unless its slack QP is in use)
    cand = make_distributor(robot, params[due], set(removed))
    mixed = _step(rec, cand, params[g], k, kind, prior, g)
    if _matches(*mixed, c, tol):
        take(due)
        return due, g, cand, True, mixed
    mixed = _step(rec, dist, params[due], k, kind, prior, due)
    if _matches(*mixed, c, tol):
        return g, due, dist, False, mixed
    if (c.stamp_ns - rec.changes[g].stamp_ns) * 1e-9 > max_delay_s:
        take(due, True)
        cand = make_distributor(robot, params[due], set(removed))
        return due, due, cand, True, _step(rec, cand, params[due], k, kind, prior, due)
    return g, g, dist, False, done


# ------------------------------------------------------------------------------ comparison
def _jump(a: FloatArray, b: FloatArray) -> float:
    return float(np.max(np.abs(a - b)))


def spikes(
    rec: Recording,
    res: WhatIf,
    overrides: Mapping[str, Any],
    cables: Sequence[int] | None,
    breaks: Sequence[tuple[int, float]],
) -> list[dict]:
    """Force jumps at each applied change: recorded, re-evaluated, and due to the change alone.

    ``param_jump_N`` compares, at the switch cycle's state, the new parameters' forces with the
    old parameters' (a fresh old distributor): what the change itself implies. No extra spike
    means ``recorded_jump_N`` equals ``whatif_jump_N``.
    """
    sch, out = res.schedule, []
    params = [ForceParams.from_values(v) for v in res.values]
    removal = _removal_schedule(rec, cables, breaks)
    rec_f = np.array([c.forces for c in rec.cycles])
    ok = np.flatnonzero([k == "computed" for k in res.kind])
    # typical step between successive computed cycles on different states (at 2 kHz over a
    # 1 kHz state stream every other cycle reuses the state: a zero step)
    new_state = np.array(
        [rec.cycles[b].state_ns != rec.cycles[a].state_ns for a, b in itertools.pairwise(ok)],
        dtype=bool,
    )
    steps = np.max(np.abs(rec_f[ok[1:]] - rec_f[ok[:-1]]), axis=1)[new_state] if ok.size else []
    typical = float(np.median(steps)) if len(steps) else math.nan
    p99 = float(np.percentile(steps, 99)) if len(steps) else math.nan
    for j, ch in enumerate(rec.changes):
        k = sch.switch_cycle[j]
        item = {
            "change": j,
            "values": ch.values,
            "cycle": None if k is None else rec.cycles[k].cycle,
        }
        before = ok[ok < k] if k is not None else ok[:0]
        if k is None or res.kind[k] != "computed" or not before.size:
            out.append(item)
            continue
        c, prev = rec.cycles[k], int(before[-1])
        old = make_distributor(rec.robot, params[j], set(removal[k]))
        last = max((i for i in range(k) if res.kind[i] != "held"), default=None)
        keys = np.array(sorted(rec.states), dtype=np.int64)
        old_res, _ = _step(rec, old, params[j], k, "computed", _prior(rec, k, last, None, keys))
        item.update(
            t_s=(c.state_ns - rec.t0_ns) * 1e-9,
            previous_cycle=rec.cycles[prev].cycle,
            delay_cycles=int(sum(1 for cc in rec.cycles[:k] if cc.stamp_ns > ch.stamp_ns)),
            delay_ms=(c.stamp_ns - ch.stamp_ns) * 1e-6,
            forced=sch.forced[j],
            recorded_jump_N=_jump(rec_f[k], rec_f[prev]),
            whatif_jump_N=_jump(res.forces[k], res.forces[prev]),
            param_jump_N=_jump(res.forces[k], old_res.forces),
            typical_jump_N=typical,
            p99_jump_N=p99,
        )
        item["extra_spike_N"] = item["recorded_jump_N"] - item["whatif_jump_N"]
        out.append(item)
    return out


def diff_stats(rec: Recording, res: WhatIf, tol: float) -> dict[str, Any]:
    ok = np.array([k != "no_state" for k in res.kind])
    rec_f = np.array([c.forces for c in rec.cycles])
    d = res.forces[ok] - rec_f[ok]
    per_max = np.max(np.abs(d), axis=1) if d.size else np.zeros(0)
    per_rms = np.sqrt(np.mean(d**2, axis=1)) if d.size else np.zeros(0)
    rec_w = np.array([c.desired for c in rec.cycles])[ok]
    comp = np.array([k == "computed" for k in res.kind])[ok]
    dw = np.abs(res.wrench[ok] - rec_w)[comp] if comp.any() else np.zeros((0, 1))
    rec_m = np.array([c.method for c in rec.cycles])[ok]
    rec_a = np.array([c.active for c in rec.cycles])[ok]
    return {
        "max_abs_df_N": float(per_max.max(initial=0.0)),
        "rms_df_N": float(np.sqrt(np.mean(d**2))) if d.size else 0.0,
        "max_rms_df_N": float(per_rms.max(initial=0.0)),
        "cycles_over_tol": int(np.sum(per_max > tol)),
        "max_abs_dw": float(dw.max(initial=0.0)),
        "method_mismatches": int(np.sum(rec_m != res.method[ok])),
        "active_mismatches": int(np.sum(np.any(rec_a != res.active[ok], axis=1))),
        "first_over_tol_cycle": int(np.array([c.cycle for c in rec.cycles])[ok][per_max > tol][0])
        if np.any(per_max > tol)
        else None,
    }


def method_counts(methods: Sequence[int]) -> dict[str, int]:
    out: dict[str, int] = {}
    for v in methods:
        if v >= 0:
            name = METHOD_NAMES[Producer(int(v))]
            out[name] = out.get(name, 0) + 1
    return out


def residual_norms(res: WhatIf) -> FloatArray:
    return np.sqrt(np.sum(res.residual**2, axis=1))
