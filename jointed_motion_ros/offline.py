"""
Whole-sequence mode (the replay's default): every recorded frame re-solved at the end.

The live pipeline solves frame by frame. Offline the whole bag is known, so once it has been
read the recorded frames are solved again with what only the end knows:

* the lengths learned from every frame (the solver's final measured estimates, the torso
  widths a side view hid widened by the poses, ``solvers.torso_widths``, and raised where the
  smoothed rays reach past them) for every frame;
* each joint's keypoint track smoothed forwards and backwards (a constant-velocity
  Rauch-Tung-Striebel smoother at the measured noise level), a gap of a few frames bridged so
  the parts below a briefly missing joint stay placed;
* each part's side chosen over the whole stretch (``solvers.sides``: pose prior, misses and a
  second-order motion cost in one Viterbi pass), weighed at the smoothed rays' noise
  (``smoothed_noise``) and with each end joint at its expected offset from side-on under that
  noise (``SideSettings.soft_tangent``): a short part (a hip, a shoulder) whose ray passes
  near or just beyond its sphere stays out of the image plane, on its chosen side, instead of
  collapsing onto the ray's closest point;
* every joint's rays and every part's offsets smoothed at the acceleration their own track
  makes likeliest (``likeliest_accel``: 1/4-4x the live filters');
* each part's depth offset (its end joint's depth less its start joint's) smoothed forwards
  and backwards over the stretch, the sides as chosen (``smooth_offsets``): each frame's
  offset is weighed by its variance, which ``sqrt(L^2 - D^2)`` makes large near side-on, at
  the live depth filters' acceleration (``robust.offset_accel``); the joints are placed again
  top-down, each end on its ray at its start's depth plus the smoothed offset.

Stretches are split where time jumps back or the solver was reset. Only ``method: robust``
has this mode; the paper's method stays as published.
"""

from dataclasses import dataclass, replace
from functools import lru_cache
import math
from typing import Callable, List, Optional

from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.depth_prior import (
    prior_variances, published_joints, side_posterior_offsets)
from jointed_motion_ros.solvers.keypoint_filter import HUBER_K2
from jointed_motion_ros.solvers.pose_prior import load_prior
from jointed_motion_ros.solvers.side_tracker import offset_variance
from jointed_motion_ros.solvers.sides import (distance_sigma, on_sphere, ray_distance,
                                              ray_parameter, Sequence3D, SideSettings,
                                              SideSmoother)
from jointed_motion_ros.solvers.torso_widths import widened
import numpy as np

MAX_BRIDGE = 15
"""Frames a missing joint's ray is interpolated across (the solver's max_coast default)."""
ACCEL_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
"""The accelerations a whole-bag track may take, times the filters' own (``likeliest_accel``):
on the training clips any grid from 1/8-8x to 1/4-4x gave the same 3D within 0.5 mm."""
REACH_QUANTILE = 0.99
"""The share of a part's ray distances its length is raised to reach (less two sigmas). On the
training clips 0.99 beat 0.95 at every noise (whole-bag length error 2.02 / 3.60 / 5.71 /
10.02 % -> 1.99 / 3.42 / 5.38 / 9.17 % at 0 / 2 / 5 / 10 px); the maximum (1.0) was worse:
a start joint on the wrong depth puts a few rays far from it."""


@dataclass
class _Frame:
    origins: np.ndarray       # (J, 3)
    directions: np.ndarray    # (J, 3)
    reference_depth: float
    stamp_ns: int
    result: object            # the pipeline's FrameResult of the causal pass


