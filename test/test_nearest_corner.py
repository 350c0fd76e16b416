"""Nearest corner method (Boumann & Bruckmann 2020, eqs. 11-13) against a brute-force
implementation straight from the formula (``references.nearest_corner_ref``: explicit
orthogonal projections onto S via an SVD kernel, weights (L/d_j)^p in float64 or, where
that overflows, 60-digit decimals; no log-domain trick)."""

from __future__ import annotations

import numpy as np
import pytest
from backends import backend  # noqa: F401  (the two-backend fixture)
from hypothesis import given, settings
from hypothesis import strategies as st
from references import (
    corner_distances,
    corners,
    least_squares_point,
    nearest_corner_naive,
    nearest_corner_ref,
)
from strategies import cablar, ipanema, make_problem, problems, seeds, unit_square

from cdpr_core.distribution import nearest_corner
from cdpr_core.errors import InputError

p_small = st.sampled_from([1.0, 2.0, 2.5, 8.0, 20.0, 50.0, 100.0])
p_any = st.floats(0.0, 4.0).map(lambda e: float(10.0**e))  # log-uniform in [1, 1e4]


def _close(f, ref, hi, rel=1e-9):
    np.testing.assert_allclose(f, ref, rtol=0, atol=rel * float(np.max(hi)))


def _in_box(f, lo, hi, rel=0.0):
    tol = rel * float(np.max(hi))
    assert np.all(f >= lo - tol) and np.all(f <= hi + tol), (f - lo, hi - f)


# ---- equals the formula ---------------------------------------------------------------


@settings(max_examples=80, deadline=None)
@given(pr=problems(r_min=0, r_max=6, m_min=3, m_max=8), p=p_small)
def test_nearest_corner_equals_bruteforce_formula_small_m(pr, p):
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, p)
    # the core works with (A^T A)^+, so d_j carries ~eps cond^2 relative error, times p in f
    rel = 1e-9 * max(1.0, p * np.linalg.cond(pr.AT) ** 2 / 1e6)
    _close(f, nearest_corner_ref(pr.AT, pr.w, pr.lo, pr.hi, p), pr.hi, rel=rel)


@settings(max_examples=40, deadline=None)
@given(pr=problems(r_min=0, r_max=6, m_min=2, m_max=10), p=p_any)
def test_nearest_corner_equals_formula_for_m_2_to_10_and_p_up_to_1e4(pr, p):
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, p)
    assert np.all(np.isfinite(f))
    _in_box(f, pr.lo, pr.hi, rel=1e-12)
    _close(f, nearest_corner_ref(pr.AT, pr.w, pr.lo, pr.hi, p), pr.hi, rel=1e-8)


@settings(max_examples=8, deadline=None)
@given(pr=problems(dofs=(6,), r_min=5, r_max=6), p=p_any)
def test_nearest_corner_m_11_and_12_equals_formula(pr, p):
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, p)
    _in_box(f, pr.lo, pr.hi, rel=1e-12)
    _close(f, nearest_corner_ref(pr.AT, pr.w, pr.lo, pr.hi, p), pr.hi, rel=1e-8)


def test_docstring_example_exact_rationals():
    """1 DOF, cables +1/-1, box [0, 10]: d_j ∝ |e_j| = 5, 5, 15, 5 -> weights 1, 1, 1/9, 1
    (p = 2), so f = (180/28, 100/28)."""
    f = nearest_corner(np.array([[1.0, -1.0]]), np.array([-5.0]), 0.0, 10.0, p=2.0)
    np.testing.assert_allclose(f, [180 / 28, 100 / 28], rtol=1e-15)


# ---- always in the box ----------------------------------------------------------------


@settings(max_examples=80, deadline=None)
@given(pr=problems(r_min=-1, r_max=6, m_max=9), p=p_any)
def test_nearest_corner_forces_in_bounds_for_any_p(pr, p):
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, p)
    assert np.all(np.isfinite(f))
    _in_box(f, pr.lo, pr.hi, rel=1e-12)  # exact bounds: see below


