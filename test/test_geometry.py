"""Structure matrix A^T (eqs. 1-3) against analytic cases and an independent reference.

The strongest check is physical: for fixed cable forces f the cables' potential is
V(x) = sum_i f_i ||l_i(x)||, and the wrench they exert is minus its gradient. With the
paper's A^T (A^T f = wrench of the cables) that reads dV/dr = -(A^T f)_force, and for the
rotation dV/dtheta = -(A^T f)_torque (planar), dV/dphi = -K(phi)^T (A^T f)_torque (RPY).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from references import cable_potential, rpy_matrix, structure_matrix_ref
from strategies import random_robot, seeds

from cdpr_core.errors import CdprError, InputError, SingularPoseError
from cdpr_core.geometry import kardan_matrix, rotation_rpy, structure_matrix
from cdpr_core.robot import robot_from_dict


def _robot(dof: int, b, p=None, **kw):
    d = dict(name="t", dof=dof, base_anchors=np.asarray(b).tolist(), f_min=1.0, f_max=100.0)
    d["mass"] = 1.0
    if p is not None:
        d["platform_anchors"] = np.asarray(p).tolist()
    if dof in (3, 6):
        d["inertia"] = 0.1 if dof == 3 else np.eye(3).tolist()
    d.update(kw)
    return robot_from_dict(d)


def _grad(fun, x, h=1e-6):
    """Central differences (O(h^2) accurate)."""
    g = np.zeros_like(x)
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        g[k] = (fun(x + e) - fun(x - e)) / (2 * h)
    return g


UNIT_SQUARE = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]


@pytest.mark.parametrize("x", [(0.5, 0.5), (0.35, 0.8), (0.1, 0.9), (0.99, 0.01)])
def test_point_mass_columns_are_unit_vectors_towards_the_anchors(x):
    rob = _robot(2, UNIT_SQUARE)
    AT = structure_matrix(rob, np.array(x))
    assert AT.shape == (2, 4)
    for i, b in enumerate(UNIT_SQUARE):
        d = np.array(b) - np.array(x)
        np.testing.assert_allclose(AT[:, i], d / np.hypot(*d), rtol=0, atol=1e-15)
        assert np.linalg.norm(AT[:, i]) == pytest.approx(1.0, abs=1e-15)


def test_point_mass_centre_of_unit_square_has_diagonal_columns():
    AT = structure_matrix(_robot(2, UNIT_SQUARE), np.array([0.5, 0.5]))
    s = np.sqrt(0.5)
    np.testing.assert_allclose(AT, [[-s, s, s, -s], [-s, -s, s, s]], atol=1e-15)


def test_planar_rigid_body_torque_row_is_rp_cross_v():
    b = [[-2.0, -1.0], [2.0, -1.0], [2.0, 1.5], [-2.0, 1.5]]
    p = [[-0.2, -0.1], [0.2, -0.1], [0.2, 0.1], [-0.2, 0.1]]
    rob = _robot(3, b, p)
    x = np.array([0.3, -0.2, 0.4])
    AT = structure_matrix(rob, x)
    c, s = np.cos(0.4), np.sin(0.4)
    for i in range(4):
        rp = np.array([c * p[i][0] - s * p[i][1], s * p[i][0] + c * p[i][1]])
        l_vec = np.array(b[i]) - x[:2] - rp
        v = l_vec / np.linalg.norm(l_vec)
        np.testing.assert_allclose(AT[:2, i], v, atol=1e-15)
        assert AT[2, i] == pytest.approx(rp[0] * v[1] - rp[1] * v[0], abs=1e-15)


def test_spatial_torque_rows_equal_rotated_anchor_cross_direction():
    """IPAnema-like frame at a rotated pose: rows 3..5 are (R p_i) x v_i, R = Rz Ry Rx."""
    top = [[-2, 1.5, 2], [2, 1.5, 2], [2, -1.5, 2], [-2, -1.5, 2]]
    bottom = [[-2, 1.5, 0], [2, 1.5, 0], [2, -1.5, 0], [-2, -1.5, 0]]
    b = np.array([*top, *bottom], float)
    p = np.array([[-0.06, 0.06, 0], [0.06, 0.06, 0], [0.06, -0.06, 0], [-0.06, -0.06, 0]] * 2)
    rob = _robot(6, b, p)
    x = np.array([0.2, -0.1, 1.1, 0.1, -0.2, 0.3])
    AT = structure_matrix(rob, x)
    R = rpy_matrix(*x[3:])
    for i in range(8):
        l_vec = b[i] - x[:3] - R @ p[i]
        v = l_vec / np.linalg.norm(l_vec)
        np.testing.assert_allclose(AT[:3, i], v, atol=1e-15)
        np.testing.assert_allclose(AT[3:, i], np.cross(R @ p[i], v), atol=1e-15)


def test_rotation_rpy_is_rz_ry_rx():
    for phi in ([0.1, 0.2, 0.3], [-1.0, 0.5, 2.0], [0.0, np.pi / 2 - 1e-3, 0.0]):
        np.testing.assert_allclose(rotation_rpy(np.array(phi)), rpy_matrix(*phi), atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(seed=seeds, dof=st.sampled_from([2, 3, 6]), m=st.integers(1, 10))
def test_structure_matrix_equals_independent_reference(seed, dof, m):
    b, p, x = random_robot(np.random.default_rng(seed), dof, m)
    rob = _robot(dof, b, p if dof != 2 else None)
    np.testing.assert_allclose(
        structure_matrix(rob, x), structure_matrix_ref(dof, b, p, x), rtol=0, atol=1e-14
    )


@settings(max_examples=25, deadline=None)
@given(seed=seeds, dof=st.sampled_from([2, 3]), m=st.integers(1, 8))
def test_wrench_is_minus_gradient_of_cable_potential_planar(seed, dof, m):
    """dV/dx = -A^T f for the point mass (x, y) and the planar body (x, y, theta)."""
    rng = np.random.default_rng(seed)
    b, p, x = random_robot(rng, dof, m)
    f = rng.uniform(1.0, 100.0, m)
    rob = _robot(dof, b, p if dof != 2 else None)
    grad = _grad(lambda xx: cable_potential(dof, b, p, xx, f), x)
    np.testing.assert_allclose(grad, -structure_matrix(rob, x) @ f, rtol=0, atol=1e-6)


def _omega_jacobian_numeric(phi: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """K(phi) with omega = K phi_dot, from skew(omega_k) = (dR/dphi_k) R^T numerically."""
    R = rpy_matrix(*phi)
    K = np.zeros((3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        W = (rpy_matrix(*(phi + e)) - rpy_matrix(*(phi - e))) / (2 * h) @ R.T
        K[:, k] = [W[2, 1], W[0, 2], W[1, 0]]
    return K


@settings(max_examples=25, deadline=None)
@given(seed=seeds, m=st.integers(1, 10))
def test_wrench_is_minus_gradient_of_cable_potential_spatial(seed, m):
    """Translation: dV/dr = -(A^T f)[:3]. Rotation: dV/dphi = -K(phi)^T (A^T f)[3:]."""
    rng = np.random.default_rng(seed)
    b, p, x = random_robot(rng, 6, m)
    f = rng.uniform(1.0, 100.0, m)
    wrench = structure_matrix(_robot(6, b, p), x) @ f
    grad = _grad(lambda xx: cable_potential(6, b, p, xx, f), x)
    np.testing.assert_allclose(grad[:3], -wrench[:3], rtol=0, atol=1e-6)
    K = _omega_jacobian_numeric(x[3:])
    np.testing.assert_allclose(grad[3:], -K.T @ wrench[3:], rtol=0, atol=1e-6)


@pytest.mark.parametrize("phi", [[0.0, 0.0, 0.0], [0.3, -0.4, 1.2], [-1.0, 1.2, -2.5]])
def test_kardan_matrix_maps_rpy_rates_to_angular_velocity(phi):
    phi = np.array(phi)
    np.testing.assert_allclose(kardan_matrix(phi), _omega_jacobian_numeric(phi), atol=1e-8)


def test_zero_length_cable_is_reported_as_singular_pose():
    with pytest.raises(SingularPoseError, match="cable 1"):
        structure_matrix(_robot(2, UNIT_SQUARE), np.array([1.0, 0.0]))


@pytest.mark.parametrize(
    ("x", "match"), [([0.5], "pose must have 2"), ([0.5, np.nan], "NaN"), ([np.inf, 0], "NaN")]
)
def test_bad_pose_raises_input_error_naming_the_problem(x, match):
    with pytest.raises(InputError, match=match):
        structure_matrix(_robot(2, UNIT_SQUARE), np.array(x))
    assert issubclass(InputError, CdprError) and issubclass(CdprError, ValueError)


@pytest.mark.parametrize(("n", "m"), [(2, 3), (2, 4), (3, 6), (6, 8), (6, 12)])
def test_kernel_basis_is_an_orthonormal_null_space(n: int, m: int) -> None:
    """H of eqs. 6-7 against scipy's null space: A^T H = 0, H^T H = I, same span."""
    from scipy.linalg import null_space

    from cdpr_core.solution_space import kernel_basis

    AT = np.random.default_rng(n * 100 + m).normal(size=(n, m))
    H = kernel_basis(AT)
    ref = null_space(AT)
    assert H.shape == ref.shape == (m, m - n)
    np.testing.assert_allclose(AT @ H, 0.0, atol=1e-12)
    np.testing.assert_allclose(H.T @ H, np.eye(m - n), atol=1e-12)
    np.testing.assert_allclose(H @ H.T, ref @ ref.T, atol=1e-12)  # same projector
