"""The parameter table, its validation, and config/params.yaml agreeing with it exactly."""

import math
from pathlib import Path

from jointed_motion_ros import parameters
from jointed_motion_ros.errors import ParameterError
import pytest
import yaml

PARAMS_YAML = Path(__file__).resolve().parents[1] / 'config' / 'params.yaml'
INTERFACE_PARAMETERS = ('skeleton', 'reference_joint', 'method', 'state_file', 'sync_tolerance',
                        'confidence_threshold', 'projection', 'fx', 'fy', 'cx', 'cy')


def test_table_has_every_interface_parameter_once():
    names = [spec.name for spec in parameters.PARAMETERS]
    assert len(names) == len(set(names))
    for name in INTERFACE_PARAMETERS:
        assert name in names


def test_interface_defaults():
    defaults = parameters.default_values()
    assert defaults['skeleton'] == 'h36m17'
    assert defaults['method'] == 'robust'
    assert defaults['sync_tolerance'] == 0.005
    assert defaults['confidence_threshold'] == 0.0
    assert defaults['projection'] == 'perspective'
    assert defaults['state_file'] == '$ROS_HOME/jointed_motion_ros/state.yaml'


def test_every_spec_is_well_formed():
    for spec in parameters.PARAMETERS:
        assert spec.type in (bool, int, float, str), spec.name
        assert isinstance(spec.default, spec.type), spec.name
        assert spec.description and '\n' not in spec.description, spec.name
        assert parameters.validate_value(spec, spec.default) == spec.default, spec.name
        if spec.range is not None:
            assert spec.type in (int, float) and spec.range[0] <= spec.range[1], spec.name
        if spec.choices is not None:
            assert spec.default in spec.choices, spec.name


def test_params_yaml_lists_exactly_the_table():
    document = yaml.safe_load(PARAMS_YAML.read_text(encoding='utf-8'))
    assert list(document) == ['jointed_motion_node']
    assert list(document['jointed_motion_node']) == ['ros__parameters']
    values = parameters.values_from_params_file(str(PARAMS_YAML))  # nested keys flattened
    assert list(values) == [spec.name for spec in parameters.PARAMETERS]
    for spec in parameters.PARAMETERS:
        value = values[spec.name]
        assert type(value) is spec.type, spec.name
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(spec.default), spec.name
        else:
            assert value == spec.default, spec.name


def test_params_yaml_has_a_comment_per_parameter():
    lines = PARAMS_YAML.read_text(encoding='utf-8').splitlines()
    for spec in parameters.PARAMETERS:
        prefix, _, name = spec.name.rpartition('.')  # dotted names are nested in the file
        start = lines.index(f'    {prefix}:') if prefix else 0
        index = next(i for i, line in enumerate(lines) if i > start and
                     line.strip().startswith(name + ':'))
        assert lines[index - 1].strip().startswith('#'), spec.name
    assert all(len(line) <= 99 for line in lines)


def test_params_yaml_is_the_rendered_table():
    assert PARAMS_YAML.read_text(encoding='utf-8') == parameters.render_params_yaml(), \
        'regenerate: python -m jointed_motion_ros.parameters > config/params.yaml'


def test_params_file_reader_reads_the_shipped_file():
    values = parameters.values_from_params_file(str(PARAMS_YAML))
    assert values == parameters.default_values()


def test_params_file_reader_wildcard_and_nested(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    method: seed\n'
                    'jointed_motion_node:\n  ros__parameters:\n    robust:\n      huber: 2.0\n')
    assert parameters.values_from_params_file(str(path)) == {'method': 'seed',
                                                             'robust.huber': 2.0}
    path.write_text('[1, 2]\n')
    with pytest.raises(ParameterError, match='not a YAML mapping'):
        parameters.values_from_params_file(str(path))


@pytest.mark.parametrize('text, expected', [
    ('method:=seed', ('method', 'seed')),
    ("state_file:=''", ('state_file', '')),
    ('state_file:=', ('state_file', '')),
    ('sync_tolerance:=0.01', ('sync_tolerance', 0.01)),
    ('fx:=.nan', ('fx', None)),
    ('publish_markers:=false', ('publish_markers', False)),
    ('max_pending_frames:=7', ('max_pending_frames', 7)),
])
def test_parse_override(text, expected):
    name, value = parameters.parse_override(text)
    assert name == expected[0]
    if expected[1] is None:
        assert math.isnan(value)
    else:
        assert value == expected[1] and type(value) is type(expected[1])


def test_parse_override_needs_the_separator():
    with pytest.raises(ParameterError, match='NAME:=VALUE'):
        parameters.parse_override('method=seed')


