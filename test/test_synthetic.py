"""Tests of the known-truth generator: exact lengths, humanlike motion, views, observation."""

from jointed_motion_ros.skeleton import load_skeleton, skeleton_from_dict
from jointed_motion_ros.tools.synthetic import (
    ANKLE_HEIGHT, CAMERA_HEIGHT, default_camera, human_lengths, HUMAN_LENGTHS_H36M,
    is_human, joint_angles, LIMITS, make_motion, MOTIONS, observe, part_length_error,
    perpendicular_views, perpendicularity, true_reflections)
import numpy as np
import pytest

BUILTINS = ('h36m17', 'coco17', 'body25')


def generic_skeleton():
    """Return a non-human model: a lamp with a base, two arms and a three-part tail."""
    return skeleton_from_dict({
        'name': 'lamp', 'joints': ['base', 'a1', 'a2', 'b1', 'b2', 't1', 't2', 't3'],
        'parts': [['base', 'a1'], ['a1', 'a2'], ['base', 'b1'], ['b1', 'b2'], ['a1', 't1'],
                  ['t1', 't2'], ['t2', 't3']]})


GENERIC_LENGTHS = np.array([0.4, 0.3, 0.35, 0.25, 0.2, 0.15, 0.1])


@pytest.fixture(scope='module')
def motions():
    """Return {(skeleton name, motion): (skeleton, lengths, joints)}, 600 frames each."""
    out = {}
    for name in BUILTINS:
        skeleton = load_skeleton(name)
        lengths = human_lengths(skeleton)
        for motion in MOTIONS:
            out[name, motion] = (skeleton, lengths,
                                 make_motion(skeleton, lengths, 600, motion=motion, seed=5))
    skeleton = generic_skeleton()
    for motion in MOTIONS:
        out['lamp', motion] = (skeleton, GENERIC_LENGTHS,
                               make_motion(skeleton, GENERIC_LENGTHS, 600, motion=motion,
                                           seed=5))
    return out


def test_human_lengths_h36m():
    s = load_skeleton('h36m17')
    assert HUMAN_LENGTHS_H36M.shape == (16,)
    assert not HUMAN_LENGTHS_H36M.flags.writeable
    assert np.array_equal(human_lengths(s), HUMAN_LENGTHS_H36M)
    for a, b in s.symmetric_parts:
        assert HUMAN_LENGTHS_H36M[a] == HUMAN_LENGTHS_H36M[b]
    leg = HUMAN_LENGTHS_H36M[1] + HUMAN_LENGTHS_H36M[2]
    trunk = HUMAN_LENGTHS_H36M[6:10].sum()
    assert 1.55 < leg + trunk + ANKLE_HEIGHT < 1.9      # a plausible adult height
    # re-rooting does not change which length belongs to which part
    assert np.array_equal(human_lengths(load_skeleton('h36m17', 'r_wrist')), HUMAN_LENGTHS_H36M)


@pytest.mark.parametrize('name', ['coco17', 'body25'])
def test_human_lengths_other_models(name):
    s = load_skeleton(name)
    assert is_human(s)
    lengths = human_lengths(s)
    assert lengths.shape == (s.num_parts,) and np.all(lengths > 0.03) and np.all(lengths < 0.6)
    for a, b in s.symmetric_parts:
        assert lengths[a] == pytest.approx(lengths[b], abs=1e-12)
    assert not is_human(generic_skeleton())
    with pytest.raises(ValueError, match='human name'):
        human_lengths(generic_skeleton())


@pytest.mark.parametrize('key', [(n, m) for n in BUILTINS + ('lamp',) for m in MOTIONS])
def test_lengths_exact_along_motion(motions, key):
    skeleton, lengths, joints = motions[key]
    assert joints.shape == (600, skeleton.num_joints, 3)
    assert np.all(np.isfinite(joints))
    assert part_length_error(skeleton, joints, lengths) < 1e-12


@pytest.mark.parametrize('key', [(n, m) for n in BUILTINS + ('lamp',) for m in MOTIONS])
def test_in_front_and_in_image(motions, key):
    skeleton, _, joints = motions[key]
    assert joints[..., 2].min() > 2.0 and joints[..., 2].max() < 6.5
    for distorted in (False, True):
        _, camera = default_camera(distorted=distorted)
        pixels, _, _ = observe(camera, joints, reference=skeleton)
        assert np.all(camera.contains(pixels, margin=2.0)), (key, distorted)


