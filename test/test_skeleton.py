"""Tests of the skeleton models: built-ins, validation errors, derived tree structure."""

from pathlib import Path

from jointed_motion_ros.errors import JointedMotionError, SkeletonError
from jointed_motion_ros.skeleton import (
    builtin_skeleton_dir, builtin_skeleton_names, load_skeleton, Skeleton, skeleton_from_dict)
import numpy as np
import pytest

H36M_JOINTS = ['pelvis', 'r_hip', 'r_knee', 'r_ankle', 'l_hip', 'l_knee', 'l_ankle', 'spine',
               'thorax', 'neck', 'head', 'l_shoulder', 'l_elbow', 'l_wrist', 'r_shoulder',
               'r_elbow', 'r_wrist']
H36M_PARENTS = [0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15]
COCO_JOINTS = ['nose', 'l_eye', 'r_eye', 'l_ear', 'r_ear', 'l_shoulder', 'r_shoulder',
               'l_elbow', 'r_elbow', 'l_wrist', 'r_wrist', 'l_hip', 'r_hip', 'l_knee',
               'r_knee', 'l_ankle', 'r_ankle']
BODY25_JOINTS = ['Nose', 'Neck', 'RShoulder', 'RElbow', 'RWrist', 'LShoulder', 'LElbow',
                 'LWrist', 'MidHip', 'RHip', 'RKnee', 'RAnkle', 'LHip', 'LKnee', 'LAnkle',
                 'REye', 'LEye', 'REar', 'LEar', 'LBigToe', 'LSmallToe', 'LHeel', 'RBigToe',
                 'RSmallToe', 'RHeel']
BODY25_PAIRS = [(1, 8), (1, 2), (1, 5), (2, 3), (3, 4), (5, 6), (6, 7), (8, 9), (9, 10),
                (10, 11), (8, 12), (12, 13), (13, 14), (1, 0), (0, 15), (15, 17), (0, 16),
                (16, 18), (14, 19), (19, 20), (14, 21), (11, 22), (22, 23), (11, 24)]


def chain(n=4, **extra):
    """Return a small valid model dict: a chain j0-j1-...-j(n-1)."""
    data = {'name': 'chain', 'joints': [f'j{i}' for i in range(n)],
            'parts': [[f'j{i}', f'j{i + 1}'] for i in range(n - 1)]}
    data.update(extra)
    return data


def mirror(joint):
    """Swap the side of a joint name (l_x <-> r_x, Lx <-> Rx)."""
    swap = {'l_': 'r_', 'r_': 'l_', 'L': 'R', 'R': 'L'}
    for prefix, other in swap.items():
        if joint.startswith(prefix) and (len(prefix) == 2 or joint[1:2].isupper()):
            return other + joint[len(prefix):]
    return joint


def check_structure(s: Skeleton):
    """Every derived field agrees with a brute-force reading of the tree."""
    P, J = s.num_parts, s.num_joints
    assert P == J - 1
    assert sorted(s.topdown) == list(range(P))
    position = {k: i for i, k in enumerate(s.topdown)}
    for k in range(P):
        a, b = s.part_joints[k]
        assert {int(s.part_start[k]), int(s.part_end[k])} == {a, b}
        assert s.part_of_joint[s.part_end[k]] == k
        p = s.parent_part[k]
        if p < 0:
            assert s.part_start[k] == s.reference
        else:
            assert s.part_end[p] == s.part_start[k]
            assert position[p] < position[k]   # parent before child
            assert k in s.below[p]
    assert s.part_of_joint[s.reference] == -1
    assert sorted(s.part_of_joint.tolist()) == [-1] + list(range(P))
    for k in range(P):
        # below[k]: exactly the parts whose chain to the root passes through k
        expected = set()
        for c in range(P):
            q = s.parent_part[c]
            while q >= 0:
                if q == k:
                    expected.add(c)
                    break
                q = s.parent_part[q]
        assert s.below[k] == frozenset(expected)
        assert k not in s.below[k]
    # BFS: the depth (number of parts to the root) never decreases along topdown
    depth = []
    for k in s.topdown:
        d, q = 0, s.parent_part[k]
        while q >= 0:
            d, q = d + 1, s.parent_part[q]
        depth.append(d)
    assert depth == sorted(depth)


