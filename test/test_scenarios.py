"""Shortened versions of the paper's experiments (Boumann & Bruckmann 2020, section 4).

Each test runs the real scenario files through the DDS-free runner (simulator dynamics +
the force node's distribution) and checks the paper's *qualitative* claims against the
simulation outcome, not hard-coded numbers. Full runs: docs/results.md.
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cdpr_core.errors import ConfigError
from cdpr_tools.scenario import main, r1_claims, run_sweep, run_timing
from cdpr_tools.scenario.config import load_scenario, scenario_from_dict
from cdpr_tools.scenario.metrics import summarize
from cdpr_tools.scenario.run import run_scenario
from cdpr_tools.scenario.workspace import scenario_workspaces

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


def _load(name: str, **changes: object):
    return replace(load_scenario(SCENARIOS / f"{name}.yaml"), **changes)


@pytest.fixture(scope="module")
def r1_sweep() -> list[dict]:
    sc = _load("r1_rescue", duration=1.8)
    _, rows = run_sweep(sc, [4.0, 10.0, 25.0, 100.0])
    return rows


def test_every_shipped_scenario_loads() -> None:
    files = sorted(SCENARIOS.glob("*.yaml"))
    assert files
    assert main(["check", *map(str, files)]) == 0


def test_r1_overshoot_falls_as_p_rises(r1_sweep: list[dict]) -> None:
    assert r1_claims(r1_sweep)["overshoot_falls"]


def test_r1_t_end_falls_from_p4_to_p10_and_flattens_from_p25(r1_sweep: list[dict]) -> None:
    claims = r1_claims(r1_sweep)
    assert all(np.isfinite(r["t_end_s"]) for r in r1_sweep)  # every run reaches the goal
    assert claims["t_end_4_to_10"] > 0.1  # paper: > 0.2 (see docs/results.md)
    assert claims["t_end_flat_from_25"] < 0.1  # "barely noticeable" for p >= 25


def test_r1_forces_stay_in_bounds_and_switch_nc_then_puncture(r1_sweep: list[dict]) -> None:
    for r in r1_sweep:
        assert r["bounds"]["within_bounds"] and r["bounds"]["broken_cables_zero"]
        methods = [ph["method"] for ph in r["phases"]]
        assert "nearest_corner" in methods
        assert methods[-1] == "puncture"  # ends inside the WFW on a feasible solution


def test_r2_rescue_switches_reach_limits_and_stop_at_goal() -> None:
    sc = _load("r2_rescue", duration=1.6)
    s = summarize(run_scenario(sc))
    methods = [ph["method"] for ph in s["phases"]]
    assert set(methods) == {"puncture", "nearest_corner"}
    assert all(a != b for a, b in itertools.pairwise(methods))  # alternate
    assert methods[-1] == "puncture"
    last_nc = max(ph["t_end"] for ph in s["phases"] if ph["method"] == "nearest_corner")
    assert last_nc < s["t_end_s"]  # back in the WFW before it settles at the goal
    b = s["bounds"]
    assert b["within_bounds"] and b["broken_cables_zero"]
    assert b["f_max_N"] > 0.95 * sc.robot.f_max.max()  # limits reached, never exceeded
    assert b["f_min_reached"]


def test_slack_qp_switches_are_smoother_than_nearest_corner() -> None:
    nc = summarize(run_scenario(_load("r2_rescue", duration=0.3)))
    qp = summarize(run_scenario(_load("r2_rescue_qp", duration=0.3)))
    assert qp["bounds"]["within_bounds"]
    assert {ph["method"] for ph in qp["phases"]} == {"puncture", "slack_qp"}
    jump = max(s["force_jump_N"] for s in nc["switches"])
    assert max(s["force_jump_N"] for s in qp["switches"]) < jump
    assert qp["residual_rms"] <= nc["residual_rms"]  # QP minimises the wrench error


def test_r0_reading_keeps_forces_bounded() -> None:
    s = summarize(run_scenario(_load("r1_before_r0", duration=0.5)))
    assert s["bounds"]["within_bounds"]
    assert s["status"] == "ok"


def test_spatial_rescue_after_losing_one_cable_reaches_goal() -> None:
    s = summarize(run_scenario(_load("ipanema1_rescue", duration=2.0)))
    assert s["bounds"]["within_bounds"]
    assert np.isfinite(s["t_end_s"])
    assert "nearest_corner" in {ph["method"] for ph in s["phases"]}


@pytest.mark.parametrize("name", ["r1_rescue", "r2_rescue"])
def test_static_workspace_shrinks_start_outside_goal_inside(name: str) -> None:
    sc = _load(name)
    before, after = scenario_workspaces(sc, grid=(11, 11), with_lp=True)
    assert np.array_equal(before.feasible, before.lp)  # puncture covers the exact (LP) set
    assert np.array_equal(after.feasible, after.lp)
    assert after.feasible.sum() < before.feasible.sum()

    def at(m, pose):
        return m.lp[np.argmin(abs(m.ys - pose[1])), np.argmin(abs(m.xs - pose[0]))]

    assert not at(after, sc.start) and at(after, sc.goal)


def test_timing_reports_both_phases() -> None:
    _, best, stats = run_timing(_load("r1_rescue", duration=0.3, p=8.0), repeats=1)
    assert {"puncture", "nearest_corner"} <= set(stats["phases"])
    assert np.all(best[5:] > 0)


def test_runner_is_deterministic() -> None:
    sc = _load("r2_rescue", duration=0.2)
    a, b = run_scenario(sc), run_scenario(sc)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.forces, b.forces)


def test_forces_are_applied_one_step_later() -> None:
    res = run_scenario(_load("r1_rescue", duration=0.05))
    np.testing.assert_array_equal(res.applied[1:-1], res.forces[:-2])
    np.testing.assert_array_equal(res.applied[0], np.where(res.intact[0], 5.0, 0.0))


_BASE = {"robot": str(SCENARIOS / "r1_rescue.yaml").replace("scenarios/r1_rescue.yaml",
         "robots/paper_r1_frame.yaml"), "start": [0.35, 0.5], "goal": [0.65, 0.5]}  # fmt: skip


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"speed": 3}, "speed"),
        ({"goal": [0.1, 0.2, 0.3]}, "goal"),
        ({"start": {"pose": [0.1]}}, "start.pose"),
        ({"start": {"pos": [0.1, 0.2]}}, "start.pos"),
        ({"robot": "config/robots/nope.yaml"}, "robot"),
        ({"robot": None}, "robot"),
        ({"break": {"time": 0.0, "cable": 7}}, "break.cable"),
        ({"method": "magic"}, "method"),
        ({"gains": {"zeta": 1.0, "kp": 2.0}}, "gains.kp"),
        ({"p": -1}, "p"),
    ],
)
def test_bad_scenario_names_the_key(change: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        scenario_from_dict(_BASE | change)


def test_cli_help_and_bad_file_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: ../robots/paper_r1_frame.yaml\nstart: [0, 0]\ngoal: [1, 1]\nfoo: 1\n")
    assert main(["check", str(bad)]) == 2
    assert "foo" in capsys.readouterr().err