class SequenceRecorder:
    """Keeps the frames of a run; ``results`` re-solves them as one sequence at the end."""

    def __init__(self, skeleton: Skeleton, pose_prior: bool = True,
                 motion_accel: float = 10.0, offset_accel: float = 5.0,
                 depth_prior: bool = True) -> None:
        """
        Record for ``skeleton``; ``pose_prior`` uses the learned prior (human models).

        ``motion_accel``/``offset_accel``: the solver's keypoint and depth-offset filters'.
        ``depth_prior``: weigh the smoothed depth offsets by the prior (``solvers.depth_prior``).
        """
        self.skeleton = skeleton
        self.prior = load_prior(skeleton) if pose_prior else None
        self.depth_prior = bool(depth_prior)
        self.motion_accel = float(motion_accel)
        self.offset_accel = float(offset_accel)
        self._stretches: List[List[_Frame]] = [[]]

    def add(self, observation: FrameObservation, result: object) -> None:
        """Record one solved frame: its rays (as the solver got them) and causal result."""
        origins = np.array(observation.origins, dtype=float)
        directions = np.array(observation.directions, dtype=float)
        self._stretches[-1].append(_Frame(origins, directions,
                                          float(observation.reference_depth),
                                          int(observation.stamp_ns), result))

    def cut(self) -> None:
        """Start a new stretch (time jumped back, or the solver was reset)."""
        if self._stretches[-1]:
            self._stretches.append([])

    def results(self, lengths: np.ndarray, noise: float,
                orientations: Callable[[np.ndarray], np.ndarray]) -> list:
        """
        Return the recorded frames' results re-solved as sequences, in recorded order.

        ``lengths`` (P,) are the final estimates, ``noise`` the keypoint noise (radians),
        ``orientations`` the pipeline's joints -> quaternions. Lengths (raised where rays
        reach past them), lower bounds and uncertainties of every result become the final ones.
        """
        smoother = SideSmoother(self.skeleton, self.prior, SideSettings(soft_tangent=True))
        stretches = [(stretch, self._rays(stretch, noise)) for stretch in self._stretches
                     if stretch]
        if stretches:
            mean_noise = float(np.mean([rays[2] for _, rays in stretches]))
            lengths = widened(smoother, [seq for _, (seq, _, _) in stretches], lengths,
                              mean_noise)
        lengths = self._reached_lengths(stretches, np.asarray(lengths, dtype=float))
        solved = [self._solve(smoother, seq, seen, lengths, ray_noise)
                  for _, (seq, seen, ray_noise) in stretches]
        out = []
        last = stretches[-1][0][-1].result if stretches else None
        for (stretch, _), joints in zip(stretches, solved):
            for frame, placed in zip(stretch, joints):
                out.append(replace(frame.result, joints=placed,
                                   orientations=orientations(placed), lengths=lengths.copy(),
                                   placed=np.isfinite(placed[self.skeleton.part_end, 0]),
                                   lower_bounds=last.lower_bounds,
                                   uncertainty=last.uncertainty))
        return out

    def _rays(self, stretch: List[_Frame], noise: float) -> tuple:
        """Return a stretch's smoothed rays as a Sequence3D, and (T, J) where joints were seen."""
        stamps = np.array([frame.stamp_ns for frame in stretch], dtype=float) * 1e-9
        origins = np.stack([frame.origins for frame in stretch])
        directions = np.stack([frame.directions for frame in stretch])
        seen = np.isfinite(directions).all(axis=2) & np.isfinite(origins).all(axis=2)
        depth = np.array([frame.reference_depth for frame in stretch])
        accel = angular_accel(self.motion_accel, depth)
        directions = smooth_directions(directions, seen, stamps, noise, accel, adapt=True)
        ref = self.skeleton.reference
        o, d = origins[:, ref], directions[:, ref]
        reference = o + ((depth - o[:, 2]) / d[:, 2])[:, None] * d
        origins = np.where(np.isfinite(directions), np.nan_to_num(origins), np.nan)
        return (Sequence3D(origins, directions, reference, stamps), seen,
                smoothed_noise(stamps, noise, accel))

    def _solve(self, smoother: SideSmoother, seq: Sequence3D, seen: np.ndarray,
               lengths: np.ndarray, noise: float) -> np.ndarray:
        """Return (T, J, 3) joints of one stretch (NaN where not seen), rays of ``noise``."""
        joints = smoother.solve(seq, lengths, noise)
        joints[~seen] = np.nan
        joints[:, self.skeleton.reference] = seq.reference
        spread = None
        if self.depth_prior and self.prior is not None:
            spread = self.prior.depth_spread(joints)
        return smooth_offsets(self.skeleton, seq, joints, lengths, noise, self.offset_accel,
                              adapt=True, spread=spread)

    def _reached_lengths(self, stretches: list, lengths: np.ndarray) -> np.ndarray:
        """
        Return the lengths raised to what the rays reach from their start joints.

        A part's ray that passes farther from its start than the part is long proves it
        longer (the paper's bound); with noise, the REACH_QUANTILE of those distances less
        two sigmas of the smoothed rays' noise. Where the estimate already reaches that, it
        stays. The distances are from the start joints of ``_start_distance``.
        """
        out = lengths.copy()
        skeleton = self.skeleton
        starts = [self._starts(stretch, seq) for stretch, (seq, _, _) in stretches]
        for part in range(skeleton.num_parts):
            start = int(skeleton.part_start[part])
            distances, sigmas = [], []
            for (_, (seq, _, ray_noise)), joints in zip(stretches, starts):
                distances.append(self._start_distance(seq, joints, part, lengths))
                sigmas.append(distance_sigma(ray_noise, joints[:, start, 2]))
            distance = np.concatenate(distances)
            sigma = np.concatenate(sigmas)
            usable = np.isfinite(distance) & np.isfinite(sigma)
            if np.count_nonzero(usable) >= 10:
                reach = (np.quantile(distance[usable], REACH_QUANTILE)
                         - 2.0 * np.median(sigma[usable]))
                out[part] = max(out[part], reach)
        return out

    def _start_distance(self, seq: Sequence3D, joints: np.ndarray, part: int,
                        lengths: np.ndarray) -> np.ndarray:
        """
        Return (T,) the distances of a part's end ray from its start joint, at the least.

        The start joint on its smoothed ray at the causal pass's depth, or at either side of
        its own part (from that part's start there): a start on the wrong side would move
        the ray's distance past the part's length.
        """
        skeleton = self.skeleton
        start, end = int(skeleton.part_start[part]), int(skeleton.part_end[part])
        o, d = seq.origins[:, end], seq.directions[:, end]
        distance = ray_distance(joints[:, start], o, d)
        parent = int(skeleton.parent_part[part])
        if parent >= 0:
            above = joints[:, int(skeleton.part_start[parent])]
            for sign in (-1.0, 1.0):
                mirror = on_sphere(above, seq.origins[:, start], seq.directions[:, start],
                                   lengths[parent], np.full(len(above), sign))
                distance = np.fmin(distance, ray_distance(mirror, o, d))
        return distance

    def _starts(self, stretch: List[_Frame], seq: Sequence3D) -> np.ndarray:
        """Return (T, J, 3) the joints on their smoothed rays at the causal pass's depths."""
        depth = np.stack([np.asarray(frame.result.joints, dtype=float)[:, 2]
                          for frame in stretch])
        with np.errstate(invalid='ignore', divide='ignore'):
            along = (depth - seq.origins[..., 2]) / seq.directions[..., 2]
        out = seq.origins + along[..., None] * seq.directions
        out[:, self.skeleton.reference] = seq.reference
        return out


