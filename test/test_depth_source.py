"""Depth sources without ROS: image decoding, windows, scaling, the floor, and the pipeline."""

from array import array
import math

from jointed_motion_ros import depth_source
from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.depth_source import DepthImage, GroundPlane
from jointed_motion_ros.errors import FrameError, ParameterError
from jointed_motion_ros.parameters import check_values, config_from_values
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import synthetic, synthetic_depth
import numpy as np
import pytest

MS = 1_000_000
SKELETON = load_skeleton('h36m17')
LENGTHS = np.array(synthetic.HUMAN_LENGTHS_H36M)


def info_of(width, height, f, cx, cy):
    return CameraInfoData(width=width, height=height, distortion_model='plumb_bob',
                          d=(0.0,) * 5, k=(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0),
                          r=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                          p=(f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0))


# ----------------------------------------------------------------------------- decoding

@pytest.mark.parametrize('bigendian', [False, True])
@pytest.mark.parametrize('padding', [0, 6])
def test_16uc1_is_millimetres_with_zero_invalid(bigendian, padding):
    values = np.array([[1000, 0, 2500], [65535, 1, 4321]])
    rows = values.astype('>u2' if bigendian else '<u2').view(np.uint8).reshape(2, -1)
    rows = np.hstack([rows, np.full((2, padding), 7, dtype=np.uint8)])
    metres = depth_source.decode_depth_image('16UC1', bigendian, 6 + padding, 3, 2,
                                             rows.tobytes())
    expected = np.array([[1.0, np.nan, 2.5], [65.535, 0.001, 4.321]])
    np.testing.assert_allclose(metres, expected, rtol=1e-12)


@pytest.mark.parametrize('bigendian', [False, True])
def test_32fc1_is_metres_with_nan_inf_zero_and_negative_invalid(bigendian):
    values = np.array([[1.5, np.nan, 0.0, -1.0, np.inf, 2.25]])
    data = values.astype('>f4' if bigendian else '<f4').tobytes()
    metres = depth_source.decode_depth_image('32FC1', bigendian, 24, 6, 1, data)
    np.testing.assert_array_equal(metres, [[1.5, np.nan, np.nan, np.nan, np.nan, 2.25]])


@pytest.mark.parametrize('kind', [bytes, bytearray, lambda b: array('B', b), list,
                                  lambda b: np.frombuffer(b, dtype=np.uint8)])
def test_image_data_of_any_message_flavour(kind):
    data = np.array([[1234, 0]], dtype='<u2').tobytes()
    metres = depth_source.decode_depth_image('16UC1', False, 4, 2, 1, kind(data))
    np.testing.assert_allclose(metres, [[1.234, np.nan]])


@pytest.mark.parametrize('encoding', ['rgb8', 'mono16', 'mono8', '16SC1', '32fc1', '64FC1',
                                      ''])
def test_other_encodings_are_refused_with_a_clear_message(encoding):
    with pytest.raises(FrameError) as caught:
        DepthImage.from_fields(encoding, False, 8, 2, 1, bytes(8))
    assert caught.value.reason == 'depth_image_encoding'
    assert '16UC1' in str(caught.value) and '32FC1' in str(caught.value)
    assert repr(encoding) in str(caught.value)


@pytest.mark.parametrize('step, width, height, size, text', [
    (2, 2, 1, 4, 'step 2 is less than width 2'),
    (4, 2, 2, 6, 'has 6 bytes'),
    (0, 0, 1, 0, 'empty'),
    (4, 2, -1, 4, 'empty'),
])
def test_malformed_layouts_are_refused(step, width, height, size, text):
    with pytest.raises(FrameError) as caught:
        DepthImage.from_fields('16UC1', False, step, width, height, bytes(size))
    assert caught.value.reason == 'depth_image_malformed'
    assert text in str(caught.value)


