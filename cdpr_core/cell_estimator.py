"""A ros2_control cell's joint states -> the force loop's inputs (ROS-free).

A cell reports per winch joint its position q [rad], velocity q_dot [rad/s] and effort
(drum torque tau [N m] or load-cell force [N], :class:`cdpr_core.robot.Winch`). This module

* maps a joint-state message's joints to the robot's cables by name (:class:`JointMap`,
  never by position) and checks the values (:func:`JointMap.decode`);
* turns them into cable lengths rho [m], length rates rho_dot [m/s] and tensions f [N]
  (:class:`WinchArrays`: the winch formulas of :mod:`cdpr_core.robot`, vectorised);
* estimates the pose by forward kinematics over the intact cables (:class:`PoseEstimator`:
  warm start at the last pose, cold start from the seed grid at the first state, after a
  failure or after a break) and the pose rate from the length rates;
* keeps the setpoints the drives were given (:class:`SetpointWindow`): a drive with a
  sensor delay d and a first-order lag tau follows its setpoint only after d + a few tau,
  so a measured tension is compared against the smallest setpoint of that window (a rising
  setpoint is not a slack cable);
* feeds :class:`cdpr_core.break_detector.BreakDetector` (:func:`detector_residuals`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import CdprError, InputError
from .forward_kinematics import (
    FkResult,
    deleted_residuals,
    forward_kinematics,
    forward_kinematics_cold,
    pose_rate,
    seed_grid,
)
from .robot import RobotModel, effort_from_tension, tension_from_effort

__all__ = [
    "MAX_LENGTH",
    "MAX_LENGTH_RATE",
    "MAX_TENSION",
    "FkEstimate",
    "JointMap",
    "PoseEstimator",
    "SetpointWindow",
    "WinchArrays",
    "detector_residuals",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Plausibility bounds of a decoded joint state: beyond them the message is dropped as
# corrupt (a drum does not pay out a kilometre of cable, nor at 1 km/s).
MAX_LENGTH = 1.0e3  # m, |rho|
MAX_LENGTH_RATE = 1.0e3  # m/s, |rho_dot|
MAX_TENSION = 1.0e7  # N, |f|
_CACHE = 16  # name tuples remembered by a JointMap


class WinchArrays:
    """The robot's winch formulas as per-cable arrays: rho = l_0 + g q, rho_dot = g q_dot
    (g = sign * length_per_rad [m/rad]), f = k_f e and e = k_e f (the effort-tension maps
    of :func:`robot.tension_from_effort` / :func:`robot.effort_from_tension`, both linear:
    evaluated once per cable at 1).

    Without a ``winches`` section the joints are the cables: q = rho [m], effort = f [N].
    """

    def __init__(self, robot: RobotModel) -> None:
        ws = robot.winches
        m = robot.m
        if ws is None:
            self.names: tuple[str, ...] = tuple(f"cable_{i}" for i in range(m))
            self.gain, self.l0 = np.ones(m), np.zeros(m)
            self.tension_gain, self.effort_gain = np.ones(m), np.ones(m)
            return
        self.names = tuple(w.joint for w in ws)
        self.gain = np.array([w.sign * w.length_per_rad for w in ws])
        self.l0 = np.array([w.length_at_zero for w in ws])
        self.tension_gain = np.array([tension_from_effort(w, 1.0) for w in ws])
        self.effort_gain = np.array([effort_from_tension(w, 1.0) for w in ws])

    def efforts(self, forces: FloatArray, out: FloatArray | None = None) -> FloatArray:
        """Joint efforts (tau [N m] or f [N]) commanding the cable forces [N].

        # called from the 2 kHz tick
        """
        return np.multiply(forces, self.effort_gain, out=out)


class JointMap:
    """Joint names of a message -> the robot's cables (cached per name tuple).

    >>> from cdpr_core.robot import load_robot, resolve_robot_file
    >>> jm = JointMap(load_robot(resolve_robot_file("paper_r2_frame")))
    >>> jm.order(("winch_1", "winch_0", "winch_2", "winch_3", "winch_4")).tolist()
    [1, 0, 2, 3, 4]
    """

    def __init__(self, robot: RobotModel) -> None:
        self.arrays = WinchArrays(robot)
        self.names = self.arrays.names
        self._index = {name: i for i, name in enumerate(self.names)}
        self._cache: dict[tuple[str, ...], NDArray[np.intp] | str] = {}
        a, m = self.arrays, len(self.names)
        self._raw = np.zeros((3, m))  # positions, velocities, efforts in cable order
        # the MAX_* bounds of |q|, |q_dot|, |e| per cable in joint units (|l_0| counted
        # against the length bound): (3, m)
        with np.errstate(divide="ignore"):
            self.raw_bound = np.vstack([
                (MAX_LENGTH - np.abs(a.l0)) / np.abs(a.gain),
                np.full(m, MAX_LENGTH_RATE) / np.abs(a.gain),
                np.full(m, MAX_TENSION) / np.abs(a.tension_gain),
            ])  # fmt: skip

    def order(self, names: tuple[str, ...]) -> NDArray[np.intp]:
        """perm with message entry perm[i] belonging to cable i; raises InputError (cached
        too) for missing, unknown or repeated joints."""
        hit = self._cache.get(names)
        if hit is None:
            hit = self._order(names)
            if len(self._cache) >= _CACHE:
                self._cache.clear()
            self._cache[names] = hit
        if isinstance(hit, str):
            raise InputError(hit)
        return hit

    def name_error(self, names: tuple[str, ...]) -> str:
        """Why these joint names do not map to the cables ("" when they do)."""
        hit = self._order(names)
        return hit if isinstance(hit, str) else ""

    @staticmethod
    def size_error(k: int, n_position: int, n_velocity: int, n_effort: int) -> str:
        """The reason for arrays whose sizes differ from the names'."""
        return (
            f"{k} joint names but {n_position} positions, {n_velocity} velocities, "
            f"{n_effort} efforts"
        )

    @staticmethod
    def value_error(finite: bool) -> str:
        """The reason for NaN/Inf (finite False) or values beyond the MAX_* bounds."""
        if not finite:
            return "joint state contains NaN or Inf"
        return (
            f"joint state out of bounds (|length| <= {MAX_LENGTH:g} m, |rate| <= "
            f"{MAX_LENGTH_RATE:g} m/s, |tension| <= {MAX_TENSION:g} N)"
        )

    def _order(self, names: tuple[str, ...]) -> NDArray[np.intp] | str:
        seen = [n for n in names if n in self._index]
        unknown = [n for n in names if n not in self._index]
        missing = [n for n in self.names if n not in names]
        if unknown:
            return f"unknown joints {unknown[:4]} (this robot has {list(self.names)})"
        if missing:
            return f"missing joints {missing}"
        if len(seen) != len(set(seen)):
            return f"repeated joint names {list(names)}"
        where = {n: k for k, n in enumerate(names)}
        return np.array([where[n] for n in self.names], dtype=np.intp)

    def decode(
        self,
        names: tuple[str, ...],
        position: ArrayLike,
        velocity: ArrayLike,
        effort: ArrayLike,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(rho [m], rho_dot [m/s], f [N]) in cable order from one joint state.

        Raises InputError naming the problem: unknown/missing joints, arrays whose sizes
        differ from the names', NaN/Inf, values beyond the MAX_* bounds.

        # called from the 2 kHz tick
        """
        perm = self.order(names)
        k = len(names)
        pos, vel, eff = (np.asarray(a, dtype=float) for a in (position, velocity, effort))
        if pos.shape != (k,) or vel.shape != (k,) or eff.shape != (k,):
            raise InputError(self.size_error(k, pos.size, vel.size, eff.size))
        a = self.arrays
        raw = self._raw
        raw[0], raw[1], raw[2] = pos[perm], vel[perm], eff[perm]
        # one test for NaN, Inf and absurd values (NaN compares False); the reason after
        if not (np.abs(raw) <= self.raw_bound).all():
            raise InputError(self.value_error(bool(np.isfinite(raw).all())))
        rho = a.l0 + a.gain * raw[0]
        return rho, a.gain * raw[1], a.tension_gain * raw[2]


@dataclass(frozen=True)
class FkEstimate:
    """One forward-kinematics estimate: the pose x [m, rad] and its rate [m/s, rad/s]
    (None when not ``ok``), the solve, whether it was cold, the cables used, and status
    ("ok" or why the pose must not be used)."""

    x: FloatArray | None
    x_dot: FloatArray | None
    fk: FkResult
    cold: bool
    used: BoolArray
    ok: bool
    status: str


class PoseEstimator:
    """Pose from measured cable lengths over the intact cables, warm-started.

    ``max_residual`` [m] (RMS over the cables used) and ``max_cond`` [-] are the limits
    above which the pose is not used. ``compiled``: use :class:`compiled.CompiledFk` (True),
    the numpy reference (False), or CompiledFk when built (None). ``note`` says which.
    """

    def __init__(
        self,
        robot: RobotModel,
        max_residual: float = 0.01,
        max_cond: float = 1e6,
        compiled: bool | None = None,
    ) -> None:
        self.robot = robot
        self.options = dict(max_rms_residual=float(max_residual), max_cond=float(max_cond))
        self._seeds = seed_grid(robot)
        self._solver = None
        self.note = "numpy"
        if compiled is not False:
            try:
                from .compiled import CompiledFk

                self._solver = CompiledFk(robot, **self.options)
                self.note = "compiled"
            except (RuntimeError, ValueError) as err:
                if compiled:
                    raise
                self.note = f"numpy ({err})"
        self._x: FloatArray | None = None  # the last good pose: the next warm start

    def reset(self) -> None:
        """Forget the last pose: the next estimate is a cold start (after a break)."""
        self._x = None

    def _solve(self, rho: FloatArray, x0: FloatArray, mask: BoolArray) -> FkResult:
        if self._solver is not None:
            return self._solver.solve(rho, x0, mask)
        return forward_kinematics(self.robot, rho, x0, mask, **self.options)

    def update(self, rho: FloatArray, rate: FloatArray, intact: BoolArray) -> FkEstimate:
        """Estimate from lengths rho [m] and rates [m/s] over the intact cables (m,).

        A warm start that fails is retried cold at once; a pose that fails both makes the
        next update cold too.

        # called from the 2 kHz tick
        """
        mask = np.asarray(intact, dtype=bool)
        cold = self._x is None
        if cold:
            fk = self._cold(rho, mask)
        else:
            fk = self._solve(rho, self._x, mask)
            if not fk.converged:
                cold, fk = True, self._cold(rho, mask)
        if not fk.converged:
            self._x = None
            return FkEstimate(None, None, fk, cold, mask, False, fk.reason)
        self._x = fk.x
        try:
            if self._solver is not None:
                xd = self._solver.rate(fk.x, rate, mask)
            else:
                xd = pose_rate(self.robot, fk.x, rate, mask)
        except (CdprError, np.linalg.LinAlgError) as err:  # a singular Jacobian: no rate
            return FkEstimate(None, None, fk, cold, mask, False, f"pose rate: {err}")
        return FkEstimate(fk.x, xd, fk, cold, mask, True, "ok")

    def _cold(self, rho: FloatArray, mask: BoolArray) -> FkResult:
        if self._solver is None:
            return forward_kinematics_cold(self.robot, rho, mask, self._seeds, **self.options)  # type: ignore[arg-type]
        return forward_kinematics_cold(self.robot, rho, mask, self._seeds, solve=self._solver.solve)


class SetpointWindow:
    """The setpoints [N] given to the drives over the last ``window`` [s], for comparing
    measured tensions: :meth:`minimum` is the per-cable smallest of them, NaN (no evidence)
    until the history covers the whole window (at start-up the drives are still ramping to
    the first setpoint). A ring of ``capacity`` entries (at 2 kHz, 64 cover 32 ms).

    >>> w = SetpointWindow(2, 0.005)
    >>> w.push(0.000, np.array([5.0, 50.0])); w.push(0.004, np.array([50.0, 60.0]))
    >>> w.minimum(0.004).tolist(), w.minimum(0.0075).tolist(), w.minimum(0.0095).tolist()
    ([nan, nan], [5.0, 50.0], [50.0, 60.0])
    """

    def __init__(self, m: int, window: float, capacity: int = 64) -> None:
        self.window = float(window)
        self._f = np.full((capacity, m), np.nan)
        self._t = [math.inf] * capacity  # a list: read one by one, newest first
        self._nan = np.full(m, np.nan)
        self._k = 0  # pushes so far; slot k % capacity is the next

    def push(self, t: float, forces: FloatArray) -> None:
        """Record the setpoint published at monotonic time t [s] (times do not decrease).

        # called from the 2 kHz tick
        """
        i = self._k % len(self._t)
        self._f[i] = forces
        self._t[i] = t
        self._k += 1

    def minimum(self, now: float) -> FloatArray:
        """Per-cable minimum over the setpoints of (now - window, now], and the last one
        before (still applying at the window's start); NaN while the history is shorter.

        # called from the 2 kHz tick
        """
        start = now - self.window
        cap = len(self._t)
        rows = []
        # newest first: the window is a run of the latest pushes (a dozen at 2 kHz), and
        # the first one at or before its start is the one that applied there
        for k in range(self._k - 1, max(self._k - cap, 0) - 1, -1):
            i = k % cap
            t = self._t[i]
            if t <= start:
                rows.append(i)
                return self._f[rows].min(axis=0)
            if t <= now:
                rows.append(i)
        return self._nan.copy()


def detector_residuals(
    robot: RobotModel,
    fk: FkResult,
    used: BoolArray,
    attribute_above: float,
    lengths: FloatArray | None = None,
) -> FloatArray:
    """Per-cable length residuals [m] for the break detector: the leave-one-out (deleted)
    residuals of :func:`forward_kinematics.deleted_residuals` when some |residual| of a used
    cable exceeds ``attribute_above`` [m] (they name the cable that disagrees; a QR per
    call), else the plain residuals (too small to be evidence anyway). A measured length
    <= 0 (``lengths`` [m]) fits no pose: that cable's residual is +inf, whatever the solve
    did (a broken cable's drum that reeled in past zero makes the solve fail, and then its
    residuals name nobody).

    # called from the 2 kHz tick
    """
    e = _residuals(robot, fk, used, attribute_above)
    if lengths is not None and (impossible := lengths <= 0.0).any():
        e = np.where(impossible, np.inf, e)
    return e


def _residuals(robot: RobotModel, fk: FkResult, used: BoolArray, attribute_above: float):
    e = fk.residual
    with np.errstate(invalid="ignore"):
        big = bool(np.any(np.abs(e[used]) > attribute_above))
    if not big:
        return e
    try:
        d = deleted_residuals(robot, fk.x, e, used)
    except (CdprError, np.linalg.LinAlgError):  # a singular pose: the plain residuals
        return e
    return np.where(np.isnan(d), e, d)
