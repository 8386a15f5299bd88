"""
A floor for the ``robust`` solver: the per-frame work it cannot avoid, timed in Python + numpy.

The issue asks for 20 000 frames/s (50 us per frame) for 17 joints on one core; ``robust``
runs at ~560 frames/s (~1.8 ms). The core solver stays plain Python + numpy (no compiled
extensions, no numba), so the question is whether 50 us is reachable at all under that rule.
This script times, each piece alone and written as cheaply as I could, the work a solver
doing what robust does needs every frame, on the frames of the throughput scene
(``throughput.scene``, the FrameObservations of ``throughput.observations``):

1. Placement: ``make_solver('seed', skeleton).solve`` (the paper: one ray-sphere per part,
   already a plain-float loop).
2. Keypoint filter: one constant-velocity Kalman step of the 17 x 2 pixels with precomputed
   steady-state gains (no covariance update, no noise estimate, no gating), in numpy as
   predict + correct (7 ufunc calls), in numpy fused into one 2 x 2 matrix product
   (``s = M s + K z``, the same filter), and in plain floats.
3. Rays from the filtered pixels: ``CameraModel.rays`` and, for the floor, its arithmetic
   alone (``_plain_rays``: one multiply and one add into a preallocated (17, 3) buffer; the
   origins of a perspective camera are constant zeros).
4. Lengths: one frame's update of the per-part log-likelihood grid robust keeps
   (``LengthEstimator``: 16 parts x 768 log-spaced lengths), with the argmax read-out.
   (a) The likelihood robust evaluates: the tabulated density of the isotropic sine
   (bilinear lookup, Gaussian tail beyond the table) mixed by each part's spread share with
   the side-on Rice density, over a uniform outlier floor; the share from running moments.
   Its result is checked against ``LengthEstimator.update`` on the same measurements. It is
   written with few passes but not squeezed to the last one: it takes ~50 passes over the
   (16, 768) grid, and a pass costs ~2.3 us at best (the per-call row).
   (b) The cheapest stand-in: a Gaussian log-likelihood, as subtract, square, scale, add,
   and expanded into one (16, 3) @ (3, 768) product and an add (numpy's broadcasting of a
   column against a row costs ~3 x a same-shape operation here).
   The distances are the real ray distances from the start joints the seed solver placed.
5. Reflections: the 33 hypotheses robust scores (its current reflections and its 32 mirror
   moves, ``MirrorPlan.flip_signs``), placed for all 16 parts level by level of the tree
   (5 levels), each step one array operation over every hypothesis and part of the level,
   with a trivial child-consistency score (how far each ray misses its sphere) and the
   argmin. The placement uses that perspective rays pass through the camera centre: the
   joint at ray parameter t is ``t d``, so one 17 x 17 Gram matrix of the directions gives
   every coefficient. The current reflections are the seed solver's, the lengths the
   scene's true ones; row by row the result is checked against ``base.ray_sphere``.

Printed: a markdown table of us/frame per piece (best of ``--runs``), the floor
1 + 2 + 3 + 4b and 1 + 2 + 3 + 4b + 5 against the 50 us budget (5's first row is itself a
placement, as robust's first pass is besides its second), and numpy's bare cost per call,
which is what bounds every piece: a frame of small arrays is a count of calls.

Run: ``python -m benchmarks.timing floor [--frames 1000] [--runs 5]``.
The process is pinned to one core; the best run of each piece is reported because other
load on the machine only ever slows a run down.
"""

import argparse
import math
import os
import sys
import time
import timeit

from benchmarks.throughput import F, observations, scene
from jointed_motion_ros.solvers import make_solver
from jointed_motion_ros.solvers.base import ray_sphere
from jointed_motion_ros.solvers.robust_lengths import _I0E_LARGE, _Rows, ISOTROPIC_CV
from jointed_motion_ros.solvers.robust_lengths import LengthEstimator, MIN_SPREAD
from jointed_motion_ros.tools.synthetic import HUMAN_LENGTHS_H36M
import numpy as np

BUDGET_US = 50.0
NOISE_PX = 1.0
"""The throughput scene's keypoint noise (pixels, one sigma)."""
DT = 1.0 / 30.0
MOTION_ACCEL = 10.0
"""robust's default typical joint acceleration (m/s^2) of its keypoint filters."""
OUTLIER_RATE = 0.02
OUTLIER_RANGE = 4.0


