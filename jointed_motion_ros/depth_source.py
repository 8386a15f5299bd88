"""
Where the reference depth comes from: depth images, a fixed distance, the ground (pure numpy).

The pipeline solves every frame from one known point, the reference joint at a known depth.
This module turns the three non-topic sources into that number; nothing here knows ROS.

- Depth images (REP 118): :func:`decode_depth_image` turns the fields of a
  sensor_msgs/Image (encoding, is_bigendian, step, width, height, data) into metres, NaN where
  invalid: ``16UC1`` is millimetres with 0 = invalid, ``32FC1`` metres with NaN, +-inf and
  0 = invalid. :func:`window_depth` takes the median of the valid pixels in a square window
  around a pixel. :func:`map_pixels` moves keypoint pixels into a depth image of another
  resolution through the two cameras' K matrices (registered images share the optical frame,
  so pixel (u, v) of one is ``K_depth K_keypoints^-1 (u, v, 1)`` in the other).
  :func:`surface_to_centre` moves a measured surface point along its viewing ray to the joint
  centre behind it.
- The ground (Webb's "support assumption"): :class:`GroundPlane` is a flat floor seen from a
  camera ``height`` m above it, pitched down by ``pitch`` rad (no roll). The joint that touches
  the floor lies where its ray meets the plane ``contact_height`` m above the floor.
  :func:`chain_depth` turns that known point into the reference joint's depth through the
  parts between them (see its docstring for why and how).
"""

from dataclasses import dataclass
import math
from typing import Optional, Sequence

from jointed_motion_ros.errors import FrameError
import numpy as np

ENCODINGS = ('16UC1', '32FC1')
"""Depth encodings accepted (REP 118); any other is refused with a message."""


class DepthImage:
    """
    A depth image kept as received (no copy, no full decode): pixels in metres on demand.

    Build it with :meth:`from_fields` from a sensor_msgs/Image's fields; :meth:`metres` of a
    region converts only that region: 16UC1 millimetres * 0.001, 0 -> NaN; 32FC1 metres,
    NaN, +-inf and values <= 0 -> NaN.
    """

    def __init__(self, values: np.ndarray, millimetres: bool, stamp_ns: int = 0,
                 frame_id: str = '') -> None:
        """Wrap (height, width) raw values (uint16 millimetres or float32 metres)."""
        self.values = values
        self.millimetres = bool(millimetres)
        self.stamp_ns = int(stamp_ns)
        self.frame_id = str(frame_id)

    @classmethod
    def from_fields(cls, encoding: str, is_bigendian: bool, step: int, width: int,
                    height: int, data, stamp_ns: int = 0, frame_id: str = '') -> 'DepthImage':
        """
        Check an Image's layout and wrap its data; FrameError names what does not fit.

        Reasons: 'depth_image_encoding' (not 16UC1 / 32FC1), 'depth_image_malformed' (empty,
        a step shorter than a row, a buffer shorter than step x height).
        """
        encoding = str(encoding)
        if encoding == '16UC1':
            item, kind = 2, 'u2'
        elif encoding == '32FC1':
            item, kind = 4, 'f4'
        else:
            raise FrameError('depth_image_encoding',
                             f'depth image encoding {encoding!r} refused: a depth image must be '
                             '16UC1 (millimetres, 0 = invalid) or 32FC1 (metres, NaN = '
                             'invalid), REP 118; is the topic a colour, IR or disparity image?')
        width, height, step = int(width), int(height), int(step)
        if width <= 0 or height <= 0:
            raise FrameError('depth_image_malformed',
                             f'depth image of {width}x{height} pixels is empty')
        if step < width * item:
            raise FrameError('depth_image_malformed',
                             f'depth image step {step} is less than width {width} x {item} '
                             'bytes')
        raw = _bytes_of(data)
        if raw.size < step * height:
            raise FrameError('depth_image_malformed',
                             f'depth image data has {raw.size} bytes; {width}x{height} '
                             f'{encoding} with step {step} needs {step * height}')
        rows = raw[:step * height].reshape(height, step)[:, :width * item]
        dtype = np.dtype(('>' if is_bigendian else '<') + kind)
        values = np.ascontiguousarray(rows).view(dtype)  # a copy only if rows are padded
        return cls(values.reshape(height, width), kind == 'u2', stamp_ns, frame_id)

    @property
    def width(self) -> int:
        """Columns."""
        return int(self.values.shape[1])

    @property
    def height(self) -> int:
        """Rows."""
        return int(self.values.shape[0])

    def metres(self, rows: slice = slice(None), cols: slice = slice(None)) -> np.ndarray:
        """Return a region (default: all) as float64 metres, NaN where invalid."""
        values = self.values[rows, cols]
        if self.millimetres:
            metres = values.astype(np.float64) * 0.001
            metres[values == 0] = np.nan
            return metres
        metres = values.astype(np.float64)
        with np.errstate(invalid='ignore'):
            metres[~np.isfinite(metres) | (metres <= 0.0)] = np.nan
        return metres


