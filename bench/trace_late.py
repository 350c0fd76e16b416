"""What ran on the loop's CPU when a cycle was late: one bench/loop.py run under ftrace.

Needs root and tracefs (``/sys/kernel/tracing``). Records, on the force loop's CPU only (the
rescue YAML's ``loop_cpu_affinity``), the scheduler's switches and wake-ups and every
interrupt, softirq and local-timer handler, during one run of the YAML's candidate
(``thread/pinned``). Each late period of the bag (> 1.5 periods between two setpoint
stamps) is put down to the largest of these in the window between the two cycles:

- ``handler <name>``: interrupt / softirq / timer handlers. In a VM a handler that "takes"
  milliseconds did not work that long: the host did not run the vCPU meanwhile (steal);
- ``task <comm>``: another thread ran on the loop's CPU;
- ``wake-up``: the loop was woken (its timer, or a state) and ran only later, with nothing
  traced in between: the vCPU was not running, or a halted vCPU took that long to resume;
- ``idle``: the CPU idled beyond the loop's designed sleep (the period minus its spin):
  the loop waited for something on another CPU (the GIL, a futex);

and, none of them over 200 us, ``loop``: the loop thread was running as far as this guest
can see: a long tick, or (in a VM) the host not running the vCPU, which no guest trace shows
(its spin makes the loop's own running time uninformative).

The trace settings are restored afterwards.

Run (as root): .venv/bin/python bench/trace_late.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import yaml
from rclpy.serialization import deserialize_message

from cdpr_msgs.msg import WinchSetpoint
from cdpr_ros_common import topics
from cdpr_tools.bag import BagReader

sys.path.insert(0, str(Path(__file__).resolve().parent))
from loop import PARAMS, run_candidate  # bench/ is not a package

EVENTS = (
    "sched/sched_switch", "sched/sched_wakeup", "irq/irq_handler_entry", "irq/irq_handler_exit",
    "irq/softirq_entry", "irq/softirq_exit", "irq_vectors/local_timer_entry",
    "irq_vectors/local_timer_exit",
)  # fmt: skip
LOOP_COMM = (
    "cdpr_force_loop"  # the loop thread's kernel name (cdpr_ros_common.realtime.name_thread)
)
SLOW_S = 200e-6
_LINE = re.compile(r"^\s*(.+?)-(\d+)\s+\[\d+\]\s+\S+\s+([\d.]+): (\w+): (.*)$")


def tracefs() -> Path:
    for d in (Path("/sys/kernel/tracing"), Path("/sys/kernel/debug/tracing")):
        if (d / "trace").exists():
            return d
    raise SystemExit("no tracefs (mount -t tracefs nodev /sys/kernel/tracing, as root)")


class Trace:
    """ftrace on one CPU; the previous settings come back on exit."""

    def __init__(self, cpu: int, buffer_kb: int = 262144) -> None:
        self.d, self.cpu, self.buffer_kb = tracefs(), cpu, buffer_kb
        self.saved: dict[str, str] = {}

    def _set(self, name: str, value: str) -> None:
        path = self.d / name
        self.saved.setdefault(name, path.read_text().split("[")[-1].split("]")[0].strip()
                              if name == "trace_clock" else path.read_text().strip())  # fmt: skip
        path.write_text(value)

    def __enter__(self) -> Trace:
        try:
            self._set("tracing_on", "0")
        except PermissionError as err:
            raise SystemExit(f"tracefs not writable ({err}): run as root") from err
        (self.d / "trace").write_text("")
        self._set("current_tracer", "nop")
        self._set("tracing_cpumask", f"{1 << self.cpu:x}")
        self._set(f"per_cpu/cpu{self.cpu}/buffer_size_kb", str(self.buffer_kb))
        self._set("trace_clock", "mono")  # the clock of time.monotonic
        for e in EVENTS:
            self._set(f"events/{e}/enable", "1")
        (self.d / "tracing_on").write_text("1")
        return self

    def stop(self) -> str:
        (self.d / "tracing_on").write_text("0")
        return (self.d / f"per_cpu/cpu{self.cpu}/trace").read_text()

    def __exit__(self, *exc: object) -> None:
        (self.d / "tracing_on").write_text("0")
        (self.d / "trace").write_text("")
        for name, value in reversed(self.saved.items()):
            if name != "tracing_cpumask" or value:
                (self.d / name).write_text(value)


def parse(text: str) -> tuple[list[tuple[float, float, str]], list[tuple[float, float]]]:
    """Intervals (start, end, what) on the CPU [monotonic s] and the loop's wake-up gaps
    (woken, running): 'handler <name>', 'task <comm>', 'loop' or 'idle'."""
    busy: list[tuple[float, float, str]] = []
    wakes: list[tuple[float, float]] = []
    open_h: dict[str, tuple[float, str]] = {}
    run: tuple[float, str] | None = None
    woken: float | None = None
    for line in text.splitlines():
        m = _LINE.match(line)
        if not m:
            continue
        t, event, rest = float(m.group(3)), m.group(4), m.group(5)
        if event.endswith("_entry"):
            kind = event[: -len("_entry")]
            name = kind if kind == "local_timer" else rest.split(" ", 1)[-1]
            open_h[kind] = (t, name.removeprefix("name=").strip("[]").removeprefix("action="))
        elif event.endswith("_exit") and event[: -len("_exit")] in open_h:
            t0, name = open_h.pop(event[: -len("_exit")])
            busy.append((t0, t, f"handler {name}"))
        elif event == "sched_wakeup" and f"comm={LOOP_COMM} " in rest:
            woken = t
        elif event == "sched_switch":
            prev, nxt = rest.split(" ==> ")
            if run is not None:
                busy.append((run[0], t, run[1]))
            comm = nxt.split("next_comm=", 1)[1].split(" next_pid=")[0]
            who = "loop" if comm == LOOP_COMM else "idle" if comm.startswith("swapper") else comm
            run = (t, who if who in ("loop", "idle") else f"task {who}")
            if who == "loop" and woken is not None:
                wakes.append((woken, t))
                woken = None
            elif LOOP_COMM in prev and "prev_state=R" in prev:
                woken = t  # preempted while runnable: waits as if woken now
    return busy, wakes


def late_windows(bag: Path, period: float, offset_ns: int) -> list[tuple[float, float]]:
    """(previous cycle, late cycle) publish times [monotonic s] of the bag's late periods."""
    reader = BagReader(bag)
    stamps = []
    for m in reader.messages([topics.SETPOINT.name]):
        sp = deserialize_message(m.data, WinchSetpoint)
        if sp.state_stamp.sec or sp.state_stamp.nanosec:
            stamps.append(sp.header.stamp.sec * 10**9 + sp.header.stamp.nanosec)
    reader.close()
    s = (np.sort(np.array(stamps, dtype=np.int64)) - offset_ns) * 1e-9
    late = np.flatnonzero(np.diff(s) > 1.5 * period)
    return [(s[i], s[i + 1]) for i in late]


