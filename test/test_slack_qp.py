"""Slack-variable QP (eq. 10) against the reduced box-constrained least squares
min ||D1^1/2 (A^T f + w)||^2 + ||D2^1/2 (f - f~)||^2 solved by scipy's BVLS."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from references import lp_feasible_point, lp_margin, slack_qp_ref
from strategies import cablar, problems, unit_square

from cdpr_core.distribution import slack_qp
from cdpr_core.errors import InputError

# OSQP runs at eps 1e-7 without polishing: the forces agree with BVLS to ~1e-4 N on most
# problems but only to ~1.5e-3 N on ~6 % of them (flat directions when D2 is small), so
# the tolerance grows with the force scale: 1e-4 N + 2e-6 * max f_max.


def _tol(hi):
    return 1e-4 + 2e-6 * float(np.max(hi))


def _objective(AT, w, f, D1, D2, ft):
    return float(np.sum(D1 * (AT @ f + w) ** 2) + np.sum(D2 * (f - ft) ** 2))


WEIGHTS = st.sampled_from([(None, None), (1.0, 1.0), (1.0, 1e-3), (10.0, 0.1), (1e-2, 1e-2)])


@settings(max_examples=60, deadline=None)
@given(pr=problems(r_min=0, r_max=6, m_max=10), weights=WEIGHTS)
def test_slack_qp_equals_box_constrained_least_squares(pr, weights):
    D1, D2 = weights
    f = slack_qp(pr.AT, pr.w, pr.lo, pr.hi, D1, D2)
    d1 = 1.0 if D1 is None else D1
    d2 = 1e-3 if D2 is None else D2
    ft = 0.5 * (pr.lo + pr.hi)
    ref = slack_qp_ref(pr.AT, pr.w, pr.lo, pr.hi, d1, d2, ft)
    np.testing.assert_allclose(f, ref, rtol=0, atol=_tol(pr.hi))
    obj, obj_ref = _objective(pr.AT, pr.w, f, d1, d2, ft), _objective(pr.AT, pr.w, ref, d1, d2, ft)
    assert obj <= obj_ref * (1 + 1e-6) + 1e-9


@settings(max_examples=30, deadline=None)
@given(pr=problems(r_min=0, r_max=5, m_max=9), seed=st.integers(0, 2**31))
def test_slack_qp_with_per_row_weights_and_target(pr, seed):
    rng = np.random.default_rng(seed)
    D1 = rng.uniform(0.1, 10.0, pr.n)
    D2 = rng.uniform(1e-3, 1e-1, pr.m)
    ft = rng.uniform(pr.lo, pr.hi)
    f = slack_qp(pr.AT, pr.w, pr.lo, pr.hi, D1, D2, ft)
    ref = slack_qp_ref(pr.AT, pr.w, pr.lo, pr.hi, D1, D2, ft)
    np.testing.assert_allclose(f, ref, rtol=0, atol=_tol(pr.hi))


@settings(max_examples=60, deadline=None)
@given(pr=problems(r_min=-2, r_max=6, m_max=10), weights=WEIGHTS)
def test_slack_qp_forces_always_in_bounds(pr, weights):
    f = slack_qp(pr.AT, pr.w, pr.lo, pr.hi, *weights)
    assert np.all(np.isfinite(f))
    assert np.all(f >= pr.lo) and np.all(f <= pr.hi)


@settings(max_examples=40, deadline=None)
@given(pr=problems(r_min=1, r_max=6, m_max=10, spread=0.1), ratio=st.sampled_from([1e-3, 1e-5]))
def test_slack_qp_inside_wfw_with_d1_much_larger_than_d2_nearly_meets_the_wrench(pr, ratio):
    """D1 ||s||^2 <= objective <= D2 ||f* - f~||^2 for any feasible f*, hence
    ||s|| <= sqrt(D2/D1) ||f* - f~||."""
    f_star = lp_feasible_point(pr.AT, pr.w, pr.lo, pr.hi)
    if f_star is None:
        return
    ft = 0.5 * (pr.lo + pr.hi)
    f = slack_qp(pr.AT, pr.w, pr.lo, pr.hi, 1.0, ratio)
    bound = np.sqrt(ratio) * np.linalg.norm(f_star - ft)
    assert np.linalg.norm(pr.AT @ f + pr.w) <= bound * (1 + 1e-3) + 1e-3


def test_slack_qp_with_large_weight_ratio_still_returns_the_optimum():
    AT = np.array([[0.941, 0.074, 0.599, 0.454], [-0.338, -0.997, -0.8, 0.891]])
    w = np.array([-137.3, -4.6])
    lo, hi = np.full(4, 39.5), np.full(4, 109.2)
    assert -0.1 < lp_margin(AT, w, lo, hi) < 0  # just outside the WFW
    ref = slack_qp_ref(AT, w, lo, hi, 1e3, 1e-3, 0.5 * (lo + hi))
    np.testing.assert_allclose(ref, [64.890219, 39.5, 39.5, 109.2], atol=1e-5)
    f = slack_qp(AT, w, lo, hi, D1=1e3, D2=1e-3)
    np.testing.assert_allclose(f, ref, atol=1e-3)


def test_algorithms_note_regression_vectors():
    AT, w, lo, hi = cablar((1.47, 1.38))
    np.testing.assert_allclose(
        slack_qp(AT, w, lo, hi), [1376.94144, 870.281648, 1611.116807, 780.660055], atol=2e-3
    )
    AT, w, lo, hi = cablar((-3.0, 4.0), cables=(0, 2, 3))
    np.testing.assert_allclose(slack_qp(AT, w, lo, hi), [150, 150, 150], atol=1e-4)
    AT, w, lo, hi = unit_square((0.35, 0.5), [(0, 0), (1, 1), (0, 1)], w=(-80.0, -9.81))
    f = slack_qp(AT, w, lo, hi)
    np.testing.assert_allclose(f, [90.889546, 150, 5], atol=1e-4)
    np.testing.assert_allclose(-(AT @ f + w), [16.095446, -11.283156], atol=1e-4)  # s


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"D1": -1.0}, "D1"),
        ({"D1": [1.0, 1.0, 1.0]}, "D1"),
        ({"D2": 0.0}, "D2"),
        ({"D2": [1.0, np.nan, 1.0, 1.0]}, "D2"),
        ({"f_target": [1.0, 2.0]}, "f_target"),
        ({"f_target": [1.0, 2.0, np.inf, 3.0]}, "f_target"),
    ],
)
def test_bad_weights_or_target_raise_input_error(kw, match):
    AT, w, lo, hi = cablar((0.0, 2.5))
    with pytest.raises(InputError, match=match):
        slack_qp(AT, w, lo, hi, **kw)
