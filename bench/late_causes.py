"""Why the loop's cycles are late: the rescue YAML's force node in this process, timed.

sim_node and the recorder run as processes (as in bench/loop.py); the force node runs here
(the YAML's loop_mode thread with the compiled I/O), and every C wait of its loop thread and every
tick start are recorded. Each late period (> 1.5 periods between two tick starts) is then
put down to one cause, checked in this order:

- tick: the cycle itself took > 200 us before its wait began;
- OS: the C wait returned > 200 us after its deadline (the OS did not run the thread);
- GIL: the wait returned in time, but Python got the GIL back > 200 us later;
- other.

``--no-diagnostics`` skips the force node's 1 Hz /diagnostics publish (since 0.3.2 the loop
thread's own, between two cycles; in 0.3.1 a main-thread timer, the source of ~2/3 of the
GIL waits > 200 us).

Run: .venv/bin/python bench/late_causes.py [--seconds 30] [--no-diagnostics]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
import yaml

import cdpr_force_node.node as force_node
from cdpr_ros_common.rt_io import RtIo
from cdpr_tools.procs import ROOT, NodeProcess, free_domain_id, ros_env

PARAMS = ROOT / "config/params/paper_r2_rescue.yaml"
SLOW_NS = 200_000


def instrument(no_diagnostics: bool) -> tuple[list, list]:
    """Wrap RtIo.wait_state and ForceNode.tick; returns the lists they fill:
    waits (call, return to Python, return in C, deadline [ns], arrived) and tick starts."""
    waits: list[tuple[int, int, int, int, bool]] = []
    ticks: list[int] = []
    mono = time.monotonic_ns
    wait, tick = RtIo.wait_state, force_node.ForceNode.tick

    def timed_wait(self: RtIo, deadline: float, spin: float = 0.0) -> bool:
        t0 = mono()
        arrived = wait(self, deadline, spin)
        waits.append((t0, mono(), int(self.woke() * 1e9), int(deadline * 1e9), arrived))
        return arrived

    def timed_tick(self: force_node.ForceNode) -> None:
        ticks.append(mono())
        tick(self)

    RtIo.wait_state = timed_wait
    force_node.ForceNode.tick = timed_tick
    if no_diagnostics:
        force_node.ForceNode._publish_diagnostics = lambda self: None
    return waits, ticks


def classify(waits: list, ticks: list, period_ns: int) -> dict[str, object]:
    """The late periods by cause, and the GIL-wait / OS-lateness distributions [us]."""
    w = np.array(waits, dtype=np.int64).reshape(-1, 5)
    k = np.array(ticks, dtype=np.int64)
    gil = (w[:, 1] - w[:, 2]) / 1e3
    on_deadline = w[:, 4] == 0
    os_late = (w[on_deadline, 2] - w[on_deadline, 3]) / 1e3
    late = np.flatnonzero(np.diff(k) > 1.5 * period_ns)
    causes = {"tick": 0, "OS": 0, "GIL": 0, "other": 0}
    for i in late:
        j = np.searchsorted(w[:, 0], k[i])  # the first wait after this tick started
        if j >= len(w) or w[j, 0] > k[i + 1]:
            causes["tick"] += 1  # no wait before the next tick: the cycle ran long
            continue
        call, back, woke, deadline, _ = w[j]
        if call - k[i] > SLOW_NS:
            causes["tick"] += 1
        elif woke - deadline > SLOW_NS:
            causes["OS"] += 1
        elif back - woke > SLOW_NS:
            causes["GIL"] += 1
        else:
            causes["other"] += 1
    return {
        "ticks": len(k),
        "late": len(late),
        "late_pct": 100.0 * len(late) / max(len(k) - 1, 1),
        "causes": causes,
        "gil_us": [*np.percentile(gil, [50, 99, 99.9]).tolist(), float(gil.max())],
        "gil_slow": int(np.sum(gil > SLOW_NS / 1e3)),
        "os_us": [*np.percentile(os_late, [50, 99, 99.9]).tolist(), float(os_late.max())],
        "os_slow": int(np.sum(os_late > SLOW_NS / 1e3)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="motion time [s]")
    ap.add_argument("--no-diagnostics", action="store_true", help="skip the 1 Hz callback")
    args = ap.parse_args()
    domain = free_domain_id()
    os.environ.update(ros_env(domain))
    waits, ticks = instrument(args.no_diagnostics)
    base = ["--ros-args", "--params-file", str(PARAMS)]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)

        def others() -> None:  # as bench/loop.py: force node, then recorder, then sim
            time.sleep(1.0)
            rec = NodeProcess("recorder", ["-o", str(out / "run.mcap"), *base], domain, out)
            time.sleep(1.5)
            sim_args = [*base, "-p", f"max_duration:={args.seconds}"]
            sim = NodeProcess("sim_node", sim_args, domain, out)
            sim.proc.wait()  # blocking: a polling wait would take the GIL 20 times a second
            rec.stop()
            rclpy.try_shutdown()

        threading.Thread(target=others, daemon=True).start()
        force_node.main(["late_causes", *base])
    rate = yaml.safe_load(PARAMS.read_text())["cdpr_force_node"]["ros__parameters"]["control_rate"]
    r = classify(waits[2000:], ticks[2000:], period_ns=round(1e9 / rate))  # not the start-up
    print(
        f"{args.seconds:g} s, diagnostics {'off' if args.no_diagnostics else 'on'}: "
        f"{r['ticks']} cycles, {r['late']} late ({r['late_pct']:.3f} %), by cause {r['causes']}"
    )
    print(
        "GIL wait after the C wait, p50/p99/p99.9/max us: "
        + " / ".join(f"{v:.0f}" for v in r["gil_us"])
        + f"; > 200 us: {r['gil_slow']}"
    )
    print(
        "C wait past its deadline, p50/p99/p99.9/max us: "
        + " / ".join(f"{v:.0f}" for v in r["os_us"])
        + f"; > 200 us: {r['os_slow']}"
    )


if __name__ == "__main__":
    main()
