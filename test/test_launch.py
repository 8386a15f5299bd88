"""
The launch file, without the launch package (it has no wheel here).

It parses; run against stand-ins of ``launch`` and ``launch_ros`` that record what it builds,
it names only the installed executable, the node's own input topics, declared parameters,
declared launch arguments and files that exist; and the node started the way launch_ros starts
it (its parameters file and remaps) comes up on the remapped topics.
"""

import ast
import importlib.util
from pathlib import Path
import signal
import sys
import types
from typing import Any, Dict, List, Optional

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from jointed_motion_ros.parameters import NODE_NAME, PARAMETERS
import pytest
from rclpy_fixtures import installed_environment, NodeProcess
import yaml

REPO = Path(__file__).resolve().parent.parent
LAUNCH_FILE = REPO / 'launch' / 'jointed_motion.launch.py'
PACKAGE = 'jointed_motion_ros'


class Recorded:
    """Stands in for a launch action or description: keeps its arguments."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """Record ``args`` and ``kwargs``."""
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration:
    """Stands in for launch.substitutions.LaunchConfiguration."""

    def __init__(self, name: str) -> None:
        """Record the argument's name."""
        self.name = name


def stand_ins() -> Dict[str, types.ModuleType]:
    """Return modules named like launch's and launch_ros's, holding the recording classes."""
    classes = {'launch': {'LaunchDescription': Recorded},
               'launch.actions': {'DeclareLaunchArgument': Recorded},
               'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration},
               'launch_ros': {}, 'launch_ros.actions': {'Node': Recorded},
               'launch_ros.parameter_descriptions': {'ParameterValue': Recorded}}
    modules = {}
    for name, members in classes.items():
        module = types.ModuleType(name)
        for member, value in members.items():
            setattr(module, member, type(member, (value,), {}))
        modules[name] = module
    return modules


@pytest.fixture
def description(monkeypatch):
    """Return (arguments by name, the Node's keyword arguments) of the installed launch file."""
    installed = Path(get_package_share_directory(PACKAGE)) / 'launch' / LAUNCH_FILE.name
    assert installed.is_file(), f'{LAUNCH_FILE.name} is not installed at {installed}'
    assert installed.read_bytes() == LAUNCH_FILE.read_bytes()
    for name, module in stand_ins().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('launch_file', installed)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    entities = module.generate_launch_description().args[0]
    arguments = {e.args[0]: e.kwargs for e in entities
                 if type(e).__name__ == 'DeclareLaunchArgument'}
    nodes = [e.kwargs for e in entities if type(e).__name__ == 'Node']
    assert len(nodes) == 1 and len(entities) == len(arguments) + 1
    return arguments, nodes[0]


def node_input_topics() -> List[str]:
    """Return the topics node.py subscribes to (the first argument of its ``_subscription``)."""
    tree = ast.parse((REPO / 'jointed_motion_ros' / 'node.py').read_text(encoding='utf-8'))
    return [call.args[1].value for call in ast.walk(tree)
            if isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute)
            and call.func.attr == '_subscription']


def configurations(value: Any) -> List[str]:
    """Return the names of every LaunchConfiguration inside ``value``."""
    if isinstance(value, LaunchConfiguration):
        return [value.name]
    if isinstance(value, Recorded):
        return configurations(list(value.args) + list(value.kwargs.values()))
    if isinstance(value, dict):
        return configurations(list(value.values()))
    if isinstance(value, (list, tuple)):
        return [name for item in value for name in configurations(item)]
    return []


def flat_names(section: Dict[str, Any], prefix: str = '') -> set:
    """Return the parameter names of a ros__parameters section (nested groups joined by '.')."""
    names = set()
    for key, value in section.items():
        if isinstance(value, dict):
            names |= flat_names(value, f'{prefix}{key}.')
        else:
            names.add(prefix + key)
    return names


def test_the_launch_file_parses_and_defines_generate_launch_description():
    tree = ast.parse(LAUNCH_FILE.read_text(encoding='utf-8'))
    compile(tree, str(LAUNCH_FILE), 'exec')
    assert 'generate_launch_description' in {
        node.name for node in tree.body if isinstance(node, ast.FunctionDef)}


def test_the_node_is_the_installed_executable_with_its_own_name(description):
    _, node = description
    assert node['package'] == PACKAGE
    setup = (REPO / 'setup.py').read_text(encoding='utf-8')
    assert f"'{node['executable']} = jointed_motion_ros." in setup
    path = Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / node['executable']
    assert path.is_file(), path
    assert node['name'] == NODE_NAME  # the section config/params.yaml is written for


def test_every_configuration_used_is_a_declared_argument(description):
    arguments, node = description
    used = set(configurations(node))
    assert used and used <= set(arguments), used - set(arguments)


def test_the_params_file_argument_is_the_installed_params_yaml(description):
    arguments, node = description
    default = Path(arguments['params_file']['default_value'])
    assert default == Path(get_package_share_directory(PACKAGE)) / 'config' / 'params.yaml'
    assert default.is_file()
    assert default.read_bytes() == (REPO / 'config' / 'params.yaml').read_bytes()
    names = flat_names(yaml.safe_load(default.read_text())[NODE_NAME]['ros__parameters'])
    assert names == {spec.name for spec in PARAMETERS}
    files, overrides = node['parameters']
    assert configurations(files) == ['params_file']
    assert set(overrides) <= {'use_sim_time'} | {spec.name for spec in PARAMETERS}


def test_every_input_topic_is_an_argument_defaulting_to_itself(description):
    arguments, node = description
    inputs = node_input_topics()
    assert set(inputs) == {'keypoints', 'reference_depth', 'camera_info', 'depth_image',
                           'depth_camera_info'}
    remapped = {source: configurations(target) for source, target in node['remappings']}
    assert set(remapped) == set(inputs)
    for topic in inputs:
        assert remapped[topic] == [topic]
        assert arguments[topic]['default_value'] == topic


def command_line(arguments: Dict[str, dict], node: Dict[str, Any],
                 given: Optional[Dict[str, str]] = None) -> List[str]:
    """Return the node's command line as launch_ros builds it, for launch arguments ``given``."""
    values = {name: argument['default_value'] for name, argument in arguments.items()}
    values.update(given or {})
    executable = Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / node['executable']
    command = [str(executable), '--ros-args', '-r', f'__node:={node["name"]}']
    if values['namespace']:
        command += ['-r', f'__ns:={values["namespace"]}']
    files, overrides = node['parameters']
    command += ['--params-file', values[files.name]]
    for name, value in overrides.items():
        command += ['-p', f'{name}:={values[configurations(value)[0]]}']
    for source, target in node['remappings']:
        command += ['-r', f'{source}:={values[target.name]}']
    return command


def test_the_node_started_as_launch_starts_it_reads_the_remapped_topics(description,
                                                                        tmp_path):
    arguments, node = description
    command = command_line(arguments, node, {'keypoints': '/detector/keypoints',
                                             'reference_depth': '/tracker/depth'})
    process = NodeProcess(command + ['-p', 'method:=seed'], tmp_path,
                          {**installed_environment(), 'ROS_HOME': str(tmp_path / 'ros_home')})
    try:
        process.wait_for('pairing /detector/keypoints with /tracker/depth')
        assert process.stop(signal.SIGINT) == 0, process.output()
    finally:
        process.close()
