"""Random CDPR geometries, force limits and wrenches for the property tests.

Everything is generated from a numpy Generator, so hypothesis only has to draw a seed and
a few sizes; failures print the seed and reproduce exactly. The structure matrices are
physical ones (built with the independent reference geometry in ``references``), not
arbitrary random matrices.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hypothesis import strategies as st
from references import structure_matrix_ref

SPACE_DIM = {2: 2, 3: 2, 6: 3}


@dataclass(frozen=True)
class Problem:
    """One force-distribution problem A^T f = -w, lo <= f <= hi."""

    AT: np.ndarray
    w: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    seed: int = -1

    @property
    def n(self) -> int:
        return self.AT.shape[0]

    @property
    def m(self) -> int:
        return self.AT.shape[1]

    def __repr__(self) -> str:  # short, for hypothesis falsifying examples
        return f"Problem(n={self.n}, m={self.m}, seed={self.seed})"


def random_robot(rng: np.random.Generator, dof: int, m: int):
    """(b, p, x): base anchors around the origin, platform anchors, a pose near the centre."""
    d = SPACE_DIM[dof]
    if d == 2:
        ang = rng.uniform(0.0, 2.0 * np.pi, m)
        rad = rng.uniform(1.0, 3.0, m)
        b = np.c_[rad * np.cos(ang), rad * np.sin(ang)]
    else:
        u = rng.normal(size=(m, 3))
        b = 2.0 * u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(1.0, 1.5, (m, 1))
    if dof == 2:
        p = np.zeros((m, 2))
        x = rng.uniform(-0.4, 0.4, 2)
    elif dof == 3:
        p = rng.uniform(-0.3, 0.3, (m, 2))
        x = np.r_[rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.5, 0.5)]
    else:
        p = rng.uniform(-0.2, 0.2, (m, 3))
        x = np.r_[rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.4, 0.4, 3)]
    return b, p, x


def random_AT(rng: np.random.Generator, n: int, m: int) -> np.ndarray:
    b, p, x = random_robot(rng, n, m)
    return structure_matrix_ref(n, b, p, x)


def random_limits(rng: np.random.Generator, m: int, per_cable: bool = True):
    if per_cable:
        lo = rng.uniform(1.0, 50.0, m)
        hi = lo + rng.uniform(50.0, 1000.0, m)
    else:
        lo = np.full(m, rng.uniform(1.0, 50.0))
        hi = lo + rng.uniform(50.0, 1000.0)
    return lo, hi


def random_wrench(rng, AT, lo, hi, spread: float = 0.4) -> np.ndarray:
    """w = -A^T f_true with f_true uniform in the box widened by spread*(hi-lo) per side:
    a mix of feasible and infeasible wrenches, many of them near the WFW boundary."""
    width = hi - lo
    f_true = rng.uniform(lo - spread * width, hi + spread * width)
    return -(AT @ f_true)


def make_problem(seed: int, n: int, m: int, spread: float = 0.4) -> Problem:
    rng = np.random.default_rng(seed)
    AT = random_AT(rng, n, m)
    lo, hi = random_limits(rng, m, per_cable=bool(rng.integers(2)))
    return Problem(AT, random_wrench(rng, AT, lo, hi, spread), lo, hi, seed)


seeds = st.integers(min_value=0, max_value=2**32 - 1)


@st.composite
def problems(
    draw,
    dofs: tuple[int, ...] = (2, 3, 6),
    r_min: int = 0,
    r_max: int = 6,
    m_min: int = 2,
    m_max: int = 12,
    spread: float = 0.4,
) -> Problem:
    """A random physical problem with n in dofs and m = n + r within the given ranges."""
    n = draw(st.sampled_from(dofs))
    lo_m, hi_m = max(m_min, n + r_min, 1), min(m_max, n + r_max)
    if lo_m > hi_m:
        lo_m = hi_m = max(m_min, min(m_max, n + r_max))
    m = draw(st.integers(lo_m, hi_m))
    return make_problem(draw(seeds), n, m, spread)


# ---------------------------------------------------------------------------------------
# The worked examples of shared/reference/algorithms.md §4.4 (A^T built with the
# independent reference geometry; cable order as printed there)
# ---------------------------------------------------------------------------------------

CABLAR_WINCHES = [(-5.0, 0.5), (-5.0, 4.5), (5.0, 0.5), (5.0, 4.5)]  # §4.4 (A) order
CABLAR_W = np.array([0.0, -32.5 * 9.81])


def cablar(r_p, cables=(0, 1, 2, 3)):
    """(A^T, w, lo, hi) of the CABLAR point mass (§4.4 A; cables (0, 2, 3) is §4.4 B)."""
    b = np.array([CABLAR_WINCHES[i] for i in cables])
    AT = structure_matrix_ref(2, b, np.zeros_like(b), np.asarray(r_p, float))
    m = len(cables)
    return AT, CABLAR_W.copy(), np.full(m, 150.0), np.full(m, 2500.0)


def unit_square(r_p, winches, w=(0.0, -9.81)):
    """(A^T, w, lo, hi) of the unit-square frame of §4.4 (C): 1 kg, 5..150 N."""
    b = np.asarray(winches, float)
    AT = structure_matrix_ref(2, b, np.zeros_like(b), np.asarray(r_p, float))
    m = b.shape[0]
    return AT, np.asarray(w, float), np.full(m, 5.0), np.full(m, 150.0)


_IPANEMA_TOP = [(-2, 1.5, 2), (2, 1.5, 2), (2, -1.5, 2), (-2, -1.5, 2)]
_IPANEMA_BOTTOM = [(-2, 1.5, 0), (2, 1.5, 0), (2, -1.5, 0), (-2, -1.5, 0)]
IPANEMA_BASE = [*_IPANEMA_TOP, *_IPANEMA_BOTTOM]
IPANEMA_PLATFORM = [(-0.06, 0.06, 0), (0.06, 0.06, 0), (0.06, -0.06, 0), (-0.06, -0.06, 0)] * 2


def ipanema(r_p):
    """(A^T, w, lo, hi) of IPAnema 1 (§4.4 D) at position r_p, R = I: 25 kg, 10..720 N."""
    x = np.r_[np.asarray(r_p, float), 0.0, 0.0, 0.0]
    AT = structure_matrix_ref(6, np.array(IPANEMA_BASE, float), np.array(IPANEMA_PLATFORM), x)
    w = np.array([0.0, 0.0, -25.0 * 9.81, 0.0, 0.0, 0.0])
    return AT, w, np.full(8, 10.0), np.full(8, 720.0)


ROBOT_DIR_HINT = Path(__file__).resolve().parents[1] / "config" / "robots"
