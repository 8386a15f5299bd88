"""
Fuzz: random, broken and hostile inputs to the node's callbacks, the Pipeline and the solvers.

Whatever arrives (NaN, inf, huge, negative, empty, wrong sizes, zero focal length, singular K,
odd stamps), no exception escapes, no NaN or negative length enters the learned state, and a
good frame afterwards still solves. Hypothesis runs derandomised (the same examples every run)
with modest example counts so the file stays fast.
"""

import math

from geometry_msgs.msg import PointStamped, Pose, PoseArray
from hypothesis import given, HealthCheck, settings, strategies as st
from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.node import JointedMotionNode
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig, STAMP_MAX_NS, STAMP_MIN_NS
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers import make_solver
from jointed_motion_ros.solvers.base import FrameObservation, ray_sphere
from jointed_motion_ros.solvers.seed import TANGENT_TOLERANCE
import numpy as np
from poses import random_pose
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rclpy_fixtures import (camera_info_msg, CX, CY, depth_raw, F, keypoints_raw, project,
                            RecordingPublisher)
from sensor_msgs.msg import CameraInfo

SECOND = 1_000_000_000
SKELETON = load_skeleton('h36m17')
LENGTHS = np.random.default_rng(3).uniform(0.15, 0.4, size=SKELETON.num_parts)
GOOD_POSE = random_pose(SKELETON, LENGTHS, np.random.default_rng(4))
FUZZ = settings(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])

# ----------------------------------------------------------------------------- strategies

any_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, math.nan, math.inf, -math.inf]),
    st.floats(-2000.0, 2000.0))
pixel = st.one_of(st.floats(-100.0, 1500.0), any_float)
confidence = st.one_of(st.floats(0.0, 1.0), any_float)
depth_value = st.one_of(st.floats(0.1, 20.0), any_float)
BASE_SEC = 1000
seconds = st.one_of(st.integers(BASE_SEC - 3, BASE_SEC + 3), st.integers(-(2 ** 31), 2 ** 31 - 1),
                    st.sampled_from([0, 2 ** 31 - 1, -1]))
nanoseconds = st.one_of(st.integers(0, 999_999_999), st.integers(0, 2 ** 32 - 1))
good_k = [F, 0.0, CX, 0.0, F, CY, 0.0, 0.0, 1.0]
k_values = st.one_of(
    st.just(good_k),
    st.just([0.0] * 9),                                        # uncalibrated: all zero
    st.just([0.0, 0.0, CX, 0.0, F, CY, 0.0, 0.0, 1.0]),        # zero focal length
    st.just([F, F, CX, F, F, CY, 0.0, 0.0, 1.0]),              # singular
    st.just([-F, 0.0, CX, 0.0, F, CY, 0.0, 0.0, 1.0]),         # negative focal length
    st.just([F, 0.0, CX, 0.0, F, CY, 0.0, 0.0, 0.0]),          # not a camera matrix
    st.lists(any_float, min_size=9, max_size=9))
