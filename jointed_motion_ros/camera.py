"""
Camera model: keypoint pixels to viewing rays in the camera optical frame, and back.

Modelled on image_geometry's ``PinholeCameraModel`` (vision_opencv), in plain numpy:

- Binning and ROI are handled as image_geometry does: binning divides the focal lengths and
  the principal point of K and P, the ROI offset is subtracted from the principal point first.
  Binning 0 means 1; an all-zero ROI means the full image. ``roi_do_rectify`` is not used
  (as in image_geometry's Python model): the ROI only shifts the principal point.
- By default keypoints are *raw* pixels of the (distorted) image the detector ran on: they are
  undistorted with K and D (``plumb_bob``, ``rational_polynomial``, ``equidistant``) by an
  iterative inverse run to convergence (Newton, ~1e-15 in normalised coordinates). With the
  image size known, the keypoints start Newton from a table of that inverse over the image
  (``lens_table``, built once per camera): the same rays to its tolerance, 2.5-7 x faster.
- Frame of the rays: the keypoints' ``header.frame_id`` is the camera's optical frame, the
  frame K and D describe. Rays are expressed there. Undistorted normalised coordinates already
  are that frame; R (the rectification rotation) maps it to the rectified frame of P, so for
  raw keypoints R cancels out (rectify with R, return with R^T), and for a monocular camera
  R is the identity anyway. This differs from image_geometry's ``projectPixelTo3dRay`` (rays in
  the rectified frame) only for a stereo camera with R != I.
- ``keypoints_rectified=True``: the pixels are in the rectified image; rays come from P's
  focal lengths, skew and principal point, rotated back to the optical frame by R^T. P's
  translation column (Tx, Ty of a second stereo camera) is ignored, as image_geometry's
  ``projectPixelTo3dRay`` ignores it.
- ``projection='orthographic'``: scaled parallel projection (Webb 1980), with scale
  f / reference_depth: ray origins ((u - cx) z0 / fx, (v - cy) z0 / fy, 0) (after undistortion),
  directions (0, 0, 1).

Every ray is returned with direction z = 1 and origin z = 0, so the point at depth z on ray i
is ``origins[i] + z * directions[i]``.
"""

from dataclasses import dataclass
from itertools import chain
import math
from typing import List, Optional, Sequence

from jointed_motion_ros.errors import CameraError
from jointed_motion_ros.lens_table import InverseTable, RadialTable
import numpy as np

PROJECTIONS = ('perspective', 'orthographic')
DISTORTION_MODELS = ('plumb_bob', 'rational_polynomial', 'equidistant')
NO_DISTORTION_NAMES = ('', 'none')
_MAX_ITERATIONS = 100
_TOLERANCE = 1e-15
_TABLES: dict = {}
"""The lens inverse tables built so far, by lens, pixel matrix and image size (oldest first)."""
_MAX_TABLES = 8


@dataclass(frozen=True)
class CameraInfoData:
    """A plain copy of the sensor_msgs/CameraInfo fields this package uses."""

    width: int
    height: int
    distortion_model: str
    d: tuple[float, ...]
    k: tuple[float, ...]
    r: tuple[float, ...]
    p: tuple[float, ...]
    binning_x: int = 0
    binning_y: int = 0
    roi_x_offset: int = 0
    roi_y_offset: int = 0
    roi_width: int = 0
    roi_height: int = 0
    roi_do_rectify: bool = False


def _matrix(values: Sequence[float], rows: int, cols: int, name: str) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise CameraError(f'camera_info {name} is not a list of numbers') from None
    if array.size != rows * cols:
        raise CameraError(
            f'camera_info {name} must have {rows * cols} elements, got {array.size}')
    if not np.all(np.isfinite(array)):
        raise CameraError(f'camera_info {name} has non-finite elements: {array.tolist()}')
    return array.reshape(rows, cols)


