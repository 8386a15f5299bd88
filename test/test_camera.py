"""Tests of the camera model: distortion round trips, binning/ROI, orthographic, errors."""

import math

from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.errors import CameraError, JointedMotionError
import numpy as np
import pytest

K = (1100.0, 0.0, 640.0, 0.0, 1050.0, 360.0, 0.0, 0.0, 1.0)
I3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
P = (1000.0, 0.0, 630.0, 0.0, 0.0, 1000.0, 350.0, 0.0, 0.0, 0.0, 1.0, 0.0)
STRONG = {
    'plumb_bob': (-0.42, 0.21, 0.003, -0.002, -0.05),
    'rational_polynomial': (-0.35, 0.15, 0.002, -0.001, -0.03, 0.1, 0.02, 0.01),
    'equidistant': (-0.05, 0.02, -0.01, 0.003),
}


def info(**fields):
    """Return a 1280x720 CameraInfoData, fields overridden."""
    base = {'width': 1280, 'height': 720, 'distortion_model': 'plumb_bob', 'd': (0.0,) * 5,
            'k': K, 'r': I3, 'p': P}
    base.update(fields)
    return CameraInfoData(**base)


def rotation(axis, angle):
    """Return the rotation matrix about a unit axis (Rodrigues)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    c, s = math.cos(angle), math.sin(angle)
    x = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) * c + s * x + (1 - c) * np.outer(axis, axis)


def scene(n=5000, seed=0):
    """Return random points 2.5-6 m in front of the camera, filling the field of view."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(2.5, 6.0, n)
    x = rng.uniform(-0.55, 0.55, n) * z
    y = rng.uniform(-0.33, 0.33, n) * z
    return np.stack([x, y, z], axis=1)


def hit(camera, points, z0=None):
    """Return the points at the true depth on the rays through the projections of points."""
    origins, directions = camera.rays(camera.project(points, z0), z0)
    return origins + points[:, 2:3] * directions


@pytest.mark.parametrize('model', sorted(STRONG))
def test_round_trip_strong_distortion(model):
    camera = CameraModel.from_camera_info(info(distortion_model=model, d=STRONG[model]))
    assert camera.distorted
    points = scene()
    pixels = camera.project(points)
    assert np.all(np.isfinite(pixels))
    # the distortion is really strong: pixels move by tens of pixels at the edge
    ideal = CameraModel.from_camera_info(info()).project(points)
    assert np.max(np.linalg.norm(pixels - ideal, axis=1)) > 30.0
    back = hit(camera, points)
    assert np.max(np.abs(back - points)) < 1e-9
    origins, directions = camera.rays(pixels)
    assert np.all(origins == 0.0) and np.all(directions[:, 2] == 1.0)
    # and pixels -> rays -> pixels
    assert np.max(np.abs(camera.project(directions * 3.0) - pixels)) < 1e-9


def test_iterative_inverse_converges_beyond_five_steps():
    camera = CameraModel.from_camera_info(info(d=(-0.6, 0.4, 0.01, -0.01, -0.1)))
    corners = np.array([[0.0, 0.0], [1280.0, 720.0], [0.0, 720.0], [1280.0, 0.0],
                        [640.0, 360.0], [10.0, 360.0]])
    _, directions = camera.rays(corners)
    assert np.all(np.isfinite(directions))
    assert np.max(np.abs(camera.project(directions) - corners)) < 1e-9


def test_pixel_with_no_inverse_is_nan():
    # barrel distortion folds over: far outside the image there is no undistorted point
    camera = CameraModel.from_camera_info(info(d=(-0.9, 0.0, 0.0, 0.0, 0.0)))
    origins, directions = camera.rays(np.array([[640.0 + 1100.0 * 5.0, 360.0], [640, 360]]))
    assert np.all(np.isnan(directions[0])) and np.all(np.isnan(origins[0]))
    assert np.allclose(directions[1], [0.0, 0.0, 1.0])


def test_fisheye_fold_is_nan():
    # theta_d = theta (1 - 0.5 theta^2) peaks at theta = 0.816 (theta_d = 0.544)
    camera = CameraModel.from_camera_info(info(distortion_model='equidistant',
                                               d=(-0.5, 0.0, 0.0, 0.0)))
    _, d = camera.rays(np.array([[640.0 + 1100.0 * 0.6, 360.0], [640.0 + 1100 * 0.5, 360.0]]))
    assert np.all(np.isnan(d[0])) and np.all(np.isfinite(d[1]))
    assert camera.project(d[1:])[0] == pytest.approx([640.0 + 1100 * 0.5, 360.0], abs=1e-9)


