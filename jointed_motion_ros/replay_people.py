"""
``jointed_motion_replay --people``: every ``<people_namespace>/<id>/keypoints`` of a bag.

The bag's messages go in bag order to one :class:`~jointed_motion_ros.people.People`, as the
node's subscriptions would hand them over: each id's keypoints (and, with
``reference_depth_source: topic``, its ``<id>/reference_depth``) to that person, the shared
``camera_info`` and depth images to everyone. Silence is measured in bag time, so people are
retired and recognised as in the node. Each person's frames are written to
``<people_namespace>/<id>/joints_3d`` and ``<id>/part_lengths``: in the whole-bag mode all of
a track's frames solved again when the track ends, with ``--causal`` as they are solved.
"""

import re
from typing import Any, Dict, List, Tuple

from jointed_motion_ros.conversions import (depth_from_cdr, image_to_depth_fields,
                                            keypoints_from_cdr, point_stamped_to_depth,
                                            pose_array_to_keypoints, read_cdr_or_message)
from jointed_motion_ros.people import People
import numpy as np

KEYPOINTS_TYPE = 'geometry_msgs/msg/PoseArray'
DEPTH_TYPE = 'geometry_msgs/msg/PointStamped'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
DEPTH_IMAGE_TYPE = 'sensor_msgs/msg/Image'
JOINTS_TYPE = 'geometry_msgs/msg/PoseArray'
LENGTHS_TYPE = 'std_msgs/msg/Float64MultiArray'
RETIRE_CHECK_NS = 100_000_000
"""Bag time between two looks for silent people (the node looks on a timer too)."""


def people_namespace(value: str) -> str:
    """Return ``people_namespace`` as the absolute name the node resolves it to (in '/')."""
    return '/' + value.strip('/')


def people_roles(connections: List[Any], namespace: str, shared: Dict[str, Tuple[str, str]]
                 ) -> Dict[int, Tuple[str, str]]:
    """
    Map connection id -> (role, person id) for the people's and the shared topics.

    ``shared`` maps topic name -> (role, type) of the topics everyone shares (camera_info,
    depth images); their person id is ''. Raises ValueError naming a topic of a wrong type.
    """
    pattern = re.compile('^' + re.escape(namespace) + r'/([A-Za-z0-9_]+)/'
                         r'(keypoints|reference_depth)$')
    kinds = {'keypoints': ('keypoints', KEYPOINTS_TYPE), 'reference_depth': ('depth', DEPTH_TYPE)}
    roles: Dict[int, Tuple[str, str]] = {}
    for conn in connections:
        match = pattern.match(conn.topic)
        if match is not None:
            role, msgtype = kinds[match.group(2)]
            person_id = match.group(1)
        elif conn.topic in shared:
            (role, msgtype), person_id = shared[conn.topic], ''
        else:
            continue
        if conn.msgtype != msgtype:
            raise ValueError(f'topic {conn.topic} has type {conn.msgtype}, expected {msgtype}')
        roles[conn.id] = (role, person_id)
    return roles


class PeopleWriter:
    """Per-person output connections, made on first use; each person's last lengths."""

    def __init__(self, writer: Any, typestore: Any, namespace: str, summary: Any) -> None:
        """``writer``: the replay's ``_AtomicBagWriter``; ``summary`` counts frames written."""
        self.writer = writer
        self.typestore = typestore
        self.namespace = namespace
        self.summary = summary
        self.connections: Dict[str, Tuple[Any, Any]] = {}
        self.lengths: Dict[str, np.ndarray] = {}

    def results(self, person_id: str, results: list) -> None:
        """Write one person's solved frames (as the single-person replay writes its own)."""
        from jointed_motion_ros.replay import _write_results
        if not results:
            return
        pair = self.connections.get(person_id)
        if pair is None:
            base = f'{self.namespace}/{person_id}'
            pair = (self.writer.writer.add_connection(f'{base}/joints_3d', JOINTS_TYPE,
                                                      typestore=self.typestore),
                    self.writer.writer.add_connection(f'{base}/part_lengths', LENGTHS_TYPE,
                                                      typestore=self.typestore))
            self.connections[person_id] = pair
        lengths = _write_results(results, self.writer.add, pair[0], pair[1], self.writer,
                                 self.summary)
        self.lengths[person_id] = np.array(lengths, dtype=float)

    def due(self, solved: Dict[str, list]) -> None:
        """Write the frames of several people, in person order."""
        for person_id in sorted(solved):
            self.results(person_id, solved[person_id])


