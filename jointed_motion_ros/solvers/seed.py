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

from itertools import chain
import math
from typing import List, Optional, Sequence, Tuple

from jointed_motion_ros.errors import StateFileError
from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.base import FrameObservation, FrameSolution, Rows
import numpy as np

TANGENT_TOLERANCE = 1e-12
"""Relative slack under which a miss is a tangent: rounding alone never raises a bound."""

Vector = Tuple[float, float, float]
_NAN3 = (math.nan, math.nan, math.nan)
_TANGENT_SCALE = 1.0 + TANGENT_TOLERANCE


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


def _merge_previous(joints: Sequence[Optional[Vector]],
                    previous: Sequence[Vector]) -> List[Vector]:
    """Return each coordinate of ``joints`` where it is finite, else the previous one's."""
    isfinite = math.isfinite
    merged = []
    for joint, old in zip(joints, previous):
        if joint is None:
            merged.append(old)
            continue
        x, y, z = joint
        if isfinite(x) and isfinite(y) and isfinite(z):
            merged.append(joint)
        else:
            ox, oy, oz = old
            merged.append((x if isfinite(x) else ox, y if isfinite(y) else oy,
                           z if isfinite(z) else oz))
    return merged


class SeedSolver:
    """Webb's 1980 lower-bound algorithm, exactly as stated in the paper."""

    method = 'seed'

    def __init__(self, skeleton: Skeleton) -> None:
        """Start with all lower bounds at zero, as the paper does in the first frame."""
        self.skeleton = skeleton
        self._bounds = np.zeros(skeleton.num_parts)
        # each joint's last placed position (x, y, z), NaN where never placed: plain floats,
        # read and replaced by ``solve`` without numpy
        self._previous: List[Vector] = [_NAN3] * skeleton.num_joints
        self._reference = int(skeleton.reference)
        self._no_uncertainty = np.full(skeleton.num_parts, np.nan)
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
        if obs.rows is not None:  # plain rows, every number finite
            origins, directions = obs.rows
            usable = [True] * len(origins)
        else:
            origins_array = np.asarray(obs.origins, dtype=float)
            directions_array = np.asarray(obs.directions, dtype=float)
            origins = origins_array.tolist()
            directions = directions_array.tolist()
            if origins_array.ndim == 2 and origins_array.shape == directions_array.shape and \
                    math.isfinite(sum(chain.from_iterable(origins))) and \
                    math.isfinite(sum(chain.from_iterable(directions))):
                usable = [True] * len(origins)  # a finite sum: nothing non-finite in it
            else:
                usable = np.logical_and.reduce(
                    np.isfinite(origins_array) & np.isfinite(directions_array), axis=1).tolist()
        bounds = self._bounds.tolist()
        joints: List[Optional[Vector]] = [None] * skeleton.num_joints
        placed = [False] * skeleton.num_parts
        raised = [False] * skeleton.num_parts
        reference = self._reference
        if usable[reference]:
            joints[reference] = _on_ray_at_depth(origins[reference], directions[reference],
                                                 float(obs.reference_depth))
        if joints[reference] is not None:
            self._place(joints, origins, directions, usable, bounds, placed, raised,
                        self._hints(obs.reflections), self._previous)
        flat = list(chain.from_iterable([_NAN3 if joint is None else joint
                                         for joint in joints]))
        joints_array = np.fromiter(flat, float, len(flat)).reshape(-1, 3)
        if any(raised):
            self._bounds[:] = bounds
        if math.isfinite(sum(flat)):
            self._previous = joints  # every joint placed, every coordinate finite
        else:
            self._previous = _merge_previous(joints, self._previous)
        parts = skeleton.num_parts
        return FrameSolution(joints=joints_array, lengths=self.lengths,
                             lower_bounds=self.lower_bounds,
                             uncertainty=self._no_uncertainty.copy(),
                             placed=np.fromiter(placed, bool, parts),
                             raised=np.fromiter(raised, bool, parts))

    def _place(self, joints: List[Optional[Vector]], origins: Rows, directions: Rows,
               usable: List[bool], bounds: List[float], placed: List[bool],
               raised: List[bool], hints: List[int], previous: List[Vector]) -> None:
        """
        Place every part's end joint on its ray, top-down (the paper's steps 1 and 2).

        Where the ray meets the sphere of radius ``bounds[part]`` around the placed start
        joint, the end goes to the reflection chosen by the hint, else the one nearer its
        previous position, else the one nearer the camera. Where it misses, the end goes to
        the ray's closest point and the bound rises to the ray's distance (the bounds below
        reset to 0). A degenerate ray (zero length, or overflowing) leaves the joint unplaced
        and changes no bound, so nothing non-finite enters the state. This is
        ``base.ray_sphere`` (formulas (1)-(2)) written out per component in plain floats,
        in one loop: per-part numpy calls, or even function calls, cost more than the
        arithmetic.
        """
        sqrt, isfinite = math.sqrt, math.isfinite
        for part, start_index, end, below in self._plan:
            start = joints[start_index]
            if start is None or not usable[end]:
                continue
            sx, sy, sz = start
            ox, oy, oz = origins[end]
            dx, dy, dz = directions[end]
            dd = dx * dx + dy * dy + dz * dz
            if not (dd > 0.0 and isfinite(dd)):
                continue  # a degenerate ray: unplaced, as missing
            t_closest = (dx * (sx - ox) + dy * (sy - oy) + dz * (sz - oz)) / dd
            cx, cy, cz = ox + t_closest * dx, oy + t_closest * dy, oz + t_closest * dz
            ex, ey, ez = cx - sx, cy - sy, cz - sz
            distance = sqrt(ex * ex + ey * ey + ez * ez)
            if not isfinite(distance):
                continue
            bound = bounds[part]
            slack = bound * bound - distance * distance
            if slack >= 0.0:
                half_width = sqrt(slack / dd)
            elif distance <= bound * _TANGENT_SCALE:
                half_width = 0.0  # a tangent within rounding: the bound stands
            else:
                # Step 2: the ray missed the sphere; the bound rises to its distance.
                joints[end] = (cx, cy, cz)
                placed[part] = True
                bounds[part] = distance
                raised[part] = True
                for other in below:
                    bounds[other] = 0.0
                continue
            placed[part] = True
            t_near, t_far = t_closest - half_width, t_closest + half_width
            hint = hints[part]
            if hint > 0:
                joints[end] = (ox + t_far * dx, oy + t_far * dy, oz + t_far * dz)
                continue
            nx, ny, nz = ox + t_near * dx, oy + t_near * dy, oz + t_near * dz
            if hint < 0:
                joints[end] = (nx, ny, nz)
                continue
            px, py, pz = previous[end]
            if not isfinite(px + py + pz):  # a NaN or an infinity in it (or an overflow)
                joints[end] = (nx, ny, nz)
                continue
            fx, fy, fz = ox + t_far * dx, oy + t_far * dy, oz + t_far * dz
            ax, ay, az = nx - px, ny - py, nz - pz
            bx, by, bz = fx - px, fy - py, fz - pz
            # squared distances compare as the distances do (sqrt is monotonic)
            if ax * ax + ay * ay + az * az <= bx * bx + by * by + bz * bz:
                joints[end] = (nx, ny, nz)
            else:
                joints[end] = (fx, fy, fz)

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
        self._previous = [_NAN3] * self.skeleton.num_joints

    def to_state(self) -> dict:
        """Return the lower bounds (which are also the lengths) as plain data."""
        bounds = [float(value) for value in self._bounds]
        return {'lower_bounds': bounds, 'lengths': list(bounds)}

    def from_state(self, state: dict) -> None:
        """Restore the lower bounds; a state of another method seeds them from its bounds."""
        self._bounds = state_array(state, 'lower_bounds', self.skeleton.num_parts)
        self.reset_tracking()
