"""The param tool's ``load`` verb against a node in this process (its own DDS domain)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

import yaml  # noqa: E402
from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402

from cdpr_tools.param_tool import ParamClient, node_section  # noqa: E402

pytestmark = pytest.mark.ros


def test_node_section_prefers_the_node_over_the_wildcard() -> None:
    doc = {
        "/**": {"ros__parameters": {"a": 1, "b": 2}},
        "/target": {"ros__parameters": {"b": 3}},
        "other": {"ros__parameters": {"c": 4}},
    }
    assert node_section(doc, "/target") == {"a": 1, "b": 3}
    with pytest.raises(ValueError, match="no section for /nobody"):
        node_section({"other": {"ros__parameters": {}}}, "/nobody")
    with pytest.raises(ValueError, match="ros__parameters"):
        node_section({"target": {"gain": 1}}, "target")


@pytest.fixture
def target(ros_domain: int) -> Iterator[tuple[Node, Node]]:
    """A node with a double, a double array and a read-only string, spun in a thread, and
    the tool's node in a second context."""
    ctx, tool_ctx = rclpy.Context(), rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    rclpy.init(context=tool_ctx, domain_id=ros_domain)
    node = Node("load_target", context=ctx)
    node.declare_parameter("gain", 1.5)
    node.declare_parameter("goal", [0.1, 0.2])
    node.declare_parameter("mode", "a", ParameterDescriptor(read_only=True))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    tool = Node("load_tool", context=tool_ctx, start_parameter_services=False)
    try:
        yield node, tool
    finally:
        executor.shutdown()
        spinner.join(2.0)
        node.destroy_node()
        tool.destroy_node()
        rclpy.try_shutdown(context=ctx)
        rclpy.try_shutdown(context=tool_ctx)


def test_load_sets_a_params_file_and_reports_refusals(target, tmp_path: Path) -> None:
    node, tool = target
    client = ParamClient(tool, "/load_target", timeout=10.0)
    # dump's format; whole numbers for doubles; the read-only one unchanged: not sent
    path = tmp_path / "p.yaml"
    path.write_text(
        yaml.safe_dump(
            {"load_target": {"ros__parameters": {"gain": 3, "goal": [1, 0.5], "mode": "a"}}}
        )
    )
    done, refused = client.load(node_section(yaml.safe_load(path.read_text()), "/load_target"))
    assert (sorted(done), refused) == (["gain", "goal"], {})
    assert node.get_parameter("gain").value == 3.0
    assert list(node.get_parameter("goal").value) == [1.0, 0.5]
    # the same again: nothing to send; a read-only change: refused with rclpy's reason
    assert client.load({"gain": 3.0, "goal": [1.0, 0.5]}) == ([], {})
    done, refused = client.load({"mode": "b", "gain": 4.0})
    assert done == ["gain"] and set(refused) == {"mode"} and "read-only" in refused["mode"]
    assert node.get_parameter("mode").value == "a"