def test_builtin_names():
    names = builtin_skeleton_names()
    assert {'h36m17', 'coco17', 'body25'} <= set(names)
    assert builtin_skeleton_dir() == Path(__file__).resolve().parent.parent / 'config' / \
        'skeletons'


def test_h36m17_exactly_as_interface():
    s = load_skeleton('h36m17')
    assert s.name == 'h36m17'
    assert list(s.joint_names) == H36M_JOINTS
    assert s.reference == 0 and s.reference_name == 'pelvis'
    assert s.num_joints == 17 and s.num_parts == 16
    for k in range(16):
        assert s.part_end[k] == k + 1
        assert s.part_start[k] == H36M_PARENTS[k]
    assert s.part_names[0] == 'pelvis-r_hip'
    assert s.part_names[15] == 'r_elbow-r_wrist'
    check_structure(s)


def test_coco17_order_and_tree():
    s = load_skeleton('coco17')
    assert list(s.joint_names) == COCO_JOINTS
    assert s.reference_name == 'l_hip'
    non_root = [j for j in range(17) if j != s.reference]
    assert [int(e) for e in s.part_end] == non_root   # ordered by child joint index
    check_structure(s)


def test_body25_order_and_openpose_tree():
    s = load_skeleton('body25')
    assert list(s.joint_names) == BODY25_JOINTS
    assert s.reference_name == 'MidHip'
    assert {frozenset(p) for p in s.part_joints} == {frozenset(p) for p in BODY25_PAIRS}
    non_root = [j for j in range(25) if j != s.reference]
    assert [int(e) for e in s.part_end] == non_root
    check_structure(s)


@pytest.mark.parametrize('name', ['h36m17', 'coco17', 'body25'])
def test_builtin_symmetric_parts_are_left_right_pairs(name):
    s = load_skeleton(name)
    assert len(s.symmetric_parts) >= 6
    for a, b in s.symmetric_parts:
        na, nb = s.part_names[a].split('-'), s.part_names[b].split('-')
        assert na != nb
        assert [mirror(n) for n in na] == nb


@pytest.mark.parametrize('name', ['h36m17', 'coco17', 'body25'])
def test_reroot_every_joint(name):
    base = load_skeleton(name)
    for joint in base.joint_names:
        s = load_skeleton(name, reference_joint=joint)
        assert s.reference_name == joint
        assert s.part_joints == base.part_joints      # part order never changes
        assert s.symmetric_parts == base.symmetric_parts
        check_structure(s)
        assert s == base.rerooted(joint)


def test_reroot_reverses_parts_on_the_path():
    s = load_skeleton('h36m17', reference_joint='r_wrist')
    assert s.reference_name == 'r_wrist'
    assert s.part_names[15] == 'r_wrist-r_elbow'
    assert s.part_names[0] == 'pelvis-r_hip'
    assert s.parent_part[15] == -1
    assert s.topdown[0] == 15
    assert s.below[15] == frozenset(range(15))
    assert s.part_of_joint[16] == -1 and s.part_of_joint[15] == 15


def test_h36m_below_sets():
    s = load_skeleton('h36m17')
    assert s.below[0] == {1, 2}
    assert s.below[2] == frozenset()
    assert s.below[6] == set(range(7, 16))
    assert s.below[7] == set(range(8, 16))
    assert s.below[10] == {11, 12}
    assert s.parent_part[:7] == (-1, 0, 1, -1, 3, 4, -1)
    assert set(s.topdown[:3]) == {0, 3, 6}


def test_empty_reference_keeps_default():
    assert load_skeleton('h36m17', reference_joint='').reference_name == 'pelvis'
    assert load_skeleton('h36m17', reference_joint=None).reference_name == 'pelvis'


def test_signature_stable_and_sensitive():
    a = load_skeleton('h36m17')
    assert a.signature() == load_skeleton('h36m17').signature()
    assert len(a.signature()) == 64
    assert a.signature() != load_skeleton('h36m17', 'thorax').signature()
    assert a.signature() != load_skeleton('coco17').signature()
    # a part written the other way round is the same part
    data = chain()
    flipped = chain(parts=[['j1', 'j0'], ['j1', 'j2'], ['j3', 'j2']])
    assert skeleton_from_dict(data).signature() == skeleton_from_dict(flipped).signature()
    renamed = chain()
    renamed['joints'] = ['j0', 'j1', 'j2', 'x']
    renamed['parts'][-1] = ['j2', 'x']
    assert skeleton_from_dict(renamed).signature() != skeleton_from_dict(data).signature()


