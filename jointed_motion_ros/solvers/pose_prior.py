"""
A learned human pose prior: each part's direction in the body frame, given its parent's.

The depth mirror of a part is invisible in one image; what tells the two apart is how people
hold themselves. The prior is learned from motion capture (``tools/train_pose_prior.py``):
for each part of a human skeleton, a Gaussian mixture over the 6-vector of its parent part's
unit direction and its own, both in the body frame (left, forward, up from the hips and the
shoulders), so ``log p(u_k | u_parent) = log p(u_parent, u_k) - log p(u_parent)``. Parts whose
parent is unknown to the prior get the 3-vector mixture of their own direction. Left and right
are learned together (a mirror in the body frame), which doubles the data and keeps the two
sides one model.

Parts and parents are keyed by their joints' canonical names (``robust_anatomy.canonical``), so
any skeleton naming its joints like the built-in presets gets the prior of the parts it shares
with them. The data file is plain numpy (``config/pose_prior.npz``); nothing but numpy reads it.
"""

import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from jointed_motion_ros.errors import JointedMotionError
from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.robust_anatomy import canonical
import numpy as np

BODY_JOINTS = ('lhip', 'rhip', 'lshoulder', 'rshoulder')
"""Canonical names of the four joints that span the body frame."""
FLOOR = -6.0
"""Log density (per part) below which a direction counts as merely unusual, not impossible."""
Key = Tuple[str, str, str, str]  # parent start, parent end, start, end ('' = no parent)


def default_prior_path() -> Path:
    """Return the shipped prior: the package's share dir when installed, else the source tree."""
    here = Path(__file__).resolve()
    candidates = [here.parents[2] / 'config' / 'pose_prior.npz']
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('jointed_motion_ros'))
        candidates.insert(0, share / 'config' / 'pose_prior.npz')
    except Exception:  # noqa: BLE001 - no ament index (plain checkout, tests): the source tree
        pass
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return candidates[-1]


def mirror_name(name: str) -> str:
    """Return the canonical name of the other side's joint ('lknee' <-> 'rknee')."""
    if name[:1] == 'l' and name not in ('lower',):
        return 'r' + name[1:]
    if name[:1] == 'r':
        return 'l' + name[1:]
    return name


def part_key(names: Sequence[str], parent: Optional[Tuple[int, int]],
             part: Tuple[int, int]) -> Key:
    """Return the prior's key of a part (start, end joint indices) below its parent part."""
    parent_names = ('', '') if parent is None else (canonical(names[parent[0]]),
                                                    canonical(names[parent[1]]))
    return parent_names + (canonical(names[part[0]]), canonical(names[part[1]]))


def body_frames(joints: np.ndarray, body: Sequence[int]) -> np.ndarray:
    """
    Return (..., 3, 3) body frames, rows left, forward, up, of (..., J, 3) joints.

    ``body`` holds the indices of the left hip, right hip, left shoulder and right shoulder.
    Left is the mean of the hip and shoulder lines, up the hips' midpoint to the shoulders'
    made perpendicular to it, forward = left x up (right-handed). NaN where a joint is NaN.
    """
    return frames_of(*(joints[..., index, :] for index in body))


def frames_of(l_hip: np.ndarray, r_hip: np.ndarray, l_sh: np.ndarray,
              r_sh: np.ndarray) -> np.ndarray:
    """Return (..., 3, 3) body frames (``body_frames``) of the four joints' (..., 3) places."""
    left = (l_hip - r_hip) + (l_sh - r_sh)
    left /= np.sqrt(np.einsum('...i,...i->...', left, left))[..., None]
    up = (l_sh + r_sh) - (l_hip + r_hip)
    up *= 0.5
    up -= np.einsum('...i,...i->...', up, left)[..., None] * left
    up /= np.sqrt(np.einsum('...i,...i->...', up, up))[..., None]
    # left x up, written out (np.cross costs several times as much at these sizes)
    forward = left[..., _NEXT] * up[..., _AFTER]
    forward -= left[..., _AFTER] * up[..., _NEXT]
    return np.stack([left, forward, up], axis=-2)


