"""
Every joint's depth sample as evidence for its side (pure numpy, no ROS).

With ``reference_depth_source: depth_image`` the pipeline reads a robust depth (a window
median) at every present joint's pixel: ``FrameObservation.joint_depths``, NaN where no valid
sample. A sample is the first surface on the joint's viewing ray, so it says one of two
things (occlusion-aware):

* the joint is seen: its own limb is the surface, and the joint centre is about a limb radius
  behind it (sample ~ z - radius, Gaussian in the sensor noise and the spread of radii);
* the joint is hidden: something nearer is seen (an arm in front of the chest), which only
  bounds the joint from the front: it is at or behind that surface (uniform there).

A joint in front of its seen surface is impossible but for a bad sample (a window straddling
an edge reads the background): a small outlier share keeps that cost bounded.
:func:`depth_cost` is the negative log-likelihood of the samples for each whole-body
hypothesis (the robust solver adds it to the body's cost, so a wrong reflection loses at
once); :func:`place` then puts every seen joint at its sample (and the hidden ones where their
parent's move takes them), deciding seen or hidden by the body itself: a joint is hidden where
another part of the chain-placed body crosses its ray in front of it, at the sample's depth.
"""

from functools import lru_cache
import math
from typing import Optional, Sequence

import numpy as np

JOINT_RADIUS = 0.06
"""Typical distance (m) from a joint centre to the surface seen in front of it (unknown names)."""
RADIUS_SPREAD = 0.03
"""Its one-sigma spread over a person's joints (wrist 0.035 m ... pelvis 0.11 m)."""
NAMED_RADII = (('midhip', 0.11), ('pelvis', 0.11), ('spine', 0.11), ('thorax', 0.11),
               ('hip', 0.09), ('knee', 0.07), ('ankle', 0.05), ('heel', 0.03), ('toe', 0.02),
               ('neck', 0.08), ('head', 0.09), ('nose', 0.01), ('eye', 0.01), ('ear', 0.02),
               ('shoulder', 0.06), ('elbow', 0.045), ('wrist', 0.035))
"""An adult's depth (m) from the skin in front of a joint to its centre, by a word of its name
(the first that appears in the lower-cased name; a nose or an eye is on the surface)."""
NAMED_SPREAD = 0.015
"""The one-sigma spread (m) of a named joint's radius over people, poses and clothes."""
SENSOR_NOISE = 0.003
"""One-sigma error (m) of a sample at depth z: SENSOR_NOISE * z^2 (a stereo or structured-light
pixel; a window median is hardly better where it straddles a limb's edge)."""
SEEN, HIDDEN, OUTLIER = 0.7, 0.28, 0.02
"""Prior shares of a sample showing the joint, an occluder, or nothing sensible."""
SPAN = 1.5
"""Depth range (m) over which an occluder's (and an outlier's) depth is spread uniformly."""
OCCLUDER_MATCH = 0.2
"""A sample within this (m) of another part's surface on the joint's ray is that part's."""
FAR_BEHIND = 0.5
"""A sample this far (m) behind the chain's joint is what lies past a thin limb's edge."""
FAR_FRONT = 0.3
"""A sample this far (m) in front of the chain's joint, where no part of the body is, is of
something else in front (seen only if the part's length from the parent fits at it)."""
LENGTH_FIT = 0.05
"""How well (m) a part's length from its parent must fit at the sample to call it seen."""
"""A sample this far (m) behind the chain's joint is what lies past a thin limb's edge."""
SEGMENT_POINTS = 9
"""Points along each part at which the occlusion test meets its capsule."""


