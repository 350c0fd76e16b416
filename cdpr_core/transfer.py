"""Bumpless transfer between distribution methods (issue #16): a blend across the WFW
boundary, so that the methods' outputs meet, and a force-rate limit applied after them.

The feasible methods and the nearest corner method do not meet at the WFW boundary for
finite p (Boumann & Bruckmann 2020, section 4.5: "there can always be a small
discontinuity"), so their switches step the forces.

**Blend (margin-weighted nearest corner, designed here).** Inside the WFW, within a margin
M of its boundary, the output is f = (1 - beta) f_feas + beta f_NC with beta = 1 on the
boundary falling smoothly to 0 at the margin M (:func:`blend_weight`, a cubic smoothstep).
Outside the WFW the nearest corner runs unchanged (beta = 1), so at the boundary both sides
are f_NC and the switch has no step; deeper than M inside, the feasible method runs
unchanged. The margin is the WFW's *capacity margin* in force space (:func:`wfw_margin`):
the largest kappa for which -w is still feasible in the box shrunk about its centre by
kappa (cable i in [f_min,i + kappa delta_i, f_max,i - kappa delta_i], delta_i the half
range), reported as mu = kappa min_i delta_i [N] (for equal limits: every cable of some
feasible solution has mu N to either limit). kappa is computed exactly and without
iterations by the hyperplane-shifting method (Gouttefarde & Gosselin 2006; Bouchard,
Gosselin & Moore 2010): the wrenches of the box form a zonotope, whose facet normals are
the normals u of every n-1 columns of A^T, and 1 - kappa is the zonotope's gauge of
e = -w - A^T f_m, max_u |u^T e| / sum_i delta_i |a_i^T u|. It is continuous in w (and in A
at full rank), 0 exactly on the boundary, negative outside. Why this design: the paper's
own remedy (p -> infinity) is numerically unusable (section 4.2), hysteresis with a dwell
only makes switches rarer, not smaller, and a rate limit alone leaves a wrench error for
as long as the slew lasts; blending over a band where both methods are defined makes the
outputs themselves continuous at a wrench error bounded by beta |A^T f_NC + w|, paid only
within M of the boundary. Both blend ends are in the box, so the blend is too.

**Rate limit.** The limiter bounds every intact cable's change per cycle to
max_force_rate * period and keeps the result in [f_min, f_max]; a removed (broken) cable
goes to 0 N at once. A limited cycle no longer meets A^T f = -w exactly: the wrench error
is the price of continuity (e.g. at a break, where the remaining cables' solution jumps).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BLEND_MARGIN",
    "MAX_FORCE_RATE",
    "ForceRateLimiter",
    "blend_weight",
    "facet_subsets",
    "wfw_margin",
]

FloatArray = NDArray[np.float64]

MAX_FORCE_RATE = 3000.0  # [N/s] the default limit (docs/results.md 5d)
BLEND_MARGIN = 10.0  # [N] the default blend margin (docs/results.md 5d)


def facet_subsets(n: int, m: int) -> NDArray[np.intp]:
    """All (n-1)-subsets of the m columns of A^T, as a (C(m, n-1), n-1) index array: each
    spans (at full rank) a facet normal of the zonotope of box wrenches."""
    k = max(n - 1, 0)
    rows = list(itertools.combinations(range(m), k)) if m >= k else []
    return np.array(rows, dtype=np.intp).reshape(len(rows), k)


def _normals(AT: FloatArray, subsets: NDArray[np.intp]) -> FloatArray:
    """u per subset, u orthogonal to its n-1 columns (generalised cross product: the signed
    (n-1)-minors); zero rows for rank-deficient subsets."""
    n = AT.shape[0]
    if n == 1:
        return np.ones((1, 1))
    M = AT[:, subsets].transpose(1, 0, 2)  # (B, n, n-1)
    U = np.empty((M.shape[0], n))
    for k in range(n):
        minor = np.delete(M, k, axis=1)
        U[:, k] = (-1.0) ** k * (np.linalg.det(minor) if n > 2 else minor[:, 0, 0])
    return U


def wfw_margin(
    AT: FloatArray,
    w: FloatArray,
    f_min: FloatArray,
    f_max: FloatArray,
    subsets: NDArray[np.intp] | None = None,
) -> float:
    """The capacity margin mu [N] of the wrench w: mu = kappa min_i delta_i, with kappa the
    largest shrink of the box about its centre (f_i in [f_min,i + kappa delta_i,
    f_max,i - kappa delta_i], delta_i = (f_max,i - f_min,i) / 2) that still holds a solution
    of A^T f = -w. mu > 0 inside the WFW, 0 on its boundary, < 0 outside; -inf when A^T
    lacks full row rank (no facet normals). Exact, by hyperplane shifting (module doc).

    AT : (n, m) structure matrix; w : (n,) wrench; f_min, f_max : (m,) limits [N];
    subsets : facet_subsets(n, m), precomputed by a caller on the 2 kHz path.

    >>> AT = np.array([[1.0, -1.0]])       # one DOF, two opposing cables in [0, 10] N
    >>> wfw_margin(AT, np.array([-4.0]), np.zeros(2), np.full(2, 10.0))   # f = (7, 3)
    3.0
    """
    n, m = AT.shape
    sub = facet_subsets(n, m) if subsets is None else subsets
    if sub.shape[0] == 0:
        return -math.inf
    half = 0.5 * (f_max - f_min)
    e = -w - AT @ (0.5 * (f_min + f_max))
    U = _normals(AT, sub)
    den = np.abs(U @ AT) @ half  # sum_i delta_i |a_i^T u|: the zonotope's support
    scale = float(den.max(initial=0.0))
    ok = den > 1e-12 * scale
    if scale <= 0.0 or not ok.any():
        return -math.inf
    rho = float(np.max(np.abs(U[ok] @ e) / den[ok]))
    return (1.0 - rho) * float(half.min())


def blend_weight(mu: float, margin: float) -> float:
    """The nearest corner's weight beta in the blend: 1 for mu <= 0 (outside the WFW or on
    its boundary), 0 for mu >= margin, between them 1 - (3 x^2 - 2 x^3), x = mu / margin
    (a cubic smoothstep: beta and its slope are continuous at both ends). [N], [N].

    >>> blend_weight(0.0, 10.0), blend_weight(5.0, 10.0), blend_weight(12.0, 10.0)
    (1.0, 0.5, 0.0)
    """
    if not mu > 0.0:  # also NaN
        return 1.0
    if mu >= margin:
        return 0.0
    x = mu / margin
    return 1.0 - x * x * (3.0 - 2.0 * x)


class ForceRateLimiter:
    """|f_i(k) - f_i(k-1)| <= step on the active cables, f_min <= f <= f_max always.

    step : largest change per cycle [N] (max_force_rate [N/s] times the period [s]).
    The first cycle after construction or :meth:`reset` passes unchanged.

    >>> lim = ForceRateLimiter(1.0)
    >>> on, lo, hi = np.array([True, True]), np.full(2, 0.0), np.full(2, 10.0)
    >>> lim.apply(np.array([2.0, 2.0]), on, lo, hi)
    array([2., 2.])
    >>> lim.apply(np.array([9.0, 2.5]), on, lo, hi)
    array([3. , 2.5])
    >>> lim.apply(np.array([9.0, 2.5]), np.array([True, False]), lo, hi)  # cable 1 breaks
    array([4., 0.])
    """

    def __init__(self, step: float) -> None:
        if not (np.isfinite(step) and step > 0):
            raise ValueError(f"the force step per cycle must be finite and > 0, got {step!r}")
        self.step = float(step)
        self.prev: FloatArray | None = None

    def reset(self) -> None:
        """Forget the previous forces (the next cycle passes unchanged)."""
        self.prev = None

    def seed(self, forces: FloatArray | None) -> None:
        """Take ``forces`` [N] as the previous cycle's (None: forget): a replay of a recorded
        run seeds it with the setpoint the run published before, a new distributor with the
        last forces of the one it replaces."""
        self.prev = None if forces is None else np.array(forces, dtype=float)

    def apply(
        self, forces: FloatArray, active: NDArray[np.bool_], f_min: FloatArray, f_max: FloatArray
    ) -> FloatArray:
        """The limited forces (a new array; also remembered as the previous ones).

        # called from the 2 kHz tick
        """
        prev = self.prev
        if prev is None or prev.shape != forces.shape:
            out = forces.copy()
        else:
            # np.minimum/np.maximum: a quarter of np.clip's per-call overhead on m <= 20
            out = np.minimum(forces, prev + self.step)
            np.maximum(out, prev - self.step, out=out)
            np.minimum(out, f_max, out=out)  # the box wins over the rate
            np.maximum(out, f_min, out=out)
            out[~active] = 0.0  # a broken cable is slack at once
        self.prev = out.copy()
        return out
