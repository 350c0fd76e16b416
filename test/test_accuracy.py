"""Issue #16, item 3: the numpy reference at condition numbers of 1e4 and above, against
exact rational arithmetic (fractions.Fraction; mpmath is not installed).

Before the SVD-based gram_factor (eigen-decomposition of A^T A, normal equations) f0 was
off by ~5e-7 N at cond 1e4 and ~4e-5 N at cond 1e5 on these problems."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from cdpr_core.closed_form import improved_closed_form
from cdpr_core.solution_space import gram_factor, min_norm_forces


def _solve(M: list[list[Fraction]], b: list[Fraction]) -> list[Fraction]:
    n = len(b)
    R = [[*row, bi] for row, bi in zip(M, b, strict=True)]
    for c in range(n):
        p = next(r for r in range(c, n) if R[r][c] != 0)
        R[c], R[p] = R[p], R[c]
        for r in range(n):
            if r != c and R[r][c] != 0:
                q = R[r][c] / R[c][c]
                R[r] = [a - q * b for a, b in zip(R[r], R[c], strict=True)]
    return [R[i][n] / R[i][i] for i in range(n)]


def _exact_point(A, w, cols, f_m):
    """f_F = f_m - A_F^T (A_F A_F^T)^-1 (w + A_F f_m) exactly, over the columns cols."""
    n = len(A)
    rhs = [w[i] + sum(A[i][c] * f_m[c] for c in cols) for i in range(n)]
    G = [[sum(A[i][c] * A[j][c] for c in cols) for j in range(n)] for i in range(n)]
    y = _solve(G, rhs)
    return {c: f_m[c] - sum(A[i][c] * y[i] for i in range(n)) for c in cols}


def _exact_icf(AT, w, lo, hi):
    """Pott 2013's improved closed form in rational arithmetic (same fixing rule)."""
    n, m = AT.shape
    A = [[Fraction(float(x)) for x in row] for row in AT]
    W = [Fraction(float(x)) for x in w]
    L, H = [Fraction(float(x)) for x in lo], [Fraction(float(x)) for x in hi]
    f_m = [(a + b) / 2 for a, b in zip(L, H, strict=True)]
    free, f = list(range(m)), {}
    while True:
        fF = _exact_point(A, W, free, f_m)
        viol = {c: max(L[c] - fF[c], fF[c] - H[c]) for c in free}
        k = max(free, key=lambda c: viol[c])
        if viol[k] <= 0:
            f.update(fF)
            return np.array([float(f[c]) for c in range(m)])
        assert len(free) > n
        f[k] = L[k] if L[k] - fF[k] > fF[k] - H[k] else H[k]
        W = [W[i] + A[i][k] * f[k] for i in range(n)]
        free.remove(k)


def _problem(cond: float, n: int, m: int, seed: int):
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    V, _ = np.linalg.qr(rng.normal(size=(m, m)))
    AT = U @ np.diag(np.logspace(0, -np.log10(cond), n)) @ V[:, :n].T
    return AT, rng


@pytest.mark.parametrize("cond", [1e4, 1e5])
def test_min_norm_forces_at_high_condition_against_rationals(cond):
    for seed in range(6):
        AT, rng = _problem(cond, 6, 8, seed)
        w = -AT @ rng.uniform(10.0, 140.0, 8)
        A = [[Fraction(float(x)) for x in row] for row in AT]
        W = [-Fraction(float(x)) for x in w]
        zero = [Fraction(0)] * 8
        exact = _exact_point(A, [-x for x in W], range(8), zero)  # f_m = 0: f0
        want = np.array([float(exact[c]) for c in range(8)])
        got = min_norm_forces(AT, w, gram_factor(AT))
        assert np.abs(got - want).max() <= 1e-10 * cond / 1e4 * 10, np.abs(got - want).max()


@pytest.mark.parametrize("cond", [1e4, 3e4])
def test_improved_closed_form_at_high_condition_against_rationals(cond):
    checked = 0
    for seed in range(80):
        AT, rng = _problem(cond, 3, 6, 100 + seed)
        lo, hi = np.full(6, 5.0), np.full(6, 150.0)
        w = -AT @ rng.uniform(-10.0, 165.0, 6)  # some cables must be fixed at a bound
        f = improved_closed_form(AT, w, lo, hi, gram_factor(AT))
        if f is None or np.all((f > lo + 1e-3) & (f < hi - 1e-3)):
            continue  # infeasible for the method, or no fixing happened
        want = _exact_icf(AT, w, lo, hi)
        assert np.abs(f - want).max() <= 1e-8, np.abs(f - want).max()
        checked += 1
    assert checked >= 3
