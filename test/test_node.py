"""The node in-process: known 3D joints projected to keypoints in, checked answers out."""

import gc
import math
import time

from jointed_motion_ros.errors import ParameterError, SkeletonError
from jointed_motion_ros.skeleton import load_skeleton
import numpy as np
from poses import random_pose
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from rclpy_fixtures import diagnostic_values, joints_of, project
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

SECOND = 1_000_000_000
SKELETON = load_skeleton('h36m17')
LENGTHS = np.random.default_rng(7).uniform(0.15, 0.4, size=SKELETON.num_parts)
ALL_SIDE_ON = tuple(range(SKELETON.num_parts))


def side_on_pose(seed: int = 1) -> np.ndarray:
    """Return an h36m17 pose with every part seen side-on: one frame shows every length."""
    return random_pose(SKELETON, LENGTHS, np.random.default_rng(seed), side_on=ALL_SIDE_ON)


def tilted_pose(seed: int = 2) -> np.ndarray:
    """Return an h36m17 pose with random part directions (foreshortened)."""
    return random_pose(SKELETON, LENGTHS, np.random.default_rng(seed))


def lengths_of(msg) -> np.ndarray:
    return np.array(msg.data)


def rotate_x_axis(quaternion) -> np.ndarray:
    """Return the image of +x under the rotation of a quaternion (x, y, z, w)."""
    x, y, z, w = quaternion
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])


# ----------------------------------------------------------------------------- answers

def test_seed_recovers_lengths_and_joints_from_exact_side_on_keypoints(ros):
    node = ros.start()
    truth = side_on_pose()
    msg = ros.peer.solve(10 * SECOND, truth)
    assert msg.header.frame_id == 'camera_optical_frame'
    np.testing.assert_allclose(joints_of(msg), truth, atol=1e-6)
    assert ros.peer.spin_until(lambda: len(ros.peer.lengths) == 1)
    lengths = ros.peer.lengths[-1]
    assert lengths.layout.dim[0].label == 'parts'
    assert lengths.layout.dim[0].size == SKELETON.num_parts == len(lengths.data)
    assert lengths.layout.dim[0].stride == SKELETON.num_parts
    np.testing.assert_allclose(lengths_of(lengths), LENGTHS, rtol=1e-6)
    # orientation i takes +x onto the direction of the part ending at joint i
    reference = msg.poses[SKELETON.reference].orientation
    assert (reference.x, reference.y, reference.z, reference.w) == (0.0, 0.0, 0.0, 1.0)
    for part in range(SKELETON.num_parts):
        start, end = SKELETON.part_start[part], SKELETON.part_end[part]
        q = msg.poses[end].orientation
        direction = (truth[end] - truth[start]) / np.linalg.norm(truth[end] - truth[start])
        np.testing.assert_allclose(rotate_x_axis((q.x, q.y, q.z, q.w)), direction, atol=1e-6)
    assert node.pipeline.counters['frames_solved'] == 1


def test_diagnostics_report_parts_counters_and_rates(ros):
    ros.start()
    ros.peer.solve(10 * SECOND, side_on_pose())

    def reported() -> bool:
        return any(diagnostic_values(a).get('frames_solved') == '1'
                   for a in ros.peer.diagnostics)
    assert ros.peer.spin_until(reported, 5.0)
    array = next(a for a in reversed(ros.peer.diagnostics)
                 if diagnostic_values(a).get('frames_solved') == '1')
    solver = diagnostic_values(array)
    assert solver['camera_source'] == 'camera_info'
    assert 'rate_keypoints_hz' in solver and 'rate_reference_depth_hz' in solver
    assert solver['callback_errors'] == '0'
    parts = diagnostic_values(array, ': part lengths')
    first = SKELETON.part_names[0]
    assert float(parts[f'{first} length_m']) == pytest.approx(LENGTHS[0], rel=1e-5)
    assert f'{first} lower_bound_m' in parts and f'{first} uncertainty_m' in parts
    assert parts['message'] == f'{SKELETON.num_parts} of {SKELETON.num_parts} part lengths known'


