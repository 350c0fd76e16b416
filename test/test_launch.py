"""Issue #18: the launch file and the install layout, checked without the ``ros2`` CLI.

``launch/cdpr_rescue.launch.py`` is evaluated for every mode it offers, with and without the
recorder, for every shipped params file, and what it would start is checked against the
package: each executable is a console script of setup.py (installed under lib/cdpr_control,
where ``ros2 run`` and ``ros2 launch`` look), each node's parameters (its section of the params
file merged with the launch file's overrides) pass that node's own validation, the sim waits
for exactly the listeners the launch starts on the topic it publishes, and the run ends when
the sim or the force node exits.

With ``launch_ros`` importable (a full Jazzy install, or the CLI of docs/cli.md) the real
launch API evaluates the description; otherwise (the pip wheels: no launch package) the file
runs against small stand-ins for the few launch classes it uses, with launch's semantics for
them (IfCondition's true/false words, PythonExpression's eval, parameter values read as YAML).
A launch file using anything else fails here, so the stand-ins cannot drift silently.
"""

from __future__ import annotations

import configparser
import functools
import glob
import math
import runpy
import sys
import types
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

pytest.importorskip("cdpr_msgs")

from cdpr_core.robot import load_robot, resolve_robot_file
from cdpr_force_node.node import check_values
from cdpr_force_node.params import FORCE_PARAMS, robot_defaults
from cdpr_sim_node.node import PARAMS as SIM_PARAMS
from cdpr_sim_node.node import check_params
from cdpr_viz_node.node import VIZ_PARAMS

ROOT = Path(__file__).resolve().parent.parent
LAUNCH = ROOT / "launch" / "cdpr_rescue.launch.py"
PARAM_FILES = sorted((ROOT / "config" / "params").glob("*.yaml"))
PACKAGE = "cdpr_control"
RECORD_WORDS = ("true", "false", "True", "1", "0")  # IfCondition: stripped, lower case


# -- setup.py / setup.cfg: what colcon installs ------------------------------------------------
@functools.cache
def setup_kwargs() -> dict[str, Any]:
    """The keyword arguments setup.py passes to setuptools.setup (run with setup() captured)."""
    import setuptools

    seen: dict[str, Any] = {}
    original = setuptools.setup
    setuptools.setup = lambda **kw: seen.update(kw)  # type: ignore[assignment]
    cwd = Path.cwd()
    try:
        import os

        os.chdir(ROOT)  # setup.py globs relative to its folder, as colcon runs it
        runpy.run_path(str(ROOT / "setup.py"), run_name="__main__")
    finally:
        setuptools.setup = original  # type: ignore[assignment]
        os.chdir(cwd)
    return seen


def console_scripts(kw: dict[str, Any]) -> dict[str, str]:
    """name -> 'module:function' of every installed executable."""
    out = {}
    for line in kw["entry_points"]["console_scripts"]:
        name, target = (s.strip() for s in line.split("=", 1))
        out[name] = target
    return out


def installed_share_files(kw: dict[str, Any]) -> set[str]:
    """Paths relative to share/cdpr_control of every data file setup.py installs."""
    out = set()
    for dest, files in kw["data_files"]:
        if dest.startswith(f"share/{PACKAGE}"):
            rel = dest[len(f"share/{PACKAGE}") :].strip("/")
            out |= {str(Path(rel) / Path(f).name) for f in files}
    return out


def test_executables_install_where_ros2_run_looks() -> None:
    """ros2 run / launch_ros find executables in <prefix>/lib/<package>: setup.cfg puts the
    console scripts there for both colcon build (install) and --symlink-install (develop)."""
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    assert cfg["install"]["install_scripts"] == f"$base/lib/{PACKAGE}"
    assert cfg["develop"]["script_dir"] == f"$base/lib/{PACKAGE}"
    kw = setup_kwargs()
    assert kw["name"] == PACKAGE
    assert (ROOT / "resource" / PACKAGE).is_file()
    dests = {d for d, _ in kw["data_files"]}
    assert "share/ament_index/resource_index/packages" in dests  # ros2 pkg / ament_index
    for name, target in console_scripts(kw).items():
        module, func = target.split(":")
        mod = __import__(module, fromlist=[func])
        assert callable(getattr(mod, func, None)), f"{name}: {target} is not a function"


