"""Desired wrench of the rescue controller: eq. 14 (attractive field) and eq. 15
(w = F_E - (F_att + F_D)), with the paper's sign A^T f = -w."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from references import rpy_matrix

from cdpr_core.distribution import ForceDistributor
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import robot_from_dict
from cdpr_core.wrench import (
    FieldGains,
    attractive_force,
    desired_wrench,
    gravity_wrench,
    gyroscopic_wrench,
)

vec2 = st.lists(st.floats(-2.0, 2.0), min_size=2, max_size=2).map(np.array)


@settings(max_examples=60, deadline=None)
@given(r=vec2, goal=vec2, zeta=st.floats(1.0, 1000.0), rho0=st.floats(0.01, 1.0))
def test_attractive_force_is_linear_inside_rho0_and_conic_outside(r, goal, zeta, rho0):
    e = r - goal
    rho = np.linalg.norm(e)
    F = attractive_force(r, goal, zeta, rho0)
    if rho <= rho0:
        np.testing.assert_allclose(F, -zeta * e, rtol=1e-12, atol=1e-12)
    else:
        assert np.linalg.norm(F) == pytest.approx(zeta * rho0, rel=1e-12)
        np.testing.assert_allclose(F / np.linalg.norm(F), -e / rho, atol=1e-12)


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.6, -0.8), (-1.0, 1.0)])
def test_attractive_force_is_continuous_at_rho0(direction):
    u = np.array(direction) / np.linalg.norm(direction)
    goal, zeta, rho0 = np.array([0.65, 0.5]), 400.0, 0.2
    inside = attractive_force(goal + rho0 * (1 - 1e-12) * u, goal, zeta, rho0)
    outside = attractive_force(goal + rho0 * (1 + 1e-12) * u, goal, zeta, rho0)
    np.testing.assert_allclose(inside, outside, atol=1e-8)
    np.testing.assert_allclose(outside, -zeta * rho0 * u, atol=1e-8)


def test_attractive_force_at_the_goal_is_zero():
    np.testing.assert_array_equal(attractive_force(np.ones(2), np.ones(2), 400.0, 0.2), 0.0)


def test_paper_start_pose_is_in_the_conic_region_with_80_newtons():
    F = attractive_force(np.array([0.35, 0.5]), np.array([0.65, 0.5]), 400.0, 0.2)
    np.testing.assert_allclose(F, [80.0, 0.0], atol=1e-12)


POINT = robot_from_dict(
    dict(
        name="sq",
        dof=2,
        base_anchors=[[0, 0], [1, 0], [1, 1], [0, 1]],
        f_min=5.0,
        f_max=150.0,
        mass=1.0,
    )
)


def test_eq15_point_mass_sign_convention():
    """w = m g - F_att + Dp r_dot (F_D = -Dp r_dot)."""
    gains = FieldGains(zeta=400.0, rho0=0.2, Dp=110.0)
    x, v, goal = np.array([0.35, 0.5]), np.array([0.1, -0.2]), np.array([0.65, 0.5])
    w = desired_wrench(POINT, x, v, goal, gains)
    expected = np.array([0.0, -9.81]) - (np.array([80.0, 0.0]) - 110.0 * v)
    np.testing.assert_allclose(w, expected, atol=1e-12)


def test_at_rest_at_the_goal_the_cables_hold_the_weight_upwards():
    w = desired_wrench(POINT, np.array([0.5, 0.5]), np.zeros(2), np.array([0.5, 0.5]), FieldGains())
    np.testing.assert_allclose(w, gravity_wrench(POINT), atol=1e-15)
    np.testing.assert_allclose(w, [0.0, -9.81], atol=1e-15)  # gravity points down
    AT = structure_matrix(POINT, np.array([0.5, 0.5]))
    res = ForceDistributor(2, POINT.f_min, POINT.f_max).compute(AT, w)
    assert res.wrench_met
    np.testing.assert_allclose(AT @ res.forces, [0.0, 9.81], atol=1e-9)  # A^T f = -w: up


def test_attraction_makes_the_cables_pull_towards_the_goal():
    """Zero gravity: A^T f = -w = F_att points from the platform to the goal."""
    rob = robot_from_dict(
        dict(
            name="g0",
            dof=2,
            base_anchors=[[0, 0], [1, 0], [1, 1], [0, 1]],
            f_min=5.0,
            f_max=150.0,
            mass=1.0,
            gravity=[0.0, 0.0],
        )
    )
    x, goal = np.array([0.45, 0.5]), np.array([0.55, 0.5])
    w = desired_wrench(rob, x, np.zeros(2), goal, FieldGains())
    np.testing.assert_allclose(-w, [40.0, 0.0], atol=1e-12)


def test_planar_body_rotation_field_and_damping():
    rob = robot_from_dict(
        dict(
            name="pb",
            dof=3,
            base_anchors=[[0, 0], [1, 0], [1, 1], [0, 1]],
            platform_anchors=[[-0.1, 0], [0.1, 0], [0.1, 0], [-0.1, 0]],
            f_min=5.0,
            f_max=150.0,
            mass=2.0,
            inertia=0.05,
        )
    )
    g = FieldGains(zeta=400.0, rho0=0.2, Dp=110.0, zeta_rot=20.0, rho0_rot=0.2, Dp_rot=4.0)
    x, v, goal = np.array([0.5, 0.5, 0.05]), np.array([0.0, 0.0, 0.5]), np.array([0.5, 0.5, 0.0])
    w = desired_wrench(rob, x, v, goal, g)
    np.testing.assert_allclose(w, [0.0, -2.0 * 9.81, -(-20.0 * 0.05 - 4.0 * 0.5)], atol=1e-12)


def _omega(phi, phi_dot, h=1e-5):
    """Angular velocity in B from skew(omega) = R_dot R^T (numerical)."""
    R = rpy_matrix(*phi)
    R_dot = (rpy_matrix(*(phi + h * phi_dot)) - rpy_matrix(*(phi - h * phi_dot))) / (2 * h)
    W = R_dot @ R.T
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


@pytest.mark.parametrize("seed", range(5))
def test_gyroscopic_wrench_is_euler_equation_at_zero_angular_acceleration(seed):
    """phi_ddot = 0: tau = I_B omega_dot + omega x I_B omega, omega_dot by differencing."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(3, 3))
    inertia = M @ M.T + 0.1 * np.eye(3)
    rob = robot_from_dict(
        dict(
            name="s",
            dof=6,
            base_anchors=np.eye(3).tolist(),
            platform_anchors=(0.1 * np.eye(3)).tolist(),
            f_min=1.0,
            f_max=10.0,
            mass=1.0,
            inertia=inertia.tolist(),
        )
    )
    phi, phi_dot = rng.uniform(-0.8, 0.8, 3), rng.uniform(-2, 2, 3)
    h = 1e-4
    omega = _omega(phi, phi_dot)
    omega_dot = (_omega(phi + h * phi_dot, phi_dot) - _omega(phi - h * phi_dot, phi_dot)) / (2 * h)
    R = rpy_matrix(*phi)
    I_B = R @ inertia @ R.T
    expected = I_B @ omega_dot + np.cross(omega, I_B @ omega)
    np.testing.assert_allclose(
        gyroscopic_wrench(rob, phi, phi_dot), expected, atol=1e-6 * (1 + np.abs(expected).max())
    )


