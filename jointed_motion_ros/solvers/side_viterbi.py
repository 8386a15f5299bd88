"""
The side smoother's motion pass: a second-order Viterbi over each frame's kept candidates.

The state of a frame is the pair (previous frame's candidate, this frame's); a transition
charges each joint's acceleration over the three frames (robust, Cauchy). Groups with the
same number of candidates per frame (the limb chains of one skeleton) share one pass over the
frames, and the acceleration costs are worked out BLOCK frames at a time as the pass needs
them (every triple of candidates of a long bag at once is hundreds of MB, and memory-bound).
"""

from typing import List, Sequence, Tuple

import numpy as np

BLOCK = 64
"""Frames whose acceleration costs are worked out together (8 candidates, 6 joints: 5 MB)."""

Group = Tuple[np.ndarray, np.ndarray, np.ndarray]
"""A group's (T, K, G, 3) candidate joints, (T, K, G) their variances, (T, K) evidence."""


def viterbi_paths(groups: Sequence[Group], stamps: np.ndarray, accel: float,
                  motion_weight: float, max_gap: float) -> List[np.ndarray]:
    """
    Return per group (T,) the candidate per frame minimising evidence plus acceleration.

    A group's points are its candidates' end joints (relative to the reference joint), the
    variances their position variances, the costs their per-frame evidence. ``accel``,
    ``motion_weight`` and ``max_gap`` are the ``SideSettings`` of the motion cost.
    """
    paths: List[np.ndarray] = [np.empty(0, dtype=np.intp)] * len(groups)
    by_keep: dict = {}
    for index, (points, _, costs) in enumerate(groups):
        if costs.shape[1] == 1:  # one candidate a frame (a tracker's own torso): no choice
            paths[index] = np.zeros(costs.shape[0], dtype=np.intp)
        elif costs.shape[0] < 3 or motion_weight <= 0.0 or points.shape[2] == 0:
            paths[index] = np.argmin(costs, axis=1)
        else:
            by_keep.setdefault(costs.shape[1], []).append(index)
    for indices in by_keep.values():
        chosen = _pass([groups[i] for i in indices], stamps, (accel, motion_weight, max_gap))
        for index, path in zip(indices, chosen):
            paths[index] = path
    return paths


def _pass(groups: Sequence[Group], stamps: np.ndarray, motion: tuple) -> np.ndarray:
    """Return (B, T) the best paths of B groups with the same K, in one pass over frames."""
    costs = np.stack([group[2] for group in groups])                # (B, T, K)
    count, num_frames, keep = costs.shape
    total = costs[:, 0, :, None] + costs[:, 1, None, :]             # (B, K, K): (t-1, t)
    back = np.zeros((count, num_frames, keep, keep), dtype=np.intp)
    # the groups' joints side by side (the costs are per joint until each group's sum)
    points = np.concatenate([group[0] for group in groups], axis=2)         # (T, K, G, 3)
    variances = np.concatenate([group[1] for group in groups], axis=2)      # (T, K, G)
    bounds = np.cumsum([0] + [group[0].shape[2] for group in groups]).tolist()
    for first in range(2, num_frames, BLOCK):
        last = min(first + BLOCK, num_frames)
        block = _motion_block(points[first - 2:last], variances[first - 2:last],
                              stamps[first - 2:last], bounds, *motion)  # (B, n, K, K, K)
        for t in range(first, last):
            candidate = total[:, :, :, None] + block[:, t - first]  # (B, i, j, k)
            back[:, t] = np.argmin(candidate, axis=1)               # best i for (j, k)
            total = np.min(candidate, axis=1) + costs[:, t, None, :]
    paths = np.zeros((count, num_frames), dtype=np.intp)
    flat = np.argmin(total.reshape(count, -1), axis=1)
    paths[:, -2], paths[:, -1] = flat // keep, flat % keep
    rows = np.arange(count)
    for t in range(num_frames - 1, 1, -1):
        paths[:, t - 2] = back[rows, t, paths[:, t - 1], paths[:, t]]
    return paths


