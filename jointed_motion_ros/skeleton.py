"""Skeleton models: joints, rigid parts forming a tree, rooted at the reference joint."""

from collections import deque
from dataclasses import dataclass, field
import hashlib
import json
from pathlib import Path
from typing import Any, Optional

from jointed_motion_ros.errors import SkeletonError
import numpy as np
import yaml

PACKAGE_NAME = 'jointed_motion_ros'


@dataclass(frozen=True)
class Skeleton:
    """
    A jointed object: named joints and rigid parts (joint pairs) forming a spanning tree.

    The tree is rooted at ``reference`` (the joint whose depth is measured). Everything
    below ``symmetric_parts`` is derived in ``__post_init__`` and excluded from equality.
    Constructing a ``Skeleton`` validates it and raises ``SkeletonError`` naming the problem.
    """

    name: str
    joint_names: tuple[str, ...]
    part_joints: tuple[tuple[int, int], ...]
    reference: int
    symmetric_parts: tuple[tuple[int, int], ...] = ()
    part_start: np.ndarray = field(init=False, repr=False, compare=False)
    part_end: np.ndarray = field(init=False, repr=False, compare=False)
    topdown: tuple[int, ...] = field(init=False, repr=False, compare=False)
    topdown_joints: tuple[tuple[int, int, int], ...] = field(init=False, repr=False,
                                                             compare=False)
    parent_part: tuple[int, ...] = field(init=False, repr=False, compare=False)
    below: tuple[frozenset[int], ...] = field(init=False, repr=False, compare=False)
    part_of_joint: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Normalise the fields, validate the tree and derive the rooted structure."""
        setattr_ = object.__setattr__
        setattr_(self, 'joint_names', tuple(str(n) for n in self.joint_names))
        setattr_(self, 'part_joints', tuple((int(a), int(b)) for a, b in self.part_joints))
        setattr_(self, 'symmetric_parts',
                 tuple((int(a), int(b)) for a, b in self.symmetric_parts))
        setattr_(self, 'reference', int(self.reference))
        self._validate()
        start, end, topdown = self._root_tree()
        n_parts = len(self.part_joints)
        part_of_joint = np.full(len(self.joint_names), -1, dtype=int)
        part_of_joint[end] = np.arange(n_parts)
        parent_part = tuple(int(part_of_joint[start[k]]) for k in range(n_parts))
        below: list[set[int]] = [set() for _ in range(n_parts)]
        for k in reversed(topdown):  # children before parents
            p = parent_part[k]
            if p >= 0:
                below[p].add(k)
                below[p] |= below[k]
        start.flags.writeable = False
        end.flags.writeable = False
        part_of_joint.flags.writeable = False
        setattr_(self, 'part_start', start)
        setattr_(self, 'part_end', end)
        setattr_(self, 'topdown', tuple(topdown))
        setattr_(self, 'topdown_joints',  # (part, start, end) in tree order, plain ints
                 tuple((int(k), int(start[k]), int(end[k])) for k in topdown))
        setattr_(self, 'parent_part', parent_part)
        setattr_(self, 'below', tuple(frozenset(b) for b in below))
        setattr_(self, 'part_of_joint', part_of_joint)

    def _where(self) -> str:
        return f'skeleton {self.name!r}' if self.name else 'skeleton'

    def _validate(self) -> None:
        where = self._where()
        names = self.joint_names
        n_joints = len(names)
        if n_joints == 0:
            raise SkeletonError(f'{where}: has no joints')
        seen: dict[str, int] = {}
        for i, n in enumerate(names):
            if n in seen:
                raise SkeletonError(
                    f'{where}: joint {n!r} is named twice (joints {seen[n]} and {i})')
            seen[n] = i
        pairs: dict[frozenset[int], int] = {}
        for k, (a, b) in enumerate(self.part_joints):
            for j in (a, b):
                if not 0 <= j < n_joints:
                    raise SkeletonError(
                        f'{where}: part {k} names unknown joint index {j} '
                        f'(there are {n_joints} joints)')
            if a == b:
                raise SkeletonError(
                    f'{where}: part {k} joins joint {names[a]!r} to itself (self-loop)')
            key = frozenset((a, b))
            if key in pairs:
                raise SkeletonError(
                    f'{where}: part {names[a]}-{names[b]} is listed twice '
                    f'(parts {pairs[key]} and {k})')
            pairs[key] = k
        if not 0 <= self.reference < n_joints:
            raise SkeletonError(
                f'{where}: reference joint index {self.reference} is out of range '
                f'(there are {n_joints} joints)')
        n_parts = len(self.part_joints)
        for a, b in self.symmetric_parts:
            for k in (a, b):
                if not 0 <= k < n_parts:
                    raise SkeletonError(
                        f'{where}: symmetric pair ({a}, {b}) names unknown part {k} '
                        f'(there are {n_parts} parts)')
            if a == b:
                raise SkeletonError(f'{where}: symmetric pair pairs part {a} with itself')

    def _root_tree(self) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """BFS from the reference: orient every part and order them top-down."""
        where = self._where()
        names = self.joint_names
        n_joints, n_parts = len(names), len(self.part_joints)
        count = ''
        if n_parts != n_joints - 1:
            count = (f' ({n_parts} parts for {n_joints} joints; a tree over {n_joints} joints '
                     f'has {n_joints - 1} parts)')
        adjacency: list[list[tuple[int, int]]] = [[] for _ in range(n_joints)]
        for k, (a, b) in enumerate(self.part_joints):
            adjacency[a].append((k, b))
            adjacency[b].append((k, a))
        start = np.full(n_parts, -1, dtype=int)
        end = np.full(n_parts, -1, dtype=int)
        visited = [False] * n_joints
        visited[self.reference] = True
        topdown: list[int] = []
        queue = deque([self.reference])
        while queue:
            j = queue.popleft()
            for k, other in adjacency[j]:
                if start[k] >= 0:
                    continue  # the part we arrived by, or already oriented
                if visited[other]:
                    raise SkeletonError(
                        f'{where}: parts are not a tree: part {names[j]}-{names[other]} '
                        f'closes a cycle{count}')
                visited[other] = True
                start[k], end[k] = j, other
                topdown.append(k)
                queue.append(other)
        missing = [names[j] for j in range(n_joints) if not visited[j]]
        if missing:
            raise SkeletonError(
                f'{where}: parts are not a tree: joints {missing} are not connected to the '
                f'reference joint {names[self.reference]!r} (disconnected){count}')
        if count:  # unreachable after the checks above; kept as a guard
            raise SkeletonError(f'{where}: parts are not a tree{count}')
        return start, end, topdown

    @property
    def num_joints(self) -> int:
        """Return the number of joints J."""
        return len(self.joint_names)

    @property
    def num_parts(self) -> int:
        """Return the number of parts P (= J - 1)."""
        return len(self.part_joints)

    @property
    def reference_name(self) -> str:
        """Name of the reference (root) joint."""
        return self.joint_names[self.reference]

    @property
    def part_names(self) -> tuple[str, ...]:
        """'start-end' joint names of every part, start nearer the reference."""
        n = self.joint_names
        return tuple(f'{n[s]}-{n[e]}' for s, e in zip(self.part_start, self.part_end))

    def joint_index(self, name: str) -> int:
        """Index of the joint called ``name`` (SkeletonError listing the names if unknown)."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise SkeletonError(
                f'{self._where()}: unknown joint {name!r}; joints are '
                f'{", ".join(self.joint_names)}') from None

    def children_parts(self, k: int) -> tuple[int, ...]:
        """Parts directly below part ``k`` (starting at its end joint)."""
        return tuple(c for c in range(self.num_parts) if self.parent_part[c] == k)

    def rerooted(self, reference_joint: str) -> 'Skeleton':
        """Return the same model rooted at another joint (part order and symmetry kept)."""
        return Skeleton(self.name, self.joint_names, self.part_joints,
                        self.joint_index(reference_joint), self.symmetric_parts)

    def signature(self) -> str:
        """Stable hex hash of the joint names, the parts (in order) and the reference."""
        names = self.joint_names
        payload = {
            'joints': list(names),
            'parts': [sorted((names[a], names[b])) for a, b in self.part_joints],
            'reference': names[self.reference],
        }
        text = json.dumps(payload, sort_keys=True, separators=(',', ':'))
        return hashlib.sha256(text.encode('utf-8')).hexdigest()