def test_markers_show_bones_and_joints(ros):
    node = ros.start()
    assert ros.peer.spin_until(lambda: node._markers_pub.get_subscription_count() > 0)
    truth = side_on_pose()
    ros.peer.solve(10 * SECOND, truth)
    assert ros.peer.spin_until(lambda: ros.peer.markers)
    markers = ros.peer.markers[-1].markers
    assert markers[0].action == markers[0].DELETEALL
    bones, joints = markers[1], markers[2]
    assert bones.type == bones.LINE_LIST and len(bones.points) == 2 * SKELETON.num_parts
    assert joints.type == joints.SPHERE_LIST and len(joints.points) == SKELETON.num_joints
    assert bones.header.frame_id == 'camera_optical_frame'
    assert len({m.id for m in markers}) == 3


def test_fallback_intrinsics_parameters_work_without_camera_info(ros):
    ros.start(camera_info=False, fx=1000.0, fy=1000.0, cx=640.0, cy=360.0)
    ros.peer.wait_log('camera: fx=1000 fy=1000 cx=640 cy=360 from parameters')
    ros.peer.wait_log('frames: each published on arrival')  # when the frames come out
    truth = side_on_pose()
    np.testing.assert_allclose(joints_of(ros.peer.solve(10 * SECOND, truth)), truth,
                               atol=1e-6)


# ----------------------------------------------------------------------------- service, state

def call_reset(ros):
    client = ros.peer.node.create_client(Trigger, '/jointed_motion_node/reset')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert ros.peer.spin_until(future.done, 5.0)
    ros.peer.node.destroy_client(client)
    return future.result()


def test_reset_service_forgets_the_lengths(ros):
    node = ros.start()
    ros.peer.solve(10 * SECOND, side_on_pose())
    np.testing.assert_allclose(node.pipeline.solver.lengths, LENGTHS, rtol=1e-6)
    response = call_reset(ros)
    assert response.success and 'forgot' in response.message
    assert np.all(node.pipeline.solver.lengths == 0.0)
    ros.peer.wait_log('reset')
    # a foreshortened view now only gives lower bounds, shorter than the truth
    ros.peer.solve(11 * SECOND, tilted_pose())
    assert np.all(lengths_of(ros.peer.lengths[-1]) <= LENGTHS * (1 + 1e-9))
    assert np.any(lengths_of(ros.peer.lengths[-1]) < LENGTHS * 0.99)


def test_state_survives_a_restart(ros, tmp_path):
    state_file = tmp_path / 'state.yaml'
    node = ros.start(state_file=str(state_file))
    ros.peer.wait_log('no state file yet')
    ros.peer.solve(10 * SECOND, side_on_pose())
    ros.stop(node)
    assert state_file.exists()
    ros.peer.logs.clear()
    ros.peer.joints.clear()
    ros.peer.lengths.clear()
    node = ros.start(state_file=str(state_file))
    ros.peer.wait_log('state loaded from')
    np.testing.assert_allclose(node.pipeline.solver.lengths, LENGTHS, rtol=1e-6)
    ros.peer.solve(20 * SECOND, tilted_pose())
    np.testing.assert_allclose(lengths_of(ros.peer.lengths[-1]), LENGTHS, rtol=1e-6)


def test_reset_is_saved(ros, tmp_path):
    state_file = tmp_path / 'state.yaml'
    node = ros.start(state_file=str(state_file))
    ros.peer.solve(10 * SECOND, side_on_pose())
    assert call_reset(ros).success
    ros.stop(node)
    node = ros.start(state_file=str(state_file))
    assert np.all(node.pipeline.solver.lengths == 0.0)


def test_corrupt_state_file_is_set_aside_and_the_node_runs(ros, tmp_path):
    state_file = tmp_path / 'state.yaml'
    state_file.write_text('format: [this is not\n')
    ros.start(state_file=str(state_file))
    line = ros.peer.wait_log('not used because')
    assert 'not valid YAML' in line
    assert list(tmp_path.glob('state.yaml.rejected-*'))
    ros.peer.solve(10 * SECOND, side_on_pose())


