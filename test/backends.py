"""The public numpy functions and their compiled-kernel counterparts, so the method tests
(against the LP, the brute-force formula, the min-norm QP) run on both implementations.

The compiled versions go through ForceDistributor with backend="compiled", exactly as the
force node calls the kernel; they validate inputs with the same check_problem.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from types import ModuleType

import numpy as np
import pytest

from cdpr_core import distribution as D


def _distributor(AT, w, f_min, f_max, **cfg) -> tuple[D.ForceDistributor, np.ndarray, np.ndarray]:
    AT, w, lo, hi = D.check_problem(AT, w, f_min, f_max)
    config = D.DistributorConfig(backend=D.Backend.COMPILED, **cfg)
    return D.ForceDistributor(AT.shape[0], lo, hi, config), AT, w


def compiled_nearest_corner(AT, w, f_min, f_max, p, d_tol=1e-12) -> np.ndarray:
    d, AT, w = _distributor(AT, w, f_min, f_max, method=D.Method.NEAREST_CORNER, p=p, d_tol=d_tol)
    res = d.compute(AT, w)
    assert res.producer is D.Producer.NEAREST_CORNER
    return res.forces


def compiled_puncture(AT, w, f_min, f_max, tol=1e-9) -> np.ndarray | None:
    d, AT, w = _distributor(AT, w, f_min, f_max, tol=tol)
    return d.feasible_forces(AT, w)


def compiled_improved_closed_form(AT, w, f_min, f_max, tol=1e-9) -> np.ndarray | None:
    feasible = D.FeasibleMethod.IMPROVED_CLOSED_FORM
    d, AT, w = _distributor(AT, w, f_min, f_max, tol=tol, feasible_method=feasible)
    return d.feasible_forces(AT, w)


COMPILED: dict[str, Callable] = {
    "nearest_corner": compiled_nearest_corner,
    "puncture": compiled_puncture,
    "improved_closed_form": compiled_improved_closed_form,
}


@pytest.fixture(scope="module", autouse=True, params=["numpy", "compiled"])
def backend(request: pytest.FixtureRequest) -> Iterator[str]:
    """Every test of a module that imports this fixture runs on the numpy reference and on
    the compiled kernel: for "compiled", the module's method names are rebound to the
    compiled versions (module scope keeps hypothesis' health checks quiet), and restored
    afterwards."""
    module: ModuleType = request.module
    saved = {k: getattr(module, k) for k in COMPILED if hasattr(module, k)}
    if request.param == "compiled":
        for k in saved:
            setattr(module, k, COMPILED[k])
    try:
        yield request.param
    finally:
        for k, v in saved.items():
            setattr(module, k, v)
