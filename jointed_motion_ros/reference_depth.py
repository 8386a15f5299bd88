"""
Where a frame's known point comes from: the ``reference_depth_source`` of the pipeline.

``topic`` takes the paired PointStamped's depth, ``depth_image`` the median depth around the
depth joints in the paired depth image, ``constant`` a parameter, ``ground_plane`` the floor
under the standing ankle climbed to the reference joint. The maths is in ``depth_source``;
this module holds the choices the parameters make and the frame's bookkeeping.
"""

from dataclasses import dataclass
import math
from typing import Any, Callable, List, Optional

from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.depth_source import (chain_depth, combine_depths, DepthImage,
                                             GroundPlane, map_pixels, path_to_reference,
                                             surface_to_centre, window_depth)
from jointed_motion_ros.errors import FrameError, ParameterError
from jointed_motion_ros.skeleton import Skeleton
import numpy as np

DEPTH_SOURCES = ('topic', 'depth_image', 'constant', 'ground_plane')
JOINT_WINDOW = 5
"""Side (pixels) of the window of every joint's depth sample (at most depth_image_window)."""


@dataclass
class DepthContext:
    """What the pipeline knows this frame that a depth source may need."""

    camera: CameraModel
    camera_info: Optional[CameraInfoData]
    depth_camera_info: Optional[CameraInfoData]
    lower_bounds: np.ndarray
    last_joints: Optional[np.ndarray]


