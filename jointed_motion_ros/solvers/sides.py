"""
The side of every part over a stretch of frames: a smoother over the parts' mirror branches.

With the lengths known, each part's end joint lies at one of two points of its viewing ray
(the two reflections), so a frame's pose is one sign per part. Over a window of frames the
smoother picks the signs that best explain the whole stretch:

* **Groups.** The torso (the parts from the reference joint to both hips and both shoulders,
  which span the body frame) is decided first, then each limb chain hanging off it (upper and
  lower arm, thigh and shin, neck and head, ...), with its start joints already placed. A group
  of n parts has 2^n sign combinations per frame.
* **Per-frame evidence** of a combination: the learned pose prior (``pose_prior``) of the
  group's parts in the body frame; for the torso also each chain's best prior given that torso
  (knees bend forward, so the legs tell which way the body faces); and the rays that miss
  their part's sphere (a wrong start joint leaves its child's ray out of reach).
* **Motion.** A second-order Viterbi pass over the kept combinations (state = the previous
  and the current frame's) charges each joint's acceleration (robust, Cauchy), so a limb that
  swings through side-on crosses with constant velocity instead of bouncing back.

Everything is plain numpy over arrays of frames; the same code serves the whole-bag replay
and the lagged node (a window ending at the newest frame).
"""

from dataclasses import dataclass
import math
from typing import List, Optional, Sequence

from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.pose_prior import PosePrior
import numpy as np

MAX_GROUP = 5
"""Parts decided together at the most (2^5 combinations per frame)."""
KEEP = 8
"""Combinations per frame kept for the motion pass (best per-frame evidence first)."""
KEEP_TORSO = 16
"""Torso combinations per frame whose chains are weighed too (best torso evidence first)."""


@dataclass
class SideSettings:
    """Weights of the smoother's evidence (defaults fit people at a few metres, 30 fps)."""

    accel: float = 25.0          # typical joint acceleration (m/s^2) of the motion cost
    motion_weight: float = 1.0   # weight of the motion cost against the prior
    prior_weight: float = 1.0
    miss_weight: float = 1.0
    max_gap: float = 0.5         # s: a longer pause breaks the motion links


@dataclass
class Sequence3D:
    """Rays of a stretch of frames: the smoother's input (all arrays over frames first)."""

    origins: np.ndarray      # (T, J, 3), NaN rows = missing joints
    directions: np.ndarray   # (T, J, 3), z = 1
    reference: np.ndarray    # (T, 3) the reference joint's point
    stamps: np.ndarray       # (T,) seconds


def groups_of(skeleton: Skeleton, body: Sequence[Optional[int]]) -> List[List[int]]:
    """Return the part groups in decision order: torso, then chains of at most MAX_GROUP."""
    part_of_joint = np.asarray(skeleton.part_of_joint)
    torso: set = set()
    for joint in body:
        if joint is None:
            continue
        part = int(part_of_joint[joint])
        while part >= 0:
            torso.add(part)
            part = int(skeleton.parent_part[part])
    order = [int(p) for p in skeleton.topdown]
    groups = [[p for p in order if p in torso]] if torso else []
    rest = [p for p in order if p not in torso]
    done = set(torso)
    while rest:
        head = rest[0]
        chain = [p for p in rest if p == head or p in skeleton.below[head]]
        for first in range(0, len(chain), MAX_GROUP):
            groups.append(chain[first:first + MAX_GROUP])
        done.update(chain)
        rest = [p for p in rest if p not in done]
    return [group for group in groups if group]


