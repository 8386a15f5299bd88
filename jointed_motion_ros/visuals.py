"""
RViz markers and /diagnostics messages, built from plain numbers (rclpy messages).

Markers: one array per solved frame in the keypoints' frame. It starts with a DELETEALL (so
markers of an earlier frame, or of another skeleton, never linger), then ADDs the bones
(LINE_LIST, id 1) and the joints (SPHERE_LIST, id 2); ids never clash with the DELETEALL's
id 0. Joints that are NaN are left out, and so are the bones touching them.
"""

import math
from typing import Mapping, Optional, Sequence

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from jointed_motion_ros.conversions import make_header, rclpy_message_types
import numpy as np
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

MARKER_NAMESPACE = 'skeleton'
BONES_ID = 1
JOINTS_ID = 2
BONE_COLOR = (0.1, 0.8, 0.3, 1.0)
JOINT_COLOR = (0.95, 0.95, 0.95, 1.0)
REFERENCE_COLOR = (0.9, 0.2, 0.2, 1.0)

_TYPES = None


def _types():
    global _TYPES
    if _TYPES is None:
        _TYPES = rclpy_message_types()
    return _TYPES


def _color(rgba: Sequence[float]) -> ColorRGBA:
    color = ColorRGBA()
    color.r, color.g, color.b, color.a = (float(v) for v in rgba)
    return color


def _point(xyz: Sequence[float]) -> Point:
    point = Point()
    point.x, point.y, point.z = xyz
    return point


def clear_markers(stamp_ns: int, frame_id: str) -> MarkerArray:
    """Return a MarkerArray that deletes every marker (e.g. after ~/reset)."""
    marker = Marker()
    marker.header = make_header(_types(), stamp_ns, frame_id)
    marker.ns = MARKER_NAMESPACE
    marker.id = 0
    marker.action = Marker.DELETEALL
    array = MarkerArray()
    array.markers = [marker]
    return array


def skeleton_markers(stamp_ns: int, frame_id: str, joints: np.ndarray,
                     part_start: Sequence[int], part_end: Sequence[int],
                     reference: Optional[int] = None, scale: float = 0.04,
                     lifetime_s: float = 0.0, namespace: str = '') -> MarkerArray:
    """
    Return DELETEALL + bones (LINE_LIST) + joints (SPHERE_LIST) for one frame.

    ``joints`` is (J, 3) in ``frame_id`` (metres); ``part_start`` / ``part_end`` give each
    bone's joint indices; ``scale`` is the sphere diameter, bones are half as wide. With a
    ``namespace`` (one person of many) there is no DELETEALL, which would delete the others:
    the bones and joints replace that namespace's previous ones, ``person_markers_deleted``
    removes them.
    """
    joints = np.asarray(joints, dtype=np.float64).reshape(-1, 3)
    finite = np.all(np.isfinite(joints), axis=1)
    header = make_header(_types(), stamp_ns, frame_id)
    array = MarkerArray() if namespace else clear_markers(stamp_ns, frame_id)

    bones = _base_marker(header, BONES_ID, Marker.LINE_LIST, lifetime_s, namespace)
    bones.scale.x = float(scale) / 2.0
    bones.color = _color(BONE_COLOR)
    points = []
    for start, end in zip(part_start, part_end):
        if finite[start] and finite[end]:
            points.append(_point(joints[start].tolist()))
            points.append(_point(joints[end].tolist()))
    bones.points = points

    spheres = _base_marker(header, JOINTS_ID, Marker.SPHERE_LIST, lifetime_s, namespace)
    spheres.scale.x = spheres.scale.y = spheres.scale.z = float(scale)
    spheres.color = _color(JOINT_COLOR)
    indices = np.flatnonzero(finite)
    spheres.points = [_point(joints[i].tolist()) for i in indices]
    spheres.colors = [_color(REFERENCE_COLOR if i == reference else JOINT_COLOR)
                      for i in indices]

    array.markers.append(bones)
    array.markers.append(spheres)
    return array


def person_markers_deleted(stamp_ns: int, frame_id: str, namespace: str) -> MarkerArray:
    """Return the DELETEs of one namespace's bones and joints (a person retired)."""
    header = make_header(_types(), stamp_ns, frame_id)
    array = MarkerArray()
    for marker_id in (BONES_ID, JOINTS_ID):
        marker = _base_marker(header, marker_id, Marker.LINE_LIST, 0.0, namespace)
        marker.action = Marker.DELETE
        array.markers.append(marker)
    return array


def _base_marker(header, marker_id: int, kind: int, lifetime_s: float,
                 namespace: str = '') -> Marker:
    marker = Marker()
    marker.header = header
    marker.ns = namespace or MARKER_NAMESPACE
    marker.id = marker_id
    marker.type = kind
    marker.action = Marker.ADD
    marker.pose.orientation.w = 1.0
    sec, nanosec = divmod(int(round(lifetime_s * 1e9)), 1_000_000_000)
    marker.lifetime = Duration(sec=sec, nanosec=nanosec)
    return marker


