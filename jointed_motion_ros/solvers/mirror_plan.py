"""
The robust solver's mirror hypotheses and tree walk: fixed tables built once per skeleton.

A *move* is a set of parts whose reflections a hypothesis flips against the current tracks:
every single part, every part with everything below it, each symmetric pair sharing a start
joint (alone and with what hangs below), and the whole body. ``flip_signs`` has one row per
hypothesis (row 0: the tracks themselves). The tree is walked one level at a time (parts with
as many ancestors), each level's parts consecutive in ``order`` so that pass 1 of
``side_tracker`` places one level of every hypothesis in the same array operations.
"""

from typing import Optional

from jointed_motion_ros.skeleton import Skeleton
import numpy as np


class MirrorPlan:
    """The moves, their flip signs and the level-by-level walk of one skeleton."""

    def __init__(self, skeleton: Skeleton) -> None:
        """Work out the tables of ``skeleton`` (plain lists where hot loops read them)."""
        self.skeleton = skeleton
        num_parts = skeleton.num_parts
        self.start = np.asarray(skeleton.part_start, dtype=np.intp)
        self.end = np.asarray(skeleton.part_end, dtype=np.intp)
        self.topdown = tuple(int(part) for part in skeleton.topdown)
        self.pairs = tuple((int(a), int(b)) for a, b in getattr(skeleton, 'symmetric_parts', ()))
        self.moves = self._build_moves()
        self.single_row = np.zeros(num_parts, dtype=np.intp)
        for index, move in enumerate(self.moves):
            if move.size == 1:
                self.single_row[int(move[0])] = index + 1
        self.moves_of_part = [np.array([i for i, move in enumerate(self.moves) if part in move],
                                       dtype=np.intp) for part in range(num_parts)]
        self.flip_signs = np.ones((1 + len(self.moves), num_parts))
        for index, move in enumerate(self.moves):
            self.flip_signs[index + 1, move] = -1.0
        self.ancestors = []
        for part in range(num_parts):
            chain = []
            parent = int(skeleton.parent_part[part])
            while parent >= 0:
                chain.append(parent)
                parent = int(skeleton.parent_part[parent])
            self.ancestors.append(tuple(chain))
        self.single_row_l = self.single_row.tolist()
        self.flip_signs_l = self.flip_signs.tolist()
        self.move_matrix = self.flip_signs[1:] < 0.0
        self.flip_neg = (self.flip_signs < 0.0).astype(float)
        self.ancestor_matrix = np.zeros((num_parts, num_parts), dtype=bool)
        for part, chain in enumerate(self.ancestors):
            self.ancestor_matrix[part, list(chain)] = True
        self.start_l = [int(v) for v in self.start]
        self.end_l = [int(v) for v in self.end]
        self._build_levels()
        # Pass 1's levels when every joint is usable, worked out once (see picked_levels).
        self.fast_levels: Optional[list] = self.picked_levels([True] * skeleton.num_joints)
        self.part_joints = list(zip(range(num_parts), self.start_l, self.end_l))
        self.topdown_joints = skeleton.topdown_joints

    def _build_moves(self) -> list[np.ndarray]:
        """Return the mirror hypotheses tried against the current tracks (sets of parts)."""
        skeleton = self.skeleton
        num_parts = skeleton.num_parts
        moves: list[tuple[int, ...]] = []
        for part in range(num_parts):
            moves.append((part,))
            below = tuple(sorted(skeleton.below[part]))
            if below:
                moves.append((part,) + below)
        for first, second in self.pairs:
            if int(self.start[first]) == int(self.start[second]):
                moves.append((first, second))
                moves.append(tuple(sorted({first, second} | set(skeleton.below[first])
                                          | set(skeleton.below[second]))))
        moves.append(tuple(range(num_parts)))
        unique = []
        seen = set()
        for move in moves:
            key = tuple(sorted(move))
            if key not in seen:
                seen.add(key)
                unique.append(np.array(key, dtype=np.intp))
        return unique

    def _build_levels(self) -> None:
        """Lay out the tree levels (parts with as many ancestors), each in top-down order."""
        depth = [len(chain) for chain in self.ancestors]
        self.levels = []
        order: list[int] = []
        for level in range(max(depth, default=-1) + 1):
            parts = [p for p in self.topdown if depth[p] == level]
            if parts:
                self.levels.append((len(order), len(order) + len(parts), parts,
                                    [self.start_l[p] for p in parts],
                                    [self.end_l[p] for p in parts]))
                order.extend(parts)
        self.order = np.array(order, dtype=np.intp)
        self.order_start = self.start[self.order]
        self.order_end = self.end[self.order]
        self.order_joints = list(zip(self.order_start.tolist(), self.order_end.tolist()))
        self.flip_order = self.flip_signs[:, self.order]
        self.flipped_order = self.flip_neg[:, self.order]

    def walk(self, usable: list) -> list:
        """Return pass 1's levels for this frame's usable joints (a list of bools)."""
        if self.fast_levels is not None and all(usable):
            return self.fast_levels
        return self.picked_levels(usable)

    def picked_levels(self, usable: list) -> list:
        """Return pass 1's levels restricted to the parts it can place (``fast_levels``)."""
        placed = [False] * self.skeleton.num_joints
        placed[self.skeleton.reference] = True
        out = []
        for first, last, level_parts, level_starts, level_ends in self.levels:
            pick = [i for i in range(last - first)
                    if usable[level_ends[i]] and placed[level_starts[i]]]
            if not pick:
                continue
            if len(pick) == last - first:
                cols = slice(first, last)
            else:
                cols = np.array([first + i for i in pick], dtype=np.intp)
                level_parts = [level_parts[i] for i in pick]
                level_starts = [level_starts[i] for i in pick]
                level_ends = [level_ends[i] for i in pick]
            for end in level_ends:
                placed[end] = True
            out.append((cols, np.array(level_starts, dtype=np.intp),
                        np.array(level_ends, dtype=np.intp), level_parts,
                        list(zip(level_parts, level_starts, level_ends,
                                 [first + i for i in pick]))))
        return out
