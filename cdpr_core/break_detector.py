"""Cable-break detection from the joint states alone, debounced over a few samples.

Evidence of a broken cable i in one sample (each test can be switched off with an inf
threshold):

* ``slack``  : its measured tension f_i < ``tension_low`` [N] while its setpoint
  f_d,i > ``setpoint_high`` [N] (a cable that should pull hard pulls nothing);
* ``length`` : |e_i| > ``residual_max`` [m], e_i the forward-kinematics residual of the
  cable (best the leave-one-out residual,
  :func:`cdpr_core.forward_kinematics.deleted_residuals`): its length disagrees with the
  pose the other cables give. Only the cable with the largest |e_i| counts: one wrong
  length also shifts its neighbours' residuals (with m - n = 2, as on IPAnema 1, some
  neighbours' deleted residuals are nearly as large, so this evidence alone may name the
  wrong cable);
* ``runaway``: |rho_dot_i| > ``runaway_rate`` [m/s]: its drum pays out cable faster than
  the platform can move.

A cable is detected when it shows some evidence in ``debounce`` consecutive samples; it is
then reported once. NaN inputs are no evidence (a sensor that says nothing proves nothing).
With independent per-sample false-evidence probability p, a false detection needs
``debounce`` in a row: about p^debounce per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError

__all__ = ["BreakDetector", "BreakEvidence"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BreakEvidence:
    """A newly detected break: the cable, the evidence kinds seen in the detecting sample
    and that sample's values (tension and setpoint [N], residual [m], length rate [m/s])."""

    cable: int
    kinds: tuple[str, ...]
    samples: int
    tension: float
    setpoint: float
    residual: float
    length_rate: float


class BreakDetector:
    """Debounced per-cable break detector (pure, ROS-free; one instance per robot).

    Parameters
    ----------
    m : int
        Number of cables.
    tension_low : float
        Measured tension below this is slack [N].
    setpoint_high : float
        ... while a setpoint above this is expected to pull [N].
    residual_max : float
        Forward-kinematics residual above this disagrees with the pose [m].
    runaway_rate : float
        Cable length rate above this (in magnitude) is a runaway drum [m/s].
    debounce : int
        Consecutive samples with evidence needed to detect (>= 1).

    >>> det = BreakDetector(2, tension_low=2.0, setpoint_high=10.0, residual_max=0.01,
    ...     runaway_rate=2.0, debounce=2)
    >>> z = np.zeros(2)
    >>> det.update([0.1, 30.0], [30.0, 30.0], z, z)
    []
    >>> [e.cable for e in det.update([0.2, 30.0], [30.0, 30.0], z, z)]
    [0]
    """

    def __init__(
        self,
        m: int,
        tension_low: float,
        setpoint_high: float,
        residual_max: float,
        runaway_rate: float,
        debounce: int = 4,
    ) -> None:
        if m < 1 or debounce < 1:
            raise InputError(f"need m >= 1 cables and debounce >= 1 sample, got {m}, {debounce}")
        for name, v in (("setpoint_high", setpoint_high), ("tension_low", tension_low)):
            if np.isnan(v):
                raise InputError(f"{name} must be a number [N], got {v}")
        if not tension_low < setpoint_high:
            raise InputError(
                f"tension_low ({tension_low} N) must be < setpoint_high ({setpoint_high} N)"
            )
        for name, v in (("residual_max", residual_max), ("runaway_rate", runaway_rate)):
            if not v > 0.0:
                raise InputError(f"{name} must be > 0, got {v}")
        self.m, self.debounce = int(m), int(debounce)
        self.tension_low, self.setpoint_high = float(tension_low), float(setpoint_high)
        self.residual_max, self.runaway_rate = float(residual_max), float(runaway_rate)
        self.count = np.zeros(self.m, dtype=int)
        self.detected = np.zeros(self.m, dtype=bool)
        self._counting = False  # some count is > 0

    def reset(self) -> None:
        """Forget counts and detections (a repaired robot)."""
        self.count[:] = 0
        self.detected[:] = False
        self._counting = False

    def evidence(
        self, tensions: FloatArray, setpoints: FloatArray, residuals: FloatArray, rates: FloatArray
    ) -> dict[str, NDArray[np.bool_]]:
        """Per-cable evidence masks of one sample (NaN compares False: no evidence)."""
        # NaN compares False without a warning (no np.errstate needed: 1-2 us a call)
        size = np.abs(residuals)
        length = size > self.residual_max
        if length.any():  # one wrong length shows in its neighbours' residuals too
            length &= size == np.nanmax(size)  # some size is a number: no all-NaN warning
        return {
            "slack": (tensions < self.tension_low) & (setpoints > self.setpoint_high),
            "length": length,
            "runaway": np.abs(rates) > self.runaway_rate,
        }

    def update(
        self,
        tensions: ArrayLike,
        setpoints: ArrayLike,
        residuals: ArrayLike,
        length_rates: ArrayLike,
        intact: ArrayLike | None = None,
    ) -> list[BreakEvidence]:
        """Feed one sample; return the breaks detected in it (each cable at most once).

        Cables with intact False (already known broken) are ignored. All arrays (m,).
        """
        f, fd = self._array(tensions, "tensions"), self._array(setpoints, "setpoints")
        e, rate = self._array(residuals, "residuals"), self._array(length_rates, "length_rates")
        watch = ~self.detected
        if intact is not None:
            watch &= self._array(intact, "intact").astype(bool)
        kinds = self.evidence(f, fd, e, rate)
        seen = watch & (kinds["slack"] | kinds["length"] | kinds["runaway"])
        if not seen.any():  # the usual sample: nothing to count, nothing to report
            if self._counting:
                self.count[:] = 0
                self._counting = False
            return []
        self._counting = True
        self.count = np.where(seen, self.count + 1, 0)
        new = np.flatnonzero(self.count >= self.debounce)
        self.detected[new] = True
        return [
            BreakEvidence(
                int(i),
                tuple(k for k, mask in kinds.items() if mask[i]),
                int(self.count[i]),
                float(f[i]),
                float(fd[i]),
                float(e[i]),
                float(rate[i]),
            )
            for i in new
        ]

    def _array(self, value: ArrayLike, name: str) -> FloatArray:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (self.m,):
            raise InputError(f"{name} must have {self.m} entries, got shape {arr.shape}")
        return arr
