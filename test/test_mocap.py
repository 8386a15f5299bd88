"""Behaviour of tools/mocap.py and of the committed CMU motion-capture data file."""

from pathlib import Path

from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import mocap
import numpy as np
import pytest

J = {name: k for k, name in enumerate(mocap.ALL_JOINTS)}
VIEWS = [(az, dist, height) for az in np.linspace(0.0, 2 * np.pi, 6, endpoint=False)
         for dist, height in ((2.5, 0.8), (6.0, 2.0))]


@pytest.fixture(scope='module')
def clips():
    return mocap.load_clips('all')


def _lengths(positions, a, b):
    return np.linalg.norm(positions[:, J[a]] - positions[:, J[b]], axis=-1)


def _not_mirrored_fractions(positions):
    """Fractions of frames with toes ahead of ankles and flexed knees bending forward."""
    left = positions[:, J['l_hip']] - positions[:, J['r_hip']]
    up = positions[:, J['thorax']] - positions[:, J['pelvis']]
    forward = np.cross(left, up)  # right-handed: (left x up) is where the body faces
    forward /= np.linalg.norm(forward, axis=-1, keepdims=True)
    toes, knees = [], []
    for side in 'rl':
        hip, knee, ankle, toe = (positions[:, J[f'{side}_{n}']]
                                 for n in ('hip', 'knee', 'ankle', 'toe'))
        toes.append(np.sum((toe - ankle) * forward, axis=-1) > 0)
        straight = np.linalg.norm(hip - knee, axis=-1) + np.linalg.norm(knee - ankle, axis=-1)
        flexed = np.linalg.norm(hip - ankle, axis=-1) < 0.95 * straight
        knees.append((np.sum((knee - 0.5 * (hip + ankle)) * forward, axis=-1) > 0)[flexed])
    return np.mean(np.concatenate(toes)), np.mean(np.concatenate(knees))


def test_splits_are_different_subjects(clips):
    train = {c.subject for c in clips if c.split == 'train'}
    benchmark = {c.subject for c in clips if c.split == 'benchmark'}
    assert train and benchmark and not train & benchmark
    assert {c.name for c in mocap.load_clips('train')} == {
        c.name for c in clips if c.split == 'train'}
    assert len(mocap.load_clips('benchmark')) == sum(c.split == 'benchmark' for c in clips)


def test_no_reserved_subject_or_repository(clips):
    assert not {c.subject for c in clips} & {5, 94, 131}
    for clip in clips:
        assert not clip.name.startswith(('05_', '94_', '131_'))
        assert 'creativeinquiry' not in clip.source.lower()
        assert 'three.js' not in clip.source.lower()
    for subject in (5, 94, 131):
        with pytest.raises(ValueError):
            mocap.check_allowed('cyun9601/CMU-MOCAP-Data', subject)
    for repo in ('CreativeInquiry/BVH-Examples', '/work/.mirror/mrdoob+three.js/repo'):
        with pytest.raises(ValueError):
            mocap.check_allowed(repo, 2)


def test_loader_gives_float64_metres_at_30_fps(clips):
    assert len(clips) >= 20
    for clip in clips:
        assert clip.fps == 30.0
        assert clip.positions.dtype == np.float64
        assert clip.positions.shape[1:] == (len(mocap.ALL_JOINTS), 3)
        assert 30 <= len(clip.positions) <= mocap.MAX_FRAMES
        assert clip.joint_names == mocap.ALL_JOINTS


def test_walking_speed_says_30_fps(clips):
    walks = [c for c in clips if c.description in ('walk', 'slow walk', 'brisk walk')]
    assert walks
    for clip in walks:
        pelvis = clip.positions[:, J['pelvis'], :2]
        speed = np.linalg.norm(np.diff(pelvis, axis=0), axis=-1).mean() * clip.fps
        assert 0.4 < speed < 2.5, (clip.name, speed)


def test_save_load_round_trip(tmp_path: Path):
    rng = np.random.default_rng(0)
    joints = rng.uniform(-1.5, 1.5, (40, len(mocap.STORED_JOINTS), 3)) + [3.0, -2.0, 1.0]
    clip = mocap.MocapClip('02_99', 2, 'benchmark', 30.0, mocap.STORED_JOINTS, joints,
                           'test:source', 'a test')
    mocap.save_clips(tmp_path / 'c.npz', [clip])
    (back,) = mocap.load_clips('all', tmp_path / 'c.npz', derived=False)
    assert (back.name, back.subject, back.split, back.description) == (
        '02_99', 2, 'benchmark', 'a test')
    expected = joints - joints[0, 0] * [1, 1, 0]  # x, y relative to the first pelvis
    assert np.abs(back.positions - expected).max() < 1e-4


