"""Message readers and builders: rclpy messages and rosbags dataclasses give the same numbers."""

import math

from geometry_msgs.msg import PointStamped
from jointed_motion_ros import conversions
from jointed_motion_ros.camera import CameraInfoData
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.serde import SerdeError
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import CameraInfo

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINTS = np.array([[0.1, -0.2, 4.0], [np.nan, np.nan, np.nan], [0.3, 0.4, 4.5]])
ORIENTATIONS = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.6, 0.0, 0.8]])


def flavours():
    return [('rclpy', conversions.rclpy_message_types()),
            ('rosbags', conversions.rosbags_message_types(TYPESTORE))]


@pytest.mark.parametrize('ns, fields', [
    (0, (0, 0)), (1_500_000_001, (1, 500_000_001)), (-1, (-1, 999_999_999)),
    (1_797_173_000_123_456_789, (1_797_173_000, 123_456_789))])
def test_stamps_round_trip(ns, fields):
    assert conversions.ns_to_stamp_fields(ns) == fields
    stamp = conversions.rclpy_message_types().Time(sec=fields[0], nanosec=fields[1])
    assert conversions.stamp_to_ns(stamp) == ns


@pytest.mark.parametrize('name, types', flavours(), ids=['rclpy', 'rosbags'])
def test_joints_pose_array_round_trip_keeps_nan(name, types):
    msg = conversions.joints_to_pose_array(types, 12_000_000_345, 'cam', JOINTS, ORIENTATIONS)
    assert msg.header.frame_id == 'cam'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345)
    positions = np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses])
    np.testing.assert_array_equal(positions, JOINTS)
    quaternions = np.array([(p.orientation.x, p.orientation.y, p.orientation.z,
                             p.orientation.w) for p in msg.poses])
    np.testing.assert_array_equal(quaternions, ORIENTATIONS)
    # read back as keypoints: x, y = pixels, z = confidence
    stamp_ns, frame_id, pixels, confidences = conversions.pose_array_to_keypoints(msg)
    assert (stamp_ns, frame_id) == (12_000_000_345, 'cam')
    np.testing.assert_array_equal(pixels, JOINTS[:, :2])
    np.testing.assert_array_equal(confidences, JOINTS[:, 2])


def test_joints_need_one_orientation_each():
    with pytest.raises(ValueError, match='3 joints but 2 orientations'):
        conversions.joints_to_pose_array(conversions.rclpy_message_types(), 0, '', JOINTS,
                                         ORIENTATIONS[:2])


@pytest.mark.parametrize('name, types', flavours(), ids=['rclpy', 'rosbags'])
def test_lengths_multiarray(name, types):
    msg = conversions.lengths_to_multiarray(types, [0.25, math.nan, 0.5])
    assert len(msg.layout.dim) == 1
    dim = msg.layout.dim[0]
    assert (dim.label, dim.size, dim.stride) == ('parts', 3, 3)
    assert msg.layout.data_offset == 0
    np.testing.assert_array_equal(np.asarray(msg.data), [0.25, math.nan, 0.5])
    if name == 'rosbags':
        assert isinstance(msg.data, np.ndarray) and msg.data.dtype == np.float64


def test_rosbags_messages_carry_the_same_data_as_the_rclpy_ones():
    rclpy_types, rosbags_types = (types for _, types in flavours())
    for build in (lambda t: conversions.joints_to_pose_array(t, 5, 'cam', JOINTS, ORIENTATIONS),
                  lambda t: conversions.lengths_to_multiarray(t, [0.1, 0.2])):
        bag_msg = build(rosbags_types)
        # read the rclpy bytes with rosbags and write both the same way (padding may differ)
        from_rclpy = TYPESTORE.deserialize_cdr(serialize_message(build(rclpy_types)),
                                               bag_msg.__msgtype__)
        assert bytes(TYPESTORE.serialize_cdr(from_rclpy, bag_msg.__msgtype__)) == \
            bytes(TYPESTORE.serialize_cdr(bag_msg, bag_msg.__msgtype__))