def angular_accel(motion_accel: float, depths: np.ndarray) -> float:
    """Return ``motion_accel`` (m/s^2) as an angular one at the median of ``depths`` (m)."""
    finite = depths[np.isfinite(depths)]
    return motion_accel / max(float(np.median(finite)) if finite.size else 1.0, 0.1)


def smooth_directions(directions: np.ndarray, seen: np.ndarray, stamps: np.ndarray,
                      noise: float, accel: float, adapt: bool = False) -> np.ndarray:
    """
    Return (T, J, 3) ray directions (z = 1) smoothed forwards and backwards per joint.

    A constant-velocity Kalman filter and its Rauch-Tung-Striebel pass over each joint's
    (x, y) with measurement noise ``noise`` and acceleration ``accel`` (both angular); a
    joint missing for at most MAX_BRIDGE frames is predicted across (its parts stay placed),
    longer gaps stay NaN. ``noise`` 0 returns the directions as they are (exact keypoints).
    ``adapt``: each joint at the acceleration its track makes likeliest (``likeliest_accel``).
    """
    if noise <= 0.0:
        return directions.copy()
    num_frames, num_joints = seen.shape
    xy = directions[..., :2].reshape(num_frames, -1)
    mask = np.repeat(seen, 2, axis=1)
    smoothed = smooth_tracks(xy, np.full(xy.shape, noise * noise), mask, stamps, accel,
                             group=2 if adapt else 0)
    out = directions.copy()
    out[..., :2] = smoothed.reshape(num_frames, num_joints, 2)
    out[..., 2] = 1.0
    out[~_bridged(seen, MAX_BRIDGE)] = np.nan
    return out