def test_rigid_parts_keep_their_length(clips):
    for clip in clips:
        for a, b in mocap.RIGID_PARTS:
            lengths = _lengths(clip.positions, a, b)
            assert lengths.max() - lengths.min() <= 1e-3, (clip.name, a, b)
        for a, b in mocap.BENDING_PARTS:  # spine and neck joints of the mocap rig bend
            lengths = _lengths(clip.positions, a, b)
            # the DAZ figure of the prior split bends at two joints between spine and thorax
            bend = 0.05 if clip.split == 'prior' else 0.03
            assert lengths.max() - lengths.min() <= bend, (clip.name, a, b)
        for a, b in (('r_ankle', 'r_heel'), ('l_toe', 'l_small_toe'), ('nose', 'l_eye'),
                     ('l_eye', 'l_ear'), ('r_eye', 'l_eye')):
            lengths = _lengths(clip.positions, a, b)
            assert lengths.max() - lengths.min() <= 1e-6, (clip.name, a, b)


@pytest.mark.parametrize('part, low, high', [
    (('l_hip', 'l_knee'), 0.35, 0.50), (('r_knee', 'r_ankle'), 0.33, 0.50),
    (('l_shoulder', 'l_elbow'), 0.22, 0.36), (('r_elbow', 'r_wrist'), 0.18, 0.30),
    (('l_hip', 'r_hip'), 0.15, 0.32), (('l_shoulder', 'r_shoulder'), 0.28, 0.45)])
def test_adult_lengths(clips, part, low, high):
    for clip in clips:
        length = np.median(_lengths(clip.positions, *part))
        # the prior split's retargeted DAZ figure: shoulder joints 0.23 m apart
        least = 0.20 if clip.split == 'prior' and part == ('l_shoulder', 'r_shoulder') else low
        assert least <= length <= high, (clip.name, part, length)


def test_the_prior_split_is_other_people(clips):
    splits = {}
    for clip in clips:
        splits.setdefault(clip.split, set()).add(clip.subject)
    assert set(splits) == {'train', 'benchmark', 'prior'}
    assert not splits['prior'] & (splits['train'] | splits['benchmark'])
    assert len(splits['prior']) >= 8


def test_standing_height_and_floor(clips):
    for clip in clips:
        z = clip.positions[..., 2]
        assert -0.1 < np.percentile(z, 1) < 0.15, clip.name
        assert 1.4 < np.percentile(clip.positions[:, J['head'], 2], 90) < 2.5, clip.name


def test_world_clips_are_not_mirrored(clips):
    for clip in clips:
        toes, knees = _not_mirrored_fractions(clip.positions)
        assert toes > 0.6 and knees > 0.6, clip.name
    everything = np.concatenate([c.positions for c in clips])
    toes, knees = _not_mirrored_fractions(everything)
    assert toes > 0.95 and knees > 0.95


def test_camera_rotation_is_proper():
    for azimuth, pitch in ((0.0, 0.0), (1.0, 0.3), (-2.5, -0.2)):
        rotation = mocap.camera_rotation(azimuth, pitch)
        assert np.allclose(rotation @ rotation.T, np.eye(3))
        assert np.isclose(np.linalg.det(rotation), 1.0)


@pytest.mark.parametrize('azimuth, distance, height', VIEWS)
def test_optical_view_is_not_mirrored(clips, azimuth, distance, height):
    for clip in clips[::5]:
        optical = mocap.to_optical(clip.positions, azimuth, distance, height)
        toes, knees = _not_mirrored_fractions(optical)
        assert toes > 0.6 and knees > 0.6, clip.name
        pelvis = optical[:, J['pelvis']]
        # the camera looks at the mean pelvis from `distance` (walks may pass the camera)
        centre = optical[:, J['pelvis']].mean(axis=0)
        assert np.isclose(centre[2], distance, rtol=0.05) and abs(centre[0]) < 0.05
        assert np.median(pelvis[:, 2]) > 0.5
        head_above = optical[:, J['head'], 1] < optical[:, J['pelvis'], 1]  # y is down
        assert head_above.mean() > 0.7


