"""robust.lag: each frame published N frames later, with its sides decided over the window."""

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


def pipeline_with(info, lag):
    pipeline = Pipeline(PipelineConfig(method='robust', solver_options={'lag': lag}))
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


def errors_by_lag(truth, info, pixels) -> dict:
    """Return the MPJPE (m) of lag 0 and lag 5 on the frames each published."""
    errors = {}
    for lag in (0, 5):
        results = [r for batch in feed(pipeline_with(info, lag), truth, pixels) for r in batch]
        joints = np.array([r.joints for r in results])
        frames = [r.stamp_ns // FRAME_NS for r in results]
        errors[lag] = np.nanmean(np.linalg.norm(joints - truth[frames], axis=2)[:, 1:])
    return errors


def test_looking_ahead_places_the_joints_better(seen):
    errors = errors_by_lag(*seen)
    assert errors[5] < errors[0]


def test_the_window_known_both_ways_smooths_the_noise_out(seen):
    """At 5 px the lag's rays and depth offsets, smoothed over the window, gain 10 % at least."""
    truth, info, _ = seen
    _, camera = default_camera(f=1145.0)
    pixels = camera.project(truth.reshape(-1, 3)).reshape(len(truth), -1, 2)
    pixels += np.random.default_rng(2).normal(0.0, 5.0, pixels.shape)
    errors = errors_by_lag(truth, info, pixels)
    assert errors[5] < 0.9 * errors[0]
