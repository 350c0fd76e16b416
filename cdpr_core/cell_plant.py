"""A winch cell as ros2_control sees it: effort-commanded drives and joint-state sensors.

Plain numpy, no ROS: the simulator node adapts it (``interface: cell``) and an offline loop
can couple it with :mod:`cdpr_core.dynamics` the same way::

    f = cell.drive(tensions_from_efforts(winches, efforts), dt)   # what the drives pull
    state = euler_cromer_step(robot, state, f, dt)                 # eq. 4
    sample = cell.sense(robot, state, dt)                           # what /joint_states says

Drive (per cable, commanded tension f_c >= 0 [N], produced tension f [N]): a first-order
lag with time constant T [s] and a force-rate limit r [N/s]::

    f_lag = f_c + (f - f_c) exp(-dt / T)        (the exact step of T df/dt = f_c - f)
    f    <- max(0, f + clip(f_lag - f, -r dt, r dt))

Drum (joint q [rad] of winch i, :class:`cdpr_core.robot.Winch`): while the cable is intact
the drum follows it, q = joint_from_cable_length(l) and q_dot = sign l_dot / length_per_rad
with l_dot = J(x) x_dot (the drive's torque loop is taken to compensate the drum inertia).
After a break the unloaded drum runs away under the drive torque tau = -sign f
length_per_rad [N m] (the torque that held tension f, whatever the joint's effort unit):
I q_ddot = tau, |q_dot| <= v_max (the drive's speed limit), integrated semi-implicitly. A
drive that held tension reels in: l_ddot = sign length_per_rad q_ddot = -f length_per_rad^2
/ I < 0. With the drums locked (a brake) q_dot = 0.

Sensors: effort = effort_from_tension(f_acting + n_f) (n_f ~ N(0, tension_noise^2) [N];
f_acting = 0 on a broken cable: a drum-torque drive infers the cable load from its torque
and the drum's acceleration, and a free drum carries none), position quantised to the
encoder resolution (round to the nearest count), velocity + N(0, velocity_noise^2). A delay
of d whole steps: the sample emitted at step k holds the values of step k - d.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cdpr_core.dynamics import SimState
from cdpr_core.errors import InputError
from cdpr_core.forward_kinematics import _lengths_and_jacobian
from cdpr_core.robot import RobotModel, Winch, effort_from_tension, tension_from_effort

__all__ = [
    "CellParams",
    "JointSample",
    "WinchCell",
    "delay_steps",
    "drive_step",
    "efforts_from_tensions",
    "runaway_step",
    "tensions_from_efforts",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class CellParams:
    """Drive and sensor model of a small lab winch (the defaults; SI units).

    Attributes
    ----------
    drive_time_constant : float
        T [s] of the tension lag; 0: the drive produces the command at once. 2 ms: a
        current loop of ~1 kHz bandwidth plus the drive train's compliance.
    drive_force_rate_limit : float
        r [N/s]; inf: none. 1e5 N/s: 100 N in 1 ms, above what the lag alone asks for a
        50 N step (25 kN/s at T = 2 ms), so it binds only on large steps.
    drum_velocity_limit : float
        v_max [rad/s] of a runaway drum; 100 rad/s ~ 950 rpm, a small servo's rated speed.
    drum_inertia : float
        I [kg m^2] of drum and rotor; 1e-4: a 0.03 m aluminium drum plus a ~100 W rotor.
    tension_noise : float
        Standard deviation of the measured tension [N]; 0.5 N: a drive's torque estimate
        or a cheap load cell on a 5-50 N cable.
    encoder_resolution : float
        Position quantum [rad]; 2 pi / 2**16: a 16-bit encoder; 0: none.
    velocity_noise : float
        Standard deviation of the measured velocity [rad/s]; 0.01: a differentiated
        16-bit encoder, filtered.
    delay_steps : int
        Sensor delay in whole steps (see :func:`delay_steps`); 1 ms at 1 kHz: one
        EtherCAT cycle.
    seed : int | None
        Seed of the noise generator (None: fresh entropy).
    """

    drive_time_constant: float = 0.002
    drive_force_rate_limit: float = 1e5
    drum_velocity_limit: float = 100.0
    drum_inertia: float = 1e-4
    tension_noise: float = 0.5
    encoder_resolution: float = 2.0 * math.pi / 2**16
    velocity_noise: float = 0.01
    delay_steps: int = 1
    seed: int | None = 0

    def __post_init__(self) -> None:
        checks = (
            ("drive_time_constant", self.drive_time_constant >= 0.0),
            ("drive_force_rate_limit", self.drive_force_rate_limit > 0.0),
            ("drum_velocity_limit", self.drum_velocity_limit > 0.0),
            ("drum_inertia", self.drum_inertia > 0.0),
            ("tension_noise", self.tension_noise >= 0.0),
            ("encoder_resolution", self.encoder_resolution >= 0.0),
            ("velocity_noise", self.velocity_noise >= 0.0),
        )
        for name, ok in checks:
            value = getattr(self, name)
            if not ok or math.isnan(value) or (math.isinf(value) and "rate" not in name):
                raise InputError(f"{name} = {value} is out of range")
        if self.delay_steps < 0:
            raise InputError(f"delay_steps = {self.delay_steps} must be >= 0")


@dataclass(frozen=True)
class JointSample:
    """One /joint_states sample in cable order: position [rad], velocity [rad/s], effort
    [the joint's unit: N m for drum_torque, N for load_cell]."""

    position: FloatArray
    velocity: FloatArray
    effort: FloatArray


def delay_steps(delay: float, dt: float) -> int:
    """A sensor delay [s] in whole steps of dt [s] (rounded to the nearest).

    >>> delay_steps(0.001, 0.001), delay_steps(0.0026, 0.001), delay_steps(0.0, 0.001)
    (1, 3, 0)
    """
    if not (math.isfinite(delay) and delay >= 0.0 and math.isfinite(dt) and dt > 0.0):
        raise InputError(f"sensor delay {delay} s / step {dt} s out of range")
    return round(delay / dt)


def tensions_from_efforts(winches: Sequence[Winch] | None, efforts: ArrayLike) -> FloatArray:
    """Commanded tensions [N] of a joint effort array in cable order
    (:func:`cdpr_core.robot.tension_from_effort`); without winches the efforts are forces."""
    e = np.asarray(efforts, dtype=float)
    if winches is None:
        return e.copy()
    return np.array([tension_from_effort(w, float(v)) for w, v in zip(winches, e, strict=True)])


def efforts_from_tensions(winches: Sequence[Winch] | None, tensions: ArrayLike) -> FloatArray:
    """The inverse of :func:`tensions_from_efforts` (the joint's effort unit)."""
    f = np.asarray(tensions, dtype=float)
    if winches is None:
        return f.copy()
    return np.array([effort_from_tension(w, float(v)) for w, v in zip(winches, f, strict=True)])


def drive_step(
    tension: FloatArray, command: ArrayLike, dt: float, time_constant: float, rate_limit: float
) -> FloatArray:
    """One step of dt [s] of the drives' produced tension [N] towards ``command`` [N].

    Exact step of the lag T df/dt = f_c - f (f_c clipped to >= 0, NaN -> 0), then the
    change limited to rate_limit dt, then f >= 0. T = 0: no lag.

    >>> drive_step(np.array([0.0]), [10.0], 0.001, 0.001, 1e9).round(4)  # 1 - e^-1
    array([6.3212])
    >>> drive_step(np.array([0.0]), [10.0], 0.001, 0.0, 2000.0)  # 2 N per ms
    array([2.])
    """
    fc = np.asarray(command, dtype=float)
    fc = np.where(np.isfinite(fc) & (fc > 0.0), fc, 0.0)  # (np.nan_to_num: 3x slower)
    decay = math.exp(-dt / time_constant) if time_constant > 0.0 else 0.0
    change = (fc - tension) * (1.0 - decay)
    if math.isfinite(rate_limit):
        step = rate_limit * dt
        change = np.minimum(np.maximum(change, -step), step)
    return np.maximum(tension + change, 0.0)


def runaway_step(
    q: float, q_dot: float, torque: float, dt: float, inertia: float, velocity_limit: float
) -> tuple[float, float]:
    """One semi-implicit step of an unloaded drum: I q_ddot = tau, |q_dot| <= v_max.

    >>> runaway_step(0.0, 0.0, 0.01, 0.001, 1e-4, 100.0)
    (0.0001, 0.1)
    """
    v = q_dot + torque / inertia * dt
    v = min(max(v, -velocity_limit), velocity_limit)
    return q + v * dt, v


class WinchCell:
    """The m drives and sensors of a robot with a ``winches`` section (see the module).

    Parameters
    ----------
    robot : RobotModel
        Must have ``winches``.
    params : CellParams
    initial_tension : (m,) array_like
        The tension the drives hold at the start [N] (the sim's hold tension, f_min: a
        controller never sees a slack cable that is not).
    state : SimState
        The platform's initial state (the drums start on its cable lengths).
    """

    def __init__(
        self, robot: RobotModel, params: CellParams, initial_tension: ArrayLike, state: SimState
    ) -> None:
        if robot.winches is None:
            raise InputError(f"robot {robot.name} has no 'winches' section: no joints to model")
        self.winches = robot.winches
        self.params = params
        m = robot.m
        f0 = np.asarray(initial_tension, dtype=float)
        if f0.shape != (m,) or not np.all(np.isfinite(f0)) or np.any(f0 < 0.0):
            raise InputError(f"initial tension must be {m} finite values >= 0 N, got {f0}")
        self.tension = f0.copy()  # produced by the drives [N]
        self._r = np.array([w.length_per_rad for w in self.winches])
        self._sign = np.array([float(w.sign) for w in self.winches])
        self._l0 = np.array([w.length_at_zero for w in self.winches])
        load_cell = np.array([w.tension_source == "load_cell" for w in self.winches])
        # effort_from_tension, vectorised: load_cell -> f, drum_torque -> -sign f r
        self._effort_per_n = np.where(load_cell, 1.0, -self._sign * self._r)
        self._q_per_m = self._sign / self._r  # joint_from_cable_length: q = sign (l - l_0) / r
        self.q, self.q_dot = self._follow(robot, state)
        self.runaway = np.zeros(m, dtype=bool)
        self._rng = np.random.default_rng(params.seed)
        truth = (self.q.copy(), self.q_dot.copy(), self._acting(state.intact))
        self._ring: deque[tuple[FloatArray, FloatArray, FloatArray]] = deque(
            [truth] * (params.delay_steps + 1), maxlen=params.delay_steps + 1
        )

    # ------------------------------------------------------------------ drives

    def drive(self, command: ArrayLike, dt: float) -> FloatArray:
        """Advance the drives by dt [s] towards the commanded tensions [N]; returns the
        produced tensions [N] (a copy: pass them to the plant)."""
        p = self.params
        self.tension = drive_step(
            self.tension, command, dt, p.drive_time_constant, p.drive_force_rate_limit
        )
        return self.tension.copy()

    def set_tension(self, tension: ArrayLike) -> None:
        """Set the produced tensions [N] directly (a plant without the drive model)."""
        self.tension = np.maximum(np.nan_to_num(np.asarray(tension, dtype=float)), 0.0)

    def drum_torque(self) -> FloatArray:
        """tau_i = -sign_i f_i length_per_rad_i [N m]: the drives' torques (any effort unit)."""
        return -self._sign * self.tension * self._r

    # ------------------------------------------------------------------ drums, sensors

    def _follow(self, robot: RobotModel, state: SimState) -> tuple[FloatArray, FloatArray]:
        lengths, jac = _lengths_and_jacobian(robot, state.x, 1e-9)  # one pass, eq. 1-3
        rates = jac @ state.x_dot
        return self._q_per_m * (lengths - self._l0), self._q_per_m * rates

    def _acting(self, intact: BoolArray) -> FloatArray:
        return np.where(intact, self.tension, 0.0)

    def sense(
        self, robot: RobotModel, state: SimState, dt: float, locked: bool = False
    ) -> JointSample:
        """Move the drums to ``state`` (the platform after a step of dt [s]; a broken
        cable's drum runs away, locked drums stand) and return the delayed, noisy sample."""
        q, q_dot = self._follow(robot, state)
        if not state.intact.all():
            broken = ~state.intact
            p = self.params
            torque = self.drum_torque()
            self.runaway |= broken  # from the drum's motion just before the break on
            for i in np.flatnonzero(broken):
                if locked:
                    q[i], q_dot[i] = self.q[i], 0.0
                else:
                    q[i], q_dot[i] = runaway_step(
                        float(self.q[i]), float(self.q_dot[i]), float(torque[i]), dt,
                        p.drum_inertia, p.drum_velocity_limit,
                    )  # fmt: skip
        self.q, self.q_dot = q, q_dot
        self._ring.append((q, q_dot, self._acting(state.intact)))
        return self._emit(*self._ring[0])

    def _emit(self, q: FloatArray, q_dot: FloatArray, f: FloatArray) -> JointSample:
        p, m = self.params, q.size
        res = p.encoder_resolution
        pos = np.round(q / res) * res if res > 0.0 else q.copy()
        noise = self._rng.standard_normal(2 * m)  # one draw for both: half the call cost
        vel = q_dot + p.velocity_noise * noise[:m]
        f_meas = f + p.tension_noise * noise[m:]
        return JointSample(pos, vel, f_meas * self._effort_per_n)

    def lengths_of(self, position: ArrayLike) -> FloatArray:
        """Cable lengths [m] of joint positions [rad] (robot.cable_length_from_joint)."""
        return self._l0 + self._sign * self._r * np.asarray(position, dtype=float)
