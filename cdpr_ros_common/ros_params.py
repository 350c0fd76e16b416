"""Parameters as data: one spec table per node drives declaration (with descriptors, units
and ranges), validation in the on-set callback, and the README's parameter table.

Mirrors what generate_parameter_library does for ros2_controllers, in plain Python.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import ParameterType as PT

__all__ = ["ParamSpec", "check_value", "declare_params", "markdown_table"]

_TYPES = {
    "double": PT.PARAMETER_DOUBLE,
    "int": PT.PARAMETER_INTEGER,
    "string": PT.PARAMETER_STRING,
    "bool": PT.PARAMETER_BOOL,
    "double_array": PT.PARAMETER_DOUBLE_ARRAY,
    "int_array": PT.PARAMETER_INTEGER_ARRAY,
}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its name, type, default, unit, allowed range or choices, description.

    ``check`` is an extra validator ``value -> reason or None``; ranges and choices of
    scalar parameters are also put into the descriptor so ``ros2 param describe`` shows them.
    """

    name: str
    type: str
    default: Any
    description: str
    unit: str = "-"
    low: float | None = None
    high: float | None = None
    low_open: bool = False  # True: value must be > low (not >=)
    choices: tuple[str, ...] = ()
    read_only: bool = False
    check: Callable[[Any], str | None] | None = None

    def declared_default(self) -> Any:
        """The value to declare: the default, or the parameter type when it starts unset."""
        if self.default is not None:
            return self.default
        from rclpy.parameter import Parameter

        return Parameter.Type(_TYPES[self.type])

    def descriptor(self) -> ParameterDescriptor:
        desc = f"{self.description} [{self.unit}]" if self.unit else self.description
        if self.choices:
            desc += f" one of {list(self.choices)}"
        if self.low_open and self.low is not None:
            desc += f" (must be > {self.low})"
        d = ParameterDescriptor(
            name=self.name, type=_TYPES[self.type], description=desc, read_only=self.read_only
        )
        if self.type == "double" and self.low is not None and self.high is not None:
            d.floating_point_range = [
                FloatingPointRange(from_value=float(self.low), to_value=float(self.high), step=0.0)
            ]
        if self.type == "int" and self.low is not None and self.high is not None:
            d.integer_range = [
                IntegerRange(from_value=int(self.low), to_value=int(self.high), step=1)
            ]
        return d


def declare_params(
    node: Any, specs: Sequence[ParamSpec], overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Declare every spec on the node; return name -> value (after --params-file overrides)."""
    values = {}
    for s in specs:
        default = (overrides or {}).get(s.name, s.declared_default())
        p = node.declare_parameter(s.name, default, s.descriptor())
        values[s.name] = p.value
    return values


def _unit(spec: ParamSpec, fmt: str) -> str:
    """``fmt`` filled with the spec's unit, or "" for a unitless one ("-" or empty)."""
    return fmt.format(spec.unit) if spec.unit not in ("", "-") else ""


def check_value(spec: ParamSpec, value: Any) -> str | None:
    """Reason why ``value`` is not acceptable for ``spec``, or None."""
    if spec.type == "double":
        if not isinstance(value, float | int) or not math.isfinite(value):
            return f"{spec.name} must be a finite number{_unit(spec, ' [{}]')}, got {value!r}"
        unit = _unit(spec, " {}")
        if spec.low is not None and (value <= spec.low if spec.low_open else value < spec.low):
            op = ">" if spec.low_open else ">="
            return f"{spec.name} must be {op} {spec.low}{unit}, got {value}"
        if spec.high is not None and value > spec.high:
            return f"{spec.name} must be <= {spec.high}{unit}, got {value}"
    elif spec.type == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            return f"{spec.name} must be an integer, got {value!r}"
        if spec.low is not None and value < spec.low:
            return f"{spec.name} must be >= {int(spec.low)}, got {value}"
        if spec.high is not None and value > spec.high:
            return f"{spec.name} must be <= {int(spec.high)}, got {value}"
    elif spec.type == "double_array" and value is not None:
        if any(not math.isfinite(v) for v in value):
            return f"{spec.name} contains NaN or Inf: {list(value)}"
    elif spec.type == "string" and spec.choices and value not in spec.choices:
        return f"{spec.name} must be one of {list(spec.choices)}, got {value!r}"
    return spec.check(value) if spec.check else None


def markdown_table(specs: Sequence[ParamSpec]) -> str:
    """The README table of a node's parameters."""
    rows = ["| name | type | default | unit | range | description |", "|---|---|---|---|---|---|"]
    for s in specs:
        rng = ", ".join(s.choices) if s.choices else ""
        if s.low is not None or s.high is not None:
            lo = "" if s.low is None else (f"> {s.low}" if s.low_open else f">= {s.low}")
            hi = "" if s.high is None else f"<= {s.high}"
            rng = " and ".join(x for x in (lo, hi) if x)
        ro = " (read-only)" if s.read_only else ""
        rows.append(
            f"| `{s.name}` | {s.type} | `{s.default}` | {s.unit} | {rng} | {s.description}{ro} |"
        )
    return "\n".join(rows)