@pytest.mark.parametrize('model', sorted(STRONG))
def test_the_inverse_table_gives_the_exact_inverse(model):
    """Rays from the table's first guesses equal the exact inverse's, NaN where it has none."""
    camera = CameraModel.from_camera_info(info(distortion_model=model, d=STRONG[model]))
    rng = np.random.default_rng(4)
    # over the image, the table's margin, far outside it (the exact way), and not finite
    pixels = np.concatenate([rng.uniform([-200.0, -200.0], [1480.0, 920.0], (3000, 2)),
                             [[-5000.0, 360.0], [640.0, 9000.0], [np.nan, 1.0], [np.inf, 0.0]]])
    with np.errstate(all='ignore'):  # the exact way warns of inf (the entry points silence it)
        _, directions = camera.rays(pixels)
    assert camera._table is not None
    with np.errstate(all='ignore'):  # the exact inverse alone, of inf and NaN pixels too
        x, y = camera._distortion.undistort(*camera._normalised(pixels[:, 0], pixels[:, 1]))
    exact = np.stack([x, y], axis=1)
    np.testing.assert_array_equal(np.isnan(directions[:, 0]), np.isnan(exact[:, 0]))
    # both converged to 1e-15 in the distorted plane; a steep lens edge magnifies that
    assert np.nanmax(np.abs(directions[:, :2] - exact) / np.maximum(np.abs(exact), 1.0)) < 1e-12
    inside = (pixels[:, 0] >= 0) & (pixels[:, 0] <= 1280) & (pixels[:, 1] >= 0) & (
        pixels[:, 1] <= 720)
    assert np.all(np.isfinite(directions[inside]))
    assert np.max(np.abs(camera.project(directions[inside]) - pixels[inside])) < 1e-9


def test_the_inverse_table_leaves_the_fold_to_the_exact_inverse():
    """Where a strong barrel lens folds over inside the grid, no guess crosses the fold."""
    camera = CameraModel.from_camera_info(info(d=(-0.9, 0.0, 0.0, 0.0, 0.0)))
    u = np.linspace(-256.0, 1536.0, 4001)
    pixels = np.stack([u, np.full_like(u, 360.0)], axis=1)
    _, directions = camera.rays(pixels)
    assert not np.all(camera._table.cell_ok)  # the fold lies inside the table's reach
    x, _ = camera._distortion.undistort(*camera._normalised(u, pixels[:, 1]))
    np.testing.assert_array_equal(np.isnan(directions[:, 0]), np.isnan(x))
    assert np.nanmax(np.abs(directions[:, 0] - x)) < 1e-12
    assert np.isnan(x).any() and np.isfinite(x).any()


def test_a_fisheye_table_stops_at_the_fold():
    """theta_d = theta (1 - 0.5 theta^2) folds at theta_d = 0.544: NaN beyond, as exact."""
    camera = CameraModel.from_camera_info(info(distortion_model='equidistant',
                                               d=(-0.5, 0.0, 0.0, 0.0)))
    u = np.linspace(-400.0, 1680.0, 5001)
    pixels = np.stack([u, np.full_like(u, 360.0)], axis=1)
    with np.errstate(all='ignore'):
        _, directions = camera.rays(pixels)
        x, _ = camera._distortion.undistort(*camera._normalised(u, pixels[:, 1]))
    assert camera._table.nodes < 2048  # the fold lies inside the table's reach
    np.testing.assert_array_equal(np.isnan(directions[:, 0]), np.isnan(x))
    assert np.nanmax(np.abs(directions[:, 0] - x) / np.maximum(np.abs(x), 1.0)) < 1e-12
    assert np.isnan(x).any() and np.isfinite(x).any()


def test_cameras_alike_share_one_inverse_table():
    first = CameraModel.from_camera_info(info(d=STRONG['plumb_bob']))
    second = CameraModel.from_camera_info(info(d=STRONG['plumb_bob']))
    other = CameraModel.from_camera_info(info(d=STRONG['plumb_bob'], width=640, height=360))
    for camera in (first, second, other):
        camera.prepare()
    assert first._table is second._table
    assert other._table is not first._table
    fisheye = CameraModel.from_camera_info(info(distortion_model='equidistant',
                                                d=STRONG['equidistant']))
    fisheye.prepare()
    assert fisheye._table is not None and fisheye._table is not first._table
    rectified = CameraModel.from_camera_info(info(d=STRONG['plumb_bob']),
                                             keypoints_rectified=True)
    rectified.prepare()
    assert rectified._table is None  # its keypoints need no undistortion


