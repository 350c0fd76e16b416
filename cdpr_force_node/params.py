"""The force node's parameters as one table, and the immutable snapshot the tick reads.

Plain Python: the ROS adapter (node.py) turns the table into declared parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr_core.distribution import (
    Backend,
    DistributorConfig,
    FeasibleMethod,
    ForceDistributor,
    Method,
)
from cdpr_core.errors import CdprError
from cdpr_core.robot import RobotModel
from cdpr_core.transfer import BLEND_MARGIN, MAX_FORCE_RATE
from cdpr_core.wrench import FieldGains
from cdpr_ros_common.ros_params import check_value

__all__ = [
    "BACKENDS",
    "BREAK_SOURCES",
    "FEASIBLE_METHODS",
    "FORCE_PARAMS",
    "LOOP_MODES",
    "METHODS",
    "RT_IO",
    "STATE_SOURCES",
    "ForceParams",
    "check_values",
]

METHODS = tuple(m.value for m in Method)
BACKENDS = tuple(b.value for b in Backend)
FEASIBLE_METHODS = tuple(m.value for m in FeasibleMethod)
LOOP_MODES = ("inline", "thread", "timer")
RT_IO = ("auto", "compiled", "rclpy")
STATE_SOURCES = ("platform_state", "joint_states")
BREAK_SOURCES = ("event", "detector", "both")


@dataclass(frozen=True)
class ForceParams:
    """Snapshot of every tunable the 2 kHz tick uses (swapped in whole, never mutated)."""

    control_rate: float
    stale_timeout: float
    goal_pose: NDArray[np.float64]
    gains: FieldGains
    config: DistributorConfig
    f_min: float
    f_max: float

    @staticmethod
    def from_values(v: dict) -> ForceParams:
        return ForceParams(
            control_rate=float(v["control_rate"]),
            stale_timeout=float(v["stale_timeout"]),
            goal_pose=np.asarray(v["goal_pose"], dtype=float),
            gains=FieldGains(
                zeta=v["zeta"],
                rho0=v["rho0"],
                Dp=v["Dp"],
                zeta_rot=v["zeta_rot"],
                rho0_rot=v["rho0_rot"],
                Dp_rot=v["Dp_rot"],
            ),
            config=DistributorConfig(
                method=Method(v["method"]),
                feasible_method=FeasibleMethod(v["feasible_method"]),
                p=float(v["p"]),
                D1=float(v["qp_D1"]),
                D2=float(v["qp_D2"]),
                backend=Backend(v["backend"]),
                # absent in sets recorded before issue #16: what the node did then
                exact_fallback=bool(v.get("exact_fallback", False)),
                max_force_rate=float(v.get("max_force_rate", 0.0)),
                period=1.0 / float(v["control_rate"]),
                blend_margin=float(v.get("blend_margin", 0.0)),
            ),
            f_min=float(v["f_min"]),
            f_max=float(v["f_max"]),
        )


def robot_defaults(robot: RobotModel) -> dict[str, Any]:
    """Parameter defaults only the robot knows: its force limits and workspace centre."""
    goal = np.zeros(robot.pose_size)
    if robot.workspace is not None:
        goal[: robot.workspace.shape[0]] = robot.workspace.mean(axis=1)
    return {
        "f_min": float(robot.f_min.min()),
        "f_max": float(robot.f_max.max()),
        "goal_pose": goal.tolist(),
        "expected_frame_id": robot.base_frame,
    }


def make_distributor(robot: RobotModel, params: ForceParams, removed: set[int]) -> ForceDistributor:
    """The distributor the force node runs for these parameters, with cables removed."""
    dist = ForceDistributor(
        robot.n, np.full(robot.m, params.f_min), np.full(robot.m, params.f_max), params.config
    )
    for i in sorted(removed):
        dist.remove_cable(i)
    return dist


def _check_frame(value: str) -> str | None:
    from cdpr_ros_common.rt_io import MAX_FRAME

    if len(value.encode()) > MAX_FRAME or any(c.isspace() for c in value):
        return f"expected_frame_id must be a frame name without spaces (<= {MAX_FRAME} bytes)"
    return None


def _spec():  # built lazily so the maths package does not import rclpy at import time
    from cdpr_ros_common.realtime import check_cpus
    from cdpr_ros_common.ros_params import ParamSpec as S

    return (
        S("robot_file", "string", "", "robot description YAML (config/robots/*.yaml); "
          "empty: the package's paper_r2_frame.yaml", unit="path", read_only=True),
        S("control_rate", "double", 2000.0, "force distribution rate", unit="Hz",
          low=1.0, high=10000.0),
        S("loop_mode", "string", "inline", "'inline': one thread runs the loop with absolute "
          "deadlines and serves the executor's callbacks (breaks, parameters, diagnostics) "
          "in the time left before each deadline; 'thread': the loop in its own thread (it "
          "also publishes /diagnostics), the executor in the main thread (with rt_io "
          "'compiled': state_trigger); 'timer': an "
          "rclpy timer on the executor", choices=LOOP_MODES, read_only=True),
        S("fifo_priority", "int", 0, "SCHED_FIFO priority of the control loop thread (inline: "
          "the main thread) "
          "(0: normal scheduling; needs rtprio rights, falls back with a warning)", low=0,
          high=99, read_only=True),
        S("middleware_fifo_priority", "int", 0, "SCHED_FIFO priority of the middleware's "
          "receive threads (Fast DDS dds.shm.* / dds.udp.*), which wake the loop when a "
          "state arrives (0: normal scheduling)", low=0, high=99, read_only=True),
        S("cpu_affinity", "int_array", None, "CPUs of the node's threads other than the "
          "control loop (middleware, executor, publisher thread); unset: all CPUs",
          read_only=True, check=check_cpus),
        S("cpu_latency_limit", "double", -1.0, "CPU wake-up latency the node requests "
          "while it runs (the kernel's PM QoS, /dev/cpu_dma_latency, as cyclictest holds "
          "it): idle CPUs enter no idle state slower to leave, so a sleeping loop wakes on "
          "time; 0: idle CPUs poll (costs power, system-wide); < 0: leave the system's "
          "setting. Needs write access to the device, else a warning", unit="s",
          low=-1.0, high=1.0, read_only=True),
        S("loop_cpu_affinity", "int_array", None, "CPUs of the control loop thread (inline: "
          "the main thread, which also serves the executor); unset: all CPUs. A core of its "
          "own keeps its caches warm: the cycle took 24 instead of 65 us here",
          read_only=True, check=check_cpus),
        S("state_sync", "double", 1.0e-4, "phase-lock the inline/thread loop to the state "
          "stream: "
          "the first cycle after a new state runs this long after its arrival (cuts the "
          "state-to-setpoint latency; the period stays fixed); 0: free-running", unit="s",
          low=0.0, high=0.01, read_only=True),
        S("busy_wait", "bool", False, "busy-wait the last busy_wait_span before each "
          "deadline instead of sleeping (inline loop, or thread loop with compiled rt_io): a "
          "punctual cycle start where sleeps wake late (this VM: 40 us p50, 200 us p99)",
          read_only=True),
        S("busy_wait_span", "double", 1.5e-4, "how long before each deadline busy_wait "
          "spins. In the thread loop with state_trigger the spin also sees an arriving state "
          "at once (a sleeping core wakes 40-400 us late here); with output_phase keep it "
          "within 75 % of the period: SCHED_FIFO threads above 95 % of a core are throttled "
          "for 50 ms each second (sched_rt_runtime_us), and the cycles a state starts "
          "between the deadlines spin more than that share (here 80 % was throttled beside "
          "two CPU hogs)", unit="s", low=0.0, high=0.01, read_only=True),
        S("output_phase", "double", 0.0, "each setpoint goes out this long after its cycle "
          "started (the state's arrival or the deadline) instead of as soon as it is "
          "computed: the computation's jitter (here a new state's cycle takes 50-300 us, a "
          "repeat 15 us) leaves the setpoint stream, whose period is then the states' and "
          "the deadlines'. A cycle that computes longer publishes at once and is counted "
          "(output_overruns, WARN above 1 % of a report's cycles); a state arriving during "
          "the wait (compiled rt_io with state_trigger) sends the waiting setpoint at once. "
          "Adds to the state-to-setpoint latency; shorter than the period 1/control_rate. "
          "0: publish at once",
          unit="s", low=0.0, high=0.01, read_only=True),
        S("executor", "string", "auto", "rclpy executor for subscriptions and services: "
          "'events' (rclpy.experimental.EventsExecutor: cheaper per callback), 'single' "
          "(SingleThreadedExecutor: next to a loop thread it leaves the GIL alone, where the "
          "EventsExecutor's spin held it for ms), 'auto' (events for loop_mode 'inline', "
          "single otherwise)", choices=("auto", "events", "single"), read_only=True),
        S("method", "string", "auto", "force distribution: auto = feasible method, nearest "
          "corner outside the WFW; auto_qp = feasible method, slack QP outside; or one method "
          "always", choices=METHODS),
        S("feasible_method", "string", "puncture", "feasibility check and feasible solution "
          "used by auto/auto_qp", choices=FEASIBLE_METHODS),
        S("exact_fallback", "bool", True, "when the feasible method finds nothing, an exact "
          "LP feasibility test decides before the outside method runs (a feasible wrench "
          "then gets method feasibility_lp)"),
        S("max_force_rate", "double", MAX_FORCE_RATE, "force-rate limit on every intact "
          "cable after the method, per computed setpoint (step = max_force_rate times the "
          "stamp difference of the states two setpoints came from, clamped to 1..20 loop "
          "periods), always inside [f_min, f_max]; a broken cable goes to 0 at once; "
          "0: off (docs/results.md 5d)", unit="N/s", low=0.0, high=1.0e9),
        S("blend_margin", "double", BLEND_MARGIN, "method auto: width of the band inside "
          "the WFW (capacity margin, cdpr_core/transfer.py) over which the feasible forces "
          "blend into the nearest corner's, so the two meet at the boundary; must be below "
          "(f_max - f_min) / 2; 0: off (docs/results.md 5d)", unit="N", low=0.0, high=1.0e6),
        S("backend", "string", "auto", "who computes the distribution: 'compiled' (the C "
          "kernel, csrc/distribute.c), 'numpy' (the reference modules), 'auto' (compiled when "
          "built and the robot fits: n <= 6, m <= 20)", choices=BACKENDS),
        S("rt_io", "string", "auto", "how the loop takes the state and publishes the "
          "setpoint: 'compiled' (csrc/rt_io.c on the rcl handles, no Python message objects "
          "per cycle; the loop takes every state itself, the executor never sees them), "
          "'rclpy' (message objects; the state through a subscription callback, taken in "
          "the cycle in loop_mode 'inline'), 'auto' (compiled when built)", choices=RT_IO,
          read_only=True),
        S("state_trigger", "bool", True, "rt_io 'compiled' with loop_mode 'thread': a new "
          "state starts a cycle at once and the period grid restarts from it (the latency of "
          "the state's arrival wake-up instead of a wait for the next deadline; a cycle is "
          "never later than its deadline, so the rate is >= control_rate: 2.2-2.5 kHz on a "
          "1 kHz state; replaces state_sync there)", read_only=True),
        S("publisher_thread", "bool", True, "rt_io 'compiled': the loop hands each setpoint "
          "to a publisher thread (SCHED_FIFO one below fifo_priority), as realtime_tools' "
          "RealtimePublisher does, instead of running the DDS write itself", read_only=True),
        S("p", "double", 20.0, "nearest-corner exponent p of g_j = (L/d_j)^p (eq. 12)",
          low=0.0, high=1.0e6, low_open=True),
        S("f_min", "double", 5.0, "minimum cable force (all cables); default: the robot "
          "file's", unit="N", low=0.0,
          high=1.0e6),
        S("f_max", "double", 150.0, "maximum cable force (all cables), must exceed f_min; "
          "default: the robot file's",
          unit="N", low=0.0, high=1.0e6, low_open=True),
        S("goal_pose", "double_array", [0.75, 0.75], "goal pose of the attractive field "
          "(default: the workspace centre): "
          "[x, y] (dof 2), [x, y, theta] (dof 3), [x, y, z, roll, pitch, yaw] (dof 6)",
          unit="m, rad"),
        S("zeta", "double", 400.0, "attractive field scaling zeta (eq. 14)", unit="N/m",
          low=0.0, high=1.0e7),
        S("rho0", "double", 0.2, "quadratic-to-conic switch distance rho0 (eq. 14)", unit="m",
          low=0.0, high=100.0, low_open=True),
        S("Dp", "double", 110.0, "translational damping D_p (eq. 15)", unit="N s/m", low=0.0,
          high=1.0e6),
        S("zeta_rot", "double", 20.0, "rotational field scaling (rigid bodies)", unit="N m/rad",
          low=0.0, high=1.0e6),
        S("rho0_rot", "double", 0.2, "rotational conic switch (rigid bodies)", unit="rad",
          low=0.0, high=10.0, low_open=True),
        S("Dp_rot", "double", 4.0, "rotational damping (rigid bodies)", unit="N m s/rad",
          low=0.0, high=1.0e5),
        S("qp_D1", "double", 1.0, "slack QP weight D1 on the wrench error (eq. 10)",
          unit="1/N^2", low=0.0, high=1.0e9, low_open=True),
        S("qp_D2", "double", 1.0e-3, "slack QP weight D2 on the deviation from the box centre",
          unit="1/N^2", low=0.0, high=1.0e9, low_open=True),
        S("stale_timeout", "double", 0.05, "no fresh state for this long (by arrival): hold "
          "f_min and report stale; a state stamped more than this behind the newest one seen "
          "is dropped as stale (older ones never replace a newer one)", unit="s", low=0.0,
          high=10.0, low_open=True),
        S("expected_frame_id", "string", "base", "header.frame_id a platform state must "
          "carry; states in another frame are dropped with a warning (default: the robot "
          "file's base_frame; empty: any frame)", unit="-", read_only=True,
          check=_check_frame),
        S("source_time_check", "bool", True, "also drop as stale a state that left its "
          "publisher (DDS source timestamp) more than stale_timeout before it is taken, by "
          "this host's wall clock: a backlog cannot look fresh; false where the publisher's "
          "clock is not synchronised with this host's", read_only=True),
        S("state_source", "string", "platform_state", "what the loop controls from: "
          "'platform_state' (the sim's cdpr_msgs/PlatformState on /cdpr/platform_state), "
          "'joint_states' (a ros2_control cell's sensor_msgs/JointState on /joint_states: "
          "the pose by forward kinematics of the cable lengths, one PoseEstimate published "
          "per joint state used; needs a winches section in the robot file)",
          unit="-", choices=STATE_SOURCES, read_only=True),
        S("break_source", "string", "event", "who reports cable breaks: 'event' (the "
          "CableBreak messages on /cdpr/cable_break, a drive-fault report), 'detector' (the "
          "node's own detector on the joint states, which then publishes CableBreak with "
          "reason 'detected'; no /cdpr/cable_break subscription), 'both'; detector and both "
          "need state_source joint_states", unit="-", choices=BREAK_SOURCES, read_only=True),
        S("break_tension_low", "double", 2.5, "detector: a measured tension below this is "
          "slack ...", unit="N", low=0.0, high=1.0e6, read_only=True),
        S("break_setpoint_high", "double", 4.0, "... while the smallest setpoint of the "
          "last break_setpoint_window exceeded this (must exceed break_tension_low; keep it "
          "below f_min, so that a broken cable held at f_min shows slack at once)",
          unit="N", low=0.0, high=1.0e6, low_open=True, read_only=True),
        S("break_setpoint_window", "double", 0.006, "detector: a tension is compared with "
          "the smallest setpoint published in this window (the drives follow a setpoint "
          "only after their sensor delay plus a few lag time constants: 1 ms + 2.5 x 2 ms "
          "in the sim; a rising setpoint is not a slack cable)", unit="s", low=0.0,
          high=1.0, low_open=True, read_only=True),
        S("break_residual_max", "double", 0.005, "detector: a cable whose leave-one-out "
          "forward-kinematics length residual exceeds this disagrees with the pose the "
          "others give (at most fk_max_residual)", unit="m", low=0.0, high=10.0,
          low_open=True, read_only=True),
        S("break_runaway_rate", "double", 2.0, "detector: a cable length rate above this "
          "(magnitude) is a drum running away", unit="m/s", low=0.0, high=1.0e4,
          low_open=True, read_only=True),
        S("break_debounce", "int", 3, "detector: consecutive joint states with evidence "
          "needed to detect a break (3 at 1 kHz: detected 3-4 ms after the break)",
          unit="-", low=1, high=1000, read_only=True),
        S("fk_max_residual", "double", 0.01, "joint_states: a forward-kinematics fit with "
          "a larger RMS length residual over the cables used is not used (hold f_min, "
          "ERROR)", unit="m", low=0.0, high=10.0, low_open=True, read_only=True),
        S("fk_max_cond", "double", 1.0e6, "joint_states: a pose whose length Jacobian has "
          "a larger condition number is singular, not used (hold f_min, ERROR)", unit="-",
          low=1.0, high=1.0e16, read_only=True),
    )  # fmt: skip


FORCE_PARAMS = _spec
# Of the period, what busy_wait_span + output_phase may spin with SCHED_FIFO: 250 + 150 us
# of 500 (80 %) was stopped for 50 ms by RT throttling in each of 4 runs beside two CPU
# hogs, 150 + 150 us (60 %) in none of 3 (bench/loop.py --state-source cell --hogs 2).
_MAX_SPIN_SHARE = 0.75


def _check_cell(values: dict[str, Any], robot: RobotModel) -> str | None:
    """Why the state/break source settings do not fit together or the robot, or None."""
    source = values.get("state_source", "platform_state")
    breaks = values.get("break_source", "event")
    if breaks in ("detector", "both") and source != "joint_states":
        return (
            f"break_source '{breaks}' needs state_source 'joint_states' (the detector reads "
            f"the joint states), got state_source '{source}'"
        )
    if source == "joint_states" and robot.winches is None:
        return f"state_source 'joint_states' needs a winches section in robot {robot.name}"
    low, high = values.get("break_tension_low", 2.5), values.get("break_setpoint_high", 4.0)
    if not low < high:
        return f"break_tension_low ({low} N) must be < break_setpoint_high ({high} N)"
    res, fk = values.get("break_residual_max", 0.005), values.get("fk_max_residual", 0.01)
    if res > fk:
        return (
            f"break_residual_max ({res} m) must be <= fk_max_residual ({fk} m): a fit "
            "rejected as inconsistent must show as length evidence"
        )
    return None


def check_values(values: dict[str, Any], robot: RobotModel, specs: dict) -> str | None:
    """Why a full set of force-node parameter values is unacceptable, or None."""
    for name, value in values.items():
        if name in specs and (reason := check_value(specs[name], value)):
            return reason
    if values["f_min"] >= values["f_max"]:
        return f"f_min ({values['f_min']} N) must be < f_max ({values['f_max']} N)"
    if len(values["goal_pose"]) != robot.pose_size:
        return (
            f"goal_pose needs {robot.pose_size} entries for robot {robot.name} "
            f"(dof {robot.dof}), got {len(values['goal_pose'])}"
        )
    if reason := _check_cell(values, robot):
        return reason
    period = 1.0 / values["control_rate"]
    if values["output_phase"] >= period:
        return (
            f"output_phase ({values['output_phase']} s) must be shorter than the period "
            f"1/control_rate ({period:.6g} s)"
        )
    spun = values["output_phase"] + (values["busy_wait_span"] if values["busy_wait"] else 0.0)
    if values["fifo_priority"] > 0 and spun > _MAX_SPIN_SHARE * period:
        return (
            f"busy_wait_span + output_phase ({spun:.6g} s) must stay within "
            f"{_MAX_SPIN_SHARE:.0%} of the period ({period:.6g} s): a SCHED_FIFO loop "
            "spinning above 95 % of a core is stopped for 50 ms each second "
            "(sched_rt_runtime_us), and the cycles a state starts between the deadlines "
            "spin more than this share"
        )
    try:
        make_distributor(robot, ForceParams.from_values(values), set())
    except (CdprError, ValueError) as err:
        return str(err)
    return None
