"""cdpr_force_node: the 2 kHz force controller, a thin ROS adapter around the core.

Each cycle: take the latest platform state, compute the desired wrench (eqs. 14-15),
distribute it over the intact cables (puncture <-> nearest corner, or another method by
parameter) and publish the setpoint. Configuration (parameters, cable breaks) is applied
only at cycle boundaries, by swapping immutable snapshots.
"""

from __future__ import annotations

import array
import math
import os
import sys
import threading
import time
from typing import Any, NamedTuple

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from cdpr_core.break_detector import BreakDetector
from cdpr_core.cell_estimator import JointMap, PoseEstimator, SetpointWindow, detector_residuals
from cdpr_core.controller import controller_step, guard_forces, safe_hold
from cdpr_core.distribution import ForceDistributor, Producer
from cdpr_core.errors import CdprError
from cdpr_core.robot import RobotModel, load_robot, resolve_robot_file
from cdpr_core.transfer import rate_interval
from cdpr_msgs.msg import CableBreak, PlatformState, PoseEstimate, WinchSetpoint
from cdpr_ros_common import rt_io, topics
from cdpr_ros_common.conditions import Condition
from cdpr_ros_common.config_errors import (
    NODE_CONFIG_ERRORS,
    ParamsError,
    check_unknown_parameters,
    init_or_report,
    report,
)
from cdpr_ros_common.realtime import (
    CpuLatencyHold,
    middleware_threads,
    name_thread,
    pin_process,
    pin_thread,
    set_fifo,
)
from cdpr_ros_common.ros_params import declare_params
from cdpr_ros_common.rt_io import RtIo, RtIoError, frame_rejection
from cdpr_ros_common.stop_signals import StopSignals

from .health import ERROR, WARN, control_health
from .loop_timing import LoopStats, PhaseLock
from .params import FORCE_PARAMS, ForceParams, check_values, make_distributor, robot_defaults

__all__ = ["ForceNode", "PhaseLock", "check_values", "main", "pose_from_state"]

_METHOD_NAMES = {p: p.name.lower() for p in Producer}
# What the setpoint carries as its state when it answers none (state_stamp 0, source 0).
_NO_STATE = (None, None, (0, 0), 0.0, (), 0)


