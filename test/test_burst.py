"""
Bursts: 10 000 keypoints with no depth, then depth late, then out of order.

The pairing buffers stay within ``max_pending_frames``, every frame is accounted for (solved,
waiting, or dropped with a reason), the drops show in /diagnostics, memory does not grow with
the burst, and the stream goes on afterwards.
"""

import tracemalloc

from jointed_motion_ros.node import JointedMotionNode
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
import numpy as np
from poses import random_pose
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rclpy_fixtures import (CX, CY, depth_raw, diagnostic_values, F, keypoints_msg,
                            keypoints_raw, project, RecordingPublisher)

SECOND = 1_000_000_000
MS = 1_000_000
PERIOD = 33 * MS
BURST = 10_000
BOUND = 50
SKELETON = load_skeleton('h36m17')
LENGTHS = np.random.default_rng(31).uniform(0.15, 0.4, size=SKELETON.num_parts)
POSE = random_pose(SKELETON, LENGTHS, np.random.default_rng(32),
                   side_on=tuple(range(SKELETON.num_parts)))
PIXELS = project(POSE)
DEPTH = float(POSE[SKELETON.reference, 2])
ONES = np.ones(SKELETON.num_joints)
KEYPOINT_DROPS = ('wrong_joint_count', 'out_of_order', 'repeated_stamp', 'unpaired_keypoints',
                  'keypoints_overflow', 'no_camera', 'bad_keypoints', 'reference_missing',
                  'solver_error')


def accounted(counters, waiting) -> int:
    """Return keypoints frames solved + waiting + dropped for a keypoints reason."""
    return counters['frames_solved'] + waiting + sum(
        counters.get('dropped_' + reason, 0) for reason in KEYPOINT_DROPS)


def pipeline(bound=BOUND) -> Pipeline:
    """Return a seed pipeline with fallback intrinsics and ``bound`` pending frames."""
    return Pipeline(PipelineConfig(method='seed', fx=F, fy=F, cx=CX, cy=CY, max_pending=bound))


def burst(pipe, start_ns: int, count: int = BURST) -> list:
    """Offer ``count`` keypoints frames with no depth; assert the buffers stay bounded."""
    results = []
    for i in range(count):
        results += pipe.on_keypoints(start_ns + i * PERIOD, 'cam', PIXELS, ONES)
        waiting = pipe._pairer.pending
        assert waiting[0] <= pipe._pairer.max_pending and waiting[1] == 0, (i, waiting)
    return results


def test_keypoints_without_depth_then_late_then_out_of_order():
    pipe = pipeline()
    start = 100 * SECOND
    assert burst(pipe, start) == []
    counters = pipe.counters
    assert counters['dropped_keypoints_overflow'] == BURST - BOUND
    assert pipe._pairer.pending == (BOUND, 0)
    # Depth arrives late for the newest waiting frames, oldest first: each pairs exactly.
    newest = [start + i * PERIOD for i in range(BURST - 5, BURST)]
    solved = []
    for at in newest:
        solved += pipe.on_depth(at + 1 * MS, DEPTH)
    assert [r.stamp_ns for r in solved] == newest
    # The waiting frames older than those can no longer pair: counted, buffer emptied.
    assert pipe._pairer.pending == (0, 0)
    assert pipe.counters['dropped_unpaired_keypoints'] == BOUND - 5
    # Depths out of order (older than the last solved frame, by less than the 1 s that
    # counts as time jumping back): dropped and counted.
    for i in range(20):
        assert pipe.on_depth(start + (BURST - 26 + i) * PERIOD, DEPTH) == []
    counters = pipe.counters
    assert counters['dropped_unpaired_depth'] == 20
    assert counters['time_jumps_back'] == 0
    assert accounted(counters, pipe._pairer.pending[0]) == counters['keypoints_received']
    # ... and the stream goes on.
    after = start + BURST * PERIOD
    assert len(pipe.on_keypoints(after, 'cam', PIXELS, ONES) + pipe.on_depth(after, DEPTH)) == 1
    np.testing.assert_allclose(pipe.solver.lengths, LENGTHS, rtol=1e-9)


def test_depths_without_keypoints_are_bounded_and_counted():
    pipe = pipeline()
    start = 100 * SECOND
    for i in range(BURST):
        assert pipe.on_depth(start + i * PERIOD, DEPTH) == []
        assert pipe._pairer.pending[1] <= BOUND
    assert pipe.counters['dropped_depth_overflow'] == BURST - BOUND
    at = start + (BURST - 1) * PERIOD
    assert len(pipe.on_keypoints(at, 'cam', PIXELS, ONES)) == 1  # the newest depth waited