def test_zero_distortion_matches_pinhole():
    camera = CameraModel.from_camera_info(info())
    origins, directions = camera.rays(np.array([[640.0 + 110.0, 360.0 - 210.0]]))
    assert np.allclose(directions, [[0.1, -0.2, 1.0]], atol=1e-15)
    assert not camera.distorted
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (1100.0, 1050.0, 640.0, 360.0)


def test_empty_model_and_empty_d_is_undistorted():
    for model, d in (('', ()), ('none', ()), ('', (0.0,) * 5), ('plumb_bob', ())):
        camera = CameraModel.from_camera_info(info(distortion_model=model, d=d))
        assert not camera.distorted
        assert np.allclose(hit(camera, scene(10)), scene(10), atol=1e-12)


def test_plumb_bob_four_coefficients():
    four = CameraModel.from_camera_info(info(d=(-0.3, 0.1, 0.001, 0.002)))
    five = CameraModel.from_camera_info(info(d=(-0.3, 0.1, 0.001, 0.002, 0.0)))
    points = scene(50)
    assert np.allclose(four.project(points), five.project(points), atol=1e-12)


def test_distortion_formula_by_hand():
    k1, k2, p1, p2, k3 = -0.3, 0.1, 0.001, 0.002, 0.01
    camera = CameraModel.from_camera_info(info(d=(k1, k2, p1, p2, k3)))
    x, y = 0.2, -0.1
    r2 = x * x + y * y
    g = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * g + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * g + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    u, v = camera.project(np.array([[x * 4, y * 4, 4.0]]))[0]
    assert u == pytest.approx(1100 * xd + 640, abs=1e-9)
    assert v == pytest.approx(1050 * yd + 360, abs=1e-9)
    fisheye = CameraModel.from_camera_info(info(distortion_model='equidistant',
                                                d=(0.1, 0.01, 0.0, 0.0)))
    theta = math.atan(math.hypot(x, y))
    theta_d = theta * (1 + 0.1 * theta ** 2 + 0.01 * theta ** 4)
    u, v = fisheye.project(np.array([[x, y, 1.0]]))[0]
    assert u == pytest.approx(1100 * x * theta_d / math.hypot(x, y) + 640, abs=1e-9)


def test_skewed_k_round_trip():
    k = (1100.0, 3.5, 640.0, 0.0, 1050.0, 360.0, 0.0, 0.0, 1.0)
    camera = CameraModel.from_camera_info(info(k=k, d=STRONG['plumb_bob']))
    assert np.max(np.abs(hit(camera, scene()) - scene())) < 1e-9


def test_binning_divides_focal_and_centre():
    camera = CameraModel.from_camera_info(info(binning_x=2, binning_y=4))
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (550.0, 262.5, 320.0, 90.0)
    assert camera.P[0, 0] == 500.0 and camera.P[1, 1] == 250.0
    assert camera.P[0, 2] == 315.0 and camera.P[1, 2] == 87.5
    assert (camera.width, camera.height) == (640, 180)
    # the binned pixel (320 + 55, 90 - 26.25) looks along (0.1, -0.1, 1)
    _, d = camera.rays(np.array([[375.0, 63.75]]))
    assert np.allclose(d, [[0.1, -0.1, 1.0]], atol=1e-15)
    for binning in (0, 1):
        same = CameraModel.from_camera_info(info(binning_x=binning, binning_y=binning))
        assert (same.fx, same.cx) == (1100.0, 640.0)


def test_roi_shifts_centre():
    camera = CameraModel.from_camera_info(
        info(roi_x_offset=100, roi_y_offset=60, roi_width=800, roi_height=400))
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (1100.0, 1050.0, 540.0, 300.0)
    assert (camera.width, camera.height) == (800, 400)
    _, d = camera.rays(np.array([[540.0 + 220.0, 300.0 + 105.0]]))
    assert np.allclose(d, [[0.2, 0.1, 1.0]], atol=1e-15)


