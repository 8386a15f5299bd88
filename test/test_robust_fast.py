"""
Guards of the fast ``robust`` solver against its readable forms and frozen old values.

Its batched forms are checked against the readable ones, and the whole solver against values
frozen from the implementation before the speed-up: ``*_LENGTHS`` ... ``*_JOINTS`` are the
last frame of two fixed noisy sequences as the per-part, per-hypothesis implementation of
commit f7fe361 computed them; the fast solver agrees to rounding (lengths to ~1e-14). At
sigma = 0 px both the old and the new solver amplify rounding (a 1e-15 change of the input
rays grows to centimetres within ~50 frames), so exact-keypoint runs are not frozen here.

The frozen values hold for the whole-grid length update (``robust.LENGTH_WINDOW = 0``); the
default updates a settled length's grid only around its peak, a batch of frames at a time,
which moves the values by more than rounding: its own tests check it against the whole-grid
form (the same estimates to rounding without batching, within 0.5 % with it).
"""

import math

from jointed_motion_ros.skeleton import builtin_skeleton_names, load_skeleton
from jointed_motion_ros.solvers import robust
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.robust import _median, RobustSolver
from jointed_motion_ros.solvers.robust_anatomy import HumanLimits
from jointed_motion_ros.solvers.robust_lengths import _log_rice, _logaddexp, _Rows
from jointed_motion_ros.solvers.robust_lengths import LengthEstimator, log_q
from jointed_motion_ros.tools import synthetic
import numpy as np
import pytest

FPS = 30.0

NOISY_LENGTHS = np.array([
    0.12744559625220603, 0.44575178450769287, 0.4299724759064932, 0.1274461666557029,
    0.44575191553646215, 0.4299724759064932, 0.2315331005565437, 0.24991019145111273,
    0.11089770519574436, 0.11043731402756161, 0.14687387251998646, 0.2581319440997412,
    0.24522522121088688, 0.14687444860647836, 0.2581259016252054, 0.245219413201615])

NOISY_UNCERTAINTY = np.array([
    0.005850459023718711, 0.007144713050480589, 0.0070160063711668386,
    0.005851453096270504, 0.007101462421420473, 0.0069213360314893954,
    0.006059842117448125, 0.006168303468276654, 0.005639638494445831, 0.005649045962521721,
    0.005874507145778533, 0.007078783057002853, 0.006434193354716473, 0.005878033587908554,
    0.0070956678702929115, 0.0062748778862209064])

NOISY_LOWER_BOUNDS = np.array([
    0.11798724429503261, 0.43666706823539303, 0.4294443307761942, 0.11637216746261672,
    0.4417071182809255, 0.4291212238806377, 0.2223916791928655, 0.24821754193788076,
    0.11084715857594221, 0.10371993035972304, 0.13630757782817013, 0.25312375640840074,
    0.24320352623767783, 0.13401141208352974, 0.24397030717924217, 0.2229455367729229])

NOISY_JOINTS = np.array([
    -0.0015780499933355635, -0.06806236305139926, 4.085616616965918, 0.11956718981193981,
    -0.06629103857183011, 4.043434415175562, 0.18535210441560232, 0.355425144770427,
    3.9095201118006675, 0.2258636323247857, 0.7938060441056024, 3.836778434318207,
    -0.10067976525534947, -0.06736991356422971, 4.165799865603723, -0.12020262531991177,
    0.3560471443397981, 4.31105661466406, -0.238970882160553, 0.7661656370431977,
    4.221908182655949, -0.00394669562896655, -0.29387557820365606, 4.014759300565612,
    -0.030982059295489296, -0.5266726996463134, 3.9310185862549596, -0.023961041137363952,
    -0.624824585508656, 3.983122129964871, -0.025709227151639806, -0.756718991300083,
    4.070843915479373, -0.16689172052208393, -0.506183123653173, 3.9859836197693594,
    -0.20101642870237116, -0.3657193188316087, 4.197030220708155, -0.18642642983982147,
    -0.3482407166233223, 4.441292589571258, 0.09547633160566903, -0.5702527284713333,
    3.8707260136748167, 0.23489662405297412, -0.33496343632759973, 3.929304252936151,
    0.25912981177383587, -0.48211762235986344, 4.123785383076927]).reshape(17, 3)

