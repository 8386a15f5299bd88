"""
The one table of parameters, shared by the node, the replay and config/params.yaml.

Each :class:`ParameterSpec` says a parameter's name, default, type, meaning and allowed
values. The node turns them into ROS parameter descriptors, the replay reads ``-p`` and
``--params-file`` against them, and a test checks ``config/params.yaml`` lists exactly them.
:func:`config_from_values` validates a full set of values and builds the ``PipelineConfig``.

Conventions a ROS user can rely on:

- ``fx``, ``fy``, ``cx``, ``cy``: ``0.0`` means unset (as an all-zero ``K`` means an
  uncalibrated camera in sensor_msgs/CameraInfo); ``.nan`` is accepted as unset too. They
  are used until a ``camera_info`` arrives, and only all four together.
- ``state_file``: the default ``$ROS_HOME/jointed_motion_ros/state.yaml`` is expanded when
  the node starts (``$ROS_HOME`` unset means ``~/.ros``); ``~`` and other ``$VARS`` are
  expanded too; ``''`` turns persistence off.
- Types are strict in the node, as rclpy makes them: a float parameter needs a decimal point
  (``-p fx:=1000.0``; ``-p fx:=1000`` is refused as an integer). :func:`check_values` (the
  replay's path) accepts an integer for a float.
- Solver options (``solver_option=True``) go into ``PipelineConfig.solver_options`` under
  their last dotted name component, only when ``method`` is their ``for_method`` (or always,
  if that is empty). Add a solver's options by appending specs to :data:`PARAMETERS`.
"""

from dataclasses import dataclass
import math
import os
from pathlib import Path
import re
import sys
from typing import Any, Dict, Iterable, Mapping, Optional, Tuple

from jointed_motion_ros.errors import ParameterError
from jointed_motion_ros.reference_depth import DEPTH_SOURCES
import yaml


