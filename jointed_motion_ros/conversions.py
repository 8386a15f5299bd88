"""
Messages <-> numbers, for rclpy messages and rosbags dataclasses alike.

Readers are duck-typed: rclpy messages and rosbags dataclasses share field names, so one
function reads both. Builders take a :class:`MessageTypes` namespace naming the classes to
build with; :func:`rclpy_message_types` and :func:`rosbags_message_types` make one of each
flavour. rclpy messages are filled by attribute assignment (measured faster than keyword
construction: about 50 us against 80 us for a 17-joint PoseArray); rosbags dataclasses need
every field at construction, so they are built with keywords.

The fixed-layout messages also have byte-level fast paths (measured in
``benchmarks/fast_messages.py``): :func:`joints_to_pose_array_cdr` and
:func:`lengths_to_multiarray_cdr` return the CDR bytes (little endian) of the messages
:func:`joints_to_pose_array` and :func:`lengths_to_multiarray` build, straight from numpy;
:func:`keypoints_from_cdr` reads a keypoints PoseArray from its CDR bytes as
:func:`pose_array_to_keypoints` reads the message.
"""

from dataclasses import dataclass
import struct
from typing import Any, Callable, Dict, Sequence, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from jointed_motion_ros.camera import CameraInfoData

NS_PER_SEC = 1_000_000_000


@dataclass(frozen=True)
class MessageTypes:
    """The message classes a builder uses, of one flavour (rclpy or rosbags)."""

    PoseArray: Any  # noqa: N815 (named after the message types)
    Pose: Any  # noqa: N815
    Point: Any  # noqa: N815
    Quaternion: Any  # noqa: N815
    Header: Any  # noqa: N815
    Time: Any  # noqa: N815
    Float64MultiArray: Any  # noqa: N815
    MultiArrayLayout: Any  # noqa: N815
    MultiArrayDimension: Any  # noqa: N815
    PointStamped: Any  # noqa: N815
    CameraInfo: Any  # noqa: N815
    RegionOfInterest: Any  # noqa: N815
    rosbags: bool = False
    """True for rosbags dataclasses (built with every field as keyword)."""
    Image: Any = None  # noqa: N815


