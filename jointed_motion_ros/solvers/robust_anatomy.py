"""
What a human skeleton says about reflections: soft joint limits keyed by joint names.

The depth mirror of a part (its two reflections) is invisible in one image, but a person's
knees bend one way, the hips swing little backwards, the shoulders stay roughly parallel to the
hips, the spine stands roughly perpendicular to the hip line, and the head does not hang far
back. Each rule is a soft hinge penalty (zero inside the normal range) on a configuration of
joints, so the solver can compare a reflection hypothesis against its mirror image.

Joints are found by name, so the rules apply to any model naming its joints like the built-in
human presets (``r_knee``, ``RKnee``, ``right_knee``, ...). A model without these names gets no
rules, and the solver falls back on continuity and the consistency of the parts below.
"""

from typing import Optional

import numpy as np

ALIASES = {
    'pelvis': ('pelvis', 'midhip', 'hip', 'root'),
    'thorax': ('thorax', 'neck', 'chest', 'spine2', 'upperchest'),
    'head': ('head', 'headtop', 'nose'),
}


TYPICAL_LENGTHS = {
    ('pelvis', 'rhip'): 0.133, ('pelvis', 'lhip'): 0.133,
    ('rhip', 'rknee'): 0.454, ('lhip', 'lknee'): 0.454,
    ('rknee', 'rankle'): 0.446, ('lknee', 'lankle'): 0.446,
    ('pelvis', 'spine'): 0.233, ('spine', 'thorax'): 0.257,
    ('thorax', 'neck'): 0.121, ('neck', 'head'): 0.115,
    ('thorax', 'lshoulder'): 0.152, ('thorax', 'rshoulder'): 0.152,
    ('lshoulder', 'lelbow'): 0.282, ('rshoulder', 'relbow'): 0.282,
    ('lelbow', 'lwrist'): 0.248, ('relbow', 'rwrist'): 0.248,
    ('lhip', 'rhip'): 0.266, ('midhip', 'rhip'): 0.133, ('midhip', 'lhip'): 0.133,
    ('neck', 'rshoulder'): 0.152, ('neck', 'lshoulder'): 0.152,
}
"""
Typical adult part lengths (m, Human3.6M subject means), keyed by canonical joint names.

Only the proportions are used (a prior with a free overall scale), so any adult fits."""


def typical_lengths(joint_names: tuple[str, ...], part_start: np.ndarray,
                    part_end: np.ndarray) -> np.ndarray:
    """Return (P,) typical lengths of a model's parts by joint names; NaN where unknown."""
    out = np.full(len(part_start), np.nan)
    for part, (start, end) in enumerate(zip(part_start, part_end)):
        a, b = canonical(joint_names[int(start)]), canonical(joint_names[int(end)])
        value = TYPICAL_LENGTHS.get((a, b), TYPICAL_LENGTHS.get((b, a)))
        if value is not None:
            out[part] = value
    return out


def canonical(name: str) -> str:
    """Return a joint name folded to lower case, with left/right as 'l'/'r' and no separators."""
    text = name.lower().replace('-', '_').replace(' ', '_')
    for long, short in (('left', 'l'), ('right', 'r')):
        if text.startswith(long):
            text = short + text[len(long):]
    return text.replace('_', '')