def _builtin_dir_candidates() -> list[Path]:
    here = Path(__file__).resolve()
    candidates = [here.parent.parent / 'config' / 'skeletons']
    try:
        from ament_index_python.packages import (  # noqa: I100
            get_package_share_directory, PackageNotFoundError)
        try:
            share = get_package_share_directory(PACKAGE_NAME)
            candidates.append(Path(share) / 'config' / 'skeletons')
        except (PackageNotFoundError, KeyError, ValueError, LookupError, OSError):
            pass
    except ImportError:
        pass
    # <prefix>/lib/python3.X/site-packages/jointed_motion_ros/skeleton.py -> <prefix>/share/...
    for module in (Path(__file__).absolute(), here):
        if len(module.parents) > 4:
            candidates.append(
                module.parents[4] / 'share' / PACKAGE_NAME / 'config' / 'skeletons')
    return candidates


def builtin_skeleton_dir() -> Optional[Path]:
    """Return the directory holding the built-in skeleton YAML files, or None if not found."""
    for candidate in _builtin_dir_candidates():
        if candidate.is_dir() and any(candidate.glob('*.yaml')):
            return candidate
    return None


def builtin_skeleton_names() -> tuple[str, ...]:
    """Names of the built-in skeleton models (e.g. 'body25', 'coco17', 'h36m17'), sorted."""
    directory = builtin_skeleton_dir()
    if directory is None:
        return ()
    return tuple(sorted(p.stem for p in directory.glob('*.yaml')))


