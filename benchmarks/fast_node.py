"""
Prototype: the live node with raw (CDR) keypoints in and joints_3d / part_lengths out.

``JointedMotionNode`` unchanged but for the two message conversions that dominate its
profile: the keypoints subscription is raw and read with ``conversions.keypoints_from_cdr``
(no 17 Pose objects), and the outputs are published as bytes from
``conversions.joints_to_pose_array_cdr`` / ``lengths_to_multiarray_cdr``.
``throughput.py --prototype`` measures it beside the node and the relay, to show what
moving these into ``node.py`` would give (``conversions.py`` has them now). Same parameters
and command line as ``jointed_motion_node``; ``--events-executor`` (before ``--ros-args``)
spins with rclpy's experimental EventsExecutor instead of the default
SingleThreadedExecutor.
"""

import sys
from typing import Any, List

from geometry_msgs.msg import PoseArray
from jointed_motion_ros import visuals
from jointed_motion_ros.conversions import joints_to_pose_array_cdr as pose_array_cdr
from jointed_motion_ros.conversions import keypoints_from_cdr
from jointed_motion_ros.conversions import lengths_to_multiarray_cdr as multiarray_cdr
from jointed_motion_ros.node import JointedMotionNode
from jointed_motion_ros.pipeline import FrameResult
import rclpy
from rclpy.executors import ExternalShutdownException


class FastNode(JointedMotionNode):
    """The node with raw keypoints in and serialised outputs."""

    def __init__(self, **kwargs: Any) -> None:
        """Build the node, then swap its keypoints subscription for a raw one (same QoS)."""
        super().__init__(**kwargs)
        qos = self._keypoints_sub.qos_profile
        self.destroy_subscription(self._keypoints_sub)
        self._keypoints_sub = self.create_subscription(
            PoseArray, 'keypoints', self._guard(self._on_keypoints_raw), qos, raw=True)

    def _on_keypoints_raw(self, raw: bytes) -> None:
        self._inputs['keypoints'] += 1
        stamp_ns, frame_id, pixels, confidences = keypoints_from_cdr(raw)
        self._last_input_ns = stamp_ns
        self._publish(self.pipeline.on_keypoints(stamp_ns, frame_id, pixels, confidences))

    def _publish(self, results: List[FrameResult]) -> None:
        for result in results:
            self._last_result = result
            self._last_frame_id = result.frame_id
            self._joints_pub.publish(pose_array_cdr(result.stamp_ns, result.frame_id,
                                                    result.joints, result.orientations))
            self._lengths_pub.publish(multiarray_cdr(result.lengths))
            if self._publish_markers and self._markers_pub.get_subscription_count() > 0:
                self._markers_pub.publish(visuals.skeleton_markers(
                    result.stamp_ns, result.frame_id, result.joints, self._part_start,
                    self._part_end, reference=self.pipeline.skeleton.reference,
                    scale=self._marker_scale))


def main() -> int:
    """Run until SIGINT / SIGTERM; save the state; return 0."""
    events = '--events-executor' in sys.argv
    rclpy.init(args=[a for a in sys.argv if a != '--events-executor'])
    node = None
    try:
        node = FastNode()
        if events:
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
            executor.add_node(node)
            executor.spin()
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
