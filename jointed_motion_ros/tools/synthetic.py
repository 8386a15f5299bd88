"""
Known-truth data for the demo, the tests and the benchmarks.

Everything is in the camera optical frame (REP 103: x right, y down, z forward), metres.

- ``make_motion`` poses a skeleton by forward kinematics over its tree, so every part has
  exactly its given length in every frame. For ``h36m17`` (and any model whose joints all have
  human names, e.g. ``coco17`` and ``body25``) the motion is a hand-tuned human: walking,
  waving, turning in place, or a blend of all, with anatomical joint limits (knees and elbows
  bend one way, bounded hip and shoulder ranges). For any other model it is generic: smooth
  random rotations of every part relative to its parent, within +-``GENERIC_SWING`` rad.
- ``observe`` turns the joints into keypoints as a detector would report them: raw (distorted)
  pixels, Gaussian pixel noise, occluded joints as NaN with confidence 0, and the depth of
  the reference joint.
- ``perpendicular_views`` builds the theorem case of Webb (1980): one frame per part, in
  top-down order, with that part exactly perpendicular to the viewing ray of its end joint.
"""

from functools import lru_cache
import math
from typing import Mapping, Sequence, Union

from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.skeleton import load_skeleton, Skeleton
from jointed_motion_ros.solvers.sides import side_gaps
import numpy as np

MOTIONS = ('walk', 'wave', 'turn', 'mixed')
GENERIC_SWING = 0.6
"""Largest rotation (rad) of a part about its rest direction in the generic generator."""
CAMERA_HEIGHT = 0.9
"""Height (m) of the optical centre above the floor the human stands on (floor at y = +0.9)."""
ANKLE_HEIGHT = 0.08

H36M_PART_NAMES = (
    'pelvis-r_hip', 'r_hip-r_knee', 'r_knee-r_ankle', 'pelvis-l_hip', 'l_hip-l_knee',
    'l_knee-l_ankle', 'pelvis-spine', 'spine-thorax', 'thorax-neck', 'neck-head',
    'thorax-l_shoulder', 'l_shoulder-l_elbow', 'l_elbow-l_wrist', 'thorax-r_shoulder',
    'r_shoulder-r_elbow', 'r_elbow-r_wrist')
HUMAN_LENGTHS_H36M = np.array([
    0.133, 0.454, 0.446,          # pelvis-r_hip, r_hip-r_knee (thigh), r_knee-r_ankle (shank)
    0.133, 0.454, 0.446,          # the same on the left
    0.233, 0.257,                 # pelvis-spine, spine-thorax
    0.121, 0.115,                 # thorax-neck (neck/nose point), neck-head (top of head)
    0.152, 0.282, 0.248,          # thorax-l_shoulder, upper arm, forearm
    0.152, 0.282, 0.248])         # the same on the right
"""Part lengths (m) of an average adult (Human3.6M subjects' means), h36m17 part order."""
HUMAN_LENGTHS_H36M.flags.writeable = False

# Joint limits (rad) of the human generator, in the body's own frame (right, up, forward).
LIMITS = {
    'hip_flex': (-0.5, 1.9), 'hip_abd': (-0.3, 0.8), 'knee': (0.0, 2.3),
    'sh_flex': (-0.9, 3.0), 'sh_abd': (-0.2, 2.9), 'sh_rot': (-0.6, 1.6), 'elbow': (0.0, 2.5),
    'lean': (-0.3, 0.7), 'side': (-0.3, 0.3), 'twist': (-0.6, 0.6),
    'head_pitch': (-0.5, 0.7), 'head_yaw': (-1.2, 1.2), 'roll': (-0.15, 0.15),
}

Lengths = Union[Sequence[float], np.ndarray, Mapping[str, float]]


# --- small rotation helpers (vectorised over time: angles (T,) -> (T, 3, 3)) -----------

