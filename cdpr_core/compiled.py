"""ctypes binding of ``csrc/distribute.c``, the compiled twin of the distributor's 2 kHz path.

The numpy modules stay the reference (they follow the paper); the C file repeats their
steps without the ~1 us of interpreter overhead per numpy call. ``setup.py`` builds it as
``_distribute*.so`` next to this file (``scripts/setup.sh`` and colcon do that). When it is
missing, :func:`load` says why and the distributor runs the numpy path.
"""

from __future__ import annotations

import ctypes
import importlib.machinery
from enum import IntEnum
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .forward_kinematics import FkResult, forward_kinematics, pose_rate

__all__ = [
    "MAX_M",
    "MAX_N",
    "WRENCH_BAD_POSE",
    "CompiledController",
    "CompiledFk",
    "CompiledKernel",
    "CompiledMargin",
    "KernelMode",
    "bind",
    "keeping_the_gil",
    "load",
    "load_extension",
]

MAX_N = 6  # csrc/distribute.c MAXN
MAX_M = 20  # csrc/distribute.c MAXM

FloatArray = NDArray[np.float64]


class KernelMode(IntEnum):
    AUTO = 0  # feasible method, nearest corner when it finds nothing
    NEAREST_CORNER = 1
    FEASIBLE = 2  # feasible method only (NOT_FOUND when it finds nothing)


NOT_FOUND, BAD_VALUES, BAD_SIZES = -1, -2, -3

_vp, _d = ctypes.c_void_p, ctypes.c_double


class _Cert(ctypes.Structure):
    """csrc/distribute.c cert_t: the exact fallback's separating direction between cycles."""

    _fields_ = [
        ("z", _d * MAX_N),
        ("ok", ctypes.c_int),
        ("hits", ctypes.c_long),  # cycles the stored direction proved infeasible
        ("simplex", ctypes.c_long),  # cycles that ran the simplex
    ]


