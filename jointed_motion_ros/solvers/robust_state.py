"""
The robust solver's state as plain data: ``to_state`` and ``from_state``, with their readers.

The dict holds ``lengths`` and ``lower_bounds`` (which seed either method), the per-part
length log-likelihood (relative to its peak), the noise level and, under ``tracking``, the
keypoint filters, the label-swap runs, the depth-offset filters, the side-on episodes, the
mirror evidence, the open exit tests and the length measurements held for a batch, so a node
restarted within ``max_gap`` continues exactly where it stopped. Everything has a fixed size.
Another method's (or an older) state seeds the lengths with one pseudo frame each; tracks that
do not fit are started afresh; fields added later are optional.
"""

import math
from typing import Optional

from jointed_motion_ros.errors import StateFileError
import numpy as np

STATE_VERSION = 1
NOMINAL_DT = 1.0 / 30.0
LOGLIK_FLOOR = 1.0e9
"""Stored log-likelihoods are clipped this far below each part's peak: only infinities are
(a clip at 60 let a restored noise-free track re-admit lengths it had ruled out by thousands).
"""


def to_state(solver) -> dict:
    """Return a ``RobustSolver``'s persistent state as plain data (lists, floats, str, None)."""
    track = solver._track
    estimator = track.estimator
    peak = np.max(estimator.loglik, axis=1, keepdims=True)
    relative = np.maximum(estimator.loglik - peak, -LOGLIK_FLOOR)
    relative[relative <= -LOGLIK_FLOOR] = -LOGLIK_FLOOR
    keypoints = solver._keypoints
    return {
        'format': 'robust', 'version': STATE_VERSION,
        'lengths': _floats(track.lengths), 'lower_bounds': _floats(track.bounds),
        'uncertainty': _floats(track.uncertainty),
        'uncertainty_stat': _floats(track.uncertainty_stat),
        'grid': [float(estimator.grid[0]), float(estimator.grid[-1]),
                 int(estimator.grid.size)],
        'loglik': [_floats(row) for row in relative],
        'count': _floats(estimator.count),
        'moments': [_floats(row) for row in estimator.moments],
        'exact_lengths': _floats(track.exact_lengths),
        'length_rate': _floats(track.length_rate),
        'sigma_mean': _floats(track.sigma_mean),
        'noise': {'squared': float(keypoints.noise_sq), 'frames': float(keypoints.noise_frames)},
        'tracking': _tracking_state(solver),
        'widths': _widths_state(track),
    }


def _widths_state(track) -> Optional[dict]:
    """Return the learned torso widths (``torso_widths.WidthTracker``), or None."""
    widths = track.widths
    if widths is None:
        return None
    return {'measured': _floats(track.measured), 'widths': _floats(widths.widths),
            'evidence': _floats(widths.evidence), 'weight': float(widths.weight),
            'frame': int(widths.frame)}


def _restore_widths(track, state: dict, num_parts: int) -> None:
    """Restore the learned torso widths (an older state, or none: the measured lengths)."""
    widths = track.widths
    track.measured = track.lengths.copy()
    saved = state.get('widths')
    if widths is None or not isinstance(saved, dict):
        return
    try:
        measured = _read(saved, 'measured', (num_parts,), nonnegative=True)
        learned = _read(saved, 'widths', widths.widths.shape, nonnegative=True)
        evidence = _read(saved, 'evidence', widths.evidence.shape)
        weight, frame = float(saved.get('weight', 0.0)), int(saved.get('frame', 0))
    except (StateFileError, TypeError, ValueError):
        return  # the widths are learned again
    track.measured = measured
    widths.widths, widths.evidence = learned, evidence
    widths.weight, widths.frame = max(weight, 0.0), max(frame, 0)
    track.lengths = widths.apply(measured)  # what the measured lengths and widths make