NODE_NAME = 'jointed_motion_node'
DEFAULT_STATE_FILE = '$ROS_HOME/jointed_motion_ros/state.yaml'
BUILTIN_SKELETONS = ('h36m17', 'coco17', 'body25')
PEOPLE_NAMESPACE = re.compile(r'^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$')
"""A relative or absolute ROS namespace (no '~', no substitutions, no trailing '/')."""


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter: name, default, type and what values it accepts."""

    name: str
    default: Any
    type: type  # noqa: A003 (the table's column names)
    """One of bool, int, float, str."""
    description: str
    choices: Optional[Tuple[Any, ...]] = None
    range: Optional[Tuple[float, float]] = None  # noqa: A003
    """Inclusive (low, high) for int and float parameters."""
    read_only: bool = False
    """True where changing the value at runtime is unsupported (set it at start)."""
    pipeline_field: Optional[str] = None
    """The PipelineConfig field it fills; None for node-only parameters (and solver options)."""
    solver_option: bool = False
    """True: passed to the solver in PipelineConfig.solver_options."""
    for_method: str = ''
    """For solver options: the method they apply to ('' = every method)."""
    unset_zero: bool = False
    """True: 0.0 (or NaN) means "unset" (PipelineConfig gets NaN)."""

    @property
    def option_key(self) -> str:
        """Return the key of a solver option in ``solver_options``."""
        return self.name.rsplit('.', 1)[-1]

    def constraints(self) -> str:
        """Describe the allowed values in words (for descriptors and docs)."""
        parts = []
        if self.choices:
            parts.append('one of: ' + ', '.join(str(c) for c in self.choices))
        if self.range is not None:
            parts.append(f'{self.range[0]} to {self.range[1]}')
        if self.unset_zero:
            parts.append('0.0 = unset')
        if self.read_only:
            parts.append('read-only at runtime')
        return '; '.join(parts)


PARAMETERS: list = [
    ParameterSpec(
        'skeleton', 'h36m17', str,
        'Built-in model (' + ', '.join(BUILTIN_SKELETONS) + ') or a skeleton YAML file.',
        read_only=True, pipeline_field='skeleton'),
    ParameterSpec(
        'reference_joint', '', str,
        "Joint whose depth arrives on reference_depth; '' = the model's default.",
        read_only=True, pipeline_field='reference_joint'),
    ParameterSpec(
        'method', 'robust', str,
        "'seed' = the 1980 algorithm as published; 'robust' = the improved estimator.",
        choices=('seed', 'robust'), read_only=True, pipeline_field='method'),
    ParameterSpec(
        'state_file', DEFAULT_STATE_FILE, str,
        "File where part lower bounds and lengths persist across restarts; '' = off.",
        read_only=True, pipeline_field='state_file'),
    ParameterSpec(
        'sync_tolerance', 0.005, float,
        'Largest keypoints/depth stamp difference that still pairs (s).',
        range=(0.0, 1.0), read_only=True, pipeline_field='sync_tolerance'),
    ParameterSpec(
        'confidence_threshold', 0.0, float,
        'Keypoints with a lower confidence are treated as missing.',
        range=(0.0, 1.0), read_only=True, pipeline_field='confidence_threshold'),
    ParameterSpec(
        'projection', 'perspective', str,
        "Camera model: 'perspective' (pinhole) or 'orthographic' (scaled parallel).",
        choices=('perspective', 'orthographic'), read_only=True, pipeline_field='projection'),
    ParameterSpec(
        'fx', 0.0, float, 'Fallback focal length x (px) until a camera_info arrives.',
        range=(0.0, 1e6), read_only=True, pipeline_field='fx', unset_zero=True),
    ParameterSpec(
        'fy', 0.0, float, 'Fallback focal length y (px) until a camera_info arrives.',
        range=(0.0, 1e6), read_only=True, pipeline_field='fy', unset_zero=True),
    ParameterSpec(
        'cx', 0.0, float, 'Fallback principal point x (px) until a camera_info arrives.',
        range=(0.0, 1e6), read_only=True, pipeline_field='cx', unset_zero=True),
    ParameterSpec(
        'cy', 0.0, float, 'Fallback principal point y (px) until a camera_info arrives.',
        range=(0.0, 1e6), read_only=True, pipeline_field='cy', unset_zero=True),
    ParameterSpec(
        'keypoints_rectified', False, bool,
        'True: keypoints are in the rectified image (P, no distortion); false: raw (K, D).',
        read_only=True, pipeline_field='keypoints_rectified'),
    ParameterSpec(
        'max_pending_frames', 100, int,
        'Bound of each pairing buffer (frames waiting for their partner).',
        range=(1, 100000), read_only=True, pipeline_field='max_pending'),
    ParameterSpec(
        'time_jump_threshold', 1.0, float,
        'Seconds an input stamp may go back before it counts as time jumping back.',
        range=(0.0, 3600.0), read_only=True, pipeline_field='time_jump_threshold'),
    ParameterSpec(
        'max_future_stamp', 5.0, float,
        'Seconds a stamp may run ahead of the clock (replay: bag time); 0 = no check.',
        range=(0.0, 86400.0), read_only=True, pipeline_field='max_future_stamp'),
    ParameterSpec(
        'reference_depth_source', 'topic', str,
        "Reference depth from: 'topic', 'depth_image', 'constant' or 'ground_plane'.",
        choices=DEPTH_SOURCES, read_only=True, pipeline_field='reference_depth_source'),
    ParameterSpec(
        'reference_depth', 0.0, float,
        "Fixed depth (m) of the reference joint for reference_depth_source 'constant'.",
        range=(0.0, 1000.0), read_only=True, pipeline_field='reference_depth'),
    ParameterSpec(
        'depth_image_window', 5, int,
        'Side (pixels, odd) of the depth image window whose median is a joint depth.',
        range=(1, 99), read_only=True, pipeline_field='depth_image_window'),
    ParameterSpec(
        'depth_image_min_valid', 0.3, float,
        'Fewest valid pixels in the window, as a fraction of it; else the frame is dropped.',
        range=(0.0, 1.0), read_only=True, pipeline_field='depth_image_min_valid'),
    ParameterSpec(
        'depth_image_offset', 0.1, float,
        'Metres from the seen surface to the joint centre, along the ray, added to the depth.',
        range=(0.0, 1.0), read_only=True, pipeline_field='depth_image_offset'),
    ParameterSpec(
        'depth_image_joints', 'auto', str,
        "Joints whose median depth is the reference's: 'auto', '' (reference) or names a,b,c.",
        read_only=True, pipeline_field='depth_image_joints'),
    ParameterSpec(
        'depth_image_joint_evidence', True, bool,
        "True: every joint's depth sample decides its side and refines its depth (robust).",
        read_only=True, pipeline_field='depth_image_joint_evidence'),
    ParameterSpec(
        'ground_camera_height', 0.0, float,
        "Height (m) of the optical centre above the floor, for 'ground_plane'.",
        range=(0.0, 100.0), read_only=True, pipeline_field='ground_camera_height'),
    ParameterSpec(
        'ground_camera_pitch', 0.0, float,
        "Camera pitch (rad, positive = looking down; no roll), for 'ground_plane'.",
        range=(-1.5, 1.5), read_only=True, pipeline_field='ground_camera_pitch'),
    ParameterSpec(
        'ground_contact_joint', '', str,
        "Joint that touches the floor; '' = the lowest ankle in the image.",
        read_only=True, pipeline_field='ground_contact_joint'),
    ParameterSpec(
        'ground_contact_height', 0.08, float,
        "Height (m) of the contact joint centre above the floor (an adult's ankle: 0.08).",
        range=(0.0, 10.0), read_only=True, pipeline_field='ground_contact_height'),
    ParameterSpec(
        'ground_use_lengths', False, bool,
        'True: climb from the contact joint with learned lengths (experimental); false: side-on.',
        read_only=True, pipeline_field='ground_use_lengths'),
    ParameterSpec(
        'state_save_period', 10.0, float,
        'Seconds between state file saves; 0 = save only on reset and shutdown.',
        range=(0.0, 86400.0)),
    ParameterSpec(
        'diagnostics_period', 1.0, float,
        'Seconds between /diagnostics messages; 0 = no diagnostics.',
        range=(0.0, 3600.0)),
    ParameterSpec(
        'publish_markers', True, bool,
        'Publish the 3D skeleton on skeleton_markers for RViz.'),
    ParameterSpec(
        'marker_scale', 0.04, float,
        'Joint sphere diameter (m) in skeleton_markers; bones are drawn half as wide.',
        range=(0.001, 1.0)),
    ParameterSpec(
        'people', False, bool,
        'True: follow every <people_namespace>/<id>/keypoints, one track per person id.',
        read_only=True),
    ParameterSpec(
        'people_namespace', 'humans/bodies', str,
        'Namespace of the per-person topics <id>/keypoints, <id>/joints_3d, ... (people: true).',
        read_only=True),
    ParameterSpec(
        'person_timeout', 3.0, float,
        'Seconds a person id may be silent before its track is retired (people: true).',
        range=(0.05, 3600.0)),
    ParameterSpec(
        'people_memory', 20, int,
        'Retired people whose lengths are remembered (and kept in state_file); 0 = none.',
        range=(0, 1000), read_only=True),
    ParameterSpec(
        'people_discovery_period', 0.5, float,
        'Seconds between looks at the ROS graph for new person topics (people: true).',
        range=(0.01, 60.0), read_only=True),
    ParameterSpec(
        'robust.ray_noise', -1.0, float,
        'Keypoint noise as an angle (px / focal length); -1 = estimate online, 0 = exact.',
        range=(-1.0, 1.0), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.initial_ray_noise', 0.002, float,
        'Keypoint noise angle assumed until the online estimate has data.',
        range=(1e-6, 1.0), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.motion_accel', 10.0, float,
        'Keypoint filter acceleration (m/s^2), each joint at 1/8-2x of it; smaller smooths more.',
        range=(0.01, 1000.0), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.offset_accel', 5.0, float,
        'Depth-offset filter acceleration (m/s^2) per part: smaller smooths more, lags more.',
        range=(0.01, 1000.0), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.branch_memory', 1.0, float,
        'Seconds of evidence weighed before a part switches to its mirror-image track.',
        range=(0.01, 60.0), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.branch_threshold', 2.0, float,
        'Evidence margin a mirror-image track needs to be adopted.',
        range=(0.0, 100.0), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.joint_limits', True, bool,
        'Use human joint limits (models with human joint names) to choose reflections.',
        read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.symmetry', True, bool,
        "Pool the evidence of the skeleton's symmetric part pairs (equal lengths).",
        read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.length_prior', False, bool,
        'Weak prior on Human3.6M body proportions (free overall size) for human models.',
        read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.smoothing', True, bool,
        'Filter the keypoints (causal Kalman) before placing the joints.',
        read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.max_coast', 15, int,
        'Frames a missing joint is predicted so that the parts below it are still placed.',
        range=(0, 1000), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.max_gap', 0.5, float,
        'Seconds without frames after which tracking restarts (lengths are kept).',
        range=(0.01, 3600.0), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.outlier_rate', 0.02, float,
        'Share of frames assumed to be gross detector errors in the length likelihood.',
        range=(0.0, 0.5), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.pose_prior', True, bool,
        'Use the learned human pose prior (motion capture) to choose reflections; human models.',
        read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.label_swaps', True, bool,
        "Undo a detector's left/right label swaps (joints paired by their l_/r_ names).",
        read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.robust_update', True, bool,
        'Huber-weighted keypoint filter updates, for heavy-tailed detector errors.',
        read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.accel_bank', True, bool,
        'Place each joint at the accelerations its own track shows (off: motion_accel for all).',
        read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.depth_prior', True, bool,
        "Publish each part's depth offset weighed by the pose prior's spread of it (humans).",
        read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.lag', 0, int,
        'Frames each result waits for later ones to choose its sides and smooth it; 0 = causal.',
        range=(0, 60), read_only=True, solver_option=True, for_method='robust'),
    ParameterSpec(
        'robust.side_window', 3, int,
        "Past frames each result's sides are re-chosen with (prior, motion); "
        '0 and lag 0: off.',
        range=(0, 30), read_only=True, solver_option=True, for_method='robust'),
]
"""Every parameter of the node and the replay, in the order params.yaml lists them."""


def specs_by_name() -> Dict[str, ParameterSpec]:
    """Return the table as a dict (name -> spec), in table order."""
    return {spec.name: spec for spec in PARAMETERS}


def default_values() -> Dict[str, Any]:
    """Return every parameter's default (name -> value)."""
    return {spec.name: spec.default for spec in PARAMETERS}