r_values = st.one_of(st.just([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
                     st.just([0.0] * 9), st.lists(any_float, min_size=9, max_size=9))
p_values = st.one_of(st.just([F, 0.0, CX, 0.0, 0.0, F, CY, 0.0, 0.0, 0.0, 1.0, 0.0]),
                     st.just([0.0] * 12), st.lists(any_float, min_size=12, max_size=12))
d_values = st.one_of(st.just([0.0] * 5), st.lists(any_float, max_size=14),
                     st.lists(st.floats(-0.5, 0.5), min_size=4, max_size=14))
models = st.sampled_from(['plumb_bob', 'rational_polynomial', 'equidistant', '', 'fisheye',
                          'unknown_model'])


@st.composite
def keypoints_event(draw):
    """Return ('keypoints', sec, nanosec, pixels, confidences, frame_id), any size."""
    count = draw(st.one_of(st.just(SKELETON.num_joints), st.integers(0, 30)))
    pixels = draw(st.lists(st.tuples(pixel, pixel), min_size=count, max_size=count))
    if count == SKELETON.num_joints and draw(st.booleans()):
        pixels = [tuple(p) for p in project(GOOD_POSE).tolist()]  # a good frame at odd times
    confidences = draw(st.lists(confidence, min_size=count, max_size=count))
    frame_id = draw(st.sampled_from(['camera_optical_frame', '', 'x' * 300, 'é/ü']))
    return ('keypoints', draw(seconds), draw(nanoseconds), pixels, confidences, frame_id)


@st.composite
def depth_event(draw):
    """Return ('depth', sec, nanosec, depth)."""
    return ('depth', draw(seconds), draw(nanoseconds), draw(depth_value))


@st.composite
def camera_info_event(draw):
    """Return ('camera_info', fields...) with broken values in any field."""
    return ('camera_info', {
        'width': draw(st.sampled_from([0, 1, 640, 1280, 2 ** 32 - 1])),
        'height': draw(st.sampled_from([0, 1, 480, 720, 2 ** 32 - 1])),
        'distortion_model': draw(models), 'd': draw(d_values), 'k': draw(k_values),
        'r': draw(r_values), 'p': draw(p_values),
        'binning_x': draw(st.sampled_from([0, 1, 2, 2 ** 32 - 1])),
        'binning_y': draw(st.sampled_from([0, 1, 3])),
        'roi': (draw(st.sampled_from([0, 10, 2 ** 32 - 1])), draw(st.sampled_from([0, 5])),
                draw(st.sampled_from([0, 100, 2 ** 32 - 1])), draw(st.sampled_from([0, 50])),
                draw(st.booleans()))})


events = st.lists(st.one_of(keypoints_event(), depth_event(), camera_info_event()),
                  min_size=1, max_size=25)


def stamp_ns(sec: int, nanosec: int) -> int:
    """Return the nanoseconds of a builtin_interfaces/Time as the node reads it."""
    return sec * SECOND + nanosec


# ----------------------------------------------------------------------------- messages

def pose_array(sec, nanosec, pixels, confidences, frame_id) -> PoseArray:
    """Return a keypoints PoseArray with any values (rclpy accepts NaN and inf floats)."""
    msg = PoseArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = frame_id
    poses = []
    for (u, v), c in zip(pixels, confidences):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = float(u), float(v), float(c)
        poses.append(pose)
    msg.poses = poses
    return msg


def point_stamped(sec, nanosec, depth) -> PointStamped:
    """Return a reference-depth PointStamped."""
    msg = PointStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.point.z = float(depth)
    return msg


def camera_info(fields) -> CameraInfo:
    """Return a CameraInfo with the drawn fields."""
    msg = CameraInfo()
    msg.width, msg.height = fields['width'], fields['height']
    msg.distortion_model = fields['distortion_model']
    msg.d = [float(v) for v in fields['d']]
    msg.k = [float(v) for v in fields['k']]
    msg.r = [float(v) for v in fields['r']]
    msg.p = [float(v) for v in fields['p']]
    msg.binning_x, msg.binning_y = fields['binning_x'], fields['binning_y']
    roi = msg.roi
    roi.x_offset, roi.y_offset, roi.width, roi.height, roi.do_rectify = fields['roi']
    return msg


def camera_info_data(fields) -> CameraInfoData:
    """Return the same as plain data (any sizes: the core must refuse wrong ones)."""
    x, y, w, h, rectify = fields['roi']
    return CameraInfoData(width=fields['width'], height=fields['height'],
                          distortion_model=fields['distortion_model'], d=tuple(fields['d']),
                          k=tuple(fields['k']), r=tuple(fields['r']), p=tuple(fields['p']),
                          binning_x=fields['binning_x'], binning_y=fields['binning_y'],
                          roi_x_offset=x, roi_y_offset=y, roi_width=w, roi_height=h,
                          roi_do_rectify=rectify)


def assert_sane_state(solver) -> None:
    """Assert the learned state holds finite, non-negative numbers only."""
    for name, values in (('lengths', solver.lengths), ('lower_bounds', solver.lower_bounds)):
        values = np.asarray(values, dtype=float)
        assert values.shape == (SKELETON.num_parts,), name
        assert np.all(np.isfinite(values)) and np.all(values >= 0.0), (name, values)
    state = solver.to_state()
    for name in ('lengths', 'lower_bounds'):
        assert all(math.isfinite(v) and v >= 0.0 for v in state[name]), (name, state[name])


def good_frame_stamp(stamps) -> int:
    """
    Return a stamp for a good frame after ``stamps``: 2 s after the latest one taken.

    Stamps a builtin_interfaces/Time cannot hold (nanosec >= 1e9 past the last second) are
    dropped (``bad_keypoints_stamp``, ``bad_depth_stamp``), so they do not count; the good
    frame stays within the range.
    """
    taken = [stamp for stamp in stamps if STAMP_MIN_NS <= stamp <= STAMP_MAX_NS]
    return min(max(taken + [BASE_SEC * SECOND]) + 2 * SECOND, STAMP_MAX_NS)


# ----------------------------------------------------------------------------- the node

def make_node(context, method):
    """Return a node (no state file, fallback intrinsics) whose outputs are captured."""
    overrides = [Parameter('method', value=method), Parameter('state_file', value=''),
                 Parameter('fx', value=F), Parameter('fy', value=F),
                 Parameter('cx', value=CX), Parameter('cy', value=CY),
                 Parameter('diagnostics_period', value=0.0),
                 Parameter('state_save_period', value=0.0),
                 # fuzz stamps reach ~20 s past the wall clock; the future check has its own
                 # test (test_faults), here every stamp must reach the pipeline
                 Parameter('max_future_stamp', value=0.0)]
    node = JointedMotionNode(context=context, parameter_overrides=overrides)
    node.outputs = {}
    for name in ('joints', 'lengths', 'markers', 'diagnostics'):
        attribute = f'_{name}_pub'
        node.outputs[name] = RecordingPublisher.replacing(getattr(node, attribute), 1)
        setattr(node, attribute, node.outputs[name])
    return node


def solve_good_frame(node, at_ns: int) -> None:
    """Feed a good camera_info and frame at ``at_ns``: it must be solved and published."""
    node._on_camera_info(camera_info_msg())
    before = len(node.outputs['joints'].messages)
    node._on_depth(depth_raw(at_ns, float(GOOD_POSE[SKELETON.reference, 2])))
    node._on_keypoints(keypoints_raw(at_ns, project(GOOD_POSE)))
    published = node.outputs['joints'].messages[before:]
    assert len(published) == 1, node.pipeline.counters
    msg = published[0]
    assert stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec) == at_ns
    reference = msg.poses[SKELETON.reference].position
    np.testing.assert_allclose([reference.x, reference.y, reference.z],
                               GOOD_POSE[SKELETON.reference], rtol=1e-9)


@settings(FUZZ, max_examples=100)
@given(raw=st.one_of(st.binary(max_size=300),
                     st.binary(max_size=300).map(lambda b: b'\x00\x01\x00\x00' + b)))
def test_node_drops_bytes_that_are_no_message(context, raw):
    node = make_node(context, 'seed')
    try:
        before = node._undecodable
        node._on_keypoints(raw)
        node._on_depth(raw)
        assert node._callback_errors == 0
        assert node._undecodable - before + node.pipeline.counters['keypoints_received'] + \
            node.pipeline.counters['depths_received'] == 2
        assert_sane_state(node.pipeline.solver)
        solve_good_frame(node, BASE_SEC * SECOND + 10 * SECOND)
    finally:
        node.destroy_node()


def run_node_fuzz(context, method, fuzz):
    """Feed the events to a fresh node's callbacks; check the invariants."""
    node = make_node(context, method)
    try:
        for event in fuzz:
            if event[0] == 'keypoints':
                node._on_keypoints(serialize_message(pose_array(*event[1:])))
            elif event[0] == 'depth':
                node._on_depth(serialize_message(point_stamped(*event[1:])))
            else:
                node._on_camera_info(camera_info(event[1]))
            assert_sane_state(node.pipeline.solver)
        node.publish_diagnostics()
        assert node._callback_errors == 0, 'an exception reached the callback guard'
        for msg in node.outputs['joints'].messages:
            assert len(msg.poses) == SKELETON.num_joints
        solve_good_frame(node, good_frame_stamp(
            [stamp_ns(e[1], e[2]) for e in fuzz if e[0] != 'camera_info']))
        assert_sane_state(node.pipeline.solver)
        assert node._callback_errors == 0
    finally:
        node.destroy_node()


@settings(FUZZ, max_examples=30)
@given(fuzz=events)
def test_node_callbacks_survive_anything_seed(context, fuzz):
    run_node_fuzz(context, 'seed', fuzz)


@settings(FUZZ, max_examples=12)
@given(fuzz=events)
def test_node_callbacks_survive_anything_robust(context, fuzz):
    run_node_fuzz(context, 'robust', fuzz)


# ----------------------------------------------------------------------------- the core

@st.composite
def core_keypoints(draw):
    """Return ('keypoints', stamp, pixels array of any shape, confidences of any shape)."""
    rows = draw(st.one_of(st.just(SKELETON.num_joints), st.integers(0, 20)))
    cols = draw(st.sampled_from([2, 2, 2, 1, 3]))
    values = draw(st.lists(pixel, min_size=rows * cols, max_size=rows * cols))
    pixels = np.array(values, dtype=float).reshape(rows, cols)
    conf_rows = draw(st.one_of(st.just(rows), st.integers(0, 20)))
    confidences = np.array(draw(st.lists(confidence, min_size=conf_rows, max_size=conf_rows)),
                           dtype=float)
    return ('keypoints', stamp_ns(draw(seconds), draw(nanoseconds)), pixels, confidences)


@st.composite
def core_depth(draw):
    """Return ('depth', stamp, value)."""
    return ('depth', stamp_ns(draw(seconds), draw(nanoseconds)), draw(depth_value))


@st.composite
def core_camera_info(draw):
    """Return ('camera_info', CameraInfoData) of any sizes."""
    fields = draw(camera_info_event())[1]
    fields['k'] = draw(st.one_of(st.just(fields['k']), st.lists(any_float, max_size=12)))
    fields['p'] = draw(st.one_of(st.just(fields['p']), st.lists(any_float, max_size=14)))
    return ('camera_info', camera_info_data(fields))


core_events = st.lists(st.one_of(core_keypoints(), core_depth(), core_camera_info()),
                       min_size=1, max_size=30)


def run_pipeline_fuzz(method, projection, fuzz):
    """Feed the events to a Pipeline; check the invariants and a good frame afterwards."""
    pipeline = Pipeline(PipelineConfig(method=method, projection=projection, fx=F, fy=F,
                                       cx=CX, cy=CY, max_pending=8))
    for event in fuzz:
        if event[0] == 'keypoints':
            results = pipeline.on_keypoints(event[1], 'cam', event[2], event[3])
        elif event[0] == 'depth':
            results = pipeline.on_depth(event[1], event[2])
        else:
            pipeline.on_camera_info(event[1])
            results = []
        for result in results:
            assert result.joints.shape == (SKELETON.num_joints, 3)
            assert result.orientations.shape == (SKELETON.num_joints, 4)
        assert_sane_state(pipeline.solver)
        waiting = pipeline._pairer.pending
        assert max(waiting) <= 8, waiting
    good = CameraInfoData(width=1280, height=720, distortion_model='plumb_bob', d=(0.0,) * 5,
                          k=tuple(good_k), r=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                          p=(F, 0.0, CX, 0.0, 0.0, F, CY, 0.0, 0.0, 0.0, 1.0, 0.0))
    pipeline.on_camera_info(good)
    at = good_frame_stamp([e[1] for e in fuzz if e[0] != 'camera_info'])
    depth = float(GOOD_POSE[SKELETON.reference, 2])
    camera = CameraModel.from_camera_info(good, projection=projection)
    pixels = camera.project(GOOD_POSE, reference_depth=depth)
    results = pipeline.on_depth(at, depth)
    results += pipeline.on_keypoints(at, 'cam', pixels, np.ones(SKELETON.num_joints))
    assert len(results) == 1, pipeline.counters
    np.testing.assert_allclose(results[0].joints[SKELETON.reference],
                               GOOD_POSE[SKELETON.reference], rtol=1e-9)
    assert_sane_state(pipeline.solver)
    keypoint_drops = ('wrong_joint_count', 'out_of_order', 'repeated_stamp', 'future_stamp',
                      'bad_keypoints_stamp', 'unpaired_keypoints', 'keypoints_overflow',
                      'no_camera', 'bad_keypoints', 'reference_missing', 'solver_error')
    counters = pipeline.counters
    accounted = counters['frames_solved'] + pipeline._pairer.pending[0] + sum(
        counters.get('dropped_' + reason, 0) for reason in keypoint_drops)
    assert accounted == counters['keypoints_received'], counters


@settings(FUZZ, max_examples=50)
@given(fuzz=core_events)
def test_pipeline_survives_anything_seed(fuzz):
    run_pipeline_fuzz('seed', 'perspective', fuzz)


@settings(FUZZ, max_examples=20)
@given(fuzz=core_events)
def test_pipeline_survives_anything_seed_orthographic(fuzz):
    run_pipeline_fuzz('seed', 'orthographic', fuzz)


@settings(FUZZ, max_examples=15)
@given(fuzz=core_events)
def test_pipeline_survives_anything_robust(fuzz):
    run_pipeline_fuzz('robust', 'perspective', fuzz)


# ----------------------------------------------------------------------------- seed solver

ray_component = st.one_of(st.floats(-3.0, 3.0), any_float)


@st.composite
def observations(draw):
    """Return a FrameObservation with any rays (NaN, inf, zero, huge) and reflections."""
    joints = SKELETON.num_joints
    origins = np.array(draw(st.lists(ray_component, min_size=3 * joints,
                                     max_size=3 * joints))).reshape(joints, 3)
    if draw(st.booleans()):
        origins[:] = 0.0
    directions = np.array(draw(st.lists(ray_component, min_size=3 * joints,
                                        max_size=3 * joints))).reshape(joints, 3)
    if draw(st.booleans()):
        directions[:, 2] = 1.0
    reflections = None
    if draw(st.booleans()):
        reflections = np.array(draw(st.lists(any_float, min_size=SKELETON.num_parts,
                                             max_size=SKELETON.num_parts)))
    return FrameObservation(origins, directions, draw(st.floats(0.1, 20.0)),
                            np.ones(joints), 0, reflections)


@settings(FUZZ, max_examples=40)
@given(frames=st.lists(observations(), min_size=1, max_size=6))
def test_seed_solver_never_learns_nan_or_negative(frames):
    solver = make_solver('seed', SKELETON)
    for obs in frames:
        solution = solver.solve(obs)
        assert solution.joints.shape == (SKELETON.num_joints, 3)
        assert_sane_state(solver)


def reference_seed(skeleton, frames):
    """Run the paper's algorithm written with numpy vectors and base.ray_sphere (old code)."""
    bounds = np.zeros(skeleton.num_parts)
    previous = np.full((skeleton.num_joints, 3), np.nan)
    out = []
    for obs in frames:
        joints = np.full((skeleton.num_joints, 3), np.nan)
        ref = skeleton.reference
        joints[ref] = obs.origins[ref] + (obs.reference_depth - obs.origins[ref][2]) / \
            obs.directions[ref][2] * obs.directions[ref]
        for part in skeleton.topdown:
            start = joints[skeleton.part_start[part]]
            end = int(skeleton.part_end[part])
            origin, direction = obs.origins[end], obs.directions[end]
            if not (np.all(np.isfinite(start)) and np.all(np.isfinite(origin))):
                continue
            t, distance, half = ray_sphere(origin, direction, start, bounds[part])
            if math.isnan(half) and distance <= bounds[part] * (1.0 + TANGENT_TOLERANCE):
                half = 0.0
            if math.isnan(half):
                bounds[part] = distance
                for other in skeleton.below[part]:
                    bounds[other] = 0.0
                joints[end] = origin + t * direction
                continue
            candidates = (origin + (t - half) * direction, origin + (t + half) * direction)
            hint = 0 if obs.reflections is None else int(np.sign(obs.reflections[part]))
            if hint != 0:
                joints[end] = candidates[1 if hint > 0 else 0]
            elif np.all(np.isfinite(previous[end])):
                near, far = (np.linalg.norm(c - previous[end]) for c in candidates)
                joints[end] = candidates[0 if near <= far else 1]
            else:
                joints[end] = candidates[0]
        previous = np.where(np.isfinite(joints), joints, previous)
        out.append((joints, bounds.copy()))
    return out


@settings(FUZZ, max_examples=40)
@given(seed=st.integers(0, 10_000), noise=st.sampled_from([0.0, 0.002, 0.02]),
       hints=st.booleans(), missing=st.floats(0.0, 0.3))
def test_fast_seed_solver_equals_the_vector_formulation(seed, noise, hints, missing):
    """The per-component float code is the paper's algorithm: same joints, same bounds."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(8):
        joints = random_pose(SKELETON, LENGTHS, rng,
                             side_on=tuple(p for p in SKELETON.topdown if rng.random() < 0.3))
        seen = joints + rng.normal(scale=noise, size=joints.shape)
        directions = seen / seen[:, 2:3]
        hidden = rng.random(SKELETON.num_joints) < missing
        hidden[SKELETON.reference] = False
        directions[hidden] = np.nan
        origins = np.where(hidden[:, None], np.nan, np.zeros((SKELETON.num_joints, 3)))
        reflections = rng.choice([-1.0, 1.0], size=SKELETON.num_parts) if hints else None
        frames.append(FrameObservation(origins, directions, float(seen[SKELETON.reference, 2]),
                                       np.ones(SKELETON.num_joints), 0, reflections))
    solver = make_solver('seed', SKELETON)
    for obs, (joints, bounds) in zip(frames, reference_seed(SKELETON, frames)):
        solution = solver.solve(obs)
        np.testing.assert_array_equal(np.isnan(solution.joints), np.isnan(joints))
        # side-on parts are tangent to their sphere: sqrt(slack) turns rounding (1e-16) into
        # up to ~1e-8 m there, in either formulation
        np.testing.assert_allclose(solution.joints, joints, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(solution.lower_bounds, bounds, rtol=1e-9, atol=1e-12)
