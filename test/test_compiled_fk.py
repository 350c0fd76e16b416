"""csrc/fk.c (compiled.CompiledFk) against the independent IK of test_forward_kinematics and
against the numpy forward_kinematics: the same poses, verdicts and reasons."""

from __future__ import annotations

import numpy as np
import pytest
from test_forward_kinematics import CASES, grid, ik, planar_body, robot

from cdpr_core import compiled
from cdpr_core.errors import InputError
from cdpr_core.forward_kinematics import forward_kinematics, length_jacobian

if compiled.load()[0] is None:
    pytest.skip(f"compiled kernel not built: {compiled.load()[1]}", allow_module_level=True)


@pytest.mark.parametrize("name,per_axis", CASES)
def test_round_trip_over_the_workspace_grid_is_exact(name, per_axis):
    rob, rng = robot(name), np.random.default_rng(2)
    fk = compiled.CompiledFk(rob)
    for x_true in grid(rob, per_axis, rng):
        x0 = x_true + rng.normal(0.0, 1e-3, rob.pose_size)
        res = fk.solve(ik(rob, x_true), x0)
        assert res.converged, res.reason
        assert np.max(np.abs(res.x - x_true)) <= 1e-9
        assert np.max(np.abs(res.residual)) <= 1e-9
        ref = np.linalg.cond(length_jacobian(rob, x_true))
        assert res.cond == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("name", ["paper_planar_4", "planar_body", "ipanema1"])
def test_noisy_lengths_give_the_numpy_pose(name):
    rob, rng = robot(name), np.random.default_rng(3)
    fk = compiled.CompiledFk(rob)
    x_true = grid(rob, 1, rng)[0]
    for _ in range(50):
        lengths = ik(rob, x_true) + rng.normal(0.0, 1e-4, rob.m)
        x0 = x_true + rng.normal(0.0, 1e-3, rob.pose_size)
        c, py = fk.solve(lengths, x0), forward_kinematics(rob, lengths, x0)
        assert c.converged and py.converged
        np.testing.assert_allclose(c.x, py.x, atol=1e-9)
        np.testing.assert_allclose(c.residual, py.residual, atol=1e-9)


def _both(rob, lengths, x0, intact=None):
    return compiled.CompiledFk(rob).solve(lengths, x0, intact), forward_kinematics(
        rob, lengths, x0, intact
    )


@pytest.mark.parametrize(
    "case",
    ["too few", "pulley", "collinear", "rpy", "homothetic", "inconsistent", "broken"],
)
def test_failures_match_the_numpy_verdict(case):
    if case == "too few":
        rob = robot("ipanema1")
        args = (ik(rob, [0, 0, 1, 0, 0, 0.0]), np.zeros(6), np.arange(8) < 5)
    elif case == "pulley":
        rob = robot("paper_r2_frame")
        args = (ik(rob, rob.b[0]), np.array([0.3, 0.3]))
    elif case == "collinear":
        rob = robot("paper_planar_4")
        x = np.array([0.5, 0.5])
        args = (ik(rob, x), x + np.array([0.01, -0.01]), np.array([1, 0, 1, 0], bool))
    elif case == "rpy":
        rob = robot("ipanema1")
        x = np.array([0.1, -0.2, 1.0, 0.2, np.pi / 2, 0.1])
        args = (ik(rob, x), x)
    elif case == "homothetic":
        rob = planar_body(half=(0.1, 0.1))
        args = (ik(rob, [1.7, 0.2, 0.0]), np.array([1.7, 0.2, 0.0]) + 1e-3)
    elif case == "inconsistent":
        rob = robot("paper_planar_4")
        args = (ik(rob, [0.5, 0.5]) + np.array([0, 0.2, 0, 0]), np.array([0.5, 0.5]))
    else:
        rob = robot("paper_r2_frame")
        lengths = ik(rob, [0.4, 0.6])
        lengths[:2] = [np.nan, 5.0]
        args = (lengths, np.array([0.41, 0.61]), np.arange(5) >= 2)
    c, py = _both(rob, *args)
    assert c.converged == py.converged
    assert c.reason.split(":")[0].split(" ")[0] == py.reason.split(":")[0].split(" ")[0]
    if py.converged:
        np.testing.assert_allclose(c.x, py.x, atol=1e-9)
        np.testing.assert_array_equal(np.isnan(c.residual), np.isnan(py.residual))


def test_bad_input_raises_like_numpy():
    fk = compiled.CompiledFk(robot("paper_planar_4"))
    with pytest.raises(InputError, match="NaN"):
        fk.solve(np.array([np.nan, 1, 1, 1.0]), np.array([0.5, 0.5]))
    with pytest.raises(InputError, match="start pose"):
        fk.solve(np.ones(4), np.array([0.5, np.inf]))