WAVE_LENGTHS = np.array([
    0.14102964469558926, 0.45120241217931806, 0.41963845946097755, 0.14102964469558926,
    0.45120241217931806, 0.41963845946097755, 0.24488886612418478, 0.25206177598779284,
    0.11742566832980986, 0.10820870783212072, 0.1483107466068684, 0.27405971039233484,
    0.23228151262491825, 0.1483107466068684, 0.2740597103923347, 0.23228151262491825])

WAVE_UNCERTAINTY = np.array([
    0.013317319612694532, 0.013973891069084544, 0.013562825458235738, 0.013317319612694532,
    0.01403601515458428, 0.013623699259586756, 0.013668052077145934, 0.013445673637929426,
    0.013110164929309746, 0.012997527839885819, 0.013017492385498744, 0.013168285901805268,
    0.013127927055533195, 0.013017492385498744, 0.01337564760983577, 0.013160700297852294])

WAVE_LOWER_BOUNDS = np.array([
    0.1358004524903979, 0.4489401754431792, 0.4123799864379526, 0.1218821100940963,
    0.446622852272789, 0.4123799864379526, 0.22979166946571292, 0.24971630205608622,
    0.11315152078727733, 0.08999754502866014, 0.1483107466068684, 0.26614362143666953,
    0.1965790364881454, 0.1483107466068684, 0.26780568445363107, 0.23179462609507173])

WAVE_JOINTS = np.array([
    -0.0006096687388805451, -0.04940270341818024, 4.093793144812454, -0.12353704782761406,
    -0.09418981905771137, 4.041172708709076, -0.14182248722093538, 0.36717984151205996,
    3.951690539828234, -0.18649447179058626, 0.7641533374609522, 3.871178713313062,
    0.13441486009163978, -0.07666410112893637, 4.088844269857374, 0.1608047551269376,
    0.3992981444987194, 4.0407596106652415, 0.19048029824026236, 0.8207633715413597,
    4.107587906262558, 0.023695553040548406, -0.2868222911750743, 4.099371805124063,
    0.02905405433388835, -0.5367755537987561, 3.994060251351586, 0.04627199646664295,
    -0.6517236352733052, 3.9282399066662124, 0.04201852855043356, -0.7776931593978703,
    4.014194866582791, 0.17619944380510025, -0.5286155017134808, 3.9886404918415064,
    0.320101458510559, -0.28089868154638203, 3.994527556863661, 0.38322586749259935,
    -0.08462760935933446, 3.954302248406516, -0.1134949926965815, -0.5801449700445569,
    4.080904054729327, -0.377844827205973, -0.5461331226377335, 4.003553623332558,
    -0.5011986189198405, -0.7519627609033765, 3.985724543205483]).reshape(17, 3)


def _run(noise: float, occlusion: float, seed: int, motion: str, frames: int):
    """Return the last FrameSolution of a fixed h36m17 sequence (4 m, default camera)."""
    skeleton = load_skeleton('h36m17')
    _, camera = synthetic.default_camera()
    joints = synthetic.make_motion(skeleton, np.array(synthetic.HUMAN_LENGTHS_H36M), frames,
                                   motion=motion, distance=4.0, seed=seed)
    pixels, conf, depths = synthetic.observe(camera, joints, noise_px=noise,
                                             occlusion=occlusion, seed=seed,
                                             reference=skeleton)
    # The detector-fault handling (label swaps, Huber updates) came after the freeze; the
    # values hold for the solver without it (test_detector_faults.py tests it).
    solver = RobustSolver(skeleton, label_swaps=False, robust_update=False, pose_prior=False,
                          length_prior=True)
    for t in range(frames):
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        solution = solver.solve(FrameObservation(origins, directions, float(depths[t]),
                                                 conf[t], int(round(t * 1e9 / FPS))))
    return solution