def decode_depth_image(encoding: str, is_bigendian: bool, step: int, width: int,
                       height: int, data) -> np.ndarray:
    """Return a whole Image as a (height, width) array of metres, NaN where invalid."""
    return DepthImage.from_fields(encoding, is_bigendian, step, width, height, data).metres()


def _bytes_of(data) -> np.ndarray:
    """Return the bytes of an Image's data (bytes, array('B'), list or uint8 array)."""
    if isinstance(data, (list, tuple)):
        return np.asarray(data, dtype=np.uint8)
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    return np.frombuffer(data, dtype=np.uint8)


def window_depth(image: DepthImage, u: float, v: float, window: int,
                 min_valid: float) -> tuple[float, int]:
    """
    Return (median depth of the valid pixels of the window at (u, v), valid pixel count).

    ``window`` is the side in pixels (odd), centred on the pixel containing (u, v) (pixel
    centres at integers, as in sensor_msgs/CameraInfo). Raises FrameError
    'reference_outside_depth_image' if (u, v) is off the image, 'depth_window_invalid' if
    fewer than ``min_valid`` (a fraction of the window's pixels inside the image) are valid.
    """
    height, width = image.height, image.width
    if not (math.isfinite(u) and math.isfinite(v)):
        raise FrameError('reference_missing', 'no pixel to read the depth image at')
    col, row = int(math.floor(u + 0.5)), int(math.floor(v + 0.5))
    if not (0 <= col < width and 0 <= row < height):
        raise FrameError('reference_outside_depth_image',
                         f'pixel ({u:.1f}, {v:.1f}) is outside the {width}x{height} depth image')
    half = max(int(window), 1) // 2
    patch = image.metres(slice(max(row - half, 0), row + half + 1),
                         slice(max(col - half, 0), col + half + 1))
    valid = patch[np.isfinite(patch)]
    needed = max(1, int(math.ceil(float(min_valid) * patch.size - 1e-9)))
    if valid.size < needed:
        raise FrameError('depth_window_invalid',
                         f'only {valid.size} of {patch.size} depth pixels valid around '
                         f'({u:.0f}, {v:.0f}) (need {needed})')
    return float(np.median(valid)), int(valid.size)


def map_pixels(pixels: np.ndarray, k_from: Sequence[float],
               k_to: Sequence[float]) -> np.ndarray:
    """Map (N, 2) pixels of one camera matrix K (3x3, row-major) to another's."""
    a = np.asarray(k_from, dtype=float).reshape(3, 3)
    b = np.asarray(k_to, dtype=float).reshape(3, 3)
    transform = b @ np.linalg.inv(a)
    pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
    homogeneous = np.column_stack([pixels, np.ones(len(pixels))]) @ transform.T
    return homogeneous[:, :2] / homogeneous[:, 2:3]


def surface_to_centre(surface_depth: float, direction: np.ndarray, offset: float) -> float:
    """Return the depth ``offset`` m beyond a surface point along its viewing ray."""
    direction = np.asarray(direction, dtype=float)
    return float(surface_depth + offset * direction[2] / np.linalg.norm(direction))


def combine_depths(depths: Sequence[float]) -> float:
    """Return the median of the finite depths (NaN if none): one hole or edge cannot move it."""
    values = np.asarray([d for d in depths if math.isfinite(d)], dtype=float)
    return float(np.median(values)) if values.size else math.nan