def _depth_axis(l_hip: list, r_hip: list, l_sh: list, r_sh: list) -> tuple:
    """Return the depth (z) components of ``frames_of``'s left, forward and up (floats)."""
    left = [(a - b) + (c - d) for a, b, c, d in zip(l_hip, r_hip, l_sh, r_sh)]
    up = [0.5 * ((c + d) - (a + b)) for a, b, c, d in zip(l_hip, r_hip, l_sh, r_sh)]
    norm = math.sqrt(left[0] * left[0] + left[1] * left[1] + left[2] * left[2])
    if not norm > 0.0:
        return (math.nan,) * 3
    left = [v / norm for v in left]
    along = up[0] * left[0] + up[1] * left[1] + up[2] * left[2]
    up = [u - along * v for u, v in zip(up, left)]
    norm = math.sqrt(up[0] * up[0] + up[1] * up[1] + up[2] * up[2])
    if not norm > 0.0:
        return (math.nan,) * 3
    up = [v / norm for v in up]
    return left[2], left[0] * up[1] - left[1] * up[0], up[2]


_NEXT = np.array([1, 2, 0])
_AFTER = np.array([2, 0, 1])
_ROLLED = np.array([0, 1, 2, 0, 1])
_ROWS6, _COLS6 = np.triu_indices(6)


class _Mixture:
    """
    One Gaussian mixture, evaluated as a matrix product of quadratic features.

    ``log(w_k N(x; m_k, C_k)) = phi(x) @ table[:, k]`` with ``phi(x)`` = the products
    ``x_i x_j`` (i <= j), then ``x_i``, then 1: one BLAS product for many inputs at once.
    """

    def __init__(self, weights: np.ndarray, means: np.ndarray, covs: np.ndarray) -> None:
        """Precompute the feature table of (K,) weights, (K, D) means, (K, D, D) covs."""
        dim = means.shape[-1]
        precision = np.linalg.inv(covs)
        _, logdet = np.linalg.slogdet(covs)
        with np.errstate(divide='ignore'):
            log_norm = np.log(weights) - 0.5 * (logdet + dim * np.log(2.0 * np.pi))
        self.rows, self.cols = np.triu_indices(dim)
        quadratic = precision[:, self.rows, self.cols] * np.where(self.rows == self.cols,
                                                                  1.0, 2.0)
        linear = np.einsum('kij,kj->ki', precision, means)
        constant = np.einsum('ki,ki->k', linear, means)
        self.table = np.concatenate([-0.5 * quadratic, linear,
                                     (log_norm - 0.5 * constant)[:, None]], axis=1).T


