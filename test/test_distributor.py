"""ForceDistributor: method switching, residual reporting, cable removal, input
validation and singular poses, checked against the LP, the brute-force nearest corner and
the BVLS slack QP of ``references``, on both backends (the compiled kernel and numpy)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from references import lp_margin, min_norm_qp_r1, nearest_corner_ref, slack_qp_ref
from strategies import ROBOT_DIR_HINT, Problem, cablar, make_problem, problems

from cdpr_core.distribution import (
    DistributorConfig,
    FeasibleMethod,
    ForceDistributor,
    Method,
    Producer,
    nearest_corner,
    puncture,
)
from cdpr_core.errors import CdprError, InputError
from cdpr_core.geometry import structure_matrix
from cdpr_core.robot import load_robot
from cdpr_core.wrench import gravity_wrench

BOUNDARY = 1e-7

# every test runs on the compiled kernel and on the numpy reference
pytestmark = pytest.mark.parametrize("backend", ["compiled", "numpy"])


def _cls(AT, w, lo, hi) -> int:
    t = lp_margin(AT, w, lo, hi)
    return 0 if abs(t) <= BOUNDARY * float(np.max(hi)) else (1 if t > 0 else -1)


def _check_common(res, AT, w, lo, hi):
    """Residual is A^T f + w, forces are in the box, wrench_met means residual ~ 0."""
    f = res.forces
    assert f.shape == (AT.shape[1],) and np.all(np.isfinite(f))
    assert np.all(f >= lo) and np.all(f <= hi + 1e-12 * float(np.max(hi)))
    np.testing.assert_allclose(res.residual, AT @ f + w, rtol=0, atol=1e-12 * (1 + np.abs(w).max()))
    if res.wrench_met:
        scale = np.linalg.norm(w) + np.linalg.norm(AT, 2) * np.linalg.norm(f)
        assert np.linalg.norm(res.residual) <= 1e-8 * scale


# ---- switching ------------------------------------------------------------------------


@settings(max_examples=80, deadline=None)
@given(pr=problems(r_min=0, r_max=6, m_max=9), p=st.sampled_from([2.0, 8.0, 20.0]))
def test_auto_reports_puncture_when_lp_feasible_and_nearest_corner_otherwise(backend, pr, p):
    d = ForceDistributor(pr.n, pr.lo, pr.hi, DistributorConfig(backend=backend, p=p))
    res = d.compute(pr.AT, pr.w)
    _check_common(res, pr.AT, pr.w, pr.lo, pr.hi)
    cls = _cls(pr.AT, pr.w, pr.lo, pr.hi)
    if res.producer is Producer.PUNCTURE:
        assert res.wrench_met and res.status == "ok" and cls >= 0
        return
    if res.producer is Producer.FEASIBILITY_LP:  # a puncture miss the exact fallback closed
        assert res.wrench_met and res.status == "ok" and cls >= 0
        assert puncture(pr.AT, pr.w, pr.lo, pr.hi) is None
        return
    assert res.producer is Producer.NEAREST_CORNER and not res.wrench_met
    assert cls <= 0, "a feasible wrench the exact fallback missed"
    assert res.status == "outside WFW"
    ref = nearest_corner_ref(pr.AT, pr.w, pr.lo, pr.hi, p)
    np.testing.assert_allclose(res.forces, ref, rtol=0, atol=1e-8 * float(pr.hi.max()))


def test_auto_switching_miss_fraction_is_small(backend):
    missed = feasible = 0
    for k in range(150):
        n = (2, 3, 6)[k % 3]
        pr = make_problem(55_000 + k, n, n + 1 + k % 4, 0.25)
        if _cls(pr.AT, pr.w, pr.lo, pr.hi) != 1:
            continue
        feasible += 1
        res = ForceDistributor(pr.n, pr.lo, pr.hi, DistributorConfig(backend=backend)).compute(
            pr.AT, pr.w
        )
        missed += not res.wrench_met
    assert feasible > 40 and missed <= 0.03 * feasible


@settings(max_examples=30, deadline=None)
@given(pr=problems(r_min=1, r_max=1, spread=0.25))
def test_auto_inside_wfw_for_r1_returns_the_min_norm_solution(backend, pr):
    res = ForceDistributor(pr.n, pr.lo, pr.hi, DistributorConfig(backend=backend)).compute(
        pr.AT, pr.w
    )
    exact = min_norm_qp_r1(pr.AT, pr.w, pr.lo, pr.hi)
    if res.wrench_met and np.linalg.cond(pr.AT) < 1e3:
        np.testing.assert_allclose(res.forces, exact, rtol=0, atol=1e-8 * float(pr.hi.max()))


# The closed form misses this one (its solution lies on two upper bounds); the LP finds it.
_ICF_MISS = Problem(
    AT=np.array([
        [0.36947548, -0.92174057, -0.96150558, 0.94446108, -0.98042564],
        [0.92924048, -0.38780708, -0.27478539, -0.3286233, 0.19688971],
        [0.11458829, 0.17956994, -0.10763511, 0.1490236, 0.06537339],
    ]),
    w=np.array([213.96571115, 34.61399566, -46.26763036]),
    lo=np.array([24.78871221, 46.14138838, 7.31080656, 17.48917292, 42.58334398]),
    hi=np.array([849.422369, 166.6219741, 874.82815221, 109.73532029, 673.68262706]),
)  # fmt: skip


@settings(max_examples=30, deadline=None)
@given(pr=problems(r_min=1, r_max=5, m_max=9))
@example(pr=_ICF_MISS)
def test_improved_closed_form_as_feasible_method(backend, pr):
    cfg = DistributorConfig(backend=backend, feasible_method=FeasibleMethod.IMPROVED_CLOSED_FORM)
    res = ForceDistributor(pr.n, pr.lo, pr.hi, cfg).compute(pr.AT, pr.w)
    _check_common(res, pr.AT, pr.w, pr.lo, pr.hi)
    if res.wrench_met:
        assert _cls(pr.AT, pr.w, pr.lo, pr.hi) >= 0
        if res.producer is Producer.FEASIBILITY_LP:
            # The closed form is incomplete (a solution on two upper bounds, found by CI's
            # hypothesis run): the exact LP took over, which only a miss may cause.
            alone = replace(cfg, exact_fallback=False)
            miss = ForceDistributor(pr.n, pr.lo, pr.hi, alone).compute(pr.AT, pr.w)
            assert not miss.wrench_met and miss.producer is Producer.NEAREST_CORNER
        else:
            assert res.producer is Producer.IMPROVED_CLOSED_FORM
    else:
        assert res.producer is Producer.NEAREST_CORNER


@settings(max_examples=30, deadline=None)
@given(pr=problems(r_min=0, r_max=5, m_max=9))
def test_nearest_corner_method_never_claims_the_wrench(backend, pr):
    cfg = DistributorConfig(backend=backend, method=Method.NEAREST_CORNER, p=8.0)
    res = ForceDistributor(pr.n, pr.lo, pr.hi, cfg).compute(pr.AT, pr.w)
    _check_common(res, pr.AT, pr.w, pr.lo, pr.hi)
    assert res.producer is Producer.NEAREST_CORNER and not res.wrench_met
    ref = nearest_corner_ref(pr.AT, pr.w, pr.lo, pr.hi, 8.0)
    np.testing.assert_allclose(res.forces, ref, rtol=0, atol=1e-8 * float(pr.hi.max()))


@settings(max_examples=30, deadline=None)
@given(
    pr=problems(r_min=0, r_max=5, m_max=9),
    method=st.sampled_from([Method.SLACK_QP, Method.AUTO_QP]),
)
def test_slack_qp_methods_equal_bvls(backend, pr, method):
    d = ForceDistributor(pr.n, pr.lo, pr.hi, DistributorConfig(backend=backend, method=method))
    for _ in range(2):  # second call is warm-started
        res = d.compute(pr.AT, pr.w)
    _check_common(res, pr.AT, pr.w, pr.lo, pr.hi)
    if res.producer is Producer.SLACK_QP:
        ref = slack_qp_ref(pr.AT, pr.w, pr.lo, pr.hi, 1.0, 1e-3, 0.5 * (pr.lo + pr.hi))
        np.testing.assert_allclose(res.forces, ref, rtol=0, atol=1e-4 + 2e-6 * pr.hi.max())
    else:
        assert method is Method.AUTO_QP and res.producer is Producer.PUNCTURE


def test_auto_qp_reports_a_failed_qp(backend):
    AT = np.array([[0.941, 0.074, 0.599, 0.454], [-0.338, -0.997, -0.8, 0.891]])
    w = np.array([-137.3, -4.6])
    lo, hi = np.full(4, 39.5), np.full(4, 109.2)
    cfg = DistributorConfig(backend=backend, method=Method.AUTO_QP, D1=1e3, D2=1e-3)
    res = ForceDistributor(2, lo, hi, cfg).compute(AT, w)
    ref = slack_qp_ref(AT, w, lo, hi, 1e3, 1e-3, 0.5 * (lo + hi))
    assert res.status != "outside WFW" or np.allclose(res.forces, ref, atol=1e-3)


# ---- cable removal ----------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(pr=problems(r_min=1, r_max=6, m_max=9), data=st.data())
def test_remove_cable_zeroes_it_and_distributes_over_the_rest(backend, pr, data):
    i = data.draw(st.integers(0, pr.m - 1))
    d = ForceDistributor(pr.n, pr.lo, pr.hi, DistributorConfig(backend=backend, p=8.0))
    d.remove_cable(i)
    res = d.compute(pr.AT, pr.w)
    assert res.forces[i] == 0.0
    keep = np.arange(pr.m) != i
    AT_r, lo_r, hi_r = pr.AT[:, keep], pr.lo[keep], pr.hi[keep]
    np.testing.assert_allclose(res.residual, AT_r @ res.forces[keep] + pr.w, atol=1e-9)
    f_p = puncture(AT_r, pr.w, lo_r, hi_r)
    if f_p is not None:
        assert res.producer is Producer.PUNCTURE and res.wrench_met
        np.testing.assert_allclose(res.forces[keep], f_p, rtol=0, atol=1e-12 * pr.hi.max())
    elif res.producer is Producer.FEASIBILITY_LP:  # a puncture miss the exact LP closed
        assert res.wrench_met and _cls(AT_r, pr.w, lo_r, hi_r) >= 0
    else:
        assert res.producer is Producer.NEAREST_CORNER and not res.wrench_met
        # the two backends round d_j differently: ~eps cond^2 relative, times p in f
        rel = max(1e-11, 8.0 * 1e-14 * np.linalg.cond(AT_r) ** 2)
        np.testing.assert_allclose(
            res.forces[keep],
            nearest_corner(AT_r, pr.w, lo_r, hi_r, 8.0),
            rtol=0,
            atol=rel * pr.hi.max(),
        )
        if _cls(AT_r, pr.w, lo_r, hi_r) == -1 and AT_r.shape[1] >= pr.n:
            ref = nearest_corner_ref(AT_r, pr.w, lo_r, hi_r, 8.0)
            np.testing.assert_allclose(res.forces[keep], ref, atol=1e-8 * pr.hi.max())
    d.restore_cables()
    full = d.compute(pr.AT, pr.w)
    assert np.all(full.forces >= pr.lo)


def test_cablar_cable_break_reproduces_the_r1_vectors(backend):
    AT, w, lo, hi = cablar((1.47, 1.38))
    d = ForceDistributor(2, lo, hi, DistributorConfig(backend=backend, p=2.0))
    d.remove_cable(1)
    res = d.compute(AT, w)
    np.testing.assert_allclose(res.forces, [652.817443, 0.0, 150, 669.063551], atol=1e-6)
    assert res.producer is Producer.PUNCTURE and res.wrench_met
    AT, w, lo, hi = cablar((-3.0, 4.0))
    res = d.compute(AT, w)
    np.testing.assert_allclose(res.forces, [369.235584, 0.0, 363.058993, 459.005618], atol=1e-6)
    assert res.producer is Producer.NEAREST_CORNER and not res.wrench_met
    assert np.linalg.norm(res.residual) == pytest.approx(970.099617, abs=1e-5)
    assert res.status == "outside WFW"


def test_paper_frame_robot_reproduces_the_unit_square_vectors_in_its_cable_order(backend):
    """§4.4 (C) lists winches (0,0), (1,0), (1,1), (0,1); paper_r1_frame.yaml numbers them
    clockwise (0,0), (0,1), (1,1), (1,0): yaml index k is note index [0, 3, 2, 1][k]."""
    rob = load_robot(ROBOT_DIR_HINT / "paper_r1_frame.yaml")
    AT = structure_matrix(rob, np.array([0.35, 0.8]))
    w = gravity_wrench(rob)
    order = [0, 3, 2, 1]
    res = ForceDistributor(
        2, rob.f_min, rob.f_max, DistributorConfig(backend=backend, p=2.0)
    ).compute(AT, w)
    np.testing.assert_allclose(
        res.forces, np.array([5, 6.22586, 21.570538, 25.958805])[order], atol=1e-6
    )
    nc = DistributorConfig(backend=backend, method=Method.NEAREST_CORNER, p=2.0)
    res = ForceDistributor(2, rob.f_min, rob.f_max, nc).compute(AT, w)
    np.testing.assert_allclose(
        res.forces, np.array([18.529914, 17.153582, 22.881183, 27.275455])[order], atol=1e-6
    )


def test_all_cables_removed_is_a_safe_hold(backend):
    AT, w, lo, hi = cablar((0.0, 2.5))
    d = ForceDistributor(2, lo, hi, DistributorConfig(backend=backend))
    for i in range(4):
        d.remove_cable(i)
    res = d.compute(AT, w)
    assert res.producer is Producer.SAFE_HOLD and not res.wrench_met
    np.testing.assert_array_equal(res.forces, 0.0)


@pytest.mark.parametrize("index", [4, -1, 10, 1.0, "1", None])
def test_unknown_cable_index_raises_input_error(backend, index):
    d = ForceDistributor(2, np.full(4, 5.0), np.full(4, 150.0), DistributorConfig(backend=backend))
    with pytest.raises(InputError, match="cable index"):
        d.remove_cable(index)
    assert d.active.all()


# ---- bad inputs ---------------------------------------------------------------------------


def _dist(backend, **cfg):
    return ForceDistributor(
        2, np.full(4, 5.0), np.full(4, 150.0), DistributorConfig(backend=backend, **cfg)
    )


@pytest.mark.parametrize(
    ("AT", "w", "match"),
    [
        (np.full((2, 4), 0.5), np.array([np.nan, 0.0]), "NaN or Inf"),
        (np.full((2, 4), 0.5), np.array([0.0, np.inf]), "NaN or Inf"),
        (np.array([[0.5, np.nan, 0.5, 0.5], [0.5] * 4]), np.zeros(2), "NaN or Inf"),
        (np.array([[0.5, -np.inf, 0.5, np.inf], [0.5] * 4]), np.zeros(2), "NaN or Inf"),
        (np.full((2, 3), 0.5), np.zeros(2), "expected A"),
        (np.full((3, 4), 0.5), np.zeros(2), "expected A"),
        (np.full((2, 4), 0.5), np.zeros(3), "expected A"),
    ],
)
def test_bad_compute_inputs_raise_value_errors_naming_the_problem(backend, AT, w, match):
    with pytest.raises(ValueError, match=match) as err:
        _dist(backend).compute(AT, w)
    assert isinstance(err.value, CdprError)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"p": 0.0}, "p must be"),
        ({"p": -3.0}, "p must be"),
        ({"p": float("nan")}, "p must be"),
        ({"tol": 0.0}, "tol"),
        ({"D1": -1.0}, "D1"),
        ({"D2": (1.0, 1.0)}, "D2"),
        ({"f_target": (1.0, 2.0)}, "f_target"),
    ],
)
def test_bad_config_raises_value_error_naming_the_problem(backend, kw, match):
    with pytest.raises(InputError, match=match):
        _dist(backend, **kw)


def test_bad_limits_raise_value_errors(backend):
    with pytest.raises(InputError, match="f_min"):
        ForceDistributor(2, np.full(4, 150.0), np.full(4, 5.0), DistributorConfig(backend=backend))
    with pytest.raises(InputError, match="f_min"):
        ForceDistributor(
            2,
            np.full(4, 5.0),
            np.array([150.0, 150.0, 5.0, 150.0]),
            DistributorConfig(backend=backend),
        )
    d = _dist(backend)
    with pytest.raises(InputError, match="f_min"):
        d.set_limits(np.full(4, 10.0), np.full(4, 10.0))
    with pytest.raises(InputError, match="f_max"):
        d.set_limits(np.full(4, 10.0), np.array([20.0, np.nan, 20.0, 20.0]))
    with pytest.raises(InputError, match="entries"):
        d.set_limits(np.full(3, 10.0), np.full(3, 20.0))
    np.testing.assert_array_equal(d.f_min, 5.0)  # unchanged after the failures


def test_unknown_method_name_raises_value_error(backend):
    with pytest.raises(ValueError, match="bogus"):
        _dist(backend, method="bogus")


# ---- singular poses -------------------------------------------------------------------------


def test_rank_deficient_pose_with_exact_zero_row_is_reported(backend):
    d = ForceDistributor(2, np.full(3, 5.0), np.full(3, 150.0), DistributorConfig(backend=backend))
    AT = np.array([[1.0, 1.0, -1.0], [0.0, 0.0, 0.0]])  # all cables horizontal
    res = d.compute(AT, np.array([-10.0, 9.81]))
    _check_common(res, AT, np.array([-10.0, 9.81]), np.full(3, 5.0), np.full(3, 150.0))
    assert not res.wrench_met and res.status == "singular pose" and res.rank == 1


# Regression for a fixed bug: with gram_factor's old rank threshold (1e-20 lam_max, below
# rounding noise) these rank-deficient A^T were taken as full rank, puncture returned forces
# with a residual of tens of N and the distributor reported PUNCTURE, wrench_met=True, "ok".


@pytest.mark.parametrize(
    "AT",
    [
        np.array([[0.6, 0.6], [0.8, 0.8]]),  # two identical cables, m = n = 2, rank 1
        np.array([[0.6, -0.6, 0.6], [0.8, -0.8, 0.8]]),  # all cables on one line, rank 1
        np.array([[0.6, 0.6, -1.0], [0.8, 0.8, 0.0], [0.1, 0.1, 0.3]]),  # n = m = 3, rank 2
    ],
    ids=["identical-columns", "collinear", "planar-body-rank-2"],
)
def test_singular_pose_is_reported_not_claimed_as_met(backend, AT):
    n, m = AT.shape
    lo, hi = np.full(m, 5.0), np.full(m, 150.0)
    w = -AT @ np.full(m, 50.0)
    res = ForceDistributor(n, lo, hi, DistributorConfig(backend=backend)).compute(AT, w)
    _check_common(res, AT, w, lo, hi)
    assert not res.wrench_met and res.status == "singular pose"
    assert res.rank == np.linalg.matrix_rank(AT)


def test_fewer_cables_than_dof_is_reported_not_claimed_as_met(backend):
    AT = np.array([[0.6, 0.7], [-0.7, -0.2], [0.2, 0.0]])  # n = 3, m = 2
    w = np.array([-71.0, 47.0, -10.0])
    lo, hi = np.full(2, 5.0), np.full(2, 150.0)
    res = ForceDistributor(3, lo, hi, DistributorConfig(backend=backend)).compute(AT, w)
    _check_common(res, AT, w, lo, hi)
    assert not res.wrench_met and res.status == "fewer cables than DOF" and res.rank == 2


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.sampled_from([3, 6]), deficit=st.integers(1, 2))
def test_fewer_cables_than_dof_never_crashes_and_stays_in_bounds(backend, seed, n, deficit):
    pr = make_problem(seed, n, n - deficit)
    res = ForceDistributor(n, pr.lo, pr.hi, DistributorConfig(backend=backend)).compute(pr.AT, pr.w)
    assert np.all(np.isfinite(res.forces))
    assert np.all(res.forces >= pr.lo) and np.all(res.forces <= pr.hi + 1e-12 * pr.hi.max())
    np.testing.assert_allclose(res.residual, pr.AT @ res.forces + pr.w, atol=1e-9)


def test_removing_cables_below_n_is_reported(backend):
    AT, w, lo, hi = cablar((0.0, 2.5))
    d = ForceDistributor(2, lo, hi, DistributorConfig(backend=backend))
    for i in (0, 1, 2):
        d.remove_cable(i)
    res = d.compute(AT, w)
    assert not res.wrench_met and res.producer is Producer.NEAREST_CORNER
    assert res.forces[3] >= 150.0 and np.all(res.forces[:3] == 0.0)
    assert res.status == "fewer cables than DOF"
