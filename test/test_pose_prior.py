"""The learned pose prior and the side smoother, on real motion capture never trained on."""

from jointed_motion_ros.camera import CameraModel
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.pose_prior import load_prior
from jointed_motion_ros.solvers.sides import Sequence3D, SideSmoother
from jointed_motion_ros.tools import mocap, synthetic
from jointed_motion_ros.tools.train_pose_prior import fit_mixture
import numpy as np
import pytest

CAMERA = CameraModel.from_intrinsics(1145.0, 1145.0, 640.0, 360.0)


@pytest.fixture(scope='module')
def clips():
    """Two clips of the benchmark split (subjects the prior never saw)."""
    chosen = mocap.load_clips(split='benchmark')
    return [chosen[0], chosen[4]]


def _view(clip, skeleton, azimuth=0.7, distance=4.5, frames=150):
    return mocap.in_view(clip.positions[:frames], skeleton, azimuth, distance=distance)


def _mirror_part(skeleton, joints, part):
    """Return joints with one part's end (and everything below) moved to its other reflection."""
    out = joints.copy()
    start, end = skeleton.part_start[part], skeleton.part_end[part]
    direction = out[:, end] / out[:, end, 2:3]
    closest = np.sum(direction * out[:, start], -1) / np.sum(direction * direction, -1)
    shift = (2.0 * closest - 2.0 * out[:, end, 2])[:, None] * direction
    moved = [end] + [int(skeleton.part_end[p]) for p in skeleton.below[part]]
    out[:, moved] += shift[:, None, :]
    return out


@pytest.mark.parametrize('preset', ['h36m17', 'coco17', 'body25'])
def test_prior_prefers_the_true_side_of_the_limbs(clips, preset):
    """The true pose costs less than its single-limb mirror in most clearly-off-plane frames."""
    skeleton = load_skeleton(preset)
    prior = load_prior(skeleton)
    assert prior is not None and len(prior.parts) >= 8
    names = skeleton.part_names
    limbs = [k for k, name in enumerate(names) if any(
        key in name.lower() for key in ('knee-', 'elbow-', 'hip-l_knee', 'shoulder-'))]
    wins, total = 0, 0
    for clip in clips:
        joints = _view(clip, skeleton)
        base = prior.cost(joints)
        for part in limbs:
            start, end = skeleton.part_start[part], skeleton.part_end[part]
            clear = np.abs(joints[:, end, 2] - joints[:, start, 2]) > 0.1
            mirrored = prior.cost(_mirror_part(skeleton, joints, part))
            wins += int(np.sum((base < mirrored) & clear))
            total += int(np.sum(clear))
    assert total > 100
    assert wins / total > 0.7


def test_prior_is_left_right_symmetric_and_ignores_nan(clips):
    """A person mirrored left-right (labels swapped too) costs about the same; NaN is no cost."""
    skeleton = load_skeleton('h36m17')
    prior = load_prior(skeleton)
    joints = _view(clips[0], skeleton, frames=60)
    names = skeleton.joint_names
    swap = [names.index('l_' + n[2:]) if n.startswith('r_') else
            names.index('r_' + n[2:]) if n.startswith('l_') else i
            for i, n in enumerate(names)]
    mirrored = (joints * np.array([-1.0, 1.0, 1.0]))[:, swap]
    assert np.allclose(prior.cost(joints), prior.cost(mirrored), rtol=0.25, atol=3.0)
    broken = joints.copy()
    broken[:, names.index('l_wrist')] = np.nan
    cost = prior.cost(broken)
    assert np.all(np.isfinite(cost))
    wrist_part = prior.part_log_density(joints)[:, skeleton.part_names.index('l_elbow-l_wrist')]
    assert np.allclose(cost, prior.cost(joints) + wrist_part)  # that part's term is gone
    with pytest.raises(ValueError, match='16 joints given, the skeleton has 17'):
        prior.cost(joints[:, :16])  # another skeleton's poses: an error, not a wrong cost


def test_mixture_fit_recovers_two_clusters():
    """EM on two separated clusters finds both means."""
    rng = np.random.default_rng(3)
    data = np.concatenate([rng.normal(-1.0, 0.1, (400, 3)), rng.normal(1.0, 0.1, (400, 3))])
    model = fit_mixture(data, 2, rng)
    means = np.sort(model['means'][:, 0])
    assert np.allclose(means, [-1.0, 1.0], atol=0.05)
    assert np.allclose(model['weights'], 0.5, atol=0.05)


def _smooth(skeleton, truth, prior, noise_px=0.0):
    seq, lengths, noise = _sequence(skeleton, truth, noise_px)
    return SideSmoother(skeleton, prior).solve(seq, lengths, noise)


def _sequence(skeleton, truth, noise_px):
    """Return the rays of ``truth`` seen at ``noise_px``, its mean lengths and the noise."""
    pixels = CAMERA.project(truth.reshape(-1, 3)).reshape(truth.shape[0], -1, 2)
    pixels = pixels + np.random.default_rng(1).normal(0.0, noise_px, pixels.shape)
    depth = truth[:, skeleton.reference, 2]
    rays = [CAMERA.rays(pixels[t], depth[t]) for t in range(len(pixels))]
    origins = np.array([r[0] for r in rays])
    directions = np.array([r[1] for r in rays])
    reference = directions[:, skeleton.reference] * depth[:, None]
    lengths = np.linalg.norm(truth[:, skeleton.part_end] - truth[:, skeleton.part_start],
                             axis=2).mean(axis=0)
    seq = Sequence3D(origins, directions, reference, np.arange(len(pixels)) / 30.0)
    return seq, lengths, max(noise_px, 0.3) / 1145.0


def _wrong(skeleton, truth, joints):
    clear = np.abs(truth[:, skeleton.part_end, 2] - truth[:, skeleton.part_start, 2]) > 0.05
    wrong = synthetic.true_reflections(skeleton, joints) != \
        synthetic.true_reflections(skeleton, truth)
    return float(np.mean(wrong[clear]))


def test_side_smoother_puts_real_motion_on_the_right_side(clips):
    """With the lengths known, the smoother gets most sides right; without the prior it cannot."""
    skeleton = load_skeleton('h36m17')
    truth = _view(clips[0], skeleton, azimuth=2.0, frames=120)
    with_prior = _smooth(skeleton, truth, load_prior(skeleton))
    without = _smooth(skeleton, truth, None)
    assert _wrong(skeleton, truth, with_prior) < 0.12
    assert _wrong(skeleton, truth, with_prior) < 0.5 * _wrong(skeleton, truth, without)
    error = np.linalg.norm(with_prior - truth, axis=2)[:, 1:]
    assert np.nanmean(error) < 0.04


def test_side_smoother_gives_the_same_answer_in_chunks(clips, monkeypatch):
    """A long stretch is worked out a chunk of frames at a time, with the same result."""
    from jointed_motion_ros.solvers import sides
    skeleton = load_skeleton('h36m17')
    truth = _view(clips[1], skeleton, azimuth=1.1, frames=100)
    whole = _smooth(skeleton, truth, load_prior(skeleton), noise_px=2.0)
    monkeypatch.setattr(sides, 'CHUNK', 32)
    chunked = _smooth(skeleton, truth, load_prior(skeleton), noise_px=2.0)
    assert np.array_equal(whole, chunked, equal_nan=True)
