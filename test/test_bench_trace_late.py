"""bench/trace_late.py's parsing of an ftrace text and its blame of late periods, against a
synthetic trace with one late period of each cause, built by hand."""

from __future__ import annotations

import importlib.util
import sys
import threading
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("cdpr_msgs")

from cdpr_ros_common.realtime import name_thread
from cdpr_tools.procs import ROOT

LOOP = "cdpr_force_loop"


def _module():
    sys.path.insert(0, str(ROOT / "bench"))
    spec = importlib.util.spec_from_file_location("trace_late", ROOT / "bench" / "trace_late.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _line(t: float, comm: str, event: str, rest: str) -> str:
    return f"  {comm}-{0 if comm == '<idle>' else 77}  [001] d..2. {t:.6f}: {event}: {rest}"


def _switch(t: float, prev: str, state: str, nxt: str) -> str:
    cur = "<idle>" if prev.startswith("swapper") else prev
    return _line(
        t, cur, "sched_switch",
        f"prev_comm={prev} prev_pid=1 prev_prio=59 prev_state={state} ==> "
        f"next_comm={nxt} next_pid=2 next_prio=59",
    )  # fmt: skip


def _trace() -> tuple[str, dict[str, tuple[float, float]]]:
    """A loop on its CPU; five windows of 900 us, each late for one reason."""
    lines = [_switch(0.9999, "swapper/1", "R", LOOP)]
    w = {}
    # a local-timer handler of 500 us (in a VM: the host ran something else meanwhile)
    w["handler local_timer"] = (1.0, 1.0009)
    lines += [
        _line(1.0001, LOOP, "local_timer_entry", "vector=236"),
        _line(1.0006, LOOP, "local_timer_exit", "vector=236"),
    ]
    # another thread preempts the loop for 400 us
    w["task kworker/1:2"] = (1.01, 1.0109)
    lines += [
        _switch(1.0101, LOOP, "R+", "kworker/1:2"),
        _switch(1.0105, "kworker/1:2", "S", LOOP),
    ]
    # the loop sleeps (200 us), its timer wakes it, and it runs 500 us later with nothing
    # between: the CPU idles 700 us, of which the gap is the cause, not a wait
    w["wake-up"] = (1.02, 1.0209)
    lines += [
        _switch(1.0201, LOOP, "S", "swapper/1"),
        _line(1.0203, "<idle>", "sched_wakeup", f"comm={LOOP} pid=2 prio=59 target_cpu=001"),
        _switch(1.0208, "swapper/1", "R", LOOP),
    ]
    # the loop waits 500 us for something on another CPU (the GIL), then runs at once
    w["idle"] = (1.03, 1.0309)
    lines += [
        _switch(1.0301, LOOP, "S", "swapper/1"),
        _line(1.0306, "<idle>", "sched_wakeup", f"comm={LOOP} pid=2 prio=59 target_cpu=001"),
        _switch(1.03061, "swapper/1", "R", LOOP),
    ]
    # nothing in the guest: the loop "runs" throughout
    w["loop"] = (1.04, 1.0409)
    lines += [_switch(1.05, LOOP, "S", "swapper/1"), "# a comment line", ""]
    return "\n".join(lines), w


def test_each_late_period_is_put_down_to_its_cause():
    m = _module()
    text, windows = _trace()
    busy, wakes = m.parse(text)
    assert [round(b - a, 6) for a, b in wakes] == [0.0004, 0.0005, 0.00001]
    for expected, window in windows.items():
        assert m.blame(window, busy, wakes, sleep=100e-6) == expected, expected


def test_a_short_hiccup_is_not_blamed_on_what_happened_in_it():
    m = _module()
    text = "\n".join(
        [
            _switch(0.9, "swapper/1", "R", LOOP),
            _line(1.0001, LOOP, "local_timer_entry", "vector=236"),
            _line(1.00015, LOOP, "local_timer_exit", "vector=236"),  # 50 us
        ]
    )
    busy, wakes = m.parse(text)
    assert m.blame((1.0, 1.0009), busy, wakes, sleep=100e-6) == "loop"


def test_name_thread_sets_the_kernel_name_of_the_calling_thread_only():
    got: dict[str, str] = {}

    def run() -> None:
        name_thread("cdpr_test_thread_long_name")
        tid = threading.get_native_id()
        got["comm"] = Path(f"/proc/self/task/{tid}/comm").read_text().strip()

    before = Path("/proc/self/comm").read_text()
    t = threading.Thread(target=run)
    t.start()
    t.join()
    assert got["comm"] == "cdpr_test_threa"  # the kernel keeps 15 bytes
    assert Path("/proc/self/comm").read_text() == before
