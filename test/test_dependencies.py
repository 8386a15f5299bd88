"""
Every import is declared where ROS tools and pip look: package.xml and setup.py.

ROS packages (rclpy, the message packages, launch) are ``exec_depend`` by their own name and
never pip requirements, since they come from the distribution. Every other third-party module
is an ``exec_depend`` by its rosdep key and an ``install_requires`` entry by its pip name. The
tests' own imports are ``test_depend`` (or run dependencies).
"""

import ast
import importlib
from pathlib import Path
import pkgutil
import sys
from typing import Dict, Iterable, Set

from catkin_pkg.package import parse_package
import jointed_motion_ros

REPO = Path(__file__).resolve().parent.parent
THIRD_PARTY = {  # import name: (rosdep key, pip distribution)
    'numpy': ('python3-numpy', 'numpy'),
    'yaml': ('python3-yaml', 'PyYAML'),
    'rosbags': ('python3-rosbags-pip', 'rosbags'),  # rosdep has no distribution package
    'matplotlib': ('python3-matplotlib', 'matplotlib'),
}
TEST_THIRD_PARTY = {'pytest': 'python3-pytest', 'hypothesis': 'python3-hypothesis',
                    'catkin_pkg': 'python3-catkin-pkg-modules'}
PACKAGE = parse_package(str(REPO / 'package.xml'))
EXEC = {dep.name for dep in PACKAGE.exec_depends}
TEST = {dep.name for dep in PACKAGE.test_depends}


def imported_names(paths: Iterable[Path]) -> Dict[str, Set[str]]:
    """Return each top-level module imported anywhere in ``paths`` (functions too) -> files."""
    found: Dict[str, Set[str]] = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top not in sys.stdlib_module_names:
                    found.setdefault(top, set()).add(str(path.relative_to(REPO)))
    return found


def install_requires() -> Set[str]:
    """Return the ``install_requires`` names of setup.py (read, not run)."""
    for node in ast.walk(ast.parse((REPO / 'setup.py').read_text(encoding='utf-8'))):
        if isinstance(node, ast.keyword) and node.arg == 'install_requires':
            return {ast.literal_eval(item) for item in node.value.elts}
    raise AssertionError('setup.py has no install_requires')


def runtime_sources() -> list:
    """Return the installed Python sources: the package's modules and the launch files."""
    return sorted((REPO / 'jointed_motion_ros').rglob('*.py')) + \
        sorted((REPO / 'launch').glob('*.py'))


def test_every_module_of_the_package_imports():
    names = [info.name for info in pkgutil.walk_packages(jointed_motion_ros.__path__,
                                                         'jointed_motion_ros.')]
    assert 'jointed_motion_ros.node' in names and 'jointed_motion_ros.tools.demo' in names
    for name in names:
        importlib.import_module(name)


def test_every_third_party_import_of_the_package_is_declared():
    requires = install_requires()
    undeclared = []
    for name, files in sorted(imported_names(runtime_sources()).items()):
        if name == 'jointed_motion_ros':
            continue
        if name in THIRD_PARTY:
            rosdep_key, pip_name = THIRD_PARTY[name]
            if rosdep_key not in EXEC:
                undeclared.append(f'{name}: <exec_depend>{rosdep_key}</exec_depend> missing')
            if pip_name not in requires:
                undeclared.append(f'{name}: {pip_name!r} missing from install_requires')
        elif name in EXEC:  # a ROS package: from the distribution, never from pip
            assert name not in requires, f'ROS package {name} must not be a pip requirement'
        else:
            undeclared.append(f'{name} (imported in {", ".join(sorted(files))}) is declared '
                              'nowhere: add its exec_depend (and install_requires, or a '
                              'THIRD_PARTY entry here)')
    assert not undeclared, '\n'.join(undeclared)


def test_install_requires_holds_only_third_party_modules_the_package_imports():
    imported = imported_names(runtime_sources())
    expected = {'setuptools'} | {THIRD_PARTY[name][1] for name in THIRD_PARTY
                                 if name in imported}
    assert install_requires() == expected
    assert set(THIRD_PARTY) <= set(imported), 'a THIRD_PARTY entry nothing imports'


def test_every_import_of_the_tests_is_declared():
    local = {path.stem for path in (REPO / 'test').glob('*.py')}
    undeclared = []
    for name, files in sorted(imported_names(sorted((REPO / 'test').glob('*.py'))).items()):
        if name in local or name == 'jointed_motion_ros':
            continue
        key = THIRD_PARTY.get(name, (TEST_THIRD_PARTY.get(name, name),))[0]
        if key not in EXEC | TEST:
            undeclared.append(f'{name} (imported in {", ".join(sorted(files))}): '
                              f'<test_depend>{key}</test_depend> missing')
    assert not undeclared, '\n'.join(undeclared)
