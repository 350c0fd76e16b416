"""Slack-variable QP (Cote, Cardou, Gosselin 2016; Boumann & Bruckmann 2020, eq. 10), OSQP.

    minimise   s^T D1 s + (f - f~)^T D2 (f - f~)
    subject to A^T f + w + s = 0,   f_min <= f <= f_max

Always feasible: the slack s absorbs whatever wrench the box cannot produce. OSQP form with
x = [f; s]:  P = 2 blkdiag(D2, D1), q = [-2 D2 f~; 0], rows [A^T I_n] = -w and [I_m 0] in
the box. The sparsity pattern is fixed at setup (A^T stored dense, zeros included) so every
cycle only updates values and warm-starts from the previous solution.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = ["SlackQP", "SlackQPResult"]

FloatArray = NDArray[np.float64]

_OK = {int(osqp.SolverStatus.OSQP_SOLVED), int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)}
_OSQP_INFTY = 1e30  # OSQP's infinity: bounds at or beyond it are +-inf


class SlackQPResult(NamedTuple):
    f: FloatArray  # forces [N], clipped into the box
    s: FloatArray  # slack wrench [N, N m]
    status: str
    iterations: int
    converged: bool


class SlackQP:
    """A warm-started OSQP instance for one (n, m) and fixed weights.

    Parameters
    ----------
    n, m : int            wrench dimension and number of (active) cables.
    D1 : (n,) ndarray     diagonal weight of the slack (wrench error) [1/N^2].
    D2 : (m,) ndarray     diagonal weight of the deviation from the target forces [1/N^2].
    eps : float           OSQP absolute and relative tolerance.
    max_iter : int        OSQP iteration cap (bounds the worst-case time per cycle; weight
                          ratios D1/D2 ~ 1e6 near the WFW boundary need ~1e4 iterations).
    """

    def __init__(
        self,
        n: int,
        m: int,
        D1: FloatArray,
        D2: FloatArray,
        eps: float = 1e-7,
        max_iter: int = 20000,
    ) -> None:
        self.n, self.m = n, m
        self.D2 = np.asarray(D2, dtype=float)
        P = sp.diags(2.0 * np.concatenate([self.D2, np.asarray(D1, dtype=float)])).tocsc()
        # Column j < m (force j): rows 0..n-1 hold A^T[:, j], row n + j the box identity.
        # Column m + k (slack k): row k.
        indptr = np.concatenate([np.arange(m + 1) * (n + 1), m * (n + 1) + np.arange(1, n + 1)])
        rows = [np.r_[np.arange(n), n + j] for j in range(m)] + [np.array([k]) for k in range(n)]
        indices = np.concatenate(rows)
        self._Ax = np.ones(indices.size)
        self._at_idx = (np.arange(m)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
        A = sp.csc_matrix((self._Ax, indices, indptr), shape=(n + m, m + n))
        self._l = np.zeros(n + m)
        self._u = np.zeros(n + m)
        self._q = np.zeros(m + n)
        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            self._q,
            A,
            self._l,
            self._u,
            verbose=False,
            eps_abs=eps,
            eps_rel=eps,
            polishing=True,
            warm_starting=True,
            max_iter=max_iter,
        )

    def solve(
        self,
        AT: FloatArray,
        w: FloatArray,
        f_min: FloatArray,
        f_max: FloatArray,
        f_target: FloatArray,
    ) -> SlackQPResult:
        """Solve eq. (10) for this cycle's A^T and w; the previous solution warm-starts it."""
        n = self.n
        self._Ax[self._at_idx] = AT.T.ravel()
        self._l[:n] = -w
        self._u[:n] = -w
        self._l[n:] = f_min
        self._u[n:] = f_max
        self._q[: self.m] = -2.0 * self.D2 * f_target
        # OSQP reads |values| >= 1e30 as infinite and refuses such bounds (l = u = -w); a
        # refused update leaves the previous problem in place, whose solve would return the
        # previous cycle's forces as "solved". Such data is reported, never solved.
        big = max(float(np.abs(w).max()), float(np.abs(AT).max()))
        if not big < _OSQP_INFTY:
            return self._failed(AT, w, f_min, f_max, f_target, "data beyond 1e30 (OSQP_INFTY)")
        try:
            code = self._solver.update(q=self._q, l=self._l, u=self._u, Ax=self._Ax)
        except (ValueError, RuntimeError) as err:
            return self._failed(AT, w, f_min, f_max, f_target, f"update rejected: {err}")
        if isinstance(code, int) and code != 0:
            return self._failed(AT, w, f_min, f_max, f_target, f"update rejected (code {code})")
        res = self._solver.solve(raise_error=False)
        if res.info.status_val not in _OK or res.x is None or not np.all(np.isfinite(res.x)):
            return self._failed(
                AT, w, f_min, f_max, f_target, str(res.info.status), int(res.info.iter)
            )
        f = np.clip(res.x[: self.m], f_min, f_max)
        return SlackQPResult(f, res.x[self.m :], str(res.info.status), int(res.info.iter), True)

    @staticmethod
    def _failed(
        AT: FloatArray,
        w: FloatArray,
        f_min: FloatArray,
        f_max: FloatArray,
        f_target: FloatArray,
        status: str,
        iterations: int = 0,
    ) -> SlackQPResult:
        f = np.clip(f_target, f_min, f_max)
        return SlackQPResult(f, -(AT @ f + w), status, iterations, False)
