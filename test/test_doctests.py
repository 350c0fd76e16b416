"""The >>> examples in the maths modules' docstrings are true."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "cdpr_core.geometry",
    "cdpr_core.solution_space",
    "cdpr_core.nearest_corner",
    "cdpr_core.distribution",
    "cdpr_core.wrench",
    "cdpr_core.dynamics",  # moved from cdpr_sim_node: its 11 examples were never run
    "cdpr_core.robot",
    "cdpr_core.forward_kinematics",
    "cdpr_core.break_detector",
    "cdpr_core.compiled",
    "cdpr_core.controller",
    "cdpr_ros_common.conditions",
    "cdpr_force_node.health",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    if name == "cdpr_core.compiled" and importlib.import_module(name).load()[0] is None:
        pytest.skip("compiled kernel not built")
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
    assert result.attempted > 0 or name.endswith("wrench")
