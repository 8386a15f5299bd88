"""robust.lag and robust.side_window: each frame's sides decided over a window of frames."""

from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import mocap
from jointed_motion_ros.tools.synthetic import default_camera
import numpy as np
import pytest

SKELETON = load_skeleton('h36m17')
FRAME_NS = 33_333_333


@pytest.fixture(scope='module')
def seen():
    """Return (truth, camera info, pixels at 2 px noise) of a real clip never trained on."""
    clip = mocap.load_clips(split='benchmark')[6]
    truth = mocap.in_view(clip.positions[:90], SKELETON, 1.3, distance=4.5)
    info, camera = default_camera(f=1145.0)
    pixels = camera.project(truth.reshape(-1, 3)).reshape(len(truth), -1, 2)
    pixels += np.random.default_rng(2).normal(0.0, 2.0, pixels.shape)
    return truth, info, pixels


def feed(pipeline, truth, pixels, first=0, offset_ns=0):
    """Feed frames; return, per frame fed, the results that came out."""
    out = []
    for t in range(first, len(truth)):
        stamp = offset_ns + t * FRAME_NS
        pipeline.on_keypoints(stamp, 'camera', pixels[t], np.ones(SKELETON.num_joints))
        out.append(pipeline.on_depth(stamp, float(truth[t, SKELETON.reference, 2])))
    return out


def pipeline_with(info, lag, side_window=3):
    pipeline = Pipeline(PipelineConfig(method='robust', solver_options={
        'lag': lag, 'side_window': side_window}))
    pipeline.on_camera_info(info)
    return pipeline


def test_each_frame_comes_out_when_the_lag_has_passed(seen):
    truth, info, pixels = seen
    per_feed = feed(pipeline_with(info, 5), truth, pixels)
    assert [len(results) for results in per_feed] == [0] * 5 + [1] * (len(truth) - 5)
    stamps = [results[0].stamp_ns for results in per_feed[5:]]
    assert stamps == [t * FRAME_NS for t in range(len(truth) - 5)]


def test_a_time_jump_back_publishes_the_held_frames(seen):
    truth, info, pixels = seen
    pipeline = pipeline_with(info, 5)
    feed(pipeline, truth[:30], pixels[:30])
    later = feed(pipeline, truth[:3], pixels[:3], offset_ns=-20_000_000_000)
    stamps = [result.stamp_ns for results in later for result in results]
    assert stamps[:5] == [t * FRAME_NS for t in range(25, 30)]  # the held ones, in order


RUNS = {'tracker': (0, 0), 'window': (0, 3), 'lag 5': (5, 3)}
"""(lag, side_window): the causal tracker's own sides, the causal side window, the lag."""


def errors_by_run(truth, info, pixels) -> dict:
    """Return the MPJPE (m) of each of RUNS on the frames it published."""
    errors = {}
    for name, (lag, side_window) in RUNS.items():
        results = [r for batch in feed(pipeline_with(info, lag, side_window), truth, pixels)
                   for r in batch]
        joints = np.array([r.joints for r in results])
        frames = [r.stamp_ns // FRAME_NS for r in results]
        errors[name] = np.nanmean(np.linalg.norm(joints - truth[frames], axis=2)[:, 1:])
    return errors


def noisier(seen, sigma: float):
    """Return ``seen`` with its pixels at ``sigma`` px noise instead."""
    truth, info, _ = seen
    _, camera = default_camera(f=1145.0)
    pixels = camera.project(truth.reshape(-1, 3)).reshape(len(truth), -1, 2)
    pixels += np.random.default_rng(2).normal(0.0, sigma, pixels.shape)
    return truth, info, pixels


def test_looking_ahead_places_the_joints_better(seen):
    errors = errors_by_run(*seen)
    assert errors['lag 5'] < min(errors['tracker'], errors['window'])


def test_the_window_known_both_ways_smooths_the_noise_out(seen):
    """At 5 px the lag's rays and depth offsets, smoothed over the window, gain 10 % at least."""
    errors = errors_by_run(*noisier(seen, 5.0))
    assert errors['lag 5'] < 0.9 * errors['tracker']


def test_the_causal_side_window_places_the_joints_better(seen):
    """Lag 0: each frame out on arrival, its limbs' sides chosen over the frames before."""
    truth, info, pixels = noisier(seen, 10.0)
    per_feed = feed(pipeline_with(info, 0, 3), truth, pixels)
    assert [len(results) for results in per_feed] == [1] * len(truth)
    assert [results[0].stamp_ns for results in per_feed] == \
        [t * FRAME_NS for t in range(len(truth))]
    errors = errors_by_run(truth, info, pixels)
    assert errors['window'] < 0.95 * errors['tracker']  # 0.89 here


def test_without_a_prior_the_side_window_leaves_the_tracker_s_sides(seen):
    """The motion cost alone chose worse than the tracker, so no prior means no window."""
    truth, info, pixels = seen
    joints = {}
    for side_window in (0, 3):
        pipeline = Pipeline(PipelineConfig(method='robust', solver_options={
            'pose_prior': False, 'side_window': side_window}))
        pipeline.on_camera_info(info)
        joints[side_window] = np.array([r.joints for batch in feed(pipeline, truth, pixels)
                                        for r in batch])
    assert len(joints[3]) == len(truth)
    np.testing.assert_array_equal(joints[0], joints[3])


@pytest.mark.parametrize('method, options, whole, says', [
    ('robust', {}, False, "its limbs' sides chosen again over it and the 3 frames before"),
    ('robust', {'side_window': 0}, False, "each published on arrival, with the tracker's sides"),
    ('robust', {'pose_prior': False}, False, "each published on arrival, with the tracker's"),
    ('robust', {'lag': 5}, False, 'each published 5 frames late'),
    ('robust', {}, True, 'all published again at the end'),
    ('seed', {}, False, "each published on arrival, with the tracker's sides"),
])
def test_the_pipeline_says_when_its_frames_come_out(method, options, whole, says):
    """The node's start log line: on arrival, with a window or the tracker's sides, or late."""
    pipeline = Pipeline(PipelineConfig(method=method, solver_options=options))
    if whole:
        pipeline.record_sequence()
    assert says in pipeline.publishing
