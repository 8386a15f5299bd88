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
from typing import List, Optional, Sequence, Tuple

from jointed_motion_ros.errors import StateFileError
from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.base import FrameObservation, FrameSolution
import numpy as np

TANGENT_TOLERANCE = 1e-12
"""Relative slack under which a miss is a tangent: rounding alone never raises a bound."""

Vector = Tuple[float, float, float]
_NAN3 = (math.nan, math.nan, math.nan)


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


def _on_ray_at_depth(origin: Sequence[float], direction: Sequence[float],
                     depth: float) -> Optional[Vector]:
    """Return the point of a ray at depth ``depth`` (floats), None if there is none."""
    ox, oy, oz = origin
    dx, dy, dz = direction
    if dz == 0.0:
        return None
    scale = (depth - oz) / dz
    x, y, z = ox + scale * dx, oy + scale * dy, oz + scale * dz
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
        return x, y, z
    return None


def _place_end(start: Vector, origin: Sequence[float], direction: Sequence[float],
               bound: float, hint: int,
               previous: Sequence[float]) -> Optional[Tuple[Vector, Optional[float]]]:
    """
    Place a part's end joint on its ray (the paper's steps 1 and 2, in plain floats).

    Return ``(end, None)`` when the ray meets the sphere of radius ``bound`` around
    ``start`` (the reflection chosen by ``hint``, else nearer ``previous``, else nearer the
    camera), ``(closest point, distance)`` when it misses (the bound must rise to
    ``distance``), or None for a degenerate ray (zero length, or overflowing): then the
    joint stays unplaced and no bound changes, so nothing non-finite enters the state.
    This is ``base.ray_sphere`` (formulas (1)-(2)) written out per component: the per-part
    numpy calls cost more than the arithmetic.
    """
    sx, sy, sz = start
    ox, oy, oz = origin
    dx, dy, dz = direction
    dd = dx * dx + dy * dy + dz * dz
    if not (dd > 0.0 and math.isfinite(dd)):
        return None
    t_closest = (dx * (sx - ox) + dy * (sy - oy) + dz * (sz - oz)) / dd
    cx, cy, cz = ox + t_closest * dx, oy + t_closest * dy, oz + t_closest * dz
    ex, ey, ez = cx - sx, cy - sy, cz - sz
    distance = math.sqrt(ex * ex + ey * ey + ez * ez)
    if not math.isfinite(distance):
        return None
    slack = bound * bound - distance * distance
    if slack >= 0.0:
        half_width = math.sqrt(slack / dd)
    elif distance <= bound * (1.0 + TANGENT_TOLERANCE):
        half_width = 0.0  # a tangent within rounding: the bound stands
    else:
        return (cx, cy, cz), distance
    t_near, t_far = t_closest - half_width, t_closest + half_width
    near = (ox + t_near * dx, oy + t_near * dy, oz + t_near * dz)
    far = (ox + t_far * dx, oy + t_far * dy, oz + t_far * dz)
    if hint != 0:
        return (far if hint > 0 else near), None
    px, py, pz = previous
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
        return near, None
    to_near = math.sqrt((near[0] - px) * (near[0] - px) + (near[1] - py) * (near[1] - py) +
                        (near[2] - pz) * (near[2] - pz))
    to_far = math.sqrt((far[0] - px) * (far[0] - px) + (far[1] - py) * (far[1] - py) +
                       (far[2] - pz) * (far[2] - pz))
    return (near if to_near <= to_far else far), None


class SeedSolver:
    """Webb's 1980 lower-bound algorithm, exactly as stated in the paper."""

    method = 'seed'

    def __init__(self, skeleton: Skeleton) -> None:
        """Start with all lower bounds at zero, as the paper does in the first frame."""
        self.skeleton = skeleton
        self._bounds = np.zeros(skeleton.num_parts)
        self._previous = np.full((skeleton.num_joints, 3), np.nan)
        self._reference = int(skeleton.reference)
        # top-down: (part, start joint, end joint, parts below), as plain ints
        self._plan = tuple((int(part), int(skeleton.part_start[part]),
                            int(skeleton.part_end[part]),
                            tuple(sorted(int(other) for other in skeleton.below[part])))
                           for part in skeleton.topdown)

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
        origins_array = np.asarray(obs.origins, dtype=float)
        directions_array = np.asarray(obs.directions, dtype=float)
        usable = (np.isfinite(origins_array).all(axis=1) &
                  np.isfinite(directions_array).all(axis=1)).tolist()
        origins = origins_array.tolist()
        directions = directions_array.tolist()
        hints = self._hints(obs.reflections)
        previous = self._previous.tolist()
        bounds = self._bounds.tolist()
        joints: List[Optional[Vector]] = [None] * skeleton.num_joints
        placed = [False] * skeleton.num_parts
        raised = [False] * skeleton.num_parts
        reference = self._reference
        if usable[reference]:
            joints[reference] = _on_ray_at_depth(origins[reference], directions[reference],
                                                 float(obs.reference_depth))
        if joints[reference] is not None:
            for part, start_index, end, below in self._plan:
                start = joints[start_index]
                if start is None or not usable[end]:
                    continue
                placement = _place_end(start, origins[end], directions[end], bounds[part],
                                       hints[part], previous[end])
                if placement is None:
                    continue  # a degenerate ray (zero or overflowing): unplaced, as missing
                joints[end], distance = placement
                placed[part] = True
                if distance is not None:
                    # Step 2: the ray missed the sphere; the bound rises to its distance.
                    bounds[part] = distance
                    raised[part] = True
                    for other in below:
                        bounds[other] = 0.0
        joints_array = np.array([_NAN3 if joint is None else joint for joint in joints])
        if any(raised):
            self._bounds[:] = bounds
        self._previous = np.where(np.isfinite(joints_array), joints_array, self._previous)
        return FrameSolution(joints=joints_array, lengths=self.lengths,
                             lower_bounds=self.lower_bounds,
                             uncertainty=np.full(skeleton.num_parts, np.nan),
                             placed=np.array(placed), raised=np.array(raised))

    def _hints(self, reflections: Optional[np.ndarray]) -> List[int]:
        """Return the oracle's reflection per part (+1 far, -1 near, 0 none)."""
        if reflections is None:
            return [0] * self.skeleton.num_parts
        values = np.asarray(reflections, dtype=float)
        return np.where(np.isfinite(values), np.sign(values), 0.0).astype(int).tolist()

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
