"""Puncture method (Mueller, Reichert, Bruckmann 2014), as reconstructed from CASPR
``id_cf_pm`` and WireLib ``getDistributionPuncture`` (see shared/reference/algorithms.md §1, §7).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .closed_form import improved_closed_form
from .solution_space import GramFactor, min_norm_forces

__all__ = ["feasible_segment_r1", "puncture_from_factor", "puncture_parameter"]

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


def feasible_segment_r1(
    AT: FloatArray,
    f0: FloatArray,
    f_min: FloatArray,
    f_max: FloatArray,
    fac: GramFactor,
    tol: float = 1e-9,
) -> FloatArray | None:
    """For r = 1, the exact feasible set: S is the line f0 + lambda h, and the box cuts it
    to the interval [lambda_lo, lambda_hi] (eq. 9). Returns its midpoint, or None if empty.

    h comes from the kernel projector I - A^{+T} A^T, so the cycle's one factorisation
    serves here too. The improved closed form can miss feasible r = 1 wrenches (it fixes
    the most violated cable, not necessarily the binding one); this cannot.
    """
    P = np.eye(AT.shape[1]) - AT.T @ (fac.G_pinv @ AT)
    h = P[:, int(np.argmax(np.einsum("ij,ij->j", P, P)))]
    h = h / np.sqrt(h @ h)
    f_tol = tol * float(np.max(f_max))
    moving = np.abs(h) > 1e-12
    if np.any(~moving & ((f0 < f_min - f_tol) | (f0 > f_max + f_tol))):
        return None
    a = (f_min[moving] - f0[moving]) / h[moving]
    b = (f_max[moving] - f0[moving]) / h[moving]
    lam_lo, lam_hi = float(np.max(np.minimum(a, b))), float(np.min(np.maximum(a, b)))
    if lam_lo > lam_hi + f_tol:
        return None
    return np.clip(f0 + 0.5 * (lam_lo + lam_hi) * h, f_min, f_max)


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
    2. Otherwise take the improved closed form f_in as inner point (for r = 1 the exact
       feasible segment, where the closed form can miss; None: infeasible).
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
    # r = 1: the exact segment is cheaper than the closed form and never misses; any inner
    # point on the line gives the same entry point.
    f_in = (
        feasible_segment_r1(AT, f0, f_min, f_max, fac, tol)
        if r == 1
        else improved_closed_form(AT, w, f_min, f_max, fac, tol)
    )
    if f_in is None:
        return None
    s = puncture_parameter(f0, f_in, f_min, f_max)
    return (f0 + s * (f_in - f0)).clip(f_min, f_max)
