"""
The robust solver's keypoint filter, with the detector realism: label swaps, heavy tails.

``KeypointTracker`` runs a constant-velocity Kalman filter per joint on the keypoints' rays
at the reference depth (angular units): single-frame jumps are gated out, a missing joint
coasts, the noise level is estimated online from third differences; ``shift_rays`` turns the
filtered positions back into rays.

A 2D detector swaps the labels of left and right joints for a few frames (one joint pair, a
limb, or the whole body). ``LabelSwaps`` compares, per left/right pair, how well the labels
given and the labels exchanged fit the filter's predictions (a Student-t cost of the
innovations, so one gross error does not decide it) and undoes a swap for the frame when the
exchange fits better by a margin, for a pair alone or for a limb or the body as a whole (the
summed evidence, for the pairs that lean that way on their own too). A pair's
swap is undone for at most ``max_frames`` frames in a row: longer, the filter itself is
taken to be on the wrong track and the labels are believed again (its gate restarts it).
Pairs whose evidence is close to the margin are reported as suspect so that no length
learns from them.

``huber_weight`` is the measurement update's robust weight (Huber in the innovation's
Mahalanobis distance): 1 inside ``HUBER_K`` sigmas, so ordinary noise is filtered exactly as
before, falling as 1 / distance beyond, so a heavy-tailed error moves the track little.

Plain Python + numpy; constant memory (one counter per pair); the state is plain lists.
"""

import math
from typing import List, Optional, Sequence, Tuple

from jointed_motion_ros.solvers.accel_bank import AccelBank
from jointed_motion_ros.solvers.arrays import float_rows
import numpy as np

HUBER_K = 3.0
"""Innovations beyond this many sigmas (2D Mahalanobis) are down-weighted (Huber)."""
HUBER_K2 = HUBER_K * HUBER_K
GATE = 6.0
"""Keypoint innovations beyond this many sigmas are taken for detector errors (once)."""
LEAN = 1.0
"""A pair swaps with its limb or body when it prefers the exchange by this much (nats)."""
LIMB_WORDS = {'arm': ('shoulder', 'elbow', 'wrist'),
              'leg': ('hip', 'knee', 'ankle', 'toe', 'heel'),
              'face': ('eye', 'ear')}


def mirror_pairs(joint_names: Sequence[str]) -> List[Tuple[int, int]]:
    """Return (left, right) joint index pairs by name: ``l_x``/``r_x`` or ``LX``/``RX``."""
    index = {name: i for i, name in enumerate(joint_names)}
    pairs = []
    for name, i in index.items():
        for left, right in (('l_', 'r_'), ('L', 'R')):
            rest = name[len(left):]
            if name.startswith(left) and rest and (left == 'l_' or rest[:1].isupper()):
                other = index.get(right + rest)
                if other is not None:
                    pairs.append((i, other))
    return sorted(pairs)


def limb_of(name: str) -> Optional[str]:
    """Return the limb ('arm', 'leg', 'face') a joint name belongs to, or None."""
    lower = name.lower()
    for limb, words in LIMB_WORDS.items():
        if any(word in lower for word in words):
            return limb
    return None


def huber_weight(chi2: float) -> float:
    """Return the robust weight of a 2D innovation with squared Mahalanobis length chi2."""
    if chi2 <= HUBER_K * HUBER_K:
        return 1.0
    return HUBER_K / math.sqrt(chi2)


