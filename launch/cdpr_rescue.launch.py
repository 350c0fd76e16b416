"""Jazzy launch file for cells with a full ROS 2 install:

    ros2 launch cdpr_control cdpr_rescue.launch.py [mode:=sim|cell|hardware] \
        [params_file:=...] [record:=true]

mode sim (default): cdpr_sim_node, cdpr_force_node, cdpr_viz_node (markers for
RViz/Foxglove) and the MCAP recorder with one params YAML (the paper's r = 2 rescue by
default). mode cell: the same rescue on the ros2_control interface, the sim as the hardware
stand-in (/joint_states, effort commands) and the force node on forward kinematics with its
own break detector. mode hardware: no sim; the force node on a real cell's /joint_states,
breaks from its detector and from drive faults on /cdpr/cable_break (docs/cell.md). On this
pip-only machine `python -m cdpr_tools.demo [--cell]` does the same without launch.

The sim and the force node are required: when one exits (the sim at the end of its run, or
on a bad configuration, exit 2), the launch stops the others with SIGINT, so the recorder
closes its bag, as the demo does. The viz node and the recorder are not: their end leaves
the control running (docs/cli.md).
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

# Per mode: the sim's interface (hardware: no sim is started) and the force node's state
# and break sources.
MODES = {
    "sim": {"interface": "platform_state", "state_source": "platform_state", "break": "event"},
    "cell": {"interface": "cell", "state_source": "joint_states", "break": "detector"},
    "hardware": {"interface": "platform_state", "state_source": "joint_states", "break": "both"},
}
# IfCondition's words for true (evaluate_condition_expression: stripped, lower case): the
# sim's listener count must count the recorder exactly when IfCondition starts it.
TRUE_WORDS = ("true", "1")


def _pick(key: str) -> PythonExpression:
    """The MODES entry of the chosen mode, as a launch-time expression."""
    table = {m: v[key] for m, v in MODES.items()}
    return PythonExpression([repr(table), "['", LaunchConfiguration("mode"), "']"])


def _required(name: str) -> list[Shutdown]:
    """on_exit of a node the run cannot go on without: end the launch (SIGINT to the rest)."""
    return [Shutdown(reason=f"{name} exited")]


SIM_NODES = ["/cdpr_force_node", "/cdpr_sim_node", "/cdpr_viz_node"]
HW_NODES = ["/cdpr_force_node"]


def _recorder(params: LaunchConfiguration, condition: IfCondition, nodes: list[str]) -> Node:
    return Node(
        package="cdpr_control",
        executable="recorder",
        name="cdpr_recorder",
        arguments=["--param-nodes", *nodes],
        # at the end launch sends SIGINT, then SIGTERM after sigterm_timeout (5 s by default)
        # and SIGKILL after sigkill_timeout: on a loaded machine draining and closing the bag
        # took longer than 5 s, so it gets 30 s for each step
        sigterm_timeout="30",
        sigkill_timeout="30",
        parameters=[params],
        output="screen",
        condition=condition,
    )


def generate_launch_description() -> LaunchDescription:
    share = Path(get_package_share_directory("cdpr_control"))
    params = LaunchConfiguration("params_file")
    mode = LaunchConfiguration("mode")
    record = LaunchConfiguration("record")
    # The sim holds until its listeners are matched (wait_for_subscribers): on its states the
    # force node, the viz node and, when recording, the recorder; in cell mode on
    # /joint_states the force node and the recorder (the viz node draws the ground truth).
    listeners = ParameterValue(
        PythonExpression(
            [
                "(1 if '", mode, "' == 'cell' else 2) + (1 if '", record,
                f"'.strip().lower() in {TRUE_WORDS!r} else 0)",
            ]
        ),
        value_type=int,
    )  # fmt: skip
    sim_mode = PythonExpression(["'", mode, "' != 'hardware'"])
    with_sim = IfCondition(sim_mode)
    recording = ["'", record, f"'.strip().lower() in {TRUE_WORDS!r}"]
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "mode",
                default_value="sim",
                choices=list(MODES),
                description="sim: the README rescue; cell: the rescue on the ros2_control "
                "interface (sim as the stand-in); hardware: a real cell, no sim",
            ),
            DeclareLaunchArgument(
                "params_file",
                default_value=str(share / "config" / "params" / "paper_r2_rescue.yaml"),
                description="params YAML for the nodes",
            ),
            DeclareLaunchArgument("record", default_value="true", description="run the recorder"),
            Node(
                package="cdpr_control",
                executable="sim_node",
                name="cdpr_sim_node",
                on_exit=_required("cdpr_sim_node"),
                parameters=[
                    params,
                    {"wait_for_subscribers": listeners, "interface": _pick("interface")},
                ],
                output="screen",
                condition=with_sim,
            ),
            Node(
                package="cdpr_control",
                executable="force_node",
                name="cdpr_force_node",
                on_exit=_required("cdpr_force_node"),
                parameters=[
                    params,
                    {"state_source": _pick("state_source"), "break_source": _pick("break")},
                ],
                output="screen",
            ),
            Node(
                package="cdpr_control",
                executable="viz_node",
                name="cdpr_viz_node",
                parameters=[params],
                output="screen",
                condition=with_sim,  # it draws the sim's PlatformState
            ),
            # the recorder stores the parameters of the nodes this mode starts (no sim, no viz
            # node in hardware mode: asking for them would only end in a warning)
            _recorder(
                params, IfCondition(PythonExpression([*recording, " and ", sim_mode])), SIM_NODES
            ),
            _recorder(
                params, IfCondition(PythonExpression([*recording, " and not ", sim_mode])), HW_NODES
            ),
        ]
    )
