"""The robust solver's state (``robust_state``): restart continuity and the file format."""

from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.tools import mocap, synthetic
import numpy as np
import pytest
import yaml

FPS = 30.0
TRACKING_KEYS = {'last_stamp_ns', 'keypoints', 'coast', 'gated', 'age', 'label_swaps',
                 'accel_bank', 'raw_history', 'delta', 'delta_live', 'near', 'peak', 'entry_sign',
                 'episode', 'last_offset', 'armed', 'band', 'dt', 'evidence', 'pending',
                 'held_lengths'}
TOP_KEYS = {'format', 'version', 'lengths', 'lower_bounds', 'uncertainty', 'uncertainty_stat',
            'grid', 'loglik', 'count', 'moments', 'exact_lengths', 'length_rate',
            'sigma_mean', 'noise', 'tracking', 'widths'}


def _observations(truth: np.ndarray, noise_px: float, seed: int) -> list:
    skeleton = load_skeleton('h36m17')
    _, camera = synthetic.default_camera()
    pixels, conf, depths = synthetic.observe(camera, truth, noise_px=noise_px, seed=seed,
                                             reference=skeleton)
    return [FrameObservation(*camera.rays(pixels[t], float(depths[t])), float(depths[t]),
                             conf[t], int(round(t * 1e9 / FPS))) for t in range(len(depths))]


def _truth(source: str) -> np.ndarray:
    skeleton = load_skeleton('h36m17')
    if source == 'real':
        clip = mocap.load_clips(split='benchmark')[1]
        return mocap.in_view(clip.positions[:200], skeleton, 2.0, distance=4.5)
    if source == 'side':  # a walk seen from the side: the widths are hidden
        clip = next(c for c in mocap.load_clips(split='train') if c.name == '06_08')
        return mocap.in_view(clip.positions[:200], skeleton, 0.0, distance=5.9)
    return synthetic.make_motion(skeleton, np.array(synthetic.HUMAN_LENGTHS_H36M), 200,
                                 motion=source, distance=4.0, seed=2)


@pytest.mark.parametrize('source, noise_px, restart', [('walk', 2.0, 100), ('turn', 5.0, 100),
                                                       ('real', 2.0, 100), ('side', 0.0, 12)])
def test_a_restart_mid_sequence_continues_as_the_uninterrupted_run(source, noise_px, restart):
    """
    to_state (through YAML) at a frame, from_state, the frames after: the same results.

    At frame 12 the torso widths are still provisional (too few samples to learn one).
    """
    skeleton = load_skeleton('h36m17')
    frames = _observations(_truth(source), noise_px, seed=4)
    original = RobustSolver(skeleton)
    for obs in frames[:restart]:
        original.solve(obs)
    state = original.to_state()
    if restart < 20:
        widths = original._track.widths
        assert not np.any(state['widths']['widths'])
        assert np.any(original.lengths[widths.groups[1]] > original.measured_lengths[
            widths.groups[1]])  # the shoulders at their provisional width, wider than seen
    restarted = RobustSolver(skeleton)
    restarted.from_state(yaml.safe_load(yaml.safe_dump(state)))
    for obs in frames[restart:]:
        first, second = original.solve(obs), restarted.solve(obs)
        # not to the bit: the state stores each log-likelihood relative to its peak
        np.testing.assert_allclose(second.lengths, first.lengths, rtol=1e-9, atol=0.0)
        # lengths equal to ~1e-14 still leave ~4 um near side-on, where sqrt(L^2 - D^2) amplifies
        np.testing.assert_allclose(second.joints, first.joints, rtol=0.0, atol=1e-5)
        np.testing.assert_array_equal(second.placed, first.placed)
    np.testing.assert_allclose(restarted.uncertainty, original.uncertainty, rtol=1e-6)
    if restart < 20:  # the restarted solver learned widths of its own
        assert np.any(restarted._track.widths.widths > 0.0)


def test_the_state_is_plain_data_of_a_fixed_format_and_size():
    """The fields of the state file; the same size after 20 frames and after 120."""
    skeleton = load_skeleton('h36m17')
    frames = _observations(_truth('walk')[:120], 2.0, seed=1)
    solver = RobustSolver(skeleton)
    sizes = []
    for index, obs in enumerate(frames):
        solver.solve(obs)
        if index in (19, 119):
            state = solver.to_state()
            assert yaml.safe_load(yaml.safe_dump(state)) == state
            assert set(state) == TOP_KEYS and set(state['tracking']) == TRACKING_KEYS
            assert state['format'] == 'robust' and state['version'] == 1
            sizes.append(len(yaml.safe_dump(state).splitlines()))
    assert sizes[0] == sizes[1]


def _solved(source: str, frames: int, noise_px: float, seed: int) -> RobustSolver:
    """Return a fresh solver after ``frames`` frames of ``source`` at ``noise_px``."""
    solver = RobustSolver(load_skeleton('h36m17'))
    for obs in _observations(_truth(source)[:frames], noise_px, seed=seed):
        solver.solve(obs)
    return solver


def test_a_state_without_tracks_keeps_the_lengths_and_starts_the_tracks_afresh():
    """An older state (no tracking): the learnt lengths load, the tracks start again."""
    skeleton = load_skeleton('h36m17')
    solver = _solved('walk', 80, 2.0, seed=1)
    state = solver.to_state()
    del state['tracking']
    restored = RobustSolver(skeleton)
    restored.from_state(state)
    np.testing.assert_array_equal(restored.lengths, solver.lengths)
    np.testing.assert_array_equal(restored.lower_bounds, solver.lower_bounds)
    assert restored.to_state()['tracking']['last_stamp_ns'] is None
    assert not any(restored.to_state()['tracking']['delta_live'])


def test_the_noisy_side_on_flags_are_carried_and_older_states_load_without_them():
    """'armed' and 'band' round-trip; a state without them arms every part, bands at 0."""
    skeleton = load_skeleton('h36m17')
    solver = _solved('turn', 60, 5.0, seed=4)
    state = yaml.safe_load(yaml.safe_dump(solver.to_state()))
    restored = RobustSolver(skeleton)
    restored.from_state(state)
    assert restored._sides.armed == solver._sides.armed
    np.testing.assert_array_equal(restored._sides.band, solver._sides.band)
    assert max(solver._sides.band) > 0.0
    for key in ('armed', 'band'):
        del state['tracking'][key]
    older = RobustSolver(skeleton)
    older.from_state(state)
    assert older._sides.armed == [True] * skeleton.num_parts
    assert older._sides.band == [0.0] * skeleton.num_parts
    np.testing.assert_array_equal(older._sides.delta, solver._sides.delta)