def _key_value(key: str, value) -> KeyValue:
    item = KeyValue()
    item.key = key
    if isinstance(value, float):
        item.value = 'nan' if math.isnan(value) else f'{value:.6g}'
    else:
        item.value = str(value)
    return item


def diagnostics(stamp_ns: int, node_name: str, part_names: Sequence[str],
                lengths: Sequence[float], lower_bounds: Sequence[float],
                uncertainty: Sequence[float], counters: Mapping[str, int],
                rates_hz: Mapping[str, float], camera_source: str, state_status: str,
                drops_in_period: int, hardware_id: str = '',
                warnings: Sequence[str] = ()) -> DiagnosticArray:
    """
    Return the /diagnostics message: a solver status and a part-lengths status.

    The solver status is WARN when frames were dropped in the last period (``drops_in_period``),
    no camera is known (``camera_source == 'none'``) or the caller has ``warnings`` (each
    becomes part of the message), else OK. It lists every counter
    (frames solved, ``dropped_<reason>`` ...), the input rates (Hz), the camera source and the
    state file status. The part-lengths status lists each part's length, lower bound and
    one-sigma uncertainty (m).
    """
    array = DiagnosticArray()
    array.header = make_header(_types(), stamp_ns, '')

    solver = DiagnosticStatus()
    solver.name = f'{node_name}: solver'
    solver.hardware_id = hardware_id
    problems = []
    if camera_source == 'none':
        problems.append('no camera: waiting for camera_info (no fx, fy, cx, cy set)')
    if drops_in_period > 0:
        problems.append(f'{drops_in_period} inputs dropped in the last period')
    problems.extend(warnings)
    solver.level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
    solved = counters.get('frames_solved', 0)
    solver.message = '; '.join(problems) if problems else f'{solved} frames solved'
    solver.values = _run_values(counters, rates_hz, camera_source, state_status)

    parts = DiagnosticStatus()
    parts.name = f'{node_name}: part lengths'
    parts.hardware_id = hardware_id
    lengths = np.asarray(lengths, dtype=np.float64)
    known = int(np.count_nonzero(np.isfinite(lengths) & (lengths > 0)))
    parts.level = DiagnosticStatus.OK
    parts.message = f'{known} of {len(part_names)} part lengths known'
    values = []
    for name, length, bound, sigma in zip(part_names, lengths, lower_bounds, uncertainty):
        values.append(_key_value(f'{name} length_m', float(length)))
        values.append(_key_value(f'{name} lower_bound_m', float(bound)))
        values.append(_key_value(f'{name} uncertainty_m', float(sigma)))
    parts.values = values

    array.status = [solver, parts]
    return array


def person_status(node_name: str, person_id: str, counters: Mapping[str, int],
                  part_names: Sequence[str], lengths: Sequence[float],
                  uncertainty: Sequence[float], origin: str,
                  drops_in_period: int) -> DiagnosticStatus:
    """
    Return one person's /diagnostics status.

    It holds the person's counters, where its lengths came from, and each part's length and
    one-sigma uncertainty (m); it is WARN when the person dropped frames in the period.
    """
    status = DiagnosticStatus()
    status.name = f'{node_name}: person {person_id}'
    status.hardware_id = person_id
    solved = counters.get('frames_solved', 0)
    status.level = DiagnosticStatus.WARN if drops_in_period > 0 else DiagnosticStatus.OK
    status.message = (f'{drops_in_period} inputs dropped in the last period'
                      if drops_in_period > 0 else f'{solved} frames solved ({origin})')
    values = [_key_value('origin', origin)]
    values += [_key_value(name, counters[name]) for name in sorted(counters)]
    for name, length, sigma in zip(part_names, lengths, uncertainty):
        values.append(_key_value(f'{name} length_m', float(length)))
        values.append(_key_value(f'{name} uncertainty_m', float(sigma)))
    status.values = values
    return status


def people_status(node_name: str, counters: Mapping[str, int],
                  rates_hz: Mapping[str, float], camera_source: str, state_status: str,
                  warnings: Sequence[str] = ()) -> DiagnosticStatus:
    """Return the /diagnostics status of all people: how many are tracked, remembered, ..."""
    status = DiagnosticStatus()
    status.name = f'{node_name}: people'
    problems = list(warnings)
    if camera_source == 'none':
        problems.insert(0, 'no camera: waiting for camera_info (no fx, fy, cx, cy set)')
    status.level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
    tracked = counters.get('people_tracked', 0)
    status.message = '; '.join(problems) if problems else f'{tracked} people tracked'
    status.values = _run_values(counters, rates_hz, camera_source, state_status)
    return status


def _run_values(counters: Mapping[str, int], rates_hz: Mapping[str, float],
                camera_source: str, state_status: str) -> list:
    """Return the key/values of a run: every counter, the input rates, camera and state."""
    values = [_key_value(name, counters[name]) for name in sorted(counters)]
    values += [_key_value(f'rate_{name}_hz', float(rate)) for name, rate in rates_hz.items()]
    values.append(_key_value('camera_source', camera_source))
    values.append(_key_value('state_file', state_status))
    return values
