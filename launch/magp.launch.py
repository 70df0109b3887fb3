"""Start magp_node with a params file and the shared-memory Fast DDS profile.

    ros2 launch magp_ros magp.launch.py
    ros2 launch magp_ros magp.launch.py params_file:=/path/to/params.yaml

``params_file`` defaults to the installed share/magp_ros/config/magp.yaml (every parameter at
its default); share/magp_ros/config also holds rgbd_camera.yaml and head_wrist.yaml.
FASTRTPS_DEFAULT_PROFILES_FILE is set to the installed config/fastdds_shm.xml for the node,
so images, clouds and tokens cross to other processes on the machine through shared memory
(give the cameras' drivers and the consumers the same profile; see the XML). It only applies
with RMW_IMPLEMENTATION=rmw_fastrtps_cpp, Jazzy's default.

Needs the ROS 2 `launch` and `launch_ros` packages (ros-jazzy-launch-ros). Without them the
file still imports (generate_launch_description then says what is missing), so tools and tests
can read it.
"""

import os

try:
    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node
except ImportError as exc:  # no launch / launch_ros here
    _MISSING = exc
else:
    _MISSING = None

PACKAGE = 'magp_ros'
EXECUTABLE = 'magp_node'
PARAMS_ARGUMENT = 'params_file'
PROFILES_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
PROFILES_FILE = 'fastdds_shm.xml'
DEFAULT_PARAMS_FILE = 'magp.yaml'


def generate_launch_description():
    if _MISSING is not None:
        raise RuntimeError(f'magp.launch.py needs the ROS 2 launch and launch_ros packages '
                           f'(ros-jazzy-launch-ros): {_MISSING}')
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    return LaunchDescription([
        DeclareLaunchArgument(
            PARAMS_ARGUMENT, default_value=os.path.join(config, DEFAULT_PARAMS_FILE),
            description='ROS 2 params file for magp_node (share/magp_ros/config has '
                        'magp.yaml, rgbd_camera.yaml, head_wrist.yaml)'),
        # Set for this launch's processes: the node's DDS participant reads it at start.
        SetEnvironmentVariable(PROFILES_VARIABLE, os.path.join(config, PROFILES_FILE)),
        Node(
            package=PACKAGE,
            executable=EXECUTABLE,
            name=EXECUTABLE,
            parameters=[LaunchConfiguration(PARAMS_ARGUMENT)],
            output='screen',
            emulate_tty=True,
        ),
    ])