# ----------------------------------------------------------------------------- bad input

def test_unpaired_frames_are_dropped_and_counted(ros):
    node = ros.start()
    truth = side_on_pose()
    for i in range(3):  # every depth 50 ms after its keypoints: tolerance is 5 ms
        stamp = (10 + i) * SECOND
        ros.peer.send_frame(stamp, truth, depth_stamp_ns=stamp + 50_000_000)
    ros.peer.spin_for(0.5)
    assert ros.peer.joints == []
    assert node.pipeline.counters['dropped_unpaired_keypoints'] >= 2

    def warned() -> bool:
        return any(int(diagnostic_values(a).get('dropped_unpaired_keypoints', '0')) >= 2 and
                   diagnostic_values(a)['level'] == b'\x01' for a in ros.peer.diagnostics)
    assert ros.peer.spin_until(warned, 5.0)
    ros.peer.solve(20 * SECOND, truth)


def _wrong_pose_count(pixels, depth):
    return pixels[:3], depth


def _nan_reference(pixels, depth):
    pixels[SKELETON.reference] = np.nan
    return pixels, depth


def _inf_reference(pixels, depth):
    pixels[SKELETON.reference, 0] = np.inf
    return pixels, depth


@pytest.mark.parametrize('spoil, reason, log', [
    (_wrong_pose_count, 'wrong_joint_count', 'keypoints with 3 poses dropped'),
    (_nan_reference, 'reference_missing', "reference joint 'pelvis' is missing"),
    (_inf_reference, 'reference_missing', "reference joint 'pelvis' is missing"),
    (lambda p, d: (p, 0.0), 'bad_depth', 'reference depth 0.0 dropped'),
    (lambda p, d: (p, -2.0), 'bad_depth', 'reference depth -2.0 dropped'),
    (lambda p, d: (p, math.nan), 'bad_depth', 'reference depth nan dropped'),
    (lambda p, d: (p, math.inf), 'bad_depth', 'reference depth inf dropped'),
], ids=['wrong_pose_count', 'nan_pixel', 'inf_pixel', 'zero_depth', 'negative_depth',
        'nan_depth', 'inf_depth'])
def test_bad_input_is_logged_counted_and_the_node_runs_on(ros, spoil, reason, log):
    node = ros.start()
    truth = side_on_pose()
    pixels, depth = spoil(project(truth), float(truth[SKELETON.reference, 2]))
    ros.peer.send_frame(10 * SECOND, truth, pixels=pixels, depth=depth)
    ros.peer.wait_log(log)
    assert node.pipeline.counters['dropped_' + reason] == 1
    assert ros.peer.joints == []
    np.testing.assert_allclose(joints_of(ros.peer.solve(11 * SECOND, truth)), truth, atol=1e-6)


def test_no_camera_and_no_fallback_is_logged_then_camera_info_fixes_it(ros):
    node = ros.start(camera_info=False)
    ros.peer.wait_log('camera: waiting for /camera_info')
    truth = side_on_pose()
    ros.peer.send_frame(10 * SECOND, truth)
    ros.peer.wait_log('no camera_info received and no fallback fx, fy, cx, cy')
    assert node.pipeline.counters['dropped_no_camera'] == 1
    assert ros.peer.spin_until(lambda: any(
        'no camera' in diagnostic_values(a).get('message', '') for a in ros.peer.diagnostics))
    ros.peer.send_camera_info()
    assert ros.peer.spin_until(lambda: node.pipeline.camera_source == 'camera_info')
    ros.peer.solve(11 * SECOND, truth)


def test_stamps_going_backwards_reset_tracking_and_frames_still_solve(ros):
    node = ros.start()
    truth = side_on_pose()
    ros.peer.solve(100 * SECOND, truth)
    ros.peer.solve(50 * SECOND, truth)  # a looped bag: 50 s back
    ros.peer.wait_log('time jumped back')
    assert node.pipeline.counters['time_jumps_back'] == 1
    ros.peer.solve(51 * SECOND, truth)


