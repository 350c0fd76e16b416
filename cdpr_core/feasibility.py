"""Exact feasibility test of A^T f = -w, f_min <= f <= f_max: phase 1 of a dense
bounded-variable simplex (the fallback when the puncture method finds nothing).

The puncture method's inner point, the improved closed form (Pott 2013), can miss feasible
wrenches for r >= 2 (it fixes the most violated cable, not necessarily a binding one). A
linear programme decides feasibility exactly: with x = f - f_min in [0, u], u = f_max -
f_min, and one artificial a_k >= 0 per (sign-normalised) row,

    minimise sum_k a_k   subject to   A^T x + a = b,  b = -w - A^T f_min  (b >= 0),

the wrench is feasible iff the minimum is 0 (within tol). Nonbasic variables sit at either
bound (the bounded-variable simplex, Dantzig 1955), so the tableau has only n rows and m + n
columns; Bland's rule (smallest index enters and leaves) excludes cycling, so it ends in
finitely many pivots. The basic forces are recomputed at the end from the original
columns with a pivoted LU solve of the basis matrix (np.linalg.solve), so the tableau's
rounding does not reach A^T f + w.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["feasible_vertex"]

FloatArray = NDArray[np.float64]

_PIVOT_TOL = 1e-11  # relative: tableau entries below it do not pivot


def feasible_vertex(
    AT: FloatArray, w: FloatArray, f_min: FloatArray, f_max: FloatArray, tol: float = 1e-9
) -> FloatArray | None:
    """A vertex of {f : A^T f = -w, f_min <= f <= f_max}, or None when it is empty.

    Parameters
    ----------
    AT : (n, m) structure matrix A^T (any rank; rows of zeros need w_k = 0).
    w : (n,) wrench.
    f_min, f_max : (m,) limits [N], f_min < f_max.
    tol : the phase-1 optimum (the summed wrench residual of the unit-norm rows, [N])
        may be up to tol * max(f_max) for the wrench to count as feasible.

    >>> AT = np.array([[1.0, -1.0]])
    >>> feasible_vertex(AT, np.array([-5.0]), np.array([1.0, 1.0]), np.array([10.0, 10.0]))
    array([6., 1.])
    >>> feasible_vertex(AT, np.array([-20.0]), np.array([1.0, 1.0]), np.array([10.0, 10.0]))
    """
    m = AT.shape[1]
    u = f_max - f_min
    scale = float(np.max(np.abs(f_max)))
    f_tol = tol * scale
    # unit-norm rows so that the residual is in N along each row's direction
    norms = np.sqrt(np.einsum("ij,ij->i", AT, AT))
    zero = norms <= 1e-300
    b_raw = -w - AT @ f_min
    if np.any(np.abs(b_raw[zero]) > f_tol):
        return None
    rows = ~zero
    A = AT[rows] / norms[rows, None]
    b = b_raw[rows] / norms[rows]
    sign = np.where(b < 0.0, -1.0, 1.0)
    A, b = A * sign[:, None], b * sign
    k = A.shape[0]
    # tableau columns: x_0..x_{m-1}, a_0..a_{k-1}; basis starts as the artificials
    T = np.hstack([A, np.eye(k)])
    ub = np.concatenate([u, np.full(k, np.inf)])
    basis = np.arange(m, m + k)
    at_upper = np.zeros(m + k, dtype=bool)
    xB = b.copy()
    cost = np.concatenate([np.zeros(m), np.ones(k)])
    out = np.zeros(m + k, dtype=bool)  # artificials that left the basis stay at 0 for good
    piv_tol = _PIVOT_TOL * max(1.0, float(np.abs(A).max()) if A.size else 1.0)
    d_tol = 1e-12 * max(1.0, float(b.sum()))
    for _ in range(50 * (m + k)):
        d = cost - cost[basis] @ T  # reduced costs
        d[basis] = 0.0
        improving = np.flatnonzero(~out & ((~at_upper & (d < -d_tol)) | (at_upper & (d > d_tol))))
        if improving.size == 0:
            break
        j = int(improving[0])  # Bland: smallest index enters
        sigma = -1.0 if at_upper[j] else 1.0
        alpha = sigma * T[:, j]
        t_best, leave, to_upper = ub[j], -1, False
        for i in range(k):  # ratio test, ties to the smallest basic index (Bland)
            if alpha[i] > piv_tol:
                t, up = xB[i] / alpha[i], False
            elif alpha[i] < -piv_tol and np.isfinite(ub[basis[i]]):
                t, up = (ub[basis[i]] - xB[i]) / -alpha[i], True
            else:
                continue
            t = max(t, 0.0)
            if t < t_best or (t == t_best and leave >= 0 and basis[i] < basis[leave]):
                t_best, leave, to_upper = t, i, up
        if not np.isfinite(t_best):  # cannot happen in phase 1 (bounded below by 0)
            break
        xB -= t_best * alpha
        if leave < 0:  # the entering variable runs to its other bound
            at_upper[j] = not at_upper[j]
            continue
        old = int(basis[leave])
        at_upper[old] = to_upper
        if old >= m:
            out[old] = True
        entering_value = (ub[j] if at_upper[j] else 0.0) + sigma * t_best
        at_upper[j] = False
        T[leave] /= T[leave, j]
        others = np.arange(k) != leave
        T[others] -= np.outer(T[others, j], T[leave])
        basis[leave] = j
        xB[leave] = entering_value
    # the vertex of the final basis, re-solved on the original (scaled) columns
    T0 = np.hstack([A, np.eye(k)])
    x = np.where(at_upper, ub, 0.0)
    x[basis] = 0.0
    x[basis] = np.linalg.solve(T0[:, basis], b - T0 @ x)
    f = f_min + x[:m]
    resid = (AT @ f + w)[rows] / norms[rows]
    if np.abs(resid).sum() > f_tol:
        return None
    if np.any(f < f_min - f_tol) or np.any(f > f_max + f_tol):
        return None
    return np.clip(f, f_min, f_max)
