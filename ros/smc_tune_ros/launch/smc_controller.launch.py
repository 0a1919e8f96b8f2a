"""Start the controller with an exported parameter file.

    ros2 launch smc_tune_ros smc_controller.launch.py params_file:=/path/to/gains.yaml [use_sim_time:=true]
        [enable_stamped_cmd_vel:=true|false] [fixed_frame:=odom|map] [pose_source:=tf|odom] [namespace:=ns]
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    # TwistStamped on every distribution but Humble, as turtlebot3_bringup's enable_stamped_cmd_vel.
    stamped = (os.environ.get("ROS_DISTRO") or "").lower() not in ("", "foxy", "galactic", "humble")
    args = [
        DeclareLaunchArgument("params_file", description="the parameter file smc-tune export wrote (gains.yaml)"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="true in Gazebo or with ros2 bag play --clock"),
        DeclareLaunchArgument("enable_stamped_cmd_vel", default_value="true" if stamped else "false",
                              description="TwistStamped (true) or Twist (false) on cmd_vel"),
        DeclareLaunchArgument("fixed_frame", default_value="odom", description="odom, or map under AMCL"),
        DeclareLaunchArgument("pose_source", default_value="tf", description="tf (odom topic as fallback) or odom"),
        DeclareLaunchArgument("namespace", default_value="", description="the robot's namespace"),
    ]
    node = Node(
        package="smc_tune_ros", executable="smc_controller", name="smc_controller", output="screen",
        namespace=LaunchConfiguration("namespace"),
        parameters=[LaunchConfiguration("params_file"),
                    {"use_sim_time": ParameterValue(LaunchConfiguration("use_sim_time"), value_type=bool),
                     "enable_stamped_cmd_vel": ParameterValue(LaunchConfiguration("enable_stamped_cmd_vel"),
                                                              value_type=bool),
                     "fixed_frame": LaunchConfiguration("fixed_frame"),
                     "pose_source": LaunchConfiguration("pose_source")}],
    )
    return LaunchDescription(args + [node])