def test_frozen_and_hashable():
    s = load_skeleton('h36m17')
    with pytest.raises(AttributeError):
        s.reference = 3
    with pytest.raises(ValueError):
        s.part_start[0] = 5
    assert hash(s) == hash(load_skeleton('h36m17'))


def test_default_reference_is_first_joint():
    s = skeleton_from_dict(chain())
    assert s.reference_name == 'j0'
    assert s.topdown == (0, 1, 2)
    s = skeleton_from_dict(chain(reference_joint='j2'))
    assert s.part_names == ('j1-j0', 'j2-j1', 'j2-j3')
    assert s.below[1] == {0}


def test_load_from_path(tmp_path):
    path = tmp_path / 'arm.yaml'
    path.write_text('name: arm\njoints: [a, b, c]\nparts:\n  - [a, b]\n  - [b, c]\n')
    s = load_skeleton(str(path))
    assert s.name == 'arm' and s.num_parts == 2
    assert load_skeleton(path, reference_joint='c').reference_name == 'c'
    nameless = tmp_path / 'lamp.yaml'
    nameless.write_text('joints: [a, b]\nparts: [[a, b]]\n')
    assert load_skeleton(str(nameless)).name == 'lamp'


def test_direct_construction_validates():
    s = Skeleton('t', ('a', 'b', 'c'), ((0, 1), (1, 2)), 1)
    assert s.part_names == ('b-a', 'b-c')
    with pytest.raises(SkeletonError, match='self-loop'):
        Skeleton('t', ('a', 'b'), ((1, 1),), 0)
    with pytest.raises(SkeletonError, match='unknown joint index 5'):
        Skeleton('t', ('a', 'b'), ((0, 5),), 0)
    with pytest.raises(SkeletonError, match='out of range'):
        Skeleton('t', ('a', 'b'), ((0, 1),), 2)
    with pytest.raises(SkeletonError, match='unknown part 3'):
        Skeleton('t', ('a', 'b'), ((0, 1),), 0, ((0, 3),))


# ---------------------------------------------------------------- validation errors

def err(data, match, reference_joint=None):
    with pytest.raises(SkeletonError, match=match) as info:
        skeleton_from_dict(data, reference_joint=reference_joint, source='test.yaml')
    assert isinstance(info.value, ValueError) and isinstance(info.value, JointedMotionError)
    return str(info.value)


def test_error_cycle():
    data = chain(parts=[['j0', 'j1'], ['j1', 'j2'], ['j2', 'j0']])
    msg = err(data, 'not a tree.*cycle')
    assert 'disconnected' not in msg


def test_error_disconnected():
    msg = err(chain(parts=[['j0', 'j1'], ['j2', 'j3']]), 'disconnected')
    assert "'j2'" in msg and "'j3'" in msg


def test_error_part_count():
    err(chain(parts=[['j0', 'j1'], ['j1', 'j2']]), r'3 parts|2 parts for 4 joints')
    err(chain(parts=[['j0', 'j1'], ['j1', 'j2'], ['j2', 'j3'], ['j0', 'j3']]),
        r'4 parts for 4 joints.*has 3 parts')


def test_error_joint_named_twice():
    data = chain()
    data['joints'][2] = 'j0'
    err(data, "joint 'j0' is named twice")


def test_error_unknown_joint_in_part():
    err(chain(parts=[['j0', 'j1'], ['j1', 'elbow'], ['j2', 'j3']]), "unknown joint 'elbow'")


def test_error_self_loop():
    err(chain(parts=[['j0', 'j1'], ['j1', 'j1'], ['j2', 'j3']]), 'self-loop')


def test_error_part_listed_twice():
    err(chain(parts=[['j0', 'j1'], ['j1', 'j0'], ['j2', 'j3']]), 'listed twice')


def test_error_bad_part_shape():
    err(chain(parts=[['j0', 'j1', 'j2']]), 'pair of joint names')
    err(chain(parts='j0-j1'), 'parts must be a list')
    err(chain(joints='j0 j1'), 'joints must be a list')


