"""Puncture method (Mueller, Reichert, Bruckmann 2014), as reconstructed from CASPR
``id_cf_pm`` and WireLib ``getDistributionPuncture`` (see shared/reference/algorithms.md §1, §7).
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from .closed_form import improved_closed_form
from .solution_space import GramFactor, min_norm_forces

__all__ = ["kernel_vector_r1", "puncture_from_factor", "puncture_parameter", "puncture_r1"]

FloatArray = NDArray[np.float64]


def puncture_parameter(
    f0: FloatArray, f_in: FloatArray, f_min: FloatArray, f_max: FloatArray
) -> float:
    """Entry parameter s* of the segment f(s) = f0 + s (f_in - f0) into the box.

    Slab method: for every cable that f0 violates, the s at which that cable reaches its
    bound; s* is the largest of them, clipped to [0, 1]. f_in must lie in the box.
    """
    delta = f_in - f0
    below = f0 < f_min
    above = f0 > f_max
    s = 0.0
    if below.any():
        s = max(s, float(((f_min[below] - f0[below]) / delta[below]).max()))
    if above.any():
        s = max(s, float(((f_max[above] - f0[above]) / delta[above]).max()))
    return min(s, 1.0)


def kernel_vector_r1(AT: FloatArray) -> FloatArray:
    """The kernel h of A^T for m = n + 1 (eqs. 6-7, r = 1), unnormalised.

    h_i = (-1)^i det(A^T without column i) (Cramer / cofactor expansion), so A^T h = 0;
    one batched n x n determinant call instead of a projector.
    """
    idx, signs = _minor_index(AT.shape[1])
    return signs * np.linalg.det(AT[:, idx].transpose(1, 0, 2))


@functools.cache
def _minor_index(m: int) -> tuple[NDArray[np.intp], FloatArray]:
    idx = np.array([[j for j in range(m) if j != i] for i in range(m)])
    return idx, (-1.0) ** np.arange(m)


def puncture_r1(
    AT: FloatArray, f0: FloatArray, f_min: FloatArray, f_max: FloatArray, tol: float = 1e-9
) -> FloatArray | None:
    """Puncture result for r = 1, exactly: S is the line f0 + lambda h, the box cuts it to
    [lambda_lo, lambda_hi] (eq. 9), and the point of that interval closest to f0
    (lambda = 0, f0 is orthogonal to h) is where the segment from f0 to any inner point
    enters the box. Returns None when the interval is empty. Equals the minimum-norm
    feasible forces; the improved closed form, which can miss feasible r = 1 wrenches (it
    fixes the most violated cable, not necessarily the binding one), is not needed.
    """
    h = kernel_vector_r1(AT)
    f_tol = tol * float(f_max.max())
    h_abs = np.abs(h)
    moving = h_abs > 1e-12 * float(h_abs.max())
    if moving.all():
        a, b = (f_min - f0) / h, (f_max - f0) / h
    else:  # cables that S does not move must already be within their bounds
        fixed = ~moving
        if ((f0[fixed] < f_min[fixed] - f_tol) | (f0[fixed] > f_max[fixed] + f_tol)).any():
            return None
        hm, f0m = h[moving], f0[moving]
        a, b = (f_min[moving] - f0m) / hm, (f_max[moving] - f0m) / hm
    lam_lo, lam_hi = float(np.minimum(a, b).max()), float(np.maximum(a, b).min())
    if lam_lo > lam_hi + f_tol / float(h_abs.max()):
        return None
    lam = min(max(0.0, lam_lo), lam_hi)
    return (f0 + lam * h).clip(f_min, f_max)


def puncture_from_factor(
    AT: FloatArray,
    w: FloatArray,
    f_min: FloatArray,
    f_max: FloatArray,
    fac: GramFactor,
    tol: float = 1e-9,
) -> FloatArray | None:
    """Puncture method on a precomputed Gram factor.

    1. f0 = -A^{+T} w (eq. 5); if it is in the box, return it.
    2. Otherwise take the improved closed form f_in as inner point (None: infeasible);
       for r = 1 the entry point is computed exactly on the line S (puncture_r1).
    3. Return f0 + s* (f_in - f0): the point where the segment from f0 enters the box,
       i.e. the feasible point of that segment with the lowest forces.

    For r = 1 this is the minimum-2-norm feasible distribution (S is a line).
    """
    if fac.rank < AT.shape[0]:
        return None
    f0 = min_norm_forces(AT, w, fac)
    f_tol = tol * float(f_max.max())
    if (f0 >= f_min - f_tol).all() and (f0 <= f_max + f_tol).all():
        return f0.clip(f_min, f_max)
    r = AT.shape[1] - AT.shape[0]
    if r == 0:  # S is the single point f0, and it is outside the box
        return None
    if r == 1:  # the entry point is known in closed form on the line S
        return puncture_r1(AT, f0, f_min, f_max, tol)
    f_in = improved_closed_form(AT, w, f_min, f_max, fac, tol)
    if f_in is None:
        return None
    s = puncture_parameter(f0, f_in, f_min, f_max)
    return (f0 + s * (f_in - f0)).clip(f_min, f_max)
