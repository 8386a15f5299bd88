"""Tests of ``method: robust`` (jointed_motion_ros/solvers/robust*.py)."""

import math

from jointed_motion_ros.errors import StateFileError
from jointed_motion_ros.skeleton import load_skeleton, skeleton_from_dict
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.solvers.robust_lengths import LengthEstimator
from jointed_motion_ros.solvers.seed import SeedSolver
from jointed_motion_ros.solvers.side_tracker import _with_episode_sample, SideTracker
from jointed_motion_ros.tools import synthetic
import numpy as np
import pytest
import yaml

FPS = 30.0


def observations(camera, joints3d, noise_px=0.0, occlusion=0.0, seed=0, skeleton=None,
                 oracle=None):
    """Yield FrameObservations of a known-truth sequence, as the pipeline would build them."""
    pixels, conf, depths = synthetic.observe(camera, joints3d, noise_px=noise_px,
                                             occlusion=occlusion, seed=seed,
                                             reference=skeleton if skeleton else 0)
    for t in range(len(depths)):
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        yield FrameObservation(origins=origins, directions=directions,
                               reference_depth=float(depths[t]), weights=conf[t],
                               stamp_ns=int(round(t * 1e9 / FPS)),
                               reflections=None if oracle is None else oracle[t])


@pytest.fixture(scope='module')
def human():
    """Return the h36m17 skeleton, its true lengths and the default camera."""
    skeleton = load_skeleton('h36m17')
    _, camera = synthetic.default_camera()
    return skeleton, np.array(synthetic.HUMAN_LENGTHS_H36M), camera


def test_theorem_case_is_recovered_exactly(human):
    """Webb's theorem: perpendicular views in top-down order and known reflections."""
    skeleton, lengths, camera = human
    joints, _ = synthetic.perpendicular_views(skeleton, lengths, distance=4.0, seed=3)
    oracle = synthetic.true_reflections(skeleton, joints)
    solver = RobustSolver(skeleton, ray_noise=0.0)
    for obs in observations(camera, joints, oracle=oracle):
        solution = solver.solve(obs)
    np.testing.assert_allclose(solution.lengths, lengths, rtol=1e-9)
    assert np.all(solution.lower_bounds <= solution.lengths * (1 + 1e-12))


def test_noisy_lengths_beat_the_seed_and_lie_within_their_uncertainty(human):
    """At 5 px the robust lengths are far better than the seed's and honest about it."""
    skeleton, lengths, camera = human
    joints = synthetic.make_motion(skeleton, lengths, 240, motion='turn', distance=4.0,
                                   seed=5)
    robust = RobustSolver(skeleton)
    seed = SeedSolver(skeleton)
    for obs in observations(camera, joints, noise_px=5.0, seed=11):
        got = robust.solve(obs)
        seed.solve(obs)
    robust_error = np.mean(np.abs(got.lengths - lengths) / lengths)
    seed_error = np.mean(np.abs(seed.lengths - lengths) / lengths)
    assert robust_error < 0.5 * seed_error
    assert robust_error < 0.12
    assert np.all(np.isfinite(got.uncertainty)) and np.all(got.uncertainty > 0.0)
    # Truth within 3 sigma for nearly all parts: of the 10 independent estimates (symmetric
    # pairs share one), at most one, i.e. at most one pair of parts, may miss.
    inside = np.abs(got.lengths - lengths) <= 3.0 * got.uncertainty
    assert np.count_nonzero(~inside) <= 2


def test_length_estimator_converges_under_noise():
    """The likelihood estimator is unbiased where the raw maximum drifts up."""
    rng = np.random.default_rng(0)
    estimator = LengthEstimator(1)
    length, sigma = 0.3, 0.03
    sines = np.sin(np.arccos(rng.uniform(0.0, 1.0, 2000)))
    offsets = np.stack([length * sines, np.zeros_like(sines)], 1) + rng.normal(
        0.0, sigma, (2000, 2))
    distances = np.linalg.norm(offsets, axis=1)
    estimator.update(np.zeros(2000, dtype=np.intp), distances, np.full(2000, sigma))
    estimate, uncertainty = estimator.estimate()
    assert abs(estimate[0] - length) < 0.02 * length
    assert abs(estimate[0] - length) < 4.0 * uncertainty[0]
    assert distances.max() > 1.2 * length


def _pendulum_skeleton():
    """Return a two-joint model: a root and one part."""
    return skeleton_from_dict({'name': 'stick', 'reference_joint': 'root',
                               'joints': ['root', 'tip'], 'parts': [['root', 'tip']]})


