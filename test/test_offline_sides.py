"""The whole-bag mode's side smoother: its rays' noise and parts placed near side-on."""

from jointed_motion_ros.offline import (ACCEL_FACTORS, likeliest_accel, smooth_directions,
                                        smooth_offsets, smoothed_noise)
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.pose_prior import load_prior
from jointed_motion_ros.solvers.sides import Sequence3D, SideSettings, SideSmoother
from jointed_motion_ros.tools import synthetic
import numpy as np
import pytest

SKELETON = load_skeleton('h36m17')
SHORT = ('pelvis-r_hip', 'pelvis-l_hip', 'thorax-l_shoulder', 'thorax-r_shoulder')
"""The short torso parts, whose sides a few pixels of noise make hard to tell."""


def _tracks(rng, frames, accel, noise):
    """Return (true (T, D), measured (T, D)) tracks moved by white accelerations ``accel``."""
    velocity = np.cumsum(rng.normal(0.0, 1.0, (frames, len(accel))) * accel / 30.0, axis=0)
    true = np.cumsum(velocity / 30.0, axis=0)
    return true, true + rng.normal(0.0, noise, true.shape)


@pytest.mark.parametrize('noise', [0.002, 0.005, 0.013])
def test_smoothed_noise_is_the_smoothed_tracks_error(noise):
    """Tracks moved by the model's own accelerations come out of the smoother that far off."""
    rng = np.random.default_rng(1)
    frames, tracks, accel = 300, 40, 2.0
    stamps = np.arange(frames) / 30.0
    true, measured = _tracks(rng, frames, np.full(2 * tracks, accel), noise)
    xy = true.reshape(frames, tracks, 2) + 0.1
    seen = measured.reshape(frames, tracks, 2) + 0.1
    directions = np.concatenate([seen, np.ones((frames, tracks, 1))], axis=2)
    smoothed = smooth_directions(directions, np.ones((frames, tracks), bool), stamps, noise,
                                 accel)
    error = float(np.std(smoothed[..., :2] - xy))
    assert error < 0.8 * noise  # the smoothing helps ...
    assert smoothed_noise(stamps, noise, accel) == pytest.approx(error, rel=0.15)  # that much
    assert smoothed_noise(stamps, 0.0, accel) == 0.0


def test_each_track_gets_the_acceleration_it_moves_with():
    """Slow and fast tracks in one bag: each is told apart and smoothed the better for it."""
    rng = np.random.default_rng(3)
    frames, noise, nominal = 400, 0.004, 1.0
    accel = np.repeat([0.25, 1.0, 4.0], 4)  # x and y of two tracks at each
    true, measured = _tracks(rng, frames, accel, noise)
    stamps = np.arange(frames) / 30.0
    variance = np.full(measured.shape, noise * noise)
    seen = np.ones(measured.shape, bool)
    chosen = likeliest_accel(measured, variance, seen, stamps, nominal, group=2)
    assert set(chosen.tolist()) <= {f * nominal for f in ACCEL_FACTORS}
    np.testing.assert_array_equal(chosen[::2], chosen[1::2])  # a group shares its choice
    assert np.all(chosen[:4] < nominal) and np.all(chosen[-4:] > nominal)
    directions = np.concatenate([measured.reshape(frames, -1, 2), np.ones((frames, 6, 1))],
                                axis=2)
    errors = [np.sqrt(np.mean((smooth_directions(directions, seen[:, ::2], stamps, noise,
                                                 nominal, adapt)[..., :2].reshape(frames, -1)
                               - true) ** 2)) for adapt in (False, True)]
    assert errors[1] < 0.9 * errors[0]


def _solve(truth, lengths, noise_px, soft, with_rays=False):
    """Return the smoother's joints of ``truth`` seen at ``noise_px`` with ``lengths``."""
    _, camera = synthetic.default_camera()
    frames = len(truth)
    pixels = camera.project(truth.reshape(-1, 3)).reshape(frames, -1, 2)
    pixels = pixels + np.random.default_rng(2).normal(0.0, noise_px, pixels.shape)
    depth = truth[:, SKELETON.reference, 2]
    rays = [camera.rays(pixels[t], depth[t]) for t in range(frames)]
    origins = np.array([r[0] for r in rays])
    directions = np.array([r[1] for r in rays])
    seq = Sequence3D(origins, directions, directions[:, SKELETON.reference] * depth[:, None],
                     np.arange(frames) / 30.0)
    smoother = SideSmoother(SKELETON, load_prior(SKELETON), SideSettings(soft_tangent=soft))
    joints = smoother.solve(seq, lengths, noise_px / 1100.0)
    return (joints, seq) if with_rays else joints


