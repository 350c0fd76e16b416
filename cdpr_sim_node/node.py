"""ROS 2 node ``cdpr_sim_node``: steps the platform dynamics at 1 kHz and publishes its state.

A thin adapter around :mod:`cdpr_core.dynamics` (eq. 4, Euler–Cromer, section 4.1):

* subscribes ``SETPOINT`` (cdpr_msgs/WinchSetpoint): the latest valid forces are applied
  (zero-order hold); a malformed message is dropped with a throttled warning;
* subscribes ``REQUEST_BREAK`` (std_msgs/UInt16): breaks that cable at the next step;
* publishes ``STATE`` (cdpr_msgs/PlatformState) every ``publish_every`` steps and
  ``CABLE_BREAK`` (cdpr_msgs/CableBreak, reliable + transient local) once per broken cable.

Timing: a dedicated stepping thread sleeps to absolute deadlines t0 + k dt / realtime_factor
(monotonic clock), so lateness does not accumulate; when it falls behind it steps without
sleeping to catch up, and re-anchors after ``_MAX_LAG_S``. State stamps are simulated time:
the wall clock at start plus exactly round(dt * 1e9) ns per step.

Before the first valid setpoint arrives the node either holds the platform fixed at its
initial state (``hold_until_first_setpoint`` true, the default: the run does not depend on
which process starts first) or lets it hang in the minimum tensions f_min of the intact
cables. While held, the step counter and the stamps advance but simulated motion time does
not: ``break_time`` and ``max_duration`` are measured in motion time (from the release);
``hold_timeout`` bounds the wait for the controller.
"""

from __future__ import annotations

import array
import math
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from numpy.typing import NDArray
from rcl_interfaces.msg import (
    SetParametersResult,
)
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt16

from cdpr_core.cell_plant import JointSample, WinchCell, tensions_from_efforts
from cdpr_core.dynamics import (
    SimState,
    braked_step,
    break_cable,
    effective_forces,
    euler_cromer_step,
    initial_state,
)
from cdpr_core.errors import CdprError, ConfigError
from cdpr_core.robot import RobotModel, resolve_robot_file
from cdpr_msgs.msg import CableBreak, PlatformState, WinchSetpoint
from cdpr_ros_common import rt_io
from cdpr_ros_common.conditions import Condition
from cdpr_ros_common.config_errors import (
    NODE_CONFIG_ERRORS,
    ParamsError,
    check_unknown_parameters,
    init_or_report,
    report,
)
from cdpr_ros_common.realtime import CpuLatencyHold, name_thread, pin_process
from cdpr_ros_common.ros_params import ParamSpec
from cdpr_ros_common.rt_io import SimIo
from cdpr_ros_common.topics import (
    CABLE_BREAK,
    DIAGNOSTICS,
    EFFORT_COMMANDS,
    JOINT_STATES,
    REALTIME_QOS,
    REQUEST_BREAK,
    SETPOINT,
    STATE,
)

from .params import FAULT_REACTIONS, PARAMS, Params, check_params, default_pose, load
from .state_msg import DRIVE_STATES, fill_state_msg, state_fields

__all__ = [
    "FAULT_REACTIONS",
    "PARAMS",
    "ParamSpec",
    "Params",
    "SimNode",
    "check_params",
    "fill_state_msg",
    "main",
    "state_fields",
]

FloatArray = NDArray[np.float64]

_MAX_LAG_S = 0.05  # behind schedule by more than this: give up catching up, re-anchor
_LOCKSTEP_WARN = 3  # lockstep timeouts per status period that count as repeated
_WARN_PERIOD_S = 1.0  # throttle of warnings about bad messages
_STATUS_PERIOD_S = 1.0  # /diagnostics
_RING_MASK = (1 << 16) - 1  # lateness ring buffer: last 65536 steps


# ------------------------------------------------------------------------- the node


