"""
The robust solver's live side tracking: which of its two reflections each part is on.

A part's end joint lies on its viewing ray at the distance ``L`` from the placed start joint:
the closest point of the ray plus or minus a depth offset (the two reflections).
``SideTracker.place`` decides the sides of one frame and places the joints, in two top-down
passes over the tree:

* Each part's signed depth offset is tracked by a constant-velocity Kalman filter fed the
  magnitude ``sqrt(L^2 - D^2)`` (the distance itself near side-on); the sign follows the
  prediction.
* Where the two reflections meet (a side-on episode) the side is held; on leaving it the part
  crossed if its distance reached its length (the peak of a least-squares parabola over the
  episode) and bounced otherwise. The exit, like a first sighting, opens a test between the
  two continuations for ``pending_time``: the body's cost of the single-part mirror is summed
  and the part switches once the other continuation wins by ``pending_margin``.
* Pass 1 places the tracks and every mirror hypothesis (``mirror_plan``), one tree level at a
  time in array operations, and scores them: a child missing its sphere, a part against the
  motion of its offset, the human joint limits, the pose prior and depth samples. ``_choose``
  adopts a hypothesis that wins within the frame against the motion, or over a window
  (``branch_memory`` seconds of evidence, margin ``branch_threshold``).
* Pass 2 updates the depth filters with the chosen signs and places the joints with the
  filtered offsets.

The per-part decisions and both filters run in plain floats (lists), the hypotheses batched.
"""

import math
from typing import Callable, List, Optional

from jointed_motion_ros.solvers.arrays import float_rows, nan_to_num
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.depth_evidence import depth_cost
from jointed_motion_ros.solvers.depth_prior import prior_variances, published_joints
from jointed_motion_ros.solvers.keypoint_filter import huber_weight
from jointed_motion_ros.solvers.mirror_plan import MirrorPlan
import numpy as np


class _Frame:
    """One frame's working lists: the predicted depth filters and the per-part decisions."""

    __slots__ = ('length', 'sigma_unc', 'sigma_track', 'x0', 'x1', 'c00', 'c01', 'c10', 'c11',
                 'live', 'pred_sign', 'hinted', 'near', 'armed', 'band', 'last_h', 'crossed',
                 'opened', 'sigma_d', 'active', 'start_depth', 'episodes')


class _Filters:
    """The parts' depth filters between frames: offset, rate, covariance, live, last offset."""

    __slots__ = ('x0', 'x1', 'c00', 'c01', 'c10', 'c11', 'live', 'last_h')

    def __init__(self, num_parts: int) -> None:
        """Return stopped filters at zero."""
        for name in ('x0', 'x1', 'c00', 'c01', 'c10', 'c11', 'last_h'):
            setattr(self, name, [0.0] * num_parts)
        self.live = [False] * num_parts

    @staticmethod
    def of(work: _Frame) -> '_Filters':
        """Return the filters a frame's working lists end with (the lists themselves)."""
        filters = _Filters.__new__(_Filters)
        filters.x0, filters.x1, filters.c00, filters.c01 = work.x0, work.x1, work.c00, work.c01
        filters.c10, filters.c11, filters.live = work.c10, work.c11, work.live
        filters.last_h = work.last_h
        return filters


def _list_view(attribute: str, dtype: type, doc: str, width: int = 0) -> property:
    """
    Return an array property over a plain-list attribute (the state reads and writes arrays).

    ``width`` > 0: the list holds rows of that many numbers, the array is (P, width).
    """
    def read(self) -> np.ndarray:
        values = np.array(getattr(self, attribute), dtype=dtype)
        return values.reshape(-1, width) if width else values

    def write(self, value: np.ndarray) -> None:
        values = np.asarray(value, dtype=dtype)
        setattr(self, attribute, (values.reshape(-1, width) if width else values).tolist())

    return property(read, write, doc=doc)


