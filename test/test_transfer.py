"""Bumpless transfer (issue #16, cdpr_core/transfer.py): the force-rate limiter stays in
the box, the WFW capacity margin equals an LP's, the blend across the WFW boundary equals
an analytic 1-DOF reference and is continuous on a planar robot (its steps bounded by the
blend's analytic Lipschitz bound, which vanishes with the sweep step), a break sends the
broken cable to 0 at once while the others move at most one step.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from strategies import problems, unit_square

from cdpr_core import compiled
from cdpr_core.distribution import (
    Backend,
    DistributorConfig,
    ForceDistributor,
    Method,
    Producer,
)
from cdpr_core.errors import InputError
from cdpr_core.transfer import ForceRateLimiter, blend_weight, wfw_margin

BACKENDS = [Backend.NUMPY, Backend.COMPILED] if compiled.load()[0] is not None else [Backend.NUMPY]


def lp_margin(AT, w, lo, hi) -> float | None:
    """max kappa with A^T f = -w, lo + kappa delta <= f <= hi - kappa delta (scipy HiGHS),
    times min delta [N]; None when even kappa -> -inf is infeasible (never: kappa is free)."""
    n, m = AT.shape
    half = 0.5 * (hi - lo)
    c = np.zeros(m + 1)
    c[-1] = -1.0
    A_ub = np.vstack(
        [np.hstack([-np.eye(m), half[:, None]]), np.hstack([np.eye(m), half[:, None]])]
    )
    b_ub = np.concatenate([-lo, hi])
    A_eq = np.hstack([AT, np.zeros((n, 1))])
    r = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=-w, bounds=[(None, None)] * (m + 1))
    assert r.status == 0, r.message
    return float(r.x[-1] * half.min())


# ------------------------------------------------------------------------- the limiter
@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 8).flatmap(
        lambda m: st.tuples(
            st.just(m),
            st.lists(
                st.lists(st.floats(-1e4, 1e4), min_size=m, max_size=m), min_size=2, max_size=12
            ),
            st.floats(0.0, 100.0),
            st.floats(1.0, 500.0),
            st.floats(1e-3, 200.0),
            st.lists(st.integers(0, 11), max_size=3),
        )
    )
)
def test_limiter_never_leaves_the_box(case) -> None:
    m, seq, f_min, width, step, break_at = case
    lo, hi = np.full(m, f_min), np.full(m, f_min + width)
    lim = ForceRateLimiter(step)
    active = np.ones(m, dtype=bool)
    prev = None
    for k, f in enumerate(seq):
        for j, kb in enumerate(break_at):
            if kb == k:
                active[j % m] = False
        out = lim.apply(np.array(f), active.copy(), lo, hi)
        if prev is not None:  # after the first call: box, broken at 0, one step at most
            assert np.all(out[active] >= lo[active]) and np.all(out[active] <= hi[active])
            assert np.all(out[~active] == 0.0)
            both = active & (prev >= lo) & (prev <= hi)
            assert np.all(np.abs(out - prev)[both] <= step * (1 + 1e-12) + 1e-12)
        prev = out


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=25, deadline=None)
@given(prob=problems(dofs=(2, 3, 6), r_min=0, r_max=3, m_max=9), drift=st.floats(0.05, 2.0))
def test_distributor_with_limit_and_blend_stays_in_the_box(backend, prob, drift) -> None:
    """A wrench path in and out of the WFW with both mechanisms on: always in the box."""
    half = 0.5 * float((prob.hi - prob.lo).min())
    cfg = DistributorConfig(
        backend=backend, max_force_rate=2000.0, period=5e-4, blend_margin=0.2 * half
    )
    d = ForceDistributor(prob.AT.shape[0], prob.lo, prob.hi, cfg)
    for k in range(12):
        w = prob.w * (1.0 + drift * np.sin(0.7 * k))
        if k == 6 and prob.AT.shape[1] > 1:
            d.remove_cable(0)
        f = d.compute(prob.AT, w).forces
        act = d.active
        assert np.all(f[act] >= prob.lo[act]) and np.all(f[act] <= prob.hi[act])
        assert np.all(f[~act] == 0.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_break_goes_to_zero_at_once_and_the_others_move_one_step(backend) -> None:
    AT, w, lo, hi = unit_square([0.35, 0.8], [(0, 0), (1, 0), (1, 1), (0, 1)], w=(-40.0, -9.81))
    rate, period = 3000.0, 5e-4
    cfg = DistributorConfig(backend=backend, max_force_rate=rate, period=period, blend_margin=10)
    d = ForceDistributor(2, lo, hi, cfg)
    before = d.compute(AT, w).forces
    free = ForceDistributor(2, lo, hi, DistributorConfig(backend=backend))
    free.remove_cable(3)
    target = free.compute(AT, w).forces  # what the method wants without the limit
    d.remove_cable(3)
    after = d.compute(AT, w).forces
    assert after[3] == 0.0 and before[3] > 0.0
    assert np.max(np.abs(target[:3] - before[:3])) > 5 * rate * period  # it would jump
    assert np.max(np.abs(after[:3] - before[:3])) <= rate * period + 1e-12
    assert np.all(after[:3] >= lo[:3]) and np.all(after[:3] <= hi[:3])


def test_seed_continues_the_limit_and_is_validated() -> None:
    d = ForceDistributor(1, [0.0, 0.0], [10.0, 10.0], DistributorConfig(max_force_rate=2000.0))
    AT = np.array([[1.0, -1.0]])
    d.seed_rate_limit(np.array([5.0, 5.0]))
    f = d.compute(AT, np.array([-8.0])).forces  # wants (8, 0): one 1 N step from (5, 5)
    np.testing.assert_allclose(f, [6.0, 4.0])
    with pytest.raises(InputError):
        d.seed_rate_limit(np.array([1.0, np.nan]))


# ------------------------------------------------------------------------ the margin
@settings(max_examples=80, deadline=None)
@given(prob=problems(dofs=(2, 3, 6), r_min=0, r_max=4, m_max=10, spread=0.3))
def test_wfw_margin_equals_the_lp(prob) -> None:
    AT, w, lo, hi = prob.AT, prob.w, prob.lo, prob.hi
    ref = lp_margin(AT, w, lo, hi)
    scale = float(np.abs(hi).max())
    assert wfw_margin(AT, w, lo, hi) == pytest.approx(ref, abs=1e-7 * scale)
    if compiled.load()[0] is not None:
        m = AT.shape[1]
        k = compiled.CompiledKernel(AT.shape[0], m, np.arange(m), lo, hi, False, 20.0, 1e-9, 1e-12)
        k.load(AT, w)
        assert compiled.CompiledMargin(k, 0.0).margin() == pytest.approx(ref, abs=1e-7 * scale)


def test_blend_margin_is_validated() -> None:
    with pytest.raises(InputError, match="half the smallest force range"):
        ForceDistributor(1, [0.0, 0.0], [10.0, 10.0], DistributorConfig(blend_margin=5.0))
    with pytest.raises(InputError, match="blend_margin"):
        ForceDistributor(1, [0.0, 0.0], [10.0, 10.0], DistributorConfig(blend_margin=-1.0))
    with pytest.raises(InputError, match="blend_margin"):
        ForceDistributor(1, [0.0, 0.0], [10.0, 10.0], DistributorConfig(blend_margin=np.nan))


# ------------------------------------------------------------------------- the blend
def _analytic_1dof(w: float, lo: float, hi: float, p: float, M: float) -> np.ndarray:
    """One DOF, two opposing cables (A^T = [1, -1]) in [lo, hi]: everything in closed form.

    Feasible iff |d| <= hi - lo, d = -w; puncture: the least forces (lo + d+, lo + d-);
    margin mu = (hi - lo - |d|) / 2; nearest corner: corners weighted by |e_j|^-p,
    e_j = F_j1 - F_j2 + w (d_j = |e_j| / sqrt 2, the sqrt cancels)."""
    d = -w
    corners = np.array([[lo, lo], [hi, lo], [lo, hi], [hi, hi]])
    e = np.abs(corners[:, 0] - corners[:, 1] + w)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = (e == 0.0) * 1.0 if e.min() == 0.0 else (e.min() / e) ** p  # a corner on S
    f_nc = g @ corners / g.sum()
    if abs(d) > hi - lo:
        return f_nc
    f_p = np.array([lo + max(d, 0.0), lo + max(-d, 0.0)])
    mu = 0.5 * (hi - lo - abs(d))
    x = min(mu / M, 1.0)
    beta = 1.0 - x * x * (3.0 - 2.0 * x)
    return (1.0 - beta) * f_p + beta * f_nc


@pytest.mark.parametrize("backend", BACKENDS)
def test_blend_equals_the_analytic_1dof_reference_and_is_continuous(backend) -> None:
    lo, hi, p, M = 1.0, 11.0, 2.0, 2.0
    AT = np.array([[1.0, -1.0]])
    cfg = DistributorConfig(backend=backend, p=p, blend_margin=M)
    d = ForceDistributor(1, [lo, lo], [hi, hi], cfg)
    off = ForceDistributor(1, [lo, lo], [hi, hi], DistributorConfig(backend=backend, p=p))
    ws = -np.linspace(hi - lo - 3 * M, hi - lo + M, 801)  # crosses the boundary d = 10 N
    got = np.array([d.compute(AT, np.array([w])).forces for w in ws])
    ref = np.array([_analytic_1dof(w, lo, hi, p, M) for w in ws])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    # the analytic slope bound: the reference's largest |df/dw| on a 16x finer grid
    fine = -np.linspace(hi - lo - 3 * M, hi - lo + M, 12801)
    slope = np.abs(np.diff([_analytic_1dof(w, lo, hi, p, M) for w in fine], axis=0)).max()
    slope /= abs(fine[1] - fine[0])
    steps = np.abs(np.diff(got, axis=0)).max(axis=1)
    assert steps.max() <= 1.05 * slope * abs(ws[1] - ws[0]) + 1e-12
    # (in one DOF S touches the box at a corner, so the unblended methods meet too; the
    # planar test below has the step the blend removes)
    assert np.abs(got - [off.compute(AT, np.array([w])).forces for w in ws]).max() > 0.5


def _sweep(d: ForceDistributor, AT, ws) -> tuple[np.ndarray, np.ndarray]:
    res = [d.compute(AT, w) for w in ws]
    return np.array([r.forces for r in res]), np.array([r.producer for r in res])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("points", [101, 801])
def test_blend_is_continuous_on_a_planar_robot(backend, points) -> None:
    """Three cables of the unit square (r = 1), the pull growing in +x until the wrench
    leaves the WFW. With f = f_p + beta (f_NC - f_p), |beta'| <= 1.5 / M:

        |df_k| <= max(|df_p,k|, |df_NC,k|) + 1.5 |dmu_k| / M * max |f_NC - f_p|,

    mu from an LP (not the code), f_p and f_NC from the unblended methods. The bound
    vanishes with the sweep step; the unblended switch's step does not."""
    M = 10.0
    AT, _, lo, hi = unit_square([0.35, 0.5], [(0, 0), (1, 1), (0, 1)])
    ws = [np.array([-fx, -9.81]) for fx in np.linspace(20.0, 120.0, points)]
    mu = np.array([lp_margin(AT, w, lo, hi) for w in ws])
    assert mu[0] > M and mu[-1] < 0.0  # starts deep inside, ends outside
    cfg = DistributorConfig(backend=backend, blend_margin=M)
    f, prod = _sweep(ForceDistributor(2, lo, hi, cfg), AT, ws)
    f_off, prod_off = _sweep(
        ForceDistributor(2, lo, hi, DistributorConfig(backend=backend)), AT, ws
    )
    nc = DistributorConfig(backend=backend, method=Method.NEAREST_CORNER)
    f_nc, _ = _sweep(ForceDistributor(2, lo, hi, nc), AT, ws)
    inside = mu > 1e-9
    f_p = np.where(inside[:, None], f_off, f_nc)  # outside, the blend is the nearest corner
    gap = np.abs(f_nc - f_p).max(axis=1)
    bound = np.maximum(
        np.abs(np.diff(f_p, axis=0)).max(axis=1), np.abs(np.diff(f_nc, axis=0)).max(axis=1)
    ) + 1.5 * np.abs(np.diff(np.clip(mu, 0.0, M))) / M * np.maximum(gap[1:], gap[:-1])
    steps = np.abs(np.diff(f, axis=0)).max(axis=1)
    assert np.all(steps <= bound + 1e-7)
    k = int(np.flatnonzero(np.diff(prod_off))[0])  # the unblended switch
    assert prod_off[k + 1] == Producer.NEAREST_CORNER
    jump = np.abs(f_off[k + 1] - f_off[k]).max()
    assert jump > 5.0  # the paper's method steps here at any resolution
    assert steps.max() < (1.0 if points > 500 else 8.0)  # the blend: shrinks with the step
    assert set(np.unique(prod)) == {Producer.PUNCTURE, Producer.NEAREST_CORNER}


