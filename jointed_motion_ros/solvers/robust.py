"""
``method: robust``: the paper's geometry, noisy-measurement lengths, self-chosen reflections.

Per frame, top-down over the tree, a part's end joint lies on its viewing ray at the distance
``L`` (its length) from the placed start joint: the closest point of the ray plus or minus a
depth offset ``delta`` (the two reflections). What differs from the paper:

* Lengths (``robust_lengths``): each frame's ray distance is a noisy measurement of
  ``L * sin(angle)`` (Rice noise scaled by depth over focal length); a per-part log-likelihood
  on a fixed grid gives the maximum-likelihood length over all history, with its uncertainty.
  The sine follows an isotropic spread mixed with "always side-on" for parts whose distance
  hardly varies; symmetric parts pool their evidence; human models add a weak prior on their
  proportions (free overall scale). Parts below a still-settling length forget old evidence.
* Keypoints: a causal constant-velocity Kalman filter per joint (angular units) places the
  joints; the noise level is estimated online from third differences of the raw keypoints (or
  given); confidences weigh joints against each other; single-frame jumps are gated out.
* Reflections: each part's signed depth offset is tracked by a constant-velocity Kalman filter
  fed the magnitude ``sqrt(L^2 - D^2)`` (the distance itself near side-on); the sign follows
  the prediction. Where the two reflections meet (a side-on episode) the side is held, and on
  leaving it the part crossed if its distance reached its length (a least-squares parabola over
  the episode) and bounced otherwise. That peak test is weak (it needs the length to a
  fraction of a percent), so the exit, like a first sighting, opens a test between the two
  continuations for ``_pending_time``: the body's cost of the single-part mirror is summed
  from there on and the part switches to the other continuation once it wins by
  ``_pending_margin`` (at sigma 0 this cut wrong reflections from 15 % to 10 %). Which of the
  two mirror-image tracks a part is on is
  decided by evidence accumulated over a window (``branch_memory`` seconds): the human joint
  limits (``robust_anatomy``) and the consistency of the parts below (a wrong start makes a
  child's ray miss its sphere), comparing the current configuration with single-part, subtree,
  symmetric-pair and whole-body mirror hypotheses. A hypothesis that wins by
  ``branch_threshold`` is adopted (recovering from a wrong choice); within a frame the body can
  also overrule a close call where the motion allows it.
* Occlusion: a missing joint coasts on its 2D filter for up to ``max_coast`` frames so the
  parts below it are still placed; it is reported unplaced and no length learns from it.

Everything is constant memory per part and constant time per frame; ``to_state`` carries the
length log-likelihoods, the noise level and the trackers, so a restart continues exactly.

Speed: a frame is a few hundred small numpy operations, not thousands. Pass 1 evaluates all
hypotheses of one tree level at once on the joints' ray parameters; the per-part decisions, the
keypoint and depth filters and pass 2 run in plain floats; the joint-limit rules and the length
grid update are batched (see ``robust_anatomy._Plan`` and ``robust_lengths._Rows``). The
results equal the per-part implementation's up to rounding (``test/test_robust_fast.py``).
"""

import math
from typing import List, Optional

from jointed_motion_ros.errors import StateFileError
from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.base import FrameObservation, FrameSolution
from jointed_motion_ros.solvers.depth_evidence import depth_cost, place
from jointed_motion_ros.solvers.keypoint_filter import (HUBER_K, huber_weight, LabelSwaps,
                                                        predictions)
from jointed_motion_ros.solvers.pose_prior import load_prior
from jointed_motion_ros.solvers.robust_anatomy import HumanLimits, typical_lengths
from jointed_motion_ros.solvers.robust_lengths import LengthEstimator
import numpy as np

STATE_VERSION = 1
NOMINAL_DT = 1.0 / 30.0
GATE = 6.0
"""Keypoint innovations beyond this many sigmas are taken for detector errors (once)."""
HUBER_K2 = HUBER_K * HUBER_K
MIN_WEIGHT = 0.05
"""Confidences below this count as this (the noise grows as 1 / sqrt(confidence))."""
LENGTH_WINDOW = 128
"""Grid columns (0.65 % apart, so +-84 %) either side of a settled length's estimate a frame
updates (64 missed a second mode 55 % away overtaking the first, a real clip at 0 px)."""
LENGTH_BATCH = 1
"""Frames of settled lengths added to their grids at a time (their estimates lag as much; 8
frames cost ~0.15 points of final length error on the accuracy benchmark, so 1: off)."""


