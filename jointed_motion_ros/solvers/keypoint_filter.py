"""
Detector realism for the robust solver's keypoint filter: label swaps and heavy tails.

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

import numpy as np

HUBER_K = 3.0
"""Innovations beyond this many sigmas (2D Mahalanobis) are down-weighted (Huber)."""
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
        suspect_joints = np.zeros(valid.shape[0], dtype=bool)
        if not self.enabled:
            return None, suspect_joints
        gain = self._gain_list(raw_m.tolist(), (valid & usable).tolist(), predicted.tolist(),
                               variance.tolist())
        margin = self.margin
        swap = [value > margin for value in gain]
        for group in self._group_lists:
            if sum(gain[k] for k in group) > margin:
                for k in group:
                    swap[k] = swap[k] or gain[k] > LEAN
        runs = self.run.tolist()
        limit = self.max_frames
        swap = [flag and run < limit for flag, run in zip(swap, runs)]
        self.run = np.array([run + 1 if flag else 0 for flag, run in zip(swap, runs)],
                            dtype=np.intp)
        left, right = self._left_list, self._right_list
        for k, (flag, value) in enumerate(zip(swap, gain)):
            if not flag and value > 0.5 * margin:
                suspect_joints[left[k]] = suspect_joints[right[k]] = True
        if not any(swap):
            return None, suspect_joints
        order = np.arange(valid.shape[0])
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


def predictions(m: np.ndarray, mv: np.ndarray, mc: np.ndarray, dt: float, q00: float,
                r: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return the filters' predicted positions (J, 2) and innovation variances (J,)."""
    c = mc.reshape(-1, 4)
    variance = c[:, 0] + dt * (c[:, 1] + c[:, 2]) + dt * dt * c[:, 3] + q00 + r
    return m + dt * mv, variance