def test_empty_pose_array_reads_as_zero_joints():
    msg = conversions.rclpy_message_types().PoseArray()
    _, _, pixels, confidences = conversions.pose_array_to_keypoints(msg)
    assert pixels.shape == (0, 2) and confidences.shape == (0,)


def test_depth_and_camera_info_readers_on_both_flavours():
    msg = PointStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 4
    msg.point.z = 2.5
    assert conversions.point_stamped_to_depth(msg) == (3_000_000_004, 2.5)
    info = CameraInfo()
    info.width, info.height, info.distortion_model = 640, 480, 'plumb_bob'
    info.d = [0.1, 0.0, 0.0, 0.0, 0.0]
    info.k = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [500.0, 0.0, 320.0, 0.0, 0.0, 500.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    info.binning_x = 2
    info.roi.x_offset, info.roi.width, info.roi.do_rectify = 10, 100, True
    data = conversions.camera_info_to_data(info)
    assert isinstance(data, CameraInfoData)
    assert (data.width, data.height, data.distortion_model) == (640, 480, 'plumb_bob')
    assert data.k == tuple(info.k) and data.d == tuple(info.d) and data.p == tuple(info.p)
    assert (data.binning_x, data.roi_x_offset, data.roi_width, data.roi_do_rectify) == \
        (2, 10, 100, True)
    bag = TYPESTORE.deserialize_cdr(serialize_message(info), 'sensor_msgs/msg/CameraInfo')
    assert conversions.camera_info_to_data(bag) == data


def test_input_builders_round_trip_through_the_readers_in_both_flavours():
    from jointed_motion_ros.camera import CameraInfoData
    from jointed_motion_ros.conversions import (camera_info_from_data, camera_info_to_data,
                                                depth_to_point_stamped, keypoints_to_pose_array,
                                                point_stamped_to_depth, pose_array_to_keypoints,
                                                rclpy_message_types, rosbags_message_types)
    from rosbags.typesys import get_typestore, Stores
    info = CameraInfoData(width=640, height=480, distortion_model='plumb_bob',
                          d=(0.1, -0.2, 0.001, 0.002, 0.03),
                          k=(500.0, 0.0, 320.0, 0.0, 505.0, 240.0, 0.0, 0.0, 1.0),
                          r=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                          p=(500.0, 0.0, 320.0, 0.0, 0.0, 505.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0),
                          binning_x=2, binning_y=1, roi_x_offset=4, roi_y_offset=6,
                          roi_width=320, roi_height=200, roi_do_rectify=True)
    pixels = np.array([[1.5, 2.5], [np.nan, 7.0], [100.0, 200.0]])
    confidences = np.array([0.9, 0.0, 1.0])
    for types in (rclpy_message_types(), rosbags_message_types(get_typestore(Stores.ROS2_JAZZY))):
        assert camera_info_to_data(camera_info_from_data(types, info, 5, 'cam')) == info
        stamp, depth = point_stamped_to_depth(depth_to_point_stamped(types, 123, 'cam', 2.5))
        assert (stamp, depth) == (123, 2.5)
        msg = keypoints_to_pose_array(types, 7_000_000_001, 'cam', pixels, confidences)
        stamp, frame_id, read_pixels, read_confidences = pose_array_to_keypoints(msg)
        assert (stamp, frame_id) == (7_000_000_001, 'cam')
        np.testing.assert_array_equal(read_pixels, pixels)
        np.testing.assert_array_equal(read_confidences, confidences)


# --- CDR bytes fast paths ---------------------------------------------------------------------

def _pose_fields(msg):
    values = [(p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
               p.orientation.z, p.orientation.w) for p in msg.poses]
    return (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec), msg.header.frame_id,
            np.array(values, dtype=np.float64).reshape(-1, 7))


def _assert_same_pose_array(got, expected):
    assert _pose_fields(got)[:3] == _pose_fields(expected)[:3]
    np.testing.assert_array_equal(_pose_fields(got)[3], _pose_fields(expected)[3])


