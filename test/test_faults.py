"""
Faults a node left running for days meets: state file trouble, broken bags, odd time.

State file: a save killed at any point (a real SIGKILL of a process looping saves, and
injected crashes between every step of a save), writes failing with ENOSPC or EACCES, a
read-only, missing or unreadable location, a file of another skeleton or version, each at the
node level. Bags: the gaps ``test_replay.py`` leaves (a missing depth topic, an empty bag, a
file that is no bag, the output disk filling up mid-run). Time: repeated stamps, a looped bag,
stamps far in the future. (test_state.py, test_pipeline.py, test_replay.py and test_node.py
hold the cases not repeated here.)
"""

import errno
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

from jointed_motion_ros import replay as replay_module
from jointed_motion_ros import state as state_module
from jointed_motion_ros.node import JointedMotionNode
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.state import load_state, save_state
from jointed_motion_ros.tools.bagfile import write_input_bag
import numpy as np
from poses import random_pose
import pytest
from rclpy.parameter import Parameter
from rclpy_fixtures import (CX, CY, depth_raw, F, keypoints_raw, NodeProcess, project,
                            RecordingPublisher)
import yaml

REPO = Path(__file__).resolve().parent.parent
SECOND = 1_000_000_000
MS = 1_000_000
SKELETON = load_skeleton('h36m17')
LENGTHS = np.random.default_rng(21).uniform(0.15, 0.4, size=SKELETON.num_parts)
SIDE_ON = random_pose(SKELETON, LENGTHS, np.random.default_rng(22),
                      side_on=tuple(range(SKELETON.num_parts)))
IS_ROOT = os.geteuid() == 0


def bounds_state(value: float) -> dict:
    """Return a seed solver state with every bound = ``value``."""
    return {'lower_bounds': [value] * SKELETON.num_parts,
            'lengths': [value] * SKELETON.num_parts}


# ----------------------------------------------------------------------------- kill mid-save

SAVER = textwrap.dedent("""
    import pathlib
    import sys
    from jointed_motion_ros.skeleton import load_skeleton
    from jointed_motion_ros.state import save_state
    skeleton = load_skeleton('h36m17')
    i = 1
    while True:
        value = float(i)
        save_state(sys.argv[1], skeleton, 'seed',
                   {'lower_bounds': [value] * skeleton.num_parts,
                    'lengths': [value] * skeleton.num_parts})
        if i == 1:
            pathlib.Path(sys.argv[2]).touch()  # saving from now on
        i += 1
""")


def test_save_killed_at_random_moments_always_leaves_a_loadable_file(tmp_path):
    """SIGKILL a process that saves in a loop; the file must always load, whole."""
    path = tmp_path / 'state.yaml'
    script = tmp_path / 'saver.py'
    script.write_text(SAVER)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO), os.environ.get('PYTHONPATH', '')]))
    rng = random.Random(4)
    seen = set()
    started = tmp_path / 'started'
    for _ in range(6):
        started.unlink(missing_ok=True)
        child = subprocess.Popen([sys.executable, str(script), str(path), str(started)],
                                 env=env)
        try:
            deadline = time.monotonic() + 30.0
            while not started.exists() and time.monotonic() < deadline:
                time.sleep(0.002)
            time.sleep(rng.uniform(0.0, 0.03))  # a few dozen saves, then killed in one
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=10)
        loaded = load_state(path, SKELETON)
        assert loaded is not None and loaded.set_aside_as is None, loaded
        values = set(loaded.solver_state['lower_bounds'] + loaded.solver_state['lengths'])
        assert len(values) == 1 and min(values) >= 1.0, values  # one save, complete
        seen.add(values.pop())
    assert not list(tmp_path.glob('state.yaml.rejected-*'))
    # Temporaries a kill left behind are removed by the next load once they are stale.
    leftovers = list(tmp_path.glob('state.yaml.*.tmp'))
    for leftover in leftovers:
        os.utime(leftover, (time.time() - 3600, time.time() - 3600))
    load_state(path, SKELETON)
    assert not list(tmp_path.glob('state.yaml.*.tmp'))


class Crash(BaseException):
    """A stand-in for the process dying: not an Exception, so nothing handles it."""


