"""The keypoint filters' per-joint acceleration (solvers.accel_bank), alone and in the solver."""

import math

from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.accel_bank import AccelBank, FACTORS
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.tools import mocap
import numpy as np
from poses import solve_seen
import yaml

DT = 1.0 / 30.0
NOISE = 0.004  # radians: 5 px at f = 1145 px
ACCEL = 2.0    # radians / s^2: the solver's 10 m/s^2 at 5 m


def _tracks(frames: int = 300) -> np.ndarray:
    """Return (T, 3, 2) true tracks: a joint at rest, a slow sway, a fast swing."""
    t = np.arange(frames) * DT
    rest = np.zeros((frames, 2))
    sway = np.stack([0.02 * np.sin(1.0 * t), 0.01 * np.cos(0.7 * t)], axis=1)
    swing = np.stack([0.08 * np.sin(9.0 * t), 0.05 * np.cos(7.0 * t)], axis=1)
    return np.stack([rest, sway, swing], axis=1)


def _unit_q() -> tuple:
    q = ACCEL * ACCEL * 0.1
    return q * DT ** 3 / 3.0, q * DT ** 2 / 2.0, q * DT


def _run(bank: AccelBank, measured: np.ndarray, start: int = 0) -> np.ndarray:
    """Feed ``measured`` (T, J, 2) from frame ``start``; return the bank's positions."""
    joints = measured.shape[1]
    variance = np.full(joints, NOISE * NOISE)
    out = []
    for k in range(start, len(measured)):
        restart = np.full(joints, k == 0)
        bank.step(measured[k], np.ones(joints, dtype=bool), variance, DT, _unit_q(), 0.01,
                  restart)
        out.append(bank.positions(np.full((joints, 2), np.nan)) if k == 0 else
                   bank.positions(measured[k]))
    return np.array(out)


def test_each_joint_takes_the_acceleration_its_motion_makes_likeliest():
    """A joint at rest settles low, a fast swing high; both track better than one factor."""
    truth = _tracks()
    measured = truth + np.random.default_rng(1).normal(0.0, NOISE, truth.shape)
    bank = AccelBank(3)
    placed = _run(bank, measured)
    factors = bank.accel_factors()
    assert factors[0] < 0.25 and factors[2] > 1.0
    assert factors[1] < factors[2]
    # every shadow at 1x: what one acceleration for all would give
    single = AccelBank(3)
    single.factors_sq = np.ones(len(FACTORS))
    one = _run(single, measured)
    error = np.linalg.norm(placed[30:] - truth[30:], axis=2).mean(axis=0)
    error_one = np.linalg.norm(one[30:] - truth[30:], axis=2).mean(axis=0)
    assert error[0] < 0.75 * error_one[0]    # at rest: filtered more (0.65 here)
    assert error[2] < 1.05 * error_one[2]    # the swing: no worse


def test_a_heavy_tailed_error_does_not_decide_the_factor():
    """One wild keypoint (50 sigma) moves a joint at rest's choice little (capped, Huber)."""
    truth = _tracks()[:, :1]
    measured = truth + np.random.default_rng(2).normal(0.0, NOISE, truth.shape)
    clean = AccelBank(1)
    _run(clean, measured)
    measured[200, 0] += 50.0 * NOISE
    spoilt = AccelBank(1)
    placed = _run(spoilt, measured)
    assert spoilt.accel_factors()[0] < 0.25
    assert math.isclose(spoilt.accel_factors()[0], clean.accel_factors()[0], rel_tol=0.5)
    assert np.linalg.norm(placed[205] - truth[205]) < 3.0 * NOISE


def test_the_bank_round_trips_through_its_state_and_refuses_what_does_not_fit():
    truth = _tracks(120)
    measured = truth + np.random.default_rng(3).normal(0.0, NOISE, truth.shape)
    original = AccelBank(3)
    _run(original, measured[:60])
    restored = AccelBank(3)
    assert restored.from_state(yaml.safe_load(yaml.safe_dump(original.to_state())))
    np.testing.assert_array_equal(_run(restored, measured, 60), _run(original, measured, 60))
    broken = original.to_state()
    broken['score'] = broken['score'][:2]
    fresh = AccelBank(3)
    assert not fresh.from_state(broken) and not fresh.from_state(None)
    assert np.isnan(fresh.mean).all() and (fresh.accel_factors() == 1.0).all()


def _solve(truth: np.ndarray, bank: bool) -> np.ndarray:
    """Return the robust solver's joints of ``truth`` seen at 5 px (with or without the bank)."""
    return solve_seen(RobustSolver(load_skeleton('h36m17'), accel_bank=bank), truth, 5.0, 6)


def test_real_motion_at_5_px_is_placed_better_with_the_bank():
    """Real motion (a benchmark clip), the image positions of the joints: closer to the truth."""
    skeleton = load_skeleton('h36m17')
    clip = mocap.load_clips(split='benchmark')[4]
    truth = mocap.in_view(clip.positions[:240], skeleton, 1.0, distance=4.5)
    errors = []
    for bank in (True, False):
        joints = _solve(truth, bank)
        image = joints[:, :, :2] / joints[:, :, 2:]
        errors.append(np.nanmean(np.linalg.norm(image - truth[:, :, :2] / truth[:, :, 2:],
                                                axis=2)[30:]))
    assert errors[0] < 0.9 * errors[1]
