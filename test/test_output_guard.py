"""Issue #14 part A: nothing non-finite or out of bounds leaves the controller.

* the output guard (controller.guard_forces) replaces any bad result by the safe hold and
  names the cause;
* the nearest corner stays finite for any finite input, on both backends, against a
  60-digit decimal evaluation of eqs. 11-13 (projections, no Gram identity, no log domain);
* a property test drives random finite extreme states (1e-300 .. 1e300, mixed signs, with
  and without breaks) through controller_step on both backends and every method, and
  asserts the guard's invariant on what the methods themselves return;
* the slack QP never republishes an old solution when OSQP refuses its data;
* the health classification /diagnostics uses, on real situations.
"""

from __future__ import annotations

from decimal import Decimal, localcontext
from itertools import product

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from strategies import ROBOT_DIR_HINT

from cdpr_core.controller import controller_step, guard_forces, safe_hold
from cdpr_core.distribution import (
    DistributionResult,
    DistributorConfig,
    ForceDistributor,
    Method,
    Producer,
    nearest_corner,
)
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import load_robot
from cdpr_core.wrench import FieldGains
from cdpr_force_node.health import ERROR, OK, WARN, control_health

BACKENDS = ["numpy", "compiled"]
ROBOTS = {
    name: load_robot(ROBOT_DIR_HINT / f"{name}.yaml") for name in ("paper_r2_frame", "ipanema1")
}
PLANAR_4 = load_robot(ROBOT_DIR_HINT / "paper_planar_4.yaml")  # dof 2, 4 cables


def _invariant(forces, active, lo, hi) -> None:
    """Finite; an intact cable in [f_min, f_max]; a removed cable exactly 0 N."""
    f = np.asarray(forces)
    assert f.shape == lo.shape
    assert np.all(np.isfinite(f)), f
    assert np.all(f[~active] == 0.0), f
    assert np.all(f[active] >= lo[active]) and np.all(f[active] <= hi[active]), (f, lo, hi)


def _centre(robot) -> np.ndarray:
    x = np.zeros(robot.pose_size)
    x[: robot.workspace.shape[0]] = robot.workspace.mean(axis=1)
    return x


def _dist(robot, backend, method=Method.AUTO, lo=5.0, hi=150.0) -> ForceDistributor:
    cfg = DistributorConfig(method=method, backend=backend)
    return ForceDistributor(robot.n, np.full(robot.m, lo), np.full(robot.m, hi), cfg)


# ---- the guard ---------------------------------------------------------------------------


def _result(forces, producer=Producer.PUNCTURE, residual=(0.0, 0.0)):
    return DistributionResult(np.asarray(forces, float), producer, True, np.asarray(residual))


@pytest.mark.parametrize(
    ("forces", "broken", "needle"),
    [
        ([np.nan, 50.0, 50.0, 50.0], (), "nan N on cable 0"),
        ([50.0, np.inf, 50.0, 50.0], (), "inf N on cable 1"),
        ([50.0, 50.0, -np.inf, 50.0], (), "-inf N on cable 2"),
        ([50.0, 50.0, 50.0, 150.5], (), "150.5 N on cable 3, outside [5, 150] N"),
        ([4.0, 50.0, 50.0, 50.0], (), "4 N on cable 0, outside"),
        ([50.0, 50.0, 1.0, 50.0], (2,), "1 N on removed cable 2"),
        ([50.0, 50.0, 5.0, 50.0], (2,), "5 N on removed cable 2"),
        ([50.0, 50.0, 50.0], (), "(3,) forces for 4 cables"),
    ],
)
def test_guard_replaces_bad_forces_by_the_safe_hold_and_names_the_cause(forces, broken, needle):
    dist = _dist(PLANAR_4, "numpy")
    for i in broken:
        dist.remove_cable(i)
    w = np.array([1.0, -2.0])
    res, w_out, cause = guard_forces(_result(forces), w, dist)
    assert needle in cause and cause.startswith("puncture")
    assert res.producer is Producer.SAFE_HOLD and not res.wrench_met
    assert res.status == f"output guard: {cause}"
    expected = np.where(dist.active, 5.0, 0.0)
    np.testing.assert_array_equal(res.forces, expected)
    np.testing.assert_array_equal(w_out, w)


