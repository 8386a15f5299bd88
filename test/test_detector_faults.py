"""
``method: robust`` against a realistic detector (``jointed_motion_ros/tools/detector_faults.py``).

Left/right label swaps of 2-8 frames, missing joints and heavy-tailed noise, on synthetic walks
(h36m17 and coco17). Each fault is compared with the same sequence without it: lengths and
MPJPE stay within a stated factor, the 3D comes back within a few frames of a swap burst and
swapped labels do not teach the lengths. ``OFF`` (the solver without its detector handling)
fails the swap tests, which is checked by ``test_the_swap_tests_can_fail``.
"""

from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.keypoint_filter import LabelSwaps, mirror_pairs
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.tools import detector_faults, synthetic
import numpy as np
import pytest

FPS = 30.0
FRAMES = 240
OFF = {'label_swaps': False, 'robust_update': False}


def sequence(name: str, seed: int = 0):
    """Return (skeleton, truth (T,J,3), camera, clean pixels, confidences, depths, lengths)."""
    skeleton = load_skeleton(name)
    lengths = synthetic.human_lengths(skeleton)
    truth = synthetic.make_motion(skeleton, lengths, FRAMES, fps=FPS, motion='walk',
                                  distance=4.0, seed=seed)
    _, camera = synthetic.default_camera()
    pixels, conf, depths = synthetic.observe(camera, truth, reference=skeleton)
    return skeleton, truth, camera, pixels, conf, depths, lengths


def solve(skeleton, camera, pixels, conf, depths, options=None):
    """Run robust frame by frame; return joints (T,J,3), final lengths and the solver."""
    solver = RobustSolver(skeleton, **(options or {}))
    joints = np.full((len(depths), skeleton.num_joints, 3), np.nan)
    for t in range(len(depths)):
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        solution = solver.solve(FrameObservation(origins, directions, float(depths[t]),
                                                 conf[t], int(round(t * 1e9 / FPS))))
        joints[t] = solution.joints
    return joints, solution.lengths, solver


def length_error(lengths, truth_lengths) -> float:
    """Return the mean relative part-length error."""
    return float(np.mean(np.abs(lengths - truth_lengths) / truth_lengths))


def frame_mpjpe(truth, joints) -> np.ndarray:
    """Return (T,) mean 3D error (m) over the placed non-reference joints."""
    error = np.linalg.norm(joints - truth, axis=2)
    error[:, 0] = np.nan
    return np.array([np.nanmean(row) if np.isfinite(row).any() else 0.0 for row in error])


def gaussian(pixels, sigma_px: float, seed: int):
    """Return pixels with Gaussian noise."""
    return pixels + np.random.default_rng(seed).normal(scale=sigma_px, size=pixels.shape)


def swap_run(name: str, options=None, sigma_px: float = 2.0, seed: int = 0):
    """Return the numbers of a swap-burst run and of the same run without the swaps."""
    skeleton, truth, camera, pixels, conf, depths, lengths = sequence(name, seed)
    noisy = gaussian(pixels, sigma_px, seed + 1)
    swapped, conf_s, record = detector_faults.add_faults(noisy, conf, skeleton, ('swap',),
                                                         seed=seed + 2, swap_rate=0.05)
    base_joints, base_lengths, _ = solve(skeleton, camera, noisy, conf, depths, options)
    joints, got_lengths, solver = solve(skeleton, camera, swapped, conf_s, depths, options)
    return {'record': record, 'base': frame_mpjpe(truth, base_joints),
            'error': frame_mpjpe(truth, joints),
            'base_length': length_error(base_lengths, lengths),
            'length': length_error(got_lengths, lengths), 'solver': solver}


def burst_frames(record) -> list:
    """Return the frames inside the swap bursts."""
    return [k for start, length, _ in record.swaps for k in range(start, start + length)]


