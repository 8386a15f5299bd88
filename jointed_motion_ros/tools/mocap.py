"""
Real human motion capture (CMU Graphics Lab Motion Capture Database) for tests and benchmarks.

Plain Python + numpy, no ROS. Three layers:

* parsers and forward kinematics: ASF/AMC (CMU's own format) and BVH, giving the positions of
  the stored joints ``STORED_JOINTS`` (the ``h36m17`` joints plus the two toes) in metres;
* the committed data file ``data/mocap/cmu_mocap.npz`` (built by ``build``, read by
  ``load_clips``): joints at 30 fps in a z-up world frame, int16 millimetres;
* views and presets: ``derive_points`` adds heels, big/small toes and face points
  (approximations, documented there), ``to_optical`` puts a clip in front of a camera
  (REP 103 optical frame, a proper rotation: never a mirror) and ``to_preset`` reorders the
  joints for ``h36m17``, ``coco17`` or ``body25``.

CMU subjects 05, 94 and 131 and anything from the repositories ``CreativeInquiry/BVH-Examples``
and ``mrdoob/three.js`` are reserved for outside checks: ``build`` refuses them.

Rebuild: ``python -m jointed_motion_ros.tools.mocap build --amc-git DIR --bvh-git DIR
--prior-git DIR ...``
(see ``data/mocap/README.md``).
"""

import argparse
import csv
from dataclasses import dataclass
from pathlib import Path
import re
import subprocess
import sys
from typing import Iterable, Optional, Sequence

import numpy as np

FPS = 30.0
INCH = 0.0254
RESERVED_SUBJECTS = frozenset({5, 94, 131})
RESERVED_REPOS = ('creativeinquiry/bvh-examples', 'mrdoob/three.js')
STORED_JOINTS = ('pelvis', 'r_hip', 'r_knee', 'r_ankle', 'l_hip', 'l_knee', 'l_ankle',
                 'spine', 'thorax', 'neck', 'head', 'l_shoulder', 'l_elbow', 'l_wrist',
                 'r_shoulder', 'r_elbow', 'r_wrist', 'r_toe', 'l_toe')
DERIVED_JOINTS = ('r_heel', 'l_heel', 'r_big_toe', 'r_small_toe', 'l_big_toe', 'l_small_toe',
                  'nose', 'l_eye', 'r_eye', 'l_ear', 'r_ear')
ALL_JOINTS = STORED_JOINTS + DERIVED_JOINTS
# Rigid parts of the stored joints: one mocap bone each (rigid by construction).
RIGID_PARTS = (('pelvis', 'r_hip'), ('r_hip', 'r_knee'), ('r_knee', 'r_ankle'),
               ('pelvis', 'l_hip'), ('l_hip', 'l_knee'), ('l_knee', 'l_ankle'),
               ('r_ankle', 'r_toe'), ('l_ankle', 'l_toe'), ('pelvis', 'spine'),
               ('thorax', 'l_shoulder'), ('l_shoulder', 'l_elbow'), ('l_elbow', 'l_wrist'),
               ('thorax', 'r_shoulder'), ('r_shoulder', 'r_elbow'), ('r_elbow', 'r_wrist'))
# Parts spanning a real spine or neck joint: they bend a little (a real person's spine does).
BENDING_PARTS = (('spine', 'thorax'), ('thorax', 'neck'), ('neck', 'head'))
DEFAULT_DATA = Path(__file__).resolve().parents[2] / 'data' / 'mocap' / 'cmu_mocap.npz'
# Y-up (CMU / BVH worlds) to the stored z-up world: x' = x, y' = -z, z' = y (det +1).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

# CMU ASF bone whose distal end is each stored joint ('root' is the root position).
ASF_JOINT_BONES = {
    'pelvis': 'root', 'r_hip': 'rhipjoint', 'r_knee': 'rfemur', 'r_ankle': 'rtibia',
    'l_hip': 'lhipjoint', 'l_knee': 'lfemur', 'l_ankle': 'ltibia', 'spine': 'lowerback',
    'thorax': 'thorax', 'neck': 'lowerneck', 'head': 'head', 'l_shoulder': 'lclavicle',
    'l_elbow': 'lhumerus', 'l_wrist': 'lradius', 'r_shoulder': 'rclavicle',
    'r_elbow': 'rhumerus', 'r_wrist': 'rradius', 'r_toe': 'rfoot', 'l_toe': 'lfoot'}
# iClone Character Creator rig (the DragonForgedTheArtist/IClone-CMU-Mocap BVH files): the
# joint whose origin is each stored joint, plus an offset (cm) in that joint's own frame.
ICLONE_JOINTS = {
    'pelvis': ('CC_Base_Hip', (0.0, 0.0, 0.0)), 'r_hip': ('CC_Base_R_Thigh', (0.0, 0.0, 0.0)),
    'r_knee': ('CC_Base_R_Calf', (0.0, 0.0, 0.0)), 'r_ankle': ('CC_Base_R_Foot', (0.0, 0.0, 0.0)),
    'l_hip': ('CC_Base_L_Thigh', (0.0, 0.0, 0.0)), 'l_knee': ('CC_Base_L_Calf', (0.0, 0.0, 0.0)),
    'l_ankle': ('CC_Base_L_Foot', (0.0, 0.0, 0.0)), 'spine': ('CC_Base_Hip', (0.0, 12.5, 3.0)),
    'thorax': ('CC_Base_Spine02', (0.0, 21.0, 0.0)),
    'neck': ('CC_Base_NeckTwist02', (0.0, 0.0, 0.0)),
    'head': ('CC_Base_Head', (1.0, 17.0, 0.0)),
    'l_shoulder': ('CC_Base_L_Upperarm', (0.0, 0.0, 0.0)),
    'l_elbow': ('CC_Base_L_Forearm', (0.0, 0.0, 0.0)),
    'l_wrist': ('CC_Base_L_Hand', (0.0, 0.0, 0.0)),
    'r_shoulder': ('CC_Base_R_Upperarm', (0.0, 0.0, 0.0)),
    'r_elbow': ('CC_Base_R_Forearm', (0.0, 0.0, 0.0)),
    'r_wrist': ('CC_Base_R_Hand', (0.0, 0.0, 0.0)),
    'r_toe': ('CC_Base_R_ToeBase', (0.0, 0.0, 0.0)),
    'l_toe': ('CC_Base_L_ToeBase', (0.0, 0.0, 0.0))}
