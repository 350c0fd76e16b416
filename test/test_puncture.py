"""Puncture method (and its inner point, the improved closed form) against an LP
feasibility test (HiGHS) and the minimum-norm QP.

Guarantees checked: it never returns forces for an LP-infeasible wrench; whatever it
returns lies exactly inside the box and meets A^T f = -w to 1e-9 relative; for r = 1 it is
the minimum-norm feasible distribution; how often it misses an LP-feasible wrench.
"""

from __future__ import annotations

import numpy as np
import pytest
from backends import backend  # noqa: F401  (the two-backend fixture)
from hypothesis import assume, given, settings
from references import (
    NotConverged,
    least_squares_point,
    lp_margin,
    min_norm_qp,
    min_norm_qp_r1,
)
from strategies import cablar, ipanema, make_problem, problems, unit_square

from cdpr_core.distribution import improved_closed_form, puncture

BOUNDARY = 1e-7  # |LP margin| below BOUNDARY * max f_max: too close to call, skipped


def assert_in_box(f, lo, hi):
    assert f.shape == lo.shape
    assert np.all(f >= lo) and np.all(f <= hi), (f - lo, hi - f)


def assert_wrench_met(AT, w, f, rel=1e-9):
    scale = np.linalg.norm(w) + np.linalg.norm(AT, 2) * np.linalg.norm(f)
    assert np.linalg.norm(AT @ f + w) <= rel * scale, AT @ f + w


def _margin_class(pr) -> int:
    """+1 LP-feasible, -1 LP-infeasible, 0 on the boundary (undecidable)."""
    t = lp_margin(pr.AT, pr.w, pr.lo, pr.hi)
    tol = BOUNDARY * float(pr.hi.max())
    return 0 if abs(t) <= tol else (1 if t > 0 else -1)


# ---- soundness: never a false "feasible", always in the box and on S ------------------


@settings(max_examples=120, deadline=None)
@given(pr=problems(r_min=0, r_max=6))
def test_puncture_returns_forces_only_for_lp_feasible_wrenches(pr):
    f = puncture(pr.AT, pr.w, pr.lo, pr.hi)
    cls = _margin_class(pr)
    if f is None:
        return
    assert cls >= 0, "puncture returned forces for an LP-infeasible wrench"
    assert_in_box(f, pr.lo, pr.hi)
    cond = np.linalg.cond(pr.AT)  # normal equations: error ~ eps cond^2
    assert_wrench_met(pr.AT, pr.w, f, rel=1e-9 * max(1.0, cond**2 / 1e6))


@settings(max_examples=60, deadline=None)
@given(pr=problems(r_min=1, r_max=6))
def test_improved_closed_form_result_is_feasible_when_returned(pr):
    f = improved_closed_form(pr.AT, pr.w, pr.lo, pr.hi)
    if f is None:
        return
    assert _margin_class(pr) >= 0
    assert_in_box(f, pr.lo, pr.hi)
    assert_wrench_met(pr.AT, pr.w, f, rel=1e-9 * max(1.0, np.linalg.cond(pr.AT) ** 2 / 1e6))


@settings(max_examples=60, deadline=None)
@given(pr=problems(r_min=1, r_max=1, spread=0.25))
def test_puncture_equals_min_norm_qp_for_r1(pr):
    f = puncture(pr.AT, pr.w, pr.lo, pr.hi)
    exact = min_norm_qp_r1(pr.AT, pr.w, pr.lo, pr.hi)
    if f is None:
        return  # misses are measured below
    assume(np.linalg.cond(pr.AT) < 1e3)
    assert exact is not None
    scale = float(pr.hi.max())
    np.testing.assert_allclose(f, exact, rtol=0, atol=1e-9 * scale)
    try:  # a second, iterative reference; OSQP at 1e-11 sometimes runs out of iterations
        qp = min_norm_qp(pr.AT, pr.w, pr.lo, pr.hi)
    except NotConverged:
        return
    np.testing.assert_allclose(f, qp, rtol=0, atol=1e-6 * scale)