class PosePrior:
    """The learned prior, bound to one skeleton: ``cost`` of many pose hypotheses at once."""

    def __init__(self, skeleton: Skeleton, models: Dict[Key, dict], weight: float = 1.0) -> None:
        """Bind the mixtures ``models`` (by key) to the parts of ``skeleton`` that have one."""
        names = skeleton.joint_names
        index = {canonical(name): i for i, name in enumerate(names)}
        self.weight = float(weight)
        self.body = [index.get(name) for name in BODY_JOINTS]
        self.enabled = all(joint is not None for joint in self.body)
        self.parts: List[int] = []
        self.parents: List[int] = []
        self.conditional: List[bool] = []
        chosen = []
        self.second_moments = np.full((skeleton.num_parts, 3, 3), np.nan)
        for part in range(skeleton.num_parts):
            start, end = int(skeleton.part_start[part]), int(skeleton.part_end[part])
            parent = int(skeleton.parent_part[part])
            joints = None if parent < 0 else (int(skeleton.part_start[parent]),
                                              int(skeleton.part_end[parent]))
            key = part_key(names, joints, (start, end))
            model = models.get(key)
            if model is None:
                key = part_key(names, None, (start, end))
                model = models.get(key)
                parent = -1
            if model is not None:
                self.parts.append(part)
                self.parents.append(parent)
                self.conditional.append(parent >= 0)
                chosen.append(model)
                self.second_moments[part] = _own_second_moment(model)
        self.enabled = self.enabled and bool(self.parts)
        self._start = np.asarray(skeleton.part_start, dtype=np.intp)
        self._num_joints = len(names)
        self._end = np.asarray(skeleton.part_end, dtype=np.intp)
        self._build(chosen)

    def _build(self, chosen: List[dict]) -> None:
        """
        Stack every part's tables over the 28 quadratic features of (parent, own) 6-vectors.

        ``_tables[row]`` (2K, 28): the first K rows give the joint (or own) density's
        terms, the last K the parent marginal's (one zero term where there is none), so
        ``log p(own | parent)`` is one matrix product and two log-sum-exps.
        """
        components = max(len(model['weights']) for model in chosen) if chosen else 1
        self._row = {part: row for row, part in enumerate(self.parts)}
        empty = _padded(np.zeros((28, 0)), components)
        empty[-1, 0] = 0.0  # log 1: the density of "no parent"
        tables = []
        for parent, model in zip(self.parents, chosen):
            w, m, c = (model[name] for name in ('weights', 'means', 'covs'))
            if parent >= 0:
                joint = _padded(_Mixture(w, m, c).table, components)
                marginal = _lifted(_padded(_Mixture(w, m[:, :3], c[:, :3, :3]).table,
                                           components), 0)
            else:
                joint = _lifted(_padded(_Mixture(w, m, c).table, components), 3)
                marginal = empty
            tables.append(np.concatenate([joint, marginal], axis=1))
        stacked = np.stack(tables) if tables else np.zeros((0, 28, 2 * components))
        self._tables = np.ascontiguousarray(stacked.transpose(0, 2, 1))
        self._components = components
        self._stacked: Dict[tuple, np.ndarray] = {}  # the tables of a list of rows, stacked
        self._parent_of = np.array(self.parents, dtype=np.intp)
        self._with_parent = np.array(self.conditional, dtype=bool)
        self._cost_indices()

    def _cost_indices(self) -> None:
        """
        Precompute ``cost``'s gathers.

        ``_direction_rows`` (2, 3 P + 12): rows (``axis * J + joint``) of axis-major joints;
        the first holds every axis's part ends, left hip and shoulder, then the left hip's,
        then the left shoulder's three axes; the second the same with the part starts and the
        right side. ``_feature_first`` and ``_feature_second`` (n, 28): the rows of (3 P + 1)
        axis-major directions and a row of ones whose products are each model's features (the
        parent's direction, or the part's own, then the part's).
        """
        parts = len(self._start)
        body = self.body if self.enabled else [0, 0, 0, 0]
        joints = self._num_joints
        rows = []
        for ends, hip, shoulder in ((self._end, body[0], body[2]),
                                    (self._start, body[1], body[3])):
            items = np.concatenate([ends, [hip, shoulder]])
            rows.append(np.concatenate([axis * joints + items for axis in range(3)]
                                       + [[axis * joints + hip for axis in range(3)]]
                                       + [[axis * joints + shoulder for axis in range(3)]]))
        self._direction_rows = np.array(rows, dtype=np.intp)
        ones = 3 * parts
        first, second = [], []
        for part, parent in zip(self.parts, self.parents):
            above = parent if parent >= 0 else part
            x = [axis * parts + row for row in (above, part) for axis in range(3)]
            first.append([x[a] for a in _ROWS6] + x + [ones])
            second.append([x[b] for b in _COLS6] + [ones] * 7)
        shape = (len(first), 28)
        self._feature_first = np.array(first, dtype=np.intp).reshape(shape)
        self._feature_second = np.array(second, dtype=np.intp).reshape(shape)

    def depth_spread(self, joints: np.ndarray) -> np.ndarray:
        """
        Return (..., P) E[u_z^2]: each part's mean squared depth component of its direction.

        The prior's second moment of the part's own direction in the body frame of the
        (..., J, 3) ``joints``, turned into the camera frame (z: the optical axis). NaN for a
        part without a model, and where the joints span no body frame.
        """
        if joints.ndim == 2:  # one pose: the frame's depth components in plain floats
            depth_axis = np.array(_depth_axis(*(joints[index].tolist() for index in self.body)))
            return np.matmul(self.second_moments, depth_axis) @ depth_axis
        with np.errstate(invalid='ignore', divide='ignore'):
            frames = body_frames(joints, self.body)  # rows: left, forward, up (camera axes)
        depth_axis = frames[..., :, 2]  # the optical axis in body coordinates
        return np.einsum('...i,pij,...j->...p', depth_axis, self.second_moments, depth_axis)

    def directions(self, joints: np.ndarray, parts: Sequence[int]) -> np.ndarray:
        """Return (..., len(parts), 3) unit directions in the body frame of (..., J, 3)."""
        frames = body_frames(joints, self.body)
        index = np.asarray(parts, dtype=np.intp)
        vectors = joints[..., self._end[index], :] - joints[..., self._start[index], :]
        vectors /= np.sqrt(np.sum(vectors * vectors, axis=-1, keepdims=True))
        return np.matmul(vectors, np.swapaxes(frames, -1, -2))

    def conditioned_on(self, part: int) -> int:
        """Return the part whose direction ``part``'s model is conditioned on (-1: none)."""
        row = self._row.get(int(part))
        return -1 if row is None else int(self._parent_of[row])

    def part_log_density(self, joints: np.ndarray,
                         parts: Optional[Sequence[int]] = None) -> np.ndarray:
        """
        Return (..., len(parts)) log p(part direction | parent's) of (..., J, 3) joints.

        ``parts`` default to all the skeleton's; a part without a model gives 0, and a value
        below FLOOR (an unusual pose, or NaN joints) gives FLOOR or 0.
        """
        wanted = list(range(len(self._start))) if parts is None else [int(p) for p in parts]
        if not self.enabled:
            return np.zeros(joints.shape[:-2] + (len(wanted),))
        above_parts = [self.conditioned_on(part) for part in wanted]
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            u = self.directions(joints, wanted + [p if p >= 0 else q
                                                  for p, q in zip(above_parts, wanted)])
        return self.density(u[..., :len(wanted), :], u[..., len(wanted):, :], wanted)

    def density(self, own: np.ndarray, above: np.ndarray, parts: Sequence[int]) -> np.ndarray:
        """
        Return (..., n) log densities of parts' body-frame unit directions ``own`` (..., n, 3).

        ``above`` (..., n, 3) holds the directions of the parts they are conditioned on
        (``conditioned_on``; for the others anything finite, e.g. ``own`` again). Parts
        without a model give 0, values below FLOOR give FLOOR, NaN directions give 0.
        """
        out = np.zeros(own.shape[:-1])
        columns = [c for c, part in enumerate(parts) if int(part) in self._row]
        if not self.enabled or not columns:
            return out
        rows = tuple(self._row[int(parts[c])] for c in columns)
        tables = self._stacked.get(rows)
        if tables is None:
            tables = self._stacked[rows] = self._tables[list(rows)]
        if len(columns) < len(parts):
            own, above = own[..., columns, :], above[..., columns, :]
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            value = self._log_conditional(own, above, tables)
        if len(columns) == len(parts):
            return value
        out[..., columns] = value
        return out

    def cost(self, joints: np.ndarray) -> np.ndarray:
        """Return the (...,) negative log prior of (..., J, 3) joint hypotheses, weighted."""
        if not self.enabled or self.weight <= 0.0:
            return np.zeros(joints.shape[:-2])
        if joints.shape[-2] != self._num_joints:  # the gathers' rows count this skeleton's
            raise ValueError(f'pose prior: {joints.shape[-2]} joints given, the skeleton has '
                             f'{self._num_joints}')
        flat = joints.reshape((-1,) + joints.shape[-2:])
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            directions = self._directions_by_part(flat)
            # The features (_log_density_rows') as products of two rows of the directions,
            # axis-major, and a row of ones: one gather per operand.
            lifted = np.empty((directions.shape[1] * directions.shape[2] + 1, len(flat)))
            lifted[-1] = 1.0
            lifted[:-1] = directions.reshape(len(flat), -1).T
            features = np.multiply(np.take(lifted, self._feature_first, axis=0),
                                   np.take(lifted, self._feature_second, axis=0))
            value = self._log_density_features(features, self._tables)
        return (-self.weight * np.add.reduce(value, axis=0)).reshape(joints.shape[:-2])

    def _directions_by_part(self, flat: np.ndarray) -> np.ndarray:
        """
        Return (R, 3, P) every part's body-frame unit direction in (R, J, 3) hypotheses.

        The operations of ``frames_of`` and ``directions``, worked out axis-major, (3, ..., R),
        and batched: the part vectors and the body's joint differences in one gather and
        subtraction, normalised together, einsum's three-term sums written out in its order
        (x0 + x2, then + x1). The product takes the frames and vectors in ``directions``'
        memory layouts (the matrix product's sums depend on them).
        """
        parts, count = len(self._start), len(flat)
        by_axis = np.ascontiguousarray(flat.transpose(2, 1, 0)).reshape(-1, count)  # (3 J, R)
        minuends, subtrahends = np.take(by_axis, self._direction_rows, axis=0)
        # (3, P + 2, R): every part's end - start, then l_hip - r_hip, l_sh - r_sh
        split = 3 * parts + 6
        vectors = (minuends[:split] - subtrahends[:split]).reshape(3, parts + 2, count)
        hips_shoulders = minuends[split:] + subtrahends[split:]  # l_hip + r_hip, l_sh + r_sh
        vectors[:, parts] += vectors[:, parts + 1]  # left, unnormalised
        vectors /= np.sqrt(_dot_axes(vectors, vectors))  # (the last row is not used)
        units = vectors
        # left and up with their first two axes again after the third (rolled axes: views)
        left = np.take(units[:, parts], _ROLLED, axis=0)
        rolled_up = np.empty((5, count))
        up = np.subtract(hips_shoulders[3:], hips_shoulders[:3], out=rolled_up[:3])
        up *= 0.5
        along = _dot_axes(up, left[:3])
        along += 0.0  # einsum adds its sum to a zeroed output (so -0.0 becomes 0.0)
        up -= along * left[:3]
        up /= np.sqrt(_dot_axes(up, up))
        rolled_up[3:] = up[:2]
        frames = np.empty((count, 3, 3))
        by_row = frames.transpose(1, 2, 0)  # (row, axis, R)
        by_row[0] = left[:3]
        by_row[2] = up
        # forward = left x up: left[_NEXT] * up[_AFTER] - left[_AFTER] * up[_NEXT]
        forward = np.multiply(left[1:4], rolled_up[2:5], out=by_row[1])
        forward -= left[2:5] * rolled_up[1:4]
        by_part = np.empty((parts, count, 3))
        by_part.transpose(2, 0, 1)[...] = units[:, :parts]
        return np.matmul(frames, by_part.transpose(1, 2, 0))

    def _log_conditional(self, own: np.ndarray, above: np.ndarray,
                         tables: np.ndarray) -> np.ndarray:
        """Return (..., n) the floored log densities of ``own`` given ``above`` (..., n, 3)."""
        lead = own.shape[:-2]
        n = own.shape[-2]
        x = np.concatenate([above, own], axis=-1).reshape(-1, n, 6)
        x = np.ascontiguousarray(x.transpose(1, 2, 0))
        return self._log_density_rows(x, tables).T.reshape(lead + (n,))

    def _log_density_rows(self, x: np.ndarray, tables: np.ndarray) -> np.ndarray:
        """Return (n, R) the floored log densities of (n, 6, R) (parent, own) directions."""
        n, rows = x.shape[0], x.shape[2]
        features = np.empty((n, 28, rows))
        np.multiply(x[:, _ROWS6], x[:, _COLS6], out=features[:, :21])
        features[:, 21:27] = x
        features[:, 27] = 1.0
        return self._log_density_features(features, tables)

    def _log_density_features(self, features: np.ndarray, tables: np.ndarray) -> np.ndarray:
        """
        Return (n, R) the floored log densities of (n, 28, R) quadratic features.

        Model-major and feature-major, so each model's rows are one matrix product and the
        log-sum-exps over the components reduce whole rows; the exponentials are taken in
        single precision (their terms are at most 0 there).
        """
        n, rows = features.shape[0], features.shape[2]
        # The products written half-major, (2, K, n, R) (the same products: only where
        # they are stored differs), so the log-sum-exps run over long contiguous rows.
        terms = np.empty((2, self._components, n, rows))
        np.matmul(tables, features, out=terms.reshape(-1, n, rows).transpose(1, 0, 2))
        terms = terms.reshape(2, self._components, n * rows)
        top = np.maximum.reduce(terms, axis=1)
        # the difference in double precision, rounded to single on the way out
        powers = np.subtract(terms, top[:, None], out=np.empty(terms.shape, np.float32),
                             casting='same_kind')
        np.exp(powers, out=powers)
        sums = np.log(np.add.reduce(powers, axis=1), dtype=np.float64)
        sums += top
        value = (sums[0] - sums[1]).reshape(n, rows)
        value[~np.isfinite(value)] = 0.0
        np.maximum(value, FLOOR, out=value)
        return value


