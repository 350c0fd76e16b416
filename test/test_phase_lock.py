"""PhaseLock: a 2 kHz loop on a 1 kHz state stream, simulated in time (no ROS traffic).

Analytic expectations: the wait of each state before its first cycle settles at the
margin; no period moves by more than MAX_STEP periods; a stream as fast as the loop, or a
zero margin, leaves the schedule alone."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_force_node.node import PhaseLock

P = 5e-4  # loop period [s]


def _simulate(lock: PhaseLock, state_period: float, phase: float, cycles: int, jitter=0.0):
    """Run the loop's deadline arithmetic; return (waits of first uses, periods)."""
    rng = np.random.default_rng(0)
    arrivals = phase + state_period * np.arange(cycles) + rng.uniform(0, jitter, cycles)
    deadline, latest, k = 0.0, None, 0
    waits, ticks = [], []
    for _ in range(cycles):
        t = deadline
        while k < arrivals.size and arrivals[k] <= t:
            latest = (None, None, None, float(arrivals[k]), ())  # state[3] = arrival time
            k += 1
        if latest is not None and (not waits or latest[3] != waits[-1][1]):
            waits.append((t - latest[3], latest[3]))
        ticks.append(t)
        deadline += P + lock.shift(latest, t, P)
    return np.array([w for w, _ in waits]), np.diff(ticks)


@pytest.mark.parametrize("phase", [0.0, 1e-4, 2.6e-4, 4.9e-4, 7.3e-4])
def test_first_use_wait_settles_at_the_margin(phase):
    waits, periods = _simulate(PhaseLock(1e-4), 2 * P, phase, 4000)
    np.testing.assert_allclose(waits[-200:], 1e-4, atol=1e-6)
    assert np.all(np.abs(periods - P) <= PhaseLock.MAX_STEP * P + 1e-12)


def test_free_running_loop_waits_uniformly():
    waits, periods = _simulate(PhaseLock(0.0), 2 * P, 1.234e-4, 4000)
    np.testing.assert_allclose(periods, P)
    assert np.ptp(waits) < 1e-9 and waits[0] == pytest.approx(P - 1.234e-4)  # never corrected


def test_state_as_fast_as_the_loop_leaves_the_schedule_alone():
    _, periods = _simulate(PhaseLock(1e-4), P, 3e-4, 2000)
    np.testing.assert_allclose(periods[10:], P)


def test_jittery_stream_keeps_waits_within_the_jitter_band():
    waits, periods = _simulate(PhaseLock(1.5e-4), 2 * P, 2e-4, 8000, jitter=1e-4)
    assert np.all(np.abs(periods - P) <= PhaseLock.MAX_STEP * P + 1e-12)
    assert np.percentile(waits[-1000:], 99) < 1.5e-4 + 1e-4
