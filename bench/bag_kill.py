"""Kill benchmark of the recorder (issue #17): how much does a ``kill -9`` lose?

Runs sim_node and force_node (the r = 2 rescue, then holding, 3 x 2 kHz streams) as
processes, and --runs times starts the recorder, waits until it logs "recording", waits a
random 0..--max-wait s, SIGKILLs it, recovers the file with ``bagrecover``'s
:func:`cdpr_tools.bag.recover` and measures how far before the kill the recovered data ends
(kill wall time minus the last recovered log time). Goal: <= 0.3 s in every run, never an
empty file (a kill right after "recording" included: the random wait starts at 0).
``--hogs N`` runs N CPU-bound processes (``while True: pass``) beside the nodes, as the
issue's load test does. A run whose recorder does not log "recording" within --start-timeout
counts as failed (its log tail is printed) and the next run starts.

Run: .venv/bin/python bench/bag_kill.py [--runs 20] [--max-wait 4] [--hogs 2] [--fsync]
     [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cdpr_tools.bag import BagReader, recover
from cdpr_tools.procs import ROOT, NodeProcess, free_domain_id

PARAMS = ROOT / "config/params/paper_r2_rescue.yaml"


def _wait_for(proc: NodeProcess, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in proc.log():
        if not proc.running() or time.monotonic() > deadline:
            raise RuntimeError(f"{proc.name}: no {text!r}; log {proc.log_path}")
        time.sleep(0.005)


def one_run(
    k: int, domain: int, out: Path, max_wait: float, extra: list[str], start_timeout: float
) -> dict:
    """Start, kill and recover one recording; returns its figures."""
    bag = out / f"kill_{k:02d}.mcap"
    rec = NodeProcess(
        "recorder",
        ["-o", str(bag), "--discovery-wait", "0.5", *extra, "--ros-args", "--params-file",
         str(PARAMS)],
        domain,
        out / f"logs_{k:02d}",
    )  # fmt: skip
    t0 = time.monotonic()
    try:
        _wait_for(rec, "recording\n", start_timeout)
        t_start = time.monotonic() - t0
        time.sleep(random.uniform(0.0, max_wait))
        t_kill = time.time_ns()
        os.killpg(rec.proc.pid, signal.SIGKILL)
        rec.proc.wait(5)
    finally:
        rec.stop()
    size = bag.stat().st_size
    fixed = out / f"kill_{k:02d}_recovered.mcap"
    report = recover(bag, fixed)
    with BagReader(fixed) as r:
        end = r.end_time_ns
        n = r.message_count
        has_run = "cdpr_run" in r.metadata
    lag = (t_kill - end) / 1e9 if n else float("inf")
    return {
        "size": size,
        "messages": n,
        "lag_s": lag,
        "cdpr_run": has_run,
        "report": report,
        "start_s": t_start,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--max-wait", type=float, default=4.0, metavar="SEC")
    ap.add_argument("--fsync", action="store_true", help="record with --fsync")
    ap.add_argument("--hogs", type=int, default=0, help="CPU-bound processes beside the nodes")
    ap.add_argument("--start-timeout", type=float, default=60.0, metavar="SEC")
    ap.add_argument("--keep", type=Path, help="keep bags and logs in DIR")
    args = ap.parse_args()
    out = args.keep or Path(tempfile.mkdtemp(prefix="bag_kill_"))
    out.mkdir(parents=True, exist_ok=True)
    domain = free_domain_id()
    hogs = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
        for _ in range(args.hogs)
    ]
    base = ["--ros-args", "--params-file", str(PARAMS)]
    force = NodeProcess("force_node", base, domain, out)
    time.sleep(1.0)
    sim = NodeProcess("sim_node", [*base, "-p", "max_duration:=100000.0"], domain, out)
    lags: list[float] = []
    failed = 0
    try:
        time.sleep(3.0)
        for k in range(args.runs):
            extra = ["--fsync"] if args.fsync else []
            try:
                r = one_run(k, domain, out, args.max_wait, extra, args.start_timeout)
            except RuntimeError as err:
                failed += 1
                log = Path(str(err).rsplit("log ", 1)[-1])
                tail = log.read_text(errors="replace")[-1500:] if log.exists() else ""
                print(f"run {k:2d}: FAILED: {err}\n{tail}", flush=True)
                continue
            good = r["size"] > 0 and r["messages"] > 0 and r["cdpr_run"]
            failed += not good
            lags.append(r["lag_s"])
            print(
                f"run {k:2d}: started in {r['start_s']:5.1f} s, file {r['size']:9d} B, "
                f"recovered {r['messages']:6d} messages, "
                f"cdpr_run {'yes' if r['cdpr_run'] else 'NO'}, "
                f"ends {r['lag_s'] * 1e3:7.1f} ms before the kill",
                flush=True,
            )
    finally:
        sim.stop()
        force.stop()
        for h in hogs:
            h.kill()
            h.wait(5)
    ok = sum(lag <= 0.3 for lag in lags)
    if not lags:
        print(f"bag_kill: no run measured ({failed} failed); files in {out}")
        return 1
    print(
        f"bag_kill: {len(lags)} kills ({failed} failed), {args.hogs} hogs, recovered data ends "
        f"before the kill by median {statistics.median(lags) * 1e3:.1f} ms, "
        f"max {max(lags) * 1e3:.1f} ms; {ok}/{args.runs} within 0.3 s; load average "
        f"{os.getloadavg()[0]:.1f}; files in {out}"
    )
    return 0 if ok == args.runs and not failed else 1


if __name__ == "__main__":
    raise SystemExit(main())
