"""Torso widths the camera never shows (a body seen from the side), from the pose prior."""

from jointed_motion_ros import offline
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers import torso_widths
from jointed_motion_ros.solvers.pose_prior import load_prior
from jointed_motion_ros.solvers.sides import groups_of, SideSmoother
from jointed_motion_ros.tools import mocap, synthetic
import numpy as np
import pytest

FPS = 30.0


def _names(skeleton, groups):
    return [[skeleton.part_names[p] for p in group] for group in groups]


def test_widths_of_the_presets():
    """Hips and shoulders (pairs), or coco's hip to hip; never the spine or a body's side."""
    expected = {'h36m17': [['pelvis-r_hip', 'pelvis-l_hip'],
                           ['thorax-l_shoulder', 'thorax-r_shoulder']],
                'coco17': [['l_hip-r_hip']],
                'body25': [['MidHip-RHip', 'MidHip-LHip'],
                           ['Neck-RShoulder', 'Neck-LShoulder']]}
    for preset, groups in expected.items():
        skeleton = load_skeleton(preset)
        torso = groups_of(skeleton, load_prior(skeleton).body)[0]
        found = torso_widths.width_groups(skeleton, torso)
        assert _names(skeleton, found) == groups
        ratios = [torso_widths.width_prior(skeleton, group, torso)[0] for group in found]
        assert all(0.2 < ratio < 1.0 for ratio in ratios)


def _seen(clip_name, azimuth, distance, noise_px):
    """Return a training clip seen by the default camera and its truth."""
    skeleton = load_skeleton('h36m17')
    clip = next(c for c in mocap.load_clips(split='train') if c.name == clip_name)
    truth = mocap.in_view(clip.positions[:300], skeleton, azimuth, distance=distance)
    true_lengths = np.linalg.norm(truth[:, skeleton.part_end] - truth[:, skeleton.part_start],
                                  axis=2).mean(axis=0)
    info, camera = synthetic.default_camera()
    pixels, confidences, depths = synthetic.observe(camera, truth, noise_px=noise_px, seed=3,
                                                    reference=skeleton)
    return skeleton, truth, true_lengths, info, camera, pixels, confidences, depths


def _whole_bag(clip_name, azimuth, distance):
    """Return (skeleton, truth, offline joints, lengths, true lengths) of a clip, 0 px."""
    skeleton, truth, true_lengths, info, _, pixels, confidences, depths = _seen(
        clip_name, azimuth, distance, 0.0)
    pipeline = Pipeline(PipelineConfig(skeleton='h36m17', method='robust', state_file=None))
    pipeline.record_sequence()
    pipeline.on_camera_info(info)
    for t in range(len(truth)):
        stamp = int(round(t * 1e9 / FPS))
        pipeline.on_keypoints(stamp, 'camera', pixels[t], confidences[t])
        pipeline.on_depth(stamp, float(depths[t]))
    results = pipeline.sequence_results()
    joints = np.stack([result.joints for result in results])
    return skeleton, truth, joints, results[-1].lengths, true_lengths


@pytest.fixture(scope='module')
def side_view():
    """Return a walk seen from the side: the hip and shoulder lines point at the camera."""
    return _whole_bag('06_08', 0.0, 5.9)


def test_side_view_widths_come_from_the_poses(side_view, monkeypatch):
    skeleton, truth, joints, lengths, true_lengths = side_view
    widths = [skeleton.part_names.index(name) for name in
              ('pelvis-r_hip', 'pelvis-l_hip', 'thorax-l_shoulder', 'thorax-r_shoulder')]
    error = np.abs(lengths[widths] - true_lengths[widths]) / true_lengths[widths]
    assert np.all(error < 0.3), error  # unseen: how people hold themselves tells them
    # weighed as the keypoints' likelihood (the volume term): 12-18 % wide, without it 20-26 %
    assert np.all(lengths[widths] < 1.2 * true_lengths[widths]), lengths[widths] / true_lengths[
        widths]
    monkeypatch.setattr(offline, 'widened', lambda smoother, seqs, measured, noise: measured)
    _, _, narrow_joints, narrow_lengths, _ = _whole_bag('06_08', 0.0, 5.9)
    narrow_error = np.abs(narrow_lengths[widths] - true_lengths[widths]) / true_lengths[widths]
    assert np.all(narrow_error > 0.3), narrow_error  # what the rays alone show: under a half
    mpjpe = np.nanmean(np.linalg.norm(joints - truth, axis=2)[:, 1:])
    narrow_mpjpe = np.nanmean(np.linalg.norm(narrow_joints - truth, axis=2)[:, 1:])
    assert mpjpe < 0.6 * narrow_mpjpe, (mpjpe, narrow_mpjpe)


