"""Tests of cdpr_core.dynamics: eq. (4) and the Euler–Cromer step (section 4.1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

from cdpr_core.dynamics import (
    SimState,
    accelerations,
    angular_kinematics,
    break_cable,
    effective_forces,
    euler_cromer_step,
    initial_state,
    quaternion_from_rpy,
)
from cdpr_core.errors import InputError, SingularPoseError
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import RobotModel, load_robot, robot_from_dict

ROBOTS = Path(__file__).resolve().parents[1] / "config" / "robots"
DT = 1e-3  # paper section 4.1


def _robot(name: str) -> RobotModel:
    return load_robot(ROBOTS / f"{name}.yaml")


def _planar_body() -> RobotModel:
    return robot_from_dict(
        dict(
            name="planar_body",
            dof=3,
            base_anchors=[[0, 0], [1, 0], [1, 1], [0, 1]],
            platform_anchors=[[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]],
            f_min=1.0,
            f_max=100.0,
            mass=2.0,
            inertia=0.02,
        )
    )


def _spatial_body(gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)) -> RobotModel:
    """ipanema1 with an asymmetric inertia tensor (so gyroscopic terms matter)."""
    base = _robot("ipanema1")
    data = dict(
        name="ipanema_asym",
        dof=6,
        base_anchors=base.b.tolist(),
        platform_anchors=base.p.tolist(),
        f_min=10.0,
        f_max=720.0,
        mass=25.0,
        inertia=[[0.05, 0.004, -0.002], [0.004, 0.08, 0.003], [-0.002, 0.003, 0.12]],
        gravity=list(gravity),
    )
    return robot_from_dict(data)


def _all_broken(state: SimState) -> SimState:
    for i in range(state.intact.size):
        state = break_cable(state, i)
    return state


# ---------------------------------------------------------------- free fall and equilibrium


@pytest.mark.parametrize("name", ["paper_r1_frame", "paper_r2_frame", "ipanema1"])
def test_free_fall_with_all_cables_broken_matches_euler_cromer(name: str) -> None:
    robot = _robot(name)
    x0 = np.zeros(robot.pose_size)
    x0[: robot.gravity.size] = 0.5 if robot.dof == 2 else [0.1, 0.2, 1.0][: robot.gravity.size]
    state = _all_broken(initial_state(robot, x0))
    k = 300
    for _ in range(k):
        state = euler_cromer_step(robot, state, robot.f_max, DT)  # forces must be ignored
    t = k * DT
    d = robot.gravity.size
    drop = state.x[:d] - x0[:d]
    exact = 0.5 * robot.gravity * t**2
    # Euler–Cromer: x_k = g dt^2 k (k + 1) / 2 = g t^2 / 2 + g t dt / 2 (first-order error).
    np.testing.assert_allclose(drop, exact + 0.5 * robot.gravity * t * DT, atol=1e-12)
    assert np.all(np.abs(drop - exact) <= 0.5 * np.abs(robot.gravity) * t * DT + 1e-12)
    np.testing.assert_allclose(state.x_dot[:d], robot.gravity * t, atol=1e-12)
    np.testing.assert_allclose(state.x[d:], x0[d:], atol=1e-15)  # no rotation
    assert state.t == pytest.approx(t)
    assert not state.applied_forces.any()


@pytest.mark.parametrize("name", ["paper_r1_frame", "paper_r2_frame", "paper_planar_4"])
def test_point_mass_in_static_equilibrium_stays_put(name: str) -> None:
    robot = _robot(name)
    x0 = np.array([0.5, 0.45])
    AT = structure_matrix(robot, x0)
    # Feasible distribution of A^T f = -m g with f_min <= f <= f_max (minimum total force).
    lp = linprog(
        np.ones(robot.m),
        A_eq=AT,
        b_eq=-robot.mass * robot.gravity,
        bounds=list(zip(robot.f_min, robot.f_max, strict=True)),
        method="highs",
    )
    assert lp.success
    state = initial_state(robot, x0)
    for _ in range(1000):
        state = euler_cromer_step(robot, state, lp.x, DT)
    np.testing.assert_allclose(state.x, x0, atol=1e-7)
    np.testing.assert_allclose(state.x_dot, 0.0, atol=1e-6)
    np.testing.assert_allclose(state.applied_forces, lp.x)


def test_forces_act_along_current_cable_directions() -> None:
    robot = _robot("paper_r1_frame")
    f = np.array([10.0, 0.0, 0.0, 0.0])  # only the bottom-left cable, anchored at (0, 0)
    for x in ([0.5, 0.5], [0.8, 0.2]):
        a = accelerations(robot, np.array(x), np.zeros(2), f)
        u = -np.asarray(x) / np.linalg.norm(x)
        np.testing.assert_allclose(a, 10.0 * u / robot.mass + robot.gravity, atol=1e-12)


# ---------------------------------------------------------------- force clipping and breaks


def test_broken_cable_force_has_no_effect() -> None:
    robot = _robot("paper_r2_frame")
    x, v = np.array([0.4, 0.6]), np.array([0.1, -0.2])
    intact = np.array([True, False, True, True, True])
    base = np.array([20.0, 0.0, 30.0, 15.0, 10.0])
    a0 = accelerations(robot, x, v, base, intact)
    for f1 in (0.0, 5.0, 150.0, 1e6, np.nan, -3.0):
        f = base.copy()
        f[1] = f1
        np.testing.assert_array_equal(accelerations(robot, x, v, f, intact), a0)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.floats(-1e3, 0.0),
            st.sampled_from([np.nan, np.inf, -np.inf]),
        ),
        min_size=5,
        max_size=5,
    )
)
def test_negative_or_non_finite_forces_are_never_applied(bad: list[float]) -> None:
    robot = _robot("paper_r2_frame")
    state = initial_state(robot, [0.4, 0.6])
    step = euler_cromer_step(robot, state, bad, DT)
    assert np.all(step.applied_forces == 0.0)
    np.testing.assert_allclose(step.x_ddot, robot.gravity, atol=1e-12)


def test_effective_forces_mask_and_clip() -> None:
    intact = np.array([True, True, True, False])
    f = effective_forces([5.0, -2.0, np.nan, 7.0], intact)
    np.testing.assert_array_equal(f, [5.0, 0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="4 entries"):
        effective_forces([1.0, 2.0], intact)


def test_break_cable_is_idempotent_and_does_not_mutate() -> None:
    robot = _robot("paper_r1_frame")
    s0 = euler_cromer_step(robot, initial_state(robot, [0.5, 0.5]), [7.0] * 4, DT)
    s1 = break_cable(s0, 1)
    assert s0.intact.all() and s0.applied_forces[1] == 7.0
    np.testing.assert_array_equal(s1.intact, [True, False, True, True])
    assert s1.applied_forces[1] == 0.0
    s2 = break_cable(s1, 1)
    np.testing.assert_array_equal(s2.intact, s1.intact)


@pytest.mark.parametrize("index", [-1, 4, 100, 1.0, True, "1"])
def test_break_cable_rejects_unknown_index(index: object) -> None:
    robot = _robot("paper_r1_frame")
    state = initial_state(robot, [0.5, 0.5])
    with pytest.raises(InputError, match=r"cable index .* 0 \.\. 3"):
        break_cable(state, index)  # type: ignore[arg-type]


def test_bad_inputs_raise_clear_errors() -> None:
    robot = _robot("paper_r1_frame")
    with pytest.raises(InputError, match="2 entries"):
        initial_state(robot, [0.5, 0.5, 0.0])
    with pytest.raises(InputError, match="NaN"):
        initial_state(robot, [0.5, np.nan])
    with pytest.raises(SingularPoseError):
        initial_state(robot, [0.0, 0.0])  # on the bottom-left anchor
    state = initial_state(robot, [0.5, 0.5])
    with pytest.raises(InputError, match="dt"):
        euler_cromer_step(robot, state, [1.0] * 4, 0.0)
    with pytest.raises(InputError, match="4 entries"):
        euler_cromer_step(robot, state, [1.0] * 3, DT)


# ---------------------------------------------------------------- rigid bodies


def test_planar_rigid_body_matches_hand_computation() -> None:
    robot = _planar_body()
    x = np.array([0.5, 0.5, 0.0])
    f = np.array([10.0, 0.0, 0.0, 0.0])
    a = accelerations(robot, x, np.zeros(3), f)
    # Cable 0 from p_0 = (0.45, 0.45) to b_0 = (0, 0): u = -(1, 1)/sqrt(2), lever (-0.05, -0.05)
    # is parallel to u, so no torque.
    u = -np.array([1.0, 1.0]) / np.sqrt(2.0)
    np.testing.assert_allclose(a, [*(10.0 * u / 2.0 + robot.gravity), 0.0], atol=1e-12)
    # Rotated by 90 deg the anchor moves to (0.55, 0.45): torque = r x F about z.
    x = np.array([0.5, 0.5, np.pi / 2])
    a = accelerations(robot, x, np.zeros(3), f)
    lever = np.array([0.05, -0.05])
    l_vec = -np.array([0.55, 0.45])
    force = 10.0 * l_vec / np.linalg.norm(l_vec)
    torque = lever[0] * force[1] - lever[1] * force[0]
    np.testing.assert_allclose(a, [*(force / 2.0 + robot.gravity), torque / 0.02], atol=1e-12)


def _newton_euler_residual(
    robot: RobotModel, x: np.ndarray, x_dot: np.ndarray, x_ddot: np.ndarray, f: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Independent Newton–Euler check: scipy rotations and finite differences for omega_dot.

    Returns (m r_ddot - F - m g, I w_dot + w x I w - tau), each relative to its scale, both
    ~0 for a correct x_ddot.
    """

    def rot(phi: np.ndarray) -> np.ndarray:
        return Rotation.from_euler("ZYX", phi[::-1]).as_matrix()  # Rz(yaw) Ry(pitch) Rx(roll)

    def omega(t: float) -> np.ndarray:
        def phi(s: float) -> np.ndarray:
            return x[3:] + x_dot[3:] * s + 0.5 * x_ddot[3:] * s**2

        h = 1e-6
        W = (rot(phi(t + h)) - rot(phi(t - h))) / (2 * h) @ rot(phi(t)).T  # skew(omega)
        return np.array([W[2, 1], W[0, 2], W[1, 0]])

    h = 1e-4
    w0 = omega(0.0)
    w_dot = (omega(h) - omega(-h)) / (2 * h)
    R = rot(x[3:])
    inertia = R @ robot.inertia @ R.T
    force, torque = np.zeros(3), np.zeros(3)
    for i in range(robot.m):
        arm = R @ robot.p[i]
        cable = robot.b[i] - x[:3] - arm
        fi = f[i] * cable / np.linalg.norm(cable)
        force += fi
        torque += np.cross(arm, fi)
    lin = robot.mass * x_ddot[:3] - force - robot.mass * robot.gravity
    ang = inertia @ w_dot + np.cross(w0, inertia @ w0) - torque
    return lin / (1.0 + np.linalg.norm(force)), ang / (1.0 + np.linalg.norm(inertia @ w_dot))