def _dot_axes(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Return the dot products of axis-major (3, ...) vectors, summed as einsum sums rows."""
    products = first * second
    total = products[0] + products[2]
    total += products[1]
    return total


def _own_second_moment(model: dict) -> np.ndarray:
    """Return (3, 3) E[u u^T] of a mixture's own direction (its last three dimensions)."""
    dim = model['means'].shape[1]
    means = model['means'][:, dim - 3:]
    covs = model['covs'][:, dim - 3:, dim - 3:]
    return np.einsum('k,kij->ij', model['weights'], covs + means[:, :, None] * means[:, None, :])


def _lifted(table: np.ndarray, offset: int) -> np.ndarray:
    """Return a 3-vector's (10, K) feature table as rows of the 6-vector's 28 features."""
    out = np.zeros((28, table.shape[1]))
    pairs = list(zip(*np.triu_indices(6)))
    for index, (a, b) in enumerate(zip(*np.triu_indices(3))):
        out[pairs.index((a + offset, b + offset))] = table[index]
    out[21 + offset:24 + offset] = table[6:9]
    out[27] = table[9]
    return out


def _padded(table: np.ndarray, components: int) -> np.ndarray:
    """Return a (F, K) feature table padded with impossible components to ``components``."""
    extra = components - table.shape[1]
    if extra <= 0:
        return table
    pad = np.zeros((table.shape[0], extra))
    pad[-1] = -1e30  # the constant feature: a component of (almost) no weight
    return np.concatenate([table, pad], axis=1)


def save_models(path: Path, models: Dict[Key, dict], meta: Dict[str, str]) -> None:
    """Write mixtures (by key) to one compressed npz that ``load_models`` reads."""
    arrays: Dict[str, np.ndarray] = {}
    keys = sorted(models)
    arrays['keys'] = np.array(['|'.join(key) for key in keys])
    for i, key in enumerate(keys):
        for field in ('weights', 'means', 'covs'):
            arrays[f'{i}_{field}'] = np.asarray(models[key][field], dtype=np.float32)
    for name, value in meta.items():
        arrays[f'meta_{name}'] = np.array(value)
    np.savez_compressed(path, **arrays)


def load_models(path: Optional[Path] = None) -> Dict[Key, dict]:
    """Read the mixtures of a prior file (default: the shipped one) as float64 arrays."""
    with np.load(path or default_prior_path()) as data:
        keys = [tuple(str(text).split('|')) for text in data['keys']]
        return {key: {field: data[f'{i}_{field}'].astype(float)
                      for field in ('weights', 'means', 'covs')}
                for i, key in enumerate(keys)}


_CACHE: Dict[str, Dict[Key, dict]] = {}


def load_prior(skeleton: Skeleton, weight: float = 1.0,
               path: Optional[Path] = None) -> Optional[PosePrior]:
    """Return the prior bound to ``skeleton``, or None if it has no human body frame."""
    source = str(path or default_prior_path())
    if source not in _CACHE:
        try:
            _CACHE[source] = load_models(Path(source))
        except (OSError, KeyError, ValueError) as error:
            raise JointedMotionError(
                f'robust.pose_prior: cannot read the pose prior data file {source} ({error}); '
                'reinstall the package, or set robust.pose_prior to false') from None
    prior = PosePrior(skeleton, _CACHE[source], weight)
    return prior if prior.enabled else None
