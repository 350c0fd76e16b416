"""Closed-form force distributions: Pott, Bruckmann, Mikelsons 2009 and its improved
variant (Pott 2013), a feasible method that covers (nearly) the whole workspace.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .solution_space import GramFactor

__all__ = ["closed_form", "improved_closed_form"]

FloatArray = NDArray[np.float64]


def closed_form(
    AT: FloatArray, w: FloatArray, f_min: FloatArray, f_max: FloatArray, fac: GramFactor
) -> FloatArray:
    """f = f_m - A^{+T} (w + A^T f_m), f_m = (f_min + f_max) / 2 (Pott et al. 2009).

    The point of S closest to the box centre; feasible only if it lies in the box.
    """
    f_m = 0.5 * (f_min + f_max)
    return f_m - _pinv(AT, fac) @ (w + AT @ f_m)


def _pinv(AT: FloatArray, fac: GramFactor) -> FloatArray:
    """(A^T)^+ from the factor (its SVD), else A (A^T A)^+."""
    return fac.AT_pinv if fac.AT_pinv is not None else AT.T @ fac.G_pinv


def improved_closed_form(
    AT: FloatArray,
    w: FloatArray,
    f_min: FloatArray,
    f_max: FloatArray,
    fac: GramFactor,
    tol: float = 1e-9,
) -> FloatArray | None:
    """Improved closed form (Pott 2013): fix the most violated cable at its bound and repeat.

    Each fixing moves cable k to the wrench side, w <- w + a_k f_k, and removes column a_k;
    the reduced matrix's pseudo-inverse comes from its SVD (at most r of them), not from a
    Sherman-Morrison downdate of (A^T A)^+, whose normal-equation error ~eps cond^2 reached
    1e-6 N at cond 5e3 (issue #16).

    Parameters
    ----------
    tol : float  violations up to tol * max(f_max) [N] count as feasible.

    Returns
    -------
    (m,) ndarray inside [f_min, f_max] with A^T f = -w, or None when fewer than n cables
    would remain free (the method finds no feasible distribution).
    """
    n, m = AT.shape
    if fac.rank < n:
        return None
    pinv = _pinv(AT, fac)
    free = np.ones(m, dtype=bool)
    f = np.empty(m)
    w_eff = w
    f_tol = tol * float(f_max.max())
    A_F, lo_F, hi_F = AT, f_min, f_max  # the free cables (all of them at first)
    for _ in range(m - n + 1):
        f_m = 0.5 * (lo_F + hi_F)
        f_F = f_m - pinv @ (w_eff + A_F @ f_m)
        low = lo_F - f_F
        high = f_F - hi_F
        viol = np.maximum(low, high)
        k_local = int(viol.argmax())
        if viol[k_local] <= f_tol:
            f[free] = f_F.clip(lo_F, hi_F)
            return f
        if A_F.shape[1] <= n:
            return None
        k = int(np.flatnonzero(free)[k_local])
        bound = f_min[k] if low[k_local] > high[k_local] else f_max[k]
        f[k] = bound
        free[k] = False
        w_eff = w_eff + AT[:, k] * bound
        A_F, lo_F, hi_F = AT[:, free], f_min[free], f_max[free]
        U, sv, Vt = np.linalg.svd(A_F, full_matrices=False)
        if sv[-1] <= 1e-6 * sv[0]:  # the remaining cables would lose rank
            return None
        pinv = (Vt.T / sv) @ U.T
    return None
