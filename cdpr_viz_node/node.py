"""ROS 2 node ``cdpr_viz_node``: shows the robot in RViz or Foxglove's 3D panel.

At ``rate`` (30 Hz) it publishes ``MARKERS`` (visualization_msgs/MarkerArray, in the frame
of the platform state's header, ``base`` by default): the frame (workspace box or the base
anchors' outline), the pulleys, each cable coloured by its tension relative to
[f_min, f_max] (green to red, :func:`cdpr_viz_node.markers.tension_rgba`), a broken cable
grey and dashed, the platform, the goal, and the desired vs achieved wrench's force as
arrows; and ``PLATFORM_POSE`` (geometry_msgs/PoseStamped), the platform pose both tools can
place. Cable markers carry the stamp of the setpoint whose forces they show, the others the
state's.

It reads ``STATE`` and ``SETPOINT`` best effort (``REALTIME_QOS``), so it can never slow
down their real-time writers, and without executor callbacks: subscriptions no executor
sees, whose last sample (at most 16 queued) each display tick takes and deserialises. A Python
callback per 2 kHz setpoint would cost the CPU the sim and the recorder share.
"""

from __future__ import annotations

import signal
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import Point, PoseStamped
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from cdpr_core.errors import CdprError, ConfigError
from cdpr_core.robot import RobotModel, load_robot, resolve_robot_file
from cdpr_msgs.msg import PlatformState, WinchSetpoint
from cdpr_ros_common.realtime import check_cpus, pin_process
from cdpr_ros_common.ros_params import ParamSpec, check_value
from cdpr_ros_common.rt_io import executor_free_subscription
from cdpr_ros_common.topics import MARKERS, PLATFORM_POSE, REALTIME_QOS, SETPOINT, STATE

from .markers import BROKEN_RGBA, anchor_points, pose_vector, tension_rgba, to_3d

__all__ = ["VIZ_PARAMS", "VizNode", "main"]

VIZ_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("robot_file", "string", "", "Robot YAML (as the sim's and force node's robot_file)"
              " [path]; empty: the package's paper_r2_frame.yaml", unit="", read_only=True),
    ParamSpec("goal_pose", "double_array", None, "Goal drawn (set it to the force node's "
              "goal_pose) [m, rad]; unset or [] = centre of the robot's workspace box",
              unit="", read_only=True),
    ParamSpec("f_min", "double", 0.0, "Tension drawn green [N]; 0 = the robot file's",
              unit="", low=0.0, high=1.0e6),
    ParamSpec("f_max", "double", 0.0, "Tension drawn red [N]; 0 = the robot file's",
              unit="", low=0.0, high=1.0e6),
    ParamSpec("rate", "double", 30.0, "Display rate of the markers and the pose [Hz]",
              unit="", low=0.1, high=200.0, read_only=True),
    ParamSpec("wrench_scale", "double", 0.005, "Length of the wrench arrows per newton [m/N]",
              unit="", low=0.0, high=10.0),
    ParamSpec("cpu_affinity", "int_array", None, "CPUs of the node's threads; unset: all "
              "CPUs [-]", unit="", read_only=True, check=check_cpus),
)  # fmt: skip

_CABLE_WIDTH = 0.006  # m
_DASHES = 12  # segments of a broken cable's dashed line


def _rgba(c: tuple[float, float, float, float]) -> ColorRGBA:
    return ColorRGBA(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]))


def _points(rows: Any) -> list[Point]:
    return [Point(x=float(r[0]), y=float(r[1]), z=float(r[2])) for r in to_3d(rows)]


