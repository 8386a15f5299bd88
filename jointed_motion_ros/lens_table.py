"""
A lens's inverse over an image, as a table Newton's method finishes from.

Undistorting a frame's keypoints one Newton iteration at a time (``camera``'s exact inverse)
costs ~1 000 small numpy operations: 1-4 ms for 17 keypoints, up to 200 times the rays of an
undistorted camera. Here the exact inverse is worked out once, over the image and a margin
around it: a radial-tangential lens on a grid of pixels (``InverseTable``, a keypoint's first
guess the bilinear interpolation of its cell's corners), a fisheye radially (``RadialTable``).
A few Newton steps from the guess meet the exact inverse's tolerance. A keypoint off the
table, in a cell with a corner that has no inverse, or not converged, goes the exact way
instead, so the answers are the exact inverse's (to its tolerance) and NaN wherever it has
none.
"""

import math
from typing import Callable, Optional, Tuple

import numpy as np

MARGIN = 0.1
"""Share of the image's larger side the grid reaches beyond each edge."""
MIN_STEP_PX = 4.0
"""The grid's pixel spacing, or more on a large image (``MAX_CELLS`` along its larger side)."""
MAX_CELLS = 256
"""Cells along the grid's larger side at the most (4K images: ~18 px cells)."""
NEWTON_STEPS = 3
"""Newton steps at the most from the interpolated guess (two met it on every test point)."""
BUILD_STEPS = 12
"""Newton steps at the most from the distorted point itself, for the grid's corners."""

Arrays = Tuple[np.ndarray, np.ndarray]


class InverseTable:
    """The exact inverse of a lens on a pixel grid, and Newton's finish from it."""

    def __init__(self, width: int, height: int, to_normalised: Callable[..., Arrays],
                 jacobian: Callable[..., tuple], on_branch: Callable[..., np.ndarray],
                 exact: Callable[..., Arrays], tolerance: float) -> None:
        """
        Tabulate the lens's inverse over the pixels of a ``width`` x ``height`` image.

        ``to_normalised(u, v)``: pixels to distorted normalised coordinates; ``jacobian(x,
        y)``: the distortion at (x, y), its 2x2 Jacobian (a, b, c, d) and its radial gain;
        ``on_branch(x, y)``: where undistorted points lie on the branch the lens shows;
        ``exact(xd, yd)``: the exact inverse (NaN where none); ``tolerance``: the residual
        (times 1 + |(xd, yd)|) the exact inverse converges to.
        """
        self._jacobian = jacobian
        self._exact = exact
        self._tolerance = float(tolerance)
        side = float(max(width, height))
        self.step = max(MIN_STEP_PX, side * (1.0 + 2.0 * MARGIN) / MAX_CELLS)
        self.origin = -MARGIN * side
        columns = int(math.ceil((width - 2.0 * self.origin) / self.step)) + 1
        rows = int(math.ceil((height - 2.0 * self.origin) / self.step)) + 1
        u = self.origin + self.step * np.arange(columns, dtype=float)
        v = self.origin + self.step * np.arange(rows, dtype=float)
        grid_u, grid_v = np.meshgrid(u, v)
        xd, yd = to_normalised(grid_u.ravel(), grid_v.ravel())
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            x, y, solved = self._newton(xd.copy(), yd.copy(), xd, yd, BUILD_STEPS)
            solved &= on_branch(x, y)
        x[~solved] = np.nan  # where a corner has none, the cell goes the exact way
        self.x = x.reshape(rows, columns)
        self.y = y.reshape(rows, columns)
        corner_ok = np.isfinite(self.x) & np.isfinite(self.y)
        self.cell_ok = (corner_ok[:-1, :-1] & corner_ok[1:, :-1] & corner_ok[:-1, 1:]
                        & corner_ok[1:, 1:])

    def undistort(self, u: np.ndarray, v: np.ndarray, xd: np.ndarray,
                  yd: np.ndarray) -> Arrays:
        """Return the undistorted (x, y) of pixels (u, v), distorted (xd, yd) normalised."""
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            x, y, solved = self._finished(u, v, xd, yd)
        return exact_where_unsolved(x, y, solved, xd, yd, self._exact)

    def _finished(self, u: np.ndarray, v: np.ndarray, xd: np.ndarray, yd: np.ndarray) -> tuple:
        """Return Newton's (x, y) from the interpolated guesses, and which it solved."""
        cu = (u - self.origin) / self.step
        cv = (v - self.origin) / self.step
        rows, columns = self.cell_ok.shape
        inside = (cu >= 0.0) & (cu < columns) & (cv >= 0.0) & (cv < rows)  # False if NaN
        col = np.where(inside, cu, 0.0).astype(np.intp)
        row = np.where(inside, cv, 0.0).astype(np.intp)
        inside &= self.cell_ok[row, col]
        fu, fv = cu - col, cv - row
        x = self._bilinear(self.x, row, col, fu, fv)
        y = self._bilinear(self.y, row, col, fu, fv)
        x, y, solved = self._newton(x, y, xd, yd, NEWTON_STEPS, inside)
        return x, y, solved & inside

    def _newton(self, x: np.ndarray, y: np.ndarray, xd: np.ndarray, yd: np.ndarray,
                steps: int, wanted: Optional[np.ndarray] = None) -> tuple:
        """
        Return Newton's (x, y) from guesses (x, y) for distorted (xd, yd), and which it solved.

        Solved: converged to the tolerance, and the lens orientation-preserving and not
        mirroring there. At most ``steps`` steps; early once every ``wanted`` one converged.
        """
        limit = self._tolerance * (1.0 + np.hypot(xd, yd))
        for step in range(steps + 1):
            fx, fy, a, b, c, d, gain = self._jacobian(x, y)
            ex, ey = fx - xd, fy - yd
            converged = np.hypot(ex, ey) <= limit
            det = a * d - b * c
            if step == steps or np.all(converged if wanted is None else converged | ~wanted):
                break
            x = x - (d * ex - b * ey) / det
            y = y - (a * ey - c * ex) / det
        return x, y, converged & (det > 0.0) & (gain > 0.0)

    @staticmethod
    def _bilinear(table: np.ndarray, row: np.ndarray, col: np.ndarray, fu: np.ndarray,
                  fv: np.ndarray) -> np.ndarray:
        """Return ``table`` interpolated at cells (row, col), fractions (fu, fv) across."""
        top = table[row, col] + fu * (table[row, col + 1] - table[row, col])
        bottom = table[row + 1, col] + fu * (table[row + 1, col + 1] - table[row + 1, col])
        return top + fv * (bottom - top)