def test_roi_and_binning_together():
    # image_geometry: c' = (c - offset) / binning
    camera = CameraModel.from_camera_info(
        info(binning_x=2, binning_y=2, roi_x_offset=100, roi_y_offset=60, roi_width=800,
             roi_height=400, d=STRONG['plumb_bob']))
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (550.0, 525.0, 270.0, 150.0)
    assert (camera.width, camera.height) == (400, 200)
    # the binned ROI camera sees the same ray as the full camera at the matching pixel
    full = CameraModel.from_camera_info(info(d=STRONG['plumb_bob']))
    raw = np.array([[700.0, 500.0], [180.0, 90.0]])
    _, d_full = full.rays(raw)
    _, d_roi = camera.rays((raw - [100.0, 60.0]) / 2.0)
    assert np.allclose(d_full, d_roi, atol=1e-12)
    assert np.max(np.abs(hit(camera, scene()) - scene())) < 1e-9


def test_raw_rays_are_in_the_optical_frame_whatever_r():
    r = rotation([0.3, 1.0, 0.2], 0.05)
    with_r = CameraModel.from_camera_info(info(r=tuple(r.ravel()), d=STRONG['plumb_bob']))
    without = CameraModel.from_camera_info(info(d=STRONG['plumb_bob']))
    pixels = without.project(scene(100))
    assert np.allclose(with_r.rays(pixels)[1], without.rays(pixels)[1], atol=1e-14)


def test_rectified_keypoints_use_p():
    camera = CameraModel.from_camera_info(info(d=STRONG['plumb_bob']), keypoints_rectified=True)
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (1000.0, 1000.0, 630.0, 350.0)
    assert not camera.distorted
    _, d = camera.rays(np.array([[630.0 + 100.0, 350.0 - 50.0]]))
    assert np.allclose(d, [[0.1, -0.05, 1.0]], atol=1e-15)
    assert np.max(np.abs(hit(camera, scene()) - scene())) < 1e-9


def test_rectified_keypoints_with_rotation():
    r = rotation([0.3, 1.0, 0.2], 0.05)
    camera = CameraModel.from_camera_info(info(r=tuple(r.ravel())), keypoints_rectified=True)
    points = scene()
    assert np.max(np.abs(hit(camera, points) - points)) < 1e-9
    # the ray through the rectified principal point is R^T times the optical axis
    _, d = camera.rays(np.array([[630.0, 350.0]]))
    expected = r.T @ [0.0, 0.0, 1.0]
    assert np.allclose(d[0], expected / expected[2], atol=1e-15)
    ortho = CameraModel.from_camera_info(info(r=tuple(r.ravel())), projection='orthographic',
                                         keypoints_rectified=True)
    origins, directions = ortho.rays(ortho.project(points, 4.0), 4.0)
    assert np.all(origins[:, 2] == 0.0) and np.allclose(directions[:, 2], 1.0)
    assert np.max(np.abs(origins + points[:, 2:3] * directions - points)) < 1e-9


def test_orthographic_rays_formula():
    camera = CameraModel.from_intrinsics(1000.0, 800.0, 640.0, 360.0, projection='orthographic')
    z0 = 4.0
    pixels = np.array([[740.0, 160.0], [640.0, 360.0]])
    origins, directions = camera.rays(pixels, z0)
    assert np.allclose(origins, [[100 * z0 / 1000, -200 * z0 / 800, 0.0], [0, 0, 0]])
    assert np.array_equal(directions, np.tile([0.0, 0.0, 1.0], (2, 1)))
    points = scene()
    back = camera.project(points, z0)
    assert np.allclose(back[:, 0], 1000.0 * points[:, 0] / z0 + 640.0)
    assert np.max(np.abs(hit(camera, points, z0) - points)) < 1e-9


def test_orthographic_with_distortion_round_trip():
    camera = CameraModel.from_camera_info(info(d=STRONG['plumb_bob']), projection='orthographic')
    points = scene()
    assert np.max(np.abs(hit(camera, points, 4.5) - points)) < 1e-9