def test_widths_seen_side_on_stay_as_measured():
    """Somebody facing the camera shows the widths: the measured lengths stand, unchanged."""
    skeleton = load_skeleton('h36m17')
    prior = load_prior(skeleton)
    smoother = SideSmoother(skeleton, prior)
    clip = next(c for c in mocap.load_clips(split='train') if c.name == '01_05')
    truth = mocap.in_view(clip.positions[:200], skeleton, 0.5 * np.pi, distance=4.0)
    info, camera = synthetic.default_camera()
    pixels, _, depths = synthetic.observe(camera, truth, noise_px=0.0, seed=1,
                                          reference=skeleton)
    origins, directions = camera.rays(pixels.reshape(-1, 2), 1.0)
    seq = offline.Sequence3D(origins.reshape(truth.shape), directions.reshape(truth.shape),
                             truth[:, skeleton.reference], np.arange(len(truth)) / FPS)
    measured = np.linalg.norm(truth[:, skeleton.part_end] - truth[:, skeleton.part_start],
                              axis=2).max(axis=0)
    out = torso_widths.widened(smoother, [seq], measured, 1e-4)
    assert np.array_equal(out, measured)
    assert out is not measured
    assert np.array_equal(torso_widths.widened(SideSmoother(skeleton, None), [seq], measured,
                                               1e-4), measured)


def _solved(solver, camera, pixels, confidences, depths, frames: int) -> tuple:
    """Return (joints (T, J, 3), lengths (T, P)) of ``solver`` over the first ``frames``."""
    from jointed_motion_ros.solvers.base import FrameObservation
    results = [solver.solve(FrameObservation(
        *camera.rays(pixels[t], float(depths[t])), float(depths[t]), confidences[t],
        int(round(t * 1e9 / FPS)))) for t in range(frames)]
    return (np.stack([result.joints for result in results]),
            np.stack([result.lengths for result in results]))


def _live(clip_name, azimuth, distance, noise_px):
    """Return (skeleton, truth, joints, final lengths, true lengths) of the causal solver."""
    from jointed_motion_ros.solvers.robust import RobustSolver
    skeleton, truth, true_lengths, _, camera, pixels, confidences, depths = _seen(
        clip_name, azimuth, distance, noise_px)
    solver = RobustSolver(skeleton)
    joints, _ = _solved(solver, camera, pixels, confidences, depths, len(truth))
    return skeleton, truth, joints, solver.lengths, true_lengths


@pytest.mark.parametrize('noise_px', [0.0, 2.0])
def test_the_live_solver_learns_hidden_widths_too(noise_px, monkeypatch):
    """Causally, a side view's widths grow towards the truth and the 3D follows."""
    skeleton, truth, joints, lengths, true_lengths = _live('06_08', 0.0, 5.9, noise_px)
    from jointed_motion_ros.solvers import robust
    monkeypatch.setattr(robust, '_width_tracker', lambda *args: None)
    _, _, narrow_joints, narrow_lengths, _ = _live('06_08', 0.0, 5.9, noise_px)
    widths = [skeleton.part_names.index(name) for name in ('pelvis-r_hip', 'thorax-r_shoulder')]
    error = np.abs(lengths[widths] - true_lengths[widths]) / true_lengths[widths]
    narrow_error = np.abs(narrow_lengths[widths] - true_lengths[widths]) / true_lengths[widths]
    assert np.mean(error) < 0.7 * np.mean(narrow_error), (error, narrow_error)
    mpjpe = np.nanmean(np.linalg.norm(joints - truth, axis=2)[:, 1:])
    narrow_mpjpe = np.nanmean(np.linalg.norm(narrow_joints - truth, axis=2)[:, 1:])
    assert mpjpe < 0.9 * narrow_mpjpe, (mpjpe, narrow_mpjpe)