def validate_value(spec: ParameterSpec, value: Any) -> Any:
    """Return ``value`` checked and converted to ``spec.type``; ParameterError says why not."""
    kind = spec.type
    if kind is bool:
        if not isinstance(value, bool):
            raise ParameterError(f'{spec.name} must be true or false, got {value!r}')
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f'{spec.name} must be an integer, got {value!r}')
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f'{spec.name} must be a number, got {value!r}')
        value = float(value)
        if spec.unset_zero and math.isnan(value):
            return value
        if not math.isfinite(value):
            raise ParameterError(f'{spec.name} must be finite, got {value!r}')
    elif kind is str:
        if not isinstance(value, str):
            raise ParameterError(f'{spec.name} must be a string, got {value!r}')
    if spec.choices is not None and value not in spec.choices:
        raise ParameterError(f'{spec.name} must be one of {", ".join(map(str, spec.choices))}, '
                             f'got {value!r}')
    if spec.range is not None and not spec.range[0] <= value <= spec.range[1]:
        raise ParameterError(f'{spec.name} must be between {spec.range[0]} and '
                             f'{spec.range[1]}, got {value!r}')
    return value


def resolve_state_file(value: str) -> Optional[str]:
    """Expand ``$ROS_HOME`` (default ``~/.ros``), other variables and ``~``; '' -> None."""
    if not value:
        return None
    ros_home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    text = value.replace('${ROS_HOME}', ros_home).replace('$ROS_HOME', ros_home)
    text = os.path.expanduser(os.path.expandvars(text))
    if '$' in text:
        raise ParameterError(f'state_file {value!r} names an environment variable that is '
                             'not set')
    return str(Path(text))


