"""The solution space S = {f : A^T f = -w} = {f0 + H lambda} (Boumann & Bruckmann 2020, eqs. 5-7).

Everything here is built on one factorisation per cycle: the eigen-decomposition of the
Gram matrix A^T A (n x n), which yields its (pseudo-)inverse, the rank of A^T, and with it
f0, the closed forms and the nearest-corner distances.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["GramFactor", "gram_factor", "kernel_basis", "min_norm_forces"]

FloatArray = NDArray[np.float64]


class GramFactor(NamedTuple):
    """Pseudo-inverse of the Gram matrix A^T A and the rank of A^T.

    Attributes
    ----------
    G_pinv : (n, n) ndarray   (A^T A)^+, equal to (A^T A)^-1 when A^T has full row rank.
    rank : int                numerical rank of A^T.
    cond : float              condition number of A^T (ratio of extreme singular values).
    """

    G_pinv: FloatArray
    rank: int
    cond: float


def gram_factor(AT: FloatArray, rank_tol: float = 1e-6) -> GramFactor:
    """Factorise A^T A once per cycle.

    Parameters
    ----------
    AT : (n, m) ndarray   structure matrix A^T.
    rank_tol : float      singular values below rank_tol * sigma_max count as zero. The
        eigenvalues of A^T A carry rounding of ~eps * lambda_max, i.e. ~1e-8 sigma_max in
        singular values, so rank_tol must stay well above 1e-8; a CDPR pose with
        cond(A^T) > 1e6 is singular for any practical purpose.
    """
    lam, Q = np.linalg.eigh(AT @ AT.T)
    lam_min, lam_max = float(lam[0]), float(lam[-1])
    # lambda = sigma^2, so the rank test on lambda uses rank_tol^2.
    floor = (rank_tol * rank_tol) * lam_max
    cond = math.sqrt(lam_max / lam_min) if lam_min > 0 else math.inf
    if lam_min > floor:  # full row rank: the common case, one product
        return GramFactor((Q / lam) @ Q.T, lam.size, cond)
    keep = lam > floor if lam_max > 0 else lam > math.inf
    Qk = Q[:, keep] / np.sqrt(lam[keep])
    return GramFactor(Qk @ Qk.T, int(keep.sum()), cond)


def min_norm_forces(AT: FloatArray, w: FloatArray, fac: GramFactor) -> FloatArray:
    """f0 = -A^{+T} w, the least-norm point of S (eq. 5).

    When A^T lacks full row rank (m < n, or a singular pose) f0 is the least-norm
    least-squares solution: it makes ||A^T f + w|| as small as any f can.

    >>> AT = np.array([[1.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    >>> min_norm_forces(AT, np.array([-2.0, -1.0]), gram_factor(AT))
    array([ 1., -1.,  1.])
    """
    return -(AT.T @ (fac.G_pinv @ w))


def kernel_basis(AT: FloatArray, rank_tol: float = 1e-10) -> FloatArray:
    """Orthonormal kernel H = [h_1 ... h_r] of A^T, m x (m - rank) (eqs. 6-7): A^T h_k = 0."""
    _, s, Vt = np.linalg.svd(AT, full_matrices=True)
    rank = int(np.sum(s > rank_tol * s[0])) if s.size and s[0] > 0 else 0
    return Vt[rank:].T.copy()