class RobustSolver:
    """Maximum-likelihood lengths, tracked reflections and joint-limit evidence (see module)."""

    method = 'robust'
    # The open exit test (see _choose): how long it stays open (s), the evidence margin for
    # switching to the other continuation, the prior evidence for the side the peak test
    # chose (0: none, it proved hardly better than chance) and for a first sighting.
    _pending_time = 1.0
    _pending_margin = 0.3
    _exit_prior = 0.0
    _first_prior = 0.0
    _exit_cap = 8.0
    _reset_on_exit = True

    def __init__(self, skeleton: Skeleton, ray_noise: float = -1.0,
                 initial_ray_noise: float = 0.002, motion_accel: float = 10.0,
                 branch_memory: float = 1.0, branch_threshold: float = 2.0,
                 joint_limits: bool = True, symmetry: bool = True, max_coast: int = 15,
                 max_gap: float = 0.5, outlier_rate: float = 0.02, smoothing: bool = True,
                 lag: int = 0, length_prior: bool = False, offset_accel: float = 40.0,
                 pose_prior: bool = True, label_swaps: bool = True,
                 robust_update: bool = True) -> None:
        """
        Build the solver; every option has a default fit for people seen at a few metres.

        ray_noise: keypoint noise as an angle (radians, i.e. pixels / focal length); -1 =
            estimate online, 0 = exact keypoints (lengths become the paper's bounds).
        initial_ray_noise: the noise assumed until the online estimate has data.
        motion_accel: typical joint acceleration (m/s^2) of the keypoint filters (smaller
            smooths more under noise and lags more in fast motion).
        branch_memory: time constant (s) of the evidence deciding between mirror tracks.
        branch_threshold: evidence margin for adopting a mirrored track.
        joint_limits: use human joint limits (only for models with human joint names).
        symmetry: pool the evidence of the model's symmetric part pairs.
        max_coast: frames a missing joint is predicted so the parts below it stay placed.
        max_gap: seconds without a frame after which tracking restarts.
        outlier_rate: share of frames assumed to be gross detector errors.
        smoothing: filter keypoints before placing joints (lengths always use raw keypoints).
        lag: frames of smoothing delay; the solver itself is causal (the pipeline holds the
            frames, see ``lagged.py``).
        length_prior: weak prior on Human3.6M proportions (free overall scale), human models
            only; off by default: other landmark conventions (motion capture) differ.
        offset_accel: typical acceleration (m/s^2) of a part's depth offset (its filter).
        pose_prior: weigh the hypotheses by the learned pose prior (human models only).
        label_swaps: undo a detector's left/right label swaps (joints paired by name).
        robust_update: Huber-weighted keypoint updates (heavy-tailed detector errors).
        """
        if lag < 0:
            raise ValueError('robust solver: the lag is a number of frames, 0 or more')
        self.skeleton = skeleton
        self.ray_noise = float(ray_noise)
        self.initial_ray_noise = float(initial_ray_noise)
        self.motion_accel = float(motion_accel)
        self.offset_accel = float(offset_accel)
        self.branch_memory = float(branch_memory)
        self.branch_threshold = float(branch_threshold)
        self.symmetry = bool(symmetry)
        self.max_coast = int(max_coast)
        self.max_gap = float(max_gap)
        self.smoothing = bool(smoothing)
        self.lag = int(lag)
        self.robust_update = bool(robust_update)
        self._swaps = LabelSwaps(tuple(skeleton.joint_names)) if label_swaps else None
        self._peak_rule_limit = 1.0
        self._near_rule = True
        self._exact = self.ray_noise == 0.0
        if self._exact:
            self.smoothing = False  # exact keypoints: nothing to smooth, geometry stays exact
        num_parts = skeleton.num_parts
        num_joints = skeleton.num_joints
        self._start = np.asarray(skeleton.part_start, dtype=np.intp)
        self._end = np.asarray(skeleton.part_end, dtype=np.intp)
        self._topdown = tuple(int(part) for part in skeleton.topdown)
        self._children = [[] for _ in range(num_parts)]
        for part in range(num_parts):
            parent = int(skeleton.parent_part[part])
            if parent >= 0:
                self._children[parent].append(part)
        self._pairs = tuple((int(a), int(b)) for a, b in getattr(skeleton, 'symmetric_parts', ()))
        self._limits = HumanLimits(tuple(skeleton.joint_names)) if joint_limits else None
        if self._limits is not None and not self._limits.enabled:
            self._limits = None
        self._pose_prior = load_prior(skeleton) if pose_prior else None
        self._moves = self._build_moves()
        self._single_row = np.zeros(num_parts, dtype=np.intp)
        for index, move in enumerate(self._moves):
            if move.size == 1:
                self._single_row[int(move[0])] = index + 1
        self._moves_of_part = [np.array([i for i, move in enumerate(self._moves) if part in move],
                                        dtype=np.intp) for part in range(num_parts)]
        self._prior = None
        if length_prior:
            prior = typical_lengths(tuple(skeleton.joint_names), self._start, self._end)
            if np.count_nonzero(np.isfinite(prior)) >= 2:
                self._prior = prior
        self._flip_signs = np.ones((1 + len(self._moves), num_parts))
        for index, move in enumerate(self._moves):
            self._flip_signs[index + 1, move] = -1.0
        self._length_rate = np.ones(num_parts)
        self._sigma_mean = np.zeros(num_parts)
        self._ancestors = []
        for part in range(num_parts):
            chain = []
            parent = int(skeleton.parent_part[part])
            while parent >= 0:
                chain.append(parent)
                parent = int(skeleton.parent_part[parent])
            self._ancestors.append(tuple(chain))
        self._move_matrix = self._flip_signs[1:] < 0.0
        self._flip_neg = (self._flip_signs < 0.0).astype(float)
        self._ancestor_matrix = np.zeros((num_parts, num_parts), dtype=bool)
        for part, chain in enumerate(self._ancestors):
            self._ancestor_matrix[part, list(chain)] = True
        self._start_l = [int(v) for v in self._start]
        self._end_l = [int(v) for v in self._end]
        # The tree levels (parts with as many ancestors), each in top-down order.
        depth = [len(chain) for chain in self._ancestors]
        self._levels = []
        order: list[int] = []
        for level in range(max(depth, default=-1) + 1):
            parts = [p for p in self._topdown if depth[p] == level]
            if parts:
                self._levels.append((len(order), len(order) + len(parts), parts,
                                     [self._start_l[p] for p in parts],
                                     [self._end_l[p] for p in parts]))
                order.extend(parts)
        self._order = np.array(order, dtype=np.intp)
        self._order_start = self._start[self._order]
        self._order_end = self._end[self._order]
        self._flip_order = self._flip_signs[:, self._order]
        self._flipped_order = self._flip_neg[:, self._order]
        # Pass 1's levels when every joint is usable, worked out once (see _picked_levels).
        self._fast_levels: Optional[list] = self._picked_levels([True] * num_joints)
        self._part_joints = list(zip(range(num_parts), self._start_l, self._end_l))
        self._topdown_joints = [(part, self._start_l[part], self._end_l[part])
                                for part in self._topdown]
        self._estimator = LengthEstimator(num_parts, outlier_rate=outlier_rate,
                                          window=LENGTH_WINDOW, batch=LENGTH_BATCH)
        self._bounds = np.zeros(num_parts)
        self._exact_lengths = np.zeros(num_parts)
        self._lengths = np.zeros(num_parts)
        self._uncertainty = np.full(num_parts, np.nan)
        self._noise_sq = 0.0
        self._noise_frames = 0.0
        # Tracking state (forgotten by reset_tracking).
        self._m = np.full((num_joints, 2), np.nan)      # filtered angular position
        self._mv = np.zeros((num_joints, 2))            # its velocity
        self._mc = np.zeros((num_joints, 2, 2))          # covariance (same for x and y)
        self._coast = np.zeros(num_joints, dtype=np.intp)
        self._gated = np.zeros(num_joints, dtype=bool)
        self.last_gated = self._gated.copy()
        self._age = np.zeros(num_joints, dtype=np.intp)   # updates since the filter started
        self._suspect = np.zeros(num_joints, dtype=bool)  # maybe swapped: no length learns
        self._raw_history = np.full((3, num_joints, 2), np.nan)
        self._delta = np.zeros((num_parts, 2))          # signed depth offset and its rate
        self._delta_cov = np.zeros((num_parts, 2, 2))
        self._delta_live = np.zeros(num_parts, dtype=bool)
        self._evidence = np.zeros(len(self._moves))
        self._last_stamp: Optional[int] = None
        self._dt = NOMINAL_DT
        self._last_h = np.zeros(num_parts)
        self._crossed = [False] * num_parts  # plain lists: per-part flags only _place reads
        self._near = np.zeros(num_parts, dtype=bool)
        self._armed = [True] * num_parts
        self._peak = np.zeros(num_parts)
        self._entry_sign = -np.ones(num_parts)
        self._fit = np.zeros((num_parts, 9))
        self._episode_time = np.zeros(num_parts)
        self._band = [0.0] * num_parts
        self._uncertainty_stat = np.full(num_parts, np.nan)
        self._pending = np.zeros(num_parts)
        self._pending_ev = np.zeros(num_parts)
        self._unsettled_now: Optional[np.ndarray] = None

    # ----------------------------------------------------------------- interface properties
    @property
    def lengths(self) -> np.ndarray:
        """Return the (P,) current length estimates (m); 0 where nothing was seen yet."""
        return self._lengths.copy()

    @property
    def lower_bounds(self) -> np.ndarray:
        """Return the (P,) lower bounds: the largest distance seen, less three noise sigmas."""
        return self._bounds.copy()

    @property
    def uncertainty(self) -> np.ndarray:
        """Return the one-sigma length uncertainties (P,) in metres; NaN where none seen."""
        return self._uncertainty.copy()

    @property
    def ray_noise_estimate(self) -> float:
        """Return the keypoint noise (radians: pixels / focal length) the solver uses now."""
        return self._noise()

    # ----------------------------------------------------------------------------- moves
    def _build_moves(self) -> list[np.ndarray]:
        """Return the mirror hypotheses tried against the current tracks (sets of parts)."""
        skeleton = self.skeleton
        num_parts = skeleton.num_parts
        moves: list[tuple[int, ...]] = []
        for part in range(num_parts):
            moves.append((part,))
            below = tuple(sorted(skeleton.below[part]))
            if below:
                moves.append((part,) + below)
        for first, second in self._pairs:
            if int(self._start[first]) == int(self._start[second]):
                moves.append((first, second))
                moves.append(tuple(sorted({first, second} | set(skeleton.below[first])
                                          | set(skeleton.below[second]))))
        moves.append(tuple(range(num_parts)))
        unique = []
        seen = set()
        for move in moves:
            key = tuple(sorted(move))
            if key not in seen:
                seen.add(key)
                unique.append(np.array(key, dtype=np.intp))
        return unique

    # ------------------------------------------------------------------------------ solve
    def solve(self, obs: FrameObservation) -> FrameSolution:
        """Place the frame's joints, update lengths, trackers and reflection evidence."""
        skeleton = self.skeleton
        self._unsettled_now = None
        dt = self._advance_time(obs.stamp_ns)
        self._dt = dt
        z_ref = float(obs.reference_depth)
        origins = np.asarray(obs.origins, dtype=float)
        directions = np.asarray(obs.directions, dtype=float)
        valid = np.isfinite(origins).all(axis=1) & np.isfinite(directions).all(axis=1)
        # Confidences weigh joints against each other: the noise level itself is measured,
        # so a detector that is never sure of anything is not penalised twice.
        weights = np.asarray(obs.weights, dtype=float)
        if not np.isfinite(weights).all():
            weights = np.nan_to_num(weights, nan=1.0)
        typical = _median(weights[valid].tolist()) if valid.any() else 1.0
        weights = np.clip(weights / max(typical, MIN_WEIGHT), MIN_WEIGHT, 1.0)
        raw_m = self._angular(origins, directions, z_ref)
        raw_m[~valid] = np.nan
        order = self._undo_swaps(raw_m, valid, weights, dt, z_ref)
        if order is not None:  # the detector swapped left and right: the frame as it is
            origins, directions, raw_m = origins[order], directions[order], raw_m[order]
            valid, weights = valid[order], weights[order]
        self._update_noise(raw_m, valid)
        noise = self._noise()
        fil_m, usable = self._filter_keypoints(raw_m, valid, weights, noise, dt, z_ref)
        if self.smoothing:
            f_origins, f_directions = self._shift_rays(origins, directions, raw_m, fil_m,
                                                       valid, usable, z_ref)
        else:
            f_origins, f_directions = origins, directions
            usable = valid
        hints = None
        if obs.reflections is not None:
            hints = np.sign(np.nan_to_num(np.asarray(obs.reflections, dtype=float)))
        joints, distances, raw_distances, start_depth = self._place(
            obs, f_origins, f_directions, origins, directions, usable, valid, weights, noise,
            dt, hints)
        if obs.joint_depths is not None:  # seen joints to their samples (depth_evidence)
            joints = place(joints, f_directions, obs.joint_depths, skeleton)
        # Lengths from the raw measurements of parts whose two joints were both seen.
        trusted = valid & ~self._gated & ~self._suspect
        seen = trusted[self._start] & trusted[self._end] & np.isfinite(raw_distances)
        raised = self._update_lengths(seen, raw_distances, start_depth, weights, noise,
                                      origins, directions)
        placed = np.isfinite(joints[self._end, 0]) & valid[self._end]
        out = joints.copy()
        out[~valid] = np.nan
        out[skeleton.reference] = joints[skeleton.reference]
        del distances
        return FrameSolution(joints=out, lengths=self._lengths.copy(),
                             lower_bounds=self._bounds.copy(),
                             uncertainty=self._uncertainty.copy(), placed=placed,
                             raised=raised)

    # --------------------------------------------------------------------------- helpers
    def _advance_time(self, stamp_ns: int) -> float:
        """Return the time step (s) since the last frame; restart tracking after a gap."""
        dt = NOMINAL_DT
        if self._last_stamp is not None:
            step = (int(stamp_ns) - self._last_stamp) * 1e-9
            if step > self.max_gap or step < 0.0:
                self.reset_tracking()
            elif step > 0.0:
                dt = step
        self._last_stamp = int(stamp_ns)
        return dt

    @property
    def counters(self) -> dict:
        """Return the solver's event counts (frames whose label swaps were undone)."""
        return {'label_swaps_undone': self._swaps.count if self._swaps is not None else 0}

    def _process_noise(self, dt: float, z_ref: float) -> tuple[float, float, float]:
        """Return the keypoint filters' process noise (q00, q01, q11) for a time step."""
        accel = self.motion_accel / max(z_ref, 0.1)
        q = accel * accel * 0.1
        return q * (dt ** 3 / 3.0), q * (dt ** 2 / 2.0), q * dt

    def _undo_swaps(self, raw_m: np.ndarray, valid: np.ndarray, weights: np.ndarray,
                    dt: float, z_ref: float) -> Optional[np.ndarray]:
        """Return the joint order undoing this frame's left/right label swaps, or None."""
        self._suspect = np.zeros(valid.shape[0], dtype=bool)
        if self._swaps is None or self._exact or not self._swaps.enabled:
            return None
        noise = self._noise()
        q00 = self._process_noise(dt, z_ref)[0]
        predicted, variance = predictions(self._m, self._mv, self._mc, dt, q00,
                                          (noise * noise + 1e-12) / weights)
        usable = np.isfinite(self._m[:, 0]) & (self._age >= self._swaps.min_age)
        order, self._suspect = self._swaps.permutation(raw_m, valid, predicted, variance,
                                                       usable)
        return order

    @staticmethod
    def _angular(origins: np.ndarray, directions: np.ndarray, z_ref: float) -> np.ndarray:
        """Return (J, 2) ray positions at the reference depth divided by it (angular units)."""
        with np.errstate(invalid='ignore'):
            scale = (z_ref - origins[:, 2]) / directions[:, 2]
            points = origins[:, :2] + scale[:, None] * directions[:, :2]
        return points / z_ref

    def _update_noise(self, raw_m: np.ndarray, valid: np.ndarray) -> None:
        """Update the online keypoint noise estimate from third differences (robust median)."""
        history = self._raw_history
        if self.ray_noise < 0.0:
            third = raw_m - 3.0 * history[0] + 3.0 * history[1] - history[2]
            values = third[np.isfinite(third).all(axis=1)].ravel()
            if values.size >= 4:
                # Var of a third difference of white noise is 20 sigma^2; median of chi2_1.
                estimate = _median((values * values).tolist()) / (20.0 * 0.4549)
                self._noise_frames += 1.0
                rate = max(1.0 / self._noise_frames, 0.01)
                self._noise_sq += rate * (estimate - self._noise_sq)
        history[2] = history[1]
        history[1] = history[0]
        history[0] = raw_m

    def _noise(self) -> float:
        """Return the keypoint noise (radians) in use."""
        if self.ray_noise >= 0.0:
            return self.ray_noise
        if self._noise_frames < 5.0:
            return self.initial_ray_noise
        return max(math.sqrt(self._noise_sq), 1e-5)

    def _filter_keypoints(self, raw_m: np.ndarray, valid: np.ndarray, weights: np.ndarray,
                          noise: float, dt: float, z_ref: float
                          ) -> tuple[np.ndarray, np.ndarray]:
        """
        Run each joint's constant-velocity filter; return positions and a usable mask.

        One filter per joint and axis (x and y share the covariance), in plain floats.
        """
        q00, q01, q11 = self._process_noise(dt, z_ref)
        rate_var = (0.5 / max(z_ref, 0.1)) ** 2
        base_r = noise * noise + 1e-12
        gate = GATE * GATE
        exact = self._exact
        max_coast = self.max_coast
        m = self._m.tolist()
        mv = self._mv.tolist()
        mc = self._mc.reshape(-1, 4).tolist()
        coast = self._coast.tolist()
        gated = self._gated.tolist()
        age = self._age.tolist()
        robust = self.robust_update and not exact
        raw = raw_m.tolist()
        weight = weights.tolist()
        nan = math.nan
        for j, seen in enumerate(valid.tolist()):
            mj, vj, cj = m[j], mv[j], mc[j]
            live = math.isfinite(mj[0])
            if live:
                # Predict.
                mj[0] = mj[0] + dt * vj[0]
                mj[1] = mj[1] + dt * vj[1]
                c00, c01, c10, c11 = cj
                a00 = c00 + dt * c10
                a01 = c01 + dt * c11
                cj[0] = a00 + a01 * dt + q00
                cj[1] = a01 + q01
                cj[2] = c10 + c11 * dt + q01
                cj[3] = c11 + q11
                coast[j] += 1
            was_gated = gated[j]
            gated[j] = False
            if seen:
                r = base_r / weight[j]
                x, y = raw[j]
                restart = not live
                if live:
                    # Gate gross detector errors (a keypoint jumping to another limb for a
                    # frame): an innovation beyond GATE sigmas is ignored once; a second one
                    # in a row is believed (the joint really moved fast) and restarts the
                    # joint's velocity.
                    i0, i1 = x - mj[0], y - mj[1]
                    s_all = cj[0] + r
                    chi2 = (i0 * i0 + i1 * i1) / s_all
                    if chi2 > gate and not exact:
                        if was_gated:
                            restart = True
                        else:
                            gated[j] = True
                    else:
                        if robust and chi2 > HUBER_K2:
                            # Heavy tails: a large innovation counts as a noisier measurement.
                            s_all = cj[0] + r / huber_weight(chi2)
                        age[j] += 1
                        g0 = cj[0] / s_all
                        g1 = cj[2] / s_all
                        mj[0] = mj[0] + g0 * i0
                        mj[1] = mj[1] + g0 * i1
                        vj[0] = vj[0] + g1 * i0
                        vj[1] = vj[1] + g1 * i1
                        c00, c01, c10, c11 = cj
                        cj[0] = c00 - g0 * c00
                        cj[1] = c01 - g0 * c01
                        cj[2] = c10 - g1 * c00
                        cj[3] = c11 - g1 * c01
                if restart:
                    age[j] = 0
                    mj[0], mj[1] = x, y
                    vj[0] = vj[1] = 0.0
                    cj[0], cj[1], cj[2], cj[3] = r, 0.0, 0.0, rate_var
                if not gated[j]:
                    coast[j] = 0
            elif coast[j] > max_coast:
                mj[0] = mj[1] = nan
                vj[0] = vj[1] = 0.0
        self._m = np.array(m)
        self._mv = np.array(mv)
        self._mc = np.array(mc).reshape(-1, 2, 2)
        self._coast = np.array(coast, dtype=np.intp)
        self._gated = np.array(gated, dtype=bool)
        self._age = np.array(age, dtype=np.intp)
        self.last_gated = self._gated.copy()
        usable = np.isfinite(self._m[:, 0])
        return self._m, usable  # a new array each frame, only read by the caller

    @staticmethod
    def _shift_rays(origins: np.ndarray, directions: np.ndarray, raw_m: np.ndarray,
                    fil_m: np.ndarray, valid: np.ndarray, usable: np.ndarray,
                    z_ref: float) -> tuple[np.ndarray, np.ndarray]:
        """Return rays through the filtered positions (same projection family as the input)."""
        out_o = []
        out_d = []
        nan3 = [math.nan] * 3
        for o, d, raw, fil, seen, ok in zip(origins.tolist(), directions.tolist(),
                                            raw_m.tolist(), fil_m.tolist(), valid.tolist(),
                                            usable.tolist()):
            if not ok:
                out_o.append(nan3)
                out_d.append(nan3)
                continue
            if seen:
                sx, sy = fil[0] - raw[0], fil[1] - raw[1]
            else:
                o, d = [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]
                sx, sy = fil
            sx = 0.0 if math.isnan(sx) else sx
            sy = 0.0 if math.isnan(sy) else sy
            if seen and abs(d[0]) + abs(d[1]) == 0.0:
                # Parallel rays translate; perspective (and unseen joints') rays turn.
                out_o.append([o[0] + z_ref * sx, o[1] + z_ref * sy, o[2]])
                out_d.append(d)
            else:
                out_o.append(o)
                out_d.append([d[0] + sx, d[1] + sy, d[2]])
        return np.array(out_o), np.array(out_d)

    def _measurement_sigma(self, depth_start: np.ndarray, depth_end: np.ndarray,
                           w_start: np.ndarray, w_end: np.ndarray, noise: float) -> np.ndarray:
        """Return the per-axis noise (m) of a start-to-ray offset from both joints' noise."""
        return noise * np.sqrt(depth_start ** 2 / w_start + depth_end ** 2 / w_end)

    def _place(self, obs: FrameObservation, origins: np.ndarray, directions: np.ndarray,
               raw_origins: np.ndarray, raw_directions: np.ndarray, usable: np.ndarray,
               valid: np.ndarray, weights: np.ndarray, noise: float, dt: float,
               hints: Optional[np.ndarray]):
        """
        Choose this frame's reflections and place the joints (two top-down passes).

        Pass 1 places the current tracks (signs predicted by each part's depth filter) and
        every mirror hypothesis, with the measured offsets ``sqrt(L^2 - D^2)``. Each is scored
        by joint limits and child consistency; per frame, a hypothesis can win against the
        prediction's motion cost (a crossing decided by the body), and over a window it can
        win outright (the whole track was mirrored). Pass 2 updates the depth filters with
        the chosen signs and places the joints with the filtered offsets.

        Pass 1 runs one tree level at a time, every part of the level and every hypothesis
        in the same array operations; the per-part decisions and pass 2 (one hypothesis) use
        plain floats.
        """
        skeleton = self.skeleton
        num_parts = skeleton.num_parts
        ref = skeleton.reference
        nan = math.nan
        distances = [nan] * num_parts
        start_depth = [nan] * num_parts
        reference = None
        for ray_o, ray_d, ok in ((raw_origins, raw_directions, valid),
                                 (origins, directions, usable)):
            if ok[ref]:
                o, d = ray_o[ref], ray_d[ref]
                reference = o + (obs.reference_depth - o[2]) / d[2] * d
                break
        if reference is None:
            self._delta_live[:] = False
            return (np.full((skeleton.num_joints, 3), np.nan), np.array(distances),
                    np.array(distances), np.array(start_depth))
        lengths = self._lengths
        length_l = lengths.tolist()
        sigma_unc = _nan_to_num(self._uncertainty, 0.0).tolist()
        sigma_track = (_nan_to_num(self._uncertainty_stat, 0.0) + 0.003 * lengths).tolist()
        crossed = [False] * num_parts
        # Predict every live depth filter (plain floats; written back before _choose).
        q = self.offset_accel ** 2 * 0.1
        q00, q01, q11 = q * (dt ** 3 / 3.0), q * (dt ** 2 / 2.0), q * dt
        x0, x1 = self._delta.T.tolist()
        c00, c01, c10, c11 = self._delta_cov.reshape(-1, 4).T.tolist()
        live = self._delta_live.tolist()
        for part in range(num_parts):
            if live[part]:
                x0[part] = x0[part] + x1[part] * dt
                a00 = c00[part] + dt * c10[part]
                a01 = c01[part] + dt * c11[part]
                c00[part] = a00 + a01 * dt + q00
                c01[part] = a01 + q01
                c10[part] = c10[part] + c11[part] * dt + q01
                c11[part] = c11[part] + q11
        predicted = x0
        pred_sign = [1.0 if value > 0.0 else -1.0 for value in predicted]
        hinted = [False] * num_parts
        if hints is not None:
            for part, value in enumerate(hints.tolist()):
                if value != 0:
                    pred_sign[part] = value
                    hinted[part] = True
        near_l = self._near.tolist()
        armed = list(self._armed)
        band_l = list(self._band)
        last_h = self._last_h.tolist()
        weight_l = weights.tolist()
        valid_l = valid.tolist()
        usable_l = usable.tolist()
        flips = self._flip_signs
        rows = flips.shape[0]
        # Every joint of every hypothesis lies on its (filtered) ray, p = o + t d (the
        # reference joint: o = the reference point, d = 0), so pass 1 tracks only t. For a
        # part with start s and end e: the end ray's parameter closest to the start is
        # alpha + beta * t_s and the squared distance is A + t_s (B + C t_s), coefficients
        # of this frame's rays taken for all parts at once (in level order).
        ray_o = origins.copy()
        ray_d = directions.copy()
        ray_o[ref] = reference
        ray_d[ref] = 0.0
        order_start, order_end = self._order_start, self._order_end
        o = ray_o[order_end]
        d = ray_d[order_end]
        o_s = ray_o[order_start]
        d_s = ray_d[order_start]
        dd_all = np.einsum('nk,nk->n', d, d)
        alpha = np.einsum('nk,nk->n', o_s - o, d) / dd_all
        beta = np.einsum('nk,nk->n', d_s, d) / dd_all
        g0 = o - o_s + alpha[:, None] * d
        g1 = beta[:, None] * d - d_s
        coef_a = np.einsum('nk,nk->n', g0, g0)
        coef_b = 2.0 * np.einsum('nk,nk->n', g0, g1)
        coef_c = np.einsum('nk,nk->n', g1, g1)
        length_o = lengths[self._order]
        length_sq = length_o * length_o
        order_len = len(self._order)
        dist_all = np.zeros((rows, order_len))
        h_all = np.zeros((rows, order_len))
        coef = [0.0] * order_len
        const = [0.0] * order_len
        scale = [0.0] * order_len
        t = np.empty((rows, skeleton.num_joints))
        t.fill(np.nan)
        t[:, ref] = 0.0
        origin_z = ray_o[:, 2].tolist()
        direction_z = ray_d[:, 2].tolist()
        dd_l = dd_all.tolist()
        sigma_d = [0.0] * num_parts
        active = [False] * num_parts
        opened = [None] * num_parts
        noise_root2 = noise * math.sqrt(2.0)
        peak_rule_limit = self._peak_rule_limit
        first_prior = self._first_prior
        # The side-on episodes (peak, entry side, least-squares sums, time) as lists, taken
        # from the arrays when a part first needs them and written back after the pass.
        episodes = None
        if self._fast_levels is not None and all(usable_l):
            levels = self._fast_levels
        else:
            levels = self._picked_levels(usable_l)
        for cols, level_starts, level_ends, level_parts, level_items in levels:
            t_s = t[:, level_starts]
            t_c = alpha[cols] + beta[cols] * t_s
            dist_sq = coef_a[cols] + t_s * (coef_b[cols] + coef_c[cols] * t_s)
            np.maximum(dist_sq, 0.0, out=dist_sq)
            dist = np.sqrt(dist_sq)
            h = np.sqrt(np.maximum(length_sq[cols] - dist_sq, 0.0) / dd_all[cols])
            dist_all[:, cols] = dist
            h_all[:, cols] = h
            for (part, start, end, column), dist_0, h_0, t_0 in zip(
                    level_items, dist[0].tolist(), h[0].tolist(), t_s[0].tolist()):
                length_p = length_l[part]
                depth = origin_z[start] + t_0 * direction_z[start]
                distances[part] = dist_0
                start_depth[part] = depth
                w_s, w_e = weight_l[start], weight_l[end]
                # noise * sqrt(2) * max(depth, 0.1) / sqrt(min(w_s, w_e)), without the calls
                sd = noise_root2 * (0.1 if 0.1 > depth else depth) / math.sqrt(
                    w_e if w_e < w_s else w_s)
                sigma_d[part] = sd
                active[part] = True
                if length_p > 0.0:
                    scale[column] = 1.0 / (sd + 0.01 * length_p)
                dd_p = dd_l[column]
                exit_cost = None
                live_p = live[part]
                if not live_p and length_p > 0.0:
                    opened[part] = first_prior
                if live_p and length_p > 0.0 and not hinted[part]:
                    # Near side-on the two reflections meet and the offset says nothing about
                    # the side. Through such an episode the sign is held; on leaving it, the
                    # part crossed if the distance reached the length (D = L only when
                    # side-on), and bounced if it turned back short of it.
                    band = 2.0 * math.sqrt(length_p * (sd + sigma_track[part]) / dd_p)
                    band_l[part] = band
                    near = h_0 < band
                    if peak_rule_limit < band / length_p:
                        # Noisy: the peak says little; the motion decides (old rule).
                        x_pred, rate = predicted[part], x1[part]
                        near_l[part] = False
                        if abs(x_pred) > band and h_0 > band:
                            armed[part] = True
                        elif (armed[part] and abs(x_pred) < band and x_pred * rate < 0.0
                                and h_0 >= last_h[part]):
                            pred_sign[part] = -pred_sign[part]
                            crossed[part] = True
                            armed[part] = False
                            opened[part] = self._exit_prior
                    elif near:
                        if episodes is None:
                            episodes = self._episode_lists()
                        peaks, entry, fits, times = episodes
                        if not near_l[part]:
                            near_l[part] = True
                            peaks[part] = dist_0
                            entry[part] = pred_sign[part]
                            fits[part] = [0.0] * 9
                            times[part] = 0.0
                        else:
                            peaks[part] = max(peaks[part], dist_0)
                            times[part] += dt
                        fits[part] = _with_episode_sample(fits[part], times[part], dist_0)
                    if near_l[part]:
                        if episodes is None:
                            episodes = self._episode_lists()
                        pred_sign[part] = float(episodes[1][part])
                    if near_l[part] and not near:
                        near_l[part] = False
                        peaks, entry, fits, times = episodes
                        peak, spread = self._peak_of(fits[part], peaks[part], times[part])
                        reach = length_p - peak
                        # The start joint's depth error scales the distance (perspective).
                        depth_var = sum(max(c00[a], 0.0) for a in self._ancestors[part])
                        start_error = peak * math.sqrt(depth_var) / max(depth, 0.1)
                        sigma_reach = math.sqrt(spread ** 2 + sigma_track[part] ** 2
                                                + start_error ** 2)
                        if reach < 2.0 * sigma_reach:
                            pred_sign[part] = -float(entry[part])
                        crossed[part] = True
                        # How sure the peak test is: the price of the other choice this
                        # frame, so the body can still overrule a close call.
                        exit_cost = min(0.5 * ((reach - 2.0 * sigma_reach)
                                               / max(sigma_reach, 1e-9)) ** 2, 8.0)
                        opened[part] = min(exit_cost, self._exit_prior)
                        exit_cost = min(exit_cost, self._exit_cap)
                if exit_cost is not None:
                    const[column] = exit_cost
                elif live_p and not hinted[part]:
                    var = _measurement_var(dist_0, length_p, sd, sigma_unc[part], h_0, dd_p)
                    s_var = c00[part] + var
                    coef[column] = 2.0 * abs(predicted[part]) / s_var
            sign = self._flip_order[:, cols] * np.array([pred_sign[p] for p in level_parts])
            t[:, level_ends] = t_c + sign * h
        if episodes is not None:
            peaks, entry, fits, times = episodes
            self._peak = np.array(peaks)
            self._entry_sign = np.array(entry)
            self._fit = np.array(fits)
            self._episode_time = np.array(times)
        # The body's costs of all hypotheses: a child missing its sphere, a part against
        # the motion of its depth offset (or the exit test's price).
        miss = np.maximum(dist_all - length_o, 0.0) * np.array(scale)
        child_cost = 0.5 * np.add.reduce(np.minimum(miss * miss, 9.0), axis=1)
        with np.errstate(invalid='ignore'):  # hostile input (inf x 0) makes a row NaN,
            # which _choose never adopts (a NaN compares false), so no warning is printed
            motion_cost = np.add.reduce(
                self._flipped_order * (np.array(const) + np.array(coef) * h_all), axis=1)
        # Laid out joint-major in memory (J, H, 3): HumanLimits.cost gathers along joints.
        hyp = (ray_o[:, None, :] + t.T[:, :, None] * ray_d[:, None, :]).transpose(1, 0, 2)
        # Raw distances (lengths learn from the raw keypoints), from the placed start joints.
        measured = [p for p, s, e in self._part_joints if active[p] and valid_l[e]
                    and valid_l[s]]
        raw_distances = np.empty(num_parts)
        raw_distances.fill(np.nan)
        if measured:
            ends = self._end[measured]
            ro, rd = raw_origins[ends], raw_directions[ends]
            s0 = hyp[0, self._start[measured]]
            rt = np.einsum('nk,nk->n', s0 - ro, rd) / np.einsum('nk,nk->n', rd, rd)
            gap0 = ro + rt[:, None] * rd - s0
            raw_distances[measured] = np.sqrt(np.einsum('nk,nk->n', gap0, gap0))
        self._crossed = crossed
        self._band = band_l
        self._armed = armed
        near = np.array(near_l, dtype=bool)
        self._near = near
        pred_sign = np.array(pred_sign)
        if obs.joint_depths is not None:  # each joint's depth sample (depth_evidence)
            child_cost = child_cost + depth_cost(
                hyp[:, :, 2], obs.joint_depths, skeleton.joint_names, ref)
        chosen = self._choose(hyp, motion_cost, child_cost, dt, hints, x0, x1)
        if self._pending_time > 0.0:
            # An exit from a side-on episode (or a first sighting) opens a test between the
            # two continuations: the body decides over the next frames (see _choose).
            self._pending = np.maximum(self._pending - dt, 0.0)
            self._pending[near] = 0.0  # a new episode closes the test
            for part in range(num_parts):
                if opened[part] is not None and not hinted[part]:
                    self._pending[part] = self._pending_time
                    self._pending_ev[part] = opened[part]
                    if self._reset_on_exit:
                        self._evidence[self._moves_of_part[part]] = 0.0
        signs = flips[chosen] * pred_sign
        # A side-on episode keeps the side the body chose for it; a hint ends it.
        self._entry_sign = np.where(near, signs, self._entry_sign)
        if hints is not None:
            self._near[hints != 0] = False
        # Pass 2: update the depth filters with the chosen signs, place with their estimates.
        # (One part's filter update: restart on a first sighting or a crossing, the distance
        # itself near side-on, the offset's magnitude elsewhere; plain floats.)
        signs = signs.tolist()
        origin_l = origins.tolist()
        direction_l = directions.tolist()
        joints = [None] * skeleton.num_joints
        joints[ref] = reference.tolist()
        exact = self._exact
        near_rule = self._near_rule
        step = max(self._dt, 1e-6)
        for part, start, end in self._topdown_joints:
            s = joints[start]
            if not active[part] or s is None:
                if not usable_l[end]:
                    live[part] = False
                continue
            o0, o1, o2 = origin_l[end]
            d0, d1, d2 = direction_l[end]
            dd = d0 * d0 + d1 * d1 + d2 * d2
            t_c = ((s[0] - o0) * d0 + (s[1] - o1) * d1 + (s[2] - o2) * d2) / dd
            g0 = o0 + t_c * d0 - s[0]
            g1 = o1 + t_c * d1 - s[1]
            g2 = o2 + t_c * d2 - s[2]
            distance = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            length = length_l[part]
            magnitude = length * length - distance * distance
            magnitude = math.sqrt((0.0 if 0.0 > magnitude else magnitude) / dd)
            last_h[part] = magnitude
            if length <= 0.0:
                live[part] = False
                x0[part] = 0.0
                x1[part] = 0.0
                t_e = t_c + 0.0
                joints[end] = [o0 + t_e * d0, o1 + t_e * d1, o2 + t_e * d2]
                continue
            sign = signs[part]
            measured = valid_l[end] and valid_l[start]
            sigma_length = sigma_track[part]
            sigma = sigma_d[part]
            limit = length / math.sqrt(dd)
            var = _measurement_var(distance, length, sigma, sigma_length, magnitude, dd)
            if not live[part]:
                a = x0[part] = sign * magnitude
                x1[part] = 0.0
                c00[part] = var + (0.1 * length) ** 2
                c01[part] = 0.0
                c10[part] = 0.0
                c11[part] = (2.0 * length) ** 2
                live[part] = True
            else:
                a, b = x0[part], x1[part]
                if measured and crossed[part]:
                    # Leaving a side-on episode: restart on the decided side, moving away
                    # from it.
                    a = sign * magnitude
                    if near_rule:
                        b = sign * abs(b)
                    c00[part] = max(c00[part], var)
                elif measured and not exact and magnitude < 0.5 * band_l[part]:
                    # At the tangency the offset says nothing about the side, and
                    # sqrt(L^2 - D^2) is biased: use the distance itself (extended Kalman,
                    # D = sqrt(L^2 - x^2 |d|^2)).
                    predicted_d = math.sqrt(max(length * length - a * a * dd, 1e-12))
                    slope = -a * dd / predicted_d
                    noise_d = sigma * sigma + (sigma_length * length / predicted_d) ** 2
                    p00, p01, p10, p11 = c00[part], c01[part], c10[part], c11[part]
                    s_var = slope * slope * p00 + noise_d
                    k0 = p00 * slope / s_var
                    k1 = p10 * slope / s_var
                    innovation = distance - predicted_d
                    a = a + k0 * innovation
                    b = b + k1 * innovation
                    v0, v1 = slope * p00, slope * p01
                    c00[part] = p00 - k0 * v0
                    c01[part] = p01 - k0 * v1
                    c10[part] = p10 - k1 * v0
                    c11[part] = p11 - k1 * v1
                    if a * sign < 0.0 and abs(a) > 0.0:
                        a = sign * 1e-6
                elif measured and exact:
                    b = (sign * magnitude - a) / step
                    a = sign * magnitude
                elif measured:
                    innovation = sign * magnitude - a
                    p00, p01, p10, p11 = c00[part], c01[part], c10[part], c11[part]
                    s_var = p00 + var
                    k0 = p00 / s_var
                    k1 = p10 / s_var
                    a = a + k0 * innovation
                    b = b + k1 * innovation
                    c00[part] = p00 - k0 * p00
                    c01[part] = p01 - k0 * p01
                    c10[part] = p10 - k1 * p00
                    c11[part] = p11 - k1 * p01
                a = a if a < limit else limit  # max(-limit, min(limit, a)), NaN included
                a = a if a > -limit else -limit
                x0[part] = a
                x1[part] = b
            t_e = t_c + a
            joints[end] = [o0 + t_e * d0, o1 + t_e * d1, o2 + t_e * d2]
        self._delta = np.array([x0, x1]).T
        self._delta_cov = np.array([c00, c01, c10, c11]).T.reshape(-1, 2, 2)
        self._delta_live = np.array(live, dtype=bool)
        self._last_h = np.array(last_h)
        nan3 = [nan] * 3
        joints = np.array([nan3 if j is None else j for j in joints])
        return joints, np.array(distances), raw_distances, np.array(start_depth)

    def _picked_levels(self, usable: list) -> list:
        """Return pass 1's levels restricted to the parts it can place (``_fast_levels``)."""
        placed = [False] * self.skeleton.num_joints
        placed[self.skeleton.reference] = True
        out = []
        for first, last, level_parts, level_starts, level_ends in self._levels:
            pick = [i for i in range(last - first)
                    if usable[level_ends[i]] and placed[level_starts[i]]]
            if not pick:
                continue
            if len(pick) == last - first:
                cols = slice(first, last)
            else:
                cols = np.array([first + i for i in pick], dtype=np.intp)
                level_parts = [level_parts[i] for i in pick]
                level_starts = [level_starts[i] for i in pick]
                level_ends = [level_ends[i] for i in pick]
            for end in level_ends:
                placed[end] = True
            out.append((cols, np.array(level_starts, dtype=np.intp),
                        np.array(level_ends, dtype=np.intp), level_parts,
                        list(zip(level_parts, level_starts, level_ends,
                                 [first + i for i in pick]))))
        return out

    def _episode_lists(self) -> tuple:
        """Return the side-on episodes (peaks, entry signs, sums, times) as float lists."""
        return (self._peak.tolist(), self._entry_sign.tolist(), self._fit.tolist(),
                self._episode_time.tolist())

    @staticmethod
    def _peak_of(fit: list, largest: float, end: float) -> tuple[float, float]:
        """
        Return the peak distance of a side-on episode and its one-sigma uncertainty.

        A parabola fitted to the episode's distances (constant memory: nine running sums
        ``fit``, over ``end`` seconds) locates the peak without the upward bias of a noisy
        maximum; short episodes use the maximum ``largest`` itself.
        """
        n, s1, s2, s3, s4, sd, s1d, s2d, sdd = fit
        if n < 5.0:
            return float(largest), 0.0
        normal = np.array([[n, s1, s2], [s1, s2, s3], [s2, s3, s4]])
        rhs = np.array([sd, s1d, s2d])
        try:
            a, b, c = np.linalg.solve(normal, rhs)
        except np.linalg.LinAlgError:
            return float(largest), 0.0
        if c < 0.0:
            vertex = min(max(-b / (2.0 * c), 0.0), end)
        else:
            vertex = end if b * end + c * end * end > 0.0 else 0.0
        peak = a + b * vertex + c * vertex * vertex
        residual = max(sdd - (a * sd + b * s1d + c * s2d), 0.0) / (n - 3.0)
        return float(min(peak, largest)), math.sqrt(residual * 3.0 / n)

    def _choose(self, hyp: np.ndarray, motion_cost: np.ndarray, child_cost: np.ndarray,
                dt: float, hints: Optional[np.ndarray], offset: list, rate: list) -> int:
        """
        Return the hypothesis row to use this frame, adopting mirrored tracks when due.

        ``offset`` and ``rate`` are the depth filters' (predicted) states as lists of floats;
        adopting a mirrored track mirrors them (times -1, as the arrays were).
        """
        body = child_cost  # (the caller's own array, not used after)
        if self._limits is not None:
            body = child_cost + self._limits.cost(hyp)
        if self._pose_prior is not None:
            body = body + self._pose_prior.cost(hyp)
        decay = math.exp(-dt / max(self.branch_memory, 1e-3))
        self._evidence *= decay
        if hints is not None and (hints != 0).all():
            return 0
        if self._pending_time > 0.0:
            open_parts = (self._pending > 0.0).nonzero()[0]
            if hints is not None:
                open_parts = open_parts[hints[open_parts] == 0]
            if open_parts.size:
                rows = self._single_row[open_parts]
                self._pending_ev[open_parts] += body[rows] - body[0]
                worst = int(self._pending_ev[open_parts].argmin())
                part = int(open_parts[worst])
                if self._pending_ev[part] < -self._pending_margin:
                    offset[part] *= -1.0
                    rate[part] *= -1.0
                    self._pending_ev[part] = -self._pending_ev[part]
                    self._evidence[self._moves_of_part[part]] = 0.0
                    return int(self._single_row[part])
        total = body + motion_cost
        best = int(total.argmin())
        if best != 0 and total[best] < total[0] - 1.0:
            # Decided within the frame: the motion allows it and the body prefers it.
            return best
        maturity = self._maturity_of_moves()
        self._evidence += maturity * (body[1:] - body[0])
        first = int(self._evidence.argmin())
        if self._evidence[first] >= -self.branch_threshold:
            return 0
        move = self._moves[first]
        for part in move.tolist():
            offset[part] *= -1.0
            rate[part] *= -1.0
        self._evidence[:] = 0.0
        below = sorted(set().union(*(self.skeleton.below[p] for p in move)) - set(move))
        if below:
            self._estimator.discount(np.array(below, dtype=np.intp), 0.5)
        return first + 1

    def _unsettled(self) -> np.ndarray:
        """Return (P,) in [0, 1]: 1 where a length still moves fast against its uncertainty."""
        if self._unsettled_now is not None:
            return self._unsettled_now  # this frame's, the lengths have not changed since
        lengths = self._lengths
        if (lengths > 0.0).all():
            relative = _nan_to_num(self._uncertainty / lengths, 1.0)
        else:
            with np.errstate(invalid='ignore', divide='ignore'):
                relative = np.nan_to_num(self._uncertainty / lengths, nan=1.0)
        limit = np.maximum(0.1 * relative, 0.01)
        value = np.clip(self._length_rate / limit - 1.0, 0.0, 1.0)
        value[self._lengths <= 0.0] = 1.0
        self._unsettled_now = value
        return value

    def _maturity_of_moves(self) -> np.ndarray:
        """Return (M,) weights in [0, 1]: how settled the lengths of each move's parts are."""
        part_maturity = np.maximum(1.0 - self._unsettled(), 0.3)
        return np.minimum.reduce(np.where(self._move_matrix, part_maturity, np.inf), axis=1)

    def _update_lengths(self, seen: np.ndarray, raw_distances: np.ndarray,
                        start_depth: np.ndarray, weights: np.ndarray, noise: float,
                        origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Feed this frame's distances to the estimator; return the parts whose bound rose."""
        num_parts = self.skeleton.num_parts
        raised = np.zeros(num_parts, dtype=bool)
        parts = seen.nonzero()[0]
        if parts.size == 0:
            return raised
        distance = raw_distances[parts]
        depth = np.maximum(start_depth[parts], 0.1)
        w_s = weights[self._start[parts]]
        w_e = weights[self._end[parts]]
        sigma = self._measurement_sigma(depth, depth, w_s, w_e, noise)
        if self._exact:
            for part, value in zip(parts, distance):
                if value > self._exact_lengths[part] * (1.0 + 1e-12):
                    self._exact_lengths[part] = value
                    raised[part] = True
                    for below in self.skeleton.below[part]:
                        self._exact_lengths[below] = 0.0
            self._lengths = self._exact_lengths.copy()
            self._bounds = self._exact_lengths.copy()
            self._uncertainty = np.where(self._lengths > 0.0, 0.0, np.nan)
            return raised
        # Parts whose ancestors are still settling forget old evidence (measured from a start
        # joint that has since moved): a bounded, exponentially weighted history.
        unsettled = self._unsettled()
        forget = np.maximum.reduce(np.where(self._ancestor_matrix, unsettled, 0.0), axis=1)
        if (forget > 0.0).any():
            self._estimator.discount(np.arange(num_parts), 1.0 - 0.05 * forget)
        changed = self._estimator.update(parts, distance, np.maximum(sigma, 1e-6),
                                         settled=unsettled <= 0.0)
        bound = np.maximum(distance - 3.0 * sigma, 0.0)
        rise = bound > self._bounds[parts]
        raised[parts[rise]] = True
        self._bounds[parts[rise]] = bound[rise]
        self._sigma_mean[parts] += 0.05 * (sigma - self._sigma_mean[parts])
        if not changed:  # settled lengths held for a batch: the estimates stand
            self._length_rate *= 0.9
            self._bounds = np.minimum(self._bounds, np.where(self._lengths > 0, self._lengths,
                                                             np.inf))
            return raised
        pairs = self._pairs if self.symmetry else ()
        lengths, uncertainty = self._estimator.estimate(pairs, prior=self._prior)
        change = np.abs(lengths - self._lengths) / np.maximum(lengths, 1e-9)
        self._length_rate += 0.1 * (_nan_to_num(change, 0.0) - self._length_rate)
        self._lengths = lengths
        self._uncertainty_stat = uncertainty
        # Honest one sigma: the statistics, plus model error (the sine prior, the start
        # joint's depth) that grows with the noise: 1 % and half a measurement sigma.
        self._uncertainty = np.where(np.isfinite(uncertainty),
                                     np.sqrt(uncertainty ** 2 + (0.01 * lengths) ** 2
                                             + (0.5 * self._sigma_mean) ** 2),
                                     np.nan)
        self._bounds = np.minimum(self._bounds, np.where(lengths > 0, lengths, np.inf))
        return raised

    # ------------------------------------------------------------------- resets and state
    def reset(self) -> None:
        """Forget all learned lengths, bounds, the noise level and the tracks."""
        self._estimator.reset()
        self._bounds[:] = 0.0
        self._exact_lengths[:] = 0.0
        self._lengths[:] = 0.0
        self._uncertainty[:] = np.nan
        self._uncertainty_stat[:] = np.nan
        self._length_rate[:] = 1.0
        self._sigma_mean[:] = 0.0
        self._noise_sq = 0.0
        self._noise_frames = 0.0
        self.reset_tracking()

    def reset_tracking(self) -> None:
        """Forget the keypoint and reflection tracks (time jumped, or a long gap)."""
        self._m[:] = np.nan
        self._mv[:] = 0.0
        self._mc[:] = 0.0
        self._coast[:] = 0
        self._gated[:] = False
        self._age[:] = 0
        self._suspect[:] = False
        if self._swaps is not None:
            self._swaps.reset()
        self._raw_history[:] = np.nan
        self._delta[:] = 0.0
        self._delta_cov[:] = 0.0
        self._delta_live[:] = False
        self._evidence[:] = 0.0
        self._last_stamp = None
        self._last_h[:] = 0.0
        self._near[:] = False
        self._armed = [True] * self.skeleton.num_parts
        self._peak[:] = 0.0
        self._entry_sign[:] = -1.0
        self._fit[:] = 0.0
        self._episode_time[:] = 0.0
        self._crossed = [False] * self.skeleton.num_parts
        self._pending[:] = 0.0
        self._pending_ev[:] = 0.0

    def to_state(self) -> dict:
        """
        Return the persistent state as plain data (lists, floats, ints, str, None).

        Besides ``lengths`` and ``lower_bounds`` (which seed either method), it holds the
        per-part length log-likelihood (relative to its peak, rounded), the noise level and
        the tracks, so a node restarted within ``max_gap`` continues exactly where it stopped.
        All of it has a fixed size: nothing grows with the number of frames.
        """
        estimator = self._estimator
        peak = np.max(estimator.loglik, axis=1, keepdims=True)
        relative = np.maximum(estimator.loglik - peak, -LOGLIK_FLOOR)
        relative[relative <= -LOGLIK_FLOOR] = -LOGLIK_FLOOR
        return {
            'format': 'robust', 'version': STATE_VERSION,
            'lengths': _floats(self._lengths), 'lower_bounds': _floats(self._bounds),
            'uncertainty': _floats(self._uncertainty),
            'uncertainty_stat': _floats(self._uncertainty_stat),
            'grid': [float(estimator.grid[0]), float(estimator.grid[-1]),
                     int(estimator.grid.size)],
            'loglik': [_floats(row) for row in relative],
            'count': _floats(estimator.count),
            'moments': [_floats(row) for row in estimator.moments],
            'exact_lengths': _floats(self._exact_lengths),
            'length_rate': _floats(self._length_rate),
            'sigma_mean': _floats(self._sigma_mean),
            'noise': {'squared': float(self._noise_sq), 'frames': float(self._noise_frames)},
            'tracking': {
                'last_stamp_ns': self._last_stamp,
                'keypoints': [_floats(row) for row in np.concatenate(
                    [self._m, self._mv, self._mc.reshape(-1, 4)], axis=1)],
                'coast': [int(value) for value in self._coast],
                'gated': [bool(value) for value in self._gated],
                'age': [int(value) for value in self._age],
                'label_swaps': None if self._swaps is None else self._swaps.to_state(),
                'raw_history': [_floats(row) for row in self._raw_history.reshape(3, -1)],
                'delta': [_floats(row) for row in np.concatenate(
                    [self._delta, self._delta_cov.reshape(-1, 4)], axis=1)],
                'delta_live': [bool(value) for value in self._delta_live],
                'near': [bool(value) for value in self._near],
                'peak': _floats(self._peak),
                'entry_sign': _floats(self._entry_sign),
                'episode': [_floats(row) for row in np.concatenate(
                    [self._fit, self._episode_time[:, None]], axis=1)],
                'last_offset': _floats(self._last_h),
                'dt': float(self._dt),
                'evidence': _floats(self._evidence),
                'pending': [_floats(row) for row in np.stack(
                    [self._pending, self._pending_ev], axis=1)],
                'held_lengths': [_floats(row) for row in estimator.held_rows()],
            },
        }

    def from_state(self, state: dict) -> None:
        """
        Restore from ``to_state`` data, or seed from any method's lengths and bounds.

        Raises StateFileError if the data do not fit this skeleton.
        """
        if not isinstance(state, dict):
            raise StateFileError('solver state must be a mapping')
        num_parts = self.skeleton.num_parts
        lengths = _read(state, 'lengths', (num_parts,), nonnegative=True)
        bounds = _read(state, 'lower_bounds', (num_parts,), nonnegative=True)
        self.reset()
        estimator = self._estimator
        grid = state.get('grid')
        full = (state.get('format') == 'robust' and state.get('version') == STATE_VERSION
                and isinstance(grid, list) and len(grid) == 3
                and abs(float(grid[0]) - estimator.grid[0]) < 1e-12
                and abs(float(grid[1]) - estimator.grid[-1]) < 1e-12
                and int(grid[2]) == estimator.grid.size)
        if not full:
            # Another method's (or an older) state: one pseudo frame at each given length,
            # never below the given lower bound.
            seedlings = np.maximum(lengths, bounds)
            known = seedlings > 0.0
            estimator.loglik[known] = -0.5 * ((estimator.log_grid[None, :]
                                               - np.log(seedlings[known])[:, None]) / 0.05) ** 2
            estimator.count[known] = 1.0
            self._exact_lengths = seedlings.copy()
            self._bounds = bounds.copy()
            self._lengths = np.where(known, seedlings, 0.0)
            self._uncertainty = np.where(known, 0.05 * seedlings, np.nan)
            self._length_rate[:] = 0.0
            return
        estimator.loglik = _read(state, 'loglik', (num_parts, estimator.grid.size))
        estimator.count = _read(state, 'count', (num_parts,), nonnegative=True)
        estimator.moments = _read(state, 'moments', (num_parts, 4), nonnegative=True)
        self._exact_lengths = _read(state, 'exact_lengths', (num_parts,), nonnegative=True)
        self._length_rate = _read(state, 'length_rate', (num_parts,), nonnegative=True)
        self._sigma_mean = _read(state, 'sigma_mean', (num_parts,), nonnegative=True)
        self._lengths = lengths
        self._bounds = bounds
        self._uncertainty = _read(state, 'uncertainty', (num_parts,), allow_nan=True)
        self._uncertainty_stat = _read(state, 'uncertainty_stat', (num_parts,), allow_nan=True)
        noise = state.get('noise') or {}
        try:
            self._noise_sq = max(float(noise.get('squared', 0.0)), 0.0)
            self._noise_frames = max(float(noise.get('frames', 0.0)), 0.0)
        except (TypeError, ValueError, AttributeError):
            raise StateFileError('solver state field noise is malformed') from None
        tracking = state.get('tracking')
        if not isinstance(tracking, dict):
            return
        num_joints = self.skeleton.num_joints
        try:
            keypoints = _read(tracking, 'keypoints', (num_joints, 8), allow_nan=True)
            delta = _read(tracking, 'delta', (num_parts, 6), allow_nan=True)
            history = _read(tracking, 'raw_history', (3, num_joints * 2), allow_nan=True)
            evidence = _read(tracking, 'evidence', (len(self._moves),))
            coast = np.array([int(v) for v in tracking.get('coast', [])], dtype=np.intp)
            gated = np.array([bool(v) for v in tracking.get('gated', [])], dtype=bool)
            live = np.array([bool(v) for v in tracking.get('delta_live', [])], dtype=bool)
            near = np.array([bool(v) for v in tracking.get('near', [])], dtype=bool)
            peak = _read(tracking, 'peak', (num_parts,))
            entry_sign = _read(tracking, 'entry_sign', (num_parts,))
            episode = _read(tracking, 'episode', (num_parts, 10))
            last_offset = _read(tracking, 'last_offset', (num_parts,))
            step = float(tracking.get('dt', NOMINAL_DT))
            stamp = tracking.get('last_stamp_ns')
            stamp = None if stamp is None else int(stamp)
        except (StateFileError, TypeError, ValueError):
            return  # tracks are optional: start them afresh
        if (coast.shape != (num_joints,) or live.shape != (num_parts,)
                or near.shape != (num_parts,)):
            return
        self._near = near
        self._peak = peak
        self._entry_sign = entry_sign
        self._fit = episode[:, :9].copy()
        self._episode_time = episode[:, 9].copy()
        self._last_h = last_offset
        self._dt = step
        self._m = keypoints[:, 0:2].copy()
        self._mv = np.nan_to_num(keypoints[:, 2:4])
        self._mc = np.nan_to_num(keypoints[:, 4:8]).reshape(-1, 2, 2)
        self._coast = coast
        if gated.shape == (num_joints,):
            self._gated = gated
        self._restore_swaps(tracking)
        self._raw_history = history.reshape(3, num_joints, 2)
        self._delta = np.nan_to_num(delta[:, 0:2])
        self._delta_cov = np.nan_to_num(delta[:, 2:6]).reshape(-1, 2, 2)
        self._delta_live = live
        self._evidence = evidence
        self._last_stamp = stamp
        try:
            pending = _read(tracking, 'pending', (num_parts, 2))
        except StateFileError:
            pending = np.zeros((num_parts, 2))  # an older state: no exit test open
        self._pending = pending[:, 0].copy()
        self._pending_ev = pending[:, 1].copy()
        try:  # length measurements held for a batch (absent in older states: none)
            held = _read(tracking, 'held_lengths', self._estimator.held_rows().shape,
                         allow_nan=True)
        except StateFileError:
            held = np.zeros((0, 5))
        self._estimator.hold_rows(held)
        self._estimator.estimate(self._pairs if self.symmetry else (), prior=self._prior)

    def _restore_swaps(self, tracking: dict) -> None:
        """Restore the filters' ages and the label-swap runs (absent in older states)."""
        try:
            age = np.array([int(v) for v in tracking.get('age') or []], dtype=np.intp)
        except (TypeError, ValueError):
            age = np.zeros(0, dtype=np.intp)
        if age.shape == self._age.shape and (age >= 0).all():
            self._age = age
        else:  # an older state: the restored filters count as settled
            self._age = np.where(np.isfinite(self._m[:, 0]), 1 << 20, 0).astype(np.intp)
        if self._swaps is not None:
            self._swaps.from_state(tracking.get('label_swaps'))


LOGLIK_FLOOR = 1.0e9
"""Stored log-likelihoods are clipped this far below each part's peak: only infinities are
(a clip at 60 let a restored noise-free track re-admit lengths it had ruled out by thousands).
"""


def _nan_to_num(values: np.ndarray, nan: float) -> np.ndarray:
    """Return ``np.nan_to_num(values, nan=nan)``, without its cost when all are finite."""
    if np.isfinite(values).all():
        return values
    return np.nan_to_num(values, nan=nan)


def _measurement_var(distance: float, length: float, sigma_d: float, sigma_length: float,
                     magnitude: float, dd: float) -> float:
    """Return the variance of a measured depth offset ``sqrt(L^2 - D^2)`` (t units)."""
    scale = 1.0 / dd
    spread = (distance * sigma_d + length * sigma_length) * scale
    return (((distance * sigma_d) ** 2 + (length * sigma_length) ** 2) * scale * scale
            / (magnitude * magnitude + spread + 1e-12))


def _with_episode_sample(fit: List[float], t: float, distance: float) -> List[float]:
    """
    Return a side-on episode's nine least-squares sums with the sample (t, distance) added.

    Unchanged if a term is not finite: one hostile distance would make the sums NaN for the
    rest of the episode (and the tracks of the state file unloadable).
    """
    terms = (1.0, t, t * t, t ** 3, t ** 4, distance, t * distance, t * t * distance,
             distance * distance)
    if not math.isfinite(sum(terms)):
        return fit
    return [a + b for a, b in zip(fit, terms)]


def _median(values: list) -> float:
    """Return the median of a non-empty list of floats (as ``np.median``)."""
    values = sorted(values)
    middle = len(values) // 2
    if len(values) % 2:
        return float(values[middle])
    return float((values[middle - 1] + values[middle]) / 2.0)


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
