"""State file: round trip, atomic replace, foreign or corrupt files set aside, never deleted."""

import os
from pathlib import Path

from jointed_motion_ros.errors import StateFileError
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.state import default_state_path, load_state, save_state
import pytest
import yaml


@pytest.fixture
def skeleton():
    return load_skeleton('h36m17')


def solver_state(parts, value=0.25):
    return {'lower_bounds': [value] * parts, 'lengths': [value + 0.01] * parts}


def test_round_trip(tmp_path, skeleton):
    path = tmp_path / 'sub' / 'state.yaml'
    save_state(path, skeleton, 'seed', solver_state(skeleton.num_parts))
    loaded = load_state(path, skeleton)
    assert loaded.problem == '' and loaded.set_aside_as is None
    assert loaded.method == 'seed'
    assert loaded.solver_state['lengths'] == [0.26] * skeleton.num_parts
    document = yaml.safe_load(path.read_text())
    assert document['format'] == 'jointed_motion_ros_state' and document['version'] == 1
    assert document['part_names'] == list(skeleton.part_names)


def test_missing_file_is_none(tmp_path, skeleton):
    assert load_state(tmp_path / 'nothing.yaml', skeleton) is None


def test_save_replaces_atomically_and_leaves_no_temporary(tmp_path, skeleton, monkeypatch):
    path = tmp_path / 'state.yaml'
    save_state(path, skeleton, 'seed', solver_state(skeleton.num_parts, 0.1))
    before = path.read_text()

    def failing_replace(source, target):
        raise OSError(28, 'No space left on device')

    monkeypatch.setattr(os, 'replace', failing_replace)
    with pytest.raises(StateFileError, match='No space left on device'):
        save_state(path, skeleton, 'seed', solver_state(skeleton.num_parts, 0.9))
    monkeypatch.undo()
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['state.yaml']


@pytest.mark.parametrize('content, problem', [
    ('{{{ not yaml', 'not valid YAML'),
    ('just a string', 'not a jointed_motion_ros_state file'),
    ('format: jointed_motion_ros_state\nversion: 99\n', 'version 99'),
])
def test_corrupt_files_are_set_aside(tmp_path, skeleton, content, problem):
    path = tmp_path / 'state.yaml'
    path.write_text(content)
    loaded = load_state(path, skeleton)
    assert problem in loaded.problem
    assert loaded.solver_state is None
    assert not path.exists()
    assert loaded.set_aside_as.read_text() == content  # kept, not deleted
    assert loaded.set_aside_as.name.startswith('state.yaml.rejected-')


def test_file_for_another_skeleton_is_set_aside(tmp_path, skeleton):
    path = tmp_path / 'state.yaml'
    other = load_skeleton('coco17')
    save_state(path, other, 'seed', solver_state(other.num_parts))
    loaded = load_state(path, skeleton)
    assert "'coco17'" in loaded.problem
    assert loaded.set_aside_as.exists() and not path.exists()


def test_same_model_other_reference_joint_is_set_aside(tmp_path, skeleton):
    path = tmp_path / 'state.yaml'
    save_state(path, load_skeleton('h36m17', 'thorax'), 'seed',
               solver_state(skeleton.num_parts))
    loaded = load_state(path, skeleton)
    assert "'thorax'" in loaded.problem


def test_unwritable_directory_raises_clear_error(tmp_path, skeleton):
    if os.geteuid() == 0:
        target = Path('/proc/jointed_motion_ros_state.yaml')  # root ignores permissions
    else:
        target = tmp_path / 'ro' / 'state.yaml'
        target.parent.mkdir()
        target.parent.chmod(0o500)
    with pytest.raises(StateFileError, match='cannot save state to'):
        save_state(target, skeleton, 'seed', solver_state(skeleton.num_parts))


def test_default_path_follows_ros_home(monkeypatch, tmp_path):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    assert default_state_path() == tmp_path / 'jointed_motion_ros' / 'state.yaml'
    monkeypatch.delenv('ROS_HOME')
    assert default_state_path() == Path.home() / '.ros' / 'jointed_motion_ros' / 'state.yaml'
