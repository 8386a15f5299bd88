"""
Known-truth depth images for tests and benchmarks: a body of capsules seen by a depth camera.

:class:`DepthRenderer` ray-casts a registered depth image (the keypoints' optical frame, any
resolution and intrinsics, distortion included) of a jointed object drawn as a capsule around
every part and a sphere at every joint, in front of an optional flat floor and a background
wall. The depth is the *surface* the sensor sees, not the joint centres: the distance from the
surface to a joint centre along the ray is that joint's sphere radius (see
``depth_image_offset``). :func:`image_fields` encodes metres as a sensor_msgs/Image would carry
them (16UC1 millimetres, 0 = invalid, or 32FC1 metres, NaN = invalid; either byte order, rows
padded); :func:`add_noise` and :func:`add_holes` spoil an image as real sensors do.
"""

from typing import Dict, Optional, Sequence

from jointed_motion_ros.camera import CameraModel
from jointed_motion_ros.depth_source import GroundPlane
from jointed_motion_ros.skeleton import Skeleton
import numpy as np

HUMAN_RADII = {
    'pelvis-spine': 0.11, 'spine-thorax': 0.11, 'pelvis-r_hip': 0.09, 'pelvis-l_hip': 0.09,
    'r_hip-r_knee': 0.07, 'l_hip-l_knee': 0.07, 'r_knee-r_ankle': 0.05,
    'l_knee-l_ankle': 0.05, 'thorax-neck': 0.05, 'neck-head': 0.09,
    'thorax-l_shoulder': 0.06, 'thorax-r_shoulder': 0.06, 'l_shoulder-l_elbow': 0.045,
    'r_shoulder-r_elbow': 0.045, 'l_elbow-l_wrist': 0.035, 'r_elbow-r_wrist': 0.035,
}
"""Capsule radii (m) of an adult, by h36m17 part name; other parts get DEFAULT_RADIUS."""
DEFAULT_RADIUS = 0.05


def part_radii(skeleton: Skeleton, radii: Optional[Dict[str, float]] = None) -> np.ndarray:
    """Return (P,) capsule radii: from ``radii`` (or HUMAN_RADII) by part name, else default."""
    table = HUMAN_RADII if radii is None else radii
    return np.array([table.get(name, DEFAULT_RADIUS) for name in skeleton.part_names])


def joint_radii(skeleton: Skeleton, radii: np.ndarray) -> np.ndarray:
    """Return (J,) sphere radii: the largest radius of the parts meeting at each joint."""
    out = np.zeros(skeleton.num_joints)
    for part, radius in enumerate(radii):
        for joint in (skeleton.part_start[part], skeleton.part_end[part]):
            out[joint] = max(out[joint], radius)
    return out


