"""cdpr_core.cell_estimator (ROS-free): joint states mapped by name, decoded by the winch
formulas (checked per cable against cdpr_core.robot's scalar functions), the pose estimator
(compiled and numpy) against known poses, the setpoint window against a brute-force
minimum, and the detector pipeline of bench/detector.py on a short closed-loop run with the
cell's noise: no false detection, a break detected within 5 ms."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdpr_core.break_detector import BreakDetector
from cdpr_core.cell_estimator import (
    JointMap,
    PoseEstimator,
    SetpointWindow,
    WinchArrays,
    detector_residuals,
)
from cdpr_core.errors import InputError
from cdpr_core.forward_kinematics import cable_lengths
from cdpr_core.robot import (
    cable_length_from_joint,
    effort_from_tension,
    load_robot,
    resolve_robot_file,
    robot_from_dict,
    tension_from_effort,
)

ROOT = Path(__file__).resolve().parents[1]
R2 = load_robot(resolve_robot_file("paper_r2_frame"))
IPANEMA = load_robot(resolve_robot_file("ipanema1"))


def _solvers() -> list[bool]:
    from cdpr_core.compiled import load

    return [False, True] if load()[0] is not None else [False]


def _names(robot) -> tuple[str, ...]:
    return tuple(w.joint for w in robot.winches)


@pytest.mark.parametrize("robot", [R2, IPANEMA], ids=lambda r: r.name)
def test_decode_maps_by_name_with_the_winch_formulas(robot):
    rng = np.random.default_rng(1)
    m = robot.m
    q, qd, eff = rng.normal(size=m), rng.normal(size=m), rng.normal(size=m)
    perm = rng.permutation(m)
    names = tuple(_names(robot)[i] for i in perm)
    rho, rate, f = JointMap(robot).decode(names, q[perm], qd[perm], eff[perm])
    for i, w in enumerate(robot.winches):  # reference: the scalar formulas, cable by cable
        assert rho[i] == pytest.approx(cable_length_from_joint(w, q[i]), abs=1e-14)
        step = cable_length_from_joint(w, q[i] + qd[i]) - cable_length_from_joint(w, q[i])
        assert rate[i] == pytest.approx(step, abs=1e-12)
        assert f[i] == pytest.approx(tension_from_effort(w, eff[i]), rel=1e-14)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e5, 1e5), min_size=5, max_size=5))
def test_efforts_are_effort_from_tension(forces):
    f = np.array(forces)
    want = [effort_from_tension(w, fi) for w, fi in zip(R2.winches, f, strict=True)]
    np.testing.assert_allclose(WinchArrays(R2).efforts(f), want, rtol=1e-15, atol=1e-300)


@pytest.mark.parametrize(
    "change,reason",
    [
        (lambda n, p, v, e: (n[:-1], p[:-1], v[:-1], e[:-1]), "missing joints ['winch_4']"),
        (lambda n, p, v, e: ((*n[:-1], "motor"), p, v, e), "unknown joints ['motor']"),
        (lambda n, p, v, e: ((*n, n[0]), [*p, 0], [*v, 0], [*e, 0]), "repeated joint names"),
        (lambda n, p, v, e: (n, p, v[:2], e), "5 joint names but 5 positions, 2 velocities"),
        (lambda n, p, v, e: (n, p, v, []), "0 efforts"),
        (lambda n, p, v, e: (n, [math.nan, *p[1:]], v, e), "NaN or Inf"),
        (lambda n, p, v, e: (n, p, v, [math.inf, *e[1:]]), "NaN or Inf"),
        (lambda n, p, v, e: (n, [1000000000.0, *p[1:]], v, e), "out of bounds"),
        (lambda n, p, v, e: (n, p, v, [1e300, *e[1:]]), "out of bounds"),
    ],
)
def test_bad_joint_states_raise_a_reason(change, reason):
    names, zeros = _names(R2), [0.0] * R2.m
    jm = JointMap(R2)
    args = change(names, list(zeros), list(zeros), list(zeros))
    for _ in range(2):  # the second time from the cache: the same reason
        with pytest.raises(InputError, match=reason.replace("[", r"\[").replace("(", r"\(")):
            jm.decode(*args)


@pytest.mark.parametrize("compiled", _solvers())
@pytest.mark.parametrize("robot", [R2, IPANEMA], ids=lambda r: r.name)
def test_estimator_finds_known_poses_warm_and_cold(robot, compiled):
    est = PoseEstimator(robot, compiled=compiled)
    centre = np.zeros(robot.pose_size)
    centre[: robot.workspace.shape[0]] = robot.workspace.mean(axis=1)
    rng = np.random.default_rng(2)
    intact = np.ones(robot.m, bool)
    for k in range(20):
        x = centre + rng.uniform(-0.1, 0.1, robot.pose_size) * (k > 0)
        if robot.dof == 6:
            x[3:] = rng.uniform(-0.05, 0.05, 3)
        e = est.update(cable_lengths(robot, x), np.zeros(robot.m), intact)
        assert e.ok and e.status == "ok", e.status
        np.testing.assert_allclose(e.x, x, atol=1e-9)
        assert e.cold == (k == 0)
    est.reset()
    intact[0] = False  # a broken cable: its length is garbage, it is left out
    rho = cable_lengths(robot, x)
    rho[0] += 0.3
    e = est.update(rho, np.zeros(robot.m), intact)
    assert e.ok and e.cold and not e.used[0]
    np.testing.assert_allclose(e.x, x, atol=1e-9)


@pytest.mark.parametrize("compiled", _solvers())
def test_estimator_refuses_inconsistent_lengths_then_restarts_cold(compiled):
    est = PoseEstimator(R2, max_residual=0.01, compiled=compiled)
    x = np.array([0.5, 0.5])
    rho = cable_lengths(R2, x)
    intact = np.ones(R2.m, bool)
    assert est.update(rho, np.zeros(R2.m), intact).ok
    bad = rho.copy()
    bad[2] += 0.1  # no pose fits: RMS residual > 1 cm
    e = est.update(bad, np.zeros(R2.m), intact)
    assert not e.ok and e.x is None and "inconsistent lengths" in e.status
    e = est.update(rho, np.zeros(R2.m), intact)
    assert e.ok and e.cold


def test_estimator_velocity_is_the_least_squares_inverse():
    robot = robot_from_dict(dict(name="sq", dof=2, base_anchors=[[0, 0], [1, 0], [1, 1], [0, 1]],
                                 f_min=1, f_max=10, mass=1))  # fmt: skip
    x, xd = np.array([0.5, 0.5]), np.array([0.2, -0.1])
    # at the centre the unit vectors are (+-1, +-1)/sqrt(2): rho_dot = -u_i . xd exactly
    u = (x - robot.b) / np.linalg.norm(x - robot.b, axis=1)[:, None]
    rate = u @ xd
    e = PoseEstimator(robot, compiled=False).update(cable_lengths(robot, x), rate,
                                                    np.ones(4, bool))  # fmt: skip
    np.testing.assert_allclose(e.x_dot, xd, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0.0, 0.05), st.floats(0.0, 100.0)), min_size=1, max_size=40),
    st.floats(0.0, 0.06),
)
def test_setpoint_window_minimum_against_brute_force(pushes, now):
    pushes = sorted(pushes)
    window = 0.006
    w = SetpointWindow(1, window)
    for t, f in pushes:
        w.push(t, np.array([f]))
    # brute force: the setpoint in force at each instant of (now - window, now]
    start = now - window
    applying_at_start = [f for t, f in pushes if t <= start]
    got = w.minimum(now)[0]
    if not applying_at_start:
        assert math.isnan(got)
        return
    values = [applying_at_start[-1]] + [f for t, f in pushes if start < t <= now]
    assert got == min(values)


def test_a_length_no_pose_has_is_evidence_of_that_cable_at_once():
    """A measured length <= 0 (a broken cable's drum reeled in past zero) fails the solve;
    its residual is +inf all the same, so the detector names that cable after exactly
    ``debounce`` samples, even before any setpoint history exists (no slack evidence)."""
    x = np.array([0.35, 0.8])
    rho = cable_lengths(R2, x)
    used = np.ones(R2.m, bool)
    est = PoseEstimator(R2).update(rho, np.zeros(R2.m), used)
    plain = detector_residuals(R2, est.fk, est.used, 0.0025)
    np.testing.assert_array_equal(detector_residuals(R2, est.fk, est.used, 0.0025, rho), plain)
    bad = rho.copy()
    bad[1] = -3.0
    det = BreakDetector(R2.m, tension_low=2.5, setpoint_high=4.0, residual_max=0.005,
                        runaway_rate=2.0, debounce=3)  # fmt: skip
    nan = np.full(R2.m, np.nan)  # no setpoint history, no tensions: no slack evidence
    for k in range(3):
        est = PoseEstimator(R2).update(bad, np.zeros(R2.m), used)
        assert not est.ok
        e = detector_residuals(R2, est.fk, est.used, 0.0025, bad)
        assert e[1] == math.inf and not np.isinf(np.delete(e, 1)).any()
        found = det.update(nan, nan, e, np.zeros(R2.m))
        assert [(f.cable, f.kinds) for f in found] == ([(1, ("length",))] if k == 2 else [])


def _bench():
    spec = importlib.util.spec_from_file_location("bench_detector", ROOT / "bench/detector.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_detector"] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_detector_pipeline_no_false_detection_and_a_fast_break():
    b = _bench()
    rng = np.random.default_rng(4)
    th = b.Thresholds.node_defaults()  # the sim's cell model, the node's thresholds
    rescue = b.run(R2, b.START, b.EPISODE, rng, th, known_broken=frozenset({1}))
    assert rescue.false == [] and rescue.fk_failures == 0
    rest = b.run(R2, b.GOAL, 2.0, rng, th)
    assert rest.false == []
    for cable in range(R2.m):
        o = b.run(R2, b.GOAL, 0.35, rng, th, break_at=(cable, 0.3))
        assert o.false == [] and [c for _, c, _ in o.detected] == [cable]
        assert o.detected[0][0] - 0.3 <= 0.005  # 1 ms delay + debounce 3 at 1 kHz


@pytest.mark.skipif(True not in _solvers(), reason="compiled kernel not built")
@pytest.mark.parametrize("robot", [R2, IPANEMA], ids=lambda r: r.name)
def test_compiled_pose_rate_matches_the_numpy_least_squares(robot):
    from cdpr_core.compiled import CompiledFk
    from cdpr_core.forward_kinematics import pose_rate

    fk = CompiledFk(robot)
    rng = np.random.default_rng(6)
    centre = np.zeros(robot.pose_size)
    centre[: robot.workspace.shape[0]] = robot.workspace.mean(axis=1)
    for _ in range(20):
        x = centre + rng.uniform(-0.1, 0.1, robot.pose_size)
        rate = rng.normal(size=robot.m)
        intact = np.ones(robot.m, bool)
        intact[rng.integers(robot.m)] = False
        want = pose_rate(robot, x, rate, intact)
        np.testing.assert_allclose(fk.rate(x, rate, intact), want, atol=1e-12)
