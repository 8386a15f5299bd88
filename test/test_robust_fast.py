"""
Guards of the fast ``robust`` solver: its batched forms and its accuracy on known truth.

The batched joint-limit rules, grid rows and length updates are the same functions written
two ways and are compared as such. The whole solver is checked by behaviour: on fixed seeds
its lengths and joints are within bounds of the truth (synthetic motion and a real motion
capture clip), and its windowed length update is as accurate as the whole-grid one.
"""

import math

from jointed_motion_ros.skeleton import builtin_skeleton_names, load_skeleton
from jointed_motion_ros.solvers import robust
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.keypoint_filter import median
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.solvers.robust_anatomy import HumanLimits
from jointed_motion_ros.solvers.robust_lengths import _log_rice, _logaddexp, _Rows
from jointed_motion_ros.solvers.robust_lengths import LengthEstimator, log_q
from jointed_motion_ros.tools import mocap, synthetic
import numpy as np
import pytest

FPS = 30.0


def _solve(skeleton, truth: np.ndarray, noise: float, occlusion: float, seed: int, **options):
    """Return (the solver, joints (T, J, 3)) of a sequence seen by the default camera."""
    _, camera = synthetic.default_camera()
    pixels, conf, depths = synthetic.observe(camera, truth, noise_px=noise,
                                             occlusion=occlusion, seed=seed,
                                             reference=skeleton)
    solver = RobustSolver(skeleton, **options)
    joints = []
    for t in range(len(depths)):
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        joints.append(solver.solve(FrameObservation(origins, directions, float(depths[t]),
                                                    conf[t], int(round(t * 1e9 / FPS)))).joints)
    return solver, np.array(joints)


@pytest.mark.parametrize('args, length_error, mpjpe', [
    ((2.0, 0.05, 3, 'turn'), 0.045, 0.13), ((5.0, 0.0, 4, 'wave'), 0.045, 0.18)])
def test_fixed_noisy_sequences_are_solved_within_bounds_of_the_truth(args, length_error, mpjpe):
    """120 frames at 2 px (5 % occluded) and 5 px: lengths and joints near the truth."""
    noise, occlusion, seed, motion = args
    skeleton = load_skeleton('h36m17')
    lengths = np.array(synthetic.HUMAN_LENGTHS_H36M)
    truth = synthetic.make_motion(skeleton, lengths, 120, motion=motion, distance=4.0,
                                  seed=seed)
    solver, joints = _solve(skeleton, truth, noise, occlusion, seed)
    assert np.mean(np.abs(solver.lengths - lengths) / lengths) < length_error
    assert np.all(np.abs(solver.lengths - lengths) < 4.0 * solver.uncertainty + 0.01)
    error = np.linalg.norm(joints - truth, axis=2)[30:]
    assert np.mean(np.isfinite(error)) > 0.9
    assert np.nanmean(error) < mpjpe


@pytest.mark.parametrize('noise, length_error, mpjpe', [(0.0, 0.06, 0.05), (2.0, 0.09, 0.12)])
def test_a_real_motion_capture_clip_is_solved_within_the_truth_s_bounds(noise, length_error,
                                                                        mpjpe):
    """A benchmark-split clip (never trained on), 300 frames at 4 m, default options."""
    skeleton = load_skeleton('h36m17')
    clip = mocap.load_clips(split='benchmark')[0]
    truth = mocap.in_view(clip.positions[:300], skeleton, 0.7, distance=4.0)
    lengths = np.linalg.norm(truth[:, skeleton.part_end] - truth[:, skeleton.part_start],
                             axis=2).mean(axis=0)
    solver, joints = _solve(skeleton, truth, noise, 0.0, 1)
    assert np.mean(np.abs(solver.lengths - lengths) / lengths) < length_error
    error = np.linalg.norm(joints - truth, axis=2)[30:]
    assert np.all(np.isfinite(error)) and np.mean(error) < mpjpe


def _name_sets():
    """Yield joint name tuples: the built-in models and h36m names with joints missing."""
    for name in builtin_skeleton_names():
        yield tuple(load_skeleton(name).joint_names)
    base = ['pelvis', 'rhip', 'rknee', 'rankle', 'lhip', 'lknee', 'lankle', 'spine', 'thorax',
            'neck', 'head', 'lshoulder', 'lelbow', 'lwrist', 'rshoulder', 'relbow', 'rwrist']
    optional = ['pelvis', 'rankle', 'lknee', 'thorax', 'neck', 'head', 'lshoulder', 'relbow',
                'rwrist', 'lwrist']
    rng = np.random.default_rng(1)
    for _ in range(60):
        drop = {name for name in optional if rng.random() < 0.3}
        yield tuple(f'x{i}' if name in drop else name for i, name in enumerate(base))