CDR_CASES = [(count, frame_id, stamp_ns)
             for count in (0, 1, 2, 17, 25)
             for frame_id in ('', 'a', 'ab', 'abc', 'cam', 'camera_optical_frame', 'kamera_ü')
             for stamp_ns in (0, 1, 1_234_567_890_123, 5 * conversions.NS_PER_SEC - 1,
                              1_797_173_000_123_456_789, -1)]


def _joints(count, seed=0):
    rng = np.random.default_rng(seed + count)
    joints = rng.normal(size=(count, 3))
    orientations = rng.normal(size=(count, 4))
    if count > 2:
        joints[1] = np.nan
        orientations[2, 1] = np.nan
    return joints, orientations


@pytest.mark.parametrize('count, frame_id, stamp_ns', CDR_CASES)
def test_joints_cdr_bytes_deserialise_to_the_builders_message(count, frame_id, stamp_ns):
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message
    joints, orientations = _joints(count)
    raw = conversions.joints_to_pose_array_cdr(stamp_ns, frame_id, joints, orientations)
    assert isinstance(raw, bytes)
    expected = conversions.joints_to_pose_array(conversions.rclpy_message_types(), stamp_ns,
                                                frame_id, joints, orientations)
    assert len(raw) == len(serialize_message(expected))
    _assert_same_pose_array(deserialize_message(raw, PoseArray), expected)
    # rosbags: reads the same, and writes the very same bytes (its padding is zero too)
    bag_msg = conversions.joints_to_pose_array(conversions.rosbags_message_types(TYPESTORE),
                                               stamp_ns, frame_id, joints, orientations)
    _assert_same_pose_array(TYPESTORE.deserialize_cdr(raw, 'geometry_msgs/msg/PoseArray'),
                            bag_msg)
    assert raw == bytes(TYPESTORE.serialize_cdr(bag_msg, 'geometry_msgs/msg/PoseArray'))


@pytest.mark.parametrize('count', [0, 1, 2, 5, 16, 24])
def test_lengths_cdr_bytes_deserialise_to_the_builders_message(count):
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    lengths = np.random.default_rng(count).uniform(size=count)
    if count > 1:
        lengths[1] = np.nan
    raw = conversions.lengths_to_multiarray_cdr(lengths)
    assert isinstance(raw, bytes)
    expected = conversions.lengths_to_multiarray(conversions.rclpy_message_types(), lengths)
    assert len(raw) == len(serialize_message(expected))
    for back in (deserialize_message(raw, Float64MultiArray),
                 TYPESTORE.deserialize_cdr(raw, 'std_msgs/msg/Float64MultiArray')):
        assert [(d.label, d.size, d.stride) for d in back.layout.dim] == \
            [(d.label, d.size, d.stride) for d in expected.layout.dim] == \
            [('parts', count, count)]
        assert back.layout.data_offset == 0
        np.testing.assert_array_equal(np.asarray(back.data, dtype=np.float64).reshape(-1),
                                      np.asarray(expected.data, dtype=np.float64).reshape(-1))
    bag_msg = conversions.lengths_to_multiarray(conversions.rosbags_message_types(TYPESTORE),
                                                lengths)
    assert raw == bytes(TYPESTORE.serialize_cdr(bag_msg, 'std_msgs/msg/Float64MultiArray'))


def test_joints_cdr_needs_one_orientation_each():
    with pytest.raises(ValueError, match='3 joints but 2 orientations'):
        conversions.joints_to_pose_array_cdr(0, '', JOINTS, ORIENTATIONS[:2])


@pytest.mark.parametrize('count, frame_id, stamp_ns', CDR_CASES)
def test_keypoints_from_cdr_reads_as_pose_array_to_keypoints(count, frame_id, stamp_ns):
    joints, _ = _joints(count, seed=7)
    confidences = np.linspace(0.0, 1.0, count)
    if count > 3:
        confidences[3] = np.nan
    for _, types in flavours():
        msg = conversions.keypoints_to_pose_array(types, stamp_ns, frame_id, joints[:, :2],
                                                  confidences)
        raw = (bytes(TYPESTORE.serialize_cdr(msg, 'geometry_msgs/msg/PoseArray'))
               if types.rosbags else serialize_message(msg))
        got = conversions.keypoints_from_cdr(raw)
        expected = conversions.pose_array_to_keypoints(msg)
        assert got[:2] == expected[:2]
        assert type(got[0]) is int and type(got[1]) is str
        for a, b in zip(got[2:], expected[2:]):
            assert a.dtype == b.dtype and a.shape == b.shape and a.flags.writeable
            np.testing.assert_array_equal(a, b)