class SideSmoother:
    """Choose every part's side over a stretch of frames (see the module docstring)."""

    def __init__(self, skeleton: Skeleton, prior: Optional[PosePrior],
                 settings: Optional[SideSettings] = None) -> None:
        """Plan the groups of ``skeleton``; ``prior`` may be None (motion and misses only)."""
        self.skeleton = skeleton
        self.prior = prior
        self.settings = settings or SideSettings()
        body = prior.body if prior is not None else []
        self.groups = groups_of(skeleton, body)
        self._start = np.asarray(skeleton.part_start, dtype=np.intp)
        self._end = np.asarray(skeleton.part_end, dtype=np.intp)
        self._children = [[c for c in range(skeleton.num_parts)
                           if int(skeleton.parent_part[c]) == part]
                          for part in range(skeleton.num_parts)]
        self._combos = [np.array([[1.0 if (c >> i) & 1 else -1.0 for i in range(len(g))]
                                  for c in range(2 ** len(g))]) for g in self.groups]

    def solve(self, seq: Sequence3D, lengths: np.ndarray, noise: float) -> np.ndarray:
        """Return (T, J, 3) joints with every part's side chosen; NaN where not placed."""
        num_frames = seq.origins.shape[0]
        joints = np.full((num_frames, self.skeleton.num_joints, 3), np.nan)
        joints[:, self.skeleton.reference] = seq.reference
        for index, group in enumerate(self.groups):
            combos = self._combos[index]
            placed = self._place(seq, joints, group, combos, lengths)  # (T, C, J, 3)
            unary = self._evidence(seq, placed, group, lengths, noise, index == 0 and
                                   self.prior is not None, joints)
            choice = self._viterbi(placed, group, unary, seq.stamps, noise, seq.reference)
            frames = np.arange(num_frames)
            ends = self._end[group]
            joints[:, ends] = placed[frames, choice][:, ends]
        return joints

    # ---------------------------------------------------------------------------- placing
    def _place(self, seq: Sequence3D, joints: np.ndarray, group: List[int],
               combos: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """Return (T, C, J, 3): ``joints`` with the group placed for every sign combination."""
        placed = np.repeat(joints[:, None], len(combos), axis=1)
        for column, part in enumerate(group):
            start, end = self._start[part], self._end[part]
            o = seq.origins[:, None, end]
            d = seq.directions[:, None, end]
            s = placed[:, :, start]
            placed[:, :, end] = _on_sphere(s, o, d, lengths[part], combos[None, :, column])
        return placed

    def _evidence(self, seq: Sequence3D, placed: np.ndarray, group: List[int],
                  lengths: np.ndarray, noise: float, torso: bool,
                  joints: np.ndarray) -> np.ndarray:
        """Return (T, C) per-frame costs: misses and prior (torso: with the chains' best)."""
        settings = self.settings
        cost = settings.miss_weight * self._miss_cost(seq, placed, group, lengths, noise)
        if self.prior is None:
            return cost
        density = self.prior.part_log_density(placed, group)  # (T, C, G)
        cost = np.nan_to_num(cost - settings.prior_weight * density.sum(axis=-1), nan=0.0)
        if torso and len(self.groups) > 1:
            # The chains' best given each torso: only for the torso's likeliest combinations.
            keep = min(KEEP_TORSO, cost.shape[1])
            kept = np.argsort(cost, axis=1, kind='stable')[:, :keep]
            frames = np.arange(cost.shape[0])[:, None]
            best = placed[frames, kept]
            extra = sum(self._chain_best(seq, best, self.groups[index], lengths, noise)
                        for index in range(1, len(self.groups)))
            total = np.full_like(cost, np.inf)
            total[frames, kept] = cost[frames, kept] + extra
            cost = total
        return cost

    def _chain_best(self, seq: Sequence3D, torso: np.ndarray, group: List[int],
                    lengths: np.ndarray, noise: float) -> np.ndarray:
        """Return (T, C) the chain's best prior and miss cost on each torso combination."""
        combos = self._combos[self.groups.index(group)]
        num_frames, num_torso = torso.shape[:2]
        flat = torso.reshape((num_frames * num_torso,) + torso.shape[2:])
        rep = Sequence3D(np.repeat(seq.origins, num_torso, axis=0),
                         np.repeat(seq.directions, num_torso, axis=0),
                         np.repeat(seq.reference, num_torso, axis=0),
                         np.repeat(seq.stamps, num_torso))
        placed = self._place(rep, flat, group, combos, lengths)  # (T*C, C2, J, 3)
        if not np.isfinite(placed[:, :, self._start[group[0]]]).any():
            return np.zeros((num_frames, num_torso))
        cost = self.settings.miss_weight * self._miss_cost(rep, placed, group, lengths, noise)
        density = self.prior.part_log_density(placed, group)
        cost -= self.settings.prior_weight * density.sum(axis=-1)
        best = np.nanmin(np.where(np.isfinite(cost), cost, np.inf), axis=1)
        best = np.where(np.isfinite(best), best, 0.0)
        return best.reshape(num_frames, num_torso)

    def _miss_cost(self, seq: Sequence3D, placed: np.ndarray, group: List[int],
                   lengths: np.ndarray, noise: float) -> np.ndarray:
        """Return (T, C): rays of the group's and its children's ends missing their spheres."""
        cost = np.zeros(placed.shape[:2])
        parts = set(group)
        for part in group:
            parts.update(self._children[part])
        for part in sorted(parts):
            start, end = self._start[part], self._end[part]
            s = placed[:, :, start]
            o = seq.origins[:, None, end]
            d = seq.directions[:, None, end]
            distance = _ray_distance(s, o, d)
            sigma = noise * math.sqrt(2.0) * np.maximum(s[..., 2], 0.1) + 0.01 * lengths[part]
            miss = np.maximum(distance - lengths[part], 0.0) / sigma
            cost += np.nan_to_num(0.5 * np.minimum(miss * miss, 9.0), nan=0.0)
        return cost

    # ----------------------------------------------------------------------------- motion
    def _motion_costs(self, points: np.ndarray, stamps: np.ndarray,
                      lateral: float) -> np.ndarray:
        """
        Return (T, K, K, K) robust acceleration costs of every triple of kept combinations.

        ``points`` (T, K, G, 3) are the group's end joints per kept combination; entry
        [t, i, j, k] charges combination i at t-2, j at t-1 and k at t (0 for t < 2, and
        across a pause longer than ``max_gap``).
        """
        settings = self.settings
        num_frames, keep = points.shape[:2]
        out = np.zeros((num_frames, keep, keep, keep))
        if num_frames < 3:
            return out
        dt1 = np.diff(stamps)[1:]
        dt0 = np.diff(stamps)[:-1]
        linked = (dt0 > 0.0) & (dt1 > 0.0) & (dt0 <= settings.max_gap) & \
            (dt1 <= settings.max_gap)
        dt0 = np.where(linked, dt0, 1.0)[:, None, None, None, None, None]
        dt1 = np.where(linked, dt1, 1.0)[:, None, None, None, None, None]
        now = points[2:, None, None, :]
        last = points[1:-1, None, :, None]
        before = points[:-2, :, None, None]
        acc = (now * dt0 - last * (dt0 + dt1) + before * dt1)  # = 2nd difference x dt0 dt1
        scale = settings.accel * dt0[..., 0] * dt1[..., 0]
        var = scale * scale + 6.0 * lateral * lateral
        energy = np.nan_to_num(np.sum(acc * acc, axis=-1) / var, nan=0.0)
        cost = settings.motion_weight * np.sum(np.log1p(0.5 * energy), axis=-1)
        out[2:] = np.where(linked[:, None, None, None], cost, 0.0)
        return out

    def _viterbi(self, placed: np.ndarray, group: List[int], unary: np.ndarray,
                 stamps: np.ndarray, noise: float, reference: np.ndarray) -> np.ndarray:
        """Return (T,) the combination per frame minimising evidence plus acceleration."""
        num_frames, num_combos = unary.shape
        keep = min(KEEP, num_combos)
        kept = np.argsort(unary, axis=1, kind='stable')[:, :keep]  # (T, K)
        frames = np.arange(num_frames)[:, None]
        ends = self._end[group]
        points = placed[frames, kept][:, :, ends]  # (T, K, G, 3)
        points = points - reference[:, None, None, :]  # relative to the reference joint
        costs = unary[frames, kept]
        settings = self.settings
        weight = settings.motion_weight
        if num_frames < 3 or weight <= 0.0:
            return kept[np.arange(num_frames), np.argmin(costs, axis=1)]
        lateral = noise * np.nanmedian(np.abs(reference[:, 2])) if noise > 0.0 else 0.0
        motion = self._motion_costs(points, stamps, lateral)  # (T, K, K, K)
        total = costs[0][:, None] + costs[1][None, :]          # (K, K): states (t-1, t)
        back = np.zeros((num_frames, keep, keep), dtype=np.intp)
        for t in range(2, num_frames):
            candidate = total[:, :, None] + motion[t]               # (i, j, k)
            back[t] = np.argmin(candidate, axis=0)                  # best i for (j, k)
            total = np.min(candidate, axis=0) + costs[t][None, :]
        path = np.zeros(num_frames, dtype=np.intp)
        j, k = np.unravel_index(int(np.argmin(total)), total.shape)
        path[-1], path[-2] = k, j
        for t in range(num_frames - 1, 1, -1):
            i = back[t, path[t - 1], path[t]]
            path[t - 2] = i
        return kept[np.arange(num_frames), path]


def _ray_distance(s: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Return the distance from points ``s`` to rays o + t d (broadcast, last axis 3)."""
    dd = np.sum(d * d, axis=-1)
    t_c = np.sum((s - o) * d, axis=-1) / dd
    gap = o + t_c[..., None] * d - s
    return np.sqrt(np.sum(gap * gap, axis=-1))


def _on_sphere(s: np.ndarray, o: np.ndarray, d: np.ndarray, length: float,
               sign: np.ndarray) -> np.ndarray:
    """Return the ray point o + t d at ``length`` from ``s`` on the side ``sign`` (+ = far)."""
    dd = np.sum(d * d, axis=-1)
    t_c = np.sum((s - o) * d, axis=-1) / dd
    gap = o + t_c[..., None] * d - s
    dist_sq = np.sum(gap * gap, axis=-1)
    h = np.sqrt(np.maximum(length * length - dist_sq, 0.0) / dd)
    return o + (t_c + sign * h)[..., None] * d
