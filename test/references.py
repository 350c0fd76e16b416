"""Independent reference implementations for the force-distribution tests.

Nothing here imports ``cdpr_force_node``: every function is written from the paper
(Boumann & Bruckmann 2020, eqs. 1-13) or from a generic solver (SciPy HiGHS LP,
``lsq_linear``, OSQP at tight tolerance), so the tests never compare the core against
its own output.

Conventions: ``AT`` is the n x m structure matrix A^T, equilibrium is A^T f = -w.
"""

from __future__ import annotations

import itertools
from decimal import Decimal, localcontext

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.optimize import linprog, lsq_linear
from scipy.spatial.transform import Rotation

# ---------------------------------------------------------------------------------------
# Geometry (eqs. 1-3), written independently of cdpr_core.geometry
# ---------------------------------------------------------------------------------------


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), via SciPy (extrinsic x-y-z rotations)."""
    return Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()


def planar_rotation(theta: float) -> np.ndarray:
    return Rotation.from_euler("z", theta).as_matrix()[:2, :2]


def structure_matrix_ref(dof: int, b: np.ndarray, p: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A^T by looping over the cables: column i = [v_i; (R p_i) x v_i] (eq. 3)."""
    b, p, x = np.asarray(b, float), np.asarray(p, float), np.asarray(x, float)
    cols = []
    for bi, pi in zip(b, p, strict=True):
        if dof == 2:
            li = bi - x[:2]
            cols.append(li / np.sqrt(li @ li))
        elif dof == 3:
            rp = planar_rotation(x[2]) @ pi
            li = bi - x[:2] - rp
            v = li / np.sqrt(li @ li)
            cols.append(np.array([v[0], v[1], rp[0] * v[1] - rp[1] * v[0]]))
        else:
            rp = rpy_matrix(*x[3:6]) @ pi
            li = bi - x[:3] - rp
            v = li / np.sqrt(li @ li)
            cols.append(np.concatenate([v, np.cross(rp, v)]))
    return np.array(cols).T


def cable_potential(dof: int, b: np.ndarray, p: np.ndarray, x: np.ndarray, f: np.ndarray):
    """sum_i f_i ||l_i(x)||: for fixed f its gradient in x is -(wrench of the cables)."""
    b, p, x = np.asarray(b, float), np.asarray(p, float), np.asarray(x, float)
    total = 0.0
    for bi, pi, fi in zip(b, p, f, strict=True):
        if dof == 2:
            li = bi - x[:2]
        elif dof == 3:
            li = bi - x[:2] - planar_rotation(x[2]) @ pi
        else:
            li = bi - x[:3] - rpy_matrix(*x[3:6]) @ pi
        total += fi * np.sqrt(li @ li)
    return total


# ---------------------------------------------------------------------------------------
# Solution space S = {f : A^T f = -w} (eqs. 5-7) via an SVD kernel
# ---------------------------------------------------------------------------------------


def svd_kernel(AT: np.ndarray, rtol: float = 1e-10) -> tuple[np.ndarray, int]:
    """Orthonormal kernel H (m x (m - rank)) of A^T and the rank, from a full SVD."""
    AT = np.asarray(AT, float)
    _, s, Vt = np.linalg.svd(AT, full_matrices=True)
    rank = int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0
    return Vt[rank:].T, rank


def least_squares_point(AT: np.ndarray, w: np.ndarray) -> np.ndarray:
    """f0 = -A^{+T} w (least-norm least-squares solution), via numpy lstsq."""
    return np.linalg.lstsq(np.asarray(AT, float), -np.asarray(w, float), rcond=1e-10)[0]


