"""Setup script of the jointed_motion_ros ament_python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'jointed_motion_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'README.md']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + ['config/pose_prior.npz']),
        ('share/' + package_name + '/config/skeletons', glob('config/skeletons/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    # Where pip is the installer: every third-party import (test_dependencies.py checks it).
    # rclpy, launch and the ROS message packages come from the ROS distribution (or the
    # ros-jazzy-* wheels), never from pip requirements of this package.
    install_requires=['setuptools', 'numpy', 'PyYAML', 'rosbags', 'matplotlib'],
    zip_safe=True,
    maintainer='jointed_motion_ros maintainers',
    maintainer_email='maintainers@jointed-motion.org',
    description='3D joints and part lengths of moving jointed objects from 2D keypoints.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'jointed_motion_node = jointed_motion_ros.node:main',
            'jointed_motion_replay = jointed_motion_ros.replay:cli',
        ],
    },
)
