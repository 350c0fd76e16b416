"""Recorder losses beside CPU hogs (issue #17): what history depth do the writers need?

For each --depths D, runs sim_node, force_node and the recorder (the r = 2 rescue, 2 kHz
setpoints and effort arrays, 1 kHz states) beside --hogs CPU-bound processes
(``while True: pass``) for --seconds of motion, with the writers' history of the three
streams set to D (topics.py's STREAM_QOS and FAST_STREAM_QOS, patched in the node processes
only; 0: topics.py's own 500 / 2000), and prints the recorder's ``cdpr_loss`` record: the
setpoints and states missing between consecutive counters, the effort arrays missing
against the setpoint cycles recorded. --recorder-fifo sets the recorder's SCHED_FIFO
priority (its ``fifo_priority`` parameter; -1: the params file's).

A writer's history is the time a reliable reader may be away (its whole process not run by
the OS) before the writer overwrites what the reader has not acknowledged; while only the
recorder's executor lags, its own reader history (SUBSCRIBER_DEPTH, 2.5 s) holds the
backlog. The smallest D that loses nothing at a load says how long the recorder's stalls
are there; topics.py's depths should be well above it.

Run: .venv/bin/python bench/bag_load.py [--hogs 2] [--seconds 5] [--depths 20 100 0]
     [--recorder-fifo -1] [--repeat 1] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message

from cdpr_ros_common import topics
from cdpr_tools import procs
from cdpr_tools.bag import BagReader
from cdpr_tools.procs import ROOT, NodeProcess, free_domain_id

PARAMS = ROOT / "config/params/paper_r2_rescue.yaml"
# The node processes with the writers' depths of this run (argv: depth, module, args...).
_WRAPPER = """
import importlib, sys
from cdpr_ros_common import topics
depth = int(sys.argv.pop(1))
if depth > 0:
    topics.STREAM_QOS.depth = depth
    topics.FAST_STREAM_QOS.depth = depth
module = sys.argv.pop(1)
sys.argv[0] = module
sys.exit(importlib.import_module(module).main())
"""
_MODULES = {"sim_node": "cdpr_sim_node.node", "force_node": "cdpr_force_node.node"}


def start_hogs(n: int) -> list[subprocess.Popen[bytes]]:
    """``n`` CPU-bound processes (kill them with :func:`stop_hogs`)."""
    return [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
        for _ in range(n)
    ]


def stop_hogs(hogs: list[subprocess.Popen[bytes]]) -> None:
    for h in hogs:
        h.kill()
        h.wait(5)


class _DepthNode(NodeProcess):
    """A node process whose writers have history ``depth`` (0: topics.py's)."""

    def __init__(self, name: str, depth: int, args: list[str], domain: int, logs: Path):
        saved = procs.executable
        procs.executable = lambda n: [sys.executable, "-c", _WRAPPER, str(depth), _MODULES[n]]
        try:
            super().__init__(name, args, domain, logs)
        finally:
            procs.executable = saved


def dropped_setpoints(bag: Path) -> int:
    """The force node's ``dropped_setpoints`` (its publisher thread's full ring) at the end."""
    last = 0
    with BagReader(bag) as r:
        for m in r.messages([topics.DIAGNOSTICS.name]):
            for status in deserialize_message(m.data, DiagnosticArray).status:
                for kv in status.values:
                    if kv.key == "dropped_setpoints":
                        last = max(last, int(kv.value))
    return last


def run_once(depth: int, seconds: float, recorder_fifo: int, out: Path) -> dict[str, str]:
    """One recording at writers' depth ``depth``; returns the cdpr_loss record (+ notes)."""
    domain = free_domain_id()
    bag = out / f"load_d{depth}_{time.time_ns()}.mcap"
    logs = out / bag.stem
    base = ["--ros-args", "--params-file", str(PARAMS)]
    rec_args = ["-o", str(bag), *base]
    if recorder_fifo >= 0:
        rec_args += ["-p", f"fifo_priority:={recorder_fifo}"]
    force = _DepthNode("force_node", depth, base, domain, logs)
    rec = NodeProcess("recorder", rec_args, domain, logs)
    sim_args = [*base, "-p", f"max_duration:={seconds}"]
    sim = _DepthNode("sim_node", depth, sim_args, domain, logs)
    try:
        code = sim.wait(seconds + 120.0)
    finally:
        for p in (sim, force, rec):
            p.stop()
    if code != 0 or not bag.exists():
        raise RuntimeError(f"sim exit {code}; logs in {logs}")
    with BagReader(bag) as r:
        loss = dict(r.metadata.get("cdpr_loss", {}))
    loss["dropped_setpoints"] = str(dropped_setpoints(bag))
    return loss


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hogs", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=5.0, help="motion time per run [s]")
    ap.add_argument("--depths", type=int, nargs="+", default=[20, 100, 0])
    ap.add_argument("--recorder-fifo", type=int, default=-1, metavar="PRIO")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--keep", type=Path, help="keep bags and logs in DIR")
    args = ap.parse_args()
    out = args.keep or Path(tempfile.mkdtemp(prefix="bag_load_"))
    out.mkdir(parents=True, exist_ok=True)
    short = {
        topics.SETPOINT.name: "setpoints",
        topics.STATE.name: "states",
        topics.EFFORT_COMMANDS.name: "effort",
    }
    print(f"{args.hogs} hogs, {args.seconds:g} s motion, recorder fifo {args.recorder_fifo}")
    hogs = start_hogs(args.hogs)
    bad = 0
    try:
        for depth in [d for d in args.depths for _ in range(args.repeat)]:
            load = os.getloadavg()[0]
            try:
                loss = run_once(depth, args.seconds, args.recorder_fifo, out)
            except RuntimeError as err:
                print(f"depth {depth or 'topics.py'}: FAILED: {err}", flush=True)
                bad += 1
                continue
            parts = [f"{short[k]}: {v}" for k, v in loss.items() if k in short]
            lost = any(" missing 0 " not in v for k, v in loss.items() if k in short)
            bad += lost
            print(
                f"depth {depth or 'topics.py'} (load {load:.1f}): {'; '.join(parts)}; "
                f"force node ring dropped {loss['dropped_setpoints']}",
                flush=True,
            )
    finally:
        stop_hogs(hogs)
    print(f"bag_load: {bad} runs lost something or failed; files in {out}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
