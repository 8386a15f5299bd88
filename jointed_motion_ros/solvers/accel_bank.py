"""
Each joint's keypoint track at the acceleration its own motion makes likeliest, online.

A walker's pelvis and a dancer's wrist do not move alike: one acceleration for every joint
filters the torso too little and the hands too much. The whole-bag replay picks each joint's
acceleration from its whole track (``offline.likeliest_accel``). Live, ``AccelBank`` runs a
bank of shadow constant-velocity filters per joint, one per factor of ``FACTORS`` times the
solver's ``motion_accel``, fed the keypoints the joint's own filter takes (label swaps undone,
gated errors left out, heavy tails Huber-weighted). Each shadow's innovations are scored by
their Gaussian negative log-likelihood (capped, so one gross error does not decide it) with
an exponential memory of ``MEMORY`` seconds, and the joint is placed at the shadows' positions
weighed by those likelihoods. The joint's own filter (one acceleration) still gates, coasts
and judges label swaps, so those decisions are the same as without the bank.

On the training clips (CMU 01, 06, 07, live) the torso joints settle at 1/8-1/4, knees and
elbows at about 1/2, ankles and wrists at 1-2. MPJPE at 0 / 2 / 5 / 10 px: 45.1 / 74.5 /
130.3 / 179.4 mm with one acceleration for all, 45.9 / 70.1 / 122.6 / 167.2 mm with the bank.

Plain numpy over (joints, factors) arrays; constant memory; the state is plain lists.
"""

import math
from typing import Optional

import numpy as np

FACTORS = (0.125, 0.25, 0.5, 1.0, 2.0)
"""The accelerations a joint's filter may take, times ``motion_accel``."""
MEMORY = 2.0
"""Seconds over which a shadow filter's innovations count (exponential forgetting)."""
MIN_FRAMES = 5
"""Measurements a joint's shadows need before their scores choose (factor 1 until then)."""
HUBER_K = 3.0
"""Innovations beyond this many sigmas update a shadow as a noisier measurement (Huber)."""
SCORE_CAP = 9.0
"""Largest squared Mahalanobis innovation a frame adds to a score (a gross error, capped)."""