@pytest.mark.parametrize('key', [(n, m) for n in BUILTINS + ('lamp',) for m in MOTIONS])
def test_motion_is_smooth(motions, key):
    _, _, joints = motions[key]
    step = np.linalg.norm(np.diff(joints, axis=0), axis=-1)     # per frame at 30 fps
    assert step.max() < 0.2                                    # < 6 m/s for any joint
    accel = np.linalg.norm(np.diff(joints, 2, axis=0), axis=-1)
    assert accel.max() < 0.05
    assert step.mean() > 1e-3                                  # it does move


@pytest.mark.parametrize('motion', MOTIONS)
def test_h36m_upright_on_the_floor(motions, motion):
    s, _, joints = motions['h36m17', motion]
    head, pelvis = joints[:, s.joint_index('head')], joints[:, s.reference]
    assert np.all(head[:, 1] < pelvis[:, 1] - 0.4)        # head toward -y
    ankles = joints[:, [s.joint_index('r_ankle'), s.joint_index('l_ankle')], 1]
    assert np.allclose(ankles.max(axis=1), CAMERA_HEIGHT - ANKLE_HEIGHT, atol=1e-12)
    assert np.all(pelvis[:, 1] > -0.3) and np.all(pelvis[:, 1] < 0.3)


@pytest.mark.parametrize('motion', MOTIONS)
def test_h36m_joint_limits(motions, motion):
    s, _, joints = motions['h36m17', motion]
    right = joints[:, s.joint_index('r_hip')] - joints[:, s.joint_index('l_hip')]
    for thigh, shank in ((1, 2), (4, 5)):
        # knees bend one way: the shank turns backward from the thigh, about the hips' line
        t = joints[:, s.part_end[thigh]] - joints[:, s.part_start[thigh]]
        b = joints[:, s.part_end[shank]] - joints[:, s.part_start[shank]]
        assert np.all(np.sum(np.cross(t, b) * right, axis=-1) <= 1e-12)
        angle = joint_angles(s, joints, thigh, shank)
        assert np.all(angle >= 0.0) and np.all(angle <= LIMITS['knee'][1] + 1e-9)
    for upper, fore in ((11, 12), (14, 15)):
        angle = joint_angles(s, joints, upper, fore)
        assert np.all(angle <= LIMITS['elbow'][1] + 1e-9)


def test_walk_goes_across_and_toward_the_camera(motions):
    s, _, joints = motions['h36m17', 'walk']
    pelvis = joints[:, s.reference]
    assert np.ptp(pelvis[:, 0]) > 1.5 and np.ptp(pelvis[:, 2]) > 0.8
    # arms swing: the wrists move forward and back relative to the pelvis
    wrist = joints[:, s.joint_index('r_wrist')] - pelvis
    assert np.ptp(np.linalg.norm(wrist[:, [0, 2]], axis=1)) > 0.1
    # the knees bend and straighten during each stride
    knee = joint_angles(s, joints, 1, 2)
    assert knee.min() < 0.2 and knee.max() > 0.8


def test_wave_raises_the_right_hand(motions):
    s, _, joints = motions['h36m17', 'wave']
    wrist, shoulder = joints[:, s.joint_index('r_wrist')], joints[:, s.joint_index('r_shoulder')]
    assert np.mean(wrist[:, 1] < shoulder[:, 1]) > 0.9      # above the shoulder
    elbow = joint_angles(s, joints, 14, 15)
    assert np.ptp(elbow) > 0.6                              # the forearm waves


def test_turn_sweeps_all_around(motions):
    s, _, joints = motions['h36m17', 'turn']
    hips = joints[:, s.joint_index('r_hip')] - joints[:, s.joint_index('l_hip')]
    heading = np.unwrap(np.arctan2(hips[:, 2], hips[:, 0]))
    assert np.ptp(heading) > 2 * np.pi                       # more than a full turn in 20 s
    pelvis = joints[:, s.reference]
    assert np.ptp(pelvis[:, 0]) < 0.5                        # in place
    # parts sweep through side-on views: some frame has every part within 4 degrees of it
    for k in range(s.num_parts):
        cosines = [abs(perpendicularity(s, frame, k)) for frame in joints]
        assert min(cosines) < np.sin(np.radians(4.0)), s.part_names[k]


def test_generic_parts_rotate_relative_to_parents(motions):
    s, _, joints = motions['lamp', 'mixed']
    for k in range(s.num_parts):
        p = s.parent_part[k]
        if p >= 0:
            angle = joint_angles(s, joints, p, k)
            assert np.ptp(angle) > 0.1


