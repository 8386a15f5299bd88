"""The mirror hypotheses and the tree walk of the robust solver (``mirror_plan``)."""

from jointed_motion_ros.skeleton import builtin_skeleton_names, load_skeleton
from jointed_motion_ros.solvers.mirror_plan import MirrorPlan
import numpy as np
import pytest


@pytest.mark.parametrize('name', builtin_skeleton_names())
def test_the_moves_are_distinct_and_cover_parts_subtrees_and_the_body(name):
    """Every part alone, every part with what hangs below, the whole body; none twice."""
    skeleton = load_skeleton(name)
    plan = MirrorPlan(skeleton)
    moves = [tuple(move.tolist()) for move in plan.moves]
    assert len(set(moves)) == len(moves)
    for part in range(skeleton.num_parts):
        assert (part,) in moves
        assert plan.moves[plan.single_row[part] - 1].tolist() == [part]
        assert tuple(sorted({part} | set(skeleton.below[part]))) in moves
    assert tuple(range(skeleton.num_parts)) in moves
    assert np.all(plan.flip_signs[0] == 1.0)
    for row, move in enumerate(plan.moves, start=1):
        assert set(np.flatnonzero(plan.flip_signs[row] < 0.0).tolist()) == set(move.tolist())
    for part, rows in enumerate(plan.moves_of_part):
        assert all(part in plan.moves[row] for row in rows.tolist())


@pytest.mark.parametrize('name', builtin_skeleton_names())
def test_the_levels_walk_every_part_after_the_part_above_it(name):
    """The level order is a permutation of the parts; a part's parent is an earlier level."""
    skeleton = load_skeleton(name)
    plan = MirrorPlan(skeleton)
    assert sorted(plan.order.tolist()) == list(range(skeleton.num_parts))
    level_of = {}
    for level, (first, last, parts, starts, ends) in enumerate(plan.levels):
        assert plan.order[first:last].tolist() == parts
        for part, start, end in zip(parts, starts, ends):
            level_of[part] = level
            assert (start, end) == (skeleton.part_start[part], skeleton.part_end[part])
    for part in range(skeleton.num_parts):
        parent = skeleton.parent_part[part]
        assert parent < 0 or level_of[parent] == level_of[part] - 1
    assert plan.walk([True] * skeleton.num_joints) is plan.fast_levels


def test_an_unusable_joint_drops_its_part_and_everything_below_from_the_walk():
    """The walk places only parts whose end is usable and whose start was placed."""
    skeleton = load_skeleton('h36m17')
    plan = MirrorPlan(skeleton)
    knee = skeleton.joint_names.index(next(n for n in skeleton.joint_names if 'knee' in n))
    usable = [True] * skeleton.num_joints
    usable[knee] = False
    walked = {part for level in plan.walk(usable) for part in level[3]}
    part = int(skeleton.part_of_joint[knee])
    dropped = {part} | set(skeleton.below[part])
    assert walked == set(range(skeleton.num_parts)) - dropped
    assert len(dropped) >= 2
