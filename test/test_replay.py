"""jointed_motion_replay: bag round trips against the truth and the Pipeline; refusals."""

import os
from pathlib import Path
import subprocess
import sys

from jointed_motion_ros import replay as replay_module
from jointed_motion_ros.parameters import config_from_values
from jointed_motion_ros.pipeline import Pipeline
from jointed_motion_ros.replay import main, parameter_values
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools.bagfile import (camera_info_message, depth_message, jazzy_typestore,
                                              keypoints_message, read_joints_headers,
                                              read_output_bag, write_input_bag)
import numpy as np
import pytest

FRAMES = 90
FPS = 30.0
T0 = 1_000_000_000_000
MS = 1_000_000
FRAME_ID = 'camera_optical_frame'
OFF = ['-p', "state_file:=''", '--causal']  # the node's frames exactly
PROG = 'jointed_motion_replay'


@pytest.fixture(scope='module')
def scene():
    """Return a moving h36m17 humanoid of known lengths, seen with exact keypoints."""
    pytest.importorskip('jointed_motion_ros.tools.synthetic')
    from jointed_motion_ros.tools.synthetic import default_camera, HUMAN_LENGTHS_H36M, make_motion
    from jointed_motion_ros.tools.synthetic import observe
    skeleton = load_skeleton('h36m17')
    truth = HUMAN_LENGTHS_H36M
    if isinstance(truth, dict):
        truth = [truth[name] for name in skeleton.part_names]
    truth = np.asarray(truth, dtype=float)
    joints = make_motion(skeleton, truth, FRAMES, fps=FPS, motion='mixed', seed=3)
    info, camera = default_camera()
    pixels, confidences, depths = observe(camera, joints, noise_px=0.0, seed=3,
                                          reference=skeleton)
    stamps = [T0 + int(round(t * 1e9 / FPS)) for t in range(FRAMES)]
    return {'skeleton': skeleton, 'truth': truth, 'joints': joints, 'info': info,
            'pixels': pixels, 'confidences': confidences, 'depths': depths, 'stamps': stamps}


def write(scene, path, **kwargs):
    """Write the scene as an input bag (kwargs override the arrays / options)."""
    args = {'camera_info': scene['info'], 'stamps_ns': scene['stamps'],
            'pixels': scene['pixels'], 'confidences': scene['confidences'],
            'depths': scene['depths'], 'frame_id': FRAME_ID}
    args.update(kwargs)
    write_input_bag(path, **args)
    return path


def direct(values, events):
    """Drive a Pipeline with the same parameters directly; events in bag order."""
    pipeline = Pipeline(config_from_values(values))
    results = []
    for kind, stamp, payload in events:
        if kind == 'camera_info':
            pipeline.on_camera_info(payload)
        elif kind == 'depth':
            results += pipeline.on_depth(stamp, payload)
        else:
            results += pipeline.on_keypoints(stamp, FRAME_ID, *payload)
    pipeline.close()
    stamps = np.array([r.stamp_ns for r in results], dtype=np.int64)
    joints = np.array([r.joints for r in results])
    lengths = np.array([r.lengths for r in results])
    return stamps, joints, lengths, pipeline


def scene_events(scene, depth_offsets=None):
    """Return the scene's events in the order write_input_bag records them."""
    events = []
    for t, stamp in enumerate(scene['stamps']):
        offset = 0 if depth_offsets is None else depth_offsets[t]
        events.append((stamp, 0, ('camera_info', stamp, scene['info'])))
        events.append((stamp + offset, 1, ('depth', stamp + offset, scene['depths'][t])))
        events.append((stamp, 2, ('keypoints', stamp,
                                  (scene['pixels'][t], scene['confidences'][t]))))
    events.sort(key=lambda e: (e[0], e[1]))
    return [e[2] for e in events]


def error_lines(text):
    """Return the lines of ``text`` that are the replay's error lines."""
    return [line for line in text.splitlines() if line.startswith(f'{PROG}: error:')]


def assert_refused(capsys, code, argv, output, expect):
    """Run main(argv): exit ``code``, one error line containing ``expect``, no output left."""
    assert main(argv) == code
    captured = capsys.readouterr()
    errors = error_lines(captured.err)
    assert len(errors) == 1, captured.err
    assert expect in errors[0], errors[0]
    assert captured.err.strip().splitlines()[-1] == errors[0]
    assert 'Traceback' not in captured.err
    assert not Path(output).exists()
    assert not list(Path(output).parent.glob(f'.{Path(output).name}.partial-*'))
    return errors[0]


# ----------------------------------------------------------------------------- round trips