def test_share_holds_what_the_launch_file_and_params_name() -> None:
    """The launch file, every params file, the robot files they name, the Foxglove layout and
    the ros2_control files are installed under share/cdpr_control."""
    kw = setup_kwargs()
    share = installed_share_files(kw)
    assert "package.xml" in share
    assert f"launch/{LAUNCH.name}" in share
    assert "config/foxglove/cdpr.json" in share
    for path in PARAM_FILES:
        assert f"config/params/{path.name}" in share
        for section in yaml.safe_load(path.read_text()).values():
            robot = section["ros__parameters"].get("robot_file")
            if robot:
                assert f"config/robots/{Path(resolve_robot_file(robot)).name}" in share
    for sub in ("robots", "scenarios", "ros2_control"):
        for f in (ROOT / "config" / sub).glob("*"):
            assert f"config/{sub}/{f.name}" in share, f


# -- stand-ins for the launch classes the file uses ---------------------------------------------
class _Sub:
    def perform(self, ctx: dict[str, str]) -> str:
        raise NotImplementedError


def _text(value: Any, ctx: dict[str, str]) -> str:
    if isinstance(value, _Sub):
        return value.perform(ctx)
    if isinstance(value, (list, tuple)):
        return "".join(_text(v, ctx) for v in value)
    return str(value)


class _LaunchConfiguration(_Sub):
    def __init__(self, variable_name: str, *, default: Any = None) -> None:
        self.name, self.default = variable_name, default

    def perform(self, ctx: dict[str, str]) -> str:
        if self.name in ctx:
            return ctx[self.name]
        if self.default is None:
            raise KeyError(f"launch configuration {self.name!r} is not declared")
        return _text(self.default, ctx)


class _PythonExpression(_Sub):
    def __init__(self, expression: Any, python_modules: Any = ("math",)) -> None:
        assert list(python_modules) == ["math"], "stand-in knows python_modules=['math'] only"
        self.expression = expression

    def perform(self, ctx: dict[str, str]) -> str:
        return str(eval(_text(self.expression, ctx), {}, {**vars(math), "math": math}))


class _IfCondition:
    def __init__(self, predicate_expression: Any) -> None:
        self.predicate = predicate_expression

    def evaluate(self, ctx: dict[str, str]) -> bool:
        word = _text(self.predicate, ctx).strip().lower()
        if word in ("true", "1"):
            return True
        if word in ("false", "0"):
            return False
        raise ValueError(f"condition {word!r} is none of true, 1, false, 0")


class _ParameterValue:
    def __init__(self, value: Any, *, value_type: Any = None) -> None:
        self.value, self.value_type = value, value_type

    def evaluate(self, ctx: dict[str, str]) -> Any:
        text = _text(self.value, ctx)
        if self.value_type is str:
            return text
        value = yaml.safe_load(text)
        if self.value_type is not None and not isinstance(value, self.value_type):
            raise TypeError(f"parameter value {text!r} is not a {self.value_type.__name__}")
        return value


class _DeclareLaunchArgument:
    def __init__(
        self, name: str, *, default_value: Any = None, description: str = "", choices: Any = None
    ) -> None:
        self.name, self.default, self.choices = name, default_value, choices


class _Shutdown:
    def __init__(self, *, reason: str = "") -> None:
        self.reason = reason


# launch_ros Node's keywords and those it passes on to ExecuteProcess
_NODE_KWARGS = {
    "executable", "package", "name", "namespace", "exec_name", "parameters", "remappings",
    "ros_arguments", "arguments", "output", "condition", "on_exit", "respawn",
    "respawn_delay", "emulate_tty", "sigterm_timeout", "sigkill_timeout", "additional_env",
    "cwd", "prefix", "shell", "log_cmd", "cached_output",
}  # fmt: skip


class _Node:
    def __init__(self, **kwargs: Any) -> None:
        unknown = set(kwargs) - _NODE_KWARGS
        if unknown:
            raise TypeError(f"Node() got unexpected keyword arguments {sorted(unknown)}")
        self.kw = kwargs


class _LaunchDescription:
    def __init__(self, initial_entities: Any = None) -> None:
        self.entities = list(initial_entities or [])


