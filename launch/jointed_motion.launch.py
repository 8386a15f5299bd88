r"""
Start jointed_motion_node with the package's config/params.yaml.

Launch arguments: ``params_file`` (default: the installed config/params.yaml), the five input
topics (``keypoints``, ``reference_depth``, ``camera_info``, ``depth_image``,
``depth_camera_info``: what each of the node's relative input names is remapped to),
``namespace`` and ``use_sim_time``. For example, a 2D detector and a RealSense::

    ros2 launch jointed_motion_ros jointed_motion.launch.py \
        keypoints:=/my_detector/keypoints \
        camera_info:=/camera/camera/color/camera_info \
        depth_image:=/camera/camera/aligned_depth_to_color/image_raw \
        depth_camera_info:=/camera/camera/aligned_depth_to_color/camera_info

(with ``reference_depth_source: depth_image`` in the params file).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = 'jointed_motion_ros'
INPUT_TOPICS = ('keypoints', 'reference_depth', 'camera_info', 'depth_image',
                'depth_camera_info')
"""The node's input topics (relative names), each a launch argument of the same name."""


def generate_launch_description() -> LaunchDescription:
    """Return the launch description: the arguments, then the node."""
    params_file = os.path.join(get_package_share_directory(PACKAGE), 'config', 'params.yaml')
    arguments = [
        DeclareLaunchArgument('params_file', default_value=params_file,
                              description='YAML file of jointed_motion_node parameters'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node and its topics'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='use /clock (true when playing a bag)'),
    ]
    arguments += [DeclareLaunchArgument(topic, default_value=topic,
                                        description=f'topic the node reads as {topic}')
                  for topic in INPUT_TOPICS]
    node = Node(
        package=PACKAGE, executable='jointed_motion_node', name='jointed_motion_node',
        namespace=LaunchConfiguration('namespace'), output='screen', emulate_tty=True,
        parameters=[LaunchConfiguration('params_file'),
                    {'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'),
                                                    value_type=bool)}],
        remappings=[(topic, LaunchConfiguration(topic)) for topic in INPUT_TOPICS])
    return LaunchDescription(arguments + [node])