class AccelBank:
    """Shadow keypoint filters at several accelerations; each joint takes the likeliest."""

    def __init__(self, num_joints: int) -> None:
        """Prepare an empty bank for ``num_joints`` joints."""
        self.factors = np.array(FACTORS)
        self.factors_sq = self.factors * self.factors
        shape = (num_joints, len(FACTORS))
        self.mean = np.full(shape + (2,), np.nan)
        self.rate = np.zeros(shape + (2,))
        self.cov = np.zeros((3,) + shape)  # c00, c01, c11 (x and y share them)
        self.score = np.zeros(shape)
        self.count = np.zeros(num_joints)

    def reset(self) -> None:
        """Forget the shadow tracks and their scores."""
        self.mean[:] = np.nan
        self.rate[:] = 0.0
        self.cov[:] = 0.0
        self.score[:] = 0.0
        self.count[:] = 0.0

    def positions(self, fallback: np.ndarray) -> np.ndarray:
        """
        Return (J, 2) the shadows' positions weighed by their scores' likelihoods.

        ``fallback`` (the joint's own filter) where the shadows have too few frames yet, and
        NaN where it is NaN (a joint coasted out).
        """
        blended = np.einsum('jk,jkc->jc', self._weights(), self.mean)
        ready = (self.count >= MIN_FRAMES) & np.isfinite(fallback[:, 0])
        return np.where(ready[:, None], blended, fallback)

    def accel_factors(self) -> np.ndarray:
        """Return (J,) each joint's acceleration factor, its shadows' weighed (1 too early)."""
        mixed = np.sqrt(self._weights() @ self.factors_sq)
        return np.where(self.count >= MIN_FRAMES, mixed, 1.0)

    def _weights(self) -> np.ndarray:
        """Return (J, K) each joint's shadows' likelihoods over the memory, summing to 1."""
        weight = np.exp(np.minimum.reduce(self.score, axis=1, keepdims=True) - self.score)
        weight /= np.add.reduce(weight, axis=1, keepdims=True)
        return weight

    def step(self, raw_m: np.ndarray, valid: np.ndarray, variance: np.ndarray, dt: float,
             q: tuple, rate_var: float, restart: np.ndarray) -> None:
        """
        Run every shadow one step on the (J, 2) keypoints ``raw_m`` measured (``valid``).

        ``variance`` (J,) is each keypoint's measurement variance, ``q`` the unit process
        noise (q00, q01, q11) of ``dt``, ``rate_var`` a new track's velocity variance;
        ``restart`` (J,) marks the joints whose own filter starts afresh on this frame.
        """
        c00, c01, c11 = self.cov
        live = np.isfinite(self.mean[:, 0, 0])
        self.mean += dt * self.rate
        c00 += (2.0 * dt) * c01 + (dt * dt) * c11 + q[0] * self.factors_sq
        c01 += dt * c11 + q[1] * self.factors_sq
        c11 += q[2] * self.factors_sq
        joints = len(valid)  # count_nonzero: a reduction's .all() / .any() costs more
        if np.count_nonzero(valid) == joints and np.count_nonzero(live) == joints and \
                not np.count_nonzero(restart):  # the usual frame: every joint, no gathers
            _update(self.mean, self.rate, self.cov, self.score, self.count, raw_m, variance, dt)
            return
        fresh = valid & (restart | ~live)
        update = valid & ~fresh
        if np.count_nonzero(update):
            arrays = (self.mean[update], self.rate[update], self.cov[:, update],
                      self.score[update], self.count[update])
            _update(*arrays, raw_m[update], variance[update], dt)
            self.mean[update], self.rate[update], self.cov[:, update], self.score[update], \
                self.count[update] = arrays
        if np.count_nonzero(fresh):
            self.mean[fresh] = raw_m[fresh][:, None, :]
            self.rate[fresh] = 0.0
            c00[fresh] = variance[fresh][:, None]
            c01[fresh] = 0.0
            c11[fresh] = rate_var
            self.score[fresh] = 0.0
            self.count[fresh] = 0.0

    def to_state(self) -> dict:
        """Return the bank as plain lists (None for NaN)."""
        return {'mean': _rows(self.mean.reshape(len(self.count), -1)),
                'rate': _rows(self.rate.reshape(len(self.count), -1)),
                'cov': _rows(self.cov.transpose(1, 0, 2).reshape(len(self.count), -1)),
                'score': _rows(self.score), 'count': _rows(self.count[:, None])}

    def from_state(self, state: Optional[dict]) -> bool:
        """Restore ``to_state`` data; return False (the bank left fresh) if they do not fit."""
        num_joints, count = self.score.shape
        shapes = {'mean': 2 * count, 'rate': 2 * count, 'cov': 3 * count, 'score': count,
                  'count': 1}
        try:
            arrays = {key: np.array([[np.nan if v is None else float(v) for v in row]
                                     for row in state[key]], dtype=float)
                      for key in shapes}
        except (KeyError, TypeError, ValueError):
            self.reset()
            return False
        finite = ('rate', 'cov', 'score', 'count')
        if any(arrays[key].shape != (num_joints, width) for key, width in shapes.items()) or \
                not all(np.isfinite(arrays[key]).all() for key in finite):
            self.reset()
            return False
        self.mean = arrays['mean'].reshape(num_joints, count, 2)
        self.rate = arrays['rate'].reshape(num_joints, count, 2)
        self.cov = arrays['cov'].reshape(num_joints, 3, count).transpose(1, 0, 2).copy()
        self.score = arrays['score']
        self.count = np.maximum(arrays['count'][:, 0], 0.0)
        return True


def _update(mean: np.ndarray, rate: np.ndarray, cov: np.ndarray, score: np.ndarray,
            count: np.ndarray, measured: np.ndarray, variance: np.ndarray, dt: float) -> None:
    """Update (in place) shadows (J, K) with the (J, 2) keypoints ``measured``, (J,) variance."""
    c00, c01, c11 = cov
    total = c00 + variance[:, None]
    innovation = measured[:, None, :] - mean
    squares = np.square(innovation)
    chi2 = squares[..., 0] + squares[..., 1]  # the sum over x and y, without a reduction
    chi2 /= total
    nll = np.minimum(chi2, SCORE_CAP)
    nll *= 0.5
    nll += np.log(total)
    score *= math.exp(-dt / MEMORY)
    score += nll
    count += 1.0
    # Heavy tails, as the joint's own filter: beyond HUBER_K sigmas a noisier measurement.
    far = chi2 > HUBER_K * HUBER_K
    if np.count_nonzero(far):
        total = c00 + variance[:, None] * np.where(far, np.sqrt(chi2) / HUBER_K, 1.0)
    gain0 = c00 / total
    gain1 = c01 / total
    mean += gain0[..., None] * innovation
    rate += gain1[..., None] * innovation
    c11 -= gain1 * c01  # c11 first: of the old c01
    c01 -= gain0 * c01
    c00 -= gain0 * c00


def _rows(values: np.ndarray) -> list:
    """Return a 2-D array as lists of plain floats (None for NaN)."""
    return [[float(v) if math.isfinite(v) else None for v in row] for row in values.tolist()]