class SimNode(Node):
    """Simulated CDPR platform (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("cdpr_sim_node", **kwargs)
        self._values: dict[str, Any] = {}
        self._robot: RobotModel | None = None
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        for spec in PARAMS:
            self.declare_parameter(spec.name, spec.declared_default(), spec.descriptor())
        check_unknown_parameters(self)  # a misspelt name would be ignored without a word
        robot = self._robot
        if robot is None:  # pragma: no cover - robot_file is declared first
            raise ConfigError("robot_file was not loaded")
        reason = check_params(self._values, robot)
        if reason:
            raise ParamsError(reason)
        self.robot = robot
        self.rt_params = Params.from_values(self._values)
        p = self.rt_params
        x0 = np.array(p.initial_pose) if p.initial_pose else default_pose(robot)
        v0 = np.array(p.initial_velocity) if p.initial_velocity else None
        self.latest_state: SimState = initial_state(robot, x0, v0)
        # The outcome: distance of the position (x, y[, z]) to the goal's; the motion time
        # since which the platform stays within goal_tolerance (None: outside).
        goal = np.array(p.goal_pose) if p.goal_pose else default_pose(robot)
        self._n_pos = 3 if robot.dof == 6 else 2
        self.goal = goal
        self.goal_distance = float(np.linalg.norm(x0[: self._n_pos] - goal[: self._n_pos]))
        self.goal_since: float | None = None
        self._setpoints_seen = 0  # valid setpoints received, applied or not
        self._safe_holds_seen = 0
        self._wait_note = ""  # what the hold waits for, logged when it changes
        # The setpoint the drives hold: (forces [N], stamp of the state it answers [ns]);
        # one tuple, so the stepping thread never sees forces and stamp of two setpoints.
        self._command: tuple[FloatArray, int] | None = None
        self._fresh_at = 0.0  # time.monotonic() when the last fresh setpoint came
        self._applied_age = -1.0  # [s] of the setpoint applied in the last step; -1: none
        self._drive_state = PlatformState.DRIVE_WAITING
        self._stale_setpoints = 0  # computed from states older than max_command_age
        self._older_setpoints = 0  # answers to older states than the held one's
        self._window = {
            "stale": 0, "misses": 0, "faults": 0, "max_age": 0.0, "t": time.monotonic()
        }  # fmt: skip
        log = self.get_logger()
        self._fault = Condition("drive watchdog tripped", log, "error")
        self._stale_cond = Condition("stale setpoints", log)
        self._miss_cond = Condition("repeated lockstep timeouts", log)
        self._break_requests: deque[tuple[int, str]] = deque()
        self._break_fired = False
        self.step = 0
        self.finished = threading.Event()
        self._answered = threading.Event()  # lockstep: a setpoint for the latest state came
        self._awaited_stamp_ns = 0
        self._lockstep_misses = 0
        self._lockstep_waits = 0  # steps whose answer was not in by their deadline
        self.exit_code = 0  # for main(): 1 the stepping thread died, 3 hold_timeout
        self._stop = threading.Event()
        self._lateness = np.zeros(_RING_MASK + 1)  # ring buffer of wake-up lateness [s]
        self._reanchors = 0
        self._state_msg = self._new_state_msg()
        self._pub_state = self.create_publisher(PlatformState, STATE.name, STATE.qos)
        self._rejected = 0  # commands dropped as malformed (setpoints or effort arrays)
        self._window["rejected"] = 0
        self._last_reject = ""
        self._reject_cond = Condition("rejected commands", log)
        # interface: the cell's drives and sensors (cell, both); setpoints in unless cell
        self._interface = p.interface
        self._setpoints_in = p.interface != "cell"
        self._cell: WinchCell | None = None
        self._sample: JointSample | None = None
        self._pub_joints = None
        if p.interface != "platform_state":
            self._make_cell(p)
        self._pub_break = self.create_publisher(CableBreak, CABLE_BREAK.name, CABLE_BREAK.qos)
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name, DIAGNOSTICS.qos)
        self.create_timer(_STATUS_PERIOD_S, self._publish_status)
        self._io: SimIo | None = None
        self._raw_setpoint_sub = None
        self._warned: dict[str, float] = {}
        self.io_note = self._make_rt_io(p.rt_io)
        if self._io is None and self._setpoints_in:
            self.create_subscription(WinchSetpoint, SETPOINT.name, self._on_setpoint, REALTIME_QOS)
        if not self._setpoints_in and self._io is None:
            # best effort keep last 16: a reliable default-QoS writer (`ros2 topic pub`) matches
            self.create_subscription(
                Float64MultiArray, EFFORT_COMMANDS.name, self._on_efforts, REALTIME_QOS
            )
        self.create_subscription(
            UInt16, REQUEST_BREAK.name, self._on_request_break, REQUEST_BREAK.qos
        )
        if p.cpu_affinity and (why := pin_process(p.cpu_affinity)):
            self.get_logger().warning(f"cpu_affinity: {why}")
        self._latency_hold = None
        if p.cpu_latency_limit >= 0.0:
            self._latency_hold = CpuLatencyHold(p.cpu_latency_limit)
            if self._latency_hold.why:
                self.get_logger().warning(f"cpu_latency_limit: {self._latency_hold.why}")
        self._thread = threading.Thread(target=self._run, name="cdpr_sim_step", daemon=True)
        start = "holding until the first setpoint" if p.hold_until_first_setpoint else "in f_min"
        if self._cell is not None:
            c = self._cell.params
            self.io_note += (
                f"; interface {p.interface}: /joint_states every step (sensor delay "
                f"{c.delay_steps} steps)"
                + (f", effort arrays on {EFFORT_COMMANDS.name}" if p.interface == "cell" else "")
            )
        self.get_logger().info(
            f"robot {robot.name} (dof {robot.dof}, {robot.m} cables) from "
            f"{resolve_robot_file(p.robot_file)}; "
            f"dt {p.step_size} s, x0 {np.round(x0, 6).tolist()}, {start}; I/O: {self.io_note}"
        )

    def _make_cell(self, p: Params) -> None:
        """The drives and sensors of the winch cell, holding f_min from the start (the
        tension the sim hangs the platform in: no fake slack cable before the first
        command), and the /joint_states publisher with its preallocated message."""
        robot = self.robot
        self._cell = WinchCell(robot, p.cell_params(), robot.f_min, self.latest_state)
        if p.interface == "cell":  # the ground truth's forces from the first state on
            state = self.latest_state
            forces = effective_forces(self._cell.tension, state.intact)
            self.latest_state = replace(state, applied_forces=forces)
        self._sample = self._cell.sense(robot, self.latest_state, 0.0)
        self._pub_joints = self.create_publisher(JointState, JOINT_STATES.name, JOINT_STATES.qos)
        self._joint_msg = JointState()
        self._joint_msg.name = [w.joint for w in robot.winches]
        m = robot.m
        tol = 1e-9 * np.maximum(robot.f_max, 1.0)
        self._tension_range = (-tol, robot.f_max + tol)  # a command outside: rejected
        self._m = m

    def _make_rt_io(self, choice: str) -> str:
        """The compiled setpoint take and state publish when chosen and built (the force
        node's rt_io); its setpoint subscription is in no executor: the stepping thread
        takes the newest setpoint itself."""
        try:
            use, note = rt_io.choose(choice)
        except RuntimeError as err:
            raise ConfigError(str(err)) from err
        if not use:
            return note
        if self._setpoints_in:
            self._raw_setpoint_sub = rt_io.executor_free_subscription(
                self, WinchSetpoint, SETPOINT.name, REALTIME_QOS
            )
        else:  # cell: the effort arrays, taken by the stepping thread as setpoints are
            self._raw_setpoint_sub = rt_io.executor_free_subscription(
                self, Float64MultiArray, EFFORT_COMMANDS.name, REALTIME_QOS
            )
        self._io = SimIo(self.robot, self._raw_setpoint_sub, self._pub_state)
        self._io.set_frame_id(self.rt_params.frame_id)
        self._io.watch()
        if self._cell is not None:
            self._io.set_joint_states(tuple(w.joint for w in self.robot.winches), self._pub_joints)
        return "compiled"

    # ---------------------------------------------------------------- parameters

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        """Validate only (no side effects): the node keeps its old values on failure."""
        candidate = {p.name: p.value for p in params}
        robot = self._robot
        if "robot_file" in candidate:
            try:
                robot = load(candidate["robot_file"])
            except ConfigError as err:
                return SetParametersResult(successful=False, reason=str(err))
        merged = {**self._values, **candidate}
        checked = merged if robot is not self._robot else candidate
        if "interface" in candidate and "robot_file" in merged:  # names the file
            checked = {**checked, "robot_file": merged["robot_file"]}
        reason = check_params(checked, robot)
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _post_set(self, params: list[Parameter]) -> None:
        for p in params:
            self._values[p.name] = p.value
            if p.name == "robot_file":
                self._robot = load(p.value)
        if hasattr(self, "rt_params"):
            self.rt_params = Params.from_values(self._values)

    # ---------------------------------------------------------------- subscriptions

    def _on_setpoint(self, msg: WinchSetpoint) -> None:
        f = np.array(msg.forces, dtype=float)
        m = self.robot.m
        if f.shape != (m,):
            self._reject(f"{f.size} forces for {m} cables")
            return
        if not np.all(np.isfinite(f)):
            self._reject("NaN/Inf force")
            return
        stamp = msg.state_stamp.sec * 1_000_000_000 + msg.state_stamp.nanosec
        safe_hold = msg.method == WinchSetpoint.METHOD_SAFE_HOLD
        self._accept(f, safe_hold, stamp, bool(np.any(f < 0.0)))

    def _on_efforts(self, msg: Float64MultiArray) -> None:
        """An effort array (cable order, the joints' effort unit): validated, converted to
        tensions [N], held as the newest command. It carries no stamp: it is judged by
        arrival (it answers the latest joint state published before it came)."""
        e = np.array(msg.data, dtype=float)
        m = self._m
        if e.shape != (m,):
            self._reject(f"{e.size} efforts for {m} cables", "size")
            return
        if not np.all(np.isfinite(e)):
            self._reject(f"NaN/Inf effort {e.tolist()}", "nan")
            return
        self._accept_efforts(e)

    def _accept_efforts(self, e: FloatArray) -> None:
        """A finite effort array of m entries: converted to tensions [N], checked against
        [0, f_max] and held as the newest command."""
        f = tensions_from_efforts(self.robot.winches, e)
        lo, hi = self._tension_range
        bad = np.flatnonzero((f < lo) | (f > hi))
        if bad.size:
            i = int(bad[0])
            self._reject(
                f"cable {i} ({self.robot.winches[i].joint}): effort {e[i]:.6g} is a tension of "
                f"{f[i]:.6g} N outside [0, f_max {self.robot.f_max[i]:.6g}] N",
                "range",
            )
            return
        self._accept(np.maximum(f, 0.0), False, self._awaited_stamp_ns, False)

    def _take_commands(self) -> None:
        """The compiled take of the controller's newest command: setpoints, or effort
        arrays on the cell interface. # called from the 1 kHz stepping thread"""
        if self._setpoints_in:
            self._take_setpoints()
            return
        e = self._io.take_efforts()
        if self._io.efforts.rejected:
            self._reject(*self._io.effort_rejection())
        if e is not None:
            self._accept_efforts(e)

    def _take_setpoints(self) -> None:
        """The compiled twin of _on_setpoint: the newest valid setpoint, taken in the
        stepping thread. # called from the 1 kHz stepping thread"""
        c = self._io.command
        c.min_stamp_ns = self._awaited_stamp_ns - round(self.rt_params.max_command_age * 1e9)
        f = self._io.take_setpoints()
        if c.rejected:
            self._reject(self._io.rejection())
        self._older_setpoints += c.older
        self._stale_setpoints += c.stale
        if f is not None:
            safe_hold = c.method == WinchSetpoint.METHOD_SAFE_HOLD
            self._accept(f, safe_hold, c.state_stamp_ns, bool(c.negative))

    def _reject(self, why: str, kind: str | None = None) -> None:
        """Count a dropped command and warn, throttled per kind (default: the reason)."""
        self._rejected += 1
        self._last_reject = why
        key = kind or why
        now = time.monotonic()  # throttled per reason: one call site, several reasons
        if now - self._warned.get(key, -math.inf) >= _WARN_PERIOD_S:
            self._warned[key] = now
            what = "setpoint" if self._setpoints_in else "effort array"
            self.get_logger().warning(
                f"{what} rejected: {why}; keeping the previous command ({self._rejected} so far)"
            )

    def _accept(self, f: FloatArray, safe_hold: bool, state_stamp_ns: int, negative: bool) -> None:
        """Hold a setpoint if it is fresh by content: computed from a state at most
        max_command_age older than the latest published one, and no older than the held
        one's. Only fresh setpoints feed the drive watchdog and answer the lockstep."""
        if negative:
            self.get_logger().warning(
                "setpoint has negative forces: applied as 0 N (cables cannot push)",
                throttle_duration_sec=_WARN_PERIOD_S,
            )
        self._setpoints_seen += 1
        if self._command is None and (
            safe_hold or self._listeners() < self.rt_params.wait_for_subscribers
        ):
            self._safe_holds_seen += safe_hold
            return  # controller without state yet, or a listener not matched: keep holding
        if (self._awaited_stamp_ns - state_stamp_ns) * 1e-9 > self.rt_params.max_command_age:
            self._stale_setpoints += 1  # a backlog's answer to a long-gone state
            return
        held = self._command
        if held is not None and state_stamp_ns < held[1]:
            self._older_setpoints += 1
            return
        self._command = (f, state_stamp_ns)
        self._fresh_at = time.monotonic()
        # Lockstep: the answer to the latest state is in; the stepping thread may go on.
        if state_stamp_ns >= self._awaited_stamp_ns:
            self._answered.set()

    def _listeners(self) -> int:
        """Subscribers matched on the controller's input: /joint_states in cell mode."""
        pub = self._pub_state if self._setpoints_in else self._pub_joints
        return pub.get_subscription_count()

    def _on_request_break(self, msg: UInt16) -> None:
        if not 0 <= msg.data < self.robot.m:
            self.get_logger().warning(
                f"break request for unknown cable {msg.data} ignored "
                f"(cables 0 .. {self.robot.m - 1})",
                throttle_duration_sec=_WARN_PERIOD_S,
            )
            return
        self._break_requests.append((int(msg.data), "requested"))

    # ---------------------------------------------------------------- stepping thread

    def start(self) -> None:
        """Start the stepping thread (call once, after adding the node to an executor)."""
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        """Stop the stepping thread and wait for it."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        if self._io is not None and not self._thread.is_alive():
            self._io.close()
            self._io = None
            self._raw_setpoint_sub.destroy_when_not_in_use()

    def _run(self) -> None:
        """Step at absolute deadlines anchor + k dt / realtime_factor (monotonic clock)."""
        name_thread("cdpr_sim_step")
        if self.rt_params.fifo_priority > 0:
            try:  # pid 0 from this thread: only the stepping thread
                os.sched_setscheduler(
                    0, os.SCHED_FIFO, os.sched_param(self.rt_params.fifo_priority)
                )
            except (OSError, AttributeError) as err:
                self.get_logger().warning(f"SCHED_FIFO not allowed ({err}); normal priority")
        dt = self.rt_params.step_size
        dt_ns = round(dt * 1e9)
        stamp0 = self.get_clock().now().nanoseconds
        # A break at t = 0 happened before the motion: the first state says so.
        self.latest_state = self._scheduled_break(self.rt_params, self.latest_state, dt, stamp0)
        if self._cell is not None:
            self._sample = self._cell.sense(self.robot, self.latest_state, 0.0)
            self._publish_joints(stamp0)
        self._publish_state(stamp0)
        # The start counts: a setpoint taken before the first step must not make a platform
        # that starts within tolerance reach its goal one step late.
        self._track_goal(self.rt_params)
        rtf = self.rt_params.realtime_factor
        anchor = deadline = time.monotonic_ns()
        anchor_step = 0
        try:
            while not self._stop.is_set():
                p = self.rt_params
                now = time.monotonic_ns()
                late = now - deadline
                self._lateness[self.step & _RING_MASK] = late * 1e-9
                if late > _MAX_LAG_S * 1e9 or p.realtime_factor != rtf:
                    self._reanchors += late > _MAX_LAG_S * 1e9
                    rtf, anchor, anchor_step = p.realtime_factor, now, self.step
                if self._io is not None:
                    self._take_commands()
                self._step_once(p, dt, stamp0 + self.step * dt_ns)
                self._track_goal(p)
                self.step += 1
                if self._cell is not None:  # every step, before the state: the input first
                    self._publish_joints(stamp0 + self.step * dt_ns)
                if self.step % p.publish_every == 0:
                    self._publish_state(stamp0 + self.step * dt_ns)
                if p.max_duration > 0.0 and self.latest_state.t >= p.max_duration - 0.5 * dt:
                    break
                held = self._command is not None
                if p.hold_timeout > 0.0 and not held and self.step * dt >= p.hold_timeout:
                    self.exit_code = 3
                    self.get_logger().error(self.hold_reason(p))
                    break
                deadline = anchor + round((self.step - anchor_step) * dt_ns / rtf)
                remaining = deadline - time.monotonic_ns()
                if remaining > 0:
                    time.sleep(remaining * 1e-9)
                # In a fault reaction the sim runs on at real time: waiting for a controller
                # that is gone would only slow the world down (0.05x in the 0.3.2 issue).
                if p.lockstep_timeout > 0.0 and held and not self._fault.active:
                    if self._io is not None and not self._answered.is_set():
                        self._take_commands()  # an answer already here is no wait
                    if not self._answered.is_set():
                        # Only a wait that blocks pauses wall time: re-anchoring after every
                        # step adds each wake-up's lateness to the period (0.85-0.9x real
                        # time; with the compiled I/O until 0.3.2, which took answers here).
                        self._lockstep_waits += 1
                        watchdog = self._watchdog_deadline(p) - time.monotonic()
                        if not self._wait_answer(min(p.lockstep_timeout, max(watchdog, 0.0))):
                            self._lockstep_misses += 1
                        anchor, anchor_step = time.monotonic_ns(), self.step
        except Exception as err:  # a bug: report it and let main() exit non-zero
            self.exit_code = 1
            self.get_logger().fatal(f"stepping thread died at step {self.step}: {err!r}")
            raise
        finally:
            self.finished.set()

    def _track_goal(self, p: Params) -> None:
        """Distance to the goal and the motion time since which it is within tolerance."""
        x, n = self.latest_state.x, self._n_pos
        d = math.dist(x[:n].tolist(), self.goal[:n].tolist())
        self.goal_distance = d
        if d > p.goal_tolerance:
            self.goal_since = None
        elif self.goal_since is None:
            self.goal_since = self.latest_state.t

    def outcome(self) -> str:
        """How the run ended: goal reached or not, final distance, time to goal."""
        p, d = self.rt_params, self.goal_distance
        goal = np.round(self.goal[: self._n_pos], 6).tolist()
        if self._command is None and p.hold_until_first_setpoint:
            return f"no motion (held, no setpoint applied); distance to goal {goal} m {d:.4f} m"
        if self.goal_since is None:
            return (
                f"goal {goal} m NOT reached: final distance {d:.4f} m "
                f"(goal_tolerance {p.goal_tolerance} m) after {self.latest_state.t:.3f} s of motion"
            )
        return (
            f"goal {goal} m reached: within {p.goal_tolerance} m from motion time "
            f"{self.goal_since:.3f} s on (time to goal), final distance {d * 1e3:.2f} mm"
        )

    def waiting_for(self) -> str:
        """What the hold before the motion waits for ('' once a setpoint is applied)."""
        if self._command is not None:
            return ""
        want = self.rt_params.wait_for_subscribers
        matched = self._listeners()
        topic = STATE.name if self._setpoints_in else JOINT_STATES.name
        if matched < want:
            return f"waiting for {want} subscribers on {topic} ({matched} matched)"
        if self._safe_holds_seen and self._safe_holds_seen == self._setpoints_seen:
            return "waiting for a setpoint that is not a safe hold (the controller holds)"
        if not self._setpoints_in:
            return f"waiting for the first effort array on {EFFORT_COMMANDS.name}"
        return f"waiting for the first setpoint on {SETPOINT.name}"

    def hold_reason(self, p: Params) -> str:
        """The exit message of hold_timeout, naming why no setpoint was applied."""
        why = self.waiting_for()
        if self._setpoints_seen == 0:
            return f"no controller setpoint after {p.hold_timeout} s ({why})"
        return (
            f"no controller setpoint applied after {p.hold_timeout} s although "
            f"{self._setpoints_seen} arrived: still {why} (wait_for_subscribers "
            f"{p.wait_for_subscribers}: start every listener, e.g. the recorder, or lower it)"
        )

    def _wait_answer(self, timeout: float) -> bool:
        """Wait until the setpoint answering the latest state is in (lockstep)."""
        if self._io is None:
            return self._answered.wait(timeout)  # set by the subscription callback
        end = time.monotonic() + timeout
        while not self._answered.is_set() and time.monotonic() < end:
            if self._io.wait(end):
                self._take_commands()
        return self._answered.is_set()

    def _watchdog_deadline(self, p: Params) -> float:
        """time.monotonic() by which a fresh setpoint must come (below real time the
        controller's answers come 1/realtime_factor further apart)."""
        return self._fresh_at + p.command_timeout / min(p.realtime_factor, 1.0)

    def _drive_command(self, p: Params, stamp_ns: int) -> FloatArray | None:
        """The forces the drives apply in the step from the state stamped ``stamp_ns``, or
        None to brake; sets the drive state and the applied setpoint's age.

        # called from the 1 kHz stepping thread
        """
        held = self._command
        if held is None:
            self._applied_age, self._drive_state = -1.0, PlatformState.DRIVE_WAITING
            return None if p.hold_until_first_setpoint else self.robot.f_min
        age = (stamp_ns - held[1]) * 1e-9
        late = time.monotonic() - self._watchdog_deadline(p)
        tripped = age > p.max_command_age or late > 0.0
        if tripped != self._fault.active:  # the text only on a change (1 kHz path)
            self._fault.update(
                tripped,
                f"'{p.fault_reaction}' applied; the held setpoint answers a state "
                f"{age * 1e3:.1f} ms old (max_command_age {p.max_command_age * 1e3:.0f} ms), "
                f"the last fresh one came {(late + p.command_timeout) * 1e3:.1f} ms ago "
                f"(command_timeout {p.command_timeout * 1e3:.0f} ms)",
            )
        if not tripped:
            self._applied_age, self._drive_state = age, PlatformState.DRIVE_ACTIVE
            self._window["max_age"] = max(self._window["max_age"], age)
            return held[0]
        self._drive_state = PlatformState.DRIVE_FAULT
        self._applied_age = age if p.fault_reaction == "hold_last" else -1.0
        if p.fault_reaction == "hold_last":
            return held[0]
        return self.robot.f_min if p.fault_reaction == "min_tension" else None

    def _step_once(self, p: Params, dt: float, stamp_ns: int) -> None:
        """One integration step with breaks applied first (called from the 1 kHz thread)."""
        state = self.latest_state
        while self._break_requests:
            index, reason = self._break_requests.popleft()
            state = self._break(state, index, reason, stamp_ns)
        state = self._scheduled_break(p, state, dt, stamp_ns)
        command = self._drive_command(p, stamp_ns)
        cell = self._cell
        locked = False
        if command is None:
            # Held before the first setpoint (motion time stands still), or braked.
            if self._command is None:
                self.latest_state = state
                if cell is not None and not self._setpoints_in:  # the drives hold theirs
                    forces = effective_forces(cell.tension, state.intact)
                    self.latest_state = replace(state, applied_forces=forces)
            else:
                self.latest_state, locked = braked_step(state, dt), True
        else:
            if cell is not None and not self._setpoints_in:
                command = cell.drive(command, dt)  # the tension the drives produce
            elif cell is not None:
                cell.set_tension(command)  # both: today's plant, the drives follow at once
            try:
                self.latest_state = euler_cromer_step(self.robot, state, command, dt)
            except CdprError as err:
                self.latest_state = state  # e.g. the platform reached an anchor: freeze there
                self.get_logger().error(
                    f"step {self.step} not integrated: {err}",
                    throttle_duration_sec=_WARN_PERIOD_S,
                )
        if cell is not None:  # the drums follow (a broken one runs away), then measured
            self._sample = cell.sense(self.robot, self.latest_state, dt, locked)

    def _scheduled_break(self, p: Params, state: SimState, dt: float, stamp_ns: int) -> SimState:
        """``state`` with the scheduled break applied once its time has come."""
        if self._break_fired or p.break_time < 0.0 or state.t + 0.5 * dt < p.break_time:
            return state
        self._break_fired = True
        return self._break(state, p.break_cable, "scheduled", stamp_ns)

    def _break(self, state: SimState, index: int, reason: str, stamp_ns: int) -> SimState:
        if not 0 <= index < state.intact.size or not state.intact[index]:
            return state  # already broken (or validated away): no second event
        state = break_cable(state, index)
        msg = CableBreak()
        msg.header.frame_id = self.rt_params.frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.cable_index = index
        msg.reason = reason
        self._pub_break.publish(msg)
        self.get_logger().info(f"cable {index} broke ({reason}) at motion time {state.t:.4f} s")
        return state

    # ---------------------------------------------------------------- state message

    def _new_state_msg(self) -> PlatformState:
        msg = PlatformState()
        msg.header.frame_id = self.rt_params.frame_id
        msg.dof = self.robot.dof
        return msg

    def _publish_joints(self, stamp_ns: int) -> None:
        """The cell's sensor sample as /joint_states, stamped as the step's PlatformState;
        in cell mode it is what the lockstep waits for an answer to (1 kHz thread)."""
        s = self._sample
        if not self._setpoints_in:
            self._answered.clear()
            self._awaited_stamp_ns = stamp_ns
        if not (
            np.all(np.isfinite(s.position))
            and np.all(np.isfinite(s.velocity))
            and np.all(np.isfinite(s.effort))
        ):
            self.get_logger().error(
                f"joint state of step {self.step} not finite: not published",
                throttle_duration_sec=_WARN_PERIOD_S,
            )
            return
        if self._io is not None:
            self._io.publish_joints(stamp_ns, s.position, s.velocity, s.effort)
            return
        msg = self._joint_msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.position = array.array("d", s.position.tobytes())
        msg.velocity = array.array("d", s.velocity.tobytes())
        msg.effort = array.array("d", s.effort.tobytes())
        self._pub_joints.publish(msg)

    def _publish_state(self, stamp_ns: int) -> None:
        """Fill the preallocated message from latest_state and publish (1 kHz thread)."""
        if self._setpoints_in:
            self._answered.clear()
            self._awaited_stamp_ns = stamp_ns
        age, drive = self._applied_age, self._drive_state
        if self._io is not None:
            self._io.publish_state(
                stamp_ns, self.step, self.latest_state.intact, self.latest_state.applied_forces,
                age, drive, **state_fields(self.robot, self.latest_state),
            )  # fmt: skip
            return
        fill_state_msg(
            self._state_msg, self.robot, self.latest_state, self.step, stamp_ns, age, drive
        )
        self._pub_state.publish(self._state_msg)

    def _publish_status(self) -> None:
        """The drives' status on /diagnostics (recorded with the run): ERROR in a fault
        reaction, WARN for stale setpoints or repeated lockstep timeouts in the last period.
        Each condition is logged when it starts and when it ends."""
        now, win, p = time.monotonic(), self._window, self.rt_params
        span = max(now - win["t"], 1e-9)
        stale = self._stale_setpoints - win["stale"]
        misses = self._lockstep_misses - win["misses"]
        rejected = self._rejected - win["rejected"]
        self._reject_cond.update(
            rejected > 0,
            f"{rejected} malformed commands in {span:.1f} s dropped, never applied "
            f"(last: {self._last_reject})",
        )
        self._stale_cond.update(
            stale > 0,
            f"{stale} setpoints in {span:.1f} s were computed from states more than "
            f"max_command_age {p.max_command_age * 1e3:.0f} ms old: not applied",
        )
        self._miss_cond.update(
            misses > _LOCKSTEP_WARN * span / _STATUS_PERIOD_S,
            f"{misses} lockstep timeouts in {span:.1f} s (no answer within "
            f"{p.lockstep_timeout * 1e3:.0f} ms)",
        )
        status = DiagnosticStatus(name="cdpr_sim_node: drives", hardware_id=self.robot.name)
        faults = self._fault.episodes - win["faults"]
        if self._fault.active or faults:
            # latched for the period: a fault that came and went between two reports
            # is still an ERROR (a 1 s snapshot showed 41 of 472 in a stress run)
            status.level = DiagnosticStatus.ERROR
            now_text = (
                f"active for {max(now - self._fault.since, 0.0):.1f} s"
                if (self._fault.active)
                else "ended"
            )
            status.message = (
                f"{self._fault.what} ({faults} times in {span:.1f} s, {now_text}): "
                f"{self._fault.detail}"
            )
        elif self._stale_cond.active or self._miss_cond.active or self._reject_cond.active:
            status.level = DiagnosticStatus.WARN
            status.message = "; ".join(
                c.detail for c in (self._stale_cond, self._miss_cond, self._reject_cond) if c.active
            )
        else:
            status.level = DiagnosticStatus.OK
            status.message = self.waiting_for() or "ok"
        waiting = self.waiting_for()
        if waiting and waiting != self._wait_note:
            self.get_logger().info(waiting)  # what the hold waits for, on a change
        self._wait_note = waiting
        since = self.goal_since
        status.values = [
            KeyValue(key="drive_state", value=DRIVE_STATES[self._drive_state]),
            KeyValue(key="max_command_age_s", value=f"{win['max_age']:.6f}"),
            KeyValue(key="stale_setpoints", value=str(self._stale_setpoints)),
            KeyValue(key="older_setpoints", value=str(self._older_setpoints)),
            KeyValue(key="lockstep_waits", value=str(self._lockstep_waits)),
            KeyValue(key="lockstep_timeouts", value=str(self._lockstep_misses)),
            KeyValue(key="watchdog_faults", value=str(self._fault.episodes)),
            KeyValue(key="rejected_commands", value=str(self._rejected)),
            KeyValue(key="interface", value=self._interface),
            KeyValue(key="steps", value=str(self.step)),
            KeyValue(key="goal_reached", value=str(since is not None).lower()),
            KeyValue(key="goal_distance_m", value=f"{self.goal_distance:.6f}"),
            KeyValue(key="time_to_goal_s", value="" if since is None else f"{since:.4f}"),
            KeyValue(key="motion_time_s", value=f"{self.latest_state.t:.4f}"),
        ]
        win.update(
            stale=self._stale_setpoints, misses=self._lockstep_misses,
            faults=self._fault.episodes, max_age=0.0, t=now, rejected=self._rejected,
        )  # fmt: skip
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(arr)

    def publish_final_status(self) -> None:
        """The last /diagnostics status, with the outcome, acknowledged by the reliable
        readers (the recorder) before the node goes (at most 0.5 s)."""
        try:
            self._publish_status()
            self._pub_diag.wait_for_all_acked(Duration(seconds=0.5))
        except Exception as err:  # shutting down: the log line above has the outcome
            self.get_logger().warning(f"final status not published: {err!r}")

    def timing_stats(self) -> dict[str, float]:
        """Lateness of the step wake-ups behind their deadlines, last 65536 steps [s]."""
        late = np.clip(self._lateness[: min(self.step, _RING_MASK + 1)], 0.0, None)
        stats = {
            "steps": float(self.step),
            "reanchors": float(self._reanchors),
            "lockstep_misses": float(self._lockstep_misses),
            "lockstep_waits": float(self._lockstep_waits),
            "stale_setpoints": float(self._stale_setpoints),
            "older_setpoints": float(self._older_setpoints),
            "watchdog_faults": float(self._fault.episodes),
        }
        if late.size:
            stats |= {
                "late_p50": float(np.percentile(late, 50)),
                "late_p99": float(np.percentile(late, 99)),
                "late_max": float(late.max()),
            }
        return stats


# ------------------------------------------------------------------------- main


def _make_executor() -> Callable[[], Any]:
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:  # pragma: no cover - older rclpy
        return SingleThreadedExecutor
    return EventsExecutor


def main(args: list[str] | None = None) -> int:
    """Entry point ``sim_node``: runs until max_duration, SIGINT/SIGTERM or external shutdown.

    SIGINT and SIGTERM raise KeyboardInterrupt in the main thread (rclpy's own handler is
    off), so the context is still valid for the final log line and destroy_node.
    """
    code = init_or_report("cdpr_sim_node", args, signal_handler_options=SignalHandlerOptions.NO)
    if code:  # a params file rcl could not read or parse: exit 2, one line
        return code
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    node: SimNode | None = None
    code = 0
    try:
        node = SimNode()
        # With the compiled I/O the executor only serves break requests and parameters:
        # the single-threaded one keeps the GIL away from the stepping thread.
        # (In cell mode too: the stepping thread takes the effort arrays itself.)
        quiet = node.io_note.startswith("compiled")
        executor = SingleThreadedExecutor() if quiet else _make_executor()()
        executor.add_node(node)
        node.start()
        while rclpy.ok() and not node.finished.is_set():
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except NODE_CONFIG_ERRORS as err:  # bad robot file or params file: exit 2, one line
        code = report("cdpr_sim_node", err, args)
    finally:
        if node is not None:
            node.stop()
            stats = node.timing_stats()
            node.get_logger().info(
                "stopped after {:.0f} steps; wake-up lateness p50 {:.0f} us, p99 {:.0f} us, "
                "max {:.0f} us, {:.0f} re-anchors, {:.0f} lockstep waits, {:.0f} lockstep "
                "timeouts, {:.0f} stale setpoints, {:.0f} out of order, {:.0f} watchdog "
                "faults".format(
                    stats["steps"],
                    stats.get("late_p50", 0.0) * 1e6,
                    stats.get("late_p99", 0.0) * 1e6,
                    stats.get("late_max", 0.0) * 1e6,
                    stats.get("reanchors", 0.0),
                    stats.get("lockstep_waits", 0.0),
                    stats.get("lockstep_misses", 0.0),
                    stats["stale_setpoints"],
                    stats["older_setpoints"],
                    stats["watchdog_faults"],
                )
            )
            code = code or node.exit_code
            node.get_logger().info(f"outcome: {node.outcome()}")
            node.publish_final_status()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