class ReferenceDepth:
    """The configured source of the reference joint's depth, checked against the skeleton."""

    def __init__(self, config: Any, skeleton: Skeleton,
                 warn_once: Callable[[str, str], None]) -> None:
        """
        Check the source's settings (a PipelineConfig) against the skeleton.

        Raises ParameterError with the reason if they do not fit. ``warn_once(key, message)``
        logs a warning the first time a key comes.
        """
        self.config = config
        self.skeleton = skeleton
        self._warn_once = warn_once
        self.source = source = config.reference_depth_source
        if source not in DEPTH_SOURCES:
            raise ParameterError(f'unknown reference_depth_source {source!r}; choose one of '
                                 f'{", ".join(DEPTH_SOURCES)}')
        skeleton = self.skeleton
        names = skeleton.joint_names
        self.depth_image_joints = [skeleton.reference]
        spec = config.depth_image_joints.strip()
        if spec == 'auto':
            for first, second in skeleton.symmetric_parts:
                if skeleton.part_start[first] == skeleton.part_start[second] == \
                        skeleton.reference:
                    self.depth_image_joints += [int(skeleton.part_end[first]),
                                                int(skeleton.part_end[second])]
        elif spec:
            self.depth_image_joints = [self._joint(name.strip(), 'depth_image_joints')
                                       for name in spec.split(',') if name.strip()]
        self._ground: Optional[GroundPlane] = None
        self._contact_joints: List[int] = []
        if source == 'constant' and not (math.isfinite(config.reference_depth)
                                         and config.reference_depth > 0.0):
            raise ParameterError("reference_depth_source 'constant' needs reference_depth > 0 "
                                 f'(metres), got {config.reference_depth!r}')
        if source == 'ground_plane':
            values = (config.ground_camera_height, config.ground_camera_pitch,
                      config.ground_contact_height)
            if not all(math.isfinite(v) for v in values) or \
                    not config.ground_camera_height > config.ground_contact_height >= 0.0:
                raise ParameterError("reference_depth_source 'ground_plane' needs a finite "
                                     'ground_camera_height above ground_contact_height >= 0')
            if config.projection != 'perspective':
                raise ParameterError("reference_depth_source 'ground_plane' needs projection "
                                     "'perspective'")
            self._ground = GroundPlane(config.ground_camera_height, config.ground_camera_pitch,
                                       config.ground_contact_height)
            if config.ground_contact_joint:
                self._contact_joints = [self._joint(config.ground_contact_joint,
                                                    'ground_contact_joint')]
            else:
                self._contact_joints = [i for i, name in enumerate(names)
                                        if 'ankle' in name.lower()]
                if not self._contact_joints:
                    raise ParameterError(f'skeleton {skeleton.name!r} has no joint named like '
                                         'an ankle: set ground_contact_joint')
            self._paths = {joint: path_to_reference(
                skeleton.part_start, skeleton.part_end, skeleton.part_of_joint, joint)
                for joint in self._contact_joints}

    def _joint(self, name: str, parameter: str) -> int:
        if name not in self.skeleton.joint_names:
            raise ParameterError(f'{parameter}: skeleton {self.skeleton.name!r} has no joint '
                                 f'{name!r} (joints: {", ".join(self.skeleton.joint_names)})')
        return self.skeleton.joint_names.index(name)

    def depth(self, pixels: np.ndarray, frame_id: str, present: np.ndarray, depth_input: Any,
              frame: 'DepthContext') -> float:
        """
        Return the reference joint's distance in metres, or raise FrameError with the reason.

        ``depth_input`` is the paired depth (a float for 'topic', a DepthImage for
        'depth_image', None otherwise); ``present`` marks the joints seen this frame.
        """
        source = self.source
        if source == 'topic':
            return float(depth_input)
        if source == 'constant':
            return float(self.config.reference_depth)
        if source == 'depth_image':
            depth = self._depth_from_image(pixels, frame_id, present, depth_input, frame)
        else:
            depth = self._depth_from_ground(pixels, present, frame)
        if not (math.isfinite(depth) and depth > 0.0):
            raise FrameError('bad_depth', f'the {source} gave a reference depth of {depth!r}')
        return depth

    def _depth_from_image(self, pixels_all: np.ndarray, frame_id: str, present: np.ndarray,
                          image: DepthImage, frame: 'DepthContext') -> float:
        config = self.config
        if image.frame_id and frame_id and image.frame_id != frame_id:
            self._warn_once('depth_frame', f'depth image frame {image.frame_id!r} is not the '
                                           f'keypoints frame {frame_id!r}: is it '
                                           'registered (aligned) to the keypoints camera?')
        joints = [j for j in self.depth_image_joints if present[j]]
        if not joints:
            raise FrameError('depth_window_invalid', 'none of the depth_image_joints is seen')
        pixels = self._depth_pixels(pixels_all[joints], image, frame)
        _, directions = frame.camera.rays(pixels_all[joints], 1.0)
        depths, first_error = [], None
        for joint, (u, v), direction in zip(joints, pixels, directions):
            try:
                surface, _ = window_depth(image, u, v, config.depth_image_window,
                                          config.depth_image_min_valid)
            except FrameError as error:
                first_error = first_error or error
                continue
            if np.all(np.isfinite(direction)):
                depths.append(surface_to_centre(surface, direction, config.depth_image_offset))
        if not depths:
            raise first_error or FrameError('depth_window_invalid', 'no valid depth')
        return combine_depths(depths)

    def joint_depths(self, pixels_all: np.ndarray, present: np.ndarray, image: DepthImage,
                     frame: 'DepthContext') -> np.ndarray:
        """
        Return (J,) the depth of the first surface at every present joint, NaN where unknown.

        Each is the median of the valid pixels of a JOINT_WINDOW-wide window (smaller than
        the reference's, so a thin limb's window sees less of what lies around it), at least
        one valid pixel; a joint off the image or its window all holes gets NaN.
        """
        out = np.full(len(present), np.nan)
        joints = np.flatnonzero(present)
        if joints.size == 0:
            return out
        try:
            pixels = self._depth_pixels(pixels_all[joints], image, frame)
        except FrameError:
            return out
        window = min(JOINT_WINDOW, int(self.config.depth_image_window))
        for joint, (u, v) in zip(joints.tolist(), pixels.tolist()):
            try:
                out[joint] = window_depth(image, u, v, window, 0.0)[0]
            except FrameError:
                continue
        return out

    def _depth_pixels(self, pixels: np.ndarray, image: DepthImage,
                      frame: 'DepthContext') -> np.ndarray:
        """Keypoint pixels in the depth image: the same, or scaled through the two K."""
        info, depth_info = frame.camera_info, frame.depth_camera_info
        size = (image.width, image.height)
        if info is not None and size == (info.width, info.height):
            return pixels
        if depth_info is not None and size == (depth_info.width, depth_info.height):
            if info is not None:
                k_from = k_of(info, self.config.keypoints_rectified)
            else:
                c = self.config
                k_from = (c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0)
            return map_pixels(pixels, k_from, k_of(depth_info, self.config.keypoints_rectified))
        if info is None:
            self._warn_once('depth_size', f'depth image {size[0]}x{size[1]}: no camera_info '
                                          'gives the keypoints image size, so the depth image '
                                          'is taken to be registered pixel for pixel')
            return pixels
        raise FrameError('depth_image_size',
                         f'depth image is {size[0]}x{size[1]} but the keypoints camera_info '
                         f'is {info.width}x{info.height}, and no depth_camera_info of '
                         f'{size[0]}x{size[1]} has arrived to scale between them')

    def _depth_from_ground(self, pixels: np.ndarray, present: np.ndarray,
                           frame: 'DepthContext') -> float:
        """
        Return the reference depth from the floor: the nearest of the candidates' chains.

        Every candidate (each ankle) is at or above the floor, so where its ray meets the floor
        is as far as it can be, and the reference depth climbed from there is as far as the
        reference can be; the candidate that really stands gives the nearest one.
        """
        pixels = np.where(present[:, None], pixels, np.nan)
        origins, directions = frame.camera.rays(pixels, 1.0)
        depths, first_error = [], None
        for contact in self._contact_joints:
            try:
                if not (present[contact] and np.all(np.isfinite(directions[contact]))):
                    raise FrameError('ground_no_contact', 'no contact joint (' + ', '.join(
                        self.skeleton.joint_names[j] for j in self._contact_joints) +
                        ') seen in this frame')
                point = self._ground.intersect(origins[contact], directions[contact])
                lengths = frame.lower_bounds if self.config.ground_use_lengths else \
                    np.zeros(self.skeleton.num_parts)
                depths.append(chain_depth(point, self._paths[contact], origins, directions,
                                          lengths, frame.last_joints))
            except FrameError as error:
                first_error = first_error or error
        if not depths:
            raise first_error
        return min(depths)


def k_of(info: CameraInfoData, rectified: bool = False) -> tuple:
    """Return the 3x3 pixel matrix (row-major) of a CameraInfo: K, or P's left part."""
    if rectified and any(info.p):
        p = info.p
        return (p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10])
    return tuple(info.k)