# Bruce Hahne's "Daz-friendly" BVH release of CMU (cgspeed): every subject on one fixed DAZ
# figure, y up, z forward, x the figure's left, offsets in centimetres (a file rescaled to other
# units is brought back by its hip-to-abdomen offset, DAZ_ABDOMEN_CM). The joint whose frame
# holds each stored joint, and the point (cm) in that frame, placed where CMU's own skeletons
# have the landmark: the pelvis 10 cm above the hip joints and 4 cm behind them, the spine point
# 11.5 cm from the pelvis towards a point 3.5 cm above the abdomen joint (one rigid bone that
# turns with the abdomen, as CMU's lowerback does; DAZ_SPINE_CM), the neck at the skull base,
# the head at the top of the skull, the toes at the foot's end. The figure's shoulder joints
# are only 11.5 cm from its midline (CMU's people: 18-20 cm), so the thorax sits 6 cm below its
# collar bones, which keeps each shoulder's direction from the thorax (20 degrees above level)
# as in CMU's skeletons.
DAZ_ABDOMEN_CM = 20.70103  # |(0, 20.6881, -0.73152)|, the hip-to-abdomen offset
DAZ_SPINE_CM = 11.5
DAZ_JOINTS = {
    'pelvis': ('hip', (0.0, 12.6, -5.0)), 'r_hip': ('rThigh', (0.0, 0.0, 0.0)),
    'r_knee': ('rShin', (0.0, 0.0, 0.0)), 'r_ankle': ('rFoot', (0.0, 0.0, 0.0)),
    'l_hip': ('lThigh', (0.0, 0.0, 0.0)), 'l_knee': ('lShin', (0.0, 0.0, 0.0)),
    'l_ankle': ('lFoot', (0.0, 0.0, 0.0)), 'spine': ('abdomen', (0.0, 3.5, -3.7)),
    'thorax': ('chest', (0.0, 13.1, -4.9)), 'neck': ('head', (0.24, 0.0, 0.0)),
    'head': ('head', (0.24, 18.5, 1.0)),
    'l_shoulder': ('lShldr', (0.0, 0.0, 0.0)), 'l_elbow': ('lForeArm', (0.0, 0.0, 0.0)),
    'l_wrist': ('lHand', (0.0, 0.0, 0.0)),
    'r_shoulder': ('rShldr', (0.0, 0.0, 0.0)), 'r_elbow': ('rForeArm', (0.0, 0.0, 0.0)),
    'r_wrist': ('rHand', (0.0, 0.0, 0.0)),
    'r_toe': ('rFoot', (-1.12, -3.70, 12.10)), 'l_toe': ('lFoot', (1.12, -3.70, 12.10))}
# Preset joint name -> our joint name (h36m17 uses our names directly).
PRESET_NAMES = {
    'Nose': 'nose', 'Neck': 'thorax', 'RShoulder': 'r_shoulder', 'RElbow': 'r_elbow',
    'RWrist': 'r_wrist', 'LShoulder': 'l_shoulder', 'LElbow': 'l_elbow', 'LWrist': 'l_wrist',
    'MidHip': 'pelvis', 'RHip': 'r_hip', 'RKnee': 'r_knee', 'RAnkle': 'r_ankle',
    'LHip': 'l_hip', 'LKnee': 'l_knee', 'LAnkle': 'l_ankle', 'REye': 'r_eye', 'LEye': 'l_eye',
    'REar': 'r_ear', 'LEar': 'l_ear', 'LBigToe': 'l_big_toe', 'LSmallToe': 'l_small_toe',
    'LHeel': 'l_heel', 'RBigToe': 'r_big_toe', 'RSmallToe': 'r_small_toe', 'RHeel': 'r_heel'}


# ----------------------------------------------------------------------------- rotations

def axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about the x, y or z axis by ``degrees``."""
    a = np.deg2rad(np.asarray(degrees, dtype=float))
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    rows = {'x': ((one, zero, zero), (zero, c, -s), (zero, s, c)),
            'y': ((c, zero, s), (zero, one, zero), (-s, zero, c)),
            'z': ((c, -s, zero), (s, c, zero), (zero, zero, one))}[axis.lower()]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def euler_rotation(order: str, degrees: np.ndarray) -> np.ndarray:
    """Compose ``R = R_order[0] @ R_order[1] @ R_order[2]``, ``degrees[..., k]`` about order[k]."""
    degrees = np.asarray(degrees, dtype=float)
    rot = np.broadcast_to(np.eye(3), degrees.shape[:-1] + (3, 3)).copy()
    for k, axis in enumerate(order):
        rot = rot @ axis_rotation(axis, degrees[..., k])
    return rot


# ----------------------------------------------------------------------------- ASF / AMC

@dataclass
class AsfBone:
    """One ASF bone: unit direction and length (ASF units), axis rotation C and its dofs."""

    name: str
    direction: np.ndarray
    length: float
    axis_rotation: np.ndarray
    dofs: tuple[str, ...]


@dataclass
class Asf:
    """A parsed ASF skeleton: metres per ASF unit, bones, and each bone's children."""

    metres_per_unit: float
    root_axis_rotation: np.ndarray
    bones: dict[str, AsfBone]
    children: dict[str, list[str]]


