"""
Prototype, now in the package: the node's output messages serialised straight from numpy.

``joints_3d`` and ``part_lengths`` are fixed-layout messages, so their CDR bytes can be built
from the numpy arrays with one ``tobytes()`` instead of 17 ``Pose`` objects assigned field by
field; rclpy publishes ``bytes`` as they are (``Publisher.publish`` -> ``publish_raw``), and
the replay can hand the same bytes to the rosbags writer instead of ``serialize_cdr``.
``check()`` proves rclpy deserialises the bytes to the very messages ``conversions`` builds
today (``test/test_conversions.py`` does it for the package's
``conversions.joints_to_pose_array_cdr``, ``lengths_to_multiarray_cdr`` and
``keypoints_from_cdr``, which this script now uses); ``compare()`` times the three ways
(field by field, reused message objects, raw bytes).
Run: ``PYTHONPATH=. .venv/bin/python benchmarks/fast_messages.py``.
"""

import sys
import time

from jointed_motion_ros import conversions
import numpy as np

_NS = 1_000_000_000

# The fast paths now live in the package; the old prototype names are kept for the scripts.
pose_array_cdr = conversions.joints_to_pose_array_cdr
multiarray_cdr = conversions.lengths_to_multiarray_cdr
keypoints_from_cdr = conversions.keypoints_from_cdr


def check() -> None:
    """
    Assert rclpy reads the bytes back as the messages the conversions builders make.

    (Not a byte comparison: rclpy leaves CDR padding bytes uninitialised.)
    """
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Float64MultiArray
    types = conversions.rclpy_message_types()
    rng = np.random.default_rng(0)

    def fields(msg: PoseArray) -> tuple:
        values = [(p.position.x, p.position.y, p.position.z, p.orientation.x,
                   p.orientation.y, p.orientation.z, p.orientation.w) for p in msg.poses]
        return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
                np.array(values).reshape(-1, 7))

    for joints_count, frame_id in ((17, 'camera_optical_frame'), (25, ''), (1, 'abc'), (0, 'x')):
        joints = rng.normal(size=(joints_count, 3))
        if joints_count > 2:
            joints[2] = np.nan
        quaternions = rng.normal(size=(joints_count, 4))
        for stamp_ns in (0, 1_234_567_890_123, 5 * _NS - 1):
            msg = conversions.joints_to_pose_array(types, stamp_ns, frame_id, joints,
                                                   quaternions)
            raw = pose_array_cdr(stamp_ns, frame_id, joints, quaternions)
            assert len(raw) == len(serialize_message(msg))
            expected, got = fields(msg), fields(deserialize_message(raw, PoseArray))
            assert expected[:3] == got[:3], (expected[:3], got[:3])
            np.testing.assert_array_equal(expected[3], got[3])
            stamp, name, pixels, confidences = keypoints_from_cdr(serialize_message(msg))
            reference = conversions.pose_array_to_keypoints(msg)
            assert (stamp, name) == reference[:2]
            np.testing.assert_array_equal(pixels, reference[2])
            np.testing.assert_array_equal(confidences, reference[3])
        lengths = rng.uniform(size=max(joints_count - 1, 0))
        msg = conversions.lengths_to_multiarray(types, lengths)
        raw = multiarray_cdr(lengths)
        back = deserialize_message(raw, Float64MultiArray)
        assert len(raw) == len(serialize_message(msg))
        assert [(d.label, d.size, d.stride) for d in back.layout.dim] == \
            [(d.label, d.size, d.stride) for d in msg.layout.dim]
        assert back.layout.data_offset == 0 and list(back.data) == list(msg.data)


class ReusedPoseArray:
    """The other way: one PoseArray with J poses, refilled per frame (publish copies it)."""

    def __init__(self, types, joints: int) -> None:
        """Build the message once."""
        self.msg = types.PoseArray()
        self.msg.poses = [types.Pose() for _ in range(joints)]

    def fill(self, stamp_ns: int, frame_id: str, joints: np.ndarray, orientations: np.ndarray):
        """Refill and return the message."""
        msg = self.msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), _NS)
        msg.header.frame_id = frame_id
        for pose, (x, y, z), (qx, qy, qz, qw) in zip(msg.poses, joints.tolist(),
                                                     orientations.tolist()):
            position, orientation = pose.position, pose.orientation
            position.x, position.y, position.z = x, y, z
            orientation.x, orientation.y, orientation.z, orientation.w = qx, qy, qz, qw
        return msg


def compare(frames: int = 3000) -> dict:
    """Return microseconds per 17-joint message: three ways to write, two to read."""
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message, serialize_message
    types = conversions.rclpy_message_types()
    rng = np.random.default_rng(1)
    joints = rng.normal(size=(17, 3))
    quaternions = rng.normal(size=(17, 4))
    reused = ReusedPoseArray(types, 17)
    keypoints_raw = serialize_message(conversions.joints_to_pose_array(
        types, 0, 'cam', joints, quaternions))
    results = {}
    ways = {
        'field by field (conversions today) + serialize': lambda t: serialize_message(
            conversions.joints_to_pose_array(types, t, 'cam', joints, quaternions)),
        'reused message object + serialize': lambda t: serialize_message(
            reused.fill(t, 'cam', joints, quaternions)),
        'CDR bytes from numpy': lambda t: pose_array_cdr(t, 'cam', joints, quaternions),
        'read keypoints: deserialize + pose_array_to_keypoints': lambda t: (
            conversions.pose_array_to_keypoints(deserialize_message(keypoints_raw, PoseArray))),
        'read keypoints: keypoints_from_cdr (raw subscription)': lambda t: (
            keypoints_from_cdr(keypoints_raw)),
    }
    for name, build in ways.items():
        started = time.perf_counter()
        for t in range(frames):
            build(t)
        results[name] = (time.perf_counter() - started) / frames * 1e6
    return results


def main() -> int:
    """Check the bytes, then print the timings."""
    check()
    print('rclpy reads the bytes back as the messages of the conversions builders')
    for name, micros in compare().items():
        print(f'{micros:8.1f} us  {name}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
