"""The interface every solver implements, and the plain data it exchanges."""

from dataclasses import dataclass
from typing import Optional, Protocol, Sequence, Tuple

from jointed_motion_ros.skeleton import Skeleton
import numpy as np

Rows = Sequence[Sequence[float]]
"""J rows (lists or tuples) of 3 plain floats: one ray's origin or direction each."""


class FrameObservation:
    """
    One frame as the solver sees it: a viewing ray per joint and the reference depth.

    The rays come as arrays (``origins``, ``directions``) or as plain float rows (``rows``),
    which a solver working in plain floats reads without converting arrays; from rows, the
    arrays are built on first use, read-only, with the same numbers.

    Attributes: ``reference_depth``, z (metres) of the reference joint, finite and > 0;
    ``weights``, (J,) detection confidences in [0, 1]; ``stamp_ns``; ``reflections``, an
    optional oracle, (P,): +1 = end beyond its ray's closest point, -1 = before, 0 = none;
    ``rows``, optional ``(origins, directions)`` as J rows of 3 floats each, every number
    finite (so every joint present), the same numbers as the arrays, read only;
    ``joint_depths``, optional (J,): the depth (m, along the optical axis) of the first surface
    seen at each joint's pixel (a depth image's window median), NaN where there is no valid
    sample; None = no depth image (solvers that do not use it ignore it).
    """

    __slots__ = ('_origins', '_directions', 'reference_depth', 'weights', 'stamp_ns',
                 'reflections', 'rows', 'joint_depths')

    def __init__(self, origins: Optional[np.ndarray], directions: Optional[np.ndarray],
                 reference_depth: float, weights: np.ndarray, stamp_ns: int = 0,
                 reflections: Optional[np.ndarray] = None, *,
                 rows: Optional[Tuple[Rows, Rows]] = None,
                 joint_depths: Optional[np.ndarray] = None) -> None:
        """Hold one frame; give ``origins`` and ``directions``, or None for both and ``rows``."""
        if rows is None and (origins is None or directions is None):
            raise ValueError('FrameObservation needs origins and directions, or rows')
        self._origins = origins
        self._directions = directions
        self.reference_depth = reference_depth
        self.weights = weights
        self.stamp_ns = stamp_ns
        self.reflections = reflections
        self.rows = rows
        self.joint_depths = joint_depths

    @property
    def origins(self) -> np.ndarray:
        """(J, 3) ray origins in the optical frame; NaN rows are missing joints."""
        if self._origins is None:
            self._origins = _read_only(self.rows[0])
        return self._origins

    @property
    def directions(self) -> np.ndarray:
        """(J, 3) ray directions with z = 1; NaN rows are missing joints."""
        if self._directions is None:
            self._directions = _read_only(self.rows[1])
        return self._directions

    def __repr__(self) -> str:
        """Show the rays and the depth."""
        return (f'FrameObservation(origins={self.origins!r}, directions={self.directions!r}, '
                f'reference_depth={self.reference_depth!r}, weights={self.weights!r}, '
                f'stamp_ns={self.stamp_ns!r}, reflections={self.reflections!r})')


def _read_only(rows: Rows) -> np.ndarray:
    array = np.array(rows, dtype=float)
    array.flags.writeable = False
    return array


@dataclass
class FrameSolution:
    """What a solver returns for one frame."""

    joints: np.ndarray
    """(J, 3) joint positions; NaN where unplaced this frame."""
    lengths: np.ndarray
    """(P,) current part length estimates (m)."""
    lower_bounds: np.ndarray
    """(P,) current lower bounds on the part lengths (m)."""
    uncertainty: np.ndarray
    """(P,) one-sigma length uncertainty (m); NaN where the method has none."""
    placed: np.ndarray
    """(P,) bool: the part's end joint was placed this frame."""
    raised: np.ndarray
    """(P,) bool: the part's lower bound rose this frame."""


class Solver(Protocol):
    """A per-frame estimator of joint positions and part lengths with persistent state."""

    method: str
    skeleton: Skeleton

    @property
    def lengths(self) -> np.ndarray:
        """(P,) current length estimates."""

    @property
    def lower_bounds(self) -> np.ndarray:
        """(P,) current lower bounds."""

    def solve(self, obs: FrameObservation) -> FrameSolution:
        """Place the frame's joints and update the learned lengths."""

    def reset(self) -> None:
        """Forget all learned lengths and bounds."""

    def reset_tracking(self) -> None:
        """Forget only temporal state (previous positions), e.g. when time jumps back."""

    def to_state(self) -> dict:
        """Return the persistent state as plain YAML-able data (with lower_bounds and lengths)."""

    def from_state(self, state: dict) -> None:
        """Restore from ``to_state`` data; raise StateFileError if it does not fit."""


def uncertainty_of(solver: Solver) -> np.ndarray:
    """Return a copy of a solver's (P,) one-sigma length uncertainties; NaN if it has none."""
    sigma = getattr(solver, 'uncertainty', None)
    if sigma is None:
        return np.full(len(solver.lengths), np.nan)
    return np.array(sigma, dtype=float)


def ray_sphere(origin: np.ndarray, direction: np.ndarray, center: np.ndarray,
               radius: float) -> tuple[float, float, float]:
    """
    Intersect the ray ``origin + t * direction`` with a sphere.

    Return ``(t_closest, distance, half_width)``: the parameter of the ray's point closest to
    ``center``, the distance from ``center`` to the ray, and the half width in ``t`` of the two
    intersections (``t_closest +- half_width``), NaN when the ray misses the sphere.
    This is the paper's formulas (1)-(2) generalised to rays that need not pass the origin.
    """
    offset = center - origin
    dd = float(direction @ direction)
    t_closest = float(direction @ offset) / dd
    closest = origin + t_closest * direction
    distance = float(np.linalg.norm(closest - center))
    slack = radius * radius - distance * distance
    half_width = float(np.sqrt(slack / dd)) if slack >= 0.0 else float('nan')
    return t_closest, distance, half_width