# ----------------------------------------------------------------------------- 1 placement

def placement(skeleton, obs):
    """Piece 1: the seed solver on every frame; return the last frame's joints."""
    solver = make_solver('seed', skeleton)
    for ob in obs:
        solution = solver.solve(ob)
    return solution.joints


# ----------------------------------------------------------------------------- 2 filter

def steady_gains(q: float, r: float) -> tuple[float, float]:
    """Return the steady-state Kalman gains (position, velocity) of a constant-velocity model."""
    transition = np.array([[1.0, DT], [0.0, 1.0]])
    process = q * np.array([[DT ** 3 / 3.0, DT ** 2 / 2.0], [DT ** 2 / 2.0, DT]])
    cov = np.diag([r, 1e6 * r])
    gain = np.zeros(2)
    for _ in range(2000):
        prior = transition @ cov @ transition.T + process
        previous, gain = gain, prior[:, 0] / (prior[0, 0] + r)
        cov = prior - np.outer(gain, prior[0])
    assert np.allclose(gain, previous, rtol=1e-12, atol=0.0), 'Riccati did not converge'
    return float(gain[0]), float(gain[1])


def fused_matrix(k0: float, k1: float) -> np.ndarray:
    """Return M of ``s' = M s + K z`` (predict then correct, s = (position, velocity))."""
    return np.array([[1.0 - k0, (1.0 - k0) * DT], [-k1, 1.0 - k1 * DT]])


def filter_numpy(frames, k0: float, k1: float):
    """Piece 2, numpy predict + correct on (34,) arrays; return the last (17, 2) position."""
    position = frames[0].copy()
    velocity = np.zeros_like(position)
    tmp = np.empty_like(position)
    innovation = np.empty_like(position)
    multiply, add, subtract = np.multiply, np.add, np.subtract
    for z in frames:
        multiply(velocity, DT, out=tmp)
        add(position, tmp, out=position)            # predict
        subtract(z, position, out=innovation)
        multiply(innovation, k0, out=tmp)
        add(position, tmp, out=position)            # correct
        multiply(innovation, k1, out=tmp)
        add(velocity, tmp, out=velocity)
    return position.reshape(-1, 2)


def filter_fused(frames, matrix: np.ndarray, gain: np.ndarray):
    """Piece 2, numpy ``s = M s + K z`` on a (2, 34) state; return the last (17, 2) position."""
    state = np.zeros((2, frames.shape[1]))
    state[0] = frames[0]
    product = np.empty_like(state)
    update = np.empty_like(state)
    matmul, multiply, add = np.matmul, np.multiply, np.add
    for z in frames:
        matmul(matrix, state, out=product)
        multiply(gain, z, out=update)
        add(product, update, out=state)
    return state[0].reshape(-1, 2)


def filter_plain(frames, matrix: np.ndarray, k0: float, k1: float):
    """Piece 2, plain floats (the fused form, two comprehensions); return the last position."""
    (a00, a01), (a10, a11) = matrix.tolist()
    position = frames[0].tolist()
    velocity = [0.0] * len(position)
    for frame in frames:
        z = frame.tolist()
        position, velocity = (
            [a00 * p + a01 * v + k0 * zi for p, v, zi in zip(position, velocity, z)],
            [a10 * p + a11 * v + k1 * zi for p, v, zi in zip(position, velocity, z)])
    return np.array(position).reshape(-1, 2)


