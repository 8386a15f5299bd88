"""
``robust.lag`` N: each frame published once N more have arrived, its sides decided with them.

The causal solver places every frame on arrival. With a lag, the pipeline holds the newest
frames and, when frame t + N is in, publishes frame t (its own stamp) with every part's side
chosen over the window that ends at t + N (``solvers.sides``: the pose prior, the rays that
miss their spheres and a second-order motion cost). So a limb that passes side-on is seen
leaving it before its side is published, which tells a crossing from a bounce.

Each frame's candidates are worked out once, when it arrives, on the rays through the causal
solver's (filtered) joints and with the lengths of that moment; the torso's sign combinations
are weighed with the limbs', each torso part off the causal tracker's side paying
``sides.TORSO_HINT_COST`` (the tracker's memory of the body). Every frame after that only
decodes the window. The frame published is placed with the window known both ways, as the
whole bag is: its rays smoothed forwards and backwards over the window
(``offline.smooth_directions``) and each part's depth offset too, the sides as decoded
(``offline.smooth_offsets``). Frames still held when the stream breaks (time jumps back, a
reset, a pause longer than ``max_gap``) are published then; the last N frames before the node
stops are not (``jointed_motion_replay --causal`` does the same, so it matches the node).

With lag 0 (the default) the window is the frame just solved and the ``robust.side_window``
frames before it: still causal, each frame published on arrival, but its limbs' sides are
decoded over those frames (the prior and the motion cost of the newest), the torso's too, and
its depth offsets filtered over them with those sides, instead of the causal tracker's own
sides and offsets. The tracker itself (its sides, lengths and state) is the same either way.
"""

from collections import deque
from dataclasses import replace
from typing import Callable, Deque, List, Optional, Tuple

from jointed_motion_ros.offline import angular_accel, smooth_directions, smooth_offsets
from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.pose_prior import PosePrior
from jointed_motion_ros.solvers.sides import Candidates, Sequence3D, SideSmoother
import numpy as np

HISTORY = 3
"""Frames before the one published that stay in the window (they steady its motion cost):
``robust.side_window``'s default. With lag 0 on the training clips, live MPJPE at 0 / 2 / 5 /
10 px: 1 frame 41.0 / 60.3 / 90.1 / 123.7 mm, 2 41.2 / 59.5 / 88.8 / 122.4, 3 41.2 / 59.7 /
88.7 / 122.6, 5 41.2 / 60.4 / 90.2 / 124.5, 10 41.3 / 60.7 / 92.0 / 128.9 (the tracker's own
sides: 42.5 / 61.0 / 96.6 / 139.4)."""