def _swing(angles: np.ndarray, length: float = 0.5, depth: float = 4.0) -> np.ndarray:
    """Return (T, 2, 3) joints: the part turning in the x-z plane by ``angles`` (0 = side-on)."""
    root = np.array([0.0, 0.0, depth])
    tips = root + length * np.stack([np.cos(angles), np.zeros_like(angles), np.sin(angles)],
                                    axis=1)
    return np.stack([np.broadcast_to(root, tips.shape), tips], axis=1)


@pytest.mark.parametrize('crossing', [True, False])
def test_reflection_survives_tangency(crossing):
    """Through a side-on moment the motion decides: crossing keeps going, a turn comes back."""
    skeleton = _pendulum_skeleton()
    _, camera = synthetic.default_camera()
    # First the part is seen side-on so its length is known, then it swings.
    t = np.arange(150) / FPS
    if crossing:
        angles = np.concatenate([np.zeros(20), 0.9 - 1.2 * t[:130]])
    else:
        angles = np.concatenate([np.zeros(20), 0.9 * np.cos(1.5 * t[:130]) ** 2 + 0.12])
    joints = _swing(angles)
    truth = synthetic.true_reflections(skeleton, joints)
    oracle = np.zeros_like(truth)
    oracle[20] = truth[20]           # the first out-of-plane frame's side is given once
    solver = RobustSolver(skeleton)
    wrong = 0
    clear = 0
    for index, obs in enumerate(observations(camera, joints, skeleton=skeleton,
                                             oracle=oracle)):
        solution = solver.solve(obs)
        if index > 20 and abs(math.sin(angles[index])) > 0.3:
            clear += 1
            side = synthetic.true_reflections(skeleton, solution.joints)[0]
            wrong += int(side != truth[index, 0])
    assert clear > 40
    assert wrong == 0


@pytest.mark.parametrize('noise_px', [0.0, 2.0])
def test_restart_from_state_continues_without_a_jump(human, noise_px):
    """A solver rebuilt from to_state() (through YAML) carries on like the original."""
    skeleton, lengths, camera = human
    joints = synthetic.make_motion(skeleton, lengths, 160, motion='walk', seed=2)
    frames = list(observations(camera, joints, noise_px=noise_px, seed=4))
    original = RobustSolver(skeleton)
    for obs in frames[:100]:
        original.solve(obs)
    text = yaml.safe_dump(original.to_state())
    restarted = RobustSolver(skeleton)
    restarted.from_state(yaml.safe_load(text))
    np.testing.assert_allclose(restarted.lengths, original.lengths)
    for obs in frames[100:]:
        first = original.solve(obs)
        second = restarted.solve(obs)
        np.testing.assert_allclose(second.lengths, first.lengths, rtol=1e-4)
        np.testing.assert_allclose(second.joints, first.joints, atol=0.01)


def test_state_has_the_common_fields_and_seeds_from_the_paper(human):
    """The state has the common fields; a seed state seeds it; a wrong one is refused."""
    skeleton, lengths, _ = human
    solver = RobustSolver(skeleton)
    state = solver.to_state()
    assert len(state['lengths']) == len(state['lower_bounds']) == skeleton.num_parts
    solver.from_state({'lower_bounds': list(0.9 * lengths), 'lengths': list(lengths)})
    np.testing.assert_allclose(solver.lengths, lengths, rtol=0.02)
    with pytest.raises(StateFileError):
        solver.from_state({'lower_bounds': [0.1], 'lengths': [0.1]})
    with pytest.raises(StateFileError):
        solver.from_state({'lower_bounds': ['x'] * skeleton.num_parts,
                           'lengths': list(lengths)})


def test_state_size_does_not_grow(human):
    """The state holds the same number of values after 30 and after 200 frames."""
    skeleton, lengths, camera = human
    joints = synthetic.make_motion(skeleton, lengths, 200, motion='mixed', seed=1)
    solver = RobustSolver(skeleton)

    def size(value) -> int:
        if isinstance(value, dict):
            return sum(size(item) for item in value.values())
        if isinstance(value, (list, tuple)):
            return sum(size(item) for item in value)
        return 1

    sizes = []
    for index, obs in enumerate(observations(camera, joints, noise_px=2.0, seed=3)):
        solver.solve(obs)
        if index in (29, 199):
            sizes.append(size(solver.to_state()))
    assert sizes[0] == sizes[1]