def blame(window: tuple[float, float], busy: list, wakes: list, sleep: float) -> str:
    """The largest cause of one late window (module docstring). ``sleep``: how long the
    loop sleeps in each period by design (the period minus its spin) [s]."""
    a, b = window
    total: Counter[str] = Counter()
    for t0, t1, what in busy:
        if t1 > a and t0 < b:
            total[what] += min(t1, b) - max(t0, a)
    explained = sum(v for k, v in total.items() if k.startswith(("handler", "task")))
    gap = sum(max(min(w1, b) - max(w0, a), 0.0) for w0, w1 in wakes)
    # the part of the loop's wake-up gaps that no handler or task explains
    total["wake-up"] = max(gap - explained, 0.0)
    # the loop spins most of each period: its own running time says nothing; idle beyond
    # its sleep and its wake-up gaps is a wait on another CPU (the GIL, a futex)
    total.pop("loop", None)
    total["idle"] = total.get("idle", 0.0) - sleep - total["wake-up"]
    what, span = max(total.items(), key=lambda kv: kv[1])
    return what if span > SLOW_S else "loop"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="motion time [s]")
    args = ap.parse_args()
    ros = yaml.safe_load(PARAMS.read_text())["cdpr_force_node"]["ros__parameters"]
    cpu, period = ros["loop_cpu_affinity"][0], 1.0 / ros["control_rate"]
    # wall clock (setpoint stamps) minus the trace's monotonic clock
    offset_ns = min((time.time_ns() - time.monotonic_ns()) for _ in range(5))
    with tempfile.TemporaryDirectory() as tmp, Trace(cpu) as trace:
        steal0 = _steal(cpu)
        r = run_candidate("thread/pinned", args.seconds, Path(tmp))
        text = trace.stop()
        steal = _steal(cpu) - steal0
        bag = next(Path(tmp).glob("*.mcap"))
        windows = late_windows(bag, period, offset_ns)
    busy, wakes = parse(text)
    sleep = period - (ros["busy_wait_span"] if ros["busy_wait"] else 0.0)
    causes = Counter(blame(w, busy, wakes, sleep) for w in windows)
    print(
        f"{args.seconds:g} s on CPU {cpu}: {r['setpoints']} cycles, {len(windows)} late "
        f"({r['late_pct']:.3f} %); steal on CPU {cpu}: {steal * 10:.0f} ms (/proc/stat)"
    )
    print("late periods by cause: " + ", ".join(f"{k} {v}" for k, v in causes.most_common()))
    first, last = (windows[0][0], windows[-1][1]) if windows else (0.0, 0.0)
    spans = Counter(
        what
        for t0, t1, what in busy
        if what not in ("loop", "idle") and t1 - t0 > SLOW_S and first <= t0 <= last
    )
    listed = ", ".join(f"{k} {v}" for k, v in spans.most_common(8)) or "none"
    print(f"other intervals > 200 us there, first to last late period: {listed}")
    gaps = np.array([w1 - w0 for w0, w1 in wakes] or [0.0]) * 1e6
    print(
        "loop wake-up to running, p50/p99/p99.9/max us: "
        + " / ".join(f"{v:.0f}" for v in np.percentile(gaps, [50, 99, 99.9, 100]))
    )


def _steal(cpu: int) -> int:
    """The CPU's steal time so far [1/100 s] (/proc/stat)."""
    for line in Path("/proc/stat").read_text().splitlines():
        if line.startswith(f"cpu{cpu} "):
            return int(line.split()[8])
    return 0


if __name__ == "__main__":
    main()
