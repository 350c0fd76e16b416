"""The compiled kernel's own concerns: its rank test against numpy's SVD, its fallback to
the numpy path when it is missing or the robot does not fit, and input checks on its entry
points; and csrc/controller.c (A^T, w) against geometry.py and wrench.py. (The kernel's
results are checked against the independent references by test_nearest_corner,
test_puncture and test_distributor, which run on both backends.)"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from references import nearest_corner_ref
from strategies import make_problem

from cdpr_core import compiled
from cdpr_core.controller import controller_step
from cdpr_core.distribution import (
    Backend,
    DistributorConfig,
    ForceDistributor,
    Method,
    Producer,
)
from cdpr_core.errors import InputError
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import load_robot, resolve_robot_file, robot_from_dict
from cdpr_core.wrench import FieldGains, desired_wrench


def _compiled(n, lo, hi, **cfg) -> ForceDistributor:
    return ForceDistributor(n, lo, hi, DistributorConfig(backend=Backend.COMPILED, **cfg))


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n=st.sampled_from([1, 2, 3, 6]),
    m=st.integers(1, 12),
    drop=st.integers(0, 3),
    log_cond=st.floats(0.0, 8.0),
)
def test_rank_equals_numpy_svd(seed, n, m, drop, log_cond):
    """Including exactly rank-deficient A^T (rows replaced by combinations of others) and
    condition numbers 1 .. 1e8 around the 1e6 threshold (singular values set by an SVD), so
    both the Cholesky shortcut and the eigen-decomposition decide."""
    rng = np.random.default_rng(seed)
    AT = rng.normal(size=(n, m))
    if min(n, m) > 1:
        U, _, Vt = np.linalg.svd(AT, full_matrices=False)
        AT = (U * np.logspace(0.0, -log_cond, min(n, m))) @ Vt
    for k in range(min(drop, n - 1)):
        AT[k] = rng.normal() * AT[-1] + (rng.normal() * AT[-2] if n > 2 else 0.0)
    s = np.linalg.svd(AT, compute_uv=False)
    rank = int(np.sum(s > 1e-6 * s[0]))
    near = np.any(np.abs(np.log10(s / s[0] / 1e-6)) < 1e-6)  # on the threshold: either answer
    lo, hi = np.full(m, 1.0), np.full(m, 100.0)
    res = _compiled(n, lo, hi).compute(AT, -AT @ np.full(m, 50.0))
    assert res.rank == rank or near


def test_compiled_and_numpy_agree_on_the_shipped_robot_sizes():
    """Both backends on the same problems: same producer, forces within 1e-9 f_max."""
    for k in range(300):
        n = (2, 3, 6)[k % 3]
        pr = make_problem(77_000 + k, n, n + k % 5, 0.4)
        for method in (Method.AUTO, Method.NEAREST_CORNER):
            a = _compiled(n, pr.lo, pr.hi, method=method).compute(pr.AT, pr.w)
            cfg = DistributorConfig(method=method, backend=Backend.NUMPY)
            b = ForceDistributor(n, pr.lo, pr.hi, cfg).compute(pr.AT, pr.w)
            assert a.producer is b.producer and a.status == b.status and a.rank == b.rank
            np.testing.assert_allclose(a.forces, b.forces, rtol=0, atol=1e-9 * pr.hi.max())


def test_missing_library_falls_back_to_numpy_and_says_why(monkeypatch):
    monkeypatch.setattr(compiled, "_lib", None)
    monkeypatch.setattr(compiled, "_why", "_distribute.so is not built (test)")
    d = ForceDistributor(2, np.full(4, 5.0), np.full(4, 150.0))
    assert d.backend is Backend.NUMPY and "not built (test)" in d.backend_note
    pr = make_problem(3, 2, 4)
    assert d.compute(pr.AT, pr.w).forces.shape == (4,)
    with pytest.raises(InputError, match=r"backend 'compiled' unavailable: .*not built"):
        _compiled(2, np.full(4, 5.0), np.full(4, 150.0))


def test_robots_beyond_the_kernel_limits_run_on_numpy():
    big = ForceDistributor(2, np.full(21, 5.0), np.full(21, 150.0))
    assert big.backend is Backend.NUMPY and "limits" in big.backend_note
    with pytest.raises(InputError, match="limits"):
        _compiled(7, np.full(8, 5.0), np.full(8, 150.0))
    assert ForceDistributor(6, np.full(20, 5.0), np.full(20, 150.0)).backend is Backend.COMPILED


def test_slack_qp_method_needs_no_kernel_and_auto_qp_uses_it_for_the_feasible_stage():
    lo, hi = np.full(4, 5.0), np.full(4, 150.0)
    assert ForceDistributor(2, lo, hi, DistributorConfig(method="slack_qp")).backend == "numpy"
    d = ForceDistributor(2, lo, hi, DistributorConfig(method="auto_qp"))
    assert d.backend is Backend.COMPILED
    pr = make_problem(11, 2, 4, spread=2.0)  # far outside: the QP takes over
    res = d.compute(pr.AT, pr.w)
    assert res.producer is Producer.SLACK_QP and not res.wrench_met


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_feasible_forces_checks_its_inputs(backend):
    d = ForceDistributor(2, np.full(4, 5.0), np.full(4, 150.0), DistributorConfig(backend=backend))
    with pytest.raises(InputError, match="expected A"):
        d.feasible_forces(np.ones(4), np.zeros(2))
    with pytest.raises(InputError, match="NaN"):
        d.feasible_forces(np.full((2, 4), np.nan), np.zeros(2))


def test_baseline_build_without_cpu_clones_matches_the_references(tmp_path, monkeypatch):
    """This CPU always runs the AVX2 clone; the portable code path (other CPUs, other
    architectures) is built here with -DCDPR_NO_CLONES and checked against the brute-force
    nearest corner and the numpy backend."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    csrc = Path(compiled.__file__).parent / "csrc"
    src = [str(csrc / f) for f in ("distribute.c", "controller.c", "fk.c")]  # as setup.py
    lib = tmp_path / "libdistribute_baseline.so"
    cmd = [cc, "-O3", "-fno-math-errno", "-shared", "-fPIC", "-DCDPR_NO_CLONES", *src]
    subprocess.run([*cmd, "-o", str(lib), "-lm"], check=True)
    monkeypatch.setattr(compiled, "_lib", compiled.bind(ctypes.CDLL(str(lib))))
    for k in range(60):
        n = (2, 3, 6)[k % 3]
        pr = make_problem(91_000 + k, n, min(n + k % 7, 12), 0.6)
        for method in (Method.AUTO, Method.NEAREST_CORNER):
            a = _compiled(n, pr.lo, pr.hi, method=method, p=8.0).compute(pr.AT, pr.w)
            cfg = DistributorConfig(method=method, p=8.0, backend=Backend.NUMPY)
            b = ForceDistributor(n, pr.lo, pr.hi, cfg).compute(pr.AT, pr.w)
            assert a.producer is b.producer
            np.testing.assert_allclose(a.forces, b.forces, rtol=0, atol=1e-9 * pr.hi.max())
            if a.producer is Producer.NEAREST_CORNER and np.linalg.cond(pr.AT) < 1e3:
                ref = nearest_corner_ref(pr.AT, pr.w, pr.lo, pr.hi, 8.0)
                np.testing.assert_allclose(a.forces, ref, rtol=0, atol=1e-8 * pr.hi.max())


