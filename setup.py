"""ament_python package primitive_wbc: three nodes and their pure-Python cores."""

from glob import glob

from setuptools import find_packages, setup

package_name = "primitive_wbc"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(
        include=[
            "primitive_wbc",
            "primitive_wbc.*",
            "motion_primitive_pkg",
            "motion_primitive_pkg.*",
            "wbc_controller_pkg",
            "wbc_controller_pkg.*",
            "sim_bridge_pkg",
            "sim_bridge_pkg.*",
        ]
    ),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/presets", glob("config/presets/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="primitive_wbc developers",
    maintainer_email="dev@primitive-wbc.org",
    description="Motion primitives, goal-conditioned synthesis and whole-body force control.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            # the three nodes (ros2 run primitive_wbc <name>)
            "sim_bridge = sim_bridge_pkg.sim_bridge_node:main",
            "torque_controller = wbc_controller_pkg.torque_controller_node:main",
            "primitive_server = motion_primitive_pkg.primitive_server_node:main",
            # sim_bridge + torque_controller in one process (the bring-up's default)
            "primitive_wbc_loop = primitive_wbc.composed:main",
            # what the ros2 CLI would do on a pip install
            "primitive_wbc_bringup = primitive_wbc.bringup:main",
            "primitive_wbc_goal = primitive_wbc.goal_cli:main",
            "primitive_wbc_record = primitive_wbc.recorder_node:main",
            "primitive_wbc_replay = primitive_wbc.replay:main",
            "primitive_wbc_bag_info = primitive_wbc.bag_info:main",
            "primitive_wbc_loop_check = primitive_wbc.loop_check:main",
            # the main job
            "primitive_wbc_demo = primitive_wbc.demo:main",
        ],
    },
)
