"""Issue #16, item 3: the numpy reference and the compiled kernel at condition numbers of
1e4 .. 1e6, against exact rational arithmetic (fractions.Fraction; mpmath is not installed).

Both must stay within ~10 eps cond(A^T) |f| (the bound of a backward-stable solve; TOL
below is 2e-15 cond max|f|). Normal equations miss it by a factor ~cond. Before the
SVD-based gram_factor (numpy) and the Householder QR (csrc/distribute.c; before that a
Cholesky inverse of A^T A and Sherman-Morrison downdates) on these problems, numpy f0 was
off by ~5e-7 N at cond 1e4 and ~4e-5 N at cond 1e5; the kernel's f0 by 2.3e-7 / 1.1e-5 /
2.0e-3 N and its improved closed form by 1.1e-6 / 3.3e-5 / 5.7e-3 N at 1e4 / 1e5 / 1e6
(now 5e-11 / 7e-10 / 1.2e-8 N and 5e-11 / 1.1e-9 / 3.8e-9 N).

The kernel runs here with rank_tol 1e-9 (the distributor's 1e-6 would call cond 1e6
singular); the numpy functions get the same factor tolerance."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from cdpr_core import compiled
from cdpr_core.closed_form import improved_closed_form
from cdpr_core.puncture import puncture_from_factor
from cdpr_core.solution_space import gram_factor, min_norm_forces

RANK_TOL = 1e-9


def _tol(cond: float, f_scale: float) -> float:
    return 2e-15 * cond * f_scale


def _kernel_forces(AT, w, lo, hi, icf: bool) -> np.ndarray | None:
    """The compiled kernel's feasible method alone (MODE_FEASIBLE, no LP fallback)."""
    lib, why = compiled.load()
    if lib is None:
        pytest.skip(why)
    n, m = AT.shape
    k = compiled.CompiledKernel(
        n, m, np.arange(m), lo, hi, icf, 2.0, 1e-9 * float(hi.max()), 1e-9, RANK_TOL
    )
    code = k.run(AT, w, compiled.KernelMode.FEASIBLE)
    return k.forces.copy() if code >= 0 else None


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


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
@pytest.mark.parametrize("cond", [1e4, 1e5, 1e6])
@pytest.mark.parametrize(("n", "m"), [(6, 8), (3, 6)])
def test_min_norm_forces_at_high_condition_against_rationals(backend, cond, n, m):
    """f0 = -A^{+T} w (eq. 5): inside a wide box, the kernel's puncture returns it as is."""
    for seed in range(6):
        AT, rng = _problem(cond, n, m, seed)
        w = -AT @ rng.uniform(10.0, 140.0, m)
        A = [[Fraction(float(x)) for x in row] for row in AT]
        exact = _exact_point(A, [Fraction(float(x)) for x in w], range(m), [Fraction(0)] * m)
        want = np.array([float(exact[c]) for c in range(m)])
        if backend == "numpy":
            got = min_norm_forces(AT, w, gram_factor(AT, RANK_TOL))
        else:
            got = _kernel_forces(AT, w, np.full(m, -1e4), np.full(m, 1e4), icf=False)
        assert got is not None
        err = np.abs(got - want).max()
        assert err <= _tol(cond, 140.0), err


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
@pytest.mark.parametrize("cond", [1e4, 1e5, 3e5])
def test_improved_closed_form_at_high_condition_against_rationals(backend, cond):
    checked = 0
    for seed in range(80):
        AT, rng = _problem(cond, 3, 6, 100 + seed)
        lo, hi = np.full(6, 5.0), np.full(6, 150.0)
        w = -AT @ rng.uniform(-10.0, 165.0, 6)  # some cables must be fixed at a bound
        if backend == "numpy":
            f = improved_closed_form(AT, w, lo, hi, gram_factor(AT, RANK_TOL))
        else:
            f = _kernel_forces(AT, w, lo, hi, icf=True)
        if f is None or np.all((f > lo + 1e-3) & (f < hi - 1e-3)):
            continue  # infeasible for the method, or no fixing happened
        want = _exact_icf(AT, w, lo, hi)
        assert np.abs(f - want).max() <= _tol(cond, 150.0), np.abs(f - want).max()
        checked += 1
    assert checked >= 3


def _det(M: list[list[Fraction]]) -> Fraction:
    n, R, d = len(M), [row[:] for row in M], Fraction(1)
    for c in range(n):
        p = next((r for r in range(c, n) if R[r][c] != 0), None)
        if p is None:
            return Fraction(0)
        if p != c:
            R[c], R[p], d = R[p], R[c], -d
        d *= R[c][c]
        for r in range(c + 1, n):
            q = R[r][c] / R[c][c]
            R[r] = [a - q * b for a, b in zip(R[r], R[c], strict=True)]
    return d


def _exact_puncture_r1(AT, w, lo, hi):
    """r = 1 exactly: S = f0 + lambda h (h by cofactors), the box's interval of lambda and
    its point nearest 0; None when the interval is empty or f0 is in the box."""
    m = AT.shape[1]
    A = [[Fraction(float(x)) for x in row] for row in AT]
    W = [Fraction(float(x)) for x in w]
    L, H = [Fraction(float(x)) for x in lo], [Fraction(float(x)) for x in hi]
    f0 = _exact_point(A, W, range(m), [Fraction(0)] * m)
    h = [(-1) ** i * _det([[row[c] for c in range(m) if c != i] for row in A]) for i in range(m)]
    if all(L[c] <= f0[c] <= H[c] for c in range(m)):
        return None
    lam_lo, lam_hi = None, None
    for c in range(m):
        a, b = (L[c] - f0[c]) / h[c], (H[c] - f0[c]) / h[c]
        a, b = min(a, b), max(a, b)
        lam_lo = a if lam_lo is None else max(lam_lo, a)
        lam_hi = b if lam_hi is None else min(lam_hi, b)
    if lam_lo > lam_hi:
        return None
    lam = min(max(Fraction(0), lam_lo), lam_hi)
    return np.array([float(f0[c] + lam * h[c]) for c in range(m)])


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
@pytest.mark.parametrize("cond", [1e4, 1e5, 1e6])
@pytest.mark.parametrize("n", [2, 3, 6])
def test_puncture_r1_at_high_condition_against_rationals(backend, cond, n):
    """The puncture point on the line S (r = 1) where f0 leaves the box."""
    m, checked = n + 1, 0
    lo, hi = np.full(m, 5.0), np.full(m, 150.0)
    for seed in range(40):
        AT, rng = _problem(cond, n, m, 500 + seed)
        w = -AT @ rng.uniform(5.0, 150.0, m)  # feasible; f0 is often outside the box
        want = _exact_puncture_r1(AT, w, lo, hi)
        if want is None:
            continue
        if backend == "numpy":
            f = puncture_from_factor(AT, w, lo, hi, gram_factor(AT, RANK_TOL))
        else:
            f = _kernel_forces(AT, w, lo, hi, icf=False)
        assert f is not None
        assert np.abs(f - want).max() <= _tol(cond, 150.0), (seed, np.abs(f - want).max())
        checked += 1
    assert checked >= 3