def _random_robot(rng: np.random.Generator, dof: int, m: int):
    d = 3 if dof == 6 else 2
    spec = dict(
        name=f"random_dof{dof}",
        dof=dof,
        base_anchors=rng.uniform(-2.0, 2.0, (m, d)).tolist(),
        f_min=1.0,
        f_max=100.0,
        mass=float(rng.uniform(0.5, 20.0)),
        gravity=rng.normal(0.0, 5.0, d).tolist(),
    )
    if dof != 2:
        spec["platform_anchors"] = rng.uniform(-0.3, 0.3, (m, d)).tolist()
    if dof == 3:
        spec["inertia"] = float(rng.uniform(0.01, 1.0))
    if dof == 6:
        q = rng.normal(size=(3, 3))
        spec["inertia"] = (q @ q.T + 0.1 * np.eye(3)).tolist()  # symmetric positive definite
    return robot_from_dict(spec)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31), dof=st.sampled_from([2, 3, 6]), m=st.integers(1, 10))
def test_compiled_controller_equals_geometry_and_wrench(seed, dof, m):
    """csrc/controller.c against geometry.structure_matrix (eq. 3) and wrench.desired_wrench
    (eqs. 4, 14, 15): random robots, poses on both sides of the conic switch rho0,
    velocities with gyroscopic terms."""
    rng = np.random.default_rng(seed)
    robot = _random_robot(rng, dof, m)
    size = robot.pose_size
    gains = FieldGains(*rng.uniform(0.1, 500.0, 6))
    goal = rng.uniform(-1.0, 1.0, size)
    x = goal + rng.normal(0.0, 0.3, size) * rng.choice([0.1, 1.0, 5.0])
    x_dot = rng.normal(0.0, 2.0, size)
    cc = compiled.CompiledController(robot, goal, gains)
    AT, w = np.full((robot.n, m), np.nan), np.full(robot.n, np.nan)
    assert cc.wrench(x, x_dot, AT, w) == 0
    np.testing.assert_allclose(AT, structure_matrix(robot, x), rtol=0, atol=1e-13)
    w_ref = desired_wrench(robot, x, x_dot, goal, gains)
    np.testing.assert_allclose(w, w_ref, rtol=1e-12, atol=1e-12 * (1.0 + np.abs(w_ref).max()))


