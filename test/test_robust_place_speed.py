"""
Guards of the speed-ups in ``side_tracker``'s pass 1 and ``robust_anatomy._Plan.cost``: same bits.

The joint-limit cost gathers with np.take in the memory layout fancy indexing gives, because
the sums inside einsum and np.sum depend on the layout; it is compared bit for bit with the
fancy-indexing form it replaced. Pass 1's precomputed walk (every joint usable) is compared
with the general walk it skips.
"""

from jointed_motion_ros.skeleton import builtin_skeleton_names, load_skeleton
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.solvers.robust_anatomy import HumanLimits
from jointed_motion_ros.tools import synthetic
import numpy as np
import pytest

_ROLL_1 = np.array([1, 2, 0])
_ROLL_2 = np.array([2, 0, 1])


def _unit_rows(vectors):
    norm = np.sqrt(np.einsum('...i,...i->...', vectors, vectors))[..., None]
    return vectors / np.where(norm > 0.0, norm, np.nan)


def _cross_rows(first, second):
    return first[..., _ROLL_1] * second[..., _ROLL_2] - first[..., _ROLL_2] * second[..., _ROLL_1]


def _hinge_rows(violation, width, cap=9.0):
    value = np.minimum(np.square(np.maximum(violation, 0.0) / width), cap)
    return np.where(np.isnan(value), 0.0, value)


def _fancy_cost(plan, joints, weight):
    """Return ``_Plan.cost`` as computed before the speed-up (fancy indexing throughout)."""
    if plan.mids:
        extra = np.stack([0.5 * (joints[:, a] + joints[:, b]) for a, b in plan.mids], 1)
        joints = np.concatenate([joints, extra], axis=1)
    vectors = joints[:, plan.va] - joints[:, plan.vb]
    units = _unit_rows(vectors)
    first = np.einsum('hki,hki->hk', units[:, plan.pa], units[:, plan.pb])
    if not plan.enabled:
        violation = first * plan.scale + plan.offset
        return weight * np.sum(_hinge_rows(violation, plan.width), axis=1)
    first[:, plan.abs_cols] = np.abs(first[:, plan.abs_cols])
    crosses = _cross_rows(units[:, plan.cross_a], units[:, plan.cross_b])
    forward = _unit_rows(crosses[:, 0:1])
    right = units[:, plan.right]
    along = np.einsum('hki,hi->hk', units[:, plan.forward_rules], forward[:, 0])
    knee = np.einsum('hki,hi->hk', crosses[:, plan.knees], right)
    violation = np.concatenate([first, along, knee], axis=1) * plan.scale + plan.offset
    total = np.sum(_hinge_rows(violation, plan.width), axis=1)
    if plan.elbows.size:
        bend = crosses[:, plan.elbows]
        amount = np.sqrt(np.einsum('hki,hki->hk', bend, bend))
        axis = bend / np.where(amount > 0.0, amount, np.nan)[..., None]
        upper = units[:, plan.uppers]
        shoulder_right = units[:, plan.shoulder_right]
        along_upper = np.einsum('hi,hki->hk', shoulder_right, upper)
        lateral = _unit_rows(shoulder_right[:, None] - along_upper[..., None] * upper)
        elbow = -0.1 - np.einsum('hki,hki->hk', axis, lateral)
        bent = np.minimum(amount / 0.3, 1.0)
        bent[np.isnan(bent)] = 0.0
        total += np.sum(bent * _hinge_rows(elbow, 0.2), axis=1)
    return weight * total


@pytest.mark.parametrize('name', builtin_skeleton_names())
def test_joint_limit_cost_keeps_the_bits_of_the_fancy_indexing_form(name):
    skeleton = load_skeleton(name)
    limits = HumanLimits(tuple(skeleton.joint_names))
    if not limits.enabled:
        pytest.skip('no human joint names')
    rng = np.random.default_rng(7)
    joints = synthetic.make_motion(skeleton, synthetic.human_lengths(skeleton), 40,
                                   motion='mixed', seed=3)
    with np.errstate(all='ignore'):
        for frame in joints:
            hyp = frame[None] + 0.05 * rng.standard_normal((33,) + frame.shape)
            if rng.random() < 0.5:
                hyp[rng.integers(0, 33), rng.integers(0, len(frame))] = np.nan
            if rng.random() < 0.2:
                hyp[:, rng.integers(0, len(frame))] = hyp[:, 0]  # a zero-length vector
            for layout in (hyp, np.asfortranarray(hyp),
                           np.ascontiguousarray(hyp.transpose(1, 0, 2)).transpose(1, 0, 2)):
                got = limits.cost(layout)
                want = _fancy_cost(limits._plan, hyp, limits.weight)
                assert got.tobytes() == want.tobytes()


def _solutions(skeleton, general: bool):
    _, camera = synthetic.default_camera()
    joints = synthetic.make_motion(skeleton, synthetic.human_lengths(skeleton), 90,
                                   motion='mixed', seed=5)
    pixels, conf, depths = synthetic.observe(camera, joints, noise_px=1.0, seed=5,
                                             reference=skeleton)
    solver = RobustSolver(skeleton)
    if general:
        solver._plan.fast_levels = None
    out = []
    for t in range(len(depths)):
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        solution = solver.solve(FrameObservation(origins, directions, float(depths[t]),
                                                 conf[t], int(round(t * 1e9 / 30.0))))
        out.append(np.concatenate([solution.joints.ravel(), solution.lengths,
                                   solution.lower_bounds]).tobytes())
    return out


@pytest.mark.parametrize('name', ['h36m17', 'coco17'])
def test_precomputed_walk_equals_the_general_one(name):
    skeleton = load_skeleton(name)
    assert RobustSolver(skeleton)._plan.fast_levels is not None
    assert _solutions(skeleton, general=False) == _solutions(skeleton, general=True)