@pytest.mark.parametrize('step', ['mkstemp', 'write', 'fsync', 'replace'])
def test_a_save_interrupted_at_any_step_leaves_the_previous_file(tmp_path, monkeypatch, step):
    path = tmp_path / 'state.yaml'
    save_state(path, SKELETON, 'seed', bounds_state(0.25))
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise Crash(step)

    if step == 'write':
        real_fdopen = os.fdopen

        def fdopen(descriptor, *args, **kwargs):
            stream = real_fdopen(descriptor, *args, **kwargs)

            def half_then_crash(text):
                stream.buffer.write(text[:len(text) // 2].encode())
                stream.buffer.flush()
                raise Crash('write')
            stream.write = half_then_crash
            return stream
        monkeypatch.setattr(os, 'fdopen', fdopen)
    else:
        target = tempfile if step == 'mkstemp' else os
        monkeypatch.setattr(target, step, crash)
    with pytest.raises(Crash):
        save_state(path, SKELETON, 'seed', bounds_state(0.75))
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert load_state(path, SKELETON).solver_state == bounds_state(0.25)


@pytest.mark.parametrize('where, code', [
    ('write', errno.ENOSPC), ('fsync', errno.ENOSPC), ('mkstemp', errno.EACCES),
    ('mkstemp', errno.EROFS), ('replace', errno.EACCES)])
def test_a_failing_write_leaves_the_previous_file_and_no_temporary(tmp_path, monkeypatch,
                                                                   where, code):
    path = tmp_path / 'state.yaml'
    save_state(path, SKELETON, 'seed', bounds_state(0.25))
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise OSError(code, os.strerror(code))

    if where == 'write':
        real_fdopen = os.fdopen

        def fdopen(descriptor, *args, **kwargs):
            stream = real_fdopen(descriptor, *args, **kwargs)
            stream.write = fail
            return stream
        monkeypatch.setattr(os, 'fdopen', fdopen)
    else:
        monkeypatch.setattr(tempfile if where == 'mkstemp' else os, where, fail)
    with pytest.raises(state_module.StateFileError, match=os.strerror(code)):
        save_state(path, SKELETON, 'seed', bounds_state(0.75))
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['state.yaml']


def test_a_solver_state_that_is_not_plain_data_is_a_state_file_error(tmp_path):
    with pytest.raises(state_module.StateFileError, match='not plain data'):
        save_state(tmp_path / 'state.yaml', SKELETON, 'seed', {'lower_bounds': object()})
    assert not list(tmp_path.iterdir())


def test_an_unreadable_state_file_is_set_aside_not_overwritten(tmp_path, monkeypatch):
    path = tmp_path / 'state.yaml'
    save_state(path, SKELETON, 'seed', bounds_state(0.3))
    original = path.read_bytes()
    real_read_text = Path.read_text

    def denied(self, *args, **kwargs):
        if self == path:
            raise PermissionError(errno.EACCES, 'Permission denied')
        return real_read_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, 'read_text', denied)
    loaded = load_state(path, SKELETON)
    monkeypatch.undo()
    assert 'cannot be read (Permission denied)' in loaded.problem
    assert loaded.set_aside_as.read_bytes() == original  # kept, and no save will replace it
    assert not path.exists()


def test_a_directory_where_the_state_file_should_be_is_set_aside(tmp_path):
    path = tmp_path / 'state.yaml'
    path.mkdir()
    loaded = load_state(path, SKELETON)
    assert 'cannot be read' in loaded.problem and loaded.set_aside_as.is_dir()
    save_state(path, SKELETON, 'seed', bounds_state(0.2))
    assert load_state(path, SKELETON).solver_state == bounds_state(0.2)


# ----------------------------------------------------------------------------- the node

class RecordingNode(JointedMotionNode):
    """The node, with what its pipeline logs kept (from construction on) in ``recorded``."""

    def _pipeline_log(self, level, message):
        self.__dict__.setdefault('recorded', []).append((level, message))
        super()._pipeline_log(level, message)


class Node:
    """An in-process node whose callbacks are called directly; outputs and logs captured."""

    def __init__(self, context, **params):
        """Start the node (seed, fallback intrinsics, no timers) with ``params``."""
        params.setdefault('method', 'seed')
        params.setdefault('state_save_period', 0.0)
        params.setdefault('diagnostics_period', 0.0)
        for name, value in (('fx', F), ('fy', F), ('cx', CX), ('cy', CY)):
            params.setdefault(name, value)
        self.node = RecordingNode(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        self.joints = RecordingPublisher.replacing(self.node._joints_pub)
        self.node._joints_pub = self.joints
        self.node._lengths_pub = RecordingPublisher.replacing(self.node._lengths_pub)
        self.node._diagnostics_pub = self.diagnostics = \
            RecordingPublisher.replacing(self.node._diagnostics_pub)
        self.pipeline = self.node.pipeline
        self.logs = self.node.__dict__.setdefault('recorded', [])

    def solve(self, stamp_ns: int, joints=SIDE_ON) -> bool:
        """Feed one exact frame; return whether it was solved and published."""
        before = len(self.joints.messages)
        self.node._on_depth(depth_raw(stamp_ns, float(joints[SKELETON.reference, 2])))
        self.node._on_keypoints(keypoints_raw(stamp_ns, project(joints)))
        return len(self.joints.messages) == before + 1

    def warnings(self, text: str) -> list:
        """Return the warnings containing ``text``."""
        return [m for level, m in self.logs if level == 'warn' and text in m]

    def close(self):
        """Close (final save) and destroy."""
        saved = self.node.close()
        self.node.destroy_node()
        return saved


def unwritable_state_path(tmp_path: Path) -> Path:
    """Return a state file path whose directory cannot be created or written."""
    if IS_ROOT:  # root ignores permission bits; /proc refuses new entries to everyone
        return Path('/proc/jointed_motion_ros_no_such_dir/state.yaml')
    directory = tmp_path / 'read-only'
    directory.mkdir()
    directory.chmod(0o500)
    return directory / 'state.yaml'


def test_node_with_an_unwritable_state_directory_warns_once_and_runs_on(context, tmp_path):
    node = Node(context, state_file=str(unwritable_state_path(tmp_path)))
    try:
        assert 'no state file yet' in node.pipeline.state_status
        assert node.solve(10 * SECOND)
        node.node._periodic_save()
        assert node.solve(11 * SECOND)
        node.node._periodic_save()
        assert len(node.warnings('running on without saving')) == 1
        assert node.solve(12 * SECOND)
        np.testing.assert_allclose(node.pipeline.solver.lengths, LENGTHS, rtol=1e-9)
    finally:
        assert node.close() is False


def test_node_on_a_read_only_file_system_keeps_the_loaded_state(context, tmp_path,
                                                                monkeypatch):
    path = tmp_path / 'state.yaml'
    learned = [float(value) for value in LENGTHS]
    save_state(path, SKELETON, 'seed', {'lower_bounds': learned, 'lengths': learned})
    before = path.read_bytes()

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    node = Node(context, state_file=str(path))
    try:
        assert node.pipeline.state_status.startswith('loaded from')
        np.testing.assert_allclose(node.pipeline.solver.lengths, LENGTHS)
        monkeypatch.setattr(tempfile, 'mkstemp', read_only)
        assert node.solve(10 * SECOND)
        node.node._periodic_save()
        assert node.warnings('Read-only file system')
    finally:
        assert node.close() is False
        monkeypatch.undo()
    assert path.read_bytes() == before


def test_node_creates_a_missing_state_directory(context, tmp_path):
    path = tmp_path / 'a' / 'b' / 'state.yaml'
    node = Node(context, state_file=str(path))
    assert node.solve(10 * SECOND)
    assert node.close() is True
    assert load_state(path, SKELETON).solver_state['lengths'] == pytest.approx(list(LENGTHS))


def foreign_state(path: Path, kind: str) -> None:
    """Write a state file the node must not use."""
    if kind == 'other skeleton':
        other = load_skeleton('coco17')
        save_state(path, other, 'seed', {'lower_bounds': [0.3] * other.num_parts,
                                         'lengths': [0.3] * other.num_parts})
    elif kind == 'other reference joint':
        save_state(path, load_skeleton('h36m17', 'thorax'), 'seed', bounds_state(0.3))
    elif kind == 'other version':
        save_state(path, SKELETON, 'seed', bounds_state(0.3))
        document = yaml.safe_load(path.read_text())
        document['version'] = 2
        path.write_text(yaml.safe_dump(document))
    elif kind == 'wrong part count':
        save_state(path, SKELETON, 'seed', {'lower_bounds': [0.3] * 3, 'lengths': [0.3] * 3})
    elif kind == 'negative bound':
        save_state(path, SKELETON, 'seed', bounds_state(-0.3))
    elif kind == 'truncated':
        save_state(path, SKELETON, 'seed', bounds_state(0.3))
        path.write_bytes(path.read_bytes()[:40])
    else:
        path.write_bytes(b'\x89\xff\xfe binary junk')


@pytest.mark.parametrize('kind', ['other skeleton', 'other reference joint', 'other version',
                                  'wrong part count', 'negative bound', 'truncated',
                                  'binary'])
def test_node_sets_a_foreign_state_file_aside_and_runs_on(context, tmp_path, kind):
    path = tmp_path / 'state.yaml'
    foreign_state(path, kind)
    original = path.read_bytes()
    node = Node(context, state_file=str(path))
    try:
        assert node.pipeline.state_status.startswith('set aside as'), node.pipeline.state_status
        assert (node.pipeline.solver.lower_bounds == 0.0).all()
        assert len(node.warnings('not used because')) == 1
        aside = list(tmp_path.glob('state.yaml.rejected-*'))
        assert len(aside) == 1 and aside[0].read_bytes() == original
        assert node.solve(10 * SECOND)
    finally:
        assert node.close() is True
    assert load_state(path, SKELETON).solver_state['lengths'] == pytest.approx(list(LENGTHS))


# ----------------------------------------------------------------------------- node process

class SourceNode(NodeProcess):
    """``python -m jointed_motion_ros.node`` from the source tree, output to a file."""

    def __init__(self, tmp_path: Path, *params: str) -> None:
        """Start the node with ``-p`` ``params`` (seed, fallback intrinsics)."""
        args = ['-p', 'method:=seed', '-p', f'fx:={F}', '-p', f'fy:={F}', '-p', f'cx:={CX}',
                '-p', f'cy:={CY}']
        for param in params:
            args += ['-p', param]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(REPO), os.environ.get('PYTHONPATH', '')]), PYTHONUNBUFFERED='1')
        super().__init__([sys.executable, '-m', 'jointed_motion_ros.node', '--ros-args', *args],
                         tmp_path, env)


