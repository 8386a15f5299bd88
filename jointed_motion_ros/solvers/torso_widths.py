"""
Torso widths from the pose prior: the lengths a camera seeing a body from the side never shows.

A part's length is learned from how far its end joint's ray passes from its start joint: the
length shows when the part is seen side-on. The hip and shoulder lines of somebody walking
across the view point at the camera all the time, so their lower bounds stay at a third to a
half of the truth, and a hip placed that close to the pelvis puts the whole leg at the wrong
depth. Which widths make the poses of a stretch of frames likely is what the learned prior
(``pose_prior``) knows: with too narrow hips the legs' swing across the image reads as a
sideways kick of a person facing the camera, with the right ones as the walk it is.

``widened`` scales the torso's widths (a symmetric pair together) by the factors whose frames'
evidence (``SideSmoother.candidates``: the prior, the rules and the misses of the best pose of
every frame) is least on a sample of frames, and takes them if they beat the measured widths
decisively (``MIN_GAIN``). The evidence is the keypoints' likelihood: besides the density of
the parts' directions, each width's volume term and its prior against its limbs
(``_width_cost``). Widths only ever grow: narrower, the rays would miss their spheres.
"""

import itertools
import math
from typing import Callable, Dict, List, Optional, Sequence

from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.pose_prior import mirror_name
from jointed_motion_ros.solvers.robust_anatomy import canonical
from jointed_motion_ros.solvers.sides import on_sphere, Sequence3D, SideSmoother
import numpy as np

COARSE = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0)
"""The factors of ``widened``'s first descent (a side view leaves a third of a width at the
least)."""
FINE = 1.07
"""The step of the second search around the first's result."""
SAMPLE_FRAMES = 48
"""Frames, evenly spread over the recording, whose evidence is weighed (48 against 24: the
training clips' whole-bag length error 0.04-0.12 points less at 0-5 px, the same at 10)."""
WIDTH_RATIOS = {'hip': 0.26, 'shoulder': 0.70}
"""A half width over the limb hanging off its end (pelvis-hip over the thigh, thorax-shoulder
over the upper arm): geometric means of the motion capture training subjects (0.32 and 0.21,
0.66 and 0.74). A width across (hip to hip) is twice its half."""
RATIO_SIGMA = 0.2
"""Width of the log-normal prior on those ratios. It holds the search off the absurdly wide
torsos that explain a very noisy stretch best (at 10 px: hips 2.3 times the truth)."""
PROVISIONAL = math.exp(-RATIO_SIGMA)
"""A live width not learned yet is this times its typical ratio to its limbs: one prior sigma
below it, because a width guessed too wide stays (the rays never contradict it) and other
keypoint conventions put the ratio lower (Human3.6M's shoulders at 0.54 of the upper arm
against the motion capture's 0.70). On the training clips, live MPJPE at 0 / 2 / 5 px 43.2 /
60.5 / 90.6 mm with the typical ratio itself, 42.5 / 61.0 / 97.5 with this; on the
generators (Human3.6M's proportions) 51.5 / 93.1 at 0 / 5 px against 48.6 / 93.7, and one
arm-waving sequence's shoulders 32 % wide against 7 %."""
MIN_GAIN = 1.0
"""Evidence (nats per frame) by which the widened torso must beat the measured one. Where a
side view hid a width the poses gain 4 to 100 nats a frame. Before the volume term
(``_width_cost``) the directions' density leaned a few per cent wide, worth 0.1 to 3 nats
where the widths were seen, and this was 3.5; with it, 3.5 left some generator widths 17-20 %
short at 5 px (whole-bag MPJPE there 64.7 mm before the volume term, 68.6 with it at 3.5,
65.5 at 1.0, the same at 0 and 0.5; the training clips 26.6 / 38.0 / 52.7 / 71.9 mm at 0 /
2 / 5 / 10 px at 1.0 against 27.0 / 38.3 / 53.2 / 72.8 at 3.5)."""


def width_groups(skeleton: Skeleton, torso: Sequence[int]) -> List[List[int]]:
    """
    Return the torso's widths in groups: each symmetric pair together, the others alone.

    A width joins a joint to its mirror (left hip to right hip) or a middle joint to a sided
    one (pelvis to hip, thorax to shoulder); the spine and a body's sides are none.
    """
    names = [canonical(name) for name in skeleton.joint_names]
    mirror = {}
    for first, second in getattr(skeleton, 'symmetric_parts', ()):
        mirror[int(first)], mirror[int(second)] = int(second), int(first)
    groups: List[List[int]] = []
    done: set = set()
    for part in torso:
        start = names[int(skeleton.part_start[part])]
        end = names[int(skeleton.part_end[part])]
        across = mirror_name(start) == end != start
        outwards = mirror_name(start) == start and mirror_name(end) != end
        if part in done or not (across or outwards):
            continue
        group = [part] + ([mirror[part]] if mirror.get(part) in torso else [])
        done.update(group)
        groups.append(group)
    return groups


