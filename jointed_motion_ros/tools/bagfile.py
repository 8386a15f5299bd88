"""
Small rosbag2 helpers for tests, the demo and benchmarks: a bag of frames in, a replay out.

:func:`write_input_bag` writes the replay's input topics from plain arrays (the keypoints
with the ``conversions`` builders; a PointStamped depth, or depth images and their
CameraInfo), :func:`read_output_bag` reads ``/joints_3d`` and
``/part_lengths`` back into arrays. Both use rosbags and its ROS 2 Jazzy typestore; no rclpy.

Each message is recorded at bag time = its header stamp. Messages at the same bag time are
written camera_info (and depth_camera_info) first, then depth (or the depth image), then
keypoints, so a camera_info is always known before
the frame it comes with (the order :mod:`jointed_motion_ros.replay` and ``ros2 bag play`` then
deliver).
"""

from pathlib import Path
from typing import Any, List, Optional, Sequence, TYPE_CHECKING, Union

from jointed_motion_ros.conversions import camera_info_from_data, depth_image_message
from jointed_motion_ros.conversions import depth_to_point_stamped
from jointed_motion_ros.conversions import keypoints_to_pose_array, rosbags_message_types
from jointed_motion_ros.conversions import stamp_to_ns
from jointed_motion_ros.replay import CAMERA_INFO_TYPE, DEPTH_IMAGE_TYPE, DEPTH_TYPE
from jointed_motion_ros.replay import JOINTS_TOPIC
from jointed_motion_ros.replay import KEYPOINTS_TYPE, LENGTHS_TOPIC
import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from jointed_motion_ros.camera import CameraInfoData

KEYPOINTS_TOPIC = '/keypoints'
DEPTH_TOPIC = '/reference_depth'
CAMERA_INFO_TOPIC = '/camera_info'
DEPTH_IMAGE_TOPIC = '/depth_image'
DEPTH_CAMERA_INFO_TOPIC = '/depth_camera_info'
_TIE_RANK = {'camera_info': 0, 'depth_camera_info': 0, 'depth': 1, 'depth_image': 1,
             'keypoints': 2}


def jazzy_typestore() -> Any:
    """Return rosbags' ROS 2 Jazzy typestore."""
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def camera_info_message(typestore: Any, info: 'CameraInfoData', stamp_ns: int,
                        frame_id: str) -> Any:
    """Build a rosbags sensor_msgs/CameraInfo from :class:`CameraInfoData`."""
    return camera_info_from_data(rosbags_message_types(typestore), info, stamp_ns, frame_id)


def depth_message(typestore: Any, stamp_ns: int, frame_id: str, depth: float) -> Any:
    """Build a rosbags geometry_msgs/PointStamped with ``point.z = depth``."""
    return depth_to_point_stamped(rosbags_message_types(typestore), stamp_ns, frame_id, depth)


def keypoints_message(typestore: Any, stamp_ns: int, frame_id: str, pixels: np.ndarray,
                      confidences: np.ndarray) -> Any:
    """Build a rosbags keypoints PoseArray: position = (u, v, confidence), identity rotation."""
    return keypoints_to_pose_array(rosbags_message_types(typestore), stamp_ns, frame_id,
                                   pixels, confidences)