def test_node_killed_while_saving_every_10_ms_leaves_a_loadable_state(tmp_path, peer):
    """SIGKILL the node process while frames flow and it saves its state every 10 ms."""
    path = tmp_path / 'state.yaml'
    rng = random.Random(9)
    for attempt in range(2):
        node = SourceNode(tmp_path, f'state_file:={path}', 'state_save_period:=0.01')
        try:
            node.wait_for('pairing /keypoints')
            if attempt:
                assert 'state loaded from' in node.output(), node.output()
            peer.wait_connected(timeout=30.0)
            base = (100 + 10 * attempt) * SECOND
            deadline = time.monotonic() + rng.uniform(0.6, 1.2)
            k = 0
            while time.monotonic() < deadline or not path.exists():
                peer.send_frame(base + k * 20 * MS, SIDE_ON)
                peer.spin_for(0.01)
                k += 1
                assert k < 2000, node.output()
            node.process.send_signal(signal.SIGKILL)
            node.process.wait(timeout=10.0)
        finally:
            node.close()
        loaded = load_state(path, SKELETON)
        assert loaded is not None and loaded.set_aside_as is None, loaded
        np.testing.assert_allclose(loaded.solver_state['lengths'], LENGTHS, rtol=1e-9)
    assert not list(tmp_path.glob('state.yaml.rejected-*'))


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_node_exits_0_promptly_on_a_signal_and_saves(tmp_path, signum):
    """A generous bound (5 s; the benchmark measures ~0.2 s) so that it cannot flake."""
    path = tmp_path / 'state.yaml'
    node = SourceNode(tmp_path, f'state_file:={path}')
    try:
        # 'ready in' is the constructor's last line: a signal before it interrupts the build,
        # and a node never built has no state of its own to save (the file on disk is kept).
        node.wait_for('ready in')
        signalled = time.monotonic()
        node.process.send_signal(signum)
        code = node.process.wait(timeout=30.0)
        elapsed = time.monotonic() - signalled
    finally:
        node.close()
    assert code == 0, node.output()
    assert elapsed < 5.0, f'{elapsed:.1f} s from signal to exit'
    assert load_state(path, SKELETON).set_aside_as is None