def check_values(values: Mapping[str, Any], allow_unknown: bool = False) -> Dict[str, Any]:
    """
    Return a full, validated set of values: ``values`` over the defaults.

    Raises ParameterError naming the first problem: an unknown name (unless
    ``allow_unknown``), a value of the wrong type or outside its range, or fallback
    intrinsics given only in part.
    """
    specs = specs_by_name()
    unknown = sorted(set(values) - set(specs))
    if unknown and not allow_unknown:
        raise ParameterError(f'unknown parameter {unknown[0]!r}; known parameters: '
                             + ', '.join(specs))
    checked = default_values()
    for name, value in values.items():
        if name in specs:
            checked[name] = validate_value(specs[name], value)
    intrinsics = ('fx', 'fy', 'cx', 'cy')
    given = [n for n in intrinsics if _is_set(checked[n])]
    if given and len(given) < len(intrinsics):
        missing = [n for n in intrinsics if n not in given]
        raise ParameterError('fallback intrinsics fx, fy, cx, cy must be set together '
                             f'(given: {", ".join(given)}; missing: {", ".join(missing)})')
    source = checked['reference_depth_source']
    if source == 'constant' and not checked['reference_depth'] > 0.0:
        raise ParameterError("reference_depth_source 'constant' needs reference_depth > 0 "
                             '(metres)')
    if source == 'ground_plane':
        if not checked['ground_camera_height'] > checked['ground_contact_height']:
            raise ParameterError("reference_depth_source 'ground_plane' needs "
                                 'ground_camera_height (m above the floor) greater than '
                                 f'ground_contact_height ({checked["ground_contact_height"]})')
        if checked['projection'] != 'perspective':
            raise ParameterError("reference_depth_source 'ground_plane' needs projection "
                                 "'perspective' (an orthographic ray has no depth of its own)")
    if checked['depth_image_window'] % 2 == 0:
        raise ParameterError('depth_image_window must be odd (a window centred on the joint), '
                             f'got {checked["depth_image_window"]}')
    if not PEOPLE_NAMESPACE.match(checked['people_namespace']):
        raise ParameterError('people_namespace must be a ROS namespace (names of letters, '
                             "digits and '_', separated by '/'), got "
                             f'{checked["people_namespace"]!r}')
    if not checked['skeleton'].strip():
        raise ParameterError('skeleton must name a built-in model or a skeleton YAML file')
    return checked


