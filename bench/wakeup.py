"""The machine's floor for the loop benchmark: a bare 2 kHz loop that only sleeps.

One SCHED_FIFO thread (where allowed) sleeps to absolute deadlines 500 us apart with
clock_nanosleep (no ROS, no work), optionally spinning the last --spin us; prints its
wake-up lateness and the period statistics bench/loop.py reports (p99, share of periods
> 1.5 periods). No loop on this machine can do better than this; compare bench/loop.py's
figures with it.

Each setting runs twice: as the system is, and holding the CPU wake-up latency request at
0 (cdpr_ros_common.realtime.CpuLatencyHold, the nodes' cpu_latency_limit: idle CPUs poll
instead of halting; needs write access to /dev/cpu_dma_latency).

Run: .venv/bin/python bench/wakeup.py [--seconds 20] [--spin 0 150] [--cpu 1]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import time

import numpy as np

from cdpr_ros_common.realtime import CpuLatencyHold

PERIOD = 5e-4  # [s]
CLOCK_MONOTONIC, TIMER_ABSTIME = 1, 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def run(seconds: float, spin: float) -> dict[str, float]:
    """Lateness and periods of ``seconds`` of a bare loop spinning the last ``spin`` s."""
    libc = ctypes.CDLL(None, use_errno=True)
    n = int(seconds / PERIOD)
    late, starts = np.empty(n), np.empty(n)
    deadline = time.monotonic()
    for i in range(n):
        deadline += PERIOD
        wake = int((deadline - spin) * 1e9)
        ts = _Timespec(wake // 1_000_000_000, wake % 1_000_000_000)
        libc.clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None)
        while (now := time.monotonic()) < deadline:
            pass
        late[i], starts[i] = now - deadline, now
    period = np.diff(starts) * 1e6
    late *= 1e6
    return {
        "late_p50": float(np.median(late)),
        "late_p99": float(np.percentile(late, 99)),
        "late_p999": float(np.percentile(late, 99.9)),
        "period_p99": float(np.percentile(period, 99)),
        "period_max": float(period.max()),
        "late_pct": float(100.0 * np.mean(period > 1.5 * PERIOD * 1e6)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="per setting [s]")
    ap.add_argument("--spin", type=float, nargs="*", default=[0.0, 150.0], help="[us]")
    ap.add_argument("--fifo", type=int, default=40, help="SCHED_FIFO priority (0: none)")
    ap.add_argument("--cpu", type=int, help="pin the loop to this CPU (the rescue YAML's: 1)")
    args = ap.parse_args()
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    fifo = "normal scheduling"
    if args.fifo > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
            fifo = f"SCHED_FIFO {args.fifo}"
        except (OSError, AttributeError) as err:
            fifo = f"normal scheduling (SCHED_FIFO refused: {err})"
    print(f"bare 2 kHz sleep loop, {args.seconds:g} s per setting, {fifo}")
    print("| spin us | CPU latency request | wake-up late p50 / p99 / p99.9 us | period p99 / "
          "max us | late % |")  # fmt: skip
    print("|---|---|---|---|---|")
    for spin in args.spin:
        for held in (False, True):
            hold = CpuLatencyHold(0.0) if held else None
            if hold is not None and hold.why:
                print(f"| {spin:g} | not held: {hold.why} | | | |")
                continue
            try:
                r = run(args.seconds, spin * 1e-6)
            finally:
                if hold is not None:
                    hold.close()
            print(
                f"| {spin:g} | {'0 us' if held else 'none'} | {r['late_p50']:.0f} / "
                f"{r['late_p99']:.0f} / {r['late_p999']:.0f} | {r['period_p99']:.0f} / "
                f"{r['period_max']:.0f} | {r['late_pct']:.3f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