def smooth_tracks(values: np.ndarray, variance: np.ndarray, seen: np.ndarray,
                  stamps: np.ndarray, accel: float | np.ndarray,
                  huber_k2: float = math.inf, group: int = 0, variance_out: bool = False,
                  forward: bool = False):
    """
    Return (T, D) tracks smoothed forwards and backwards, each column on its own.

    A constant-velocity Kalman filter and its Rauch-Tung-Striebel pass: ``values`` (T, D)
    measured with ``variance`` (T, D) where ``seen`` (elsewhere predicted), acceleration
    ``accel`` (one, or (D,) one per column). A measurement more than sqrt(``huber_k2``)
    sigmas from its prediction has its variance inflated (Huber). Unseen frames are
    predicted (NaN before a first sighting). ``group`` > 0: each ``group`` columns at the
    acceleration they make likeliest (``likeliest_accel``), its candidates' filters reused.
    ``variance_out``: also return (T, D) the smoothed tracks' variances. ``forward``: the
    forward filter's estimates alone (the smoothed ones of the last frame, no pass back).
    """
    if group:
        mean, cov, pred_mean, pred_cov = _likeliest(values, variance, seen, stamps, accel,
                                                    group, huber_k2)[1]
    else:
        mean, cov, pred_mean, pred_cov, _ = _filtered(values, variance, seen, stamps, accel,
                                                      huber_k2)
    if forward:
        smoothed = (mean, cov[:, :, 0, 0]) if variance_out else mean
    else:
        smoothed = _rts(mean, cov, pred_mean, pred_cov, stamps, variance_out)
    out = (smoothed[0] if variance_out else smoothed)[..., 0]
    first = np.maximum.accumulate(seen, axis=0)
    out = np.where(first, out, np.nan)
    return (out, smoothed[1]) if variance_out else out


def likeliest_accel(values: np.ndarray, variance: np.ndarray, seen: np.ndarray,
                    stamps: np.ndarray, accel: float, group: int = 1,
                    huber_k2: float = math.inf) -> np.ndarray:
    """
    Return (D,) the acceleration, of ACCEL_FACTORS times ``accel``, each track explains best.

    The forward filters of ``smooth_tracks`` at every candidate, scored by the likelihood of
    their innovations; ``group`` neighbouring columns (a joint's x and y) share one choice.
    A dancer's wrists move harder than a walker's pelvis: one figure fits neither.
    """
    return _likeliest(values, variance, seen, stamps, accel, group, huber_k2)[0]