# ----------------------------------------------------------------------------- time

def test_repeated_stamps_are_dropped_counted_and_logged_once(context):
    node = Node(context, state_file='')
    try:
        assert node.solve(10 * SECOND)
        for _ in range(100):
            assert not node.solve(10 * SECOND)
        counters = node.pipeline.counters
        assert counters['dropped_repeated_stamp'] == 100
        warned = node.warnings('not after the last solved frame')
        assert len(warned) == 1 and 'logged once' in warned[0], warned
        assert counters['time_jumps_back'] == 0
        assert node.solve(10 * SECOND + 33 * MS)
    finally:
        node.close()


def test_a_looped_bag_resets_tracking_once_per_loop_and_keeps_the_lengths():
    pipeline = Pipeline(PipelineConfig(method='seed', fx=F, fy=F, cx=CX, cy=CY))
    rng = np.random.default_rng(8)
    poses = [random_pose(SKELETON, LENGTHS, rng, side_on=tuple(range(SKELETON.num_parts)))
             for _ in range(10)]  # side-on: no reflection to choose, so exact every frame
    solved = 0
    for loop in range(3):
        for index, joints in enumerate(poses):
            at = 100 * SECOND + index * 200 * MS  # a loop lasts 1.8 s: more than the 1 s jump
            z0 = float(joints[SKELETON.reference, 2])
            solved += len(pipeline.on_depth(at, z0))
            solved += len(pipeline.on_keypoints(at, 'cam', project(joints),
                                                np.ones(SKELETON.num_joints)))
    # The first message back is held until the second proves the jump: no frame is lost.
    assert solved == 3 * len(poses)
    assert pipeline.counters['time_jumps_back'] == 2
    # kept, not reset (exact side-on views are tangents: rounding moves them ~1e-6 over 30)
    np.testing.assert_allclose(pipeline.solver.lengths, LENGTHS, rtol=1e-4)