@pytest.mark.parametrize('motion', ['turn', 'walk'])
@pytest.mark.parametrize('scale', [1.0, 0.85], ids=['true_lengths', 'short_torso'])
def test_short_parts_near_side_on_keep_their_side(motion, scale):
    """
    Ends placed allowing for the rays' noise: fewer wrong sides of the short torso parts.

    A hip or a shoulder whose ray passes near or just beyond its sphere (noise, or a length
    estimated short) stays on its side instead of collapsing onto the ray's closest point;
    the 3D gets no worse.
    """
    lengths = np.array(synthetic.HUMAN_LENGTHS_H36M)
    truth = synthetic.make_motion(SKELETON, lengths, 150, motion=motion, distance=4.0, seed=3)
    short = [list(SKELETON.part_names).index(name) for name in SHORT]
    used = lengths.copy()
    used[short] *= scale
    clear = np.abs(truth[:, SKELETON.part_end, 2] - truth[:, SKELETON.part_start, 2]) > 0.05
    true_sides = synthetic.true_reflections(SKELETON, truth)
    wrong, error = {}, {}
    for soft in (False, True):
        joints = _solve(truth, used, 3.0, soft)
        sides = synthetic.true_reflections(SKELETON, joints)
        wrong[soft] = float(np.mean((sides != true_sides)[:, short][clear[:, short]]))
        error[soft] = float(np.nanmean(np.linalg.norm(joints - truth, axis=2)[:, 1:]))
    assert wrong[True] < 0.7 * wrong[False]
    assert wrong[True] < 0.12
    assert error[True] < error[False] + 0.002


@pytest.mark.parametrize('motion', ['turn', 'walk'])
def test_smoothed_depth_offsets_bring_the_joints_nearer_on_their_rays(motion):
    """
    Each part's depth offset smoothed over time: the 3D nearer the truth, joints on their rays.

    A joint unseen stays unplaced; exact keypoints (noise 0) leave the joints as they are; a
    part whose length is not learnt keeps its end where it was placed.
    """
    lengths = np.array(synthetic.HUMAN_LENGTHS_H36M)
    truth = synthetic.make_motion(SKELETON, lengths, 150, motion=motion, distance=4.0, seed=3)
    joints, seq = _solve(truth, lengths, 4.0, True, with_rays=True)
    joints[:, SKELETON.reference] = seq.reference
    joints[40:45, 3] = np.nan  # an ankle unseen for five frames
    smoothed = smooth_offsets(SKELETON, seq, joints, lengths, 4.0 / 1100.0, 5.0)
    before = np.nanmean(np.linalg.norm(joints - truth, axis=2)[:, 1:])
    after = np.nanmean(np.linalg.norm(smoothed - truth, axis=2)[:, 1:])
    # measured: turn 0.90, walk 0.78 (pose prior with the mocap prior split; 0.78 both before)
    assert after < 0.92 * before
    assert np.isnan(smoothed[40:45, 3]).all() and np.isfinite(smoothed[45:, 3]).all()
    along = (smoothed - seq.origins) / seq.directions[..., 2:]
    np.testing.assert_allclose(seq.origins + along[..., 2:] * seq.directions, smoothed,
                               atol=1e-9)  # still on the rays
    assert smooth_offsets(SKELETON, seq, joints, lengths, 0.0, 5.0) is joints
    unknown = lengths.copy()
    unknown[2] = 0.0  # a length not learnt: its end (the right ankle) stays as placed
    kept = smooth_offsets(SKELETON, seq, joints, unknown, 4.0 / 1100.0, 5.0)
    np.testing.assert_array_equal(kept[:, 3], joints[:, 3])