def _asf_sections(text: str) -> dict[str, list[str]]:
    """Split an ASF file into its ``:keyword`` sections (lines without comments)."""
    sections: dict[str, list[str]] = {}
    current = ''
    for raw in text.splitlines():
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        if line.startswith(':'):
            key, _, rest = line[1:].partition(' ')
            current = key.lower()
            sections[current] = [rest.strip()] if rest.strip() else []
        elif current:
            sections[current].append(line)
    return sections


def _asf_bone(lines: list[str]) -> AsfBone:
    """Parse the lines between one ``begin``/``end`` pair of ``:bonedata``."""
    fields: dict[str, list[str]] = {}
    for line in lines:
        key, *values = line.split()
        fields.setdefault(key.lower(), values)
    axis = fields['axis']
    rotation = euler_rotation(axis[3][::-1].lower(), [float(v) for v in axis[:3]][::-1])
    return AsfBone(name=fields['name'][0],
                   direction=np.array([float(v) for v in fields['direction']]),
                   length=float(fields['length'][0]), axis_rotation=rotation,
                   dofs=tuple(d.lower() for d in fields.get('dof', [])))


def parse_asf(text: str) -> Asf:
    """Parse an ASF skeleton; lengths become metres via ``:units length`` (inches / length)."""
    sections = _asf_sections(text)
    units = dict(line.split()[:2] for line in sections.get('units', []))
    metres_per_unit = INCH / float(units.get('length', '1.0'))
    bones: dict[str, AsfBone] = {}
    block: list[str] = []
    for line in sections['bonedata']:
        if line == 'begin':
            block = []
        elif line == 'end':
            bone = _asf_bone(block)
            bones[bone.name] = bone
        else:
            block.append(line)
    children: dict[str, list[str]] = {}
    for line in sections['hierarchy']:
        if line not in ('begin', 'end'):
            parent, *kids = line.split()
            children.setdefault(parent, []).extend(kids)
    root = {line.split()[0].lower(): line.split()[1:] for line in sections['root']}
    orientation = [float(v) for v in root.get('orientation', ['0', '0', '0'])]
    order = root.get('axis', ['XYZ'])[0].lower()
    root_rotation = euler_rotation(order[::-1], orientation[::-1])
    return Asf(metres_per_unit, root_rotation, bones, children)


def parse_amc(text: str) -> dict[str, np.ndarray]:
    """Parse AMC motion: bone name -> (T, n_values) array of that bone's channel values."""
    values: dict[str, list[list[float]]] = {}
    started = False
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith('#') or line.startswith(':'):
            continue
        if line.isdigit():
            started = True
            continue
        if started:
            name, *numbers = line.split()
            values.setdefault(name, []).append([float(v) for v in numbers])
    lengths = {len(rows) for rows in values.values()}
    if len(lengths) != 1:
        raise ValueError(f'AMC bones have different frame counts: {sorted(lengths)}')
    return {name: np.array(rows, dtype=float) for name, rows in values.items()}