class SideTracker:
    """Per-part depth-offset filters, side-on episodes and the mirror hypotheses' choice."""

    # The open exit test (see _choose): how long it stays open (s), the evidence margin for
    # switching to the other continuation, the prior evidence for the side the peak test
    # chose (0: none, it proved hardly better than chance) and for a first sighting.
    pending_time = 1.0
    pending_margin = 0.3
    exit_prior = 0.0
    first_prior = 0.0
    exit_cap = 8.0
    reset_on_exit = True

    def __init__(self, plan: MirrorPlan, offset_accel: float, branch_memory: float,
                 branch_threshold: float, limits, pose_prior, exact: bool) -> None:
        """Track the sides of ``plan``'s skeleton; ``limits``/``pose_prior`` may be None."""
        self.plan = plan
        self.skeleton = plan.skeleton
        self.offset_accel = float(offset_accel)
        self.branch_memory = float(branch_memory)
        self.branch_threshold = float(branch_threshold)
        self.limits = limits
        self.pose_prior = pose_prior
        self.exact = bool(exact)
        self.depth_prior = True  # publish the offsets weighed by the prior (depth_prior)
        self.peak_rule_limit = 1.0
        self.near_rule = True
        num_parts = self.skeleton.num_parts
        # The depth filters as plain lists (pass 1 and 2 read and write floats); the arrays
        # delta (P, 2), delta_cov (P, 2, 2), live and last_h are views of them for the state.
        self._filters = _Filters(num_parts)
        self.evidence = np.zeros(len(plan.moves))
        self.crossed = [False] * num_parts  # plain lists: per-part flags only place reads
        self.armed = [True] * num_parts
        self.band = [0.0] * num_parts
        # The side-on episodes and the open exit tests as plain lists too (near, peak,
        # entry_sign, fit, episode_time, pending and pending_ev are arrays of them).
        self._clear_lists()

    def _clear_lists(self) -> None:
        """Close the side-on episodes and the exit tests (no part side-on, none open)."""
        num_parts = self.skeleton.num_parts
        self._near = [False] * num_parts
        self._peak = [0.0] * num_parts
        self._entry = [-1.0] * num_parts
        self._fit = [[0.0] * 9 for _ in range(num_parts)]
        self._times = [0.0] * num_parts
        self._pending = [0.0] * num_parts
        self._pending_ev = [0.0] * num_parts

    def reset(self) -> None:
        """Forget the tracks, the episodes, the evidence and the open tests."""
        num_parts = self.skeleton.num_parts
        self._filters = _Filters(num_parts)
        self.evidence[:] = 0.0
        self.armed = [True] * num_parts
        self.crossed = [False] * num_parts
        self._clear_lists()

    @property
    def delta(self) -> np.ndarray:
        """Return (P, 2) every part's signed depth offset (t units) and its rate."""
        return np.array([self._filters.x0, self._filters.x1]).T

    @delta.setter
    def delta(self, value: np.ndarray) -> None:
        self._filters.x0, self._filters.x1 = np.asarray(value, dtype=float).T.tolist()

    @property
    def delta_cov(self) -> np.ndarray:
        """Return (P, 2, 2) the depth filters' covariances."""
        f = self._filters
        return np.array([f.c00, f.c01, f.c10, f.c11]).T.reshape(-1, 2, 2)

    @delta_cov.setter
    def delta_cov(self, value: np.ndarray) -> None:
        f = self._filters
        f.c00, f.c01, f.c10, f.c11 = np.asarray(value, dtype=float).reshape(-1, 4).T.tolist()

    @property
    def live(self) -> np.ndarray:
        """Return (P,) bool: the parts whose depth filter runs."""
        return np.array(self._filters.live, dtype=bool)

    @live.setter
    def live(self, value: np.ndarray) -> None:
        self._filters.live = np.asarray(value, dtype=bool).tolist()

    @property
    def last_h(self) -> np.ndarray:
        """Return (P,) each part's last measured offset magnitude (t units)."""
        return np.array(self._filters.last_h)

    @last_h.setter
    def last_h(self, value: np.ndarray) -> None:
        self._filters.last_h = np.asarray(value, dtype=float).tolist()

    near = _list_view('_near', bool, 'Return (P,) bool: the parts in a side-on episode.')
    peak = _list_view('_peak', float, "Return (P,) the largest distance of each part's side-on "
                      'episode.')
    entry_sign = _list_view('_entry', float, "Return (P,) the side each part's side-on episode "
                            'holds.')
    fit = _list_view('_fit', float, "Return (P, 9) the side-on episodes' least-squares sums "
                     '(``_peak_of``).', width=9)
    episode_time = _list_view('_times', float, "Return (P,) how long (s) each part's side-on "
                              'episode has lasted.')
    pending = _list_view('_pending', float, "Return (P,) the time (s) each part's exit test "
                         'stays open (0: none open).')
    pending_ev = _list_view('_pending_ev', float, "Return (P,) the open exit tests' evidence "
                            'for the other continuation.')

    # ------------------------------------------------------------------------------ frame
    def place(self, obs: FrameObservation, origins: np.ndarray, directions: np.ndarray,
              raw_origins: np.ndarray, raw_directions: np.ndarray, usable: np.ndarray,
              valid: np.ndarray, weights: np.ndarray, noise: float, dt: float,
              hints: Optional[np.ndarray], lengths: np.ndarray, uncertainty: np.ndarray,
              uncertainty_stat: np.ndarray, unsettled: Callable[[], np.ndarray],
              start_shift: Optional[np.ndarray] = None):
        """
        Choose this frame's reflections and place the joints (two top-down passes).

        ``origins``/``directions`` are the filtered rays, ``raw_*`` the measured ones;
        ``unsettled()`` gives how far each length still moves (it weighs the evidence).
        ``start_shift`` (J, 2): where the raw distances' start joints are taken, from the
        filtered rays' (angular, at the reference depth), at their placed depths (default:
        on the filtered rays).
        Return (joints (J, 3), raw distances (P,) from the placed start joints, start depths
        (P,), parts below an adopted move whose length evidence is to be discounted or None,
        the joints to publish (J, 3): with ``depth_prior``, each part's offset weighed against
        the pose prior's spread (``depth_prior``), else the joints themselves).
        """
        skeleton = self.skeleton
        num_parts = skeleton.num_parts
        reference = _reference_point(obs.reference_depth, skeleton.reference,
                                     ((raw_origins, raw_directions, valid),
                                      (origins, directions, usable)))
        if reference is None:
            self._filters.live = [False] * num_parts
            unknown = np.full(num_parts, np.nan)
            nowhere = np.full((skeleton.num_joints, 3), np.nan)
            return nowhere, unknown, unknown.copy(), None, nowhere.copy()
        work = self._predict(lengths, uncertainty, uncertainty_stat, hints, dt)
        usable_l = usable.tolist()
        valid_l = valid.tolist()
        rays = self._rays(origins, directions, reference, lengths)
        t, dist_all, h_all, coef, const, scale = self._pass_one(work, rays, usable_l,
                                                                weights.tolist(), noise, dt)
        hyp, child_cost, motion_cost = self._costs(rays, t, dist_all, h_all, coef, const,
                                                   scale)
        raw_distances = self._raw_distances(work, hyp, raw_origins, raw_directions, valid_l,
                                            start_shift, float(obs.reference_depth))
        self.crossed = work.crossed
        self.band = work.band
        self.armed = work.armed
        near = work.near
        self._near = near
        if obs.joint_depths is not None:  # each joint's depth sample (depth_evidence)
            child_cost = child_cost + depth_cost(
                hyp[:, :, 2], obs.joint_depths, skeleton.joint_names, skeleton.reference)
        chosen, below = self._choose(hyp, motion_cost, child_cost, dt, hints, work.x0,
                                     work.x1, unsettled)
        signs = self._after_choice(work, chosen, near, hints, dt)
        origin_l, direction_l = origins.tolist(), directions.tolist()
        joints = self._pass_two(work, signs, origin_l, direction_l, reference, usable_l,
                                valid_l, dt)
        published = joints
        if self.depth_prior and self.pose_prior is not None and not self.exact:
            prior = prior_variances(self.pose_prior.depth_spread(hyp[chosen]), lengths)
            published = published_joints(self.plan.topdown_joints, joints, origin_l,
                                         direction_l, work.x0, signs, work.c00,
                                         prior.tolist())
        self._filters = _Filters.of(work)
        return joints, raw_distances, np.array(work.start_depth), below, published

    def _predict(self, lengths: np.ndarray, uncertainty: np.ndarray,
                 uncertainty_stat: np.ndarray, hints: Optional[np.ndarray],
                 dt: float) -> _Frame:
        """Return the frame's working lists with every live depth filter predicted."""
        num_parts = self.skeleton.num_parts
        work = _Frame()
        work.length = lengths.tolist()
        work.sigma_unc = nan_to_num(uncertainty, 0.0).tolist()
        work.sigma_track = (nan_to_num(uncertainty_stat, 0.0) + 0.003 * lengths).tolist()
        work.crossed = [False] * num_parts
        q = self.offset_accel ** 2 * 0.1
        q00, q01, q11 = q * (dt ** 3 / 3.0), q * (dt ** 2 / 2.0), q * dt
        filters = self._filters
        x0, x1, c00, c01 = list(filters.x0), list(filters.x1), list(filters.c00), list(filters.c01)
        c10, c11, live = list(filters.c10), list(filters.c11), list(filters.live)
        for part in range(num_parts):
            if live[part]:
                x0[part] = x0[part] + x1[part] * dt
                a00 = c00[part] + dt * c10[part]
                a01 = c01[part] + dt * c11[part]
                c00[part] = a00 + a01 * dt + q00
                c01[part] = a01 + q01
                c10[part] = c10[part] + c11[part] * dt + q01
                c11[part] = c11[part] + q11
        work.x0, work.x1, work.c00, work.c01, work.c10, work.c11 = x0, x1, c00, c01, c10, c11
        work.live = live
        pred_sign = [1.0 if value > 0.0 else -1.0 for value in x0]
        hinted = [False] * num_parts
        if hints is not None:
            for part, value in enumerate(hints.tolist()):
                if value != 0:
                    pred_sign[part] = value
                    hinted[part] = True
        work.pred_sign = pred_sign
        work.hinted = hinted
        work.near = list(self._near)
        work.armed = list(self.armed)
        work.band = list(self.band)
        work.last_h = list(filters.last_h)
        work.sigma_d = [0.0] * num_parts
        work.active = [False] * num_parts
        work.opened = [None] * num_parts
        work.start_depth = [math.nan] * num_parts
        work.episodes = (self._peak, self._entry, self._fit, self._times)
        return work

    def _rays(self, origins: np.ndarray, directions: np.ndarray, reference: np.ndarray,
              lengths: np.ndarray) -> tuple:
        """
        Return the frame's rays, every part's coefficients (7, P) and lengths, in level order.

        Every joint of every hypothesis lies on its (filtered) ray, p = o + t d (the
        reference joint: o = the reference point, d = 0), so pass 1 tracks only t. For a
        part with start s and end e: the end ray's parameter closest to the start is
        alpha + beta * t_s and the squared distance is A + t_s (B + C t_s). The table's rows:
        alpha, beta, A, B, C, |d|^2 of the end ray and L^2.
        """
        plan = self.plan
        ref = self.skeleton.reference
        ray_o = origins.copy()
        ray_d = directions.copy()
        ray_o[ref] = reference
        ray_d[ref] = 0.0
        origin_l, direction_l = ray_o.tolist(), ray_d.tolist()
        length_o = lengths[plan.order]
        table = np.empty((7, len(length_o)))
        table[:6] = float_rows([_distance_coefficients(origin_l[s], direction_l[s], origin_l[e],
                                                       direction_l[e])
                                for s, e in plan.order_joints], 6).T
        np.multiply(length_o, length_o, out=table[6])
        return ray_o, ray_d, table, length_o

    def _pass_one(self, work: _Frame, rays: tuple, usable_l: list, weight_l: list,
                  noise: float, dt: float) -> tuple:
        """
        Place the tracks and all hypotheses level by level; decide each part's side-on state.

        Return (t (H, J) ray parameters, distances and offset magnitudes (H, P) in level
        order, the motion cost's per-part slope and constant, the child cost's scale).
        """
        plan = self.plan
        ray_o, ray_d, table = rays[0], rays[1], rays[2]
        t, dist_all, h_all, coef, const, scale = self._buffers()
        origin_z = ray_o[:, 2].tolist()
        direction_z = ray_d[:, 2].tolist()
        dd_l = table[5].tolist()
        length_l, sigma_unc, sigma_track = work.length, work.sigma_unc, work.sigma_track
        live, hinted, near_l, predicted = work.live, work.hinted, work.near, work.x0
        sigma_d, active, opened, start_depth = (work.sigma_d, work.active, work.opened,
                                                work.start_depth)
        noise_root2 = noise * math.sqrt(2.0)
        peak_rule_limit = self.peak_rule_limit
        first_prior = self.first_prior
        c00 = work.c00
        for cols, level_starts, level_ends, level_parts, level_items in plan.walk(usable_l):
            t_s = t[:, level_starts]
            alpha, beta, coef_a, coef_b, coef_c, dd, length_sq = table[:, cols]
            t_c = alpha + beta * t_s
            dist_sq = coef_a + t_s * (coef_b + coef_c * t_s)
            np.maximum(dist_sq, 0.0, out=dist_sq)
            dist = np.sqrt(dist_sq)
            h = np.sqrt(np.maximum(length_sq - dist_sq, 0.0) / dd)
            dist_all[:, cols] = dist
            h_all[:, cols] = h
            for (part, start, end, column), dist_0, h_0, t_0 in zip(
                    level_items, dist[0].tolist(), h[0].tolist(), t_s[0].tolist()):
                length_p = length_l[part]
                depth = origin_z[start] + t_0 * direction_z[start]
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
                    # the side: see _side_on.
                    band = 2.0 * math.sqrt(length_p * (sd + sigma_track[part]) / dd_p)
                    work.band[part] = band
                    near = h_0 < band
                    noisy = peak_rule_limit < band / length_p
                    if noisy or near or near_l[part]:
                        exit_cost = self._side_on(work, part, band, near, noisy, h_0, dist_0,
                                                  depth, dt)
                if exit_cost is not None:
                    const[column] = exit_cost
                elif live_p and not hinted[part]:
                    var = offset_variance(dist_0, length_p, sd, sigma_unc[part], h_0, dd_p)
                    s_var = c00[part] + var
                    coef[column] = 2.0 * abs(predicted[part]) / s_var
            pred_sign = work.pred_sign
            sign = plan.flip_order[:, cols] * np.array([pred_sign[p] for p in level_parts])
            t[:, level_ends] = t_c + sign * h
        return t, dist_all, h_all, coef, const, scale

    def _buffers(self) -> tuple:
        """Return pass 1's buffers: t (H, J), distances and offsets (H, P), three lists."""
        rows = self.plan.flip_signs.shape[0]
        order_len = len(self.plan.order)
        dist_all = np.zeros((rows, order_len))
        h_all = np.zeros((rows, order_len))
        t = np.empty((rows, self.skeleton.num_joints))
        t.fill(np.nan)
        t[:, self.skeleton.reference] = 0.0
        return t, dist_all, h_all, [0.0] * order_len, [0.0] * order_len, [0.0] * order_len

    def _side_on(self, work: _Frame, part: int, band: float, near: bool, noisy: bool,
                 h_0: float, dist_0: float, depth: float, dt: float) -> Optional[float]:
        """
        Hold the side through a side-on episode; on leaving it run the peak test.

        Through such an episode the sign is held; on leaving it, the part crossed if the
        distance reached the length (D = L only when side-on), and bounced if it turned back
        short of it. Return the exit test's price of the other choice, else None.
        """
        near_l = work.near
        pred_sign = work.pred_sign
        if noisy:
            # Noisy: the peak says little; the motion decides (old rule).
            x_pred, rate = work.x0[part], work.x1[part]
            near_l[part] = False
            armed = work.armed
            if abs(x_pred) > band and h_0 > band:
                armed[part] = True
            elif (armed[part] and abs(x_pred) < band and x_pred * rate < 0.0
                    and h_0 >= work.last_h[part]):
                pred_sign[part] = -pred_sign[part]
                work.crossed[part] = True
                armed[part] = False
                work.opened[part] = self.exit_prior
        elif near:
            peaks, entry, fits, times = work.episodes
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
            pred_sign[part] = float(work.episodes[1][part])
        if near_l[part] and not near:
            near_l[part] = False
            return self._exit_test(work, part, depth)
        return None

    def _exit_test(self, work: _Frame, part: int, depth: float) -> float:
        """Decide a part leaving its side-on episode (crossed or bounced); return its price."""
        peaks, entry, fits, times = work.episodes
        length_p = work.length[part]
        sigma_track = work.sigma_track[part]
        c00 = work.c00
        peak, spread = _peak_of(fits[part], peaks[part], times[part])
        reach = length_p - peak
        # The start joint's depth error scales the distance (perspective).
        depth_var = sum(max(c00[a], 0.0) for a in self.plan.ancestors[part])
        start_error = peak * math.sqrt(depth_var) / max(depth, 0.1)
        sigma_reach = math.sqrt(spread ** 2 + sigma_track ** 2 + start_error ** 2)
        if reach < 2.0 * sigma_reach:
            work.pred_sign[part] = -float(entry[part])
        work.crossed[part] = True
        # How sure the peak test is: the price of the other choice this frame, so the body
        # can still overrule a close call.
        exit_cost = min(0.5 * ((reach - 2.0 * sigma_reach) / max(sigma_reach, 1e-9)) ** 2,
                        8.0)
        work.opened[part] = min(exit_cost, self.exit_prior)
        return min(exit_cost, self.exit_cap)

    def _costs(self, rays: tuple, t: np.ndarray, dist_all: np.ndarray, h_all: np.ndarray,
               coef: list, const: list, scale: list) -> tuple:
        """
        Return every hypothesis's joints (H, J, 3), child cost and motion cost (H,).

        A child missing its sphere costs, and so does a part against the motion of its depth
        offset (or the exit test's price).
        """
        ray_o, ray_d = rays[0], rays[1]
        length_o = rays[-1]
        miss = np.maximum(dist_all - length_o, 0.0) * np.array(scale)
        child_cost = 0.5 * np.add.reduce(np.minimum(miss * miss, 9.0), axis=1)
        with np.errstate(invalid='ignore'):  # hostile input (inf x 0) makes a row NaN,
            # which _choose never adopts (a NaN compares false), so no warning is printed
            motion_cost = np.add.reduce(
                self.plan.flipped_order * (np.array(const) + np.array(coef) * h_all), axis=1)
        # Laid out joint-major in memory (J, H, 3): the prior and the limits gather joints.
        by_joint = np.multiply(t.T[:, :, None], ray_d[:, None, :],
                               out=np.empty((t.shape[1], t.shape[0], 3)))
        by_joint += ray_o[:, None, :]
        hyp = by_joint.transpose(1, 0, 2)
        return hyp, child_cost, motion_cost

    def _raw_distances(self, work: _Frame, hyp: np.ndarray, raw_origins: np.ndarray,
                       raw_directions: np.ndarray, valid_l: list,
                       start_shift: Optional[np.ndarray], z_ref: float) -> np.ndarray:
        """
        Return (P,) the raw rays' distances from the placed start joints (NaN: none).

        ``start_shift`` (J, 2), if given, moves each start joint by its ray's angular shift
        at the same depth: ``shift_rays`` turns a perspective ray by the shift (a point moves
        by it times its ray parameter) and translates a parallel one by it times the
        reference depth. The reference point, and a start without a finite shift, stay.
        """
        active = work.active
        ref = self.skeleton.reference
        placed = hyp[0].tolist()
        origin_l, direction_l = raw_origins.tolist(), raw_directions.tolist()
        shift_l = start_shift.tolist() if start_shift is not None else None
        raw_distances = [math.nan] * self.skeleton.num_parts
        for part, start, end in self.plan.part_joints:
            if not (active[part] and valid_l[end] and valid_l[start]):
                continue
            s0, s1, s2 = placed[start]
            if shift_l is not None and start != ref:
                s0, s1 = _shifted_start(s0, s1, s2, origin_l[start], direction_l[start],
                                        shift_l[start], z_ref)
            o0, o1, o2 = origin_l[end]
            d0, d1, d2 = direction_l[end]
            e0, e1, e2 = s0 - o0, s1 - o1, s2 - o2
            # Dot products summed in the order 0, 2, 1, as numpy's einsum did here before.
            t_c = _ratio(e0 * d0 + e2 * d2 + e1 * d1, d0 * d0 + d2 * d2 + d1 * d1)
            g0, g1, g2 = o0 + t_c * d0 - s0, o1 + t_c * d1 - s1, o2 + t_c * d2 - s2
            raw_distances[part] = math.sqrt(g0 * g0 + g2 * g2 + g1 * g1)
        return np.array(raw_distances)

    def _choose(self, hyp: np.ndarray, motion_cost: np.ndarray, child_cost: np.ndarray,
                dt: float, hints: Optional[np.ndarray], offset: list, rate: list,
                unsettled: Callable[[], np.ndarray]) -> tuple:
        """
        Return the hypothesis row to use this frame and the parts to discount, or None.

        Adopts mirrored tracks when due. ``offset`` and ``rate`` are the depth filters'
        (predicted) states as lists of floats; adopting a mirrored track mirrors them (times
        -1, as the arrays were); the parts below an adopted move forget half their length
        evidence (the caller's length estimator).
        """
        plan = self.plan
        body = child_cost  # (the caller's own array, not used after)
        if self.limits is not None:
            body = child_cost + self.limits.cost(hyp)
        if self.pose_prior is not None:
            body = body + self.pose_prior.cost(hyp)
        decay = math.exp(-dt / max(self.branch_memory, 1e-3))
        self.evidence *= decay
        if hints is not None and (hints != 0).all():
            return 0, None
        if self.pending_time > 0.0:
            part = self._open_test(body, hints)
            if part is not None:
                offset[part] *= -1.0
                rate[part] *= -1.0
                self.evidence[plan.moves_of_part[part]] = 0.0
                return plan.single_row_l[part], None
        total = body + motion_cost
        best = int(total.argmin())
        if best != 0 and total[best] < total[0] - 1.0:
            # Decided within the frame: the motion allows it and the body prefers it.
            return best, None
        part_maturity = np.maximum(1.0 - unsettled(), 0.3)
        maturity = np.minimum.reduce(np.where(plan.move_matrix, part_maturity, np.inf), axis=1)
        self.evidence += maturity * (body[1:] - body[0])
        first = int(self.evidence.argmin())
        if self.evidence[first] >= -self.branch_threshold:
            return 0, None
        move = plan.moves[first]
        for part in move.tolist():
            offset[part] *= -1.0
            rate[part] *= -1.0
        self.evidence[:] = 0.0
        below = sorted(set().union(*(self.skeleton.below[p] for p in move)) - set(move))
        return first + 1, (np.array(below, dtype=np.intp) if below else None)

    def _open_test(self, body: np.ndarray, hints: Optional[np.ndarray]) -> Optional[int]:
        """
        Add the body's evidence to the open exit tests; return the part to switch, or None.

        The part whose test ``body`` favours most switches once past ``pending_margin`` (its
        evidence turned over for the continuation it takes); a NaN holds every test (as the
        arrays' argmin picked the first NaN, which never passes).
        """
        pending_ev = self._pending_ev
        hint_l = hints.tolist() if hints is not None else None
        open_parts = [part for part, left in enumerate(self._pending)
                      if left > 0.0 and (hint_l is None or hint_l[part] == 0)]
        if not open_parts:
            return None
        body_l = body.tolist()
        single_row = self.plan.single_row_l
        base = body_l[0]
        for part in open_parts:
            pending_ev[part] += body_l[single_row[part]] - base
        worst = open_parts[0]
        least = pending_ev[worst]
        for part in open_parts[1:]:
            if least != least:
                break
            value = pending_ev[part]
            if value < least or value != value:
                worst, least = part, value
        if not least < -self.pending_margin:
            return None
        pending_ev[worst] = -least
        return worst

    def _after_choice(self, work: _Frame, chosen: int, near: np.ndarray,
                      hints: Optional[np.ndarray], dt: float) -> list:
        """Open the exit tests, keep the episodes' sides; return the chosen signs (list)."""
        if self.pending_time > 0.0:
            # An exit from a side-on episode (or a first sighting) opens a test between the
            # two continuations: the body decides over the next frames (see _choose).
            # (max(left - dt, 0) as np.maximum: a NaN stays NaN; a new episode closes it)
            pending = [0.0 if near_p else (0.0 if 0.0 > left - dt else left - dt)
                       for left, near_p in zip(self._pending, near)]
            self._pending = pending
            opened, hinted = work.opened, work.hinted
            for part in range(self.skeleton.num_parts):
                if opened[part] is not None and not hinted[part]:
                    pending[part] = self.pending_time
                    self._pending_ev[part] = opened[part]
                    if self.reset_on_exit:
                        self.evidence[self.plan.moves_of_part[part]] = 0.0
        # Flips and signs are +-1: their products are exact, the same as the arrays'.
        signs = [flip * sign for flip, sign in zip(self.plan.flip_signs_l[chosen],
                                                   work.pred_sign)]
        # A side-on episode keeps the side the body chose for it; a hint ends it.
        entry = self._entry
        for part, near_p in enumerate(near):
            if near_p:
                entry[part] = signs[part]
        if hints is not None:
            for part, value in enumerate(hints.tolist()):
                if value != 0:
                    near[part] = False
        return signs

    def _pass_two(self, work: _Frame, signs: list, origin_l: list, direction_l: list,
                  reference: np.ndarray, usable_l: list, valid_l: list,
                  dt: float) -> np.ndarray:
        """
        Update the depth filters with the chosen signs; place the joints with their estimates.

        A filter restarts on a first sighting or a crossing, is fed the distance itself near
        side-on (``_tangent_update``) and the offset's magnitude elsewhere.
        """
        x0, x1, c00, c01, c10, c11 = work.x0, work.x1, work.c00, work.c01, work.c10, work.c11
        live, last_h, length_l, active = work.live, work.last_h, work.length, work.active
        crossed, band_l, sigma_track, sigma_d = (work.crossed, work.band, work.sigma_track,
                                                 work.sigma_d)
        joints = [None] * self.skeleton.num_joints
        joints[self.skeleton.reference] = reference.tolist()
        exact, near_rule, step = self.exact, self.near_rule, max(dt, 1e-6)
        for part, start, end in self.plan.topdown_joints:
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
            if length <= 0.0:  # nothing learnt yet: the closest point
                live[part] = False
                x0[part] = x1[part] = 0.0
                t_e = t_c + 0.0
                joints[end] = [o0 + t_e * d0, o1 + t_e * d1, o2 + t_e * d2]
                continue
            sign = signs[part]
            measured = valid_l[end] and valid_l[start]
            sigma_length = sigma_track[part]
            sigma = sigma_d[part]
            limit = length / math.sqrt(dd)
            var = offset_variance(distance, length, sigma, sigma_length, magnitude, dd)
            if not live[part]:
                a = _start_filter(work, part, sign * magnitude, var, length)
            else:
                a, b = x0[part], x1[part]
                if measured and crossed[part]:
                    # Leaving a side-on episode: restart on the decided side, moving away.
                    a, b = sign * magnitude, (sign * abs(b) if near_rule else b)
                    c00[part] = max(c00[part], var)
                elif measured and not exact and magnitude < 0.5 * band_l[part]:
                    a, b = _tangent_update(work, part, a, b, sign, distance, length, sigma,
                                           sigma_length, dd)
                elif measured and exact:
                    b = (sign * magnitude - a) / step
                    a = sign * magnitude
                elif measured:
                    innovation = sign * magnitude - a
                    p00, p01, p10, p11 = c00[part], c01[part], c10[part], c11[part]
                    # Huber, as the keypoints': a heavy-tailed error that got past the
                    # keypoint filter moves the offset little (its variance inflated).
                    s_var = p00 + var / huber_weight(innovation * innovation / (p00 + var))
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
        nan3 = [math.nan] * 3
        return float_rows([nan3 if j is None else j for j in joints], 3)


