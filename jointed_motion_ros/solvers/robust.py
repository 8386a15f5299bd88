"""
``method: robust``: the paper's geometry, noisy-measurement lengths, self-chosen reflections.

Per frame, top-down over the tree, a part's end joint lies on its viewing ray at the distance
``L`` (its length) from the placed start joint: the closest point of the ray plus or minus a
depth offset ``delta`` (the two reflections). ``RobustSolver`` is the coordinator; each step
is its own module:

* Keypoints (``keypoint_filter.KeypointTracker``): a causal constant-velocity Kalman filter
  per joint (angular units) places the joints; the noise level is estimated online from third
  differences of the raw keypoints (or given); confidences weigh joints against each other;
  single-frame jumps are gated out; left/right label swaps are undone.
* Sides (``side_tracker.SideTracker`` over the hypotheses of ``mirror_plan``): each part's
  signed depth offset is tracked by a Kalman filter; side-on episodes hold the side and end
  in a peak test and an open test between the two continuations; single-part, subtree,
  symmetric-pair and whole-body mirror hypotheses are scored by the body (human joint limits
  of ``robust_anatomy``, the pose prior of ``pose_prior``, child consistency, depth samples
  of ``depth_evidence``) and adopted within a frame or over a window of evidence.
* Lengths (``length_tracker.LengthTracker`` around ``robust_lengths.LengthEstimator``): each
  frame's ray distance is a noisy measurement of ``L * sin(angle)``; a per-part
  log-likelihood on a fixed grid gives the maximum-likelihood length over all history, with
  its uncertainty and a lower bound; symmetric parts pool their evidence; human models may add
  a weak prior on their proportions.
* Occlusion: a missing joint coasts on its 2D filter for up to ``max_coast`` frames so the
  parts below it are still placed; it is reported unplaced and no length learns from it.
* State (``robust_state``): ``to_state`` carries the length log-likelihoods, the noise level
  and the trackers, so a restart continues exactly.

Everything is constant memory per part and constant time per frame. Speed: a frame is a few
hundred small numpy operations; the hypotheses of one tree level are placed at once, the
per-part decisions and the filters run in plain floats, the joint-limit rules and the length
grid update are batched (``robust_anatomy._Plan``, ``robust_lengths._Rows``).
"""

from typing import Optional

from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers import robust_state
from jointed_motion_ros.solvers.base import FrameObservation, FrameSolution
from jointed_motion_ros.solvers.depth_evidence import place
from jointed_motion_ros.solvers.keypoint_filter import (angular, KeypointTracker, median,
                                                        shift_rays)
from jointed_motion_ros.solvers.length_tracker import LengthTracker
from jointed_motion_ros.solvers.mirror_plan import MirrorPlan
from jointed_motion_ros.solvers.pose_prior import load_prior
from jointed_motion_ros.solvers.robust_anatomy import HumanLimits, typical_lengths
from jointed_motion_ros.solvers.robust_lengths import LengthEstimator
from jointed_motion_ros.solvers.side_tracker import SideTracker
from jointed_motion_ros.solvers.sides import groups_of
from jointed_motion_ros.solvers.torso_widths import WidthTracker
import numpy as np

NOMINAL_DT = robust_state.NOMINAL_DT
MIN_WEIGHT = 0.05
"""Confidences below this count as this (the noise grows as 1 / sqrt(confidence))."""
LENGTH_WINDOW = 128
"""Grid columns (0.65 % apart, so +-84 %) either side of a settled length's estimate a frame
updates (64 missed a second mode 55 % away overtaking the first, a real clip at 0 px)."""
LENGTH_BATCH = 4
"""Frames of settled lengths added to their grids at a time (their estimates lag as much).
4 frames: 12 % less CPU per frame, real benchmark clips within noise (sigma 0/2/5/10 length
2.59/4.39/6.62/11.39 % against 2.55/4.42/6.65/11.33 % unbatched); 8 cost ~0.15 points."""