@pytest.mark.parametrize('name, args', [('NOISY', (2.0, 0.05, 3, 'turn', 120)),
                                        ('WAVE', (5.0, 0.0, 4, 'wave', 120))])
def test_the_fast_solver_matches_the_frozen_reference(name, args, monkeypatch):
    """Lengths, uncertainty, bounds and joints equal the old implementation's to rounding."""
    monkeypatch.setattr(robust, 'LENGTH_WINDOW', 0)  # the whole-grid update, as frozen
    solution = _run(*args)
    frozen = globals()
    np.testing.assert_allclose(solution.lengths, frozen[f'{name}_LENGTHS'], rtol=1e-9)
    np.testing.assert_allclose(solution.uncertainty, frozen[f'{name}_UNCERTAINTY'], rtol=1e-7)
    np.testing.assert_allclose(solution.lower_bounds, frozen[f'{name}_LOWER_BOUNDS'],
                               rtol=1e-9)
    np.testing.assert_allclose(solution.joints, frozen[f'{name}_JOINTS'], atol=1e-6)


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
    """_logaddexp and _median give numpy's values."""
    rng = np.random.default_rng(3)
    values = rng.uniform(-80.0, 5.0, (4, 50))
    np.testing.assert_allclose(_logaddexp(values, -5.3), np.logaddexp(values, -5.3),
                               rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(_logaddexp(values, values[::-1]),
                               np.logaddexp(values, values[::-1]), rtol=1e-15, atol=1e-15)
    for n in range(1, 36):
        sample = rng.random(n)
        assert _median(sample.tolist()) == float(np.median(sample))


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


@pytest.mark.parametrize('motion, noise', [('walk', 2.0), ('mixed', 5.0)])
def test_windowed_lengths_are_as_accurate_as_the_whole_grid(motion, noise, monkeypatch):
    """Over 300 frames the default solver is as accurate as the whole-grid form."""
    skeleton = load_skeleton('h36m17')
    truth = np.array(synthetic.HUMAN_LENGTHS_H36M)
    _, camera = synthetic.default_camera()
    joints = synthetic.make_motion(skeleton, truth, 300, motion=motion, distance=4.0, seed=1)
    pixels, conf, depths = synthetic.observe(camera, joints, noise_px=noise, seed=2,
                                             reference=skeleton)
    runs = {}
    default = robust.LENGTH_WINDOW
    assert default > 0
    for window in (default, 0):
        monkeypatch.setattr(robust, 'LENGTH_WINDOW', window)
        solver = RobustSolver(skeleton)
        placed = []
        for t in range(300):
            origins, directions = camera.rays(pixels[t], float(depths[t]))
            placed.append(solver.solve(FrameObservation(
                origins, directions, float(depths[t]), conf[t], int(round(t * 1e9 / FPS)))
                ).joints)
        sides = synthetic.true_reflections(skeleton, np.array(placed))
        runs[window] = (solver.lengths, np.mean(sides != synthetic.true_reflections(
            skeleton, joints)))
    (fast, fast_wrong), (whole, whole_wrong) = runs[default], runs[0]
    if robust.LENGTH_BATCH == 1:  # windows only: the same estimates to rounding
        np.testing.assert_allclose(fast, whole, rtol=1e-9)
        assert fast_wrong == whole_wrong
    np.testing.assert_allclose(fast, whole, rtol=0.03)  # chaos: a side flip moves lengths
    assert np.mean(np.abs(fast - truth) / truth) < np.mean(np.abs(whole - truth) / truth) + 0.002
    assert fast_wrong < whole_wrong + 0.02