def _start_filter(work: _Frame, part: int, offset: float, var: float, length: float) -> float:
    """Start a part's depth filter at ``offset`` (a first sighting); return the offset."""
    work.x0[part] = offset
    work.x1[part] = 0.0
    work.c00[part] = var + (0.1 * length) ** 2
    work.c01[part] = 0.0
    work.c10[part] = 0.0
    work.c11[part] = (2.0 * length) ** 2
    work.live[part] = True
    return offset


def _tangent_update(work: _Frame, part: int, a: float, b: float, sign: float,
                    distance: float, length: float, sigma: float, sigma_length: float,
                    dd: float) -> tuple[float, float]:
    """
    Update a depth filter near side-on from the distance itself; return (offset, rate).

    At the tangency the offset says nothing about the side, and sqrt(L^2 - D^2) is biased:
    use the distance (extended Kalman, D = sqrt(L^2 - x^2 |d|^2)). The covariance is updated
    in ``work``'s lists.
    """
    c00, c01, c10, c11 = work.c00, work.c01, work.c10, work.c11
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
    return a, b


def _distance_coefficients(o_s: list, d_s: list, o: list, d: list) -> tuple:
    """
    Return (alpha, beta, A, B, C, d.d) of a part whose start is on ray o_s + t d_s.

    The end ray o + t d's point closest to the start at t_s is at alpha + beta t_s, and the
    squared distance is A + t_s (B + C t_s). The dot products sum the components in the
    order 0, 2, 1, as numpy's einsum did here before (the same bits).
    """
    o0, o1, o2 = o
    d0, d1, d2 = d
    s0, s1, s2 = d_s
    dd = d0 * d0 + d2 * d2 + d1 * d1
    e0, e1, e2 = o_s[0] - o0, o_s[1] - o1, o_s[2] - o2
    alpha = _ratio(e0 * d0 + e2 * d2 + e1 * d1, dd)
    beta = _ratio(s0 * d0 + s2 * d2 + s1 * d1, dd)
    g0, g1, g2 = -e0 + alpha * d0, -e1 + alpha * d1, -e2 + alpha * d2
    h0, h1, h2 = beta * d0 - s0, beta * d1 - s1, beta * d2 - s2
    return (alpha, beta, g0 * g0 + g2 * g2 + g1 * g1, 2.0 * (g0 * h0 + g2 * h2 + g1 * h1),
            h0 * h0 + h2 * h2 + h1 * h1, dd)