def filtered_sequence(frames, matrix: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """Return (T, 17, 2) filtered pixels of every frame (setup for piece 3)."""
    state = np.zeros((2, frames.shape[1]))
    state[0] = frames[0]
    out = np.empty_like(frames)
    for t, z in enumerate(frames):
        state = matrix @ state + gain * z
        out[t] = state[0]
    return out.reshape(len(frames), -1, 2)


# ----------------------------------------------------------------------------- 3 rays

def rays_camera(filtered, camera):
    """Piece 3 through the package's API: ``CameraModel.rays``; return the last directions."""
    for pixels in filtered:
        _, directions = camera.rays(pixels)
    return directions


def rays_cheapest(filtered, camera):
    """Piece 3, the arithmetic of ``_plain_rays`` alone into one buffer; return it."""
    scale, offset = camera._scale, camera._offset
    directions = np.empty((filtered.shape[1], 3))
    directions[:, 2] = 1.0
    xy = directions[:, :2]
    multiply, add = np.multiply, np.add
    for pixels in filtered:
        multiply(pixels, scale, out=xy)
        add(xy, offset, out=xy)
    return directions


# ----------------------------------------------------------------------------- 4 lengths

def ray_distances(skeleton, obs, joints):
    """Return (T, P) distances from each placed start joint to its end's ray, and (T, P) z."""
    origins = np.stack([ob.origins for ob in obs])
    directions = np.stack([ob.directions for ob in obs])
    start = joints[:, skeleton.part_start]
    o = origins[:, skeleton.part_end]
    d = directions[:, skeleton.part_end]
    t = np.einsum('tpk,tpk->tp', start - o, d) / np.einsum('tpk,tpk->tp', d, d)
    gap = o + t[..., None] * d - start
    return np.sqrt(np.einsum('tpk,tpk->tp', gap, gap)), start[..., 2]


class RiceConstants:
    """Robust's likelihood rows (``_Rows``) on a length grid, with the grid's own factors."""

    def __init__(self, grid: np.ndarray) -> None:
        """Build the rows and the factors the mixture uses."""
        self.rows = _Rows(grid)
        self.grid = grid
        self.inverse = 1.0 / grid
        self.sqrt_grid = np.sqrt(grid)
        self.scaled_inverse = self.inverse * (1.0 - OUTLIER_RATE)


def lengths_rice(distances, sigmas, rice: RiceConstants):
    """
    Piece 4a: robust's likelihood for every part and length each frame, then the argmax.

    Return the (P, G) summed log-likelihood and the (P,) peak lengths of the last frame.
    """
    parts, size = len(distances[0]), len(rice.grid)
    loglik = np.zeros((parts, size))
    count = np.zeros(parts)
    s1, s2, ss = np.zeros(parts), np.zeros(parts), np.zeros(parts)
    grid, inverse = rice.grid, rice.inverse
    log, exp, sqrt = np.log, np.exp, np.sqrt
    floor = OUTLIER_RATE / OUTLIER_RANGE
    for d, s in zip(distances, sigmas):
        # The spread share from running moments (robust_lengths.spread_share).
        count += 1.0
        s1 += d
        s2 += d * d
        ss += s * s
        mean = s1 / count
        spread = np.maximum(s2 / count - mean * mean - ss / count, 0.0)
        share = np.minimum(np.maximum(sqrt(spread) / (mean * ISOTROPIC_CV), MIN_SPREAD), 1.0)
        share[count < 10.0] = 1.0
        value = rice.rows.log_q(d, log(s))  # log q(D / L, sigma / L), robust's own
        # Below exp(-300) the products that follow reach subnormal numbers, and an operation
        # on those costs ~50 x a normal one here; against the outlier floor added below
        # (ulp ~1e-18) values under ~1e-100 change nothing, so clamping is exact.
        np.maximum(value, -300.0, out=value)
        prob = exp(value, out=value)
        # The side-on Rice density (large-argument Bessel branch, as robust's fast path).
        ratio = (d[:, None] - grid) * (1.0 / s)[:, None]
        u = (3.75 * s * s / d)[:, None] * inverse
        np.minimum(u, 1.0, out=u)
        poly = u * 0.00392377
        for coefficient in _I0E_LARGE:
            poly += coefficient
            poly *= u
        poly += 0.39894228
        np.square(ratio, out=ratio)
        ratio *= -0.5
        np.maximum(ratio, -300.0, out=ratio)
        side = exp(ratio, out=ratio)
        side *= poly
        side *= (sqrt(d) / s * (1.0 - np.minimum(share, 0.999999)))[:, None]
        side *= rice.sqrt_grid
        prob *= share[:, None]
        prob += side
        prob *= rice.scaled_inverse
        prob += floor
        loglik += log(prob, out=prob)
        peak = grid.take(loglik.argmax(axis=1))
    return loglik, peak


def lengths_gauss(distance_columns, sigma_columns, grid: np.ndarray):
    """Piece 4b: a Gaussian log-likelihood per part and length, then the argmax; as 4a."""
    parts = distance_columns.shape[1]
    loglik = np.zeros((parts, len(grid)))
    term = np.empty_like(loglik)
    weight = np.empty((parts, 1))
    square, divide, subtract, multiply = np.square, np.divide, np.subtract, np.multiply
    for d, s in zip(distance_columns, sigma_columns):
        square(s, out=weight)
        divide(0.5, weight, out=weight)
        subtract(d, grid, out=term)
        square(term, out=term)
        multiply(term, weight, out=term)
        subtract(loglik, term, out=loglik)
        peak = grid.take(loglik.argmax(axis=1))
    return loglik, peak


def lengths_gauss_product(distances, sigmas, grid: np.ndarray):
    """Piece 4b expanded: ``loglik += [-w D^2, 2 w D, -w] @ [1, L, L^2]``; as ``lengths_gauss``."""
    parts = distances.shape[1]
    loglik = np.zeros((parts, len(grid)))
    term = np.empty_like(loglik)
    basis = np.stack([np.ones_like(grid), grid, grid * grid])
    coef = np.empty((parts, 3))
    constant, linear, quadratic = coef.T
    weight = np.empty(parts)
    square, divide, multiply, matmul, add = np.square, np.divide, np.multiply, np.matmul, np.add
    for d, s in zip(distances, sigmas):
        square(s, out=weight)
        divide(-0.5, weight, out=quadratic)
        multiply(quadratic, d, out=constant)
        multiply(constant, -2.0, out=linear)
        multiply(constant, d, out=constant)
        matmul(coef, basis, out=term)
        add(loglik, term, out=loglik)
        peak = grid.take(loglik.argmax(axis=1))
    return loglik, peak


# ----------------------------------------------------------------------------- 5 hypotheses

class HypothesisPlan:
    """
    Buffers, views and indices of the level-by-level placement of robust's hypotheses.

    Hypotheses run along the last (contiguous) axis and every level's ends are consecutive
    rows, so each step of a level is one contiguous array operation (a (H, n) column block
    of a (H, P) array would cost H inner loops of n elements instead).
    """

    def __init__(self, skeleton, robust, lengths: np.ndarray) -> None:
        """Lay out every hypothesis's ray parameters, one row per joint."""
        order = robust._plan.order
        self.flips = np.ascontiguousarray(robust._plan.flip_order.T)    # (P, H), level order
        parts, rows = self.flips.shape
        joints = skeleton.num_joints
        start = np.asarray(skeleton.part_start)[order]
        end = np.asarray(skeleton.part_end)[order]
        row_of = np.full(joints, -1, dtype=np.intp)     # joint -> row of t
        row_of[skeleton.reference] = 0
        row_of[end] = np.arange(1, parts + 1)
        assert np.all(row_of >= 0), 'every joint but the reference ends one part'
        self.gather = np.stack([start * joints + end, end * joints + end,
                                start * joints + start])
        self.gram = np.empty((joints, joints))
        self.coef = np.empty((3, parts))
        self.columns = np.empty((3, parts, 1))          # beta, a, b as (P, 1) columns
        self.scratch = np.empty(parts)
        self.length_sq = lengths[order] ** 2
        self.weight = 1.0 / self.length_sq
        self.sign = np.empty((parts, rows))
        self.h2 = np.empty((parts, rows))
        self.miss = np.empty((parts, rows))
        self.score = np.empty(rows)
        self.t = np.empty((joints, rows))
        self.levels = []
        beta, a, b = self.columns
        for first, last, _, starts, _ in robust._plan.levels:
            block = slice(first, last)
            self.levels.append((row_of[starts], np.empty((last - first, rows)),
                                np.empty((last - first, rows)), a[block], b[block],
                                beta[block], self.sign[block], self.h2[block],
                                self.t[first + 1:last + 1]))
        self.order, self.start, self.end = order, start, end


def reflection_signs(skeleton, obs, joints, order) -> np.ndarray:
    """Return (T, P, 1) the seed solver's reflections (+1 beyond the closest point, else -1)."""
    directions = np.stack([ob.directions for ob in obs])
    d_s = directions[:, skeleton.part_start]
    d_e = directions[:, skeleton.part_end]
    beta = np.einsum('tpk,tpk->tp', d_s, d_e) / np.einsum('tpk,tpk->tp', d_e, d_e)
    t_start = joints[:, skeleton.part_start, 2]
    t_end = joints[:, skeleton.part_end, 2]
    return np.where(t_end >= beta * t_start, 1.0, -1.0)[:, order, None]


def hypotheses(obs, signs, plan: HypothesisPlan):
    """Piece 5: place and score every hypothesis each frame; return t (J, H), score, best."""
    matmul, take, multiply, subtract = np.matmul, np.take, np.multiply, np.subtract
    divide, maximum, minimum, sqrt, add = np.divide, np.maximum, np.minimum, np.sqrt, np.add
    gram, coef, gather, scratch = plan.gram, plan.coef, plan.gather, plan.scratch
    g_se, g_ee, g_ss = coef
    beta, a, b = (column[:, 0] for column in plan.columns)
    t, h2, miss, score = plan.t, plan.h2, plan.miss, plan.score
    length_sq, weight, flips, sign, levels = (plan.length_sq, plan.weight, plan.flips,
                                              plan.sign, plan.levels)
    t_ref = t[0]
    for ob, frame_signs in zip(obs, signs):
        directions = ob.directions
        # Start joint t_s d_s, end ray t d_e: the end's closest t is beta t_s, the squared
        # distance t_s^2 C, the half width squared (L^2 - t_s^2 C) / |d_e|^2 = a - b t_s^2.
        matmul(directions, directions.T, out=gram)
        take(gram, gather, out=coef, mode='clip')
        divide(g_se, g_ee, out=beta)
        multiply(g_se, beta, out=scratch)
        subtract(g_ss, scratch, out=scratch)
        divide(scratch, g_ee, out=b)
        divide(length_sq, g_ee, out=a)
        multiply(flips, frame_signs, out=sign)
        t_ref.fill(ob.reference_depth)
        for starts, t_s, half, a_l, b_l, beta_l, sign_l, h2_l, t_end in levels:
            take(t, starts, axis=0, out=t_s, mode='clip')
            multiply(t_s, t_s, out=half)
            multiply(half, b_l, out=half)
            subtract(a_l, half, out=h2_l)
            maximum(h2_l, 0.0, out=half)
            sqrt(half, out=half)
            multiply(half, sign_l, out=half)
            multiply(t_s, beta_l, out=t_s)
            add(t_s, half, out=t_end)
        # A ray missing its sphere (h^2 < 0) by how much, summed per hypothesis.
        minimum(h2, 0.0, out=miss)
        multiply(miss, miss, out=miss)
        matmul(weight, miss, out=score)
        best = int(score.argmin())
    return t, score, best


def check_hypotheses(ob, frame_signs, plan: HypothesisPlan, t: np.ndarray) -> None:
    """Assert that every hypothesis equals a part-by-part placement with ``ray_sphere``."""
    zero = np.zeros(3)
    directions = ob.directions
    lengths = np.sqrt(plan.length_sq)
    reference = ob.reference_depth * directions[plan.start[0]]
    for row, flips in enumerate(plan.flips.T):
        joints = {int(plan.start[0]): reference}
        for k, (start, end) in enumerate(zip(plan.start.tolist(), plan.end.tolist())):
            t_closest, _, half = ray_sphere(zero, directions[end], joints[start], lengths[k])
            along = t_closest + flips[k] * frame_signs[k, 0] * (
                0.0 if math.isnan(half) else half)
            joints[end] = along * directions[end]
            assert math.isclose(along, t[k + 1, row], rel_tol=1e-9, abs_tol=1e-12), \
                f'hypothesis {row}, part {plan.order[k]}: {along} != {t[k + 1, row]}'


# ----------------------------------------------------------------------------- harness

def per_call_costs() -> dict[str, float]:
    """Return numpy's and Python's bare per-call cost (us), best of a few timeit repeats."""
    space = {'add': np.add, 'a': np.ones(34), 'b': np.ones(34), 'c': np.empty(34),
             'g': np.ones((16, 768)), 'h': np.ones((16, 768)),
             'f': lambda: None}
    costs = {}
    for label, statement, number in (
            ('np.add(a, b, out=c), 34 elements', 'add(a, b, out=c)', 200_000),
            ('np.add(g, h, out=g), 16 x 768 elements', 'add(g, h, out=g)', 20_000),
            ('an empty Python function call', 'f()', 1_000_000)):
        best = min(timeit.repeat(statement, globals=space, number=number, repeat=5))
        costs[label] = best / number * 1e6
    return costs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``timing floor`` to ``parser``."""
    parser.add_argument('--frames', type=int, default=1000)
    parser.add_argument('--runs', type=int, default=5)


def run(args: argparse.Namespace) -> int:
    """Time every piece, check its result, print the table."""
    frames = args.frames
    skeleton, obs = observations(frames)
    _, _, camera, pixels, _, depths = scene(frames)
    assert np.array_equal(camera.rays(pixels[-1])[1], obs[-1].directions), 'not the same scene'
    assert all(not ob.origins.any() for ob in obs), 'perspective rays through the centre'
    robust = make_solver('robust', skeleton)
    grid = robust._track.estimator.grid
    lengths = np.asarray(HUMAN_LENGTHS_H36M, dtype=float)
    assert lengths.size == skeleton.num_parts

    # Setup, not timed: the seed joints (their distances, reflections), gains, the filtered
    # pixels, the grid factors, the hypothesis buffers.
    seed = make_solver('seed', skeleton)
    seed_joints = np.stack([seed.solve(ob).joints for ob in obs])
    distances, start_depth = ray_distances(skeleton, obs, seed_joints)
    sigmas = (NOISE_PX / F) * math.sqrt(2.0) * np.maximum(start_depth, 0.1)
    assert np.all(np.isfinite(distances)) and np.all(distances > 0.0)
    accel_px = MOTION_ACCEL * F / float(np.median(depths))
    k0, k1 = steady_gains(0.1 * accel_px ** 2, NOISE_PX ** 2)
    matrix = fused_matrix(k0, k1)
    gain = np.array([[k0], [k1]])
    flat = np.ascontiguousarray(pixels.reshape(frames, -1))
    filtered = filtered_sequence(flat, matrix, gain)
    rice = RiceConstants(grid)
    plan = HypothesisPlan(skeleton, robust, lengths)
    signs = reflection_signs(skeleton, obs, seed_joints, plan.order)
    distance_columns = distances[:, :, None].copy()
    sigma_columns = sigmas[:, :, None].copy()

    pieces = (
        ('1 placement', 'seed solve (plain floats)', lambda: placement(skeleton, obs)),
        ('2 keypoint filter', 'numpy predict + correct, (34,)',
         lambda: filter_numpy(flat, k0, k1)),
        ('2 keypoint filter', 'numpy fused s = M s + K z, (2, 34)',
         lambda: filter_fused(flat, matrix, gain)),
        ('2 keypoint filter', 'plain floats (fused form)',
         lambda: filter_plain(flat, matrix, k0, k1)),
        ('3 rays', 'CameraModel.rays', lambda: rays_camera(filtered, camera)),
        ('3 rays', 'multiply + add into a buffer', lambda: rays_cheapest(filtered, camera)),
        ('4a lengths', f"robust's likelihood, {skeleton.num_parts} x {grid.size} + argmax",
         lambda: lengths_rice(distances, sigmas, rice)),
        ('4b lengths', 'Gaussian: subtract, square, scale, add + argmax',
         lambda: lengths_gauss(distance_columns, sigma_columns, grid)),
        ('4b lengths', f'Gaussian: ({skeleton.num_parts}, 3) @ (3, {grid.size}) + add + argmax',
         lambda: lengths_gauss_product(distances, sigmas, grid)),
        ('5 hypotheses', f'{plan.flips.shape[1]} x {skeleton.num_parts} parts, '
         f'{len(plan.levels)} levels + score', lambda: hypotheses(obs, signs, plan)),
    )
    load = os.getloadavg()
    affinity = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(affinity)})
    try:
        best = [math.inf] * len(pieces)
        results = [None] * len(pieces)
        for _ in range(args.runs):
            for index, (_, _, run) in enumerate(pieces):
                started = time.perf_counter()
                results[index] = run()
                best[index] = min(best[index], time.perf_counter() - started)
        costs = per_call_costs()
    finally:
        os.sched_setaffinity(0, affinity)
    us = [value / frames * 1e6 for value in best]

    # Every piece computed a real result of the right shape.
    joints = results[0]
    assert joints.shape == (skeleton.num_joints, 3) and np.all(np.isfinite(joints))
    assert np.allclose(joints, seed_joints[-1])
    for result in results[1:4]:
        assert result.shape == (skeleton.num_joints, 2) and np.all(np.isfinite(result))
        assert np.allclose(result, filtered[-1], rtol=1e-9, atol=1e-6)
    for result in results[4:6]:
        assert np.allclose(result, camera.rays(filtered[-1])[1], rtol=1e-12, atol=0.0)
    estimator = LengthEstimator(skeleton.num_parts, outlier_rate=OUTLIER_RATE,
                                outlier_range=OUTLIER_RANGE)
    parts = np.arange(skeleton.num_parts)
    for d, s in zip(distances, sigmas):
        estimator.update(parts, d, s)
    loglik, peak = results[6]
    assert loglik.shape == (skeleton.num_parts, grid.size) and np.all(np.isfinite(loglik))
    deviation = float(np.max(np.abs(loglik - estimator.loglik)))
    assert deviation <= 1e-6 * float(np.max(np.abs(estimator.loglik))), deviation
    assert np.array_equal(peak, grid[estimator.loglik.argmax(axis=1)])
    precision = 1.0 / sigmas ** 2
    centre = np.sum(distances * precision, axis=0) / np.sum(precision, axis=0)
    for loglik, peak in results[7:9]:
        assert loglik.shape == (skeleton.num_parts, grid.size) and np.all(np.isfinite(loglik))
        assert np.allclose(loglik, results[7][0], rtol=1e-9, atol=0.0)
        assert np.all(np.abs(np.log(peak / centre)) <= np.log(grid[1] / grid[0])), peak
    t, score, row = results[9]
    assert t.shape == (skeleton.num_joints, plan.flips.shape[1]) and np.all(np.isfinite(t))
    assert score.shape == (plan.flips.shape[1],) and np.all(np.isfinite(score))
    assert 0 <= row < plan.flips.shape[1]
    check_hypotheses(obs[-1], signs[-1], plan, t)

    floor = {'1': us[0], '2': min(us[1:4]), '3': min(us[4:6]), '4b': min(us[7:9]),
             '5': us[9]}
    chosen = {0, 1 + int(np.argmin(us[1:4])), 4 + int(np.argmin(us[4:6])),
              7 + int(np.argmin(us[7:9])), 9}
    print(f'{frames} frames of the throughput scene (h36m17, {skeleton.num_joints} joints, '
          f'{skeleton.num_parts} parts), best of {args.runs} runs, one core; load average '
          f'{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; numpy {np.__version__}, '
          f'Python {sys.version.split()[0]}')
    print()
    print('| piece | form | us/frame | in the floor |')
    print('|---|---|---:|:---:|')
    for index, ((piece, form, _), value) in enumerate(zip(pieces, us)):
        print(f'| {piece} | {form} | {value:.1f} | {"yes" if index in chosen else ""} |')
    stand_in = floor['4b']
    base = floor['1'] + floor['2'] + floor['3'] + stand_in
    total = base + floor['5']
    print(f'| **floor 1+2+3+4b** | no reflection hypotheses | **{base:.1f}** | |')
    print(f'| **floor 1+2+3+4b+5** | with the {plan.flips.shape[1]} hypotheses | '
          f'**{total:.1f}** | |')
    print(f'| budget | 20 000 frames/s | {BUDGET_US:.1f} | |')
    print(f'| 4a / 4b | the real likelihood over the stand-in | {us[6] / stand_in:.1f} x | |')
    for label, value in costs.items():
        print(f'| per call | {label} | {value:.3f} | |')
    print()
    print(f'floor without hypotheses {base / BUDGET_US:.2f} x the budget, with them '
          f'{total / BUDGET_US:.2f} x; with the real likelihood (4a for 4b) '
          f'{(total - stand_in + us[6]) / BUDGET_US:.2f} x')
    return 0
