"""Configuration errors of the nodes: one line on stderr (or the log), exit code 2.

A bad robot file or params file must end a node with exit 2 and one line naming the file,
the key and the reason, never a traceback. rcl parses ``--params-file`` inside
``rclpy.init`` (unparsable YAML, a wrong layout, a missing file raise ``RCLError`` there,
before a node exists); a value of the wrong type raises in ``declare_parameter``; a name no
node declares is silently ignored by rclpy, so :func:`unknown_parameters` looks for them.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import NameValidationException, ParameterException

from cdpr_core.errors import CdprError

__all__ = [
    "CONFIG_EXIT",
    "NODE_CONFIG_ERRORS",
    "ParamsError",
    "check_unknown_parameters",
    "init_or_report",
    "one_line",
    "params_files",
    "report",
    "unknown_parameters",
]


class ParamsError(CdprError):
    """A parameter given on the command line or in a params file is not acceptable."""


CONFIG_EXIT = 2  # exit code of every configuration error (README "Exit codes")
# What building a node raises for a bad configuration (robot file, parameter values).
NODE_CONFIG_ERRORS: tuple[type[BaseException], ...] = (
    CdprError,
    ParameterException,
    NameValidationException,
    RCLError,
)
# Parameters rclpy itself declares or reads; not unknown to any node.
_RCLPY_NAMES = ("use_sim_time", "start_type_description_service")
_RCLPY_PREFIXES = ("qos_overrides.",)


def one_line(err: BaseException | str) -> str:
    """The text of an error on one line (rcl and PyYAML messages span several)."""
    text = " ".join(str(err).split())
    return text or type(err).__name__


def params_files(args: Sequence[str] | None) -> list[str]:
    """The ``--params-file`` arguments of a command line (None: sys.argv)."""
    argv = list(sys.argv if args is None else args)
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]


def report(node_name: str, err: BaseException | str, args: Sequence[str] | None = None) -> int:
    """Write the one line of a configuration error and return the exit code (2).

    Parameter errors name the params file(s) of the command line; a robot file's
    ConfigError names its own file."""
    files = params_files(args)
    where = ""
    if files and isinstance(err, ParameterException | RCLError | ParamsError):
        where = f"params file {', '.join(files)}: "
    line = f"bad configuration: {where}{one_line(err)}"
    try:
        rclpy.logging.get_logger(node_name).fatal(line)
    except Exception:  # logging not usable: plain stderr
        print(f"[FATAL] [{node_name}]: {line}", file=sys.stderr, flush=True)
    return CONFIG_EXIT


def init_or_report(node_name: str, args: Sequence[str] | None, **kwargs: Any) -> int:
    """``rclpy.init(args=args, **kwargs)``; 0, or the exit code after :func:`report` when
    rcl rejects the command line (a params file that is missing, unparsable or laid out
    wrongly)."""
    try:
        rclpy.init(args=args, **kwargs)
    except (RCLError, RuntimeError, ValueError) as err:
        return report(node_name, f"cannot parse the ROS arguments ({one_line(err)})", args)
    return 0


def unknown_parameters(node: Any) -> list[str]:
    """Names given to ``node`` (params file, ``-p``) that it never declared: rclpy with
    allow_undeclared_parameters=False drops them without a word."""
    declared = set(node._parameters)
    return sorted(
        name
        for name in node._parameter_overrides
        if name not in declared
        and name not in _RCLPY_NAMES
        and not name.startswith(_RCLPY_PREFIXES)
    )


def check_unknown_parameters(node: Any) -> None:
    """Raise ParamsError listing the unknown parameter names of ``node`` (if any)."""
    unknown = unknown_parameters(node)
    if unknown:
        allowed = sorted(n for n in node._parameters if n not in _RCLPY_NAMES)
        raise ParamsError(
            f"unknown parameter(s) {unknown} for {node.get_name()}; allowed: {allowed}"
        )
