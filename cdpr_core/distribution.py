"""Force distribution: the public API of the core, and the stateful per-robot distributor
used on the 2 kHz path.

Sign convention (Boumann & Bruckmann 2020, eq. 3): A^T f = -w, with A^T the n x m
structure matrix and w the wrench of everything but the cables (gravity, inertia, the
potential field of the controller).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, replace
from enum import IntEnum, StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import closed_form as _cf
from . import compiled as _compiled
from .errors import InputError, SolverError
from .feasibility import feasible_vertex
from .nearest_corner import (
    blend_corners,
    box_corners,
    corner_distances_sq,
    corner_weights,
    problem_scale,
)
from .puncture import puncture_from_factor, puncture_parameter
from .slack_qp import SlackQP
from .solution_space import GramFactor, gram_factor, min_norm_forces
from .transfer import ForceRateLimiter, blend_weight, facet_subsets, wfw_margin

__all__ = [
    "Backend",
    "DistributionResult",
    "DistributorConfig",
    "FeasibleMethod",
    "ForceDistributor",
    "Method",
    "Producer",
    "check_problem",
    "improved_closed_form",
    "nearest_corner",
    "puncture",
    "slack_qp",
]

FloatArray = NDArray[np.float64]


class Method(StrEnum):
    """What the distributor does each cycle."""

    AUTO = "auto"  # feasible method, nearest corner when it finds nothing (the paper)
    AUTO_QP = "auto_qp"  # feasible method, slack QP when it finds nothing
    NEAREST_CORNER = "nearest_corner"  # always the nearest corner method
    SLACK_QP = "slack_qp"  # always the slack QP


class FeasibleMethod(StrEnum):
    """The feasibility check / feasible solution used by AUTO and AUTO_QP."""

    PUNCTURE = "puncture"
    IMPROVED_CLOSED_FORM = "improved_closed_form"


class Backend(StrEnum):
    """Who runs the 2 kHz path of ForceDistributor (the public functions are numpy)."""

    AUTO = "auto"  # the compiled kernel when it is built and the robot fits, else numpy
    COMPILED = "compiled"  # csrc/distribute.c via ctypes; an error if it cannot be used
    NUMPY = "numpy"  # the numpy reference modules


class Producer(IntEnum):
    """Which method produced the forces (values equal cdpr_msgs/WinchSetpoint METHOD_*)."""

    PUNCTURE = 0
    IMPROVED_CLOSED_FORM = 1
    NEAREST_CORNER = 2
    SLACK_QP = 3
    SAFE_HOLD = 4
    FEASIBILITY_LP = 5  # the exact feasibility test found what the feasible method missed


@dataclass(frozen=True)
class DistributorConfig:
    """Tunables of the distributor (immutable; swap a new one in at a cycle boundary).

    p : nearest-corner exponent (eq. 12), > 0.
    D1, D2 : slack-QP diagonal weights [1/N^2] (eq. 10), scalars or per row.
    f_target : slack-QP target forces f~ [N]; None means the box centre.
    tol : relative tolerance of the feasibility tests (times max f_max).
    d_tol : a corner closer than d_tol * max f_max to S counts as lying on S.
    backend : Backend; the compiled kernel covers AUTO, NEAREST_CORNER and the feasible
        stage of AUTO_QP for n <= 6 and m <= 20 active cables.
    exact_fallback : when the feasible method finds nothing (AUTO, AUTO_QP), an exact LP
        feasibility test (cdpr_core.feasibility) decides before the outside method runs;
        a feasible wrench then gets Producer.FEASIBILITY_LP forces (puncture towards the
        LP's vertex).
    max_force_rate : force-rate limit [N/s] applied after the method on every intact
        cable (cdpr_core.transfer); 0 disables it. A broken cable goes to 0 N at once.
    period : the time between two compute calls [s] (the rate limit's step is
        max_force_rate * period).
    blend_margin : width M [N] of the band inside the WFW over which the feasible method's
        forces are blended into the nearest corner's (cdpr_core.transfer): at a capacity
        margin mu < M the output is (1 - beta) f_feas + beta f_NC, beta = 1 on the boundary,
        0 at mu >= M, so the switch to the nearest corner has no step. 0 disables it; it
        must stay below half of the smallest force range. AUTO only (the slack QP of
        AUTO_QP meets the feasible side by itself).
    """

    method: Method = Method.AUTO
    feasible_method: FeasibleMethod = FeasibleMethod.PUNCTURE
    p: float = 20.0
    D1: float | tuple[float, ...] = 1.0
    D2: float | tuple[float, ...] = 1e-3
    f_target: tuple[float, ...] | None = None
    tol: float = 1e-9
    d_tol: float = 1e-12
    backend: Backend = Backend.AUTO
    exact_fallback: bool = True
    max_force_rate: float = 0.0
    period: float = 5e-4
    blend_margin: float = 0.0


@dataclass(slots=True)
class DistributionResult:
    """Outcome of one distribution call.

    forces : (m,) [N], inside the limits; exactly 0 for removed cables.
    producer : which method produced them.
    wrench_met : True when A^T f = -w holds (a feasible method succeeded).
    residual : A^T f + w [N, N m]; zero when wrench_met.
    status : short text ("ok", "outside WFW", "singular pose", QP status, ...).
    rank : rank of the active structure matrix.
    """

    forces: FloatArray
    producer: Producer
    wrench_met: bool
    residual: FloatArray
    status: str = "ok"
    rank: int = 0
    extra: dict[str, float] = field(default_factory=dict)


def check_problem(
    AT: ArrayLike, w: ArrayLike, f_min: ArrayLike, f_max: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Validate and normalise (A^T, w, f_min, f_max); raise InputError naming the problem."""
    AT = np.asarray(AT, dtype=float)
    w = np.asarray(w, dtype=float)
    if AT.ndim != 2 or AT.shape[0] < 1 or AT.shape[1] < 1:
        raise InputError(f"A^T must be a non-empty n x m matrix, got shape {AT.shape}")
    n, m = AT.shape
    if w.shape != (n,):
        raise InputError(f"w must have n = {n} entries (rows of A^T), got shape {w.shape}")
    if not np.all(np.isfinite(AT)):
        raise InputError("A^T contains NaN or Inf")
    if not np.all(np.isfinite(w)):
        raise InputError(f"w contains NaN or Inf: {w}")
    lo, hi = _limits(f_min, f_max, m)
    return AT, w, lo, hi


def _limits(f_min: ArrayLike, f_max: ArrayLike, m: int) -> tuple[FloatArray, FloatArray]:
    lo, hi = np.asarray(f_min, dtype=float), np.asarray(f_max, dtype=float)
    for name, v in (("f_min", lo), ("f_max", hi)):
        if v.ndim > 1 or (v.ndim == 1 and v.shape[0] != m):
            raise InputError(f"{name} must be a scalar or have m = {m} entries, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise InputError(f"{name} contains NaN or Inf")
    lo, hi = np.broadcast_to(lo, (m,)).copy(), np.broadcast_to(hi, (m,)).copy()
    bad = np.flatnonzero(lo >= hi)
    if bad.size:
        i = int(bad[0])
        raise InputError(f"f_min ({lo[i]} N) must be < f_max ({hi[i]} N) (cable {i})")
    return lo, hi


def _check_p(p: float) -> float:
    if isinstance(p, bool) or not (isinstance(p, numbers.Real) and math.isfinite(p) and p > 0):
        raise InputError(f"p must be a finite number > 0, got {p!r}")
    return float(p)


def nearest_corner(
    AT: ArrayLike, w: ArrayLike, f_min: ArrayLike, f_max: ArrayLike, p: float, d_tol: float = 1e-12
) -> FloatArray:
    """Nearest corner method (Boumann & Bruckmann 2020, eqs. 11-13) for any m and r.

    Parameters
    ----------
    AT : (n, m) structure matrix A^T.
    w : (n,) wrench, A^T f = -w.
    f_min, f_max : scalars or (m,) force limits [N].
    p : exponent of the weights g_j = (L / d_j)^p, > 0; stable up to p = 1e4 and beyond.
    d_tol : corners within d_tol * max(f_max) of S count as lying on S.

    Returns
    -------
    (m,) forces in [f_min, f_max]: the d^-p weighted mean of the box corners. If corners lie
    on S they get all the weight (their mean). For m <= n or a singular A^T, distances are
    taken to the least-squares solution set (see cdpr_core.nearest_corner).

    >>> AT = np.array([[1.0, -1.0]])           # one DOF, two opposing cables
    >>> nearest_corner(AT, np.array([-5.0]), 0.0, 10.0, p=2.0)  # wants +5 N: cable 0 pulls
    array([6.42857143, 3.57142857])
    """
    AT, w, lo, hi = check_problem(AT, w, f_min, f_max)
    p = _check_p(p)
    FE = box_corners(lo, hi)
    fac = gram_factor(AT)
    s = problem_scale(w, lo, hi)  # distances of the scaled problem: finite for any finite w
    d2 = corner_distances_sq(FE @ AT.T, w, fac.G_pinv, s)
    d_tol_sq = (s * d_tol * float(hi.max())) ** 2
    return blend_corners(FE, corner_weights(d2, p, d_tol_sq), lo, hi)


def puncture(
    AT: ArrayLike, w: ArrayLike, f_min: ArrayLike, f_max: ArrayLike, tol: float = 1e-9
) -> FloatArray | None:
    """Puncture method (Mueller, Reichert, Bruckmann 2014) with the improved closed form
    as inner point. Returns feasible forces with A^T f = -w, or None when it finds none
    (outside its workspace, or A^T rank-deficient).

    >>> AT = np.array([[1.0, -1.0]])
    >>> puncture(AT, np.array([-5.0]), 1.0, 10.0)   # least forces producing +5 N
    array([6., 1.])
    """
    AT, w, lo, hi = check_problem(AT, w, f_min, f_max)
    return puncture_from_factor(AT, w, lo, hi, gram_factor(AT), tol)


def improved_closed_form(
    AT: ArrayLike, w: ArrayLike, f_min: ArrayLike, f_max: ArrayLike, tol: float = 1e-9
) -> FloatArray | None:
    """Improved closed-form method (Pott 2013); None when it finds no feasible forces."""
    AT, w, lo, hi = check_problem(AT, w, f_min, f_max)
    return _cf.improved_closed_form(AT, w, lo, hi, gram_factor(AT), tol)


def slack_qp(
    AT: ArrayLike,
    w: ArrayLike,
    f_min: ArrayLike,
    f_max: ArrayLike,
    D1: ArrayLike | None = None,
    D2: ArrayLike | None = None,
    f_target: ArrayLike | None = None,
) -> FloatArray:
    """Slack-variable QP (eq. 10, Cote/Cardou/Gosselin 2016) solved with OSQP.

    D1 (n,) and D2 (m,) are diagonal weights [1/N^2] (default I and 1e-3 I); f_target the
    target forces [N] (default the box centre). Always returns forces in the box.
    """
    AT, w, lo, hi = check_problem(AT, w, f_min, f_max)
    n, m = AT.shape
    d1 = _weights(1.0 if D1 is None else D1, n, "D1")
    d2 = _weights(1e-3 if D2 is None else D2, m, "D2")
    ft = 0.5 * (lo + hi) if f_target is None else _vector(f_target, m, "f_target")
    res = SlackQP(n, m, d1, d2).solve(AT, w, lo, hi, ft)
    if not res.converged:
        raise SolverError(
            f"OSQP did not solve the slack QP: {res.status} after {res.iterations} iterations"
        )
    return res.f


def _weights(value: ArrayLike, size: int, name: str) -> FloatArray:
    v = (
        np.broadcast_to(np.asarray(value, dtype=float), (size,))
        if np.ndim(value) == 0
        else (np.asarray(value, dtype=float))
    )
    if v.shape != (size,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise InputError(f"{name} must be a positive scalar or {size} positive numbers")
    return v.copy()


def _vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    v = np.asarray(value, dtype=float)
    if v.shape != (size,) or not np.all(np.isfinite(v)):
        raise InputError(f"{name} must have {size} finite entries, got shape {v.shape}")
    return v


class ForceDistributor:
    """Per-robot force distribution for the real-time path.

    Precomputes what depends only on the robot and its limits (the 2^m box corners, the
    QP's sparsity pattern), keeps the QP warm between cycles, and removes broken cables:
    the methods then run on the remaining cables and a removed cable reports exactly 0 N.

    Parameters
    ----------
    n : wrench dimension (rows of A^T).
    f_min, f_max : (m,) force limits [N] of all cables.
    config : DistributorConfig.
    """

    def __init__(
        self, n: int, f_min: ArrayLike, f_max: ArrayLike, config: DistributorConfig | None = None
    ) -> None:
        lo, hi = np.atleast_1d(np.asarray(f_min, float)), np.atleast_1d(np.asarray(f_max, float))
        m = max(lo.size, hi.size)
        self.n, self.m = int(n), int(m)
        self._lo, self._hi = _limits(lo if lo.size > 1 else lo[0], hi if hi.size > 1 else hi[0], m)
        self.active = np.ones(m, dtype=bool)
        self.config = DistributorConfig()
        self.configure(config or DistributorConfig())

    # ---- configuration (never called from the tick) -------------------------------------
    def configure(self, config: DistributorConfig) -> None:
        """Validate and swap in a new configuration (call between cycles)."""
        _check_p(config.p)
        if config.tol <= 0 or config.d_tol <= 0:
            raise InputError("tol and d_tol must be > 0")
        _weights(config.D1, self.n, "D1")
        _weights(config.D2, self.m, "D2")
        if config.f_target is not None:
            _vector(config.f_target, self.m, "f_target")
        rate, period = config.max_force_rate, config.period
        if not (math.isfinite(rate) and rate >= 0 and math.isfinite(period) and period > 0):
            raise InputError(
                f"max_force_rate must be >= 0 N/s and period > 0 s, got {rate!r}, {period!r}"
            )
        bm = config.blend_margin
        if isinstance(bm, bool) or not (isinstance(bm, numbers.Real) and math.isfinite(bm)):
            raise InputError(f"blend_margin must be a finite number of N, got {bm!r}")
        half = 0.5 * float((self._hi - self._lo).min())
        if not 0.0 <= bm < half:
            raise InputError(
                f"blend_margin must be >= 0 N and below half the smallest force range "
                f"({half:g} N: the band must fit inside the box), got {bm!r}"
            )
        old = self._limiter if hasattr(self, "_limiter") else None
        self._limiter = ForceRateLimiter(rate * period) if rate > 0 else None
        if old is not None and self._limiter is not None:
            self._limiter.seed(old.prev)  # a new rate keeps the history
        self.config = replace(
            config,
            method=Method(config.method),
            feasible_method=FeasibleMethod(config.feasible_method),
            backend=Backend(config.backend),
        )
        self._rebuild()

    def set_limits(self, f_min: ArrayLike, f_max: ArrayLike) -> None:
        """New force limits [N] for all cables (validated; call between cycles)."""
        self._lo, self._hi = _limits(f_min, f_max, self.m)
        self._rebuild()

    def remove_cable(self, index: int) -> None:
        """Take cable ``index`` (0-based) out of the distribution, e.g. after a break."""
        if not isinstance(index, int | np.integer) or not 0 <= index < self.m:
            raise InputError(f"unknown cable index {index!r}: the robot has cables 0..{self.m - 1}")
        self.active[index] = False
        self._rebuild()

    def restore_cables(self) -> None:
        """Put every cable back (a repaired robot)."""
        self.active[:] = True
        self._rebuild()

    @property
    def f_min(self) -> FloatArray:
        return self._lo

    @property
    def f_max(self) -> FloatArray:
        return self._hi

    def _rebuild(self) -> None:
        cfg = self.config
        idx = np.flatnonzero(self.active)
        self._idx = idx
        self._all_active = idx.size == self.m
        self._lo_a, self._hi_a = self._lo[idx], self._hi[idx]
        self._f_mag_a = np.maximum(np.abs(self._lo_a), np.abs(self._hi_a))
        # What may leave a node (controller.guard_forces): [f_min, f_max] intact, 0 N removed
        self.out_lo = np.where(self.active, self._lo, 0.0)
        self.out_hi = np.where(self.active, self._hi, 0.0)
        self.out_bounds = (self.out_lo.tolist(), self.out_hi.tolist())  # the same, as lists
        self._FE = box_corners(self._lo_a, self._hi_a) if 0 < idx.size <= 20 else None
        # the numpy methods scale tol by the active cables' largest f_max
        self._f_tol_a = cfg.tol * float(self._hi_a.max()) if idx.size else 0.0
        self._d_tol = cfg.d_tol * float(self._hi.max())  # [N]; squared once scaled
        ft = 0.5 * (self._lo + self._hi) if cfg.f_target is None else np.asarray(cfg.f_target)
        self._f_target_a = ft[idx]
        self._feasible_producer = (
            Producer.PUNCTURE
            if cfg.feasible_method is FeasibleMethod.PUNCTURE
            else Producer.IMPROVED_CLOSED_FORM
        )
        self._qp: SlackQP | None = None
        if cfg.method in (Method.SLACK_QP, Method.AUTO_QP) and idx.size:
            d1 = _weights(cfg.D1, self.n, "D1")
            d2 = _weights(cfg.D2, self.m, "D2")[idx]
            self._qp = SlackQP(self.n, idx.size, d1, d2)
        self._blend_on = (
            cfg.blend_margin > 0.0
            and cfg.method is Method.AUTO
            and self.n <= idx.size <= 20
            and cfg.blend_margin < 0.5 * float((self._hi_a - self._lo_a).min())
        )
        self._subsets = facet_subsets(self.n, idx.size) if self._blend_on else None
        # Why a requested blend is off (the node warns with it); "" when on or not asked.
        self.blend_off_reason = ""
        if cfg.blend_margin > 0.0 and not self._blend_on:
            self.blend_off_reason = (
                f"blend_margin {cfg.blend_margin:g} N has no effect: the blend needs method "
                f"auto (got {cfg.method.name.lower()}) and n <= intact cables <= 20 "
                f"(got {idx.size})"
            )
        self._kernel = self._make_kernel()
        self._cmargin = (
            _compiled.CompiledMargin(self._kernel, cfg.blend_margin)
            if self._blend_on and self._kernel is not None
            else None
        )
        self._kernel_mode = _KERNEL_MODE.get(cfg.method, _compiled.KernelMode.AUTO)
        self._AT_shape, self._w_shape = (self.n, self.m), (self.n,)

    def _make_kernel(self) -> _compiled.CompiledKernel | None:
        cfg = self.config
        if cfg.backend is Backend.NUMPY or cfg.method is Method.SLACK_QP:
            self.backend_note = "numpy" if cfg.backend is Backend.NUMPY else "numpy (slack QP)"
            return None
        idx = self._idx
        if idx.size == 0:
            self.backend_note = "none (no cables)"
            return None
        why = _compiled.load()[1]
        if not why and not (self.n <= _compiled.MAX_N and idx.size <= _compiled.MAX_M):
            why = f"n = {self.n}, m = {idx.size} exceed the compiled kernel's limits"
        if why:
            if cfg.backend is Backend.COMPILED:
                raise InputError(f"backend 'compiled' unavailable: {why}")
            self.backend_note = f"numpy ({why})"
            return None
        self.backend_note = "compiled"
        icf = cfg.feasible_method is FeasibleMethod.IMPROVED_CLOSED_FORM
        return _compiled.CompiledKernel(
            self.n, self.m, idx, self._lo_a, self._hi_a, icf, cfg.p, self._f_tol_a,
            self._d_tol, exact=cfg.exact_fallback,
        )  # fmt: skip

    @property
    def backend(self) -> Backend:
        """The backend in use now (Backend.COMPILED or Backend.NUMPY); see backend_note."""
        return Backend.NUMPY if self._kernel is None else Backend.COMPILED

    # ---- the real-time path ---------------------------------------------------------------
    def compute(self, AT: FloatArray, w: FloatArray) -> DistributionResult:
        """Distribute the wrench w over the active cables; A^T is n x m (all cables).
        With max_force_rate > 0 the forces are rate-limited against the previous call's.

        # called from the 2 kHz tick
        """
        AT, w = self._checked(AT, w)
        res = self._compute(AT, w)
        return res if self._limiter is None else self._limited(res, AT, w)

    def reset_rate_limit(self) -> None:
        """Forget the previous forces: the next call is not rate-limited."""
        if self._limiter is not None:
            self._limiter.reset()

    def set_rate_interval(self, dt: float) -> None:
        """The time [s] the next calls' rate limit allows for (default: config.period), e.g.
        transfer.rate_interval of the state stamps: the step is max_force_rate * dt.

        # called from the 2 kHz tick
        """
        if self._limiter is not None:
            if not (math.isfinite(dt) and dt > 0):
                raise InputError(f"the rate interval must be finite and > 0 s, got {dt!r}")
            self._limiter.step = self.config.max_force_rate * dt

    def seed_rate_limit(self, forces: ArrayLike | None) -> None:
        """Take ``forces`` (m,) [N] as the previous call's output (None: forget): a new
        distributor swapped in for this one, or the replay of a recorded run, continues the
        rate limit from there instead of letting its first call step freely."""
        if self._limiter is None:
            return
        if forces is not None:
            forces = np.asarray(forces, dtype=float)
            if forces.shape != (self.m,) or not np.all(np.isfinite(forces)):
                raise InputError(f"rate-limit seed must be {self.m} finite forces [N]")
        self._limiter.seed(forces)

    @property
    def last_forces(self) -> FloatArray | None:
        """The rate limiter's previous output [N] (None: limiter off or no call yet)."""
        prev = None if self._limiter is None else self._limiter.prev
        return None if prev is None else prev.copy()

    def _limited(
        self, res: DistributionResult, AT: FloatArray, w: FloatArray
    ) -> DistributionResult:
        """The rate limit on a result: forces, residual, wrench_met and status follow.

        # called from the 2 kHz tick
        """
        f = self._limiter.apply(res.forces, self.active, self._lo, self._hi)
        change = float(np.abs(f - res.forces).max()) if f.size else 0.0
        if change > 0.0:
            res.forces = f
            res.residual = AT @ f + w
            res.wrench_met = res.wrench_met and change <= self._f_tol_a
            res.status = f"{res.status}, rate limited"
            res.extra["rate_limited"] = change
        return res

    def _compute(self, AT: FloatArray, w: FloatArray) -> DistributionResult:
        # called from the 2 kHz tick
        if self._idx.size == 0:  # every cable broken: nothing to command
            return DistributionResult(
                np.zeros(self.m), Producer.SAFE_HOLD, False, w.copy(), "no cables"
            )
        if self._kernel is not None:
            return self._compute_compiled(AT, w)
        forces = np.zeros(self.m)
        A = AT if self._all_active else AT[:, self._idx]
        fac = gram_factor(A)
        cfg = self.config
        producer = self._feasible_producer
        f = None
        if cfg.method in (Method.AUTO, Method.AUTO_QP):
            f = self._feasible(A, w, fac)
            if f is None:
                f, producer = self._exact(A, w, fac), Producer.FEASIBILITY_LP
        beta = 0.0
        if f is not None:
            met, status = True, "ok"
            if self._blend_on and fac.rank == self.n:
                beta = self._blend_beta(A, w, fac)
                if beta > 0.0:
                    f = self._blended(f, self._nearest_corner(A, w, fac), beta)
                    met, status = False, "ok, blended"
        else:
            met = False
            f, producer, status = self._outside(A, w, fac, self._infeasible_status(fac.rank))
        forces[self._idx] = f
        residual = A @ f + w
        res = DistributionResult(forces, producer, met, residual, status, fac.rank)
        if beta > 0.0:
            res.extra["blend"] = beta
        return res

    def _blend_beta(self, A: FloatArray, w: FloatArray, fac: GramFactor) -> float:
        """The nearest corner's blend weight beta at this wrench (numpy; transfer.py).

        # called from the 2 kHz tick, after the feasible method succeeded
        """
        M, lo, hi = self.config.blend_margin, self._lo_a, self._hi_a
        half = 0.5 * (hi - lo)
        e = -w - A @ (0.5 * (lo + hi))
        d = A.T @ (fac.G_pinv @ e)  # the point of S nearest the box centre, minus the centre
        if np.all(np.abs(d) <= (1.0 - M / float(half.min())) * half):
            return 0.0  # mu >= M: no blend (and no normals needed)
        return blend_weight(wfw_margin(A, w, lo, hi, self._subsets), M)

    def _blended(self, f: FloatArray, f_nc: FloatArray, beta: float) -> FloatArray:
        # called from the 2 kHz tick: both ends are in the box, so is the blend
        return np.clip(f + beta * (f_nc - f), self._lo_a, self._hi_a)

    @property
    def kernel(self) -> _compiled.CompiledKernel | None:
        """The compiled kernel of this configuration (None on the numpy backend): a caller
        may write A^T and w into its ``AT``/``w`` buffers and call :meth:`compute_loaded`."""
        return self._kernel

    def compute_loaded(self) -> DistributionResult:
        """:meth:`compute` on the A^T and w already written into ``kernel.AT`` / ``kernel.w``
        (compiled backend only; saves the copy in, e.g. after csrc/controller.c).

        # called from the 2 kHz tick
        """
        if self._kernel is None:
            raise InputError("compute_loaded needs the compiled backend")
        res = self._run_compiled()
        k = self._kernel
        return res if self._limiter is None else self._limited(res, k.AT, k.w)

    def _compute_compiled(self, AT: FloatArray, w: FloatArray) -> DistributionResult:
        # called from the 2 kHz tick
        self._kernel.load(AT, w)
        return self._run_compiled()

    def _run_compiled(self) -> DistributionResult:
        """The compiled kernel's cycle on its loaded buffers; AUTO_QP's infeasible case goes
        on to the QP in numpy (the kernel ran the exact fallback already).

        # called from the 2 kHz tick
        """
        k = self._kernel
        code = k.run_loaded(self._kernel_mode)
        if code >= 0:
            producer, rank = _PRODUCERS[code], k.rank
            met = producer is not Producer.NEAREST_CORNER
            if met and self._cmargin is not None and rank == self.n:
                beta = blend_weight(self._cmargin.margin(), self.config.blend_margin)
                if beta > 0.0:
                    return self._blend_compiled(producer, beta)
            status = "ok" if met else self._infeasible_status(rank)
            return DistributionResult(
                k.forces.copy(), producer, met, k.residual.copy(), status, rank
            )
        if code == _compiled.BAD_VALUES:
            raise InputError(_NON_FINITE)
        if code != _compiled.NOT_FOUND:
            raise SolverError(f"compiled kernel returned error code {code}")
        A = k.AT.copy() if self._all_active else k.AT[:, self._idx]
        w = k.w.copy()
        f, producer, status = self._outside(A, w, None, self._infeasible_status(k.rank))
        forces = np.zeros(self.m)
        forces[self._idx] = f
        return DistributionResult(forces, producer, False, A @ f + w, status, k.rank)

    def _blend_compiled(self, producer: Producer, beta: float) -> DistributionResult:
        """The blend on the compiled path: the kernel's nearest corner on the same buffers.

        # called from the 2 kHz tick, within blend_margin of the WFW boundary
        """
        k, idx = self._kernel, self._idx
        f = k.forces[idx].copy()
        k.run_loaded(_compiled.KernelMode.NEAREST_CORNER)
        forces = np.zeros(self.m)
        forces[idx] = self._blended(f, k.forces[idx], beta)
        A = k.AT if self._all_active else k.AT[:, idx]
        res = DistributionResult(
            forces, producer, False, A @ forces[idx] + k.w, "ok, blended", k.rank
        )
        res.extra["blend"] = beta
        return res

    def _exact(self, A: FloatArray, w: FloatArray, fac: GramFactor) -> FloatArray | None:
        """The exact feasibility test: None when the wrench is infeasible; else the point
        where the segment from f0 (eq. 5) to the LP's vertex enters the box (the puncture
        construction with an exact inner point).

        # called from the 2 kHz tick, when the feasible method found nothing
        """
        r = A.shape[1] - self.n  # misses need r >= 2 (r = 1 with the improved closed form)
        icf = self.config.feasible_method is FeasibleMethod.IMPROVED_CLOSED_FORM
        if not self.config.exact_fallback or fac.rank < self.n or r < (1 if icf else 2):
            return None
        lo, hi = self._lo_a, self._hi_a
        v = feasible_vertex(A, w, lo, hi, self.config.tol)
        if v is None:
            return None
        f0 = min_norm_forces(A, w, fac)
        return (f0 + puncture_parameter(f0, v, lo, hi) * (v - f0)).clip(lo, hi)

    def _checked(self, AT: ArrayLike, w: ArrayLike) -> tuple[FloatArray, FloatArray]:
        # called from the 2 kHz tick
        AT, w = np.asarray(AT, dtype=float), np.asarray(w, dtype=float)
        if AT.shape != self._AT_shape or w.shape != self._w_shape:
            raise InputError(
                f"expected A^T {(self.n, self.m)} and w ({self.n},), got {AT.shape} and {w.shape}"
            )
        if self._kernel is None and not _finite(AT, w):  # the kernel checks it itself
            raise InputError(_NON_FINITE)
        return AT, w

    def _infeasible_status(self, rank: int) -> str:
        # called from the 2 kHz tick
        if rank >= self.n:
            return "outside WFW"
        return "singular pose" if self._idx.size >= self.n else "fewer cables than DOF"

    def _outside(
        self, A: FloatArray, w: FloatArray, fac: GramFactor | None, status: str
    ) -> tuple[FloatArray, Producer, str]:
        """Bounded forces when no feasible ones were found (or none were asked for).

        # called from the 2 kHz tick
        """
        method = self.config.method
        if self._qp is not None and method in (Method.SLACK_QP, Method.AUTO_QP):
            qp = self._qp.solve(A, w, self._lo_a, self._hi_a, self._f_target_a)
            if qp.converged:
                return qp.f, Producer.SLACK_QP, qp.status if method is Method.SLACK_QP else status
            status = f"slack QP failed ({qp.status}): nearest corner"  # never command it
        return self._nearest_corner(A, w, fac or gram_factor(A)), Producer.NEAREST_CORNER, status

    def feasible_forces(self, AT: FloatArray, w: FloatArray) -> FloatArray | None:
        """The feasible method alone on the active cables (None: it finds nothing).

        Returns the active cables' forces only; used by benchmarks and workspace maps.
        """
        AT, w = self._checked(AT, w)
        if self._idx.size == 0:
            return None
        if self._kernel is not None:
            code = self._kernel.run(AT, w, _compiled.KernelMode.FEASIBLE)
            if code == _compiled.BAD_VALUES:
                raise InputError(_NON_FINITE)
            return self._kernel.forces[self._idx] if code >= 0 else None
        A = AT if self._all_active else AT[:, self._idx]
        return self._feasible(A, w, gram_factor(A))

    def _feasible(self, A: FloatArray, w: FloatArray, fac: GramFactor) -> FloatArray | None:
        # called from the 2 kHz tick
        if not _within_reach(A, w, self._f_mag_a, self._f_tol_a):
            return None  # no force in the box makes w (and f0 = -A^+T w could overflow)
        if self.config.feasible_method is FeasibleMethod.PUNCTURE:
            return puncture_from_factor(A, w, self._lo_a, self._hi_a, fac, self.config.tol)
        return _cf.improved_closed_form(A, w, self._lo_a, self._hi_a, fac, self.config.tol)

    def _nearest_corner(self, A: FloatArray, w: FloatArray, fac: GramFactor) -> FloatArray:
        # called from the 2 kHz tick
        FE = self._FE
        if FE is None:
            raise InputError("nearest corner supports at most 20 active cables")
        s = problem_scale(w, self._lo_a, self._hi_a)  # finite distances for any finite w
        d2 = corner_distances_sq(FE @ A.T, w, fac.G_pinv, s)
        return blend_corners(
            FE, corner_weights(d2, self.config.p, (s * self._d_tol) ** 2), self._lo_a, self._hi_a
        )


_NON_FINITE = "A^T or w contains NaN or Inf"
_PRODUCERS = tuple(Producer)  # Producer(code) without the enum call on the 2 kHz path
assert all(p.value == i for i, p in enumerate(_PRODUCERS))

_KERNEL_MODE = {
    Method.AUTO: _compiled.KernelMode.AUTO,
    Method.AUTO_QP: _compiled.KernelMode.FEASIBLE,
    Method.NEAREST_CORNER: _compiled.KernelMode.NEAREST_CORNER,
}


def _within_reach(A: FloatArray, w: FloatArray, f_mag: FloatArray, f_tol: float) -> bool:
    """|w_r| <= sum_c |A_rc| max(|f_min,c|, |f_max,c|) for every row r: a necessary condition
    for A^T f = -w with f in the box. A wrench beyond it is outside the WFW; the feasible
    methods are not even tried (on a wrench near 1e308 their f0 = -A^+T w overflowed).

    # called from the 2 kHz tick
    """
    reach = np.abs(A) @ f_mag
    return bool(np.all(np.abs(w) <= reach * (1.0 + 1e-9) + f_tol))


def _finite(AT: FloatArray, w: FloatArray) -> bool:
    if math.isfinite(float(AT.sum())) and math.isfinite(float(w.sum())):
        return True
    return bool(np.isfinite(AT).all() and np.isfinite(w).all())  # the sum may overflow