RADIAL_NODES = 2048
"""Nodes of an equidistant lens's table, from the centre to the image's farthest corner."""


class RadialTable:
    """An equidistant (fisheye) lens's inverse theta(theta_d) on a grid, Newton from it."""

    def __init__(self, rd_max: float, theta_d: Callable[[np.ndarray], np.ndarray],
                 slope: Callable[[np.ndarray], np.ndarray], exact: Callable[..., Arrays],
                 tolerance: float) -> None:
        """
        Tabulate the inverse of ``theta_d`` (theta -> distorted radius) up to ``rd_max``.

        ``slope``: its derivative; ``exact(xd, yd)``: the exact inverse (NaN where none);
        ``tolerance``: the residual (times 1 + radius) the exact inverse converges to. The
        table stops at its first node with no inverse: a fisheye folds over only once.
        """
        self._theta_d = theta_d
        self._slope = slope
        self._exact = exact
        self._tolerance = float(tolerance)
        self.step = max(float(rd_max), 1e-6) * (1.0 + MARGIN) / (RADIAL_NODES - 1)
        radius = self.step * np.arange(RADIAL_NODES, dtype=float)
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            x, _ = exact(radius, np.zeros_like(radius))
            theta = np.arctan(x)  # x = tan(theta) on the axis; a first guess, no more
        bad = ~np.isfinite(theta)
        self.nodes = int(np.argmax(bad)) if bad.any() else RADIAL_NODES
        self.theta = theta[:self.nodes]

    def undistort(self, u: np.ndarray, v: np.ndarray, xd: np.ndarray,
                  yd: np.ndarray) -> Arrays:
        """Return the undistorted (x, y) of distorted (xd, yd) normalised (pixels unused)."""
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            rd = np.hypot(xd, yd)
            cell = rd / self.step
            inside = cell < self.nodes - 1  # False if NaN
            index = np.where(inside, cell, 0.0).astype(np.intp)
            theta = self.theta[index] + (cell - index) * (
                self.theta[index + 1] - self.theta[index])
            limit = self._tolerance * (1.0 + rd)
            for step in range(NEWTON_STEPS + 1):
                error = self._theta_d(theta) - rd
                slope = self._slope(theta)
                converged = np.abs(error) <= limit
                if step == NEWTON_STEPS or np.all(converged | ~inside):
                    break
                theta = theta - error / slope
            # below the table's first fold theta_d rises all the way from 0: on the lens
            solved = inside & converged & (slope > 0.0)
            factor = np.where(rd > 1e-300, np.tan(theta) / rd, 1.0)
        return exact_where_unsolved(xd * factor, yd * factor, solved, xd, yd, self._exact)


def exact_where_unsolved(x: np.ndarray, y: np.ndarray, solved: np.ndarray, xd: np.ndarray,
                         yd: np.ndarray, exact: Callable[..., Arrays]) -> Arrays:
    """Return (x, y) with the points a table left unsolved undistorted the exact way."""
    if np.all(solved):
        return x, y
    rest = ~solved  # the exact way, warnings and all (the entry points silence them)
    x[rest], y[rest] = exact(xd[rest], yd[rest])
    return x, y