def test_y_flip_only_mapping_is_caught(clips):
    # A y-up copy by a proper rotation passes; flipping its y alone mirrors the person.
    z_up_to_y_up = mocap.Y_UP_TO_Z_UP.T
    for clip in clips[::5]:
        y_up = clip.positions @ z_up_to_y_up.T
        assert min(_not_mirrored_fractions(y_up)) > 0.6
        toes, knees = _not_mirrored_fractions(mocap.mirror_y_only(y_up))
        assert toes < 0.4 and knees < 0.4, clip.name


@pytest.mark.parametrize('preset', ['h36m17', 'coco17', 'body25'])
def test_presets(clips, preset):
    skeleton = load_skeleton(preset)
    clip = clips[0]
    joints = mocap.to_preset(clip.positions, skeleton)
    assert joints.shape == (len(clip.positions), skeleton.num_joints, 3)
    stored = mocap.to_preset(clip.positions[:, :len(mocap.STORED_JOINTS)], skeleton)
    assert np.allclose(stored, joints)
    for name in ('l_hip', 'LHip'):
        if name in skeleton.joint_names:
            k = skeleton.joint_names.index(name)
            assert np.array_equal(joints[:, k], clip.positions[:, J['l_hip']])
    assert np.all(np.isfinite(joints))


def test_amc_forward_kinematics_bends_the_knee_forward():
    asf = ('# tiny\n:units\n  mass 1.0\n  length 0.45\n  angle deg\n:root\n'
           '   order TX TY TZ RX RY RZ\n   axis XYZ\n   position 0 0 0\n'
           '   orientation 0 0 0\n:bonedata\n  begin\n'
           '     id 1\n     name femur\n     direction 0 -1 0\n     length 9\n'
           '     axis 0 0 0 XYZ\n    dof rx\n  end\n  begin\n     id 2\n     name tibia\n'
           '     direction 0 -1 0\n     length 9\n     axis 0 0 0 XYZ\n    dof rx\n  end\n'
           ':hierarchy\n  begin\n    root femur\n    femur tibia\n  end\n')
    amc = ':FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 10 0 0 0 0\nfemur -90\ntibia 90\n'
    positions = mocap.amc_positions(mocap.parse_asf(asf), mocap.parse_amc(amc))
    unit = 0.0254 / 0.45
    assert np.allclose(positions['root'][0], [0, 10 * unit, 0])
    assert np.allclose(positions['femur'][0], [0, 10 * unit, 9 * unit])  # thigh raised ahead
    assert np.allclose(positions['tibia'][0], [0, 1 * unit, 9 * unit])  # shin hangs down


def test_bvh_forward_kinematics():
    bvh = ('HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition '
           'Zrotation Yrotation Xrotation\n JOINT Knee\n {\n  OFFSET 0 -40 0\n'
           '  CHANNELS 3 Zrotation Yrotation Xrotation\n  End Site\n  {\n   OFFSET 0 -40 0\n'
           '  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333333\n'
           '0 100 0 0 0 0 0 0 0\n0 100 0 0 0 90 0 0 0\n')
    parsed = mocap.parse_bvh(bvh)
    assert parsed.names == ['Hips', 'Knee'] and np.isclose(1 / parsed.frame_time, 30.0, 1e-4)
    transforms = mocap.bvh_transforms(parsed, ['Knee'])
    rotation, position = transforms['Knee']
    assert np.allclose(position, [[0, 60, 0], [0, 100, -40]])


DAZ_FIGURE = (  # name, parent, offset (cm): the joints of the Daz-friendly figure DAZ_JOINTS uses
    ('hip', None, (0, 0, 0)), ('abdomen', 'hip', (0, 20.6881, -0.73152)),
    ('chest', 'abdomen', (0, 11.7043, -0.48768)), ('neck', 'chest', (0, 22.1894, -2.19456)),
    ('head', 'neck', (-0.24384, 7.07133, 1.2192)),
    ('rCollar', 'chest', (-2.68224, 19.2634, -4.8768)),
    ('rShldr', 'rCollar', (-8.77824, -1.95073, 1.46304)),
    ('rForeArm', 'rShldr', (-28.1742, -1.7115, 0.48768)),
    ('rHand', 'rForeArm', (-22.5879, 0.773209, 7.07136)),
    ('lCollar', 'chest', (2.68224, 19.2634, -4.8768)),
    ('lShldr', 'lCollar', (8.77824, -1.95073, 1.46304)),
    ('lForeArm', 'lShldr', (28.1742, -1.7115, 0.48768)),
    ('lHand', 'lForeArm', (22.5879, 0.773209, 7.07136)),
    ('rButtock', 'hip', (-8.77824, 4.35084, 1.2192)),
    ('rThigh', 'rButtock', (0, -1.70687, -2.19456)), ('rShin', 'rThigh', (0, -36.8199, 0.73152)),
    ('rFoot', 'rShin', (0.73152, -45.1104, -5.12064)),
    ('lButtock', 'hip', (8.77824, 4.35084, 1.2192)),
    ('lThigh', 'lButtock', (0, -1.70687, -2.19456)), ('lShin', 'lThigh', (0, -36.8199, 0.73152)),
    ('lFoot', 'lShin', (-0.73152, -45.1104, -5.12064)))


