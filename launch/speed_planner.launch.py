"""
Launch the motion-sickness-aware speed planner with the package's parameter file.

Usage on a ROS 2 Jazzy install (after ``colcon build`` and sourcing the workspace)::

    ros2 launch ms_speed_planner speed_planner.launch.py
    ros2 launch ms_speed_planner speed_planner.launch.py path_topic:=/plan odom_topic:=/odom \
        use_sim_time:=true params_file:=/path/to/my_params.yaml

Arguments
---------
path_topic : str
    Topic of the nav_msgs/Path to follow (remapped onto the node's ``path``).
odom_topic : str
    Topic of the nav_msgs/Odometry of the vehicle (remapped onto ``odom``).
params_file : str
    ROS 2 parameter YAML; default ``<share>/config/ms_speed_planner.yaml``.
use_sim_time : bool
    Follow ``/clock`` (bag replay, simulators).
namespace : str
    Namespace of the node.
log_level : str
    rclcpp/rclpy logger level of the node (debug, info, warn, error).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """Return the launch description: one ``speed_planner_node`` with its parameters and remaps."""
    default_params = os.path.join(get_package_share_directory("ms_speed_planner"), "config",
                                  "ms_speed_planner.yaml")
    arguments = [
        DeclareLaunchArgument("path_topic", default_value="path",
                              description="nav_msgs/Path to plan the speed along"),
        DeclareLaunchArgument("odom_topic", default_value="odom",
                              description="nav_msgs/Odometry of the vehicle"),
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS 2 parameter file of the planner"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="Use /clock (bag replay, simulation)"),
        DeclareLaunchArgument("namespace", default_value="", description="Namespace of the node"),
        DeclareLaunchArgument("log_level", default_value="info", description="Logger level"),
    ]
    node = Node(
        package="ms_speed_planner",
        executable="speed_planner_node",
        name="speed_planner",
        namespace=LaunchConfiguration("namespace"),
        output="screen",
        emulate_tty=True,
        parameters=[
            LaunchConfiguration("params_file"),
            {"use_sim_time": ParameterValue(LaunchConfiguration("use_sim_time"), value_type=bool)},
        ],
        remappings=[
            ("path", LaunchConfiguration("path_topic")),
            ("odom", LaunchConfiguration("odom_topic")),
        ],
        arguments=["--ros-args", "--log-level", LaunchConfiguration("log_level")],
    )
    return LaunchDescription(arguments + [node])
