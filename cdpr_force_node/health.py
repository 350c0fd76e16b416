"""What /diagnostics says about the control itself: the level and message of a cycle's
DistributionResult (plain Python, no ROS: the node maps the levels to DiagnosticStatus).

OK: the wrench is met. WARN: outside the wrench-feasible workspace (nearest corner or
slack QP, with the residual), or a hold on a stale state. ERROR: a safe hold because of a
singular pose (naming the degenerate cable) or a bad state, a singular structure matrix,
fewer intact cables than DOF, every cable broken, a method failure (the slack QP failed:
nearest corner instead) or the output guard tripping.
"""

from __future__ import annotations

import math

from numpy.typing import NDArray

from cdpr_core.distribution import DistributionResult, Producer

FloatArray = NDArray

__all__ = ["ERROR", "OK", "QP_MET_TOL", "WARN", "control_health"]

OK, WARN, ERROR = 0, 1, 2  # the values of diagnostic_msgs/DiagnosticStatus OK, WARN, ERROR
QP_MET_TOL = 1e-6  # relative residual of a slack QP solution that meets the wrench


def control_health(
    res: DistributionResult, n: int, intact: int, w: FloatArray | None = None
) -> tuple[int, str]:
    """(level, message) of one cycle's result; n is the DOF count (rows of A^T), intact
    the number of intact cables, w the desired wrench (a slack QP whose residual is below
    QP_MET_TOL of max(1, |w|) meets the wrench).

    >>> import numpy as np
    >>> r = DistributionResult(np.ones(2), Producer.NEAREST_CORNER, False, np.array([3.0, 4.0]),
    ...                        "outside WFW", 2)
    >>> control_health(r, 2, 2)
    (1, 'outside the WFW: nearest_corner, residual |A^T f + w| = 5 (N, N m)')
    """
    status, who = res.status, res.producer.name.lower()
    if res.wrench_met:
        return OK, f"ok: wrench met ({who})"
    r = math.hypot(*res.residual)
    rn = f"residual |A^T f + w| = {r:.6g} (N, N m)"
    if res.producer is Producer.SLACK_QP and w is not None:
        if r <= QP_MET_TOL * max(1.0, math.hypot(*w)):
            return OK, f"ok: wrench met by the slack QP ({rn})"
    if status.startswith("output guard"):
        return ERROR, f"{status}: safe hold"
    if res.producer is Producer.SAFE_HOLD:
        if status == "stale state":
            return WARN, "stale state: holding f_min"
        if status == "no cables":
            return ERROR, "all cables broken: 0 N on every cable"
        if "zero length" in status:
            return ERROR, f"safe hold (f_min) on a singular pose: {status}"
        return ERROR, f"safe hold (f_min): {status}"
    if status == "fewer cables than DOF":
        return ERROR, f"fewer intact cables ({intact}) than DOF ({n}): {who}, {rn}"
    if status == "singular pose":
        return ERROR, f"singular pose (rank {res.rank} < {n}): {who}, {rn}"
    if status.startswith("slack QP failed"):
        return ERROR, f"method failure: {status}, {rn}"
    return WARN, f"outside the WFW: {who}, {rn}"