def test_spatial_desired_wrench_combines_gravity_field_damping_and_gyroscopic_terms():
    rob = robot_from_dict(
        dict(
            name="s",
            dof=6,
            base_anchors=np.eye(3).tolist(),
            platform_anchors=(0.1 * np.eye(3)).tolist(),
            f_min=1.0,
            f_max=10.0,
            mass=3.0,
            inertia=np.diag([0.1, 0.2, 0.3]).tolist(),
        )
    )
    g = FieldGains()
    x = np.array([0.1, 0.2, 0.3, 0.05, -0.02, 0.1])
    v = np.array([0.1, 0.0, -0.1, 0.3, 0.2, -0.1])
    goal = np.array([0.1, 0.3, 0.3, 0.0, 0.0, 0.0])
    w = desired_wrench(rob, x, v, goal, g)
    F_att = -g.zeta * (x[:3] - goal[:3])  # 0.1 m < rho0: linear
    np.testing.assert_allclose(
        w[:3], 3.0 * np.array([0, 0, -9.81]) - (F_att - g.Dp * v[:3]), atol=1e-12
    )
    t_att = attractive_force(x[3:], goal[3:], g.zeta_rot, g.rho0_rot)
    expected_rot = -(t_att - g.Dp_rot * v[3:]) - gyroscopic_wrench(rob, x[3:], v[3:])
    np.testing.assert_allclose(w[3:], expected_rot, atol=1e-12)
