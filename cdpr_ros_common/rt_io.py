"""ctypes binding of ``csrc/rt_io.c``: the force loop's take and publish on the rcl handles.

rclpy spends most of a take or a publish building and converting Python message objects
(take PlatformState ~50 us, publish WinchSetpoint + Float64MultiArray ~80 us on this VM,
against ~8 us and ~50 us from C). The C file takes the state into a C message allocated
once and decodes it like :func:`cdpr_force_node.node.pose_from_state`; it publishes from
C messages whose sequences keep their sizes. rclpy still creates every entity (QoS,
graph, parameters, shutdown); only the per-cycle calls bypass it. ``setup.py`` builds
``_rt_io*.so`` when the ROS headers are found; without it :func:`load` says why and the
node stays on rclpy.
"""

from __future__ import annotations

import ctypes
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr_core.compiled import keeping_the_gil, load_extension

__all__ = [
    "MAX_CABLES",
    "MAX_FRAME",
    "RtIo",
    "RtIoError",
    "SimIo",
    "choose",
    "executor_free_subscription",
    "frame_rejection",
    "load",
]

MAX_CABLES = 64  # csrc/rt_io.c CDPR_IO_MAX_CABLES
MAX_FRAME = 255  # csrc/rt_io.c CDPR_IO_FRAME - 1: longest expected or reported frame_id
MAX_JOINT = 127  # csrc/rt_io.c CDPR_IO_JOINT - 1: longest winch joint name
_NAMES = 1024  # csrc/rt_io.c CDPR_IO_NAMES
_MAX_POSE = 6

_i32, _u32, _i64 = ctypes.c_int32, ctypes.c_uint32, ctypes.c_int64
_d, _vp = ctypes.c_double, ctypes.c_void_p
_HERE = Path(__file__).resolve().parent  # setup.py builds _rt_io*.so here


class RtIoError(RuntimeError):
    """A take or publish failed in rcl (for instance: the context is shut down)."""


_PLATFORM_ARRAYS = (
    ("r", 3), ("q", 4), ("v", 3), ("omega", 3), ("a", 3), ("omega_dot", 3),
    ("rpy", 3), ("rpy_rate", 3),
)  # fmt: skip


class _State(ctypes.Structure):
    """csrc/rt_io.c cdpr_state_t (same field order and types)."""

    _fields_ = [
        ("x", _d * _MAX_POSE),
        ("xd", _d * _MAX_POSE),
        ("source_ns", _i64),
        ("received_ns", _i64),
        ("stamp_sec", _i32),
        ("stamp_nanosec", _u32),
        ("n_intact", _i32),
        ("intact", ctypes.c_uint8 * MAX_CABLES),
        ("taken", _i32),
        ("rejected", _i32),
        ("error", _i32),
        ("error_dof", _i32),
        ("error_cables", _i32),
        ("max_lag_ns", _i64),
        ("max_source_age_ns", _i64),
        ("newest_ns", _i64),
        ("older", _i32),
        ("stale", _i32),
        ("kept", _i32),
        ("max_ahead_ns", _i64),
        ("ahead", _i32),
        ("zero", _i32),
        ("wrong_frame", _i32),
        ("error_frame", ctypes.c_char * (MAX_FRAME + 1)),
    ]


class _Setpoint(ctypes.Structure):
    """csrc/rt_io.c cdpr_setpoint_t (same field order and types)."""

    _fields_ = [
        ("forces", _vp),
        ("active", _vp),
        ("desired", _vp),
        ("achieved", _vp),
        ("method_name", ctypes.c_char_p),
        ("stamp_ns", _i64),
        ("state_source_ns", _i64),
        ("residual_norm", _d),
        ("compute_time", _d),
        ("cycle", ctypes.c_uint64),
        ("state_sec", _i32),
        ("state_nanosec", _u32),
        ("generation", _u32),
        ("method", ctypes.c_uint8),
        ("wrench_met", ctypes.c_uint8),
        ("effort", _vp),
    ]


class _Command(ctypes.Structure):
    """csrc/rt_io.c cdpr_command_t (same field order and types)."""

    _fields_ = [
        ("forces", _d * MAX_CABLES),
        ("state_stamp_ns", _i64),
        ("min_stamp_ns", _i64),
        ("taken", _i32),
        ("rejected", _i32),
        ("older", _i32),
        ("stale", _i32),
        ("error", _i32),
        ("error_size", _i32),
        ("method", ctypes.c_uint8),
        ("negative", ctypes.c_uint8),
    ]