def feed(people: People, role: str, person_id: str, raw: bytes, bag_time: int,
         deserialize: Any, msgtype: str, camera_info: Any) -> Dict[str, list]:
    """
    Hand one message to ``people``; return the frames it solved, per person.

    ``camera_info(make)`` returns a camera_info's data, ``make()`` deserialising it.
    """
    if role == 'keypoints':
        stamp, frame_id, pixels, confidences = read_cdr_or_message(
            raw, keypoints_from_cdr, deserialize, msgtype, pose_array_to_keypoints)
        return {person_id: people.on_keypoints(person_id, stamp, frame_id, pixels,
                                               confidences, bag_time)}
    if role == 'depth':
        stamp, depth = read_cdr_or_message(raw, depth_from_cdr, deserialize, msgtype,
                                           point_stamped_to_depth)
        return {person_id: people.on_depth(person_id, stamp, depth, bag_time)}
    if role == 'depth_image':
        stamp, frame_id, fields = image_to_depth_fields(deserialize(raw, msgtype))
        return people.on_depth_image(stamp, frame_id, now_ns=bag_time, **fields)
    info = camera_info(lambda: deserialize(raw, msgtype))
    if role == 'camera_info':
        people.on_camera_info(info)
    else:
        people.on_depth_camera_info(info)
    return {}


def run_people(reader: Any, roles: Dict[int, Tuple[str, str]], typestore: Any, people: People,
               writer: Any, summary: Any, source: Any, progress: Any, namespace: str) -> None:
    """Feed the people's messages in bag order; write each person's frames; close."""
    from jointed_motion_ros.replay import (_bag_order_messages, _camera_info, _first_line,
                                           EXIT_INPUT, messages_read, ReplayError)
    conns = [c for c in reader.connections if c.id in roles]
    read = messages_read(people.depth_source)
    summary.messages_read = read
    out = PeopleWriter(writer, typestore, namespace, summary)
    rows, conn_by_id = _bag_order_messages(reader, conns)
    lookup = {cid: roles[conn.id] + (conn,) for cid, conn in conn_by_id.items()}
    last_info: Dict[str, tuple] = {}
    done, checked_ns, bag_time = 0, None, 0
    for cid, bag_time, raw in rows:
        role, person_id, conn = lookup[cid]
        if checked_ns is None or bag_time - checked_ns >= RETIRE_CHECK_NS:
            checked_ns = bag_time  # before the message: a newcomer sees who left meanwhile
            _write(out.due, people.retire_silent(bag_time), writer)
        try:
            solved = feed(people, role, person_id, raw, bag_time, typestore.deserialize_cdr,
                          conn.msgtype, lambda make: _camera_info(raw, role, last_info, make))
        except Exception as error:  # noqa: B902 (corrupt data raises many kinds)
            raise ReplayError(EXIT_INPUT, f'input bag {source} is corrupt or truncated after '
                                          f'{done} messages on {conn.topic}: '
                                          f'{_first_line(error)}') from None
        read[role] += 1
        done += 1
        if not people.whole_sequence:
            _write(out.due, solved, writer)
        if role == 'keypoints':
            progress.tick(done, read['keypoints'], summary.frames_written)
    _write(out.due, people.close(bag_time)[0], writer)
    summary.people_lengths = out.lengths


def _write(write: Any, solved: Dict[str, list], writer: Any) -> None:
    """Write frames; an error of the output bag (a new connection too) is an output error."""
    from jointed_motion_ros.replay import _first_line, EXIT_OUTPUT, ReplayError
    if not solved:
        return
    try:
        write(solved)
    except ReplayError:  # already said (the messages themselves)
        raise
    except Exception as error:  # noqa: B902 (rosbags/sqlite3/OS errors)
        raise ReplayError(EXIT_OUTPUT, f'cannot write output bag {writer.output}: '
                                       f'{_first_line(error)}') from None