def test_clock_jumping_back_is_logged_and_resets_tracking(ros):
    node = ros.start(use_sim_time=True)
    assert ros.peer.spin_until(lambda: ros.peer.clock_pub.get_subscription_count() > 0)
    ros.peer.clock_pub.publish(Clock(clock=rclpy.time.Time(seconds=100).to_msg()))
    assert ros.peer.spin_until(lambda: node.get_clock().now().nanoseconds == 100 * SECOND)
    ros.peer.clock_pub.publish(Clock(clock=rclpy.time.Time(seconds=10).to_msg()))
    ros.peer.wait_log('ROS clock jumped back by 90.000 s')
    assert node.pipeline.counters['time_jumps_back'] == 1
    ros.peer.solve(10 * SECOND, side_on_pose())


def test_clock_jump_after_the_stamps_went_back_resets_only_once(ros):
    node = ros.start(use_sim_time=True)
    assert ros.peer.spin_until(lambda: ros.peer.clock_pub.get_subscription_count() > 0)
    ros.peer.clock_pub.publish(Clock(clock=rclpy.time.Time(seconds=100).to_msg()))
    assert ros.peer.spin_until(lambda: node.get_clock().now().nanoseconds == 100 * SECOND)
    truth = side_on_pose()
    ros.peer.solve(100 * SECOND, truth)
    ros.peer.solve(10 * SECOND, truth)  # the bag looped: stamps first ...
    assert node.pipeline.counters['time_jumps_back'] == 1
    ros.peer.clock_pub.publish(Clock(clock=rclpy.time.Time(seconds=10).to_msg()))  # ... clock
    ros.peer.wait_log('the input stamps went back already')
    assert node.pipeline.counters['time_jumps_back'] == 1
    ros.peer.solve(11 * SECOND, truth)


def test_an_exception_in_a_callback_is_contained(ros, monkeypatch):
    node = ros.start()

    def boom(*args):
        raise RuntimeError('boom')
    monkeypatch.setattr(node.pipeline, 'on_depth', boom)
    ros.peer.send_frame(10 * SECOND, side_on_pose())
    ros.peer.wait_log('_on_depth failed (RuntimeError: boom)')
    monkeypatch.undo()
    ros.peer.solve(11 * SECOND, side_on_pose())
    assert node._callback_errors == 1


def test_one_executor_wake_takes_every_frame_already_queued(ros):
    """After a stall the node catches up in one wake, not one frame per two wakes."""
    node = ros.start(diagnostics_period=0.0)
    ros.peer.executor.remove_node(node)
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(node)
    try:
        truth = side_on_pose()
        for i in range(5):
            ros.peer.send_frame((10 + i) * SECOND, truth)
        time.sleep(1.0)  # delivered into the node's queues, not yet taken
        executor.spin_once(timeout_sec=5.0)  # one callback: it drains the rest
        assert node.pipeline.counters['frames_solved'] == 5
        assert node.pipeline.counters['keypoints_received'] == 5
        assert node.pipeline.counters['depths_received'] == 5
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)
        ros.peer.add(node)


# ----------------------------------------------------------------------------- configuration

def test_unknown_skeleton_is_refused_with_the_reason_and_others_still_start(ros):
    with pytest.raises(SkeletonError, match='no_such_model'):
        ros.start(connect=False, camera_info=False, skeleton='no_such_model')
    ros.start()
    ros.peer.solve(10 * SECOND, side_on_pose())


def test_a_refused_start_leaves_nothing_that_takes_the_next_nodes_rosout(ros):
    """A half-built node is destroyed at once, not by the garbage collector later."""
    with pytest.raises(ParameterError):
        ros.start(connect=False, camera_info=False, max_pending_frames=0)
    node = ros.start()
    gc.collect()  # a half-built node collected now would drop rcl's /rosout entry of the name
    node.get_logger().warning('still on rosout after the refused start')
    ros.peer.wait_log('still on rosout after the refused start')


