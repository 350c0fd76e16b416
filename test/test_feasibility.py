"""Issue #16: the exact feasibility fallback (cdpr_core.feasibility) and the force-rate
limit (cdpr_core.transfer), against an LP (HiGHS) and a brute-force reference.

The near-boundary cases are built with an exact LP margin: the largest t with A^T f = -w,
lo + t <= f <= hi - t is t*; shrinking the box by c on both sides lowers it to t* - c, so
c = t* - delta gives a problem whose margin is delta (feasible for delta > 0).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from references import lp_margin
from strategies import Problem, make_problem, problems

from cdpr_core.distribution import (
    Backend,
    DistributorConfig,
    ForceDistributor,
    Producer,
)
from cdpr_core.feasibility import feasibility_certificate, feasible_vertex, separates
from cdpr_core.transfer import ForceRateLimiter

SHAPES = [(n, n + r) for n in (2, 3, 6) for r in (1, 2, 3, 4)]
BACKENDS = [Backend.NUMPY, Backend.COMPILED]


def _at_margin(pr, delta: float):
    """(lo, hi) of pr shifted so that the LP margin is exactly delta [N], or None."""
    t = lp_margin(pr.AT, pr.w, pr.lo, pr.hi)
    if not np.isfinite(t):
        return None
    c = t - delta
    lo, hi = pr.lo + c, pr.hi - c
    if np.any(hi - lo < 1.0):
        return None
    return lo, hi


def _assert_feasible_forces(AT, w, f, lo, hi):
    assert np.all(f >= lo) and np.all(f <= hi)
    scale = np.linalg.norm(w) + np.linalg.norm(AT, 2) * np.linalg.norm(f)
    assert np.linalg.norm(AT @ f + w) <= 1e-9 * scale


# ---- the LP itself ------------------------------------------------------------------------


@pytest.mark.parametrize("n,m", SHAPES)
@pytest.mark.parametrize("delta", [1e-3, -1e-3, 1.0, -1.0])
def test_feasible_vertex_decides_like_the_lp_at_the_boundary(n, m, delta):
    for seed in range(12):
        pr = make_problem(1000 * n + 10 * m + seed, n, m, spread=0.3)
        box = _at_margin(pr, delta)
        if box is None:
            continue
        lo, hi = box
        f = feasible_vertex(pr.AT, pr.w, lo, hi)
        if delta > 0:
            assert f is not None, f"seed {seed}: LP margin {delta} N, but no vertex"
            _assert_feasible_forces(pr.AT, pr.w, f, lo, hi)
        else:
            assert f is None, f"seed {seed}: LP margin {delta} N, but a vertex {f}"


@settings(max_examples=150, deadline=None)
@given(pr=problems(r_min=0, r_max=6))
def test_feasible_vertex_agrees_with_the_lp(pr):
    t = lp_margin(pr.AT, pr.w, pr.lo, pr.hi)
    f = feasible_vertex(pr.AT, pr.w, pr.lo, pr.hi)
    if abs(t) <= 1e-6 * float(pr.hi.max()):
        return  # too close to call
    assert (f is not None) == (t > 0), t
    if f is not None:
        _assert_feasible_forces(pr.AT, pr.w, f, pr.lo, pr.hi)


@settings(max_examples=150, deadline=None)
@given(pr=problems(r_min=0, r_max=6, spread=0.8), seed=st.integers(0, 2**31))
def test_a_separating_direction_is_a_proof(pr, seed):
    """separates(z) only for wrenches the LP calls infeasible, for the simplex's own
    direction, for one of a neighbouring wrench (as the kernel reuses it) and for random
    directions; and the simplex's direction does separate its wrench when it is clearly
    outside (LP margin < -1e-3 N)."""
    rng = np.random.default_rng(seed)
    t = lp_margin(pr.AT, pr.w, pr.lo, pr.hi)
    z = feasibility_certificate(pr.AT, pr.w, pr.lo, pr.hi)
    if t > 1e-6 * float(pr.hi.max()):
        assert z is None
    if t < -1e-3:
        assert z is not None and separates(pr.AT, pr.w, pr.lo, pr.hi, z), t
    w2 = pr.w + rng.normal(size=pr.w.size) * rng.choice([1e-3, 1.0, 30.0])
    t2 = lp_margin(pr.AT, w2, pr.lo, pr.hi)
    for cand in (z, rng.normal(size=pr.w.size), -pr.w):
        if cand is not None and separates(pr.AT, w2, pr.lo, pr.hi, cand):
            assert t2 < 0, (t2, cand)


# ---- the distributor: no missed feasible wrench -------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("n,m", SHAPES)
def test_auto_misses_no_feasible_wrench_near_the_boundary(backend, n, m):
    """Without the fallback the improved closed form misses some of these (r >= 2)."""
    for seed in range(10):
        pr = make_problem(7000 + 100 * n + m * 7 + seed, n, m, spread=0.3)
        for delta in (1e-3, 0.05, -1e-3):
            box = _at_margin(pr, delta)
            if box is None:
                continue
            lo, hi = box
            d = ForceDistributor(n, lo, hi, DistributorConfig(backend=backend))
            res = d.compute(pr.AT, pr.w)
            if delta > 0:
                assert res.wrench_met, f"seed {seed}: margin {delta} N, got {res.producer.name}"
                _assert_feasible_forces(pr.AT, pr.w, res.forces, lo, hi)
            else:
                assert not res.wrench_met and res.producer is Producer.NEAREST_CORNER


def _boundary_path(pr, steps: int, rng) -> list[np.ndarray]:
    """Wrenches from pr.w along a random direction through the feasibility boundary and
    back, with small steps near it (the LP margin passes through +-1e-3 N and 0)."""
    d = pr.AT @ rng.normal(size=pr.AT.shape[1])
    d /= np.linalg.norm(d)
    lo_t, hi_t = 0.0, 1e4
    if lp_margin(pr.AT, pr.w, pr.lo, pr.hi) <= 0:
        return []
    for _ in range(60):  # bisection for the t where w + t d leaves the feasible set
        mid = 0.5 * (lo_t + hi_t)
        lo_t, hi_t = (
            (mid, hi_t) if lp_margin(pr.AT, pr.w + mid * d, pr.lo, pr.hi) > 0 else (lo_t, mid)
        )
    tb = lo_t
    span = 1e-2 * (1.0 + tb)
    ts = tb + span * np.concatenate([np.linspace(-0.3, 0.3, steps), np.linspace(0.3, -0.3, steps)])
    slope = lp_margin(pr.AT, pr.w + (tb - span) * d, pr.lo, pr.hi) / span  # N per unit of t
    if slope > 0:  # margins of about -+1e-3, 2e-3 and 5e-3 N
        ts = np.concatenate([ts, tb + np.array([1, -1, 2, -2, 5, -5]) * 1e-3 / slope])
    return [pr.w + t * d for t in ts]


@pytest.mark.parametrize("n,m", [(n, m) for n, m in SHAPES if m - n >= 2])
def test_one_distributor_through_the_boundary_misses_nothing(n, m):
    """One compiled distributor, as in the loop: its exact fallback keeps a separating
    direction between cycles and skips the simplex when it proves the wrench infeasible.
    Along paths through the boundary (LP margins down to 1e-3 N and below) and with jumps
    between unrelated problems of the same box (stale directions), every cycle must decide
    as the LP does."""
    rng = np.random.default_rng(100 * n + m)
    base = make_problem(31_000 + 10 * n + m, n, m, spread=0.3)
    d = ForceDistributor(n, base.lo, base.hi, DistributorConfig(backend=Backend.COMPILED))
    if d.kernel is None:
        pytest.skip(d.backend_note)
    checked = close = 0
    for k in range(8):
        AT = make_problem(32_000 + 100 * n + 10 * m + k, n, m).AT
        f_in = base.lo + (base.hi - base.lo) * rng.uniform(0.3, 0.7, m)
        pr = Problem(AT, -AT @ f_in, base.lo, base.hi)
        for w in _boundary_path(pr, 12, rng):
            t = lp_margin(pr.AT, w, base.lo, base.hi)
            res = d.compute(pr.AT, w)
            if abs(t) <= 1e-6 * float(base.hi.max()):
                continue  # too close to call
            close += abs(t) <= 1e-2
            assert res.wrench_met == (t > 0), f"case {k}: LP margin {t} N, {res.producer.name}"
            if t > 0:
                _assert_feasible_forces(pr.AT, w, res.forces, base.lo, base.hi)
            checked += 1
    hits, simplex = d.kernel.fallback_counts
    assert checked >= 50 and close >= 5, (checked, close)
    assert hits > 0 and simplex > 0, "the certificate path was not exercised"


def test_a_stored_certificate_never_hides_what_puncture_misses():
    """Wrenches puncture misses (LP margin 1e-3 N), each right after infeasible neighbours
    (margins about -1e-3 .. -5e-2 N) on one distributor: the direction the simplex found
    for the neighbour nearly separates the missed wrench too, and must not be taken as a
    proof; the simplex has to run and find it."""
    rng = np.random.default_rng(7)
    found = pairs = 0
    for seed in range(300):
        n = (2, 3, 6)[seed % 3]
        m = n + 2 + seed % 3
        pr = make_problem(90000 + seed, n, m, spread=0.3)
        box = _at_margin(pr, 1e-3)
        if box is None:
            continue
        lo, hi = box
        off = ForceDistributor(n, lo, hi, DistributorConfig(exact_fallback=False))
        if off.compute(pr.AT, pr.w).wrench_met:
            continue
        d = ForceDistributor(n, lo, hi, DistributorConfig(backend=Backend.COMPILED))
        if d.kernel is None:
            pytest.skip(d.backend_note)
        for _ in range(3):  # directions out of the feasible set
            u = pr.AT @ rng.normal(size=m)
            u /= np.linalg.norm(u)
            a, b = 0.0, 1.0
            while lp_margin(pr.AT, pr.w + b * u, lo, hi) > 0 and b < 1e9:
                a, b = b, 2.0 * b
            for _ in range(50):
                mid = 0.5 * (a + b)
                a, b = (mid, b) if lp_margin(pr.AT, pr.w + mid * u, lo, hi) > 0 else (a, mid)
            slope = (1e-3 - lp_margin(pr.AT, pr.w + 2 * b * u, lo, hi)) / (2 * b)
            for k in (1.0, 5.0, 50.0):
                w_out = pr.w + (b + k * 1e-3 / slope) * u
                if lp_margin(pr.AT, w_out, lo, hi) > -1e-4:
                    continue
                assert not d.compute(pr.AT, w_out).wrench_met
                res = d.compute(pr.AT, pr.w)
                assert res.producer is Producer.FEASIBILITY_LP and res.wrench_met, seed
                _assert_feasible_forces(pr.AT, pr.w, res.forces, lo, hi)
                pairs += 1
        found += 1
    assert found >= 3 and pairs >= 20, (found, pairs)


def test_the_fallback_finds_what_puncture_misses():
    """Misses exist (the test above exercises the fallback) and the fallback closes them."""
    missed = found = 0
    for seed in range(300):
        n = (2, 3, 6)[seed % 3]
        m = n + 2 + seed % 3
        pr = make_problem(90000 + seed, n, m, spread=0.3)
        box = _at_margin(pr, 1e-3)
        if box is None:
            continue
        lo, hi = box
        off = ForceDistributor(n, lo, hi, DistributorConfig(exact_fallback=False))
        if off.compute(pr.AT, pr.w).wrench_met:
            continue
        missed += 1
        got = []
        for backend in BACKENDS:
            cfg = DistributorConfig(backend=backend)
            res = ForceDistributor(n, lo, hi, cfg).compute(pr.AT, pr.w)
            assert res.producer is Producer.FEASIBILITY_LP and res.wrench_met
            _assert_feasible_forces(pr.AT, pr.w, res.forces, lo, hi)
            got.append(res.forces)
        # the C twin (csrc/distribute.c feasible_vertex) takes the same pivots
        np.testing.assert_allclose(got[1], got[0], atol=1e-7 * float(hi.max()))
        found += 1
    assert missed >= 3, "no case where puncture misses: the test does not test the fallback"
    assert found == missed


def test_fallback_after_a_break_reports_zero_on_the_broken_cable():
    """A case puncture misses on the 5 cables left of 6: the fallback solves it there."""
    keep = np.arange(6) != 3
    tried = 0
    for seed in range(400):
        pr = make_problem(5000 + seed, 3, 6, spread=0.3)
        box = _at_margin(type(pr)(pr.AT[:, keep], pr.w, pr.lo[keep], pr.hi[keep]), 1e-3)
        if box is None:
            continue
        lo, hi = pr.lo.copy(), pr.hi.copy()
        lo[keep], hi[keep] = box
        off = ForceDistributor(3, lo, hi, DistributorConfig(exact_fallback=False))
        off.remove_cable(3)
        if off.compute(pr.AT, pr.w).wrench_met:
            continue
        for backend in BACKENDS:
            d = ForceDistributor(3, lo, hi, DistributorConfig(backend=backend))
            d.remove_cable(3)
            res = d.compute(pr.AT, pr.w)
            assert res.producer is Producer.FEASIBILITY_LP and res.wrench_met
            assert res.forces[3] == 0.0
            _assert_feasible_forces(pr.AT[:, keep], pr.w, res.forces[keep], lo[keep], hi[keep])
        tried += 1
        if tried == 3:
            return
    pytest.fail(f"only {tried} missed cases found")


# ---- the force-rate limit -----------------------------------------------------------------


def test_rate_limiter_against_a_scalar_reference():
    rng = np.random.default_rng(3)
    lo, hi = np.full(4, 5.0), np.full(4, 150.0)
    on = np.ones(4, dtype=bool)
    lim = ForceRateLimiter(2.0)
    prev, target = None, np.zeros(4)
    for k in range(200):
        if k % 20 == 0:
            target = rng.uniform(5.0, 150.0, 4)
        if k == 120:
            on[2] = False
        raw = np.where(on, target, 0.0)
        out = lim.apply(raw, on, lo, hi)
        for i in range(4):  # one cable at a time, by hand
            if prev is None:
                want = raw[i]
            elif not on[i]:
                want = 0.0
            else:
                want = min(max(raw[i], prev[i] - 2.0), prev[i] + 2.0)
                want = min(max(want, 5.0), 150.0)
            assert out[i] == pytest.approx(want, abs=1e-12)
        prev = out


def test_rate_limiter_stays_in_the_box_when_the_limits_move():
    lim = ForceRateLimiter(1.0)
    on = np.ones(2, dtype=bool)
    lim.apply(np.array([100.0, 100.0]), on, np.full(2, 5.0), np.full(2, 150.0))
    out = lim.apply(np.array([20.0, 20.0]), on, np.full(2, 5.0), np.full(2, 50.0))
    assert np.all(out == 50.0)  # the box wins over the rate


@pytest.mark.parametrize("backend", BACKENDS)
def test_distributor_rate_limit_bounds_the_step_and_recomputes_the_residual(backend):
    rate, period = 1000.0, 1e-3
    cfg = DistributorConfig(backend=backend, max_force_rate=rate, period=period)
    pr = make_problem(11, 3, 6, spread=0.6)
    d = ForceDistributor(3, pr.lo, pr.hi, cfg)
    free = ForceDistributor(3, pr.lo, pr.hi, DistributorConfig(backend=backend))
    rng = np.random.default_rng(5)
    prev = None
    for k in range(60):
        w = pr.w * (1.0 + 0.5 * np.sin(0.3 * k)) + rng.normal(0, 20.0, 3) * (k % 7 == 0)
        if k == 40:
            d.remove_cable(1)
            free.remove_cable(1)
        res = d.compute(pr.AT, w)
        raw = free.compute(pr.AT, w)
        assert np.all(res.forces >= np.where(d.active, pr.lo, 0.0))
        assert np.all(res.forces <= pr.hi)
        np.testing.assert_allclose(res.residual, pr.AT @ res.forces + w, atol=1e-9)
        if prev is not None:
            step = np.abs(res.forces - prev)[d.active]
            assert step.max() <= rate * period * (1 + 1e-12)
            if k == 40:
                assert res.forces[1] == 0.0  # the broken cable drops at once
        if np.abs(res.forces - raw.forces).max() > 1e-9:
            assert not res.wrench_met and "rate limited" in res.status
        prev = res.forces


def test_r2_rescue_with_the_recommended_rate_limit_switches_without_a_jump():
    """docs/results.md: without the limit the NC -> puncture switch steps 57.7 N (26x its
    neighbours); with the default limit (MAX_FORCE_RATE) every switch step is <= 2x its
    neighbours' median, and the rescue settles within +10 % of the unlimited time."""
    from dataclasses import replace
    from pathlib import Path

    from cdpr_core.transfer import MAX_FORCE_RATE
    from cdpr_tools.scenario.config import load_scenario
    from cdpr_tools.scenario.metrics import summarize
    from cdpr_tools.scenario.run import run_scenario

    path = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "r2_rescue.yaml"
    base = replace(load_scenario(path), duration=1.6)
    free = summarize(run_scenario(replace(base, max_force_rate=0.0)))
    lim = summarize(run_scenario(replace(base, max_force_rate=MAX_FORCE_RATE)))
    assert max(s["force_jump_N"] / s["typical_step_change_N"] for s in free["switches"]) > 10
    assert lim["switches"]
    for s in lim["switches"]:
        assert s["force_jump_N"] <= 2.0 * s["typical_step_change_N"] + 1e-9, s
        assert s["force_jump_N"] <= MAX_FORCE_RATE * base.dt * (1 + 1e-9)
    assert lim["t_end_s"] <= 1.10 * free["t_end_s"]
    assert lim["bounds"]["within_bounds"] and lim["bounds"]["broken_cables_zero"]