def _check_intrinsics(matrix: np.ndarray, name: str) -> None:
    fx, fy = matrix[0, 0], matrix[1, 1]
    for label, value in (('fx', fx), ('fy', fy)):
        if not math.isfinite(value) or value <= 0.0:
            raise CameraError(
                f'{name} focal length {label} = {value} must be finite and > 0 '
                f'(an all-zero {name} means an uncalibrated camera)')
    for label, value in (('cx', matrix[0, 2]), ('cy', matrix[1, 2])):
        if not math.isfinite(value):
            raise CameraError(f'{name} principal point {label} = {value} is not finite')
    det = np.linalg.det(matrix[:3, :3])
    if not abs(det) > 1e-12 * fx * fy:
        raise CameraError(f'{name} is singular (determinant {det}): {matrix[:3, :3].tolist()}')
    if (matrix[1, 0] != 0.0 or matrix[2, 0] != 0.0 or matrix[2, 1] != 0.0
            or abs(matrix[2, 2] - 1.0) > 1e-12):
        raise CameraError(
            f'{name} is not a camera matrix (upper triangular, last row (0, 0, 1)): '
            f'{matrix[:3, :3].tolist()}')


def _check_projection(projection: str) -> str:
    if projection not in PROJECTIONS:
        raise CameraError(
            f'unknown projection {projection!r}; choose one of {", ".join(PROJECTIONS)}')
    return projection