class _Efforts(ctypes.Structure):
    """csrc/rt_io.c cdpr_efforts_t (same field order and types)."""

    _fields_ = [
        ("effort", _d * MAX_CABLES),
        ("taken", _i32),
        ("rejected", _i32),
        ("kept", _i32),
        ("error", _i32),
        ("error_size", _i32),
        ("error_value", _d * MAX_CABLES),
    ]


class _Platform(ctypes.Structure):
    """csrc/rt_io.c cdpr_platform_t (same field order and types)."""

    _fields_ = [
        *((name, _d * size) for name, size in _PLATFORM_ARRAYS),
        ("intact", _vp),
        ("applied", _vp),
        ("stamp_ns", _i64),
        ("step", ctypes.c_uint64),
        ("command_age", _d),
        ("drive_state", ctypes.c_uint8),
    ]


class _Joints(ctypes.Structure):
    """csrc/rt_io.c cdpr_joints_t (same field order and types)."""

    _fields_ = [
        ("rho", _d * MAX_CABLES),
        ("rate", _d * MAX_CABLES),
        ("tension", _d * MAX_CABLES),
        ("stamp_ns", _i64),
        ("source_ns", _i64),
        ("received_ns", _i64),
        ("stamp_sec", _i32),
        ("stamp_nanosec", _u32),
        ("taken", _i32),
        ("error", _i32),
        ("n_names", _i32),
        ("n_position", _i32),
        ("n_velocity", _i32),
        ("n_effort", _i32),
        ("names", ctypes.c_char * _NAMES),
    ]


class _Pose(ctypes.Structure):
    """csrc/rt_io.c cdpr_pose_t (same field order and types)."""

    _fields_ = [
        ("pose", _vp),
        ("velocity", _vp),
        ("used", _vp),
        ("tension", _vp),
        ("status", ctypes.c_char_p),
        ("stamp_sec", _i32),
        ("stamp_nanosec", _u32),
        ("residual_norm", _d),
        ("condition", _d),
        ("iterations", ctypes.c_uint16),
        ("converged", ctypes.c_uint8),
        ("cold_start", ctypes.c_uint8),
    ]


# csrc/rt_io.c CDPR_IO_JOINT_*
JOINT_OK, JOINT_NAMES, JOINT_SIZES, JOINT_NOT_FINITE, JOINT_BOUNDS = range(5)

_lib: ctypes.CDLL | None = None
_fast: ctypes.PyDLL | None = None  # the calls that never block, holding the GIL
_why = ""


