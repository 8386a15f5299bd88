"""The installed executables, found and started the way ``ros2 run`` does, talked to over DDS."""

import os
from pathlib import Path
import signal
import subprocess
import time

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from ament_index_python.packages import PackageNotFoundError
from jointed_motion_ros.skeleton import load_skeleton
import numpy as np
from poses import random_pose
import pytest
from rclpy_fixtures import installed_environment, joints_of, NodeProcess, Peer
import yaml

PACKAGE = 'jointed_motion_ros'
SECOND = 1_000_000_000
SKELETON = load_skeleton('h36m17')
LENGTHS = np.random.default_rng(17).uniform(0.15, 0.4, size=SKELETON.num_parts)


def installed(executable: str) -> Path:
    """Return lib/<package>/<executable> of the installed package (fail, not skip, if absent)."""
    try:
        prefix = get_package_prefix(PACKAGE)
    except PackageNotFoundError:
        pytest.fail(f'package {PACKAGE!r} is not installed in any AMENT_PREFIX_PATH prefix '
                    f'({os.environ.get("AMENT_PREFIX_PATH", "unset")!r}): run scripts/test.sh, '
                    'or colcon build and source install/setup.bash first')
    path = Path(prefix) / 'lib' / PACKAGE / executable
    assert path.is_file() and os.access(path, os.X_OK), \
        f'{executable} is not installed as an executable at {path}'
    return path


class Running(NodeProcess):
    """The installed node as a subprocess, its output in a file; always stopped at the end."""

    def __init__(self, tmp_path: Path, *ros_args: str, **env: str) -> None:
        """Start ``jointed_motion_node --ros-args <ros_args>`` (``env`` added to the env)."""
        super().__init__([str(installed('jointed_motion_node')), '--ros-args', *ros_args],
                         tmp_path, {**installed_environment(), **env})


@pytest.fixture
def peer(context):
    """Yield a peer node speaking to the remapped topics."""
    helper = Peer(context, keypoints='/test/keypoints', reference_depth='/test/depth',
                  joints_3d='/test/joints_3d')
    try:
        yield helper
    finally:
        helper.destroy()


def test_both_executables_are_installed_where_ros2_run_finds_them():
    node = installed('jointed_motion_node')
    replay = installed('jointed_motion_replay')
    assert node.parent == replay.parent