class DepthRenderer:
    """Ray-cast depth images of capsule bodies for one depth camera (rays cached)."""

    def __init__(self, camera: CameraModel, width: int, height: int,
                 floor: Optional[GroundPlane] = None, background: float = np.nan,
                 max_range: float = np.inf) -> None:
        """
        Cache the rays of every pixel and the static scene (floor, background wall).

        ``max_range`` (m): the sensor's range; the static scene beyond it gives no return
        (NaN), as a real sensor's floor near the horizon (else thousands of metres away).
        """
        self.width, self.height = int(width), int(height)
        cols, rows = np.meshgrid(np.arange(self.width, dtype=float),
                                 np.arange(self.height, dtype=float))
        pixels = np.column_stack([cols.ravel(), rows.ravel()])
        _, directions = camera.rays(pixels, 1.0)
        self.rays = directions.reshape(self.height, self.width, 3)
        self.camera = camera
        static = np.full((self.height, self.width), float(background))
        if floor is not None:
            along = self.rays @ floor.down
            with np.errstate(divide='ignore', invalid='ignore'):
                t = floor.height / along
            hit = np.isfinite(t) & (along > 0.0) & (t > 0.0)
            static = np.where(hit & ~(t > static), t, static)
        self.static = np.where(static > float(max_range), np.nan, static)

    def render(self, skeleton: Skeleton, joints: np.ndarray,
               radii: Optional[np.ndarray] = None, margin: int = 4) -> np.ndarray:
        """Return the (height, width) depth (m, NaN = no return) of the posed object."""
        joints = np.asarray(joints, dtype=float)
        radii = part_radii(skeleton) if radii is None else np.asarray(radii, dtype=float)
        spheres = joint_radii(skeleton, radii)
        depth = self.static.copy()
        box = self._box(joints, spheres, margin)
        if box is None:
            return depth
        r0, r1, c0, c1 = box
        d = self.rays[r0:r1, c0:c1].reshape(-1, 3)
        best = np.full(len(d), np.inf)
        dd = np.einsum('ij,ij->i', d, d)
        for joint in range(skeleton.num_joints):
            centre = joints[joint]
            if np.all(np.isfinite(centre)) and spheres[joint] > 0.0:
                best = np.minimum(best, _sphere(d, dd, centre, spheres[joint]))
        for part in range(skeleton.num_parts):
            a, b = joints[skeleton.part_start[part]], joints[skeleton.part_end[part]]
            if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
                best = np.minimum(best, _cylinder(d, dd, a, b, radii[part]))
        patch = depth[r0:r1, c0:c1]
        hit = np.isfinite(best).reshape(patch.shape)
        closer = hit & ~(best.reshape(patch.shape) > patch)
        patch[closer] = best.reshape(patch.shape)[closer]
        return depth

    def render_patches(self, joints: np.ndarray, half: int = 4) -> np.ndarray:
        """
        Return the static scene with a square of each joint's own depth at its pixel.

        The squares are (2 half + 1) pixels wide, fronto-parallel, nearer ones in front: a
        window median there reads exactly the joint's depth (offset 0), for exact tests.
        """
        depth = self.static.copy()
        joints = np.asarray(joints, dtype=float)
        order = np.argsort(-joints[:, 2])           # far first, near ones drawn over them
        pixels = self.camera.project(joints)
        for joint in order:
            u, v = pixels[joint]
            if not (np.isfinite(u) and np.isfinite(v) and joints[joint, 2] > 0.0):
                continue
            col, row = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
            rows = slice(max(row - half, 0), max(row + half + 1, 0))
            cols = slice(max(col - half, 0), max(col + half + 1, 0))
            depth[rows, cols] = joints[joint, 2]
        return depth

    def _box(self, joints: np.ndarray, spheres: np.ndarray, margin: int):
        """Return the pixel rows/columns (r0, r1, c0, c1) the object can cover, or None."""
        visible = np.all(np.isfinite(joints), axis=1) & (joints[:, 2] > 0.0)
        if not np.any(visible):
            return None
        pixels = self.camera.project(joints[visible])
        reach = spheres[visible].max() * self.camera.K[0, 0] / joints[visible, 2].min()
        pad = int(np.ceil(reach)) + int(margin)
        good = np.all(np.isfinite(pixels), axis=1)
        if not np.any(good):
            return None
        c0 = max(int(np.floor(pixels[good, 0].min())) - pad, 0)
        c1 = min(int(np.ceil(pixels[good, 0].max())) + pad + 1, self.width)
        r0 = max(int(np.floor(pixels[good, 1].min())) - pad, 0)
        r1 = min(int(np.ceil(pixels[good, 1].max())) + pad + 1, self.height)
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1