def amc_positions(asf: Asf, motion: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Forward kinematics: each bone's distal end (and 'root'), (T, 3) metres, ASF y-up world."""
    root = motion['root']
    n_frames = root.shape[0]
    c_root = asf.root_axis_rotation
    rot = {'root': c_root @ euler_rotation('zyx', root[:, 5:2:-1]) @ c_root.T}
    pos = {'root': root[:, :3] * asf.metres_per_unit}
    stack = [('root', child) for child in asf.children.get('root', [])]
    while stack:
        parent, name = stack.pop()
        bone = asf.bones[name]
        angles = np.zeros((n_frames, 3))
        if bone.dofs:
            channels = motion.get(name, np.zeros((n_frames, len(bone.dofs))))
            for k, dof in enumerate(bone.dofs):
                if dof in ('rx', 'ry', 'rz'):
                    angles[:, 'xyz'.index(dof[1])] = channels[:, k]
        c = bone.axis_rotation
        rot[name] = rot[parent] @ c @ euler_rotation('zyx', angles[:, ::-1]) @ c.T
        offset = bone.length * asf.metres_per_unit * bone.direction
        pos[name] = pos[parent] + rot[name] @ offset
        stack.extend((name, child) for child in asf.children.get(name, []))
    return pos


def asf_amc_joints(asf_text: str, amc_text: str) -> tuple[np.ndarray, float]:
    """Compute stored joints (T, 19, 3), metres, z-up world, from ASF + AMC text; and the fps."""
    positions = amc_positions(parse_asf(asf_text), parse_amc(amc_text))
    joints = np.stack([positions[ASF_JOINT_BONES[name]] for name in STORED_JOINTS], axis=1)
    return joints @ Y_UP_TO_Z_UP.T, 120.0


# ----------------------------------------------------------------------------- BVH

@dataclass
class Bvh:
    """A parsed BVH file: joint names, parent indices, offsets, channel names, motion."""

    names: list[str]
    parents: list[int]
    offsets: np.ndarray
    channels: list[list[str]]
    motion: np.ndarray
    frame_time: float


def parse_bvh(text: str) -> Bvh:
    """Parse a BVH file (HIERARCHY and MOTION); End Sites are skipped."""
    head, _, motion_text = text.partition('MOTION')
    tokens = head.split()
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    stack: list[int] = []
    i = 0
    while i < len(tokens):
        token = tokens[i]
        if token in ('ROOT', 'JOINT'):
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            i += 2
        elif token == 'End':
            names.append('')
            parents.append(stack[-1])
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            i += 2
        elif token == '{':
            stack.append(len(names) - 1)
            i += 1
        elif token == '}':
            stack.pop()
            i += 1
        elif token == 'OFFSET':
            offsets[stack[-1]] = [float(v) for v in tokens[i + 1:i + 4]]
            i += 4
        elif token == 'CHANNELS':
            count = int(tokens[i + 1])
            channels[stack[-1]] = tokens[i + 2:i + 2 + count]
            i += 2 + count
        else:
            i += 1
    frames = re.search(r'Frames:\s*(\d+)', motion_text)
    frame_time = re.search(r'Frame Time:\s*([0-9.eE+-]+)', motion_text)
    if frames is None or frame_time is None:
        raise ValueError('BVH file without Frames / Frame Time')
    numbers = motion_text[frame_time.end():].split()
    n_frames = int(frames.group(1))
    motion = np.array(numbers, dtype=float).reshape(n_frames, -1)
    keep = [k for k, name in enumerate(names) if name]
    remap = {old: new for new, old in enumerate(keep)}
    return Bvh([names[k] for k in keep], [remap.get(parents[k], -1) for k in keep],
               np.array([offsets[k] for k in keep]), [channels[k] for k in keep], motion,
               float(frame_time.group(1)))


def _channel_starts(bvh: Bvh) -> np.ndarray:
    """Return each joint's first column in the motion (and the total, last)."""
    return np.cumsum([0] + [len(c) for c in bvh.channels])


def bvh_transforms(bvh: Bvh, wanted: Iterable[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Global (rotation (T, 3, 3), position (T, 3)) of the wanted joints and their ancestors."""
    index = {name: k for k, name in enumerate(bvh.names)}
    first_channel = _channel_starts(bvh)
    needed: set[int] = set()
    for name in wanted:
        k = index[name]
        while k >= 0 and k not in needed:
            needed.add(k)
            k = bvh.parents[k]
    n_frames = bvh.motion.shape[0]
    result: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for k in sorted(needed):  # a parent is listed before its children in a BVH
        values = bvh.motion[:, first_channel[k]:first_channel[k + 1]]
        local_pos = np.broadcast_to(bvh.offsets[k], (n_frames, 3)).copy()
        local_rot = np.broadcast_to(np.eye(3), (n_frames, 3, 3)).copy()
        for c, channel in enumerate(bvh.channels[k]):
            axis = channel[0].lower()
            if channel.lower().endswith('position'):
                local_pos[:, 'xyz'.index(axis)] += values[:, c]
            else:
                local_rot = local_rot @ axis_rotation(axis, values[:, c])
        parent = bvh.parents[k]
        if parent < 0:
            result[k] = (local_rot, local_pos)
        else:
            p_rot, p_pos = result[parent]
            result[k] = (p_rot @ local_rot, p_pos + np.einsum('tij,tj->ti', p_rot, local_pos))
    return {bvh.names[k]: result[k] for k in needed}


def _up_axis_to_z(joints: np.ndarray) -> np.ndarray:
    """Proper rotation taking the world axis along which head - ankles points to +z."""
    up = (joints[:, STORED_JOINTS.index('head')]
          - 0.5 * (joints[:, STORED_JOINTS.index('l_ankle')]
                   + joints[:, STORED_JOINTS.index('r_ankle')])).mean(axis=0)
    k = int(np.argmax(np.abs(up)))
    new_z = np.zeros(3)
    new_z[k] = np.sign(up[k])
    new_x = np.zeros(3)
    new_x[(k + 1) % 3] = 1.0
    return np.stack([new_x, np.cross(new_z, new_x), new_z])


def bvh_joints(text: str, joint_map: Optional[dict] = None) -> tuple[np.ndarray, float]:
    """Compute stored joints (T, 19, 3), metres, z-up world, from an iClone-rig BVH; and fps."""
    bvh = parse_bvh(text)
    joints = _rig_joints(bvh, ICLONE_JOINTS if joint_map is None else joint_map)
    return _z_up_metres(joints), 1.0 / bvh.frame_time


def daz_bvh_joints(text: str) -> tuple[np.ndarray, float]:
    """Compute stored joints as ``bvh_joints`` does, from a Daz-friendly BVH (any units)."""
    bvh = parse_bvh(text)
    _to_daz_centimetres(bvh)
    joints = _rig_joints(bvh, DAZ_JOINTS)
    _rigid_spine(joints)
    return _z_up_metres(joints), 1.0 / bvh.frame_time


def _rig_joints(bvh: Bvh, joint_map: dict) -> np.ndarray:
    """Return (T, 19, 3) stored joints in the BVH's own world and units, by ``joint_map``."""
    transforms = bvh_transforms(bvh, [joint for joint, _ in joint_map.values()])
    columns = []
    for name in STORED_JOINTS:
        joint, offset = joint_map[name]
        rot, pos = transforms[joint]
        columns.append(pos + rot @ np.asarray(offset, dtype=float))
    return np.stack(columns, axis=1)


def _z_up_metres(joints: np.ndarray) -> np.ndarray:
    """Return centimetre joints of a BVH world in metres, turned so that the body's up is z."""
    joints = joints * 0.01  # both rigs are in centimetres
    return joints @ _up_axis_to_z(joints).T


def _rigid_spine(joints: np.ndarray) -> None:
    """Put the spine point DAZ_SPINE_CM from the pelvis, towards where DAZ_JOINTS has it."""
    pelvis = joints[:, STORED_JOINTS.index('pelvis')]
    spine = joints[:, STORED_JOINTS.index('spine')]
    along = spine - pelvis
    along /= np.linalg.norm(along, axis=-1, keepdims=True)
    spine[:] = pelvis + DAZ_SPINE_CM * along


def _to_daz_centimetres(bvh: Bvh) -> None:
    """Rescale a Daz-friendly BVH in place to the rig's centimetres (by its abdomen offset)."""
    abdomen = float(np.linalg.norm(bvh.offsets[bvh.names.index('abdomen')]))
    scale = DAZ_ABDOMEN_CM / abdomen
    if abs(scale - 1.0) < 1e-3:
        return
    bvh.offsets *= scale
    first_channel = _channel_starts(bvh)
    for k, channels in enumerate(bvh.channels):
        for c, channel in enumerate(channels):
            if channel.lower().endswith('position'):
                bvh.motion[:, first_channel[k] + c] *= scale


# ----------------------------------------------------------------------------- derived points

def _unit(v: np.ndarray) -> np.ndarray:
    """Normalise the last axis (zero vectors stay zero)."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(norm > 1e-12, norm, 1.0)


def _foot_points(knee: np.ndarray, ankle: np.ndarray, toe: np.ndarray,
                 left: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heel, big toe and small toe of one foot, rigid in the foot's frame."""
    forward = _unit(toe - ankle)
    leg = knee - ankle
    up = _unit(leg - np.sum(leg * forward, axis=-1, keepdims=True) * forward)
    lateral = np.cross(up, forward) * (1.0 if left else -1.0)  # points away from the body
    heel = ankle - 0.055 * up - 0.045 * forward
    big_toe = toe + 0.045 * forward - 0.020 * lateral - 0.010 * up
    small_toe = toe + 0.020 * forward + 0.035 * lateral - 0.010 * up
    return heel, big_toe, small_toe


def _face_points(joints: np.ndarray) -> list[np.ndarray]:
    """Nose, eyes and ears, rigid in a head frame (up: neck to head; forward: the torso's)."""
    j = {name: joints[..., k, :] for k, name in enumerate(STORED_JOINTS)}
    up = _unit(j['head'] - j['neck'])
    left = j['l_shoulder'] - j['r_shoulder']
    forward = _unit(np.cross(left, up))
    left = np.cross(up, forward)
    centre = j['head'] - 0.11 * up  # about eye height, on the head's axis
    nose = centre + 0.10 * forward - 0.035 * up
    eyes = [centre + 0.075 * forward + side * 0.032 * left for side in (1.0, -1.0)]
    ears = [centre + 0.005 * forward - 0.01 * up + side * 0.075 * left for side in (1.0, -1.0)]
    return [nose, eyes[0], eyes[1], ears[0], ears[1]]


def derive_points(joints: np.ndarray) -> np.ndarray:
    """
    Append ``DERIVED_JOINTS`` to stored joints (..., 19, 3) -> (..., 30, 3), metres.

    The mocap has no heel, toe-tip or face markers, so they are approximations rigid in a
    body frame: heels 5.5 cm below and 4.5 cm behind the ankle in the foot frame (forward:
    ankle to toe, up: toward the knee); big toe 4.5 cm ahead of the toe joint and 2 cm
    medial, small toe 2 cm ahead and 3.5 cm lateral; the face in a head frame (up: neck to
    head top, forward: the torso's facing), eyes 11 cm below the head top, 7.5 cm forward,
    6.4 cm apart, the nose 10 cm forward and 3.5 cm lower, the ears 15 cm apart.
    """
    j = {name: joints[..., k, :] for k, name in enumerate(STORED_JOINTS)}
    r_foot = _foot_points(j['r_knee'], j['r_ankle'], j['r_toe'], left=False)
    l_foot = _foot_points(j['l_knee'], j['l_ankle'], j['l_toe'], left=True)
    extra = [r_foot[0], l_foot[0], r_foot[1], r_foot[2], l_foot[1], l_foot[2]]
    extra += _face_points(joints)
    return np.concatenate([joints, np.stack(extra, axis=-2)], axis=-2)


# ----------------------------------------------------------------------------- camera views

def camera_rotation(azimuth: float, pitch: float = 0.0) -> np.ndarray:
    """
    World (z-up) to optical (x right, y down, z forward) rotation, det +1.

    The camera looks horizontally along the world direction at ``azimuth`` (radians, from
    +x toward +y), tilted down by ``pitch`` (radians, positive looks down).
    """
    forward = np.array([np.cos(azimuth) * np.cos(pitch), np.sin(azimuth) * np.cos(pitch),
                        -np.sin(pitch)])
    right = np.array([np.sin(azimuth), -np.cos(azimuth), 0.0])
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def to_optical(joints: np.ndarray, azimuth: float, distance: float = 4.0,
               height: float = 1.2, pitch: Optional[float] = None,
               target: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Map a clip (T, J, 3), z-up world metres, into a camera's optical frame.

    The camera stands ``distance`` metres (horizontally) from ``target`` (default: the
    clip's mean pelvis) in the direction opposite ``azimuth`` (so it looks along
    ``azimuth``), with its centre ``height`` metres above the floor (the clip's lowest
    point), pitched to look at the target unless ``pitch`` is given. A proper rotation and
    a translation: the person is never mirrored.
    """
    joints = np.asarray(joints, dtype=float)
    floor = joints[..., 2].min()
    if target is None:
        target = joints[:, STORED_JOINTS.index('pelvis')].mean(axis=0)
    target = np.asarray(target, dtype=float)
    look = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    centre = target - distance * look
    centre[2] = floor + height
    if pitch is None:
        pitch = float(np.arctan2(centre[2] - target[2], distance))
    rotation = camera_rotation(azimuth, pitch)
    return (joints - centre) @ rotation.T


def in_view(joints: np.ndarray, skeleton, azimuth: float, distance: float = 4.0,
            **view) -> np.ndarray:
    """Return a clip seen from a camera (``to_optical``) in a ``Skeleton``'s joint order."""
    optical = to_optical(joints, azimuth, distance=distance, **view)
    return optical[..., preset_indices(skeleton), :]


def mirror_y_only(joints: np.ndarray) -> np.ndarray:
    """Apply the WRONG y-up to optical mapping (flip y alone, det -1): a mirror, for tests."""
    return joints * np.array([1.0, -1.0, 1.0])


# ----------------------------------------------------------------------------- presets

def preset_indices(skeleton) -> np.ndarray:
    """Return indices into ``ALL_JOINTS`` giving a ``Skeleton``'s joint order."""
    index = {name: k for k, name in enumerate(ALL_JOINTS)}
    try:
        return np.array([index[PRESET_NAMES.get(name, name)] for name in skeleton.joint_names])
    except KeyError as err:
        raise ValueError(f'skeleton {skeleton.name!r}: no mocap joint for {err}') from None


def to_preset(joints: np.ndarray, skeleton) -> np.ndarray:
    """Joints (..., 19 or 30, 3) reordered to ``skeleton.joint_names`` (derived points added)."""
    joints = np.asarray(joints, dtype=float)
    if joints.shape[-2] == len(STORED_JOINTS):
        joints = derive_points(joints)
    return joints[..., preset_indices(skeleton), :]


# ----------------------------------------------------------------------------- data file

TRAIN_SUBJECTS = (1, 6, 7)
BENCHMARK_SUBJECTS = (2, 3)
# The 'prior' split: more people's motion (walks, runs, jumps, reaching, a soccer kick, a karate
# kata, a salsa couple) that only trains the pose prior's directions. Most of it is on one
# retargeted figure (DAZ_JOINTS), so its proportions are not a person's.
PRIOR_SUBJECTS = (8, 9, 10, 12, 13, 14, 16, 60, 61, 135)
# Takes whose retargeted head is wrong (noted by the repository that rescaled them).
SKIP_CLIPS = frozenset({'60_06', '60_07'})
MAX_FRAMES = 600
OFFSET_UNIT = 1e-4  # metres: joint offsets from the pelvis are stored as int16 0.1 mm
WORLD_FRAME = ('z-up world, metres: z is height above the floor, x and y horizontal, relative '
               "to the clip's first-frame pelvis; pelvis_m float32 metres, offsets_dmm int16 "
               '0.1 mm joint minus pelvis')


@dataclass
class MocapClip:
    """One clip: positions (T, J, 3) float64 metres in the z-up world, and what it is."""

    name: str
    subject: int
    split: str
    fps: float
    joint_names: tuple[str, ...]
    positions: np.ndarray
    source: str
    description: str


def _git_show(git_dir: Path, path: str) -> str:
    """Return a file's text at HEAD of a bare git mirror."""
    return subprocess.run(['git', '--git-dir', str(git_dir), 'show', f'HEAD:{path}'],
                          capture_output=True, text=True, check=True).stdout


def _git_files(git_dir: Path) -> list[str]:
    """Paths of the files at HEAD of a bare git mirror."""
    out = subprocess.run(['git', '--git-dir', str(git_dir), 'ls-tree', '-r', '--name-only',
                          'HEAD'], capture_output=True, text=True, check=True).stdout
    return out.split()


def repo_name(git_dir: Path) -> str:
    """'owner/name' of a mirror at /work/.mirror/owner+name/repo (else the path itself)."""
    parts = Path(git_dir).resolve().parts
    for part in reversed(parts):
        if '+' in part:
            return part.replace('+', '/', 1)
    return str(git_dir)


def check_allowed(source: str, subject: int) -> None:
    """Raise ValueError for a reserved subject (05, 94, 131) or a reserved repository."""
    if subject in RESERVED_SUBJECTS:
        raise ValueError(f'CMU subject {subject:02d} is reserved for outside checks')
    lowered = source.lower().replace('+', '/')
    for repo in RESERVED_REPOS:
        if repo in lowered:
            raise ValueError(f'{source}: the repository {repo} is reserved for outside checks')


def _split_of(subject: int) -> Optional[str]:
    """'train', 'benchmark' or None (subject not used)."""
    if subject in TRAIN_SUBJECTS:
        return 'train'
    if subject in BENCHMARK_SUBJECTS:
        return 'benchmark'
    if subject in PRIOR_SUBJECTS:
        return 'prior'
    return None


def _resample(joints: np.ndarray, fps: float, max_frames: int) -> np.ndarray:
    """Keep every round(fps / 30)-th frame (fps must be a multiple of 30), at most max_frames."""
    step = int(round(fps / FPS))
    if step < 1 or abs(fps / step - FPS) > 0.05:
        raise ValueError(f'cannot resample {fps:.3f} fps to {FPS:g} fps by decimation')
    return joints[::step][:max_frames]


def _cmu_table(bvh_git: Optional[Path], column: str) -> dict[str, str]:
    """Clip name ('02_01') -> a column of the iClone repository's CMU data.csv."""
    if bvh_git is None:
        return {}
    rows = csv.DictReader(_git_show(bvh_git, 'CMU data.csv').splitlines())
    return {f"{int(r['Subject']):02d}_{int(r['Trial #']):02d}": r[column] or ''
            for r in rows if r.get('Subject', '').isdigit() and r.get('Trial #', '').isdigit()}


def _mirror_clips(git_dir: Path, pattern: str, skip_subjects: Iterable[int] = (),
                  splits: Iterable[str] = ('train', 'benchmark')):
    """(name, subject, path) of the clips of ``splits`` in a mirror whose path matches."""
    skip = set(skip_subjects)
    wanted = set(splits)
    for path in sorted(_git_files(git_dir)):
        match = re.search(pattern, path)
        if match is None:
            continue
        subject, trial = int(match.group(1)), int(match.group(2))
        if subject in RESERVED_SUBJECTS or subject in skip or _split_of(subject) not in wanted:
            continue  # reserved subjects are never even read
        yield f'{subject:02d}_{trial:02d}', subject, path


def _read_sources(amc_git: Optional[Path], bvh_git: Optional[Path], max_frames: int):
    """(name, subject, source, joints (T, 19, 3) at 30 fps) of every usable clip."""
    amc_subjects: set[int] = set()
    if amc_git is not None:
        repo = repo_name(amc_git)
        for name, subject, path in _mirror_clips(amc_git, r'subjects/(\d+)/\d+_(\d+)\.amc$'):
            check_allowed(repo, subject)
            asf_path = str(Path(path).parent / f'{Path(path).parent.name}.asf')
            joints, fps = asf_amc_joints(_git_show(amc_git, asf_path), _git_show(amc_git, path))
            amc_subjects.add(subject)
            yield name, subject, f'{repo}:{path}', _resample(joints, fps, max_frames)
    if bvh_git is not None:
        repo = repo_name(bvh_git)
        pattern = r'subjects/(\d+)/\d+_(\d+)\.bvh$'
        status = _cmu_table(bvh_git, 'Status')
        for name, subject, path in _mirror_clips(bvh_git, pattern, amc_subjects):
            check_allowed(repo, subject)
            if status.get(name) != 'Centered':
                continue  # 'Imported' clips have a mis-scaled root path (1.1 m walking steps)
            try:
                text = _git_show(bvh_git, path)
            except subprocess.CalledProcessError:
                continue  # files of 4 MiB and more are absent from the snapshot
            joints, fps = bvh_joints(text)
            yield name, subject, f'{repo}:{path}', _resample(joints, fps, max_frames)


def _asf_beside(files: Sequence[str], amc_path: str, subject: int) -> Optional[str]:
    """Return the subject's ASF file in the AMC file's folder ('NN.asf' or 'NN-any.asf')."""
    folder = str(Path(amc_path).parent)
    for path in files:
        if (str(Path(path).parent) == folder
                and re.fullmatch(rf'0*{subject}(-[^/]*)?\.asf', Path(path).name)):
            return path
    return None


def _read_prior_sources(git_dir: Path, max_frames: int, seen: set):
    """(name, subject, source, joints) of the 'prior' split's clips in one mirror."""
    repo = repo_name(git_dir)
    files = _git_files(git_dir)
    amc = r'(?:^|/)(\d+)_(\d+)(?:-[^/]*)?\.amc$'
    daz = r'(?:^|/)(\d+)_(\d+)(?:_scaled)?\.bvh$'
    for pattern in (amc, daz):
        for name, subject, path in _mirror_clips(git_dir, pattern, splits=('prior',)):
            check_allowed(repo, subject)
            if name in seen or name in SKIP_CLIPS:
                continue
            read = _prior_clip(git_dir, files, path, subject, pattern == amc)
            if read is None:
                continue
            joints = _resample(*read, max_frames)
            if not _stands_on_the_floor(joints):
                continue  # e.g. 09_10's root path runs 0.9 m below the floor
            seen.add(name)
            yield name, subject, f'{repo}:{path}', joints


def _prior_clip(git_dir: Path, files: Sequence[str], path: str, subject: int,
                amc: bool) -> Optional[tuple[np.ndarray, float]]:
    """Return (joints, fps) of an ASF/AMC or Daz-friendly BVH clip, or None if unusable."""
    try:
        if amc:
            asf = _asf_beside(files, path, subject)
            if asf is None:
                return None
            return asf_amc_joints(_git_show(git_dir, asf), _git_show(git_dir, path))
        text = _git_show(git_dir, path)
        if 'JOINT abdomen' not in text or 'JOINT rShldr' not in text:
            return None  # not the Daz-friendly figure
        return daz_bvh_joints(text)
    except subprocess.CalledProcessError:
        return None  # files of 4 MiB and more are absent from the snapshot


def _stands_on_the_floor(joints: np.ndarray) -> bool:
    """Tell whether a clip's lowest joints are near z = 0 and its head 1.4-2.5 m above."""
    low = np.percentile(joints[..., 2], 1)
    head = np.percentile(joints[:, STORED_JOINTS.index('head'), 2], 90)
    return bool(-0.1 < low < 0.15 and 1.4 < head < 2.5)


def save_clips(out: Path, clips: Sequence[MocapClip]) -> int:
    """Write clips (stored joints, z-up metres) to the compact npz; return its size in bytes."""
    pelvis_chunks, offset_chunks = [], []
    k_pelvis = STORED_JOINTS.index('pelvis')
    for clip in clips:
        joints = clip.positions[:, :len(STORED_JOINTS)]
        pelvis = joints[:, k_pelvis] - joints[0, k_pelvis] * np.array([1.0, 1.0, 0.0])
        offsets = np.round((joints - joints[:, k_pelvis:k_pelvis + 1]) / OFFSET_UNIT)
        if np.abs(offsets).max() >= 32767:
            raise ValueError(f'{clip.name}: a joint is more than 3.27 m from the pelvis')
        pelvis_chunks.append(pelvis.astype(np.float32))
        offset_chunks.append(offsets.astype(np.int16))
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out, pelvis_m=np.concatenate(pelvis_chunks),
        offsets_dmm=np.concatenate(offset_chunks),
        clip_start=np.cumsum([0] + [len(c) for c in pelvis_chunks]).astype(np.int64),
        clip_names=np.array([c.name for c in clips]),
        subjects=np.array([c.subject for c in clips], dtype=np.int16),
        splits=np.array([c.split for c in clips]), sources=np.array([c.source for c in clips]),
        descriptions=np.array([c.description for c in clips]),
        joint_names=np.array(STORED_JOINTS), fps=np.array(FPS), frame=np.array(WORLD_FRAME))
    return out.stat().st_size


def build(amc_git: Optional[Path], bvh_git: Optional[Path], out: Path,
          max_frames: int = MAX_FRAMES, prior_gits: Sequence[Path] = ()) -> dict:
    """Write the compact data file from the fetched mirrors; return a summary."""
    descriptions = _cmu_table(bvh_git, 'Motion Description')
    read = list(_read_sources(amc_git, bvh_git, max_frames))
    seen = {name for name, *_ in read}
    for git_dir in prior_gits:
        read += list(_read_prior_sources(git_dir, max_frames, seen))
    clips = [MocapClip(name, subject, _split_of(subject) or '', FPS, STORED_JOINTS, joints,
                       source, descriptions.get(name, ''))
             for name, subject, source, joints in read]
    size = save_clips(out, clips)
    return {'clips': len(clips), 'frames': int(sum(len(c.positions) for c in clips)),
            'subjects': sorted({c.subject for c in clips}), 'bytes': size,
            'splits': {s: sorted({c.subject for c in clips if c.split == s})
                       for s in ('train', 'benchmark', 'prior')}}


def load_clips(split: str = 'all', path: Optional[Path] = None,
               derived: bool = True) -> list[MocapClip]:
    """
    Clips of the data file: ``split`` is 'train', 'benchmark', 'prior' or 'all'.

    Positions are float64 metres, (T, J, 3), in the z-up world; J = 30 (``ALL_JOINTS``) with
    ``derived`` (heels, toes and face points added by ``derive_points``), else 19.
    """
    if split not in ('train', 'benchmark', 'prior', 'all'):
        raise ValueError(f'unknown split {split!r}')
    with np.load(DEFAULT_DATA if path is None else path) as data:
        positions = (data['pelvis_m'].astype(np.float64)[:, None, :]
                     + data['offsets_dmm'].astype(np.float64) * OFFSET_UNIT)
        start = data['clip_start']
        fps = float(data['fps'])
        clips = []
        for k, name in enumerate(data['clip_names']):
            if split != 'all' and data['splits'][k] != split:
                continue
            joints = positions[start[k]:start[k + 1]]
            if derived:
                joints = derive_points(joints)
            clips.append(MocapClip(
                name=str(name), subject=int(data['subjects'][k]), split=str(data['splits'][k]),
                fps=fps, joint_names=ALL_JOINTS if derived else STORED_JOINTS,
                positions=joints, source=str(data['sources'][k]),
                description=str(data['descriptions'][k])))
    return clips


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Command line: ``build`` the data file, or ``info`` about it."""
    parser = argparse.ArgumentParser(prog='python -m jointed_motion_ros.tools.mocap')
    commands = parser.add_subparsers(dest='command', required=True)
    build_cmd = commands.add_parser('build', help='build the data file from fetched mirrors')
    build_cmd.add_argument('--amc-git', type=Path, help='bare git dir: CMU ASF/AMC subjects')
    build_cmd.add_argument('--bvh-git', type=Path, help='bare git dir: iClone-rig CMU BVH')
    build_cmd.add_argument('--prior-git', type=Path, action='append', default=[],
                           help="bare git dir: the 'prior' split's ASF/AMC or Daz-friendly "
                                'BVH (repeatable, read in order; a clip already read is kept)')
    build_cmd.add_argument('--out', type=Path, default=DEFAULT_DATA)
    build_cmd.add_argument('--max-frames', type=int, default=MAX_FRAMES)
    info_cmd = commands.add_parser('info', help='list the clips of a data file')
    info_cmd.add_argument('--data', type=Path, default=DEFAULT_DATA)
    args = parser.parse_args(argv)
    if args.command == 'build':
        summary = build(args.amc_git, args.bvh_git, args.out, args.max_frames,
                        args.prior_git)
        print(summary)
        return 0
    for clip in load_clips('all', args.data, derived=False):
        print(f'{clip.name} subject {clip.subject:02d} {clip.split:9s} {len(clip.positions):4d}'
              f' frames  {clip.description}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