def test_nearest_corner_forces_exactly_in_bounds():
    pr = make_problem(2, 6, 8)  # spatial, m = 8
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, 1000.0)
    assert np.all(f >= pr.lo) and np.all(f <= pr.hi), (f - pr.lo, pr.hi - f)


# ---- limits in p --------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(pr=problems(r_min=0, r_max=6, m_max=8))
def test_nearest_corner_approaches_the_closest_corner_as_p_grows(pr):
    """p = 1e4 vs. argmin_j d_j by brute force: |f - F*| <= sum_k (d*/d_k)^p |F_k - F*|."""
    FE, d = corner_distances(pr.AT, pr.w, pr.lo, pr.hi)
    j = int(np.argmin(d))
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, 1e4)
    others = np.arange(d.size) != j
    with np.errstate(under="ignore"):
        dist = np.linalg.norm(FE[others] - FE[j], axis=1)
        bound = float(np.sum((d[j] / d[others]) ** 1e4 * dist))
    assert np.linalg.norm(f - FE[j]) <= bound + 1e-9 * float(pr.hi.max())


@settings(max_examples=20, deadline=None)
@given(pr=problems(r_min=0, r_max=6, m_max=8))
def test_nearest_corner_tends_to_box_centre_as_p_goes_to_zero(pr):
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, 1e-9)
    _close(f, 0.5 * (pr.lo + pr.hi), pr.hi, rel=1e-6)


@settings(max_examples=25, deadline=None)
@given(pr=problems(r_min=0, r_max=4, m_max=8), p=st.sampled_from([250.0, 1e3, 1e4]))
def test_nearest_corner_is_stable_where_the_naive_formula_overflows(pr, p):
    naive = nearest_corner_naive(pr.AT, pr.w, pr.lo, pr.hi, p)
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, p)
    assert np.all(np.isfinite(f))
    _in_box(f, pr.lo, pr.hi, rel=1e-12)
    _close(f, nearest_corner_ref(pr.AT, pr.w, pr.lo, pr.hi, p), pr.hi, rel=1e-8)
    if p >= 1e3:
        assert not np.all(np.isfinite(naive))  # the paper's "very high numbers"


# ---- corners on S ---------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(pr=problems(r_min=0, r_max=6, m_max=9), k=st.integers(0, 2**20), p=p_any)
def test_corner_exactly_on_S_gets_all_the_weight(pr, k, p):
    FE = corners(pr.lo, pr.hi)
    Fj = FE[k % FE.shape[0]]
    w = -(pr.AT @ Fj)
    f = nearest_corner(pr.AT, w, pr.lo, pr.hi, p)
    _close(f, Fj, pr.hi, rel=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    pr=problems(r_min=1, r_max=6, m_min=3, m_max=9),
    k=st.integers(0, 2**20),
    p=p_any,
    opposed=st.booleans(),
)
def test_two_corners_on_S_give_their_mean(pr, k, p, opposed):
    """Cable 1 duplicates (or opposes) cable 0, so two corners map to the same wrench:
    duplicated, (f0, f1) = (lo, hi) and (hi, lo); opposed, (lo, lo) and (hi, hi)."""
    AT = pr.AT.copy()
    AT[:, 1] = -AT[:, 0] if opposed else AT[:, 0]
    lo, hi = pr.lo.copy(), pr.hi.copy()
    lo[1], hi[1] = lo[0], hi[0]
    FE = corners(lo, hi)
    Fa = FE[k % FE.shape[0]].copy()
    Fb = Fa.copy()
    if opposed:
        Fa[1] = Fa[0]
        Fb[0] = Fb[1] = lo[0] + hi[0] - Fa[0]
    else:
        Fa[0], Fa[1] = lo[0], hi[0]
        Fb[0], Fb[1] = hi[0], lo[0]
    w = -(AT @ Fa)
    np.testing.assert_allclose(AT @ Fb, -w, atol=1e-9)
    f = nearest_corner(AT, w, lo, hi, p)
    _close(f, 0.5 * (Fa + Fb), hi, rel=1e-9)


