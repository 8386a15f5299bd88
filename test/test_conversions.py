"""Message readers and builders: rclpy messages and rosbags dataclasses give the same numbers."""

import math

from geometry_msgs.msg import PointStamped
from jointed_motion_ros import conversions
from jointed_motion_ros.camera import CameraInfoData
import numpy as np
import pytest
from rclpy.serialization import serialize_message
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