def test_replay_executable_runs():
    result = subprocess.run([str(installed('jointed_motion_replay')), '--help'],
                            capture_output=True, text=True, env=installed_environment(),
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert '--params-file' in result.stdout


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_node_answers_on_remapped_topics_and_saves_state_on_signal(tmp_path, peer, signum):
    state_file = tmp_path / 'state.yaml'
    node = Running(tmp_path, '-p', 'method:=seed', '-p', f'state_file:={state_file}',
                   '-p', 'state_save_period:=0.0',
                   '-r', 'keypoints:=/test/keypoints', '-r', 'reference_depth:=/test/depth',
                   '-r', 'joints_3d:=/test/joints_3d')
    try:
        peer.wait_connected(timeout=30.0)
        peer.wait_log('pairing /test/keypoints with /test/depth', timeout=10.0)
        peer.send_camera_info()
        peer.wait_log('camera_info received')
        truth = random_pose(SKELETON, LENGTHS, np.random.default_rng(3),
                            side_on=tuple(range(SKELETON.num_parts)))
        np.testing.assert_allclose(joints_of(peer.solve(10 * SECOND, truth)), truth, atol=1e-6)
        assert peer.spin_until(lambda: peer.lengths)
        np.testing.assert_allclose(peer.lengths[-1].data, LENGTHS, rtol=1e-6)
        assert not state_file.exists()  # no periodic saves: written at shutdown
        code = node.stop(signum)
        assert code == 0, f'exit code {code}:\n{node.output()}'
        assert state_file.exists(), node.output()
        saved = yaml.safe_load(state_file.read_text())
        np.testing.assert_allclose(saved['solver']['lengths'], LENGTHS, rtol=1e-6)
        assert 'state saved to' in node.output()
    finally:
        node.close()


def test_installed_params_file_and_the_default_state_file_under_ros_home(tmp_path, peer):
    params_file = Path(get_package_share_directory(PACKAGE)) / 'config' / 'params.yaml'
    assert params_file.is_file(), f'config/params.yaml is not installed at {params_file}'
    ros_home = tmp_path / 'ros_home'
    state_file = ros_home / 'jointed_motion_ros' / 'state.yaml'
    node = Running(tmp_path, '--params-file', str(params_file), '-p', 'method:=seed',
                   ROS_HOME=str(ros_home))
    try:
        peer.wait_log(f'state file: no state file yet at {state_file}', timeout=30.0)
        peer.wait_log('pairing /keypoints with /reference_depth', timeout=10.0)  # started
        peer.spin_for(0.2)
        code = node.stop(signal.SIGINT)
        assert code == 0, f'exit code {code}:\n{node.output()}'
        assert state_file.is_file(), node.output()
    finally:
        node.close()


def test_unknown_skeleton_exits_1_with_the_reason(tmp_path):
    node = Running(tmp_path, '-p', 'skeleton:=no_such_model', '-p', "state_file:=''")
    try:
        code = node.process.wait(timeout=60.0)
        output = node.output()
        assert code == 1, output
        assert 'cannot start' in output and 'no_such_model' in output
        assert 'Traceback' not in output
    finally:
        node.close()


def test_a_burst_right_after_start_is_answered_from_its_first_frame(tmp_path, peer):
    """
    100 frames at 300 Hz as soon as the robust node is ready: all answered, the first at once.

    A stall at the start (the robust solver's likelihood tables, ~0.2 s, were built on the
    first frame) lost 13 of such 100 frames over the default 10-deep queues. Here the inputs
    are reliable and 100 deep, so that a loaded machine's slower steady state loses nothing
    either, and the stall is measured instead: the first frame must be answered within a few
    frames' time (10 x the median interval between answers, + 50 ms), not after the tables.
    """
    overrides = [f'qos_overrides./test/{topic}.subscription.{policy}'
                 for topic in ('keypoints', 'depth') for policy in ('reliability', 'depth')]
    node = Running(tmp_path, '-p', 'method:=robust', '-p', "state_file:=''",
                   '-p', 'fx:=1000.0', '-p', 'fy:=1000.0', '-p', 'cx:=640.0', '-p', 'cy:=360.0',
                   '-r', 'keypoints:=/test/keypoints', '-r', 'reference_depth:=/test/depth',
                   '-r', 'joints_3d:=/test/joints_3d',
                   *[item for name in overrides for item in
                     ('-p', f'{name}:={"reliable" if name.endswith("reliability") else 100}')])
    try:
        node.wait_for('ready in')
        peer.wait_connected(timeout=30.0)
        peer.spin_for(1.0)  # DDS delivers the first samples of new matches ~0.15 s late
        truth = random_pose(SKELETON, LENGTHS, np.random.default_rng(5))
        stamps = [10 * SECOND + i * SECOND // 300 for i in range(100)]
        started = time.monotonic()
        for i, stamp_ns in enumerate(stamps):
            while time.monotonic() < started + i / 300.0:
                peer.executor.spin_once(timeout_sec=0.0)
            peer.send_frame(stamp_ns, truth)
            peer.executor.spin_once(timeout_sec=0.0)
        assert peer.spin_until(lambda: len(peer.joints) >= len(stamps), timeout=60.0), \
            f'{len(peer.joints)} of {len(stamps)} frames answered:\n{node.output()}'
        answered = [m.header.stamp.sec * SECOND + m.header.stamp.nanosec for m in peer.joints]
        assert answered == stamps
        times = np.array(peer.joint_times) - started
        interval = float(np.median(np.diff(times)))
        assert times[0] < 10.0 * interval + 0.05, \
            f'first frame answered after {times[0]:.3f} s, then one every {interval:.4f} s'
    finally:
        node.close()