def test_out_of_order_keypoints_within_the_buffer_still_pair():
    pipe = pipeline()
    start = 100 * SECOND
    order = np.random.default_rng(3).permutation(25)
    for i in order:  # shuffled within the buffer bound and within 1 s: nothing lost
        pipe.on_keypoints(start + int(i) * PERIOD, 'cam', PIXELS, ONES)
    assert pipe._pairer.pending == (25, 0)
    solved = []
    for i in range(25):
        solved += pipe.on_depth(start + i * PERIOD, DEPTH)
    assert [r.stamp_ns for r in solved] == [start + i * PERIOD for i in range(25)]


def test_a_burst_does_not_grow_memory():
    pipe = pipeline()
    burst(pipe, 100 * SECOND, 2000)  # warm up: the buffer full once
    tracemalloc.start()
    try:
        burst(pipe, 200 * SECOND, 2000)
        first, _ = tracemalloc.get_traced_memory()
        burst(pipe, 300 * SECOND, 8000)
        second, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert second - first < 64 * 1024, (first, second)  # four times the frames, same memory


@pytest.mark.parametrize('bound', [1, 7, 100])
def test_the_bound_is_the_parameter(bound):
    pipe = pipeline(bound)
    burst(pipe, 100 * SECOND, 500)
    assert pipe._pairer.pending == (bound, 0)
    assert pipe.counters['dropped_keypoints_overflow'] == 500 - bound


@pytest.fixture
def node(context):
    """Yield a seed node, ``max_pending_frames`` = BOUND, its outputs captured."""
    overrides = [Parameter('method', value='seed'), Parameter('state_file', value=''),
                 Parameter('fx', value=F), Parameter('fy', value=F), Parameter('cx', value=CX),
                 Parameter('cy', value=CY), Parameter('max_pending_frames', value=BOUND),
                 Parameter('diagnostics_period', value=0.0)]
    instance = JointedMotionNode(context=context, parameter_overrides=overrides)
    for name in ('_joints_pub', '_lengths_pub', '_diagnostics_pub'):
        setattr(instance, name, RecordingPublisher.replacing(getattr(instance, name)))
    try:
        yield instance
    finally:
        instance.destroy_node()


def test_node_burst_drops_show_in_diagnostics(node):
    start = 100 * SECOND
    message = keypoints_msg(start, PIXELS)
    for i in range(BURST):
        stamp = divmod(start + i * PERIOD, SECOND)
        message.header.stamp.sec, message.header.stamp.nanosec = stamp
        node._on_keypoints(serialize_message(message))
    pending = node.pipeline._pairer.pending
    assert pending == (BOUND, 0)
    node.publish_diagnostics()
    values = diagnostic_values(node._diagnostics_pub.messages[-1])
    assert int(values['dropped_keypoints_overflow']) == BURST - BOUND
    assert int(values['keypoints_received']) == BURST
    assert values['level'] == b'\x01'  # WARN: inputs dropped in the last period
    # Late depth for the newest frame, then depths out of order.
    node._on_depth(depth_raw(start + (BURST - 1) * PERIOD, DEPTH))
    for i in range(10):
        node._on_depth(depth_raw(start + (BURST - 20 + i) * PERIOD, DEPTH))
    node.publish_diagnostics()
    values = diagnostic_values(node._diagnostics_pub.messages[-1])
    assert int(values['frames_solved']) == 1
    assert int(values['dropped_unpaired_keypoints']) == BOUND - 1
    assert int(values['dropped_unpaired_depth']) == 10
    assert int(values['callback_errors']) == 0
    assert len(node._joints_pub.messages) == 1
    # A quiet period after the burst: OK again, and the stream goes on.
    after = start + BURST * PERIOD
    node._on_depth(depth_raw(after, DEPTH))
    node._on_keypoints(keypoints_raw(after, PIXELS))
    node.publish_diagnostics()
    node.publish_diagnostics()
    assert diagnostic_values(node._diagnostics_pub.messages[-1])['level'] == b'\x00'
    assert len(node._joints_pub.messages) == 2


def test_one_stale_depth_does_not_reset_the_stream():
    pipe = pipeline()
    start = 100 * SECOND
    for i in range(100):
        pipe.on_depth(start + i * PERIOD, DEPTH)
        pipe.on_keypoints(start + i * PERIOD, 'cam', PIXELS, ONES)
    now = start + 100 * PERIOD
    pipe.on_keypoints(now, 'cam', PIXELS, ONES)       # waiting for its depth ...
    pipe.on_depth(start, DEPTH)                        # ... when a 3 s old depth turns up
    assert len(pipe.on_depth(now, DEPTH)) == 1          # the waiting frame still solves
    assert pipe.counters['time_jumps_back'] == 0
    assert pipe.counters['dropped_unpaired_depth'] == 1  # the stale one, once the next told