def pose_from_state(msg: PlatformState, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """(x, x_dot) of a platform state message in the robot's pose coordinates.

    Raises CdprError naming the problem (wrong robot, wrong sizes, NaN/Inf).
    """
    if msg.dof != robot.dof or len(msg.cable_intact) not in (0, robot.m):
        raise CdprError(
            f"state of a dof-{msg.dof} robot with {len(msg.cable_intact)} cables; "
            f"this node runs {robot.name} (dof {robot.dof}, m {robot.m})"
        )
    pos, lin = msg.pose.position, msg.twist.linear
    try:
        if robot.dof == 2:
            x, xd = np.array([pos.x, pos.y]), np.array([lin.x, lin.y])
        elif robot.dof == 3:
            x = np.array([pos.x, pos.y, msg.rpy[2]])
            xd = np.array([lin.x, lin.y, msg.rpy_rate[2]])
        else:
            x = np.array([pos.x, pos.y, pos.z, *msg.rpy])
            xd = np.array([lin.x, lin.y, lin.z, *msg.rpy_rate])
    except IndexError as err:
        raise CdprError("state rpy/rpy_rate are too short") from err
    if x.shape != (robot.pose_size,) or xd.shape != (robot.pose_size,):
        raise CdprError("state rpy/rpy_rate have the wrong length")
    if not (np.isfinite(x).all() and np.isfinite(xd).all()):
        raise CdprError("state contains NaN or Inf")
    return x, xd


# Callbacks are served until this long before a deadline: a state callback (taking and
# converting a PlatformState) takes ~40 us here.
_CALLBACK_MARGIN = 150e-6
# A cycle this close to its deadline starts at once: a sleep would wake 50-100 us late.
_EARLY_START = 20e-6
_DIAG_PERIOD = 1.0  # s, /diagnostics
_REANCHOR_S = 1.0  # s without a state: take the next one whatever its stamp
_FUTURE_S = 1.0  # s: a state stamped this far ahead of this host's clock is warned about
_WARN_PERIOD = 1.0  # s between two warnings of one kind
_WARN_KINDS = 256  # distinct kinds remembered (bounded: frame names come from the wire)
# A gap between two cycles this long (and over two periods) is a stall (WARN): the drives
# went 20 periods at 2 kHz without a new setpoint (RT throttling stopped a spinning loop for
# 50 ms here).
_STALL_S = 0.01


class _Snapshot(NamedTuple):
    params: ForceParams
    distributor: ForceDistributor
    generation: int  # counts accepted parameter changes; published with every setpoint


class ForceNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("cdpr_force_node", **kwargs)
        self._specs = {s.name: s for s in FORCE_PARAMS()}
        robot_spec = self._specs["robot_file"]
        values = declare_params(self, [robot_spec])
        self.robot: RobotModel = load_robot(resolve_robot_file(values["robot_file"]))
        # Defaults that only the robot knows: its force limits and its workspace centre.
        values.update(
            declare_params(
                self,
                [s for s in self._specs.values() if s is not robot_spec],
                overrides=robot_defaults(self.robot),
            )
        )
        check_unknown_parameters(self)  # a misspelt name would be ignored without a word
        reason = check_values(values, self.robot, self._specs)
        if reason:  # a bad --params-file: refuse to start, naming the parameter
            raise ParamsError(reason)
        self._values = values
        params = ForceParams.from_values(values)
        # Parameters and the distributor built for them travel together as one immutable
        # snapshot: post-set publishes a new one, the tick adopts it at a cycle boundary.
        self._pending = _Snapshot(params, make_distributor(self.robot, params, set()), 0)
        self._active = self._pending
        self._broken: set[int] = set()
        self._pending_breaks: list[tuple[int, str]] = []  # (cable, source), from callbacks
        # (x, x_dot, (stamp sec, nanosec), rx_monotonic, intact, source_time_ns)
        self.latest_state: tuple | None = None
        self._rate_ns: int | None = None  # stamp of the last state a setpoint was computed from
        self._stats = LoopStats()
        # The 2 kHz loop sees each 1 kHz state twice: the forces of a state are computed once.
        self._cache: tuple | None = None
        self._tick_state: tuple | None = None  # the state the last cycle used
        self._stale = True
        self._last_producer = Producer.SAFE_HOLD
        self._warned: dict[str, float] = {}  # warning kind -> when it was last logged
        self._expected_frame: str = values["expected_frame_id"]
        self._output_phase: float = values["output_phase"]
        self._joint_mode = values["state_source"] == "joint_states"
        # (estimate, lengths, tension, rate, stamp) of the joint states taken this cycle, for the
        # detector and the PoseEstimate after its setpoint
        self._poses_due: list[tuple] = []
        self._kind = "joint state" if self._joint_mode else "platform state"
        self._newest_ns = -(2**63)  # rclpy path: stamp of the newest state kept
        self._reanchored = False  # in this stale episode, stamps may go back again
        log = self.get_logger()
        self._stale_cond = Condition("stale state, holding f_min", log)
        self._old_cond = Condition("old states dropped", log)
        self._lag_cond = Condition("states lag behind", log)
        self._guard_cond = Condition("output guard tripped: safe hold", log, level="error")
        self._error_cond = Condition("control degraded", log, level="error")
        self._outside_cond = Condition("wrench not met", log)
        self._fk_cond = Condition("pose from forward kinematics not usable, holding f_min",
                                  log, level="error")  # fmt: skip
        if self._joint_mode:
            self._init_cell(values)

        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)

        self.pub_setpoint = self.create_publisher(
            WinchSetpoint, topics.SETPOINT.name, topics.SETPOINT.qos
        )
        self.pub_effort = self.create_publisher(
            Float64MultiArray, topics.EFFORT_COMMANDS.name, topics.EFFORT_COMMANDS.qos
        )
        self.pub_diag = self.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.qos
        )
        self._io: RtIo | None = None
        self._raw_state_sub = None
        if self._joint_mode:
            # Taken by the loop itself (rclpy take_message), in no executor; with the
            # compiled I/O also watched by it (state_trigger).
            self._joint_sub = rt_io.executor_free_subscription(
                self, JointState, topics.JOINT_STATES.name, topics.REALTIME_QOS
            )
        self._io_note = self._make_rt_io(values["rt_io"])
        if self._io is None and not self._joint_mode:
            self._state_sub = self.create_subscription(
                PlatformState, topics.STATE.name, self._on_state, topics.REALTIME_QOS
            )
        self._take_in_tick = (
            self._io is not None or values["loop_mode"] == "inline" or self._joint_mode
        )
        if values["break_source"] in ("event", "both"):
            # Transient local: a late start still learns past breaks from the sim; volatile
            # too: a cell's break detector publishing with default QoS (volatile) matches
            # only that.
            for qos in (topics.CABLE_BREAK.qos, topics.EVENT_QOS):
                self.create_subscription(CableBreak, topics.CABLE_BREAK.name, self._on_break, qos)
        if values["loop_mode"] != "thread":
            # thread mode: the loop thread publishes them between two cycles (_run_loop)
            self.create_timer(_DIAG_PERIOD, self._publish_diagnostics)

        self._msg = WinchSetpoint()
        self._effort = Float64MultiArray()
        robot_joints = JointMap(self.robot).arrays  # no winches: the forces themselves
        self._effort_gain = robot_joints.effort_gain if self.robot.winches else None
        self._effort.layout.dim = [
            MultiArrayDimension(label="cables", size=self.robot.m, stride=self.robot.m)
        ]
        self._running = True
        self._stop_lock = threading.Lock()
        self.failed = False  # the loop thread died: main() exits 1
        self._thread: threading.Thread | None = None
        self._timer = None
        if values["loop_mode"] == "timer":
            self._timer = self.create_timer(1.0 / self.rt_params.control_rate, self.tick)
        elif values["loop_mode"] == "thread":
            self._thread = threading.Thread(
                target=self._loop_thread, name="cdpr_force_loop", daemon=True
            )
        if self.distributor.blend_off_reason:
            self.get_logger().warn(self.distributor.blend_off_reason)
        if values["cpu_affinity"] and (why := pin_process(values["cpu_affinity"])):
            self.get_logger().warn(f"cpu_affinity: {why}")
        self._latency_hold = None  # released with the process
        if values["cpu_latency_limit"] >= 0.0:
            self._latency_hold = CpuLatencyHold(values["cpu_latency_limit"])
            if self._latency_hold.why:
                self.get_logger().warn(f"cpu_latency_limit: {self._latency_hold.why}")
        prio = values["middleware_fifo_priority"]
        if prio > 0 and (why := set_fifo(middleware_threads(), prio)):
            self.get_logger().warn(f"middleware_fifo_priority: {why}")
        self.get_logger().info(
            f"robot {self.robot.name}: n={self.robot.n}, m={self.robot.m}, "
            f"method={values['method']}, {self.rt_params.control_rate:.0f} Hz "
            f"({values['loop_mode']} loop), distribution: {self.distributor.backend_note}, "
            f"I/O: {self._io_note}"
        )

    def _make_rt_io(self, choice: str) -> str:
        """The compiled take/publish (rt_io.py) when chosen and built; returns what runs.

        Its state subscription is in no executor: the loop takes every state itself, and
        the executor is left with the rare callbacks."""
        try:
            use, note = rt_io.choose(choice)
        except RuntimeError as err:
            raise CdprError(str(err)) from err
        if not use:
            return note
        if self._joint_mode:  # only watched and drained: the loop takes the joint states
            watched = self._joint_sub
        else:
            watched = self._raw_state_sub = rt_io.executor_free_subscription(
                self, PlatformState, topics.STATE.name, topics.REALTIME_QOS
            )
        threaded = bool(self.get_parameter("publisher_thread").value)
        prio = int(self.get_parameter("fifo_priority").value)
        middleware = int(self.get_parameter("middleware_fifo_priority").value)
        if middleware > 0:  # below the receive threads: an arriving state must not wait
            prio = min(prio, middleware)  # behind this node's own writes (~75 us a cycle)
        gain = None
        if self.robot.winches:
            gain = JointMap(self.robot).arrays.effort_gain
        self._io = RtIo(
            self.robot, watched, self.pub_setpoint, self.pub_effort,
            threaded=threaded, fifo_priority=max(prio - 1, 0), effort_gain=gain,
        )  # fmt: skip
        self._set_freshness(self.rt_params.stale_timeout)
        self._io.expect_frame(self._expected_frame)
        self._io.count_ahead(_FUTURE_S)
        if self._joint_mode:
            a = self._joints.arrays
            self._io.set_joints(
                a.names, a.gain, a.l0, a.tension_gain, self._joints.raw_bound, self.pub_pose,
                self.robot.base_frame,
            )  # fmt: skip
        return "compiled" + (" (publisher thread)" if threaded else "")

    def _set_freshness(self, stale_timeout: float) -> None:
        if self._io is not None:
            check = bool(self._values["source_time_check"])
            self._io.set_freshness(stale_timeout, stale_timeout if check else 0.0)

    def start(self) -> None:
        if self._thread is not None:
            # The loop thread must get the GIL back quickly after each sleep: the default
            # 5 ms switch interval would make a 500 us period wait for the executor thread.
            sys.setswitchinterval(1e-4)
            prio = int(self.get_parameter("fifo_priority").value)
            if prio > 1:
                # The executor thread holds the GIL in its callbacks (every state, without
                # the compiled I/O): left at normal priority, any other process could preempt
                # it and stall the real-time loop thread waiting for the GIL (priority
                # inversion). One level below the loop.
                try:
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio - 1))
                except (OSError, AttributeError):
                    pass  # the loop thread reports it
            self._thread.start()

    def stop(self) -> None:
        """End the loop, publish what the publisher ring still holds, free the C I/O
        (idempotent; the context must still be valid for the last publishes)."""
        with self._stop_lock:
            self._running = False
            if self._thread is not None and self._thread.is_alive():
                self._thread.join(timeout=1.0)
            if self._io is not None and (self._thread is None or not self._thread.is_alive()):
                self._io.close()
                self._io = None
            if self._raw_state_sub is not None and self._io is None:
                self._raw_state_sub.destroy_when_not_in_use()
                self._raw_state_sub = None
            sub = getattr(self, "_joint_sub", None)
            if (
                sub is not None
                and self._io is None
                and not (self._thread is not None and self._thread.is_alive())
            ):
                sub.destroy_when_not_in_use()
                self._joint_sub = None

    def request_stop(self) -> None:
        """Stop from another thread (SIGINT/SIGTERM): the loop thread ends and its queued
        setpoints go out before the context shuts down, which wakes the executor. Inline,
        the loop returns at its next cycle and main() stops the node."""
        self._running = False
        if self._thread is not None:
            self.stop()
        if self._thread is not None or self._timer is not None:
            rclpy.try_shutdown(context=self.context)

    # ---- configuration ----------------------------------------------------------------
    def _on_set(self, params: list) -> SetParametersResult:
        """Validate only; no side effects (rclpy applies the values after this)."""
        merged = dict(self._values)
        merged.update({p.name: p.value for p in params if p.name in self._specs})
        reason = check_values(merged, self.robot, self._specs)
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _post_set(self, params: list) -> None:
        """Build the new snapshot off the real-time path; the tick swaps it in."""
        for p in params:
            if p.name in self._specs:
                self._values[p.name] = p.value
        new = ForceParams.from_values(self._values)
        gen = self._pending.generation + 1
        self._pending = _Snapshot(new, make_distributor(self.robot, new, set(self._broken)), gen)
        if self._timer is not None:
            self._timer.timer_period_ns = round(1e9 / new.control_rate)

    # ---- subscriptions ----------------------------------------------------------------
    def _on_state(self, msg: PlatformState, info: dict | None = None) -> None:
        """Keep the latest valid state; ``info`` (rmw message info) dates its arrival at
        the middleware rather than at this call, which a take in the cycle would hide.
        As a subscription callback it gets no info: the Jazzy wheel's EventsExecutor fails
        with "SystemError: null argument" on callbacks that ask for it."""
        st = self._stats
        expected = self._expected_frame
        if expected and msg.header.frame_id != expected:
            st.wrong_frame += 1
            self._warn(f"dropped platform state: {frame_rejection(msg.header.frame_id, expected)}")
            return
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        ahead = stamp_ns - time.time_ns() > _FUTURE_S * 1e9
        self._note_stamps(int(stamp_ns == 0), int(ahead))
        try:
            x, xd = pose_from_state(msg, self.robot)
        except CdprError as err:
            self._warn(f"dropped platform state: {err}")
            return
        fresh = self._admit(stamp_ns, ahead, info)
        if fresh is not None:
            stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            self.latest_state = (x, xd, stamp, fresh[0], tuple(msg.cable_intact), fresh[1])

    def _admit(self, stamp_ns: int, ahead: bool, info: dict | None) -> tuple[float, int] | None:
        """Freshness by content, for platform and joint states alike: (arrival on this
        process's monotonic clock, DDS source timestamp) of a state to keep, or None for one
        older than the newest kept (counted, and as stale beyond stale_timeout) or one that
        left its publisher more than stale_timeout ago (source_time_check)."""
        st = self._stats
        rx, source = time.monotonic(), 0
        timeout = self.rt_params.stale_timeout
        if stamp_ns < self._newest_ns:  # a backlog must not displace a newer state
            st.older_states += 1
            st.window_older += 1
            stale = (self._newest_ns - stamp_ns) * 1e-9 > timeout
            st.stale_states += stale
            st.window_stale += stale
            self._warn_older(1)
            return None
        if info is not None:
            source = info["source_timestamp"]
            now_ns = time.time_ns()
            if source > 0:
                age = (now_ns - source) * 1e-9
                if age > timeout and self._values["source_time_check"]:
                    st.stale_states += 1
                    st.window_stale += 1
                    return None
                st.max_state_age = max(st.max_state_age, age)
            if info["received_timestamp"] > 0:  # wall clock -> this process's monotonic clock
                rx -= max(0.0, (now_ns - info["received_timestamp"]) * 1e-9)
        if not ahead:  # used, but no reference: it must not make real states look older
            self._newest_ns = stamp_ns
        return rx, source

    def _init_cell(self, values: dict) -> None:
        """state_source joint_states: the joint map, the pose estimator, the detector."""
        robot = self.robot
        self._joints = JointMap(robot)
        self._estimator = PoseEstimator(robot, values["fk_max_residual"], values["fk_max_cond"])
        self._fk_intact = np.ones(robot.m, dtype=bool)
        self._setpoints = SetpointWindow(robot.m, values["break_setpoint_window"])
        self._detector: BreakDetector | None = None
        if values["break_source"] in ("detector", "both"):
            self._detector = BreakDetector(
                robot.m,
                tension_low=values["break_tension_low"],
                setpoint_high=values["break_setpoint_high"],
                residual_max=values["break_residual_max"],
                runaway_rate=values["break_runaway_rate"],
                debounce=values["break_debounce"],
            )
            self.pub_break = self.create_publisher(
                CableBreak, topics.CABLE_BREAK.name, topics.CABLE_BREAK.qos
            )
        self._attribute_above = 0.5 * values["break_residual_max"]
        self.pub_pose = self.create_publisher(
            PoseEstimate, topics.POSE_ESTIMATE.name, topics.POSE_ESTIMATE.qos
        )
        self._pose_msg = PoseEstimate()
        self._status_bytes: dict[str, bytes] = {}  # PoseEstimate.status for the C publish
        self._pose_msg.header.frame_id = robot.base_frame
        self._fk_failures = 0  # joint states whose pose was not used, in total
        self._window_fk_failures = 0
        self._fk_reason = ""
        self._detections: list[str] = []  # evidence of the breaks detected (diagnostics)

    def _on_joint_state(self, msg: JointState, info: dict | None = None) -> None:
        """One joint state taken by rclpy: check and decode it (JointMap), then use it.

        # called from the 2 kHz tick
        """
        try:
            rho, rate, tension = self._joints.decode(
                tuple(msg.name), msg.position, msg.velocity, msg.effort
            )
        except CdprError as err:
            self._drop_joint_state(str(err))
            return
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self._use_joint_state(stamp, rho, rate, tension, info)

    def _take_joint_states(self, io: RtIo) -> None:
        """Take the waiting joint states in C (rt_io.c decodes them as JointMap.decode
        does, one message per call: each one feeds the detector), then use each.

        # called from the 2 kHz tick
        """
        while (j := io.take_joint()) is not None:
            if j.error:
                self._drop_joint_state(io.joint_rejection(self._joints))
                continue
            info = {"source_timestamp": j.source_ns, "received_timestamp": j.received_ns}
            self._use_joint_state((j.stamp_sec, j.stamp_nanosec), *io.joint_arrays(), info)

    def _drop_joint_state(self, why: str) -> None:
        # called from the 2 kHz tick
        self._stats.bad_joint_states += 1
        self._warn(
            f"dropped joint state: {why} ({self._stats.bad_joint_states} so far)",
            f"joint state: {why[:40]}",
        )

    def _use_joint_state(
        self,
        stamp: tuple[int, int],
        rho: np.ndarray,
        rate: np.ndarray,
        tension: np.ndarray,
        info: dict | None,
    ) -> None:
        """One decoded joint state (cable lengths [m], rates [m/s], tensions [N]): judge
        its freshness as a platform state's, estimate the pose, feed the detector, queue
        the PoseEstimate and keep it as the latest state (x None: the pose is not usable,
        the tick holds).

        # called from the 2 kHz tick
        """
        stamp_ns = stamp[0] * 1_000_000_000 + stamp[1]
        ahead = stamp_ns - time.time_ns() > _FUTURE_S * 1e9
        self._note_stamps(int(stamp_ns == 0), int(ahead))
        fresh = self._admit(stamp_ns, ahead, info)
        if fresh is None:
            return
        est = self._estimator.update(rho, rate, self._fk_intact)
        if not est.ok:
            self._fk_reason = est.status  # the hold's reason, this cycle
        # The rest (bookkeeping, detector, PoseEstimate) waits until this cycle's setpoint
        # is out: it must not stand between a state and the forces that answer it. A
        # detection then removes the cable from the next cycle on, 0.5 ms later.
        self._poses_due.append((est, rho, tension, rate, stamp))
        self.latest_state = (est.x, est.x_dot, stamp, fresh[0], (), fresh[1])

    def _after_setpoint(self) -> None:
        """The work of this cycle's joint states that waits until its setpoint is out:
        the break detector, then the PoseEstimates.

        # called from the 2 kHz tick
        """
        while self._poses_due:
            est, rho, tension, rate, stamp = self._poses_due.pop(0)
            if not est.ok:
                self._fk_failures += 1
                self._window_fk_failures += 1
            self._fk_cond.update(not est.ok, est.status)
            if self._detector is not None:
                # the setpoints the drives were given, before this cycle's joins them
                setpoints = self._setpoints.minimum(time.monotonic())
                self._detect(est, rho, tension, rate, stamp, setpoints)
            self._publish_pose(est, tension, stamp)

    def _detect(self, est, rho, tension, rate, stamp: tuple[int, int], setpoints) -> None:
        """Feed the break detector one joint state; a detection is published as a
        CableBreak (reason "detected", the joint state's stamp), logged with its evidence
        and removes the cable as a break event does.

        # called from the 2 kHz tick
        """
        residuals = detector_residuals(
            self.robot, est.fk, est.used, self._attribute_above, lengths=rho
        )
        found = self._detector.update(tension, setpoints, residuals, rate, self._fk_intact)
        for ev in found:
            what = (
                f"cable {ev.cable} break detected ({'+'.join(ev.kinds)} in {ev.samples} "
                f"joint states): tension {ev.tension:.2f} N against a setpoint of "
                f"{ev.setpoint:.2f} N, length residual {ev.residual * 1e3:.2f} mm, length "
                f"rate {ev.length_rate:.3f} m/s"
            )
            self.get_logger().warn(what)
            self._detections.append(what)
            msg = CableBreak()
            msg.header.frame_id = self.robot.base_frame
            msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
            msg.cable_index = ev.cable
            msg.reason = "detected"
            self.pub_break.publish(msg)
            if ev.cable not in self._broken and all(i != ev.cable for i, _ in self._pending_breaks):
                self._pending_breaks.append((ev.cable, "detector: " + "+".join(ev.kinds)))
            self._remove_from_fk(ev.cable)

    def _remove_from_fk(self, cable: int) -> None:
        """A broken cable leaves the forward kinematics; the next pose is a cold start.

        # called from the 2 kHz tick
        """
        if self._joint_mode and self._fk_intact[cable]:
            self._fk_intact[cable] = False
            self._estimator.reset()

    def _publish_pose(self, est, tension, stamp: tuple[int, int]) -> None:
        # called from the 2 kHz tick
        fk = est.fk
        x = fk.x if np.isfinite(fk.x).all() else np.zeros_like(fk.x)
        xd = est.x_dot if est.x_dot is not None else np.zeros_like(fk.x)
        used = fk.residual[est.used]
        rms = math.sqrt(float(np.dot(used, used)) / used.size) if used.size else 0.0
        rms = rms if math.isfinite(rms) else -1.0
        cond = float(fk.cond) if math.isfinite(fk.cond) else -1.0
        iterations = min(int(fk.iterations), 65535)
        if self._io is not None:  # C message, published behind the setpoints
            status = self._status_bytes.get(est.status)
            if status is None:
                if len(self._status_bytes) > 64:
                    self._status_bytes.clear()
                status = self._status_bytes[est.status] = est.status.encode()
            self._io.publish_pose(
                stamp, x, xd, est.used, tension, rms, cond, bool(est.ok), iterations,
                bool(est.cold), status,
            )  # fmt: skip
            return
        msg = self._pose_msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
        msg.pose = array.array("d", x.tobytes())
        msg.velocity = array.array("d", xd.tobytes())
        msg.residual_norm = rms
        msg.condition = cond
        msg.converged = bool(est.ok)
        msg.iterations = iterations
        msg.cold_start = bool(est.cold)
        msg.cable_used = est.used.tolist()
        msg.tension = array.array("d", tension.tobytes())
        msg.status = est.status
        self.pub_pose.publish(msg)

    def _on_break(self, msg: CableBreak) -> None:
        if msg.cable_index >= self.robot.m:
            self._warn(
                f"cable break for unknown cable index {msg.cable_index} "
                f"(robot has 0..{self.robot.m - 1}); ignored"
            )
            return
        pending = {i for i, _ in self._pending_breaks}
        if msg.cable_index in self._broken or msg.cable_index in pending:
            return  # the same event on the second subscription
        reason = f" ({msg.reason})" if msg.reason else ""
        self._pending_breaks.append(
            (int(msg.cable_index), f"event {topics.CABLE_BREAK.name}{reason}")
        )

    def _warn(self, text: str, kind: str | None = None) -> None:
        """Log a warning at most once per _WARN_PERIOD per kind (default: the text itself),
        so one kind of warning never swallows another."""
        kind = text if kind is None else kind
        now = time.monotonic()
        if now - self._warned.get(kind, -math.inf) > _WARN_PERIOD:
            if len(self._warned) >= _WARN_KINDS:
                self._warned.clear()
            self._warned[kind] = now
            self.get_logger().warn(text)

    def _note_stamps(self, zero: int, future: int) -> None:
        """Count and warn about states stamped 0 (unset) or more than _FUTURE_S ahead of
        this host's wall clock (still used: staleness goes by arrival). # called from the
        2 kHz tick"""
        st = self._stats
        if zero:
            st.zero_stamps += zero
            self._warn(
                f"{self._kind} stamped 0 (unset header.stamp); {st.zero_stamps} so far",
                "zero stamp",
            )
        if future:
            st.future_stamps += future
            self._warn(
                f"{self._kind} stamped more than {_FUTURE_S:.0f} s ahead of this host's "
                f"clock; {st.future_stamps} so far",
                "future stamp",
            )

    def _warn_older(self, older: int) -> None:
        """States whose stamps went back (older than the newest seen) were dropped.
        # called from the 2 kHz tick"""
        if older:
            self._warn(
                f"{self._kind} stamps went back: {self._stats.older_states} states older "
                "than the newest one seen dropped so far",
                "older stamp",
            )

    # ---- the real-time path -----------------------------------------------------------
    def _realtime(self) -> None:
        name_thread("cdpr_force_loop")
        cpus = self._values["loop_cpu_affinity"]  # read-only; unset: get_parameter raises
        if cpus and (why := pin_thread(cpus)):
            self.get_logger().warn(f"loop_cpu_affinity: {why}")
        prio = int(self.get_parameter("fifo_priority").value)
        if prio > 0:
            try:  # pid 0 from this thread: only the loop thread becomes real-time
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            except (OSError, AttributeError) as err:
                self.get_logger().warn(f"SCHED_FIFO {prio} not allowed ({err}); normal priority")

    def _loop_thread(self) -> None:
        try:
            self._run_loop(None)
        except Exception as err:  # a bug, or rcl failing: stop the node, do not idle on
            self.failed = True
            self.get_logger().fatal(f"control loop died at cycle {self._stats.cycles}: {err!r}")
            # the shutdown wakes the main thread's executor (a guard condition would do it
            # more gently, but the EventsExecutor refuses nodes that have one)
            rclpy.try_shutdown(context=self.context)
            raise

    def spin_inline(self, executor: Any) -> None:
        """loop_mode 'inline': the control loop in the calling thread, which also serves the
        executor's callbacks (breaks, parameters, diagnostics) in the time left before each
        deadline. With no second Python thread, the loop never waits for the GIL."""
        self._run_loop(executor)

    def _run_loop(self, executor: Any | None) -> None:
        """The control loop with absolute deadlines (no drift, no catch-up bursts).

        ``executor``: see spin_inline (None: loop_mode 'thread', the executor spins in the
        main thread). With the compiled I/O in thread mode the loop's only wait is one C
        call without the GIL; with state_trigger it returns early when a state arrives,
        whose cycle then runs at once (the grid restarts from it). Otherwise the grid is
        phase-locked to the state stream (PhaseLock, state_sync)."""
        self._realtime()
        io = self._io
        trigger = executor is None and io is not None and self.get_parameter("state_trigger").value
        if trigger:
            io.watch_states()
        lock = PhaseLock(0.0 if trigger else float(self.get_parameter("state_sync").value))
        busy = bool(self.get_parameter("busy_wait").value)
        spin = float(self.get_parameter("busy_wait_span").value) if busy else 0.0
        # Inline with the compiled I/O no state callback can run into the deadline: the
        # executor's wait is the loop's only sleep.
        margin = _CALLBACK_MARGIN if self._io is None else _EARLY_START
        if busy:
            margin = max(margin, spin)
        clock = time.monotonic
        self._stats.c_wait = executor is None and io is not None  # wake/GIL diagnostics
        deadline = clock()
        # Thread mode publishes /diagnostics from here, right after a cycle (~35 us, well
        # inside the wait): a 1 Hz timer woke the main thread's executor, whose Python work
        # then held the GIL when the loop woke (most GIL-caused late cycles, 0.3.1).
        diag_due = deadline + _DIAG_PERIOD if executor is None else math.inf
        while self._running and rclpy.ok(context=self.context):
            try:
                self.tick()
                if (now := clock()) >= diag_due:
                    diag_due = max(diag_due + _DIAG_PERIOD, now)
                    self._publish_diagnostics()
            except (RCLError, RtIoError):
                if rclpy.ok(context=self.context):
                    raise
                return  # shutting down: the publishers' context is gone
            period = 1.0 / self.rt_params.control_rate
            deadline += period + lock.shift(self._tick_state, self._stats.last_t, period)
            if executor is not None:
                while (left := deadline - clock()) > margin:
                    executor.spin_once(timeout_sec=left - margin)
            left = deadline - clock()
            if executor is None and io is not None:  # one wait in C, without the GIL
                if left > 0:
                    arrived = io.wait_state(deadline, spin)  # True only when triggered
                    now = clock()
                    self._note_wake(io.woke(), deadline, now)
                    if arrived:
                        deadline = now  # a new state: its cycle now, the grid from here
                elif left < -period:
                    deadline = clock()
            elif left > 0 and busy:
                while clock() < deadline:
                    pass  # the wake-up of a sleep is up to ~0.2 ms late on a loaded VM
            elif left > _EARLY_START:
                time.sleep(left)
            elif left < -period:  # far behind: resynchronise instead of bursting
                deadline = clock()

    def _note_wake(self, woke: float, deadline: float, now: float) -> None:
        # called from the 2 kHz tick
        st = self._stats
        st.max_wake_late = max(st.max_wake_late, woke - deadline)
        st.max_gil_wait = max(st.max_gil_wait, now - woke)

    @property
    def rt_params(self) -> ForceParams:
        """The parameters the control loop runs with now."""
        return self._active.params

    @property
    def distributor(self) -> ForceDistributor:
        return self._active.distributor

    def tick(self) -> None:
        """One control cycle. # called from the 2 kHz tick"""
        t0 = time.monotonic()
        if self._take_in_tick:
            self._take_states()
        state = self.latest_state  # read once: the breaks and the forces see the same state
        self._tick_state = state
        snap = self._adopt(state)
        params, dist = snap.params, snap.distributor
        stale = state is None or (t0 - state[3]) > params.stale_timeout
        if stale != self._stale:
            self._on_stale_change(stale, state, t0)
        elif stale and not self._reanchored and state is not None and t0 - state[3] > _REANCHOR_S:
            self._reanchor()
        self._stale = stale
        cache = self._cache
        if stale:
            res, w = safe_hold(dist, np.zeros(self.robot.n), "stale state"), np.zeros(self.robot.n)
        elif state[0] is None:  # joint_states: forward kinematics gave no usable pose
            w = np.zeros(self.robot.n)
            res = safe_hold(dist, w, f"forward kinematics: {self._fk_reason}")
        elif cache is not None and cache[0] is state and cache[1] is snap:
            res, w = cache[2], cache[3]  # same state, same snapshot: the same forces
        else:
            ns = state[2][0] * 1_000_000_000 + state[2][1]  # the rate limit's time: stamps
            dist.set_rate_interval(rate_interval(self._rate_ns, ns, 1.0 / params.control_rate))
            self._rate_ns = ns
            res, w = controller_step(
                self.robot, dist, state[0], state[1], params.goal_pose, params.gains
            )
            self._cache = (state, snap, res, w)
        res, w, cause = guard_forces(res, w, dist)  # the last step before publishing
        st = self._stats
        if cause:
            st.guard_trips += 1
            st.window_guard_trips += 1
            st.guard_cause = cause
        if not res.wrench_met:
            st.window_unmet += 1
            st.unmet = (res, w, dist)
        compute = time.monotonic() - t0
        if self._output_phase > 0.0:
            self._hold_output(t0 + self._output_phase)
        # A hold on a stale state answers no state: stamped 0, so no consumer (the sim's
        # content check, a drive) can take it for an answer to the last state it sent.
        self._publish(res, w, compute, _NO_STATE if stale else state, snap)
        self._account(t0, compute, res.producer)
        if self._joint_mode:
            if self._poses_due:
                self._after_setpoint()
            self._setpoints.push(t0, res.forces)  # what the drives were given, for the detector

    def _hold_output(self, due: float) -> None:
        """output_phase: keep the setpoint until ``due`` (monotonic [s]); one computed
        later goes out at once and is counted.

        # called from the 2 kHz tick
        """
        if time.monotonic() >= due:
            self._stats.output_overruns += 1
            self._stats.window_output_overruns += 1
        elif self._io is not None:
            self._io.spin_until(due)
        else:
            while time.monotonic() < due:
                pass

    def _on_stale_change(self, stale: bool, state: tuple | None, t0: float) -> None:
        """Log the start and end of a stale episode.

        # called from the 2 kHz tick, on a change only
        """
        if not stale:
            self._reanchored = False
        if state is not None:  # no state yet: not an episode
            self._stale_cond.update(stale, f"no fresh state for {t0 - state[3]:.3f} s")

    def _reanchor(self) -> None:
        """No state for _REANCHOR_S: the publisher is gone, so the next valid state is
        taken whatever its stamp (a restarted publisher's stamps may go back). Not sooner:
        in a short stale episode (a loaded machine) old stamps are still a backlog.

        # called from the 2 kHz tick, once per stale episode
        """
        self._reanchored = True
        self._newest_ns = -(2**63)
        if self._io is not None:
            self._io.accept_any_stamp()

    def _take_states(self) -> None:
        """Read the state subscription directly at the start of the cycle (read, update,
        write: the freshest state, whatever the executor's schedule): always with the
        compiled I/O (its subscription is in no executor), else in inline mode only, where
        the executor runs in this same thread.

        # called from the 2 kHz tick
        """
        if self._io is not None and not self._joint_mode:
            try:
                state = self._io.take_states()
            finally:
                if self._io.state.rejected:
                    self._warn(f"dropped platform state: {self._io.rejection()}")
            c, st = self._io.state, self._stats
            if c.older or c.stale:
                st.older_states += c.older
                st.window_older += c.older
                st.stale_states += c.stale
                st.window_stale += c.stale
                self._warn_older(c.older)
            if c.zero or c.ahead or c.wrong_frame:
                st.wrong_frame += c.wrong_frame
                self._note_stamps(c.zero, c.ahead)
            if state is not None:
                self.latest_state = state
                if state[5] > 0:
                    st.max_state_age = max(st.max_state_age, (time.time_ns() - state[5]) * 1e-9)
            return
        if self._joint_mode:
            if self._io is not None:
                self._io.drain()  # taken now: no wake-up for these
                self._take_joint_states(self._io)
                return
            handle = self._joint_sub
            with handle:
                while (taken := handle.take_message(JointState, False)) is not None:
                    self._on_joint_state(*taken)
            return
        handle = self._state_sub.handle
        with handle:
            while (taken := handle.take_message(PlatformState, False)) is not None:
                self._on_state(*taken)

    def _adopt(self, state: tuple | None) -> _Snapshot:
        """Swap in a new parameter snapshot and apply cable breaks, at the cycle boundary.

        # called from the 2 kHz tick
        """
        snap = self._pending  # one read: a newer post-set can only replace it, never be lost
        if snap is not self._active:
            if snap.params.stale_timeout != self._active.params.stale_timeout:
                self._set_freshness(snap.params.stale_timeout)
            # bumpless across a parameter change: the new rate limit starts from the forces
            # the old distributor produced last (cdpr_core/transfer.py)
            snap.distributor.seed_rate_limit(self._active.distributor.last_forces)
            self._active = snap
            self._cache = None
        if state is not None and state[4]:
            for i, ok in enumerate(state[4]):
                if not ok and i not in self._broken:
                    self._pending_breaks.append((i, "state flag cable_intact=false"))
        while self._pending_breaks:
            i, source = self._pending_breaks.pop(0)
            if i not in self._broken:  # once per cable, naming what removed it
                self._broken.add(i)
                self.get_logger().warn(f"cable {i} removed from the distribution ({source})")
                self._remove_from_fk(i)
        dist = snap.distributor
        for i in self._broken:
            if dist.active[i]:
                dist.remove_cable(i)
                self._cache = None
        return snap

    def _publish(self, res, w, compute: float, state, snap: _Snapshot) -> None:
        # called from the 2 kHz tick
        if self._io is not None:
            self._io.publish(
                res, w, snap.distributor.active, compute, state, self._stats.cycles,
                snap.generation, _METHOD_NAMES[res.producer],
            )  # fmt: skip
            return
        msg = self._msg
        now_ns = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now_ns, 1_000_000_000)
        msg.header.frame_id = "base"
        msg.state_stamp.sec, msg.state_stamp.nanosec = state[2]
        msg.state_source_time = state[5]
        fa = array.array("d", res.forces.tobytes())
        msg.forces = fa
        msg.cable_active = snap.distributor.active.tolist()
        msg.method = int(res.producer)
        msg.method_name = _METHOD_NAMES[res.producer]
        msg.wrench_met = bool(res.wrench_met)
        msg.desired_wrench = array.array("d", w.tobytes())
        msg.achieved_wrench = array.array("d", (w - res.residual).tobytes())
        msg.residual_norm = math.hypot(*res.residual)  # no overflow for a finite residual
        msg.compute_time = compute
        msg.cycle = self._stats.cycles
        msg.param_generation = snap.generation
        self.pub_setpoint.publish(msg)
        if self._effort_gain is not None:  # joint units: effort_from_tension per cable
            fa = array.array("d", (res.forces * self._effort_gain).tobytes())
        self._effort.data = fa
        self.pub_effort.publish(self._effort)

    def _account(self, t0: float, compute: float, producer: Producer) -> None:
        # called from the 2 kHz tick
        st = self._stats
        if st.cycles:
            period = t0 - st.last_t
            if period > 1.5 / self.rt_params.control_rate:
                st.late += 1
            st.max_period = max(st.max_period, period)
        st.last_t = t0
        st.cycles += 1
        st.window_cycles += 1
        st.compute_sum += compute
        self._last_producer = producer

    def _cell_diagnostics(self, found: list[tuple[int, str]], span: float) -> None:
        """joint_states: unusable poses (ERROR), dropped joint states and detected breaks
        (WARN) of the period."""
        st = self._stats
        if self._window_fk_failures:
            found.append((ERROR, (
                f"forward kinematics: pose not used for {self._window_fk_failures} joint "
                f"states in {span:.1f} s (held f_min), last: {self._fk_reason}"
            )))  # fmt: skip
            self._window_fk_failures = 0
        bad = st.bad_joint_states - getattr(self, "_window_bad_base", 0)
        self._window_bad_base = st.bad_joint_states
        if bad:
            found.append((WARN, f"{bad} malformed joint states dropped in {span:.1f} s"))
        if self._detections:
            found.append((WARN, "; ".join(self._detections[-3:])))

    def _publish_diagnostics(self) -> None:
        st = self._stats
        now = time.monotonic()
        span = max(now - st.window_start, 1e-9)
        rate = st.window_cycles / span
        mean_compute = st.compute_sum / max(st.window_cycles, 1)
        status = DiagnosticStatus(name="cdpr_force_node: control loop", hardware_id=self.robot.name)
        target = self.rt_params.control_rate
        timeout = self.rt_params.stale_timeout
        old = self._old_cond.update(
            st.window_older + st.window_stale > 0,
            f"{st.window_older} states older than the newest one seen, {st.window_stale} "
            f"stale (> stale_timeout {timeout * 1e3:.0f} ms) dropped in {span:.1f} s",
        )
        lag = self._lag_cond.update(
            st.max_state_age > 0.5 * timeout,
            f"a state was {st.max_state_age * 1e3:.1f} ms old when taken "
            f"(stale_timeout {timeout * 1e3:.0f} ms)",
        )
        # Every degraded state of the window, worst first: the level is the worst one's.
        found: list[tuple[int, str]] = []
        guard = self._guard_cond.update(
            st.window_guard_trips > 0,
            f"{st.window_guard_trips} of {st.window_cycles} cycles in {span:.1f} s, "
            f"last: {st.guard_cause}",
        )
        if guard:
            found.append((ERROR, f"output guard tripped: {self._guard_cond.detail}: safe hold"))
        health = (0, "")
        if st.unmet is not None and st.window_unmet:
            res, w, dist = st.unmet
            health = control_health(res, self.robot.n, int(dist.active.sum()), w)
            share = f" ({st.window_unmet} of {st.window_cycles} cycles in {span:.1f} s)"
            if health[0] and not (guard and health[1].startswith("output guard")):
                found.append((health[0], health[1] + share))
        self._error_cond.update(health[0] == ERROR and not self._stale, health[1])
        self._outside_cond.update(health[0] == WARN and not self._stale, health[1])
        stale_episodes = self._stale_cond.episodes - st.window_stale_episodes
        st.window_stale_episodes = self._stale_cond.episodes
        if self._stale or stale_episodes:  # latched for the period, as the sim's faults
            found.append((WARN, "stale state: holding f_min" if self._stale else (
                f"stale state: held f_min {stale_episodes} times in {span:.1f} s"
            )))  # fmt: skip
        if old or lag:
            conds = (self._old_cond, self._lag_cond)
            found.append((WARN, "; ".join(c.detail for c in conds if c.active)))
        hygiene = (st.wrong_frame, st.zero_stamps, st.future_stamps)
        new = [now_ - before for now_, before in zip(hygiene, st.window_hygiene, strict=True)]
        st.window_hygiene = hygiene
        if any(new):  # input hygiene (logged per kind as they come): in the report too
            found.append((WARN, (
                f"states in {span:.1f} s: {new[0]} in another frame (dropped), "
                f"{new[1]} stamped 0, {new[2]} stamped > {_FUTURE_S:.0f} s ahead"
            )))  # fmt: skip
        if self._joint_mode:
            self._cell_diagnostics(found, span)
        if rate < 0.95 * target:
            found.append((WARN, f"rate {rate:.0f} Hz < target"))
        if st.max_period > max(_STALL_S, 2.0 / target):
            text = f"loop stalled: {st.max_period * 1e3:.1f} ms between two cycles in {span:.1f} s"
            if st.c_wait and st.max_wake_late > 0.5 * st.max_period:
                text += f" (woke {st.max_wake_late * 1e3:.1f} ms past its deadline: not run)"
            found.append((WARN, text))
            self._warn(text, "loop stall")
        if st.window_output_overruns > 0.01 * max(st.window_cycles, 1):
            text = (
                f"{st.window_output_overruns} of {st.window_cycles} setpoints in {span:.1f} s "
                f"computed longer than output_phase {self._output_phase * 1e6:.0f} us (sent "
                "late)"
            )
            found.append((WARN, text))
            self._warn(text, "output phase overruns")
        st.window_output_overruns = 0
        if found:
            worst = max(level for level, _ in found)
            status.level = bytes([worst])  # a byte field: DiagnosticStatus.WARN is b"\x01"
            status.message = "; ".join(m for level, m in found if level == worst)
        else:
            status.level, status.message = DiagnosticStatus.OK, "ok: wrench met"
        status.values = [
            KeyValue(key="rate_hz", value=f"{rate:.1f}"),
            KeyValue(key="target_rate_hz", value=f"{target:.1f}"),
            KeyValue(key="cycles", value=str(st.cycles)),
            KeyValue(key="late_cycles", value=str(st.late)),
            KeyValue(key="output_overruns", value=str(st.output_overruns)),
            KeyValue(key="max_period_s", value=f"{st.max_period:.6f}"),
            KeyValue(key="mean_compute_s", value=f"{mean_compute:.6f}"),
            KeyValue(key="method", value=_METHOD_NAMES[self._last_producer]),
            KeyValue(key="backend", value=self.distributor.backend_note),
            KeyValue(key="rt_io", value=self._io_note),
            KeyValue(key="dropped_setpoints", value=str(self._io.dropped if self._io else 0)),
            KeyValue(
                key="max_publish_s",
                value=f"{self._io.take_max_publish() if self._io else 0.0:.6f}",
            ),
            KeyValue(key="stale_state", value=str(self._stale).lower()),
            KeyValue(key="older_states", value=str(st.older_states)),
            KeyValue(key="stale_states", value=str(st.stale_states)),
            KeyValue(key="max_state_age_s", value=f"{st.max_state_age:.6f}"),
            KeyValue(key="wrong_frame_states", value=str(st.wrong_frame)),
            KeyValue(key="zero_stamp_states", value=str(st.zero_stamps)),
            KeyValue(key="future_stamp_states", value=str(st.future_stamps)),
            KeyValue(key="broken_cables", value=str(sorted(self._broken))),
            KeyValue(key="guard_trips", value=str(st.guard_trips)),
            KeyValue(key="guard_cause", value=st.guard_cause),
            KeyValue(key="unmet_cycles", value=str(st.window_unmet)),
        ]
        if self._joint_mode:
            status.values += [
                KeyValue(key="state_source", value="joint_states"),
                KeyValue(key="fk", value=self._estimator.note),
                KeyValue(key="fk_failures", value=str(self._fk_failures)),
                KeyValue(key="bad_joint_states", value=str(st.bad_joint_states)),
                KeyValue(key="detected_breaks", value=str(len(self._detections))),
            ]
        if st.c_wait:
            status.values += [
                KeyValue(key="max_wake_late_s", value=f"{st.max_wake_late:.6f}"),
                KeyValue(key="max_gil_wait_s", value=f"{st.max_gil_wait:.6f}"),
            ]
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)
        st.window_start, st.window_cycles, st.compute_sum, st.max_period = now, 0, 0.0, 0.0
        st.max_wake_late = st.max_gil_wait = st.max_state_age = 0.0
        st.window_older = st.window_stale = 0
        st.window_guard_trips = st.window_unmet = 0
        st.unmet = None