def write_input_bag(path: Union[str, Path], camera_info: Optional['CameraInfoData'],
                    stamps_ns: Sequence[int], pixels: np.ndarray, confidences: np.ndarray,
                    depths: Optional[Sequence[float]], frame_id: str, storage: str = 'sqlite3',
                    depth_stamp_offsets_ns: Optional[Sequence[int]] = None,
                    camera_info_every_frame: bool = True,
                    topics: tuple[str, ...] = (KEYPOINTS_TOPIC, DEPTH_TOPIC, CAMERA_INFO_TOPIC),
                    depth_images: Optional[Sequence[dict]] = None,
                    depth_camera_info: Optional['CameraInfoData'] = None) -> None:
    """
    Write a replay input bag: per frame a keypoints PoseArray, a depth and a camera_info.

    ``pixels`` (T, J, 2) and ``confidences`` (T, J) (NaN pixels = missing joints), ``depths``
    (T,) metres (None: no depth topic), ``stamps_ns`` (T,) keypoint stamps. A depth is stamped
    (and recorded) at its frame's stamp plus ``depth_stamp_offsets_ns[t]``. ``camera_info``
    None writes no camera topic; ``camera_info_every_frame`` False writes it once, at the first
    stamp. ``depth_images``: per frame the sensor_msgs/Image fields (as
    ``synthetic_depth.image_fields`` makes them), stamped like the depths; with
    ``depth_camera_info`` written beside each camera_info. ``topics`` = (keypoints, depth,
    camera_info[, depth_image, depth_camera_info]) names. ``storage`` is 'sqlite3' or 'mcap'.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    stamps = [int(s) for s in stamps_ns]
    count = len(stamps)
    offsets = [0] * count if depth_stamp_offsets_ns is None else \
        [int(o) for o in depth_stamp_offsets_ns]
    sizes = [len(pixels), len(confidences), len(offsets)] + \
        ([len(depths)] if depths is not None else []) + \
        ([len(depth_images)] if depth_images is not None else [])
    if any(size != count for size in sizes):
        raise ValueError('stamps, pixels, confidences, depths, depth images and offsets differ '
                         'in length')
    typestore = jazzy_typestore()
    roles = [role for role, present in (('camera_info', camera_info is not None),
                                        ('depth_camera_info', depth_camera_info is not None),
                                        ('depth', depths is not None),
                                        ('depth_image', depth_images is not None)) if present]
    events = _input_events(stamps, offsets, roles, camera_info_every_frame)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(Path(path), version=Writer.VERSION_LATEST, storage_plugin=plugin) as writer:
        keypoints_topic, depth_topic, camera_topic = topics[:3]
        image_topic, image_info_topic = (tuple(topics[3:5]) + (
            DEPTH_IMAGE_TOPIC, DEPTH_CAMERA_INFO_TOPIC)[len(topics[3:5]):])
        conns = {'keypoints': writer.add_connection(keypoints_topic, KEYPOINTS_TYPE,
                                                    typestore=typestore)}
        if depths is not None:
            conns['depth'] = writer.add_connection(depth_topic, DEPTH_TYPE, typestore=typestore)
        if depth_images is not None:
            conns['depth_image'] = writer.add_connection(image_topic, DEPTH_IMAGE_TYPE,
                                                         typestore=typestore)
        if depth_camera_info is not None:
            conns['depth_camera_info'] = writer.add_connection(
                image_info_topic, CAMERA_INFO_TYPE, typestore=typestore)
        if camera_info is not None:
            conns['camera_info'] = writer.add_connection(camera_topic, CAMERA_INFO_TYPE,
                                                         typestore=typestore)
        for bag_time, role, t in events:
            if role == 'keypoints':
                msg = keypoints_message(typestore, bag_time, frame_id, pixels[t],
                                        confidences[t])
                msgtype = KEYPOINTS_TYPE
            elif role == 'depth':
                msg = depth_message(typestore, bag_time, frame_id, depths[t])
                msgtype = DEPTH_TYPE
            elif role == 'depth_image':
                msg = depth_image_message(rosbags_message_types(typestore), bag_time,
                                          frame_id, **depth_images[t])
                msgtype = DEPTH_IMAGE_TYPE
            elif role == 'depth_camera_info':
                msg = camera_info_message(typestore, depth_camera_info, bag_time, frame_id)
                msgtype = CAMERA_INFO_TYPE
            else:
                msg = camera_info_message(typestore, camera_info, bag_time, frame_id)
                msgtype = CAMERA_INFO_TYPE
            writer.write(conns[role], bag_time, typestore.serialize_cdr(msg, msgtype))


def _input_events(stamps: List[int], offsets: List[int], roles: List[str],
                  camera_info_every_frame: bool) -> List[tuple]:
    """Return (bag time, role, frame) of every message, in the order the bag records them."""
    events = []
    for t, stamp in enumerate(stamps):
        if camera_info_every_frame or t == 0:
            events += [(stamp, role, t) for role in ('camera_info', 'depth_camera_info')
                       if role in roles]
        events += [(stamp + offsets[t], role, t) for role in ('depth', 'depth_image')
                   if role in roles]
        events.append((stamp, 'keypoints', t))
    events.sort(key=lambda event: (event[0], _TIE_RANK[event[1]]))
    return events


def write_people_bag(path: Union[str, Path], camera_info: 'CameraInfoData',
                     people: dict, frame_id: str, namespace: str = '/humans/bodies',
                     storage: str = 'sqlite3') -> None:
    """
    Write a bag of several people: ``people[id] = (stamps_ns, pixels, confidences, depths)``.

    Each person's keypoints go to ``<namespace>/<id>/keypoints``, its depths (stamped as its
    keypoints) to ``<namespace>/<id>/reference_depth``; one camera_info at the first stamp.
    Messages are in time order (ties: camera_info, depths, keypoints, ids in order).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    typestore = jazzy_typestore()
    events = []
    for rank, (person_id, (stamps, pixels, confidences, depths)) in enumerate(people.items()):
        for t, stamp in enumerate(stamps):
            events.append((int(stamp), 1, rank, person_id, 'depth', t))
            events.append((int(stamp), 2, rank, person_id, 'keypoints', t))
    events.sort(key=lambda event: event[:3])
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(Path(path), version=Writer.VERSION_LATEST, storage_plugin=plugin) as writer:
        camera = writer.add_connection(CAMERA_INFO_TOPIC, CAMERA_INFO_TYPE, typestore=typestore)
        conns = {}
        for person_id in people:
            base = f'{namespace}/{person_id}'
            conns[person_id, 'keypoints'] = writer.add_connection(
                f'{base}/keypoints', KEYPOINTS_TYPE, typestore=typestore)
            conns[person_id, 'depth'] = writer.add_connection(
                f'{base}/reference_depth', DEPTH_TYPE, typestore=typestore)
        first = min(event[0] for event in events) if events else 0
        writer.write(camera, first, typestore.serialize_cdr(
            camera_info_message(typestore, camera_info, first, frame_id), CAMERA_INFO_TYPE))
        for bag_time, _, _, person_id, role, t in events:
            stamps, pixels, confidences, depths = people[person_id]
            if role == 'keypoints':
                msg, msgtype = keypoints_message(typestore, bag_time, frame_id, pixels[t],
                                                 confidences[t]), KEYPOINTS_TYPE
            else:
                msg, msgtype = depth_message(typestore, bag_time, frame_id,
                                             depths[t]), DEPTH_TYPE
            writer.write(conns[person_id, role], bag_time,
                         typestore.serialize_cdr(msg, msgtype))