def test_a_frame_stamped_far_in_the_future_is_dropped_and_counted(context):
    node = Node(context, state_file='')
    try:
        now = node.node.get_clock().now().nanoseconds
        assert node.solve(now)
        assert not node.solve(now + 24 * 3600 * SECOND)  # a day ahead: a broken clock
        assert node.pipeline.counters.get('dropped_future_stamp') == 2  # keypoints and depth
        assert len(node.warnings('ahead of the clock dropped')) == 1  # logged once
        assert node.solve(now + 33 * MS)  # the stream goes on as if nothing happened
        assert node.pipeline.counters['time_jumps_back'] == 0
    finally:
        node.close()


def test_a_stamp_no_builtin_time_can_hold_is_dropped_and_counted(context):
    """A nanosec >= 1e9 in the last int32 second: no output could carry it, so it is dropped."""
    node = Node(context, state_file='', max_future_stamp=0.0)
    try:
        top = (2 ** 31 - 1) * SECOND
        assert node.solve(top - SECOND)
        raw = bytearray(keypoints_raw(top, project(SIDE_ON)))
        raw[8:12] = (4_000_000_000).to_bytes(4, 'little')  # header.stamp.nanosec
        node.node._on_keypoints(bytes(raw))
        assert node.pipeline.counters.get('dropped_bad_keypoints_stamp') == 1
        assert node.node._callback_errors == 0
        assert node.solve(top + 999_999_999)  # the last stamp there is still fine
    finally:
        node.close()


def test_a_far_future_frame_does_not_stop_the_stream_for_long(context):
    """A broken-clock frame costs that frame only: the stream goes straight on."""
    node = Node(context, state_file='')
    try:
        now = node.node.get_clock().now().nanoseconds
        assert node.solve(now)
        node.solve(now + 24 * 3600 * SECOND)
        solved = [node.solve(now + k * 33 * MS) for k in range(1, 4)]
        assert solved[-1]  # back to normal within a few frames
        assert node.pipeline.counters['time_jumps_back'] <= 1
        np.testing.assert_allclose(node.pipeline.solver.lengths, LENGTHS, rtol=1e-9)
    finally:
        node.close()


# ----------------------------------------------------------------------------- bags

@pytest.fixture(scope='module')
def frames():
    """Return a short scene: camera info, stamps, pixels, confidences, depths."""
    from jointed_motion_ros.tools.synthetic import default_camera, HUMAN_LENGTHS_H36M, make_motion
    from jointed_motion_ros.tools.synthetic import observe
    joints = make_motion(SKELETON, HUMAN_LENGTHS_H36M, 30, motion='walk', seed=2)
    info, camera = default_camera()
    pixels, confidences, depths = observe(camera, joints, reference=SKELETON)
    stamps = [10 * SECOND + t * 33 * MS for t in range(30)]
    return info, stamps, pixels, confidences, depths


def write_bag(path, frames, **kwargs):
    """Write the scene as an input bag."""
    info, stamps, pixels, confidences, depths = frames
    args = {'camera_info': info, 'stamps_ns': stamps, 'pixels': pixels,
            'confidences': confidences, 'depths': depths, 'frame_id': 'camera_optical_frame'}
    args.update(kwargs)
    write_input_bag(path, **args)
    return path