def test_error_unknown_reference_lists_names():
    msg = err(chain(), 'unknown reference joint', reference_joint='hand')
    assert 'j0, j1, j2, j3' in msg
    err(chain(reference_joint='foot'), "unknown reference joint 'foot'")
    with pytest.raises(SkeletonError, match='r_wrist'):
        load_skeleton('h36m17', reference_joint='wrist')


def test_error_symmetric_unknown_part():
    err(chain(symmetric_parts=[[['j0', 'j1'], ['j0', 'j2']]]), 'unknown part j0-j2')
    err(chain(symmetric_parts=[[['j0', 'j1'], ['j0', 'x']]]), "unknown joint 'x'")
    err(chain(symmetric_parts=[['j0', 'j1']]), 'pair of joint names')
    err(chain(symmetric_parts=[[['j0', 'j1'], ['j0', 'j1']]]), 'with itself')
    ok = skeleton_from_dict(chain(symmetric_parts=[[['j1', 'j0'], ['j3', 'j2']]]))
    assert ok.symmetric_parts == ((0, 2),)


def test_error_missing_keys():
    err({'joints': ['a', 'b']}, "missing required key 'parts'")
    err({'parts': [['a', 'b']]}, "missing required key 'joints'")
    err(['a', 'b'], 'must be a mapping')
    err({'joints': [], 'parts': []}, 'no joints')


def test_error_file_not_yaml(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('joints: [a, b\nparts: {{{')
    with pytest.raises(SkeletonError, match='not valid YAML') as info:
        load_skeleton(str(path))
    assert str(path) in str(info.value)
    path.write_text('just a string')
    with pytest.raises(SkeletonError, match='not a YAML mapping'):
        load_skeleton(str(path))
    path.write_text('name: x\njoints: [a, b]\n')
    with pytest.raises(SkeletonError, match="bad.yaml.*missing required key 'parts'"):
        load_skeleton(str(path))
    path.write_bytes(b'\xff\xfe\x00bad')
    with pytest.raises(SkeletonError, match='cannot be read|not valid YAML'):
        load_skeleton(str(path))


def test_error_file_errors_name_the_file(tmp_path):
    path = tmp_path / 'cyc.yaml'
    path.write_text('joints: [a, b, c]\nparts: [[a, b], [b, c], [c, a]]\n')
    with pytest.raises(SkeletonError, match='cyc.yaml.*cycle'):
        load_skeleton(str(path))


def test_error_unknown_builtin_lists_builtins():
    with pytest.raises(SkeletonError, match='unknown built-in skeleton') as info:
        load_skeleton('h36m')
    assert 'body25, coco17, h36m17' in str(info.value)
    with pytest.raises(SkeletonError, match='does not exist'):
        load_skeleton('/nonexistent/model.yaml')
    with pytest.raises(SkeletonError):
        load_skeleton('')


def test_arrays_are_int():
    s = load_skeleton('coco17')
    for a in (s.part_start, s.part_end, s.part_of_joint):
        assert a.dtype.kind == 'i'
    assert isinstance(s.parent_part[0], int)
    assert np.all(s.part_start[list(s.topdown)] >= 0)


def test_builtins_found_in_an_installed_prefix(tmp_path):
    """A colcon/pip install: module in lib/python3.X/site-packages, models in share/."""
    import shutil
    import subprocess
    import sys
    repo = Path(__file__).resolve().parent.parent
    package = tmp_path / 'lib' / 'python3.11' / 'site-packages' / 'jointed_motion_ros'
    package.mkdir(parents=True)
    for name in ('__init__.py', 'errors.py', 'skeleton.py'):
        shutil.copy(repo / 'jointed_motion_ros' / name, package / name)
    share = tmp_path / 'share' / 'jointed_motion_ros' / 'config' / 'skeletons'
    share.mkdir(parents=True)
    for model in (repo / 'config' / 'skeletons').glob('*.yaml'):
        shutil.copy(model, share / model.name)
    env = {'PATH': '/usr/bin:/bin', 'PYTHONPATH': str(package.parent)}
    code = ('from jointed_motion_ros.skeleton import builtin_skeleton_dir, load_skeleton; '
            'print(builtin_skeleton_dir()); print(load_skeleton("body25").num_parts)')
    out = subprocess.run([sys.executable, '-c', code], env=env, cwd=tmp_path,
                         capture_output=True, text=True, check=True).stdout.split()
    assert out == [str(share), '24']