def _daz_bvh(scale: float, knee_degrees: float) -> str:
    """Return a one-frame Daz-friendly BVH in units of ``scale`` cm, both knees bent."""
    children = {name: [c for c, p, _ in DAZ_FIGURE if p == name] for name, _, _ in DAZ_FIGURE}
    offsets = {name: offset for name, _, offset in DAZ_FIGURE}

    def joint(name: str) -> str:
        kind = 'ROOT' if name == 'hip' else 'JOINT'
        channels = ('6 Xposition Yposition Zposition Zrotation Yrotation Xrotation'
                    if name == 'hip' else '3 Zrotation Xrotation Yrotation')
        inner = ''.join(joint(child) for child in children[name])
        offset = ' '.join(f'{v / scale:.6f}' for v in offsets[name])
        return f'{kind} {name}\n{{\nOFFSET {offset}\nCHANNELS {channels}\n{inner}}}\n'
    values = []
    for name, _, _ in DAZ_FIGURE:
        values += [0.0, 95.0 / scale, 0.0, 0.0, 0.0, 0.0] if name == 'hip' else [0.0, 0.0, 0.0]
        if name in ('rShin', 'lShin'):
            values[-2] = knee_degrees  # X: the shin swings back, the knee bends forward
    return ('HIERARCHY\n' + joint('hip') + 'MOTION\nFrames: 1\nFrame Time: 0.008333\n'
            + ' '.join(f'{v:.6f}' for v in values) + '\n')


def test_daz_figure_gives_cmu_landmarks_in_metres_unmirrored():
    joints, fps = mocap.daz_bvh_joints(_daz_bvh(1.0, 40.0))
    rescaled, _ = mocap.daz_bvh_joints(_daz_bvh(128.0, 40.0))  # metres / 1.28
    assert round(fps) == 120 and joints.shape == (1, len(mocap.STORED_JOINTS), 3)
    np.testing.assert_allclose(rescaled, joints, atol=1e-5)
    k = {name: i for i, name in enumerate(mocap.STORED_JOINTS)}
    at = {name: joints[0, i] for name, i in k.items()}
    assert np.isclose(np.linalg.norm(at['spine'] - at['pelvis']), 0.115)
    assert np.isclose(np.linalg.norm(at['l_knee'] - at['l_hip']), 0.368, atol=1e-3)
    assert at['head'][2] > at['neck'][2] > at['thorax'][2] > at['spine'][2] > at['pelvis'][2]
    mid_hips = 0.5 * (at['l_hip'] + at['r_hip'])
    assert 0.095 < at['pelvis'][2] - mid_hips[2] < 0.105  # 10 cm above the hips, as in CMU
    positions = np.zeros((1, len(mocap.ALL_JOINTS), 3))
    positions[:, :len(mocap.STORED_JOINTS)] = joints
    toes, knees = _not_mirrored_fractions(positions)
    assert toes == 1.0 and knees == 1.0


def test_asf_of_an_amc_file_and_the_floor_check():
    files = ['a/135-martialArts.asf', 'a/135_06-martialArts.amc', 'a/131-dance.asf',
             'subjects/01/01.asf', 'subjects/01/01_01.amc']
    assert mocap._asf_beside(files, 'a/135_06-martialArts.amc', 135) == 'a/135-martialArts.asf'
    assert mocap._asf_beside(files, 'subjects/01/01_01.amc', 1) == 'subjects/01/01.asf'
    assert mocap._asf_beside(files, 'a/135_06-martialArts.amc', 9) is None
    joints, _ = mocap.daz_bvh_joints(_daz_bvh(1.0, 0.0))
    joints[..., 2] -= np.percentile(joints[..., 2], 1) - 0.02
    assert mocap._stands_on_the_floor(joints)
    assert not mocap._stands_on_the_floor(joints - [0.0, 0.0, 0.9])  # 09_10's root path
