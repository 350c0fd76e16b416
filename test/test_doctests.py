"""The >>> examples in the maths modules' docstrings are true."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "cdpr_force_node.geometry",
    "cdpr_force_node.solution_space",
    "cdpr_force_node.nearest_corner",
    "cdpr_force_node.distribution",
    "cdpr_force_node.wrench",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
    assert result.attempted > 0 or name.endswith("wrench")