def _first_second(provisional: bool) -> tuple:
    """Return (width errors at frame 30, MPJPE over frames 0-60) of the side view, 0 px."""
    from jointed_motion_ros.solvers.robust import RobustSolver
    skeleton, truth, true_lengths, _, camera, pixels, confidences, depths = _seen(
        '06_08', 0.0, 5.9, 0.0)
    solver = RobustSolver(skeleton)
    if not provisional:
        tracker = solver._track.widths
        tracker.provisional = lambda lengths: np.zeros(len(tracker.groups))
    widths = [skeleton.part_names.index(name) for name in ('pelvis-r_hip', 'thorax-r_shoulder')]
    joints, lengths = _solved(solver, camera, pixels, confidences, depths, 60)
    error = np.abs(lengths[30, widths] - true_lengths[widths]) / true_lengths[widths]
    mpjpe = np.nanmean(np.linalg.norm(joints - truth[:60], axis=2)[:, 1:])
    return error, mpjpe


def test_the_live_widths_start_at_their_typical_ratio_to_the_limbs():
    """Provisional widths until the poses tell: the widths need not climb 1.2x a step."""
    error, mpjpe = _first_second(provisional=True)
    slow_error, slow_mpjpe = _first_second(provisional=False)
    assert np.mean(error) < 0.5 * np.mean(slow_error), (error, slow_error)
    assert np.all(error < 0.15), error
    assert mpjpe < 0.9 * slow_mpjpe, (mpjpe, slow_mpjpe)


def test_the_live_widths_never_move_on_bad_input():
    """Unplaced joints, unknown widths or a non-finite noise: no sample, nothing learned."""
    skeleton = load_skeleton('h36m17')
    torso = groups_of(skeleton, load_prior(skeleton).body)[0]
    tracker = torso_widths.WidthTracker(skeleton, torso, lambda poses: -np.arange(len(poses)))
    joints = np.zeros((skeleton.num_joints, 3))
    rays = np.tile([0.0, 0.0, 1.0], (skeleton.num_joints, 1))
    measured = np.full(skeleton.num_parts, 0.2)
    unknown = measured.copy()
    unknown[tracker.groups[0]] = 0.0
    broken = joints.copy()
    broken[3] = np.nan
    for _ in range(60):
        assert not tracker.observe(np.zeros_like(rays), rays, broken, measured, 0.01)
        assert not tracker.observe(np.zeros_like(rays), rays, joints, unknown, 0.01)
        assert not tracker.observe(np.zeros_like(rays), rays, joints, measured, np.nan)
    assert np.all(tracker.widths == 0.0) and tracker.weight == 0.0
    assert np.array_equal(tracker.apply(measured), measured)


def test_the_live_widths_sample_less_once_learned():
    """Every 3rd frame over a track's first 10 s, every 12th after: the cost stays small."""
    skeleton = load_skeleton('h36m17')
    torso = groups_of(skeleton, load_prior(skeleton).body)[0]
    calls = []
    tracker = torso_widths.WidthTracker(
        skeleton, torso, lambda poses: calls.append(len(poses)) or np.zeros(len(poses)))
    joints = np.zeros((skeleton.num_joints, 3))
    rays = np.tile([0.0, 0.0, 1.0], (skeleton.num_joints, 1))
    measured = np.full(skeleton.num_parts, 0.2)
    for _ in range(tracker.LEARNING):
        tracker.observe(np.zeros_like(rays), rays, joints, measured, 0.01)
    early = len(calls)
    for _ in range(tracker.LEARNING):
        tracker.observe(np.zeros_like(rays), rays, joints, measured, 0.01)
    assert early == tracker.LEARNING // tracker.EVERY
    assert len(calls) - early == tracker.LEARNING // tracker.EVERY_LATER