@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
@pytest.mark.parametrize('method', ['seed', 'robust'])
def test_round_trip_matches_pipeline_and_truth(scene, tmp_path, capsys, storage, method):
    if method == 'robust':
        pytest.importorskip('jointed_motion_ros.solvers.robust')
    bag = write(scene, tmp_path / 'in', storage=storage)
    out = tmp_path / 'out'
    assert main([str(bag), str(out), '-q', '-p', f'method:={method}'] + OFF) == 0
    summary = capsys.readouterr().out
    assert f'{FRAMES} keypoints' in summary and 'frames/s' in summary
    for name in scene['skeleton'].part_names:
        assert name in summary
    assert replay_module.input_storage(out) == storage

    stamps, joints, lengths = read_output_bag(out)
    ref_stamps, ref_joints, ref_lengths, _ = direct(
        {'method': method, 'state_file': ''}, scene_events(scene))
    assert len(stamps) == FRAMES
    assert np.array_equal(stamps, ref_stamps)
    assert np.array_equal(joints, ref_joints, equal_nan=True)
    assert np.array_equal(lengths, ref_lengths, equal_nan=True)
    assert stamps.tolist() == scene['stamps']

    # Against the truth: exact keypoints of a known humanoid.
    truth = scene['truth']
    final = lengths[-1]
    assert np.all(np.isfinite(final))
    assert np.nanmean(np.abs(final - truth) / truth) < 0.10
    placed = np.isfinite(joints[-1, :, 0])
    assert placed[scene['skeleton'].reference]
    assert np.allclose(joints[-1, scene['skeleton'].reference],
                       scene['joints'][-1, scene['skeleton'].reference], atol=1e-6)


@pytest.mark.parametrize('method', ['seed', 'robust'])
def test_occluded_joints_stay_nan_exactly_as_in_the_pipeline(scene, tmp_path, capsys, method):
    """Missing keypoints (NaN pixels, confidence 0) give NaN joints, identical to the Pipeline."""
    if method == 'robust':
        pytest.importorskip('jointed_motion_ros.solvers.robust')
    from jointed_motion_ros.tools.synthetic import default_camera, observe
    _, camera = default_camera()
    pixels, confidences, depths = observe(camera, scene['joints'], noise_px=1.0,
                                          occlusion=0.15, seed=5, reference=scene['skeleton'])
    occluded = dict(scene, pixels=pixels, confidences=confidences, depths=depths)
    bag = write(occluded, tmp_path / 'in')
    out = tmp_path / 'out'
    assert main([str(bag), str(out), '-q', '-p', f'method:={method}'] + OFF) == 0
    stamps, joints, lengths = read_output_bag(out)
    ref = direct({'method': method, 'state_file': ''}, scene_events(occluded))
    assert np.isnan(joints).any()
    assert np.array_equal(np.isnan(joints), np.isnan(ref[1]))
    assert np.array_equal(stamps, ref[0])
    assert np.array_equal(joints, ref[1], equal_nan=True)
    assert np.array_equal(lengths, ref[2], equal_nan=True)


def test_output_header_and_bag_time_are_the_keypoints_stamp(scene, tmp_path, capsys):
    bag = write(scene, tmp_path / 'in', depth_stamp_offsets_ns=[2 * MS] * FRAMES)
    out = tmp_path / 'out'
    assert main([str(bag), str(out), '-q', '-p', 'method:=seed'] + OFF) == 0
    headers = read_joints_headers(out)
    assert [h[0] for h in headers] == scene['stamps']
    assert [h[1] for h in headers] == scene['stamps']
    assert {h[2] for h in headers} == {FRAME_ID}


@pytest.mark.parametrize('offset_ms', [-3, 3])
def test_depth_offsets_pair_exactly_like_the_pipeline(scene, tmp_path, capsys, offset_ms):
    offsets = [offset_ms * MS] * FRAMES
    bag = write(scene, tmp_path / 'in', depth_stamp_offsets_ns=offsets)
    out = tmp_path / 'out'
    assert main([str(bag), str(out), '-q', '-p', 'method:=seed'] + OFF) == 0
    stamps, joints, lengths = read_output_bag(out)
    ref = direct({'method': 'seed', 'state_file': ''}, scene_events(scene, offsets))
    assert len(stamps) == FRAMES
    assert np.array_equal(stamps, ref[0])
    assert np.array_equal(joints, ref[1], equal_nan=True)
    assert np.array_equal(lengths, ref[2], equal_nan=True)


def test_single_camera_info_at_first_stamp_comes_first(scene, tmp_path, capsys):
    bag = write(scene, tmp_path / 'in', camera_info_every_frame=False)
    out = tmp_path / 'out'
    assert main([str(bag), str(out), '-q', '-p', 'method:=seed'] + OFF) == 0
    stamps, _, _ = read_output_bag(out)
    assert stamps.tolist() == scene['stamps']
    assert '1 camera_info' in capsys.readouterr().out