class HumanLimits:
    """Soft human joint limits for the joints of one skeleton, evaluated on many hypotheses."""

    def __init__(self, joint_names: tuple[str, ...], weight: float = 1.0) -> None:
        """Find the named joints; rules whose joints are absent are skipped."""
        names = {canonical(name): index for index, name in enumerate(joint_names)}

        def find(*candidates: str) -> Optional[int]:
            for candidate in candidates:
                if candidate in names:
                    return names[candidate]
            return None

        self.weight = float(weight)
        self.r_hip, self.l_hip = find('rhip'), find('lhip')
        self.r_knee, self.l_knee = find('rknee'), find('lknee')
        self.r_ankle, self.l_ankle = find('rankle'), find('lankle')
        self.r_shoulder, self.l_shoulder = find('rshoulder'), find('lshoulder')
        self.pelvis = find(*ALIASES['pelvis'])
        self.thorax = find('thorax', 'neck', 'chest')
        self.head = find('head', 'headtop')
        self.neck = find('neck')
        if self.neck in (self.thorax, self.head):
            self.neck = None
        self.r_elbow, self.l_elbow = find('relbow'), find('lelbow')
        self.r_wrist, self.l_wrist = find('rwrist'), find('lwrist')
        self.enabled = (self.r_hip is not None and self.l_hip is not None
                        and (self.r_knee is not None or self.l_knee is not None))
        self._plan: Optional[_Plan] = None

    def cost(self, joints: np.ndarray) -> np.ndarray:
        """Return the (H,) penalty of (H, J, 3) joint hypotheses (NaN joints add nothing)."""
        if not self.enabled or self.weight <= 0.0:
            return np.zeros(joints.shape[0])
        if self._plan is None:
            self._plan = _Plan(self, joints.shape[1])
        return self._plan.cost(joints, self.weight)

    def cost_reference(self, joints: np.ndarray) -> np.ndarray:
        """Return ``cost`` computed rule by rule (the readable form ``cost`` batches)."""
        total = np.zeros(joints.shape[0])
        if not self.enabled or self.weight <= 0.0:
            return total
        r_hip = joints[:, self.r_hip]
        l_hip = joints[:, self.l_hip]
        right = _unit(r_hip - l_hip)
        hips_mid = 0.5 * (r_hip + l_hip)
        base = joints[:, self.pelvis] if self.pelvis is not None else hips_mid
        if self.pelvis is not None:
            # The pelvis joint sits between the hips: the two hip parts point apart.
            total += _hinge(_dot(_unit(r_hip - base), _unit(l_hip - base)) + 0.8, 0.15)
        if self.r_shoulder is not None and self.l_shoulder is not None:
            top = 0.5 * (joints[:, self.r_shoulder] + joints[:, self.l_shoulder])
            shoulder_line = _unit(joints[:, self.r_shoulder] - joints[:, self.l_shoulder])
            # Shoulders roughly parallel to the hips (torso twist within ~60 degrees).
            total += _hinge(0.5 - _dot(shoulder_line, right), 0.2)
            if self.thorax is not None:
                # The thorax joint sits between the shoulders: they point apart.
                center = joints[:, self.thorax]
                total += _hinge(_dot(_unit(joints[:, self.r_shoulder] - center),
                                     _unit(joints[:, self.l_shoulder] - center)) + 0.6, 0.2)
        else:
            top = joints[:, self.thorax] if self.thorax is not None else None
        if self.thorax is not None:
            top = joints[:, self.thorax]
        if top is None:
            return self.weight * total
        up = _unit(top - base)
        # The spine stands roughly perpendicular to the hip line (side bend within ~20 deg).
        total += _hinge(np.abs(_dot(up, right)) - 0.35, 0.2)
        forward = _unit(np.cross(up, right))
        for hip, knee, ankle in ((self.r_hip, self.r_knee, self.r_ankle),
                                 (self.l_hip, self.l_knee, self.l_ankle)):
            if knee is None:
                continue
            thigh = _unit(joints[:, knee] - joints[:, hip])
            # The hip extends little backwards (about 25 degrees).
            total += _hinge(-0.4 - _dot(thigh, forward), 0.15)
            if ankle is None:
                continue
            shin = _unit(joints[:, ankle] - joints[:, knee])
            # The knee flexes about the lateral axis so that the shin goes backwards.
            total += _hinge(_dot(np.cross(thigh, shin), right) - 0.1, 0.15)
        shoulder_right = right
        if self.r_shoulder is not None and self.l_shoulder is not None:
            shoulder_right = shoulder_line
        for shoulder, elbow, wrist in ((self.r_shoulder, self.r_elbow, self.r_wrist),
                                       (self.l_shoulder, self.l_elbow, self.l_wrist)):
            if shoulder is None or elbow is None:
                continue
            upper = _unit(joints[:, elbow] - joints[:, shoulder])
            # The shoulder extends backwards at most about 60 degrees.
            total += _hinge(-0.85 - _dot(upper, forward), 0.15)
            if wrist is None:
                continue
            fore = _unit(joints[:, wrist] - joints[:, elbow])
            bend = np.cross(upper, fore)
            amount = np.sqrt(np.einsum('hi,hi->h', bend, bend))
            axis = _unit(bend)
            lateral = _unit(shoulder_right - _dot(shoulder_right, upper)[:, None] * upper)
            # The elbow flexes about an axis within about 95 degrees of the lateral one
            # (humeral rotation), so the forearm does not fold backwards.
            # (An unplaced arm joint adds nothing: its NaN bend counts 0, not NaN.)
            total += np.nan_to_num(np.minimum(amount / 0.3, 1.0)) * _hinge(
                -0.1 - _dot(axis, lateral), 0.2)
        if self.neck is not None and self.thorax is not None:
            # The h36m 'neck' point (nose) sits in front of the thorax...
            total += _hinge(-_dot(_unit(joints[:, self.neck] - joints[:, self.thorax]),
                                  forward), 0.15)
            if self.head is not None:
                # ... so the top of the head lies up and a little back from it.
                total += _hinge(_dot(_unit(joints[:, self.head] - joints[:, self.neck]),
                                     forward) - 0.15, 0.15)
        if self.head is not None and self.thorax is not None and self.head != self.thorax:
            head = _unit(joints[:, self.head] - joints[:, self.thorax])
            total += _hinge(-0.3 - _dot(head, forward), 0.2)
        return self.weight * total


