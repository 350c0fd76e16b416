"""The shipped params YAML files are valid for their nodes, and docs/parameters.md documents
every parameter of the spec tables (the one source of the declarations)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

pytest.importorskip("cdpr_msgs")

from cdpr_core.robot import load_robot, resolve_robot_file
from cdpr_force_node.node import check_values
from cdpr_force_node.params import FORCE_PARAMS, robot_defaults
from cdpr_ros_common.ros_params import markdown_table
from cdpr_sim_node.node import PARAMS as SIM_PARAMS
from cdpr_sim_node.node import check_params
from cdpr_viz_node.node import VIZ_PARAMS

ROOT = Path(__file__).resolve().parent.parent
PARAM_FILES = sorted((ROOT / "config" / "params").glob("*.yaml"))


@pytest.mark.parametrize("path", PARAM_FILES, ids=lambda p: p.name)
def test_params_file_is_valid_for_both_nodes(path: Path) -> None:
    data = yaml.safe_load(path.read_text())
    assert set(data) <= {
        "cdpr_force_node", "cdpr_sim_node", "cdpr_recorder", "cdpr_viz_node", "/**"
    }  # fmt: skip
    force = data["cdpr_force_node"]["ros__parameters"]
    sim = data["cdpr_sim_node"]["ros__parameters"]
    specs = {s.name: s for s in FORCE_PARAMS()}
    assert set(force) <= set(specs), set(force) - set(specs)
    assert set(sim) <= {s.name for s in SIM_PARAMS}, set(sim) - {s.name for s in SIM_PARAMS}
    robot = load_robot(resolve_robot_file(force["robot_file"]))
    assert sim["robot_file"] == force["robot_file"]
    values = {s.name: s.default for s in specs.values()} | robot_defaults(robot) | force
    assert check_values(values, robot, specs) is None
    assert check_params(sim, robot) is None
    viz = data.get("cdpr_viz_node", {}).get("ros__parameters", {})
    assert set(viz) <= {s.name for s in VIZ_PARAMS}, set(viz) - {s.name for s in VIZ_PARAMS}
    for name in ("robot_file", "goal_pose", "f_min", "f_max"):  # draws what the force node does
        assert viz.get(name, force.get(name)) == force.get(name), name


def test_parameters_doc_documents_every_parameter_as_declared() -> None:
    """Each parameter's row in docs/parameters.md is the one its spec makes (type, default,
    unit, range, description): a changed description or range cannot leave the doc behind."""
    doc = (ROOT / "docs" / "parameters.md").read_text().splitlines()
    for specs in (FORCE_PARAMS(), SIM_PARAMS, VIZ_PARAMS):
        for spec, row in zip(specs, markdown_table(specs).splitlines()[2:], strict=True):
            assert row in doc, f"docs/parameters.md row of {spec.name} differs from: {row}"


def test_a_bad_params_file_is_caught() -> None:
    robot = load_robot(resolve_robot_file("paper_r2_frame"))
    specs = {s.name: s for s in FORCE_PARAMS()}
    values = {s.name: s.default for s in specs.values()} | robot_defaults(robot)
    assert "f_min" in check_values(values | {"f_min": 200.0}, robot, specs)
    assert "goal_pose" in check_values(values | {"goal_pose": [0.1]}, robot, specs)
    assert "break_cable" in check_params({"break_cable": 9}, robot)