@lru_cache(maxsize=16)
def joint_radii(names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Return (J,) radii and (J,) their one-sigma spreads (m) for a tuple of joint names."""
    radii, spreads = [], []
    for name in names:
        lower = name.lower()
        found = [radius for word, radius in NAMED_RADII if word in lower]
        radii.append(found[0] if found else JOINT_RADIUS)
        spreads.append(NAMED_SPREAD if found else RADIUS_SPREAD)
    return np.array(radii), np.array(spreads)


def sample_sigma(samples: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """Return the one-sigma spread (m) of ``sample + radius`` about the joint centre's depth."""
    noise = SENSOR_NOISE * samples * samples
    return np.sqrt(noise * noise + spread * spread)


def joint_nll(depths: np.ndarray, samples: np.ndarray, radii: np.ndarray,
              spread: np.ndarray) -> np.ndarray:
    """
    Return the negative log-likelihood of each sample given joint depths (broadcast).

    0 where the sample or the depth is not finite (no evidence).
    """
    sigma = sample_sigma(samples, spread)
    gap = (depths - radii - samples) / sigma     # > 0: joint behind the surface
    with np.errstate(invalid='ignore', over='ignore'):
        seen = SEEN * np.exp(-0.5 * gap * gap) / (math.sqrt(2.0 * math.pi) * sigma)
        behind = 0.5 * (1.0 + _erf(gap / math.sqrt(2.0)))
        likelihood = seen + (HIDDEN * behind + OUTLIER) / SPAN
        nll = -np.log(likelihood)
    return np.where(np.isfinite(nll), nll, 0.0)


def depth_cost(depths: np.ndarray, samples: Optional[np.ndarray], names: Sequence[str],
               skip: int = -1) -> np.ndarray:
    """
    Return (H,) summed negative log-likelihoods of the samples for (H, J) hypothesis depths.

    ``names``: the joints' names (a tuple: their radii); ``skip``: a joint left out (the
    reference, whose depth every hypothesis shares).
    """
    if samples is None:
        return np.zeros(depths.shape[0])
    samples = np.asarray(samples, dtype=float)
    use = np.isfinite(samples) & (samples > 0.0)
    if 0 <= skip < use.size:
        use[skip] = False
    if not use.any():
        return np.zeros(depths.shape[0])
    radii, spread = joint_radii(tuple(names))
    nll = joint_nll(depths[:, use], samples[use], radii[use], spread[use])
    cost = np.add.reduce(nll, axis=1)
    return cost - cost.min() if np.isfinite(cost).all() else np.nan_to_num(cost)


def _erf(x: np.ndarray) -> np.ndarray:
    """Return erf(x) (Abramowitz-Stegun 7.1.26, |error| < 1.5e-7) without scipy."""
    sign = np.sign(x)
    a = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    poly = 1.061405429
    for coefficient in (-1.453152027, 1.421413741, -0.284496736, 0.254829592):
        poly = coefficient + t * poly
    poly = poly * t
    return sign * (1.0 - poly * np.exp(-a * a))


def occluder_depths(joints: np.ndarray, directions: np.ndarray, part_start: np.ndarray,
                    part_end: np.ndarray, part_radii: np.ndarray) -> np.ndarray:
    """
    Return (J,) the depth of the nearest surface of another part on each joint's ray.

    Each part is a capsule of ``part_radii`` (P,) m about its two placed joints (met at
    ``SEGMENT_POINTS`` points along it); the parts a joint belongs to are not its occluders.
    Infinite where nothing crosses the ray (or the joints or the ray are not finite).
    """
    num_joints = len(joints)
    with np.errstate(invalid='ignore', divide='ignore'):
        unit = directions / np.linalg.norm(directions, axis=1, keepdims=True)
        steps = np.linspace(0.0, 1.0, SEGMENT_POINTS)
        start, end = joints[part_start], joints[part_end]
        points = start[:, None, :] + steps[None, :, None] * (end - start)[:, None, :]
        along = np.einsum('jk,pnk->jpn', unit, points)
        across = np.einsum('pnk,pnk->pn', points, points)[None] - along * along
        reach = (part_radii * part_radii)[None, :, None]
        hit = across < reach
        depth = (along - np.sqrt(np.maximum(reach - across, 0.0))) * unit[:, 2, None, None]
    joint = np.arange(num_joints)[:, None]
    own = (part_start[None, :] == joint) | (part_end[None, :] == joint)
    depth = np.where(hit & ~own[:, :, None] & np.isfinite(depth) & (depth > 0.0), depth,
                     np.inf)
    return depth.min(axis=(1, 2)) if depth.size else np.full(num_joints, np.inf)


def place(joints: np.ndarray, directions: np.ndarray, samples: Optional[np.ndarray],
          skeleton) -> np.ndarray:
    """
    Return ``joints`` (J, 3) moved along their rays by their depth samples, occlusion-aware.

    A joint is *hidden* where another part of the body as placed (capsules of the joints'
    radii) crosses its ray in front of it, within OCCLUDER_MATCH of the sample: the sample is
    that part's; or where its sample is FAR_FRONT in front of it and its part's length does
    not fit there (something else hides it). Every other joint with a sample is *seen* and
    goes to ``sample + radius`` (unless the sample lies FAR_BEHIND it: the background past a
    thin limb's edge). The joints that are not seen follow their parent's move (top-down),
    and a hidden joint in front of its occluder's surface is pushed behind it. The reference
    joint too is seen.
    """
    if samples is None:
        return joints
    samples = np.asarray(samples, dtype=float)
    radii, _ = joint_radii(tuple(skeleton.joint_names))
    start = np.asarray(skeleton.part_start, dtype=np.intp)
    end = np.asarray(skeleton.part_end, dtype=np.intp)
    z = joints[:, 2]
    with np.errstate(invalid='ignore'):
        target = samples + radii
        occluder = occluder_depths(joints, directions, start, end, radii[end])
        hidden = np.isfinite(occluder) & (np.abs(samples - occluder) < OCCLUDER_MATCH) & \
            (occluder < z - radii)
        usable = np.isfinite(target) & (samples > 0.0) & np.isfinite(z) & (z > 0.0)
        # Far in front with no part of the body there: something else (a table, another
        # person) hides the joint, unless its part's length from the parent fits there too.
        far = usable & ~hidden & (target - z < -FAR_FRONT)
        for part in np.flatnonzero(far[end]).tolist():
            parent, child = start[part], end[part]
            at = joints[child] + (target[child] - z[child]) / directions[child, 2] * \
                directions[child]
            length = np.linalg.norm(joints[child] - joints[parent])
            if abs(np.linalg.norm(at - joints[parent]) - length) < LENGTH_FIT:
                far[child] = False
        hidden |= far
        seen = usable & ~hidden & (target - z < FAR_BEHIND)
        new_z = np.where(seen, target, z)
    for part in skeleton.topdown:
        parent, joint = start[part], end[part]
        if seen[joint]:
            continue
        moved = new_z[joint] + (new_z[parent] - z[parent])
        if usable[joint] and hidden[joint] and moved < samples[joint] + 0.5 * radii[joint]:
            moved = target[joint]   # hidden: behind its occluder's surface
        if np.isfinite(moved):
            new_z[joint] = moved
    with np.errstate(invalid='ignore', divide='ignore'):
        step = (new_z - z) / directions[:, 2]   # along the ray
    good = np.isfinite(step) & (new_z > 0.0)
    out = joints.copy()
    out[good] = joints[good] + step[good, None] * directions[good]
    return out
