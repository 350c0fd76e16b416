"""Loop benchmark: the whole system over DDS (sim_node, force_node, recorder as processes).

For each candidate (a set of force-node parameters, CANDIDATES), runs the r = 2 rescue for
--seconds of motion and prints, from the recorded bag: achieved rate, period p50/p99/max
(of the setpoint stream from the first to the last answer to a state, a stale episode's
holds included: the run's end, when the sim stops, is no gap),
late cycles (> 1.5 periods), compute time per cycle, state-to-setpoint latency p50/p99
across processes (the force node's publish time of a setpoint minus the sim's publish time
of the state it was computed from, both wall clock: the setpoint stamp and the state's DDS
source timestamp carried in state_source_time; not filled by the rclpy thread/timer loops),
the same latency as the recorder sees it (its receive time of the setpoint minus that of
the state: adds the recorder's own queueing, and is negative when the recorder got the
setpoint first; "reversed" is how often), messages lost (gaps in the step/cycle
counters), from the force node's /diagnostics, the worst 1 s window's wake-up past a
deadline (the OS did not run the loop; the C wait only), GIL wait after it and DDS write,
and the sim's pace (simulated time per wall time; 0.89 until the 0.3.2 lockstep fix).
Goal on 2 cores: >= 1995 Hz, p99 <= 600 us, late <= 0.2 %, latency p99 <= 400 us.

--state-source cell: the cell demo's set-up (make demo-cell): the force node on
/joint_states (forward kinematics, its own break detector), the sim as the ros2_control
stand-in (interface cell: drives, sensor noise and delay; the break 10 ms into the motion),
sending it no state and no break. --state-source joint_states: the force node in cell mode
fed by bench/joint_publisher.py instead (1 kHz JointState of a slow circle around the
goal, no dynamics, no break). In both the latency is the joint state's publish -> the
setpoint's publish, lost states are gaps in the 1 ms stamp grid; the pace is the sim's or
the publisher's.

Run: .venv/bin/python bench/loop.py [--seconds 30] [--repeat 2] [--candidates inline ...]
     [--hogs 2]  (CPU-bound processes beside the nodes)
     [--keep DIR]  (the bags and node logs stay in DIR) [--state-source cell]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from cdpr_msgs.msg import PlatformState, WinchSetpoint
from cdpr_ros_common import topics
from cdpr_tools.bag import BagReader
from cdpr_tools.demo import CELL_FORCE_ARGS, CELL_SIM_ARGS
from cdpr_tools.procs import ROOT, NodeProcess, free_domain_id, ros_env

PARAMS = ROOT / "config/params/paper_r2_rescue.yaml"
# The YAML's setting: the force loop alone on CPU 1 (busy_wait), every other thread of the
# three nodes on CPU 0, the sim's stepping thread and the force node's middleware receive
# threads SCHED_FIFO. "free" candidates: every thread on every CPU, only the loop FIFO.
_PINNED = {"fifo_priority": 40}
_ALL = list(range(os.cpu_count() or 1))
_FREE = {
    "fifo_priority": 40,
    "busy_wait": False,
    "loop_cpu_affinity": _ALL,
    "cpu_affinity": _ALL,
    "middleware_fifo_priority": 0,
}
# name -> force-node parameters over config/params/paper_r2_rescue.yaml
CANDIDATES: dict[str, dict[str, object]] = {
    "inline/pinned": {**_PINNED, "loop_mode": "inline"},
    "inline/pinned-busy": {**_PINNED, "loop_mode": "inline", "busy_wait": False},
    # the YAML's: thread loop, compiled I/O, state trigger, pinned, busy_wait, output phase
    "thread/pinned": {**_PINNED, "loop_mode": "thread"},
    "thread/pinned-nospin": {**_PINNED, "loop_mode": "thread", "busy_wait": False},
    "thread/pinned-phase100": {**_PINNED, "loop_mode": "thread", "output_phase": 1.0e-4},
    "thread/pinned-dds": {**_PINNED, "loop_mode": "thread", "middleware_fifo_priority": 0},
    "thread/pinned-grid": {**_PINNED, "loop_mode": "thread", "state_trigger": False},
    # the node's defaults: no pinning, no spinning
    "inline": {**_FREE, "loop_mode": "inline"},
    "inline+busy": {**_FREE, "loop_mode": "inline", "busy_wait": True},
    # a loop thread woken by each new state (state_trigger)
    "thread": {**_FREE, "loop_mode": "thread"},
    "thread+busy": {**_FREE, "loop_mode": "thread", "busy_wait": True},
    "thread-trigger": {**_FREE, "loop_mode": "thread", "state_trigger": False},
    "thread-pubthread": {**_FREE, "loop_mode": "thread", "publisher_thread": False},
    "thread+events": {**_FREE, "loop_mode": "thread", "executor": "events"},
    # 0.2.0's default: everything through rclpy message objects
    "inline-rclpy": {**_FREE, "loop_mode": "inline", "rt_io": "rclpy"},
    "thread-rclpy": {**_FREE, "loop_mode": "thread", "executor": "events", "rt_io": "rclpy"},
    "timer-rclpy": {**_FREE, "loop_mode": "timer", "executor": "events", "rt_io": "rclpy",
                    "fifo_priority": 0},
}  # fmt: skip


def _ros_value(v: object) -> str:
    return str(v).lower() if isinstance(v, bool) else str(v)


def run_candidate(
    name: str, seconds: float, out: Path, state_source: str = "platform_state"
) -> dict[str, float]:
    domain = free_domain_id()
    bag = out / f"loop_{name.replace('/', '_')}_{time.time_ns()}.mcap"  # repeats: new files
    base = ["--ros-args", "--params-file", str(PARAMS)]
    params = CANDIDATES[name]
    args = list(base)
    for key, value in params.items():
        args += ["-p", f"{key}:={_ros_value(value)}"]
    cell = state_source == "joint_states"
    if cell:
        args += ["-p", "state_source:=joint_states"]
    elif state_source == "cell":
        args += CELL_FORCE_ARGS
    # free: the sim and the recorder on every CPU too, the sim at normal priority
    free = params.get("cpu_affinity") == _ALL
    others = ["-p", f"cpu_affinity:={_ALL}", "-p", "fifo_priority:=0"] if free else []
    logs = out / bag.stem  # one directory per run: repeats keep their logs
    force = NodeProcess("force_node", args, domain, logs)
    time.sleep(1.0)
    rec = NodeProcess("recorder", ["-o", str(bag), *base, *others], domain, logs)
    time.sleep(1.5)
    if cell:
        with open(logs / "joint_publisher.log", "w") as log:
            cmd = [sys.executable, str(ROOT / "bench/joint_publisher.py"), "--seconds",
                   str(seconds)]  # fmt: skip
            pub = subprocess.Popen(cmd, env=ros_env(domain), stdout=log, stderr=subprocess.STDOUT)
            try:
                pub.wait(seconds + 60.0)
            finally:
                if pub.poll() is None:
                    pub.kill()
                for p in (force, rec):
                    p.stop()
        return analyse(bag, topics.JOINT_STATES.name)
    sim_args = [*base, "-p", f"max_duration:={seconds}", *others]
    if state_source == "cell":
        sim_args += CELL_SIM_ARGS
    sim = NodeProcess("sim_node", sim_args, domain, logs)
    try:
        sim.wait(seconds + 60.0)
    finally:
        for p in (sim, force, rec):
            p.stop()
    return analyse(bag, topics.JOINT_STATES.name if state_source == "cell" else topics.STATE.name)


def analyse(bag: Path, state_topic: str = topics.STATE.name) -> dict[str, float]:
    """The figures of one run from its bag (see the module docstring).

    Each state is paired with the first setpoint computed from it (the lowest cycle whose
    state_stamp names it; a 2 kHz loop on a 1 kHz state uses each state twice and the
    second use adds half a state period by design), whatever order the recorder logged
    them in: the recorder may receive a setpoint before the state it answers."""
    reader = BagReader(bag)
    state_rx: dict[int, int] = {}  # state stamp -> the recorder's receive time
    steps: list[int] = []
    sim_t: list[tuple[int, int]] = []  # (state stamp = simulated time, receive time) [ns]
    # state stamp -> (cycle, setpoint stamp, compute time, recorder receive, source time)
    first: dict[int, tuple[int, int, float, int, int]] = {}
    stamps, all_cycles = [], []
    holds: list[int] = []  # stamps of the stale holds (state stamp 0)
    worst = {"max_wake_late_s": np.nan, "max_gil_wait_s": np.nan, "max_publish_s": np.nan}
    for m in reader.messages([state_topic, topics.SETPOINT.name, topics.DIAGNOSTICS.name]):
        if m.topic == topics.DIAGNOSTICS.name:
            for status in deserialize_message(m.data, DiagnosticArray).status:
                for kv in status.values:
                    if kv.key in worst:
                        worst[kv.key] = np.fmax(worst[kv.key], float(kv.value))
            continue
        if m.topic == state_topic:
            joint = state_topic == topics.JOINT_STATES.name
            s = deserialize_message(m.data, JointState if joint else PlatformState)
            stamp = s.header.stamp.sec * 10**9 + s.header.stamp.nanosec
            state_rx[stamp] = m.log_time_ns
            # joint states carry no step counter: their place on the 1 ms grid
            steps.append(round((stamp - sim_t[0][0]) * 1e-6) if joint and sim_t else 0)
            if not joint:
                steps[-1] = s.step
            sim_t.append((stamp, m.log_time_ns))
            continue
        sp = deserialize_message(m.data, WinchSetpoint)
        all_cycles.append(sp.cycle)
        st = sp.state_stamp.sec * 10**9 + sp.state_stamp.nanosec
        stamp = sp.header.stamp.sec * 10**9 + sp.header.stamp.nanosec
        if st == 0:
            holds.append(stamp)  # a stale hold: before the first state, or a stale episode
            continue
        stamps.append(stamp)
        if st not in first or sp.cycle < first[st][0]:
            first[st] = (sp.cycle, stamp, sp.compute_time, m.log_time_ns, sp.state_source_time)
    reader.close()
    pairs = [(st, *v) for st, v in first.items() if st in state_rx]
    if len(stamps) < 2 or not pairs:
        raise RuntimeError(f"{bag}: no setpoints computed from recorded states (node logs)")
    stamps_a = np.sort(np.array(stamps, dtype=np.int64))
    # The stream the drives get between the first and the last answer: the holds of a stale
    # episode in it (the sim's end, a stall) are setpoints too, not a gap.
    inside = [h for h in holds if stamps_a[0] < h < stamps_a[-1]]
    period = np.diff(np.sort(np.concatenate([stamps_a, np.array(inside, dtype=np.int64)]))) * 1e-3
    compute = np.array([p[3] for p in pairs])
    at_rec = np.array([p[4] - state_rx[p[0]] for p in pairs]) * 1e-3
    e2e = np.array([p[2] - p[5] for p in pairs if p[5]] or [np.nan]) * 1e-3
    span = (stamps_a[-1] - stamps_a[0]) * 1e-9
    return {
        "rate_hz": (len(stamps_a) + len(inside) - 1) / span,
        "p50_us": float(np.percentile(period, 50)),
        "p99_us": float(np.percentile(period, 99)),
        "max_us": float(period.max()),
        "late_pct": float(100.0 * np.mean(period > 750.0)),
        "compute_us": float(np.median(compute) * 1e6),
        "lat_p50_us": float(np.percentile(at_rec, 50)),
        "lat_p99_us": float(np.percentile(at_rec, 99)),
        "rec_reversed_pct": float(100.0 * np.mean(at_rec < 0)),
        "e2e_p50_us": float(np.percentile(e2e, 50)),
        "e2e_p99_us": float(np.percentile(e2e, 99)),
        "lost_setpoints": int(np.sum(np.diff(all_cycles) - 1)),
        "lost_states": int(np.sum(np.diff(steps) - 1)),
        "setpoints": len(stamps),
        # the sim's pace: simulated time per wall time over the recorded states (1.0 = real
        # time; the lockstep slows it only when the controller answers late)
        "sim_rtf": (sim_t[-1][0] - sim_t[0][0]) / max(sim_t[-1][1] - sim_t[0][1], 1),
        # the force node's /diagnostics, worst 1 s window [ms]: its C wait past the deadline
        # (the OS did not run the loop), its GIL wait after it, the longest DDS write pair
        "wake_late_ms": float(worst["max_wake_late_s"] * 1e3),
        "gil_wait_ms": float(worst["max_gil_wait_s"] * 1e3),
        "publish_ms": float(worst["max_publish_s"] * 1e3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="motion time per candidate [s]")
    ap.add_argument("--candidates", nargs="*", default=list(CANDIDATES), choices=list(CANDIDATES))
    ap.add_argument("--repeat", type=int, default=1, help="runs per candidate (the spread)")
    ap.add_argument("--keep", type=Path, help="keep the bags and node logs in this directory")
    ap.add_argument(
        "--state-source", choices=("platform_state", "cell", "joint_states"),
        default="platform_state",
        help="cell: the cell demo's set-up (the sim as the ros2_control stand-in); "
        "joint_states: the force node in cell mode, fed by bench/joint_publisher.py",
    )  # fmt: skip
    ap.add_argument("--hogs", type=int, default=0, help="CPU-bound processes beside the nodes "
                    "(normal priority, any CPU) for the whole run")  # fmt: skip
    args = ap.parse_args()
    print(
        f"{args.seconds:g} s per candidate, {args.hogs} CPU hogs; periods from setpoint stamps; "
        "latency: state publish -> setpoint publish (wall clock; not filled by the rclpy "
        "thread/timer loops); at the recorder: its receive times"
    )
    print(
        "| loop | rate Hz | period p50/p99/max us | late % | compute us | latency p50/p99 us "
        "| at the recorder p50/p99 us (reversed %) | lost setpoints/states "
        "| worst wake-up late / GIL wait / write ms | sim pace |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    hog = [sys.executable, "-c", "while True: pass"]
    hogs = [subprocess.Popen(hog) for _ in range(args.hogs)]
    try:
        _run_all(args)
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def _run_all(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp)
        for name in [c for c in args.candidates for _ in range(args.repeat)]:
            r = run_candidate(name, args.seconds, out, args.state_source)
            print(
                f"| {name} | {r['rate_hz']:.1f} | {r['p50_us']:.0f} / {r['p99_us']:.0f} / "
                f"{r['max_us']:.0f} | {r['late_pct']:.2f} | {r['compute_us']:.1f} | "
                f"{r['e2e_p50_us']:.0f} / {r['e2e_p99_us']:.0f} | "
                f"{r['lat_p50_us']:.0f} / {r['lat_p99_us']:.0f} ({r['rec_reversed_pct']:.1f}) | "
                f"{r['lost_setpoints']} / {r['lost_states']} | "
                f"{r['wake_late_ms']:.2f} / {r['gil_wait_ms']:.2f} / {r['publish_ms']:.2f} | "
                f"{r['sim_rtf']:.3f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