def test_blend_weight_ends_and_slope() -> None:
    xs = np.linspace(-1.0, 12.0, 13001)
    b = np.array([blend_weight(x, 10.0) for x in xs])
    assert b[0] == 1.0 and b[-1] == 0.0 and np.all(np.diff(b) <= 0.0)
    assert np.abs(np.diff(b)).max() <= 1.5 / 10.0 * (xs[1] - xs[0]) + 1e-12


@pytest.mark.parametrize("name", ["r1_rescue", "r2_rescue", "ipanema1_rescue"])
def test_rescues_with_the_defaults_switch_without_a_jump(name) -> None:
    """Issue #16's goal with the defaults (max_force_rate 3000 N/s, blend_margin 10 N):
    every switch's step <= 2x the median of its neighbouring cycles, t_end within +10 % of
    the paper's method (both off), forces in the box and broken cables at 0 N."""
    from dataclasses import replace
    from pathlib import Path

    from cdpr_core.transfer import BLEND_MARGIN, MAX_FORCE_RATE
    from cdpr_tools.scenario.config import load_scenario
    from cdpr_tools.scenario.metrics import summarize
    from cdpr_tools.scenario.run import run_scenario

    path = Path(__file__).resolve().parent.parent / "config" / "scenarios" / f"{name}.yaml"
    base = load_scenario(path)
    assert base.max_force_rate == 0.0 and base.blend_margin == 0.0  # the paper's method
    paper = summarize(run_scenario(base))
    s = summarize(
        run_scenario(replace(base, max_force_rate=MAX_FORCE_RATE, blend_margin=BLEND_MARGIN))
    )
    assert max(x["force_jump_N"] / x["typical_step_change_N"] for x in paper["switches"]) > 5
    assert s["switches"]
    for x in s["switches"]:
        assert x["force_jump_N"] <= 2.0 * x["typical_step_change_N"] + 1e-9, x
    assert s["t_end_s"] <= 1.10 * paper["t_end_s"]
    assert s["bounds"]["within_bounds"] and s["bounds"]["broken_cables_zero"]


def test_a_blend_that_cannot_act_says_why() -> None:
    """blend_margin asks for the blend; where it cannot act (another method, too many
    cables) the distributor names the reason, which the force node logs as a WARN."""
    lo, hi = np.full(4, 5.0), np.full(4, 150.0)
    on = ForceDistributor(2, lo, hi, DistributorConfig(method=Method.AUTO, blend_margin=10))
    assert on.blend_off_reason == ""
    qp = ForceDistributor(2, lo, hi, DistributorConfig(method=Method.AUTO_QP, blend_margin=10))
    assert "auto_qp" in qp.blend_off_reason and "no effect" in qp.blend_off_reason
    lo21, hi21 = np.full(21, 5.0), np.full(21, 150.0)
    big = ForceDistributor(2, lo21, hi21, DistributorConfig(method=Method.AUTO, blend_margin=10))
    assert "21" in big.blend_off_reason
    off = ForceDistributor(2, lo, hi, DistributorConfig(method=Method.AUTO_QP, blend_margin=0))
    assert off.blend_off_reason == ""
