"""The rig for ``ros2 launch``: ``ros2 launch mr_strut_hw rig.launch.py [params_file:=FILE] [bag:=DIR]``.

Starts the same four nodes with the same parameters as ``ros2 run mr_strut_hw bringup`` (one
parameter file for all, default share/mr_strut_hw/config/rig.yaml; the recorder's bag_path from
``bag``), plus ``bringup --manage-only``, which configures and activates the hw node once the
others are matched and deactivates it on Ctrl-C.  ``ros2 launch`` signals every process at once
on Ctrl-C: each stops safely on its own (the hw node's shutdown drives 0 A, the recorder closes
the bag), but not in the order the bring-up command keeps.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory("mr_strut_hw"), "config", "rig.yaml")
    params = LaunchConfiguration("params_file")
    bag = LaunchConfiguration("bag")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS parameter file with a section per node"),
        DeclareLaunchArgument("bag", default_value="rig_bag", description="bag directory to record (must not exist)"),
        Node(package="mr_strut_model", executable="observer_node", name="mr_strut_observer", namespace="/strut",
             parameters=[params], output="screen"),
        Node(package="mr_strut_controller", executable="controller_node", name="mr_strut_controller",
             namespace="/strut", parameters=[params], output="screen"),
        Node(package="mr_strut_hw", executable="recorder_node", name="mr_strut_recorder", namespace="/strut",
             parameters=[params, {"bag_path": bag}], output="screen"),
        Node(package="mr_strut_hw", executable="hw_node", name="mr_strut_hw", namespace="/strut",
             parameters=[params], output="screen"),
        Node(package="mr_strut_hw", executable="bringup", name="mr_strut_bringup", namespace="/strut",
             arguments=["--manage-only", "--params-file", params], output="screen"),
    ])
