"""Forward kinematics against an independent inverse kinematics (scipy's rotations, the
cable vectors written out here), over the workspace grids of the shipped robots and a
planar rigid body; noise bounds from the linearised least squares; singular and degenerate
poses; the cold start."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cdpr_core.errors import InputError
from cdpr_core.forward_kinematics import (
    cable_lengths,
    deleted_residuals,
    forward_kinematics,
    forward_kinematics_cold,
    length_jacobian,
    pose_rate,
    pose_rate_from_joint_rates,
    seed_grid,
)
from cdpr_core.robot import load_robot, robot_from_dict

ROBOTS = Path(__file__).resolve().parents[1] / "config" / "robots"


def planar_body(half=(0.15, 0.05)):
    """dof 3: a 0.3 m x 0.1 m platform in a 2 m square frame (no shipped dof-3 robot)."""
    a, b = half
    return robot_from_dict(
        dict(name="planar_body", dof=3, base_anchors=[[0, 0], [2, 0], [2, 2], [0, 2]],
             platform_anchors=[[-a, -b], [a, -b], [a, b], [-a, b]],
             f_min=1, f_max=100, mass=1, inertia=0.1, workspace=[[0.0, 2.0], [0.0, 2.0]])
    )  # fmt: skip


def robot(name: str):
    return planar_body() if name == "planar_body" else load_robot(ROBOTS / f"{name}.yaml")


def ik(rob, x) -> np.ndarray:
    """Independent inverse kinematics: ||b_i - r - R p_i||, R from scipy (RPY = extrinsic xyz)."""
    x = np.asarray(x, float)
    if rob.dof == 2:
        return np.linalg.norm(rob.b - x, axis=1)
    if rob.dof == 3:
        R = Rotation.from_euler("z", x[2]).as_matrix()[:2, :2]
        return np.linalg.norm(rob.b - x[:2] - rob.p @ R.T, axis=1)
    R = Rotation.from_euler("xyz", x[3:]).as_matrix()
    return np.linalg.norm(rob.b - x[:3] - rob.p @ R.T, axis=1)


def grid(rob, per_axis: int, rng: np.random.Generator) -> np.ndarray:
    """Poses on a grid over the inner 80 % of the workspace box; random orientations."""
    axes = [np.linspace(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), per_axis) for lo, hi in
            rob.workspace]  # fmt: skip
    pos = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))
    x = np.zeros((len(pos), rob.pose_size))
    x[:, : pos.shape[1]] = pos
    if rob.dof == 3:
        x[:, 2] = rng.uniform(-0.5, 0.5, len(pos))
    if rob.dof == 6:
        x[:, 3:] = rng.uniform(-0.3, 0.3, (len(pos), 3))
    return x


CASES = [("paper_r2_frame", 7), ("paper_planar_4", 7), ("planar_body", 6), ("ipanema1", 4)]


@pytest.mark.parametrize("name", ["paper_planar_4", "planar_body", "ipanema1"])
def test_length_jacobian_is_the_derivative_of_the_lengths(name):
    rob, rng = robot(name), np.random.default_rng(1)
    for x in grid(rob, 3, rng):
        h, J = 1e-6, length_jacobian(rob, x)
        fd = np.column_stack(
            [(ik(rob, x + h * e) - ik(rob, x - h * e)) / (2 * h) for e in np.eye(rob.pose_size)]
        )
        np.testing.assert_allclose(J, fd, atol=1e-8)
        np.testing.assert_allclose(cable_lengths(rob, x), ik(rob, x), atol=1e-15)


@pytest.mark.parametrize("name,per_axis", CASES)
def test_round_trip_over_the_workspace_grid_is_exact(name, per_axis):
    rob, rng = robot(name), np.random.default_rng(2)
    for x_true in grid(rob, per_axis, rng):
        x0 = x_true + rng.normal(0.0, 1e-3, rob.pose_size)  # warm: 2 m/s for one 0.5 ms cycle
        res = forward_kinematics(rob, ik(rob, x_true), x0)
        assert res.converged, res.reason
        assert np.max(np.abs(res.x - x_true)) <= 1e-9
        assert np.max(np.abs(res.residual)) <= 1e-9 and 1.0 <= res.cond < 1e3
        assert res.iterations <= 5


@pytest.mark.parametrize("name", ["paper_planar_4", "planar_body", "ipanema1"])
def test_error_under_length_noise_is_within_the_least_squares_bound(name):
    """Linearised: dx = J^+ eps, so ||dx|| <= ||J^+||_2 ||eps||_2 (per trial, + 2nd-order
    terms ~ sigma^2) and E||dx||^2 = sigma^2 trace((J^T J)^-1) (the average over trials)."""
    rob, rng, sigma = robot(name), np.random.default_rng(3), 1e-4
    x_true = grid(rob, 1, rng)[0]
    J = length_jacobian(rob, x_true)
    pinv_norm = 1.0 / np.linalg.svd(J, compute_uv=False)[-1]
    sq = []
    for _ in range(300):
        eps = rng.normal(0.0, sigma, rob.m)
        res = forward_kinematics(rob, ik(rob, x_true) + eps, x_true)
        err = np.linalg.norm(res.x - x_true)
        assert res.converged and err <= 1.01 * pinv_norm * np.linalg.norm(eps) + 1e-9
        sq.append(err**2)
    expected = sigma**2 * np.trace(np.linalg.inv(J.T @ J))
    assert 0.8 * expected <= np.mean(sq) <= 1.2 * expected


@pytest.mark.parametrize("name", ["paper_r2_frame", "planar_body", "ipanema1"])
def test_broken_cables_are_left_out_of_the_fit(name):
    rob, rng = robot(name), np.random.default_rng(4)
    x_true = grid(rob, 1, rng)[0]
    lengths = ik(rob, x_true)
    broken = 2 if rob.m - 2 >= rob.pose_size else 1
    lengths[:broken] = [np.nan, 5.0][:broken]  # 0: no reading, 1: a wrong one
    intact = np.arange(rob.m) >= broken
    res = forward_kinematics(rob, lengths, x_true + 0.01, intact)
    assert res.converged and np.max(np.abs(res.x - x_true)) <= 1e-9
    assert np.isnan(res.residual[0])
    if broken == 2:
        assert res.residual[1] == pytest.approx(ik(rob, x_true)[1] - 5.0)


def test_fewer_intact_cables_than_dof_is_not_converged_and_says_why():
    rob = robot("ipanema1")
    intact = np.array([True] * 5 + [False] * 3)
    res = forward_kinematics(rob, ik(rob, np.array([0, 0, 1, 0, 0, 0.0])), np.zeros(6), intact)
    assert not res.converged and "5 intact cables" in res.reason and res.iterations == 0


def test_platform_on_a_pulley_is_singular():
    rob = robot("paper_r2_frame")
    x_true = rob.b[0].copy()  # the point mass at the bottom-left pulley
    res = forward_kinematics(rob, ik(rob, x_true), np.array([0.3, 0.3]))
    assert not res.converged and "singular" in res.reason


def test_collinear_cables_are_singular():
    """Only cables 0 (0, 0) and 2 (1, 1) of paper_planar_4 left, the mass on their diagonal:
    both pull along it, the transverse position is undetermined (J of rank 1)."""
    rob = robot("paper_planar_4")
    x_true = np.array([0.5, 0.5])
    intact = np.array([True, False, True, False])
    res = forward_kinematics(rob, ik(rob, x_true), x_true + np.array([0.01, -0.01]), intact)
    assert not res.converged and "singular" in res.reason and res.cond > 1e6


def test_square_platform_in_a_square_frame_is_singular_at_theta_zero():
    """Two aligned squares are homothetic: the four cable lines meet at the homothety
    centre, so they exert no moment about it and theta is not observable (J of rank 2),
    wherever the platform is; turned by 0.3 rad it is regular."""
    rob = planar_body(half=(0.1, 0.1))
    for x in ([1.7, 0.2, 0.0], [0.6, 1.3, 0.0]):
        res = forward_kinematics(rob, ik(rob, x), np.asarray(x) + 1e-3)
        assert not res.converged and "singular" in res.reason
    res = forward_kinematics(rob, ik(rob, [1.7, 0.2, 0.3]), np.array([1.7, 0.2, 0.3]) + 1e-3)
    assert res.converged and res.cond < 1e3


def test_roll_pitch_yaw_singularity_is_singular():
    rob = robot("ipanema1")
    x_true = np.array([0.1, -0.2, 1.0, 0.2, np.pi / 2, 0.1])  # pitch 90 deg: K(phi) rank 2
    res = forward_kinematics(rob, ik(rob, x_true), x_true)
    assert not res.converged and "singular" in res.reason


def test_inconsistent_lengths_are_not_converged():
    rob = robot("paper_planar_4")
    lengths = ik(rob, [0.5, 0.5]) + np.array([0.0, 0.2, 0.0, 0.0])  # cable 1 20 cm too long
    res = forward_kinematics(rob, lengths, np.array([0.5, 0.5]))
    assert not res.converged and "inconsistent" in res.reason


def test_bad_input_is_an_error():
    rob = robot("paper_planar_4")
    with pytest.raises(InputError, match="NaN"):
        forward_kinematics(rob, [np.nan, 1, 1, 1], [0.5, 0.5])
    with pytest.raises(InputError, match="4 entries"):
        forward_kinematics(rob, [1, 1, 1], [0.5, 0.5])
    with pytest.raises(InputError, match="start pose"):
        forward_kinematics(rob, [1, 1, 1, 1], [0.5, np.inf])


@pytest.mark.parametrize("name", ["paper_r2_frame", "planar_body", "ipanema1"])
def test_cold_start_finds_a_pose_far_from_the_seeds(name):
    rob = robot(name)
    lo, hi = rob.workspace[:, 0], rob.workspace[:, 1]
    x_true = np.zeros(rob.pose_size)
    x_true[: len(lo)] = lo + np.array([0.85, 0.1, 0.8][: len(lo)]) * (hi - lo)  # near a corner
    if rob.dof == 6:
        x_true[3:] = [0.3, -0.25, 0.4]
    res = forward_kinematics_cold(rob, ik(rob, x_true))
    assert res.converged, res.reason
    assert np.max(np.abs(res.x - x_true)) <= 1e-9  # angles in the principal range too
    assert len(seed_grid(rob)) == 3 ** len(lo)


def test_cold_start_returns_one_of_several_assembly_modes():
    """The square platform in the square frame at [1.7, 0.2, 0.6] has a second exact pose
    near [1.79, 0.29, -0.6]: both reproduce the lengths (checked with the independent IK); a
    cold start cannot tell them apart, a warm start near either stays there."""
    rob, x_true = planar_body(half=(0.1, 0.1)), np.array([1.7, 0.2, 0.6])
    res = forward_kinematics_cold(rob, ik(rob, x_true))
    assert res.converged and np.max(np.abs(ik(rob, res.x) - ik(rob, x_true))) <= 1e-9
    assert np.max(np.abs(res.x - x_true)) > 0.1  # the other mode
    for x in (x_true, res.x):
        warm = forward_kinematics(rob, ik(rob, x_true), x + 1e-3)
        assert np.max(np.abs(warm.x - x)) <= 1e-9


def test_cold_start_with_too_few_cables_says_why():
    rob = robot("paper_planar_4")
    res = forward_kinematics_cold(rob, ik(rob, [0.5, 0.5]), np.array([1, 0, 0, 0], bool))
    assert not res.converged and "1 intact cables" in res.reason


@pytest.mark.parametrize("name", ["paper_planar_4", "planar_body", "ipanema1"])
def test_pose_rate_inverts_the_length_rates(name):
    rob, rng = robot(name), np.random.default_rng(6)
    x = grid(rob, 1, rng)[0]
    x_dot = rng.normal(0.0, 0.3, rob.pose_size)
    h = 1e-6
    rho_dot = (ik(rob, x + h * x_dot) - ik(rob, x - h * x_dot)) / (2 * h)
    np.testing.assert_allclose(pose_rate(rob, x, rho_dot), x_dot, atol=1e-7)
    gain = np.array([w.sign * w.length_per_rad for w in rob.winches or ()])
    if rob.winches is not None:
        q_dot = rho_dot / gain
        np.testing.assert_allclose(pose_rate_from_joint_rates(rob, x, q_dot), x_dot, atol=1e-7)


def test_deleted_residual_is_the_error_against_the_pose_the_other_cables_give():
    """One cable 1 mm too long. Reference by brute force: refit without cable i, compare
    its length; the linearised e_i / (1 - h_ii) agrees to a few percent. The wrong cable's
    deleted residual is its full error (the others fit exactly), but with m - n = 2 other
    cables' deleted residuals are as large: isolation needs more than the residual."""
    rob = robot("ipanema1")
    x_true = np.array([0.2, -0.1, 1.1, 0.05, -0.1, 0.2])
    lengths = ik(rob, x_true)
    lengths[3] += 0.001
    res = forward_kinematics(rob, lengths, x_true)
    d = deleted_residuals(rob, res.x, res.residual)
    for i in range(rob.m):
        keep = np.arange(rob.m) != i
        xi = forward_kinematics(rob, lengths, x_true, keep).x
        assert d[i] == pytest.approx(ik(rob, xi)[i] - lengths[i], rel=0.03, abs=2e-6)
    assert d[3] == pytest.approx(-0.001, abs=2e-5)
    assert np.max(np.abs(res.residual)) < 0.0002  # the plain residual spreads the error


def test_deleted_residual_is_nan_for_a_cable_nothing_checks():
    rob = robot("planar_body")  # m = 4, n = 3: one cable of redundancy
    x = np.array([1.0, 1.0, 0.1])
    intact = np.array([True, True, True, False])  # m = n: every cable is needed
    d = deleted_residuals(rob, x, np.zeros(4), intact)
    assert np.all(np.isnan(d))
