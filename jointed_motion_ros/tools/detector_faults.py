"""
Detector faults for known-truth tests: left/right label swaps, missing joints, heavy tails.

A real 2D keypoint detector is not a clean projection plus Gaussian noise. It swaps the labels
of left and right joints for a few frames (a limb, or the whole body when the person is seen
from behind), loses joints for a few frames or reports them with low confidence, and its errors
are heavy-tailed: typically about 9 px at a focal length of 1145 px (Human3.6M's), with rare
gross errors of tens of pixels. ``add_faults`` applies any of these to clean pixels,
deterministically for a seed; ``FaultRecord`` says what was done (for tests and benchmarks).

Left and right joints are paired by name: ``l_``/``r_`` prefixes (h36m17, coco17) or ``L``/``R``
followed by an upper-case letter (body25's ``LShoulder``/``RShoulder``).
"""

from dataclasses import dataclass, field
from typing import Dict, List, Sequence, Tuple

from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers import keypoint_filter
import numpy as np

FAULTS = ('swap', 'missing', 'noise')
TYPICAL_PX = 9.0
"""Median 2D error (px) of a good detector at TYPICAL_FOCAL."""
TYPICAL_FOCAL = 1145.0
T3_MEDIAN_NORM = 1.4142
"""Median of |(a, b)| for independent Student-t (3 dof) a, b (numerically, 10^7 samples)."""


@dataclass
class FaultRecord:
    """What ``add_faults`` did: swap bursts, missing and low-confidence masks, gross errors."""

    swaps: List[Tuple[int, int, Tuple[int, ...]]] = field(default_factory=list)
    """(first frame, frames, joints swapped with their mirror) per burst."""
    swapped: np.ndarray = None
    """(T, J) bool: the joint's pixel came from its mirror joint."""
    missing: np.ndarray = None
    """(T, J) bool: NaN pixel, confidence 0."""
    low_confidence: np.ndarray = None
    """(T, J) bool: reported with a low confidence (and a larger error)."""
    gross: np.ndarray = None
    """(T, J) bool: a gross error of 30-100 px was added."""


def mirror_pairs(skeleton: Skeleton) -> List[Tuple[int, int]]:
    """Return the (left, right) joint index pairs of a model, by name (as the solver pairs)."""
    return keypoint_filter.mirror_pairs(skeleton.joint_names)


def limb_groups(skeleton: Skeleton) -> Dict[str, List[Tuple[int, int]]]:
    """Return the mirror pairs grouped into limbs (arm, leg with foot, face) plus 'body'."""
    groups: Dict[str, List[Tuple[int, int]]] = {}
    pairs = mirror_pairs(skeleton)
    for left, right in pairs:
        limb = keypoint_filter.limb_of(skeleton.joint_names[left])
        if limb is not None:
            groups.setdefault(limb, []).append((left, right))
    if pairs:
        groups['body'] = pairs
    return groups


def _swap_bursts(pixels: np.ndarray, skeleton: Skeleton, rng: np.random.Generator,
                 rate: float, frames: Tuple[int, int], record: FaultRecord) -> None:
    """Swap a pair's, a limb's or the body's left and right pixels for a few frames."""
    groups = limb_groups(skeleton)
    limbs = [groups[name] for name in sorted(groups) if name != 'body']
    kinds = [[[pair] for pair in groups.get('body', [])], limbs, [groups.get('body', [])]]
    total = pixels.shape[0]
    t = int(rng.integers(5, 20))
    while t < total and groups:
        if rng.random() < rate * 10.0:
            # A single joint pair, a limb or the whole body, a third of the bursts each.
            choices = kinds[int(rng.integers(3))]
            chosen = choices[int(rng.integers(len(choices)))]
            length = int(rng.integers(frames[0], frames[1] + 1))
            stop = min(t + length, total)
            joints = []
            for left, right in chosen:
                pixels[t:stop, [left, right]] = pixels[t:stop, [right, left]]
                record.swapped[t:stop, [left, right]] = True
                joints.extend((left, right))
            record.swaps.append((t, stop - t, tuple(sorted(joints))))
            t = stop + 10
        t += 10


