"""The shared pipeline: pixels and depths in, known-truth lengths and joints out; bad input."""

import math

from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
import numpy as np
from poses import random_pose
import pytest

MS = 1_000_000
FOCAL, CX, CY = 1100.0, 640.0, 360.0


def distorted_info():
    return CameraInfoData(width=1280, height=720, distortion_model='plumb_bob',
                          d=(-0.28, 0.09, 0.001, -0.0005, -0.012),
                          k=(FOCAL, 0.0, CX, 0.0, FOCAL * 1.01, CY, 0.0, 0.0, 1.0),
                          r=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                          p=(FOCAL, 0.0, CX, 0.0, 0.0, FOCAL * 1.01, CY, 0.0, 0.0, 0.0, 1.0, 0.0))


class Recorder:
    """Collects the pipeline's log lines."""

    def __init__(self):
        self.lines = []

    def __call__(self, level, message):
        self.lines.append((level, message))

    def text(self):
        return '\n'.join(message for _, message in self.lines)


def make(log=None, **overrides):
    config = PipelineConfig(method='seed', fx=FOCAL, fy=FOCAL, cx=CX, cy=CY)
    for name, value in overrides.items():
        setattr(config, name, value)
    return Pipeline(config, log)


def feed(pipeline, camera, joints, stamp_ns, depth_offset_ns=1 * MS, depth=None,
         reference_depth=None):
    """Publish one frame's keypoints then its depth; return the results."""
    skeleton = pipeline.skeleton
    z0 = joints[skeleton.reference, 2] if reference_depth is None else reference_depth
    pixels = camera.project(joints, reference_depth=z0)
    results = pipeline.on_keypoints(stamp_ns, 'camera_optical', pixels,
                                    np.ones(skeleton.num_joints))
    results += pipeline.on_depth(stamp_ns + depth_offset_ns, z0 if depth is None else depth)
    return results


def side_on_frames(pipeline, count=3, seed=0):
    """Known lengths and frames where every part is seen side-on (no reflection ambiguity)."""
    skeleton = pipeline.skeleton
    rng = np.random.default_rng(seed)
    lengths = rng.uniform(0.1, 0.45, size=skeleton.num_parts)
    frames = [random_pose(skeleton, lengths, rng, side_on=skeleton.topdown)
              for _ in range(count)]
    return lengths, frames


def test_recovers_lengths_and_joints_from_exact_side_on_views():
    pipeline = make()
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY)
    lengths, frames = side_on_frames(pipeline, count=1)
    results = feed(pipeline, camera, frames[0], 33 * MS)
    assert len(results) == 1
    result = results[0]
    np.testing.assert_allclose(result.lengths, lengths, rtol=1e-9)
    np.testing.assert_allclose(result.joints, frames[0], atol=1e-9)
    assert result.frame_id == 'camera_optical' and result.stamp_ns == 33 * MS
    assert pipeline.counters['frames_solved'] == 1


def test_distorted_raw_keypoints_through_camera_info():
    pipeline = make()
    pipeline.on_camera_info(distorted_info())
    camera = CameraModel.from_camera_info(distorted_info())
    lengths, frames = side_on_frames(pipeline, count=1, seed=4)
    results = feed(pipeline, camera, frames[0], 33 * MS)
    np.testing.assert_allclose(results[0].lengths, lengths, rtol=1e-9)
    np.testing.assert_allclose(results[0].joints, frames[0], atol=1e-9)
    assert pipeline.camera_source == 'camera_info'


def test_orthographic_projection():
    pipeline = make(projection='orthographic')
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY, projection='orthographic')
    skeleton = pipeline.skeleton
    rng = np.random.default_rng(2)
    lengths = rng.uniform(0.1, 0.45, size=skeleton.num_parts)
    # Parallel projection: a part is seen side-on when it lies in a plane z = const.
    joints = np.zeros((skeleton.num_joints, 3))
    joints[skeleton.reference] = [0.1, 0.0, 4.0]
    for part in skeleton.topdown:
        angle = rng.uniform(0, 2 * math.pi)
        joints[skeleton.part_end[part]] = joints[skeleton.part_start[part]] + \
            lengths[part] * np.array([math.cos(angle), math.sin(angle), 0.0])
    results = feed(pipeline, camera, joints, 33 * MS)
    np.testing.assert_allclose(results[0].lengths, lengths, rtol=1e-9)
    np.testing.assert_allclose(results[0].joints, joints, atol=1e-9)