def load() -> tuple[ctypes.CDLL | None, str]:
    """The compiled real-time I/O, or (None, reason) when it is not built or does not load.

    Import rclpy first: the library links the rcl that rclpy has loaded.
    """
    global _lib, _fast, _why
    if _lib is not None or _why:
        return _lib, _why
    lib, _why = load_extension("_rt_io", "ROS headers missing at build time?", _HERE)
    if lib is None:
        return None, _why
    lib.cdpr_io_create.argtypes = [_i32, _i32, _i32, _i32, _i32, _i32]
    lib.cdpr_io_create.restype = _vp
    lib.cdpr_io_destroy.argtypes = [_vp]
    lib.cdpr_io_destroy.restype = None
    lib.cdpr_io_error.argtypes = [_vp]
    lib.cdpr_io_error.restype = ctypes.c_char_p
    lib.cdpr_io_take_states.argtypes = [_vp, _vp, _vp]
    lib.cdpr_io_take_states.restype = _i32
    lib.cdpr_io_publish.argtypes = [_vp, _vp, _vp, _vp]
    lib.cdpr_io_publish.restype = _i32
    lib.cdpr_io_watch.argtypes = [_vp, _vp]
    lib.cdpr_io_watch.restype = _i32
    lib.cdpr_io_unwatch.argtypes = [_vp]
    lib.cdpr_io_unwatch.restype = None
    lib.cdpr_io_wait_arrival.argtypes = [_vp, _i64, _i64]
    lib.cdpr_io_wait_arrival.restype = _i32
    lib.cdpr_io_drain_arrivals.argtypes = [_vp]
    lib.cdpr_io_drain_arrivals.restype = None
    lib.cdpr_io_woke_ns.argtypes = [_vp]
    lib.cdpr_io_woke_ns.restype = _i64
    lib.cdpr_io_set_frame_id.argtypes = [_vp, ctypes.c_char_p]
    lib.cdpr_io_set_frame_id.restype = _i32
    lib.cdpr_io_expect_frame.argtypes = [_vp, ctypes.c_char_p]
    lib.cdpr_io_expect_frame.restype = _i32
    lib.cdpr_io_take_setpoints.argtypes = [_vp, _vp, _vp]
    lib.cdpr_io_take_setpoints.restype = _i32
    lib.cdpr_io_publish_state.argtypes = [_vp, _vp, _vp]
    lib.cdpr_io_publish_state.restype = _i32
    lib.cdpr_io_stop.argtypes = [_vp]
    lib.cdpr_io_stop.restype = None
    lib.cdpr_io_set_joints.argtypes = [_vp, ctypes.POINTER(ctypes.c_char_p), _vp, _vp, _vp, _vp]
    lib.cdpr_io_set_joints.restype = _i32
    lib.cdpr_io_set_pose_frame_id.argtypes = [_vp, ctypes.c_char_p]
    lib.cdpr_io_set_pose_frame_id.restype = _i32
    lib.cdpr_io_set_joint_names.argtypes = [_vp, ctypes.POINTER(ctypes.c_char_p)]
    lib.cdpr_io_set_joint_names.restype = _i32
    lib.cdpr_io_publish_joints.argtypes = [_vp, _vp, _i64, _vp, _vp, _vp]
    lib.cdpr_io_publish_joints.restype = _i32
    lib.cdpr_io_take_efforts.argtypes = [_vp, _vp, _vp]
    lib.cdpr_io_take_efforts.restype = _i32
    lib.cdpr_io_take_joint.argtypes = [_vp, _vp, _vp]
    lib.cdpr_io_take_joint.restype = _i32
    lib.cdpr_io_publish_pose.argtypes = [_vp, _vp, _vp]
    lib.cdpr_io_publish_pose.restype = _i32
    lib.cdpr_io_take_max_publish_ns.argtypes = [_vp]
    lib.cdpr_io_take_max_publish_ns.restype = _i64
    for name in ("cdpr_io_dropped", "cdpr_io_queued", "cdpr_io_poses_dropped"):
        getattr(lib, name).argtypes = [_vp]
        getattr(lib, name).restype = ctypes.c_uint64
    # Per cycle, never blocking: the takes, a publish into the publisher thread's ring.
    # The waits, the DDS writes and the thread's join release the GIL (lib).
    fast = keeping_the_gil(lib)
    per_cycle = ("cdpr_io_take_states", "cdpr_io_take_setpoints", "cdpr_io_publish",
                 "cdpr_io_take_joint", "cdpr_io_publish_pose", "cdpr_io_take_efforts")  # fmt: skip
    for name in per_cycle:
        getattr(fast, name).argtypes = getattr(lib, name).argtypes
        getattr(fast, name).restype = getattr(lib, name).restype
    fast.cdpr_io_woke_ns.argtypes, fast.cdpr_io_woke_ns.restype = [_vp], _i64
    # holding the GIL: a handover to the executor thread would delay the publish after it
    fast.cdpr_io_spin_until.argtypes, fast.cdpr_io_spin_until.restype = [_vp, _i64], _i32
    fast.cdpr_io_drain_arrivals.argtypes, fast.cdpr_io_drain_arrivals.restype = [_vp], None
    _lib, _fast = lib, fast
    return _lib, ""


def choose(choice: str) -> tuple[bool, str]:
    """An ``rt_io`` parameter value ('auto' | 'compiled' | 'rclpy') against what is built:
    (use the compiled I/O?, what runs, for the log). Raises RuntimeError for 'compiled'
    when it is not built."""
    if choice == "rclpy":
        return False, "rclpy"
    lib, why = load()
    if lib is None:
        if choice == "compiled":
            raise RuntimeError(f"rt_io 'compiled': {why}")
        return False, f"rclpy ({why})"
    return True, "compiled"