def _big_endian(raw: bytes, msg_type: str) -> bytes:
    """Return the same message as big-endian CDR bytes (which the fast readers refuse)."""
    return bytes(TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(raw, msg_type), msg_type,
                                         little_endian=False))


def test_keypoints_from_cdr_refuses_what_it_cannot_read_exactly():
    raw = serialize_message(conversions.keypoints_to_pose_array(
        conversions.rclpy_message_types(), 5, 'cam', JOINTS[:, :2], JOINTS[:, 2]))
    big_endian = _big_endian(raw, 'geometry_msgs/msg/PoseArray')
    no_nul = bytearray(raw)
    no_nul[16 + 3] = ord('x')  # 'cam\0' -> 'camx'
    not_utf8 = bytearray(raw)
    not_utf8[16] = 0xff
    for bad in (b'', raw[:19], raw[:-1], raw[:-8], raw + b'\0', big_endian, bytes(no_nul),
                bytes(not_utf8), b'\x00\x01\x00\x00' + b'\xff' * 40):
        with pytest.raises(ValueError):
            conversions.keypoints_from_cdr(bad)


@pytest.mark.parametrize('frame_id, stamp_ns', sorted({case[1:] for case in CDR_CASES}))
def test_depth_from_cdr_reads_as_point_stamped_to_depth(frame_id, stamp_ns):
    for _, types in flavours():
        for depth in (2.5, 1e-300, -1.0, float('inf'), 0.0):
            msg = conversions.depth_to_point_stamped(types, stamp_ns, frame_id, depth)
            raw = (bytes(TYPESTORE.serialize_cdr(msg, 'geometry_msgs/msg/PointStamped'))
                   if types.rosbags else serialize_message(msg))
            got = conversions.depth_from_cdr(raw)
            assert got == conversions.point_stamped_to_depth(msg)
            assert type(got[0]) is int and type(got[1]) is float
    nan_msg = conversions.depth_to_point_stamped(conversions.rclpy_message_types(), stamp_ns,
                                                 frame_id, float('nan'))
    assert np.isnan(conversions.depth_from_cdr(serialize_message(nan_msg))[1])


def test_depth_from_cdr_refuses_what_it_cannot_read_exactly():
    raw = serialize_message(conversions.depth_to_point_stamped(
        conversions.rclpy_message_types(), 5, 'cam', 2.0))
    big_endian = _big_endian(raw, 'geometry_msgs/msg/PointStamped')
    no_nul = bytearray(raw)
    no_nul[16 + 3] = ord('x')
    for bad in (b'', raw[:19], raw[:-1], raw[:-8], raw + b'\0', big_endian, bytes(no_nul),
                b'\x00\x01\x00\x00' + b'\xff' * 40):
        with pytest.raises(ValueError):
            conversions.depth_from_cdr(bad)


def test_read_cdr_or_message_falls_back_only_where_the_fast_reader_refuses():
    raw = serialize_message(conversions.depth_to_point_stamped(
        conversions.rclpy_message_types(), 5, 'cam', 2.0))
    big_endian = _big_endian(raw, 'geometry_msgs/msg/PointStamped')
    deserialised = []

    def deserialize(data, msg_type):
        deserialised.append(data)
        return TYPESTORE.deserialize_cdr(data, msg_type)

    def read(data):
        return conversions.read_cdr_or_message(data, conversions.depth_from_cdr, deserialize,
                                               'geometry_msgs/msg/PointStamped',
                                               conversions.point_stamped_to_depth)
    assert read(raw) == (5, 2.0) and deserialised == []
    assert read(big_endian) == (5, 2.0) and deserialised == [big_endian]
    with pytest.raises(SerdeError):  # no such message: the deserialiser's error, as before
        read(b'\x00\x01\x00\x00' + b'\xff' * 3)