def test_occluded_parts_keep_their_estimate_and_the_rest_is_solved(human):
    """A hidden wrist keeps its forearm length; a hidden elbow still lets the wrist be placed."""
    skeleton, lengths, camera = human
    joints = synthetic.make_motion(skeleton, lengths, 150, motion='wave', seed=0)
    names = skeleton.joint_names
    wrist, elbow = names.index('r_wrist'), names.index('r_elbow')
    forearm = int(skeleton.part_of_joint[wrist])
    solver = RobustSolver(skeleton)
    frames = list(observations(camera, joints, noise_px=1.0, seed=2))
    for obs in frames[:100]:
        solver.solve(obs)
    before = solver.lengths[forearm]
    for index, obs in enumerate(frames[100:110]):
        obs.origins[wrist] = np.nan
        obs.directions[wrist] = np.nan
        obs.weights[wrist] = 0.0
        solution = solver.solve(obs)
        # Its own evidence is untouched; only its symmetric partner's new frames move it.
        assert abs(solution.lengths[forearm] - before) < 0.005 * before
        assert not solution.placed[forearm] and np.all(np.isnan(solution.joints[wrist]))
        others = [k for k in range(skeleton.num_parts) if k != forearm]
        assert np.all(solution.placed[others])
    for obs in frames[110:115]:
        obs.origins[elbow] = np.nan
        obs.directions[elbow] = np.nan
        obs.weights[elbow] = 0.0
        solution = solver.solve(obs)
        assert np.all(np.isnan(solution.joints[elbow]))
        assert np.all(np.isfinite(solution.joints[wrist]))
        assert np.linalg.norm(solution.joints[wrist] - joints[110, wrist]) < 0.5


def test_options_are_checked(human):
    """A negative lag and unknown options are refused."""
    skeleton = human[0]
    with pytest.raises(ValueError):
        RobustSolver(skeleton, lag=-1)
    with pytest.raises(TypeError):
        RobustSolver(skeleton, no_such_option=1)


def _wrong_share(skeleton, joints3d, solved) -> float:
    """Return the share of clearly out-of-plane part-frames on the wrong side (benchmark rule)."""
    truth = synthetic.true_reflections(skeleton, joints3d)
    estimate = synthetic.true_reflections(skeleton, np.where(np.isfinite(solved), solved,
                                                             joints3d))
    start = joints3d[:, skeleton.part_start]
    end = joints3d[:, skeleton.part_end]
    part = (end - start) / np.linalg.norm(end - start, axis=2, keepdims=True)
    ray = end / np.linalg.norm(end, axis=2, keepdims=True)
    clear = np.abs(np.sum(part * ray, axis=2)) >= math.sin(math.radians(20.0))
    return float(np.mean(estimate[clear] != truth[clear]))


def test_exit_test_lets_the_body_choose_the_continuation(human):
    """After a side-on episode the body decides between crossing and bouncing back."""
    skeleton, lengths, camera = human
    joints = synthetic.make_motion(skeleton, lengths, 120, motion='turn', distance=4.0,
                                   seed=4)
    shares = []
    for window in (SideTracker.pending_time, 0.0):
        # the exit test alone: the pose prior would decide most of these frames itself
        solver = RobustSolver(skeleton, pose_prior=False, length_prior=True)
        solver._sides.pending_time = window
        solved = np.array([solver.solve(obs).joints for obs in observations(camera, joints)])
        shares.append(_wrong_share(skeleton, joints, solved))
    with_test, without = shares
    assert with_test < 0.15
    assert with_test < 0.7 * without


def test_open_exit_tests_persist_and_older_states_still_load(human):
    """The open exit tests are part of the state; a state without them loads with none open."""
    skeleton, lengths, camera = human
    joints = synthetic.make_motion(skeleton, lengths, 40, motion='turn', seed=4)
    solver = RobustSolver(skeleton)
    for obs in observations(camera, joints):
        solver.solve(obs)
    state = yaml.safe_load(yaml.safe_dump(solver.to_state()))
    assert len(state['tracking']['pending']) == skeleton.num_parts
    restored = RobustSolver(skeleton)
    restored.from_state(state)
    np.testing.assert_allclose(restored._sides.pending, solver._sides.pending)
    np.testing.assert_allclose(restored._sides.pending_ev, solver._sides.pending_ev)
    del state['tracking']['pending']
    older = RobustSolver(skeleton)
    older.from_state(state)
    assert np.all(older._sides.pending == 0.0)
    np.testing.assert_allclose(older._sides.delta, solver._sides.delta)


def test_a_hostile_distance_leaves_the_side_on_episode_sums_finite():
    fit = _with_episode_sample([0.0] * 9, 0.5, 0.31)
    # inf x 0 would turn every sum of the episode NaN; 1e200 squared is inf
    for hostile in (math.inf, 1e200, math.nan):
        assert _with_episode_sample(fit, 0.5, hostile) == fit
    fit = _with_episode_sample(fit, 0.5, 0.32)
    assert fit[0] == 2.0 and all(math.isfinite(value) for value in fit)
    assert fit[5] == 0.31 + 0.32 and fit[8] == 0.31 * 0.31 + 0.32 * 0.32
