"""The seed solver: the paper's algorithm, checked against known truth."""

from jointed_motion_ros.skeleton import load_skeleton, skeleton_from_dict
from jointed_motion_ros.solvers import make_solver
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.state import load_state, save_state
from jointed_motion_ros.tools import synthetic
from jointed_motion_ros.tools.synthetic import true_reflections
import numpy as np
from poses import perpendicular_end, random_pose
import pytest


def chain():
    """Return a chain of three joints a - b - c, reference a."""
    return skeleton_from_dict({'name': 'chain', 'joints': ['a', 'b', 'c'],
                               'parts': [['a', 'b'], ['b', 'c']]})


def observe(points, reflections=None, reference=0):
    """Exact perspective rays through ``points`` (camera at the origin)."""
    points = np.asarray(points, dtype=float)
    directions = points / points[:, 2:3]
    return FrameObservation(origins=np.zeros_like(points), directions=directions,
                            reference_depth=float(points[reference, 2]),
                            weights=np.ones(len(points)), reflections=reflections)


def test_bound_rises_to_the_ray_distance_with_end_at_closest_point():
    solver = make_solver('seed', chain())
    start = np.array([0.0, 0.0, 4.0])
    end = np.array([0.5, 0.2, 4.3])
    solution = solver.solve(observe([start, end, end + [0.1, 0.0, 0.0]]))
    direction = end / end[2]
    t_closest = direction @ start / (direction @ direction)   # formula (2), p
    closest = t_closest * direction
    assert solution.lower_bounds[0] == pytest.approx(np.linalg.norm(closest - start), rel=1e-12)
    np.testing.assert_allclose(solution.joints[1], closest, rtol=1e-12)
    assert solution.raised[0] and solution.placed.all()


def test_bound_stays_when_the_ray_meets_the_sphere():
    solver = make_solver('seed', chain())
    start = np.array([0.0, 0.0, 4.0])
    # Perpendicular view of a 0.4 m part: its bound becomes the true length ...
    side_on = perpendicular_end(start, 0.4, [1.0, 0.0, 0.0])
    solver.solve(observe([start, side_on, side_on + [0.0, 0.3, 0.0]]))
    assert solver.lower_bounds[0] == pytest.approx(0.4, rel=1e-12)
    # ... and a foreshortened view of it then lies on the sphere: no raise, two reflections.
    tilted = start + 0.4 * np.array([np.cos(0.7), 0.0, np.sin(0.7)])
    solution = solver.solve(observe([start, tilted, tilted + [0.0, 0.3, 0.0]],
                                    reflections=np.array([1.0, 0.0])))
    assert not solution.raised[0]
    assert solver.lower_bounds[0] == pytest.approx(0.4, rel=1e-12)
    np.testing.assert_allclose(solution.joints[1], tilted, atol=1e-12)


def test_raising_a_part_resets_the_bounds_below():
    solver = make_solver('seed', chain())
    start = np.array([0.0, 0.0, 4.0])
    knee = perpendicular_end(start, 0.2, [1.0, 0.0, 0.0])
    solver.solve(observe([start, knee, perpendicular_end(knee, 0.5, [0.0, 1.0, 0.0])]))
    assert solver.lower_bounds == pytest.approx([0.2, 0.5], rel=1e-12)
    # The parent part is seen longer: its bound rises and the child's restarts from zero,
    # so this frame the child's bound is only its own ray distance (0.05), not the old 0.5.
    knee = perpendicular_end(start, 0.3, [1.0, 0.0, 0.0])
    solution = solver.solve(observe([start, knee, perpendicular_end(knee, 0.05, [0, 1, 0])]))
    assert solution.raised[0] and solution.raised[1]
    assert solver.lower_bounds == pytest.approx([0.3, 0.05], rel=1e-12)


def test_missing_joint_leaves_its_subtree_unplaced_and_the_rest_solved():
    skeleton = load_skeleton('h36m17')
    solver = make_solver('seed', skeleton)
    rng = np.random.default_rng(3)
    points = np.array([0.0, 0.0, 4.0]) + rng.normal(scale=0.3, size=(17, 3))
    observation = observe(points)
    knee = skeleton.joint_index('r_knee')
    observation.origins[knee] = np.nan
    observation.directions[knee] = np.nan
    solution = solver.solve(observation)
    ankle = skeleton.joint_index('r_ankle')
    for joint in range(17):
        assert np.isnan(solution.joints[joint]).all() == (joint in (knee, ankle)), joint
    bounds = solver.lower_bounds
    knee_part, ankle_part = skeleton.part_of_joint[knee], skeleton.part_of_joint[ankle]
    assert bounds[knee_part] == 0.0 and bounds[ankle_part] == 0.0
    assert (np.delete(bounds, [knee_part, ankle_part]) > 0.0).all()


