"""Timing of the force node's 2 kHz loop: the phase lock of a fixed-period loop to the
state stream, and the statistics the loop writes and /diagnostics reports.

Plain Python (no ROS): the tick calls into these between two cycles.
"""

from __future__ import annotations

import time

__all__ = ["LoopStats", "PhaseLock"]


class PhaseLock:
    """Aligns a fixed-period loop with a slower state stream, so that the first cycle
    after each new state runs ``margin`` seconds after the state arrived.

    A free-running 2 kHz loop on a 1 kHz stream lets a state wait 0..500 us (uniformly)
    before a cycle picks it up. Each first use measures that wait e; the deadlines then
    move by a fraction of (margin - e), at most ``max_step`` periods per state, so the
    period changes by a few microseconds only and a lone late state cannot yank the loop.
    States that come every cycle (as fast as the loop) leave the phase alone.
    """

    GAIN = 0.2
    MAX_STEP = 0.04  # periods per state

    def __init__(self, margin: float) -> None:
        self.margin = margin
        self._last = None  # the state of the previous cycle
        self._new_last_cycle = False

    def shift(self, state: tuple | None, t_cycle: float, period: float) -> float:
        """Deadline shift [s] after a cycle at t_cycle (monotonic) that used ``state``
        (the force node's latest_state tuple; state[3] is its arrival time).

        # called from the 2 kHz tick
        """
        new = state is not None and state is not self._last
        fast = new and self._new_last_cycle  # a new state in consecutive cycles
        self._last, self._new_last_cycle = state, new
        if not new or fast or self.margin <= 0.0:
            return 0.0
        wait = t_cycle - state[3]
        if not 0.0 <= wait <= period:
            return 0.0  # a state that waited longer than a period is not ours to fix
        step = self.GAIN * (self.margin - wait)
        limit = self.MAX_STEP * period
        return min(max(step, -limit), limit)


class LoopStats:
    """Loop timing statistics, written by the tick, read by /diagnostics (in thread mode
    the loop thread itself between two cycles, else an executor timer)."""

    def __init__(self) -> None:
        self.cycles = 0
        self.late = 0
        self.last_t = 0.0
        self.window_start = time.monotonic()
        self.window_cycles = 0
        self.max_period = 0.0
        self.compute_sum = 0.0
        # output_phase: setpoints whose cycle computed longer than the phase (in all, and
        # since the last report)
        self.output_overruns = 0
        self.window_output_overruns = 0
        # The C wait only (compiled I/O, thread loop): how far past its deadline the wait
        # returned (the OS did not run the loop: a preempted vCPU, an interrupt) and how
        # long the loop then waited for the GIL (another thread of this process).
        self.c_wait = False
        self.max_wake_late = 0.0
        self.max_gil_wait = 0.0
        # Freshness by content: states that came older than the newest one seen (never
        # used), of those or of the rest the stale ones (beyond stale_timeout), and the
        # largest source age (now - DDS source timestamp) of a state taken, per window.
        self.older_states = 0
        self.stale_states = 0
        self.window_older = 0
        self.window_stale = 0
        self.window_stale_episodes = 0  # stale episodes counted up to the last report
        self.max_state_age = 0.0
        # Input hygiene (totals): states dropped for their header.frame_id, and states
        # counted (still used) for a stamp of 0 or one more than 1 s ahead of the wall clock.
        self.wrong_frame = 0
        self.zero_stamps = 0
        self.bad_joint_states = 0  # joint states dropped as malformed (state_source joint_states)
        self.future_stamps = 0
        self.window_hygiene = (0, 0, 0)  # the three above at the last report
        # The output guard (controller.guard_forces): cycles it replaced by the safe hold,
        # in all and per window, and the cause of the last one. Per window: cycles whose
        # wrench was not met, and the last such cycle's (result, w, intact cables).
        self.guard_trips = 0
        self.window_guard_trips = 0
        self.guard_cause = ""
        self.window_unmet = 0
        self.unmet: tuple | None = None