def executor_free_subscription(node: Any, msg_type: Any, topic: str, qos: Any) -> Any:
    """An rcl subscription of ``node`` that no executor sees (rclpy's bare
    ``_rclpy.Subscription``): its owner takes the messages itself, as ros2_control's
    real-time loop keeps its I/O away from the executor. Destroy it with
    ``destroy_when_not_in_use()``."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.type_support import check_is_valid_msg_type

    check_is_valid_msg_type(msg_type)
    with node.handle:
        return _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())


# csrc/rt_io.c CDPR_IO_STATE_*: the reasons of node.pose_from_state, word for word.
_REJECTIONS = {
    2: "state rpy/rpy_rate are too short",
    3: "state rpy/rpy_rate have the wrong length",
    4: "state contains NaN or Inf",
}


def frame_rejection(frame_id: str, expected: str) -> str:
    """Why a state in another frame is dropped (both paths, word for word)."""
    return f"state in frame '{frame_id[:MAX_FRAME]}', expected '{expected}'"


class _Io:
    """One cdpr_io_t: the C messages of a robot, the arrival semaphore of one watched
    subscription and (optionally) the publisher thread."""

    def __init__(self, robot: Any, watched: Any, threaded: bool, fifo_priority: int) -> None:
        lib, why = load()
        if lib is None:
            raise RuntimeError(why)
        if robot.m > MAX_CABLES or robot.pose_size > _MAX_POSE or robot.n > _MAX_POSE:
            raise ValueError(f"real-time I/O takes m <= {MAX_CABLES} and n <= {_MAX_POSE}")
        self._lib, self._fast, self._robot = lib, _fast, robot
        self._threaded = threaded
        self._io = lib.cdpr_io_create(
            robot.dof, robot.pose_size, robot.m, robot.n, int(threaded), int(fifo_priority)
        )
        if not self._io:
            raise MemoryError("cdpr_io_create failed")
        self._sub = watched.pointer

    def close(self) -> None:
        """Publish what is queued, stop the publisher thread and free the messages; call
        before the rclpy entities are destroyed."""
        if self._io:
            self._lib.cdpr_io_destroy(self._io)
            self._io = None

    def __del__(self) -> None:
        self.close()

    def set_frame_id(self, frame_id: str) -> None:
        """header.frame_id of the published messages (default "base")."""
        if not self._lib.cdpr_io_set_frame_id(self._io, frame_id.encode()):
            raise MemoryError("cdpr_io_set_frame_id failed")

    def watch(self) -> None:
        """Count the arrivals on the subscription (its new-message callback, which only a
        subscription no executor serves may carry), so :meth:`wait` can wake on them."""
        code = self._lib.cdpr_io_watch(self._io, self._sub)
        if code:
            raise self._fail(code, "watch the subscription")

    def wait(self, deadline: float, spin: float = 0.0) -> bool:
        """Sleep until a message arrives (True) or until ``deadline`` (time.monotonic, s;
        False), busy-waiting the last ``spin`` seconds. Arrivals since the last take wake
        at once. Needs :meth:`watch`.

        # called from the 2 kHz tick
        """
        return bool(self._lib.cdpr_io_wait_arrival(self._io, int(deadline * 1e9), int(spin * 1e9)))

    def drain(self) -> None:
        """Forget the arrivals counted so far (the caller takes the messages itself).

        # called from the 2 kHz tick
        """
        self._fast.cdpr_io_drain_arrivals(self._io)

    def spin_until(self, t: float) -> bool:
        """Busy-wait in C, holding the GIL, until ``t`` (time.monotonic, s; False) or until
        a message arrives on the watched subscription (True; it stays counted for the next
        :meth:`wait`).

        # called from the 2 kHz tick
        """
        return bool(self._fast.cdpr_io_spin_until(self._io, int(t * 1e9)))

    def woke(self) -> float:
        """When the last :meth:`wait` returned in C, before its caller got the GIL back
        (time.monotonic, s): the caller's time after the return minus this is its GIL wait.

        # called from the 2 kHz tick
        """
        return self._fast.cdpr_io_woke_ns(self._io) * 1e-9

    def _fail(self, code: int, what: str) -> RtIoError:
        text = (self._lib.cdpr_io_error(self._io) or b"").decode(errors="replace")
        return RtIoError(f"{what} failed (rcl {code}): {text}")


class RtIo(_Io):
    """The force node's take of PlatformState and publish of WinchSetpoint + effort array.

    Parameters
    ----------
    robot : the RobotModel (dof, pose_size, m, n, name).
    state_sub : the rclpy handle of a PlatformState subscription (``Subscription.handle``
        or a bare ``_rclpy.Subscription``).
    setpoint_pub, effort_pub : rclpy publishers of WinchSetpoint and Float64MultiArray.
        All three must outlive this object (or its :meth:`close`).
    threaded : publish through a publisher thread (realtime_tools' RealtimePublisher
        pattern: the loop only copies the setpoint into a ring of 1024 and posts).
    fifo_priority : SCHED_FIFO priority of that thread (0: normal scheduling).
    effort_gain : (m,) joint effort per newton of each cable (the linear map of
        ``cdpr_core.robot.effort_from_tension``): the effort array carries
        effort_gain * forces; None: the forces [N] themselves.

    With state_source joint_states ``state_sub`` is the JointState subscription: after
    :meth:`set_joints` the loop takes it one message at a time (:meth:`take_joint`) and
    publishes its PoseEstimates through :meth:`publish_pose` (behind the setpoints, in
    the publisher thread when there is one).
    """

    def __init__(
        self,
        robot: Any,
        state_sub: Any,
        setpoint_pub: Any,
        effort_pub: Any,
        threaded: bool = False,
        fifo_priority: int = 0,
        effort_gain: NDArray[np.float64] | None = None,
    ) -> None:
        super().__init__(robot, state_sub, threaded, fifo_priority)
        self._pubs = setpoint_pub.handle.pointer, effort_pub.handle.pointer
        self.state = _State()
        self._state_ref = ctypes.byref(self.state)
        ps = robot.pose_size
        self._x = np.ctypeslib.as_array(self.state.x)[:ps]
        self._xd = np.ctypeslib.as_array(self.state.xd)[:ps]
        # Buffers the C setpoint points into: the per-cycle publish copies into them.
        self.forces = np.zeros(robot.m)
        self.active = np.zeros(robot.m, dtype=np.uint8)
        self.desired = np.zeros(robot.n)
        self.achieved = np.zeros(robot.n)
        self._sp = _Setpoint(*(a.ctypes.data for a in (self.forces, self.active)))
        self._sp.desired, self._sp.achieved = self.desired.ctypes.data, self.achieved.ctypes.data
        self._sp.method_name = b""
        self._effort_gain = None
        if effort_gain is not None:
            self._effort_gain = np.array(effort_gain, dtype=float).reshape(robot.m)
            self.effort = np.zeros(robot.m)
            self._sp.effort = self.effort.ctypes.data
        self._sp_ref = ctypes.byref(self._sp)
        self._names: dict[str, bytes] = {}
        self.joints = _Joints()
        self._joints_ref = ctypes.byref(self.joints)
        m = robot.m
        self._rho = np.ctypeslib.as_array(self.joints.rho)[:m]
        self._rate = np.ctypeslib.as_array(self.joints.rate)[:m]
        self._tension = np.ctypeslib.as_array(self.joints.tension)[:m]
        self._pose_pub: int | None = None
        # the buffers the C PoseEstimate points into
        self._pose_x, self._pose_xd = np.zeros(robot.pose_size), np.zeros(robot.pose_size)
        self._pose_used, self._pose_f = np.zeros(m, dtype=np.uint8), np.zeros(m)
        self._pose = _Pose(*(a.ctypes.data for a in (self._pose_x, self._pose_xd)))
        self._pose.used, self._pose.tension = self._pose_used.ctypes.data, self._pose_f.ctypes.data
        self._pose_ref = ctypes.byref(self._pose)
        self._expected = ""
        self.set_freshness(0.05, 0.0)
        self.accept_any_stamp()

    def expect_frame(self, frame_id: str) -> None:
        """Reject taken states whose header.frame_id is not ``frame_id`` ("": any frame)."""
        if len(frame_id.encode()) > MAX_FRAME:
            raise ValueError(f"expected frame_id longer than {MAX_FRAME} bytes")
        if not self._lib.cdpr_io_expect_frame(self._io, frame_id.encode()):
            raise ValueError(f"cdpr_io_expect_frame refused {frame_id!r}")
        self._expected = frame_id

    def count_ahead(self, max_ahead: float) -> None:
        """Count (``state.ahead``) taken states stamped more than ``max_ahead`` [s] after
        this host's wall clock (0: do not count). ``state.zero`` counts stamps of 0."""
        self.state.max_ahead_ns = round(max_ahead * 1e9)

    def set_freshness(self, max_lag: float, max_source_age: float) -> None:
        """Judge states by content: keep none older than the kept one, count those more
        than ``max_lag`` [s] older as stale, and (``max_source_age`` > 0 [s]) drop as stale
        any that left its publisher longer ago than that (DDS source timestamp against this
        host's wall clock: for synchronised clocks)."""
        self.state.max_lag_ns = round(max_lag * 1e9)
        self.state.max_source_age_ns = round(max_source_age * 1e9)

    def accept_any_stamp(self) -> None:
        """Let the next valid state in whatever its stamp (a restarted publisher whose
        stamps went back: called once the kept state has gone stale by arrival)."""
        self.state.newest_ns = -(2**63)

    def set_joints(
        self,
        names: tuple[str, ...],
        gain: NDArray[np.float64],
        l0: NDArray[np.float64],
        tension_gain: NDArray[np.float64],
        bound: NDArray[np.float64],
        pose_pub: Any,
        pose_frame: str = "base",
    ) -> None:
        """The winch joints in cable order and their maps (cell_estimator.WinchArrays:
        g [m/rad], l_0 [m], k_f; ``bound`` (3, m): the plausibility bounds of |q|, |q_dot|,
        |e|), the rclpy PoseEstimate publisher (it must outlive this object) and the
        PoseEstimates' header.frame_id."""
        m = self._robot.m
        if len(names) != m or any(len(n.encode()) > MAX_JOINT for n in names):
            raise ValueError(f"need {m} joint names of at most {MAX_JOINT} bytes")
        arrays = [np.ascontiguousarray(a, dtype=float).reshape(m) for a in (gain, l0, tension_gain)]
        flat = np.ascontiguousarray(bound, dtype=float).reshape(3 * m)
        raw = (ctypes.c_char_p * m)(*(n.encode() for n in names))
        ok = self._lib.cdpr_io_set_joints(self._io, raw, *(a.ctypes.data for a in arrays),
                                          flat.ctypes.data)  # fmt: skip
        if not ok:
            raise ValueError("cdpr_io_set_joints refused the joint names")
        if not self._lib.cdpr_io_set_pose_frame_id(self._io, pose_frame.encode()):
            raise MemoryError("cdpr_io_set_pose_frame_id failed")
        self._pose_pub = pose_pub.handle.pointer

    def take_joint(self) -> _Joints | None:
        """Take one waiting JointState: None when none waits, else ``joints`` (its
        ``error``: JOINT_OK, or why it is not usable; :meth:`joint_arrays` for the values).
        Raises RtIoError when rcl fails.

        # called from the 2 kHz tick
        """
        code = self._fast.cdpr_io_take_joint(self._io, self._sub, self._joints_ref)
        if code:
            raise self._fail(code, "take JointState")
        return self.joints if self.joints.taken else None

    def joint_arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Copies of the last taken joint state's (rho [m], rho_dot [m/s], f [N]), in cable
        order.

        # called from the 2 kHz tick
        """
        return self._rho.copy(), self._rate.copy(), self._tension.copy()

    def joint_names(self) -> tuple[str, ...]:
        """The names of the last rejected joint state (cut at 1 KiB)."""
        text = self.joints.names.decode(errors="replace")
        return tuple(text.split("\n")) if self.joints.n_names else ()

    def joint_rejection(self, joint_map: Any) -> str:
        """Why the last taken joint state was rejected, in the words of
        ``joint_map.decode`` (a cdpr_core.cell_estimator.JointMap of the same robot)."""
        j = self.joints
        if j.error == JOINT_NAMES:
            return joint_map.name_error(self.joint_names()) or "joint names do not match"
        if j.error == JOINT_SIZES:
            return joint_map.size_error(j.n_names, j.n_position, j.n_velocity, j.n_effort)
        return joint_map.value_error(j.error != JOINT_NOT_FINITE)

    def publish_pose(
        self,
        stamp: tuple[int, int],
        pose: NDArray[np.float64],
        velocity: NDArray[np.float64],
        used: NDArray[np.bool_],
        tension: NDArray[np.float64],
        residual_norm: float,
        condition: float,
        converged: bool,
        iterations: int,
        cold_start: bool,
        status: bytes,
    ) -> None:
        """Publish one PoseEstimate (the fields node._publish_pose fills; ``status``
        encoded).

        # called from the 2 kHz tick
        """
        p = self._pose
        p.stamp_sec, p.stamp_nanosec = stamp
        self._pose_x[:] = pose
        self._pose_xd[:] = velocity
        self._pose_used[:] = used
        self._pose_f[:] = tension
        p.residual_norm, p.condition = residual_norm, condition
        p.converged, p.iterations, p.cold_start = converged, iterations, cold_start
        p.status = status
        lib = self._fast if self._threaded else self._lib
        code = lib.cdpr_io_publish_pose(self._io, self._pose_pub, self._pose_ref)
        if code:
            raise self._fail(code, "publish PoseEstimate")

    @property
    def poses_dropped(self) -> int:
        """PoseEstimates the publisher thread's full pose ring had to drop."""
        return int(self._lib.cdpr_io_poses_dropped(self._io)) if self._io else 0

    watch_states = _Io.watch
    wait_state = _Io.wait

    @property
    def dropped(self) -> int:
        """Setpoints the publisher thread's full ring had to drop (0 unless it starved)."""
        return int(self._lib.cdpr_io_dropped(self._io)) if self._io else 0

    def take_max_publish(self) -> float:
        """The publisher thread's longest publish since the last call [s] (then reset)."""
        return self._lib.cdpr_io_take_max_publish_ns(self._io) * 1e-9 if self._io else 0.0

    @property
    def queued(self) -> int:
        """Setpoints handed over and not yet published."""
        return int(self._lib.cdpr_io_queued(self._io)) if self._io else 0

    def take_states(self) -> tuple | None:
        """Take every waiting state. Returns the newest valid one as the force node keeps
        it, (x, x_dot, (sec, nanosec), rx_monotonic, intact, source_ns), or None.
        Raises RtIoError when rcl fails; :meth:`rejection` says why states were dropped.

        # called from the 2 kHz tick
        """
        code = self._fast.cdpr_io_take_states(self._io, self._sub, self._state_ref)
        if code:
            raise self._fail(code, "take PlatformState")
        st = self.state
        if not st.kept:
            return None
        rx = time.monotonic()
        if st.received_ns > 0:  # wall clock -> this process's monotonic clock
            rx -= max(0.0, (time.time_ns() - st.received_ns) * 1e-9)
        intact = tuple(st.intact[: st.n_intact]) if st.n_intact else ()
        return (
            self._x.copy(),
            self._xd.copy(),
            (st.stamp_sec, st.stamp_nanosec),
            rx,
            intact,
            st.source_ns,
        )

    def rejection(self) -> str:
        """Why the last rejected state was rejected (as node.pose_from_state says it)."""
        st, r = self.state, self._robot
        if st.error == 5:
            return frame_rejection(st.error_frame.decode(errors="replace"), self._expected)
        if st.error == 1:
            return (
                f"state of a dof-{st.error_dof} robot with {st.error_cables} cables; "
                f"this node runs {r.name} (dof {r.dof}, m {r.m})"
            )
        return _REJECTIONS.get(st.error, f"rejected (code {st.error})")

    def publish(
        self,
        res: Any,
        w: NDArray[np.float64],
        active: NDArray[np.bool_],
        compute: float,
        state: tuple | None,
        cycle: int,
        generation: int,
        method_name: str,
    ) -> None:
        """Publish one WinchSetpoint and the effort array (the fields node._publish fills).

        # called from the 2 kHz tick
        """
        sp = self._sp
        self.forces[:] = res.forces
        if self._effort_gain is not None:
            np.multiply(self.forces, self._effort_gain, out=self.effort)
        self.active[:] = active
        self.desired[:] = w
        np.subtract(w, res.residual, out=self.achieved)
        sp.stamp_ns = time.time_ns()
        sp.state_sec, sp.state_nanosec = state[2] if state is not None else (0, 0)
        sp.state_source_ns = state[5] if state is not None else 0
        name = self._names.get(method_name)
        if name is None:
            name = self._names[method_name] = method_name.encode()
        sp.method_name = name
        sp.method = int(res.producer)
        sp.wrench_met = bool(res.wrench_met)
        sp.residual_norm = math.hypot(*res.residual)  # no overflow for a finite residual
        sp.compute_time = compute
        sp.cycle = cycle
        sp.generation = generation
        lib = self._fast if self._threaded else self._lib  # without the thread: the DDS write
        code = lib.cdpr_io_publish(self._io, *self._pubs, self._sp_ref)
        if code:
            raise self._fail(code, "publish setpoint")