@pytest.mark.parametrize(
    ("w", "residual"),
    [([np.nan, 0.0], [0.0, 0.0]), ([0.0, 1.0], [np.inf, 0.0]), ([1e308, 1e308], [1e308, 1e308])],
)
def test_guard_rejects_a_non_finite_wrench_or_residual(w, residual):
    dist = _dist(PLANAR_4, "numpy")
    w = np.asarray(w, float)
    res, w_out, cause = guard_forces(_result([50.0] * 4, residual=residual), w, dist)
    finite = bool(np.isfinite(w).all() and np.isfinite(residual).all())
    assert (cause == "") is finite
    if not finite:
        assert "non-finite wrench or residual" in cause
        assert np.isfinite(w_out).all() and np.isfinite(res.residual).all()


def test_guard_passes_good_results_through_unchanged():
    dist = _dist(PLANAR_4, "numpy")
    dist.remove_cable(1)
    good = _result([5.0, 0.0, 150.0, 77.0])
    w = np.zeros(2)
    res, w_out, cause = guard_forces(good, w, dist)
    assert res is good and w_out is w and cause == ""
    held = safe_hold(dist, w, "stale state")
    assert guard_forces(held, w, dist)[0] is held


# ---- the nearest corner stays finite -----------------------------------------------------


def _nearest_corner_decimal(AT, w, lo, hi, p) -> np.ndarray:
    """Eqs. 11-13 in 60-digit decimals: d_j = |F_E,j - F_P,j| = |A^T+ (A^T F_E,j + w)|
    (the projection onto S), g_j = (L / d_j)^p. pinv(A^T) only depends on the geometry."""
    pinv = np.linalg.pinv(AT)
    with localcontext() as ctx:
        ctx.prec, ctx.Emax, ctx.Emin = 60, 10**9, -(10**9)
        D = lambda x: Decimal(float(x))  # noqa: E731
        Pv = [[D(x) for x in row] for row in pinv]
        A = [[D(x) for x in row] for row in AT]
        wd = [D(x) for x in w]
        FE = list(product(*zip(lo, hi, strict=True)))
        d = []
        for F in FE:
            e = [sum(A[r][c] * D(F[c]) for c in range(len(F))) + wd[r] for r in range(len(wd))]
            g = [sum(Pv[c][r] * e[r] for r in range(len(e))) for c in range(len(F))]
            d.append(sum(x * x for x in g).sqrt())
        L = sum(d)
        P = Decimal(repr(float(p)))
        g = [(L / dj) ** P for dj in d]
        G = sum(g)
        return np.array(
            [
                float(sum(gj * D(F[c]) for gj, F in zip(g, FE, strict=True)) / G)
                for c in range(len(lo))
            ]
        )


def _nc(backend, AT, w, lo, hi, p):
    if backend == "numpy":
        return nearest_corner(AT, w, lo, hi, p)
    cfg = DistributorConfig(method=Method.NEAREST_CORNER, backend="compiled", p=p)
    res = ForceDistributor(AT.shape[0], lo, hi, cfg).compute(AT, w)
    assert res.producer is Producer.NEAREST_CORNER
    return res.forces


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("scale", [1e-300, 1e-150, 1.0, 1e150, 1e153, 1e200, 1e300])
@pytest.mark.parametrize("p", [2.0, 20.0])
def test_nearest_corner_is_finite_and_exact_at_any_scale(backend, scale, p):
    """The problem scaled as a whole (wrench and box): the answer scales with it."""
    AT = structure_matrix(PLANAR_4, np.array([0.6, 0.3]))
    lo, hi = np.full(4, 5.0) * scale, np.full(4, 150.0) * scale
    w = np.array([300.0, -900.0]) * scale  # outside the WFW: the corners' weights matter
    f = _nc(backend, AT, w, lo, hi, p)
    ref = _nearest_corner_decimal(AT, w, lo, hi, p)
    assert np.all(np.isfinite(f)) and np.all(f >= lo) and np.all(f <= hi)
    np.testing.assert_allclose(f, ref, rtol=1e-9, atol=0)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dof", [2, 6])