def test_determinism_by_seed():
    s = load_skeleton('coco17')
    lengths = human_lengths(s)
    a = make_motion(s, lengths, 100, motion='mixed', seed=3)
    assert np.array_equal(a, make_motion(s, lengths, 100, motion='mixed', seed=3))
    assert not np.allclose(a, make_motion(s, lengths, 100, motion='mixed', seed=4))
    g = generic_skeleton()
    b = make_motion(g, GENERIC_LENGTHS, 50, seed=1)
    assert np.array_equal(b, make_motion(g, GENERIC_LENGTHS, 50, seed=1))
    assert not np.allclose(b, make_motion(g, GENERIC_LENGTHS, 50, seed=2))
    _, camera = default_camera()
    first = observe(camera, a, noise_px=2.0, occlusion=0.2, seed=9, reference=s)
    again = observe(camera, a, noise_px=2.0, occlusion=0.2, seed=9, reference=s)
    other = observe(camera, a, noise_px=2.0, occlusion=0.2, seed=10, reference=s)
    for x, y in zip(first, again):
        assert np.array_equal(x, y, equal_nan=True)
    assert not np.array_equal(first[0], other[0], equal_nan=True)


def test_custom_lengths_and_rerooted_model():
    s = load_skeleton('h36m17', reference_joint='thorax')
    rng = np.random.default_rng(0)
    lengths = HUMAN_LENGTHS_H36M * rng.uniform(0.8, 1.2, 16)
    joints = make_motion(s, lengths, 200, motion='walk')
    assert part_length_error(s, joints, lengths) < 1e-12
    by_name = {name: float(v) for name, v in zip(s.part_names, lengths)}
    flipped = {'-'.join(reversed(name.split('-'))): v for name, v in by_name.items()}
    assert np.array_equal(make_motion(s, by_name, 20), make_motion(s, flipped, 20))


def test_bad_arguments():
    s = load_skeleton('h36m17')
    with pytest.raises(ValueError, match='unknown motion'):
        make_motion(s, HUMAN_LENGTHS_H36M, 10, motion='dance')
    with pytest.raises(ValueError, match='16 part lengths'):
        make_motion(s, HUMAN_LENGTHS_H36M[:5], 10)
    with pytest.raises(ValueError, match='> 0'):
        make_motion(s, -HUMAN_LENGTHS_H36M, 10)
    with pytest.raises(ValueError, match='no length for part'):
        make_motion(s, {'pelvis-r_hip': 0.1}, 10)
    with pytest.raises(ValueError, match='n_frames'):
        make_motion(s, HUMAN_LENGTHS_H36M, 0)


def test_default_camera():
    info, camera = default_camera()
    assert (info.width, info.height) == (1280, 720)
    assert info.k == (1100.0, 0.0, 640.0, 0.0, 1100.0, 360.0, 0.0, 0.0, 1.0)
    assert not camera.distorted and camera.projection == 'perspective'
    info, camera = default_camera(640, 480, 500.0, distorted=True)
    assert camera.distorted and info.distortion_model == 'plumb_bob' and any(info.d)
    assert (camera.cx, camera.cy, camera.fx) == (320.0, 240.0, 500.0)
    _, ortho = default_camera(projection='orthographic')
    assert ortho.projection == 'orthographic'


def test_observe_exact_and_depths():
    s = load_skeleton('body25')
    joints = make_motion(s, human_lengths(s), 30, motion='turn')
    _, camera = default_camera(distorted=True)
    pixels, confidences, depths = observe(camera, joints, reference=s)
    assert pixels.shape == (30, 25, 2) and confidences.shape == (30, 25)
    assert np.all(confidences == 1.0)
    assert np.array_equal(depths, joints[:, s.reference, 2])
    for t in (0, 29):
        origins, directions = camera.rays(pixels[t])
        back = origins + joints[t, :, 2:3] * directions
        assert np.max(np.abs(back - joints[t])) < 1e-9
    # the reference index may be given directly; 0 (h36m17's pelvis) is the default
    assert np.array_equal(observe(camera, joints, reference=8)[2], depths)
    assert np.array_equal(observe(camera, joints)[2], joints[:, 0, 2])


def test_observe_orthographic():
    s = load_skeleton('h36m17')
    joints = make_motion(s, HUMAN_LENGTHS_H36M, 10, motion='wave')
    _, camera = default_camera(projection='orthographic')
    pixels, _, depths = observe(camera, joints)
    origins, directions = camera.rays(pixels[4], depths[4])
    assert np.max(np.abs(origins + joints[4, :, 2:3] * directions - joints[4])) < 1e-9