def test_batched_joint_limits_equal_the_rule_by_rule_form():
    """HumanLimits.cost equals cost_reference, NaN joints included, for many name sets."""
    rng = np.random.default_rng(0)
    checked = 0
    for names in _name_sets():
        limits = HumanLimits(names)
        if not limits.enabled:
            continue
        for _ in range(5):
            joints = rng.normal(size=(9, len(names), 3))
            joints[rng.random((9, len(names))) < 0.05] = np.nan
            fast, slow = limits.cost(joints), limits.cost_reference(joints)
            np.testing.assert_array_equal(np.isnan(fast), np.isnan(slow))
            np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-12)
        checked += 1
    assert checked > 20


def test_grid_rows_equal_the_table_and_rice_formulas():
    """_Rows.log_q and log_side_on equal log_q and _log_rice on the length grid."""
    estimator = LengthEstimator(8)
    rows = _Rows(estimator.grid)
    rng = np.random.default_rng(2)
    for k in range(40):
        distances = rng.uniform(1e-4, 1.5, 8)
        sigmas = np.exp(rng.uniform(math.log(1e-7), math.log(0.3), 8))
        if k % 2:
            distances = rng.uniform(0.05, 0.6, 8)
            sigmas = np.exp(rng.uniform(math.log(1e-3), math.log(0.05), 8))
        x = distances[:, None] / estimator.grid
        tau = sigmas[:, None] / estimator.grid
        want = log_q(x, tau, np.log(sigmas)[:, None] - estimator.log_grid)
        got = rows.log_q(distances, np.log(sigmas))
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11)
        want = _log_rice(np.maximum(x, 1e-12), 1.0, np.maximum(tau, 1e-6))
        got = rows.log_side_on(distances, sigmas)
        assert np.all(np.abs(got - want) <= 1e-9 * np.maximum(np.abs(want), 1.0))


