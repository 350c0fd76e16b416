"""The sim node's parameters as one table (declared with descriptors and units by the
node), the immutable snapshot its stepping thread reads, and their validation.

Plain Python: callable without rclpy (a params-file linter, the tests).
"""

from __future__ import annotations

import array
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cdpr_core.cell_plant import CellParams, delay_steps
from cdpr_core.dynamics import initial_state
from cdpr_core.errors import CdprError
from cdpr_core.robot import RobotModel, load_robot, resolve_robot_file
from cdpr_ros_common.realtime import check_cpus
from cdpr_ros_common.ros_params import ParamSpec, check_value

__all__ = [
    "FAULT_REACTIONS",
    "INTERFACES",
    "PARAMS",
    "Params",
    "check_params",
    "default_pose",
    "load",
]

FloatArray = NDArray[np.float64]
FAULT_REACTIONS = ("brake", "min_tension", "hold_last")
INTERFACES = ("platform_state", "cell", "both")


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "robot_file",
        "string",
        "",
        "Robot YAML [path]: absolute, relative to cwd/share/repo, or a name in config/robots; "
        "empty: the package's paper_r2_frame.yaml",
        unit="",
        read_only=True,
    ),
    ParamSpec(
        "initial_pose",
        "double_array",
        None,
        "Initial pose x0 [m, rad]: [x, y] | [x, y, theta] | [x, y, z, roll, pitch, yaw]; "
        "unset or [] = centre of the robot's workspace box, zero orientation",
        unit="",
        read_only=True,
    ),
    ParamSpec(
        "initial_velocity",
        "double_array",
        None,
        "Initial pose rate [m/s, rad/s] (RPY rates for dof 6); unset or [] = at rest",
        unit="",
        read_only=True,
    ),
    ParamSpec(
        "step_size",
        "double",
        0.001,
        "Integration step dt [s] (paper section 4.1: 1 ms)",
        unit="",
        low=1e-5,
        high=0.01,
        read_only=True,
    ),
    ParamSpec(
        "realtime_factor",
        "double",
        1.0,
        "Simulated seconds per wall-clock second [-]; 1.0 = real time",
        unit="",
        low=0.01,
        high=100.0,
    ),
    ParamSpec(
        "break_time",
        "double",
        -1.0,
        "Scheduled break of cable break_cable at this motion time [s] (from the release of "
        "the hold); fires once; negative = never",
        unit="",
        low=-1.0e9,
        high=1.0e9,
    ),
    ParamSpec(
        "break_cable",
        "int",
        1,
        "Zero-based index of the cable of the scheduled break [-]",
        unit="",
        low=0,
        high=65535,
    ),
    ParamSpec(
        "publish_every",
        "int",
        1,
        "Publish the platform state every this many steps [-]",
        unit="",
        low=1,
        high=10000,
    ),
    ParamSpec(
        "max_duration",
        "double",
        0.0,
        "Stop the node after this much simulated motion time (after the hold) [s]; 0 = run forever",
        unit="",
        low=0.0,
        high=1.0e9,
    ),
    ParamSpec(
        "hold_timeout",
        "double",
        0.0,
        "Give up (exit code 3) if no controller setpoint came within this many "
        "steps' worth of time [s]; 0 = wait forever",
        unit="",
        low=0.0,
        high=1.0e9,
        read_only=True,
    ),
    ParamSpec(
        "hold_until_first_setpoint",
        "bool",
        True,
        "Hold the platform fixed until the first valid setpoint that is not a safe hold "
        "(true) or hang it in f_min "
        "of the intact cables (false) [-]",
        unit="",
        read_only=True,
    ),
    ParamSpec(
        "wait_for_subscribers",
        "int",
        0,
        "Keep holding until this many subscribers (controller, recorder, ...) are matched on "
        "the platform state topic, so none of them misses the start of the motion [-]",
        unit="",
        low=0,
        high=100,
        read_only=True,
    ),
    ParamSpec(
        "lockstep_timeout",
        "double",
        0.0,
        "Lockstep with the controller: after publishing a state, wait up to this long for "
        "the setpoint computed from it before the next step (as Gazebo/PX4 SITL lockstep; "
        "the sim then runs at most real time and a late controller cannot destabilise it) "
        "[s]; 0 = free-running real time",
        unit="",
        low=0.0,
        high=10.0,
        read_only=True,
    ),
    ParamSpec(
        "max_command_age",
        "double",
        0.02,
        "A setpoint is applied only while the state it was computed from is at most this "
        "much simulated time older than the state the step starts from; older ones are "
        "counted as stale and never applied, and a held setpoint that ages beyond it trips "
        "the drive watchdog [s]",
        unit="",
        low=0.0,
        high=10.0,
        low_open=True,
    ),
    ParamSpec(
        "command_timeout",
        "double",
        0.025,
        "Drive watchdog: no fresh setpoint for this long (wall clock, stretched by "
        "1/realtime_factor below real time) -> fault_reaction until fresh setpoints return; "
        "a lockstep wait ends at this deadline [s]",
        unit="",
        low=0.0,
        high=10.0,
        low_open=True,
    ),
    ParamSpec(
        "fault_reaction",
        "string",
        "brake",
        "What the drives do when the watchdog trips: 'brake' (drums locked, cable lengths "
        "frozen: the platform is held where it is), 'min_tension' (f_min on the intact "
        "cables), 'hold_last' (keep applying the last setpoint) [-]",
        unit="",
        choices=FAULT_REACTIONS,
    ),
    ParamSpec(
        "fifo_priority",
        "int",
        0,
        "SCHED_FIFO priority of the stepping thread (0: normal scheduling; needs rtprio "
        "rights, falls back with a warning) [-]",
        unit="",
        low=0,
        high=99,
        read_only=True,
    ),
    ParamSpec(
        "cpu_affinity",
        "int_array",
        None,
        "CPUs of the node's threads (stepping thread, executor, middleware); unset: all CPUs [-]",
        unit="",
        read_only=True,
        check=check_cpus,
    ),
    ParamSpec(
        "cpu_latency_limit",
        "double",
        -1.0,
        "CPU wake-up latency the node requests while it runs (the kernel's PM QoS, "
        "/dev/cpu_dma_latency): the stepping thread's sleeps end on time; 0: idle CPUs poll "
        "(costs power, system-wide); < 0: leave the system's setting [s]",
        unit="s",
        low=-1.0,
        high=1.0,
        read_only=True,
    ),
    ParamSpec(
        "rt_io",
        "string",
        "auto",
        "How the stepping thread gets setpoints and publishes states: 'compiled' (the force "
        "node's csrc/rt_io.c on the rcl handles: it takes the newest setpoint itself each "
        "step, no 2 kHz Python callback), 'rclpy' (message objects, a subscription "
        "callback), 'auto' (compiled when built) [-]",
        unit="",
        choices=("auto", "compiled", "rclpy"),
        read_only=True,
    ),
    ParamSpec(
        "frame_id",
        "string",
        "base",
        "header.frame_id of published messages, the base frame B [-]",
        unit="",
        read_only=True,
    ),
    ParamSpec(
        "goal_pose",
        "double_array",
        None,
        "Goal the run is judged by (the outcome on /diagnostics and in the final log line; "
        "set it to the force node's goal_pose) [m, rad]: the initial_pose format; unset or "
        "[] = centre of the robot's workspace box, as the force node's default",
        unit="",
        read_only=True,
    ),
    ParamSpec(
        "goal_tolerance",
        "double",
        0.01,
        "The goal counts as reached while the platform's position is within this distance "
        "of goal_pose's position [m]",
        unit="",
        low=0.0,
        high=1.0e3,
        low_open=True,
    ),
    ParamSpec(
        "interface",
        "string",
        "platform_state",
        "What the sim talks: 'platform_state' (PlatformState out, WinchSetpoint forces in, "
        "applied at once), 'cell' (a ros2_control winch cell: sensor_msgs/JointState on "
        "/joint_states every step, Float64MultiArray joint efforts in on "
        "/winch_effort_controller/commands through the drive model; PlatformState and "
        "CableBreak still published as ground truth), 'both' (platform_state plus "
        "/joint_states); cell and both need the robot's 'winches' section [-]",
        unit="",
        choices=INTERFACES,
        read_only=True,
    ),
    ParamSpec(
        "drive_time_constant",
        "double",
        0.002,
        "Cell drives: time constant T of the first-order lag of the produced cable tension "
        "behind the commanded one (2 ms: a ~1 kHz current loop plus the drive train's "
        "compliance); 0 = no lag [s]",
        unit="",
        low=0.0,
        high=1.0,
        read_only=True,
    ),
    ParamSpec(
        "drive_force_rate_limit",
        "double",
        1.0e5,
        "Cell drives: limit of the tension's rate of change (1e5 N/s = 100 N per ms: binds "
        "only on steps larger than the lag asks for, 25 kN/s for 50 N at T = 2 ms) [N/s]",
        unit="",
        low=0.0,
        high=1.0e9,
        low_open=True,
        read_only=True,
    ),
    ParamSpec(
        "drum_velocity_limit",
        "double",
        100.0,
        "Cell drives: speed limit of a drum; an unloaded drum after a break runs away up to "
        "it (100 rad/s ~ 950 rpm, a small servo's rated speed) [rad/s]",
        unit="",
        low=0.0,
        high=1.0e5,
        low_open=True,
        read_only=True,
    ),
    ParamSpec(
        "drum_inertia",
        "double",
        1.0e-4,
        "Cell drives: inertia I of drum and rotor; after a break I q_ddot = tau, the last "
        "drive torque (1e-4: a 0.03 m aluminium drum and a ~100 W rotor) [kg m^2]",
        unit="",
        low=0.0,
        high=100.0,
        low_open=True,
        read_only=True,
    ),
    ParamSpec(
        "tension_noise",
        "double",
        0.5,
        "Cell sensors: standard deviation of the Gaussian noise on the measured tension, "
        "reported as effort in the joint's unit (0.5 N: a drive's torque estimate or a "
        "small load cell on a 5-50 N cable) [N]",
        unit="",
        low=0.0,
        high=1.0e4,
        read_only=True,
    ),
    ParamSpec(
        "encoder_resolution",
        "double",
        2.0 * math.pi / 2**16,
        "Cell sensors: quantum of the measured joint position (2 pi / 2**16: a 16-bit "
        "encoder, 2.9 um of cable on a 0.03 m drum); 0 = not quantised [rad]",
        unit="",
        low=0.0,
        high=1.0,
        read_only=True,
    ),
    ParamSpec(
        "velocity_noise",
        "double",
        0.01,
        "Cell sensors: standard deviation of the Gaussian noise on the measured joint "
        "velocity (0.01 rad/s: a filtered derivative of a 16-bit encoder) [rad/s]",
        unit="",
        low=0.0,
        high=1.0e3,
        read_only=True,
    ),
    ParamSpec(
        "sensor_delay",
        "double",
        0.001,
        "Cell sensors: the joint state published at a step holds the values measured this "
        "long before, stamped now; rounded to whole steps (1 ms: one EtherCAT cycle) [s]",
        unit="",
        low=0.0,
        high=1.0,
        read_only=True,
    ),
    ParamSpec(
        "noise_seed",
        "int",
        0,
        "Cell sensors: seed of the noise generator, for reproducible runs; -1 = fresh "
        "entropy each run [-]",
        unit="",
        low=-1,
        high=2**31 - 1,
        read_only=True,
    ),
)
_SPECS = {s.name: s for s in PARAMS}