@pytest.mark.parametrize("big", [1e152, 1e153, 1e160, 1e250, 1e300, 1.7e308])
def test_nearest_corner_of_a_huge_wrench_is_the_box_centre(backend, dof, big):
    """|w| >> the box: every corner is equally far from S (to 1e-140 relative), so the
    weights are equal and f is the box centre (the issue: NaN from 1e153 on)."""
    robot = ROBOTS["paper_r2_frame" if dof == 2 else "ipanema1"]
    AT = structure_matrix(robot, _centre(robot))
    w = np.where(np.arange(robot.n) % 2 == 0, big, -big)
    lo, hi = np.full(robot.m, 10.0), np.full(robot.m, 720.0)
    f = _nc(backend, AT, w, lo, hi, 20.0)
    np.testing.assert_allclose(f, 365.0, rtol=1e-9)


# ---- the property test through controller_step -------------------------------------------

magnitudes = st.floats(-300.0, 308.2).map(lambda e: 10.0**e)  # up to 1.6e308
extreme = st.tuples(st.sampled_from([-1.0, 1.0]), magnitudes, st.booleans()).map(
    lambda t: t[0] * t[1] if t[2] else t[0] * t[1] * 1e-3
)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("robot_name", list(ROBOTS))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_extreme_states_never_yield_bad_forces(backend, robot_name, data):
    robot = ROBOTS[robot_name]
    method = data.draw(st.sampled_from(list(Method)), label="method")
    dist = _dist(robot, backend, method, float(robot.f_min.min()), float(robot.f_max.max()))
    broken = data.draw(st.sets(st.integers(0, robot.m - 1), max_size=robot.m), label="broken")
    for i in sorted(broken):
        dist.remove_cable(i)
    k = robot.pose_size
    mixed = st.lists(st.one_of(extreme, st.floats(-1.0, 1.0)), min_size=k, max_size=k)
    x = np.array(data.draw(mixed, label="x"))
    x_dot = np.array(data.draw(mixed, label="x_dot"))
    goal = _centre(robot)
    res, w = controller_step(robot, dist, x, x_dot, goal, FieldGains())
    # what the methods return is already fine: the guard only catches what nothing else did
    _invariant(res.forces, dist.active, dist.f_min, dist.f_max)
    assert np.all(np.isfinite(w)) and np.all(np.isfinite(res.residual))
    out, _, cause = guard_forces(res, w, dist)
    assert cause == "" and out is res
    _invariant(out.forces, dist.active, dist.f_min, dist.f_max)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("robot_name", list(ROBOTS))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_extreme_wrenches_never_yield_bad_forces(backend, robot_name, data):
    """The distributor on extreme finite wrenches at ordinary poses, every method."""
    robot = ROBOTS[robot_name]
    method = data.draw(st.sampled_from(list(Method)), label="method")
    dist = _dist(robot, backend, method, float(robot.f_min.min()), float(robot.f_max.max()))
    for i in sorted(data.draw(st.sets(st.integers(0, robot.m - 1), max_size=3), label="broken")):
        dist.remove_cable(i)
    x = _centre(robot)
    w = np.array(data.draw(st.lists(extreme, min_size=robot.n, max_size=robot.n), label="w"))
    res = dist.compute(structure_matrix(robot, x), w)
    _invariant(res.forces, dist.active, dist.f_min, dist.f_max)
    assert guard_forces(res, w, dist)[2] == ""


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("feasible", ["puncture", "improved_closed_form"])
def test_a_wrench_near_the_float_limit_is_not_tried_by_the_feasible_methods(backend, feasible):
    """Found by bench/extreme_campaign.py: f0 = -A^+T w overflowed, the puncture method
    returned NaN on every cable, labelled puncture (the guard caught it)."""
    robot = ROBOTS["ipanema1"]
    cfg = DistributorConfig(backend=backend, feasible_method=feasible)
    dist = ForceDistributor(robot.n, robot.f_min, robot.f_max, cfg)
    AT = structure_matrix(robot, _centre(robot))
    w = np.array([-2.8e-218, -6.6e-276, 2.3e-30, 8.5254799393255598e307, -4.5e105, -6.6e70])
    res = dist.compute(AT, w)
    assert res.producer is Producer.NEAREST_CORNER and not res.wrench_met
    _invariant(res.forces, dist.active, dist.f_min, dist.f_max)
    assert guard_forces(res, w, dist)[2] == ""


