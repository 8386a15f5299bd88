"""The package as ROS tools see it: package.xml, the ament index, installed files."""

import configparser
import os
from pathlib import Path

from catkin_pkg.package import parse_package
import pytest

REPO = Path(__file__).resolve().parent.parent


def test_package_xml_is_format_3_ament_python_with_run_dependencies():
    package = parse_package(str(REPO / 'package.xml'))
    assert package.name == 'jointed_motion_ros' and package.package_format == 3
    assert package.get_build_type() == 'ament_python'
    run = {dep.name for dep in package.exec_depends}
    for needed in ('rclpy', 'geometry_msgs', 'sensor_msgs', 'std_msgs', 'std_srvs',
                   'visualization_msgs', 'diagnostic_msgs', 'python3-numpy', 'python3-yaml'):
        assert needed in run, needed
    assert {'ament_flake8', 'ament_pep257', 'python3-pytest'} <= \
        {dep.name for dep in package.test_depends}


def test_setup_cfg_installs_scripts_where_ros2_run_looks():
    config = configparser.ConfigParser()
    config.read(REPO / 'setup.cfg')
    assert config['develop']['script_dir'] == '$base/lib/jointed_motion_ros'
    assert config['install']['install_scripts'] == '$base/lib/jointed_motion_ros'
    assert (REPO / 'resource' / 'jointed_motion_ros').is_file()


def installed_prefix() -> Path:
    from ament_index_python.packages import get_package_prefix, PackageNotFoundError
    try:
        return Path(get_package_prefix('jointed_motion_ros'))
    except (PackageNotFoundError, KeyError, EnvironmentError) as error:
        pytest.fail('jointed_motion_ros is not in the ament index (AMENT_PREFIX_PATH='
                    f'{os.environ.get("AMENT_PREFIX_PATH")!r}): run the tests through '
                    f'scripts/test.sh, which colcon-builds it first ({error})')


def test_colcon_install_holds_executables_config_and_skeletons():
    prefix = installed_prefix()
    for script in ('jointed_motion_node', 'jointed_motion_replay'):
        path = prefix / 'lib' / 'jointed_motion_ros' / script
        assert path.is_file() and os.access(path, os.X_OK), path
    share = prefix / 'share' / 'jointed_motion_ros'
    assert (share / 'package.xml').is_file()
    assert (share / 'config' / 'params.yaml').is_file()
    for model in ('h36m17', 'coco17', 'body25'):
        assert (share / 'config' / 'skeletons' / f'{model}.yaml').is_file()