class _Distortion:
    """Forward lens distortion of normalised coordinates and its iterative inverse."""

    def __init__(self, model: str, d: Sequence[float]) -> None:
        coefficients = np.asarray(d, dtype=float).reshape(-1)
        if not np.all(np.isfinite(coefficients)):
            raise CameraError(f'distortion coefficients D are not finite: {list(d)}')
        self.model = model
        if model in NO_DISTORTION_NAMES:
            if np.any(coefficients != 0.0):
                raise CameraError(
                    f'unknown distortion model {model!r} with non-zero D {list(d)}; '
                    f'known models are {", ".join(DISTORTION_MODELS)}')
            self.kind = 'none'
            self.c = np.zeros(8)
        elif model == 'plumb_bob':
            if coefficients.size == 0:
                coefficients = np.zeros(5)
            if coefficients.size not in (4, 5):
                raise CameraError(
                    f'plumb_bob distortion needs 5 coefficients (k1 k2 p1 p2 k3), got '
                    f'{coefficients.size}')
            self.kind = 'radtan'
            self.c = np.zeros(8)
            self.c[:coefficients.size] = coefficients
        elif model == 'rational_polynomial':
            if coefficients.size == 0:
                coefficients = np.zeros(8)
            if coefficients.size != 8:
                raise CameraError(
                    f'rational_polynomial distortion needs 8 coefficients '
                    f'(k1 k2 p1 p2 k3 k4 k5 k6), got {coefficients.size}')
            self.kind = 'radtan'
            self.c = coefficients.copy()
        elif model == 'equidistant':
            if coefficients.size == 0:
                coefficients = np.zeros(4)
            if coefficients.size != 4:
                raise CameraError(
                    f'equidistant distortion needs 4 coefficients (k1 k2 k3 k4), got '
                    f'{coefficients.size}')
            self.kind = 'equidistant'
            self.c = coefficients.copy()
        else:
            raise CameraError(
                f'unknown distortion model {model!r}; known models are '
                f'{", ".join(DISTORTION_MODELS)} (or "" with D all zero)')
        if self.kind != 'none' and not np.any(self.c != 0.0):
            self.kind = 'none'
        self._terms = self.c.tolist()
        """The coefficients as plain floats (the per-call arithmetic's)."""
        self._rational = self.kind == 'radtan' and any(term != 0.0 for term in self._terms[5:])
        """A radial-tangential gain with a denominator (k4, k5 or k6 set), not plumb_bob's 1."""

    # --- radial-tangential (OpenCV: k1 k2 p1 p2 k3 k4 k5 k6) ---------------------------

    def _radtan(self, x: np.ndarray, y: np.ndarray, jacobian: bool = False):
        k1, k2, p1, p2, k3, k4, k5, k6 = self._terms
        rational = self._rational
        r2 = x * x + y * y
        num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if rational:
            den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
            g = num / den
        else:  # the denominator is 1 (plumb_bob): num / 1 and its derivative, to the bit
            g = num
        xd = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        if not jacobian:
            return xd, yd
        dnum = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3)
        if rational:
            dden = k4 + r2 * (2.0 * k5 + r2 * 3.0 * k6)
            dg = (dnum * den - num * dden) / (den * den)    # d g / d r2
        else:
            dg = dnum
        a = g + 2.0 * x * x * dg + 2.0 * p1 * y + 6.0 * p2 * x
        b = 2.0 * x * y * dg + 2.0 * p1 * x + 2.0 * p2 * y
        d = g + 2.0 * y * y * dg + 6.0 * p1 * y + 2.0 * p2 * x
        return xd, yd, a, b, b, d, g

    def jacobian(self, x: np.ndarray, y: np.ndarray) -> tuple:
        """Return the radial-tangential distortion of (x, y), its Jacobian (a, b, c, d), gain."""
        return self._radtan(x, y, jacobian=True)

    def _undistort_radtan(self, xd: np.ndarray, yd: np.ndarray):
        x, y = xd.copy(), yd.copy()
        scale = 1.0 + np.hypot(xd, yd)
        done = ~(np.isfinite(xd) & np.isfinite(yd))
        for _ in range(_MAX_ITERATIONS):
            fx, fy, a, b, c, d, _ = self._radtan(x, y, jacobian=True)
            ex, ey = fx - xd, fy - yd
            error = np.hypot(ex, ey)
            done = done | (error <= _TOLERANCE * scale)
            if np.all(done):
                break
            det = a * d - b * c
            with np.errstate(divide='ignore', invalid='ignore'):
                sx = (d * ex - b * ey) / det
                sy = (a * ey - c * ex) / det
            step = np.where(done | ~np.isfinite(sx) | ~np.isfinite(sy), 0.0, 1.0)
            sx, sy = np.nan_to_num(sx), np.nan_to_num(sy)
            # backtrack where a full Newton step would not reduce the residual
            for _ in range(30):
                nx, ny = x - step * sx, y - step * sy
                gx, gy = self._radtan(nx, ny)
                worse = (np.hypot(gx - xd, gy - yd) > error) & (step > 0)
                if not np.any(worse):
                    break
                step = np.where(worse, step * 0.5, step)
            x, y = x - step * sx, y - step * sy
        fx, fy = self._radtan(x, y)
        bad = ~(np.hypot(fx - xd, fy - yd) <= 1e-12 * scale) | ~self.on_lens_branch(x, y)
        return np.where(bad, np.nan, x), np.where(bad, np.nan, y)

    def on_lens_branch(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """
        Tell where undistorted (x, y) lie on the branch seen through the lens (radial-tangential).

        The distortion must be orientation-preserving and not mirroring all along the segment
        from the centre to (x, y): 16 points along it, in one pass over a leading axis.
        """
        t = np.linspace(1.0 / 16.0, 1.0, 16).reshape((16,) + (1,) * np.ndim(x))
        _, _, a, b, c, d, _ = self._radtan(t * x, t * y, jacobian=True)
        k1, k2, _, _, k3, k4, k5, k6 = self.c
        r2 = (t * t) * (x * x + y * y)
        g = (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        with np.errstate(invalid='ignore'):
            return np.logical_and.reduce((a * d - b * c > 0.0) & (g > 0.0), axis=0)

    # --- equidistant (OpenCV fisheye: theta_d = theta (1 + k1 t^2 + ... + k4 t^8)) ------

    def _theta_d(self, theta: np.ndarray) -> np.ndarray:
        k1, k2, k3, k4 = self.c
        t2 = theta * theta
        return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def _equidistant(self, x: np.ndarray, y: np.ndarray):
        r = np.hypot(x, y)
        theta = np.arctan(r)
        with np.errstate(divide='ignore', invalid='ignore'):
            factor = np.where(r > 1e-300, self._theta_d(theta) / r, 1.0)
        return x * factor, y * factor

    def slope(self, theta: np.ndarray) -> np.ndarray:
        """Return d theta_d / d theta of the equidistant model at ``theta``."""
        k1, k2, k3, k4 = self._terms
        t2 = theta * theta
        return 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))

    def theta_d(self, theta: np.ndarray) -> np.ndarray:
        """Return the equidistant model's distorted radius at angle ``theta``."""
        return self._theta_d(theta)

    def _undistort_equidistant(self, xd: np.ndarray, yd: np.ndarray):
        k1, k2, k3, k4 = self.c
        rd = np.hypot(xd, yd)
        theta = np.minimum(rd, 1.5)
        done = ~np.isfinite(rd)
        for _ in range(_MAX_ITERATIONS):
            t2 = theta * theta
            error = self._theta_d(theta) - rd
            done = done | (np.abs(error) <= _TOLERANCE * (1.0 + rd))
            if np.all(done):
                break
            slope = 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            with np.errstate(divide='ignore', invalid='ignore'):
                step = np.where(done, 0.0, error / slope)
            theta = np.clip(theta - np.nan_to_num(step), 0.0, math.pi / 2 - 1e-9)
        bad = ~(np.abs(self._theta_d(theta) - rd) <= 1e-12 * (1.0 + rd))
        # theta_d must rise from 0 to theta: 16 points along it, in one pass
        t = np.linspace(1.0 / 16.0, 1.0, 16).reshape((16,) + (1,) * np.ndim(theta))
        t2 = (t * theta) ** 2
        slope = 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        with np.errstate(invalid='ignore'):
            bad |= np.logical_or.reduce(~(slope > 0.0), axis=0)
        with np.errstate(divide='ignore', invalid='ignore'):
            factor = np.where(rd > 1e-300, np.tan(theta) / rd, 1.0)
        factor = np.where(bad, np.nan, factor)
        return xd * factor, yd * factor

    def distort(self, x: np.ndarray, y: np.ndarray):
        """Map ideal normalised coordinates to distorted ones."""
        if self.kind == 'none':
            return x, y
        if self.kind == 'radtan':
            return self._radtan(x, y)
        return self._equidistant(x, y)

    def undistort(self, xd: np.ndarray, yd: np.ndarray):
        """Invert ``distort`` to convergence; NaN where it has no inverse."""
        if self.kind == 'none':
            return xd, yd
        if self.kind == 'radtan':
            return self._undistort_radtan(xd, yd)
        return self._undistort_equidistant(xd, yd)