def motion_costs(points: np.ndarray, variances: np.ndarray, stamps: np.ndarray,
                 accel: float, motion_weight: float, max_gap: float) -> np.ndarray:
    """
    Return (T - 2, K, K, K) robust acceleration costs of every triple of candidates.

    Entry [t - 2, i, j, k] charges candidate i at t-2, j at t-1 and k at t (0 across a pause
    longer than ``max_gap``); each joint's second difference is weighed by the motion it may
    have plus the noise of its three positions.
    """
    return _motion_block(points, variances, stamps, [0, points.shape[2]], accel,
                         motion_weight, max_gap)[0]


def _motion_block(points: np.ndarray, variances: np.ndarray, stamps: np.ndarray,
                  bounds: List[int], accel: float, motion_weight: float,
                  max_gap: float) -> np.ndarray:
    """
    Return (B, T - 2, K, K, K) ``motion_costs`` of B groups' joints side by side.

    ``points`` (T, K, G, 3) and ``variances`` (T, K, G) hold the groups' joints one after
    the other, group b's in columns ``bounds[b]:bounds[b + 1]``.
    """
    dt1 = np.diff(stamps)[1:]
    dt0 = np.diff(stamps)[:-1]
    linked = (dt0 > 0.0) & (dt1 > 0.0) & (dt0 <= max_gap) & (dt1 <= max_gap)
    dt0 = np.where(linked, dt0, 1.0)[:, None, None, None, None]
    dt1 = np.where(linked, dt1, 1.0)[:, None, None, None, None]
    # the second difference x dt0 dt1, one axis at a time (no (T, K, K, K, G, 3) array)
    square = None
    for axis in range(points.shape[-1]):
        now = points[2:, None, None, :, :, axis]
        last = points[1:-1, None, :, None, :, axis]
        before = points[:-2, :, None, None, :, axis]
        acc = now * dt0 - last * (dt0 + dt1) + before * dt1
        acc *= acc
        if square is None:
            square = acc
        else:
            square += acc
    # its variance from the three positions' noise
    noise = (variances[2:, None, None, :] * dt0 * dt0
             + variances[1:-1, None, :, None] * (dt0 + dt1) ** 2
             + variances[:-2, :, None, None] * dt1 * dt1)
    scale = accel * dt0 * dt1 * 0.5 * (dt0 + dt1)
    var = scale * scale + noise
    energy = nan_to_zero(square / var)
    energy *= 0.5
    np.log1p(energy, out=energy)
    cost = np.stack([motion_weight * sum_last(energy[..., first:last])
                     for first, last in zip(bounds[:-1], bounds[1:])])
    return np.where(linked[:, None, None, None], cost, 0.0)


def sum_last(values: np.ndarray) -> np.ndarray:
    """
    Return ``np.sum(values, axis=-1)``, for a short axis as its left-to-right adds.

    The same numbers (numpy adds fewer than 8 in order) at a fraction of the cost of a
    reduction over a 3-axis; the smoother's vector lengths and dot products use it too.
    """
    count = values.shape[-1]
    if count == 0 or count >= 8:  # numpy sums 8 and more pairwise
        return np.sum(values, axis=-1)
    if count == 1:
        return values[..., 0].copy()
    total = values[..., 0] + values[..., 1]
    for index in range(2, count):
        total += values[..., index]
    return total


def nan_to_zero(values: np.ndarray) -> np.ndarray:
    """
    Return ``np.nan_to_num(values, nan=0.0)`` of a float array: NaN 0, +-inf +-the largest.

    The same numbers at half the cost on the small arrays of a window (the lagged node).
    """
    out = np.where(values != values, 0.0, values)
    largest = np.finfo(out.dtype).max
    np.minimum(out, largest, out=out)
    np.maximum(out, -largest, out=out)
    return out
