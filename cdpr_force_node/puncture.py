"""Puncture method (Mueller, Reichert, Bruckmann 2014), as reconstructed from CASPR
``id_cf_pm`` and WireLib ``getDistributionPuncture`` (see shared/reference/algorithms.md §1, §7).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .closed_form import improved_closed_form
from .solution_space import GramFactor, min_norm_forces

__all__ = ["puncture_from_factor", "puncture_parameter"]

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
        s = max(s, float(np.max((f_min[below] - f0[below]) / delta[below])))
    if above.any():
        s = max(s, float(np.max((f_max[above] - f0[above]) / delta[above])))
    return min(s, 1.0)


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
    2. Otherwise take the improved closed form f_in as inner point (None: infeasible).
    3. Return f0 + s* (f_in - f0): the point where the segment from f0 enters the box,
       i.e. the feasible point of that segment with the lowest forces.

    For r = 1 this is the minimum-2-norm feasible distribution (S is a line).
    """
    if fac.rank < AT.shape[0]:
        return None
    f0 = min_norm_forces(AT, w, fac)
    f_tol = tol * float(np.max(f_max))
    if np.all(f0 >= f_min - f_tol) and np.all(f0 <= f_max + f_tol):
        return np.clip(f0, f_min, f_max)
    f_in = improved_closed_form(AT, w, f_min, f_max, fac, tol)
    if f_in is None:
        return None
    s = puncture_parameter(f0, f_in, f_min, f_max)
    return np.clip(f0 + s * (f_in - f0), f_min, f_max)
