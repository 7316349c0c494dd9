"""ros.signals: the command-line tools' own arguments and the ROS arguments."""

from __future__ import annotations

from orstereo_ros.ros.signals import split_ros_args


def test_split_ros_args_keeps_the_tools_options_and_every_ros_args_block():
    argv = ['bag', '--remap', 'a:=b', '--ros-args', '-r', '__node:=x', '--', '--loop',
            '--ros-args', '-p', 'use_sim_time:=true']
    assert split_ros_args(argv) == (
        ['bag', '--remap', 'a:=b', '--loop'],
        ['--ros-args', '-r', '__node:=x', '--ros-args', '-p', 'use_sim_time:=true'])
    assert split_ros_args(['bag', '-m', 'a:=b']) == (['bag', '-m', 'a:=b'], [])