def test_orientations_turn_x_onto_each_part():
    pipeline = make()
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY)
    _, frames = side_on_frames(pipeline, count=1)
    result = feed(pipeline, camera, frames[0], 33 * MS)[0]
    skeleton = pipeline.skeleton
    for part in range(skeleton.num_parts):
        x, y, z, w = result.orientations[skeleton.part_end[part]]
        rotated_x = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
        direction = result.joints[skeleton.part_end[part]] - \
            result.joints[skeleton.part_start[part]]
        np.testing.assert_allclose(rotated_x, direction / np.linalg.norm(direction), atol=1e-9)
    np.testing.assert_array_equal(result.orientations[skeleton.reference], [0, 0, 0, 1])


def test_low_confidence_and_nan_joints_are_missing_only_below():
    log = Recorder()
    pipeline = make(log, confidence_threshold=0.5)
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY)
    _, frames = side_on_frames(pipeline, count=1)
    skeleton = pipeline.skeleton
    pixels = camera.project(frames[0])
    confidences = np.ones(skeleton.num_joints)
    elbow, wrist = skeleton.joint_index('l_elbow'), skeleton.joint_index('l_wrist')
    knee, ankle = skeleton.joint_index('r_knee'), skeleton.joint_index('r_ankle')
    confidences[elbow] = 0.2
    pixels[knee] = np.nan
    pipeline.on_keypoints(33 * MS, 'cam', pixels, confidences)
    result = pipeline.on_depth(33 * MS, frames[0][skeleton.reference, 2])[0]
    missing = {elbow, wrist, knee, ankle}
    for joint in range(skeleton.num_joints):
        assert np.isnan(result.joints[joint]).all() == (joint in missing)
        if joint not in missing:
            np.testing.assert_allclose(result.joints[joint], frames[0][joint], atol=1e-9)


@pytest.mark.parametrize('depth', [0.0, -1.0, math.nan, math.inf])
def test_bad_depth_is_dropped_counted_and_logged(depth):
    log = Recorder()
    pipeline = make(log)
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY)
    _, frames = side_on_frames(pipeline, count=2)
    assert feed(pipeline, camera, frames[0], 33 * MS, depth=depth) == []
    assert pipeline.counters['dropped_bad_depth'] == 1
    assert 'reference depth' in log.text() and 'finite number of metres > 0' in log.text()
    assert len(feed(pipeline, camera, frames[1], 66 * MS)) == 1  # still solving


def test_wrong_joint_count_is_dropped():
    log = Recorder()
    pipeline = make(log)
    assert pipeline.on_keypoints(1, 'cam', np.zeros((12, 2)), np.ones(12)) == []
    assert pipeline.counters['dropped_wrong_joint_count'] == 1
    assert "12 poses dropped: skeleton 'h36m17' has 17 joints" in log.text()


def test_no_camera_and_no_fallback_drops_with_reason():
    log = Recorder()
    pipeline = Pipeline(PipelineConfig(method='seed'), log)
    pixels = np.full((17, 2), 300.0)
    pipeline.on_keypoints(MS, 'cam', pixels, np.ones(17))
    assert pipeline.on_depth(MS, 3.0) == []
    assert pipeline.counters['dropped_no_camera'] == 1
    assert 'no camera_info received and no fallback' in log.text()


def test_bad_camera_info_is_refused_and_the_old_camera_kept():
    log = Recorder()
    pipeline = make(log)
    info = distorted_info()
    broken = CameraInfoData(**{**info.__dict__, 'k': (0.0,) * 9})
    pipeline.on_camera_info(broken)
    assert pipeline.counters['dropped_bad_camera_info'] == 1
    assert pipeline.camera_source == 'parameters'
    assert 'camera_info refused' in log.text()


def test_unpaired_frames_are_dropped_not_solved_with_stale_depth():
    pipeline = make(sync_tolerance=0.005)
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY)
    _, frames = side_on_frames(pipeline, count=2)
    assert feed(pipeline, camera, frames[0], 33 * MS, depth_offset_ns=20 * MS) == []
    assert feed(pipeline, camera, frames[1], 66 * MS) != []
    assert pipeline.counters['dropped_unpaired_keypoints'] == 1
    assert pipeline.counters['frames_solved'] == 1


def test_stamps_going_back_a_little_are_dropped_and_a_big_jump_resets():
    log = Recorder()
    pipeline = make(log)
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY)
    _, frames = side_on_frames(pipeline, count=3)
    assert feed(pipeline, camera, frames[0], 5000 * MS)
    lengths = pipeline.solver.lengths
    assert feed(pipeline, camera, frames[1], 4990 * MS, depth_offset_ns=0) == []
    assert pipeline.counters['dropped_out_of_order'] == 1
    assert feed(pipeline, camera, frames[1], 5000 * MS, depth_offset_ns=0) == []
    assert pipeline.counters['dropped_repeated_stamp'] == 1
    # The bag loops: time goes back 5 s. Logged, pairing and tracking reset, lengths kept.
    results = feed(pipeline, camera, frames[2], 10 * MS)
    assert len(results) == 1 and pipeline.counters['time_jumps_back'] == 1
    assert 'time jumped back' in log.text()
    np.testing.assert_array_equal(results[0].lengths, lengths)