# ---- the slack QP never republishes an old solution ---------------------------------------


@pytest.mark.parametrize("scale", [1e31, 1e40, 1e300])
def test_slack_qp_refusing_its_data_falls_back_to_the_nearest_corner(scale):
    robot = ROBOTS["paper_r2_frame"]
    dist = _dist(robot, "numpy", Method.SLACK_QP)
    AT = structure_matrix(robot, np.array([0.1, 0.1]))
    first = dist.compute(AT, np.array([0.0, 50.0]))
    assert first.producer is Producer.SLACK_QP
    w = np.array([0.3, -1.0]) * scale
    res = dist.compute(AT, w)
    assert res.producer is Producer.NEAREST_CORNER and not res.wrench_met
    assert res.status.startswith("slack QP failed")
    np.testing.assert_allclose(res.forces, nearest_corner(AT, w, 5.0, 150.0, 20.0), rtol=1e-12)
    level, message = control_health(res, robot.n, robot.m, w)
    assert level == ERROR and "method failure" in message
    again = dist.compute(AT, np.array([0.0, 50.0]))  # and it recovers
    assert again.producer is Producer.SLACK_QP
    np.testing.assert_allclose(again.forces, first.forces, atol=1e-6)


# ---- honest diagnostics --------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_health_names_each_situation(backend):
    robot = PLANAR_4
    gains, goal = FieldGains(), _centre(robot)
    still = np.zeros(2)

    def health(dist, x, v=still):
        res, w = controller_step(robot, dist, np.asarray(x, float), v, goal, gains)
        res, w, _ = guard_forces(res, w, dist)
        return control_health(res, robot.n, int(dist.active.sum()), w)

    dist = _dist(robot, backend)
    assert health(dist, goal + 0.01)[0] == OK
    level, msg = health(dist, goal, np.array([1e3, 0.0]))  # outside the WFW
    assert level == WARN and "outside the WFW" in msg and "residual" in msg
    # the platform on a pulley: cable i has zero length
    b = robot.b[2][: robot.pose_size]  # point mass: p_i = 0
    level, msg = health(dist, b)
    assert level == ERROR and "singular pose" in msg and "cable 2" in msg
    one = _dist(robot, backend)
    for i in (0, 1, 2):
        one.remove_cable(i)
    level, msg = health(one, goal + 0.01)
    assert level == ERROR and "fewer intact cables (1) than DOF (2)" in msg
    none = _dist(robot, backend)
    for i in range(robot.m):
        none.remove_cable(i)
    level, msg = health(none, goal + 0.01)
    assert level == ERROR and "all cables broken" in msg
    bad = _result([np.nan] * 4, Producer.NEAREST_CORNER)
    level, msg = control_health(guard_forces(bad, np.zeros(2), dist)[0], 2, 4)
    assert level == ERROR and msg.startswith("output guard: nearest_corner commanded nan N")


# ---- the node: the guard is the last step of the tick, /diagnostics names the situation ----


