"""The README stays true: its parameter table and its two set-up commands."""

from pathlib import Path
import re

from jointed_motion_ros.parameters import _yaml_scalar, PARAMETERS

REPO = Path(__file__).resolve().parent.parent
README = (REPO / 'README.md').read_text(encoding='utf-8')


def test_every_parameter_is_in_the_readme_table_with_its_default():
    section = README.split('\n## Parameters', 1)[1].split('\n## ', 1)[0]
    rows = dict(re.findall(r'^\| `([a-z_.]+)` \| `([^`]*)` \|', section, flags=re.MULTILINE))
    assert set(rows) == {spec.name for spec in PARAMETERS}, \
        'README parameter table out of step with parameters.PARAMETERS'
    for spec in PARAMETERS:
        assert rows[spec.name] == _yaml_scalar(spec.default), spec.name


def test_the_two_set_up_commands_are_there_and_ci_runs_the_test_one():
    quick_start = README.split('## Quick start', 1)[1].split('\n## ', 1)[0]
    commands = re.findall(r'^bash (scripts/\S+)', quick_start, flags=re.MULTILINE)
    assert commands == ['scripts/demo.sh', 'scripts/test.sh']
    for command in commands:
        assert (REPO / command).is_file()
    assert 'bash scripts/test.sh' in (REPO / '.ci' / 'run').read_text(encoding='utf-8')
