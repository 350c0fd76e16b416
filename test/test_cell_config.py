"""The ros2_control controller files: generated from the robots' winch joints, committed
copies up to date, and a robot without winches refused with exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from cdpr_tools import cell_config

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = sorted((ROOT / "config/ros2_control").glob("*_controllers.yaml"))


def test_committed_files_exist() -> None:
    names = {p.name for p in COMMITTED}
    assert {"paper_r2_frame_controllers.yaml", "ipanema1_controllers.yaml"} <= names


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_committed_file_is_current_and_names_the_robot_joints(path: Path, tmp_path: Path) -> None:
    robot = path.name.removesuffix("_controllers.yaml")
    out = tmp_path / "c.yaml"
    assert cell_config.main([robot, "-o", str(out)]) == 0
    assert out.read_text() == path.read_text(), f"regenerate {path.name}"
    # Independent of the loader: the joint names as written in the robot YAML.
    raw = yaml.safe_load((ROOT / "config/robots" / f"{robot}.yaml").read_text())["winches"]
    joints = [c["joint"] for c in (raw["cables"] if isinstance(raw, dict) else raw)]
    doc = yaml.safe_load(path.read_text())
    assert doc["joint_state_broadcaster"]["ros__parameters"]["joints"] == joints
    ctrl = doc["winch_effort_controller"]["ros__parameters"]
    assert ctrl == {"joints": joints, "interface_name": "effort"}
    types = doc["controller_manager"]["ros__parameters"]
    assert types["winch_effort_controller"]["type"].startswith("forward_command_controller/")


def test_robot_without_winches_exits_2(tmp_path: Path, capsys) -> None:
    src = yaml.safe_load((ROOT / "config/robots/paper_planar_4.yaml").read_text())
    src.pop("winches")
    robot = tmp_path / "bare.yaml"
    robot.write_text(yaml.safe_dump(src))
    assert cell_config.main([str(robot)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "winches" in err[0]
