"""
Prototype: the node's output messages serialised straight from numpy (for conversions.py).

``joints_3d`` and ``part_lengths`` are fixed-layout messages, so their CDR bytes can be built
from the numpy arrays with one ``tobytes()`` instead of 17 ``Pose`` objects assigned field by
field; rclpy publishes ``bytes`` as they are (``Publisher.publish`` -> ``publish_raw``), and
the replay can hand the same bytes to the rosbags writer instead of ``serialize_cdr``.
``check()`` proves rclpy deserialises the bytes to the very messages ``conversions`` builds
today; ``compare()`` times the three ways (field by field, reused message
objects, raw bytes). Run: ``PYTHONPATH=. .venv/bin/python benchmarks/fast_messages.py``.
"""

import struct
import sys
import time

import numpy as np

_ENCAPSULATION = b'\x00\x01\x00\x00'  # CDR, little endian
_NS = 1_000_000_000


def _pad(buffer: bytearray, alignment: int) -> None:
    """Pad ``buffer`` (encapsulation included) to ``alignment`` bytes of the CDR payload."""
    buffer.extend(b'\x00' * (-(len(buffer) - 4) % alignment))


def _header(buffer: bytearray, stamp_ns: int, frame_id: str) -> None:
    sec, nanosec = divmod(int(stamp_ns), _NS)
    name = frame_id.encode('utf-8') + b'\x00'
    buffer.extend(struct.pack('<iII', sec, nanosec, len(name)))
    buffer.extend(name)


def pose_array_cdr(stamp_ns: int, frame_id: str, joints: np.ndarray,
                   orientations: np.ndarray) -> bytes:
    """Return the CDR bytes of a joints_3d PoseArray: pose i = joint i, orientation i."""
    joints = np.asarray(joints, dtype='<f8').reshape(-1, 3)
    orientations = np.asarray(orientations, dtype='<f8').reshape(-1, 4)
    if len(joints) != len(orientations):
        raise ValueError(f'{len(joints)} joints but {len(orientations)} orientations')
    buffer = bytearray(_ENCAPSULATION)
    _header(buffer, stamp_ns, frame_id)
    _pad(buffer, 4)
    buffer.extend(struct.pack('<I', len(joints)))
    if len(joints):
        _pad(buffer, 8)
        buffer.extend(np.hstack([joints, orientations]).tobytes())
    return bytes(buffer)


def multiarray_cdr(lengths: np.ndarray) -> bytes:
    """Return the CDR bytes of a part_lengths Float64MultiArray (one dim labelled 'parts')."""
    data = np.asarray(lengths, dtype='<f8').reshape(-1)
    count = int(data.size)
    label = b'parts\x00'
    buffer = bytearray(_ENCAPSULATION)
    buffer.extend(struct.pack('<II', 1, len(label)))
    buffer.extend(label)
    _pad(buffer, 4)
    buffer.extend(struct.pack('<IIII', count, count, 0, count))
    if count:
        _pad(buffer, 8)
        buffer.extend(data.tobytes())
    return bytes(buffer)


def keypoints_from_cdr(raw: bytes) -> tuple:
    """
    Read a keypoints PoseArray from its CDR bytes (a raw subscription), without messages.

    Return ``(stamp_ns, frame_id, pixels (J, 2), confidences (J,))`` as
    ``conversions.pose_array_to_keypoints`` does. Raises ValueError on truncated bytes.
    """
    if len(raw) < 20 or raw[:2] != b'\x00\x01':
        raise ValueError('not a little-endian CDR message')
    sec, nanosec, size = struct.unpack_from('<iII', raw, 4)
    end = 16 + size
    if size < 1 or end > len(raw):
        raise ValueError('truncated frame_id')
    frame_id = raw[16:end - 1].decode('utf-8')
    offset = end + (-(end - 4) % 4)
    (count,) = struct.unpack_from('<I', raw, offset)
    offset += 4
    if count:
        offset += -(offset - 4) % 8
    values = np.frombuffer(raw, dtype='<f8', count=7 * count, offset=offset).reshape(count, 7)
    return (sec * _NS + nanosec, frame_id, values[:, :2].astype(float),
            values[:, 2].astype(float))


def check() -> None:
    """
    Assert rclpy reads the bytes back as the messages the conversions builders make.

    (Not a byte comparison: rclpy leaves CDR padding bytes uninitialised.)
    """
    from geometry_msgs.msg import PoseArray
    from jointed_motion_ros import conversions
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
    from jointed_motion_ros import conversions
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