def test_observe_noise_and_occlusion():
    s = load_skeleton('h36m17')
    joints = make_motion(s, HUMAN_LENGTHS_H36M, 400, motion='mixed')
    _, camera = default_camera()
    exact, _, _ = observe(camera, joints)
    pixels, confidences, depths = observe(camera, joints, noise_px=3.0, occlusion=0.25, seed=1)
    missing = confidences == 0.0
    assert np.all(np.isnan(pixels[missing])) and np.all(np.isfinite(pixels[~missing]))
    assert np.all(confidences[~missing] == 1.0)
    assert not missing[:, s.reference].any()
    assert 0.2 < missing[:, 1:].mean() < 0.3
    residual = (pixels - exact)[~missing]
    assert abs(residual.std() - 3.0) < 0.15 and abs(residual.mean()) < 0.2
    assert np.array_equal(depths, joints[:, 0, 2])      # the depth itself is exact


def test_observe_clip_to_image():
    s = load_skeleton('h36m17')
    joints = make_motion(s, HUMAN_LENGTHS_H36M, 5) + [3.0, 0.0, 0.0]   # walked off to the right
    _, camera = default_camera()
    pixels, confidences, _ = observe(camera, joints, clip_to_image=True)
    outside = ~camera.contains(observe(camera, joints)[0])
    assert outside.any()
    assert np.array_equal(confidences == 0.0, outside)


def test_reflections_oracle():
    s = load_skeleton('h36m17')
    joints = make_motion(s, HUMAN_LENGTHS_H36M, 50, motion='turn')
    signs = true_reflections(s, joints)
    assert signs.shape == (50, 16) and set(np.unique(signs)) <= {-1.0, 0.0, 1.0}
    frame = joints[7]
    for k in range(16):
        start, end = frame[s.part_start[k]], frame[s.part_end[k]]
        ray = end / end[2]
        closest_depth = ray @ start / (ray @ ray)
        assert signs[7, k] == np.sign(end[2] - closest_depth)
    assert np.array_equal(true_reflections(s, frame), signs[7])
    ortho = true_reflections(s, frame, projection='orthographic')
    assert np.array_equal(ortho, np.sign(frame[s.part_end, 2] - frame[s.part_start, 2]))


@pytest.mark.parametrize('name', BUILTINS + ('lamp',))
@pytest.mark.parametrize('projection', ['perspective', 'orthographic'])
def test_perpendicular_views(name, projection):
    s = generic_skeleton() if name == 'lamp' else load_skeleton(name)
    lengths = GENERIC_LENGTHS if name == 'lamp' else human_lengths(s)
    joints, parts = perpendicular_views(s, lengths, projection=projection, seed=2)
    assert parts == s.topdown
    assert joints.shape == (s.num_parts, s.num_joints, 3)
    assert part_length_error(s, joints, lengths) < 1e-12
    info, camera = default_camera(distorted=True, projection=projection)
    pixels, _, depths = observe(camera, joints, reference=s)
    assert np.all(camera.contains(pixels))
    for i, k in enumerate(parts):
        assert abs(perpendicularity(s, joints[i], k, projection)) < 1e-12
        assert true_reflections(s, joints[i], projection)[k] == 0.0
        # the paper's formula (1): the start joint's distance from the end joint's viewing
        # ray, seen through the distorted camera, is exactly the part length
        origins, directions = camera.rays(pixels[i], depths[i])
        o, d = origins[s.part_end[k]], directions[s.part_end[k]]
        start = joints[i, s.part_start[k]]
        closest = o + d * ((start - o) @ d) / (d @ d)
        assert np.linalg.norm(start - closest) == pytest.approx(lengths[k], abs=1e-9)


def test_perpendicular_views_repeated_and_seeded():
    s = load_skeleton('h36m17')
    joints, parts = perpendicular_views(s, HUMAN_LENGTHS_H36M, frames_per_part=3)
    assert len(parts) == 48 and parts[:3] == (s.topdown[0],) * 3
    for i, k in enumerate(parts):
        assert abs(perpendicularity(s, joints[i], k)) < 1e-12
    again, _ = perpendicular_views(s, HUMAN_LENGTHS_H36M, frames_per_part=3)
    assert np.array_equal(joints, again)
    other, _ = perpendicular_views(s, HUMAN_LENGTHS_H36M, frames_per_part=3, seed=1)
    assert not np.allclose(joints, other)
