"""
The 1980 algorithm as published (Webb, "Static Analysis of Moving Jointed Objects", AAAI-80).

For each frame, top-down over the tree rooted at the reference joint, each part's end joint is
put where its viewing ray meets the sphere of radius ``r`` (the part's lower bound on length)
around its already placed start joint. Two intersections are the two "reflections". When the
ray misses the sphere, the bound rises to the ray's distance from the start joint, the end joint
goes to the ray's closest point, and the bounds of all parts below reset to zero.

The paper assumes the right reflection is known. When the caller gives one
(``FrameObservation.reflections``) it is used; otherwise this solver keeps the reflection whose
end joint is nearer the joint's previous position, and on a first sighting the one nearer the
camera (smaller depth).
"""

import math
from typing import Optional

from jointed_motion_ros.errors import StateFileError
from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.base import FrameObservation, FrameSolution, ray_sphere
import numpy as np

TANGENT_TOLERANCE = 1e-12
"""Relative slack under which a miss is a tangent: rounding alone never raises a bound."""


def state_array(state: dict, key: str, size: int) -> np.ndarray:
    """Read a list of ``size`` finite non-negative floats from solver state, or raise."""
    values = state.get(key)
    if not isinstance(values, (list, tuple)) or len(values) != size:
        raise StateFileError(f'state field {key!r} must be a list of {size} numbers')
    try:
        array = np.array([float(value) for value in values], dtype=float)
    except (TypeError, ValueError) as error:
        raise StateFileError(f'state field {key!r} holds a non-number: {error}') from None
    if not np.all(np.isfinite(array)) or np.any(array < 0.0):
        raise StateFileError(f'state field {key!r} must hold finite non-negative numbers')
    return array


def place_reference(obs: FrameObservation, reference: int) -> Optional[np.ndarray]:
    """Return the reference joint's 3D position (on its ray at the given depth), or None."""
    origin = obs.origins[reference]
    direction = obs.directions[reference]
    if not (np.all(np.isfinite(origin)) and np.all(np.isfinite(direction))):
        return None
    return origin + (obs.reference_depth - origin[2]) / direction[2] * direction


class SeedSolver:
    """Webb's 1980 lower-bound algorithm, exactly as stated in the paper."""

    method = 'seed'

    def __init__(self, skeleton: Skeleton) -> None:
        """Start with all lower bounds at zero, as the paper does in the first frame."""
        self.skeleton = skeleton
        self._bounds = np.zeros(skeleton.num_parts)
        self._previous = np.full((skeleton.num_joints, 3), np.nan)

    @property
    def lengths(self) -> np.ndarray:
        """(P,) length estimates: for the paper's method, the lower bounds themselves."""
        return self._bounds.copy()

    @property
    def lower_bounds(self) -> np.ndarray:
        """(P,) current lower bounds on the part lengths."""
        return self._bounds.copy()

    def solve(self, obs: FrameObservation) -> FrameSolution:
        """Place the frame's joints top-down and raise the bounds where a ray misses."""
        skeleton = self.skeleton
        joints = np.full((skeleton.num_joints, 3), np.nan)
        placed = np.zeros(skeleton.num_parts, dtype=bool)
        raised = np.zeros(skeleton.num_parts, dtype=bool)
        reference_position = place_reference(obs, skeleton.reference)
        if reference_position is not None:
            joints[skeleton.reference] = reference_position
            for part in skeleton.topdown:
                start = joints[skeleton.part_start[part]]
                end = int(skeleton.part_end[part])
                origin = obs.origins[end]
                direction = obs.directions[end]
                if not (np.all(np.isfinite(start)) and np.all(np.isfinite(origin))
                        and np.all(np.isfinite(direction))):
                    continue
                joints[end], raised[part] = self._place_end(part, start, origin, direction,
                                                            self._hint(obs, part))
                placed[part] = True
        self._previous = np.where(np.isfinite(joints), joints, self._previous)
        return FrameSolution(joints=joints, lengths=self.lengths, lower_bounds=self.lower_bounds,
                             uncertainty=np.full(skeleton.num_parts, np.nan), placed=placed,
                             raised=raised)

    def _place_end(self, part: int, start: np.ndarray, origin: np.ndarray,
                   direction: np.ndarray, hint: int) -> tuple[np.ndarray, bool]:
        """Return the end joint of ``part`` and whether its bound rose (steps 1 and 2)."""
        bound = self._bounds[part]
        t_closest, distance, half_width = ray_sphere(origin, direction, start, bound)
        if math.isnan(half_width) and distance <= bound * (1.0 + TANGENT_TOLERANCE):
            half_width = 0.0  # a tangent within rounding: the bound stands
        if math.isnan(half_width):
            # Step 2: the ray misses the sphere; the smallest length that works is the distance.
            self._bounds[part] = distance
            for below in self.skeleton.below[part]:
                self._bounds[below] = 0.0
            return origin + t_closest * direction, True
        candidates = (origin + (t_closest - half_width) * direction,
                      origin + (t_closest + half_width) * direction)
        return candidates[self._choose(part, candidates, hint)], False

    def _hint(self, obs: FrameObservation, part: int) -> int:
        """Return the oracle's reflection for ``part`` (+1 far, -1 near, 0 none)."""
        if obs.reflections is None:
            return 0
        value = obs.reflections[part]
        return int(np.sign(value)) if np.isfinite(value) else 0

    def _choose(self, part: int, candidates: tuple[np.ndarray, np.ndarray], hint: int) -> int:
        """Pick a reflection: the oracle's, else nearer the previous position, else nearer."""
        if hint != 0:
            return 1 if hint > 0 else 0
        previous = self._previous[int(self.skeleton.part_end[part])]
        if np.all(np.isfinite(previous)):
            near, far = (float(np.linalg.norm(candidate - previous)) for candidate in candidates)
            return 0 if near <= far else 1
        return 0

    def reset(self) -> None:
        """Forget all lower bounds and the previous positions."""
        self._bounds[:] = 0.0
        self.reset_tracking()

    def reset_tracking(self) -> None:
        """Forget the previous joint positions used to choose reflections."""
        self._previous[:] = np.nan

    def to_state(self) -> dict:
        """Return the lower bounds (which are also the lengths) as plain data."""
        bounds = [float(value) for value in self._bounds]
        return {'lower_bounds': bounds, 'lengths': list(bounds)}

    def from_state(self, state: dict) -> None:
        """Restore the lower bounds; a state of another method seeds them from its bounds."""
        self._bounds = state_array(state, 'lower_bounds', self.skeleton.num_parts)
        self.reset_tracking()
