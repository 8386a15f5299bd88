"""
People of other builds from one motion capture clip: re-posed clips and twin builds.

For the recognition benchmark and its tests: a clip of ``mocap.STORED_JOINTS`` (T, 19, 3)
re-posed top-down to other part lengths keeps its motion; a twin build is a given mean
relative part-length difference away from a build, by overall size or by proportions.
"""

from jointed_motion_ros.build_match import build_difference
from jointed_motion_ros.tools import mocap
import numpy as np


def part_joints(skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Stored-joint indices (``mocap.STORED_JOINTS``) of each part's start and end joint."""
    index = {name: k for k, name in enumerate(mocap.STORED_JOINTS)}
    names = skeleton.joint_names
    start = np.array([index[names[j]] for j in skeleton.part_start])
    end = np.array([index[names[j]] for j in skeleton.part_end])
    return start, end


def clip_lengths(positions: np.ndarray, skeleton) -> np.ndarray:
    """(P,) mean part lengths of a clip (stored joints, (T, 19, 3))."""
    start, end = part_joints(skeleton)
    return np.linalg.norm(positions[:, end] - positions[:, start], axis=2).mean(axis=0)


def symmetric(skeleton, values: np.ndarray) -> np.ndarray:
    """Copy each symmetric pair's first part onto its second (left = right)."""
    values = np.array(values, dtype=float)
    for a, b in skeleton.symmetric_parts:
        values[b] = values[a]
    return values


def twin_build(rng: np.random.Generator, build: np.ndarray, skeleton, difference: float,
               kind: str) -> np.ndarray:
    """Return a build ``difference`` (mean relative) away from ``build``: by size or shape."""
    if kind == 'size':
        direction = np.full(build.size, rng.choice((-1.0, 1.0)))
    else:  # proportions: part changes of zero mean log, at the same overall size
        direction = symmetric(skeleton, rng.normal(0.0, 1.0, build.size))
        direction -= direction.mean()
    low, high = 0.0, 1.0
    for _ in range(60):  # bisect the step to the exact mean difference
        step = 0.5 * (low + high)
        if build_difference(build * np.exp(step * direction), build) < difference:
            low = step
        else:
            high = step
    return build * np.exp(0.5 * (low + high) * direction)


def repose(positions: np.ndarray, skeleton, lengths: np.ndarray) -> np.ndarray:
    """Re-pose a clip (T, 19, 3) to part ``lengths`` (top-down, each part's mean scaled)."""
    start, end = part_joints(skeleton)
    scale = lengths / clip_lengths(positions, skeleton)
    out = positions.copy()
    for part in skeleton.topdown:
        a, b = start[part], end[part]
        out[:, b] = out[:, a] + scale[part] * (positions[:, b] - positions[:, a])
    return out