@dataclass(frozen=True)
class Params:
    """Validated parameter values the stepping thread reads (swapped in whole)."""

    robot_file: str
    initial_pose: tuple[float, ...]
    initial_velocity: tuple[float, ...]
    step_size: float
    realtime_factor: float
    break_time: float
    break_cable: int
    publish_every: int
    max_duration: float
    hold_timeout: float
    hold_until_first_setpoint: bool
    wait_for_subscribers: int
    lockstep_timeout: float
    max_command_age: float
    command_timeout: float
    fault_reaction: str
    fifo_priority: int
    cpu_affinity: tuple[int, ...] | None
    cpu_latency_limit: float
    rt_io: str
    frame_id: str
    goal_pose: tuple[float, ...]
    goal_tolerance: float
    interface: str
    drive_time_constant: float
    drive_force_rate_limit: float
    drum_velocity_limit: float
    drum_inertia: float
    tension_noise: float
    encoder_resolution: float
    velocity_noise: float
    sensor_delay: float
    noise_seed: int

    def cell_params(self) -> CellParams:
        """The drive and sensor model of ``interface: cell`` / ``both``."""
        return CellParams(
            drive_time_constant=self.drive_time_constant,
            drive_force_rate_limit=self.drive_force_rate_limit,
            drum_velocity_limit=self.drum_velocity_limit,
            drum_inertia=self.drum_inertia,
            tension_noise=self.tension_noise,
            encoder_resolution=self.encoder_resolution,
            velocity_noise=self.velocity_noise,
            delay_steps=delay_steps(self.sensor_delay, self.step_size),
            seed=None if self.noise_seed < 0 else self.noise_seed,
        )

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> Params:
        return cls(
            **{
                k: (tuple(v) if isinstance(v, list | tuple | array.array) else v)
                for k, v in values.items()
            }
        )