class CameraModel:
    """Pixels <-> viewing rays in the camera optical frame (see the module docstring)."""

    def __init__(self, k: np.ndarray, distortion: _Distortion, r: np.ndarray, p: np.ndarray,
                 projection: str = 'perspective', keypoints_rectified: bool = False,
                 width: int = 0, height: int = 0) -> None:
        """Build from adjusted (binned, ROI-shifted) matrices; prefer the classmethods."""
        self.projection = _check_projection(projection)
        self.keypoints_rectified = bool(keypoints_rectified)
        self.K = np.array(k, dtype=float)
        self.R = np.array(r, dtype=float)
        self.P = np.array(p, dtype=float)
        self._distortion = distortion
        self.width = int(width)
        self.height = int(height)
        # raw keypoints through a lens, the image size known: undistorted from a table of the
        # exact inverse (``lens_table``), 2.5-7 x faster, the same to its tolerance
        self._table_wanted = (not self.keypoints_rectified and distortion.kind != 'none'
                              and self.width > 0 and self.height > 0)
        self._table: Optional[InverseTable | RadialTable] = None
        # the matrix that maps the keypoints' pixels to normalised coordinates
        self._pixel_matrix = self.P[:, :3].copy() if self.keypoints_rectified else self.K
        self._pixel_inverse = np.linalg.inv(self._pixel_matrix)
        for array in (self.K, self.R, self.P, self._pixel_matrix, self._pixel_inverse):
            array.flags.writeable = False
        # the common case, cached per camera: rays straight from the inverse pixel matrix
        self._plain = (self.projection == 'perspective' and not self.keypoints_rectified
                       and distortion.kind == 'none')
        m = self._pixel_inverse
        self._inverse_terms = (float(m[0, 0]), float(m[0, 1]), float(m[0, 2]),
                               float(m[1, 1]), float(m[1, 2]))
        # no skew and cx != 0: x = m00 u + m02 is m00 u + m01 v + m02 to the bit wherever v is
        # finite (m01 v is +-0 and cannot change a non-zero sum), and rows with v not finite
        # are NaN either way, so x and y come from one multiply and one add
        self._diagonal = float(m[0, 1]) == 0.0 and float(m[0, 2]) != 0.0
        self._scale = np.array([m[0, 0], m[1, 1]])
        self._offset = np.array([m[0, 2], m[1, 2]])

    # --- construction -----------------------------------------------------------------

    @classmethod
    def from_camera_info(cls, info: CameraInfoData, projection: str = 'perspective',
                         keypoints_rectified: bool = False) -> 'CameraModel':
        """Build from a CameraInfo copy; CameraError names what makes it unusable."""
        _check_projection(projection)
        k = _matrix(info.k, 3, 3, 'K').copy()
        r = _matrix(info.r, 3, 3, 'R')
        p = _matrix(info.p, 3, 4, 'P').copy()
        for name in ('binning_x', 'binning_y', 'roi_x_offset', 'roi_y_offset', 'roi_width',
                     'roi_height', 'width', 'height'):
            if int(getattr(info, name)) < 0:
                raise CameraError(f'camera_info {name} = {getattr(info, name)} is negative')
        bx, by = max(1, int(info.binning_x)), max(1, int(info.binning_y))
        ox, oy = int(info.roi_x_offset), int(info.roi_y_offset)
        _check_intrinsics(k, 'K')
        if not np.any(r):
            r = np.eye(3)       # all-zero R: uncalibrated driver, no rectification
        if np.any(np.abs(r) > 1.0 + 1e-6) or \
                not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise CameraError(f'camera_info R is not a rotation matrix: {r.tolist()}')
        if keypoints_rectified:
            if not np.any(p):
                raise CameraError('camera_info P is all zero, so keypoints_rectified=True '
                                  'has no rectified camera to use')
            _check_intrinsics(p, 'P')
        distortion = _Distortion(str(info.distortion_model), info.d)
        # binning and ROI exactly as image_geometry's PinholeCameraModel.fromCameraInfo
        for m in (k, p):
            m[0, 0] /= bx
            m[1, 1] /= by
            m[0, 1] /= bx
            m[0, 2] = (m[0, 2] - ox) / bx
            m[1, 2] = (m[1, 2] - oy) / by
        width = int(info.roi_width) or int(info.width)
        height = int(info.roi_height) or int(info.height)
        return cls(k, distortion, r, p, projection, keypoints_rectified,
                   width // bx, height // by)

    @classmethod
    def from_intrinsics(cls, fx: float, fy: float, cx: float, cy: float,
                        projection: str = 'perspective', width: int = 0,
                        height: int = 0) -> 'CameraModel':
        """Build a distortion-free camera from focal lengths and principal point (pixels)."""
        _check_projection(projection)
        try:
            values = [float(v) for v in (fx, fy, cx, cy)]
        except (TypeError, ValueError):
            raise CameraError(f'intrinsics must be numbers, got {(fx, fy, cx, cy)}') from None
        k = np.array([[values[0], 0.0, values[2]], [0.0, values[1], values[3]],
                      [0.0, 0.0, 1.0]])
        _check_intrinsics(k, 'intrinsics')
        p = np.hstack([k, np.zeros((3, 1))])
        return cls(k, _Distortion('', ()), np.eye(3), p, projection, False, width, height)

    # --- read-only facts --------------------------------------------------------------

    @property
    def fx(self) -> float:
        """Return the focal length x (px) of the matrix the keypoints are read with."""
        return float(self._pixel_matrix[0, 0])

    @property
    def fy(self) -> float:
        """Return the focal length y (px) of the matrix the keypoints are read with."""
        return float(self._pixel_matrix[1, 1])

    @property
    def cx(self) -> float:
        """Return the principal point x (px) of the matrix the keypoints are read with."""
        return float(self._pixel_matrix[0, 2])

    @property
    def cy(self) -> float:
        """Return the principal point y (px) of the matrix the keypoints are read with."""
        return float(self._pixel_matrix[1, 2])

    @property
    def distortion_model(self) -> str:
        """Return the distortion model name ('' when none)."""
        return self._distortion.model

    @property
    def distorted(self) -> bool:
        """Return True if keypoints are undistorted before making rays."""
        return not self.keypoints_rectified and self._distortion.kind != 'none'

    # --- normalised coordinates <-> pixels --------------------------------------------
    # "Image frame": the rectified frame for rectified keypoints, else the optical frame.

    def _image_xy(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels -> ideal normalised coordinates in the image frame (NaN if none)."""
        u, v = pixels[:, 0], pixels[:, 1]
        x, y = self._normalised(u, v)
        if self.keypoints_rectified:
            return x, y
        if self._table_wanted:
            return self._inverse_table().undistort(u, v, x, y)
        return self._distortion.undistort(x, y)

    def _normalised(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (u, v) -> normalised coordinates through the inverse pixel matrix."""
        m = self._pixel_inverse
        with np.errstate(invalid='ignore'):
            return m[0, 0] * u + m[0, 1] * v + m[0, 2], m[1, 1] * v + m[1, 2]

    def _new_table(self) -> InverseTable | RadialTable:
        """Tabulate the lens's inverse over the image: on a pixel grid, or radially."""
        distortion = self._distortion
        if distortion.kind == 'radtan':
            return InverseTable(self.width, self.height, self._normalised,
                                distortion.jacobian, distortion.on_lens_branch,
                                distortion.undistort, _TOLERANCE)
        corners_x, corners_y = self._normalised(np.array([0.0, self.width, 0.0, self.width]),
                                                np.array([0.0, 0.0, self.height, self.height]))
        return RadialTable(float(np.max(np.hypot(corners_x, corners_y))), distortion.theta_d,
                           distortion.slope, distortion.undistort, _TOLERANCE)

    def prepare(self) -> None:
        """Build what the first keypoints would otherwise wait for (a lens's inverse table)."""
        if self._table_wanted:
            self._inverse_table()

    def _inverse_table(self) -> InverseTable | RadialTable:
        """Return the lens's inverse over the image (``lens_table``), built on first use."""
        if self._table is None:
            distortion = self._distortion
            key = (distortion.model, tuple(distortion.c.tolist()),
                   tuple(self._pixel_inverse.ravel().tolist()), self.width, self.height)
            table = _TABLES.get(key)
            if table is None:  # the same camera in every person's pipeline: built once
                table = self._new_table()
                if len(_TABLES) >= _MAX_TABLES:
                    _TABLES.pop(next(iter(_TABLES)))
                _TABLES[key] = table
            self._table = table
        return self._table

    def _pixels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ideal normalised image-frame coordinates -> (N, 2) keypoint pixels."""
        if not self.keypoints_rectified:
            x, y = self._distortion.distort(x, y)
        m = self._pixel_matrix
        return np.stack([m[0, 0] * x + m[0, 1] * y + m[0, 2], m[1, 1] * y + m[1, 2]], axis=1)

    @staticmethod
    def _as_rows(array: np.ndarray, width: int, name: str) -> tuple[np.ndarray, tuple]:
        a = np.asarray(array, dtype=float)
        if a.ndim == 0 or a.shape[-1] != width:
            raise CameraError(f'{name} must have shape (N, {width}), got {a.shape}')
        return a.reshape(-1, width), a.shape[:-1]

    def _depth(self, reference_depth: Optional[float], what: str) -> float:
        if reference_depth is None:
            raise CameraError(f'orthographic {what} needs the reference depth')
        z0 = float(reference_depth)
        if not math.isfinite(z0) or z0 <= 0.0:
            raise CameraError(
                f'orthographic {what} needs a finite reference depth > 0, got {z0}')
        return z0

    # --- the two public operations ----------------------------------------------------

    def rays(self, pixels: np.ndarray,
             reference_depth: Optional[float] = None) -> tuple[np.ndarray, np.ndarray]:
        """
        Turn (N, 2) keypoint pixels into viewing rays: origins (N, 3), directions (N, 3).

        Directions have z = 1 and origins z = 0: the point at depth z on ray i is
        ``origins[i] + z * directions[i]``. Perspective: origins are 0 (the optical centre).
        Orthographic: directions are the optical axis, origins scaled by the reference depth
        (required then). NaN pixels, and pixels with no undistorted inverse, give NaN rows.
        """
        rows, shape = self._as_rows(pixels, 2, 'pixels')
        if self._plain:
            return self._plain_rays(rows, shape)
        x, y = self._image_xy(rows)
        ones, zeros = np.ones_like(x), np.zeros_like(x)
        if self.projection == 'perspective':
            directions = np.stack([x, y, ones], axis=1)
            origins = np.stack([zeros, zeros, zeros], axis=1)
        else:
            z0 = self._depth(reference_depth, 'rays')
            directions = np.stack([zeros, zeros, ones], axis=1)
            origins = np.stack([x * z0, y * z0, zeros], axis=1)
        if self.keypoints_rectified:     # rectified frame -> optical frame: apply R^T
            directions = directions @ self.R
            origins = origins @ self.R
            with np.errstate(divide='ignore', invalid='ignore'):
                directions = np.where(directions[:, 2:3] > 0,
                                      directions / directions[:, 2:3], np.nan)
            origins = origins - origins[:, 2:3] * directions
        bad = ~(np.all(np.isfinite(directions), axis=1) & np.all(np.isfinite(origins), axis=1))
        origins[bad] = np.nan
        directions[bad] = np.nan
        return origins.reshape(shape + (3,)), directions.reshape(shape + (3,))

    def ray_direction_rows(self, pixels: Sequence[Sequence[float]]) -> Optional[List[List[float]]]:
        """
        Return ``rays``' directions for finite (u, v) pixels as plain [x, y, 1.0] rows, or None.

        The same numbers as ``rays`` (whose origins are all 0 then), without numpy, for the
        common camera only (perspective, raw keypoints, no distortion): None for any other
        camera, or if a direction is not finite (``rays`` then tells the rows apart).
        """
        if not self._plain:
            return None
        m00, m01, m02, m11, m12 = self._inverse_terms
        if self._diagonal:  # as in _plain_rays: m00 u + m02 is m00 u + m01 v + m02 here
            rows = [[m00 * u + m02, m11 * v + m12, 1.0] for u, v in pixels]
        else:
            rows = [[m00 * u + m01 * v + m02, m11 * v + m12, 1.0] for u, v in pixels]
        if not math.isfinite(sum(chain.from_iterable(rows))):
            return None  # a finite sum has no NaN or infinity in it
        return rows

    def _plain_rays(self, rows: np.ndarray, shape: tuple) -> tuple[np.ndarray, np.ndarray]:
        """``rays`` for a perspective camera, raw keypoints, no distortion: the same numbers."""
        directions = np.empty((len(rows), 3))
        xy = directions[:, :2]
        if self._diagonal:
            np.multiply(rows, self._scale, out=xy)
            np.add(xy, self._offset, out=xy)
        else:
            m00, m01, m02, m11, m12 = self._inverse_terms
            u, v = rows[:, 0], rows[:, 1]
            with np.errstate(invalid='ignore'):
                np.add(m00 * u + m01 * v, m02, out=directions[:, 0])
                np.add(m11 * v, m12, out=directions[:, 1])
        directions[:, 2] = 1.0
        origins = np.zeros((len(rows), 3))
        finite = np.isfinite(xy)
        if not np.logical_and.reduce(finite, axis=None):
            bad = ~np.logical_and.reduce(finite, axis=1)
            origins[bad] = np.nan
            directions[bad] = np.nan
        if len(shape) == 1:
            return origins, directions
        return origins.reshape(shape + (3,)), directions.reshape(shape + (3,))

    def project(self, points: np.ndarray, reference_depth: Optional[float] = None) -> np.ndarray:
        """
        Project (N, 3) optical-frame points to (N, 2) keypoint pixels (inverse of ``rays``).

        Distortion is applied for raw keypoints. Perspective: points with z <= 0 give NaN.
        Orthographic: needs ``reference_depth`` (the scale of the parallel projection).
        """
        rows, shape = self._as_rows(points, 3, 'points')
        if self.keypoints_rectified:     # optical frame -> rectified frame: apply R
            rows = rows @ self.R.T
        if self.projection == 'perspective':
            with np.errstate(divide='ignore', invalid='ignore'):
                z = np.where(rows[:, 2] > 0, rows[:, 2], np.nan)
                x, y = rows[:, 0] / z, rows[:, 1] / z
        else:
            z0 = self._depth(reference_depth, 'project')
            x, y = rows[:, 0] / z0, rows[:, 1] / z0
            x = np.where(np.isfinite(rows[:, 2]), x, np.nan)
        pixels = self._pixels(x, y)
        pixels[~np.all(np.isfinite(pixels), axis=1)] = np.nan
        return pixels.reshape(shape + (2,))

    def contains(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Return (N,) bool: pixel inside the image (width x height known), with a margin."""
        rows, shape = self._as_rows(pixels, 2, 'pixels')
        if self.width <= 0 or self.height <= 0:
            raise CameraError('image size unknown (width and height are 0)')
        with np.errstate(invalid='ignore'):
            inside = ((rows[:, 0] >= margin) & (rows[:, 0] <= self.width - margin)
                      & (rows[:, 1] >= margin) & (rows[:, 1] <= self.height - margin))
        return inside.reshape(shape)
