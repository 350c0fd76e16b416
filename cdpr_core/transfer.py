"""Bumpless transfer between distribution methods: a force-rate limit applied after the
method (issue #16).

The feasible methods and the nearest corner method do not meet at the WFW boundary for
finite p (Boumann & Bruckmann 2020, section 4.5: "there can always be a small
discontinuity"), so their switches step the forces. The limiter bounds every intact
cable's change per cycle to max_force_rate * period and keeps the result in
[f_min, f_max]; a removed (broken) cable goes to 0 N at once. A limited cycle no longer
meets A^T f = -w exactly: the wrench error is the price of continuity.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["MAX_FORCE_RATE", "ForceRateLimiter"]

FloatArray = NDArray[np.float64]

MAX_FORCE_RATE = 2000.0  # [N/s] the recommended limit (docs/results.md 5d); the node's default is 0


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
            out = np.clip(forces, prev - self.step, prev + self.step)
            np.clip(out, f_min, f_max, out=out)  # the box wins over the rate
            out[~active] = 0.0  # a broken cable is slack at once
        self.prev = out.copy()
        return out