def _sphere(d: np.ndarray, dd: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Nearest t > 0 with |t d - centre| = radius, inf where the ray misses."""
    dc = d @ centre
    disc = dc * dc - dd * (centre @ centre - radius * radius)
    with np.errstate(invalid='ignore'):
        t = (dc - np.sqrt(disc)) / dd
    return np.where((disc >= 0.0) & (t > 0.0), t, np.inf)


def _cylinder(d: np.ndarray, dd: np.ndarray, a: np.ndarray, b: np.ndarray,
              radius: float) -> np.ndarray:
    """Nearest t > 0 on the side of the finite cylinder a-b (caps are the joint spheres)."""
    ba = b - a
    oa = -a
    baba = float(ba @ ba)
    if baba <= 0.0:
        return np.full(len(d), np.inf)
    bard = d @ ba
    baoa = float(ba @ oa)
    rdoa = d @ oa
    oaoa = float(oa @ oa)
    qa = baba * dd - bard * bard
    qb = baba * rdoa - baoa * bard
    qc = baba * oaoa - baoa * baoa - radius * radius * baba
    h = qb * qb - qa * qc
    with np.errstate(invalid='ignore', divide='ignore'):
        t = (-qb - np.sqrt(h)) / qa
    y = baoa + t * bard
    good = (h >= 0.0) & (qa > 1e-300) & (t > 0.0) & (y > 0.0) & (y < baba)
    return np.where(good, t, np.inf)


def add_noise(depth: np.ndarray, relative_sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Return ``depth`` with Gaussian noise of ``relative_sigma`` x distance on every pixel."""
    return depth * (1.0 + relative_sigma * rng.standard_normal(depth.shape))


def add_holes(depth: np.ndarray, fraction: float, rng: np.random.Generator,
              centres: Sequence[Sequence[float]] = (), radius: float = 0.0) -> np.ndarray:
    """
    Return ``depth`` with invalid pixels (NaN): ``fraction`` of them at random, plus discs.

    Each of ``centres`` ((u, v) pixels) gets a hole of ``radius`` pixels, as the NaN patches
    real sensors leave on dark or shiny clothing.
    """
    out = depth.copy()
    out[rng.random(depth.shape) < float(fraction)] = np.nan
    if radius > 0.0 and len(centres):
        rows, cols = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
        for u, v in centres:
            out[(cols - u) ** 2 + (rows - v) ** 2 <= radius * radius] = np.nan
    return out


def image_fields(depth: np.ndarray, encoding: str = '16UC1', is_bigendian: bool = False,
                 padding: int = 0) -> dict:
    """
    Return sensor_msgs/Image fields carrying ``depth`` (m; NaN, <= 0 = invalid).

    ``16UC1``: millimetres rounded, 0 where invalid, clipped to 65.535 m. ``32FC1``: metres,
    NaN where invalid. ``padding`` bytes end every row (step > width x bytes per pixel).
    Keys: encoding, is_bigendian, step, width, height, data (bytes).
    """
    depth = np.asarray(depth, dtype=float)
    height, width = depth.shape
    invalid = ~np.isfinite(depth) | (depth <= 0.0)
    order = '>' if is_bigendian else '<'
    if encoding == '16UC1':
        values = np.where(invalid, 0.0, np.clip(np.round(np.nan_to_num(depth) * 1000.0), 1,
                                                65535)).astype(order + 'u2')
    elif encoding == '32FC1':
        values = np.where(invalid, np.nan, depth).astype(order + 'f4')
    else:
        values = np.asarray(depth).astype(order + 'f8')  # for tests of refused encodings
    rows = values.view(np.uint8).reshape(height, -1)
    if padding:
        rows = np.hstack([rows, np.full((height, int(padding)), 0xAB, dtype=np.uint8)])
    return {'encoding': encoding, 'is_bigendian': bool(is_bigendian),
            'step': int(rows.shape[1]), 'width': int(width), 'height': int(height),
            'data': rows.tobytes()}


def add_depth_noise(depth: np.ndarray, coefficient: float,
                    rng: np.random.Generator) -> np.ndarray:
    """
    Return ``depth`` with Gaussian noise of sigma ``coefficient`` x depth^2 on every pixel.

    Structured-light and stereo sensors' depth error grows with the square of the distance
    (0.003 z^2 m is about 2 % of the depth at 4 m).
    """
    return depth + coefficient * depth * depth * rng.standard_normal(depth.shape)