def add_faults(pixels: np.ndarray, confidences: np.ndarray, skeleton: Skeleton,
               faults: Sequence[str] = FAULTS, seed: int = 0, focal: float = 1100.0,
               swap_rate: float = 0.03, swap_frames: Tuple[int, int] = (2, 8),
               missing_rate: float = 0.01, missing_frames: Tuple[int, int] = (2, 6),
               low_rate: float = 0.03, median_px: float = TYPICAL_PX,
               gross_rate: float = 0.005) -> Tuple[np.ndarray, np.ndarray, FaultRecord]:
    """
    Return (pixels, confidences, record): clean (T, J, 2) pixels with detector faults added.

    ``faults``: any of 'swap' (bursts of ``swap_frames`` frames, starting at about
    ``swap_rate`` of the frames, of the left and right labels exchanged: of one joint pair,
    of a limb or of the whole body, a third of the bursts each), 'missing' (bursts of
    ``missing_frames`` frames, starting at ``missing_rate`` per joint and frame, of NaN
    pixels with confidence 0; besides, ``low_rate`` of the joint-frames get a confidence
    of 0.1-0.4 and twice the noise) and 'noise' (Student-t,
    3 dof, per axis, scaled so the median 2D error is ``median_px`` at TYPICAL_FOCAL, i.e.
    ``median_px * focal / TYPICAL_FOCAL`` here, plus ``gross_rate`` of gross errors of
    30-100 px in a random direction). The reference joint is never made missing (its depth
    arrives anyway). Deterministic for a seed, each fault drawn from its own stream (the
    same swaps with or without noise); the inputs are not changed.
    """
    unknown = set(faults) - set(FAULTS)
    if unknown:
        raise ValueError(f'unknown detector faults {sorted(unknown)}; choose from {FAULTS}')
    pixels = np.array(pixels, dtype=float)
    confidences = np.array(confidences, dtype=float)
    total, joints, _ = pixels.shape
    # One random stream per fault, so a fault's draws do not depend on the others chosen.
    streams = {fault: np.random.default_rng([int(seed), k]) for k, fault in enumerate(FAULTS)}
    record = FaultRecord(swapped=np.zeros((total, joints), dtype=bool),
                         missing=np.zeros((total, joints), dtype=bool),
                         low_confidence=np.zeros((total, joints), dtype=bool),
                         gross=np.zeros((total, joints), dtype=bool))
    if 'swap' in faults:
        _swap_bursts(pixels, skeleton, streams['swap'], swap_rate, swap_frames, record)
    scale = np.ones((total, joints))
    if 'missing' in faults:
        rng = streams['missing']
        starts = rng.random((total, joints)) < missing_rate
        starts[:, skeleton.reference] = False
        for t, j in zip(*starts.nonzero()):
            length = int(rng.integers(missing_frames[0], missing_frames[1] + 1))
            record.missing[t:t + length, j] = True
        low = (rng.random((total, joints)) < low_rate) & ~record.missing
        low[:, skeleton.reference] = False
        record.low_confidence = low
        confidences[low] = rng.uniform(0.1, 0.4, size=int(np.count_nonzero(low)))
        scale[low] = 2.0
    if 'noise' in faults:
        rng = streams['noise']
        sigma = median_px * focal / TYPICAL_FOCAL / T3_MEDIAN_NORM
        pixels += sigma * scale[..., None] * rng.standard_t(3.0, size=pixels.shape)
        gross = rng.random((total, joints)) < gross_rate
        angle = rng.uniform(0.0, 2.0 * np.pi, size=(total, joints))
        size = rng.uniform(30.0, 100.0, size=(total, joints)) * focal / TYPICAL_FOCAL
        offset = np.stack([np.cos(angle), np.sin(angle)], axis=-1) * size[..., None]
        pixels += np.where(gross[..., None], offset, 0.0)
        record.gross = gross
    elif 'missing' in faults:
        sigma = median_px * focal / TYPICAL_FOCAL / T3_MEDIAN_NORM
        pixels += np.where(record.low_confidence[..., None],
                           sigma * streams['missing'].standard_normal(pixels.shape), 0.0)
    pixels[record.missing] = np.nan
    confidences[record.missing] = 0.0
    return pixels, confidences, record
