"""
The robust solver's reported lengths: the estimator fed, bounds, uncertainty, settling.

Each frame the raw ray distances of the parts whose two joints were seen go to the
``robust_lengths.LengthEstimator`` (exact keypoints: the largest distance seen, the paper's
bound). Around it this keeps what the solver reports and what its side tracking weighs by:
the lower bounds (the largest distance less three noise sigmas, never above the estimate), an
honest one-sigma uncertainty (the statistics plus model error), and how fast each length
still moves (``unsettled``); parts whose ancestors still settle forget old evidence.
"""

from typing import Optional

from jointed_motion_ros.solvers.arrays import nan_to_num
from jointed_motion_ros.solvers.mirror_plan import MirrorPlan
from jointed_motion_ros.solvers.robust_lengths import LengthEstimator
from jointed_motion_ros.solvers.torso_widths import WidthTracker
import numpy as np


class LengthTracker:
    """Lengths, lower bounds and uncertainties of one skeleton's parts, frame by frame."""

    def __init__(self, plan: MirrorPlan, estimator: LengthEstimator, exact: bool,
                 pairs: tuple, prior: Optional[np.ndarray]) -> None:
        """Track ``plan``'s parts; ``pairs`` are pooled, ``prior`` (or None) proportions."""
        num_parts = plan.skeleton.num_parts
        self.plan = plan
        self.estimator = estimator
        self.exact = bool(exact)
        self.pairs = pairs
        self.prior = prior
        self.bounds = np.zeros(num_parts)
        self.exact_lengths = np.zeros(num_parts)
        self.lengths = np.zeros(num_parts)
        self.uncertainty = np.full(num_parts, np.nan)
        self.uncertainty_stat = np.full(num_parts, np.nan)
        self.length_rate = np.ones(num_parts)
        self.sigma_mean = np.zeros(num_parts)
        self.unsettled_now: Optional[np.ndarray] = None
        self.measured = np.zeros(num_parts)
        """The estimator's lengths, before ``widths`` widens what a side view hid."""
        self.widths: Optional[WidthTracker] = None

    def reset(self) -> None:
        """Forget all learned lengths and bounds."""
        self.estimator.reset()
        self.bounds[:] = 0.0
        self.exact_lengths[:] = 0.0
        self.lengths[:] = 0.0
        self.uncertainty[:] = np.nan
        self.uncertainty_stat[:] = np.nan
        self.length_rate[:] = 1.0
        self.sigma_mean[:] = 0.0
        self.measured = np.zeros(self.plan.skeleton.num_parts)
        if self.widths is not None:
            self.widths.reset()

    def unsettled(self) -> np.ndarray:
        """Return (P,) in [0, 1]: 1 where a length still moves fast against its uncertainty."""
        if self.unsettled_now is not None:
            return self.unsettled_now  # this frame's, the lengths have not changed since
        lengths = self.lengths
        positive = (lengths > 0.0).all()
        if positive:
            relative = nan_to_num(self.uncertainty / lengths, 1.0)
        else:
            with np.errstate(invalid='ignore', divide='ignore'):
                relative = np.nan_to_num(self.uncertainty / lengths, nan=1.0)
        limit = np.multiply(relative, 0.1)
        np.maximum(limit, 0.01, out=limit)
        value = np.divide(self.length_rate, limit, out=limit)
        value -= 1.0
        # As np.clip to [0, 1] (value is never -0: x - 1 rounds an exact 0 to +0).
        np.maximum(value, 0.0, out=value)
        np.minimum(value, 1.0, out=value)
        if not positive:
            value[self.lengths <= 0.0] = 1.0
        self.unsettled_now = value
        return value

    def update(self, seen: np.ndarray, raw_distances: np.ndarray, start_depth: np.ndarray,
               weights: np.ndarray, noise: float) -> np.ndarray:
        """Feed this frame's distances to the estimator; return the parts whose bound rose."""
        num_parts = self.plan.skeleton.num_parts
        parts = seen.nonzero()[0]
        if parts.size == 0:
            return np.zeros(num_parts, dtype=bool)
        every = parts.size == num_parts  # every part seen: no gathers and scatters
        distance = raw_distances[parts]
        depth = np.maximum(start_depth if every else start_depth[parts], 0.1)
        w_s = weights[self.plan.start if every else self.plan.start[parts]]
        w_e = weights[self.plan.end if every else self.plan.end[parts]]
        # The per-axis noise (m) of a start-to-ray offset from both joints' noise.
        depth_sq = depth ** 2
        sigma = depth_sq / w_s
        sigma += depth_sq / w_e
        np.sqrt(sigma, out=sigma)
        sigma *= noise
        if self.exact:
            return self._update_exact(parts, distance, np.zeros(num_parts, dtype=bool))
        # Parts whose ancestors are still settling forget old evidence (measured from a start
        # joint that has since moved): a bounded, exponentially weighted history.
        unsettled = self.unsettled()
        settled = unsettled <= 0.0
        if not settled.all():
            forget = np.maximum.reduce(np.where(self.plan.ancestor_matrix, unsettled, 0.0),
                                       axis=1)
            if (forget > 0.0).any():
                self.estimator.discount(np.arange(num_parts), 1.0 - 0.05 * forget)
        changed = self.estimator.update(parts, distance, np.maximum(sigma, 1e-6),
                                        settled=settled)
        bound = np.multiply(sigma, 3.0)
        np.subtract(distance, bound, out=bound)
        np.maximum(bound, 0.0, out=bound)
        if every:
            raised = bound > self.bounds
            np.copyto(self.bounds, bound, where=raised)
            sigma -= self.sigma_mean
            sigma *= 0.05
            self.sigma_mean += sigma
        else:
            raised = np.zeros(num_parts, dtype=bool)
            rise = bound > self.bounds[parts]
            raised[parts[rise]] = True
            self.bounds[parts[rise]] = bound[rise]
            self.sigma_mean[parts] += 0.05 * (sigma - self.sigma_mean[parts])
        if not changed:  # settled lengths held for a batch: the estimates stand
            self.length_rate *= 0.9
            self.bounds = np.minimum(self.bounds, np.where(self.lengths > 0, self.lengths,
                                                           np.inf))
            return raised
        self._estimate()
        return raised

    def _update_exact(self, parts: np.ndarray, distance: np.ndarray,
                      raised: np.ndarray) -> np.ndarray:
        """Exact keypoints: each length is the largest distance seen (the paper's bound)."""
        below_of = self.plan.skeleton.below
        for part, value in zip(parts, distance):
            if value > self.exact_lengths[part] * (1.0 + 1e-12):
                self.exact_lengths[part] = value
                raised[part] = True
                for below in below_of[part]:
                    self.exact_lengths[below] = 0.0
        self.lengths = self.exact_lengths.copy()
        self.bounds = self.exact_lengths.copy()
        self.uncertainty = np.where(self.lengths > 0.0, 0.0, np.nan)
        return raised

    def _estimate(self) -> None:
        """Take the estimator's lengths; update their rate of change and uncertainty."""
        measured, uncertainty = self.estimator.estimate(self.pairs, prior=self.prior)
        self.measured = measured
        lengths = measured if self.widths is None else self.widths.apply(measured)
        change = np.abs(lengths - self.lengths) / np.maximum(lengths, 1e-9)
        self.length_rate += 0.1 * (nan_to_num(change, 0.0) - self.length_rate)
        self.lengths = lengths
        self.uncertainty_stat = uncertainty
        # Honest one sigma: the statistics, plus model error (the sine prior, the start
        # joint's depth) that grows with the noise: 1 % and half a measurement sigma.
        self.uncertainty = np.where(np.isfinite(uncertainty),
                                    np.sqrt(uncertainty ** 2 + (0.01 * lengths) ** 2
                                            + (0.5 * self.sigma_mean) ** 2),
                                    np.nan)
        self.bounds = np.minimum(self.bounds, np.where(lengths > 0, lengths, np.inf))

    def rewiden(self) -> None:
        """Take the widths' new values: the lengths are the measured ones widened again."""
        self.lengths = self.widths.apply(self.measured)
        self.unsettled_now = None