def test_nan_pixels_give_nan_rays_and_shapes():
    camera = CameraModel.from_camera_info(info(d=STRONG['plumb_bob']))
    pixels = np.array([[np.nan, 3.0], [640.0, 360.0], [1.0, np.inf]])
    origins, directions = camera.rays(pixels)
    assert np.all(np.isnan(origins[[0, 2]])) and np.all(np.isnan(directions[[0, 2]]))
    assert np.all(np.isfinite(directions[1])) and np.all(origins[1] == 0.0)
    grid = np.full((4, 17, 2), 500.0)
    o, d = camera.rays(grid)
    assert o.shape == d.shape == (4, 17, 3)
    assert camera.project(np.ones((4, 17, 3))).shape == (4, 17, 2)
    assert camera.rays(np.zeros((0, 2)))[1].shape == (0, 3)


def test_points_behind_camera_project_to_nan():
    camera = CameraModel.from_intrinsics(1000.0, 1000.0, 640.0, 360.0)
    out = camera.project(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.1, 0.2, 2.0]]))
    assert np.all(np.isnan(out[:2])) and np.allclose(out[2], [690.0, 460.0])


def test_from_intrinsics():
    camera = CameraModel.from_intrinsics(900, 901, 320.5, 240.5)
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (900.0, 901.0, 320.5, 240.5)
    assert camera.projection == 'perspective' and not camera.distorted
    points = scene(100)
    assert np.max(np.abs(hit(camera, points) - points)) < 1e-12


def test_contains():
    camera = CameraModel.from_camera_info(info())
    inside = camera.contains(np.array([[0.0, 0.0], [1280.0, 720.0], [-1.0, 5.0], [np.nan, 1]]))
    assert inside.tolist() == [True, True, False, False]
    assert camera.contains(np.array([[5.0, 5.0]]), margin=10.0).tolist() == [False]
    with pytest.raises(CameraError, match='image size unknown'):
        CameraModel.from_intrinsics(1, 1, 0, 0).contains(np.zeros((1, 2)))


# ------------------------------------------------------------------- errors

@pytest.mark.parametrize('fx', [0.0, -1100.0, float('nan'), float('inf')])
def test_error_bad_focal_length(fx):
    k = (fx,) + K[1:]
    with pytest.raises(CameraError, match='K focal length fx|K has non-finite'):
        CameraModel.from_camera_info(info(k=k))
    with pytest.raises(CameraError, match='fx'):
        CameraModel.from_intrinsics(fx, 1000.0, 1.0, 1.0)


def test_error_zero_fy_and_uncalibrated():
    with pytest.raises(CameraError, match='fy = 0.0'):
        CameraModel.from_camera_info(info(k=(1100.0, 0, 640, 0, 0.0, 360, 0, 0, 1)))
    with pytest.raises(CameraError, match='uncalibrated'):
        CameraModel.from_camera_info(info(k=(0.0,) * 9))


def test_error_singular_k():
    with pytest.raises(CameraError, match='singular'):
        CameraModel.from_camera_info(info(k=(1100.0, 0, 640, 0, 1050, 360, 0, 0, 0)))
    with pytest.raises(CameraError, match='not a camera matrix'):
        CameraModel.from_camera_info(info(k=(1100.0, 0, 640, 0, 1050, 360, 0.1, 0, 1)))


def test_error_wrong_array_lengths():
    with pytest.raises(CameraError, match='K must have 9 elements, got 8'):
        CameraModel.from_camera_info(info(k=K[:8]))
    with pytest.raises(CameraError, match='R must have 9 elements'):
        CameraModel.from_camera_info(info(r=I3 + (0.0,)))
    with pytest.raises(CameraError, match='P must have 12 elements'):
        CameraModel.from_camera_info(info(p=P[:9]))
    with pytest.raises(CameraError, match='plumb_bob.*5 coefficients.*got 8'):
        CameraModel.from_camera_info(info(d=STRONG['rational_polynomial']))
    with pytest.raises(CameraError, match='rational_polynomial.*8 coefficients.*got 5'):
        CameraModel.from_camera_info(info(distortion_model='rational_polynomial',
                                          d=STRONG['plumb_bob']))
    with pytest.raises(CameraError, match='equidistant.*4 coefficients.*got 5'):
        CameraModel.from_camera_info(info(distortion_model='equidistant',
                                          d=STRONG['plumb_bob']))
    with pytest.raises(CameraError, match='non-finite'):
        CameraModel.from_camera_info(info(p=(float('nan'),) + P[1:]))
    with pytest.raises(CameraError, match='D are not finite'):
        CameraModel.from_camera_info(info(d=(float('nan'), 0, 0, 0, 0)))


