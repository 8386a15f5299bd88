"""
Train the pose prior (``solvers/pose_prior.py``) on motion capture and write its data file.

For every built-in human preset, the training clips are converted to the preset's joints, and
for each part the 6-vectors (parent direction, own direction) in the body frame are pooled
with the mirrored ones of its left/right twin (x -> -x in the body frame), then fitted by a
Gaussian mixture (EM, full covariances, a small floor on the variances). Parts at the top of
the tree (no parent) get a 3-vector mixture of their own direction as well, which is also the
fallback for a part whose parent is not in the prior.

Run: ``python -m jointed_motion_ros.tools.train_pose_prior [--out config/pose_prior.npz]``.
Only the mocap ``train`` and ``prior`` splits are used; the benchmark split and the reserved
subjects never are.
"""

import argparse
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from jointed_motion_ros.skeleton import load_skeleton, Skeleton
from jointed_motion_ros.solvers.pose_prior import (body_frames, BODY_JOINTS, Key, mirror_name,
                                                   part_key, save_models)
from jointed_motion_ros.solvers.robust_anatomy import canonical
import numpy as np

PRESETS = ('h36m17', 'coco17', 'body25')
COMPONENTS = 8
VARIANCE_FLOOR = 2e-3
MAX_SAMPLES = 30000