def test_unit_square_corner_on_S_is_returned_exactly():
    AT, _, lo, hi = unit_square((0.35, 0.5), [(0, 0), (1, 1), (0, 1)])
    w = -AT @ np.array([5.0, 150.0, 5.0])
    np.testing.assert_array_equal(nearest_corner(AT, w, lo, hi, 20.0), [5.0, 150.0, 5.0])
    assert not np.all(np.isfinite(nearest_corner_naive(AT, w, lo, hi, 20.0)))  # 0-division


# ---- continuity in w -------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(pr=problems(r_min=0, r_max=5, m_max=8), p=st.sampled_from([1.0, 4.0, 20.0]), seed=seeds)
def test_nearest_corner_is_lipschitz_in_w(pr, p, seed):
    """Softmax calculus: |df| <= max_j |F_j - f| * (p/2) max_j |d log d_j^2|
    <= p * diam(box) * |dw| / (sigma_min(A^T) * d_min), with d_min the smallest corner
    distance along the segment. Sampled on a 50-step sweep of w."""
    rng = np.random.default_rng(seed)
    sigma_min = np.linalg.svd(pr.AT, compute_uv=False)[-1]
    diam = float(np.linalg.norm(pr.hi - pr.lo))
    step = rng.normal(size=pr.n)
    step *= 1e-3 * (np.linalg.norm(pr.w) + 1.0) / np.linalg.norm(step)
    _, d0 = corner_distances(pr.AT, pr.w, pr.lo, pr.hi)
    d_min = d0.min() - 50 * np.linalg.norm(step) / sigma_min  # d_j is 1/sigma_min-Lipschitz
    if d_min <= 0:
        return  # the sweep may touch S: no finite bound
    L = p * diam / (sigma_min * d_min)
    f_prev = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, p)
    for k in range(1, 51):
        f = nearest_corner(pr.AT, pr.w + k * step, pr.lo, pr.hi, p)
        jump = np.linalg.norm(f - f_prev)
        assert jump <= L * np.linalg.norm(step) * (1 + 1e-6) + 1e-9 * float(pr.hi.max())
        f_prev = f


def test_nearest_corner_jump_shrinks_with_the_step_in_w():
    """A discontinuity would show a jump independent of the step; here it scales with it."""
    AT, w, lo, hi = cablar((-3.0, 4.0), cables=(0, 2, 3))
    dw = np.array([0.3, -0.7])
    jumps = [
        np.linalg.norm(
            nearest_corner(AT, w + h * dw, lo, hi, 8.0) - nearest_corner(AT, w, lo, hi, 8.0)
        )
        for h in (1e-1, 1e-2, 1e-3)
    ]
    assert jumps[0] > 0
    np.testing.assert_allclose(np.array(jumps[:2]) / jumps[1:], 10.0, rtol=0.05)


# ---- r <= 0 ---------------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(seed=seeds, n=st.sampled_from([2, 3, 6]), deficit=st.integers(1, 3), p=p_any)
def test_fewer_cables_than_dof_gives_bounded_forces(seed, n, deficit, p):
    pr = make_problem(seed, n, max(1, n - deficit))
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, p)
    assert np.all(np.isfinite(f))
    _in_box(f, pr.lo, pr.hi, rel=1e-12)


def _ls_blend(AT, w, lo, hi, p):
    """m < n: S is the least-squares point f_ls and d_j = ||F_j - f_ls|| (docstring)."""
    FE = corners(lo, hi)
    d = np.linalg.norm(FE - least_squares_point(AT, w), axis=1)
    g = (d.sum() / d) ** p
    return (g / g.sum()) @ FE


# Regression for a fixed bug: gram_factor thresholded the eigenvalues of A^T A at
# 1e-20 lam_max, below eigh's ~1e-16 rounding floor, so for m < n the zero eigenvalue was
# often kept (rank n) and every d_j^2 gained the same huge constant: the result collapsed
# towards the box centre.


