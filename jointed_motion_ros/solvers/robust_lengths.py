"""
Part lengths by maximum likelihood over every frame's ray distance, in constant memory.

In each frame the distance ``D`` from a part's start joint to its end joint's viewing ray is
``D = L * s + n``: the length ``L`` times the unknown sine ``s`` of the angle between the part
and the ray, plus noise ``n`` (about N(0, sigma^2), sigma growing with depth over focal length).
The paper keeps ``max D``, which noise only ever pushes up. Here every frame adds its
log-likelihood ``log p(D | L, sigma)`` to a fixed grid of candidate lengths (log-spaced), so the
estimate is the maximum-likelihood length over the whole history, with an uncertainty from the
curvature of the summed log-likelihood, and memory does not grow with the number of frames.

``p(D | L, sigma) = q(D / L, sigma / L) / L`` where ``q(x, tau)`` is the density of ``s`` for a
direction spread uniformly over the sphere (``p(s) = s / sqrt(1 - s^2)``, whose pile-up at
``s = 1`` is the generic fold of any smooth spread of directions around the perpendicular)
with 2D Gaussian noise of width ``tau`` on the offset vector (a Rice density, so short parts
under heavy noise are not biased by the distance never being negative). ``q`` is tabulated
once (FFT convolution of the exact bin masses; direct Rice integration for wide noise) and read
by bilinear interpolation. A small uniform outlier share keeps a gross
detector error from dragging a length.
"""

import bisect
import math
from typing import Optional

import numpy as np

TABLE_X_MAX = 6.0
"""Largest tabulated D / L; beyond it the Gaussian tail is extended analytically."""
TABLE_X_STEP = 0.002
TABLE_TAU = (4e-3, 3.0, 64)
"""Tabulated sigma / L: log-spaced from, to, count. Smaller sigma is read as the smallest."""

ISOTROPIC_CV = 0.08
"""Coefficient of variation of the sine for directions spread uniformly over the sphere."""
MIN_SPREAD = 0.05
RICE_FROM = 0.02
"""From this sigma / L on, the table uses the exact Rice density (2D noise) near zero."""
RICE_NODES = 240

_TABLE: Optional[tuple[np.ndarray, float, float]] = None
_CELLS: Optional[tuple] = None


def _build_table() -> tuple[np.ndarray, float, float]:
    """Tabulate ``log q(x, tau)`` on the uniform x grid and the log-spaced tau grid."""
    step = TABLE_X_STEP
    n_x = int(round(TABLE_X_MAX / step)) + 1
    tau_lo, tau_hi, n_tau = TABLE_TAU
    taus = np.geomspace(tau_lo, tau_hi, n_tau)
    # Exact probability mass of s in each x bin [x_i - step/2, x_i + step/2] (s in [0, 1]).
    edges = (np.arange(n_x + 1) - 0.5) * step
    cdf = 1.0 - np.sqrt(1.0 - np.clip(edges, 0.0, 1.0) ** 2)
    mass = np.diff(cdf)
    pad = int(np.ceil(8.0 * tau_hi / step))
    size = 1
    while size < n_x + 2 * pad:
        size *= 2
    table = np.empty((n_tau, n_x))
    spectrum = np.fft.rfft(mass, size)
    offsets = np.arange(size, dtype=float)
    offsets[offsets > size / 2] -= size
    for index, tau in enumerate(taus):
        kernel = np.exp(-0.5 * (offsets * step / tau) ** 2)
        kernel /= kernel.sum() * step
        density = np.fft.irfft(spectrum * np.fft.rfft(kernel), size)[:n_x]
        table[index] = np.log(np.maximum(density, 1e-300))
    # Far beyond the edge the FFT is round-off: use the asymptotic tail there.
    x = np.arange(n_x) * step
    for index, tau in enumerate(taus):
        far = x - 1.0 > 6.0 * tau
        table[index, far] = _log_tail(x[far], tau)
    # Wide noise: the distance is the length of a 2D vector (Rice, not Gauss, near zero).
    phi = (np.arange(RICE_NODES) + 0.5) * (0.5 * np.pi / RICE_NODES)
    nu = np.sin(phi)
    node_weight = np.sin(phi) * (0.5 * np.pi / RICE_NODES)
    for index, tau in enumerate(taus):
        if tau < RICE_FROM:
            continue
        top = min(1.0 + 6.0 * tau, TABLE_X_MAX)
        coarse = np.linspace(0.0, top, int(np.ceil(top / (0.25 * tau))) + 1)
        rice = _log_rice(coarse[:, None], nu[None, :], tau)
        peak = np.max(rice, axis=1, keepdims=True)
        value = peak[:, 0] + np.log(np.exp(rice - peak) @ node_weight + 1e-300)
        near = x <= top
        table[index, near] = np.interp(x[near], coarse, value)
    return table, float(np.log(tau_lo)), float(np.log(taus[1] / taus[0]))


def _log_i0e(z: np.ndarray) -> np.ndarray:
    """Return log(I0(z) exp(-z)) for z >= 0 (Abramowitz and Stegun 9.8.1-2, error < 2e-7)."""
    z = np.asarray(z, dtype=float)
    small = z < 3.75
    t = np.where(small, z, 0.0) / 3.75
    t2 = t * t
    poly_small = 1.0 + t2 * (3.5156229 + t2 * (3.0899424 + t2 * (1.2067492 + t2 * (
        0.2659732 + t2 * (0.0360768 + t2 * 0.0045813)))))
    zl = np.where(small, 3.75, z)
    u = 3.75 / zl
    poly_large = (0.39894228 + u * (0.01328592 + u * (0.00225319 + u * (
        -0.00157565 + u * (0.00916281 + u * (-0.02057706 + u * (0.02635537 + u * (
            -0.01647633 + u * 0.00392377))))))))
    return np.where(small, np.log(poly_small) - np.where(small, z, 0.0),
                    np.log(poly_large) - 0.5 * np.log(zl))