def _rx(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def _ry(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def _apply(rotations: np.ndarray, vector: Sequence[float]) -> np.ndarray:
    return rotations @ np.asarray(vector, dtype=float)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _smooth(rng: np.random.Generator, t: np.ndarray, low: float, high: float,
            speed: float = 1.0) -> np.ndarray:
    """Return a smooth random signal within [low, high] (a sum of three sinusoids)."""
    amplitudes = rng.uniform(0.4, 1.0, 3)
    freqs = rng.uniform(0.08, 0.45, 3) * speed
    phases = rng.uniform(0.0, 2 * np.pi, 3)
    value = sum(a * np.sin(2 * np.pi * f * t + p) for a, f, p in zip(amplitudes, freqs, phases))
    value = value / amplitudes.sum()
    return low + (high - low) * (0.5 + 0.5 * value)


def _clip(name: str, value: np.ndarray) -> np.ndarray:
    low, high = LIMITS[name]
    return np.clip(value, low, high)


# --- lengths -------------------------------------------------------------------------

def _part_lengths(skeleton: Skeleton, lengths: Lengths) -> np.ndarray:
    """Return (P,) lengths in the skeleton's part order from an array or a name mapping."""
    if isinstance(lengths, Mapping):
        names = skeleton.joint_names
        out = []
        for a, b in skeleton.part_joints:
            key = next((k for k in (f'{names[a]}-{names[b]}', f'{names[b]}-{names[a]}')
                        if k in lengths), None)
            if key is None:
                raise ValueError(f'no length for part {names[a]}-{names[b]}')
            out.append(float(lengths[key]))
        array = np.array(out)
    else:
        array = np.asarray(lengths, dtype=float).reshape(-1)
    if array.shape != (skeleton.num_parts,):
        raise ValueError(f'need {skeleton.num_parts} part lengths, got {array.shape[0]}')
    if not np.all(np.isfinite(array)) or np.any(array <= 0.0):
        raise ValueError(f'part lengths must be finite and > 0, got {array.tolist()}')
    return array


# --- the human: body frames and joint angles over time ---------------------------------

def _walk_path(t: np.ndarray, distance: float, rng: np.random.Generator):
    """Return a figure-eight on the floor (x, z), its heading yaw and the gait phase."""
    a, b = 0.3 * distance, 0.15 * distance
    u = np.linspace(0.0, 2 * np.pi, 2001)
    mean_speed = np.mean(np.hypot(a * np.cos(u), 2 * b * np.cos(2 * u)))
    omega = rng.uniform(1.0, 1.3) / mean_speed        # walking at 1.0-1.3 m/s
    u = omega * t + rng.uniform(0.0, 2 * np.pi)
    sign = rng.choice([-1.0, 1.0])
    x = sign * a * np.sin(u)
    z = distance + b * np.sin(2 * u)
    vx, vz = sign * a * omega * np.cos(u), 2 * b * omega * np.cos(2 * u)
    yaw = np.unwrap(np.arctan2(vx, -vz))               # forward = (sin yaw, 0, -cos yaw)
    speed = np.hypot(vx, vz)
    travelled = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    phase = 2 * np.pi * travelled / rng.uniform(1.2, 1.45) + rng.uniform(0, 2 * np.pi)
    return x, z, yaw, phase


def _human_angles(motion: str, t: np.ndarray, distance: float,
                  rng: np.random.Generator) -> dict:
    """Return the joint angles (rad) and floor position of the human, each (T,)."""
    n = len(t)
    zeros = np.zeros(n)
    if motion == 'mixed':
        parts = {m: _human_angles(m, t, distance, rng) for m in ('walk', 'wave', 'turn')}
        parts['free'] = _free_angles(t, distance, rng)
        scores = np.stack([_smooth(rng, t, -1.0, 1.0, 0.35) for _ in parts])
        weights = np.exp(4.0 * scores)
        weights /= weights.sum(axis=0)
        return {key: sum(w * parts[m][key] for w, m in zip(weights, parts))
                for key in parts['walk']}
    if motion == 'walk':
        x, z, yaw, phase = _walk_path(t, distance, rng)
        stride = rng.uniform(0.32, 0.42)
        angles = {
            'x': x, 'z': z, 'yaw': yaw,
            'hip_flex_r': 0.12 + stride * np.sin(phase),
            'hip_flex_l': 0.12 + stride * np.sin(phase + np.pi),
            'knee_r': 0.1 + 1.0 * (0.5 + 0.5 * np.sin(phase + 1.1)) ** 2,
            'knee_l': 0.1 + 1.0 * (0.5 + 0.5 * np.sin(phase + np.pi + 1.1)) ** 2,
            'hip_abd_r': 0.05 + zeros, 'hip_abd_l': 0.05 + zeros,
            'sh_flex_r': -0.9 * stride * np.sin(phase), 'sh_flex_l': 0.9 * stride * np.sin(phase),
            'sh_abd_r': 0.12 + zeros, 'sh_abd_l': 0.12 + zeros,
            'sh_rot_r': zeros, 'sh_rot_l': zeros,
            'elbow_r': 0.3 + 0.25 * (0.5 - 0.5 * np.sin(phase)),
            'elbow_l': 0.3 + 0.25 * (0.5 + 0.5 * np.sin(phase)),
            'lean': 0.06 + zeros, 'side': 0.03 * np.sin(phase), 'twist': 0.12 * np.sin(phase),
            'roll': 0.05 * np.sin(phase),
            'head_pitch': _smooth(rng, t, -0.1, 0.25), 'head_yaw': _smooth(rng, t, -0.5, 0.5),
        }
    elif motion == 'wave':
        wave = 2 * np.pi * rng.uniform(1.2, 1.8) * t
        angles = {
            'x': _smooth(rng, t, -0.1, 0.1, 0.2) * distance / 4.0,
            'z': distance + _smooth(rng, t, -0.1, 0.1, 0.2),
            'yaw': _smooth(rng, t, -0.9, 0.9, 0.5),
            'hip_flex_r': _smooth(rng, t, -0.1, 0.2), 'hip_flex_l': _smooth(rng, t, -0.1, 0.2),
            'knee_r': _smooth(rng, t, 0.02, 0.3), 'knee_l': _smooth(rng, t, 0.02, 0.3),
            'hip_abd_r': _smooth(rng, t, 0.0, 0.15), 'hip_abd_l': _smooth(rng, t, 0.0, 0.15),
            'sh_flex_r': _smooth(rng, t, 0.0, 0.5), 'sh_abd_r': 1.5 + 0.25 * np.sin(0.5 * wave),
            'sh_rot_r': 1.3 + zeros, 'elbow_r': 1.0 + 0.5 * np.sin(wave),
            'sh_flex_l': _smooth(rng, t, -0.3, 0.8), 'sh_abd_l': _smooth(rng, t, 0.05, 0.5),
            'sh_rot_l': zeros, 'elbow_l': _smooth(rng, t, 0.1, 1.2),
            'lean': _smooth(rng, t, -0.05, 0.15), 'side': _smooth(rng, t, -0.1, 0.1),
            'twist': _smooth(rng, t, -0.2, 0.2), 'roll': _smooth(rng, t, -0.05, 0.05),
            'head_pitch': _smooth(rng, t, -0.2, 0.3), 'head_yaw': _smooth(rng, t, -0.6, 0.6),
        }
    elif motion == 'turn':
        step = 2 * np.pi * rng.uniform(0.9, 1.2) * t
        omega = rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 0.9)     # rad/s, about 8 s a turn
        angles = {
            'x': _smooth(rng, t, -0.15, 0.15, 0.2) * distance / 4.0,
            'z': distance + _smooth(rng, t, -0.15, 0.15, 0.2),
            'yaw': rng.uniform(0, 2 * np.pi) + omega * t + _smooth(rng, t, -0.4, 0.4),
            'hip_flex_r': 0.05 + 0.3 * np.maximum(0.0, np.sin(step)),
            'hip_flex_l': 0.05 + 0.3 * np.maximum(0.0, np.sin(step + np.pi)),
            'knee_r': 0.08 + 0.6 * np.maximum(0.0, np.sin(step)),
            'knee_l': 0.08 + 0.6 * np.maximum(0.0, np.sin(step + np.pi)),
            'hip_abd_r': _smooth(rng, t, 0.0, 0.25), 'hip_abd_l': _smooth(rng, t, 0.0, 0.25),
            'sh_flex_r': _smooth(rng, t, -0.6, 1.8), 'sh_flex_l': _smooth(rng, t, -0.6, 1.8),
            'sh_abd_r': _smooth(rng, t, 0.05, 1.5), 'sh_abd_l': _smooth(rng, t, 0.05, 1.5),
            'sh_rot_r': _smooth(rng, t, -0.3, 0.8), 'sh_rot_l': _smooth(rng, t, -0.3, 0.8),
            'elbow_r': _smooth(rng, t, 0.05, 1.9), 'elbow_l': _smooth(rng, t, 0.05, 1.9),
            'lean': _smooth(rng, t, -0.1, 0.45), 'side': _smooth(rng, t, -0.2, 0.2),
            'twist': _smooth(rng, t, -0.4, 0.4), 'roll': _smooth(rng, t, -0.08, 0.08),
            'head_pitch': _smooth(rng, t, -0.3, 0.5), 'head_yaw': _smooth(rng, t, -0.8, 0.8),
        }
    else:
        raise ValueError(f'unknown motion {motion!r}; choose one of {", ".join(MOTIONS)}')
    return angles


def _free_angles(t: np.ndarray, distance: float, rng: np.random.Generator) -> dict:
    """Return free, varied movement over most of every joint's range (squats, reaches)."""
    angles = {'x': _smooth(rng, t, -0.5, 0.5, 0.3) * distance / 4.0,
              'z': distance + _smooth(rng, t, -0.4, 0.4, 0.3) * distance / 4.0,
              'yaw': _smooth(rng, t, -2.5, 2.5, 0.4)}
    for side in ('r', 'l'):
        angles[f'hip_flex_{side}'] = _smooth(rng, t, -0.3, 1.4)
        angles[f'knee_{side}'] = _smooth(rng, t, 0.05, 1.8)
        angles[f'hip_abd_{side}'] = _smooth(rng, t, -0.1, 0.6)
        angles[f'sh_flex_{side}'] = _smooth(rng, t, -0.8, 2.8)
        angles[f'sh_abd_{side}'] = _smooth(rng, t, 0.0, 2.6)
        angles[f'sh_rot_{side}'] = _smooth(rng, t, -0.5, 1.4)
        angles[f'elbow_{side}'] = _smooth(rng, t, 0.05, 2.3)
    for name, (low, high) in LIMITS.items():
        if name in ('lean', 'side', 'twist', 'head_pitch', 'head_yaw', 'roll'):
            angles[name] = _smooth(rng, t, 0.8 * low, 0.8 * high)
    return angles


def _human_joints(angles: dict, lengths: Mapping[str, float]) -> dict:
    """Forward kinematics of the h36m17 body; returns joint name -> (T, 3), plus frames."""
    L = lengths
    n = len(angles['yaw'])
    a = {key: _clip(key.rsplit('_', 1)[0] if key.endswith(('_r', '_l')) else key, value)
         if key not in ('x', 'z', 'yaw') else value for key, value in angles.items()}
    yaw = a['yaw']
    forward = np.stack([np.sin(yaw), np.zeros(n), -np.cos(yaw)], -1)
    up = np.broadcast_to([0.0, -1.0, 0.0], (n, 3))
    right = np.cross(forward, up)
    body = np.stack([right, up, forward], -1)               # columns: right, up, forward
    pelvis_frame = body @ _rz(a['roll'])
    lower = pelvis_frame @ _ry(0.5 * a['twist']) @ _rx(0.5 * a['lean']) @ _rz(0.5 * a['side'])
    torso = pelvis_frame @ _ry(a['twist']) @ _rx(a['lean']) @ _rz(a['side'])
    head_frame = torso @ _ry(a['head_yaw']) @ _rx(a['head_pitch'])
    down = [0.0, -1.0, 0.0]
    j = {'pelvis': np.zeros((n, 3))}
    for side, sign in (('r', 1.0), ('l', -1.0)):
        j[f'{side}_hip'] = L[f'pelvis-{side}_hip'] * _apply(pelvis_frame, [sign, 0.0, 0.0])
        thigh = pelvis_frame @ _rz(sign * a[f'hip_abd_{side}']) @ _rx(-a[f'hip_flex_{side}'])
        j[f'{side}_knee'] = j[f'{side}_hip'] + L[f'{side}_hip-{side}_knee'] * _apply(thigh, down)
        shank = thigh @ _rx(a[f'knee_{side}'])
        j[f'{side}_ankle'] = (j[f'{side}_knee']
                              + L[f'{side}_knee-{side}_ankle'] * _apply(shank, down))
    j['spine'] = L['pelvis-spine'] * _apply(lower, [0.0, 1.0, 0.0])
    j['thorax'] = j['spine'] + L['spine-thorax'] * _apply(torso, [0.0, 1.0, 0.0])
    neck_frame = torso @ _rx(0.2 + 0.5 * a['head_pitch'])   # the neck flexes with the head
    j['neck'] = j['thorax'] + L['thorax-neck'] * _apply(neck_frame, [0.0, 1.0, 0.0])
    j['head'] = j['neck'] + L['neck-head'] * _apply(head_frame @ _rx(np.full(n, -0.25)),
                                                    [0.0, 1.0, 0.0])
    for side, sign in (('r', 1.0), ('l', -1.0)):
        j[f'{side}_shoulder'] = j['thorax'] + L[f'thorax-{side}_shoulder'] * _apply(
            torso, [sign, 0.0, 0.0])
        upper = (torso @ _rz(sign * a[f'sh_abd_{side}']) @ _rx(-a[f'sh_flex_{side}'])
                 @ _ry(sign * a[f'sh_rot_{side}']))
        j[f'{side}_elbow'] = (j[f'{side}_shoulder']
                              + L[f'{side}_shoulder-{side}_elbow'] * _apply(upper, down))
        fore = upper @ _rx(-a[f'elbow_{side}'])
        j[f'{side}_wrist'] = (j[f'{side}_elbow']
                              + L[f'{side}_elbow-{side}_wrist'] * _apply(fore, down))
    # stand on the floor: the lower ankle touches it (camera CAMERA_HEIGHT above the floor)
    lowest = np.maximum(j['r_ankle'][:, 1], j['l_ankle'][:, 1])
    offset = np.stack([a['x'], CAMERA_HEIGHT - ANKLE_HEIGHT - lowest, a['z']], -1)
    joints = {name: p + offset for name, p in j.items()}
    return {'joints': joints, 'head_frame': head_frame, 'pelvis_frame': pelvis_frame,
            'angles': a}


# Joints of other human models placed on the h36m17 body: name -> (anchor, frame, offset in
# that frame's (right, up, forward) axes, metres). Names are matched lower-case without '_'.
_HUMAN_NAMES = {
    'pelvis': ('pelvis', None, None), 'midhip': ('pelvis', None, None),
    'hip': ('pelvis', None, None), 'root': ('pelvis', None, None),
    'spine': ('spine', None, None), 'thorax': ('thorax', None, None),
    'neck': ('thorax', None, None), 'head': ('head', None, None),
    'headtop': ('head', None, None),
    'nose': ('neck', 'head', (0.0, -0.01, 0.06)),
    'reye': ('neck', 'head', (0.032, 0.025, 0.035)),
    'leye': ('neck', 'head', (-0.032, 0.025, 0.035)),
    'rear': ('neck', 'head', (0.075, 0.01, -0.04)),
    'lear': ('neck', 'head', (-0.075, 0.01, -0.04)),
    'rbigtoe': ('r_ankle', 'pelvis', (-0.02, -0.06, 0.16)),
    'rsmalltoe': ('r_ankle', 'pelvis', (0.04, -0.06, 0.13)),
    'rheel': ('r_ankle', 'pelvis', (0.0, -0.07, -0.06)),
    'lbigtoe': ('l_ankle', 'pelvis', (0.02, -0.06, 0.16)),
    'lsmalltoe': ('l_ankle', 'pelvis', (-0.04, -0.06, 0.13)),
    'lheel': ('l_ankle', 'pelvis', (0.0, -0.07, -0.06)),
}
for _side in ('r', 'l'):
    for _joint in ('hip', 'knee', 'ankle', 'shoulder', 'elbow', 'wrist'):
        _HUMAN_NAMES[f'{_side}{_joint}'] = (f'{_side}_{_joint}', None, None)
_HUMAN_NAMES.update({'rfoot': ('r_ankle', None, None), 'lfoot': ('l_ankle', None, None)})
for _name in list(_HUMAN_NAMES):
    if _name[0] in 'rl' and _name[1:] in ('hip', 'knee', 'ankle', 'shoulder', 'elbow', 'wrist',
                                          'eye', 'ear', 'bigtoe', 'smalltoe', 'heel', 'foot'):
        _HUMAN_NAMES[('right' if _name[0] == 'r' else 'left') + _name[1:]] = _HUMAN_NAMES[_name]


def _human_key(name: str) -> str:
    return name.lower().replace('_', '').replace('-', '').replace(' ', '')


def is_human(skeleton: Skeleton) -> bool:
    """Tell whether every joint of ``skeleton`` has a human name the generator knows."""
    keys = [_human_key(n) for n in skeleton.joint_names]
    return all(k in _HUMAN_NAMES for k in keys) and len(set(keys)) == len(keys)


@lru_cache(maxsize=1)
def _h36m17() -> Skeleton:
    return load_skeleton('h36m17')


def _is_h36m17(skeleton: Skeleton) -> bool:
    h36m = _h36m17()
    return (skeleton.joint_names == h36m.joint_names
            and {frozenset(p) for p in skeleton.part_joints}
            == {frozenset(p) for p in h36m.part_joints})


def _human_targets(skeleton: Skeleton, body: dict) -> np.ndarray:
    """Return (T, J, 3) positions of every joint of ``skeleton`` on the h36m17 body."""
    if _is_h36m17(skeleton):
        return np.stack([body['joints'][name] for name in skeleton.joint_names], axis=1)
    frames = {'head': body['head_frame'], 'pelvis': body['pelvis_frame']}
    out = []
    for name in skeleton.joint_names:
        anchor, frame, offset = _HUMAN_NAMES[_human_key(name)]
        position = body['joints'][anchor]
        if frame is not None:
            position = position + _apply(frames[frame], offset)
        out.append(position)
    return np.stack(out, axis=1)


def _fk_along(skeleton: Skeleton, lengths: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Pose exact-length parts along the directions of ``targets``, top-down from the root."""
    joints = np.empty_like(targets)
    joints[:, skeleton.reference] = targets[:, skeleton.reference]
    for k in skeleton.topdown:
        s, e = skeleton.part_start[k], skeleton.part_end[k]
        vector = targets[:, e] - targets[:, s]
        norm = np.linalg.norm(vector, axis=1, keepdims=True)
        fallback = np.broadcast_to([0.0, -1.0, 0.0], vector.shape)
        direction = np.where(norm > 1e-9, vector / np.maximum(norm, 1e-300), fallback)
        joints[:, e] = joints[:, s] + lengths[k] * direction
    return joints


def human_lengths(skeleton: Skeleton) -> np.ndarray:
    """Return (P,) part lengths of the synthetic adult for any human-named skeleton."""
    if _is_h36m17(skeleton):
        return _part_lengths(skeleton, dict(zip(H36M_PART_NAMES, HUMAN_LENGTHS_H36M)))
    if not is_human(skeleton):
        raise ValueError(f'skeleton {skeleton.name!r} has joints without a known human name')
    rest = {key: np.zeros(1) for key in _human_angles('walk', np.zeros(1), 4.0,
                                                      np.random.default_rng(0))}
    rest['z'] = rest['z'] + 4.0
    body = _human_joints(rest, dict(zip(H36M_PART_NAMES, HUMAN_LENGTHS_H36M)))
    targets = _human_targets(skeleton, body)[0]
    vectors = targets[skeleton.part_end] - targets[skeleton.part_start]
    return np.maximum(np.linalg.norm(vectors, axis=1), 0.01)


# --- the generic jointed object ----------------------------------------------------------

def _generic_motion(skeleton: Skeleton, lengths: np.ndarray, t: np.ndarray, motion: str,
                    distance: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth random rotations of every part relative to its parent, within GENERIC_SWING."""
    n, P = len(t), skeleton.num_parts
    # rest layout: the root's parts fan out around it, later siblings fan about their parent
    rest = [None] * P
    root_parts = [k for k in skeleton.topdown if skeleton.parent_part[k] < 0]
    for i, k in enumerate(root_parts):
        rest[k] = (2 * np.pi * i / len(root_parts), rng.uniform(-0.3, 0.3))
    for k in skeleton.topdown:
        if rest[k] is None:
            siblings = skeleton.children_parts(skeleton.parent_part[k])
            i = siblings.index(k)
            fan = 0.0 if len(siblings) == 1 else np.linspace(-0.8, 0.8, len(siblings))[i]
            rest[k] = (fan, rng.uniform(-0.3, 0.3))
    phase = 2 * np.pi * rng.uniform(0.5, 1.0) * t
    swing = {}
    for k in range(P):
        if motion == 'walk':
            p = rng.uniform(0, 2 * np.pi)
            swing[k] = (GENERIC_SWING * np.sin(phase + p), 0.3 * GENERIC_SWING * np.cos(phase + p))
        else:
            speed = 1.5 if motion == 'mixed' else 1.0
            scale = 0.5 if motion in ('wave', 'turn') else 1.0
            swing[k] = (_smooth(rng, t, -1, 1, speed) * GENERIC_SWING * scale,
                        _smooth(rng, t, -1, 1, speed) * GENERIC_SWING * scale)
    frames = [None] * P
    local = np.zeros((n, skeleton.num_joints, 3))
    identity = np.broadcast_to(np.eye(3), (n, 3, 3))
    for k in skeleton.topdown:
        parent = skeleton.parent_part[k]
        base = identity if parent < 0 else frames[parent]
        fan, tilt = rest[k]
        a, b = swing[k]
        frames[k] = base @ _rz(np.full(n, fan) + a) @ _rx(np.full(n, tilt) + b)
        local[:, skeleton.part_end[k]] = (local[:, skeleton.part_start[k]]
                                          + lengths[k] * _apply(frames[k], [0.0, 1.0, 0.0]))
    # upright: the longest extent of the mean pose along -y (up), centred on the root path
    mean_pose = local.mean(axis=0)
    centred = mean_pose - mean_pose.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt.copy()
    if np.linalg.det(axes) < 0:
        axes[2] = -axes[2]
    upright = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).T @ axes
    if motion in ('turn', 'mixed'):
        yaw = rng.uniform(0, 2 * np.pi) + rng.choice([-1, 1]) * 0.7 * t
    else:
        yaw = _smooth(rng, t, -0.6, 0.6, 0.5)
    posed = np.einsum('tij,jk,tnk->tni', _ry(yaw), upright, local - mean_pose.mean(axis=0))
    if motion in ('walk', 'mixed'):
        x = _smooth(rng, t, -0.25, 0.25, 0.4) * distance
        z = distance + _smooth(rng, t, -0.12, 0.12, 0.4) * distance
    else:
        x, z = np.zeros(n), np.full(n, distance)
    return posed + np.stack([x, np.zeros(n), z], -1)[:, None, :]


# --- public generators -------------------------------------------------------------------

def make_motion(skeleton: Skeleton, lengths: Lengths, n_frames: int, fps: float = 30.0,
                motion: str = 'walk', distance: float = 4.0, seed: int = 0) -> np.ndarray:
    """
    Return (T, J, 3) joint positions (optical frame) of ``skeleton`` moving with exact lengths.

    ``lengths``: (P,) in the model's part order, or a mapping 'start-end' name -> metres.
    ``motion``: 'walk' (a figure-eight across and toward the camera, arms swinging), 'wave',
    'turn' (turning in place), 'mixed' (a smooth blend of those and free movement). The object
    stands upright (head toward -y) about ``distance`` m in front of the camera.
    """
    if motion not in MOTIONS:
        raise ValueError(f'unknown motion {motion!r}; choose one of {", ".join(MOTIONS)}')
    if int(n_frames) < 1 or not fps > 0 or not distance > 0:
        raise ValueError('need n_frames >= 1, fps > 0 and distance > 0')
    part_lengths = _part_lengths(skeleton, lengths)
    rng = np.random.default_rng(seed)
    t = np.arange(int(n_frames)) / float(fps)
    if _is_h36m17(skeleton) or is_human(skeleton):
        body = _human_joints(_human_angles(motion, t, float(distance), rng),
                             dict(zip(H36M_PART_NAMES, HUMAN_LENGTHS_H36M)))
        targets = _human_targets(skeleton, body)
        joints = _fk_along(skeleton, part_lengths, targets)
    else:
        joints = _generic_motion(skeleton, part_lengths, t, motion, float(distance), rng)
    error = part_length_error(skeleton, joints, part_lengths)
    assert error < 1e-12, f'forward kinematics broke a part length by {error} m'
    assert np.all(joints[..., 2] > 0.0), 'the object went behind the camera'
    return joints


def part_length_error(skeleton: Skeleton, joints3d: np.ndarray, lengths: Lengths) -> float:
    """Return the largest |part length - given length| (m) over all frames and parts."""
    expected = _part_lengths(skeleton, lengths)
    joints3d = np.asarray(joints3d, dtype=float).reshape(-1, skeleton.num_joints, 3)
    actual = np.linalg.norm(joints3d[:, skeleton.part_end] - joints3d[:, skeleton.part_start],
                            axis=-1)
    return float(np.max(np.abs(actual - expected))) if actual.size else 0.0


def default_camera(width: int = 1280, height: int = 720, f: float = 1100.0,
                   distorted: bool = False,
                   projection: str = 'perspective') -> tuple[CameraInfoData, CameraModel]:
    """
    Return a CameraInfo copy and its model: principal point at the image centre.

    ``distorted=True`` adds a plumb_bob lens of a typical wide webcam (barrel, k1 = -0.28).
    """
    k = (float(f), 0.0, width / 2.0, 0.0, float(f), height / 2.0, 0.0, 0.0, 1.0)
    d = (-0.28, 0.09, 0.0008, -0.0005, -0.012) if distorted else (0.0,) * 5
    info = CameraInfoData(
        width=int(width), height=int(height), distortion_model='plumb_bob', d=d, k=k,
        r=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        p=(float(f), 0.0, width / 2.0, 0.0, 0.0, float(f), height / 2.0, 0.0,
           0.0, 0.0, 1.0, 0.0))
    return info, CameraModel.from_camera_info(info, projection=projection)


def observe(camera: CameraModel, joints3d: np.ndarray, noise_px: float = 0.0,
            occlusion: float = 0.0, seed: int = 0,
            reference: Union[int, Skeleton] = 0,
            clip_to_image: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return what a detector and a depth sensor would report for ``joints3d`` (T, J, 3).

    Returns pixels (T, J, 2) (raw, distorted as the camera distorts), confidences (T, J) and
    reference_depths (T,) (z of the reference joint: index ``reference`` or the skeleton's
    reference; the default 0 is h36m17's pelvis). ``noise_px``: Gaussian pixel noise sigma;
    ``occlusion``: probability that a non-reference joint is missing in a frame (NaN pixel,
    confidence 0); ``clip_to_image``: joints outside the image are missing too.
    """
    joints3d = np.asarray(joints3d, dtype=float)
    if joints3d.ndim == 2:
        joints3d = joints3d[None]
    ref = reference.reference if isinstance(reference, Skeleton) else int(reference)
    n_frames, n_joints, _ = joints3d.shape
    depths = joints3d[:, ref, 2].copy()
    if camera.projection == 'orthographic':
        pixels = np.stack([camera.project(frame, z0) for frame, z0 in zip(joints3d, depths)])
    else:
        pixels = camera.project(joints3d)
    rng = np.random.default_rng(seed)
    if noise_px > 0.0:
        pixels = pixels + rng.normal(scale=float(noise_px), size=pixels.shape)
    missing = ~np.all(np.isfinite(pixels), axis=-1)
    if occlusion > 0.0:
        hidden = rng.random((n_frames, n_joints)) < float(occlusion)
        hidden[:, ref] = False
        missing |= hidden
    if clip_to_image:
        missing |= ~camera.contains(np.nan_to_num(pixels, nan=-1.0))
    pixels[missing] = np.nan
    confidences = np.where(missing, 0.0, 1.0)
    return pixels, confidences, depths


def perpendicular_views(skeleton: Skeleton, lengths: Lengths, distance: float = 4.0,
                        seed: int = 0, projection: str = 'perspective',
                        motion: str = 'turn',
                        frames_per_part: int = 1) -> tuple[np.ndarray, tuple[int, ...]]:
    """
    Return the theorem case of Webb (1980): (joints (N, J, 3), parts (N,)).

    Frame i shows part ``parts[i]`` exactly perpendicular to the viewing ray of its end joint
    (the angle origin-end-start is 90 degrees; for ``projection='orthographic'`` the part is
    perpendicular to the optical axis). Parts come in ``skeleton.topdown`` order, so every
    part is seen so after all parts above it; each part ``frames_per_part`` times in a row.
    The poses are frames of ``make_motion(..., motion)`` with the part turned side-on (its
    subtree moved along), so all lengths stay exact. Feed the frames to a solver in order,
    e.g. ``pixels, conf, depths = observe(camera, joints, reference=skeleton)``.
    """
    part_lengths = _part_lengths(skeleton, lengths)
    order = tuple(k for k in skeleton.topdown for _ in range(int(frames_per_part)))
    base = make_motion(skeleton, part_lengths, max(len(order), 1) * 7, fps=10.0,
                       motion=motion, distance=distance, seed=seed)[::7][:len(order)]
    rng = np.random.default_rng(seed + 1)
    joints = base.copy()
    for i, k in enumerate(order):
        s, e = skeleton.part_start[k], skeleton.part_end[k]
        start, end = joints[i, s], joints[i, e]
        current = (end - start) / part_lengths[k]
        if projection == 'orthographic':
            axis = np.array([0.0, 0.0, 1.0])
            ratio = 0.0
        else:
            axis = start / np.linalg.norm(start)
            ratio = part_lengths[k] / np.linalg.norm(start)
        sideways = current - (current @ axis) * axis
        if np.linalg.norm(sideways) < 1e-6:
            sideways = rng.normal(size=3)
            sideways -= (sideways @ axis) * axis
        sideways /= np.linalg.norm(sideways)
        new_end = start + part_lengths[k] * (-ratio * axis + math.sqrt(1 - ratio ** 2) * sideways)
        moved = [skeleton.part_end[c] for c in skeleton.below[k]] + [e]
        joints[i, moved] += new_end - end
    return joints, order


def perpendicularity(skeleton: Skeleton, joints3d: np.ndarray, part: int,
                     projection: str = 'perspective') -> float:
    """Return cos of the angle origin-end-start of ``part`` (0 when seen exactly side-on)."""
    start = joints3d[skeleton.part_start[part]]
    end = joints3d[skeleton.part_end[part]]
    ray = np.array([0.0, 0.0, 1.0]) if projection == 'orthographic' else end
    return float((end - start) @ ray / (np.linalg.norm(end - start) * np.linalg.norm(ray)))


def reflection_gaps(skeleton: Skeleton, joints3d: np.ndarray,
                    projection: str = 'perspective') -> np.ndarray:
    """
    Return (..., P) each part's end depth minus its ray's closest point to the start (m).

    The sign is the part's side (``true_reflections``); ``joints3d`` is (..., J, 3).
    """
    joints = np.asarray(joints3d, dtype=float)
    start = joints[..., skeleton.part_start, :]
    end = joints[..., skeleton.part_end, :]
    if projection == 'orthographic':  # rays along the optical axis through the ends
        return side_gaps(start, end, end * np.array([1.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    return side_gaps(start, end, np.zeros(3), end / end[..., 2:3])


def true_reflections(skeleton: Skeleton, joints3d: np.ndarray,
                     projection: str = 'perspective',
                     tolerance: float = 1e-9) -> np.ndarray:
    """
    Return the oracle of the theorem, (T, P) (or (P,) for one frame) in {-1, 0, +1}.

    +1: the end joint is farther along its viewing ray than the ray's closest point to the
    start joint, -1 nearer, 0 within ``tolerance`` m (side-on: both reflections coincide).
    This is ``FrameObservation.reflections``.
    """
    gap = reflection_gaps(skeleton, joints3d, projection)
    return np.where(np.abs(gap) <= tolerance, 0.0, np.sign(gap))


def joint_angles(skeleton: Skeleton, joints3d: np.ndarray, part_a: int,
                 part_b: int) -> np.ndarray:
    """Return (T,) angles (rad) between the directions of two parts (e.g. thigh and shank)."""
    joints3d = np.asarray(joints3d, dtype=float).reshape(-1, skeleton.num_joints, 3)
    va = joints3d[:, skeleton.part_end[part_a]] - joints3d[:, skeleton.part_start[part_a]]
    vb = joints3d[:, skeleton.part_end[part_b]] - joints3d[:, skeleton.part_start[part_b]]
    cos = np.sum(_unit(va) * _unit(vb), -1)
    return np.arccos(np.clip(cos, -1.0, 1.0))