class _Plan:
    """
    The rules of ``HumanLimits.cost_reference`` as a few batched array operations.

    All the unit vectors the rules use are joint differences (taken in one gather), every
    rule is a hinge of ``a * dot + b`` (evaluated in one go), and the cross products are
    batched, so a call costs a few dozen numpy operations whatever the number of hypotheses.
    """

    def __init__(self, limits: HumanLimits, num_joints: int) -> None:
        """Lay out the vectors, dot products and hinges for ``limits`` (J joints)."""
        self._vectors: list[tuple[int, int]] = []
        # Stage 1: dots of two unit vectors, hinged as a * dot + b (abs where flagged).
        self._pairs: list[tuple[int, int]] = []
        self._first_rules: list[tuple[float, float, float, bool]] = []
        # Stage 2: a unit vector against the body's forward axis, hinged the same way.
        self._forward: list[tuple[int, float, float, float]] = []
        self.mids: list[tuple[int, int]] = []
        self.cross_a: list[int] = []
        self.cross_b: list[int] = []
        self.knees: list[int] = []
        uppers, fores = self._torso_and_limbs(limits, num_joints)
        self._lay_out(uppers, fores)

    def _vector(self, a: int, b: int) -> int:
        self._vectors.append((a, b))
        return len(self._vectors) - 1

    def _rule(self, first: int, second: int, a: float, b: float, w: float,
              use_abs: bool = False) -> None:
        self._pairs.append((first, second))
        self._first_rules.append((a, b, w, use_abs))

    def _forward_rule(self, index: int, a: float, b: float, w: float) -> None:
        self._forward.append((index, a, b, w))

    def _torso_and_limbs(self, limits: HumanLimits, num_joints: int) -> tuple:
        """Add the torso's rules, then the limbs'; return the arms' (upper, cross) indices."""
        vector, rule = self._vector, self._rule
        hips_mid, shoulders_mid = num_joints, num_joints + 1
        shoulders = limits.r_shoulder is not None and limits.l_shoulder is not None
        right = vector(limits.r_hip, limits.l_hip)
        base = limits.pelvis
        if base is None:
            base = hips_mid
            self.mids.append((limits.r_hip, limits.l_hip))
        if limits.pelvis is not None:
            rule(vector(limits.r_hip, base), vector(limits.l_hip, base), 1.0, 0.8, 0.15)
        top = None
        line = None
        if shoulders:
            line = vector(limits.r_shoulder, limits.l_shoulder)
            rule(line, right, -1.0, 0.5, 0.2)
            if limits.thorax is not None:
                rule(vector(limits.r_shoulder, limits.thorax),
                     vector(limits.l_shoulder, limits.thorax), 1.0, 0.6, 0.2)
            top = shoulders_mid
        if limits.thorax is not None:
            top = limits.thorax
        self.enabled = top is not None
        if top == shoulders_mid:
            if not self.mids:
                self.mids.append((limits.r_hip, limits.l_hip))  # keeps the slot numbering
            self.mids.append((limits.r_shoulder, limits.l_shoulder))
        self.right = right
        self.shoulder_right = line if shoulders else right
        if not self.enabled:
            return [], []
        up = vector(top, base)
        rule(up, right, 1.0, -0.35, 0.2, use_abs=True)
        self.cross_a.append(up)
        self.cross_b.append(right)
        self._legs(limits)
        uppers, fores = self._arms(limits)
        self._head(limits)
        return uppers, fores

    def _legs(self, limits: HumanLimits) -> None:
        for hip, knee, ankle in ((limits.r_hip, limits.r_knee, limits.r_ankle),
                                 (limits.l_hip, limits.l_knee, limits.l_ankle)):
            if knee is None:
                continue
            thigh = self._vector(knee, hip)
            self._forward_rule(thigh, -1.0, -0.4, 0.15)
            if ankle is None:
                continue
            self.knees.append(len(self.cross_a))
            self.cross_a.append(thigh)
            self.cross_b.append(self._vector(ankle, knee))

    def _arms(self, limits: HumanLimits) -> tuple:
        uppers, fores = [], []
        for shoulder, elbow, wrist in ((limits.r_shoulder, limits.r_elbow, limits.r_wrist),
                                       (limits.l_shoulder, limits.l_elbow, limits.l_wrist)):
            if shoulder is None or elbow is None:
                continue
            upper = self._vector(elbow, shoulder)
            self._forward_rule(upper, -1.0, -0.85, 0.15)
            if wrist is None:
                continue
            uppers.append(upper)
            fores.append(len(self.cross_a))
            self.cross_a.append(upper)
            self.cross_b.append(self._vector(wrist, elbow))
        return uppers, fores

    def _head(self, limits: HumanLimits) -> None:
        if limits.neck is not None and limits.thorax is not None:
            self._forward_rule(self._vector(limits.neck, limits.thorax), -1.0, 0.0, 0.15)
            if limits.head is not None:
                self._forward_rule(self._vector(limits.head, limits.neck), 1.0, -0.15, 0.15)
        if (limits.head is not None and limits.thorax is not None
                and limits.head != limits.thorax):
            self._forward_rule(self._vector(limits.head, limits.thorax), -1.0, -0.3, 0.2)

    def _lay_out(self, uppers: list, fores: list) -> None:
        """Turn the rule lists into the index and coefficient arrays ``cost`` reads."""
        vectors, pairs, first = self._vectors, self._pairs, self._first_rules
        self.va = np.array([a for a, _ in vectors], dtype=np.intp)
        self.vb = np.array([b for _, b in vectors], dtype=np.intp)
        self.pa = np.array([a for a, _ in pairs], dtype=np.intp)
        self.pb = np.array([b for _, b in pairs], dtype=np.intp)
        self.abs_cols = np.flatnonzero([rule[3] for rule in first])
        self.abs_list = [int(col) for col in self.abs_cols]
        self.forward_rules = np.array([rule[0] for rule in self._forward], dtype=np.intp)
        n_knee = len(self.knees)
        self.knees = np.array(self.knees, dtype=np.intp)
        self.uppers = np.array(uppers, dtype=np.intp)
        self.elbows = np.array(fores, dtype=np.intp)
        self.cross_a = np.array(self.cross_a, dtype=np.intp)
        self.cross_b = np.array(self.cross_b, dtype=np.intp)
        self.n_first, self.n_forward = len(pairs), len(self._forward)
        self.scale = np.array([r[0] for r in first] + [r[1] for r in self._forward]
                              + [1.0] * n_knee)
        self.offset = np.array([r[1] for r in first] + [r[2] for r in self._forward]
                               + [-0.1] * n_knee)
        self.width = np.array([r[2] for r in first] + [r[3] for r in self._forward]
                              + [0.15] * n_knee)
        self._gathers()

    def _gathers(self) -> None:
        """
        Lay out ``cost``'s two gathers: joints into vector ends, units into rule operands.

        The second reads axis-major rows (row ``axis * V + vector``): per operand, three rows
        (one per axis; for the cross products' operands, the axes rolled once or twice) of
        every vector it needs. ``_segments`` holds each operand's rows.
        """
        self._vector_ends = np.concatenate([self.va, self.vb])
        num_vectors = len(self.va)
        operands = {
            'pa': _axis_rows(self.pa, num_vectors), 'pb': _axis_rows(self.pb, num_vectors),
            'a_1': _axis_rows(self.cross_a, num_vectors, _ROLL_1),
            'b_2': _axis_rows(self.cross_b, num_vectors, _ROLL_2),
            'a_2': _axis_rows(self.cross_a, num_vectors, _ROLL_2),
            'b_1': _axis_rows(self.cross_b, num_vectors, _ROLL_1),
            'forward': _axis_rows(self.forward_rules, num_vectors),
            'right': _axis_rows(np.array([self.right]), num_vectors),
            'shoulder_right': _axis_rows(np.array([self.shoulder_right]), num_vectors),
            'uppers': _axis_rows(self.uppers, num_vectors)}
        self._operand_rows = np.concatenate(list(operands.values()))
        self._segments: dict[str, tuple[int, int]] = {}
        start = 0
        for name, rows in operands.items():
            self._segments[name] = (start, start + len(rows))
            start += len(rows)
        # The cross products are [up x right, the knees', the elbows'] in that order.
        n_knee, n_elbow = len(self.knees), len(self.elbows)
        assert self.knees.tolist() == list(range(1, 1 + n_knee))
        assert self.elbows.tolist() == list(range(1 + n_knee, 1 + n_knee + n_elbow))
        self._knee_crosses = slice(1, 1 + n_knee)
        self._elbow_crosses = slice(1 + n_knee, 1 + n_knee + n_elbow)
        # The rules' rows in ``cost``: the first stage's, the forward ones, the knees', then
        # the elbows' (-0.1 - dot: times -1 plus -0.1, the same bits), hinged by 0.2.
        self._rule_rows = np.cumsum([0, self.n_first, self.n_forward, n_knee]).tolist()
        self._scale_all = np.concatenate([self.scale, [-1.0] * n_elbow])
        self._offset_all = np.concatenate([self.offset, [-0.1] * n_elbow])
        self._width_all = np.concatenate([self.width, [0.2] * n_elbow])

    def cost(self, joints: np.ndarray, weight: float) -> np.ndarray:
        """Return the (H,) weighted penalty of (H, J, 3) hypotheses."""
        # Worked out axis-major, (3, V, H), each dot product's three-term sum written out in
        # the order einsum takes in the rule by rule form's memory layouts (``_dot_axes``).
        if self.mids:
            extra = np.stack([0.5 * (joints[:, a] + joints[:, b]) for a, b in self.mids], 1)
            joints = np.concatenate([joints, extra], axis=1)
        count = joints.shape[0]
        by_axis = np.ascontiguousarray(joints.transpose(2, 1, 0))  # (3, J, H)
        ends = np.take(by_axis, self._vector_ends, axis=1)
        half = ends.shape[1] // 2
        units = _unit_axes(ends[:, :half] - ends[:, half:], contiguous=True)[0]
        operands = np.take(units.reshape(-1, count), self._operand_rows, axis=0)
        segments = self._segments

        def operand(name: str) -> np.ndarray:
            start, stop = segments[name]
            return operands[start:stop].reshape(3, -1, count)

        dots = np.empty((len(self._scale_all), count))  # each rule's dot product, rule-major
        rows = self._rule_rows
        first = _dot_axes(operand('pa'), operand('pb'), True, dots[rows[0]:rows[1]])
        if self.enabled:
            for col in self.abs_list:
                np.abs(first[col], out=first[col])
            crosses = operand('a_1') * operand('b_2')
            crosses -= operand('a_2') * operand('b_1')
            axes, amounts = _unit_axes(crosses, contiguous=False)  # forward first, the bends
            _dot_axes(operand('forward'), axes[:, :1], False, dots[rows[1]:rows[2]])
            _dot_axes(crosses[:, self._knee_crosses], operand('right'), False,
                      dots[rows[2]:rows[3]])
            if self.elbows.size:
                upper, shoulder_right = operand('uppers'), operand('shoulder_right')
                along_upper = _dot_axes(shoulder_right, upper, True)
                along_upper += 0.0  # einsum's zeroed output: a -0.0 sum is 0.0 (see _dot_axes)
                lateral = _unit_axes(shoulder_right - along_upper * upper, contiguous=True)[0]
                _dot_axes(axes[:, self._elbow_crosses], lateral, False, dots[rows[3]:])
        # (H, rules) with the hypotheses' axis contiguous: the rule by rule form's layout, in
        # which np.add.reduce sums the rules one after the other
        violation = dots.T * self._scale_all + self._offset_all
        hinged = _hinge_rows(violation, self._width_all)
        total = np.add.reduce(hinged[:, :rows[3]], axis=1)
        if self.enabled and self.elbows.size:
            bent = np.minimum(amounts[self._elbow_crosses] / 0.3, 1.0)
            np.fmax(bent, 0.0, out=bent)  # an unplaced arm joint (NaN) adds nothing, not NaN
            total += np.add.reduce(bent.T * hinged[:, rows[3]:], axis=1)
        return weight * total