def fit_mixture(data: np.ndarray, components: int, rng: np.random.Generator,
                iterations: int = 60) -> dict:
    """Return EM-fitted mixture parameters (weights, means, covs) of (N, D) samples."""
    count, dim = data.shape
    components = max(1, min(components, count // (4 * dim)))
    means = data[rng.choice(count, components, replace=False)].copy()
    for _ in range(3):  # a few k-means steps for a start
        labels = np.argmin(((data[:, None, :] - means) ** 2).sum(-1), axis=1)
        for k in range(components):
            if np.any(labels == k):
                means[k] = data[labels == k].mean(axis=0)
    covs = np.repeat(np.cov(data.T)[None] + VARIANCE_FLOOR * np.eye(dim), components, axis=0)
    weights = np.full(components, 1.0 / components)
    for _ in range(iterations):
        log_r = _log_responsibility_terms(data, weights, means, covs)
        top = log_r.max(axis=1, keepdims=True)
        resp = np.exp(log_r - top)
        resp /= resp.sum(axis=1, keepdims=True)
        mass = resp.sum(axis=0) + 1e-9
        weights = mass / count
        means = (resp.T @ data) / mass[:, None]
        for k in range(components):
            diff = data - means[k]
            covs[k] = (resp[:, k, None] * diff).T @ diff / mass[k] + VARIANCE_FLOOR * np.eye(dim)
    return {'weights': weights, 'means': means, 'covs': covs}


def _log_responsibility_terms(data: np.ndarray, weights: np.ndarray, means: np.ndarray,
                              covs: np.ndarray) -> np.ndarray:
    """Return (N, K) log(weight_k N(x_n; mean_k, cov_k))."""
    out = np.empty((data.shape[0], len(weights)))
    for k in range(len(weights)):
        diff = data - means[k]
        inverse = np.linalg.inv(covs[k])
        _, logdet = np.linalg.slogdet(covs[k])
        maha = np.einsum('nd,de,ne->n', diff, inverse, diff)
        constant = logdet + data.shape[1] * np.log(2 * np.pi)
        out[:, k] = np.log(weights[k] + 1e-300) - 0.5 * (maha + constant)
    return out


def part_directions(skeleton: Skeleton, joints: np.ndarray) -> np.ndarray:
    """Return (N, P, 3) unit part directions in the body frame of (N, J, 3) joint arrays."""
    index = {canonical(name): i for i, name in enumerate(skeleton.joint_names)}
    frames = body_frames(joints, [index[name] for name in BODY_JOINTS])
    vectors = joints[:, skeleton.part_end] - joints[:, skeleton.part_start]
    vectors /= np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.einsum('nij,npj->npi', frames, vectors)


def training_samples(skeleton: Skeleton, joints: np.ndarray) -> Dict[Key, np.ndarray]:
    """Return the samples of every part key of ``skeleton``: own and mirrored twin's."""
    u = part_directions(skeleton, joints)
    u = u[np.isfinite(u).all(axis=(1, 2))]
    mirrored = u * np.array([-1.0, 1.0, 1.0])
    names = skeleton.joint_names
    by_names = {}
    for part in range(skeleton.num_parts):
        by_names[(canonical(names[skeleton.part_start[part]]),
                  canonical(names[skeleton.part_end[part]]))] = part
    samples: Dict[Key, np.ndarray] = {}
    for part in range(skeleton.num_parts):
        start, end = int(skeleton.part_start[part]), int(skeleton.part_end[part])
        parent = int(skeleton.parent_part[part])
        twin = by_names.get((mirror_name(canonical(names[start])),
                             mirror_name(canonical(names[end]))), part)
        alone = part_key(names, None, (start, end))
        samples[alone] = np.concatenate([u[:, part], mirrored[:, twin]])
        if parent >= 0:
            joints_of_parent = (int(skeleton.part_start[parent]),
                                int(skeleton.part_end[parent]))
            twin_parent = int(skeleton.parent_part[twin])
            if twin_parent < 0:
                continue
            key = part_key(names, joints_of_parent, (start, end))
            own = np.concatenate([u[:, parent], u[:, part]], axis=1)
            other = np.concatenate([mirrored[:, twin_parent], mirrored[:, twin]], axis=1)
            samples[key] = np.concatenate([own, other])
    return samples


def train(clips: Sequence[np.ndarray], clip_names: Sequence[str],
          presets: Sequence[str] = PRESETS, seed: int = 0,
          convert=None) -> Dict[Key, dict]:
    """Return the mixtures of every preset's parts, from (T, J_mocap, 3) training clips."""
    rng = np.random.default_rng(seed)
    models: Dict[Key, dict] = {}
    for preset in presets:
        skeleton = load_skeleton(preset)
        joints = np.concatenate([convert(clip, name, skeleton)
                                 for clip, name in zip(clips, clip_names)])
        for key, data in training_samples(skeleton, joints).items():
            if key in models:
                continue
            if len(data) > MAX_SAMPLES:
                data = data[rng.choice(len(data), MAX_SAMPLES, replace=False)]
            models[key] = fit_mixture(data, COMPONENTS, rng)
    return models


def main(argv: Optional[List[str]] = None) -> int:
    """Train on the mocap train split and write the prior's data file."""
    from jointed_motion_ros.tools import mocap
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', default=str(Path(__file__).resolve().parents[2]
                                             / 'config' / 'pose_prior.npz'))
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    clips = [clip for split in ('train', 'prior') for clip in mocap.load_clips(split=split)]
    models = train([clip.positions for clip in clips], [clip.name for clip in clips],
                   seed=args.seed, convert=mocap_converter())
    meta = {'source': 'CMU Graphics Lab Motion Capture Database, train and prior splits of '
                      'data/mocap',
            'clips': ','.join(clip.name for clip in clips), 'components': str(COMPONENTS)}
    save_models(Path(args.out), models, meta)
    print(f'wrote {args.out}: {len(models)} mixtures from {len(clips)} clips, '
          f'{sum(len(clip.positions) for clip in clips)} frames')
    return 0


def mocap_converter():
    """Return ``convert(joints, name, skeleton)`` mapping mocap joints to a preset's order."""
    from jointed_motion_ros.tools import mocap

    def convert(joints: np.ndarray, name: str, skeleton: Skeleton) -> np.ndarray:
        return mocap.to_preset(joints, skeleton)
    return convert


if __name__ == '__main__':
    raise SystemExit(main())