def _stand_in_modules() -> dict[str, types.ModuleType]:
    def mod(name: str, **attrs: Any) -> types.ModuleType:
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        return m

    return {
        "launch": mod("launch", LaunchDescription=_LaunchDescription),
        "launch.actions": mod(
            "launch.actions", DeclareLaunchArgument=_DeclareLaunchArgument, Shutdown=_Shutdown
        ),
        "launch.conditions": mod("launch.conditions", IfCondition=_IfCondition),
        "launch.substitutions": mod(
            "launch.substitutions",
            LaunchConfiguration=_LaunchConfiguration,
            PythonExpression=_PythonExpression,
        ),
        "launch_ros": mod("launch_ros"),
        "launch_ros.actions": mod("launch_ros.actions", Node=_Node),
        "launch_ros.parameter_descriptions": mod(
            "launch_ros.parameter_descriptions", ParameterValue=_ParameterValue
        ),
    }


# -- what a launch would start ----------------------------------------------------------------
@dataclass
class Launched:
    executable: str
    package: str
    name: str
    params: dict[str, Any]  # its params-file section(s) merged with the launch overrides
    ends_launch: bool  # on_exit shuts the launch down
    sigterm_timeout: float  # s from launch's SIGINT to its SIGTERM (launch's default: 5)
    arguments: list[str]  # its command-line arguments before --ros-args


