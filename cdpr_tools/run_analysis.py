"""Turn a recorded run (an MCAP bag of our topics) into arrays, a summary and a Fig. 6 plot.

Used by the demo, the integration test and the replay tools; no ROS graph needed (only the
message classes to deserialise the recorded CDR).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from cdpr_ros_common import topics
from cdpr_tools.bag import BagReader

__all__ = [
    "RunData",
    "cell_summary",
    "format_cell_summary",
    "format_summary",
    "load_run",
    "method_switches",
    "plot_fig6",
    "summarize",
]

FloatArray = NDArray[np.float64]


@dataclass
class RunData:
    """Time series of one run. Times in s since the platform was released (first motion)."""

    t_state: FloatArray  # (k,)
    pos: FloatArray  # (k, d) [m]
    vel: FloatArray  # (k, d) [m/s]
    intact: NDArray[np.bool_]  # (k, m)
    t_set: FloatArray  # (j,)
    forces: FloatArray  # (j, m) [N]
    method: NDArray[np.int_]  # (j,) WinchSetpoint.METHOD_*
    method_names: list[str]
    wrench_met: NDArray[np.bool_]  # (j,)
    compute_time: FloatArray  # (j,) [s]
    residual: FloatArray  # (j,) ||A^T f + w||
    breaks: list[tuple[float, int, str]]  # (t, cable, reason)
    set_stamp_ns: NDArray[np.int64]  # setpoint header stamps (wall clock) [ns]
    set_log_ns: NDArray[np.int64]  # setpoint receive times in the recorder [ns]
    state_ns_of_setpoint: NDArray[np.int64]  # state_stamp of each setpoint [ns]
    counts: dict[str, int]


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def load_run(path: str | Path) -> RunData:
    """Read the platform state, setpoints and breaks of a bag."""
    from rclpy.serialization import deserialize_message

    from cdpr_msgs.msg import CableBreak, PlatformState, WinchSetpoint

    reader = BagReader(path)
    states, sets, breaks = [], [], []
    wanted = [topics.STATE.name, topics.SETPOINT.name, topics.CABLE_BREAK.name]
    for msg in reader.messages(wanted):
        if msg.topic == topics.STATE.name:
            states.append((deserialize_message(msg.data, PlatformState), msg.log_time_ns))
        elif msg.topic == topics.SETPOINT.name:
            sets.append((deserialize_message(msg.data, WinchSetpoint), msg.log_time_ns))
        else:
            breaks.append(deserialize_message(msg.data, CableBreak))
    counts = dict(reader.message_counts)
    reader.close()
    if not states or not sets:
        raise ValueError(
            f"{path}: needs platform states and setpoints, got {len(states)} and {len(sets)}"
        )
    st_ns = np.array([_stamp_ns(s.header.stamp) for s, _ in states], dtype=np.int64)
    # The motion starts with the first applied setpoint (drive_state ACTIVE). In cell mode
    # the drives already pull f_min while the sim holds, so applied forces do not tell.
    active = np.array([s.drive_state == PlatformState.DRIVE_ACTIVE for s, _ in states])
    applied = np.array(
        [np.sum(s.applied_forces) if len(s.applied_forces) else 0.0 for s, _ in states]
    )
    moving = np.flatnonzero(active) if active.any() else np.flatnonzero(applied > 0)
    t0_ns = int(st_ns[moving[0] - 1 if moving.size and moving[0] > 0 else 0])
    d = 3 if states[0][0].dof == 6 else 2
    pos = np.array(
        [[s.pose.position.x, s.pose.position.y, s.pose.position.z][:d] for s, _ in states]
    )
    vel = np.array([[s.twist.linear.x, s.twist.linear.y, s.twist.linear.z][:d] for s, _ in states])
    intact = np.array([list(s.cable_intact) for s, _ in states], dtype=bool)
    # Setpoints are stamped with the wall clock; map them onto sim time through the state
    # they were computed from.
    state_of = np.array([_stamp_ns(s.state_stamp) for s, _ in sets], dtype=np.int64)
    return RunData(
        t_state=(st_ns - t0_ns) * 1e-9,
        pos=pos,
        vel=vel,
        intact=intact,
        t_set=(state_of - t0_ns) * 1e-9,
        forces=np.array([list(s.forces) for s, _ in sets]),
        method=np.array([s.method for s, _ in sets]),
        method_names=[s.method_name for s, _ in sets],
        wrench_met=np.array([s.wrench_met for s, _ in sets]),
        compute_time=np.array([s.compute_time for s, _ in sets]),
        residual=np.array([s.residual_norm for s, _ in sets]),
        breaks=[
            ((_stamp_ns(b.header.stamp) - t0_ns) * 1e-9, b.cable_index, b.reason) for b in breaks
        ],
        set_stamp_ns=np.array([_stamp_ns(s.header.stamp) for s, _ in sets], dtype=np.int64),
        set_log_ns=np.array([t for _, t in sets], dtype=np.int64),
        state_ns_of_setpoint=state_of,
        counts=counts,
    )


def method_switches(run: RunData) -> list[tuple[float, str, str]]:
    """(time, from, to) for each change of the producing method after the motion started."""
    out = []
    keep = run.t_set >= 0.0
    names = [n for n, k in zip(run.method_names, keep, strict=True) if k]
    ts = run.t_set[keep]
    for i in range(1, len(names)):
        if names[i] != names[i - 1]:
            out.append((float(ts[i]), names[i - 1], names[i]))
    return out


def summarize(
    run: RunData,
    goal: FloatArray,
    f_min: float,
    f_max: float,
    goal_tol: float = 0.01,
    stop_speed: float = 0.05,
) -> dict:
    """Time to goal, overshoot, peak speed, switches, force range, rate and late cycles.

    goal_tol [m]: reached when the distance to the goal first drops below it.
    stop_speed [m/s]: stopped from the first time after which the platform stays within
    goal_tol of the goal below this speed.
    """
    goal = np.asarray(goal, dtype=float)[: run.pos.shape[1]]
    moving = run.t_state >= 0.0
    t, pos, vel = run.t_state[moving], run.pos[moving], run.vel[moving]
    dist = np.linalg.norm(pos - goal, axis=1)
    speed = np.linalg.norm(vel, axis=1)
    reached = np.flatnonzero(dist < goal_tol)
    t_goal = float(t[reached[0]]) if reached.size else float("nan")
    # Overshoot: how far the platform passes the goal along the initial approach direction.
    approach = goal - pos[0]
    approach /= max(np.linalg.norm(approach), 1e-12)
    overshoot = float(max(0.0, np.max((pos - goal) @ approach)))
    ok = (dist < goal_tol) & (speed < stop_speed)
    settled = np.flatnonzero(~ok)
    t_stop = float("nan")
    if ok[-1]:
        t_stop = float(t[settled[-1] + 1]) if settled.size else float(t[0])
    act = run.t_set >= 0.0
    f = run.forces[act]
    active_cols = np.all(run.intact[moving], axis=0) if run.intact.size else None
    fa = f[:, active_cols] if active_cols is not None else f
    periods = np.diff(run.set_stamp_ns) * 1e-9
    span = (run.set_stamp_ns[-1] - run.set_stamp_ns[0]) * 1e-9
    return {
        "time_to_goal_s": t_goal,
        "stopped_s": t_stop,
        "overshoot_m": overshoot,
        "peak_speed_mps": float(speed.max()),
        "final_distance_m": float(dist[-1]),
        "switches": method_switches(run),
        "force_max_N": float(fa.max()),
        "force_min_N": float(fa.min()),
        "forces_within_limits": bool(np.all(fa >= f_min - 1e-9) and np.all(fa <= f_max + 1e-9)),
        "broken_cable_forces_zero": _broken_forces_zero(run),
        "rate_hz": float((len(run.set_stamp_ns) - 1) / span) if span > 0 else float("nan"),
        "period_p99_us": float(np.percentile(periods, 99) * 1e6) if periods.size else float("nan"),
        "late_cycles": int(np.sum(periods > 1.5 * np.median(periods))) if periods.size else 0,
        "setpoints": len(run.set_stamp_ns),
        # Each state's forces are computed once; the cycles that reuse them cost ~nothing.
        "compute_median_us": float(
            np.median(run.compute_time[np.unique(run.state_ns_of_setpoint, return_index=True)[1]])
            * 1e6
        ),
    }


def _broken_forces_zero(run: RunData) -> bool:
    """Each broken cable's setpoint is exactly 0 from the setpoint after its last break
    event on (the sim's event, or the detector's, which comes later and removes it)."""
    ok = True
    for cable in {c for _t, c, _why in run.breaks}:
        t_removed = max(t for t, c, _why in run.breaks if c == cable)
        after = run.t_set > t_removed
        ok = ok and bool(np.all(run.forces[after, cable] == 0.0))
    return ok


def format_summary(s: dict) -> str:
    """A one-screen text summary."""
    lines = [
        f"time to goal      : {s['time_to_goal_s']:.3f} s (within 1 cm)",
        f"stopped           : {s['stopped_s']:.3f} s (within 1 cm, below 0.05 m/s)",
        f"overshoot         : {s['overshoot_m'] * 1000:.1f} mm",
        f"peak speed        : {s['peak_speed_mps']:.2f} m/s",
        f"final distance    : {s['final_distance_m'] * 1000:.2f} mm",
        f"forces            : {s['force_min_N']:.2f} .. {s['force_max_N']:.2f} N "
        f"(within limits: {s['forces_within_limits']}, broken cable 0 N: "
        f"{s['broken_cable_forces_zero']})",
        f"control rate      : {s['rate_hz']:.1f} Hz, period p99 {s['period_p99_us']:.0f} us, "
        f"late cycles {s['late_cycles']} of {s['setpoints']}",
        f"compute per state : {s['compute_median_us']:.1f} us (median, cycles that computed)",
        "method switches   :",
    ]
    lines += [f"  {t:7.3f} s  {a} -> {b}" for t, a, b in s["switches"]] or ["  none"]
    return "\n".join(lines)


def plot_fig6(
    run: RunData, path: str | Path, goal: FloatArray, f_min: float, f_max: float, title: str = ""
) -> None:
    """Position, velocity, method switch and forces over time, like the paper's Fig. 6."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    ts, tf = run.t_state >= 0, run.t_set >= 0
    labels = "xyz"
    for k in range(run.pos.shape[1]):
        ax[0].plot(run.t_state[ts], run.pos[ts, k], label=f"{labels[k]}")
        ax[0].axhline(goal[k], ls=":", color=f"C{k}", lw=0.8)
        ax[1].plot(run.t_state[ts], run.vel[ts, k], label=f"v{labels[k]}")
    ax[1].plot(run.t_state[ts], np.linalg.norm(run.vel[ts], axis=1), "k--", lw=0.8, label="|v|")
    ax[0].set_ylabel("position [m]")
    ax[1].set_ylabel("velocity [m/s]")
    names = [
        "puncture",
        "improved_closed_form",
        "nearest_corner",
        "slack_qp",
        "safe_hold",
        "feasibility_lp",
    ]
    used = sorted(set(run.method[tf].tolist()) | {0, 2})
    level = {m: k for k, m in enumerate(used)}
    ax[2].step(run.t_set[tf], [level[m] for m in run.method[tf]], where="post")
    ax[2].set_yticks(range(len(used)), [names[m].replace("_", " ") for m in used])
    ax[2].set_ylim(-0.3, len(used) - 0.7)
    ax[2].set_ylabel("method")
    for i in range(run.forces.shape[1]):
        ax[3].plot(run.t_set[tf], run.forces[tf, i], label=f"f{i + 1}", lw=1)
    for lim in (f_min, f_max):
        ax[3].axhline(lim, color="grey", ls="--", lw=0.8)
    ax[3].set_ylabel("cable force [N]")
    ax[3].set_xlabel("time since release [s]")
    for a in ax[[0, 1, 3]]:
        a.legend(loc="upper right", fontsize=8, ncol=3)
        a.grid(alpha=0.3)
    for t, _cable, _ in run.breaks:
        for a in ax:
            a.axvline(max(t, 0.0), color="red", lw=0.6, alpha=0.5)
    ax[0].set_title(title or "cable-break rescue")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cell_summary(path: str | Path, run: RunData) -> dict:
    """How the force node did on the cell interface (state_source joint_states), judged
    against the sim's ground truth in the same bag.

    * fk error [m]: distance between the position of each converged PoseEstimate and the
      sim's PlatformState of the same stamp (a joint state is stamped with its sim step);
    * break detected [s]: the first CableBreak with reason ``detected`` minus the sim's
      own event (the ground truth) for that cable; nan if either is missing.
    """
    from rclpy.serialization import deserialize_message

    from cdpr_msgs.msg import PlatformState, PoseEstimate

    reader = BagReader(path)
    truth: dict[int, FloatArray] = {}
    est: list[tuple[int, FloatArray]] = []
    not_converged = 0
    for msg in reader.messages([topics.STATE.name, topics.POSE_ESTIMATE.name]):
        if msg.topic == topics.STATE.name:
            s = deserialize_message(msg.data, PlatformState)
            p = s.pose.position
            truth[_stamp_ns(s.header.stamp)] = np.array([p.x, p.y, p.z])
        else:
            e = deserialize_message(msg.data, PoseEstimate)
            if e.converged:
                est.append((_stamp_ns(e.header.stamp), np.asarray(e.pose, dtype=float)))
            else:
                not_converged += 1
    reader.close()
    d = run.pos.shape[1]
    errors = [
        float(np.linalg.norm(x[:d] - truth[ns][:d])) for ns, x in est if ns in truth
    ]  # d = 2 (planar: x, y; the angle of dof 3 is not a position) or 3
    err = np.array(errors) if errors else np.full(1, np.nan)
    latency = float("nan")
    detected = [(t, c) for t, c, why in run.breaks if why == "detected"]
    actual = [(t, c) for t, c, why in run.breaks if why != "detected"]
    for t_true, cable in sorted(actual):
        hits = [t for t, c in detected if c == cable]
        if hits:
            latency = min(hits) - t_true
            break
    return {
        "pose_estimates": len(est) + not_converged,
        "paired": len(errors),
        "not_converged": not_converged,
        "fk_error_p50_m": float(np.percentile(err, 50)),
        "fk_error_p99_m": float(np.percentile(err, 99)),
        "fk_error_max_m": float(np.max(err)),
        "break_detected_s": latency,
        "detections": len(detected),
        "false_detections": sum(1 for _t, c in detected if c not in {a for _s, a in actual}),
    }


def format_cell_summary(c: dict) -> str:
    """The cell demo's extra summary lines (issue #15)."""
    ms = c["break_detected_s"] * 1e3
    det = f"{ms:.1f} ms after the break (detector)" if np.isfinite(ms) else "NOT detected"
    if c["false_detections"]:
        det += f", {c['false_detections']} false detection(s)"
    return "\n".join(
        [
            "state source      : joint_states (forward kinematics)",
            f"break detected    : {det}",
            f"fk error          : p50 {c['fk_error_p50_m'] * 1e3:.3f} / p99 "
            f"{c['fk_error_p99_m'] * 1e3:.3f} / max {c['fk_error_max_m'] * 1e3:.3f} mm "
            f"({c['paired']} poses, {c['not_converged']} not converged)",
        ]
    )
