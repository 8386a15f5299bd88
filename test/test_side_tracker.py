"""Behaviour of the robust solver's side tracking: joints on their rays, at their lengths."""

import math

from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.solvers.side_tracker import _peak_of, _with_episode_sample
from jointed_motion_ros.tools import synthetic
import numpy as np
import pytest

FPS = 30.0


def _frames(motion: str, noise_px: float, frames: int = 150, seed: int = 6):
    """Return (skeleton, truth, [(observation, directions)]) of a fixed h36m17 sequence."""
    skeleton = load_skeleton('h36m17')
    _, camera = synthetic.default_camera()
    truth = synthetic.make_motion(skeleton, np.array(synthetic.HUMAN_LENGTHS_H36M), frames,
                                  motion=motion, distance=4.0, seed=seed)
    pixels, conf, depths = synthetic.observe(camera, truth, noise_px=noise_px, seed=seed,
                                             reference=skeleton)
    out = []
    for t in range(frames):
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        out.append((FrameObservation(origins, directions, float(depths[t]), conf[t],
                                     int(round(t * 1e9 / FPS))), directions))
    return skeleton, truth, out


@pytest.mark.parametrize('motion', ['mixed', 'turn'])
def test_exact_keypoints_place_every_end_joint_at_its_length_on_its_ray(motion):
    """Exact keypoints: |end - start| = max(L, D) (D: the ray's distance), the end on its ray."""
    skeleton, _, frames = _frames(motion, 0.0)
    solver = RobustSolver(skeleton, ray_noise=0.0)
    checked = 0
    for obs, directions in frames:
        before = solver.lengths
        solution = solver.solve(obs)
        start = solution.joints[skeleton.part_start]
        end = solution.joints[skeleton.part_end]
        ray = directions[skeleton.part_end]
        closest = (np.einsum('pk,pk->p', start, ray) / np.einsum('pk,pk->p', ray, ray))
        distance = np.linalg.norm(closest[:, None] * ray - start, axis=1)
        placed = solution.placed & (before > 0.0)
        length = np.linalg.norm(end - start, axis=1)
        np.testing.assert_allclose(length[placed], np.maximum(before, distance)[placed],
                                   rtol=0.0, atol=1e-12)
        # perspective rays through the centre: a point on its ray is z * direction
        off_ray = end[placed, :2] - end[placed, 2:3] * ray[placed, :2]
        assert np.all(np.abs(off_ray) < 1e-12)
        checked += int(np.count_nonzero(placed))
    assert checked > 2000


def test_without_smoothing_every_joint_lies_on_its_measured_ray():
    """Smoothing off: the depth offsets move joints along their rays, never off them."""
    skeleton, _, frames = _frames('wave', 2.0)
    solver = RobustSolver(skeleton, smoothing=False)
    for obs, directions in frames:
        joints = solver.solve(obs).joints
        assert np.all(np.isfinite(joints))
        assert np.all(np.abs(joints[:, :2] - joints[:, 2:3] * directions[:, :2]) < 1e-12)
        assert joints[skeleton.reference, 2] == pytest.approx(obs.reference_depth, abs=1e-12)


def test_sides_are_right_on_a_noisy_turn():
    """At 2 px, out-of-plane parts are on the true side in most frames (chance is 50 %)."""
    skeleton, truth, frames = _frames('turn', 2.0, frames=180, seed=4)
    solver = RobustSolver(skeleton)
    solved = np.array([solver.solve(obs).joints for obs, _ in frames])
    start = truth[:, skeleton.part_start]
    end = truth[:, skeleton.part_end]
    part = (end - start) / np.linalg.norm(end - start, axis=2, keepdims=True)
    ray = end / np.linalg.norm(end, axis=2, keepdims=True)
    clear = np.abs(np.sum(part * ray, axis=2)) >= math.sin(math.radians(20.0))
    clear[:30] = False  # lengths still settling
    got = synthetic.true_reflections(skeleton, solved)
    want = synthetic.true_reflections(skeleton, truth)
    assert np.count_nonzero(clear) > 500
    assert np.mean(got[clear] == want[clear]) > 0.85


def test_the_peak_test_finds_a_parabola_s_peak_below_its_noisy_maximum():
    """The episode's least-squares parabola locates the peak; a short episode its maximum."""
    rng = np.random.default_rng(1)
    fit = [0.0] * 9
    times = np.linspace(0.0, 0.4, 13)
    samples = 0.40 - 2.0 * (times - 0.25) ** 2 + rng.normal(0.0, 0.001, times.size)
    for t, distance in zip(times, samples):
        fit = _with_episode_sample(fit, float(t), float(distance))
    peak, spread = _peak_of(fit, float(samples.max()), 0.4)
    assert abs(peak - 0.40) < 0.002 and 0.0 < spread < 0.003
    assert peak <= samples.max()
    short = _with_episode_sample([0.0] * 9, 0.0, 0.3)
    assert _peak_of(short, 0.31, 0.0) == (0.31, 0.0)


@pytest.mark.parametrize('smoothing', [False, True])
def test_a_missing_reference_joint_coasts_or_places_nothing(smoothing):
    """No reference ray: its filter coasts and the body is placed, else nothing is placed."""
    skeleton, _, frames = _frames('walk', 1.0, frames=40)
    solver = RobustSolver(skeleton, smoothing=smoothing)
    for obs, _ in frames[:39]:
        solver.solve(obs)
    before = solver.lengths
    obs = frames[39][0]
    origins = obs.origins.copy()
    origins[skeleton.reference] = np.nan
    solution = solver.solve(FrameObservation(origins, obs.directions, obs.reference_depth,
                                             obs.weights, obs.stamp_ns))
    if smoothing:
        assert np.all(np.isfinite(solution.joints)) and solution.placed.sum() >= 10
    else:
        assert np.all(np.isnan(solution.joints)) and not solution.placed.any()
        np.testing.assert_array_equal(solution.lengths, before)