def _tracking_state(solver) -> dict:
    """Return the ``tracking`` part of the state: the keypoint and side tracks."""
    keypoints = solver._keypoints
    sides = solver._sides
    return {
        'last_stamp_ns': solver._last_stamp,
        'keypoints': [_floats(row) for row in np.concatenate(
            [keypoints.m, keypoints.mv, keypoints.mc.reshape(-1, 4)], axis=1)],
        'coast': [int(value) for value in keypoints.coast],
        'gated': [bool(value) for value in keypoints.gated],
        'age': [int(value) for value in keypoints.age],
        'label_swaps': None if keypoints.swaps is None else keypoints.swaps.to_state(),
        'accel_bank': None if keypoints.bank is None else keypoints.bank.to_state(),
        'raw_history': [_floats(row) for row in keypoints.raw_history.reshape(3, -1)],
        'delta': [_floats(row) for row in np.concatenate(
            [sides.delta, sides.delta_cov.reshape(-1, 4)], axis=1)],
        'delta_live': [bool(value) for value in sides.live],
        'near': [bool(value) for value in sides.near],
        'peak': _floats(sides.peak),
        'entry_sign': _floats(sides.entry_sign),
        'episode': [_floats(row) for row in np.concatenate(
            [sides.fit, sides.episode_time[:, None]], axis=1)],
        'last_offset': _floats(sides.last_h),
        'armed': [bool(value) for value in sides.armed],
        'band': _floats(np.asarray(sides.band, dtype=float)),
        'dt': float(solver._dt),
        'evidence': _floats(sides.evidence),
        'pending': [_floats(row) for row in np.stack(
            [sides.pending, sides.pending_ev], axis=1)],
        'held_lengths': [_floats(row) for row in solver._track.estimator.held_rows()],
    }


def from_state(solver, state: dict) -> None:
    """
    Restore a ``RobustSolver`` from ``to_state`` data, or seed it from any method's lengths.

    Raises StateFileError if the data do not fit the solver's skeleton.
    """
    if not isinstance(state, dict):
        raise StateFileError('solver state must be a mapping')
    num_parts = solver.skeleton.num_parts
    lengths = _read(state, 'lengths', (num_parts,), nonnegative=True)
    bounds = _read(state, 'lower_bounds', (num_parts,), nonnegative=True)
    solver.reset()
    track = solver._track
    estimator = track.estimator
    grid = state.get('grid')
    full = (state.get('format') == 'robust' and state.get('version') == STATE_VERSION
            and isinstance(grid, list) and len(grid) == 3
            and abs(float(grid[0]) - estimator.grid[0]) < 1e-12
            and abs(float(grid[1]) - estimator.grid[-1]) < 1e-12
            and int(grid[2]) == estimator.grid.size)
    if not full:
        _seed(track, lengths, bounds)
        return
    estimator.loglik = _read(state, 'loglik', (num_parts, estimator.grid.size))
    estimator.count = _read(state, 'count', (num_parts,), nonnegative=True)
    estimator.moments = _read(state, 'moments', (num_parts, 4), nonnegative=True)
    track.exact_lengths = _read(state, 'exact_lengths', (num_parts,), nonnegative=True)
    track.length_rate = _read(state, 'length_rate', (num_parts,), nonnegative=True)
    track.sigma_mean = _read(state, 'sigma_mean', (num_parts,), nonnegative=True)
    track.lengths = lengths
    track.bounds = bounds
    track.uncertainty = _read(state, 'uncertainty', (num_parts,), allow_nan=True)
    track.uncertainty_stat = _read(state, 'uncertainty_stat', (num_parts,), allow_nan=True)
    noise = state.get('noise') or {}
    keypoints = solver._keypoints
    try:
        keypoints.noise_sq = max(float(noise.get('squared', 0.0)), 0.0)
        keypoints.noise_frames = max(float(noise.get('frames', 0.0)), 0.0)
    except (TypeError, ValueError, AttributeError):
        raise StateFileError('solver state field noise is malformed') from None
    _restore_widths(track, state, num_parts)
    tracking = state.get('tracking')
    if isinstance(tracking, dict):
        _restore_tracking(solver, tracking)