def rclpy_message_types() -> MessageTypes:
    """Return the rclpy message classes (imports the ROS message packages)."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Point, PointStamped, Pose, PoseArray, Quaternion
    from sensor_msgs.msg import CameraInfo, Image, RegionOfInterest
    from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, MultiArrayLayout
    return MessageTypes(
        PoseArray=PoseArray, Pose=Pose, Point=Point, Quaternion=Quaternion, Header=Header,
        Time=Time, Float64MultiArray=Float64MultiArray, MultiArrayLayout=MultiArrayLayout,
        MultiArrayDimension=MultiArrayDimension, PointStamped=PointStamped,
        CameraInfo=CameraInfo, RegionOfInterest=RegionOfInterest, rosbags=False, Image=Image)


def rosbags_message_types(typestore: Any) -> MessageTypes:
    """Return the rosbags dataclasses of ``typestore`` (e.g. ``get_typestore(ROS2_JAZZY)``)."""
    types = typestore.types
    return MessageTypes(
        PoseArray=types['geometry_msgs/msg/PoseArray'],
        Pose=types['geometry_msgs/msg/Pose'],
        Point=types['geometry_msgs/msg/Point'],
        Quaternion=types['geometry_msgs/msg/Quaternion'],
        Header=types['std_msgs/msg/Header'],
        Time=types['builtin_interfaces/msg/Time'],
        Float64MultiArray=types['std_msgs/msg/Float64MultiArray'],
        MultiArrayLayout=types['std_msgs/msg/MultiArrayLayout'],
        MultiArrayDimension=types['std_msgs/msg/MultiArrayDimension'],
        PointStamped=types['geometry_msgs/msg/PointStamped'],
        CameraInfo=types['sensor_msgs/msg/CameraInfo'],
        RegionOfInterest=types['sensor_msgs/msg/RegionOfInterest'],
        rosbags=True, Image=types['sensor_msgs/msg/Image'])


# --- stamps -------------------------------------------------------------------------------

def stamp_to_ns(stamp: Any) -> int:
    """Return a builtin_interfaces/Time (``sec``, ``nanosec``) as integer nanoseconds."""
    return int(stamp.sec) * NS_PER_SEC + int(stamp.nanosec)


def ns_to_stamp_fields(ns: int) -> tuple[int, int]:
    """Split integer nanoseconds into ``(sec, nanosec)`` with ``0 <= nanosec < 1e9``."""
    sec, nanosec = divmod(int(ns), NS_PER_SEC)
    return sec, nanosec


# --- readers ------------------------------------------------------------------------------

def pose_array_to_keypoints(msg: Any) -> tuple[int, str, np.ndarray, np.ndarray]:
    """
    Read a keypoints PoseArray: ``(stamp_ns, frame_id, pixels (J, 2), confidences (J,))``.

    ``position.x`` / ``position.y`` are the pixel column / row, ``position.z`` the detection
    confidence. Values are copied as they are (NaN stays NaN); validation is the pipeline's.
    """
    values = np.array(
        [(p.position.x, p.position.y, p.position.z) for p in msg.poses],
        dtype=np.float64).reshape(-1, 3)
    return (stamp_to_ns(msg.header.stamp), str(msg.header.frame_id),
            values[:, :2].copy(), values[:, 2].copy())


def point_stamped_to_depth(msg: Any) -> tuple[int, float]:
    """Read a reference-depth PointStamped: ``(stamp_ns, point.z)``."""
    return stamp_to_ns(msg.header.stamp), float(msg.point.z)


def _floats(values: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def camera_info_to_data(msg: Any) -> 'CameraInfoData':
    """Copy a sensor_msgs/CameraInfo into a plain :class:`CameraInfoData`."""
    from jointed_motion_ros.camera import CameraInfoData
    roi = msg.roi
    return CameraInfoData(
        width=int(msg.width), height=int(msg.height),
        distortion_model=str(msg.distortion_model),
        d=_floats(msg.d), k=_floats(msg.k), r=_floats(msg.r), p=_floats(msg.p),
        binning_x=int(msg.binning_x), binning_y=int(msg.binning_y),
        roi_x_offset=int(roi.x_offset), roi_y_offset=int(roi.y_offset),
        roi_width=int(roi.width), roi_height=int(roi.height),
        roi_do_rectify=bool(roi.do_rectify))


# --- builders -----------------------------------------------------------------------------

def make_header(types: MessageTypes, stamp_ns: int, frame_id: str) -> Any:
    """Build a std_msgs/Header of the flavour of ``types``."""
    sec, nanosec = ns_to_stamp_fields(stamp_ns)
    if types.rosbags:
        return types.Header(stamp=types.Time(sec=sec, nanosec=nanosec), frame_id=frame_id)
    header = types.Header()
    header.stamp.sec = sec
    header.stamp.nanosec = nanosec
    header.frame_id = frame_id
    return header


def joints_to_pose_array(types: MessageTypes, stamp_ns: int, frame_id: str,
                         joints: np.ndarray, orientations: np.ndarray) -> Any:
    """
    Build a joints_3d PoseArray: pose i = joint i (metres), orientation i = quaternion xyzw.

    NaN joints stay NaN (the joint could not be placed this frame).
    """
    positions = np.asarray(joints, dtype=np.float64).reshape(-1, 3).tolist()
    quaternions = np.asarray(orientations, dtype=np.float64).reshape(-1, 4).tolist()
    if len(positions) != len(quaternions):
        raise ValueError(f'{len(positions)} joints but {len(quaternions)} orientations')
    header = make_header(types, stamp_ns, frame_id)
    if types.rosbags:
        point, quat, pose = types.Point, types.Quaternion, types.Pose
        poses = [pose(position=point(x=x, y=y, z=z), orientation=quat(x=qx, y=qy, z=qz, w=qw))
                 for (x, y, z), (qx, qy, qz, qw) in zip(positions, quaternions)]
        return types.PoseArray(header=header, poses=poses)
    pose_cls = types.Pose
    poses = []
    for (x, y, z), (qx, qy, qz, qw) in zip(positions, quaternions):
        pose = pose_cls()
        position = pose.position
        position.x = x
        position.y = y
        position.z = z
        orientation = pose.orientation
        orientation.x = qx
        orientation.y = qy
        orientation.z = qz
        orientation.w = qw
        poses.append(pose)
    msg = types.PoseArray()
    msg.header = header
    msg.poses = poses
    return msg


def lengths_to_multiarray(types: MessageTypes, lengths: np.ndarray) -> Any:
    """Build a part_lengths Float64MultiArray: one dim labelled 'parts', size = stride = P."""
    data = np.asarray(lengths, dtype=np.float64).reshape(-1)
    count = int(data.size)
    if types.rosbags:
        dim = types.MultiArrayDimension(label='parts', size=count, stride=count)
        layout = types.MultiArrayLayout(dim=[dim], data_offset=0)
        return types.Float64MultiArray(layout=layout, data=data.copy())
    dim = types.MultiArrayDimension()
    dim.label = 'parts'
    dim.size = count
    dim.stride = count
    msg = types.Float64MultiArray()
    msg.layout.dim = [dim]
    msg.layout.data_offset = 0
    msg.data = data.tolist()
    return msg


def keypoints_to_pose_array(types: MessageTypes, stamp_ns: int, frame_id: str,
                            pixels: np.ndarray, confidences: np.ndarray) -> Any:
    """Build a keypoints PoseArray: position = (u, v, confidence), identity orientation."""
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    values = np.column_stack([pixels, np.asarray(confidences, dtype=np.float64).reshape(-1)])
    identity = np.tile([0.0, 0.0, 0.0, 1.0], (len(values), 1))
    return joints_to_pose_array(types, stamp_ns, frame_id, values, identity)


def depth_to_point_stamped(types: MessageTypes, stamp_ns: int, frame_id: str,
                           depth: float) -> Any:
    """Build a reference_depth PointStamped with ``point.z = depth``."""
    header = make_header(types, stamp_ns, frame_id)
    if types.rosbags:
        return types.PointStamped(header=header, point=types.Point(x=0.0, y=0.0, z=float(depth)))
    msg = types.PointStamped()
    msg.header = header
    msg.point.z = float(depth)
    return msg


def camera_info_from_data(types: MessageTypes, info: 'CameraInfoData', stamp_ns: int,
                          frame_id: str) -> Any:
    """Build a sensor_msgs/CameraInfo from :class:`CameraInfoData` (the reader's inverse)."""
    header = make_header(types, stamp_ns, frame_id)
    roi_fields = {'x_offset': int(info.roi_x_offset), 'y_offset': int(info.roi_y_offset),
                  'height': int(info.roi_height), 'width': int(info.roi_width),
                  'do_rectify': bool(info.roi_do_rectify)}
    fields = {'height': int(info.height), 'width': int(info.width),
              'distortion_model': str(info.distortion_model),
              'd': np.array(info.d, dtype=np.float64), 'k': np.array(info.k, dtype=np.float64),
              'r': np.array(info.r, dtype=np.float64), 'p': np.array(info.p, dtype=np.float64),
              'binning_x': int(info.binning_x), 'binning_y': int(info.binning_y)}
    if types.rosbags:
        return types.CameraInfo(header=header, roi=types.RegionOfInterest(**roi_fields),
                                **fields)
    msg = types.CameraInfo()
    msg.header = header
    for name, value in fields.items():
        setattr(msg, name, value.tolist() if isinstance(value, np.ndarray) else value)
    for name, value in roi_fields.items():
        setattr(msg.roi, name, value)
    return msg


# --- depth images ---------------------------------------------------------------------------

def image_to_depth_fields(msg: Any) -> tuple[int, str, dict]:
    """
    Read a sensor_msgs/Image: ``(stamp_ns, frame_id, fields)``.

    ``fields`` (encoding, is_bigendian, step, width, height, data) are the keyword arguments of
    ``Pipeline.on_depth_image``; the data is passed on as it is (no copy), and the decoding
    and every check are the pipeline's (``depth_source.DepthImage``).
    """
    return (stamp_to_ns(msg.header.stamp), str(msg.header.frame_id),
            {'encoding': str(msg.encoding), 'is_bigendian': bool(msg.is_bigendian),
             'step': int(msg.step), 'width': int(msg.width), 'height': int(msg.height),
             'data': msg.data})


def depth_image_message(types: MessageTypes, stamp_ns: int, frame_id: str, encoding: str,
                        is_bigendian: bool, step: int, width: int, height: int,
                        data: Any) -> Any:
    """Build a sensor_msgs/Image from its fields (``data``: bytes or a uint8 array)."""
    header = make_header(types, stamp_ns, frame_id)
    raw = np.frombuffer(bytes(data), dtype=np.uint8) if not isinstance(data, np.ndarray) \
        else np.ascontiguousarray(data, dtype=np.uint8)
    if types.rosbags:
        return types.Image(header=header, height=int(height), width=int(width),
                           encoding=str(encoding), is_bigendian=int(bool(is_bigendian)),
                           step=int(step), data=raw.copy())
    msg = types.Image()
    msg.header = header
    msg.height = int(height)
    msg.width = int(width)
    msg.encoding = str(encoding)
    msg.is_bigendian = int(bool(is_bigendian))
    msg.step = int(step)
    msg.data = raw.tobytes()
    return msg


# --- CDR bytes (fast paths) ------------------------------------------------------------------

CDR_LE = b'\x00\x01\x00\x00'
"""The encapsulation header of a little-endian (plain) CDR message."""

_HEADER = struct.Struct('<iII')  # stamp.sec, stamp.nanosec, frame_id length (with its NUL)
_COUNT = struct.Struct('<I')
_MULTIARRAY_HEAD = CDR_LE + struct.pack('<II', 1, 6) + b'parts\x00\x00\x00'  # 1 dim, label


_POSE_ARRAY_TAILS: Dict[str, tuple] = {}
"""frame_id -> (its CDR bytes with the NUL and padding, the padding before the poses)."""


def _pose_array_tail(frame_id: str) -> tuple:
    tail = _POSE_ARRAY_TAILS.get(frame_id)
    if tail is None:
        name = frame_id.encode('utf-8') + b'\x00'
        size = 16 + len(name) + (-len(name) % 4) + 4  # encapsulation, header, poses count
        tail = (len(name), name + b'\x00' * (-len(name) % 4), b'\x00' * (-(size - 4) % 8))
        if len(_POSE_ARRAY_TAILS) >= 64:
            _POSE_ARRAY_TAILS.clear()
        _POSE_ARRAY_TAILS[frame_id] = tail
    return tail


def joints_to_pose_array_cdr(stamp_ns: int, frame_id: str, joints: np.ndarray,
                             orientations: np.ndarray) -> bytes:
    """
    Return the CDR bytes of the PoseArray :func:`joints_to_pose_array` builds.

    Little-endian CDR with the encapsulation header, as rclpy ``publish(bytes)`` and the
    rosbags writer take it; padding bytes are zero. NaN joints stay NaN.
    """
    joints = np.asarray(joints, dtype='<f8').reshape(-1, 3)
    orientations = np.asarray(orientations, dtype='<f8').reshape(-1, 4)
    count = len(joints)
    if count != len(orientations):
        raise ValueError(f'{count} joints but {len(orientations)} orientations')
    sec, nanosec = ns_to_stamp_fields(stamp_ns)
    name_size, name, pad = _pose_array_tail(frame_id)
    head = CDR_LE + _HEADER.pack(sec, nanosec, name_size) + name + _COUNT.pack(count)
    if not count:
        return head
    return head + pad + np.concatenate((joints, orientations), axis=1).tobytes()


def lengths_to_multiarray_cdr(lengths: np.ndarray) -> bytes:
    """Return the CDR bytes of the Float64MultiArray :func:`lengths_to_multiarray` builds."""
    data = np.asarray(lengths, dtype='<f8').reshape(-1)
    count = int(data.size)
    # dim[0].size, dim[0].stride, layout.data_offset, len(data): the payload is 32 bytes here
    buffer = _MULTIARRAY_HEAD + struct.pack('<IIII', count, count, 0, count)
    if count:
        buffer += data.tobytes()  # already 8-aligned (payload offset 32)
    return buffer


def _read_cdr_header(raw: bytes, what: str) -> tuple[int, str, int]:
    """Return ``(stamp_ns, frame_id, offset after the header)`` of little-endian CDR bytes."""
    size = len(raw)
    if size < 20 or raw[:4] != CDR_LE:
        raise ValueError('not a little-endian CDR message')
    sec, nanosec, name_size = _HEADER.unpack_from(raw, 4)
    end = 16 + name_size
    if name_size < 1 or end + 4 > size or raw[end - 1] != 0:
        raise ValueError(f'bad {what} header.frame_id')
    return sec * NS_PER_SEC + nanosec, raw[16:end - 1].decode('utf-8'), end


def keypoints_from_cdr(raw: bytes) -> tuple[int, str, np.ndarray, np.ndarray]:
    """
    Read a keypoints PoseArray from its CDR bytes, as :func:`pose_array_to_keypoints`.

    Returns ``(stamp_ns, frame_id, pixels (J, 2), confidences (J,))``. Only little-endian CDR
    laid out exactly as rclpy and rosbags write it is read; anything else (big endian,
    truncated, trailing bytes, a frame_id without its NUL or not UTF-8) raises ValueError, so
    a caller can fall back to a full deserialisation, which reads or refuses it.
    """
    raw = bytes(raw)
    stamp_ns, frame_id, end = _read_cdr_header(raw, 'PoseArray')
    offset = end + (-end % 4)
    if offset + 4 > len(raw):
        raise ValueError('truncated PoseArray')
    (count,) = _COUNT.unpack_from(raw, offset)
    offset += 4
    if count:
        offset += -(offset - 4) % 8
    if offset + 56 * count != len(raw):
        raise ValueError('PoseArray size mismatch')
    values = np.frombuffer(raw, dtype='<f8', count=7 * count, offset=offset).reshape(count, 7)
    return (stamp_ns, frame_id,
            values[:, :2].astype(np.float64), values[:, 2].astype(np.float64))


def read_cdr_or_message(raw: bytes, read_cdr: Callable[[bytes], Any],
                        deserialize: Callable[[bytes, Any], Any], msg_type: Any,
                        read_message: Callable[[Any], Any]) -> Any:
    """
    Read CDR bytes with a fast reader (:func:`keypoints_from_cdr`, :func:`depth_from_cdr`).

    Bytes it refuses (ValueError) are deserialised, ``deserialize(raw, msg_type)`` (rclpy's
    ``deserialize_message`` or rosbags' ``deserialize_cdr``), and read by ``read_message``;
    what those raise for bytes that are no such message goes to the caller.
    """
    try:
        return read_cdr(raw)
    except ValueError:
        return read_message(deserialize(raw, msg_type))


_POINT = struct.Struct('<ddd')


def depth_from_cdr(raw: bytes) -> tuple[int, float]:
    """
    Read a reference-depth PointStamped from its CDR bytes, as :func:`point_stamped_to_depth`.

    Returns ``(stamp_ns, point.z)``; like :func:`keypoints_from_cdr` it raises ValueError for
    anything not laid out exactly as rclpy and rosbags write it.
    """
    raw = bytes(raw)
    stamp_ns, _, end = _read_cdr_header(raw, 'PointStamped')
    offset = end + (-(end - 4) % 8)
    if offset + _POINT.size != len(raw):
        raise ValueError('PointStamped size mismatch')
    return stamp_ns, _POINT.unpack_from(raw, offset)[2]