def width_prior(skeleton: Skeleton, group: Sequence[int],
                torso: Sequence[int]) -> Optional[tuple]:
    """Return (typical ratio, the limb parts it is a ratio to) of a width group, or None."""
    names = [canonical(name) for name in skeleton.joint_names]
    part = int(group[0])
    start, end = int(skeleton.part_start[part]), int(skeleton.part_end[part])
    ratio = WIDTH_RATIOS.get(names[end][1:]) if mirror_name(names[end]) != names[end] else None
    across = mirror_name(names[start]) == names[end]
    sided = {start, end} if across else {int(skeleton.part_end[p]) for p in group}
    limbs = [p for p in range(skeleton.num_parts)
             if int(skeleton.part_start[p]) in sided and p not in torso]
    if ratio is None or not limbs:
        return None
    return (2.0 * ratio if across else ratio), limbs


def sample(sequences: Sequence[Sequence3D], count: int) -> Sequence3D:
    """Return ``count`` frames evenly spread over the stretches, as one (motionless) sequence."""
    origins = np.concatenate([seq.origins for seq in sequences])
    pick = np.unique(np.linspace(0, len(origins) - 1, min(count, len(origins))).astype(int))
    directions = np.concatenate([seq.directions for seq in sequences])[pick]
    reference = np.concatenate([seq.reference for seq in sequences])[pick]
    return Sequence3D(origins[pick], directions, reference, np.arange(len(pick), dtype=float))


def widened(smoother: SideSmoother, sequences: Sequence[Sequence3D], lengths: np.ndarray,
            noise: float) -> np.ndarray:
    """
    Return ``lengths`` with the torso's widths widened to where the poses are likeliest.

    Two greedy descents from the measured widths, each step to the best neighbour: on the
    COARSE factors, only ever up, then up or down in steps of FINE.
    The nearest such minimum is taken, not the farthest: at a large noise absurdly wide
    torsos explain anything a little better.
    """
    base = np.array(lengths, dtype=float)
    if smoother.prior is None or not smoother.torso or not sequences:
        return base
    groups = [group for group in width_groups(smoother.skeleton, smoother.torso)
              if np.all(base[group] > 0.0)]
    frames = sample(sequences, SAMPLE_FRAMES)
    if not groups or len(frames.stamps) == 0:
        return base
    costs: Dict[tuple, float] = {}
    priors = [width_prior(smoother.skeleton, group, smoother.torso) for group in groups]
    count = len(frames.stamps)

    def cost(factors: tuple) -> float:
        if factors not in costs:
            candidate = base.copy()
            for group, factor in zip(groups, factors):
                candidate[group] = base[group] * factor
            torso_cost = smoother.candidates(frames, candidate, noise).torso_cost
            best = np.min(np.where(np.isfinite(torso_cost), torso_cost, np.inf), axis=1)
            costs[factors] = float(np.sum(best[np.isfinite(best)])) + count * sum(
                _width_cost(candidate, group, prior) for group, prior in zip(groups, priors))
        return costs[factors]

    coarse = _descend(lambda index: cost(tuple(COARSE[i] for i in index)),
                      (0,) * len(groups), len(COARSE) - 1, outwards=True)
    middle = tuple(COARSE[i] for i in coarse)
    top = 2 * len(COARSE)
    fine = _descend(lambda index: cost(_fine(middle, index, len(COARSE))),
                    (len(COARSE),) * len(groups), top)
    chosen = _fine(middle, fine, len(COARSE))
    if cost((1.0,) * len(groups)) - cost(chosen) < MIN_GAIN * count:
        return base  # not decisively better than what was measured
    out = base.copy()
    for group, factor in zip(groups, chosen):
        out[group] = base[group] * factor
    return out


