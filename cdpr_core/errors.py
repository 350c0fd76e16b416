"""Exceptions of the force-control core. All derive from ValueError, so callers that only
care about "bad input" can catch that."""

from __future__ import annotations

__all__ = ["CdprError", "ConfigError", "InputError", "SingularPoseError", "SolverError"]


class CdprError(ValueError):
    """Base class of every error raised by the core."""


class ConfigError(CdprError):
    """A robot or scenario description is malformed; the message names the key."""


class InputError(CdprError):
    """A runtime argument is malformed (NaN/Inf, wrong shape, f_min >= f_max, bad index)."""


class SingularPoseError(CdprError):
    """The structure matrix A^T lost rank (or a cable has zero length) at this pose."""


class SolverError(CdprError):
    """An iterative solver (OSQP) did not converge; its iterate is not used."""
