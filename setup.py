from glob import glob

from setuptools import Extension, setup

package_name = "cdpr_control"

setup(
    name=package_name,
    version="0.1.0",
    packages=["cdpr_force_node", "cdpr_sim_node", "cdpr_tools"],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config/robots", glob("config/robots/*.yaml")),
        ("share/" + package_name + "/config/params", glob("config/params/*.yaml")),
        ("share/" + package_name + "/config/scenarios", glob("config/scenarios/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    # The compiled twin of the 2 kHz distribution path, loaded with ctypes (no Python API):
    # cdpr_force_node/compiled.py. Built in place by scripts/setup.sh, installed by colcon.
    ext_modules=[
        Extension(
            "cdpr_force_node._distribute",
            sources=["cdpr_force_node/csrc/distribute.c"],
            extra_compile_args=["-O3", "-fno-math-errno"],
            libraries=["m"],
        )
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
            "force_node = cdpr_force_node.node:main",
            "recorder = cdpr_tools.recorder:main",
            "replay = cdpr_tools.replay:main",
            "whatif = cdpr_tools.whatif:main",
            "param = cdpr_tools.param_tool:main",
            "scenario = cdpr_tools.scenario:main",
            "baginfo = cdpr_tools.baginfo:main",
        ],
    },
)
