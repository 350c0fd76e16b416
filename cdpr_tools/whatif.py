"""``whatif``: re-run the force distribution of a recorded run with other parameters, offline.

For every recorded setpoint (``/cdpr/winch_setpoint``) the tool takes the platform state that
setpoint was computed from (``state_stamp``), and calls the force node's own cycle,
:func:`cdpr_core.controller.controller_step`, with the parameters in force at that cycle.
It writes a new bag (the re-evaluated setpoints on the setpoint topic, plus the recorded
states, cable breaks and parameter events), a per-cycle CSV, a PNG of recorded vs re-evaluated
forces, a JSON summary, and prints a one-screen summary.

Parameters, the rule:

- The run starts from the force node's parameters stored by the recorder in the bag's
  ``cdpr_run`` metadata record (``--initial-params FILE`` supplies or replaces them, e.g.
  for a bag whose recorder started before the node).
- Every accepted change of ``/cdpr_force_node`` recorded on ``/parameter_events`` is applied at
  the cycle the node applied it: the node stamps the event *before* its post-set callback
  builds the new distributor, and the tick swaps that in at the next cycle boundary, so the
  change takes effect at the first setpoint stamped after the event, or a few cycles later.
  The tool finds that cycle by re-evaluating the candidates (old / new parameters) against the
  recorded setpoint, within ``--max-delay`` seconds, and reports the delay.
- Overrides (``-p name:=value``, ``--params-file``; ``-p`` wins over the file) replace the
  recorded value of that parameter for the whole run: recorded changes of an overridden
  parameter are ignored, recorded changes of the other parameters still apply at their cycles.
- Cables: a cable is removed from the cycle on which the state used says it is broken (the
  node's rule), or the recorded setpoint shows it inactive. ``--cables 0,2,3,4`` replaces that
  with a fixed intact set for the whole run; ``--break I@T`` adds a break of cable I at T
  seconds after the platform's release (the time axis of run_analysis / plot_fig6).
- Cycles the node held (recorded ``safe_hold`` with w = 0: stale state, or no state yet) stay
  held; cycles whose state the recorder lost are skipped and counted.

Without overrides the re-evaluation must reproduce the recorded setpoints (the faithfulness
check; ``--check`` makes the exit code 1 when it does not).

Usage::

    whatif bags/run.mcap                                   # faithfulness check only
    whatif bags/run.mcap -p p:=50.0 -p method:=slack_qp    # what-if
    whatif bags/run.mcap --params-file other.yaml --break 3@0.5 -o /tmp/run_p50.mcap
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from cdpr_core.controller import controller_step, safe_hold
from cdpr_core.distribution import DistributionResult, ForceDistributor, Producer
from cdpr_core.errors import CdprError, ConfigError
from cdpr_core.robot import RobotModel, load_robot, resolve_robot_file
from cdpr_force_node.node import check_values as node_check_values
from cdpr_force_node.node import pose_from_state as node_pose_from_state
from cdpr_force_node.params import FORCE_PARAMS, ForceParams, make_distributor, robot_defaults
from cdpr_ros_common import topics
from cdpr_tools.bag import BagError, BagReader, BagWriter

__all__ = [
    "Cycle",
    "ParamChange",
    "Recording",
    "Schedule",
    "WhatIf",
    "WhatIfError",
    "check_values",
    "load_recording",
    "main",
    "parse_overrides",
    "pose_from_state",
    "reevaluate",
    "run_whatif",
]

FloatArray = NDArray[np.float64]
FORCE_NODE = "/cdpr_force_node"
_NAMES = {p: p.name.lower() for p in Producer}


class WhatIfError(ValueError):
    """The bag or the command line cannot be used (the message says why)."""


# ---------------------------------------------------------------------------- the recording
@dataclass
class Cycle:
    """One recorded setpoint (times in ns since the epoch)."""

    cycle: int
    stamp_ns: int  # header stamp: the force node's wall clock after the computation
    state_ns: int  # stamp of the PlatformState it used (0: none yet)
    log_ns: int  # when the recorder received it
    forces: FloatArray
    active: NDArray[np.bool_]
    method: int
    desired: FloatArray
    residual_norm: float
    held: bool  # safe hold with w = 0: stale state, no state, or an error before compute


@dataclass(frozen=True)
class ParamChange:
    """Accepted parameter change(s) of the force node, from one /parameter_events message."""

    stamp_ns: int  # the node's clock when it accepted the change
    log_ns: int
    values: dict[str, Any]


@dataclass
class Recording:
    path: Path
    robot: RobotModel
    initial: dict[str, Any]
    initial_source: str
    cycles: list[Cycle]
    states: dict[int, tuple[FloatArray, FloatArray, tuple[bool, ...]]]
    changes: list[ParamChange]
    t0_ns: int  # release of the platform (the run_analysis time origin)
    state_msgs: list[Any] = field(default_factory=list)  # raw BagMessages, re-written as is
    other_msgs: list[Any] = field(default_factory=list)  # cable breaks, parameter events
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    qos: dict[str, list[Any]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def pose_from_state(msg: Any, robot: RobotModel) -> tuple[FloatArray, FloatArray] | None:
    """(x, x_dot) of a PlatformState exactly as the force node reads it, or None where the
    node would drop the message."""
    try:
        return node_pose_from_state(msg, robot)
    except CdprError:
        return None


def _specs() -> dict[str, Any]:
    return {s.name: s for s in FORCE_PARAMS()}


def _node_section(data: Any, node: str) -> dict[str, Any]:
    """The parameters of ``node`` in a params YAML (ros__parameters layout) or a flat mapping."""
    if not isinstance(data, Mapping):
        raise WhatIfError("a params file must be a mapping")
    name = node.lstrip("/")
    out: dict[str, Any] = {}
    for key in ("/**", name, "/" + name):
        sec = data.get(key)
        if isinstance(sec, Mapping) and isinstance(sec.get("ros__parameters"), Mapping):
            out.update(sec["ros__parameters"])
    if not out and not any(isinstance(v, Mapping) for v in data.values()):
        out = dict(data)  # flat: name: value
    return out


def _param_event_values(msg: Any) -> dict[str, Any]:
    from rclpy.parameter import parameter_value_to_python

    values = {}
    for p in [*msg.new_parameters, *msg.changed_parameters]:
        v = parameter_value_to_python(p.value)
        values[p.name] = list(v) if hasattr(v, "tolist") or isinstance(v, tuple | list) else v
    return values


def load_recording(
    path: str | Path, *, initial_params: Mapping[str, Any] | None = None, node: str = FORCE_NODE
) -> Recording:
    """Read setpoints, states, parameter events and the starting parameters of a bag.

    Raises WhatIfError when the bag has no setpoints or no starting parameters.
    """
    from rcl_interfaces.msg import ParameterEvent
    from rclpy.serialization import deserialize_message

    from cdpr_msgs.msg import PlatformState, WinchSetpoint

    path = Path(path)
    try:
        reader = BagReader(path)
    except BagError as err:
        raise WhatIfError(str(err)) from err
    notes: list[str] = []
    run = reader.metadata.get("cdpr_run", {})
    recorded = yaml.safe_load(run.get("parameters", "") or "{}") or {}
    start = dict(recorded.get(node, {}))
    source = "cdpr_run metadata" if start else ""
    if initial_params:
        start.update(initial_params)
        source = (source + " + " if source else "") + "--initial-params"
    if not start:
        missing = run.get("parameter_nodes_missing", "").replace("\n", "; ")
        raise WhatIfError(
            f"{path}: no recorded parameters of {node} (cdpr_run says: {missing or 'nothing'});"
            " pass --initial-params FILE (e.g. the params YAML the run used)"
        )
    robot = load_robot(resolve_robot_file(str(start.get("robot_file", ""))))
    specs = _specs()
    initial = {s.name: s.default for s in specs.values()}
    initial.update(robot_defaults(robot))
    initial.update({k: v for k, v in start.items() if k in specs})

    cycles: list[Cycle] = []
    states: dict[int, tuple[FloatArray, FloatArray, tuple[bool, ...]]] = {}
    changes: list[ParamChange] = []
    state_msgs, other_msgs, applied = [], [], []
    wanted = [
        topics.SETPOINT.name,
        topics.STATE.name,
        topics.CABLE_BREAK.name,
        topics.PARAMETER_EVENTS.name,
    ]
    try:
        for m in reader.messages(wanted):
            if m.topic == topics.SETPOINT.name:
                s = deserialize_message(m.data, WinchSetpoint)
                w = np.array(s.desired_wrench)
                held = s.method == Producer.SAFE_HOLD and not np.any(w)
                cycles.append(
                    Cycle(
                        int(s.cycle),
                        _ns(s.header.stamp),
                        _ns(s.state_stamp),
                        m.log_time_ns,
                        np.array(s.forces),
                        np.array(s.cable_active, dtype=bool),
                        int(s.method),
                        w,
                        float(s.residual_norm),
                        bool(held),
                    )
                )
            elif m.topic == topics.STATE.name:
                st = deserialize_message(m.data, PlatformState)
                pose = pose_from_state(st, robot)
                if pose is not None:
                    states[_ns(st.header.stamp)] = (*pose, tuple(st.cable_intact))
                state_msgs.append(m)
                applied.append((_ns(st.header.stamp), float(np.sum(st.applied_forces))))
            else:
                other_msgs.append(m)
                if m.topic == topics.PARAMETER_EVENTS.name:
                    ev = deserialize_message(m.data, ParameterEvent)
                    vals = {k: v for k, v in _param_event_values(ev).items() if k in specs}
                    if ev.node == node and vals:
                        changes.append(ParamChange(_ns(ev.stamp), m.log_time_ns, vals))
    except BagError as err:
        raise WhatIfError(str(err)) from err
    qos = {name: info.qos for name, info in reader.topics.items()}
    metadata = reader.metadata
    reader.close()
    if not cycles:
        raise WhatIfError(f"{path}: no messages on {topics.SETPOINT.name}")
    cycles.sort(key=lambda c: c.cycle)
    changes.sort(key=lambda c: c.stamp_ns)
    gaps = int(np.sum(np.diff([c.cycle for c in cycles]) > 1))
    if gaps:
        notes.append(f"{gaps} gap(s) in the recorded cycle numbers (setpoints the recorder lost)")
    moving = [i for i, (_, f) in enumerate(applied) if f > 0]
    if applied:
        t0 = applied[max(moving[0] - 1, 0) if moving else 0][0]
    else:
        t0 = cycles[0].stamp_ns
    return Recording(
        path,
        robot,
        initial,
        source,
        cycles,
        states,
        changes,
        t0,
        state_msgs,
        other_msgs,
        metadata,
        qos,
        notes,
    )


# ------------------------------------------------------------------------------ parameters
def parse_overrides(
    pairs: Sequence[str] = (),
    params_file: str | Path | None = None,
    node: str = FORCE_NODE,
    *,
    initial: bool = False,
) -> dict[str, Any]:
    """Override values from ``--params-file`` then ``-p name:=value`` (YAML-typed values).

    ``initial``: the values are starting parameters (--initial-params): read-only ones such
    as robot_file are allowed, names of other nodes' parameters are ignored.

    Raises WhatIfError for an unknown or read-only parameter or a malformed pair.
    """
    specs = _specs()
    out: dict[str, Any] = {}
    if params_file:
        try:
            data = yaml.safe_load(Path(params_file).read_text())
        except (OSError, yaml.YAMLError) as err:
            raise WhatIfError(f"{params_file}: {err}") from err
        out.update(_node_section(data, node))
    for pair in pairs:
        name, sep, text = pair.partition(":=")
        if not sep or not name:
            raise WhatIfError(f"-p needs name:=value, got {pair!r}")
        out[name.strip()] = yaml.safe_load(text) if text.strip() else ""
    for name, value in list(out.items()):
        spec = specs.get(name)
        if spec is None and initial:
            del out[name]
            continue
        if spec is None:
            raise WhatIfError(f"unknown force-node parameter {name!r}; known: {sorted(specs)}")
        if spec.read_only and initial:
            pass
        elif spec.read_only and name != "robot_file":
            raise WhatIfError(f"{name} is read-only on the node (it does not change a cycle)")
        elif name == "robot_file":
            raise WhatIfError(
                "robot_file cannot be overridden: the recorded states are of the recorded robot"
            )
        if spec.type == "double" and isinstance(value, int) and not isinstance(value, bool):
            out[name] = float(value)
        if spec.type == "double_array" and isinstance(value, list):
            out[name] = [float(v) for v in value]
    return out


def check_values(values: Mapping[str, Any], robot: RobotModel) -> ForceParams:
    """The node's on-set validation of a full parameter set; returns its ForceParams.

    Raises ConfigError with the node's reason (mirror of ForceNode._on_set).
    """
    reason = node_check_values(dict(values), robot, _specs())
    if reason:
        raise ConfigError(reason)
    return ForceParams.from_values(dict(values))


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


def _step(
    rec: Recording, dist: ForceDistributor, params: ForceParams, k: int, kind: str
) -> tuple[DistributionResult, FloatArray]:
    if kind == "held":
        w = np.zeros(rec.robot.n)
        return safe_hold(dist, w, "held (as recorded)"), w
    x, xd, _ = rec.states[rec.cycles[k].state_ns]
    return controller_step(rec.robot, dist, x, xd, params.goal_pose, params.gains)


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
    t_start = time.perf_counter()
    for k, c in enumerate(cycles):
        kind = "held" if c.held else ("computed" if c.state_ns in rec.states else "no_state")
        kinds.append(kind)
        removed = removal[k]
        for i in sorted(removed):
            if dist.active[i]:
                dist.remove_cable(i)
        gg, done = g, None
        if align:
            due = sum(1 for ch in rec.changes if ch.stamp_ns < c.stamp_ns)
            if due > g and kind != "no_state":
                g, gg, dist, fresh[k], done = _align(
                    rec, params, g, due, dist, k, kind, removed, switch, forced, tol, max_delay_s
                )
        else:
            gd, gg = int(schedule.dist_gen[k]), int(schedule.gains_gen[k])
            if schedule.fresh[k]:
                dist, g = make_distributor(robot, params[gd], set(removed)), gd
        g_gain[k], g_dist[k] = gg, g
        if kind == "no_state":
            continue
        res, w = done if done is not None else _step(rec, dist, params[gg], k, kind)
        forces[k], method[k], wrench[k], residual[k] = res.forces, res.producer, w, res.residual
        active[k] = dist.active
    eval_s = time.perf_counter() - t_start
    if align:
        schedule = Schedule(g_gain, g_dist, fresh, switch, forced)
    return WhatIf(forces, method, wrench, residual, active, kinds, schedule, eval_s, values)


def _align(rec, params, g, due, dist, k, kind, removed, switch, forced, tol, max_delay_s):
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
        done = _step(rec, cand, params[h], k, kind)
        if _matches(*done, c, tol):
            take(h)
            return h, h, cand, True, done
    done = _step(rec, dist, params[g], k, kind)  # old parameters, the node's distributor
    if _matches(*done, c, tol):
        return g, g, dist, False, done
    # the node's swap race: new distributor with the old gains, or the reverse (the old
    # distributor has been stepped once already: exact unless its slack QP is in use)
    cand = make_distributor(robot, params[due], set(removed))
    mixed = _step(rec, cand, params[g], k, kind)
    if _matches(*mixed, c, tol):
        take(due)
        return due, g, cand, True, mixed
    mixed = _step(rec, dist, params[due], k, kind)
    if _matches(*mixed, c, tol):
        return g, due, dist, False, mixed
    if (c.stamp_ns - rec.changes[g].stamp_ns) * 1e-9 > max_delay_s:
        take(due, True)
        cand = make_distributor(robot, params[due], set(removed))
        return due, due, cand, True, _step(rec, cand, params[due], k, kind)
    return g, g, dist, False, done


# ------------------------------------------------------------------------------ comparison
def _jump(a: FloatArray, b: FloatArray) -> float:
    return float(np.max(np.abs(a - b)))


def _spikes(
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
        old_res, _ = _step(rec, old, params[j], k, "computed")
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


def _diff_stats(rec: Recording, res: WhatIf, tol: float) -> dict[str, Any]:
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


def _counts(methods: Sequence[int]) -> dict[str, int]:
    out: dict[str, int] = {}
    for v in methods:
        if v >= 0:
            name = _NAMES[Producer(int(v))]
            out[name] = out.get(name, 0) + 1
    return out


def _residual_norms(res: WhatIf) -> FloatArray:
    return np.sqrt(np.sum(res.residual**2, axis=1))


# --------------------------------------------------------------------------------- outputs
def write_bag(path: Path, rec: Recording, res: WhatIf, meta: Mapping[str, str]) -> None:
    """Re-evaluated setpoints on the setpoint topic, the recorded states/breaks/events as is."""
    from rclpy.serialization import serialize_message

    from cdpr_msgs.msg import WinchSetpoint

    def qos(name: str, default: Any) -> Any:
        return rec.qos.get(name) or [default]

    rows: list[tuple[int, str, bytes, int]] = []
    for m in [*rec.state_msgs, *rec.other_msgs]:
        rows.append((m.log_time_ns, m.topic, m.data, m.publish_time_ns))
    msg = WinchSetpoint()
    for k, c in enumerate(rec.cycles):
        if res.kind[k] == "no_state":
            continue
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(c.stamp_ns, 1_000_000_000)
        msg.header.frame_id = "base"
        msg.state_stamp.sec, msg.state_stamp.nanosec = divmod(c.state_ns, 1_000_000_000)
        msg.forces = res.forces[k].tolist()
        msg.cable_active = res.active[k].tolist()
        producer = Producer(int(res.method[k]))
        msg.method, msg.method_name = int(producer), _NAMES[producer]
        r = res.residual[k]
        msg.wrench_met = bool(producer in (Producer.PUNCTURE, Producer.IMPROVED_CLOSED_FORM))
        msg.desired_wrench = res.wrench[k].tolist()
        msg.achieved_wrench = (res.wrench[k] - r).tolist()
        msg.residual_norm = float(math.sqrt(float(r @ r)))
        msg.compute_time = res.eval_s / max(len(rec.cycles), 1)
        msg.cycle = c.cycle
        rows.append((c.log_ns, topics.SETPOINT.name, serialize_message(msg), c.stamp_ns))
    rows.sort(key=lambda r: r[0])
    with BagWriter(path, overwrite=True, library="cdpr_tools.whatif") as bag:
        specs = {t.name: t for t in topics.TOPICS}
        for name in {r[1] for r in rows} | {topics.SETPOINT.name, topics.STATE.name}:
            bag.add_topic(name, specs[name].type_name, qos(name, specs[name].qos))
        for log_ns, name, data, pub_ns in rows:
            bag.write(name, data, log_ns, pub_ns)
        if "cdpr_run" in rec.metadata:
            bag.add_metadata("cdpr_run", rec.metadata["cdpr_run"])
        bag.add_metadata("cdpr_whatif", dict(meta))


def write_csv(path: Path, rec: Recording, res: WhatIf) -> None:
    m = rec.robot.m
    rnorm = _residual_norms(res)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "cycle",
                "t_s",
                "kind",
                "gains_gen",
                "dist_gen",
                "recorded_method",
                "whatif_method",
                "max_abs_df_N",
                "rms_df_N",
                "recorded_residual",
                "whatif_residual",
                *[f"f_rec_{i}" for i in range(m)],
                *[f"f_new_{i}" for i in range(m)],
            ]
        )
        for k, c in enumerate(rec.cycles):
            d = res.forces[k] - c.forces
            new_m = "" if res.method[k] < 0 else _NAMES[Producer(int(res.method[k]))]
            w.writerow(
                [
                    c.cycle,
                    f"{(c.state_ns - rec.t0_ns) * 1e-9:.6f}" if c.state_ns else "",
                    res.kind[k],
                    res.schedule.gains_gen[k],
                    res.schedule.dist_gen[k],
                    _NAMES[Producer(c.method)] if c.method in iter(Producer) else c.method,
                    new_m,
                    f"{np.max(np.abs(d)):.6g}",
                    f"{np.sqrt(np.mean(d**2)):.6g}",
                    f"{c.residual_norm:.6g}",
                    f"{rnorm[k]:.6g}",
                    *[f"{v:.12g}" for v in c.forces],
                    *[f"{v:.12g}" for v in res.forces[k]],
                ]
            )


def plot(path: Path, rec: Recording, res: WhatIf, title: str) -> None:
    """Recorded (solid) vs re-evaluated (dashed) forces, per-cycle difference, methods."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = np.array([k != "no_state" for k in res.kind]) & np.array(
        [c.state_ns > 0 for c in rec.cycles]
    )
    t = np.array([(c.state_ns - rec.t0_ns) * 1e-9 for c in rec.cycles])[ok]
    rec_f = np.array([c.forces for c in rec.cycles])[ok]
    new_f = res.forces[ok]
    fig, ax = plt.subplots(
        3, 1, figsize=(10, 8), sharex=True, gridspec_kw={"height_ratios": [3, 1.4, 1]}
    )
    for i in range(rec.robot.m):
        (line,) = ax[0].plot(t, rec_f[:, i], lw=1.2, label=f"cable {i} recorded")
        ax[0].plot(t, new_f[:, i], "--", lw=1.0, color=line.get_color(), label=f"cable {i} what-if")
    ax[0].set_ylabel("force [N]")
    ax[0].legend(ncol=2, fontsize=7, loc="upper right")
    ax[0].set_title(title, fontsize=9)
    dmax = np.max(np.abs(new_f - rec_f), axis=1) if len(t) else np.zeros(0)
    ax[1].semilogy(t, np.maximum(dmax, 1e-16), lw=0.8)
    ax[1].set_ylabel("max |Δf| [N]")
    ax[2].step(t, np.array([c.method for c in rec.cycles])[ok], where="post", label="recorded")
    ax[2].step(t, res.method[ok], "--", where="post", label="what-if")
    ax[2].set_yticks([int(p) for p in Producer], [_NAMES[p] for p in Producer], fontsize=7)
    ax[2].legend(fontsize=7)
    ax[2].set_xlabel("t [s] since release")
    for k in res.schedule.switch_cycle:
        if k is not None and rec.cycles[k].state_ns:
            for a in ax:
                a.axvline((rec.cycles[k].state_ns - rec.t0_ns) * 1e-9, color="k", ls=":", lw=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------- the run
def run_whatif(
    bag: str | Path,
    overrides: Mapping[str, Any] | None = None,
    *,
    cables: Sequence[int] | None = None,
    breaks: Sequence[tuple[int, float]] = (),
    initial_params: Mapping[str, Any] | None = None,
    out: str | Path | None = None,
    write_outputs: bool = True,
    tol: float = 1e-9,
    max_delay_s: float = 0.5,
) -> tuple[dict[str, Any], Recording, WhatIf, WhatIf]:
    """Faithful pass (recorded parameters) then, with overrides/cables/breaks, the what-if.

    Returns (summary, recording, faithful result, what-if result); the two results are the
    same object without overrides. Outputs go to ``out`` (.mcap; .csv/.png/.json beside it).
    """
    t_wall = time.perf_counter()
    overrides = dict(overrides or {})
    rec = load_recording(bag, initial_params=initial_params)
    check_values({**rec.initial, **overrides}, rec.robot)
    t_loaded = time.perf_counter()
    faithful = reevaluate(rec, tol=tol, max_delay_s=max_delay_s)
    what_if = faithful
    if overrides or cables is not None or breaks:
        what_if = reevaluate(
            rec, overrides, schedule=faithful.schedule, cables=cables, breaks=breaks, tol=tol
        )
    span = (rec.cycles[-1].stamp_ns - rec.cycles[0].stamp_ns) * 1e-9
    kinds = {k: what_if.kind.count(k) for k in ("computed", "held", "no_state")}
    fid = _diff_stats(rec, faithful, tol)
    summary: dict[str, Any] = {
        "bag": str(rec.path),
        "robot": rec.robot.name,
        "cycles": len(rec.cycles),
        "first_cycle": rec.cycles[0].cycle,
        "last_cycle": rec.cycles[-1].cycle,
        "kinds": kinds,
        "notes": rec.notes,
        "initial_source": rec.initial_source,
        "initial": {k: rec.initial[k] for k in sorted(rec.initial)},
        "overrides": overrides,
        "cables": None if cables is None else list(cables),
        "breaks": [list(b) for b in breaks],
        "changes": [{"stamp_ns": c.stamp_ns, "values": c.values} for c in rec.changes],
        "faithful": fid,
        "faithful_ok": fid["cycles_over_tol"] == 0
        and fid["max_abs_dw"] <= tol
        and fid["method_mismatches"] == 0,
        "whatif": _diff_stats(rec, what_if, tol),
        "spikes": _spikes(rec, what_if, overrides, cables, breaks),
        "recorded_methods": _counts([c.method for c in rec.cycles]),
        "whatif_methods": _counts(what_if.method),
        "recorded_max_residual": max((c.residual_norm for c in rec.cycles), default=0.0),
        "whatif_max_residual": float(np.nanmax(_residual_norms(what_if), initial=0.0)),
        "recorded_span_s": span,
        "eval_s": what_if.eval_s,
        "faithful_eval_s": faithful.eval_s,
        "load_s": t_loaded - t_wall,
        "speedup": span / what_if.eval_s if what_if.eval_s > 0 else math.inf,
        "tol_N": tol,
    }
    if write_outputs:
        out_path = Path(out) if out else rec.path.with_name(rec.path.stem + "_whatif.mcap")
        files = {
            "bag": out_path,
            "csv": out_path.with_suffix(".csv"),
            "png": out_path.with_suffix(".png"),
            "json": out_path.with_suffix(".json"),
        }
        label = ", ".join(f"{k}={v}" for k, v in overrides.items()) or "recorded parameters"
        plot(files["png"], rec, what_if, f"{rec.path.name}: recorded vs what-if ({label})")
        write_csv(files["csv"], rec, what_if)
        summary["files"] = {k: str(v) for k, v in files.items()}
        meta = {
            "source": str(rec.path),
            "overrides": yaml.safe_dump(overrides),
            "cables": str(summary["cables"]),
            "breaks": json.dumps(summary["breaks"]),
            "switch_cycles": json.dumps(what_if.schedule.switch_cycle),
        }
        write_bag(files["bag"], rec, what_if, meta)
    summary["total_s"] = time.perf_counter() - t_wall
    if write_outputs:
        Path(summary["files"]["json"]).write_text(json.dumps(summary, indent=1, default=str))
    return summary, rec, faithful, what_if


def format_summary(s: Mapping[str, Any]) -> str:
    """The one-screen summary."""
    k = s["kinds"]
    lines = [
        f"whatif: {s['bag']}  (robot {s['robot']})",
        f"cycles      : {s['cycles']} recorded ({s['first_cycle']}..{s['last_cycle']}): "
        f"{k['computed']} computed, {k['held']} held (stale/no state), "
        f"{k['no_state']} skipped (state not in the bag)",
    ]
    lines += [f"  note      : {n}" for n in s["notes"]]
    lines.append(f"start       : {s['initial_source']}; {len(s['changes'])} recorded change(s)")
    for sp in s["spikes"]:
        vals = ", ".join(f"{a}={b}" for a, b in sp["values"].items())
        if sp.get("cycle") is None:
            lines.append(f"  change    : {vals}: never took effect in the recorded cycles")
        elif "recorded_jump_N" not in sp:
            lines.append(f"  change    : {vals} at cycle {sp['cycle']}")
        else:
            lines.append(
                f"  change    : {vals} at cycle {sp['cycle']} (t = {sp['t_s']:.3f} s, "
                f"{sp['delay_cycles']} cycle(s) / {sp['delay_ms']:.2f} ms after the event"
                f"{', FORCED' if sp['forced'] else ''})"
            )
            lines.append(
                f"    jump    : recorded {sp['recorded_jump_N']:.4f} N, what-if "
                f"{sp['whatif_jump_N']:.4f} N (extra {sp['extra_spike_N']:+.2e} N); change "
                f"alone {sp['param_jump_N']:.4f} N; step per new state: median "
                f"{sp['typical_jump_N']:.4f} N, p99 {sp['p99_jump_N']:.4f} N"
            )
    ov = ", ".join(f"{a}={b}" for a, b in s["overrides"].items()) or "none"
    lines.append(f"overrides   : {ov} (replace the recorded value for the whole run)")
    cab = "as recorded" if s["cables"] is None else f"intact {s['cables']}"
    if s["breaks"]:
        cab += "; breaks " + ", ".join(f"cable {i} at {t:g} s" for i, t in s["breaks"])
    lines.append(f"cables      : {cab}")
    f = s["faithful"]
    verdict = "YES" if s["faithful_ok"] else "NO"
    lines.append(
        f"faithful    : {verdict}: recorded parameters give max |Δf| {f['max_abs_df_N']:.3g} N, "
        f"max |Δw| {f['max_abs_dw']:.3g}, {f['cycles_over_tol']} cycle(s) > {s['tol_N']:g} N, "
        f"{f['method_mismatches']} method / {f['active_mismatches']} cable-set mismatch(es)"
    )
    w = s["whatif"]
    lines.append(
        f"what-if     : max |Δf| {w['max_abs_df_N']:.4g} N, rms {w['rms_df_N']:.4g} N "
        f"(worst cycle rms {w['max_rms_df_N']:.4g} N); {w['cycles_over_tol']} cycle(s) differ, "
        f"{w['method_mismatches']} change method"
    )
    lines.append(
        f"residual    : max ||A^T f + w|| recorded {s['recorded_max_residual']:.4g}, "
        f"what-if {s['whatif_max_residual']:.4g}"
    )
    lines.append(f"methods     : recorded {s['recorded_methods']}")
    lines.append(f"              what-if  {s['whatif_methods']}")
    lines.append(
        f"speed       : {s['cycles']} cycles in {s['eval_s']:.3f} s for "
        f"{s['recorded_span_s']:.3f} s of recording = {s['speedup']:.1f}x real time "
        f"(faithful pass {s['faithful_eval_s']:.3f} s, total {s.get('total_s', 0):.2f} s "
        f"incl. reading {s['load_s']:.2f} s)"
    )
    for name, p in s.get("files", {}).items():
        lines.append(f"{name:<12}: {p}")
    return "\n".join(lines)


def _break_arg(text: str) -> tuple[int, float]:
    cable, _sep, t = text.partition("@")
    try:
        return int(cable), float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--break needs CABLE@SECONDS, got {text!r}") from None


def _cables_arg(text: str) -> list[int]:
    try:
        return [int(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--cables needs e.g. 0,2,3,4, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="whatif",
        description=__doc__.split("\n\n")[0],
        epilog="Rule: overrides replace the recorded value for the whole run; recorded "
        "changes of other parameters apply at the cycle the node applied them.",
    )
    ap.add_argument("bag", type=Path, help="recorded run (.mcap)")
    ap.add_argument(
        "-p",
        dest="pairs",
        action="append",
        default=[],
        metavar="NAME:=VALUE",
        help="override a force-node parameter (repeatable), e.g. p:=50.0",
    )
    ap.add_argument(
        "--params-file",
        type=Path,
        help="overrides from a params YAML (cdpr_force_node: ros__parameters: ...); -p wins",
    )
    ap.add_argument(
        "--initial-params",
        type=Path,
        help="starting parameters when the bag "
        "has none (or to replace them); recorded changes still apply",
    )
    ap.add_argument(
        "--cables",
        type=_cables_arg,
        metavar="I,J,...",
        help="intact cables for the whole run (replaces the recorded breaks)",
    )
    ap.add_argument(
        "--break",
        dest="breaks",
        type=_break_arg,
        action="append",
        default=[],
        metavar="CABLE@T",
        help="extra break of CABLE at T s after the release",
    )
    ap.add_argument("-o", "--output", type=Path, help="output bag [<bag>_whatif.mcap]")
    ap.add_argument("--tol", type=float, default=1e-9, help="force match tolerance [N]")
    ap.add_argument(
        "--max-delay",
        type=float,
        default=0.5,
        metavar="SEC",
        help="latest a recorded change may take effect after its event",
    )
    ap.add_argument(
        "--check",
        action="store_true",
        help="exit 1 unless the recorded parameters reproduce the bag",
    )
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        overrides = parse_overrides(args.pairs, args.params_file)
        initial = (
            parse_overrides((), args.initial_params, initial=True) if args.initial_params else None
        )
        summary, *_ = run_whatif(
            args.bag,
            overrides,
            cables=args.cables,
            breaks=args.breaks,
            initial_params=initial,
            out=args.output,
            tol=args.tol,
            max_delay_s=args.max_delay,
        )
    except (WhatIfError, CdprError, BagError) as err:
        print(f"whatif: {err}", file=sys.stderr)
        return 2
    print(format_summary(summary))
    return 1 if args.check and not summary["faithful_ok"] else 0


if __name__ == "__main__":
    sys.exit(main())