class LabelSwaps:
    """Detect and undo left/right label swaps against the keypoint filter's predictions."""

    def __init__(self, joint_names: Sequence[str], margin: float = 8.0, max_frames: int = 10,
                 dof: float = 3.0, min_age: int = 3) -> None:
        """
        Pair the joints by name and group the pairs into limbs and the body.

        margin: evidence (nats) the exchanged labels must win by; max_frames: longest run
        of frames a pair's swap is undone; dof: Student-t degrees of freedom of the cost;
        min_age: frames both joints' filters must have tracked since a restart.
        """
        pairs = mirror_pairs(joint_names)
        self.left = np.array([a for a, _ in pairs], dtype=np.intp)
        self.right = np.array([b for _, b in pairs], dtype=np.intp)
        limbs: dict = {}
        for k, (a, _) in enumerate(pairs):
            limb = limb_of(joint_names[a])
            if limb is not None:
                limbs.setdefault(limb, []).append(k)
        groups = [np.array(v, dtype=np.intp) for _, v in sorted(limbs.items()) if len(v) > 1]
        if len(pairs) > 1:
            groups.append(np.arange(len(pairs)))
        self.groups = groups
        self.margin = float(margin)
        self.max_frames = int(max_frames)
        self.dof = float(dof)
        self.min_age = int(min_age)
        self.run = np.zeros(len(pairs), dtype=np.intp)
        self.count = 0
        self._left_list = self.left.tolist()
        self._right_list = self.right.tolist()
        self._group_lists = [group.tolist() for group in groups]
        self.enabled = len(pairs) > 0

    def reset(self) -> None:
        """Forget the runs (tracking restarts); the count stays."""
        self.run[:] = 0

    def _cost(self, chi2: np.ndarray) -> np.ndarray:
        """Return the Student-t negative log-likelihood (nats, up to a constant) of 2D chi2."""
        return 0.5 * (self.dof + 2.0) * np.log1p(chi2 / self.dof)

    def gains(self, raw_m: np.ndarray, valid: np.ndarray, predicted: np.ndarray,
              variance: np.ndarray, usable: np.ndarray) -> np.ndarray:
        """Return per pair how much better the exchanged labels fit (nats; 0 = unknown)."""
        a, b = self.left, self.right
        xa, xb, pa, pb = raw_m[a], raw_m[b], predicted[a], predicted[b]
        va, vb = variance[a], variance[b]
        with np.errstate(invalid='ignore'):
            given = (self._cost(np.sum((xa - pa) ** 2, 1) / va)
                     + self._cost(np.sum((xb - pb) ** 2, 1) / vb))
            swapped = (self._cost(np.sum((xb - pa) ** 2, 1) / va)
                       + self._cost(np.sum((xa - pb) ** 2, 1) / vb))
            gain = given - swapped
        known = valid[a] & valid[b] & usable[a] & usable[b] & np.isfinite(gain)
        return np.where(known, gain, 0.0)

    def decide(self, gain: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return (swap, suspect) per pair from the gains; update the runs."""
        margin = self.margin
        swap = gain > margin
        for group in self.groups:
            g = gain[group]
            if g.sum() > margin:
                # The group's evidence swaps its pairs that lean the same way; a pair with
                # no evidence (its two joints coincide on the image) keeps its labels, as
                # exchanging them would pull its filters apart for nothing.
                swap[group] |= g > LEAN
        swap &= self.run < self.max_frames
        self.run = np.where(swap, self.run + 1, 0)
        suspect = ~swap & (gain > 0.5 * margin)
        return swap, suspect

    def permutation(self, raw_m: np.ndarray, valid: np.ndarray, predicted: np.ndarray,
                    variance: np.ndarray, usable: np.ndarray
                    ) -> Tuple[Optional[np.ndarray], np.ndarray]:
        """
        Return (joint permutation undoing this frame's swaps or None, suspect joints mask).

        ``predicted`` (J, 2) and ``variance`` (J,) are the filter's predictions and
        innovation variances (angular units), ``usable`` the joints whose filters may judge.
        The same decisions as ``decide(gains(...))``, in plain floats (a handful of pairs).
        """
        if not self.enabled:
            return None, np.zeros(valid.shape[0], dtype=bool)
        gain = self._gain_list(raw_m.tolist(), (valid & usable).tolist(), predicted.tolist(),
                               variance.tolist())
        return self.decided(gain, valid.shape[0])

    def decided(self, gain: list, num_joints: int) -> Tuple[Optional[np.ndarray], np.ndarray]:
        """Return ``permutation``'s (order or None, suspect joints) of the pairs' gains."""
        suspect_joints = np.zeros(num_joints, dtype=bool)
        margin = self.margin
        swap = [value > margin for value in gain]
        for group in self._group_lists:
            if sum(gain[k] for k in group) > margin:
                for k in group:
                    swap[k] = swap[k] or gain[k] > LEAN
        runs = self.run.tolist()
        limit = self.max_frames
        swap = [flag and run < limit for flag, run in zip(swap, runs)]
        if any(swap) or any(runs):  # else the runs stay all 0
            self.run = np.array([run + 1 if flag else 0 for flag, run in zip(swap, runs)],
                                dtype=np.intp)
        left, right = self._left_list, self._right_list
        for k, (flag, value) in enumerate(zip(swap, gain)):
            if not flag and value > 0.5 * margin:
                suspect_joints[left[k]] = suspect_joints[right[k]] = True
        if not any(swap):
            return None, suspect_joints
        order = np.arange(num_joints)
        for k, flag in enumerate(swap):
            if flag:
                order[left[k]], order[right[k]] = right[k], left[k]
        self.count += 1
        return order, suspect_joints

    def _gain_list(self, raw: list, judged: list, predicted: list, variance: list) -> list:
        """Return ``gains`` as a list of floats (0 where a joint cannot judge or not finite)."""
        half_dof = 0.5 * (self.dof + 2.0)
        dof = self.dof
        out = []
        for a, b in zip(self._left_list, self._right_list):
            if not (judged[a] and judged[b]):
                out.append(0.0)
                continue
            (xa0, xa1), (xb0, xb1) = raw[a], raw[b]
            (pa0, pa1), (pb0, pb1) = predicted[a], predicted[b]
            va, vb = variance[a], variance[b]
            try:
                given = (half_dof * math.log1p(((xa0 - pa0) ** 2 + (xa1 - pa1) ** 2) / va / dof)
                         + half_dof * math.log1p(((xb0 - pb0) ** 2 + (xb1 - pb1) ** 2) / vb
                                                 / dof))
                swapped = (half_dof * math.log1p(((xb0 - pa0) ** 2 + (xb1 - pa1) ** 2) / va
                                                 / dof)
                           + half_dof * math.log1p(((xa0 - pb0) ** 2 + (xa1 - pb1) ** 2) / vb
                                                   / dof))
            except (ValueError, ZeroDivisionError, OverflowError):
                out.append(0.0)
                continue
            gain = given - swapped
            out.append(gain if math.isfinite(gain) else 0.0)
        return out

    def to_state(self) -> dict:
        """Return the runs and the count as plain data."""
        return {'run': [int(v) for v in self.run], 'count': int(self.count)}

    def from_state(self, state: object) -> None:
        """Restore ``to_state`` data; anything that does not fit leaves a fresh start."""
        if not isinstance(state, dict):
            return
        try:
            run = np.array([int(v) for v in state.get('run', [])], dtype=np.intp)
            count = int(state.get('count', 0))
        except (TypeError, ValueError):
            return
        if run.shape == self.run.shape and (run >= 0).all() and count >= 0:
            self.run = run
            self.count = count


class KeypointTracker:
    """
    The keypoint filter: a constant-velocity Kalman filter per joint, in angular units.

    Positions are the keypoints' rays at the reference depth divided by it. x and y share the
    covariance; single-frame jumps beyond ``GATE`` sigmas are ignored once; heavy tails are
    Huber-weighted; a missing joint coasts for up to ``max_coast`` frames. The positions
    ``step`` returns are those of the joint's shadow filters at the accelerations its own
    track makes likeliest (``AccelBank``); gating, coasting and the swap test stay with the
    one-acceleration filter (``m``). The keypoint noise level is estimated online from third
    differences of the raw keypoints (or given), and left/right label swaps are undone
    against the predictions (``LabelSwaps``).
    """

    def __init__(self, joint_names: Sequence[str], ray_noise: float, initial_ray_noise: float,
                 motion_accel: float, max_coast: int, robust_update: bool, label_swaps: bool,
                 exact: bool) -> None:
        """Set up the filters of ``joint_names`` (options as ``RobustSolver``'s)."""
        num_joints = len(joint_names)
        self.ray_noise = float(ray_noise)
        self.initial_ray_noise = float(initial_ray_noise)
        self.motion_accel = float(motion_accel)
        self.max_coast = int(max_coast)
        self.robust_update = bool(robust_update)
        self.exact = bool(exact)
        self.swaps = LabelSwaps(tuple(joint_names)) if label_swaps else None
        self._paired = [] if self.swaps is None else sorted(
            set(self.swaps._left_list) | set(self.swaps._right_list))
        """The joints the swap test judges (``undo_swaps``)."""
        self.noise_sq = 0.0
        self.noise_frames = 0.0
        self.m = np.full((num_joints, 2), np.nan)      # filtered angular position
        self.mv = np.zeros((num_joints, 2))            # its velocity
        self.mc = np.zeros((num_joints, 2, 2))          # covariance (same for x and y)
        self.coast = np.zeros(num_joints, dtype=np.intp)
        self.gated = np.zeros(num_joints, dtype=bool)
        self.age = np.zeros(num_joints, dtype=np.intp)   # updates since the filter started
        self.suspect = np.zeros(num_joints, dtype=bool)  # maybe swapped: no length learns
        self.raw_history = np.full((3, num_joints, 2), np.nan)
        self.bank = None if self.exact else AccelBank(num_joints)

    def reset_noise(self) -> None:
        """Forget the online noise estimate."""
        self.noise_sq = 0.0
        self.noise_frames = 0.0

    def reset(self) -> None:
        """Forget the tracks (time jumped, or a long gap); the noise level stays."""
        self.m[:] = np.nan
        self.mv[:] = 0.0
        self.mc[:] = 0.0
        self.coast[:] = 0
        self.gated[:] = False
        self.age[:] = 0
        self.suspect[:] = False
        if self.swaps is not None:
            self.swaps.reset()
        self.raw_history[:] = np.nan
        if self.bank is not None:
            self.bank.reset()

    def noise(self) -> float:
        """Return the keypoint noise in use, in radians."""
        if self.ray_noise >= 0.0:
            return self.ray_noise
        if self.noise_frames < 5.0:
            return self.initial_ray_noise
        return max(math.sqrt(self.noise_sq), 1e-5)

    def use_bank(self, enabled: bool) -> None:
        """Return the shadows' positions (``AccelBank``, the default) or the filters' own."""
        if not enabled or self.exact:
            self.bank = None
        elif self.bank is None:
            self.bank = AccelBank(self.m.shape[0])

    def accel_factors(self) -> np.ndarray:
        """Return (J,) each joint's acceleration, times ``motion_accel`` (``AccelBank``)."""
        if self.bank is None:
            return np.ones(self.m.shape[0])
        return self.bank.accel_factors()

    def process_noise(self, dt: float, z_ref: float) -> Tuple[float, float, float]:
        """Return the filters' process noise (q00, q01, q11) for a time step."""
        accel = self.motion_accel / max(z_ref, 0.1)
        q = accel * accel * 0.1
        return q * (dt ** 3 / 3.0), q * (dt ** 2 / 2.0), q * dt

    def undo_swaps(self, raw_m: np.ndarray, valid: np.ndarray, weights: np.ndarray,
                   dt: float, z_ref: float) -> Optional[np.ndarray]:
        """Return the joint order undoing this frame's left/right label swaps, or None."""
        if self.swaps is None or self.exact or not self.swaps.enabled:
            self.suspect = np.zeros(valid.shape[0], dtype=bool)
            return None
        noise = self.noise()
        q00 = self.process_noise(dt, z_ref)[0]
        r = ((noise * noise + 1e-12) / weights).tolist()
        # The paired joints' predicted positions and innovation variances (angular units),
        # and whether their filters may judge, in plain floats
        judged = valid.tolist()
        predicted: list = [None] * len(judged)
        variance: list = [None] * len(judged)
        m, mv, mc = self.m.tolist(), self.mv.tolist(), self.mc.reshape(-1, 4).tolist()
        age = self.age.tolist()
        min_age = self.swaps.min_age
        dt_sq = dt * dt
        for j in self._paired:
            (m0, m1), (v0, v1), (c0, c1, c2, c3) = m[j], mv[j], mc[j]
            judged[j] = judged[j] and math.isfinite(m0) and age[j] >= min_age
            predicted[j] = (m0 + dt * v0, m1 + dt * v1)
            variance[j] = c0 + dt * (c1 + c2) + dt_sq * c3 + q00 + r[j]
        gain = self.swaps._gain_list(raw_m.tolist(), judged, predicted, variance)
        order, self.suspect = self.swaps.decided(gain, len(judged))
        return order

    def update_noise(self, raw_m: np.ndarray) -> None:
        """Update the online keypoint noise estimate from third differences (robust median)."""
        history = self.raw_history
        if self.ray_noise < 0.0:
            squares = _third_squares(raw_m.tolist(), *history.tolist())
            if len(squares) >= 4:
                # Var of a third difference of white noise is 20 sigma^2; median of chi2_1.
                estimate = median(squares) / (20.0 * 0.4549)
                self.noise_frames += 1.0
                rate = max(1.0 / self.noise_frames, 0.01)
                self.noise_sq += rate * (estimate - self.noise_sq)
        history[1:] = history[:2]  # (numpy copies overlapping memory as if through a buffer)
        history[0] = raw_m

    def step(self, raw_m: np.ndarray, valid: np.ndarray, weights: np.ndarray, noise: float,
             dt: float, z_ref: float) -> Tuple[np.ndarray, np.ndarray]:
        """Run each joint's filter one step; return the positions (J, 2) and a usable mask."""
        q00, q01, q11 = self.process_noise(dt, z_ref)
        base_r = noise * noise + 1e-12
        rate_var = (0.5 / max(z_ref, 0.1)) ** 2
        m = self.m.tolist()
        mv = self.mv.tolist()
        mc = self.mc.reshape(-1, 4).tolist()
        coast = self.coast.tolist()
        gated = self.gated.tolist()
        age = self.age.tolist()
        live = _predict_lists(m, mv, mc, coast, dt, q00, q01, q11)
        _update_lists(self, m, mv, mc, coast, gated, age, live, raw_m.tolist(), valid.tolist(),
                      weights.tolist(), base_r, rate_var)
        self.m = float_rows(m, 2)
        self.mv = float_rows(mv, 2)
        self.mc = float_rows(mc, 4).reshape(-1, 2, 2)
        self.coast = np.array(coast, dtype=np.intp)
        self.gated = np.array(gated, dtype=bool)
        self.age = np.array(age, dtype=np.intp)
        usable = np.isfinite(self.m[:, 0])
        if self.bank is None:
            return self.m, usable  # a new array each frame, only read by the caller
        measured = valid & ~self.gated
        self.bank.step(raw_m, measured, base_r / weights, dt, (q00, q01, q11), rate_var,
                       measured & (self.age == 0))
        return self.bank.positions(self.m), usable


def _third_squares(raw: list, last: list, before: list, first: list) -> list:
    """Return the squared third differences of the joints whose x and y all four frames have."""
    out = []
    for (x, y), (x1, y1), (x2, y2), (x3, y3) in zip(raw, last, before, first):
        dx = x - 3.0 * x1 + 3.0 * x2 - x3
        dy = y - 3.0 * y1 + 3.0 * y2 - y3
        if dx - dx == 0.0 and dy - dy == 0.0:  # both finite
            out.append(dx * dx)
            out.append(dy * dy)
    return out


def _predict_lists(m: list, mv: list, mc: list, coast: list, dt: float, q00: float,
                   q01: float, q11: float) -> list:
    """Predict every live filter (plain floats, in place); return which were live."""
    live = []
    for mj, vj, cj, j in zip(m, mv, mc, range(len(m))):
        if math.isfinite(mj[0]):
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
            live.append(True)
        else:
            live.append(False)
    return live


def _update_lists(tracker: KeypointTracker, m: list, mv: list, mc: list, coast: list,
                  gated: list, age: list, live: list, raw: list, valid: list, weight: list,
                  base_r: float, rate_var: float) -> None:
    """
    Update every filter with its measurement (plain floats, in place).

    Gross detector errors (a keypoint jumping to another limb for a frame): an innovation
    beyond GATE sigmas is ignored once; a second one in a row is believed (the joint really
    moved fast) and restarts the joint's velocity.
    """
    gate = GATE * GATE
    exact = tracker.exact
    max_coast = tracker.max_coast
    robust = tracker.robust_update and not exact
    nan = math.nan
    for j, seen in enumerate(valid):
        mj, vj, cj = m[j], mv[j], mc[j]
        was_gated = gated[j]
        gated[j] = False
        if seen:
            r = base_r / weight[j]
            x, y = raw[j]
            restart = not live[j]
            if live[j]:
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


def angular(origins: np.ndarray, directions: np.ndarray, z_ref: float) -> np.ndarray:
    """Return (J, 2) ray positions at the reference depth divided by it (angular units)."""
    with np.errstate(invalid='ignore'):
        scale = (z_ref - origins[:, 2]) / directions[:, 2]
        points = origins[:, :2] + scale[:, None] * directions[:, :2]
    return points / z_ref


def shift_rays(origins: np.ndarray, directions: np.ndarray, raw_m: np.ndarray,
               fil_m: np.ndarray, valid: np.ndarray, usable: np.ndarray,
               z_ref: float) -> Tuple[np.ndarray, np.ndarray]:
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
    return float_rows(out_o, 3), float_rows(out_d, 3)


def median(values: list) -> float:
    """Return the middle value of a non-empty list of floats (as ``np.median``)."""
    values = sorted(values)
    middle = len(values) // 2
    if len(values) % 2:
        return float(values[middle])
    return float((values[middle - 1] + values[middle]) / 2.0)
