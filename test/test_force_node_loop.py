"""The force node's main() in this process: a control loop thread that dies takes the node
down with exit code 1 (it must not idle on without setpoints), an external shutdown ends it
with 0."""

from __future__ import annotations

import os
import sys
import threading

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("cdpr_msgs")

import rclpy

import cdpr_force_node.node as force_node
from cdpr_tools.procs import ROOT

ALL = list(range(os.cpu_count() or 1))
# the rescue YAML's thread loop, without real-time rights or pinning (it runs inside pytest)
ARGS = [
    "test", "--ros-args", "--params-file", str(ROOT / "config/params/paper_r2_rescue.yaml"),
    "-p", "fifo_priority:=0", "-p", "middleware_fifo_priority:=0", "-p", "busy_wait:=false",
    "-p", f"cpu_affinity:={ALL}", "-p", f"loop_cpu_affinity:={ALL}",
]  # fmt: skip


def _main_with_watchdog(seconds: float, extra: list[str] | None = None) -> tuple[int, bool]:
    """force_node.main(ARGS + extra); after ``seconds`` a watchdog shuts rclpy down. Returns the
    exit code and whether the watchdog had to."""
    fired = threading.Event()

    def watchdog() -> None:
        if not done.wait(seconds):
            fired.set()
            rclpy.try_shutdown()

    done = threading.Event()
    switch = sys.getswitchinterval()  # the node lowers it for its loop thread
    threading.Thread(target=watchdog, daemon=True).start()
    try:
        code = force_node.main([*ARGS, *(extra or [])])
    finally:
        done.set()
        sys.setswitchinterval(switch)
    return code, fired.is_set()


@pytest.mark.parametrize("executor", ["single", "events"])
def test_a_dying_loop_thread_stops_the_node_with_exit_code_1(ros_domain, monkeypatch, executor):
    ticks = [0]
    real = force_node.ForceNode.tick

    def failing_tick(self: force_node.ForceNode) -> None:
        ticks[0] += 1
        if ticks[0] == 200:
            raise RuntimeError("injected failure")
        real(self)

    monkeypatch.setattr(force_node.ForceNode, "tick", failing_tick)
    monkeypatch.setattr(threading, "excepthook", lambda args: None)  # the expected traceback
    code, watchdog = _main_with_watchdog(20.0, ["-p", f"executor:={executor}"])
    assert not watchdog, "the node went on without its control loop"
    assert code == 1
    assert ticks[0] == 200


def test_an_external_shutdown_ends_the_node_with_exit_code_0(ros_domain):
    code, watchdog = _main_with_watchdog(1.0)
    assert watchdog and code == 0
