"""
The published depth of each part: its filtered offset weighed against the pose prior.

A part's depth offset (its end joint along its ray from the ray's closest point to the start
joint, ``side_tracker``) is measured as ``sqrt(L^2 - D^2)``: steep near the image plane, so a
part lying nearly in it (a spine, a neck, a hanging forearm) gets offsets far larger than
the noise of its keypoints (``D`` 2-3 cm off at 5 px and 4 m on a 12 cm spine spreads the
offset over +-8 cm), and too large on average (the live spine's by 47 mm at 5 px on the
training clips). How far people's parts reach out of the image plane is what the learned
pose prior knows: the second moment of a part's direction in the body frame, turned by the
frame the pose spans into the camera's, gives the spread of its depth component
(``PosePrior.depth_spread``; the camera's pitch and the person's heading enter through it).

Each part's published offset is the mean of the posterior of the filtered estimate (Gaussian,
its variance) and that zero-mean prior (Gaussian, the spread times ``SCALE`` squared), on the
side the tracker or smoother chose (a truncated normal: the side is their decision, never
changed here). The filters, lengths, sides and state are untouched: only the joints
published move, each end on its ray from its published start (``published_joints``; the
look-ahead and the whole bag weigh their smoothed offsets the same way,
``offline.smooth_offsets``).
"""

import math
from typing import List, Optional

from jointed_motion_ros.solvers.arrays import float_rows
import numpy as np

SCALE = 0.5
"""The prior's standard deviation over the pose prior's own spread. Training clips (CMU 01,
06, 07), live, MPJPE at 0 / 2 / 5 / 10 px: without 45.9 / 70.1 / 122.6 / 167.2 mm; 0.35:
45.9 / 64.9 / 105.9 / 144.2; 0.5: 45.3 / 63.7 / 107.8 / 150.2; 0.7: 45.4 / 64.6 / 111.6 /
157.3 (shrinking without the side's truncation, at 0.5: 46.1 / 65.3 / 107.9 / 147.5). At
0.5 the look-ahead (lag 5) 42.6 / 59.4 / 104.9 / 138.1 -> 43.0 / 56.2 / 91.7 / 120.5, the
whole bag 26.0 / 37.9 / 57.8 / 76.6 -> 26.2 / 37.0 / 52.3 / 70.3."""
MILLS_ASYMPTOTIC = 8.0
"""Beyond this the inverse Mills ratio phi(a) / Q(a) is its series ``a + 1/a - 2/a^3``
(relative error below 1e-4 there; Q underflows far out)."""
_SQRT2 = math.sqrt(2.0)
_SQRT_2PI = math.sqrt(2.0 * math.pi)


def side_posterior_offset(offset: float, sign: float, variance: float,
                          prior_variance: float) -> float:
    """
    Return the posterior mean of a depth offset on its side ``sign`` (+1 or -1).

    ``offset``/``variance``: the filtered estimate; ``prior_variance``: the zero-mean
    prior's. The posterior N(m, s^2) truncated to the side has the mean
    ``m + sign * s * phi(a) / Q(a)``, ``a = -sign * m / s``. Where a variance is not a
    positive number, the offset stays as it is. Plain floats: the live path calls it per part.
    """
    if not (variance > 0.0 and prior_variance > 0.0 and math.isfinite(offset)
            and math.isfinite(variance) and math.isfinite(prior_variance)):
        return offset
    weight = prior_variance / (prior_variance + variance)
    mean = offset * weight
    spread = math.sqrt(variance * weight)
    alpha = -sign * mean / spread
    if alpha < MILLS_ASYMPTOTIC:
        mills = math.exp(-0.5 * alpha * alpha) / (_SQRT_2PI * 0.5 * math.erfc(alpha / _SQRT2))
    else:
        mills = alpha + 1.0 / alpha - 2.0 / alpha ** 3
    return mean + sign * spread * mills


_POSTERIOR = np.frompyfunc(side_posterior_offset, 4, 1)


def side_posterior_offsets(offsets: np.ndarray, signs: np.ndarray, variances: np.ndarray,
                           prior_variances: np.ndarray) -> np.ndarray:
    """Return ``side_posterior_offset`` of arrays of one shape (the smoothed offsets)."""
    with np.errstate(invalid='ignore'):  # a NaN offset (a part not placed) stays NaN
        return _POSTERIOR(offsets, signs, variances, prior_variances).astype(float)


def prior_variances(spread: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Return the depth offsets' prior variances: ``SCALE^2 * spread * L^2`` (m^2)."""
    return (SCALE * SCALE) * spread * np.square(lengths)


def published_joints(topdown: List[tuple], joints: np.ndarray, origins: list,
                     directions: list, offsets: list, signs: list, variances: list,
                     prior: list, moved: Optional[list] = None) -> np.ndarray:
    """
    Return (J, 3) ``joints`` placed again top-down, each end at its posterior offset.

    ``topdown``: (part, start, end) in tree order; ``joints`` the filters' placement (NaN:
    not placed, and then not placed here either); ``origins``/``directions`` the rays
    (lists of 3 floats; any direction length); per part (lists): ``offsets`` and ``variances``
    the depth filters' (the end along its ray from the ray's closest point to the start),
    ``signs`` the chosen sides, ``prior`` the prior variances (``prior_variances``). Each
    end goes to its ``side_posterior_offset`` from its published start. ``moved`` (per
    part, booleans): only those parts' ends move (the others stay as placed); None: all.
    """
    out = joints.tolist()  # an end is still as placed when its part comes (one part each)
    for part, start, end in topdown:
        s = out[start]
        kept = moved is not None and not moved[part]
        if out[end][0] != out[end][0] or s[0] != s[0] or kept:
            continue  # not placed (NaN), below an unplaced joint, or left as placed
        o0, o1, o2 = origins[end]
        d0, d1, d2 = directions[end]
        t_e = ((s[0] - o0) * d0 + (s[1] - o1) * d1 + (s[2] - o2) * d2) / (
            d0 * d0 + d1 * d1 + d2 * d2)
        t_e += side_posterior_offset(offsets[part], signs[part], variances[part], prior[part])
        out[end] = [o0 + t_e * d0, o1 + t_e * d1, o2 + t_e * d2]
    return float_rows(out, 3)
