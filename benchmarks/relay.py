"""
A bare rclpy relay: subscribe ``keypoints`` (PoseArray), publish the same message on ``joints_3d``.

The yardstick of ``timing table``: the least any Python perception node in this pipeline does
(deserialise a PoseArray, serialise it again), with the node's own QoS (input best effort,
keep last 10; output reliable, keep last 10). ``--depth N`` sets the input queue depth, as
``qos_overrides./keypoints.subscription.depth`` does for the node. Runs until SIGINT / SIGTERM.

Run: ``python -m benchmarks.relay [--depth 10]`` (with ROS_DOMAIN_ID and
ROS_AUTOMATIC_DISCOVERY_RANGE set).
"""

import argparse
import sys

from geometry_msgs.msg import PoseArray
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.RELIABLE)


def main() -> int:
    """Relay until shut down; return 0."""
    parser = argparse.ArgumentParser()
    parser.add_argument('--depth', type=int, default=10, help='input queue depth')
    args, ros_args = parser.parse_known_args()
    rclpy.init(args=[sys.argv[0]] + ros_args)
    node = rclpy.create_node('pose_array_relay')
    publisher = node.create_publisher(PoseArray, 'joints_3d', OUTPUT_QOS)
    input_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=args.depth,
                           reliability=ReliabilityPolicy.BEST_EFFORT)
    node.create_subscription(PoseArray, 'keypoints', publisher.publish, input_qos)
    node.get_logger().info('relaying keypoints -> joints_3d')
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
