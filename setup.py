import os
from glob import glob

from setuptools import Extension, setup

package_name = "cdpr_control"

# Headers and libraries of the nodes' real-time I/O (cdpr_ros_common/csrc/rt_io.c): Jazzy
# installs each package's headers under <prefix>/include/<package>/ (apt: /opt/ros/jazzy,
# here: .venv and install/cdpr_msgs); colcon puts the prefixes on AMENT_PREFIX_PATH.
_RT_IO_HEADERS = [
    "rcl", "rcutils", "rmw", "rosidl_runtime_c", "rosidl_typesupport_interface",
    "rosidl_dynamic_typesupport", "rcl_yaml_param_parser", "type_description_interfaces",
    "service_msgs", "builtin_interfaces", "std_msgs", "geometry_msgs", "sensor_msgs", "cdpr_msgs",
]  # fmt: skip
_RT_IO_LIBS = [
    "rcl", "rcutils", "rosidl_runtime_c", "cdpr_msgs__rosidl_generator_c",
    "std_msgs__rosidl_generator_c", "sensor_msgs__rosidl_generator_c",
]  # fmt: skip


def _rt_io_extension() -> list[Extension]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    include = {}
    for pkg in _RT_IO_HEADERS:
        for prefix in prefixes:
            if os.path.isdir(os.path.join(prefix, "include", pkg, pkg)):
                include[pkg] = os.path.join(prefix, "include", pkg)
                break
    if len(include) < len(_RT_IO_HEADERS):
        missing = sorted(set(_RT_IO_HEADERS) - set(include))
        print(f"cdpr_control: no real-time I/O (rclpy path only): headers missing {missing}")
        return []
    lib_dirs = sorted({os.path.join(p, "lib") for p in prefixes if os.path.isdir(p)})
    return [
        Extension(
            "cdpr_ros_common._rt_io",
            sources=["cdpr_ros_common/csrc/rt_io.c"],
            include_dirs=list(dict.fromkeys(include.values())),
            library_dirs=lib_dirs,
            runtime_library_dirs=lib_dirs,
            libraries=_RT_IO_LIBS,
            extra_compile_args=["-O2"],
            optional=True,  # a failed build leaves the force node on the rclpy path
        )
    ]


setup(
    name=package_name,
    version="0.3.2",
    packages=[
        "cdpr_core",
        "cdpr_ros_common",
        "cdpr_force_node",
        "cdpr_sim_node",
        "cdpr_viz_node",
        "cdpr_tools",
        "cdpr_tools.scenario",
    ],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config/robots", glob("config/robots/*.yaml")),
        ("share/" + package_name + "/config/params", glob("config/params/*.yaml")),
        ("share/" + package_name + "/config/scenarios", glob("config/scenarios/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/config/foxglove", glob("config/foxglove/*.json")),
        ("share/" + package_name + "/config/ros2_control", glob("config/ros2_control/*.yaml")),
    ],
    # The compiled twin of the 2 kHz distribution path, loaded with ctypes (no Python API):
    # cdpr_core/compiled.py. Built in place by scripts/setup.sh, installed by colcon.
    ext_modules=[
        Extension(
            "cdpr_core._distribute",
            sources=[
                "cdpr_core/csrc/distribute.c",
                "cdpr_core/csrc/controller.c",
                "cdpr_core/csrc/fk.c",
            ],
            extra_compile_args=["-O3", "-fno-math-errno"],
            libraries=["m"],
        ),
        *_rt_io_extension(),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="CDPR force-control developers",
    maintainer_email="dev@example.com",
    description="Force control for cable-driven parallel robots (ROS 2 Jazzy).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_node = cdpr_sim_node.node:main",
            "viz_node = cdpr_viz_node.node:main",
            "force_node = cdpr_force_node.node:main",
            "recorder = cdpr_tools.recorder:main",
            "replay = cdpr_tools.replay:main",
            "whatif = cdpr_tools.whatif:main",
            "param = cdpr_tools.param_tool:main",
            "scenario = cdpr_tools.scenario:main",
            "baginfo = cdpr_tools.baginfo:main",
            "bagrecover = cdpr_tools.bagrecover:main",
            "marker_plot = cdpr_tools.marker_plot:main",
            "cell_config = cdpr_tools.cell_config:main",
        ],
    },
)
