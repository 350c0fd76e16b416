"""Nearest corner method (Boumann & Bruckmann 2020, eqs. 11-13), for any m and r.

The corners F_E,j of the force box are weighted by their distance d_j to the solution
space S; the result is their weighted mean, so it always lies inside the box.

Two identities make it cheap and stable (shared/reference/algorithms.md §2):

* d_j^2 = e_j^T (A^T A)^+ e_j with e_j = A^T F_E,j + w, the wrench residual of the corner,
  so no projection onto S is needed;
* g_j / G = d_j^-p / sum_k d_k^-p (the paper's L cancels), evaluated as a softmax of
  -p log d_j, which never overflows (the paper reports trouble above p = 200).

Beyond the paper: when A^T lacks full row rank (m < n after breaks, or a singular pose)
(A^T A)^+ is the pseudo-inverse and S is read as the set of least-squares solutions
{f : A^T f = -w_proj}; d_j is then the distance of the corner to that set, and for r <= 0
(m <= n) it is simply ||F_E,j - f_ls|| with f_ls the unconstrained least-squares forces.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "blend_corners",
    "box_corners",
    "corner_distances_sq",
    "corner_weights",
    "problem_scale",
]

FloatArray = NDArray[np.float64]


def box_corners(f_min: FloatArray, f_max: FloatArray) -> FloatArray:
    """All 2^m corners F_E,j of the box [f_min, f_max], as a (2^m, m) array.

    Row j picks f_max for cable i where bit i of j is set.

    >>> box_corners(np.array([1.0, 2.0]), np.array([3.0, 4.0]))
    array([[1., 2.],
           [3., 2.],
           [1., 4.],
           [3., 4.]])
    """
    m = f_min.shape[0]
    if m > 20:
        raise ValueError(f"nearest corner needs 2^m corners; m = {m} is too many (max 20)")
    bits = (np.arange(2**m)[:, None] >> np.arange(m)[None, :]) & 1
    return f_min + bits * (f_max - f_min)


def problem_scale(w: FloatArray, f_min: FloatArray, f_max: FloatArray) -> float:
    """A power of two s with s * max(|w|, |f_min|, |f_max|) in [0.5, 1) (1 for all zeros).

    The weights (eq. 12) depend only on ratios of distances, so the distances may be taken
    in the scaled problem (s w, s F_E,j): d_j^2 of a wrench of 1e153 N or more overflows,
    (s d_j)^2 stays near 1. A power of two scales without rounding.

    >>> problem_scale(np.array([3.0, -1e300]), np.array([1.0]), np.array([10.0])) * 1e300
    0.7466108948025751
    """
    big = max(
        float(np.abs(w).max(initial=0.0)), float(np.abs(f_min).max()), float(np.abs(f_max).max())
    )
    return math.ldexp(1.0, -math.frexp(big)[1]) if big > 0.0 else 1.0


def corner_distances_sq(
    FE_AT: FloatArray, w: FloatArray, G_pinv: FloatArray, scale: float = 1.0
) -> FloatArray:
    """(s d_j)^2 = s^2 e_j^T (A^T A)^+ e_j, e_j = A^T F_E,j + w (eq. 11 without projections).

    Parameters
    ----------
    FE_AT : (2^m, n) ndarray  the corners mapped to wrench space, F_E @ A (rows A^T F_E,j).
    w : (n,) ndarray          desired wrench.
    G_pinv : (n, n) ndarray   (A^T A)^+.
    scale : float             s, e.g. problem_scale(w, f_min, f_max): keeps d^2 finite.
    """
    E = FE_AT * scale
    E += w * scale
    return np.einsum("ij,ij->i", E @ G_pinv, E)


def corner_weights(d2: FloatArray, p: float, d_tol_sq: float) -> FloatArray:
    """Normalised weights g_j / G (eqs. 12-13) from squared distances, in the log domain.

    g_j / G = exp(l_j - max l) / sum_k exp(l_k - max l), l_j = -(p/2) log d_j^2.
    Corners with d_j^2 <= d_tol_sq lie on S and share all the weight equally.
    """
    on_s = d2 <= d_tol_sq
    if on_s.any():
        return on_s / float(on_s.sum())
    ell = (-0.5 * p) * np.log(d2)
    g = np.exp(ell - ell.max())
    return g / g.sum()


def blend_corners(
    FE: FloatArray, weights: FloatArray, f_min: FloatArray, f_max: FloatArray
) -> FloatArray:
    """f = sum_j F_E,j g_j / G (eq. 13): a convex combination of corners, so it is in the box.

    The clip only removes rounding (~1e-13 N) that would otherwise step over a bound.
    """
    return np.clip(weights @ FE, f_min, f_max)