def test_a_chain_longer_than_a_group_is_placed_whole_and_smoothly(tmp_path):
    """
    A 7-part chain (no prior: motion and misses only) is decided as 5 parts, then a tail of 2.

    Every joint of every frame is placed on its ray at its part's length from its start, and
    no joint jumps between reflections from one frame to the next (exact rays).
    """
    path = tmp_path / 'chain8.yaml'
    path.write_text('name: chain8\nreference_joint: j0\njoints: [' + ', '.join(
        f'j{i}' for i in range(8)) + ']\nparts:\n' + ''.join(
            f'  - [j{i}, j{i + 1}]\n' for i in range(7)))
    skeleton = load_skeleton(str(path))
    smoother = SideSmoother(skeleton, None)
    assert smoother.tails == [[5, 6]]
    frames, length = 240, 0.3
    stamps = np.arange(frames) / 30.0
    truth = np.zeros((frames, 8, 3))
    truth[:, 0] = [0.1, -0.2, 4.0]
    for part, theta in enumerate([0.3, 1.2, -0.4, 0.9, -1.1, 0.5, 1.4]):
        phi = 0.9 * np.sin(1.3 * stamps + 0.7 * part)  # through side-on and back
        truth[:, part + 1] = truth[:, part] + length * np.stack(
            [np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)], axis=1)
    directions = truth / truth[..., 2:3]
    seq = Sequence3D(np.zeros_like(truth), directions, truth[:, 0].copy(), stamps)
    joints = smoother.solve(seq, np.full(7, length), 0.0)
    assert np.isfinite(joints).all()
    np.testing.assert_allclose(np.linalg.norm(joints[:, 1:] - joints[:, :-1], axis=2), length,
                               atol=1e-5)
    unit = directions / np.linalg.norm(directions, axis=2, keepdims=True)
    off_ray = joints - np.sum(joints * unit, axis=2, keepdims=True) * unit
    assert np.abs(off_ray).max() < 1e-6
    jerk = np.linalg.norm(joints[2:] - 2.0 * joints[1:-1] + joints[:-2], axis=2)
    assert jerk.max() < 0.05  # m per frame^2; a jump between reflections is ~0.1-0.6


@pytest.mark.parametrize('weighed', [False, True], ids=['offsets', 'prior_weighed'])
def test_one_frame_placed_is_that_frame_of_the_stretch(weighed):
    """
    ``frame=`` (the lag's and the side window's frame) places it as the whole stretch does.

    The last frame (the live side window's), one in the middle (a lag's), a joint unseen and a
    part whose length is not learnt included; with the prior's spread the ends are weighed.
    """
    lengths = np.array(synthetic.HUMAN_LENGTHS_H36M)
    truth = synthetic.make_motion(SKELETON, lengths, 12, motion='walk', distance=4.0, seed=5)
    joints, seq = _solve(truth, lengths, 4.0, True, with_rays=True)
    joints[:, SKELETON.reference] = seq.reference
    joints[5:, 3] = np.nan  # an ankle unseen in the last frames
    used = lengths.copy()
    used[5] = 0.0  # the left shin's length not learnt
    spread = load_prior(SKELETON).depth_spread(joints) if weighed else None
    whole = smooth_offsets(SKELETON, seq, joints, used, 4.0 / 1100.0, 5.0, spread=spread)
    assert np.nanmax(np.abs(whole - joints)) > 1e-3  # the offsets did move
    for frame in (len(joints) - 1, -1, 6):
        one = smooth_offsets(SKELETON, seq, joints, used, 4.0 / 1100.0, 5.0, spread=spread,
                             frame=frame)
        assert one.shape == (1,) + joints.shape[1:]
        np.testing.assert_allclose(one[0], whole[frame], rtol=0.0, atol=1e-12)
        np.testing.assert_array_equal(np.isnan(one[0]), np.isnan(whole[frame]))


def test_a_trackers_torso_sides_weigh_in_the_torso_candidates():
    """
    Torso sides given (a tracker's memory) pull each frame's best torso candidate to them.

    ``signs_of`` reads the true sides off the true joints. Told them, the best torso
    candidates take the true sides more often than untold; told the mirrored ones, less.
    """
    lengths = np.array(synthetic.HUMAN_LENGTHS_H36M)
    truth = synthetic.make_motion(SKELETON, lengths, 40, motion='turn', distance=4.0, seed=5)
    _, seq = _solve(truth, lengths, 2.0, True, with_rays=True)
    smoother = SideSmoother(SKELETON, load_prior(SKELETON), SideSettings(soft_tangent=True))
    signs = smoother.signs_of(seq, truth)
    reflections = synthetic.true_reflections(SKELETON, truth)[:, smoother.torso]
    assert np.array_equal(signs, reflections)

    def agreement(given):
        best = smoother.candidates(seq, lengths, 2.0 / 1100.0, given).torso_joints[:, 0]
        return float(np.mean(smoother.signs_of(seq, best) == signs))
    untold, told, mirrored = agreement(None), agreement(signs), agreement(-signs)
    assert told > untold + 0.1
    assert mirrored < untold - 0.1