@pytest.mark.parametrize('params, message', [
    ({'method': 'magic'}, 'method must be one of seed, robust'),
    ({'sync_tolerance': -1.0}, 'sync_tolerance'),
    ({'fx': 1000}, "expecting type 'DOUBLE'|DOUBLE"),
    ({'fx': 1000.0}, '^fallback intrinsics fx, fy, cx, cy must be set together'),
    ({'max_pending_frames': 0}, 'max_pending_frames'),
])
def test_invalid_parameters_are_refused_at_start_with_the_reason(ros, params, message):
    with pytest.raises(ParameterError, match=message):
        ros.start(connect=False, camera_info=False, **params)


def test_runtime_parameter_changes_are_checked(ros):
    node = ros.start(connect=False, camera_info=False)
    refused = node.set_parameters([Parameter('diagnostics_period', value=-1.0)])[0]
    assert not refused.successful and 'diagnostics_period' in refused.reason
    read_only = node.set_parameters([Parameter('method', value='robust')])[0]
    assert not read_only.successful and 'read-only' in read_only.reason
    wrong_type = node.set_parameters([Parameter('publish_markers', value='yes')])[0]
    assert not wrong_type.successful
    out_of_range = node.set_parameters([Parameter('marker_scale', value=5.0)])[0]
    assert not out_of_range.successful and 'out of range' in out_of_range.reason
    assert node.set_parameters([Parameter('marker_scale', value=0.1)])[0].successful
    assert node._marker_scale == 0.1
    assert node.set_parameters([Parameter('diagnostics_period', value=0.0)])[0].successful
    assert node._diagnostics_timer is None
    assert node.set_parameters([Parameter('diagnostics_period', value=0.5)])[0].successful
    assert node._diagnostics_timer is not None


def test_parameters_have_descriptors(ros):
    node = ros.start(connect=False, camera_info=False)
    descriptor = node.describe_parameter('method')
    assert descriptor.read_only and 'seed' in descriptor.additional_constraints
    assert node.describe_parameter('sync_tolerance').floating_point_range[0].to_value == 1.0
    assert node.describe_parameter('skeleton').description
    assert node.has_parameter('qos_overrides./keypoints.subscription.reliability')
    assert node.has_parameter('qos_overrides./joints_3d.publisher.depth')
    assert node._keypoints_sub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert node._camera_info_sub.qos_profile.reliability == ReliabilityPolicy.RELIABLE


def test_qos_can_be_overridden_by_parameters(ros):
    node = ros.start(connect=False, camera_info=False, **{
        'qos_overrides./keypoints.subscription.reliability': 'reliable',
        'qos_overrides./keypoints.subscription.depth': 50,
        'qos_overrides./joints_3d.publisher.reliability': 'best_effort'})
    assert node._keypoints_sub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert node._keypoints_sub.qos_profile.depth == 50
    assert node._joints_pub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    # only where asked: the profiles are not shared
    assert node._depth_sub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert node._depth_sub.qos_profile.depth == 10
    assert node._lengths_pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE


def test_invalid_qos_override_is_refused_with_the_reason(ros):
    with pytest.raises(ParameterError, match='QoS override for keypoints refused'):
        ros.start(connect=False, camera_info=False,
                  **{'qos_overrides./keypoints.subscription.reliability': 'sometimes'})


def test_default_method_robust_runs(ros):
    node = ros.start(method='robust')
    assert node.pipeline.solver.method == 'robust'
    truth = side_on_pose()
    for i in range(5):
        msg = ros.peer.solve(10 * SECOND + i * SECOND // 30, truth)
    joints = joints_of(msg)
    assert np.isfinite(joints[SKELETON.reference]).all()
    np.testing.assert_allclose(joints[SKELETON.reference], truth[SKELETON.reference], atol=1e-6)