def default_pose(robot: RobotModel) -> FloatArray:
    """Centre of the robot's workspace box (else of its base anchors), zero orientation."""
    centre = robot.workspace.mean(axis=1) if robot.workspace is not None else robot.b.mean(axis=0)
    x = np.zeros(robot.pose_size)
    x[: centre.size] = centre
    return x


def _check_vector(value: Any, robot: RobotModel, what: str, pose: bool) -> str | None:
    if value is None or len(value) == 0:
        return None
    arr = np.asarray(value, dtype=float)
    if arr.shape != (robot.pose_size,):
        return (
            f"{what} has {arr.size} entries; robot {robot.name} (dof {robot.dof}) "
            f"needs {robot.pose_size}"
        )
    if not np.all(np.isfinite(arr)):
        return f"{what} contains NaN or Inf: {list(arr)}"
    if pose:
        try:
            initial_state(robot, arr)
        except CdprError as err:
            return f"{what} {list(arr)} is not a valid pose: {err}"
    return None


def check_params(values: Mapping[str, Any], robot: RobotModel | None) -> str | None:
    """Reason why these parameter values are invalid, or None. Checks only the given keys.

    Ranges come from the spec table (rclpy enforces them too; this keeps the check complete
    for callers without rclpy, e.g. a params-file linter);
    array sizes and the cable index are checked against ``robot`` when it is known.
    """
    for name, value in values.items():
        spec = _SPECS.get(name)
        if spec is None:
            return f"unknown parameter '{name}'"
        if reason := check_value(spec, value):
            return reason
    if robot is None:
        return None
    for name, pose in (("initial_pose", True), ("initial_velocity", False), ("goal_pose", False)):
        if name in values and (reason := _check_vector(values[name], robot, name, pose)):
            return reason
    if "break_cable" in values and not 0 <= values["break_cable"] < robot.m:
        return (
            f"break_cable = {values['break_cable']} is unknown: robot {robot.name} has "
            f"cables 0 .. {robot.m - 1}"
        )
    if values.get("interface", "platform_state") != "platform_state" and robot.winches is None:
        where = resolve_robot_file(values["robot_file"]) if "robot_file" in values else robot.name
        return (
            f"interface '{values['interface']}' needs the robot's joints: the robot file "
            f"{where} has no 'winches' section"
        )
    return None


def load(value: str) -> RobotModel:
    return load_robot(resolve_robot_file(value))