def _likeliest(values: np.ndarray, variance: np.ndarray, seen: np.ndarray,
               stamps: np.ndarray, accel: float, group: int, huber_k2: float) -> tuple:
    """Return ``likeliest_accel`` and the chosen filters' forward pass (as ``_filtered``)."""
    factors = np.array(ACCEL_FACTORS)
    dims, count = values.shape[1], len(factors)
    *passes, nll = _filtered(np.repeat(values, count, axis=1),
                             np.repeat(variance, count, axis=1),
                             np.repeat(seen, count, axis=1), stamps,
                             np.tile(factors * accel, dims), huber_k2, score=True)
    nll = nll.reshape(dims // group, group, count).sum(axis=1)
    best = np.repeat(np.argmin(nll, axis=1), group)
    columns = np.arange(dims) * count + best
    return factors[best] * accel, tuple(array[:, columns] for array in passes)


def _filtered(values: np.ndarray, variance: np.ndarray, seen: np.ndarray, stamps: np.ndarray,
              accel: float | np.ndarray, huber_k2: float, score: bool = False) -> tuple:
    """
    Return smooth_tracks' forward pass: filtered and predicted means and covariances.

    And with ``score`` (D,) each column's Gaussian negative log-likelihood of its innovations
    (after its first frame; the filter itself Huber-weighted as ``huber_k2`` says), else None.
    """
    num_frames, dims = values.shape
    xy = np.where(seen, values, 0.0)
    every = seen.all(axis=1).tolist()
    accel_sq = np.broadcast_to(np.square(np.asarray(accel, dtype=float)), (dims,))
    accel_sq = accel_sq[:, None, None]
    nll = np.zeros(dims) if score else None
    mean = np.zeros((num_frames, dims, 2))
    cov = np.zeros((num_frames, dims, 2, 2))
    pred_mean = np.zeros_like(mean)
    pred_cov = np.zeros_like(cov)
    m = np.stack([xy[0], np.zeros(dims)], axis=1)
    c = np.zeros((dims, 2, 2))
    c[:, 0, 0] = np.where(seen[0], variance[0], 1e6)  # unseen yet: no position known
    c[:, 1, 1] = 1.0
    robust = math.isfinite(huber_k2)
    for t in range(num_frames):
        dt = stamps[t] - stamps[t - 1] if t else 0.0
        f, q = _motion_model(_step(dt), 1.0)
        if t:
            m = m @ f.T
            c = f @ c @ f.T + accel_sq * q
        pred_mean[t], pred_cov[t] = m, c
        innovation = xy[t] - m[:, 0]
        total = c[:, 0, 0] + variance[t]
        if score and t:
            nll += np.where(seen[t], innovation * innovation / total + np.log(total), 0.0)
        if robust:
            chi2 = innovation * innovation / total
            total = np.where(chi2 > huber_k2,
                             c[:, 0, 0] + variance[t] * np.sqrt(chi2 / huber_k2), total)
        gain = c[:, :, 0] / total[:, None]
        if not every[t]:  # a column unseen: its track only predicted
            innovation = np.where(seen[t], innovation, 0.0)
            gain = np.where(seen[t][:, None], gain, 0.0)
        m = m + gain * innovation[:, None]
        c = c - gain[:, :, None] * c[:, None, 0, :]
        mean[t], cov[t] = m, c
    return mean, cov, pred_mean, pred_cov, nll


def smooth_offsets(skeleton: Skeleton, seq: Sequence3D, joints: np.ndarray,
                   lengths: np.ndarray, noise: float, accel: float,
                   adapt: bool = False, spread: Optional[np.ndarray] = None,
                   frame: Optional[int] = None) -> np.ndarray:
    """
    Return (T, J, 3) ``joints`` with each part's depth offset smoothed over the stretch.

    The offset is the end joint's depth less the start joint's, as the sides were chosen;
    each frame's is weighed by ``offset_variance`` at the rays' noise ``noise`` (radians),
    at most a part's length either way. Joints are placed again top-down, each end on its
    ray at its start's new depth plus the smoothed offset. ``noise`` 0: unchanged.
    ``adapt``: each part at the acceleration its offsets make likeliest (``likeliest_accel``).
    ``spread`` (T, P): the pose prior's depth spread of each part (``PosePrior.depth_spread``):
    the smoothed offsets are then weighed against it (``solvers.depth_prior``).
    ``frame``: place only that frame (the others' offsets still smooth it); (1, J, 3), and
    ``spread`` may then be that frame's alone (1, P).
    """
    if noise <= 0.0 or len(joints) < 2:
        return joints if frame is None else joints[[frame]]
    start, end = skeleton.part_start, skeleton.part_end
    offsets = joints[:, end, 2] - joints[:, start, 2]
    seen = np.isfinite(offsets)
    o, d = seq.origins[:, end], seq.directions[:, end]
    distance = ray_distance(joints[:, start], o, d)
    dd = np.einsum('tpk,tpk->tp', d, d)
    with np.errstate(invalid='ignore'):
        magnitude = np.sqrt(np.maximum(lengths * lengths - distance * distance, 0.0) / dd)
        sigma = distance_sigma(noise, joints[:, start, 2])
        variance = offset_variance(distance, lengths, sigma, 0.003 * lengths, magnitude, dd)
    seen &= np.isfinite(variance) & (lengths > 0.0)  # a length not learnt: left as placed
    # Huber as the keypoints': an isolated frame on the wrong side pulls its neighbours little
    index = None if frame is None else frame % len(joints)
    tracks = smooth_tracks(np.where(seen, offsets, 0.0), np.where(seen, variance, 1.0), seen,
                           seq.stamps, accel, HUBER_K2, group=1 if adapt else 0,
                           variance_out=spread is not None,
                           forward=index == len(joints) - 1)  # no frame after: no pass back
    if index is not None:
        rows = slice(index, index + 1)
        if spread is not None and len(spread) == len(joints):
            spread = spread[rows]  # given for every frame, not just that one
        seq = Sequence3D(seq.origins[rows], seq.directions[rows], seq.reference[rows],
                         seq.stamps[rows])
        joints, seen = joints[rows], seen[rows]
        tracks = tuple(track[rows] for track in tracks) if spread is not None \
            else tracks[rows]
    if spread is not None:
        smoothed = np.clip(tracks[0], -lengths, lengths)
        return _weighed(skeleton, seq, joints, smoothed, tracks[1], seen, spread, lengths)
    smoothed = np.clip(tracks, -lengths, lengths)
    out = joints.copy()
    for part in skeleton.topdown:
        s, e = int(start[part]), int(end[part])
        depth = out[:, s, 2] + smoothed[:, part]
        along = (depth - seq.origins[:, e, 2]) / seq.directions[:, e, 2]
        placed = seen[:, part] & np.isfinite(along)
        out[placed, e] = seq.origins[placed, e] + along[placed, None] * seq.directions[placed, e]
    return out


def _weighed(skeleton: Skeleton, seq: Sequence3D, joints: np.ndarray, smoothed: np.ndarray,
             variance: np.ndarray, seen: np.ndarray, spread: np.ndarray,
             lengths: np.ndarray) -> np.ndarray:
    """
    Return ``smooth_offsets``'s joints with the smoothed offsets weighed by the pose prior.

    Each part's smoothed depth difference becomes its end's offset along its ray from the
    ray's closest point to the start joint (that point's side is the part's reflection),
    whose posterior on that side (``side_posterior_offsets``) places the end from its
    start's new place, top-down.
    """
    start, end = skeleton.part_start, skeleton.part_end
    o, d = seq.origins[:, end], seq.directions[:, end]
    with np.errstate(invalid='ignore'):
        closest = ray_parameter(joints[:, start], o, d)
        along = smoothed - (o[..., 2] + closest * d[..., 2] - joints[:, start, 2])
    prior = prior_variances(spread, lengths)
    if len(joints) == 1:  # one frame (the lag's, the side window's): plain floats
        return published_joints(skeleton.topdown_joints, joints[0], seq.origins[0].tolist(),
                                seq.directions[0].tolist(), along[0].tolist(),
                                np.where(along[0] >= 0.0, 1.0, -1.0).tolist(),
                                variance[0].tolist(), prior[0].tolist(),
                                seen[0].tolist())[None]
    offsets = side_posterior_offsets(along, np.where(along >= 0.0, 1.0, -1.0), variance, prior)
    out = joints.copy()
    for part in skeleton.topdown:
        s, e = int(start[part]), int(end[part])
        with np.errstate(invalid='ignore'):
            t = ray_parameter(out[:, s], seq.origins[:, e], seq.directions[:, e])
            t += offsets[:, part]
        placed = seen[:, part] & np.isfinite(t)
        out[placed, e] = seq.origins[placed, e] + t[placed, None] * seq.directions[placed, e]
    return out


def smoothed_noise(stamps: np.ndarray, noise: float, accel: float) -> float:
    """
    Return the median noise (radians) of ``smooth_directions``'s rays of a joint always seen.

    The position variance of the same model's Kalman filter and Rauch-Tung-Striebel pass:
    what is left of the keypoints' noise ``noise`` once smoothed (the offline rays' noise).
    """
    if noise <= 0.0 or len(stamps) < 2:
        return max(noise, 0.0)
    r = noise * noise
    p00, p01, p11 = r, 0.0, 1.0
    filtered, predicted = [], []
    for t in range(len(stamps)):
        if t:
            f, q = _motion_model(_step(stamps[t] - stamps[t - 1]), accel)
            dt = f[0, 1]
            p00, p01, p11 = (p00 + 2.0 * dt * p01 + dt * dt * p11 + q[0, 0],
                             p01 + dt * p11 + q[0, 1], p11 + q[1, 1])
        predicted.append((p00, p01, p11))
        k0, k1 = p00 / (p00 + r), p01 / (p00 + r)
        p00, p01, p11 = (1.0 - k0) * p00, (1.0 - k0) * p01, p11 - k1 * p01
        filtered.append((p00, p01, p11))
    s00, s01, s11 = filtered[-1]
    out = [s00]
    for t in range(len(stamps) - 2, -1, -1):
        dt = _step(stamps[t + 1] - stamps[t])
        f00, f01, f11 = filtered[t]
        n00, n01, n11 = predicted[t + 1]
        det = n00 * n11 - n01 * n01
        a00, a01, a10, a11 = f00 + dt * f01, f01, f01 + dt * f11, f11  # P F^T
        g00, g01 = (a00 * n11 - a01 * n01) / det, (a01 * n00 - a00 * n01) / det
        g10, g11 = (a10 * n11 - a11 * n01) / det, (a11 * n00 - a10 * n01) / det
        d00, d01, d11 = s00 - n00, s01 - n01, s11 - n11  # P_s = P + G (S - N) G^T
        s00 = f00 + g00 * (g00 * d00 + g01 * d01) + g01 * (g00 * d01 + g01 * d11)
        s01 = f01 + g10 * (g00 * d00 + g01 * d01) + g11 * (g00 * d01 + g01 * d11)
        s11 = f11 + g10 * (g10 * d00 + g11 * d01) + g11 * (g10 * d01 + g11 * d11)
        out.append(s00)
    return math.sqrt(max(float(np.median(out)), 0.0))


def _step(dt: float) -> float:
    """Return a frame step (s) the motion model uses: 1/30 s for a jump or a pause."""
    return dt if 0.0 < dt < 1.0 else 1.0 / 30.0


@lru_cache(maxsize=64)
def _motion_model(dt: float, accel: float) -> tuple:
    """Return the constant-velocity transition (2, 2) over ``dt`` and its process noise."""
    f = np.array([[1.0, dt], [0.0, 1.0]])
    q = accel * accel * np.array([[dt ** 4 / 4, dt ** 3 / 2], [dt ** 3 / 2, dt * dt]])
    f.flags.writeable = False
    q.flags.writeable = False
    return f, q


def _rts(mean: np.ndarray, cov: np.ndarray, pred_mean: np.ndarray, pred_cov: np.ndarray,
         stamps: np.ndarray, variance: bool = False):
    """
    Return the Rauch-Tung-Striebel smoothed means (T, D, 2) of a filtered sequence.

    ``variance``: also (T, D) the smoothed positions' variances.
    """
    out = mean.copy()
    out_var = cov[:, :, 0, 0].copy() if variance else None
    if len(mean) >= 2:
        # the gains depend on the covariances alone: every frame's at once
        inverse = np.linalg.inv(pred_cov[1:])
        smooth_m, smooth_c = mean[-1], cov[-1]
        for t in range(len(mean) - 2, -1, -1):
            dt = stamps[t + 1] - stamps[t]
            f, _ = _motion_model(_step(dt), 0.0)
            gain = cov[t] @ f.T @ inverse[t]
            smooth_m = mean[t] + np.einsum('dij,dj->di', gain, smooth_m - pred_mean[t + 1])
            out[t] = smooth_m
            if variance:
                smooth_c = cov[t] + gain @ (smooth_c - pred_cov[t + 1]) @ np.swapaxes(gain, 1, 2)
                out_var[t] = smooth_c[:, 0, 0]
    return (out, out_var) if variance else out


def _bridged(seen: np.ndarray, limit: int) -> np.ndarray:
    """Return (T, J): seen, or inside a gap of at most ``limit`` frames between sightings."""
    out = seen.copy()
    for joint in range(seen.shape[1]):
        frames = np.nonzero(seen[:, joint])[0]
        if frames.size == 0:
            continue
        for first, second in zip(frames[:-1], frames[1:]):
            if 1 < second - first <= limit + 1:
                out[first:second, joint] = True
    return out


def noise_of(solver: object) -> float:
    """Return a solver's keypoint noise estimate (radians), or 0 if it keeps none."""
    value = getattr(solver, 'ray_noise_estimate', None)
    return float(value) if value is not None and math.isfinite(value) else 0.0


def measured_of(solver: object) -> np.ndarray:
    """Return the lengths a solver's rays showed (before live torso widths), else its lengths."""
    value = getattr(solver, 'measured_lengths', None)
    return np.asarray(solver.lengths if value is None else value, dtype=float)