def read_output_bag(path: Union[str, Path], joints_topic: str = JOINTS_TOPIC,
                    lengths_topic: str = LENGTHS_TOPIC
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Read a replay's output: ``(stamps (T,) int64, joints (T, J, 3), lengths (T, P))``.

    ``stamps`` are the ``joints_topic`` bag times; row t of ``lengths`` is the t-th
    ``lengths_topic`` message (one person's topics with --people). Raises ValueError if the
    two topics differ in count or time.
    """
    from rosbags.rosbag2 import Reader
    typestore = jazzy_typestore()
    stamps, joints, lengths, length_times = [], [], [], []
    with Reader(Path(path)) as reader:
        conns = [c for c in reader.connections if c.topic in (joints_topic, lengths_topic)]
        for conn, bag_time, raw in reader.messages(connections=conns):
            msg = typestore.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == joints_topic:
                stamps.append(bag_time)
                joints.append([(p.position.x, p.position.y, p.position.z) for p in msg.poses])
            else:
                length_times.append(bag_time)
                lengths.append(np.asarray(msg.data, dtype=np.float64))
    if stamps != length_times:
        raise ValueError(f'{path}: {len(stamps)} {joints_topic} but {len(length_times)} '
                         f'{lengths_topic} messages, or at other times')
    if not stamps:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0, 3)), np.zeros((0, 0))
    return (np.array(stamps, dtype=np.int64),
            np.array(joints, dtype=np.float64).reshape(len(stamps), -1, 3),
            np.array(lengths, dtype=np.float64).reshape(len(stamps), -1))


def read_joints_headers(path: Union[str, Path]) -> list[tuple[int, int, str]]:
    """Return ``(bag time, header stamp ns, frame_id)`` of every ``/joints_3d`` message."""
    from rosbags.rosbag2 import Reader
    typestore = jazzy_typestore()
    headers = []
    with Reader(Path(path)) as reader:
        conns = [c for c in reader.connections if c.topic == JOINTS_TOPIC]
        for conn, bag_time, raw in reader.messages(connections=conns):
            header = typestore.deserialize_cdr(raw, conn.msgtype).header
            headers.append((bag_time, stamp_to_ns(header.stamp), str(header.frame_id)))
    return headers