@settings(max_examples=60, deadline=None)
@given(pr=problems(r_min=0, r_max=6))
def test_puncture_returns_f0_when_the_min_norm_solution_is_feasible(pr):
    """Box placed around f0 = -A^{+T} w: the puncture result is f0 itself (s* = 0).
    (Restricted to cond(A^T) < 1e3: the core forms A^T A, so its f0 carries an error of
    ~eps cond^2, e.g. 2e-9 relative at cond 4e4; see the report.)"""
    assume(np.linalg.cond(pr.AT) < 1e3)
    f0 = least_squares_point(pr.AT, pr.w)
    rng = np.random.default_rng(pr.seed)
    lo = f0 - rng.uniform(0.1, 50.0, pr.m)
    hi = f0 + rng.uniform(0.1, 50.0, pr.m)
    f = puncture(pr.AT, pr.w, lo, hi)
    assert f is not None
    np.testing.assert_allclose(f, f0, rtol=0, atol=1e-9 * float(np.abs(hi).max()))


@settings(max_examples=40, deadline=None)
@given(pr=problems(r_min=2, r_max=6, spread=0.25))
def test_puncture_force_norm_is_never_below_the_min_norm_qp(pr):
    f = puncture(pr.AT, pr.w, pr.lo, pr.hi)
    if f is None:
        return
    try:
        qp, rel = min_norm_qp(pr.AT, pr.w, pr.lo, pr.hi), 1e-7
    except NotConverged:  # OSQP at 1e-11 sometimes runs out of iterations: a looser reference
        qp, rel = min_norm_qp(pr.AT, pr.w, pr.lo, pr.hi, eps=1e-8), 1e-5
    assert qp is not None
    assert np.linalg.norm(f) >= np.linalg.norm(qp) * (1 - rel)


def test_puncture_with_fewer_cables_than_dof_returns_none_for_unreachable_wrench():
    AT = np.array([[0.6, 0.7], [-0.7, -0.2], [0.2, 0.0]])  # n = 3, m = 2
    w = np.array([-71.0, 47.0, -10.0])  # not in the range of A^T: no exact solution
    assert lp_margin(AT, w, 5.0, 150.0) == -np.inf
    assert puncture(AT, w, 5.0, 150.0) is None


@settings(max_examples=40, deadline=None, derandomize=True)
@given(pr=problems(dofs=(3, 6), r_min=-2, r_max=-1))
def test_puncture_with_fewer_cables_than_dof_meets_the_wrench_when_it_returns(pr):
    """m < n: exact solutions exist only for w in the range of A^T; make one such w."""
    rng = np.random.default_rng(pr.seed)
    w = -pr.AT @ rng.uniform(pr.lo, pr.hi)
    f = puncture(pr.AT, w, pr.lo, pr.hi)
    if f is not None:
        assert_in_box(f, pr.lo, pr.hi)
        assert_wrench_met(pr.AT, w, f, rel=1e-8)


def test_puncture_on_a_rank_deficient_matrix_returns_none():
    AT = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])  # rank 1
    assert puncture(AT, np.array([-30.0, -60.0]), 5.0, 150.0) is None


# ---- completeness: misses against the LP ------------------------------------------------


def _miss_rate(r: int, samples: int, spread: float) -> tuple[int, int]:
    feasible = missed = 0
    for k in range(samples):
        n = (2, 3, 6)[k % 3]
        pr = make_problem(10_000 * r + k, n, n + r, spread)
        if _margin_class(pr) != 1:
            continue
        feasible += 1
        missed += puncture(pr.AT, pr.w, pr.lo, pr.hi) is None
    return missed, feasible


@pytest.mark.parametrize("r", [2, 3, 4, 5, 6])
def test_puncture_miss_rate_against_lp_is_below_two_percent(r):
    """Measured rate (fixed seeds, n in {2, 3, 6}); see the report for larger samples."""
    missed, feasible = _miss_rate(r, 240, 0.25)
    print(f"r={r}: puncture missed {missed} of {feasible} LP-feasible wrenches")
    assert feasible > 60
    assert missed <= 0.02 * feasible


def test_puncture_finds_every_lp_feasible_wrench_for_r1():
    """Regression: with the improved closed form alone ~0.4 % of these were missed."""
    missed, feasible = _miss_rate(1, 600, 0.15)
    assert feasible > 200
    assert missed == 0, f"missed {missed} of {feasible}"


