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
        # The cross products' operands as rows of the (3 V, H) axis-major units: row
        # axis * V + vector of component axis (rolled once, twice) of each product's vector.
        num_vectors = len(vectors)
        self.cross_rows = [(_ROLL_1[:, None] * num_vectors + index[None, :],
                            _ROLL_2[:, None] * num_vectors + index[None, :])
                           for index in (self.cross_a, self.cross_b)]

    def cost(self, joints: np.ndarray, weight: float) -> np.ndarray:
        """Return the (H,) weighted penalty of (H, J, 3) hypotheses."""
        # Every array below has the values and the memory layout (strides) of the rule by
        # rule form's: the sums in einsum and np.sum depend on the layout. Gathers along the
        # joint or vector axis are np.take on the (J, H, 3) or (V, H, 3) views, which is what
        # fancy indexing ``array[:, index]`` lays out, at less than half its cost.
        if self.mids:
            extra = np.stack([0.5 * (joints[:, a] + joints[:, b]) for a, b in self.mids], 1)
            joints = np.concatenate([joints, extra], axis=1)
        by_joint = joints.transpose(1, 0, 2)
        if not by_joint.flags.c_contiguous:
            by_joint = np.ascontiguousarray(by_joint)
        vectors = (np.take(by_joint, self.va, axis=0)
                   - np.take(by_joint, self.vb, axis=0)).transpose(1, 0, 2)
        units = _unit_rows(vectors)
        by_vector = units.transpose(1, 0, 2)
        if not by_vector.flags.c_contiguous:
            by_vector = np.ascontiguousarray(by_vector)
        first = np.einsum('hki,hki->hk', _gather(by_vector, self.pa), _gather(by_vector, self.pb))
        if not self.enabled:
            violation = first * self.scale + self.offset
            return weight * np.add.reduce(_hinge_rows(violation, self.width), axis=1)
        for col in self.abs_list:
            np.abs(first[:, col], out=first[:, col])
        # The cross products, component-axis major (3, C, H) as _cross_rows lays them out.
        by_axis = np.ascontiguousarray(units.transpose(2, 1, 0)).reshape(-1, units.shape[0])
        (a_1, a_2), (b_1, b_2) = self.cross_rows
        crosses = (np.take(by_axis, a_1, axis=0) * np.take(by_axis, b_2, axis=0)
                   - np.take(by_axis, a_2, axis=0) * np.take(by_axis, b_1, axis=0)
                   ).transpose(2, 1, 0)
        forward = _unit_rows(crosses[:, 0:1])
        right = units[:, self.right]
        along = np.einsum('hki,hi->hk', _gather(by_vector, self.forward_rules), forward[:, 0])
        knee = np.einsum('hki,hi->hk', crosses[:, self.knees], right)
        violation = np.concatenate([first, along, knee], axis=1) * self.scale + self.offset
        total = np.add.reduce(_hinge_rows(violation, self.width), axis=1)
        if self.elbows.size:
            bend = crosses[:, self.elbows]
            amount = np.sqrt(np.einsum('hki,hki->hk', bend, bend))
            axis = bend / np.where(amount > 0.0, amount, np.nan)[..., None]
            upper = _gather(by_vector, self.uppers)
            shoulder_right = units[:, self.shoulder_right]
            along_upper = np.einsum('hi,hki->hk', shoulder_right, upper)
            lateral = _unit_rows(shoulder_right[:, None] - along_upper[..., None] * upper)
            elbow = -0.1 - np.einsum('hki,hki->hk', axis, lateral)
            bent = np.minimum(amount / 0.3, 1.0)
            bent[np.isnan(bent)] = 0.0  # an unplaced arm joint adds nothing, not NaN
            total += np.add.reduce(bent * _hinge_rows(elbow, 0.2), axis=1)
        return weight * total


def _gather(by_row: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Return ``by_row.transpose(1, 0, 2)[:, index]``, laid out as that fancy indexing does."""
    return np.take(by_row, index, axis=0).transpose(1, 0, 2)


_ROLL_1 = np.array([1, 2, 0])
_ROLL_2 = np.array([2, 0, 1])


def _unit_rows(vectors: np.ndarray) -> np.ndarray:
    """Return (..., 3) unit vectors (NaN stays NaN; zero vectors become NaN)."""
    norm = np.sqrt(np.einsum('...i,...i->...', vectors, vectors))[..., None]
    # NaN operands propagate quietly; only infinite ones could warn (never placed).
    return vectors / np.where(norm > 0.0, norm, np.nan)


def _cross_rows(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Return the cross products of two (..., 3) arrays (as ``np.cross``, fewer calls)."""
    return first[..., _ROLL_1] * second[..., _ROLL_2] - first[..., _ROLL_2] * second[..., _ROLL_1]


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