def _node_case(ros_domain, rt_io, backend, state, broken=(), method="auto"):
    """A ForceNode in this process (timer loop mode, never spun): ``state`` = (x, x_dot) is
    injected as the latest state, one tick runs, then /diagnostics is published. Returns the
    published setpoints (forces, method name) and the diagnostic status."""
    rclpy = pytest.importorskip("rclpy")
    pytest.importorskip("cdpr_msgs")
    import time

    import cdpr_force_node.node as force_node

    rclpy.init(args=["--ros-args", "-p", "loop_mode:=timer", "-p", f"rt_io:={rt_io}",
                     "-p", f"backend:={backend}", "-p", f"method:={method}"])  # fmt: skip
    node = force_node.ForceNode()
    try:
        sent, diags = [], []
        if node._io is not None:
            real = node._io.publish
            node._io.publish = lambda res, *a: (
                sent.append((res.forces.copy(), a[-1])),
                real(res, *a),
            )
        else:
            real = node.pub_setpoint.publish
            node.pub_setpoint.publish = lambda m: (
                sent.append((np.array(m.forces), m.method_name)),
                real(m),
            )
        node.pub_diag.publish = diags.append
        x, xd = (np.asarray(v, float) for v in state)
        intact = tuple(i not in broken for i in range(node.robot.m))
        node.latest_state = (x, xd, (1, 0), time.monotonic(), intact, 0)
        node.tick()
        st = node._stats  # one cycle, as if at the target rate (no rate warning)
        st.window_start = time.monotonic() - st.window_cycles / node.rt_params.control_rate
        node._publish_diagnostics()
        return node, sent, diags[-1].status[0]
    finally:
        node.stop()  # frees the compiled I/O and its publisher thread first, as main() does
        node.destroy_node()
        rclpy.try_shutdown()


@pytest.mark.parametrize("rt_io", ["rclpy", "compiled"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_node_publishes_bounded_forces_for_a_huge_velocity(ros_domain, rt_io, backend):
    """The issue: |v| >= 1e153 made NaN on every cable of both topics, /diagnostics OK."""
    node, sent, status = _node_case(ros_domain, rt_io, backend, ([0.5, 0.5], [1e153, -1e153]))
    ((forces, name),) = sent
    _invariant(forces, np.ones(node.robot.m, bool), node.robot.f_min, node.robot.f_max)
    assert name == "nearest_corner"
    assert status.level == b"\x01" and "outside the WFW" in status.message


@pytest.mark.parametrize("rt_io", ["rclpy", "compiled"])
def test_node_guard_trip_publishes_the_safe_hold_and_goes_error(ros_domain, rt_io, monkeypatch):
    import cdpr_force_node.node as force_node

    def nan_step(robot, dist, *args):
        return DistributionResult(
            np.full(robot.m, np.nan), Producer.PUNCTURE, True, np.zeros(robot.n)
        ), np.zeros(robot.n)

    monkeypatch.setattr(force_node, "controller_step", nan_step)
    node, sent, status = _node_case(ros_domain, rt_io, "numpy", ([0.5, 0.5], [0.0, 0.0]))
    ((forces, name),) = sent
    np.testing.assert_array_equal(forces, node.robot.f_min)
    assert name == "safe_hold"
    assert status.level == b"\x02" and "output guard tripped" in status.message
    assert "puncture commanded nan N on cable 0" in status.message
    values = {kv.key: kv.value for kv in status.values}
    assert values["guard_trips"] == "1"


@pytest.mark.parametrize(
    ("state", "broken", "method", "level", "needle"),
    [
        (([0.5, 0.5], [0.0, 0.0]), (), "auto", 0, "ok"),
        (([0.0, 0.0], [0.0, 0.0]), (), "auto", 2, "cable 0 has zero length"),  # on a pulley
        (([0.5, 0.5], [0.0, 0.0]), (0, 1, 2, 3), "auto", 2, "fewer intact cables (1) than DOF"),
        (([0.5, 0.5], [0.0, 0.0]), (0, 1, 2, 3, 4), "auto", 2, "all cables broken"),
        (([0.5, 0.5], [1e31, 1e31]), (), "slack_qp", 2, "method failure: slack QP failed"),
    ],
)
def test_node_diagnostics_name_the_situation(ros_domain, state, broken, method, level, needle):
    node, sent, status = _node_case(ros_domain, "rclpy", "numpy", state, broken, method)
    assert status.level == bytes([level]) and needle in status.message, status.message
    ((forces, name),) = sent
    active = np.array([i not in broken for i in range(node.robot.m)])
    _invariant(forces, active, node.robot.f_min, node.robot.f_max)
    if method == "slack_qp":
        assert name == "nearest_corner"  # never an old QP solution labelled slack_qp