@pytest.mark.parametrize("robot_file", ["paper_r2_frame.yaml", "ipanema1.yaml"])
def test_compiled_controller_step_equals_the_numpy_step(robot_file):
    """controller_step on the compiled backend (C geometry, wrench and kernel) against the
    all-numpy backend, along poses across the robot's workspace, and the same safe hold
    with the same reason at a singular pose (the platform on a base anchor)."""
    robot = load_robot(resolve_robot_file(f"config/robots/{robot_file}"))
    rng = np.random.default_rng(7)
    gains = FieldGains()
    lo, hi = robot.f_min, robot.f_max
    dists = {
        b: ForceDistributor(robot.n, lo, hi, DistributorConfig(backend=b, p=20.0))
        for b in (Backend.COMPILED, Backend.NUMPY)
    }
    goal = np.zeros(robot.pose_size)
    goal[: robot.b.shape[1]] = robot.b.mean(axis=0)
    for _ in range(200):
        x = goal + rng.normal(0.0, 0.2, robot.pose_size)
        x_dot = rng.normal(0.0, 0.5, robot.pose_size)
        a, wa = controller_step(robot, dists[Backend.COMPILED], x, x_dot, goal, gains)
        b, wb = controller_step(robot, dists[Backend.NUMPY], x, x_dot, goal, gains)
        assert a.producer is b.producer
        np.testing.assert_allclose(wa, wb, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(a.forces, b.forces, rtol=0, atol=1e-8 * hi.max())
    x = goal.copy()
    x[: robot.b.shape[1]] = robot.b[1] - robot.p[1]  # cable 1 has zero length
    a, _ = controller_step(robot, dists[Backend.COMPILED], x, goal * 0, goal, gains)
    b, _ = controller_step(robot, dists[Backend.NUMPY], x, goal * 0, goal, gains)
    assert a.producer is b.producer is Producer.SAFE_HOLD
    assert a.status == b.status and "cable 1 has zero length" in a.status
    np.testing.assert_array_equal(a.forces, b.forces)
    x[0] = np.nan
    a, _ = controller_step(robot, dists[Backend.COMPILED], x, goal * 0, goal, gains)
    assert a.producer is Producer.SAFE_HOLD and "NaN" in a.status