class _Problem(ctypes.Structure):
    """csrc/distribute.c cdpr_problem_t (same field order and types)."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("m_all", ctypes.c_int),
        ("m", ctypes.c_int),
        ("feasible_method", ctypes.c_int),
        ("AT_all", _vp),
        ("w", _vp),
        ("idx", _vp),
        ("lo", _vp),
        ("hi", _vp),
        ("p", _d),
        ("f_tol", _d),
        ("d_tol", _d),
        ("rank_tol", _d),
        ("d2", _vp),
        ("f_out", _vp),
        ("res_out", _vp),
        ("rank", ctypes.c_int),
        ("exact", ctypes.c_int),
        ("cert", _Cert),
    ]


_lib: ctypes.CDLL | None = None
_why = ""


def load() -> tuple[ctypes.CDLL | None, str]:
    """The compiled kernel, or (None, reason) when it is not built or does not load."""
    global _lib, _why
    if _lib is not None or _why:
        return _lib, _why
    lib, _why = load_extension("_distribute", "run scripts/setup.sh")
    _lib = bind(keeping_the_gil(lib)) if lib is not None else None
    return _lib, _why


def load_extension(
    stem: str, hint: str, where: str | Path | None = None
) -> tuple[ctypes.CDLL | None, str]:
    """The ctypes library ``<stem>*.so`` that setup.py builds into the package directory
    ``where`` (default: this file's, cdpr_core/), or (None, why) naming the file and ``hint``."""
    here = Path(where) if where is not None else Path(__file__).resolve().parent
    found = [
        p for s in importlib.machinery.EXTENSION_SUFFIXES if (p := here / f"{stem}{s}").is_file()
    ]
    if not found:
        return None, f"{here}/{stem}*.so is not built ({hint})"
    try:
        return ctypes.CDLL(str(found[0])), ""
    except OSError as e:
        return None, f"cannot load {found[0]}: {e}"


def keeping_the_gil(lib: ctypes.CDLL) -> ctypes.PyDLL:
    """The same loaded library, its calls holding the GIL (ctypes.PyDLL): for the 2 kHz
    calls of a few µs that never block. A CDLL call releases the GIL and must take it back;
    a thread that took it meanwhile (the executor's) delays the loop by up to its switch
    interval or the length of its own C call (measured: ~20 % of the rescue YAML's late
    cycles were a tick of > 200 µs)."""
    return ctypes.PyDLL(lib._name)


def bind(lib: ctypes.CDLL) -> ctypes.CDLL:
    """Declare the kernel's C signature on a loaded library (also used by the tests)."""
    lib.cdpr_run.argtypes = [ctypes.c_void_p, ctypes.c_int]  # the struct's address
    lib.cdpr_run.restype = ctypes.c_int
    lib.cdpr_wrench.argtypes = [ctypes.c_void_p] * 5
    lib.cdpr_wrench.restype = ctypes.c_int
    lib.cdpr_fk.argtypes = [ctypes.c_void_p]
    lib.cdpr_fk.restype = ctypes.c_int
    lib.cdpr_wfw_margin.argtypes = [ctypes.c_void_p]
    lib.cdpr_wfw_margin.restype = ctypes.c_double
    return lib


class CompiledKernel:
    """One robot configuration (active cables, limits, tolerances) bound to the C kernel.

    Built between cycles; :meth:`run` is the per-cycle call: it copies A^T and w into
    buffers whose addresses were taken once into one C struct, so a call costs ~1 us of
    Python.

    Parameters
    ----------
    n, m_all : wrench dimension and number of cables (A^T is n x m_all).
    idx : the active cables (sorted indices).
    lo, hi : their force limits [N].
    icf : feasible method is the improved closed form (else the puncture method).
    p : nearest-corner exponent (eq. 12).
    f_tol : feasibility tolerance [N]; d_tol : on-S distance threshold [N].
    rank_tol : relative singular-value threshold of the rank test (solution_space).
    exact : when the feasible method misses, the exact LP fallback decides (feasibility.py).
    """

    def __init__(
        self,
        n: int,
        m_all: int,
        idx: NDArray[np.intp],
        lo: FloatArray,
        hi: FloatArray,
        icf: bool,
        p: float,
        f_tol: float,
        d_tol: float,
        rank_tol: float = 1e-6,
        exact: bool = False,
    ) -> None:
        lib, why = load()
        if lib is None:
            raise RuntimeError(why)
        m = len(idx)
        if not (1 <= n <= MAX_N and 1 <= m <= MAX_M):
            raise ValueError(f"the compiled kernel takes n <= {MAX_N}, m <= {MAX_M}")
        self.AT = np.zeros((n, m_all))
        self.w = np.zeros(n)
        self._idx = np.ascontiguousarray(idx, dtype=np.intc)
        self._lo, self._hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
        self._d2 = np.empty(1 << m)
        self.forces = np.zeros(m_all)
        self.residual = np.zeros(n)
        self._problem = _Problem(
            n, m_all, m, int(bool(icf)),
            *(a.ctypes.data for a in (self.AT, self.w, self._idx, self._lo, self._hi)),
            float(p), float(f_tol), float(d_tol), float(rank_tol),
            *(a.ctypes.data for a in (self._d2, self.forces, self.residual)),
        )  # fmt: skip
        self._problem.exact = int(bool(exact))
        self._ref = ctypes.addressof(self._problem)
        self._fn = lib.cdpr_run
        self.addresses = (self.AT.ctypes.data, self.w.ctypes.data)  # for CompiledController

    def run(self, AT: FloatArray, w: FloatArray, mode: KernelMode) -> int:
        """One distribution: the producer code (Producer values), or NOT_FOUND / BAD_VALUES.

        AT and w must already have the shapes (n, m_all) and (n,). Results are in
        ``forces`` (all cables, 0 for inactive ones), ``residual`` and ``rank``.

        # called from the 2 kHz tick
        """
        self.load(AT, w)
        return self._fn(self._ref, mode)

    def load(self, AT: FloatArray, w: FloatArray) -> None:
        """Copy A^T and w into the kernel's buffers. # called from the 2 kHz tick"""
        self.AT[...] = AT
        self.w[...] = w

    def run_loaded(self, mode: KernelMode) -> int:
        """:meth:`run` on the A^T and w already in ``AT`` and ``w``.

        # called from the 2 kHz tick
        """
        return self._fn(self._ref, mode)

    @property
    def rank(self) -> int:
        return self._problem.rank

    @property
    def fallback_counts(self) -> tuple[int, int]:
        """(cycles the exact fallback's stored certificate proved infeasible, cycles that
        ran its simplex) since this configuration was built."""
        c = self._problem.cert
        return int(c.hits), int(c.simplex)


class _Margin(ctypes.Structure):
    """csrc/controller.c cdpr_margin_t (same field order and types)."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("m_all", ctypes.c_int),
        ("m", ctypes.c_int),
        ("AT_all", _vp),
        ("w", _vp),
        ("idx", _vp),
        ("lo", _vp),
        ("hi", _vp),
        ("margin", _d),
    ]


class CompiledMargin:
    """The blend's WFW margin (transfer.wfw_margin, csrc/controller.c cdpr_wfw_margin) on a
    CompiledKernel's loaded A^T and w and its active cables' limits.

    :meth:`margin` returns mu [N]; when the pre-check proves mu >= ``margin`` it returns
    ``margin`` itself (the blend weight is 0 either way); -inf at rank < n.
    """

    def __init__(self, kernel: CompiledKernel, margin: float) -> None:
        lib, why = load()
        if lib is None:
            raise RuntimeError(why)
        pr = kernel._problem
        self._kernel = kernel  # keeps the buffers alive
        self._struct = _Margin(
            pr.n, pr.m_all, pr.m, pr.AT_all, pr.w, pr.idx, pr.lo, pr.hi, float(margin)
        )
        self._ref = ctypes.addressof(self._struct)
        self._fn = lib.cdpr_wfw_margin

    def margin(self) -> float:
        """mu [N] of the kernel's loaded problem. # called from the 2 kHz tick"""
        return self._fn(self._ref)


class _Robot(ctypes.Structure):
    """csrc/controller.c cdpr_robot_t (same field order and types)."""

    _fields_ = [
        ("dof", ctypes.c_int),
        ("m", ctypes.c_int),
        ("b", _vp),
        ("p", _vp),
        ("mass", _d),
        ("gravity", _d * 3),
        ("inertia", _d * 9),
        ("x_goal", _d * 6),
        ("zeta", _d),
        ("rho0", _d),
        ("Dp", _d),
        ("zeta_rot", _d),
        ("rho0_rot", _d),
        ("Dp_rot", _d),
        ("min_length", _d),
    ]


WRENCH_BAD_POSE = -2  # csrc/controller.c


class CompiledController:
    """A robot, a goal pose and field gains bound to ``csrc/controller.c``: A^T(x) (eq. 3)
    and w(x, x_dot) (eq. 15) in one call, written into the caller's buffers (a
    CompiledKernel's ``AT`` and ``w``, so the kernel runs on them without a copy).

    Parameters
    ----------
    robot : RobotModel; x_goal : goal pose [m, rad]; gains : wrench.FieldGains.
    min_length : shortest non-singular cable [m] (geometry.structure_matrix's).
    """

    def __init__(self, robot, x_goal: FloatArray, gains, min_length: float = 1e-9) -> None:
        lib, why = load()
        if lib is None:
            raise RuntimeError(why)
        self._b = np.ascontiguousarray(robot.b, dtype=float)
        self._p = np.ascontiguousarray(robot.p, dtype=float)
        goal, g = np.zeros(6), np.zeros(3)
        goal[: robot.pose_size] = x_goal
        g[: len(robot.gravity)] = robot.gravity
        self._robot = _Robot(
            robot.dof, robot.m, self._b.ctypes.data, self._p.ctypes.data, float(robot.mass),
            (_d * 3)(*g),
            (_d * 9)(*np.asarray(robot.inertia, float).ravel()), (_d * 6)(*goal),
            gains.zeta, gains.rho0, gains.Dp, gains.zeta_rot, gains.rho0_rot, gains.Dp_rot,
            float(min_length),
        )  # fmt: skip
        self._ref = ctypes.addressof(self._robot)
        self._fn = lib.cdpr_wrench
        # Pose buffers with their addresses taken once: an ndarray's .ctypes costs ~0.8 us.
        self._size = robot.pose_size
        self._x, self._xd = np.zeros(6), np.zeros(6)
        self._xa, self._xda = self._x.ctypes.data, self._xd.ctypes.data

    def wrench(self, x: FloatArray, x_dot: FloatArray, AT: FloatArray, w: FloatArray) -> int:
        """A^T(x) into AT (n x m, C order) and w into w (n); x, x_dot float64 of the pose
        size. Returns 0, WRENCH_BAD_POSE (NaN/Inf in x) or 1 + i (cable i too short).

        # called from the 2 kHz tick
        """
        return self._fn(self._ref, x.ctypes.data, x_dot.ctypes.data, AT.ctypes.data, w.ctypes.data)

    def wrench_into(self, x: FloatArray, x_dot: FloatArray, kernel: CompiledKernel) -> int:
        """:meth:`wrench` into ``kernel.AT`` / ``kernel.w`` (x, x_dot of the pose size).

        # called from the 2 kHz tick
        """
        n = self._size
        self._x[:n] = x
        self._xd[:n] = x_dot
        return self._fn(self._ref, self._xa, self._xda, *kernel.addresses)


class _Fk(ctypes.Structure):
    """csrc/fk.c cdpr_fk_t (same field order and types)."""

    _fields_ = [
        ("dof", ctypes.c_int),
        ("m", ctypes.c_int),
        ("n", ctypes.c_int),
        ("max_iter", ctypes.c_int),
        ("b", _vp),
        ("p", _vp),
        ("rho_meas", _vp),
        ("intact", _vp),
        ("x", _vp),
        ("residual", _vp),
        ("xtol", _d),
        ("max_cond", _d),
        ("max_rms", _d),
        ("min_length", _d),
        ("cond", _d),
        ("iterations", ctypes.c_int),
        ("bad_cable", ctypes.c_int),
    ]


FK_BAD_INPUT, FK_TOO_FEW, FK_SHORT, FK_SINGULAR, FK_COND, FK_INCONSISTENT = -1, 1, 2, 3, 4, 5


class CompiledFk:
    """``csrc/fk.c``, the compiled twin of :func:`forward_kinematics.forward_kinematics`,
    bound to one robot: buffers whose addresses were taken once, so a call costs a few
    copies and the C solve. Same arguments, tolerances and :class:`FkResult`; bad input
    raises the numpy path's InputError.

    >>> from cdpr_core.robot import robot_from_dict
    >>> rob = robot_from_dict(dict(name="sq", dof=2, base_anchors=[[0, 0], [1, 0], [1, 1],
    ...     [0, 1]], f_min=1, f_max=10, mass=1))
    >>> fk = CompiledFk(rob)
    >>> res = fk.solve(np.full(4, np.sqrt(0.5)), np.array([0.4, 0.6]))
    >>> np.round(res.x, 12), res.converged
    (array([0.5, 0.5]), True)
    """

    def __init__(
        self,
        robot,
        xtol: float = 1e-10,
        max_iter: int = 30,
        max_cond: float = 1e6,
        max_rms_residual: float = 0.01,
        min_length: float = 1e-9,
    ) -> None:
        lib, why = load()
        if lib is None:
            raise RuntimeError(why)
        if robot.m > 20:
            raise ValueError(f"csrc/fk.c takes at most 20 cables, the robot has {robot.m}")
        self.robot = robot
        self._b = np.ascontiguousarray(robot.b, dtype=float)
        self._p = np.ascontiguousarray(robot.p, dtype=float)
        m, n = robot.m, robot.pose_size
        self.rho, self.x, self.residual = np.zeros(m), np.zeros(n), np.zeros(m)
        self.intact = np.ones(m, dtype=np.uint8)
        self._s = _Fk(
            robot.dof, m, n, int(max_iter), self._b.ctypes.data, self._p.ctypes.data,
            self.rho.ctypes.data, self.intact.ctypes.data, self.x.ctypes.data,
            self.residual.ctypes.data, float(xtol), float(max_cond), float(max_rms_residual),
            float(min_length), 0.0, 0, -1,
        )  # fmt: skip
        self._ref = ctypes.addressof(self._s)
        self._fn = lib.cdpr_fk
        self._rate_fn = lib.cdpr_fk_rate  # (the fk struct, rates, x_dot out) -> status
        self._rate_fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        self._rate_fn.restype = ctypes.c_int
        self.rates, self.xd = np.zeros(m), np.zeros(n)
        self._rate_args = (self.rates.ctypes.data, self.xd.ctypes.data)
        self._options = dict(xtol=xtol, max_iter=max_iter, max_cond=max_cond,
                             max_rms_residual=max_rms_residual, min_length=min_length)  # fmt: skip

    def solve(self, lengths: FloatArray, x0: FloatArray, intact=None):
        """FkResult of the lengths [m] from the start pose x0 [m, rad] over ``intact``.

        # called from the 2 kHz tick
        """
        self.rho[:] = lengths
        self.x[:] = x0
        self.intact[:] = True if intact is None else intact
        status = self._fn(self._ref)
        s = self._s
        if status == FK_BAD_INPUT:  # the numpy path says what is wrong
            return forward_kinematics(self.robot, lengths, x0, intact, **self._options)
        reason = "" if status == 0 else self._reason(status, int(self.intact.sum()))
        return FkResult(self.x.copy(), self.residual.copy(), s.cond, s.iterations, not reason,
                        reason)  # fmt: skip

    def rate(self, x: FloatArray, length_rates: FloatArray, intact=None) -> FloatArray:
        """Pose rate x_dot = J^+ rho_dot at pose x over ``intact`` [m/s, rad/s], the twin of
        :func:`forward_kinematics.pose_rate` (QR least squares); where the C solve refuses
        (bad input, too few cables, singular J) the numpy path answers or raises.

        # called from the 2 kHz tick
        """
        self.x[:] = x
        self.intact[:] = True if intact is None else intact
        self.rates[:] = length_rates
        if self._rate_fn(self._ref, *self._rate_args) != 0:
            return pose_rate(self.robot, x, length_rates, intact)
        return self.xd.copy()

    def _reason(self, status: int, k: int) -> str:
        s, n = self._s, self.robot.pose_size
        o = self._options
        if status == FK_TOO_FEW:
            return f"{k} intact cables cannot determine {n} pose coordinates"
        if status == FK_SHORT:
            i = s.bad_cable
            return f"singular pose: cable {i} length {self.rho[i]:.3g} m < {o['min_length']} m"
        if status == FK_SINGULAR:
            return f"singular pose: cable {s.bad_cable} has zero length at pose {self.x}"
        if status == FK_COND:
            return f"singular pose: cond(J) = {s.cond:.3g} > {o['max_cond']:.3g}"
        if status == FK_INCONSISTENT:
            r = self.residual[self.intact.astype(bool)]
            rms = float(np.sqrt(np.mean(r**2)))
            return f"inconsistent lengths: rms residual {rms:.3g} m > {o['max_rms_residual']} m"
        return f"no convergence in {o['max_iter']} steps"