def test_bag_order_not_header_order(scene, tmp_path, capsys):
    """Depths recorded late (after the next keypoints) are fed in bag order, as published."""
    from rosbags.rosbag2 import Writer
    typestore = jazzy_typestore()
    late = 40 * MS  # record time of each depth: its stamp + 40 ms, after the next frame
    recorded = []
    for t, stamp in enumerate(scene['stamps']):
        recorded.append((stamp, 0, 'camera_info', stamp, scene['info']))
        recorded.append((stamp + 1 * MS, 2, 'keypoints', stamp,
                         (scene['pixels'][t], scene['confidences'][t])))
        recorded.append((stamp + late, 1, 'depth', stamp, scene['depths'][t]))
    recorded.sort(key=lambda r: (r[0], r[1]))
    bag = tmp_path / 'in'
    with Writer(bag, version=9) as writer:
        conns = {'keypoints': writer.add_connection('/keypoints', 'geometry_msgs/msg/PoseArray',
                                                    typestore=typestore),
                 'depth': writer.add_connection('/reference_depth',
                                                'geometry_msgs/msg/PointStamped',
                                                typestore=typestore),
                 'camera_info': writer.add_connection('/camera_info',
                                                      'sensor_msgs/msg/CameraInfo',
                                                      typestore=typestore)}
        for bag_time, _, kind, stamp, payload in recorded:
            if kind == 'keypoints':
                msg = keypoints_message(typestore, stamp, FRAME_ID, *payload)
            elif kind == 'depth':
                msg = depth_message(typestore, stamp, FRAME_ID, payload)
            else:
                msg = camera_info_message(typestore, payload, stamp, FRAME_ID)
            writer.write(conns[kind], bag_time, typestore.serialize_cdr(msg, conns[kind].msgtype))
    out = tmp_path / 'out'
    assert main([str(bag), str(out), '-q', '-p', 'method:=seed'] + OFF) == 0
    stamps, joints, lengths = read_output_bag(out)
    ref = direct({'method': 'seed', 'state_file': ''},
                 [(kind, stamp, payload) for _, _, kind, stamp, payload in recorded])
    assert len(stamps) == FRAMES
    assert np.array_equal(stamps, ref[0])
    assert np.array_equal(joints, ref[1], equal_nan=True)
    assert np.array_equal(lengths, ref[2], equal_nan=True)


