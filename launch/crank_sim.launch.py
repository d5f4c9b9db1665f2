"""Launch the crank_sim simulator, spectrum and (optionally) recorder nodes.

Usage, after ``colcon build --packages-select crank_sim`` and
``source install/setup.bash``::

    ros2 launch crank_sim crank_sim.launch.py
    ros2 launch crank_sim crank_sim.launch.py record:=true bag_dir:=/tmp/crank_bag
    ros2 launch crank_sim crank_sim.launch.py params_file:=/path/to/my.yaml

All nodes run in the ``/crank`` namespace. The simulator node is named
``crank_sim`` and reads its parameters from the installed
``share/crank_sim/config/twinair.yaml`` unless ``params_file`` is given.
Needs ``launch`` and ``launch_ros`` (a full ROS 2 install; they are not on PyPI).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NAMESPACE = "/crank"


def generate_launch_description():
    share = get_package_share_directory("crank_sim")
    default_params = os.path.join(share, "config", "twinair.yaml")

    params_file = LaunchConfiguration("params_file")
    record = LaunchConfiguration("record")
    bag_dir = LaunchConfiguration("bag_dir")

    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "params_file",
                default_value=default_params,
                description="YAML parameters file for the simulator node",
            ),
            DeclareLaunchArgument(
                "record",
                default_value="false",
                description="Start the recorder node (rosbag2-compatible MCAP)",
            ),
            DeclareLaunchArgument(
                "bag_dir",
                default_value="",
                description="Output bag directory for the recorder node "
                "(default: a new crank_bag_<date>-<time>)",
            ),
            Node(
                package="crank_sim",
                executable="simulator_node",
                name="crank_sim",
                namespace=NAMESPACE,
                parameters=[params_file],
                output="screen",
                emulate_tty=True,
            ),
            Node(
                package="crank_sim",
                executable="spectrum_node",
                name="spectrum_node",
                namespace=NAMESPACE,
                output="screen",
                emulate_tty=True,
            ),
            Node(
                package="crank_sim",
                executable="recorder_node",
                name="recorder",
                namespace=NAMESPACE,
                parameters=[{"bag_dir": bag_dir}],
                condition=IfCondition(record),
                output="screen",
                emulate_tty=True,
            ),
        ]
    )