def test_state_round_trip_carries_the_bounds(tmp_path):
    skeleton = chain()
    solver = make_solver('seed', skeleton)
    solver.solve(observe([[0.0, 0.0, 4.0], [0.3, 0.0, 4.0], [0.3, 0.2, 4.1]]))
    save_state(tmp_path / 's.yaml', skeleton, 'seed', solver.to_state())
    restored = make_solver('seed', skeleton)
    restored.from_state(load_state(tmp_path / 's.yaml', skeleton).solver_state)
    np.testing.assert_array_equal(restored.lower_bounds, solver.lower_bounds)
    restored.reset()
    assert (restored.lower_bounds == 0.0).all()


@pytest.mark.parametrize('model', ['h36m17', 'coco17', 'body25'])
def test_theorem_case_recovers_every_length_and_joint(model):
    """Exact keypoints, right reflections, each part once seen side-on in top-down order."""
    skeleton = load_skeleton(model)
    rng = np.random.default_rng(11)
    lengths = rng.uniform(0.1, 0.5, size=skeleton.num_parts)
    solver = make_solver('seed', skeleton)
    frames = []
    for part in skeleton.topdown:
        frames.append(random_pose(skeleton, lengths, rng))
        frames.append(random_pose(skeleton, lengths, rng, side_on=(part,)))
    frames += [random_pose(skeleton, lengths, rng) for _ in range(5)]
    for joints in frames:
        reflections = true_reflections(skeleton, joints)
        solution = solver.solve(observe(joints, reflections, skeleton.reference))
    np.testing.assert_allclose(solver.lengths, lengths, rtol=1e-9)
    np.testing.assert_allclose(solution.joints, frames[-1], rtol=1e-9, atol=1e-9)


def test_theorem_order_matters_as_the_paper_says():
    """Seen side-on bottom-up instead, the paper's method leaves parts short."""
    skeleton = load_skeleton('h36m17')
    rng = np.random.default_rng(5)
    lengths = rng.uniform(0.1, 0.5, size=skeleton.num_parts)
    solver = make_solver('seed', skeleton)
    for part in reversed(skeleton.topdown):
        joints = random_pose(skeleton, lengths, rng, side_on=(part,))
        solver.solve(observe(joints, true_reflections(skeleton, joints), skeleton.reference))
    assert np.any(solver.lengths < lengths * (1.0 - 1e-3))


@pytest.mark.parametrize('model', ['h36m17', 'coco17', 'body25'])
def test_theorem_case_through_a_distorted_camera(model):
    """The theorem on a turning humanoid, pixels through plumb_bob distortion and back."""
    skeleton = load_skeleton(model)
    lengths = synthetic.human_lengths(skeleton)
    joints, _ = synthetic.perpendicular_views(skeleton, lengths, seed=1)
    _, camera = synthetic.default_camera(distorted=True)
    pixels, _, depths = synthetic.observe(camera, joints, reference=skeleton)
    solver = make_solver('seed', skeleton)
    for index in range(len(joints)):
        origins, directions = camera.rays(pixels[index], depths[index])
        solver.solve(FrameObservation(origins, directions, float(depths[index]),
                                      np.ones(skeleton.num_joints),
                                      reflections=true_reflections(skeleton, joints[index])))
    np.testing.assert_allclose(solver.lengths, lengths, rtol=1e-9)


def test_plain_rows_give_the_same_solutions_as_arrays():
    """The pipeline's plain-float rows and the arrays are one input: the same bits out."""
    skeleton = load_skeleton('h36m17')
    joints = synthetic.make_motion(skeleton, synthetic.HUMAN_LENGTHS_H36M, 60, seed=3)
    _, camera = synthetic.default_camera()
    pixels, _, depths = synthetic.observe(camera, joints, noise_px=2.0, seed=3,
                                          reference=skeleton)
    from_arrays, from_rows = make_solver('seed', skeleton), make_solver('seed', skeleton)
    weights = np.ones(skeleton.num_joints)
    for frame_pixels, depth in zip(pixels, depths):
        origins, directions = camera.rays(frame_pixels)
        rows = ([(0.0, 0.0, 0.0)] * skeleton.num_joints,
                camera.ray_direction_rows(frame_pixels.tolist()))
        a = from_arrays.solve(FrameObservation(origins, directions, float(depth), weights))
        b = from_rows.solve(FrameObservation(None, None, float(depth), weights, rows=rows))
        assert np.array_equal(a.joints, b.joints)
        assert np.array_equal(a.lower_bounds, b.lower_bounds)
    assert from_rows.lower_bounds.max() > 0.1  # the bounds really rose on the way


def test_observation_from_rows_builds_read_only_arrays_and_needs_rays():
    rows = ([(0.0, 0.0, 0.0)] * 2, [[0.1, 0.2, 1.0], [0.3, -0.1, 1.0]])
    observation = FrameObservation(None, None, 4.0, np.ones(2), rows=rows)
    np.testing.assert_array_equal(observation.directions, rows[1])
    np.testing.assert_array_equal(observation.origins, np.zeros((2, 3)))
    with pytest.raises(ValueError):
        observation.directions[0, 0] = 1.0  # would part the arrays from the rows
    with pytest.raises(ValueError, match='origins and directions, or rows'):
        FrameObservation(None, None, 4.0, np.ones(2))