def test_reset_forgets_lengths_and_state_survives_a_restart(tmp_path):
    state_file = str(tmp_path / 'state.yaml')
    pipeline = make(state_file=state_file)
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY)
    lengths, frames = side_on_frames(pipeline, count=1)
    feed(pipeline, camera, frames[0], 33 * MS)
    pipeline.close()
    restarted = make(state_file=state_file)
    np.testing.assert_allclose(restarted.solver.lengths, lengths, rtol=1e-9)
    assert restarted.state_status.startswith('loaded from')
    restarted.reset()
    assert (restarted.solver.lengths == 0.0).all()
    assert (make(state_file=state_file).solver.lengths == 0.0).all()  # the reset was saved


def test_corrupt_state_file_is_set_aside_with_a_warning(tmp_path):
    state_file = tmp_path / 'state.yaml'
    state_file.write_text('format: jointed_motion_ros_state\nversion: 1\nsolver: [1, 2')
    log = Recorder()
    pipeline = make(log, state_file=str(state_file))
    assert (pipeline.solver.lengths == 0.0).all()
    assert 'not used because' in log.text() and 'set aside as' in log.text()
    assert not state_file.exists()
    assert len(list(tmp_path.glob('state.yaml.rejected-*'))) == 1


def test_state_with_wrong_solver_fields_is_set_aside(tmp_path):
    state_file = tmp_path / 'state.yaml'
    pipeline = make(state_file=str(state_file))
    pipeline.close()
    text = state_file.read_text().replace('lower_bounds:', 'lower_bounds_x:')
    state_file.write_text(text)
    log = Recorder()
    make(log, state_file=str(state_file))
    assert "solver state does not fit: state field 'lower_bounds'" in log.text()
    assert len(list(tmp_path.glob('state.yaml.rejected-*'))) == 1


def test_unwritable_state_file_warns_once_and_runs_on(tmp_path):
    log = Recorder()
    pipeline = make(log, state_file='/proc/no/such/dir/state.yaml')
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY)
    _, frames = side_on_frames(pipeline, count=2)
    assert not pipeline.save_state() and not pipeline.save_state()
    assert sum('running on without saving' in m for _, m in log.lines) == 1
    assert feed(pipeline, camera, frames[0], 33 * MS)


def test_a_solver_producing_nan_cannot_poison_the_state():
    log = Recorder()
    pipeline = make(log)
    camera = CameraModel.from_intrinsics(FOCAL, FOCAL, CX, CY)
    lengths, frames = side_on_frames(pipeline, count=2)
    feed(pipeline, camera, frames[0], 33 * MS)
    pipeline.save_state()  # persistence off: still the in-memory good state
    real_solve = pipeline.solver.solve

    def poisoned(observation):
        solution = real_solve(observation)
        pipeline.solver._bounds[:] = np.nan
        solution.lengths = np.full_like(solution.lengths, np.nan)
        return solution

    pipeline.solver.solve = poisoned
    assert feed(pipeline, camera, frames[1], 66 * MS) == []
    assert pipeline.counters['dropped_solver_error'] == 1
    np.testing.assert_allclose(pipeline.solver.lengths, lengths, rtol=1e-9)
    assert 'state restored' in log.text()


@pytest.mark.parametrize('silenced', [False, True])
def test_entry_points_keep_numeric_warnings_of_hostile_input_off_the_console(silenced):
    """The node's and the replay's main silence the overflow warnings the drops count."""
    import subprocess
    import sys
    code = '\n'.join((
        'import numpy as np',
        'from jointed_motion_ros.pipeline import silence_numeric_warnings',
        f'if {silenced}: silence_numeric_warnings()',
        'from jointed_motion_ros.camera import CameraInfoData, CameraModel',
        'camera = CameraModel.from_camera_info(CameraInfoData(',
        "    width=1280, height=720, distortion_model='plumb_bob', d=(0.1, 0, 0, 0, 0),",
        '    k=(1100, 0, 640, 0, 1100, 360, 0, 0, 1), r=(1, 0, 0, 0, 1, 0, 0, 0, 1),',
        '    p=(1100, 0, 640, 0, 0, 1100, 360, 0, 0, 0, 1, 0)))',
        'print(camera.rays(np.array([[1e300, 1e300]]))[1])'))
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          check=True)
    assert 'nan' in done.stdout  # the ray is refused either way
    assert ('RuntimeWarning' in done.stderr) is not silenced