@pytest.mark.parametrize('values, message', [
    ({'method': 'magic'}, 'method must be one of seed, robust'),
    ({'sync_tolerance': -0.1}, 'sync_tolerance must be between'),
    ({'sync_tolerance': 'fast'}, 'sync_tolerance must be a number'),
    ({'sync_tolerance': math.inf}, 'sync_tolerance must be finite'),
    ({'confidence_threshold': 1.5}, 'confidence_threshold must be between'),
    ({'projection': 'fisheye'}, 'projection must be one of'),
    ({'publish_markers': 1}, 'publish_markers must be true or false'),
    ({'max_pending_frames': 2.5}, 'max_pending_frames must be an integer'),
    ({'max_pending_frames': True}, 'max_pending_frames must be an integer'),
    ({'max_pending_frames': 0}, 'max_pending_frames must be between'),
    ({'skeleton': 3}, 'skeleton must be a string'),
    ({'skeleton': ' '}, 'skeleton must name'),
    ({'fx': 1000.0, 'fy': 1000.0}, 'missing: cx, cy'),
    ({'fx': -5.0}, 'fx must be between'),
    ({'no_such_thing': 1}, "unknown parameter 'no_such_thing'"),
])
def test_check_values_refuses_with_a_reason(values, message):
    with pytest.raises(ParameterError, match=message):
        parameters.check_values(values)


def test_check_values_accepts_ints_for_floats_and_unknown_when_asked():
    checked = parameters.check_values({'sync_tolerance': 0, 'use_sim_time': True},
                                      allow_unknown=True)
    assert checked['sync_tolerance'] == 0.0 and type(checked['sync_tolerance']) is float
    assert 'use_sim_time' not in checked


def test_state_file_resolution(monkeypatch, tmp_path):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    assert parameters.resolve_state_file(parameters.DEFAULT_STATE_FILE) == \
        str(tmp_path / 'jointed_motion_ros' / 'state.yaml')
    monkeypatch.delenv('ROS_HOME')
    assert parameters.resolve_state_file(parameters.DEFAULT_STATE_FILE) == \
        str(Path.home() / '.ros' / 'jointed_motion_ros' / 'state.yaml')
    assert parameters.resolve_state_file('~/x.yaml') == str(Path.home() / 'x.yaml')
    assert parameters.resolve_state_file('') is None
    monkeypatch.delenv('NO_SUCH_VARIABLE_HERE', raising=False)
    with pytest.raises(ParameterError, match='environment variable'):
        parameters.resolve_state_file('$NO_SUCH_VARIABLE_HERE/state.yaml')


def test_state_file_default_matches_state_module(monkeypatch, tmp_path):
    state = pytest.importorskip('jointed_motion_ros.state')
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    assert parameters.resolve_state_file(parameters.DEFAULT_STATE_FILE) == \
        str(state.default_state_path())


def test_config_from_values_defaults(monkeypatch, tmp_path):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    config = parameters.config_from_values({})
    assert config.skeleton == 'h36m17' and config.method == 'robust'
    assert config.reference_joint == ''
    assert config.state_file == str(tmp_path / 'jointed_motion_ros' / 'state.yaml')
    assert all(math.isnan(v) for v in (config.fx, config.fy, config.cx, config.cy))
    assert config.max_pending == 100
    from jointed_motion_ros.solvers.robust import RobustSolver
    from jointed_motion_ros.skeleton import load_skeleton
    RobustSolver(load_skeleton('h36m17'), **config.solver_options)  # every option it takes
    assert config.solver_options['lag'] == 0 and config.solver_options['ray_noise'] == -1.0


def test_config_from_values_maps_everything():
    config = parameters.config_from_values({
        'skeleton': 'coco17', 'reference_joint': 'nose', 'method': 'seed', 'state_file': '',
        'sync_tolerance': 0.02, 'confidence_threshold': 0.3, 'projection': 'orthographic',
        'fx': 900.0, 'fy': 910.0, 'cx': 320.0, 'cy': 240.0, 'keypoints_rectified': True,
        'max_pending_frames': 7, 'time_jump_threshold': 2.0, 'publish_markers': False})
    assert config.skeleton == 'coco17' and config.reference_joint == 'nose'
    assert config.method == 'seed' and config.state_file is None
    assert config.sync_tolerance == 0.02 and config.confidence_threshold == 0.3
    assert config.projection == 'orthographic' and config.keypoints_rectified is True
    assert (config.fx, config.fy, config.cx, config.cy) == (900.0, 910.0, 320.0, 240.0)
    assert config.max_pending == 7 and config.time_jump_threshold == 2.0


def test_solver_options_go_to_their_method(monkeypatch):
    option = parameters.ParameterSpec('robust.test_gain', 2.5, float, 'A test option.',
                                      solver_option=True, for_method='robust')
    common = parameters.ParameterSpec('solver.test_flag', True, bool, 'A test flag.',
                                      solver_option=True)
    monkeypatch.setattr(parameters, 'PARAMETERS', parameters.PARAMETERS + [option, common])
    robust = parameters.config_from_values({'state_file': '', 'robust.test_gain': 3.0})
    assert robust.solver_options['test_gain'] == 3.0 and robust.solver_options['test_flag']
    assert robust.solver_options['lag'] == 0  # the shipped robust options go along
    seed = parameters.config_from_values({'state_file': '', 'method': 'seed'})
    assert seed.solver_options == {'test_flag': True}
