"""Start the controller with an exported parameter file.

    ros2 launch smc_tune_ros smc_controller.launch.py params_file:=/path/to/gains.yaml [use_sim_time:=true]
        [cmd_vel_stamped:=auto|true|false] [fixed_frame:=odom|map]
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    args = [
        DeclareLaunchArgument("params_file", description="the parameter file smc-tune export wrote (gains.yaml)"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="true in Gazebo or with ros2 bag play --clock"),
        DeclareLaunchArgument("cmd_vel_stamped", default_value="auto",
                              description="TwistStamped on cmd_vel: auto (not on Humble), true or false"),
        DeclareLaunchArgument("fixed_frame", default_value="odom", description="odom, or map under AMCL"),
    ]
    node = Node(
        package="smc_tune_ros", executable="smc_controller", name="smc_controller", output="screen",
        parameters=[LaunchConfiguration("params_file"),
                    {"use_sim_time": LaunchConfiguration("use_sim_time"),
                     "cmd_vel_stamped": LaunchConfiguration("cmd_vel_stamped"),
                     "fixed_frame": LaunchConfiguration("fixed_frame")}],
    )
    return LaunchDescription(args + [node])