@dataclass(frozen=True)
class GroundPlane:
    """A flat floor below the camera: ``height`` m under the optical centre, ``pitch`` down."""

    height: float
    pitch: float = 0.0
    """Rad, positive = the optical axis looks down (0 = level)."""
    contact_height: float = 0.0
    """Height of the contact joint's centre above the floor (m), e.g. an ankle's."""

    @property
    def down(self) -> np.ndarray:
        """Return the world's down direction in the optical frame (x right, y down, z fwd)."""
        return np.array([0.0, math.cos(self.pitch), math.sin(self.pitch)])

    def intersect(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """
        Return where the ray meets the contact plane (the floor raised by contact_height).

        Raises FrameError 'ground_ray_above_horizon' if the ray does not go down to it in
        front of the camera.
        """
        down = self.down
        drop = self.height - self.contact_height
        along = float(down @ np.asarray(direction, dtype=float))
        start = float(down @ np.asarray(origin, dtype=float))
        if not along > 1e-6 * np.linalg.norm(direction) or not drop - start > 0.0:
            raise FrameError('ground_ray_above_horizon',
                             'the contact joint ray does not meet the floor in front of the '
                             'camera (above the horizon, or camera_height/pitch wrong?)')
        t = (drop - start) / along
        return np.asarray(origin, dtype=float) + t * np.asarray(direction, dtype=float)


def lowest_joint(pixels: np.ndarray, present: np.ndarray, candidates: Sequence[int]) -> int:
    """Return the candidate joint lowest in the image (largest row v) among those present."""
    best, best_v = -1, -math.inf
    for joint in candidates:
        if present[joint] and pixels[joint, 1] > best_v:
            best, best_v = int(joint), float(pixels[joint, 1])
    if best < 0:
        raise FrameError('ground_no_contact', 'no contact joint (ankle) seen in this frame')
    return best


def path_to_reference(part_start: np.ndarray, part_end: np.ndarray, part_of_joint: np.ndarray,
                      joint: int) -> list[tuple[int, int, int]]:
    """Return the parts from ``joint`` up to the root as (part, lower joint, upper joint)."""
    path = []
    while part_of_joint[joint] >= 0:
        part = int(part_of_joint[joint])
        path.append((part, int(joint), int(part_start[part])))
        joint = int(part_start[part])
    return path


def chain_depth(contact: np.ndarray, path: Sequence[tuple[int, int, int]],
                origins: np.ndarray, directions: np.ndarray, lengths: np.ndarray,
                previous: Optional[np.ndarray] = None) -> float:
    """
    Return the reference joint's depth, climbing from a known contact point up ``path``.

    Each upper joint lies on its viewing ray at the part's length from the lower one (ray
    meets sphere). The lengths are the solver's *lower bounds*, and where the ray misses the
    sphere (a bound still short of the truth, or noise) the joint goes to the ray's closest
    point: the paper's minimizing assumption, so a length not yet learned (0 at the start)
    degrades to "each part seen side-on" instead of failing. Of two intersections, the one
    nearer the joint's position in ``previous`` (the last solved frame, (J, 3), moved with the
    lower joint) is kept; without one, the one nearer in depth to the lower joint.
    Raises FrameError 'ground_chain_incomplete' if a joint on the path has no ray.
    """
    point = np.asarray(contact, dtype=float)
    for part, lower, upper in path:
        origin, direction = origins[upper], directions[upper]
        if not (np.all(np.isfinite(origin)) and np.all(np.isfinite(direction))):
            raise FrameError('ground_chain_incomplete',
                             f'joint {upper} between the contact joint and the reference is '
                             'missing, so the floor cannot give the reference depth')
        dd = float(direction @ direction)
        t_closest = float(direction @ (point - origin)) / dd
        closest = origin + t_closest * direction
        gap = float(np.linalg.norm(closest - point))
        radius = float(lengths[part]) if math.isfinite(lengths[part]) else 0.0
        if radius <= gap:
            point = closest
            continue
        half = math.sqrt((radius * radius - gap * gap) / dd)
        candidates = (closest - half * direction, closest + half * direction)
        if previous is not None and np.all(np.isfinite(previous[[lower, upper]])):
            predicted = point + previous[upper] - previous[lower]
            costs = [float(np.linalg.norm(c - predicted)) for c in candidates]
        else:
            costs = [abs(float(c[2] - point[2])) for c in candidates]
        point = candidates[int(np.argmin(costs))]
    return float(point[2])