def _seed(track, lengths: np.ndarray, bounds: np.ndarray) -> None:
    """Seed from another method's (or an older) state: one pseudo frame at each length."""
    estimator = track.estimator
    seedlings = np.maximum(lengths, bounds)  # never below the given lower bound
    known = seedlings > 0.0
    estimator.loglik[known] = -0.5 * ((estimator.log_grid[None, :]
                                       - np.log(seedlings[known])[:, None]) / 0.05) ** 2
    estimator.count[known] = 1.0
    track.exact_lengths = seedlings.copy()
    track.bounds = bounds.copy()
    track.lengths = np.where(known, seedlings, 0.0)
    track.uncertainty = np.where(known, 0.05 * seedlings, np.nan)
    track.length_rate[:] = 0.0
    track.measured = track.lengths.copy()  # seeded widths are the measured ones


def _read_tracks(solver, tracking: dict) -> Optional[dict]:
    """Return the tracks' fields read from ``tracking``, or None if any does not fit."""
    num_parts = solver.skeleton.num_parts
    num_joints = solver.skeleton.num_joints
    try:
        fields = {
            'keypoints': _read(tracking, 'keypoints', (num_joints, 8), allow_nan=True),
            'delta': _read(tracking, 'delta', (num_parts, 6), allow_nan=True),
            'history': _read(tracking, 'raw_history', (3, num_joints * 2), allow_nan=True),
            'evidence': _read(tracking, 'evidence', (len(solver._plan.moves),)),
            'coast': np.array([int(v) for v in tracking.get('coast', [])], dtype=np.intp),
            'gated': np.array([bool(v) for v in tracking.get('gated', [])], dtype=bool),
            'live': np.array([bool(v) for v in tracking.get('delta_live', [])], dtype=bool),
            'near': np.array([bool(v) for v in tracking.get('near', [])], dtype=bool),
            'peak': _read(tracking, 'peak', (num_parts,)),
            'entry_sign': _read(tracking, 'entry_sign', (num_parts,)),
            'episode': _read(tracking, 'episode', (num_parts, 10)),
            'last_offset': _read(tracking, 'last_offset', (num_parts,)),
            'dt': float(tracking.get('dt', NOMINAL_DT)),
        }
        stamp = tracking.get('last_stamp_ns')
        fields['stamp'] = None if stamp is None else int(stamp)
    except (StateFileError, TypeError, ValueError):
        return None  # tracks are optional: start them afresh
    if (fields['coast'].shape != (num_joints,) or fields['live'].shape != (num_parts,)
            or fields['near'].shape != (num_parts,)):
        return None
    return fields


def _restore_tracking(solver, tracking: dict) -> None:
    """Restore the keypoint and side tracks (left fresh if they do not fit)."""
    fields = _read_tracks(solver, tracking)
    if fields is None:
        return
    num_parts = solver.skeleton.num_parts
    sides = solver._sides
    keypoints = solver._keypoints
    sides.near = fields['near']
    sides.peak = fields['peak']
    sides.entry_sign = fields['entry_sign']
    sides.fit = fields['episode'][:, :9].copy()
    sides.episode_time = fields['episode'][:, 9].copy()
    sides.last_h = fields['last_offset']
    solver._dt = fields['dt']
    saved = fields['keypoints']
    keypoints.m = saved[:, 0:2].copy()
    keypoints.mv = np.nan_to_num(saved[:, 2:4])
    keypoints.mc = np.nan_to_num(saved[:, 4:8]).reshape(-1, 2, 2)
    keypoints.coast = fields['coast']
    if fields['gated'].shape == (solver.skeleton.num_joints,):
        keypoints.gated = fields['gated']
    _restore_swaps(keypoints, tracking)
    keypoints.raw_history = fields['history'].reshape(3, solver.skeleton.num_joints, 2)
    sides.delta = np.nan_to_num(fields['delta'][:, 0:2])
    sides.delta_cov = np.nan_to_num(fields['delta'][:, 2:6]).reshape(-1, 2, 2)
    sides.live = fields['live']
    sides.evidence = fields['evidence']
    solver._last_stamp = fields['stamp']
    try:
        pending = _read(tracking, 'pending', (num_parts, 2))
    except StateFileError:
        pending = np.zeros((num_parts, 2))  # an older state: no exit test open
    sides.pending = pending[:, 0].copy()
    sides.pending_ev = pending[:, 1].copy()
    _restore_noisy_exits(sides, tracking, num_parts)
    track = solver._track
    try:  # length measurements held for a batch (absent in older states: none)
        held = _read(tracking, 'held_lengths', track.estimator.held_rows().shape,
                     allow_nan=True)
    except StateFileError:
        held = np.zeros((0, 5))
    track.estimator.hold_rows(held)
    track.estimator.estimate(track.pairs, prior=track.prior)