class SimIo(_Io):
    """The simulator's take of WinchSetpoint and publish of PlatformState (the stepping
    thread reads the newest command itself instead of a 2 kHz Python callback).

    Parameters
    ----------
    robot : the simulated RobotModel.
    setpoint_sub : the bare ``_rclpy.Subscription`` of WinchSetpoint (in no executor).
    state_pub : the rclpy publisher of PlatformState.
    """

    def __init__(self, robot: Any, setpoint_sub: Any, state_pub: Any) -> None:
        super().__init__(robot, setpoint_sub, False, 0)
        self.efforts = _Efforts()
        self._efforts_ref = ctypes.byref(self.efforts)
        self._effort = np.ctypeslib.as_array(self.efforts.effort)[: robot.m]
        self._joint_pub: int | None = None
        self._joint_arrays = [np.zeros(robot.m) for _ in range(3)]
        self._pub = state_pub.handle.pointer
        self.command = _Command()
        self._command_ref = ctypes.byref(self.command)
        self._forces = np.ctypeslib.as_array(self.command.forces)[: robot.m]
        self._intact = np.zeros(robot.m, dtype=np.uint8)
        self._applied = np.zeros(robot.m)
        self._platform = _Platform()
        self._platform.intact = self._intact.ctypes.data
        self._platform.applied = self._applied.ctypes.data
        self._platform_ref = ctypes.byref(self._platform)
        self._arrays = {
            name: np.ctypeslib.as_array(getattr(self._platform, name))
            for name, _ in _PLATFORM_ARRAYS
        }

    def take_setpoints(self) -> NDArray[np.float64] | None:
        """Take every waiting setpoint: the forces [N] (a copy) of the valid one that
        answers the newest state, if it answers a state no older than the one kept before,
        else None. Set ``command.min_stamp_ns`` first: answers to states stamped before
        it are dropped as ``stale``. ``command`` has its method, state stamp and the counts
        (``older``: answers to older states than the kept one's); :meth:`rejection` says
        why setpoints were dropped.

        # called from the 1 kHz stepping thread
        """
        code = self._fast.cdpr_io_take_setpoints(self._io, self._sub, self._command_ref)
        if code:
            raise self._fail(code, "take WinchSetpoint")
        c = self.command
        return None if c.taken == c.rejected + c.older + c.stale else self._forces.copy()

    def set_joint_states(self, names: tuple[str, ...], joint_pub: Any) -> None:
        """Cell interface: the joint names of the published JointStates (cable order) and
        their rclpy publisher (it must outlive this object). With it, the watched
        subscription of the constructor is the effort array's (:meth:`take_efforts`)."""
        if len(names) != self._robot.m:
            raise ValueError(f"need {self._robot.m} joint names, got {len(names)}")
        raw = (ctypes.c_char_p * len(names))(*(n.encode() for n in names))
        if not self._lib.cdpr_io_set_joint_names(self._io, raw):
            raise MemoryError("cdpr_io_set_joint_names failed")
        self._joint_pub = joint_pub.handle.pointer

    def publish_joints(
        self,
        stamp_ns: int,
        position: NDArray[np.float64],
        velocity: NDArray[np.float64],
        effort: NDArray[np.float64],
    ) -> None:
        """Publish one JointState (m positions [rad], velocities [rad/s], efforts).

        # called from the 1 kHz stepping thread
        """
        bufs = self._joint_arrays
        for buf, values in zip(bufs, (position, velocity, effort), strict=True):
            buf[:] = values
        code = self._lib.cdpr_io_publish_joints(
            self._io, self._joint_pub, stamp_ns, *(b.ctypes.data for b in bufs)
        )
        if code:
            raise self._fail(code, "publish JointState")

    def take_efforts(self) -> NDArray[np.float64] | None:
        """Take every waiting effort array: a copy of the last valid one (m finite
        entries), or None; ``efforts`` has the counts, :meth:`effort_rejection` the reason.

        # called from the 1 kHz stepping thread
        """
        code = self._fast.cdpr_io_take_efforts(self._io, self._sub, self._efforts_ref)
        if code:
            raise self._fail(code, "take effort array")
        return self._effort.copy() if self.efforts.kept else None

    def effort_rejection(self) -> tuple[str, str]:
        """(why, kind) of the last rejected effort array, in _on_efforts' words."""
        e = self.efforts
        if e.error == 1:
            return f"{e.error_size} efforts for {self._robot.m} cables", "size"
        values = list(e.error_value[: min(e.error_size, MAX_CABLES)])
        return f"NaN/Inf effort {values}", "nan"

    def rejection(self) -> str:
        """Why the last rejected setpoint was rejected (the sim's own wording)."""
        c = self.command
        if c.error == 1:
            return f"{c.error_size} forces for {self._robot.m} cables"
        return "NaN/Inf force"

    def publish_state(
        self,
        stamp_ns: int,
        step: int,
        intact: NDArray[np.bool_],
        applied: NDArray[np.float64],
        command_age: float,
        drive_state: int,
        **arrays: Any,
    ) -> None:
        """Publish one PlatformState; ``arrays``: r, q, v, omega, a, omega_dot, rpy,
        rpy_rate (the values of cdpr_sim_node.node.fill_state_msg); command_age [s] and
        drive_state as in PlatformState.msg.

        # called from the 1 kHz stepping thread
        """
        for name, value in arrays.items():
            self._arrays[name][:] = value
        self._intact[:] = intact
        self._applied[:] = applied
        self._platform.stamp_ns = stamp_ns
        self._platform.step = step
        self._platform.command_age = command_age
        self._platform.drive_state = drive_state
        code = self._lib.cdpr_io_publish_state(self._io, self._pub, self._platform_ref)
        if code:
            raise self._fail(code, "publish PlatformState")