def config_from_values(values: Mapping[str, Any], allow_unknown: bool = False) -> Any:
    """
    Build the PipelineConfig from parameter values (missing ones take their defaults).

    Validates everything (see :func:`check_values`) and raises ParameterError with the reason.
    """
    from jointed_motion_ros.pipeline import PipelineConfig
    checked = check_values(values, allow_unknown=allow_unknown)
    fields: Dict[str, Any] = {}
    solver_options: Dict[str, Any] = {}
    for spec in PARAMETERS:
        value = checked[spec.name]
        if spec.solver_option:
            if not spec.for_method or spec.for_method == checked['method']:
                solver_options[spec.option_key] = value
            continue
        if spec.pipeline_field is None:
            continue
        if spec.unset_zero and not _is_set(value):
            value = math.nan
        fields[spec.pipeline_field] = value
    fields['state_file'] = resolve_state_file(checked['state_file'])
    fields['solver_options'] = solver_options
    return PipelineConfig(**fields)


def _is_set(value: float) -> bool:
    return not math.isnan(value) and value != 0.0


# --- files and command lines --------------------------------------------------------------

def values_from_params_file(path: str, node_name: str = NODE_NAME) -> Dict[str, Any]:
    """
    Read a ROS 2 parameters YAML file: the ``ros__parameters`` for ``node_name`` (or ``/**``).

    Nested keys are flattened with dots, as ROS does. Raises ParameterError if unreadable.
    """
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except (OSError, yaml.YAMLError) as error:
        raise ParameterError(f'cannot read parameters file {path}: {error}') from None
    if not isinstance(document, dict):
        raise ParameterError(f'parameters file {path} is not a YAML mapping')
    values: Dict[str, Any] = {}
    for key in ('/**', node_name, '/' + node_name):
        section = document.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'),
                                                           dict):
            raise ParameterError(f'parameters file {path}: {key!r} has no ros__parameters')
        values.update(_flatten(section['ros__parameters']))
    return values


def parse_override(text: str) -> Tuple[str, Any]:
    """Parse ``NAME:=VALUE`` as ``--ros-args -p`` does (the value is read as YAML)."""
    name, sep, raw = text.partition(':=')
    if not sep or not name:
        raise ParameterError(f'expected NAME:=VALUE, got {text!r}')
    try:
        value = yaml.safe_load(raw) if raw else ''
    except yaml.YAMLError as error:
        raise ParameterError(f'cannot read the value of {name}: {error}') from None
    return name.strip(), '' if value is None else value


def _flatten(mapping: Mapping[str, Any], prefix: str = '') -> Dict[str, Any]:
    flat: Dict[str, Any] = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def render_params_yaml(specs: Iterable[ParameterSpec] = ()) -> str:
    """Render config/params.yaml from the table: each parameter with its default and meaning."""
    lines = [
        '# Parameters of jointed_motion_node (and jointed_motion_replay), with their defaults.',
        '# Use: ros2 run jointed_motion_ros jointed_motion_node --ros-args --params-file '
        'params.yaml',
        f'{NODE_NAME}:',
        '  ros__parameters:',
    ]
    group = ''
    for spec in (list(specs) or PARAMETERS):
        prefix, _, name = spec.name.rpartition('.')
        if prefix != group:  # dotted names nest, as ROS parameter files write them
            group = prefix
            lines.append(f'    {prefix}:')
        indent = '      ' if prefix else '    '
        lines.append(f'{indent}# {spec.description}')
        lines.append(f'{indent}{name}: {_yaml_scalar(spec.default)}')
    return '\n'.join(lines) + '\n'


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return '.nan' if math.isnan(value) else repr(value)
    if isinstance(value, str):
        return "''" if value == '' else (repr(value) if value.startswith('$') else value)
    return str(value)


if __name__ == '__main__':  # pragma: no cover
    sys.stdout.write(render_params_yaml())