def _log_rice(x: np.ndarray, nu: np.ndarray, tau: float) -> np.ndarray:
    """Return the log density at ``x`` of |v + n|, |v| = nu, n 2D Gaussian of sigma tau."""
    xs = np.maximum(x, 1e-12)
    return (np.log(xs) - 2.0 * np.log(tau) - 0.5 * ((xs - nu) / tau) ** 2
            + _log_i0e(xs * nu / (tau * tau)))


def _log_tail(x: np.ndarray, tau):
    """Return the asymptotic ``log q`` for ``x - 1 >> tau`` (Gaussian tail of the edge)."""
    a = np.maximum(x - 1.0, 1e-12)
    return (-0.5 * (a / tau) ** 2 - np.log(tau * np.sqrt(2.0 * np.pi))
            + 0.5 * np.log(np.pi * tau * tau / (2.0 * a)))


def _table() -> tuple[np.ndarray, float, float]:
    """Return the ``log q`` table and its tau axis (built on first use)."""
    global _TABLE
    if _TABLE is None:
        _TABLE = _build_table()
    return _TABLE


def _cells() -> np.ndarray:
    """Return the table as (cells, 4): value, x slope, and both in the next tau row (cached)."""
    global _CELLS
    if _CELLS is None or _CELLS[0] is not _table():
        table = _table()[0]
        slope = np.zeros_like(table)
        slope[:, :-1] = table[:, 1:] - table[:, :-1]
        below = np.zeros_like(table)
        below[:-1] = table[1:]
        below_slope = np.zeros_like(table)
        below_slope[:-1] = slope[1:]
        # One gather fetches a cell's value and x slope in its tau row and the next one.
        cells = np.stack([table, slope, below, below_slope], axis=-1).reshape(-1, 4)
        cells.flags.writeable = False
        _CELLS = (_table(), cells)
    return _CELLS[1]