class LaggedSides:
    """A window of solved frames; each is published ``lag`` frames later, its sides decided."""

    def __init__(self, skeleton: Skeleton, lag: int, prior: Optional[PosePrior],
                 orthographic: bool = False, max_gap: float = 0.5,
                 motion_accel: float = 10.0, offset_accel: float = 5.0,
                 depth_prior: bool = True, history: int = HISTORY) -> None:
        """
        Hold ``lag`` frames (plus ``history`` already published ones) of ``skeleton``.

        ``motion_accel``/``offset_accel``: the solver's keypoint and depth-offset filters'
        accelerations (m/s^2), which the window's smoothing uses. ``depth_prior``: weigh the
        smoothed depth offsets by the prior (``solvers.depth_prior``).
        """
        if lag < 0 or history < 0:
            raise ValueError('lagged sides: the lag and the history are frames, 0 or more')
        self.skeleton = skeleton
        self.lag = int(lag)
        self.orthographic = bool(orthographic)
        self.max_gap = float(max_gap)
        self.motion_accel = float(motion_accel)
        self.offset_accel = float(offset_accel)
        self.depth_prior = bool(depth_prior) and prior is not None
        self.history = int(history)
        self._smoother = SideSmoother(skeleton, prior)
        self._window: Deque[Tuple[object, Candidates, Sequence3D]] = deque(
            maxlen=self.lag + self.history + 1)
        self._pending = 0  # frames of the window not published yet (the newest ones)
        self._factors: Optional[np.ndarray] = None  # the solver's per-joint accelerations

    def add(self, result: object, lengths: np.ndarray, noise: float,
            orientations: Callable[[np.ndarray], np.ndarray],
            accel_factors: Optional[np.ndarray] = None) -> List[object]:
        """
        Take a causal FrameResult; return the results due now (0 or 1, more after a pause).

        ``accel_factors`` (J,): the solver's keypoint accelerations now, times
        ``motion_accel`` (``solvers.accel_bank``); the window's rays are smoothed at them.
        """
        out: List[object] = []
        stamp = result.stamp_ns * 1e-9
        if self._window and (stamp - self._window[-1][2].stamps[0] > self.max_gap
                             or stamp <= self._window[-1][2].stamps[0]):
            out = self.flush(lengths, noise, orientations)
        self._factors = accel_factors
        seq = self._rays(result)
        # The torso is decided with the limbs, the causal tracker's torso sides weighing in
        # (its memory of the body); the limbs, which swing through side-on, are decided with
        # the frames to come.
        signs = self._smoother.signs_of(seq, np.asarray(result.joints, dtype=float)[None])
        self._window.append((result, self._smoother.candidates(seq, lengths, noise, signs),
                             seq))
        self._pending += 1
        if self._pending > self.lag:
            out.append(self._publish(self._pending - 1, lengths, noise, orientations))
            self._pending -= 1
        return out

    def flush(self, lengths: np.ndarray, noise: float,
              orientations: Callable[[np.ndarray], np.ndarray]) -> List[object]:
        """Publish every held frame now (the stream broke) and forget the window."""
        out = []
        while self._pending > 0:
            out.append(self._publish(self._pending - 1, lengths, noise, orientations))
            self._pending -= 1
        self._window.clear()
        return out

    def _publish(self, back: int, lengths: np.ndarray, noise: float,
                 orientations: Callable[[np.ndarray], np.ndarray]) -> object:
        """Return the result ``back`` frames before the newest, its sides decided."""
        frames = list(self._window)
        cand = Candidates.join([item[1] for item in frames])
        seq = Sequence3D(*(np.concatenate([getattr(item[2], name) for item in frames])
                           for name in ('origins', 'directions', 'reference', 'stamps')))
        decoded = self._smoother.decode(cand, seq, lengths, noise)
        index = len(frames) - 1 - back
        spread = None
        if self.depth_prior:
            spread = self._smoother.prior.depth_spread(decoded[index:index + 1])
        # With lag 0 no frame follows the one published: its rays are the causal filters'.
        rays = self._smoothed(seq, noise) if self.lag > 0 else seq
        placed = smooth_offsets(self.skeleton, rays, decoded, lengths, noise,
                                self.offset_accel, spread=spread, frame=index)[0]
        result = frames[index][0]
        placed[~np.isfinite(result.joints[:, 0])] = np.nan
        return replace(result, joints=placed, orientations=orientations(placed),
                       placed=np.isfinite(placed[self.skeleton.part_end, 0]))

    def _smoothed(self, seq: Sequence3D, noise: float) -> Sequence3D:
        """Return the window's rays smoothed forwards and backwards (orthographic: as given)."""
        if self.orthographic:
            return seq
        seen = np.isfinite(seq.directions).all(axis=2)
        accel = angular_accel(self.motion_accel, seq.reference[:, 2])
        if self._factors is not None:
            accel = accel * np.repeat(self._factors, 2)  # a joint's x and y columns
        return replace(seq, directions=smooth_directions(seq.directions, seen, seq.stamps,
                                                         noise, accel))

    def _rays(self, result: object) -> Sequence3D:
        """Return the one-frame rays through the causal solver's joints (NaN where unplaced)."""
        joints = np.asarray(result.joints, dtype=float)
        if self.orthographic:
            origins = joints * np.array([1.0, 1.0, 0.0])
            directions = np.where(np.isfinite(joints), np.array([0.0, 0.0, 1.0]), np.nan)
        else:
            origins = np.where(np.isfinite(joints), 0.0, np.nan)
            with np.errstate(invalid='ignore', divide='ignore'):
                directions = joints / joints[:, 2:3]
        reference = joints[self.skeleton.reference]
        return Sequence3D(origins[None], directions[None], reference[None],
                          np.array([result.stamp_ns * 1e-9]))
