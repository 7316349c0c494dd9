"""Launch the orstereo_ros stereo_node with stereo_image_proc-style topic names.

ros2 launch orstereo_ros orstereo.launch.py namespace:=stereo left_namespace:=left \
    right_namespace:=right params_file:=<yaml>
gives /stereo/disparity, /stereo/points2, ... from /stereo/left/image_rect etc.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(
        get_package_share_directory('orstereo_ros'), 'config', 'orstereo.yaml')
    namespace = LaunchConfiguration('namespace')
    left_ns = LaunchConfiguration('left_namespace')
    right_ns = LaunchConfiguration('right_namespace')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node and its topics'),
        DeclareLaunchArgument('left_namespace', default_value='left',
                              description='namespace of the left image_rect/camera_info'),
        DeclareLaunchArgument('right_namespace', default_value='right',
                              description='namespace of the right image_rect/camera_info'),
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='YAML file with the node parameters'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='use /clock (bag replay)'),
        Node(
            package='orstereo_ros',
            executable='stereo_node',
            name='stereo_node',
            namespace=namespace,
            output='screen',
            parameters=[LaunchConfiguration('params_file'),
                        {'use_sim_time': LaunchConfiguration('use_sim_time')}],
            remappings=[
                ('left/image_rect', PathJoinSubstitution([left_ns, 'image_rect'])),
                ('left/camera_info', PathJoinSubstitution([left_ns, 'camera_info'])),
                ('right/image_rect', PathJoinSubstitution([right_ns, 'image_rect'])),
                ('right/camera_info', PathJoinSubstitution([right_ns, 'camera_info'])),
            ],
        ),
    ])
