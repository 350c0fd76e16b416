"""bench/late_causes.py's classification against a synthetic timeline with one late period
of each cause, built by hand."""

from __future__ import annotations

import importlib.util

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("cdpr_msgs")

from cdpr_tools.procs import ROOT

P = 500_000  # ns


def _module():
    spec = importlib.util.spec_from_file_location("late_causes", ROOT / "bench" / "late_causes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _timeline():
    """Ticks 30 us long, each followed by a wait to the next deadline; four cycles are made
    late on purpose: a long tick, a wait the OS returns late, a GIL wait after a wait that
    returned in time, and a late cycle with neither (a slow wake-up back into the tick)."""
    waits, ticks, t = [], [], 0
    late = {3: "tick", 7: "OS", 11: "GIL", 15: "other"}
    for i in range(20):
        ticks.append(t)
        cause = late.get(i)
        call = t + (800_000 if cause == "tick" else 30_000)
        deadline = max(t + P, call + 10_000)
        woke = deadline + (400_000 if cause == "OS" else 1_000)
        back = woke + (400_000 if cause == "GIL" else 2_000)
        waits.append((call, back, woke, deadline, False))
        t = back + (400_000 if cause == "other" else 5_000)
    return waits, ticks, late


def test_each_late_period_gets_its_cause():
    waits, ticks, late = _timeline()
    r = _module().classify(waits, ticks, period_ns=P)
    assert r["late"] == 4 and r["ticks"] == 20
    assert r["causes"] == {c: list(late.values()).count(c) for c in ("tick", "OS", "GIL", "other")}
    assert r["gil_slow"] == 1 and r["os_slow"] == 1
    assert r["gil_us"][3] == pytest.approx(400.0) and r["os_us"][3] == pytest.approx(400.0)