@settings(max_examples=25, deadline=None)
@given(
    pos=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.4, 0.4), st.floats(0.6, 1.4)),
    phi=st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.0, 3.0)),
    rates=st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6),
    forces=st.lists(st.floats(0.0, 700.0), min_size=8, max_size=8),
)
def test_spatial_accelerations_match_independent_newton_euler(
    pos: tuple[float, ...], phi: tuple[float, ...], rates: list[float], forces: list[float]
) -> None:
    robot = _spatial_body()
    x = np.array([*pos, *phi])
    x_dot = np.array(rates)
    f = np.array(forces)
    a = accelerations(robot, x, x_dot, f)
    lin, ang = _newton_euler_residual(robot, x, x_dot, a, f)
    np.testing.assert_allclose(lin, 0.0, atol=1e-12)
    np.testing.assert_allclose(ang, 0.0, atol=1e-5)  # finite differences of rotations


def test_spatial_rpy_singularity_is_reported() -> None:
    robot = _spatial_body()
    x = np.array([0.0, 0.0, 1.0, 0.0, np.pi / 2, 0.0])
    with pytest.raises(SingularPoseError, match="pitch"):
        accelerations(robot, x, np.zeros(6), robot.f_min)


def test_torque_free_body_conserves_angular_momentum_and_energy() -> None:
    robot = _spatial_body(gravity=(0.0, 0.0, 0.0))
    state = _all_broken(initial_state(robot, [0.1, 0.0, 1.0, 0.2, -0.1, 0.3]))
    state = SimState(
        state.x,
        np.array([0.3, -0.2, 0.1, 0.8, -0.5, 1.2]),
        state.x_ddot,
        0.0,
        state.intact,
        state.applied_forces,
    )

    def momentum(s: SimState) -> tuple[np.ndarray, np.ndarray, float]:
        omega, _ = angular_kinematics(robot, s)
        R = Rotation.from_euler("ZYX", s.x[3:][::-1]).as_matrix()
        inertia = R @ robot.inertia @ R.T
        return robot.mass * s.x_dot[:3], inertia @ omega, 0.5 * omega @ inertia @ omega

    p0, L0, E0 = momentum(state)
    dt = 1e-4
    for _ in range(3000):  # 0.3 s
        state = euler_cromer_step(robot, state, np.zeros(robot.m), dt)
    p1, L1, E1 = momentum(state)
    np.testing.assert_allclose(p1, p0, atol=1e-12)
    np.testing.assert_allclose(L1, L0, rtol=0, atol=2e-3 * np.linalg.norm(L0))
    assert abs(E1 - E0) <= 2e-3 * E0
    np.testing.assert_allclose(state.x[:3], [0.1 + 0.3 * 0.3, -0.2 * 0.3, 1.0 + 0.1 * 0.3])


def test_angular_kinematics_planar_and_point_mass() -> None:
    robot = _planar_body()
    s = euler_cromer_step(robot, initial_state(robot, [0.5, 0.5, 0.1]), [0, 0, 0, 0], DT)
    s = SimState(
        s.x, np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, 3.0]), s.t, s.intact, s.applied_forces
    )
    w, w_dot = angular_kinematics(robot, s)
    np.testing.assert_array_equal(w, [0, 0, 2.0])
    np.testing.assert_array_equal(w_dot, [0, 0, 3.0])
    pm = _robot("paper_r1_frame")
    w, w_dot = angular_kinematics(pm, initial_state(pm, [0.5, 0.5]))
    assert not w.any() and not w_dot.any()


@settings(max_examples=30, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-3.0, 3.0))
def test_quaternion_from_rpy_matches_scipy(roll: float, pitch: float, yaw: float) -> None:
    q = np.array(quaternion_from_rpy(roll, pitch, yaw))
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # (x, y, z, w)
    assert np.isclose(abs(q @ ref), 1.0, atol=1e-12)
    assert np.isclose(np.linalg.norm(q), 1.0)