def main(args: list[str] | None = None) -> int:
    code = init_or_report("cdpr_force_node", args, signal_handler_options=SignalHandlerOptions.NO)
    if code:  # a params file rcl could not read or parse: exit 2, one line
        return code
    stop = StopSignals() if threading.current_thread() is threading.main_thread() else None
    node = None
    code = 0
    try:
        try:
            node = ForceNode()
        except NODE_CONFIG_ERRORS as err:  # bad robot file or params file: exit 2, one line
            return report("cdpr_force_node", err, args)
        if stop is not None:
            stop.watch(node.request_stop)
        kind = node.get_parameter("executor").value
        if kind == "auto":
            kind = "events" if node.get_parameter("loop_mode").value == "inline" else "single"
        if kind == "events":
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)
        if node.get_parameter("loop_mode").value == "inline":
            node.spin_inline(executor)
        elif kind == "single":
            node.start()
            # Wakes for callbacks only: a polling spin_once(0.1) took the GIL from the loop
            # thread 10 times a second, delaying 1 % of the states by ~500 us.
            executor.spin()
        else:
            node.start()
            # EventsExecutor.spin() of the Jazzy 7.1.5 wheel runs no callbacks; spin_once does.
            while rclpy.ok(context=node.context):  # a dying loop shuts it down
                executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if stop is not None:
            stop.close()
        if node is not None:
            node.stop()
            code = code or int(node.failed)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