def _width_cost(lengths: np.ndarray, group: Sequence[int], prior: Optional[tuple]):
    """
    Return the negative log (per frame) of what a width itself brings to its poses' evidence.

    Two terms: the log-normal prior of the width against its limbs' length (``prior``:
    ``width_prior``'s; none without one), and the volume term ``2 ln L`` of each of the
    group's parts. The poses' evidence is the prior density of the parts' directions, but
    what was observed is their end joints' image points: an image point's area maps onto
    ``L^2 |cos a|`` of a part's sphere of directions (``a`` between the ray and the part), so
    the likelihood of the keypoints holds ``1 / (L^2 |cos a|)`` besides the density, and a
    side view's ``|cos a|`` (near 1) leaves ``1 / L^2``. Without it the density's own
    leaning took the widths 5-10 % wide with exact keypoints. ``lengths`` (P,) gives a
    float, (R, P) an (R,) array; 0 where a length is unknown.
    """
    # np.mean's sum and division, without its wrappers
    width = np.add.reduce(lengths[..., list(group)], axis=-1) / len(group)
    with np.errstate(divide='ignore', invalid='ignore'):
        cost = np.where(width > 0.0, 2.0 * len(group) * np.log(width), 0.0)
        if prior is not None:
            ratio, limbs = prior
            limb = np.add.reduce(lengths[..., limbs], axis=-1) / len(limbs)
            known = (limb > 0.0) & (width > 0.0)
            ratio_cost = 0.5 * (np.log(width / (ratio * limb)) / RATIO_SIGMA) ** 2
            cost = cost + np.where(known, ratio_cost, 0.0)
    return cost if lengths.ndim > 1 else float(cost)


def _fine(middle: tuple, index: tuple, centre: int) -> tuple:
    """Return the factors ``FINE ** (index - centre)`` times ``middle``, never below 1."""
    return tuple(max(m * FINE ** (i - centre), 1.0) for m, i in zip(middle, index))


def _descend(cost: Callable[[tuple], float], start: tuple, top: int,
             outwards: bool = False) -> tuple:
    """
    Return the lattice point (indices 0..top) a greedy descent from ``start`` ends on.

    ``outwards``: every step raises some indices and lowers none (the nearest minimum above).
    """
    point, value = start, cost(start)
    while True:
        steps = itertools.product((0, 1) if outwards else (-1, 0, 1), repeat=len(point))
        neighbours = [tuple(p + d for p, d in zip(point, step)) for step in steps]
        neighbours = [n for n in neighbours if n != point and all(0 <= i <= top for i in n)]
        best = min(neighbours, key=cost, default=None)
        if best is None or cost(best) >= value:
            return point
        point, value = best, cost(best)