def _restore_swaps(keypoints, tracking: dict) -> None:
    """Restore the filters' ages and the label-swap runs (absent in older states)."""
    try:
        age = np.array([int(v) for v in tracking.get('age') or []], dtype=np.intp)
    except (TypeError, ValueError):
        age = np.zeros(0, dtype=np.intp)
    if age.shape == keypoints.age.shape and (age >= 0).all():
        keypoints.age = age
    else:  # an older state: the restored filters count as settled
        keypoints.age = np.where(np.isfinite(keypoints.m[:, 0]), 1 << 20, 0).astype(np.intp)
    if keypoints.swaps is not None:
        keypoints.swaps.from_state(tracking.get('label_swaps'))
    if keypoints.bank is not None:  # absent in older states: the bank starts afresh
        keypoints.bank.from_state(tracking.get('accel_bank'))


def _floats(values: np.ndarray, digits: Optional[int] = None) -> list:
    """Return a list of plain floats (None for NaN), optionally rounded."""
    out = []
    for value in np.asarray(values, dtype=float).ravel():
        if not math.isfinite(value):
            out.append(None)
        else:
            out.append(round(float(value), digits) if digits is not None else float(value))
    return out


def _read(state: dict, key: str, shape: tuple, nonnegative: bool = False,
          allow_nan: bool = False) -> np.ndarray:
    """Read a nested list of numbers of ``shape`` from ``state[key]``, or raise."""
    values = state.get(key)
    if values is None:
        raise StateFileError(f'solver state has no field {key!r}')
    try:
        array = np.array([[np.nan if v is None else float(v) for v in row] for row in values]
                         if len(shape) == 2 else
                         [np.nan if v is None else float(v) for v in values], dtype=float)
    except (TypeError, ValueError):
        raise StateFileError(f'solver state field {key!r} holds a non-number') from None
    if array.shape != shape:
        raise StateFileError(f'solver state field {key!r} has shape {array.shape}, '
                             f'expected {shape}')
    finite = np.isfinite(array)
    if not allow_nan and not np.all(finite):
        raise StateFileError(f'solver state field {key!r} must hold finite numbers')
    if nonnegative and np.any(array[finite] < 0.0):
        raise StateFileError(f'solver state field {key!r} must not be negative')
    return array


def _restore_noisy_exits(sides, tracking: dict, num_parts: int) -> None:
    """Restore the noisy side-on rule's flags and bands (an older state: armed, no band)."""
    armed = tracking.get('armed')
    try:
        band = _read(tracking, 'band', (num_parts,))
    except StateFileError:
        band = None
    if (isinstance(armed, list) and len(armed) == num_parts and band is not None
            and all(isinstance(value, bool) for value in armed)):
        sides.armed = list(armed)
        sides.band = band.tolist()
    else:
        sides.armed = [True] * num_parts
        sides.band = [0.0] * num_parts