def test_puncture_finds_the_r1_case_the_improved_closed_form_misses():
    """Regression: the improved closed form fixes cable 2 (largest violation) instead of the
    binding cable 1 and finds nothing; puncture must still return the min-norm solution."""
    AT = np.array([[1.0, -1.0, -1.0], [-3.0, -2.0, 1.0]])
    w = np.array([2.0, 1.0])
    lo, hi = np.array([1.0, 0.0, 2.0]), np.array([2.0, 8.0, 17.0])
    expected = np.array([1.0, 1.0 / 3.0, 8.0 / 3.0])  # min-norm feasible: exact rationals
    np.testing.assert_allclose(AT @ expected, -w, atol=1e-14)
    assert lp_margin(AT, w, lo, hi) == pytest.approx(0.2)
    np.testing.assert_allclose(min_norm_qp_r1(AT, w, lo, hi), expected, atol=1e-12)
    f = puncture(AT, w, lo, hi)
    assert f is not None
    np.testing.assert_allclose(f, expected, atol=1e-9)


# ---- regression numbers of algorithms.md §4.4 -----------------------------------------


def test_cablar_centre_puncture_equals_min_norm_qp():
    AT, w, lo, hi = cablar((0.0, 2.5))
    f = puncture(AT, w, lo, hi)
    np.testing.assert_allclose(f, [150, 579.231292, 150, 579.231292], atol=1e-6)
    np.testing.assert_allclose(
        improved_closed_form(AT, w, lo, hi),
        [1110.384354, 1539.615646, 1110.384354, 1539.615646],
        atol=1e-6,
    )


def test_cablar_r2_puncture_differs_from_min_norm_qp():
    AT, w, lo, hi = cablar((1.47, 1.38))
    f = puncture(AT, w, lo, hi)
    np.testing.assert_allclose(f, [156.653827, 298.798626, 150, 372.115527], atol=1e-6)
    qp = min_norm_qp(AT, w, lo, hi)
    np.testing.assert_allclose(qp, [150, 302.80568, 150, 368.133291], atol=1e-5)
    assert np.linalg.norm(f) > np.linalg.norm(qp)


def test_cablar_broken_cable_inside_wfw_puncture_is_min_norm():
    AT, w, lo, hi = cablar((1.47, 1.38), cables=(0, 2, 3))
    f = puncture(AT, w, lo, hi)
    np.testing.assert_allclose(f, [652.817443, 150, 669.063551], atol=1e-6)
    np.testing.assert_allclose(f, min_norm_qp_r1(AT, w, lo, hi), atol=1e-9)


def test_cablar_broken_cable_outside_wfw_puncture_finds_nothing():
    AT, w, lo, hi = cablar((-3.0, 4.0), cables=(0, 2, 3))
    assert lp_margin(AT, w, lo, hi) < 0
    assert puncture(AT, w, lo, hi) is None
    assert improved_closed_form(AT, w, lo, hi) is None


def test_unit_square_examples():
    # 4 cables, winches (0,0), (1,0), (1,1), (0,1) as printed in §4.4 (C)
    AT, w, lo, hi = unit_square((0.35, 0.8), [(0, 0), (1, 0), (1, 1), (0, 1)])
    np.testing.assert_allclose(
        puncture(AT, w, lo, hi), [5, 6.22586, 21.570538, 25.958805], atol=1e-6
    )
    # 3 cables (0,0), (1,1), (0,1): r = 1, so puncture = min-norm QP
    AT, w, lo, hi = unit_square((0.35, 0.5), [(0, 0), (1, 1), (0, 1)])
    np.testing.assert_allclose(puncture(AT, w, lo, hi), [5, 10.3341, 9.28351], atol=1e-5)
    AT, w, lo, hi = unit_square((0.35, 0.5), [(0, 0), (1, 1), (0, 1)], w=(-80.0, -9.81))
    assert puncture(AT, w, lo, hi) is None


def test_ipanema_centre_puncture_equals_min_norm_qp():
    AT, w, lo, hi = ipanema((0.0, 0.0, 1.0))
    f = puncture(AT, w, lo, hi)
    np.testing.assert_allclose(f, [170.320171] * 4 + [10.0] * 4, atol=1e-6)
    np.testing.assert_allclose(f, min_norm_qp(AT, w, lo, hi), atol=1e-5)
    np.testing.assert_allclose(
        improved_closed_form(AT, w, lo, hi), [445.160085] * 4 + [284.839915] * 4, atol=1e-6
    )
    AT, w, lo, hi = ipanema((1.5, 1.0, 1.6))
    assert lp_margin(AT, w, lo, hi) < 0 and puncture(AT, w, lo, hi) is None