class VizNode(Node):
    """Markers and pose of the platform at a display rate (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("cdpr_viz_node", **kwargs)
        values = {}
        for spec in VIZ_PARAMS:
            values[spec.name] = self.declare_parameter(
                spec.name, spec.declared_default(), spec.descriptor()
            ).value
            if values[spec.name] is not None and (why := check_value(spec, values[spec.name])):
                raise ConfigError(why)
        self.robot: RobotModel = load_robot(resolve_robot_file(values["robot_file"]))
        if values["cpu_affinity"] and (why := pin_process(values["cpu_affinity"])):
            self.get_logger().warning(f"cpu_affinity: {why}")
        r = self.robot
        goal = values["goal_pose"]
        centre = r.workspace.mean(axis=1) if r.workspace is not None else r.b.mean(axis=0)
        self.goal = to_3d(np.asarray(goal, dtype=float)[: r.b.shape[1]] if goal else centre)[0]
        self._values = values
        self._state: PlatformState | None = None
        self._setpoint: WinchSetpoint | None = None
        self._subs = [
            (executor_free_subscription(self, t, spec.name, REALTIME_QOS), t)
            for spec, t in ((STATE, PlatformState), (SETPOINT, WinchSetpoint))
        ]
        self._pub_markers = self.create_publisher(MarkerArray, MARKERS.name, MARKERS.qos)
        self._pub_pose = self.create_publisher(PoseStamped, PLATFORM_POSE.name, PLATFORM_POSE.qos)
        self.create_timer(1.0 / values["rate"], self._tick)
        self.get_logger().info(
            f"robot {r.name} ({r.m} cables); markers on {MARKERS.name}, pose on "
            f"{PLATFORM_POSE.name} at {values['rate']} Hz"
        )

    def take(self) -> None:
        """The last queued state and setpoint, if any came: taken serialised, and only the
        last one of each is deserialised (at most 16 are queued)."""
        for k, (sub, msg_type) in enumerate(self._subs):
            last = None
            with sub:
                while (taken := sub.take_message(msg_type, True)) is not None:
                    last = taken[0]
            if last is None:
                continue
            msg = deserialize_message(last, msg_type)
            if k == 0:
                self._state = msg
            else:
                self._setpoint = msg

    def destroy_node(self) -> None:
        for sub, _ in self._subs:
            sub.destroy_when_not_in_use()
        super().destroy_node()

    def limits(self) -> tuple[float, float]:
        """[f_min, f_max] of the colour scale [N]."""
        lo = self.get_parameter("f_min").value or float(self.robot.f_min.min())
        hi = self.get_parameter("f_max").value or float(self.robot.f_max.max())
        return lo, hi

    def _tick(self) -> None:
        self.take()
        state = self._state
        if state is None:
            return
        pose = PoseStamped(header=state.header, pose=state.pose)
        if not pose.header.frame_id:
            pose.header.frame_id = "base"
        self._pub_pose.publish(pose)
        markers = self.markers(state, self._setpoint)
        if markers is not None:
            self._pub_markers.publish(markers)

    def markers(self, state: PlatformState, setpoint: WinchSetpoint | None) -> MarkerArray | None:
        """The MarkerArray of one state and the newest setpoint (None: bad state)."""
        r = self.robot
        p = state.pose.position
        if state.dof != r.dof:
            return None  # another robot's state: draw nothing rather than nonsense
        try:
            x = pose_vector(r, (p.x, p.y, p.z), list(state.rpy))
            base, plat = anchor_points(r, x)
        except (CdprError, ValueError, IndexError):
            return None  # not this robot's state, or NaN: draw nothing rather than nonsense
        header = state.header
        frame = header.frame_id or "base"
        out: list[Marker] = []

        def marker(ns: str, mid: int, kind: int, rgba: tuple, scale: float) -> Marker:
            m = Marker(ns=ns, id=mid, type=kind, action=Marker.ADD)
            m.header.frame_id, m.header.stamp = frame, header.stamp
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = m.scale.z = scale
            m.color = _rgba(rgba)
            out.append(m)
            return m

        outline = base
        if r.workspace is not None and r.workspace.shape[0] == 2:
            (x0, x1), (y0, y1) = r.workspace
            outline = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        m = marker("frame", 0, Marker.LINE_STRIP, (0.6, 0.6, 0.6, 1.0), 0.004)
        m.points = _points(np.vstack([outline, outline[:1]]))
        marker("pulleys", 0, Marker.SPHERE_LIST, (0.2, 0.2, 0.2, 1.0), 0.03).points = _points(base)

        forces, stamp = self._forces(state, setpoint)
        lo, hi = self.limits()
        for i in range(r.m):
            broken = (i < len(state.cable_intact) and not state.cable_intact[i]) or (
                setpoint is not None
                and i < len(setpoint.cable_active)
                and not setpoint.cable_active[i]
            )
            if broken:
                m = marker("cables", i, Marker.LINE_LIST, BROKEN_RGBA, _CABLE_WIDTH / 2)
                s = np.linspace(0.0, 1.0, 2 * _DASHES)[:, None]
                m.points = _points(base[i] + s * (plat[i] - base[i]))
            else:
                f = forces[i] if forces is not None else float("nan")
                rgba = tension_rgba(f, lo, hi) if forces is not None else (0.2, 0.4, 1.0, 1.0)
                m = marker("cables", i, Marker.LINE_LIST, rgba, _CABLE_WIDTH)
                m.points = _points(np.vstack([base[i], plat[i]]))
            if stamp is not None:
                m.header.stamp = stamp
        centre = to_3d(x[: base.shape[1]])[0]
        m = marker("platform", 0, Marker.LINE_STRIP, (0.1, 0.3, 0.9, 1.0), 0.008)
        m.points = _points(np.vstack([plat, plat[:1]]))
        marker("platform", 1, Marker.SPHERE, (0.1, 0.3, 0.9, 1.0), 0.03).pose.position = Point(
            x=centre[0], y=centre[1], z=centre[2]
        )
        g = marker("goal", 0, Marker.SPHERE, (0.0, 0.8, 0.0, 0.5), 0.04)
        g.pose.position = Point(x=self.goal[0], y=self.goal[1], z=self.goal[2])
        if setpoint is not None:
            k = self.get_parameter("wrench_scale").value
            d = r.b.shape[1]  # the force part of the wrench: 2 (planar) or 3 entries
            for mid, (w, rgba) in enumerate(
                ((setpoint.desired_wrench, (1.0, 0.55, 0.0, 1.0)),
                 (setpoint.achieved_wrench, (0.0, 0.8, 0.9, 1.0)))
            ):  # fmt: skip
                if len(w) < d or not np.all(np.isfinite(w[:d])):
                    continue
                a = marker("wrench", mid, Marker.ARROW, rgba, 0.0)
                a.scale.x, a.scale.y, a.scale.z = 0.01, 0.02, 0.03  # shaft, head diameter, length
                a.points = _points(np.vstack([centre[:d], centre[:d] + k * np.asarray(w[:d])]))
        return MarkerArray(markers=out)

    def _forces(self, state: PlatformState, setpoint: WinchSetpoint | None) -> tuple[Any, Any]:
        """The cable forces to colour by: the newest setpoint's (stamp: its header's), else
        the state's applied forces (the state's stamp), else None."""
        m = self.robot.m
        if setpoint is not None and len(setpoint.forces) == m:
            return np.asarray(setpoint.forces, dtype=float), setpoint.header.stamp
        if len(state.applied_forces) == m:
            return np.asarray(state.applied_forces, dtype=float), None
        return None, None


def main(args: list[str] | None = None) -> int:
    """Entry point ``viz_node``: until SIGINT/SIGTERM (exit 0); 2 for a bad configuration."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    node: VizNode | None = None
    code = 0
    try:
        node = VizNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except CdprError as err:
        rclpy.logging.get_logger("cdpr_viz_node").fatal(f"bad configuration: {err}")
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