def test_console_script(scene, tmp_path):
    """The colcon-installed jointed_motion_replay runs the same main (skipped if stale)."""
    repo = Path(__file__).resolve().parents[1]
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(repo / '.colcon' / 'install' / 'jointed_motion_ros')
    python = f'python{sys.version_info[0]}.{sys.version_info[1]}'
    source = (repo / 'jointed_motion_ros' / 'replay.py').read_bytes()
    for install in prefixes:  # where ros2 run looks: <prefix>/lib/<package>/<executable>
        script = install / 'lib' / 'jointed_motion_ros' / 'jointed_motion_replay'
        site = install / 'lib' / python / 'site-packages'
        installed = site / 'jointed_motion_ros' / 'replay.py'
        if script.exists() and installed.exists() and installed.read_bytes() == source:
            break
    else:
        pytest.skip('no current colcon install of jointed_motion_replay (scripts/test.sh '
                    'builds one)')
    bag = write(scene, tmp_path / 'in')
    out = tmp_path / 'out'
    env = dict(os.environ, PYTHONPATH=str(site))
    done = subprocess.run([sys.executable, str(script), str(bag), str(out), '-q',
                           '-p', 'method:=seed', '-p', "state_file:=''"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert 'frames/s' in done.stdout
    assert len(read_output_bag(out)[0]) == FRAMES
    done = subprocess.run([sys.executable, str(script), str(bag), str(out), '-q'],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == replay_module.EXIT_OUTPUT
    assert len(done.stderr.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- parameters

def test_p_values_are_yaml():
    values = parameter_values([], ["state_file:=''", 'sync_tolerance:=0.01', 'method:=seed',
                                   'keypoints_rectified:=true', 'max_pending_frames:=7',
                                   'method:=robust'])
    assert values == {'state_file': '', 'sync_tolerance': 0.01, 'method': 'robust',
                      'keypoints_rectified': True, 'max_pending_frames': 7}
    assert config_from_values(values).state_file is None


def test_state_file_as_in_the_node(scene, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros_home'))
    bag = write(scene, tmp_path / 'in')
    state = tmp_path / 'ros_home' / 'jointed_motion_ros' / 'state.yaml'
    assert main([str(bag), str(tmp_path / 'off'), '-q', '-p', 'method:=seed'] + OFF) == 0
    assert not state.exists()
    assert 'persistence off' in capsys.readouterr().out
    assert main([str(bag), str(tmp_path / 'on1'), '-q', '-p', 'method:=seed']) == 0
    assert state.exists()
    capsys.readouterr()
    assert main([str(bag), str(tmp_path / 'on2'), '-q', '-p', 'method:=seed']) == 0
    assert f'loaded from {state}' in capsys.readouterr().out
    custom = tmp_path / 'mine.yaml'
    assert main([str(bag), str(tmp_path / 'on3'), '-q', '-p', 'method:=seed',
                 '-p', f'state_file:={custom}']) == 0
    assert custom.exists()


@pytest.mark.parametrize('section', ['jointed_motion_node', '/**'])
def test_params_file(scene, tmp_path, capsys, section):
    params = tmp_path / 'params.yaml'
    params.write_text(f'{section}:\n  ros__parameters:\n    method: seed\n'
                      "    state_file: ''\n    sync_tolerance: 0.004\n"
                      '    use_sim_time: true\n')
    bag = write(scene, tmp_path / 'in')
    out = tmp_path / 'out'
    assert main([str(bag), str(out), '-q', '--params-file', str(params)]) == 0
    text = capsys.readouterr().out
    assert 'method seed' in text
    assert 'ignored: use_sim_time' in text
    # -p comes after the file: it wins.
    assert main([str(bag), str(tmp_path / 'out2'), '-q', '--params-file', str(params),
                 '-p', 'method:=seed', '-p', 'sync_tolerance:=0.0']) == 0


def test_unreadable_or_bad_params(scene, tmp_path, capsys):
    bag = write(scene, tmp_path / 'in')
    out = tmp_path / 'out'
    usage = replay_module.EXIT_USAGE
    assert_refused(capsys, usage, [str(bag), str(out), '--params-file',
                                   str(tmp_path / 'missing.yaml')], out, 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('jointed_motion_node: [unclosed\n  ros__parameters: {\n')
    assert_refused(capsys, usage, [str(bag), str(out), '--params-file', str(bad)], out,
                   'bad.yaml')
    assert_refused(capsys, usage, [str(bag), str(out), '--params-file', str(tmp_path)], out,
                   str(tmp_path))
    assert_refused(capsys, usage, [str(bag), str(out), '-p', 'method:=fastest'] + OFF, out,
                   'method')
    assert_refused(capsys, usage, [str(bag), str(out), '-p', 'no_such_parameter:=1'] + OFF,
                   out, 'no_such_parameter')
    assert_refused(capsys, usage, [str(bag), str(out), '-p', 'method'] + OFF, out, 'method')


# ----------------------------------------------------------------------------- refusals

def test_refuses_to_overwrite(scene, tmp_path, capsys):
    bag = write(scene, tmp_path / 'in')
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'precious.txt').write_text('keep me')
    assert main([str(bag), str(out), '-q', '-p', 'method:=seed'] + OFF) == \
        replay_module.EXIT_OUTPUT
    captured = capsys.readouterr()
    assert len(captured.err.strip().splitlines()) == 1
    assert 'exists' in captured.err and 'Traceback' not in captured.err
    assert (out / 'precious.txt').read_text() == 'keep me'
    assert sorted(p.name for p in out.iterdir()) == ['precious.txt']
    # The input itself is refused as an output too.
    assert main([str(bag), str(bag), '-q'] + OFF) == replay_module.EXIT_OUTPUT
    assert (bag / 'metadata.yaml').exists()
    capsys.readouterr()
    # An output in a directory that does not exist: refused, nothing created.
    nowhere = tmp_path / 'no' / 'such' / 'out'
    assert_refused(capsys, replay_module.EXIT_OUTPUT,
                   [str(bag), str(nowhere), '-p', 'method:=seed'] + OFF, nowhere, 'output')
    assert not (tmp_path / 'no').exists()


def test_missing_bag(tmp_path, capsys):
    out = tmp_path / 'out'
    line = assert_refused(capsys, replay_module.EXIT_INPUT,
                          [str(tmp_path / 'nope'), str(out)] + OFF, out, 'does not exist')
    assert 'nope' in line


def test_missing_topic(scene, tmp_path, capsys):
    topics = ('/detector/keypoints', '/reference_depth', '/camera_info')
    bag = write(scene, tmp_path / 'in', topics=topics)
    out = tmp_path / 'out'
    assert_refused(capsys, replay_module.EXIT_INPUT, [str(bag), str(out)] + OFF, out,
                   'no topic /keypoints')
    assert main([str(bag), str(out), '-q', '--keypoints-topic', '/detector/keypoints',
                 '-p', 'method:=seed'] + OFF) == 0
    assert len(read_output_bag(out)[0]) == FRAMES


def test_missing_camera_info_needs_fallback_intrinsics(scene, tmp_path, capsys):
    bag = write(scene, tmp_path / 'in', camera_info=None)
    out = tmp_path / 'out'
    assert_refused(capsys, replay_module.EXIT_NOTHING_SOLVED,
                   [str(bag), str(out), '-p', 'method:=seed'] + OFF, out, 'no_camera')
    k = scene['info'].k
    assert main([str(bag), str(out), '-q', '-p', 'method:=seed', '-p', f'fx:={k[0]}',
                 '-p', f'fy:={k[4]}', '-p', f'cx:={k[2]}', '-p', f'cy:={k[5]}'] + OFF) == 0
    assert 'no topic /camera_info' in capsys.readouterr().out


def test_wrong_topic_type(scene, tmp_path, capsys):
    topics = ('/keypoints', '/reference_depth', '/reference_depth_info')
    bag = write(scene, tmp_path / 'in', topics=topics)
    out = tmp_path / 'out'
    assert_refused(capsys, replay_module.EXIT_INPUT,
                   [str(bag), str(out), '--depth-topic', '/reference_depth_info'] + OFF, out,
                   'sensor_msgs/msg/CameraInfo')


def test_wrong_keypoint_count(scene, tmp_path, capsys):
    short = scene['pixels'][:, :15]
    bag = write(scene, tmp_path / 'in', pixels=short, confidences=scene['confidences'][:, :15])
    out = tmp_path / 'out'
    line = assert_refused(capsys, replay_module.EXIT_NOTHING_SOLVED,
                          [str(bag), str(out), '-p', 'method:=seed'] + OFF, out,
                          'wrong_joint_count')
    assert f'wrong_joint_count: {FRAMES}' in line
    # Some frames short: those are dropped and counted, the rest solved.
    pixels = list(scene['pixels'])
    confidences = list(scene['confidences'])
    for t in range(0, FRAMES, 10):
        pixels[t] = pixels[t][:15]
        confidences[t] = confidences[t][:15]
    bag2 = write(scene, tmp_path / 'in2', pixels=pixels, confidences=confidences)
    assert main([str(bag2), str(out), '-q', '-p', 'method:=seed'] + OFF) == 0
    text = capsys.readouterr().out
    assert f'wrong_joint_count: {len(range(0, FRAMES, 10))}' in text
    assert len(read_output_bag(out)[0]) == FRAMES - len(range(0, FRAMES, 10))


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_corrupt_or_truncated_bag(scene, tmp_path, capsys, storage):
    bag = write(scene, tmp_path / 'in', storage=storage)
    data = next(p for p in bag.iterdir() if p.suffix in ('.db3', '.mcap'))
    raw = data.read_bytes()
    out = tmp_path / 'out'
    data.write_bytes(raw[:len(raw) // 2])
    assert_refused(capsys, replay_module.EXIT_INPUT, [str(bag), str(out)] + OFF, out, str(bag))
    data.write_bytes(b'\x00garbage' * 1000)
    assert_refused(capsys, replay_module.EXIT_INPUT, [str(bag), str(out)] + OFF, out, str(bag))
    data.write_bytes(raw)
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [\n')
    assert_refused(capsys, replay_module.EXIT_INPUT, [str(bag), str(out)] + OFF, out, str(bag))


def test_corrupt_message_midway(scene, tmp_path, capsys):
    """A message that does not deserialize stops the run; nothing is left at the output."""
    from rosbags.rosbag2 import Writer
    typestore = jazzy_typestore()
    bag = tmp_path / 'in'
    with Writer(bag, version=9) as writer:
        kp = writer.add_connection('/keypoints', 'geometry_msgs/msg/PoseArray',
                                   typestore=typestore)
        dp = writer.add_connection('/reference_depth', 'geometry_msgs/msg/PointStamped',
                                   typestore=typestore)
        ci = writer.add_connection('/camera_info', 'sensor_msgs/msg/CameraInfo',
                                   typestore=typestore)
        for t, stamp in enumerate(scene['stamps'][:20]):
            writer.write(ci, stamp, typestore.serialize_cdr(
                camera_info_message(typestore, scene['info'], stamp, FRAME_ID), ci.msgtype))
            writer.write(dp, stamp, typestore.serialize_cdr(
                depth_message(typestore, stamp, FRAME_ID, scene['depths'][t]), dp.msgtype))
            raw = typestore.serialize_cdr(keypoints_message(
                typestore, stamp, FRAME_ID, scene['pixels'][t], scene['confidences'][t]),
                kp.msgtype)
            writer.write(kp, stamp, raw[:40] if t == 10 else raw)
    out = tmp_path / 'out'
    assert_refused(capsys, replay_module.EXIT_INPUT,
                   [str(bag), str(out), '-p', 'method:=seed'] + OFF, out, 'corrupt or truncated')


# ----------------------------------------------------------------------------- output

def test_output_storage_option_and_progress(scene, tmp_path, capsys, monkeypatch):
    bag = write(scene, tmp_path / 'in', storage='sqlite3')
    out = tmp_path / 'out'
    assert main([str(bag), str(out), '--output-storage', 'mcap', '-p', 'method:=seed'] +
                OFF) == 0
    captured = capsys.readouterr()
    assert replay_module.input_storage(out) == 'mcap'
    assert list(out.glob('*.mcap'))
    assert '%' not in captured.err  # a short bag: no progress line before 2 s
    monkeypatch.setattr(replay_module, 'PROGRESS_INTERVAL_S', 0.0)
    assert main([str(bag), str(tmp_path / 'out2'), '-p', 'method:=seed'] + OFF) == 0
    progress = [line for line in capsys.readouterr().err.splitlines() if '% (' in line]
    assert progress and all('frames/s' in line for line in progress)


def test_summary(scene, tmp_path, capsys):
    bag = write(scene, tmp_path / 'in')
    out = tmp_path / 'out'
    assert main([str(bag), str(out), '-q', '-p', 'method:=seed'] + OFF) == 0
    text = capsys.readouterr().out
    _, _, lengths = read_output_bag(out)
    assert f'solved    {FRAMES} frames' in text
    assert 'dropped   0' in text
    assert 'wall time' in text and 'frames/s' in text
    for name, value in zip(scene['skeleton'].part_names, lengths[-1]):
        assert f'{name}' in text and f'{value:.4f}' in text


# ----------------------------------------------------------------------------- the node

@pytest.mark.parametrize('params', [{'method': 'seed'}, {'method': 'robust', 'robust.lag': 5}],
                         ids=['seed', 'robust-lag5'])
def test_replay_equals_the_node_fed_in_bag_order(scene, tmp_path, capsys, ros, params):
    """Publish the bag's messages in bag order to an in-process node: the same answers."""
    from rclpy.serialization import deserialize_message
    from rclpy_fixtures import joints_of
    from rosbags.rosbag2 import Reader
    from geometry_msgs.msg import PointStamped, PoseArray
    from sensor_msgs.msg import CameraInfo

    count = 30
    offsets = [(-2 if t % 3 else 3) * MS for t in range(count)]
    bag = write(scene, tmp_path / 'in', stamps_ns=scene['stamps'][:count],
                pixels=scene['pixels'][:count], confidences=scene['confidences'][:count],
                depths=scene['depths'][:count], depth_stamp_offsets_ns=offsets)
    out = tmp_path / 'out'
    settings = [item for name, value in params.items() for item in ('-p', f'{name}:={value}')]
    assert main([str(bag), str(out), '-q'] + settings + OFF) == 0
    stamps, joints, lengths = read_output_bag(out)
    count -= params.get('robust.lag', 0)  # the newest frames wait for frames that never come

    node, peer = ros.start(publish_markers=False, camera_info=False, **params), ros.peer
    kinds = {'/keypoints': (PoseArray, peer.keypoints_pub, 'keypoints_received'),
             '/reference_depth': (PointStamped, peer.depth_pub, 'depths_received'),
             '/camera_info': (CameraInfo, peer.camera_info_pub, 'camera_infos_received')}
    with Reader(bag) as reader:
        for conn, _, raw in reader.messages():
            msgclass, publisher, counter = kinds[conn.topic]
            before = node.pipeline.counters[counter]
            publisher.publish(deserialize_message(bytes(raw), msgclass))
            assert peer.spin_until(lambda: node.pipeline.counters[counter] > before)
    assert peer.spin_until(lambda: len(peer.joints) >= count and len(peer.lengths) >= count)
    node_stamps = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                            for m in peer.joints], dtype=np.int64)
    node_joints = np.array([joints_of(m) for m in peer.joints])
    node_lengths = np.array([np.array(m.data) for m in peer.lengths])
    assert len(stamps) == count
    assert np.array_equal(stamps, node_stamps)
    assert np.array_equal(joints, node_joints, equal_nan=True)
    assert np.array_equal(lengths, node_lengths, equal_nan=True)


def test_single_storage_file_input(scene, tmp_path, capsys):
    bag = write(scene, tmp_path / 'in', storage='mcap')
    single = next(bag.glob('*.mcap'))
    out = tmp_path / 'out'
    assert main([str(single), str(out), '-q', '-p', 'method:=seed'] + OFF) == 0
    assert replay_module.input_storage(out) == 'mcap'
    assert len(read_output_bag(out)[0]) == FRAMES


def test_terminated_run_leaves_nothing(scene, tmp_path):
    """SIGTERM in the middle of a long replay: exit 130, no output, no partial directory."""
    import signal
    import time
    repeats = 40  # 3600 frames: far longer than the wait below
    stamps = [T0 + int(round(t * 1e9 / FPS)) for t in range(FRAMES * repeats)]
    bag = write(scene, tmp_path / 'in', stamps_ns=stamps,
                pixels=np.tile(scene['pixels'], (repeats, 1, 1)),
                confidences=np.tile(scene['confidences'], (repeats, 1)),
                depths=np.tile(scene['depths'], repeats))
    out = tmp_path / 'out'
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(repo))
    process = subprocess.Popen(
        [sys.executable, '-m', 'jointed_motion_ros.replay', str(bag), str(out), '-q',
         '-p', 'method:=robust', '-p', "state_file:=''"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while not list(tmp_path.glob('.out.partial-*')) and process.poll() is None:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        time.sleep(0.3)
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == replay_module.EXIT_INTERRUPTED, err
    assert error_lines(err) == [f'{PROG}: error: interrupted; no output written']
    assert not out.exists()
    assert not list(tmp_path.glob('.out.partial-*'))


# ----------------------------------------------------------------------------- depth sources

def depth_image_scene(scene, encoding, scale=0.5):
    """Per frame a depth image (a patch at each joint's depth, holes) and its CameraInfo."""
    from jointed_motion_ros.tools import synthetic_depth
    from jointed_motion_ros.camera import CameraInfoData, CameraModel
    info = scene['info']
    width, height = int(info.width * scale), int(info.height * scale)
    f = info.k[0] * scale
    cx, cy = (info.k[2] + 0.5) * scale - 0.5, (info.k[5] + 0.5) * scale - 0.5
    dinfo = CameraInfoData(width=width, height=height, distortion_model='plumb_bob',
                           d=(0.0,) * 5, k=(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0),
                           r=info.r, p=(f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0))
    renderer = synthetic_depth.DepthRenderer(CameraModel.from_camera_info(dinfo), width,
                                             height)
    rng = np.random.default_rng(0)
    images = [synthetic_depth.image_fields(synthetic_depth.add_holes(
        renderer.render_patches(frame, half=3), 0.1, rng), encoding, is_bigendian=True)
        for frame in scene['joints']]
    return images, dinfo


DEPTH_IMAGE_ARGS = ['-p', 'method:=seed', '-p', 'reference_depth_source:=depth_image',
                    '-p', 'depth_image_offset:=0.0', '-p', "depth_image_joints:=''"]


@pytest.mark.parametrize('encoding', ['16UC1', '32FC1'])
def test_depth_images_in_the_bag_replay_as_the_pipeline(scene, tmp_path, capsys, encoding):
    images, dinfo = depth_image_scene(scene, encoding)
    topics = ('/keypoints', '/reference_depth', '/camera_info', '/rs/depth', '/rs/depth_info')
    bag = write(scene, tmp_path / 'in', depths=None, depth_images=images,
                depth_camera_info=dinfo, topics=topics)
    out = tmp_path / 'out'
    argv = [str(bag), str(out)] + DEPTH_IMAGE_ARGS + OFF
    assert_refused(capsys, replay_module.EXIT_INPUT, argv, out, 'no topic /depth_image')
    assert_refused(capsys, replay_module.EXIT_NOTHING_SOLVED,
                   argv + ['--depth-image-topic', '/rs/depth'], out, 'depth_image_size')
    assert main(argv + ['-q', '--depth-image-topic', '/rs/depth',
                        '--depth-camera-info-topic', '/rs/depth_info']) == 0
    summary = capsys.readouterr().out
    assert f'{FRAMES} depth images, {FRAMES} depth_camera_info' in summary
    stamps, joints, lengths = read_output_bag(out)
    pipeline = Pipeline(config_from_values({
        'method': 'seed', 'state_file': '', 'reference_depth_source': 'depth_image',
        'depth_image_offset': 0.0, 'depth_image_joints': ''}))
    expected = []
    for t, stamp in enumerate(scene['stamps']):
        pipeline.on_camera_info(scene['info'])
        pipeline.on_depth_camera_info(dinfo)
        expected += pipeline.on_depth_image(stamp, FRAME_ID, **images[t])
        expected += pipeline.on_keypoints(stamp, FRAME_ID, scene['pixels'][t],
                                          scene['confidences'][t])
    assert stamps.tolist() == scene['stamps'] == [r.stamp_ns for r in expected]
    assert np.array_equal(lengths, [r.lengths for r in expected])
    assert np.array_equal(joints, [r.joints for r in expected], equal_nan=True)
    reference = scene['skeleton'].reference
    np.testing.assert_allclose(joints[:, reference, 2], scene['depths'], atol=0.0006)


def test_constant_and_ground_sources_read_no_depth_topic(scene, tmp_path, capsys):
    bag = write(scene, tmp_path / 'in', depths=None)
    out = tmp_path / 'out'
    assert_refused(capsys, replay_module.EXIT_INPUT, [str(bag), str(out)] + OFF, out,
                   'no topic /reference_depth')
    assert main([str(bag), str(out), '-q', '-p', 'method:=seed',
                 '-p', 'reference_depth_source:=constant', '-p', 'reference_depth:=4.0']
                + OFF) == 0
    summary = capsys.readouterr().out
    assert f'read      {FRAMES} keypoints, {FRAMES} camera_info' in summary
    _, joints, _ = read_output_bag(out)
    assert np.all(joints[:, scene['skeleton'].reference, 2] == 4.0)
    from jointed_motion_ros.tools.synthetic import ANKLE_HEIGHT, CAMERA_HEIGHT
    floor = tmp_path / 'floor'
    assert main([str(bag), str(floor), '-q', '-p', 'method:=seed',
                 '-p', 'reference_depth_source:=ground_plane',
                 '-p', f'ground_camera_height:={CAMERA_HEIGHT}',
                 '-p', f'ground_contact_height:={ANKLE_HEIGHT}'] + OFF) == 0
    _, joints, _ = read_output_bag(floor)
    error = joints[:, scene['skeleton'].reference, 2] - scene['depths']
    assert len(error) == FRAMES and np.sqrt(np.mean(error ** 2)) < 0.3


def test_whole_bag_default_uses_every_frame(tmp_path, capsys):
    """
    Without --causal, robust re-solves the bag as one sequence (real motion capture, 3 px).

    Every frame carries the same lengths, at least the live final ones where rays measure them
    (raised where the rays reach past them; the hip and shoulder widths a side view hides are
    inferred, live from their ratio to the limbs, in the whole bag by its own search), and
    the 3D beats what the node published live.
    """
    from jointed_motion_ros.tools.synthetic import default_camera
    from jointed_motion_ros.tools import mocap
    skeleton = load_skeleton('h36m17')
    clip = mocap.load_clips(split='benchmark')[2]
    joints = mocap.in_view(clip.positions[:120], skeleton, 2.4, distance=4.5)
    info, camera = default_camera(f=1145.0)
    pixels = camera.project(joints.reshape(-1, 3)).reshape(len(joints), -1, 2)
    pixels += np.random.default_rng(5).normal(0.0, 3.0, pixels.shape)
    stamps = [T0 + int(round(t * 1e9 / FPS)) for t in range(len(joints))]
    bag = tmp_path / 'in'
    write_input_bag(bag, camera_info=info, stamps_ns=stamps,
                    pixels=pixels, confidences=np.ones(pixels.shape[:2]),
                    depths=joints[:, skeleton.reference, 2], frame_id=FRAME_ID)
    outputs = {}
    # the whole bag's own causal pass runs without the live acceleration bank
    for mode, extra in (('causal', ['--causal', '-p', 'robust.accel_bank:=false']),
                        ('whole', [])):
        out = tmp_path / mode
        assert main([str(bag), str(out), '-q', '-p', "state_file:=''"] + extra) == 0
        outputs[mode] = read_output_bag(out)
    capsys.readouterr()
    _, live, live_lengths = outputs['causal']
    _, whole, whole_lengths = outputs['whole']
    assert np.array_equal(whole_lengths, np.repeat(whole_lengths[:1], len(stamps), axis=0))
    measured = [index for index, name in enumerate(skeleton.part_names)
                if not name.endswith(('_hip', '_shoulder'))]
    assert np.all(whole_lengths[0, measured] >= live_lengths[-1, measured])
    error = {mode: float(np.nanmean(np.linalg.norm(values[1] - joints, axis=2)[:, 1:]))
             for mode, values in outputs.items()}
    assert np.isfinite(whole[:, 1:]).all()
    assert error['whole'] < 0.9 * error['causal']
