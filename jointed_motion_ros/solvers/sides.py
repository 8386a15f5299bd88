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

With ``SideSettings.soft_tangent`` (the whole-bag replay) an end joint is placed at its
expected offset along the ray given the rays' noise, not at the exact sphere: where the ray
passes near or just beyond the sphere (noise, or a length estimated short) the two sides stay
apart instead of meeting at the ray's closest point.

Everything is plain numpy over arrays of frames; the same code serves the whole-bag replay
and the lagged node (a window ending at the newest frame).
"""

from dataclasses import dataclass
import math
from typing import Callable, List, Optional, Sequence

from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.pose_prior import body_frames, PosePrior
from jointed_motion_ros.solvers.robust_anatomy import HumanLimits
from jointed_motion_ros.solvers.side_viterbi import Group, nan_to_zero, sum_last, viterbi_paths
import numpy as np

MAX_GROUP = 5
"""Parts decided together at the most (2^5 combinations per frame)."""
KEEP = 8
"""Combinations per frame kept for the motion pass (best per-frame evidence first)."""
CHUNK = 1024
"""Frames whose candidates are worked out together (64 torso combinations each: ~27 MB)."""
KEEP_TORSO = 8
"""Torso combinations kept per frame, their chains weighed on each (best evidence first)."""
TORSO_HINT_COST = 2.0
"""Nats per torso part on the other side than a tracker's (``candidates``' torso_signs)."""
PRIOR_ROWS = 512
"""Hypotheses per part the prior weighs in one call: its matrix product stays one thread."""
LIMITS_ROWS = 4096
"""Torso hypotheses the human joint limits weigh in one call (64 frames' combinations)."""
_COMBOS: dict = {}
"""The sign combinations by group size (``SideSmoother._combos``)."""


@dataclass
class SideSettings:
    """Weights of the smoother's evidence (defaults fit people at a few metres, 30 fps)."""

    accel: float = 25.0          # typical joint acceleration (m/s^2) of the motion cost
    motion_weight: float = 1.0   # weight of the motion cost against the prior
    prior_weight: float = 1.0
    miss_weight: float = 1.0
    limits_weight: float = 1.0   # the human joint limits' torso rules (robust_anatomy)
    max_gap: float = 0.5         # s: a longer pause breaks the motion links
    soft_tangent: bool = False   # place ends allowing for the rays' noise (``on_sphere``)


@dataclass
class Sequence3D:
    """Rays of a stretch of frames: the smoother's input (all arrays over frames first)."""

    origins: np.ndarray      # (T, J, 3), NaN rows = missing joints
    directions: np.ndarray   # (T, J, 3), z = 1
    reference: np.ndarray    # (T, 3) the reference joint's point
    stamps: np.ndarray       # (T,) seconds


def groups_of(skeleton: Skeleton, body: Sequence[Optional[int]]) -> tuple:
    """
    Return ``(torso, chains, tails)``: the part groups in decision order.

    ``torso`` holds the parts on the paths from the reference joint to the ``body`` joints
    (empty without them), ``chains`` the subtrees hanging off it, each cut to its first
    MAX_GROUP parts (top-down), and ``tails`` the rest of longer subtrees, MAX_GROUP at a time.
    """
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
    rest = [p for p in order if p not in torso]
    chains: List[List[int]] = []
    tails: List[List[int]] = []
    done = set(torso)
    while rest:
        head = rest[0]
        chain = [p for p in rest if p == head or p in skeleton.below[head]]
        chains.append(chain[:MAX_GROUP])
        tails.extend(chain[first:first + MAX_GROUP]
                     for first in range(MAX_GROUP, len(chain), MAX_GROUP))
        done.update(chain)
        rest = [p for p in rest if p not in done]
    return [p for p in order if p in torso], chains, tails


@dataclass
class Candidates:
    """
    Every frame's kept pose candidates and their evidence (arrays over frames first).

    ``torso_joints`` (T, Kt, J, 3): the joints with the torso placed (and the reference) for
    each kept torso combination; ``torso_cost`` (T, Kt) its evidence, chains' best included;
    per chain, ``chain_points`` (T, Kt, Kc, G, 3) its end joints for its kept combinations
    on each torso candidate and ``chain_cost`` (T, Kt, Kc); ``torso_var`` (T, Kt, J) and
    ``chain_var`` (T, Kt, Kc, G) the positions' noise variances. Frames concatenate
    (``join``).
    """

    torso_joints: np.ndarray
    torso_cost: np.ndarray
    torso_var: np.ndarray
    chain_points: List[np.ndarray]
    chain_cost: List[np.ndarray]
    chain_var: List[np.ndarray]
    stamps: np.ndarray
    reference: np.ndarray

    def __len__(self) -> int:
        """Return the number of frames."""
        return len(self.stamps)

    @staticmethod
    def join(parts: Sequence['Candidates']) -> 'Candidates':
        """Return the candidates of consecutive stretches as one."""
        def cat(name: str) -> np.ndarray:
            return np.concatenate([getattr(p, name) for p in parts], axis=0)

        def cat_chains(name: str) -> List[np.ndarray]:
            return [np.concatenate([getattr(p, name)[i] for p in parts], axis=0)
                    for i in range(len(getattr(parts[0], name)))]
        return Candidates(cat('torso_joints'), cat('torso_cost'), cat('torso_var'),
                          cat_chains('chain_points'), cat_chains('chain_cost'),
                          cat_chains('chain_var'), cat('stamps'), cat('reference'))


class SideSmoother:
    """Choose every part's side over a stretch of frames (see the module docstring)."""

    def __init__(self, skeleton: Skeleton, prior: Optional[PosePrior],
                 settings: Optional[SideSettings] = None) -> None:
        """Plan the groups of ``skeleton``; ``prior`` may be None (motion and misses only)."""
        self.skeleton = skeleton
        self.prior = prior
        self.settings = settings or SideSettings()
        body = prior.body if prior is not None else []
        self.torso, self.chains, self.tails = groups_of(skeleton, body)
        self._start = np.asarray(skeleton.part_start, dtype=np.intp)
        self._end = np.asarray(skeleton.part_end, dtype=np.intp)
        limits = HumanLimits(tuple(skeleton.joint_names))
        self._limits = limits if limits.enabled and self.settings.limits_weight > 0.0 else None
        self._distinct_cache: dict = {}
        self._batches = self._chain_batches()
        self._children = [[c for c in range(skeleton.num_parts)
                           if int(skeleton.parent_part[c]) == part]
                          for part in range(skeleton.num_parts)]

    @staticmethod
    def _combos(size: int) -> np.ndarray:
        """Return (2^size, size) the sign combinations of ``size`` parts (shared: read only)."""
        combos = _COMBOS.get(size)
        if combos is None:
            combos = _COMBOS[size] = np.array([[1.0 if (c >> i) & 1 else -1.0
                                                for i in range(size)]
                                               for c in range(2 ** size)])
            combos.flags.writeable = False
        return combos

    def solve(self, seq: Sequence3D, lengths: np.ndarray, noise: float) -> np.ndarray:
        """
        Return (T, J, 3) joints with every part's side chosen; NaN where not placed.

        The candidates (each frame's own) are worked out CHUNK frames at a time, so a long
        bag never holds every torso combination of every frame at once.
        """
        parts = []
        for first in range(0, len(seq.stamps), CHUNK):
            cut = slice(first, first + CHUNK)
            piece = Sequence3D(seq.origins[cut], seq.directions[cut], seq.reference[cut],
                               seq.stamps[cut])
            parts.append(self.candidates(piece, lengths, noise))
        return self.decode(Candidates.join(parts), seq, lengths, noise)

    # ------------------------------------------------------------------------- candidates
    def candidates(self, seq: Sequence3D, lengths: np.ndarray, noise: float,
                   torso_signs: Optional[np.ndarray] = None) -> Candidates:
        """
        Return every frame's kept candidates and evidence (see ``Candidates``).

        ``torso_signs`` (T, len(torso)), if given, are a tracker's sides of the torso parts
        (``signs_of``; 0: none): each torso part on the other side costs TORSO_HINT_COST, so
        the tracker's memory of the body weighs beside the frames' own evidence.
        """
        # one floating-point error state for the whole (NaN rows of unseen joints, zero
        # lengths): the helpers below do not set their own
        with np.errstate(invalid='ignore', divide='ignore'):
            return self._candidates(seq, lengths, noise, torso_signs)

    def signs_of(self, seq: Sequence3D, joints: np.ndarray) -> np.ndarray:
        """Return (T, len(torso)) the sides (+1 far, -1 near, 0 unplaced) of (T, J, 3) joints."""
        start, end = self._start[self.torso], self._end[self.torso]
        with np.errstate(invalid='ignore', divide='ignore'):
            gap = side_gaps(joints[:, start], joints[:, end], seq.origins[:, end],
                            seq.directions[:, end])
        return np.sign(np.where(np.isfinite(gap), gap, 0.0))

    def _candidates(self, seq: Sequence3D, lengths: np.ndarray, noise: float,
                    torso_signs: Optional[np.ndarray]) -> Candidates:
        """Return ``candidates`` (with the floating-point errors ignored)."""
        num_frames = seq.origins.shape[0]
        base = np.full((num_frames, 1, self.skeleton.num_joints, 3), np.nan)
        base[:, 0, self.skeleton.reference] = seq.reference
        if self.torso:
            torso_joints, torso_cost = self._torso_candidates(seq, base[:, 0], lengths, noise,
                                                              torso_signs)
        else:
            torso_joints, torso_cost = base, np.zeros((num_frames, 1))
        torso_var = self._torso_var(torso_joints, lengths, noise)
        frames = None
        if self.prior is not None and self.chains:
            frames = body_frames(torso_joints, self.prior.body)         # (T, Kt, 3, 3)
        chains = self._chains_kept(seq, torso_joints, frames, torso_var, lengths, noise)
        for _, chain_cost, _ in chains:  # in chain order (the sums' order)
            torso_cost = torso_cost + np.where(np.isfinite(chain_cost[..., 0]),
                                               chain_cost[..., 0], 0.0)
        points, costs, variances = ([chain[i] for chain in chains] for i in range(3))
        return Candidates(torso_joints, torso_cost, torso_var, points, costs, variances,
                          np.asarray(seq.stamps), np.asarray(seq.reference))

    def _torso_candidates(self, seq: Sequence3D, base: np.ndarray, lengths: np.ndarray,
                          noise: float, torso_signs: Optional[np.ndarray] = None) -> tuple:
        """
        Return the kept torso joints (T, Kt, J, 3) and their costs.

        The evidence of every combination: the rays that miss their spheres, the prior and the
        torso's rules (hips apart, shoulders level...), and the sides a tracker gave if any.
        """
        combos = self._combos(len(self.torso))
        placed = self._place(seq, base, self.torso, combos, lengths, noise)  # (T, C, J, 3)
        settings = self.settings
        cost = settings.miss_weight * self._miss_cost(seq, placed, self.torso, lengths, noise)
        if torso_signs is not None:
            cost = cost + TORSO_HINT_COST * np.add.reduce(
                combos[None] * torso_signs[:, None, :] < 0.0, axis=-1)
        if self.prior is not None:
            cost = cost - settings.prior_weight * _in_pieces(
                self.prior.part_log_density, (placed,), self.torso).sum(axis=-1)
        cost = nan_to_zero(cost)
        if self._limits is not None:
            flat = placed.reshape((-1,) + placed.shape[-2:])
            step = LIMITS_ROWS  # rows are independent; pieces stay in cache
            rules = [self._limits.cost(flat[row:row + step])
                     for row in range(0, len(flat), step)]
            cost = cost + settings.limits_weight * nan_to_zero(
                np.concatenate(rules)).reshape(placed.shape[:2])
        return _keep(placed, cost, KEEP_TORSO)

    def _chain_batches(self) -> List[List[int]]:
        """
        Return the chains' indices in batches whose chains are alike, weighed together.

        Alike: as many parts, each part starting at the same column (or off the chain) and
        conditioned, in the prior, on the same column (or off the chain, or on none).
        """
        batches: dict = {}
        for index, chain in enumerate(self.chains):
            ends = [int(self._end[part]) for part in chain]
            shape = []
            for part in chain:
                start = int(self._start[part])
                parent = self.prior.conditioned_on(part) if self.prior is not None else -1
                off_chain = -2 if parent >= 0 else -1  # conditioned on a torso part, or none
                shape.append((ends.index(start) if start in ends else -1,
                              chain.index(parent) if parent in chain else off_chain))
            batches.setdefault(tuple(shape), []).append(index)
        return list(batches.values())

    def _chains_kept(self, seq: Sequence3D, torso: np.ndarray, frames: Optional[np.ndarray],
                     torso_var: np.ndarray, lengths: np.ndarray, noise: float) -> list:
        """Return per chain its kept end joints (T, Kt, Kc, G, 3) (float32), costs, variances."""
        out: list = [None] * len(self.chains)
        for batch in self._batches:
            chains = [self.chains[index] for index in batch]
            placed, cost = self._chain_candidates(seq, torso, frames, chains, lengths, noise)
            kept, kept_cost = _keep(placed, cost, KEEP)       # (T, Kt, B, Kc, G, 3), ...
            variances = self._chains_var(chains, torso, torso_var, kept, lengths, noise)
            single = kept.astype(np.float32)
            for column, index in enumerate(batch):
                out[index] = (single[:, :, column], kept_cost[:, :, column],
                              variances[:, :, column])
        return out

    def _chain_candidates(self, seq: Sequence3D, torso: np.ndarray,
                          frames: Optional[np.ndarray], chains: List[List[int]],
                          lengths: np.ndarray, noise: float) -> tuple:
        """
        Return alike chains' end joints (T, Kt, B, C, G, 3) on every torso candidate, and costs.

        Only the chains' joints are placed (the torso's stay where ``torso`` has them); the
        cost (T, Kt, B, C) is the misses of the chains' rays and the prior of their parts in
        each torso candidate's body frame ``frames`` (T, Kt, 3, 3). Worked out with the
        chains after the combinations, (T, Kt, C, B, ...).
        """
        size = len(chains[0])
        combos = self._combos(size)
        by_column = np.array(chains, dtype=np.intp).T                   # (G, B)
        ends = [int(self._end[part]) for part in chains[0]]
        positions: list = []
        cost = np.zeros(torso.shape[:2] + (len(combos), len(chains)))
        own, above = [], []
        for column, parts in enumerate(by_column):
            start = int(self._start[parts[0]])
            s = (positions[ends.index(start)] if start in ends
                 else torso[:, :, None, self._start[parts]])
            o = seq.origins[:, None, None, self._end[parts]]
            d = seq.directions[:, None, None, self._end[parts]]
            closest = _closest(s, o, d)  # shared by the miss and the placement
            distance = np.sqrt(closest[2])
            cost = cost + self.settings.miss_weight * _miss(distance, s, lengths[parts], noise)
            positions.append(_on_sphere(s, o, d, closest, distance, lengths[parts],
                                        combos[:, column, None], self._spread(noise)))
            own.append(_unit(positions[-1] - s))
        points = np.stack(positions, axis=-2)                          # (T, Kt, C, B, G, 3)
        if frames is not None:
            for column, parts in enumerate(by_column):
                parent = self.prior.conditioned_on(int(parts[0]))
                if parent in chains[0]:
                    above.append(own[chains[0].index(parent)])
                elif parent >= 0:
                    parents = [self.prior.conditioned_on(int(part)) for part in parts]
                    vector = torso[:, :, self._end[parents]] - torso[:, :, self._start[parents]]
                    above.append(np.broadcast_to(_unit(vector)[:, :, None], own[0].shape))
                else:
                    above.append(own[column])
            # the chains' parts side by side, chain after chain: (T, Kt, C, B G, 3)
            flat = points.shape[:3] + (len(chains) * size, 3)
            u = np.einsum('tkij,tkcnj->tkcni', frames, np.stack(own, axis=-2).reshape(flat))
            v = np.einsum('tkij,tkcnj->tkcni', frames, np.stack(above, axis=-2).reshape(flat))
            density = _in_pieces(self.prior.density, (u, v), [p for c in chains for p in c])
            density = density.reshape(points.shape[:-1]).sum(axis=-1)
            cost = nan_to_zero(cost - self.settings.prior_weight * density)
        return np.moveaxis(points, 3, 2), np.moveaxis(cost, 3, 2)

    def _chains_var(self, chains: List[List[int]], joints: np.ndarray, variance: np.ndarray,
                    points: np.ndarray, lengths: np.ndarray, noise: float) -> np.ndarray:
        """
        Return (T, Kt, B, K, G) position variances of alike chains' end joints ``points``.

        ``joints`` (T, Kt, J, 3) and ``variance`` (T, Kt, J) are the torso candidates' joints
        and variances; ``points`` (T, Kt, B, K, G, 3). ``_chain_var`` of each chain.
        """
        out = np.empty(points.shape[:-1])
        ends = [int(self._end[part]) for part in chains[0]]
        by_column = np.array(chains, dtype=np.intp).T                   # (G, B)
        starts = np.empty(points.shape)
        for column, parts in enumerate(by_column):
            start = int(self._start[parts[0]])
            starts[..., column, :] = (points[..., ends.index(start), :] if start in ends
                                      else joints[:, :, self._start[parts], None, :])
        placement = _placement_var(starts, points, lengths[by_column.T][:, None], noise)
        for column, parts in enumerate(by_column):
            start = int(self._start[parts[0]])
            v = (out[..., ends.index(start)] if start in ends
                 else variance[:, :, self._start[parts], None])
            out[..., column] = v + placement[..., column]
        return out

    def _spread(self, noise: float) -> float:
        """Return the ray noise (radians) the placement allows for (0: exact spheres)."""
        return noise if self.settings.soft_tangent else 0.0

    def _place(self, seq: Sequence3D, joints: np.ndarray, group: List[int],
               combos: np.ndarray, lengths: np.ndarray, noise: float = 0.0) -> np.ndarray:
        """
        Return (T, ..., C, J, 3): (T, ..., J, 3) ``joints`` with the group placed per combo.

        A part's end is placed once per combination of the signs it depends on (its own and
        those above it in the group), then copied to every combination sharing them.
        """
        placed = np.repeat(joints[..., None, :, :], len(combos), axis=-3)
        lead = (slice(None),) + (None,) * (placed.ndim - 3)
        distinct = self._distinct(tuple(group))
        for column, part in enumerate(group):
            start, end = self._start[part], self._end[part]
            o = seq.origins[lead + (end,)]
            d = seq.directions[lead + (end,)]
            firsts, copies = distinct[end]
            placed[..., end, :] = on_sphere(placed[..., firsts, start, :], o, d,
                                            lengths[part], combos[firsts, column],
                                            self._spread(noise))[..., copies, :]
        return placed

    def _distinct(self, group: tuple) -> dict:
        """
        Return per joint (first combos, copies): the combos its place differs in, and each one's.

        A joint placed by the group depends on the signs of the parts on its path from the
        group's start; ``firsts`` are the combos with the other signs all -1, ``copies`` (C,)
        the index in ``firsts`` of every combo's. Joints the group leaves depend on none.
        """
        cached = self._distinct_cache.get(group)
        if cached is not None:
            return cached
        combos = np.arange(2 ** len(group))
        masks: dict = {}
        for column, part in enumerate(group):
            masks[int(self._end[part])] = masks.get(int(self._start[part]), 0) | (1 << column)
        out = {}
        for joint in range(self.skeleton.num_joints):
            firsts, copies = np.unique(combos & masks.get(joint, 0), return_inverse=True)
            out[joint] = (firsts, copies)
        self._distinct_cache[group] = out
        return out

    def _cost(self, seq: Sequence3D, placed: np.ndarray, group: List[int],
              lengths: np.ndarray, noise: float) -> np.ndarray:
        """Return (T, ..., C) per-frame costs of placed combinations: misses and prior."""
        settings = self.settings
        cost = settings.miss_weight * self._miss_cost(seq, placed, group, lengths, noise)
        if self.prior is not None:
            density = _in_pieces(self.prior.part_log_density, (placed,), group)
            cost = cost - settings.prior_weight * density.sum(axis=-1)
        return nan_to_zero(cost)

    def _miss_cost(self, seq: Sequence3D, placed: np.ndarray, group: List[int],
                   lengths: np.ndarray, noise: float) -> np.ndarray:
        """Return (T, ..., C): rays of the group's and its children's ends missing spheres."""
        cost = np.zeros(placed.shape[:-2])
        parts = set(group)
        for part in group:
            parts.update(self._children[part])
        lead = (slice(None),) + (None,) * (placed.ndim - 3)
        distinct = self._distinct(tuple(group))
        for part in sorted(parts):  # once per distinct start, then copied
            start, end = self._start[part], self._end[part]
            firsts, copies = distinct[start]
            s = placed[..., firsts, start, :]
            distance = ray_distance(s, seq.origins[lead + (end,)], seq.directions[lead + (end,)])
            cost += _miss(distance, s, lengths[part], noise)[..., copies]
        return cost

    # ----------------------------------------------------------------------------- decode
    def decode(self, cand: Candidates, seq: Sequence3D, lengths: np.ndarray,
               noise: float) -> np.ndarray:
        """Return (T, J, 3) joints: the torso, then each chain, chosen by ``_viterbi``."""
        frames = np.arange(len(cand))
        reference = cand.reference[:, None, None, :]
        ends = self._end[self.torso] if self.torso else []
        torso, = self._viterbi([(cand.torso_joints[..., ends, :] - reference,
                                 cand.torso_var[..., ends], cand.torso_cost)], cand.stamps)
        joints = cand.torso_joints[frames, torso].copy()
        variance = cand.torso_var[frames, torso]                         # (T, J)
        chains = [(points[frames, torso].astype(float), var[frames, torso], costs[frames, torso])
                  for points, costs, var in zip(cand.chain_points, cand.chain_cost,
                                                cand.chain_var)]        # (T, Kc, G, 3), ...
        choices = self._viterbi([(pts - reference, var, costs) for pts, var, costs in chains],
                                cand.stamps)
        for chain, (pts, chain_var, _), choice in zip(self.chains, chains, choices):
            joints[:, self._end[chain]] = pts[frames, choice]
            variance[:, self._end[chain]] = chain_var[frames, choice]
        for tail in self.tails:  # parts beyond MAX_GROUP of a long chain, decided last
            with np.errstate(invalid='ignore', divide='ignore'):  # for _chain_var
                self._decide_tail(tail, cand, seq, joints, variance, lengths, noise)
        return joints

    def _decide_tail(self, tail: List[int], cand: Candidates, seq: Sequence3D,
                     joints: np.ndarray, variance: np.ndarray, lengths: np.ndarray,
                     noise: float) -> None:
        """Decide a tail's parts: write their joints and variances into (T, J, ...) ones."""
        frames = np.arange(len(cand))
        reference = cand.reference[:, None, None, :]
        placed = self._place(seq, joints, tail, self._combos(len(tail)), lengths, noise)
        cost = self._cost(seq, placed, tail, lengths, noise)
        kept, kept_cost = _keep(placed[..., self._end[tail], :], cost, KEEP)
        tail_var = self._chain_var(tail, joints, variance, kept, lengths, noise)
        choice, = self._viterbi([(kept - reference, tail_var, kept_cost)], cand.stamps)
        joints[:, self._end[tail]] = kept[frames, choice]
        variance[:, self._end[tail]] = tail_var[frames, choice]

    def _torso_var(self, torso_joints: np.ndarray, lengths: np.ndarray,
                   noise: float) -> np.ndarray:
        """Return (T, Kt, J) position variances of the torso candidates' joints."""
        out = np.zeros(torso_joints.shape[:-1])
        if not self.torso:
            return out
        starts, ends = self._start[self.torso], self._end[self.torso]
        placement = _placement_var(torso_joints[..., starts, :], torso_joints[..., ends, :],
                                   lengths[self.torso], noise)        # (T, Kt, P)
        for column, (start, end) in enumerate(zip(starts.tolist(), ends.tolist())):
            out[..., end] = out[..., start] + placement[..., column]
        return out

    def _chain_var(self, chain: List[int], joints: np.ndarray, variance: np.ndarray,
                   points: np.ndarray, lengths: np.ndarray, noise: float) -> np.ndarray:
        """
        Return (..., K, G) position variances of a chain's candidate end joints ``points``.

        ``joints`` (..., J, 3) and ``variance`` (..., J) are the placed joints the chain
        starts from and their variances; ``points`` (..., K, G, 3).
        """
        out = np.empty(points.shape[:-1])
        column = {int(self._end[part]): i for i, part in enumerate(chain)}
        starts = np.empty(points.shape)
        for i, part in enumerate(chain):
            start = int(self._start[part])
            starts[..., i, :] = (points[..., column[start], :] if start in column
                                 else joints[..., None, start, :])
        placement = _placement_var(starts, points, lengths[chain], noise)  # (..., K, G)
        for i, part in enumerate(chain):
            start = int(self._start[part])
            v = out[..., column[start]] if start in column else variance[..., None, start]
            out[..., i] = v + placement[..., i]
        return out

    def _viterbi(self, groups: Sequence[Group], stamps: np.ndarray) -> List[np.ndarray]:
        """Return per group of candidates (``side_viterbi.Group``) its path over the frames."""
        settings = self.settings
        return viterbi_paths(groups, stamps, settings.accel, settings.motion_weight,
                             settings.max_gap)


def _placement_var(start: np.ndarray, end: np.ndarray, length: float,
                   noise: float) -> np.ndarray:
    """
    Return the position variance (m^2) an end joint gets from its part's placement.

    The keypoints' noise ``noise`` (radians) moves the end laterally and changes the ray's
    distance D from the start; near side-on the depth offset sqrt(L^2 - D^2) amplifies that
    (bounded by sqrt(2 L sigma_D) at the tangency).
    """
    if noise <= 0.0:
        return np.zeros(end.shape[:-1])
    ray = end / np.sqrt(sum_last(end * end))[..., None]
    closest = sum_last(start * ray)[..., None] * ray
    offset_sq = sum_last((end - closest) ** 2)
    distance_sq = sum_last((closest - start) ** 2)
    lateral = noise * np.abs(end[..., 2])
    sigma_d = math.sqrt(2.0) * lateral
    var = lateral * lateral + distance_sq * sigma_d * sigma_d / (
        offset_sq + 2.0 * length * sigma_d)
    return nan_to_zero(var)


def _in_pieces(density: Callable[..., np.ndarray], arrays: Sequence[np.ndarray],
               parts: List[int]) -> np.ndarray:
    """
    Return ``density(*arrays, parts)`` of (T, ..., n, 3) arrays, a few frames at a time.

    Rows are independent, so the pieces give the same numbers; small pieces stay in cache,
    and the prior's matrix product below OpenBLAS's threshold runs on one thread (a second
    thread on a busy machine costs more than it saves).
    """
    per_frame = max(int(np.prod(arrays[0].shape[1:-2])), 1)
    step = max(PRIOR_ROWS // per_frame, 1)
    if len(arrays[0]) <= step:
        return density(*arrays, parts)
    return np.concatenate([density(*(array[t:t + step] for array in arrays), parts)
                           for t in range(0, len(arrays[0]), step)])


def _cheapest(cost: np.ndarray, keep: int) -> np.ndarray:
    """Return the indices of the ``keep`` cheapest candidates (last axis), cheapest first."""
    return np.argsort(cost, axis=-1, kind='stable')[..., :min(keep, cost.shape[-1])]


def _keep(placed: np.ndarray, cost: np.ndarray, keep: int,
          order: Optional[np.ndarray] = None) -> tuple:
    """Return the ``keep`` cheapest candidates (last axis of ``cost``) and their costs."""
    order = _cheapest(cost, keep) if order is None else order
    kept_cost = np.take_along_axis(cost, order, axis=-1)
    index = order.reshape(order.shape + (1,) * (placed.ndim - cost.ndim))
    kept = np.take_along_axis(placed, index, axis=cost.ndim - 1)
    return kept, kept_cost


def _unit(vectors: np.ndarray) -> np.ndarray:
    """Return vectors scaled to length 1 along the last axis (NaN for zero length)."""
    return vectors / np.sqrt(sum_last(vectors * vectors))[..., None]


def ray_parameter(s: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Return the parameters t of rays o + t d's points closest to points ``s`` (broadcast)."""
    return _closest_parameter(s, o, d)[0]


def side_gaps(starts: np.ndarray, ends: np.ndarray, origins: np.ndarray,
              directions: np.ndarray) -> np.ndarray:
    """
    Return each part's end minus its start along the end's ray o + t d (parameter t).

    Its sign is the part's side: + the end is beyond the ray's closest point to the start
    (the far reflection), - before it, 0 side-on. With d's depth 1 the gap is in metres of
    depth. ``starts``, ``ends``, ``origins`` and ``directions`` broadcast (last axis 3).
    """
    return ray_parameter(ends, origins, directions) - ray_parameter(starts, origins, directions)


def _closest_parameter(s: np.ndarray, o: np.ndarray, d: np.ndarray) -> tuple:
    """Return (t, d.d) of rays o + t d's points closest to points ``s``."""
    dd = sum_last(d * d)
    return sum_last((s - o) * d) / dd, dd


def _closest(s: np.ndarray, o: np.ndarray, d: np.ndarray) -> tuple:
    """Return (t, d.d, squared distance) of rays o + t d's points closest to points ``s``."""
    t_c, dd = _closest_parameter(s, o, d)
    gap = o + t_c[..., None] * d - s
    return t_c, dd, sum_last(gap * gap)


def ray_distance(s: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Return the distance from points ``s`` to rays o + t d (broadcast, last axis 3)."""
    return np.sqrt(_closest(s, o, d)[2])


def distance_sigma(noise: float, depth: np.ndarray) -> np.ndarray:
    """
    Return the noise (m) of a ray's distance from a start joint at ``depth`` (m).

    Both rays carry the keypoints' noise ``noise`` (radians), seen at the start's depth (the
    live side tracker writes the same in plain floats, ``SideTracker._pass_one``).
    """
    return noise * math.sqrt(2.0) * np.maximum(depth, 0.1)


def _miss(distance: np.ndarray, start: np.ndarray, length: float, noise: float) -> np.ndarray:
    """Return the cost of rays ``distance`` from their start joints ``start`` beyond ``length``."""
    sigma = distance_sigma(noise, start[..., 2]) + 0.01 * length
    miss = np.maximum(distance - length, 0.0) / sigma
    return nan_to_zero(0.5 * np.minimum(miss * miss, 9.0))


def on_sphere(s: np.ndarray, o: np.ndarray, d: np.ndarray, length: float,
              sign: np.ndarray, spread: float = 0.0) -> np.ndarray:
    """
    Return the ray point o + t d at ``length`` from ``s`` on the side ``sign`` (+ = far).

    ``spread`` > 0, the rays' noise (radians): the ray's distance D from ``s`` is uncertain
    by sigma = sqrt(2) spread z, so the offset along the ray is the expected one,
    sqrt(L + D) E[sqrt(max(L - x, 0))] over the true distance x ~ N(D, sigma^2). Far from
    side-on that is sqrt(L^2 - D^2); where the ray passes near or just beyond the sphere it
    is not 0, so the two sides stay apart (the part is most likely out of the image plane).
    """
    closest = _closest(s, o, d)
    return _on_sphere(s, o, d, closest, np.sqrt(closest[2]) if spread > 0.0 else None,
                      length, sign, spread)


def _on_sphere(s: np.ndarray, o: np.ndarray, d: np.ndarray, closest: tuple,
               distance: Optional[np.ndarray], length: float, sign: np.ndarray,
               spread: float) -> np.ndarray:
    """Return ``on_sphere`` given ``_closest(s, o, d)`` and its distance (needed if spread)."""
    t_c, dd, dist_sq = closest
    if spread > 0.0:
        sigma = distance_sigma(spread, s[..., 2])
        h = np.sqrt((length + distance) * sigma / dd) * _root_mean((length - distance) / sigma)
    else:
        h = np.sqrt(np.maximum(length * length - dist_sq, 0.0) / dd)
    return o + (t_c + sign * h)[..., None] * d


def _root_table(last: float = 12.0) -> tuple:
    """Return (a, E[sqrt(max(a + z, 0))]) for a in [-6, ``last``] (z standard normal)."""
    z = np.linspace(-8.0, 8.0, 801)
    weight = np.exp(-0.5 * z * z)
    weight /= weight.sum()
    a = np.linspace(-6.0, last, 721)  # steps of 0.025: interpolated to 2e-4
    return a, np.sqrt(np.maximum(a[:, None] + z, 0.0)) @ weight


ROOT_TABLE = _root_table()
"""E[sqrt(max(a + z, 0))] of standard normal z on a grid of a (``_root_mean``)."""


def _root_mean(a: np.ndarray) -> np.ndarray:
    """Return E[sqrt(max(a + z, 0))] of standard normal z (sqrt(a) past the table)."""
    grid, values = ROOT_TABLE
    with np.errstate(invalid='ignore'):
        return np.where(a > grid[-1], np.sqrt(a), np.interp(a, grid, values))