def worst_recovery(run, slack: float = 0.015) -> int:
    """
    Return the most frames any burst's end took until the 3D is back near the swap-free run.

    Near: within 1.2 x its error + 15 mm. (The two runs may later part for a while without
    any swap: a reflection is a close call, decided differently after a small change.)
    """
    worst = 0
    error, base = run['error'], run['base']
    for start, length, _ in run['record'].swaps:
        end = start + length
        back = next((k for k in range(end, len(error)) if error[k] <= 1.2 * base[k] + slack),
                    len(error))
        worst = max(worst, back - end)
    return worst


# --------------------------------------------------------------------------- the generator
def test_the_generator_is_deterministic_and_does_what_it_says():
    """Swaps exchange mirror pixels for 2-8 frames; missing is NaN; the noise is ~9 px."""
    skeleton, _, _, pixels, conf, _, _ = sequence('h36m17')
    first = detector_faults.add_faults(pixels, conf, skeleton, seed=5)
    again = detector_faults.add_faults(pixels, conf, skeleton, seed=5)
    np.testing.assert_array_equal(first[0], again[0])
    swapped_only, _, record = detector_faults.add_faults(pixels, conf, skeleton, ('swap',),
                                                         seed=5)
    assert record.swaps and all(2 <= length <= 8 for _, length, _ in record.swaps)
    pairs = dict(mirror_pairs(skeleton.joint_names))
    pairs.update({b: a for a, b in list(pairs.items())})
    for start, length, joints in record.swaps:
        for j in joints:
            np.testing.assert_array_equal(swapped_only[start:start + length, j],
                                          pixels[start:start + length, pairs[j]])
    missing_px, missing_conf, record = detector_faults.add_faults(pixels, conf, skeleton,
                                                                  ('missing',), seed=5)
    assert record.missing.any() and not record.missing[:, skeleton.reference].any()
    assert np.isnan(missing_px[record.missing]).all()
    assert (missing_conf[record.missing] == 0.0).all()
    assert (missing_conf[record.low_confidence] < 0.5).all()
    noisy, _, record = detector_faults.add_faults(pixels, conf, skeleton, ('noise',), seed=5,
                                                  focal=detector_faults.TYPICAL_FOCAL)
    error = np.linalg.norm(noisy - pixels, axis=2)
    assert 8.0 < np.median(error[~record.gross]) < 10.0
    assert record.gross.any() and np.all(error[record.gross] > 10.0)


def test_mirror_pairs_cover_the_three_models():
    """l_/r_ names (h36m17, coco17) and L/R names (body25) pair up; others stay single."""
    counts = {name: len(mirror_pairs(load_skeleton(name).joint_names))
              for name in ('h36m17', 'coco17', 'body25')}
    assert counts == {'h36m17': 6, 'coco17': 8, 'body25': 11}
    assert not LabelSwaps(('pelvis', 'spine', 'head')).enabled


# ---------------------------------------------------------------------------- label swaps
@pytest.mark.parametrize('name', ['h36m17', 'coco17'])
def test_swap_bursts_are_undone_and_the_3d_comes_back(name):
    """Inside a burst the 3D is as good as without swaps; after it, back within 4 frames."""
    run = swap_run(name)
    inside = burst_frames(run['record'])
    assert len(run['record'].swaps) >= 5
    assert run['solver'].counters['label_swaps_undone'] >= 0.9 * len(inside)
    assert run['solver'].counters['label_swaps_undone'] <= len(inside) + 3
    assert np.mean(run['error'][inside]) <= 1.2 * np.mean(run['base'][inside]) + 0.005
    assert worst_recovery(run) <= 4
    # Swapped labels teach no length: within a factor 1.5 of the run without swaps.
    assert run['length'] <= 1.5 * run['base_length'] + 0.005


def test_the_swap_tests_can_fail():
    """Without the detector handling the same swap bursts break the bounds above."""
    run = swap_run('h36m17', OFF)
    inside = burst_frames(run['record'])
    assert np.mean(run['error'][inside]) > 1.2 * np.mean(run['base'][inside]) + 0.005