def test_fewer_cables_than_dof_minimal_case_weights_by_distance_to_ls_point():
    AT = np.array([[0.6, 0.7], [-0.7, -0.2], [0.2, 0.0]])  # n = 3, m = 2, rank 2
    w = np.array([-71.0, 47.0, -10.0])
    lo, hi = np.full(2, 5.0), np.full(2, 150.0)
    expected = _ls_blend(AT, w, lo, hi, 2.0)  # (49.601821, 55.212943)
    np.testing.assert_allclose(nearest_corner_ref(AT, w, lo, hi, 2.0), expected, atol=1e-9)
    np.testing.assert_allclose(nearest_corner(AT, w, lo, hi, 2.0), expected, atol=1e-6)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seed=seeds, n=st.sampled_from([3, 6]), deficit=st.integers(1, 2), p=p_small)
def test_fewer_cables_than_dof_weighted_by_distance_to_ls_point(seed, n, deficit, p):
    pr = make_problem(seed, n, n - deficit)
    f = nearest_corner(pr.AT, pr.w, pr.lo, pr.hi, p)
    _close(f, _ls_blend(pr.AT, pr.w, pr.lo, pr.hi, p), pr.hi)


@settings(max_examples=30, deadline=None)
@given(seed=seeds, n=st.sampled_from([2, 3, 6]), p=st.sampled_from([2.0, 20.0]))
def test_r0_with_exact_solution_inside_the_box_is_still_a_corner_blend(seed, n, p):
    """m = n: S is the single point f* = -(A^T)^-1 w. With f* strictly inside the box the
    nearest corner result is NOT f*: it is the ||F_j - f*||^-p blend of the corners, as
    documented (the distributor returns f* via puncture first)."""
    rng = np.random.default_rng(seed)
    pr = make_problem(seed, n, n)
    f_star = rng.uniform(pr.lo + 0.1 * (pr.hi - pr.lo), pr.hi - 0.1 * (pr.hi - pr.lo))
    w = -pr.AT @ f_star
    f = nearest_corner(pr.AT, w, pr.lo, pr.hi, p)
    _in_box(f, pr.lo, pr.hi, rel=1e-12)
    FE = corners(pr.lo, pr.hi)
    d = np.linalg.norm(FE - f_star, axis=1)
    g = (d.sum() / d) ** p
    # the core's d_j go through (A^T A)^-1: ~eps cond^2 relative, times p in f (as above)
    rel = max(1e-8, 1e-9 * p * np.linalg.cond(pr.AT) ** 2 / 1e6)
    _close(f, (g / g.sum()) @ FE, pr.hi, rel=rel)


# ---- regression numbers of algorithms.md §4.4 ----------------------------------------------