def _part_pair(item: Any, index: dict[str, int], what: str, where: str) -> tuple[int, int]:
    if (not isinstance(item, (list, tuple)) or len(item) != 2
            or not all(isinstance(n, str) for n in item)):
        raise SkeletonError(f'{where}: {what} must be a pair of joint names, got {item!r}')
    for n in item:
        if n not in index:
            raise SkeletonError(
                f'{where}: {what} {item[0]}-{item[1]} names unknown joint {n!r}; '
                f'joints are {", ".join(index)}')
    return index[item[0]], index[item[1]]


def skeleton_from_dict(data: dict, reference_joint: Optional[str] = None,
                       source: str = '') -> Skeleton:
    """
    Build and validate a Skeleton from the YAML structure (see config/skeletons/*.yaml).

    ``reference_joint`` (a joint name) overrides the model's default root; None or '' keeps it.
    """
    where = source or 'skeleton model'
    if not isinstance(data, dict):
        raise SkeletonError(
            f'{where}: a skeleton model must be a mapping with joints and parts, '
            f'got {type(data).__name__}')
    for key in ('joints', 'parts'):
        if key not in data:
            raise SkeletonError(f'{where}: missing required key {key!r}')
    joints = data['joints']
    parts = data['parts']
    if not isinstance(joints, list) or not all(isinstance(n, str) and n for n in joints):
        raise SkeletonError(f'{where}: joints must be a list of joint names')
    if not isinstance(parts, list):
        raise SkeletonError(f'{where}: parts must be a list of joint-name pairs')
    name = str(data.get('name') or (Path(source).stem if source else ''))
    if not source and name:
        where = f'skeleton {name!r}'
    index: dict[str, int] = {}
    for i, n in enumerate(joints):
        if n in index:
            raise SkeletonError(f'{where}: joint {n!r} is named twice (joints {index[n]} '
                                f'and {i})')
        index[n] = i
    part_joints = [_part_pair(p, index, 'part', where) for p in parts]
    part_index: dict[frozenset[int], int] = {}
    for k, (a, b) in enumerate(part_joints):
        key = frozenset((a, b))
        if a != b and key in part_index:
            raise SkeletonError(f'{where}: part {joints[a]}-{joints[b]} is listed twice '
                                f'(parts {part_index[key]} and {k})')
        part_index[key] = k
    symmetric = []
    raw_symmetric = data.get('symmetric_parts') or []
    if not isinstance(raw_symmetric, list):
        raise SkeletonError(f'{where}: symmetric_parts must be a list of pairs of parts')
    for pair in raw_symmetric:
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise SkeletonError(
                f'{where}: each symmetric_parts entry must be a pair of parts, got {pair!r}')
        ks = []
        for item in pair:
            a, b = _part_pair(item, index, 'symmetric_parts entry', where)
            k = part_index.get(frozenset((a, b)))
            if k is None:
                raise SkeletonError(
                    f'{where}: symmetric_parts names unknown part {item[0]}-{item[1]} '
                    f'(not in parts)')
            ks.append(k)
        symmetric.append((ks[0], ks[1]))
    ref_name = reference_joint or data.get('reference_joint') or (joints[0] if joints else '')
    if joints and ref_name not in index:
        raise SkeletonError(
            f'{where}: unknown reference joint {ref_name!r}; valid joints are '
            f'{", ".join(joints)}')
    try:
        return Skeleton(name, tuple(joints), tuple(part_joints), index.get(ref_name, 0),
                        tuple(symmetric))
    except SkeletonError as exc:
        if source:
            raise SkeletonError(f'{source}: {exc}') from None
        raise


def load_skeleton(spec: str, reference_joint: Optional[str] = None) -> Skeleton:
    """Load a built-in model by name ('h36m17', 'coco17', 'body25') or a YAML file by path."""
    if not isinstance(spec, (str, Path)) or not str(spec):
        raise SkeletonError(f'skeleton must be a built-in name or a YAML path, got {spec!r}')
    spec = str(spec)
    names = builtin_skeleton_names()
    if spec in names:
        path = builtin_skeleton_dir() / f'{spec}.yaml'
    else:
        path = Path(spec).expanduser()
        if not path.is_file():
            looks_like_path = ('/' in spec or '\\' in spec
                               or spec.endswith(('.yaml', '.yml')) or path.exists())
            if looks_like_path:
                raise SkeletonError(f'skeleton file {spec!r} does not exist or is not a file')
            raise SkeletonError(
                f'unknown built-in skeleton {spec!r}; built-ins are '
                f'{", ".join(names) if names else "(none found)"}, or give a path to a '
                f'YAML file')
    try:
        text = path.read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError) as exc:
        raise SkeletonError(f'skeleton file {str(path)!r} cannot be read: {exc}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SkeletonError(f'skeleton file {str(path)!r} is not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise SkeletonError(
            f'skeleton file {str(path)!r} is not a YAML mapping with joints and parts')
    return skeleton_from_dict(data, reference_joint=reference_joint, source=str(path))