def test_a_clean_walk_undoes_next_to_no_swaps():
    """Without swaps in the input, hardly a frame is taken for one (false alarms)."""
    skeleton, _, camera, pixels, conf, depths, _ = sequence('coco17', 3)
    _, _, solver = solve(skeleton, camera, gaussian(pixels, 7.6, 4), conf, depths)
    assert solver.counters['label_swaps_undone'] <= 0.02 * FRAMES


# ------------------------------------------------------------- missing joints, heavy tails
def fault_vs_clean(name: str, fault: str, seed: int = 0):
    """Return (length error, MPJPE) with ``fault`` and for 9 px-median Gaussian noise."""
    skeleton, truth, camera, pixels, conf, depths, lengths = sequence(name, seed)
    focal = float(camera.project(np.array([[1.0, 0.0, 1.0]]))[0, 0]
                  - camera.project(np.array([[0.0, 0.0, 1.0]]))[0, 0])
    sigma = detector_faults.TYPICAL_PX / 1.1774 * focal / detector_faults.TYPICAL_FOCAL
    clean = gaussian(pixels, sigma, seed + 1)
    if fault == 'noise':
        faulty, conf_f, _ = detector_faults.add_faults(pixels, conf, skeleton, ('noise',),
                                                       seed=seed + 2, focal=focal)
    else:
        faulty, conf_f, _ = detector_faults.add_faults(clean, conf, skeleton, (fault,),
                                                       seed=seed + 2, focal=focal)
    out = []
    for px, cf in ((faulty, conf_f), (clean, conf)):
        joints, got, solver = solve(skeleton, camera, px, cf, depths)
        out.append((length_error(got, lengths), float(np.mean(frame_mpjpe(truth, joints))),
                    solver.ray_noise_estimate * focal))
    return out


@pytest.mark.parametrize('name, fault, bound', [('h36m17', 'missing', 1.2),
                                                ('coco17', 'missing', 1.2),
                                                ('h36m17', 'noise', 1.45),
                                                ('coco17', 'noise', 1.45)])
def test_missing_joints_and_heavy_tails_stay_near_the_clean_run(name, fault, bound):
    """
    Lengths within 1.5x (+1 %) and MPJPE within ``bound`` of Gaussian noise of equal median.

    Means over three seeds: one run's ratio swings with its reflections (heavy tails at one
    seed: 1.0-1.6). Heavy tails cost more than missing joints: the same median, far more
    errors of 20 px and beyond.
    """
    runs = np.array([[value for pair in fault_vs_clean(name, fault, seed) for value in pair]
                     for seed in range(3)])
    length, mpjpe, noise, clean_length, clean_mpjpe, clean_noise = runs.mean(axis=0)
    assert length <= 1.5 * clean_length + 0.01
    assert mpjpe <= bound * clean_mpjpe
    # The online noise level is not blown up by gross errors or missing joints.
    assert noise <= 1.5 * clean_noise


def test_the_state_keeps_the_swap_runs_and_old_states_load():
    """to_state/from_state carry the filter ages and swap runs; a state without them loads."""
    skeleton, _, camera, pixels, conf, depths, _ = sequence('h36m17')
    _, _, solver = solve(skeleton, camera, gaussian(pixels, 2.0, 1)[:60], conf[:60],
                         depths[:60])
    state = solver.to_state()
    assert 'label_swaps' in state['tracking'] and 'age' in state['tracking']
    restored = RobustSolver(skeleton)
    restored.from_state(state)
    np.testing.assert_array_equal(restored._keypoints.age, solver._keypoints.age)
    del state['tracking']['label_swaps'], state['tracking']['age']
    older = RobustSolver(skeleton)
    older.from_state(state)
    keypoints = older._keypoints
    assert (keypoints.age[np.isfinite(keypoints.m[:, 0])] >= keypoints.swaps.min_age).all()
