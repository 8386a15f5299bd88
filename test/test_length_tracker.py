"""The robust solver's reported lengths, bounds and uncertainties (``length_tracker``)."""

from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.length_tracker import LengthTracker
from jointed_motion_ros.solvers.mirror_plan import MirrorPlan
from jointed_motion_ros.solvers.robust_lengths import LengthEstimator
from jointed_motion_ros.tools import synthetic
import numpy as np


def _tracker(exact: bool) -> LengthTracker:
    skeleton = load_skeleton('h36m17')
    plan = MirrorPlan(skeleton)
    return LengthTracker(plan, LengthEstimator(skeleton.num_parts), exact, plan.pairs, None)


def test_exact_lengths_are_the_largest_distances_and_a_rise_resets_the_parts_below():
    """Exact keypoints: the paper's bound; a longer part invalidates what was below it."""
    track = _tracker(exact=True)
    skeleton = track.plan.skeleton
    parts = np.arange(skeleton.num_parts)
    ones = np.ones(skeleton.num_joints)
    seen = np.ones(skeleton.num_parts, dtype=bool)
    rng = np.random.default_rng(0)
    largest = np.zeros(skeleton.num_parts)
    leaves = np.array([not skeleton.below[part] for part in parts])
    for _ in range(20):
        distances = rng.uniform(0.1, 0.4, skeleton.num_parts)
        distances[~leaves] = 0.5  # the parts above the leaves never rise again
        raised = track.update(seen, distances, np.full(skeleton.num_parts, 4.0), ones, 0.0)
        assert np.array_equal(raised[leaves], (distances > largest)[leaves])
        largest = np.maximum(largest, distances)
        np.testing.assert_array_equal(track.lengths[leaves], largest[leaves])
    top = int(skeleton.topdown[0])
    below = sorted(skeleton.below[top])
    assert below
    distances = largest.copy()
    distances[top] += 0.1
    seen = parts == top
    track.update(seen, distances, np.full(skeleton.num_parts, 4.0), ones, 0.0)
    assert track.lengths[top] == distances[top]
    assert np.all(track.lengths[below] == 0.0)
    np.testing.assert_array_equal(track.bounds, track.lengths)
    assert np.all(np.isnan(track.uncertainty[below])) and track.uncertainty[top] == 0.0


def test_noisy_distances_give_lengths_within_their_uncertainty_and_bounds_below():
    """Isotropic directions at 2 px: lengths near the truth, honest sigmas, bounds below."""
    track = _tracker(exact=False)
    skeleton = track.plan.skeleton
    truth = np.array(synthetic.HUMAN_LENGTHS_H36M)
    rng = np.random.default_rng(3)
    noise = 2.0 / 1000.0
    ones = np.ones(skeleton.num_joints)
    depth = np.full(skeleton.num_parts, 4.0)
    sigma = noise * np.sqrt(2.0) * 4.0
    assert np.all(track.unsettled() == 1.0)  # nothing seen: nothing settled
    for frame in range(400):
        track.unsettled_now = None  # a new frame, as RobustSolver.solve does
        seen = rng.random(skeleton.num_parts) < 0.95
        sines = np.sqrt(1.0 - rng.uniform(0.0, 1.0, skeleton.num_parts) ** 2)
        distances = np.abs(truth * sines + rng.normal(0.0, sigma, skeleton.num_parts))
        track.update(seen, distances, depth, ones, noise)
    error = np.abs(track.lengths - truth)
    assert np.mean(error / truth) < 0.03
    assert np.mean(error < 3.0 * track.uncertainty) > 0.9
    assert np.all(track.bounds <= track.lengths) and np.all(track.bounds > 0.5 * truth)
    track.unsettled_now = None
    assert np.mean(track.unsettled()) < 0.2  # the lengths have settled
