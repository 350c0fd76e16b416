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

When the minimum is positive, the phase-1 duals y = c_B B^-1 give a separating direction
z (feasibility_certificate): z . (A^T f + w) > 0 for every f in the box, so -w lies outside
the zonotope A^T [f_min, f_max]. Outside the WFW the loop meets infeasible wrenches every
cycle, and a direction found in one cycle usually still separates in the next: the
compiled kernel keeps it and tests it (separates, O(n m)) before running the simplex
again. The test is a proof, with the LP's own tolerance, never a guess.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["feasibility_certificate", "feasible_vertex", "separates"]

FloatArray = NDArray[np.float64]

_PIVOT_TOL = 1e-11  # relative: tableau entries below it do not pivot


def feasible_vertex(
    AT: FloatArray, w: FloatArray, f_min: FloatArray, f_max: FloatArray, tol: float = 1e-9
) -> FloatArray | None:
    """A vertex of {f : A^T f = -w, f_min <= f <= f_max}, or None when it is empty.

    See :func:`_phase1` for the parameters.

    >>> AT = np.array([[1.0, -1.0]])
    >>> feasible_vertex(AT, np.array([-5.0]), np.array([1.0, 1.0]), np.array([10.0, 10.0]))
    array([6., 1.])
    >>> feasible_vertex(AT, np.array([-20.0]), np.array([1.0, 1.0]), np.array([10.0, 10.0]))
    """
    return _phase1(AT, w, f_min, f_max, tol)[0]


def feasibility_certificate(
    AT: FloatArray, w: FloatArray, f_min: FloatArray, f_max: FloatArray, tol: float = 1e-9
) -> FloatArray | None:
    """The phase-1 dual direction z (n,) when the wrench is infeasible (feasible_vertex is
    None), scaled so that max_k |z_k| |A^T_k| = 1; None when it is feasible. z = -D y with
    y = c_B B^-1 the duals of the sign-normalised unit rows (scaling D): the phase-1 optimum
    equals z . w + sum_c min(f_min,c a_c . z, f_max,c a_c . z), the gap of :func:`separates`.

    >>> AT = np.array([[1.0, -1.0]])
    >>> feasibility_certificate(AT, np.array([-20.0]), np.array([1.0, 1.0]), np.array([10.0, 10.0]))
    array([-0.70710678])
    """
    f, z = _phase1(AT, w, f_min, f_max, tol)
    return z if f is None else None


def separates(
    AT: FloatArray,
    w: FloatArray,
    f_min: FloatArray,
    f_max: FloatArray,
    z: FloatArray,
    tol: float = 1e-9,
) -> bool:
    """True when z proves {A^T f = -w, f_min <= f <= f_max} empty beyond what
    :func:`feasible_vertex` accepts (csrc/distribute.c ``separates``).

    For every f of the box widened by f_tol = tol max(f_max) [N], z . (A^T f + w) >= gap =
    z . w + sum_c min((f_min,c - f_tol) s_c, (f_max,c + f_tol) s_c), s_c = a_c . z; and the
    LP's residual measure sum_k |res_k| / |A^T_k| is >= z . res / max_k |z_k| |A^T_k|. So
    gap > f_tol max_k |z_k| |A^T_k| (plus a rounding margin) means no f that the LP could
    return exists: the wrench is infeasible. A sufficient test: False proves nothing.

    >>> AT, lo, hi = np.array([[1.0, -1.0]]), np.array([1.0, 1.0]), np.array([10.0, 10.0])
    >>> separates(AT, np.array([-20.0]), lo, hi, np.array([-1.0]))
    True
    >>> separates(AT, np.array([-5.0]), lo, hi, np.array([-1.0]))
    False
    """
    f_tol = tol * float(np.max(np.abs(f_max)))
    zn = float(np.max(np.abs(z) * np.sqrt(np.einsum("ij,ij->i", AT, AT))))
    s = AT.T @ z
    terms = np.minimum((f_min - f_tol) * s, (f_max + f_tol) * s)
    gap = float(z @ w + terms.sum())
    mag = float(
        np.abs(z * w).sum()
        + (
            np.abs(AT * z[:, None]).sum(axis=0) * (np.maximum(np.abs(f_min), np.abs(f_max)) + f_tol)
        ).sum()
    )
    return zn > 0.0 and gap > f_tol * zn + 1e-12 * mag


def _phase1(
    AT: FloatArray, w: FloatArray, f_min: FloatArray, f_max: FloatArray, tol: float = 1e-9
) -> tuple[FloatArray | None, FloatArray | None]:
    """(vertex, None), or (None, separating direction z or None) when the set is empty.

    Parameters
    ----------
    AT : (n, m) structure matrix A^T (any rank; rows of zeros need w_k = 0).
    w : (n,) wrench.
    f_min, f_max : (m,) limits [N], f_min < f_max.
    tol : the phase-1 optimum (the summed wrench residual of the unit-norm rows, [N])
        may be up to tol * max(f_max) for the wrench to count as feasible.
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
        return None, None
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
    # phase-1 duals y = c_B B^-1: the artificials' columns of T are B^-1
    y = cost[basis] @ T[:, m:]
    z = np.zeros(AT.shape[0])
    z[rows] = -y * sign / norms[rows]
    big = float(np.abs(y).max()) if y.size else 0.0
    z = z / big if big > 0.0 else z
    # the vertex of the final basis, re-solved on the original (scaled) columns
    T0 = np.hstack([A, np.eye(k)])
    x = np.where(at_upper, ub, 0.0)
    x[basis] = 0.0
    x[basis] = np.linalg.solve(T0[:, basis], b - T0 @ x)
    f = f_min + x[:m]
    resid = (AT @ f + w)[rows] / norms[rows]
    if np.abs(resid).sum() > f_tol:
        return None, z
    if np.any(f < f_min - f_tol) or np.any(f > f_max + f_tol):
        return None, z
    return np.clip(f, f_min, f_max), None
