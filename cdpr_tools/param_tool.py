"""List, get, set and describe parameters of running nodes through the standard
rcl_interfaces services (the ones `ros2 param` uses), for machines without ros2cli.

    param list /cdpr_force_node
    param get /cdpr_force_node p
    param set /cdpr_force_node p 50.0
    param describe /cdpr_force_node p
    param dump /cdpr_force_node            # YAML, --params-file format
    param load /cdpr_force_node FILE       # set what FILE (dump's format) gives the node

``load`` reads the node's section of a ROS params file (``name``, ``/name`` or ``/**``,
with ``ros__parameters``), skips values the node already has (so a dump loads back
although it lists read-only parameters), converts whole numbers for double parameters and
sets the rest in one SetParameters call; each refusal is printed with its reason (exit 1).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import rclpy
import yaml
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python

__all__ = ["ParamClient", "main", "node_section", "parse_value", "python_value"]


def _plain(value: Any) -> Any:
    """Arrays as plain lists (rclpy returns array.array for numeric arrays)."""
    return list(value) if hasattr(value, "tolist") or isinstance(value, tuple) else value


def parse_value(text: str) -> ParameterValue:
    """A ParameterValue from command-line text, typed as `ros2 param set` does (YAML)."""
    return python_value(yaml.safe_load(text), text)


def python_value(value: Any, text: str | None = None) -> ParameterValue:
    """A ParameterValue from a YAML value (``text``: the string for anything else)."""
    pv = ParameterValue()
    if isinstance(value, bool):
        pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, list) and value and all(isinstance(x, bool) for x in value):
        pv.type, pv.bool_array_value = ParameterType.PARAMETER_BOOL_ARRAY, value
    elif isinstance(value, list) and value and all(type(x) is int for x in value):
        pv.type, pv.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, value
    elif isinstance(value, list) and all(isinstance(x, int | float) for x in value):
        pv.type = ParameterType.PARAMETER_DOUBLE_ARRAY
        pv.double_array_value = [float(x) for x in value]
    elif isinstance(value, list):
        pv.type, pv.string_array_value = (
            ParameterType.PARAMETER_STRING_ARRAY,
            [str(x) for x in value],
        )
    else:
        pv.type, pv.string_value = (
            ParameterType.PARAMETER_STRING,
            str(value if text is None else text),
        )
    return pv


def node_section(doc: Any, target: str) -> dict[str, Any]:
    """The ``ros__parameters`` of ``target`` in a params-file document: its own section
    (``name`` or ``/name``) over the wildcard ``/**``. ValueError if there is none."""
    if not isinstance(doc, dict):
        raise ValueError("not a params file: the top level must be a mapping of node names")
    name = target.strip("/")
    found: dict[str, Any] = {}
    for key in ("/**", "**", name, "/" + name):
        section = doc.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ValueError(f"section {key!r} has no 'ros__parameters' mapping")
        found.update(section["ros__parameters"])
    if not found:
        raise ValueError(f"no section for {target} (sections: {', '.join(map(str, doc))})")
    return found


def _as_declared(value: Any, declared: int) -> Any:
    """Whole numbers of the file as floats where the node declared a double (array)."""
    if declared == ParameterType.PARAMETER_DOUBLE and type(value) is int:
        return float(value)
    if declared == ParameterType.PARAMETER_DOUBLE_ARRAY and isinstance(value, list):
        return [float(v) if type(v) is int else v for v in value]
    return value


class ParamClient:
    """Synchronous client of one node's parameter services."""

    def __init__(self, node: Node, target: str, timeout: float = 5.0) -> None:
        self.node, self.target, self.timeout = node, target.rstrip("/"), timeout
        if not self.target.startswith("/"):
            self.target = "/" + self.target

    def _call(self, srv_type: Any, suffix: str, request: Any) -> Any:
        client = self.node.create_client(srv_type, f"{self.target}/{suffix}")
        try:
            if not client.wait_for_service(timeout_sec=self.timeout):
                raise TimeoutError(f"{self.target}/{suffix} not available (is the node running?)")
            future = client.call_async(request)
            executor = SingleThreadedExecutor(context=self.node.context)
            rclpy.spin_until_future_complete(self.node, future, executor, self.timeout)
            if not future.done():
                raise TimeoutError(f"{self.target}/{suffix} did not answer in {self.timeout} s")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def list(self) -> list[str]:
        return sorted(
            self._call(ListParameters, "list_parameters", ListParameters.Request()).result.names
        )

    def get(self, names: list[str]) -> dict[str, Any]:
        res = self._call(GetParameters, "get_parameters", GetParameters.Request(names=names))
        return {
            n: _plain(parameter_value_to_python(v)) for n, v in zip(names, res.values, strict=True)
        }

    def set(self, name: str, value: ParameterValue) -> tuple[bool, str]:
        req = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
        r = self._call(SetParameters, "set_parameters", req).results[0]
        return bool(r.successful), str(r.reason)

    def describe(self, names: list[str]) -> list[Any]:
        req = DescribeParameters.Request(names=names)
        return list(self._call(DescribeParameters, "describe_parameters", req).descriptors)

    def load(self, values: dict[str, Any]) -> tuple[list[str], dict[str, str]]:
        """Set ``values`` (a params file's section); returns (the names set, {name: why
        refused}). Values equal to the node's current ones are not sent."""
        names = sorted(values)
        current = self.get(names)
        types = {d.name: d.type for d in self.describe(names)}
        wanted = {n: _as_declared(values[n], types.get(n, 0)) for n in names}
        changed = [n for n in names if _plain(wanted[n]) != current.get(n)]
        if not changed:
            return [], {}
        req = SetParameters.Request(
            parameters=[Parameter(name=n, value=python_value(wanted[n])) for n in changed]
        )
        results = self._call(SetParameters, "set_parameters", req).results
        refused = {
            n: str(r.reason) for n, r in zip(changed, results, strict=True) if not r.successful
        }
        return [n for n in changed if n not in refused], refused


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="param", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("verb", choices=("list", "get", "set", "describe", "dump", "load"))
    ap.add_argument("node", help="node name, e.g. /cdpr_force_node")
    ap.add_argument("name", nargs="?", help="parameter name (load: the params file)")
    ap.add_argument("value", nargs="?", help="new value (YAML: 5.0, [0.7, 0.7], auto, true)")
    ap.add_argument("--timeout", type=float, default=5.0, help="service timeout [s]")
    args = ap.parse_args(rclpy.utilities.remove_ros_args(sys.argv[1:] if argv is None else argv))
    if args.verb in ("get", "set", "describe") and not args.name:
        ap.error(f"'{args.verb}' needs a parameter name")
    if args.verb == "set" and args.value is None:
        ap.error("'set' needs a value")
    load_values: dict[str, Any] = {}
    if args.verb == "load":
        if not args.name:
            ap.error("'load' needs a params file")
        try:
            with open(args.name) as f:
                load_values = node_section(yaml.safe_load(f), args.node)
        except (OSError, yaml.YAMLError, ValueError) as err:
            print(f"error: {args.name}: {err}", file=sys.stderr)
            return 2
    rclpy.init()
    node = Node("cdpr_param_tool", start_parameter_services=False)
    client = ParamClient(node, args.node, args.timeout)
    try:
        if args.verb == "list":
            print("\n".join(client.list()))
        elif args.verb == "get":
            print(client.get([args.name])[args.name])
        elif args.verb == "dump":
            names = client.list()
            values = client.get(names)
            print(
                yaml.safe_dump(
                    {client.target.lstrip("/"): {"ros__parameters": values}}, sort_keys=True
                ),
                end="",
            )
        elif args.verb == "load":
            done, refused = client.load(load_values)
            for n in done:
                print(f"Set parameter {n} successful")
            for n, why in refused.items():
                print(f"Setting parameter {n} failed: {why}")
            if not done and not refused:
                print("nothing to set: the node has these values")
            return 1 if refused else 0
        elif args.verb == "describe":
            d = client.describe([args.name])[0]
            print(f"{d.name}: {d.description}")
            for r in d.floating_point_range:
                print(f"  range: {r.from_value} .. {r.to_value}")
            for r in d.integer_range:
                print(f"  range: {r.from_value} .. {r.to_value}")
            if d.read_only:
                print("  read-only")
        else:
            ok, reason = client.set(args.name, parse_value(args.value))
            print("Set parameter successful" if ok else f"Setting parameter failed: {reason}")
            return 0 if ok else 1
        return 0
    except TimeoutError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