def _section(data: dict[str, Any], name: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in ("/**", name, "/" + name):  # wildcard first: the node's own section wins
        out |= (data.get(key) or {}).get("ros__parameters", {})
    return out


def _file_params(path: str, name: str) -> dict[str, Any]:
    return _section(yaml.safe_load(Path(path).read_text()) or {}, name)


def _launch_with_stand_ins(path: Path, args: dict[str, str]) -> tuple[list[Launched], list[str]]:
    saved = {k: sys.modules.get(k) for k in _stand_in_modules()}
    sys.modules.update(_stand_in_modules())
    try:
        description = runpy.run_path(str(path))["generate_launch_description"]()
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    ctx: dict[str, str] = {}
    declared = []
    nodes = []
    for e in description.entities:
        if isinstance(e, _DeclareLaunchArgument):
            declared.append(e.name)
            value = args.get(e.name, None if e.default is None else _text(e.default, ctx))
            if value is None:
                raise ValueError(f"launch argument {e.name!r} has no value")
            if e.choices is not None and value not in e.choices:
                raise ValueError(f"{e.name}:={value} is not one of {e.choices}")
            ctx[e.name] = value
        elif isinstance(e, _Node):
            kw = e.kw
            cond = kw.get("condition")
            if cond is not None and not cond.evaluate(ctx):
                continue
            name = _text(kw["name"], ctx)
            params: dict[str, Any] = {}
            for p in kw.get("parameters", []):
                if isinstance(p, dict):
                    for k, v in p.items():
                        if isinstance(v, _ParameterValue):
                            params[k] = v.evaluate(ctx)
                        elif isinstance(v, _Sub):
                            params[k] = yaml.safe_load(v.perform(ctx) or "''")
                        else:
                            params[k] = v
                else:
                    params |= _file_params(_text(p, ctx), name)
            on_exit = kw.get("on_exit") or []
            nodes.append(
                Launched(
                    executable=_text(kw["executable"], ctx),
                    package=_text(kw["package"], ctx),
                    name=name,
                    params=params,
                    ends_launch=any(isinstance(a, _Shutdown) for a in on_exit),
                    sigterm_timeout=float(_text(kw.get("sigterm_timeout", "5"), ctx)),
                    arguments=[_text(a, ctx) for a in kw.get("arguments") or []],
                )
            )
        else:
            raise TypeError(f"the stand-ins do not know the launch entity {e!r}")
    return nodes, declared


def _launch_with_launch_api(path: Path, args: dict[str, str]) -> tuple[list[Launched], list[str]]:
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument, Shutdown
    from launch.launch_description_sources import PythonLaunchDescriptionSource
    from launch.utilities import normalize_to_list_of_substitutions, perform_substitutions
    from launch_ros.actions import Node

    description = PythonLaunchDescriptionSource(str(path)).get_launch_description(LaunchContext())
    context = LaunchContext()
    context.launch_configurations.update(args)
    declared, nodes = [], []
    for e in description.entities:
        if isinstance(e, DeclareLaunchArgument):
            declared.append(e.name)
            e.execute(context)  # default and choices, as launch applies them
        elif isinstance(e, Node):
            if e.condition is not None and not e.condition.evaluate(context):
                continue
            e._perform_substitutions(context)
            params: dict[str, Any] = {}
            name = e.node_name.rsplit("/", 1)[-1]  # no namespace: '<unspecified>/name'
            for arg, is_file in e._Node__expanded_parameter_arguments:
                assert is_file, arg
                params |= _file_params(arg, name)
            on_exit = getattr(e, "_ExecuteLocal__on_exit", None) or []
            nodes.append(
                Launched(
                    executable=e.node_executable,
                    package=e.node_package,
                    name=name,
                    params=params,
                    ends_launch=any(isinstance(a, Shutdown) for a in on_exit),
                    sigterm_timeout=float(perform_substitutions(context, e.sigterm_timeout)),
                    arguments=[
                        perform_substitutions(context, normalize_to_list_of_substitutions(a))
                        for a in e._Node__arguments or []
                    ],
                )
            )
        else:
            raise TypeError(f"unexpected launch entity {e!r}")
    return nodes, declared


def launched(path: Path, args: dict[str, str]) -> tuple[list[Launched], list[str]]:
    try:
        import launch_ros  # noqa: F401
    except ImportError:
        return _launch_with_stand_ins(path, args)
    return _launch_with_launch_api(path, args)


# -- the checks ---------------------------------------------------------------------------------
def _subscribes(node: Launched, topic: str) -> bool:
    """Does this launched node subscribe to the sim's output topic? (what each node reads)"""
    if node.name == "cdpr_force_node":
        source = node.params.get("state_source", "platform_state")
        return (source == "joint_states") == (topic == "/joint_states")
    if node.name == "cdpr_viz_node":
        return topic == "/cdpr/platform_state"
    return node.name == "cdpr_recorder"  # records every topic


def launch_problems(path: Path, args: dict[str, str]) -> list[str]:
    """What is wrong with what the launch file would start with these arguments."""
    problems: list[str] = []
    scripts = console_scripts(setup_kwargs())
    nodes, _ = launched(path, args)
    by_name = {n.name: n for n in nodes}
    if len(by_name) != len(nodes):
        problems.append(f"two nodes share a name: {[n.name for n in nodes]}")
    for n in nodes:
        if n.package != PACKAGE or n.executable not in scripts:
            problems.append(f"{n.name}: {n.package} {n.executable} is no installed executable")
    force = by_name.get("cdpr_force_node")
    if force is None:
        return [*problems, "no force node"]
    robot = load_robot(resolve_robot_file(force.params["robot_file"]))
    specs = {s.name: s for s in FORCE_PARAMS()}
    if set(force.params) - set(specs):
        problems.append(f"force node: unknown parameters {sorted(set(force.params) - set(specs))}")
    else:
        values = {s.name: s.default for s in specs.values()} | robot_defaults(robot)
        why = check_values(values | force.params, robot, specs)
        if why:
            problems.append(f"force node rejects its parameters: {why}")
    if not force.ends_launch:
        problems.append("the force node's exit does not end the launch")
    sim = by_name.get("cdpr_sim_node")
    if sim is not None:
        names = {s.name for s in SIM_PARAMS}
        if set(sim.params) - names:
            problems.append(f"sim: unknown parameters {sorted(set(sim.params) - names)}")
        elif why := check_params(sim.params, robot):
            problems.append(f"sim rejects its parameters: {why}")
        if not sim.ends_launch:
            problems.append("the sim's exit does not end the launch (the bag stays open)")
        topic = (
            "/joint_states"
            if sim.params.get("interface", "platform_state") == "cell"
            else "/cdpr/platform_state"
        )
        listeners = sum(_subscribes(n, topic) for n in nodes if n is not sim)
        if sim.params.get("wait_for_subscribers") != listeners:
            problems.append(
                f"sim waits for {sim.params.get('wait_for_subscribers')} subscribers on "
                f"{topic}, the launch starts {listeners}"
            )
    rec = by_name.get("cdpr_recorder")
    if rec is not None and rec.sigterm_timeout < 20.0:
        problems.append(
            f"the recorder gets {rec.sigterm_timeout} s to close its bag before SIGTERM"
        )
    if rec is not None:
        a = rec.arguments
        asked = set(a[a.index("--param-nodes") + 1 :]) if "--param-nodes" in a else set()
        others = {"/" + n.name for n in nodes if n is not rec}
        if asked != others:
            problems.append(
                f"the recorder asks {sorted(asked)} for parameters, started {sorted(others)}"
            )
    viz = by_name.get("cdpr_viz_node")
    if viz is not None and set(viz.params) - {s.name for s in VIZ_PARAMS}:
        problems.append(f"viz: unknown parameters {set(viz.params) - {s.name for s in VIZ_PARAMS}}")
    return problems


def _modes(path: Path = LAUNCH) -> list[str]:
    """The choices of the launch file's mode argument (stand-ins: no launch needed)."""
    saved = {k: sys.modules.get(k) for k in _stand_in_modules()}
    sys.modules.update(_stand_in_modules())
    try:
        description = runpy.run_path(str(path))["generate_launch_description"]()
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    for e in description.entities:
        if isinstance(e, _DeclareLaunchArgument) and e.name == "mode":
            return list(e.choices)
    return [""]


MODES = _modes()


def _cases() -> Iterator[Any]:
    for path in PARAM_FILES:
        for mode in MODES:
            for record in RECORD_WORDS:
                yield pytest.param(path, mode, record, id=f"{path.stem}-{mode}-record_{record}")


def test_launch_offers_the_documented_modes() -> None:
    assert MODES == ["sim", "cell", "hardware"]
    _, declared = launched(LAUNCH, {})
    assert declared == ["mode", "params_file", "record"]


@pytest.mark.parametrize(("params", "mode", "record"), list(_cases()))
def test_launch_starts_valid_nodes(params: Path, mode: str, record: str) -> None:
    args = {"mode": mode, "params_file": str(params), "record": record}
    assert launch_problems(LAUNCH, args) == []
    nodes = {n.name for n in launched(LAUNCH, args)[0]}
    want = {"cdpr_force_node"} | ({"cdpr_recorder"} if record.lower() in ("true", "1") else set())
    if mode != "hardware":
        want |= {"cdpr_sim_node", "cdpr_viz_node"}
    assert nodes == want


def test_default_params_file_is_the_installed_rescue_yaml() -> None:
    nodes, _ = launched(LAUNCH, {})
    sim = next(n for n in nodes if n.name == "cdpr_sim_node")
    rescue = yaml.safe_load((ROOT / "config/params/paper_r2_rescue.yaml").read_text())
    assert sim.params["initial_pose"] == rescue["cdpr_sim_node"]["ros__parameters"]["initial_pose"]


@pytest.mark.parametrize(
    ("old", "new", "expect"),
    [
        ('executable="sim_node"', 'executable="cdpr_sim_node"', "no installed executable"),
        ('"wait_for_subscribers": listeners', '"wait_for_subscriber": listeners', "unknown"),
        ("(1 if '\", mode, \"' == 'cell' else 2)", "(2)", "subscribers on /joint_states"),
        ('on_exit=_required("cdpr_sim_node"),', "", "the sim's exit does not end"),
        ('sigterm_timeout="30",', "", "to close its bag"),
        (
            'HW_NODES = ["/cdpr_force_node"]',
            'HW_NODES = ["/cdpr_force_node", "/cdpr_sim_node"]',
            "asks",
        ),
        ('"cell": {"interface": "cell"', '"cell": {"interface": "cel"', "rejects"),
    ],
)
def test_a_broken_launch_file_is_caught(tmp_path: Path, old: str, new: str, expect: str) -> None:
    """The checks fail on a launch file with one defect of the kinds they look for."""
    text = LAUNCH.read_text()
    assert old in text, old
    broken = tmp_path / LAUNCH.name
    broken.write_text(text.replace(old, new, 1))
    found = []
    for mode in MODES:
        try:
            found += launch_problems(broken, {"mode": mode, "record": "true"})
        except (TypeError, ValueError) as err:  # launch itself refuses the value
            found.append(f"rejects: {err}")
    assert any(expect in p for p in found), found


def test_every_data_file_glob_matches_something() -> None:
    for dest, files in setup_kwargs()["data_files"]:
        assert files, f"{dest}: the glob matched no file"
        for f in files:
            assert glob.glob(str(ROOT / f)), f