def test_image_fields_round_trip_both_encodings():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 6.0, (7, 9))
    depth[2, 3] = np.nan
    depth[4, 4] = 0.0
    for encoding, atol in (('16UC1', 0.0005), ('32FC1', 1e-6)):
        for bigendian in (False, True):
            fields = synthetic_depth.image_fields(depth, encoding, bigendian, padding=3)
            metres = depth_source.decode_depth_image(**fields)
            assert np.isnan(metres[2, 3]) and np.isnan(metres[4, 4])
            good = np.isfinite(metres)
            np.testing.assert_allclose(metres[good], depth[good], atol=atol)


# ----------------------------------------------------------------------------- windows

def test_window_median_ignores_holes_and_needs_enough_valid_pixels():
    depth = np.full((20, 20), 3.0)
    depth[8:13, 8:13] = np.array([2.0, 2.0, 2.0, 2.0, 9.0] * 5).reshape(5, 5)
    image = DepthImage(depth.astype(np.float32), millimetres=False)
    value, count = depth_source.window_depth(image, 10.2, 9.7, 5, 0.3)
    assert value == 2.0 and count == 25
    depth[8:13, 8:12] = np.nan          # 20 of 25 invalid: 5 valid, 6 needed at 0.25
    image = DepthImage(depth.astype(np.float32), millimetres=False)
    with pytest.raises(FrameError) as caught:
        depth_source.window_depth(image, 10.0, 10.0, 5, 0.25)
    assert caught.value.reason == 'depth_window_invalid'
    assert depth_source.window_depth(image, 10.0, 10.0, 5, 0.2) == (9.0, 5)
    image = DepthImage(np.full((20, 20), np.nan, dtype=np.float32), millimetres=False)
    with pytest.raises(FrameError):
        depth_source.window_depth(image, 10.0, 10.0, 5, 0.0)   # never solved with a guess


def test_window_off_the_image_and_at_its_edge():
    image = DepthImage(np.full((10, 10), 2.0, dtype=np.float32), millimetres=False)
    with pytest.raises(FrameError) as caught:
        depth_source.window_depth(image, 10.6, 3.0, 5, 0.3)
    assert caught.value.reason == 'reference_outside_depth_image'
    assert depth_source.window_depth(image, 0.0, 9.4, 5, 0.3) == (2.0, 9)  # clipped window


def test_pixels_map_between_cameras_of_other_resolutions():
    colour = CameraModel.from_intrinsics(1100.0, 1100.0, 640.0, 360.0)
    depth = CameraModel.from_intrinsics(550.0, 550.0, 319.75, 179.75)  # half size
    points = np.array([[0.3, -0.2, 3.0], [-1.0, 0.5, 5.0]])
    mapped = depth_source.map_pixels(colour.project(points), colour.K.ravel(),
                                     depth.K.ravel())
    np.testing.assert_allclose(mapped, depth.project(points), atol=1e-9)


def test_surface_offset_goes_along_the_ray():
    direction = np.array([0.5, 0.0, 1.0])
    depth = depth_source.surface_to_centre(4.0, direction, 0.1)
    assert depth == pytest.approx(4.0 + 0.1 / math.sqrt(1.25))


# ----------------------------------------------------------------------------- the floor

def test_ground_plane_level_and_pitched():
    level = GroundPlane(1.2)
    point = level.intersect(np.zeros(3), np.array([0.1, 0.3, 1.0]))
    np.testing.assert_allclose(point, [0.4, 1.2, 4.0])
    pitch = 0.3
    pitched = GroundPlane(1.2, pitch, contact_height=0.08)
    # a world point 0.08 m above the floor, 3 m ahead, seen from the pitched camera
    world = np.array([0.2, 1.2 - 0.08, 3.0])        # level frame: y down, z ahead
    c, s = math.cos(pitch), math.sin(pitch)
    optical = np.array([world[0], c * world[1] - s * world[2], s * world[1] + c * world[2]])
    hit = pitched.intersect(np.zeros(3), optical / optical[2])
    np.testing.assert_allclose(hit, optical, atol=1e-12)
    with pytest.raises(FrameError) as caught:
        level.intersect(np.zeros(3), np.array([0.0, -0.1, 1.0]))   # above the horizon
    assert caught.value.reason == 'ground_ray_above_horizon'