class _Rows:
    """
    ``log q`` and the side-on Rice density on a fixed length grid, for one distance per row.

    The same values as ``log_q`` and ``_log_rice`` of ``x = D / L``, ``tau = sigma / L``,
    with the per-column factors precomputed and the bilinear lookup done as two gathers of
    value and x slope (``np.take`` on the flat table), so a frame costs a few dozen array
    operations on the (parts, grid) block.
    """

    def __init__(self, grid: np.ndarray) -> None:
        """Precompute the per-column factors of ``grid`` (lengths, m)."""
        table, log_tau0, log_tau_step = _table()
        self.n_tau, self.n_x = table.shape
        self.cells = _cells()
        self.log_tau0 = log_tau0
        self.log_tau_step = log_tau_step
        self.inverse = 1.0 / grid
        self.x_scale = self.inverse / TABLE_X_STEP
        self.log_grid = np.log(grid)
        self.half_log_grid = 0.5 * self.log_grid
        self.tau_column = self.log_grid / log_tau_step
        self.tau_top = self.n_tau - 1.000001
        self.x_top = self.n_x - 1.000001
        self.tau_floor = math.exp(log_tau0)
        self.beyond = TABLE_X_MAX / TABLE_X_STEP
        self.side_grid = 1.0 / self.inverse
        self.half_log_top = float(np.max(self.half_log_grid))
        self._work: Optional[tuple] = None
        # Outer sums and products as matrix products of two terms: ``a * 1 + 1 * (-b)`` and
        # ``a * b + 0 * 0`` have exact products, so any order (and FMA) rounds once, to
        # ``a - b`` and ``a * b`` (several times faster than broadcasting a column).
        self._pairs: Optional[np.ndarray] = None
        self.minus_tau_column = np.stack([np.ones_like(self.tau_column), -self.tau_column])
        self.x_scale_pair = np.stack([self.x_scale, np.zeros_like(self.x_scale)])
        self.side_grid_list = self.side_grid.tolist()
        self.grid_top = float(self.side_grid[-1])
        self.grid_bottom = float(self.side_grid[0])
        self.steps = np.arange(self.side_grid.size)
        self._row_starts = np.zeros((0, 1), dtype=np.intp)  # grown by _row_start
        self._views: dict = {}  # sliding views of the factors, by width

    def _pair(self, n: int) -> np.ndarray:
        """Return a reusable (n, 2) array for the outer sums and products done by ``matmul``."""
        if self._pairs is None or self._pairs.shape[0] < n:
            self._pairs = np.empty((max(n, 16), 2))
        return self._pairs[:n]

    def _row_start(self, n: int) -> np.ndarray:
        """Return (n, 1) flat offsets of the first n rows of an (n, G) array (reused)."""
        if self._row_starts.shape[0] < n:
            size = self.side_grid.size
            self._row_starts = np.arange(0, max(n, 16) * size, size)[:, None]
        return self._row_starts[:n]

    def _scratch(self, n: int) -> tuple:
        """Return this many rows of the reusable (n, G) work arrays (no allocation per frame)."""
        if self._work is None or self._work[0].shape[0] < n:
            size = (max(n, 16), self.inverse.size)
            self._work = (np.empty(size), np.empty(size), np.empty(size), np.empty(size),
                          np.empty(size, dtype=bool))
        return tuple(array[:n] for array in self._work)

    def log_q(self, distances: np.ndarray, log_sigma: np.ndarray) -> np.ndarray:
        """Return (n, G) ``log q(D / L, sigma / L)`` (as ``log_q``, up to rounding)."""
        value = np.empty((distances.size, self.inverse.size))
        return self.log_q_into(distances, log_sigma, value)

    def log_q_into(self, distances: np.ndarray, log_sigma: np.ndarray,
                   value: np.ndarray) -> np.ndarray:
        """
        Write ``log_q(distances, log_sigma)`` into ``value`` (n, G) and return it.

        The operations of each element are those of the plain form (the fractions ``x -
        trunc(x)`` and the integer cell index are exact however they are formed); only the
        temporaries are reused buffers, so the values are the same to the bit.
        """
        wt, it, wx, ix, beyond = self._scratch(distances.size)
        n = distances.size
        pair = self._pair(n)
        pair[:, 0] = (log_sigma - self.log_tau0) / self.log_tau_step
        pair[:, 1] = 1.0
        np.matmul(pair, self.minus_tau_column, out=wt)
        np.clip(wt, 0.0, self.tau_top, out=wt)
        np.trunc(wt, out=it)
        wt -= it
        pair[:, 0] = distances
        pair[:, 1] = 0.0
        np.matmul(pair, self.x_scale_pair, out=wx)
        np.greater(wx, self.beyond, out=beyond)
        np.minimum(wx, self.x_top, out=wx)
        np.trunc(wx, out=ix)
        wx -= ix
        it *= self.n_x
        it += ix
        cell = np.take(self.cells, it.astype(np.intp), axis=0)
        low = np.multiply(wx, cell[..., 1], out=ix)
        low += cell[..., 0]
        np.multiply(wx, cell[..., 3], out=value)
        value += cell[..., 2]
        value -= low
        value *= wt
        value += low
        widest = int(np.argmax(distances))
        if beyond[widest, 0]:
            # Beyond the table (a prefix of the columns: x falls along a row): the tail,
            # ``_log_tail`` with its log tau terms cancelled. Rounding is monotone, so the
            # row of the largest distance has the longest prefix.
            width = int(np.count_nonzero(beyond[widest]))
            inverse = self.inverse[:width]
            a = distances[:, None] * inverse
            a -= 1.0
            np.maximum(a, 1e-12, out=a)
            tau = np.exp(log_sigma)[:, None] * inverse
            np.maximum(tau, self.tau_floor, out=tau)
            tail = np.log(a)
            tail *= -0.5
            tail -= _LOG_2
            a /= tau
            np.square(a, out=a)
            a *= 0.5
            tail -= a
            np.copyto(value[:, :width], tail, where=beyond[:, :width])
        return value

    def log_side_on(self, distances: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
        """
        Return (n, G) ``_log_rice(D / L, 1, sigma / L)`` (the part seen side-on).

        With ``x = D / L``, ``tau = sigma / L`` and ``z = x / tau^2 = D L / sigma^2`` the log
        terms collapse to ``log D / 2 - log sigma + log L / 2``, the Gaussian term is
        ``((D - L) / sigma)^2 / 2`` and the Bessel term needs only ``3.75 / z``: the same
        density in a third of the operations. Where a clamp of ``_log_rice`` or the small
        argument branch of ``_log_i0e`` would apply, the plain formula is used.
        """
        grid = self.side_grid
        if (np.min(distances) <= 1e-12 * grid[-1] or np.min(sigmas) <= 1e-6 * grid[-1]
                or np.min(distances / (sigmas * sigmas)) * grid[0] < 3.75):
            x = np.maximum(distances[:, None] * self.inverse, 1e-12)
            tau = np.maximum(sigmas[:, None] * self.inverse, 1e-6)
            return _log_rice(x, 1.0, tau)
        inverse_sigma = 1.0 / sigmas
        ratio = (distances[:, None] - grid) * inverse_sigma[:, None]
        u = (3.75 * sigmas * sigmas / distances)[:, None] * self.inverse
        poly = np.multiply(u, 0.00392377)
        for coefficient in _I0E_LARGE:
            poly += coefficient
            poly *= u
        poly += 0.39894228
        value = np.log(poly)
        value -= 0.5 * ratio * ratio
        value += (0.5 * np.log(distances) - np.log(sigmas))[:, None] + self.half_log_grid
        return value

    def side_on_floored(self, distances: np.ndarray, sigmas: np.ndarray,
                        floor: float) -> np.ndarray:
        """
        Return (n, G) ``np.maximum(log_side_on(distances, sigmas), floor)``, the same bits.

        Only within a window around ``L = D`` is the side-on density above ``floor``: there
        ``log poly`` is below 0 (``poly`` < 0.42 for ``3.75 / z`` <= 1), so where the Gaussian
        term exceeds the log terms by ``floor`` plus a margin of 10 the value lies below
        ``floor`` and the maximum is ``floor`` exactly. Per row the window is bounded from
        that (with a relative margin of 1e-6 and one column either side, far over the
        rounding), the cells of one common window width from each row's start are computed
        with the same operations as ``log_side_on``, and the rest are ``floor``.
        """
        grid = self.side_grid
        size = grid.size
        distance_list = distances.tolist()
        sigma_list = sigmas.tolist()
        ratios = [d / (s * s) for d, s in zip(distance_list, sigma_list)]
        if (not math.isfinite(floor) or not all(math.isfinite(v) for v in ratios)
                or min(distance_list) <= 1e-12 * self.grid_top
                or min(sigma_list) <= 1e-6 * self.grid_top
                or min(ratios) * self.grid_bottom < 3.75
                or not all(math.isfinite(v) for v in distance_list)):
            value = self.log_side_on(distances, sigmas)
            return np.maximum(value, floor, out=value)
        grid_list = self.side_grid_list
        margin = self.half_log_top + 11.0 - floor
        firsts = []
        width = 0
        for d, s in zip(distance_list, sigma_list):
            reach = math.sqrt(2.0 * max(0.5 * math.log(d) - math.log(s) + margin, 0.0))
            reach *= s * (1.0 + 1e-6)
            first = max(bisect.bisect_left(grid_list, d - reach) - 1, 0)
            last = min(bisect.bisect_right(grid_list, d + reach) + 1, size)
            firsts.append(first)
            width = max(width, last - first)
        if 2 * width > size:
            value = self.log_side_on(distances, sigmas)
            return np.maximum(value, floor, out=value)
        start = np.array(firsts)
        np.minimum(start, size - width, out=start)
        column = np.add(start[:, None], self.steps[:width])
        inverse_sigma = 1.0 / sigmas
        ratio = distances[:, None] - np.take(grid, column)
        ratio *= inverse_sigma[:, None]
        u = (3.75 * sigmas * sigmas / distances)[:, None] * np.take(self.inverse, column)
        poly = np.multiply(u, 0.00392377)
        for coefficient in _I0E_LARGE:
            poly += coefficient
            poly *= u
        poly += 0.39894228
        inside = np.log(poly, out=poly)
        gauss = np.multiply(ratio, 0.5, out=u)
        gauss *= ratio
        inside -= gauss
        shift = (0.5 * np.log(distances) - np.log(sigmas))[:, None] + np.take(
            self.half_log_grid, column)
        inside += shift
        np.maximum(inside, floor, out=inside)
        value = np.full((distances.size, size), floor)
        column += self._row_start(distances.size)
        np.put(value, column, inside)
        return value

    def _windows(self, width: int) -> tuple:
        """
        Return (G - width + 1, width) sliding views of the per-column factors (cached).

        Row ``k`` holds columns ``k .. k + width - 1``: indexing a view with the rows' first
        columns copies whole runs, where a gather of every cell costs several times more.
        """
        views = self._views.get(width)
        if views is None:
            slide = np.lib.stride_tricks.sliding_window_view
            views = tuple(slide(factor, width) for factor in (
                self.tau_column, self.x_scale, self.inverse, self.side_grid,
                self.half_log_grid))
            self._views[width] = views
        return views

    def log_q_window(self, distances: np.ndarray, log_sigma: np.ndarray, first: np.ndarray,
                     width: int) -> np.ndarray:
        """
        Return (n, width) ``log_q`` of each row's distance on columns ``first`` (n,) on.

        The same bilinear lookup and tail as ``log_q_into``, on a window of the grid.
        """
        tau_view, x_view, inverse_view = self._windows(width)[:3]
        wt = tau_view[first]
        np.subtract(((log_sigma - self.log_tau0) / self.log_tau_step)[:, None], wt, out=wt)
        np.clip(wt, 0.0, self.tau_top, out=wt)
        it = np.trunc(wt)
        wt -= it
        wx = x_view[first]
        wx *= distances[:, None]
        beyond = wx > self.beyond
        np.minimum(wx, self.x_top, out=wx)
        ix = np.trunc(wx)
        wx -= ix
        it *= self.n_x
        it += ix
        cell = np.take(self.cells, it.astype(np.intp), axis=0)
        low = np.multiply(wx, cell[..., 1], out=ix)
        low += cell[..., 0]
        value = np.multiply(wx, cell[..., 3], out=wx)
        value += cell[..., 2]
        value -= low
        value *= wt
        value += low
        if beyond.any():
            inverse = inverse_view[first]
            a = np.maximum(distances[:, None] * inverse - 1.0, 1e-12)
            tau = np.maximum(np.exp(log_sigma)[:, None] * inverse, self.tau_floor)
            tail = -0.5 * np.log(a) - _LOG_2 - 0.5 * (a / tau) ** 2
            np.copyto(value, tail, where=beyond)
        return value

    def side_on_window(self, distances: np.ndarray, sigmas: np.ndarray, first: np.ndarray,
                       width: int) -> np.ndarray:
        """Return (n, width) ``log_side_on`` of each row on columns ``first`` (n,) on."""
        inverse = self._windows(width)[2][first]
        if (np.min(distances) <= 1e-12 * self.grid_top or np.min(sigmas) <= 1e-6 * self.grid_top
                or np.min(distances / (sigmas * sigmas)) * self.grid_bottom < 3.75):
            x = np.maximum(distances[:, None] * inverse, 1e-12)
            tau = np.maximum(sigmas[:, None] * inverse, 1e-6)
            return _log_rice(x, 1.0, tau)
        return self._side_on_cells(distances, sigmas, first, width, inverse)

    def _side_on_cells(self, distances: np.ndarray, sigmas: np.ndarray, first: np.ndarray,
                       width: int, inverse: np.ndarray) -> np.ndarray:
        """Return ``side_on_window``'s large-argument formula (``inverse``: the 1 / L)."""
        side_view, half_log_view = self._windows(width)[3:]
        ratio = np.subtract(distances[:, None], side_view[first])
        ratio *= (1.0 / sigmas)[:, None]
        u = np.multiply((3.75 * sigmas * sigmas / distances)[:, None], inverse, out=inverse)
        return self._side_on_poly(u, ratio, (0.5 * np.log(distances) - np.log(sigmas))[:, None],
                                  half_log_view[first])

    @staticmethod
    def _side_on_poly(u: np.ndarray, ratio: np.ndarray, shift: np.ndarray,
                      half_log_grid: np.ndarray) -> np.ndarray:
        """Return the side-on log density from ``u = 3.75 / z`` and ``(D - L) / sigma``."""
        poly = u * 0.00392377
        for coefficient in _I0E_LARGE:
            poly += coefficient
            poly *= u
        poly += 0.39894228
        value = np.log(poly, out=poly)
        ratio *= ratio
        ratio *= 0.5
        value -= ratio
        value += shift
        value += half_log_grid
        return value


_AROUND = np.array([-1, 0, 1])
_LOG_2 = math.log(2.0)
_I0E_LARGE = (-0.01647633, 0.02635537, -0.02057706, 0.00916281, -0.00157565, 0.00225319,
              0.01328592)
"""The large-argument coefficients of ``_log_i0e`` after the constant, highest first."""


def _logaddexp(first: np.ndarray, second) -> np.ndarray:
    """Return ``np.logaddexp(first, second)`` for finite values (the ufunc is slow)."""
    top = np.maximum(first, second)
    gap = np.abs(first - second)
    np.negative(gap, out=gap)
    np.exp(gap, out=gap)
    np.log1p(gap, out=gap)
    gap += top
    return gap


def log_q(x: np.ndarray, tau: np.ndarray, log_tau: Optional[np.ndarray] = None) -> np.ndarray:
    """Return ``log q(x, tau)`` (bilinear in the table; Gaussian tail beyond it)."""
    global _TABLE
    if _TABLE is None:
        _TABLE = _build_table()
    table, log_tau0, log_tau_step = _TABLE
    n_tau, n_x = table.shape
    if log_tau is None:
        log_tau = np.log(tau)
    ft = np.clip((log_tau - log_tau0) / log_tau_step, 0.0, n_tau - 1.000001)
    it = ft.astype(np.intp)
    wt = ft - it
    xc = np.clip(x, 0.0, TABLE_X_MAX)
    fx = np.minimum(xc / TABLE_X_STEP, n_x - 1.000001)
    ix = fx.astype(np.intp)
    wx = fx - ix
    value = ((1 - wt) * ((1 - wx) * table[it, ix] + wx * table[it, ix + 1])
             + wt * ((1 - wx) * table[it + 1, ix] + wx * table[it + 1, ix + 1]))
    beyond = x > TABLE_X_MAX
    if np.any(beyond):
        value[beyond] = _log_tail(x[beyond], np.maximum(tau[beyond], math.exp(log_tau0)))
    return value


class LengthEstimator:
    """Per-part log-likelihood of the length on a fixed log-spaced grid (constant memory)."""

    def __init__(self, num_parts: int, grid_min: float = 0.02, grid_max: float = 3.0,
                 grid_size: int = 768, outlier_rate: float = 0.02,
                 outlier_range: float = 4.0, window: int = 0,
                 window_after: float = 20.0, batch: int = 1) -> None:
        """
        Prepare an empty (flat) log-likelihood for each of ``num_parts`` parts.

        ``window``: grid columns either side of a part's peak that a frame updates once the
        part was seen ``window_after`` times (0: always the whole grid; see ``update``);
        ``batch``: such windowed frames are added ``batch`` frames at a time.
        """
        self.num_parts = num_parts
        self.window = int(window)
        self.window_after = float(window_after)
        self.batch = max(int(batch), 1)
        self._held: list = []  # windowed rows not added yet: (parts, distances, sigmas, share)
        self._centre: Optional[np.ndarray] = None  # the grid columns of the last estimates
        self.grid = np.geomspace(grid_min, grid_max, grid_size)
        self.log_grid = np.log(self.grid)
        self.log_step = float(self.log_grid[1] - self.log_grid[0])
        self.outlier_rate = float(outlier_rate)
        self.outlier_range = float(outlier_range)
        self.loglik = np.zeros((num_parts, grid_size))
        self.count = np.zeros(num_parts)
        self.moments = np.zeros((num_parts, 4))
        """Running sums per part: frames, distance, distance squared, noise variance."""
        self._frame_moments = np.ones((num_parts, 4))  # a frame's terms (1 frame each)
        # Built now (with the process's table, ~0.2 s once), not on the first frame: a node
        # builds its solver before it subscribes, so no frame waits for the table.
        self._rows: Optional[_Rows] = _Rows(self.grid)
        self._log_grid_list = self.log_grid.tolist()
        self._pooling: Optional[tuple] = None
        self._part_list = list(range(num_parts))
        self._part_range = np.arange(num_parts)
        self._total: Optional[tuple] = None  # flush's sums, see _total_buffer
        self._ones_log_grid = np.stack([np.ones_like(self.log_grid), self.log_grid])
        self._around_flat = (np.arange(num_parts) * grid_size)[:, None] + _AROUND
        self._frame: Optional[np.ndarray] = None
        # Log densities below this add nothing to the outlier floor: their exp, times the
        # largest 1 / L of the grid, is e^-80 of the floor, far under half its last bit, so
        # clamping them here leaves every sum the same, while exp of a number that underflows
        # to 0 or a subnormal costs ~20-30 x a normal one on this machine.
        scale = float(np.max(1.0 / self.grid)) * (1.0 - self.outlier_rate)
        floor = self.outlier_rate / self.outlier_range
        self._log_density_floor = (math.log(floor / scale) - 80.0
                                   if floor > 0.0 and scale > 0.0 else -math.inf)

    def _frame_buffer(self, n: int) -> np.ndarray:
        """Return a reusable (n, G) array for one frame's log-likelihood rows."""
        if self._frame is None or self._frame.shape[0] < n:
            self._frame = np.empty((max(n, self.num_parts), self.grid.size))
        return self._frame[:n]

    def reset(self, parts: Optional[np.ndarray] = None) -> None:
        """Forget the evidence of ``parts`` (all when None)."""
        self.flush()
        self._centre = None
        if parts is None:
            self.loglik[:] = 0.0
            self.count[:] = 0.0
            self.moments[:] = 0.0
        else:
            self.loglik[parts] = 0.0
            self.count[parts] = 0.0
            self.moments[parts] = 0.0

    def discount(self, parts: np.ndarray, factor) -> None:
        """Scale down the evidence of ``parts`` (a factor, or one per part) by ``factor``."""
        self.flush()
        factor = np.broadcast_to(np.asarray(factor, dtype=float), (len(parts),))
        self.loglik[parts] *= factor[:, None]
        self.count[parts] *= factor
        self.moments[parts] *= factor[:, None]

    def spread_share(self) -> np.ndarray:
        """
        Return (P,) the weight of the spread-out (isotropic) sine model for each part.

        A part that keeps nearly side-on (a spine, a neck seen by a level camera) shows
        distances that hardly vary beyond the noise; for it the sine is nearly always 1, and
        the isotropic model would push its length up by about a noise sigma. The weight is
        the part's noise-corrected coefficient of variation of the distance over the
        isotropic one (0.28), from running moments (constant memory).
        """
        moments = self.moments
        count = moments[:, 0]
        if count.min() >= 10.0:
            # The loop's operations on whole columns (when no part hits its special cases).
            mean = moments[:, 1] / count
            if mean.all() and np.isfinite(mean).all():
                variance = moments[:, 2] / count
                variance -= mean * mean
                variance -= moments[:, 3] / count
                np.maximum(variance, 0.0, out=variance)
                ratio = np.sqrt(variance, out=variance)
                ratio /= mean
                ratio /= ISOTROPIC_CV
                np.maximum(ratio, MIN_SPREAD, out=ratio)
                return np.fmin(ratio, 1.0, out=ratio)  # a NaN ratio counts as 1, as below
        return self._spread_share_loop()

    def _spread_share_loop(self) -> np.ndarray:
        """Return ``spread_share`` part by part (any counts and means)."""
        share = []
        for n, s1, s2, ss in self.moments.tolist():
            if n < 10.0:
                share.append(1.0)
                continue
            mean = s1 / n
            variance = max(s2 / n - mean * mean - ss / n, 0.0)
            ratio = math.sqrt(variance) / mean if mean != 0.0 else math.nan
            if not math.isfinite(ratio):
                ratio = 1.0 if math.isnan(ratio) else ratio
            share.append(min(max(ratio / ISOTROPIC_CV, MIN_SPREAD), 1.0))
        return np.array(share)

    def update(self, parts: np.ndarray, distances: np.ndarray, sigmas: np.ndarray,
               weights: Optional[np.ndarray] = None,
               settled: Optional[np.ndarray] = None) -> bool:
        """
        Add one frame's distance measurements of ``parts``; return whether ``loglik`` changed.

        With ``window`` set, a part seen ``window_after`` times or more gets the frame's exact
        log-likelihood only on the ``2 window + 1`` grid columns around its peak; the columns
        outside get the window's smallest value (so they stay at least as far below the peak
        as they were, and never become it: the peak's neighbourhood is all that is read).
        With ``batch`` > 1, only the rows of parts ``settled`` (P,) marks are windowed; they
        are held and added ``batch`` frames at a time (``flush``): their estimates lag by as
        much. Without batching a still-moving length is windowed too: its window (+-84 % at
        the default 128 columns) holds wherever its estimate moves from one frame to the next.
        """
        if len(parts) == 0:
            return False
        part_list = parts.tolist()
        every = part_list == self._part_list
        moments = self.moments
        if every:
            # Every part once, in order: the same sums without the gathers and scatters.
            frame = self._frame_moments
            frame[:, 1] = distances
            np.multiply(distances, distances, out=frame[:, 2])
            np.multiply(sigmas, sigmas, out=frame[:, 3])
            moments += frame
        else:
            moments[parts, 0] += 1.0
            moments[parts, 1] += distances
            moments[parts, 2] += distances * distances
            moments[parts, 3] += sigmas * sigmas
        if self._rows is None:
            self._rows = _Rows(self.grid)
        narrow = self._narrow(parts, every, part_list, weights, settled)
        if narrow is not None:
            if every:
                self.count += 1.0
            else:
                self.count[parts] += 1.0
            return self._update_windows(parts, every, distances, sigmas, narrow)
        share = self.spread_share()[parts]
        log_p = self._log_p(distances, sigmas, share)
        if weights is not None:
            log_p = log_p * weights[:, None]
            self.count[parts] += weights
        elif every:
            self.count += 1.0
        else:
            self.count[parts] += 1.0
        if every:
            self.loglik += log_p
        elif len(set(part_list)) == len(parts):
            self.loglik[parts] += log_p
        else:
            np.add.at(self.loglik, parts, log_p)
        return True

    def _narrow(self, parts: np.ndarray, every: bool, part_list: list,
                weights: Optional[np.ndarray],
                settled: Optional[np.ndarray]) -> Optional[np.ndarray]:
        """Return (n,) which rows are held for the windowed update, or None for none."""
        if (self.window <= 0 or weights is not None or self.outlier_rate <= 0.0
                or 2 * self.window + 1 >= self.grid.size):
            return None
        narrow = (self.count if every else self.count[parts]) >= self.window_after
        if settled is not None and self.batch > 1:
            narrow &= settled if every else settled[parts]
        if not narrow.any() or (not every and len(part_list) > 1
                                and len(set(part_list)) != len(part_list)):
            return None
        return narrow

    def _log_p(self, distances: np.ndarray, sigmas: np.ndarray,
               share: np.ndarray) -> np.ndarray:
        """Return (n, G) the frame's log-likelihood rows on the whole grid."""
        rows = self._rows
        log_p = rows.log_q_into(distances, np.log(sigmas), self._frame_buffer(len(distances)))
        mixed = np.flatnonzero(share < 1.0)
        if self.outlier_rate > 0.0:
            # The mixtures in probability space: with the outlier floor r / range added
            # nothing underflows to a log of zero, and exp + log are 4 passes where two
            # log-space mixtures take 16 (the same values to rounding).
            low = self._log_density_floor
            prob = np.exp(np.maximum(log_p, low, out=log_p), out=log_p)
            if mixed.size:
                # Mixture with a part seen side-on (sine 1): a Rice density around the length.
                w = share[mixed][:, None]
                side_on = rows.side_on_floored(distances[mixed], sigmas[mixed], low)
                side_on = np.exp(side_on, out=side_on)
                side_on *= 1.0 - np.minimum(w, 0.999999)
                side_on += w * prob[mixed]
                prob[mixed] = side_on
            prob *= rows.inverse * (1.0 - self.outlier_rate)
            prob += self.outlier_rate / self.outlier_range
            return np.log(prob, out=prob)
        if mixed.size:
            w = share[mixed][:, None]
            side_on = rows.log_side_on(distances[mixed], sigmas[mixed])
            log_p[mixed] = _logaddexp(np.log(w) + log_p[mixed],
                                      np.log1p(-np.minimum(w, 0.999999)) + side_on)
        log_p -= self.log_grid
        return log_p

    def _log_p_window(self, distances: np.ndarray, sigmas: np.ndarray, share: np.ndarray,
                      first: np.ndarray, width: int) -> np.ndarray:
        """Return (n, width) the frame's log-likelihood rows on grid columns ``first`` on."""
        rows = self._rows
        low = self._log_density_floor
        prob = rows.log_q_window(distances, np.log(sigmas), first, width)
        prob = np.exp(np.maximum(prob, low, out=prob), out=prob)
        mixed = np.flatnonzero(share < 1.0)
        if mixed.size:
            w = share[mixed][:, None]
            side_on = rows.side_on_window(distances[mixed], sigmas[mixed], first[mixed], width)
            side_on = np.exp(np.maximum(side_on, low, out=side_on), out=side_on)
            side_on *= 1.0 - np.minimum(w, 0.999999)
            side_on += w * prob[mixed]
            prob[mixed] = side_on
        prob *= rows._windows(width)[2][first]
        prob *= 1.0 - self.outlier_rate
        prob += self.outlier_rate / self.outlier_range
        return np.log(prob, out=prob)

    def _update_windows(self, parts: np.ndarray, every: bool, distances: np.ndarray,
                        sigmas: np.ndarray, narrow: np.ndarray) -> bool:
        """Add a frame: rows ``narrow`` held for windows, the others in full at once."""
        share = self.spread_share() if every else self.spread_share()[parts]
        if narrow.all():
            self._held.append((parts, distances, sigmas, share))
            wide = ()
        else:
            wide = np.flatnonzero(~narrow)
            self.loglik[parts[wide]] += self._log_p(distances[wide], sigmas[wide], share[wide])
            rows = np.flatnonzero(narrow)
            self._held.append((parts[rows], distances[rows], sigmas[rows], share[rows]))
        if len(self._held) >= self.batch:
            self.flush()
            return True
        return len(wide) > 0

    def flush(self) -> None:
        """Add the held windowed rows to ``loglik`` (each around its part's current peak)."""
        if not self._held:
            return
        held, self._held = self._held, []
        self.loglik += self._windowed_sum(*(np.concatenate(column) for column in zip(*held)))

    def _windowed_sum(self, parts: np.ndarray, distances: np.ndarray, sigmas: np.ndarray,
                      share: np.ndarray) -> np.ndarray:
        """Return (P, G) the held rows' log-likelihoods: exact in the windows, least outside."""
        size = self.grid.size
        width = 2 * self.window + 1
        # Around the estimates (symmetric pairs pooled, the length prior): where ``estimate``
        # reads; before any, around each part's own peak.
        centre = np.argmax(self.loglik, axis=1) if self._centre is None else self._centre
        centre = centre[parts]
        first = np.clip(centre - self.window, 0, size - width)
        log_p = self._log_p_window(distances, sigmas, share, first, width)
        least = np.min(log_p, axis=1)
        log_p -= least[:, None]
        num_parts = self.num_parts
        frames = len(parts) // num_parts
        if frames * num_parts == len(parts) and (
                parts.reshape(frames, num_parts) == self._part_range).all():
            # Every part in every frame, in order (the usual flush): the sums bincount would
            # form, in its order (frame by frame from 0), without its scatter of every cell.
            log_p = log_p.reshape(frames, num_parts, width)
            inside = np.add(0.0, log_p[0])
            floor = np.add(0.0, least[:num_parts])
            for frame in range(1, frames):
                inside += log_p[frame]
                floor += least[frame * num_parts:(frame + 1) * num_parts]
            total, windows = self._total_buffer(width)
            total.fill(0.0)
            windows[self._part_range, first[:num_parts]] = inside
            total += floor[:, None]
            return total
        columns = first[:, None] + np.arange(width)
        columns += (parts * size)[:, None]
        total = np.bincount(columns.ravel(), log_p.ravel(), num_parts * size)
        total = total.reshape(num_parts, size)
        total += np.bincount(parts, least, num_parts)[:, None]
        return total

    def _total_buffer(self, width: int) -> tuple[np.ndarray, np.ndarray]:
        """Return a reusable (P, G) array and its writable (P, G - width + 1, width) windows."""
        if self._total is None or self._total[1].shape[2] != width:
            total = np.zeros((self.num_parts, self.grid.size))
            self._total = (total, np.lib.stride_tricks.sliding_window_view(
                total, width, axis=1, writeable=True))
        return self._total

    def held_rows(self) -> np.ndarray:
        """Return (batch * P, 5) held rows (frame, part, distance, sigma, share), NaN padded."""
        out = np.full((self.batch * self.num_parts, 5), np.nan)
        row = 0
        for frame, (parts, distances, sigmas, share) in enumerate(self._held):
            count = len(parts)
            out[row:row + count] = np.stack([np.full(count, float(frame)), parts, distances,
                                             sigmas, share], axis=1)
            row += count
        return out

    def hold_rows(self, rows: np.ndarray) -> None:
        """Hold ``held_rows`` output again (a restart); rows of unknown parts are dropped."""
        self._held = []
        rows = rows[np.isfinite(rows).all(axis=1)]
        rows = rows[(rows[:, 1] >= 0) & (rows[:, 1] < self.num_parts) & (rows[:, 3] > 0)]
        for frame in sorted(set(rows[:, 0].tolist()))[:self.batch - 1]:
            pick = rows[rows[:, 0] == frame]
            self._held.append((pick[:, 1].astype(np.intp), pick[:, 2].copy(), pick[:, 3].copy(),
                               np.clip(pick[:, 4], MIN_SPREAD, 1.0)))

    def estimate(self, pairs: tuple[tuple[int, int], ...] = (),
                 pair_weight: float = 1.0, prior: Optional[np.ndarray] = None,
                 prior_sigma: float = 0.1,
                 prior_weight: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """
        Return (lengths, one-sigma uncertainty); symmetric ``pairs`` pool their evidence.

        ``prior``: (P,) typical lengths up to scale (NaN = none): a log-normal prior of width
        ``prior_sigma`` around them, scaled to fit the current estimates, weighing as
        ``1 + prior_weight * frames`` pseudo frames (data seen side-on still dominate it).
        Parts with no evidence get length 0 and uncertainty NaN.
        """
        total, count = self._pooled(pairs, pair_weight)
        if prior is not None:
            known = np.isfinite(prior) & (self.count > 0)
            if np.count_nonzero(known) >= 2:
                first = self._peak(total, count, lengths_only=True)
                ratio = np.log(first[known]) - np.log(prior[known])
                weight = self.count[known]
                order = np.argsort(ratio)
                cumulative = np.cumsum(weight[order])
                scale = ratio[order][np.searchsorted(cumulative, 0.5 * cumulative[-1])]
                centre = np.log(prior[known]) + scale
                strength = 1.0 + prior_weight * weight
                # ``log_grid - centre`` as the exact two-term product ``-centre * 1 + 1 *
                # log_grid`` (one rounding, as the broadcast), the row factor as a tile.
                pair = np.empty((centre.size, 2))
                pair[:, 0] = centre
                np.negative(pair[:, 0], out=pair[:, 0])
                pair[:, 1] = 1.0
                offset = np.matmul(pair, self._ones_log_grid)
                offset /= prior_sigma
                np.square(offset, out=offset)
                offset *= np.repeat(0.5 * strength, self.grid.size).reshape(offset.shape)
                if np.all(known):
                    total -= offset
                else:
                    total[known] -= offset
        return self._peak(total, count)

    def _pooled(self, pairs: tuple[tuple[int, int], ...],
                pair_weight: float) -> tuple[np.ndarray, np.ndarray]:
        """Return the log-likelihoods and frame counts with symmetric pairs pooled."""
        if not pairs:
            return self.loglik.copy(), self.count.copy()
        key = (tuple(pairs), float(pair_weight))
        if self._pooling is None or self._pooling[0] != key:
            # Pooling is linear: each part adds pair_weight times its partners' evidence.
            matrix = np.eye(self.num_parts)
            for a, b in pairs:
                matrix[a, b] += pair_weight
                matrix[b, a] += pair_weight
            self._pooling = (key, matrix)
        matrix = self._pooling[1]
        return matrix @ self.loglik, matrix @ self.count

    def _peak(self, total: np.ndarray, count: np.ndarray, lengths_only: bool = False):
        """
        Return (lengths, one-sigma uncertainty) at the maxima of the rows of ``total``.

        With ``lengths_only`` just the lengths (the same values).
        """
        size = self.grid.size
        top = size - 2
        peaks = [min(max(k, 1), top) for k in np.argmax(total, axis=1).tolist()]
        if not lengths_only and total.shape[0] == self.num_parts:
            self._centre = np.array(peaks)
        if total.shape[0] == self.num_parts:
            around = np.take(total, np.add(self._around_flat, np.array(peaks)[:, None]))
        else:
            around = total[np.arange(total.shape[0])[:, None], np.array(peaks)[:, None] + _AROUND]
        log_grid = self._log_grid_list
        step = self.log_step
        lengths = []
        uncertainty = []
        for k, (left, mid, right), n in zip(peaks, around.tolist(), count.tolist()):
            if n <= 0.0:
                lengths.append(0.0)
                uncertainty.append(math.nan)
                continue
            curvature = left - 2.0 * mid + right
            if curvature < -1e-12:
                shift = min(max(0.5 * (left - right) / curvature, -0.5), 0.5)
                if lengths_only:
                    lengths.append(math.exp(log_grid[k] + shift * step))
                    continue
                sigma_log = step / math.sqrt(-curvature)
            else:
                shift = 0.0
                sigma_log = math.inf
            length = math.exp(log_grid[k] + shift * step)
            lengths.append(length)
            # One sigma in log length from the curvature (per grid step squared).
            uncertainty.append(length * min(sigma_log, 10.0))
        if lengths_only:
            return np.array(lengths)
        return np.array(lengths), np.array(uncertainty)