@pytest.mark.parametrize(
    ("case", "p", "expected"),
    [
        ("A0", 1.0, [1281.302781, 1368.697219, 1281.302781, 1368.697219]),
        ("A0", 2.0, [1294.246671, 1355.753329, 1294.246671, 1355.753329]),
        ("A0", 20.0, [1325.0] * 4),
        ("A1", 2.0, [426.356015, 1111.583923, 1198.570468, 343.708678]),
        ("A1", 20.0, [150, 230.136623, 230.136623, 150]),
        ("B_in", 1.0, [1169.801065, 975.881166, 1039.644321]),
        ("B_in", 2.0, [745.552722, 574.637011, 629.973979]),
        ("B_in", 20.0, [150.000009, 150.000009, 150.000009]),
        ("B_out", 1.0, [823.475395, 805.8309, 922.137266]),
        ("B_out", 2.0, [369.235584, 363.058993, 459.005618]),
        ("B_out", 20.0, [150, 150, 150]),
        ("C4", 2.0, [18.529914, 17.153582, 22.881183, 27.275455]),
        ("C4", 20.0, [5, 5, 5, 5]),
        ("C3", 2.0, [7.609948, 7.621285, 5.935415]),
        ("C3_att", 2.0, [82.886268, 113.368203, 20.667819]),
        ("C3_att", 20.0, [149.661942, 149.988791, 5]),
        ("C3_att", 200.0, [150, 150, 5]),
        ("D_in", 2.0, [386.283652] * 4 + [343.716348] * 4),
        (
            "D_out",
            2.0,
            [
                370.393266,
                401.998631,
                365.977515,
                313.949749,
                262.358555,
                329.190743,
                264.705652,
                235.111145,
            ],
        ),
        (
            "D_out",
            20.0,
            [
                152.28727,
                152.287153,
                152.28683,
                10.001298,
                10.000003,
                152.248269,
                10.000003,
                10.000042,
            ],
        ),
    ],
)
def test_algorithms_note_regression_vectors(case, p, expected):
    sq3 = [(0, 0), (1, 1), (0, 1)]
    AT, w, lo, hi = {
        "A0": lambda: cablar((0.0, 2.5)),
        "A1": lambda: cablar((1.47, 1.38)),
        "B_in": lambda: cablar((1.47, 1.38), cables=(0, 2, 3)),
        "B_out": lambda: cablar((-3.0, 4.0), cables=(0, 2, 3)),
        "C4": lambda: unit_square((0.35, 0.8), [(0, 0), (1, 0), (1, 1), (0, 1)]),
        "C3": lambda: unit_square((0.35, 0.5), sq3),
        "C3_att": lambda: unit_square((0.35, 0.5), sq3, w=(-80.0, -9.81)),
        "D_in": lambda: ipanema((0.0, 0.0, 1.0)),
        "D_out": lambda: ipanema((1.5, 1.0, 1.6)),
    }[case]()
    np.testing.assert_allclose(nearest_corner(AT, w, lo, hi, p), expected, rtol=0, atol=2e-6)


def test_residual_norms_of_the_note():
    AT, w, lo, hi = cablar((1.47, 1.38))
    f = nearest_corner(AT, w, lo, hi, 2.0)
    assert np.linalg.norm(AT @ f + w) == pytest.approx(44.358743, abs=1e-5)
    AT, w, lo, hi = cablar((-3.0, 4.0), cables=(0, 2, 3))
    assert np.linalg.norm(AT @ nearest_corner(AT, w, lo, hi, 1.0) + w) == pytest.approx(
        1802.980174, abs=1e-5
    )
    AT, w, lo, hi = ipanema((1.5, 1.0, 1.6))
    assert np.linalg.norm(AT @ nearest_corner(AT, w, lo, hi, 2.0) + w) == pytest.approx(
        946.277428, abs=1e-5
    )


def test_unit_square_per_corner_distances_of_the_note():
    AT, w, lo, hi = unit_square((0.35, 0.5), [(0, 0), (1, 1), (0, 1)], w=(-80.0, -9.81))
    FE, d = corner_distances(AT, w, lo, hi)
    table = {
        (5, 5, 5): 74.662750,
        (5, 150, 5): 63.076053,
        (150, 150, 5): 46.511911,
        (150, 150, 150): 158.433352,
        (5, 5, 150): 202.261111,
    }
    for corner, dist in table.items():
        j = int(np.flatnonzero((FE == corner).all(axis=1))[0])
        assert d[j] == pytest.approx(dist, abs=1e-6)
    assert d.sum() == pytest.approx(1111.317039, abs=1e-6)


# ---- input validation -----------------------------------------------------------------------


@pytest.mark.parametrize("p", [0.0, -1.0, float("nan"), float("inf")])
def test_nonpositive_or_nonfinite_p_raises(p):
    with pytest.raises(InputError, match="p must be"):
        nearest_corner(np.array([[1.0, -1.0]]), np.array([-5.0]), 0.0, 10.0, p)


def test_numpy_integer_p_is_accepted():
    """Regression: _check_p used to reject np.int64 (isinstance int | float | np.floating)."""
    f = nearest_corner(np.array([[1.0, -1.0]]), np.array([-5.0]), 0.0, 10.0, np.int64(2))
    np.testing.assert_allclose(f, [180 / 28, 100 / 28], rtol=1e-15)