def test_chain_climbs_exactly_with_the_true_lengths_and_side_on_without_them():
    truth = synthetic.make_motion(SKELETON, LENGTHS, 40, motion='walk', seed=3)
    _, camera = synthetic.default_camera()
    ankle = SKELETON.joint_index('r_ankle')
    path = depth_source.path_to_reference(SKELETON.part_start, SKELETON.part_end,
                                          SKELETON.part_of_joint, ankle)
    assert [(lower, upper) for _, lower, upper in path] == [
        (ankle, SKELETON.joint_index('r_knee')), (SKELETON.joint_index('r_knee'),
                                                  SKELETON.joint_index('r_hip')),
        (SKELETON.joint_index('r_hip'), SKELETON.reference)]
    for t in range(1, 40, 7):
        origins, directions = camera.rays(camera.project(truth[t]), 1.0)
        depth = depth_source.chain_depth(truth[t, ankle], path, origins, directions, LENGTHS,
                                         truth[t])        # the right reflections: exact
        assert depth == pytest.approx(truth[t, SKELETON.reference, 2], abs=1e-9)
        depth = depth_source.chain_depth(truth[t, ankle], path, origins, directions, LENGTHS,
                                         truth[t - 1])    # reflections from the last frame
        assert depth == pytest.approx(truth[t, SKELETON.reference, 2], abs=0.02)
        side_on = depth_source.chain_depth(truth[t, ankle], path, origins, directions,
                                           np.zeros(SKELETON.num_parts))
        assert abs(side_on - truth[t, SKELETON.reference, 2]) < 0.5
    directions[SKELETON.joint_index('r_knee')] = np.nan
    with pytest.raises(FrameError) as caught:
        depth_source.chain_depth(truth[0, ankle], path, origins, directions, LENGTHS)
    assert caught.value.reason == 'ground_chain_incomplete'


# ----------------------------------------------------------------------------- renderer

def test_renderer_sees_the_surface_in_front_of_the_joint():
    info, camera = synthetic.default_camera()
    renderer = synthetic_depth.DepthRenderer(camera, info.width, info.height,
                                             floor=GroundPlane(synthetic.CAMERA_HEIGHT))
    joints = synthetic.make_motion(SKELETON, LENGTHS, 1, distance=4.0)[0]
    depth = renderer.render(SKELETON, joints)
    u, v = camera.project(joints[[SKELETON.reference]])[0]
    radius = synthetic_depth.joint_radii(SKELETON, synthetic_depth.part_radii(SKELETON))
    centre = joints[SKELETON.reference]
    seen = depth[int(round(v)), int(round(u))]
    assert seen == pytest.approx(centre[2] - radius[SKELETON.reference] * centre[2] /
                                 np.linalg.norm(centre), abs=0.01)
    assert depth[info.height - 1, 10] == pytest.approx(
        synthetic.CAMERA_HEIGHT * 1100.0 / (info.height - 1 - 360.0), rel=1e-9)  # floor
    assert np.isnan(depth[0, 0])                                                  # sky


# ----------------------------------------------------------------------------- parameters

@pytest.mark.parametrize('values, text', [
    ({'reference_depth_source': 'constant'}, 'reference_depth > 0'),
    ({'reference_depth_source': 'ground_plane'}, 'ground_camera_height'),
    ({'reference_depth_source': 'ground_plane', 'ground_camera_height': 1.0,
      'projection': 'orthographic'}, "projection 'perspective'"),
    ({'reference_depth_source': 'sonar'}, 'must be one of'),
    ({'depth_image_window': 4}, 'must be odd'),
    ({'reference_depth': math.nan}, 'finite'),
    ({'reference_depth': -1.0}, 'between'),
    ({'ground_camera_height': math.inf}, 'finite'),
])
def test_depth_parameters_are_checked(values, text):
    with pytest.raises(ParameterError) as caught:
        check_values(values)
    assert text in str(caught.value)