class WidthTracker:
    """
    The live solver's torso widths: ``widened``'s search one step at a time, causally.

    Every EVERY-th frame whose joints are all placed, the chosen pose is placed again with
    the widths one STEP wider, the same or narrower (every combination over the groups;
    never below the measured widths), each width pair on its chosen side or mirrored and
    every part below on its chosen side, and each row's best prior, rules and width costs
    (``_width_cost``), against the row of the current widths, is added to a decaying sum. A
    row ahead by LEAVE_GAIN (leaving the measured widths) or STEP_GAIN (later) nats per
    sampled frame, more at a larger keypoint noise, over at least MIN_SAMPLES, becomes the
    learned widths.
    A width is the larger of its learned and its measured length, so a body that turns to
    face the camera takes what it shows.

    Until the poses have told a width, it is at least a little under its typical ratio to its
    limbs (``WIDTH_RATIOS``, ``PROVISIONAL``, ``provisional``), and the steps start from there.
    A side view's lower bounds alone left the first poses' hips and shoulders at 0.67-0.89 of
    the truth, their legs and arms at the wrong depth, and the widths a second or more to
    climb. On the training clips, live MPJPE / wrong side at 0 / 2 / 5 px: 48.1 mm / 11.0 %,
    67.9 / 12.2, 111.2 / 20.1 -> 42.5 / 10.2, 61.0 / 11.3, 97.5 / 16.4. It replaced a first
    search that weighed every COARSE factor on a track's first 8 samples: with the provisional
    widths that lost 2 mm at 0 and 2 px (it jumped to the nearest minimum above the measured
    widths).
    """

    EVERY = 3
    """Frames between two samples over a track's first LEARNING frames (a sample costs about
    1.2 ms: 0.4 ms a frame; every 5th frame cost 2 mm more MPJPE at 0 and 2 px on the
    training clips), and EVERY_LATER after them (0.1 ms a frame; the widths move slowly then,
    and a turn to face the camera shows them anyway)."""
    LEARNING = 300
    EVERY_LATER = 12
    STEP = 1.2
    """The factor between neighbouring widths."""
    DECAY = 0.85
    """Weight of a sample one sample later (a memory of about 7 samples, 20 frames)."""
    MIN_SAMPLES = 4.0
    STEP_GAIN = 2.0
    """Nats per sampled frame a step needs once the widths left the measured ones."""
    LEAVE_GAIN = 6.0
    """Nats per sampled frame the first step away from the measured widths needs."""
    MAX_FACTOR = COARSE[-1]
    NOISE_SCALE = 0.01
    """Keypoint noise (m, at the reference depth) at which a step needs twice the gain: at 5 px
    and more the evidence is noise's as much as the widths', and the widths grew too much."""

    def __init__(self, skeleton: Skeleton, torso: Sequence[int], cost: Callable) -> None:
        """Track ``skeleton``'s widths; ``cost`` maps (M, J, 3) poses to (M,) evidence."""
        self.skeleton = skeleton
        self.groups = width_groups(skeleton, torso)
        self.priors = [width_prior(skeleton, group, torso) for group in self.groups]
        self._cost = cost
        size = len(self.groups)
        self.steps = np.array(list(itertools.product((-1, 0, 1), repeat=size)), dtype=float)
        self.centre = int(np.flatnonzero(~self.steps.any(axis=1))[0]) if size else 0
        self._flips = np.ones((2 ** size, skeleton.num_parts))
        """Sign factors: each width group kept or mirrored, every combination."""
        for index, combo in enumerate(itertools.product((1.0, -1.0), repeat=size)):
            for group, sign in zip(self.groups, combo):
                self._flips[index, group] = sign
        moved = {int(part) for group in self.groups for part in group}
        moved |= {int(below) for part in set(moved) for below in skeleton.below[part]}
        self._topdown = [triple for triple in skeleton.topdown_joints
                         if triple[0] in moved]  # the parts a width moves: the rest stay
        self._sign_index = tuple(np.array(column, dtype=np.intp)
                                 for column in zip(*self._topdown)) if self._topdown else None
        """(parts, starts, ends) of ``_topdown`` as index arrays (``_signs``)."""
        self._levels = _levels(self._topdown)
        """``_topdown`` level by level: (parts, starts, ends) arrays (``_placed``)."""
        self.reset()

    def reset(self) -> None:
        """Forget the widths learned: back to the measured and provisional ones."""
        self.widths = np.zeros(len(self.groups))
        """(G,) each group's learned width; 0: none learned yet (``provisional`` holds)."""
        self.evidence = np.zeros(len(self.steps))
        self.weight = 0.0
        self.frame = 0

    def apply(self, measured: np.ndarray) -> np.ndarray:
        """Return ``measured`` with each width at least its learned (or provisional) one."""
        out = np.array(measured, dtype=float)
        for group, width in zip(self.groups, self._current(out).tolist()):
            out[group] = np.maximum(out[group], width)
        return out

    def provisional(self, lengths: np.ndarray) -> np.ndarray:
        """Return (G,) each group's provisional width for ``lengths``' limbs (0: unknown)."""
        widths = np.zeros(len(self.groups))
        for index, prior in enumerate(self.priors):
            if prior is not None:
                ratio, limbs = prior
                width = PROVISIONAL * ratio * float(np.add.reduce(lengths[limbs])) / len(limbs)
                widths[index] = width if math.isfinite(width) else 0.0
        return widths

    def _current(self, lengths: np.ndarray) -> np.ndarray:
        """Return (G,) the learned widths, the provisional ones where none is learned."""
        learned = self.widths
        if np.count_nonzero(learned) == learned.size:
            return learned
        return np.where(learned > 0.0, learned, self.provisional(lengths))

    def observe(self, origins: np.ndarray, directions: np.ndarray, joints: np.ndarray,
                measured: np.ndarray, noise: float) -> bool:
        """
        Weigh this frame (if it is a sample); return whether the widths changed.

        ``noise`` is the keypoints' noise in metres at the reference joint's depth.
        """
        if not self.groups:
            return False
        self.frame += 1
        every = self.EVERY if self.frame <= self.LEARNING else self.EVERY_LATER
        if self.frame % every or not np.isfinite(joints).all() or \
                not math.isfinite(noise) or \
                not all(np.all(measured[group] > 0.0) for group in self.groups):
            return False
        seen = np.array([float(np.add.reduce(measured[group]) / len(group))
                         for group in self.groups])  # np.mean's sum and division
        current = np.maximum(self._current(measured), seen)
        rows = np.minimum(np.maximum(current * self.STEP ** self.steps, seen),
                          self.MAX_FACTOR * seen)  # np.clip's values, without its wrappers
        cost = self._row_costs(origins, directions, joints, measured, rows)
        self.evidence = self.DECAY * self.evidence + (cost - cost[self.centre])
        self.weight = self.DECAY * self.weight + 1.0
        best = int(np.argmin(self.evidence))
        gain = self.LEAVE_GAIN if np.all(current <= seen) else self.STEP_GAIN
        gain *= 1.0 + (noise / self.NOISE_SCALE) ** 2
        if self.weight < self.MIN_SAMPLES or self.evidence[best] >= -gain * self.weight or \
                np.array_equal(rows[best], current):
            return False
        self.widths = rows[best].copy()  # learned (the measured widths too): not provisional
        self.evidence[:] = 0.0
        self.weight = 0.0
        return True

    def _row_costs(self, origins: np.ndarray, directions: np.ndarray, joints: np.ndarray,
                   measured: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """
        Return (R,) the evidence of the frame's pose with (R, G) widths ``rows``.

        Each row's pose placed again (its width groups on their chosen sides or mirrored, the
        parts below on theirs), the best flip's prior and rules, plus the widths' own costs
        (``_width_cost``). Rows alike are placed and scored once: the scorer's values of a
        pose do not depend on the others in its call (of two and more; one takes another BLAS
        kernel).
        """
        unique, inverse = _unique_rows(rows)
        lengths = np.repeat(np.asarray(measured, dtype=float)[None], len(unique), axis=0)
        for column, group in enumerate(self.groups):
            lengths[:, group] = unique[:, column:column + 1]
        flips = self._flips
        placed = self._placed(origins, directions, joints, lengths,
                              self._signs(origins, directions, joints) * flips)
        by_flip = np.nan_to_num(self._cost(placed)).reshape(len(lengths), len(flips))
        cost = np.minimum.reduce(by_flip, axis=1)
        for group, prior in zip(self.groups, self.priors):
            cost += _width_cost(lengths, group, prior)
        return cost if inverse is None else cost[inverse]

    def _signs(self, origins: np.ndarray, directions: np.ndarray,
               joints: np.ndarray) -> np.ndarray:
        """Return (P,) each part's chosen side: +1 beyond its ray's closest point, else -1."""
        signs = np.ones(self.skeleton.num_parts)
        if self._sign_index is None:
            return signs
        parts, starts, ends = self._sign_index
        o, d = origins[ends], directions[ends]
        # the dot products' adds in the order of ``@`` on 3-vectors
        start_products = (joints[starts] - o) * d
        end_products = (joints[ends] - o) * d
        closest = start_products[:, 0] + start_products[:, 1]
        closest += start_products[:, 2]
        along = end_products[:, 0] + end_products[:, 1]
        along += end_products[:, 2]
        signs[parts] = np.where(along < closest, -1.0, 1.0)
        return signs

    def _placed(self, origins: np.ndarray, directions: np.ndarray, joints: np.ndarray,
                lengths: np.ndarray, signs: np.ndarray) -> np.ndarray:
        """
        Return (R F, J, 3): ``joints`` placed again top-down, (R, P) lengths by (F, P) sides.

        A level's parts at once; the first level's starts are the rows' common joints.
        """
        out = np.empty((len(lengths), len(signs)) + joints.shape)
        out[...] = joints
        for level, (parts, starts, ends) in enumerate(self._levels):
            start = joints[starts] if level == 0 else out[:, :, starts]
            out[:, :, ends] = on_sphere(start, origins[ends], directions[ends],
                                        lengths[:, None, parts], signs[None, :, parts])
        return out.reshape((-1,) + joints.shape)


def _levels(topdown: Sequence[tuple]) -> List[tuple]:
    """
    Return (part, start, end) triples in tree order as levels of (parts, starts, ends) arrays.

    A part's level is one past the level of the part ending at its start joint (0 where that
    part is not among them), so a level's starts are all placed before it.
    """
    level_of_end: Dict[int, int] = {}
    levels: List[List[tuple]] = []
    for part, start, end in topdown:
        level = level_of_end.get(start, -1) + 1
        level_of_end[end] = level
        if level == len(levels):
            levels.append([])
        levels[level].append((part, start, end))
    return [tuple(np.array(column, dtype=np.intp) for column in zip(*level))
            for level in levels]


def _unique_rows(rows: np.ndarray) -> tuple:
    """
    Return (the distinct rows in first-seen order, each row's index among them or None).

    None where all rows are distinct; clipping at the measured or largest widths makes
    neighbouring steps' rows the same.
    """
    index: Dict[tuple, int] = {}
    first: List[int] = []
    inverse: List[int] = []
    for position, row in enumerate(rows.tolist()):
        key = tuple(row)
        if key not in index:
            index[key] = len(first)
            first.append(position)
        inverse.append(index[key])
    if len(first) == len(inverse):
        return rows, None
    return rows[first], np.array(inverse, dtype=np.intp)