def test_errors_are_value_errors():
    with pytest.raises(ValueError):
        CameraModel.from_intrinsics(0, 1, 0, 0)
    with pytest.raises(JointedMotionError):
        CameraModel.from_intrinsics(0, 1, 0, 0)


def test_error_unknown_distortion_model():
    with pytest.raises(CameraError, match="unknown distortion model 'fisheye62'.*plumb_bob"):
        CameraModel.from_camera_info(info(distortion_model='fisheye62', d=(0.0,) * 5))
    with pytest.raises(CameraError, match="unknown distortion model ''"):
        CameraModel.from_camera_info(info(distortion_model='', d=(0.1, 0, 0, 0, 0)))


def test_error_bad_r_and_p():
    with pytest.raises(CameraError, match='R is not a rotation'):
        CameraModel.from_camera_info(info(r=(2.0, 0, 0, 0, 1, 0, 0, 0, 1)))
    with pytest.raises(CameraError, match='P is all zero'):
        CameraModel.from_camera_info(info(p=(0.0,) * 12), keypoints_rectified=True)
    with pytest.raises(CameraError, match='P focal length fx'):
        CameraModel.from_camera_info(info(p=(-1.0,) + P[1:]), keypoints_rectified=True)
    # raw keypoints do not need P, and an all-zero R is read as no rectification
    CameraModel.from_camera_info(info(p=(0.0,) * 12, r=(0.0,) * 9))


def test_error_negative_binning_or_roi():
    with pytest.raises(CameraError, match='binning_x = -2'):
        CameraModel.from_camera_info(info(binning_x=-2))
    with pytest.raises(CameraError, match='roi_y_offset'):
        CameraModel.from_camera_info(info(roi_y_offset=-1))


def test_error_unknown_projection():
    with pytest.raises(CameraError, match="unknown projection 'weak'"):
        CameraModel.from_camera_info(info(), projection='weak')
    with pytest.raises(CameraError, match='unknown projection'):
        CameraModel.from_intrinsics(1, 1, 0, 0, projection='fisheye')


def test_error_orthographic_needs_reference_depth():
    camera = CameraModel.from_intrinsics(1000, 1000, 0, 0, projection='orthographic')
    for depth in (None, 0.0, -2.0, float('nan'), float('inf')):
        with pytest.raises(CameraError, match='reference depth'):
            camera.rays(np.zeros((1, 2)), depth)
        with pytest.raises(CameraError, match='reference depth'):
            camera.project(np.ones((1, 3)), depth)


def test_error_bad_shapes_and_values():
    camera = CameraModel.from_intrinsics(1000, 1000, 0, 0)
    with pytest.raises(CameraError, match=r'shape \(N, 2\)'):
        camera.rays(np.zeros((3, 3)))
    with pytest.raises(CameraError, match=r'shape \(N, 3\)'):
        camera.project(np.zeros((3, 2)))
    with pytest.raises(CameraError, match='numbers'):
        CameraModel.from_intrinsics('a', 1, 0, 0)
    with pytest.raises(CameraError, match='not a list of numbers'):
        CameraModel.from_camera_info(info(k=('a',) * 9))


@pytest.mark.parametrize('k', [K, (1100.0, 3.5, 640.0, 0.0, 1050.0, 360.0, 0.0, 0.0, 1.0)])
def test_ray_direction_rows_are_the_numbers_of_rays(k):
    camera = CameraModel.from_camera_info(info(k=k))
    pixels = camera.project(scene(200))
    origins, directions = camera.rays(pixels)
    rows = camera.ray_direction_rows(pixels.tolist())
    assert np.array_equal(np.array(rows), directions)  # to the bit
    assert not origins.any()


def test_ray_direction_rows_only_for_the_plain_camera_and_finite_rays():
    plain = CameraModel.from_camera_info(info())
    assert plain.ray_direction_rows([[1.0, 2.0], [math.nan, 3.0]]) is None
    assert plain.ray_direction_rows([[math.inf, 2.0]]) is None
    assert plain.ray_direction_rows([[1.0, 2.0]]) is not None
    for other in (CameraModel.from_camera_info(info(d=STRONG['plumb_bob'])),
                  CameraModel.from_camera_info(info(), keypoints_rectified=True),
                  CameraModel.from_camera_info(info(), projection='orthographic')):
        assert other.ray_direction_rows([[1.0, 2.0]]) is None