@pytest.mark.parametrize('values, text', [
    ({'reference_depth_source': 'depth_image', 'depth_image_joints': 'pelvis,belly'},
     "no joint 'belly'"),
    ({'reference_depth_source': 'ground_plane', 'ground_camera_height': 1.0,
      'ground_contact_joint': 'toe'}, "no joint 'toe'"),
])
def test_joint_names_are_checked_against_the_skeleton(values, text):
    with pytest.raises(ParameterError) as caught:
        Pipeline(config_from_values({'state_file': '', **values}))
    assert text in str(caught.value)


# ----------------------------------------------------------------------------- pipeline

def _frames(count=30, seed=0):
    truth = synthetic.make_motion(SKELETON, LENGTHS, count, motion='turn', distance=3.5,
                                  seed=seed)
    info, camera = synthetic.default_camera()
    pixels, confidences, depths = synthetic.observe(camera, truth)
    return truth, info, camera, pixels, confidences, depths


def _run(config, info, pixels, confidences, depths=None, images=None, depth_info=None):
    pipeline = Pipeline(config)
    pipeline.on_camera_info(info)
    if depth_info is not None:
        pipeline.on_depth_camera_info(depth_info)
    results = []
    for t in range(len(pixels)):
        stamp = (t + 1) * 33 * MS
        if images is not None:
            results += pipeline.on_depth_image(stamp, 'camera', **images[t])
        results += pipeline.on_keypoints(stamp, 'camera', pixels[t], confidences[t])
        if depths is not None:
            results += pipeline.on_depth(stamp, depths[t])
    return pipeline, results


@pytest.mark.parametrize('encoding', ['16UC1', '32FC1'])
def test_depth_image_patches_give_the_topic_lengths(encoding):
    truth, info, camera, pixels, confidences, depths = _frames()
    renderer = synthetic_depth.DepthRenderer(camera, info.width, info.height)
    images = [synthetic_depth.image_fields(renderer.render_patches(frame), encoding)
              for frame in truth]
    if encoding == '16UC1':
        depths = np.round(depths * 1000.0) / 1000.0    # the image carries millimetres
    topic, by_topic = _run(PipelineConfig(method='seed'), info, pixels, confidences, depths)
    image, by_image = _run(PipelineConfig(method='seed', reference_depth_source='depth_image',
                                          depth_image_offset=0.0, depth_image_joints=''),
                           info, pixels, confidences, images=images)
    assert len(by_image) == len(by_topic) == len(truth)
    tolerance = 1e-12 if encoding == '16UC1' else 1e-7    # 32FC1: float32 metres
    np.testing.assert_allclose([r.reference_depth for r in by_image], depths, rtol=tolerance)
    np.testing.assert_allclose(image.solver.lengths, topic.solver.lengths, rtol=1e-6)


def test_half_resolution_depth_images_are_scaled_through_depth_camera_info():
    truth, info, camera, pixels, confidences, depths = _frames(10)
    depth_info = info_of(640, 360, 550.0, 319.75, 179.75)
    depth_camera = CameraModel.from_camera_info(depth_info)
    renderer = synthetic_depth.DepthRenderer(depth_camera, 640, 360)
    images = [synthetic_depth.image_fields(renderer.render_patches(frame, half=2), '32FC1')
              for frame in truth]
    config = PipelineConfig(method='seed', reference_depth_source='depth_image',
                            depth_image_offset=0.0, depth_image_joints='', state_file='')
    pipeline, results = _run(config, info, pixels, confidences, images=images,
                             depth_info=depth_info)
    np.testing.assert_allclose([r.reference_depth for r in results], depths, rtol=1e-6)
    pipeline, results = _run(config, info, pixels, confidences, images=images)
    assert results == []
    assert pipeline.counters['dropped_depth_image_size'] == len(truth)