class RobustSolver:
    """Maximum-likelihood lengths, tracked reflections and joint-limit evidence (see module)."""

    method = 'robust'

    def __init__(self, skeleton: Skeleton, ray_noise: float = -1.0,
                 initial_ray_noise: float = 0.002, motion_accel: float = 10.0,
                 branch_memory: float = 1.0, branch_threshold: float = 2.0,
                 joint_limits: bool = True, symmetry: bool = True, max_coast: int = 15,
                 max_gap: float = 0.5, outlier_rate: float = 0.02, smoothing: bool = True,
                 lag: int = 0, length_prior: bool = False, offset_accel: float = 5.0,
                 pose_prior: bool = True, label_swaps: bool = True,
                 robust_update: bool = True, accel_bank: bool = True,
                 depth_prior: bool = True, side_window: int = 3) -> None:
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
        offset_accel: typical acceleration (m/s^2) of a part's depth offset (its filter);
            real parts' offsets accelerate at 2-8 m/s^2 rms (CMU training clips, 30 fps).
        pose_prior: weigh the hypotheses by the learned pose prior (human models only).
        label_swaps: undo a detector's left/right label swaps (joints paired by name).
        robust_update: Huber-weighted keypoint updates (heavy-tailed detector errors).
        accel_bank: place each joint at the accelerations its own track makes likeliest
            (``solvers.accel_bank``), not at ``motion_accel`` for all.
        depth_prior: publish each part's depth offset weighed against the pose prior's
            spread of it (``solvers.depth_prior``; human models with the prior on).
        side_window: frames before each published one its limbs' sides are chosen again
            over; like the lag, the pipeline does it (``lagged.py``).
        """
        if lag < 0 or side_window < 0:
            raise ValueError('robust solver: the lag and the side window are numbers of '
                             'frames, 0 or more')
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
        self.side_window = int(side_window)
        self.robust_update = bool(robust_update)
        self._exact = self.ray_noise == 0.0
        if self._exact:
            self.smoothing = False  # exact keypoints: nothing to smooth, geometry stays exact
        names = tuple(skeleton.joint_names)
        self._plan = MirrorPlan(skeleton)
        self._keypoints = KeypointTracker(names, ray_noise, initial_ray_noise, motion_accel,
                                          max_coast, robust_update, label_swaps, self._exact)
        self._keypoints.use_bank(accel_bank)
        limits = HumanLimits(names) if joint_limits else None
        if limits is not None and not limits.enabled:
            limits = None
        self._sides = SideTracker(self._plan, offset_accel, branch_memory, branch_threshold,
                                  limits, load_prior(skeleton) if pose_prior else None,
                                  self._exact)
        self.use_depth_prior(depth_prior)
        prior = None
        if length_prior:
            typical = typical_lengths(names, self._plan.start, self._plan.end)
            if np.count_nonzero(np.isfinite(typical)) >= 2:
                prior = typical
        estimator = LengthEstimator(skeleton.num_parts, outlier_rate=outlier_rate,
                                    window=LENGTH_WINDOW, batch=LENGTH_BATCH)
        self._track = LengthTracker(self._plan, estimator, self._exact,
                                    self._plan.pairs if self.symmetry else (), prior)
        self._track.widths = _width_tracker(skeleton, self._sides, self._exact)
        self._last_stamp: Optional[int] = None
        self._dt = NOMINAL_DT

    # ----------------------------------------------------------------- interface properties
    @property
    def lengths(self) -> np.ndarray:
        """Return the (P,) current length estimates (m); 0 where nothing was seen yet."""
        return self._track.lengths.copy()

    @property
    def measured_lengths(self) -> np.ndarray:
        """Return the (P,) lengths the rays show, before the torso widths a side view hid."""
        return self._track.measured.copy() if self._track.widths is not None else self.lengths

    @property
    def lower_bounds(self) -> np.ndarray:
        """Return the (P,) lower bounds: the largest distance seen, less three noise sigmas."""
        return self._track.bounds.copy()

    @property
    def uncertainty(self) -> np.ndarray:
        """Return the one-sigma length uncertainties (P,) in metres; NaN where none seen."""
        return self._track.uncertainty.copy()

    @property
    def ray_noise_estimate(self) -> float:
        """Return the keypoint noise (radians: pixels / focal length) the solver uses now."""
        return self._keypoints.noise()

    @property
    def accel_factors(self) -> np.ndarray:
        """Return (J,) the keypoint filters' accelerations now, times ``motion_accel``."""
        return self._keypoints.accel_factors()

    @property
    def last_gated(self) -> np.ndarray:
        """Return (J,) bool: the joints whose keypoint the gate ignored this frame."""
        return self._keypoints.gated.copy()

    @property
    def counters(self) -> dict:
        """Return the solver's event counts (frames whose label swaps were undone)."""
        swaps = self._keypoints.swaps
        return {'label_swaps_undone': swaps.count if swaps is not None else 0}

    # ------------------------------------------------------------------------------ solve
    def solve(self, obs: FrameObservation) -> FrameSolution:
        """Place the frame's joints, update lengths, trackers and reflection evidence."""
        skeleton = self.skeleton
        track = self._track
        track.unsettled_now = None
        dt = self._advance_time(obs.stamp_ns)
        self._dt = dt
        z_ref = float(obs.reference_depth)
        origins, directions, raw_m, valid, weights = self._measure(obs, dt, z_ref)
        keypoints = self._keypoints
        keypoints.update_noise(raw_m)
        noise = keypoints.noise()
        fil_m, usable = keypoints.step(raw_m, valid, weights, noise, dt, z_ref)
        start_shift = None
        if self.smoothing:
            f_origins, f_directions = shift_rays(origins, directions, raw_m, fil_m, valid,
                                                 usable, z_ref)
            if keypoints.bank is not None:
                # The lengths' distances start on the one-acceleration tracks: the noise
                # their estimator models (the bank's smoother starts bias them short).
                start_shift = keypoints.m - fil_m
        else:
            f_origins, f_directions = origins, directions
            usable = valid
        hints = None
        if obs.reflections is not None:
            hints = np.sign(np.nan_to_num(np.asarray(obs.reflections, dtype=float)))
        joints, raw_distances, start_depth, below, published = self._sides.place(
            obs, f_origins, f_directions, origins, directions, usable, valid, weights, noise,
            dt, hints, track.lengths, track.uncertainty, track.uncertainty_stat,
            track.unsettled, start_shift)
        if below is not None:  # an adopted mirror: the parts below forget half their evidence
            track.estimator.discount(below, 0.5)
        if obs.joint_depths is not None and np.isfinite(obs.joint_depths).any():
            # Seen joints to their samples (depth_evidence): measured depths, not the
            # prior, place the joints.
            joints = place(joints, f_directions, obs.joint_depths, skeleton)
            published = joints
        # Lengths from the raw measurements of parts whose two joints were both seen.
        trusted = valid & ~keypoints.gated & ~keypoints.suspect
        plan = self._plan
        seen = trusted[plan.start] & trusted[plan.end] & np.isfinite(raw_distances)
        raised = track.update(seen, raw_distances, start_depth, weights, noise)
        widths = track.widths
        if widths is not None and widths.observe(f_origins, f_directions, joints,
                                                 track.measured, noise * z_ref):
            track.rewiden()  # a side view hid a width: the poses tell it (torso_widths)
        placed = np.isfinite(joints[plan.end, 0]) & valid[plan.end]
        out = published.copy()
        if np.count_nonzero(valid) != valid.size:
            out[~valid] = np.nan
        out[skeleton.reference] = joints[skeleton.reference]
        return FrameSolution(joints=out, lengths=track.lengths.copy(),
                             lower_bounds=track.bounds.copy(),
                             uncertainty=track.uncertainty.copy(), placed=placed,
                             raised=raised)

    def _measure(self, obs: FrameObservation, dt: float, z_ref: float) -> tuple:
        """Return the frame's rays, angular keypoints, valid mask and weights, swaps undone."""
        origins = np.asarray(obs.origins, dtype=float)
        directions = np.asarray(obs.directions, dtype=float)
        # A row is finite if its sum of x * 0 (0, or NaN where x is not finite) is.
        valid = np.isfinite(np.add.reduce(origins * 0.0 + directions * 0.0, axis=1))
        all_valid = np.count_nonzero(valid) == valid.size
        # Confidences weigh joints against each other: the noise level itself is measured,
        # so a detector that is never sure of anything is not penalised twice.
        weights = np.asarray(obs.weights, dtype=float)
        if np.count_nonzero(np.isfinite(weights)) != weights.size:
            weights = np.nan_to_num(weights, nan=1.0)
        seen_weights = (weights if all_valid else weights[valid]).tolist()
        typical = median(seen_weights) if seen_weights else 1.0
        # np.clip's values (NaN stays NaN), without its wrapper
        weights = np.minimum(np.maximum(weights / max(typical, MIN_WEIGHT), MIN_WEIGHT), 1.0)
        raw_m = angular(origins, directions, z_ref)
        if not all_valid:
            raw_m[~valid] = np.nan
        order = self._keypoints.undo_swaps(raw_m, valid, weights, dt, z_ref)
        if order is not None:  # the detector swapped left and right: the frame as it is
            origins, directions, raw_m = origins[order], directions[order], raw_m[order]
            valid, weights = valid[order], weights[order]
        return origins, directions, raw_m, valid, weights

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

    # ------------------------------------------------------------------- resets and state
    def reset(self) -> None:
        """Forget all learned lengths, bounds, the noise level and the tracks."""
        self._track.reset()
        self._keypoints.reset_noise()
        self.reset_tracking()

    def use_accel_bank(self, enabled: bool) -> None:
        """Place the joints at each one's likeliest acceleration (``AccelBank``), or not."""
        self._keypoints.use_bank(enabled)

    def use_depth_prior(self, enabled: bool) -> None:
        """Publish the depth offsets weighed by the pose prior (``depth_prior``), or not."""
        self._sides.depth_prior = bool(enabled)

    def reset_tracking(self) -> None:
        """Forget the keypoint and reflection tracks (time jumped, or a long gap)."""
        self._keypoints.reset()
        self._sides.reset()
        self._last_stamp = None

    def to_state(self) -> dict:
        """
        Return the persistent state as plain data (lists, floats, ints, str, None).

        Besides ``lengths`` and ``lower_bounds`` (which seed either method), it holds the
        per-part length log-likelihood (relative to its peak), the noise level and the
        tracks, so a node restarted within ``max_gap`` continues exactly where it stopped.
        All of it has a fixed size: nothing grows with the number of frames
        (``robust_state``).
        """
        return robust_state.to_state(self)

    def from_state(self, state: dict) -> None:
        """
        Restore from ``to_state`` data, or seed from any method's lengths and bounds.

        Raises StateFileError if the data do not fit this skeleton.
        """
        robust_state.from_state(self, state)


def _width_tracker(skeleton: Skeleton, sides: SideTracker,
                   exact: bool) -> Optional[WidthTracker]:
    """Return the torso widths' tracker of a human skeleton with the prior on, else None."""
    prior, limits = sides.pose_prior, sides.limits
    if prior is None or exact:
        return None
    torso = groups_of(skeleton, prior.body)[0]
    if limits is None:
        return WidthTracker(skeleton, torso, prior.cost)
    return WidthTracker(skeleton, torso, lambda poses: prior.cost(poses) + limits.cost(poses))