def refused(capsys, argv, code, expect):
    """Run the replay: exit ``code``, one error line with ``expect``, nothing at the output."""
    assert replay_module.main(argv) == code
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines()
              if line.startswith('jointed_motion_replay: error:')]
    assert len(errors) == 1 and expect in errors[0], err
    assert 'Traceback' not in err
    output = Path(argv[1])
    assert not output.exists()
    assert not list(output.parent.glob(f'.{output.name}.partial-*'))


OFF = ['-q', '-p', "state_file:=''", '-p', 'method:=seed']


def test_replay_bag_without_the_depth_topic(frames, tmp_path, capsys):
    bag = write_bag(tmp_path / 'in', frames,
                    topics=('/keypoints', '/other_depth', '/camera_info'))
    refused(capsys, [str(bag), str(tmp_path / 'out')] + OFF, replay_module.EXIT_INPUT,
            'no topic /reference_depth')


def test_replay_empty_bag(frames, tmp_path, capsys):
    info = frames[0]
    bag = write_bag(tmp_path / 'in', (info, [], np.zeros((0, 17, 2)), np.zeros((0, 17)), []))
    refused(capsys, [str(bag), str(tmp_path / 'out')] + OFF, replay_module.EXIT_NOTHING_SOLVED,
            'no keypoints messages')


def test_replay_input_that_is_not_a_bag(tmp_path, capsys):
    junk = tmp_path / 'junk.db3'
    junk.write_bytes(os.urandom(4096))
    refused(capsys, [str(junk), str(tmp_path / 'out')] + OFF, replay_module.EXIT_INPUT,
            str(junk))
    directory = tmp_path / 'empty_dir'
    directory.mkdir()
    refused(capsys, [str(directory), str(tmp_path / 'out')] + OFF, replay_module.EXIT_INPUT,
            str(directory))


def test_replay_output_disk_full_midway_leaves_nothing(frames, tmp_path, capsys, monkeypatch):
    """The mcap output: ``Writer.write`` fails with ENOSPC after 20 messages."""
    from rosbags.rosbag2 import Writer
    bag = write_bag(tmp_path / 'in', frames)
    real_write = Writer.write
    calls = {'n': 0}

    def filling_up(self, *args, **kwargs):
        calls['n'] += 1
        if calls['n'] > 20:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(self, *args, **kwargs)

    monkeypatch.setattr(Writer, 'write', filling_up)
    refused(capsys, [str(bag), str(tmp_path / 'out'), '--output-storage', 'mcap'] + OFF,
            replay_module.EXIT_OUTPUT, 'No space left on device')
    assert calls['n'] > 20


@pytest.mark.parametrize('batch', [8, replay_module.WRITE_BATCH])
def test_replay_sqlite3_output_disk_full_midway_leaves_nothing(frames, tmp_path, capsys,
                                                               monkeypatch, batch):
    """
    sqlite3 output: the database itself fills up (SQLITE_FULL) after a few pages.

    The replay writes sqlite3 messages in ``executemany`` batches, not through
    ``Writer.write``, so the fault is made where both paths end: sqlite's
    ``max_page_count`` makes the real inserts fail with ``database or disk is full``. A batch
    of 8 fails midway through the frames, the default batch when ``commit()`` flushes it.
    """
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
    bag = write_bag(tmp_path / 'in', frames)
    real_init = Sqlite3Writer.__init__
    limits = []

    def small_disk(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        (pages,) = self.conn.execute('PRAGMA page_count').fetchone()
        self.conn.execute(f'PRAGMA max_page_count = {pages + 3}')
        limits.append(pages + 3)

    monkeypatch.setattr(Sqlite3Writer, '__init__', small_disk)
    monkeypatch.setattr(replay_module, 'WRITE_BATCH', batch)
    refused(capsys, [str(bag), str(tmp_path / 'out')] + OFF, replay_module.EXIT_OUTPUT,
            'database or disk is full')
    assert limits


def test_replay_bag_with_stamps_repeating_and_going_back(frames, tmp_path, capsys):
    info, stamps, pixels, confidences, depths = frames
    odd = list(stamps)
    odd[10] = odd[9]                  # a repeated stamp
    odd[20] = odd[5]                  # an old stamp again (bag order puts it beside frame 5)
    bag = write_bag(tmp_path / 'in', (info, odd, pixels, confidences, depths))
    out = tmp_path / 'out'
    assert replay_module.main([str(bag), str(out)] + OFF) == 0
    text = capsys.readouterr().out
    assert 'solved    28 frames' in text and 'repeated_stamp: 2' in text, text