def test_bad_depth_images_are_counted_drops_never_guesses():
    truth, info, camera, pixels, confidences, depths = _frames(6)
    renderer = synthetic_depth.DepthRenderer(camera, info.width, info.height)
    good = [renderer.render_patches(frame) for frame in truth]
    holes = synthetic_depth.add_holes(good[2], 0.0, np.random.default_rng(0),
                                      centres=[camera.project(truth[2])[SKELETON.reference]],
                                      radius=15.0)
    images = [synthetic_depth.image_fields(good[0], 'rgb8'),
              synthetic_depth.image_fields(np.full_like(good[1], np.nan), '32FC1'),
              synthetic_depth.image_fields(holes, '16UC1'),
              dict(synthetic_depth.image_fields(good[3], '16UC1'), step=10),
              synthetic_depth.image_fields(good[4], '32FC1'),
              synthetic_depth.image_fields(good[5], '16UC1')]
    lines = []
    pipeline = Pipeline(PipelineConfig(method='seed', reference_depth_source='depth_image',
                                       depth_image_joints=''),
                        log=lambda level, message: lines.append(message))
    pipeline.on_camera_info(info)
    solved = []
    for t in range(6):
        solved += pipeline.on_depth_image((t + 1) * 33 * MS, 'camera', **images[t])
        solved += pipeline.on_keypoints((t + 1) * 33 * MS, 'camera', pixels[t],
                                        confidences[t])
    counters = pipeline.counters
    # frame 3 has holes at the reference joint only: its other joints are placed from their
    # own depth samples, the reference left unplaced (joint evidence is on by default)
    assert [r.stamp_ns for r in solved] == [3 * 33 * MS, 5 * 33 * MS, 6 * 33 * MS]
    assert np.isnan(solved[0].joints[SKELETON.reference]).all()
    assert np.isfinite(solved[0].joints[:, 0]).sum() >= 10
    assert counters['frames_depth_only'] == 1 and counters['frames_solved'] == 2
    assert counters['dropped_depth_image_encoding'] == 1
    assert counters['dropped_depth_window_invalid'] == 1
    assert counters['dropped_depth_image_malformed'] == 1
    assert any("encoding 'rgb8' refused" in line for line in lines)


def test_auto_depth_joints_are_the_reference_and_its_symmetric_children():
    pipeline = Pipeline(PipelineConfig(reference_depth_source='depth_image'))
    names = [SKELETON.joint_names[j] for j in pipeline.depth_image_joints]
    assert names == ['pelvis', 'r_hip', 'l_hip']
    pipeline = Pipeline(PipelineConfig(reference_depth_source='depth_image',
                                       depth_image_joints='spine, pelvis'))
    names = [SKELETON.joint_names[j] for j in pipeline.depth_image_joints]
    assert names == ['spine', 'pelvis']


def test_constant_depth_solves_every_frame_at_that_depth():
    truth, info, camera, pixels, confidences, depths = _frames(5)
    pipeline, results = _run(PipelineConfig(method='seed', reference_depth_source='constant',
                                            reference_depth=3.5), info, pixels, confidences,
                             depths=depths)
    assert len(results) == 5 and all(r.reference_depth == 3.5 for r in results)
    assert pipeline.counters['depths_received'] == 5   # the topic is ignored