def test_helpers_equal_numpy():
    """_logaddexp and median give numpy's values."""
    rng = np.random.default_rng(3)
    values = rng.uniform(-80.0, 5.0, (4, 50))
    np.testing.assert_allclose(_logaddexp(values, -5.3), np.logaddexp(values, -5.3),
                               rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(_logaddexp(values, values[::-1]),
                               np.logaddexp(values, values[::-1]), rtol=1e-15, atol=1e-15)
    for n in range(1, 36):
        sample = rng.random(n)
        assert median(sample.tolist()) == float(np.median(sample))


def _reference_update(estimator: LengthEstimator, parts, distances, sigmas) -> None:
    """Add one frame as the implementation before the speed-up did (log space, log_q)."""
    estimator.moments[parts] += np.stack([np.ones(len(parts)), distances, distances ** 2,
                                          sigmas ** 2], axis=1)
    inverse = 1.0 / estimator.grid[None, :]
    x = distances[:, None] * inverse
    tau = np.broadcast_to(sigmas[:, None] * inverse, x.shape)
    log_p = log_q(x, tau, np.log(sigmas)[:, None] - estimator.log_grid[None, :])
    share = estimator.spread_share()[parts]
    mixed = share < 1.0
    if np.any(mixed):
        w = share[mixed][:, None]
        side_on = _log_rice(x[mixed], 1.0, np.maximum(tau[mixed], 1e-6))
        log_p[mixed] = np.logaddexp(np.log(w) + log_p[mixed],
                                    np.log1p(-np.minimum(w, 0.999999)) + side_on)
    log_p = log_p - estimator.log_grid[None, :]
    if estimator.outlier_rate > 0.0:
        log_p = np.logaddexp(np.log1p(-estimator.outlier_rate) + log_p,
                             np.log(estimator.outlier_rate / estimator.outlier_range))
    estimator.count[parts] += 1.0
    estimator.loglik[parts] += log_p


@pytest.mark.parametrize('outlier_rate', [0.02, 0.0, 0.2])
def test_length_update_equals_the_log_space_form(outlier_rate):
    """The fast update (probability-space mixtures) keeps the old log-likelihoods."""
    rng = np.random.default_rng(5)
    fast = LengthEstimator(16, outlier_rate=outlier_rate)
    slow = LengthEstimator(16, outlier_rate=outlier_rate)
    for _ in range(200):
        parts = np.flatnonzero(rng.random(16) < 0.9)
        true = np.linspace(0.1, 0.45, 16)[parts]
        sines = np.sin(np.arccos(rng.uniform(0.0, 1.0, len(parts))))
        sines = np.where(parts % 2 == 0, 0.995, sines)  # even parts side-on: mixed rows
        sigmas = np.exp(rng.uniform(math.log(1e-5), math.log(0.05), len(parts)))
        distances = np.abs(true * sines + rng.normal(0.0, 1.0, len(parts)) * sigmas)
        fast.update(parts, distances, sigmas)
        _reference_update(slow, parts, distances, sigmas)
    assert np.count_nonzero(fast.spread_share() < 1.0) >= 4
    got = fast.loglik - fast.loglik.max(axis=1, keepdims=True)
    want = slow.loglik - slow.loglik.max(axis=1, keepdims=True)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(fast.estimate()[0], slow.estimate()[0], rtol=1e-12)


@pytest.mark.parametrize('outlier_rate', [0.02, 0.2])
def test_the_log_density_floor_changes_no_bit(outlier_rate):
    """Clamping log densities before exp (which is slow where it underflows) keeps the sums."""
    rng = np.random.default_rng(9)
    clamped = LengthEstimator(16, outlier_rate=outlier_rate)
    plain = LengthEstimator(16, outlier_rate=outlier_rate)
    plain._log_density_floor = -math.inf
    underflowing = 0
    for _ in range(100):
        parts = np.flatnonzero(rng.random(16) < 0.9)
        true = np.linspace(0.1, 0.45, 16)[parts]
        sines = np.where(parts % 2 == 0, 0.995, rng.uniform(0.2, 1.0, len(parts)))
        sigmas = np.exp(rng.uniform(math.log(1e-5), math.log(0.05), len(parts)))
        distances = np.abs(true * sines + rng.normal(0.0, 1.0, len(parts)) * sigmas)
        underflowing += np.count_nonzero(
            clamped._rows.log_q(distances, np.log(sigmas)) < -745.0) if clamped._rows else 0
        clamped.update(parts, distances, sigmas)
        plain.update(parts, distances, sigmas)
    assert underflowing > 1000  # the floor really clamped densities whose exp is 0
    assert np.array_equal(clamped.loglik, plain.loglik)


def test_an_unplaced_arm_joint_adds_nothing_to_the_joint_limits():
    """A missing wrist leaves the other rules' costs finite (it used to turn them all NaN)."""
    skeleton = load_skeleton('h36m17')
    limits = HumanLimits(tuple(skeleton.joint_names))
    joints = np.random.default_rng(4).normal(size=(5, skeleton.num_joints, 3))
    wrist = [i for i, name in enumerate(skeleton.joint_names) if 'wrist' in name.lower()][0]
    joints[:, wrist] = np.nan
    assert np.all(np.isfinite(limits.cost(joints)))
    np.testing.assert_allclose(limits.cost(joints), limits.cost_reference(joints))


@pytest.mark.parametrize('rows', [1, 5, 80])
def test_the_windowed_side_on_density_equals_the_clamped_full_one(rows):
    """``side_on_floored`` is ``max(log_side_on, floor)`` to the bit, for any number of rows."""
    estimator = LengthEstimator(rows)
    grid_rows = _Rows(estimator.grid)
    rng = np.random.default_rng(rows)
    floor = estimator._log_density_floor
    for sigma in (0.002, 0.01, 1e-7):  # narrow, wide, and the plain formula's branch
        distances = rng.uniform(0.1, 0.6, rows)
        sigmas = np.full(rows, sigma)
        want = np.maximum(grid_rows.log_side_on(distances, sigmas), floor)
        assert np.array_equal(grid_rows.side_on_floored(distances, sigmas, floor), want)


def _noisy_frames(parts: int, frames: int, seed: int):
    """Yield (parts, distances, sigmas) of noisy distance measurements, some side-on."""
    rng = np.random.default_rng(seed)
    for _ in range(frames):
        chosen = np.flatnonzero(rng.random(parts) < 0.9)
        true = np.linspace(0.1, 0.45, parts)[chosen]
        sines = np.sin(np.arccos(rng.uniform(0.0, 1.0, len(chosen))))
        sines = np.where(chosen % 3 == 0, 0.995, sines)
        sigmas = np.exp(rng.uniform(math.log(1e-3), math.log(0.01), len(chosen)))
        yield chosen, np.abs(true * sines + rng.normal(0.0, 1.0, len(chosen)) * sigmas), sigmas


@pytest.mark.parametrize('batch, rtol', [(1, 1e-12), (8, 5e-3)])
def test_windowed_length_grids_keep_the_estimates(batch, rtol):
    """Windows around the peaks give the whole grid's estimates (batched: within 0.5 %)."""
    whole = LengthEstimator(16)
    windowed = LengthEstimator(16, window=64, window_after=30, batch=batch)
    held = 0
    for parts, distances, sigmas in _noisy_frames(16, 400, 3):
        assert whole.update(parts, distances, sigmas)
        held += not windowed.update(parts, distances, sigmas, settled=np.ones(16, bool))
    assert held > (300 if batch > 1 else -1) and (held == 0) == (batch == 1)
    windowed.flush()
    np.testing.assert_allclose(windowed.estimate()[0], whole.estimate()[0], rtol=rtol)
    np.testing.assert_allclose(windowed.estimate()[1], whole.estimate()[1], rtol=40 * rtol)
    np.testing.assert_allclose(windowed.count, whole.count)
    # Outside the windows the grid stays below the peak by at least as much as it was.
    lowest = np.min(windowed.loglik - windowed.loglik.max(axis=1, keepdims=True), axis=1)
    assert np.all(lowest < -50.0)


def test_an_unsettled_length_is_never_held():
    """Parts not marked settled take the whole-grid update at once (the same values)."""
    whole = LengthEstimator(16)
    windowed = LengthEstimator(16, window=64, window_after=0, batch=8)
    settled = np.arange(16) % 2 == 0
    for parts, distances, sigmas in _noisy_frames(16, 60, 4):
        whole.update(parts, distances, sigmas)
        windowed.update(parts, distances, sigmas, settled=settled)
    assert np.array_equal(windowed.loglik[~settled], whole.loglik[~settled])
    assert not np.array_equal(windowed.loglik[settled], whole.loglik[settled])


def _windowed_and_whole(skeleton, motion: str, noise: float, seed: int, monkeypatch) -> dict:
    """Return {window: (final lengths, wrong-side share)} of the default and whole-grid forms."""
    truth = np.array(synthetic.HUMAN_LENGTHS_H36M)
    _, camera = synthetic.default_camera()
    joints = synthetic.make_motion(skeleton, truth, 300, motion=motion, distance=4.0,
                                   seed=seed)
    pixels, conf, depths = synthetic.observe(camera, joints, noise_px=noise, seed=seed + 1,
                                             reference=skeleton)
    runs = {}
    for window in (robust.LENGTH_WINDOW, 0):
        with monkeypatch.context() as patch:
            patch.setattr(robust, 'LENGTH_WINDOW', window)
            solver = RobustSolver(skeleton)
            placed = []
            for t in range(300):
                origins, directions = camera.rays(pixels[t], float(depths[t]))
                placed.append(solver.solve(FrameObservation(
                    origins, directions, float(depths[t]), conf[t],
                    int(round(t * 1e9 / FPS)))).joints)
        sides = synthetic.true_reflections(skeleton, np.array(placed))
        runs[window] = (solver.lengths, np.mean(sides != synthetic.true_reflections(
            skeleton, joints)))
    return runs


@pytest.mark.parametrize('motion, noise, seeds', [('walk', 2.0, (1,)),
                                                  ('mixed', 5.0, (1, 2, 3, 4))])
def test_windowed_lengths_are_as_accurate_as_the_whole_grid(motion, noise, seeds,
                                                            monkeypatch):
    """
    Over 300 frames the default solver is as accurate as the whole-grid form.

    At 5 px one run is chaotic (a side flipped differently moves the lengths by up to 2.6
    points either way), so that case compares means over seeds.
    """
    skeleton = load_skeleton('h36m17')
    truth = np.array(synthetic.HUMAN_LENGTHS_H36M)
    assert robust.LENGTH_WINDOW > 0
    # the live torso widths would turn the forms' rounding into different steps of theirs
    monkeypatch.setattr(robust, '_width_tracker', lambda *args: None)
    errors, wrong, lengths = [], [], []
    for seed in seeds:
        runs = _windowed_and_whole(skeleton, motion, noise, seed, monkeypatch)
        (fast, fast_wrong), (whole, whole_wrong) = runs[robust.LENGTH_WINDOW], runs[0]
        if robust.LENGTH_BATCH == 1:  # windows only: the same estimates to rounding
            np.testing.assert_allclose(fast, whole, rtol=1e-9)
            assert fast_wrong == whole_wrong
        errors.append([np.mean(np.abs(form - truth) / truth) for form in (fast, whole)])
        wrong.append([fast_wrong, whole_wrong])
        lengths.append([fast, whole])
    fast_error, whole_error = np.mean(errors, axis=0)
    fast_wrong, whole_wrong = np.mean(wrong, axis=0)
    fast, whole = np.mean(lengths, axis=0)
    np.testing.assert_allclose(fast, whole, rtol=0.03)
    assert fast_error < whole_error + 0.002
    assert fast_wrong < whole_wrong + 0.02