def _ratio(numerator: float, denominator: float) -> float:
    """Return numerator / denominator as numpy divides (inf or NaN by zero, no error)."""
    if denominator:
        return numerator / denominator
    with np.errstate(divide='ignore', invalid='ignore'):
        return float(np.float64(numerator) / np.float64(denominator))


def _shifted_start(s0: float, s1: float, s2: float, origin: list, direction: list,
                   shift: list, z_ref: float) -> tuple:
    """Return the start joint's (x, y) moved by its ray's angular ``shift`` (see above)."""
    if direction[0] == 0.0 and direction[1] == 0.0:
        scale = z_ref  # a parallel ray: translated by the shift times the reference depth
    else:
        scale = _ratio(s2 - origin[2], direction[2])
    x, y = s0 + scale * shift[0], s1 + scale * shift[1]
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(s2):
        return x, y
    return s0, s1


def _reference_point(reference_depth: float, ref: int, candidates: tuple):
    """Return the reference joint on the first usable of the candidate rays, or None."""
    for ray_o, ray_d, ok in candidates:
        if ok[ref]:
            o, d = ray_o[ref], ray_d[ref]
            return o + (reference_depth - o[2]) / d[2] * d
    return None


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


def offset_variance(distance: float, length: float, sigma_d: float, sigma_length: float,
                    magnitude: float, dd: float) -> float:
    """
    Return the variance of a measured depth offset ``sqrt(L^2 - D^2)`` (t units).

    Floats or arrays: ``distance`` D from the start joint, ``sigma_d`` its noise,
    ``sigma_length`` the length's, ``magnitude`` the offset, ``dd`` the direction's |d|^2.
    """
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
    t2, t3, t4 = t * t, t ** 3, t ** 4
    t_d, t2_d, d2 = t * distance, t2 * distance, distance * distance
    # The terms' sum as sum() takes it (left to right from 0): NaN or inf if one is.
    if not math.isfinite(1.0 + t + t2 + t3 + t4 + distance + t_d + t2_d + d2):
        return fit
    n, s1, s2, s3, s4, sd, s1d, s2d, sdd = fit
    return [n + 1.0, s1 + t, s2 + t2, s3 + t3, s4 + t4, sd + distance, s1d + t_d, s2d + t2_d,
            sdd + d2]