def test_ground_plane_with_the_contact_joint_as_reference_is_exact():
    """Re-rooted at the ankle that stands: the floor gives the reference depth exactly."""
    truth = synthetic.make_motion(SKELETON, LENGTHS, 20, motion='wave', seed=2)
    standing = int(np.argmax(truth[:, [3, 6], 1].mean(axis=0)))
    ankle = ('r_ankle', 'l_ankle')[standing]
    index = SKELETON.joint_index(ankle)
    lowest = truth[:, index, 1] >= truth[:, [3, 6], 1].max(axis=1) - 1e-12
    info, camera = synthetic.default_camera()
    pixels, confidences, depths = synthetic.observe(camera, truth, reference=index)
    config = PipelineConfig(method='seed', reference_joint=ankle,
                            reference_depth_source='ground_plane',
                            ground_camera_height=synthetic.CAMERA_HEIGHT,
                            ground_contact_joint=ankle,
                            ground_contact_height=synthetic.ANKLE_HEIGHT)
    pipeline, results = _run(config, info, pixels[lowest], confidences[lowest])
    assert len(results) == int(lowest.sum()) > 0
    np.testing.assert_allclose([r.reference_depth for r in results], depths[lowest],
                               rtol=1e-9)


def test_ground_plane_lowest_ankle_tracks_the_reference_depth():
    truth, info, camera, pixels, confidences, depths = _frames(60)
    config = PipelineConfig(method='robust', reference_depth_source='ground_plane',
                            ground_camera_height=synthetic.CAMERA_HEIGHT,
                            ground_contact_height=synthetic.ANKLE_HEIGHT)
    pipeline, results = _run(config, info, pixels, confidences)
    assert len(results) == 60
    errors = np.array([r.reference_depth for r in results]) - depths
    assert np.sqrt(np.mean(errors ** 2)) < 0.25
    pixels[5, [SKELETON.joint_index('r_ankle'), SKELETON.joint_index('l_ankle')]] = np.nan
    pixels[6, :, 1] -= 2000.0       # every ray above the horizon
    pipeline, results = _run(config, info, pixels[:8], confidences[:8])
    assert len(results) == 6
    assert pipeline.counters['dropped_ground_no_contact'] == 1
    assert pipeline.counters['dropped_ground_ray_above_horizon'] == 1


def test_image_messages_round_trip_through_a_rosbags_typestore():
    from jointed_motion_ros.tools.bagfile import jazzy_typestore
    from jointed_motion_ros.conversions import depth_image_message, image_to_depth_fields
    from jointed_motion_ros.conversions import rosbags_message_types
    typestore = jazzy_typestore()
    depth = np.array([[1.25, np.nan, 3.0]])
    fields = synthetic_depth.image_fields(depth, '16UC1', is_bigendian=True, padding=2)
    msg = depth_image_message(rosbags_message_types(typestore), 5 * MS, 'cam', **fields)
    raw = typestore.serialize_cdr(msg, 'sensor_msgs/msg/Image')
    stamp, frame_id, read = image_to_depth_fields(
        typestore.deserialize_cdr(raw, 'sensor_msgs/msg/Image'))
    assert (stamp, frame_id) == (5 * MS, 'cam')
    assert {k: v for k, v in read.items() if k != 'data'} == \
        {k: v for k, v in fields.items() if k != 'data'}
    np.testing.assert_array_equal(depth_source.decode_depth_image(**read), depth)


def test_ground_plane_with_learned_lengths_runs_but_is_no_better_than_side_on():
    """Even from exact lengths the solver's own reflections and bounds give ~0.1 m errors."""
    truth, info, camera, pixels, confidences, depths = _frames(30)
    config = PipelineConfig(method='seed', reference_depth_source='ground_plane',
                            ground_camera_height=synthetic.CAMERA_HEIGHT,
                            ground_contact_height=synthetic.ANKLE_HEIGHT,
                            ground_use_lengths=True)
    pipeline = Pipeline(config)
    pipeline.solver.from_state({'lower_bounds': LENGTHS.tolist(), 'lengths': LENGTHS.tolist()})
    pipeline.on_camera_info(info)
    errors = []
    for t in range(len(truth)):
        for result in pipeline.on_keypoints((t + 1) * 33 * MS, 'camera', pixels[t],
                                            confidences[t]):
            errors.append(result.reference_depth - depths[t])
    assert len(errors) == 30
    assert np.sqrt(np.mean(np.square(errors))) < 0.25