def project_onto_S(AT: np.ndarray, w: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Orthogonal projection of the point(s) F (rows) onto S = f0 + span(H)."""
    f0 = least_squares_point(AT, w)
    H, _ = svd_kernel(AT)
    D = np.atleast_2d(F) - f0
    return f0 + (D @ H) @ H.T


# ---------------------------------------------------------------------------------------
# Feasibility (LP) and minimum-norm QP
# ---------------------------------------------------------------------------------------


def lp_margin(AT: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest t with A^T f = -w, lo + t <= f <= hi - t (HiGHS). Feasible iff t >= 0.

    t is a signed distance [N] of the problem from the feasibility boundary; -inf when
    even t very negative cannot reach S (e.g. A^T rank-deficient and w not in its range).
    """
    AT = np.asarray(AT, float)
    n, m = AT.shape
    lo = np.broadcast_to(np.asarray(lo, float), (m,))
    hi = np.broadcast_to(np.asarray(hi, float), (m,))
    # variables [f (m), t]; maximise t  <=>  minimise -t
    c = np.zeros(m + 1)
    c[-1] = -1.0
    A_eq = np.hstack([AT, np.zeros((n, 1))])
    A_ub = np.vstack(
        [
            np.hstack([-np.eye(m), np.ones((m, 1))]),  # lo + t - f <= 0
            np.hstack([np.eye(m), np.ones((m, 1))]),  # f + t - hi <= 0
        ]
    )
    b_ub = np.concatenate([-lo, hi])
    big = 1e3 * float(np.max(np.abs(hi))) + 1.0
    res = linprog(
        c,
        A_ub=A_ub,
        b_ub=b_ub,
        A_eq=A_eq,
        b_eq=-np.asarray(w, float),
        bounds=[(None, None)] * m + [(-big, 0.5 * float(np.min(hi - lo)))],
        method="highs",
    )
    if res.status == 2:  # equality alone infeasible (w outside range of A^T)
        return -np.inf
    assert res.status == 0, res.message
    return float(res.x[-1])


def lp_feasible_point(AT, w, lo, hi):
    """Some f with A^T f = -w in the box (HiGHS), or None."""
    AT = np.asarray(AT, float)
    m = AT.shape[1]
    bounds = list(zip(np.broadcast_to(lo, (m,)), np.broadcast_to(hi, (m,)), strict=True))
    res = linprog(np.zeros(m), A_eq=AT, b_eq=-np.asarray(w, float), bounds=bounds, method="highs")
    return res.x if res.status == 0 else None


def lp_feasible(AT, w, lo, hi) -> bool:
    return lp_margin(AT, w, lo, hi) >= 0.0


def min_norm_qp_r1(AT: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Exact min ||f|| on S ∩ box for r = 1: S is the line f0 + lam h, f0 ⊥ h, so
    ||f||^2 = ||f0||^2 + lam^2 and the optimum is the feasible lam closest to 0.
    Returns None when the segment is empty."""
    H, rank = svd_kernel(AT)
    assert H.shape[1] == 1 and rank == AT.shape[0]
    h = H[:, 0]
    f0 = least_squares_point(AT, w)
    lam_lo, lam_hi = -np.inf, np.inf
    for i in range(h.size):
        if abs(h[i]) < 1e-14:
            if not lo[i] - 1e-9 <= f0[i] <= hi[i] + 1e-9:
                return None
            continue
        a, c = (lo[i] - f0[i]) / h[i], (hi[i] - f0[i]) / h[i]
        lam_lo, lam_hi = max(lam_lo, min(a, c)), min(lam_hi, max(a, c))
    if lam_lo > lam_hi:
        return None
    return f0 + float(np.clip(0.0, lam_lo, lam_hi)) * h


def min_norm_qp(AT: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray, eps=1e-11):
    """min ||f||^2 s.t. A^T f = -w, lo <= f <= hi with OSQP at tolerance ``eps`` + polishing
    (None when OSQP finds the problem primal infeasible)."""
    AT = np.asarray(AT, float)
    m = AT.shape[1]
    P = sp.csc_matrix(2.0 * np.eye(m))
    A = sp.csc_matrix(np.vstack([AT, np.eye(m)]))
    lower = np.concatenate([-w, lo])
    upper = np.concatenate([-w, hi])
    prob = osqp.OSQP()
    prob.setup(
        P,
        np.zeros(m),
        A,
        lower,
        upper,
        verbose=False,
        eps_abs=eps,
        eps_rel=eps,
        max_iter=200000,
        polishing=True,
    )
    res = prob.solve(raise_error=False)
    if res.info.status_val == osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE:
        return None
    if res.info.status_val == osqp.SolverStatus.OSQP_MAX_ITER_REACHED:
        raise NotConverged(f"OSQP reference: {res.info.status} ({res.info.iter} iterations)")
    assert res.info.status_val == osqp.SolverStatus.OSQP_SOLVED, res.info.status
    return res.x


class NotConverged(AssertionError):
    """A reference solver did not reach its tolerance (the check cannot be made)."""


def slack_qp_ref(AT, w, lo, hi, D1, D2, f_target) -> np.ndarray:
    """Reduced slack QP: min ||D1^1/2 (A^T f + w)||^2 + ||D2^1/2 (f - f~)||^2, box (BVLS)."""
    AT = np.asarray(AT, float)
    n, m = AT.shape
    s1 = np.sqrt(np.broadcast_to(np.asarray(D1, float), (n,)))
    s2 = np.sqrt(np.broadcast_to(np.asarray(D2, float), (m,)))
    M = np.vstack([s1[:, None] * AT, np.diag(s2)])
    rhs = np.concatenate([-s1 * np.asarray(w, float), s2 * np.asarray(f_target, float)])
    res = lsq_linear(M, rhs, bounds=(lo, hi), method="bvls", tol=1e-14, lsmr_tol=None)
    return res.x


# ---------------------------------------------------------------------------------------
# Nearest corner method, straight from eqs. 11-13
# ---------------------------------------------------------------------------------------


def corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """All 2^m corners F_E,j of the box, via itertools.product (order irrelevant)."""
    return np.array(list(itertools.product(*zip(lo, hi, strict=True))), dtype=float)


def corner_distances(AT, w, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """(corners F_E, d_j = ||F_P,j - F_E,j||) with F_P the orthogonal projection onto S."""
    FE = corners(np.asarray(lo, float), np.asarray(hi, float))
    FP = project_onto_S(AT, w, FE)
    return FE, np.sqrt(np.sum((FP - FE) ** 2, axis=1))


def nearest_corner_naive(AT, w, lo, hi, p: float) -> np.ndarray:
    """Eqs. 11-13 literally in float64 (L / d_j scaling, no log domain). Overflows for
    large p (returns NaN/Inf then), which is what the paper reports above p ~ 200."""
    FE, d = corner_distances(AT, w, lo, hi)
    L = d.sum()
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        g = (L / d) ** p
        G = g.sum()
        return (g[:, None] * FE).sum(axis=0) / G


def nearest_corner_ref(AT, w, lo, hi, p: float, on_s_tol: float = 1e-9) -> np.ndarray:
    """Eqs. 11-13 with the paper's scaling g_j = (L/d_j)^p: in float64 when no weight
    overflows, otherwise in 60-digit decimal arithmetic (no log-domain trick either way).
    Corners with d_j <= on_s_tol * max|f_max| are taken as lying on S and share all the
    weight (the limit of eq. 13 as those d_j -> 0)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    FE, d = corner_distances(AT, w, lo, hi)
    on_s = d <= on_s_tol * float(np.max(np.abs(hi)))
    if on_s.any():
        return FE[on_s].mean(axis=0)
    L = d.sum()
    with np.errstate(over="ignore"):
        g = (L / d) ** float(p)
        G = g.sum()
    if np.isfinite(G):
        return (g / G) @ FE
    with localcontext() as ctx:
        ctx.prec = 60
        ctx.Emax = 10**9
        ctx.Emin = -(10**9)
        L = sum(Decimal(float(x)) for x in d)
        P = Decimal(repr(float(p)))
        g = [(L / Decimal(float(x))) ** P for x in d]
        G = sum(g)
        wts = [float(gj / G) for gj in g]
    return np.asarray(wts) @ FE
