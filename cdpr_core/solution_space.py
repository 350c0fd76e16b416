"""The solution space S = {f : A^T f = -w} = {f0 + H lambda} (Boumann & Bruckmann 2020, eqs. 5-7).

Everything here is built on one factorisation per cycle: the thin SVD of A^T, which
yields the pseudo-inverses of A^T and of the Gram matrix A^T A, the rank of A^T, and with
them f0, the closed forms and the nearest-corner distances.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["GramFactor", "gram_factor", "kernel_basis", "min_norm_forces"]

FloatArray = NDArray[np.float64]


class GramFactor(NamedTuple):
    """Pseudo-inverse of the Gram matrix A^T A and of A^T, and the rank of A^T.

    Attributes
    ----------
    G_pinv : (n, n) ndarray   (A^T A)^+, equal to (A^T A)^-1 when A^T has full row rank.
    rank : int                numerical rank of A^T.
    cond : float              condition number of A^T (ratio of extreme singular values).
    AT_pinv : (m, n) ndarray  (A^T)^+ = A (A^T A)^+, from the SVD (None: use A G_pinv).
    """

    G_pinv: FloatArray
    rank: int
    cond: float
    AT_pinv: FloatArray | None = None


def gram_factor(AT: FloatArray, rank_tol: float = 1e-6) -> GramFactor:
    """Factorise A^T once per cycle: its thin SVD A^T = U S V^T.

    (A^T)^+ = V S^-1 U^T and (A^T A)^+ = U S^-2 U^T come from the singular values
    themselves, not from the eigenvalues of A^T A (normal equations), so f0 = -(A^T)^+ w
    carries an error ~eps cond(A^T) instead of ~eps cond(A^T)^2 (issue #16: 1.6e-6 N off
    on an ipanema1 pose of condition 5e3).

    Parameters
    ----------
    AT : (n, m) ndarray   structure matrix A^T.
    rank_tol : float      singular values below rank_tol * sigma_max count as zero; a CDPR
        pose with cond(A^T) > 1e6 is singular for any practical purpose.
    """
    U, sv, Vt = np.linalg.svd(AT, full_matrices=False)
    n = AT.shape[0]
    s_max = float(sv[0]) if sv.size else 0.0
    s_min = float(sv[-1]) if sv.size == n else 0.0
    cond = s_max / s_min if s_min > 0 else math.inf
    keep = sv > rank_tol * s_max if s_max > 0 else sv > math.inf
    Uk, sk, Vk = U[:, keep], sv[keep], Vt[keep].T
    G_pinv = (Uk / (sk * sk)) @ Uk.T
    return GramFactor(G_pinv, int(keep.sum()), cond, (Vk / sk) @ Uk.T)


def min_norm_forces(AT: FloatArray, w: FloatArray, fac: GramFactor) -> FloatArray:
    """f0 = -A^{+T} w, the least-norm point of S (eq. 5).

    When A^T lacks full row rank (m < n, or a singular pose) f0 is the least-norm
    least-squares solution: it makes ||A^T f + w|| as small as any f can.

    >>> AT = np.array([[1.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    >>> min_norm_forces(AT, np.array([-2.0, -1.0]), gram_factor(AT)) + 0.0
    array([ 1., -1.,  1.])
    """
    if fac.AT_pinv is not None:
        return -(fac.AT_pinv @ w)
    return -(AT.T @ (fac.G_pinv @ w))


def kernel_basis(AT: FloatArray, rank_tol: float = 1e-10) -> FloatArray:
    """Orthonormal kernel H = [h_1 ... h_r] of A^T, m x (m - rank) (eqs. 6-7): A^T h_k = 0."""
    _, s, Vt = np.linalg.svd(AT, full_matrices=True)
    rank = int(np.sum(s > rank_tol * s[0])) if s.size and s[0] > 0 else 0
    return Vt[rank:].T.copy()