def _axis_rows(index: np.ndarray, count: int, axes: Optional[np.ndarray] = None) -> np.ndarray:
    """Return the rows ``axis * count + index`` of axis-major rows, axes 0, 1, 2 or ``axes``."""
    axes = np.arange(3) if axes is None else axes
    return (axes[:, None] * count + np.asarray(index, dtype=np.intp)[None, :]).ravel()


_ROLL_1 = np.array([1, 2, 0])
_ROLL_2 = np.array([2, 0, 1])


def _dot_axes(first: np.ndarray, second: np.ndarray, contiguous: bool,
              out: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the dot products of axis-major (3, ...) vectors, summed as einsum sums them.

    That is x0 + x2, then + x1 where the rule by rule form's vectors have their axis
    ``contiguous`` in memory, else x0 + x1, then + x2. (einsum adds the sum to a zeroed output,
    which only turns a -0.0 into 0.0: a caller for which that matters adds 0.0.)
    """
    products = first * second
    total = np.add(products[0], products[2] if contiguous else products[1], out=out)
    total += products[1] if contiguous else products[2]
    return total


def _unit_axes(vectors: np.ndarray, contiguous: bool) -> tuple[np.ndarray, np.ndarray]:
    """Return axis-major (3, ...) unit vectors (NaN stays NaN; zero vectors become NaN), norms."""
    norm = _dot_axes(vectors, vectors, contiguous)
    np.sqrt(norm, out=norm)
    # NaN operands propagate quietly; only infinite ones could warn (never placed).
    return vectors / np.where(norm > 0.0, norm, np.nan), norm


def _hinge_rows(violation: np.ndarray, width, cap: float = 9.0) -> np.ndarray:
    """Return ``_hinge`` of an array of violations with a width per column."""
    # fmax takes a NaN violation to 0 (penalty 0), as a NaN check after the square did.
    return np.minimum(np.square(np.fmax(violation, 0.0) / width), cap)


def _unit(vectors: np.ndarray) -> np.ndarray:
    """Return (H, 3) unit vectors (NaN stays NaN; zero vectors become NaN)."""
    norm = np.sqrt(np.einsum('hi,hi->h', vectors, vectors))[:, None]
    with np.errstate(invalid='ignore', divide='ignore'):
        return vectors / np.where(norm > 0.0, norm, np.nan)


def _dot(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Return the row-wise dot products of two (H, 3) arrays."""
    return np.einsum('hi,hi->h', first, second)


def _hinge(violation: np.ndarray, width: float, cap: float = 9.0) -> np.ndarray:
    """Return the bounded quadratic penalty of a violation (<= 0 is fine; NaN counts 0)."""
    value = np.minimum((np.maximum(violation, 0.0) / width) ** 2, cap)
    value[np.isnan(value)] = 0.0
    return value
