"""Jazzy launch file for cells with a full ROS 2 install:

    ros2 launch cdpr_control cdpr_rescue.launch.py [params_file:=...] [record:=true]

Starts cdpr_sim_node, cdpr_force_node, cdpr_viz_node (markers for RViz/Foxglove) and the
MCAP recorder with one params YAML (the paper's r = 2 rescue by default). On this pip-only
machine `python -m cdpr_tools.demo` does the same without launch.
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description() -> LaunchDescription:
    share = Path(get_package_share_directory("cdpr_control"))
    params = LaunchConfiguration("params_file")
    # The sim holds until its listeners are matched: the force node, the viz node and, when
    # recording, the recorder (the YAML's wait_for_subscribers counts force node + recorder,
    # what the README's ros2 run lines start; the viz node must not stand in for the recorder).
    listeners = ParameterValue(
        PythonExpression(["3 if '", LaunchConfiguration("record"), "'.lower() == 'true' else 2"]),
        value_type=int,
    )
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "params_file",
                default_value=str(share / "config" / "params" / "paper_r2_rescue.yaml"),
                description="params YAML for the sim and force nodes",
            ),
            DeclareLaunchArgument("record", default_value="true", description="run the recorder"),
            Node(
                package="cdpr_control",
                executable="sim_node",
                name="cdpr_sim_node",
                parameters=[params, {"wait_for_subscribers": listeners}],
                output="screen",
            ),
            Node(
                package="cdpr_control",
                executable="force_node",
                name="cdpr_force_node",
                parameters=[params],
                output="screen",
            ),
            Node(
                package="cdpr_control",
                executable="viz_node",
                name="cdpr_viz_node",
                parameters=[params],
                output="screen",
            ),
            Node(
                package="cdpr_control",
                executable="recorder",
                name="cdpr_recorder",
                parameters=[params],
                output="screen",
                condition=IfCondition(LaunchConfiguration("record")),
            ),
        ]
    )
