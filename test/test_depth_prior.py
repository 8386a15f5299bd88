"""The published depth offsets weighed against the pose prior (solvers.depth_prior)."""

import math

from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.depth_prior import (side_posterior_offset,
                                                    side_posterior_offsets)
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.tools import mocap
import numpy as np
from poses import solve_seen


def _numeric_posterior_mean(offset, sign, variance, prior_variance) -> float:
    """Return the mean of N(offset, variance) N(0, prior_variance) on a side, by quadrature."""
    spread = math.sqrt(min(variance, prior_variance))
    x = sign * np.linspace(0.0, abs(offset) + 12.0 * spread, 200_001)
    density = np.exp(-0.5 * (x - offset) ** 2 / variance - 0.5 * x * x / prior_variance)
    return float(np.trapezoid(x * density, x) / np.trapezoid(density, x))


def test_the_posterior_mean_is_that_of_the_truncated_product():
    """Against quadrature, on either side, an offset on the wrong side included."""
    cases = np.array([(0.10, 1.0, 0.01 ** 2, 0.05 ** 2), (0.02, 1.0, 0.04 ** 2, 0.03 ** 2),
                      (-0.15, -1.0, 0.08 ** 2, 0.02 ** 2), (1e-6, -1.0, 0.05 ** 2, 0.05 ** 2),
                      (-0.01, 1.0, 0.03 ** 2, 0.1 ** 2), (-0.3, 1.0, 0.01 ** 2, 0.05 ** 2),
                      (-0.06, 1.0, 0.01 ** 2, 0.05 ** 2)])
    values = side_posterior_offsets(*cases.T)
    for value, (offset, sign, variance, prior_variance) in zip(values, cases):
        assert value * sign > 0.0  # the tracker's side, always
        expected = _numeric_posterior_mean(offset, sign, variance, prior_variance)
        assert abs(value - expected) < 1e-6, (offset, sign, value, expected)
        # the live path's float form: the same
        assert abs(side_posterior_offset(offset, sign, variance, prior_variance) - value) < 1e-12


def test_a_sure_offset_or_a_missing_prior_stays_as_it_is():
    """A filter far surer than the prior keeps its offset; no prior (NaN, 0) changes nothing."""
    offsets = np.full(4, 0.12)
    signs = np.ones(4)
    values = side_posterior_offsets(offsets, signs, np.array([1e-6, 0.01, 0.01, math.nan]),
                                    np.array([0.05, math.nan, 0.0, 0.05]))
    assert abs(values[0] - 0.12) < 1e-4
    np.testing.assert_array_equal(values[1:], offsets[1:])
    for variance, prior_variance in ((0.01, math.nan), (0.01, 0.0), (math.nan, 0.05)):
        assert side_posterior_offset(0.12, 1.0, variance, prior_variance) == 0.12


def _solve(truth: np.ndarray, depth_prior: bool) -> tuple:
    """Return the robust solver (after) and its joints of ``truth`` seen at 5 px."""
    solver = RobustSolver(load_skeleton('h36m17'), depth_prior=depth_prior)
    return solver, solve_seen(solver, truth, 5.0, 6)


def _truth(index: int, frames: int = 240) -> np.ndarray:
    skeleton = load_skeleton('h36m17')
    clip = mocap.load_clips(split='benchmark')[index]
    return mocap.in_view(clip.positions[:frames], skeleton, 1.0, distance=4.5)


def test_only_the_published_depths_move():
    """Lengths, sides and state are the same with the prior on; the joints stay on their rays."""
    truth = _truth(4, 150)
    with_prior, published = _solve(truth, True)
    without, filtered = _solve(truth, False)
    np.testing.assert_array_equal(with_prior.lengths, without.lengths)
    assert with_prior.to_state() == without.to_state()
    seen = np.isfinite(published[:, :, 2])
    np.testing.assert_array_equal(seen, np.isfinite(filtered[:, :, 2]))
    image = published[seen][:, :2] / published[seen][:, 2:]
    np.testing.assert_allclose(image, filtered[seen][:, :2] / filtered[seen][:, 2:], atol=1e-9)
    assert np.abs(published[seen][:, 2] - filtered[seen][:, 2]).max() > 0.01


def test_real_motion_at_5_px_is_placed_closer_in_depth():
    """Four benchmark clips (walk, jump, two more) at 5 px: MPJPE 0.75-0.99 of without."""
    ratios = []
    for index in (0, 4, 8, 12):
        truth = _truth(index)
        errors = [np.nanmean(np.linalg.norm(_solve(truth, prior)[1] - truth, axis=2)[30:])
                  for prior in (True, False)]
        ratios.append(errors[0] / errors[1])
    assert np.mean(ratios) < 0.92, ratios
