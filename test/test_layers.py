"""One-way layers, a folder per layer: a module imports only from its own layer or lower ones.

    cdpr_core (0)  <  cdpr_ros_common (1)  <  cdpr_force_node, cdpr_sim_node (2)  <  cdpr_tools (3)

Read from the source with ``ast`` (nothing is imported): every ``import``/``from`` statement,
at any depth (lazy imports in functions count too), relative ones resolved against the
module's package, and ``importlib.import_module("literal")``. The checks are also run on a
small fake tree with one violation of each kind, so a broken check cannot pass silently.
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

LAYERS = {
    "cdpr_core": 0,
    "cdpr_ros_common": 1,
    "cdpr_force_node": 2,
    "cdpr_sim_node": 2,
    "cdpr_viz_node": 2,
    "cdpr_tools": 3,
}
NODES = ("cdpr_force_node", "cdpr_sim_node", "cdpr_viz_node")

# What the ROS-free core must not import: rclpy and the rest of the client library stack, and
# every ROS interface (message/service/action) package. ament_index_python (a file lookup in
# the install prefix, no middleware) is allowed: cdpr_core.robot.resolve_robot_file tries it.
ROS_MODULES = frozenset(
    {
        "rclpy", "rcl", "rmw", "rcutils", "launch", "launch_ros", "rosbag2_py", "ros2cli",
        "message_filters", "tf2_ros", "tf2_py", "builtin_interfaces", "rcl_interfaces",
        "cdpr_msgs", "std_msgs", "std_srvs", "geometry_msgs", "diagnostic_msgs",
        "sensor_msgs", "unique_identifier_msgs", "type_description_interfaces", "service_msgs",
    }
)  # fmt: skip
ROS_PREFIXES = ("rclpy", "rcl_", "rmw_", "rosidl_", "rosbag2")
ROS_SUFFIXES = ("_msgs", "_srvs", "_actions", "_interfaces")

# Generated or foreign trees under the root, not searched for packages.
_SKIP_DIRS = {"build", "install", "log", "__pycache__"}


def is_ros(top: str) -> bool:
    return top in ROS_MODULES or top.startswith(ROS_PREFIXES) or top.endswith(ROS_SUFFIXES)


def modules(root: Path) -> Iterator[tuple[str, Path]]:
    """(dotted module name, file) of every .py file of the layer packages under ``root``."""
    for pkg in sorted(LAYERS):
        for path in sorted((root / pkg).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), path


def imports(module: str, path: Path) -> Iterator[tuple[int, str]]:
    """(line, absolute dotted name) of every module ``path`` imports."""
    is_package = path.name == "__init__.py"
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                if node.level - 1 >= len(base):
                    raise AssertionError(f"{path}:{node.lineno}: relative import above the top")
                base = base[: len(base) - (node.level - 1)]
                name = ".".join([*base, *([node.module] if node.module else [])])
            else:
                name = node.module or ""
            if node.module is None:  # from . import a, b: the names are modules or attributes
                for alias in node.names:
                    yield node.lineno, f"{name}.{alias.name}"
            else:
                yield node.lineno, name
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute | ast.Name)
            and (node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id)
            in ("import_module", "__import__")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node.lineno, node.args[0].value


@functools.cache
def _edges(root: Path) -> tuple[tuple[str, str, str], ...]:
    """(where, importing package, imported top-level name) for every import of the layers."""
    return tuple(
        (f"{path.relative_to(root)}:{line}: {name}", module.split(".")[0], name.split(".")[0])
        for module, path in modules(root)
        for line, name in imports(module, path)
    )


def upward_imports(root: Path) -> list[str]:
    return [
        f"{where} (layer {LAYERS[src]} imports layer {LAYERS[dst]})"
        for where, src, dst in _edges(root)
        if dst in LAYERS and LAYERS[dst] > LAYERS[src]
    ]


def node_to_node_imports(root: Path) -> list[str]:
    return [
        where for where, src, dst in _edges(root) if src in NODES and dst in NODES and dst != src
    ]


def ros_imports_of_core(root: Path) -> list[str]:
    return [where for where, src, dst in _edges(root) if src == "cdpr_core" and is_ros(dst)]


def _local_dirs(root: Path) -> set[str]:
    """Top-level directories of the checkout, hidden and generated ones left out."""
    return {
        p.name
        for p in root.iterdir()
        if p.is_dir() and not p.name.startswith(".") and p.name not in _SKIP_DIRS
    }


def local_script_imports(root: Path) -> list[str]:
    """Imports of repo-local code that is no layer package (test/, bench/, ...): the scripts
    import the packages, never the reverse. (launch/ shares its name with the ROS library.)"""
    local = {d for d in _local_dirs(root) if any((root / d).glob("*.py")) and not is_ros(d)}
    return [where for where, _src, dst in _edges(root) if dst in local and dst not in LAYERS]


def unassigned_packages(root: Path) -> list[str]:
    """Packages (directories with an __init__.py, at any depth) outside the layer packages."""
    found = []
    for d in sorted(_local_dirs(root) - set(LAYERS)):
        found += [
            str(p.parent.relative_to(root))
            for p in sorted((root / d).rglob("__init__.py"))
            if not _SKIP_DIRS & set(p.parts)
        ]
    return found


def test_every_package_has_a_layer() -> None:
    found = unassigned_packages(ROOT)
    assert not found, f"{found}: give each a layer in LAYERS (and add it to the Makefile's PY_SRC)"
    for pkg in LAYERS:
        assert (ROOT / pkg / "__init__.py").is_file(), pkg


def test_imports_go_down_only() -> None:
    found = upward_imports(ROOT)
    assert not found, "\n".join(found)


def test_the_two_nodes_do_not_import_each_other() -> None:
    found = node_to_node_imports(ROOT)
    assert not found, "\n".join(found)


def test_core_imports_neither_rclpy_nor_ros_messages() -> None:
    found = ros_imports_of_core(ROOT)
    assert not found, "\n".join(found)


def test_packages_import_no_local_scripts() -> None:
    found = local_script_imports(ROOT)
    assert not found, "\n".join(found)


def test_the_checks_see_the_whole_tree() -> None:
    found = dict(modules(ROOT))
    assert {"cdpr_core.compiled", "cdpr_ros_common.rt_io", "cdpr_tools.scenario.cli"} <= set(found)
    edges = {(src, dst) for _where, src, dst in _edges(ROOT)}
    assert ("cdpr_core", "numpy") in edges
    assert ("cdpr_sim_node", "rclpy") in edges
    # lazy and relative imports are seen: robot.py's ament_index_python, node.py's .params
    assert ("cdpr_core", "ament_index_python") in edges
    assert ("cdpr_force_node", "cdpr_force_node") in edges


def _write(root: Path, rel: str, text: str = "") -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


@pytest.fixture
def bad_tree(tmp_path: Path) -> Path:
    """A fake repository with one violation of each kind."""
    for pkg in LAYERS:
        _write(tmp_path, f"{pkg}/__init__.py")
    _write(tmp_path, "cdpr_core/maths.py", "def f():\n    from cdpr_tools import bag\n")
    _write(
        tmp_path, "cdpr_core/sub/msgs.py", "from std_msgs.msg import Header\nimport rclpy.node\n"
    )
    _write(tmp_path, "cdpr_core/sub/ok.py", "from .. import geometry\nfrom .msgs import Header\n")
    _write(tmp_path, "cdpr_ros_common/up.py", "from cdpr_force_node import node\n")
    sim = "import importlib\nimportlib.import_module('cdpr_force_node.params')\n"
    _write(tmp_path, "cdpr_sim_node/node.py", sim)
    _write(tmp_path, "cdpr_tools/sub/deep.py", "from .. import recorder\nimport launch\n")
    _write(tmp_path, "cdpr_tools/uses_test.py", "from test.references import x\n")
    _write(tmp_path, "test/references.py")
    _write(tmp_path, "launch/demo.launch.py")
    _write(tmp_path, "cdpr_new/__init__.py")
    _write(tmp_path, "bench/helpers/__init__.py")
    _write(tmp_path, "build/lib/cdpr_core/__init__.py")
    return tmp_path


def test_the_checks_catch_violations(bad_tree: Path) -> None:
    up = upward_imports(bad_tree)
    assert up == [
        "cdpr_core/maths.py:2: cdpr_tools (layer 0 imports layer 3)",
        "cdpr_ros_common/up.py:1: cdpr_force_node (layer 1 imports layer 2)",
    ]
    assert node_to_node_imports(bad_tree) == ["cdpr_sim_node/node.py:2: cdpr_force_node.params"]
    assert ros_imports_of_core(bad_tree) == [
        "cdpr_core/sub/msgs.py:1: std_msgs.msg",
        "cdpr_core/sub/msgs.py:2: rclpy.node",
    ]
    assert local_script_imports(bad_tree) == ["cdpr_tools/uses_test.py:1: test.references"]
    assert unassigned_packages(bad_tree) == ["bench/helpers", "cdpr_new"]
    resolved = dict(imports("cdpr_core.sub.ok", bad_tree / "cdpr_core/sub/ok.py"))
    assert resolved == {1: "cdpr_core.geometry", 2: "cdpr_core.sub.msgs"}
