"""
Offline replay: a rosbag2 bag in, ``/joints_3d`` and ``/part_lengths`` out, as the node would.

Usage::

    jointed_motion_replay INPUT_BAG OUTPUT_BAG [--params-file FILE] [-p NAME:=VALUE ...]
        [--keypoints-topic /keypoints] [--depth-topic /reference_depth]
        [--camera-info-topic /camera_info] [--depth-image-topic /depth_image]
        [--depth-camera-info-topic /depth_camera_info] [--output-storage sqlite3|mcap]
        [--node-name jointed_motion_node] [--causal] [--people] [-q | -v]

The replay is a thin shell: it opens the bag with rosbags (a bag of one uncompressed sqlite3
file is then read with rosbags' own message query on rosbags' own connection: the same rows in
the same order), turns each message into numbers with ``conversions`` (keypoints and depths
straight from their CDR bytes; a camera_info is deserialised only when its bytes, but the
stamp, differ from the previous one's), feeds the one
:class:`~jointed_motion_ros.pipeline.Pipeline` (the node's code path) and writes every solved
frame back as the CDR bytes of the ``conversions`` builders' messages, built from numpy, with a
rosbags Writer (sqlite3: the messages inserted in ``executemany`` batches on the Writer's own
storage; the bag and its metadata are the ones ``Writer.write`` would give).

Depth sources
    The parameter ``reference_depth_source`` picks the topics read, as it picks the node's
    subscriptions: ``topic`` reads ``--depth-topic`` (PointStamped, required); ``depth_image``
    reads ``--depth-image-topic`` (sensor_msgs/msg/Image, required) and
    ``--depth-camera-info-topic`` (optional); ``constant`` and ``ground_plane`` read no depth
    topic. The depth logic is the pipeline's, as in the node.

Message order
    The input topics are fed to the pipeline merged in *bag order*: by the bag's record
    timestamp (the time the recorder received each message), and for equal timestamps in the
    order the messages were written (storage order). That is the order in which ``ros2 bag play``
    publishes them, so a node subscribed to the three topics in one process receives exactly this
    sequence. Header stamps are not used for ordering: the pipeline pairs keypoints and depths by
    header stamp itself (within ``sync_tolerance``), exactly as in the node. For bags whose
    record time equals the header stamp (as :mod:`jointed_motion_ros.tools.bagfile` writes them,
    with camera_info, then depth, then keypoints at one instant) the two orders coincide.

Output
    Each solved frame gives one ``/joints_3d`` (geometry_msgs/msg/PoseArray, the keypoints'
    header) and one ``/part_lengths`` (std_msgs/msg/Float64MultiArray), both recorded at bag
    time = the keypoints' header stamp. The output storage is the input's unless
    ``--output-storage`` says otherwise. The bag is written into a hidden temporary sibling
    directory and renamed into place only after it is complete, so a failed run leaves nothing
    that looks like a bag. An existing output is never overwritten.

Node parameters
    As for the node: ``--params-file`` is a ROS parameters YAML file (sections
    ``jointed_motion_node: ros__parameters:`` and/or ``/**: ros__parameters:``; the wildcard
    section applies first, the node's own section over it); ``-p NAME:=VALUE`` values are read
    as YAML, as ``--ros-args -p`` reads them, and apply after the files, in command-line order
    (last wins). Reading and validation are ``parameters``' (``values_from_params_file``,
    ``parse_override``, ``config_from_values``). Node-only parameters (markers, diagnostics)
    are accepted and have no effect here; params file entries the node does not declare
    (``use_sim_time``...) are ignored and named in the summary; an unknown ``-p`` name is
    refused. The state file is loaded at the start and saved at the end, as the node does on
    shutdown; ``-p "state_file:=''"`` turns persistence off.

Exit codes
    0 success; 2 bad arguments, params file or parameter value; 3 input bag missing, unreadable,
    corrupt or truncated, or a required topic missing or of the wrong type; 4 output exists or
    cannot be written; 5 nothing could be solved (the message names the drop reasons); 130
    interrupted. Every refused run prints one line ``jointed_motion_replay: error: ...`` on
    stderr, no traceback, and leaves nothing at the output path (SIGTERM is handled as Ctrl-C).
"""

import argparse
from collections import Counter
from dataclasses import dataclass, field
from functools import partial
import math
from operator import itemgetter
import os
from pathlib import Path
import shutil
import signal
import sys
import tempfile
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, TextIO

from jointed_motion_ros.conversions import (camera_info_to_data, depth_from_cdr,
                                            image_to_depth_fields, joints_to_pose_array_cdr,
                                            keypoints_from_cdr, lengths_to_multiarray_cdr,
                                            point_stamped_to_depth, pose_array_to_keypoints,
                                            read_cdr_or_message)
from jointed_motion_ros.errors import BagError, JointedMotionError, ParameterError
from jointed_motion_ros.parameters import NODE_NAME
import numpy as np
import yaml

PROG = 'jointed_motion_replay'

EXIT_OK = 0
"""Every message replayed and at least one frame solved."""
EXIT_USAGE = 2
"""Bad command line, unreadable or unusable params file, refused parameter value."""
EXIT_INPUT = 3
"""Input bag missing, unreadable, corrupt or truncated, or a required topic missing/mistyped."""
EXIT_OUTPUT = 4
"""Output bag exists already, or cannot be written."""
EXIT_NOTHING_SOLVED = 5
"""The bag was read but no frame could be solved (see the drop counts in the message)."""
EXIT_INTERRUPTED = 130
"""Interrupted (Ctrl-C); nothing is left at the output path."""

KEYPOINTS_TYPE = 'geometry_msgs/msg/PoseArray'
DEPTH_TYPE = 'geometry_msgs/msg/PointStamped'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
DEPTH_IMAGE_TYPE = 'sensor_msgs/msg/Image'
JOINTS_TOPIC = '/joints_3d'
LENGTHS_TOPIC = '/part_lengths'
JOINTS_TYPE = 'geometry_msgs/msg/PoseArray'
LENGTHS_TYPE = 'std_msgs/msg/Float64MultiArray'
STORAGES = ('sqlite3', 'mcap')
PROGRESS_INTERVAL_S = 2.0
MAX_WARNINGS = 20
WRITE_BATCH = 2048
"""sqlite3 output: messages kept before one ``executemany``."""


class ReplayError(BagError):
    """A replay that cannot go on; ``exit_code`` is one of the ``EXIT_*`` codes."""

    def __init__(self, exit_code: int, message: str) -> None:
        """Keep the exit code beside the one-line message."""
        super().__init__(message)
        self.exit_code = exit_code


# ------------------------------------------------------------------------------ parameters

def parameter_values(params_files: Sequence[str], overrides: Sequence[str],
                     node_name: str = NODE_NAME,
                     ignored: Optional[List[str]] = None) -> Dict[str, Any]:
    """
    Merge params files (in order) and ``-p NAME:=VALUE`` overrides (in order, last wins).

    Reading and parsing are ``parameters.values_from_params_file`` and
    ``parameters.parse_override``, the same rules as the node's. Names in a params file that
    are not parameters of the node (``use_sim_time``, another tool's) are left out, as the node
    leaves them undeclared, and appended to ``ignored``; an unknown ``-p`` name is kept, so that
    validation refuses the typo.
    """
    from jointed_motion_ros.parameters import parse_override, specs_by_name
    from jointed_motion_ros.parameters import values_from_params_file
    known = specs_by_name()
    values: Dict[str, Any] = {}
    for path in params_files:
        for name, value in values_from_params_file(path, node_name).items():
            if name in known:
                values[name] = value
            elif ignored is not None and name not in ignored:
                ignored.append(name)
    for item in overrides:
        name, value = parse_override(item)
        values[name] = value
    return values


def _first_line(error: Exception) -> str:
    text = ' '.join(str(error).split())
    return text if len(text) <= 500 else text[:497] + '...'


# ------------------------------------------------------------------------------ summary

@dataclass
class ReplaySummary:
    """What a replay did; ``text()`` gives the printed summary."""

    input_bag: str
    output_bag: str
    output_storage: str
    method: str
    part_names: tuple[str, ...]
    messages_read: Dict[str, int] = field(default_factory=dict)
    counters: Dict[str, int] = field(default_factory=dict)
    frames_written: int = 0
    lengths: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wall_time_s: float = 0.0
    state_status: str = ''
    notes: List[str] = field(default_factory=list)
    people_lengths: Optional[Dict[str, np.ndarray]] = None
    """With --people: each person's final part lengths (m), by id."""

    @property
    def frames_read(self) -> int:
        """Keypoints messages read from the bag."""
        return self.messages_read.get('keypoints', 0)

    @property
    def frames_solved(self) -> int:
        """Frames the pipeline solved (= frames written)."""
        return self.counters.get('frames_solved', 0)

    @property
    def dropped(self) -> Dict[str, int]:
        """Non-zero drop counts per reason."""
        return {name[len('dropped_'):]: count for name, count in sorted(self.counters.items())
                if name.startswith('dropped_') and count}

    @property
    def frames_per_second(self) -> float:
        """Keypoints frames read per second of wall time."""
        return self.frames_read / self.wall_time_s if self.wall_time_s > 0 else math.inf

    def _lengths_lines(self) -> List[str]:
        width = max((len(name) for name in self.part_names), default=0)
        if self.people_lengths is None:
            return ['  final part lengths (m):'] + [
                f'    {name:<{width}}  {value:.4f}'
                for name, value in zip(self.part_names, self.lengths)]
        people = sorted(self.people_lengths)
        lines = [f'  people    {len(people)} tracks written: ' + ', '.join(people),
                 '  final part lengths (m), per person:']
        for person_id in people:
            values = ' '.join(f'{value:.3f}' for value in self.people_lengths[person_id])
            lines.append(f'    {person_id}: {values}')
        return lines

    def text(self) -> str:
        """Return the multi-line summary printed at the end of a run."""
        read = self.messages_read
        drops = self.dropped
        drop_text = ', '.join(f'{reason}: {count}' for reason, count in drops.items())
        lines = [
            f'{PROG}: {self.input_bag} -> {self.output_bag} ({self.output_storage}, '
            f'method {self.method})',
            f'  read      {read.get("keypoints", 0)} keypoints, '
            + (f'{read.get("depth_image", 0)} depth images, '
               f'{read.get("depth_camera_info", 0)} depth_camera_info, '
               if 'depth_image' in read else
               f'{read.get("depth", 0)} depths, ' if 'depth' in read else '')
            + f'{read.get("camera_info", 0)} camera_info',
            f'  solved    {self.frames_solved} frames ({self.frames_written} written to '
            + (f'{JOINTS_TOPIC} and {LENGTHS_TOPIC})' if self.people_lengths is None else
               "each person's joints_3d and part_lengths)"),
            f'  dropped   {sum(drops.values())}' + (f' ({drop_text})' if drops else ''),
        ]
        if self.counters.get('time_jumps_back'):
            lines.append(f'  time jumped back {self.counters["time_jumps_back"]} times')
        lines.extend(self._lengths_lines())
        lines.append(f'  state     {self.state_status}')
        lines.extend(f'  note      {note}' for note in self.notes)
        lines.append(f'  wall time {self.wall_time_s:.2f} s, {self.frames_per_second:.0f} '
                     'frames/s')
        return '\n'.join(lines)


# ------------------------------------------------------------------------------ bags

def _topic(name: str) -> str:
    name = name.strip()
    return name if name.startswith('/') else '/' + name


def input_storage(path: Path) -> str:
    """Return the storage plugin name ('sqlite3' or 'mcap') of a bag directory or file."""
    if path.is_file():
        return 'mcap' if path.suffix == '.mcap' else 'sqlite3'
    try:
        meta = yaml.safe_load((path / 'metadata.yaml').read_text(encoding='utf-8'))
        storage = str(meta['rosbag2_bagfile_information']['storage_identifier'])
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return 'sqlite3'
    return storage if storage in STORAGES else 'sqlite3'


class _AtomicBagWriter:
    """
    A rosbags Writer in a hidden sibling directory, renamed into place by ``commit()``.

    For sqlite3 the messages are not written one ``Writer.write`` (one ``execute``) each:
    :meth:`add` keeps them, and :meth:`flush` (every ``WRITE_BATCH`` messages and in
    ``commit()``) inserts them with one ``executemany`` on the rosbags storage's own cursor, in
    the order given (so the same rows and ids), then adds to the Writer's message counts and
    time range what ``Writer.write`` would have added. The schema, the topics, the metadata
    table and ``metadata.yaml`` stay the Writer's own (``Writer.close``). mcap goes through
    ``Writer.write``.
    """

    def __init__(self, output: Path, storage: str, custom_data: Dict[str, str]) -> None:
        from rosbags.rosbag2 import CompressionMode, StoragePlugin, Writer
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
        self.output = output
        parent = output.parent if str(output.parent) else Path('.')
        try:
            self.tmpdir = Path(tempfile.mkdtemp(prefix=f'.{output.name}.partial-', dir=parent))
        except OSError as error:
            raise ReplayError(EXIT_OUTPUT, f'cannot create the output next to {output}: '
                                           f'{error.strerror or error}') from None
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self.closed = False
        try:
            self.writer = Writer(self.tmpdir / output.name, version=Writer.VERSION_LATEST,
                                 storage_plugin=plugin)
            for key, value in custom_data.items():
                self.writer.set_custom_data(key, value)
            self.writer.open()
        except Exception as error:  # noqa: B902 (rosbags/apsw/OS errors)
            shutil.rmtree(self.tmpdir, ignore_errors=True)
            raise ReplayError(EXIT_OUTPUT, f'cannot create output bag {output}: '
                                           f'{_first_line(error)}') from None
        # the list add() fills, or None: every message through Writer.write
        self.pending: Optional[List[tuple]] = (
            [] if type(self.writer.storage) is Sqlite3Writer
            and self.writer.compression_mode == CompressionMode.NONE else None)

    def add(self, connection: Any, timestamp: int, data: bytes) -> None:
        """Write one message (sqlite3: keep it for the next :meth:`flush`)."""
        pending = self.pending
        if pending is None:
            self.writer.write(connection, timestamp, data)
            return
        pending.append((connection.id, timestamp, data))
        if len(pending) >= WRITE_BATCH:
            self.flush()

    def flush(self) -> None:
        """Insert the kept messages, as many ``Writer.write`` calls would."""
        rows = self.pending
        if not rows:
            return
        self.pending = []
        writer = self.writer
        writer.storage.cursor.executemany(_INSERT_MESSAGE, rows)
        for cid, count in Counter(map(itemgetter(0), rows)).items():
            writer.counts[cid] += count
        stamps = list(map(itemgetter(1), rows))
        writer.min_timestamp = min(writer.min_timestamp, min(stamps))
        writer.max_timestamp = max(writer.max_timestamp, max(stamps))

    def commit(self) -> None:
        """Close the bag and rename it to the output path (refusing to replace anything)."""
        self.flush()
        self.writer.close()
        self.closed = True
        if self.output.exists() or self.output.is_symlink():
            raise ReplayError(EXIT_OUTPUT, f'{self.output} appeared during the replay; '
                                           'not overwriting it')
        os.rename(self.tmpdir / self.output.name, self.output)
        shutil.rmtree(self.tmpdir, ignore_errors=True)

    def discard(self) -> None:
        """Drop everything written so far."""
        self.pending = None
        if not self.closed:
            try:
                self.writer.abort()
            except Exception:  # noqa: B902 (best effort on the way out)
                pass
        shutil.rmtree(self.tmpdir, ignore_errors=True)


_INSERT_MESSAGE = 'INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)'
"""rosbags' ``Sqlite3Writer.write`` statement."""


@dataclass
class Topics:
    """The input topic names."""

    keypoints: str = '/keypoints'
    depth: str = '/reference_depth'
    camera_info: str = '/camera_info'
    depth_image: str = '/depth_image'
    depth_camera_info: str = '/depth_camera_info'


def _select_connections(reader: Any, topics: Topics, input_bag: Path,
                        notes: List[str], source: str = 'topic') -> Dict[int, str]:
    """Map connection id -> role ('keypoints', 'depth', 'camera_info', ...); check types."""
    wanted = {topics.keypoints: ('keypoints', KEYPOINTS_TYPE),
              topics.camera_info: ('camera_info', CAMERA_INFO_TYPE)}
    required = [('keypoints', topics.keypoints)]
    if source == 'topic':
        wanted[topics.depth] = ('depth', DEPTH_TYPE)
        required.append(('depth', topics.depth))
    elif source == 'depth_image':
        wanted[topics.depth_image] = ('depth_image', DEPTH_IMAGE_TYPE)
        wanted[topics.depth_camera_info] = ('depth_camera_info', CAMERA_INFO_TYPE)
        required.append(('depth_image', topics.depth_image))
    roles: Dict[int, str] = {}
    seen = set()
    for conn in reader.connections:
        if conn.topic not in wanted:
            continue
        role, msgtype = wanted[conn.topic]
        if conn.msgtype != msgtype:
            raise ReplayError(EXIT_INPUT, f'{input_bag}: topic {conn.topic} has type '
                                          f'{conn.msgtype}, expected {msgtype}')
        roles[conn.id] = role
        seen.add(role)
    present = sorted({c.topic for c in reader.connections})
    for role, name in required:
        if role not in seen:
            raise ReplayError(EXIT_INPUT, f'{input_bag}: no topic {name} in the bag (topics: '
                                          f'{", ".join(present) or "none"})')
    if 'camera_info' not in seen:
        notes.append(f'no topic {topics.camera_info} in the bag: intrinsics from the fx, fy, '
                     'cx, cy parameters only')
    return roles


def _people_connections(reader: Any, topics: Topics, input_bag: Path, namespace: str,
                        config: Any) -> Dict[int, tuple]:
    """Map connection id -> (role, person id) for --people; refuse a bag without people."""
    from jointed_motion_ros.replay_people import (CAMERA_INFO_TYPE, DEPTH_IMAGE_TYPE,
                                                  people_roles)
    shared = {topics.camera_info: ('camera_info', CAMERA_INFO_TYPE)}
    if config.reference_depth_source == 'depth_image':
        shared[topics.depth_image] = ('depth_image', DEPTH_IMAGE_TYPE)
        shared[topics.depth_camera_info] = ('depth_camera_info', CAMERA_INFO_TYPE)
    try:
        roles = people_roles(reader.connections, namespace, shared)
    except ValueError as error:
        raise ReplayError(EXIT_INPUT, f'{input_bag}: {error}') from None
    if not any(role == 'keypoints' for role, _ in roles.values()):
        present = sorted({c.topic for c in reader.connections})
        raise ReplayError(EXIT_INPUT, f'{input_bag}: no topic {namespace}/<id>/keypoints in '
                                      f'the bag (topics: {", ".join(present) or "none"})')
    if config.reference_depth_source == 'depth_image' and \
            not any(role == 'depth_image' for role, _ in roles.values()):
        raise ReplayError(EXIT_INPUT, f'{input_bag}: no topic {topics.depth_image} in the bag')
    return roles


def _open_reader(input_bag: Path) -> Any:
    from rosbags.rosbag2 import Reader
    if not input_bag.exists():
        raise ReplayError(EXIT_INPUT, f'input bag {input_bag} does not exist')
    try:
        reader = Reader(input_bag)
        reader.open()
    except Exception as error:  # noqa: B902 (rosbags, apsw and yaml raise many kinds)
        raise ReplayError(EXIT_INPUT, f'cannot read input bag {input_bag}: '
                                      f'{_first_line(error)}') from None
    return reader


class _Progress:
    """A line on a stream every few seconds of wall time (never per frame)."""

    def __init__(self, stream: Optional[TextIO], total: int,
                 interval_s: Optional[float] = None) -> None:
        self.stream = stream
        self.total = max(total, 1)
        self.interval_s = PROGRESS_INTERVAL_S if interval_s is None else interval_s
        self.start = time.monotonic()
        self.next = self.start + self.interval_s

    def tick(self, done: int, frames: int, solved: int) -> None:
        now = time.monotonic()
        if self.stream is None or now < self.next:
            return
        self.next = now + self.interval_s
        elapsed = max(now - self.start, 1e-9)
        rate = frames / elapsed
        left = elapsed * max(self.total - done, 0) / max(done, 1)
        self.stream.write(f'{PROG}: {100.0 * done / self.total:5.1f}% ({frames} frames read, '
                          f'{solved} solved, {rate:.0f} frames/s, about {left:.0f} s left)\n')
        self.stream.flush()


def _warning_printer(stream: Optional[TextIO], verbose: bool) -> Callable[[str, str], None]:
    """Return the pipeline's log callback: warnings to ``stream``, capped unless verbose."""
    shown = Counter()

    def log(level: str, message: str) -> None:
        if stream is None or (level in ('debug', 'info') and not verbose):
            return
        shown['all'] += 1
        if not verbose and shown['all'] > MAX_WARNINGS:
            if shown['all'] == MAX_WARNINGS + 1:
                stream.write(f'{PROG}: warning: further warnings not shown (-v shows them; '
                             'drop counts are in the summary)\n')
            return
        label = 'warning' if level == 'warn' else level
        stream.write(f'{PROG}: {label}: {message}\n')
    return log


def replay(input_bag: str, output_bag: str, values: Dict[str, Any],
           topics: Optional[Topics] = None, output_storage: Optional[str] = None,
           progress: Optional[TextIO] = None, warnings: Optional[TextIO] = None,
           verbose: bool = False, ignored: Sequence[str] = (),
           causal: bool = False, people: bool = False) -> ReplaySummary:
    """
    Replay ``input_bag`` through the Pipeline into a new ``output_bag``.

    By default (``causal`` False) ``method: robust`` uses the whole bag: every frame is
    solved again at the end with the final lengths and sides smoothed over time
    (``offline.py``); ``causal`` writes exactly what the live node publishes. ``people`` (or
    the parameter ``people: true``) solves every ``<people_namespace>/<id>/keypoints`` topic
    as its own person (``replay_people.py``).

    ``values`` are parameter values (as from :func:`parameter_values`), validated by
    ``parameters.config_from_values``. Progress lines go to ``progress``, pipeline warnings to
    ``warnings`` (None: silent); ``ignored`` names params file entries left out (noted in the
    summary). Raises ReplayError (with its exit code) or ParameterError.
    """
    from rosbags.typesys import get_typestore, Stores
    from jointed_motion_ros.parameters import config_from_values

    started = time.monotonic()
    topics = topics or Topics()
    topics = Topics(_topic(topics.keypoints), _topic(topics.depth), _topic(topics.camera_info),
                    _topic(topics.depth_image), _topic(topics.depth_camera_info))
    source = Path(input_bag)
    target = Path(output_bag)
    config = config_from_values(dict(values))
    if target.exists() or target.is_symlink():
        raise ReplayError(EXIT_OUTPUT, f'output {target} exists already; not overwriting it')
    if output_storage is not None and output_storage not in STORAGES:
        raise ReplayError(EXIT_USAGE, f'unknown output storage {output_storage!r} '
                                      f'(choose {" or ".join(STORAGES)})')
    reader = _open_reader(source)
    try:
        notes: List[str] = []
        if ignored:
            notes.append('params file entries that are not parameters of the node, ignored: '
                         + ', '.join(ignored))
        people = people or bool(values.get('people', False))
        roles, pipeline, run = _set_up(reader, topics, source, notes, config, values,
                                       _warning_printer(warnings, verbose), causal, people)
        summary = ReplaySummary(
            input_bag=str(source), output_bag=str(target),
            output_storage=output_storage or input_storage(source), method=config.method,
            part_names=tuple(pipeline.skeleton.part_names), notes=notes)
        provenance = {'jointed_motion_ros.input_bag': str(source.resolve()),
                      'jointed_motion_ros.parameters': yaml.safe_dump(
                          dict(values), default_flow_style=True).strip()}
        writer = _AtomicBagWriter(target, summary.output_storage, provenance)
        try:
            try:
                run(reader, roles, get_typestore(Stores.ROS2_JAZZY), pipeline, writer, summary,
                    source, _Progress(progress, sum(c.msgcount for c in reader.connections
                                                    if c.id in roles)))
            finally:
                if people:
                    pipeline.save_state()
                else:
                    pipeline.close()
                summary.counters = pipeline.counters
                summary.state_status = pipeline.state_status
            _commit(writer, summary, topics, target)
        except BaseException:
            writer.discard()
            raise
    finally:
        try:
            reader.close()
        except Exception:  # noqa: B902 (closing a broken bag)
            pass
    summary.wall_time_s = time.monotonic() - started
    return summary


def _set_up(reader: Any, topics: Topics, source: Path, notes: List[str], config: Any,
            values: Dict[str, Any], log: Any, causal: bool, people: bool) -> tuple:
    """Return the input connections by role, the Pipeline (or People) and its run loop."""
    from jointed_motion_ros.people import People
    from jointed_motion_ros.pipeline import Pipeline
    from jointed_motion_ros.replay_people import people_namespace, run_people
    if people:
        namespace = people_namespace(str(values.get('people_namespace', 'humans/bodies')))
        roles = _people_connections(reader, topics, source, namespace, config)
        pipeline = People(config, int(values.get('people_memory', 20)),
                          float(values.get('person_timeout', 3.0)), log=log,
                          whole_sequence=not causal)
        return roles, pipeline, partial(run_people, namespace=namespace)
    roles = _select_connections(reader, topics, source, notes, config.reference_depth_source)
    pipeline = Pipeline(config, log=log)
    if not causal:
        pipeline.record_sequence()
    return roles, pipeline, _run


def _commit(writer: Any, summary: 'ReplaySummary', topics: Topics, target: Path) -> None:
    """Finish the output bag, or refuse one in which nothing was solved."""
    if summary.frames_solved == 0 or summary.frames_written == 0:
        raise ReplayError(EXIT_NOTHING_SOLVED, _nothing_solved(summary, topics))
    try:
        writer.commit()
    except ReplayError:
        raise
    except Exception as error:  # noqa: B902 (rosbags/apsw/OS errors on close)
        raise ReplayError(EXIT_OUTPUT, f'cannot write output bag {target}: '
                                       f'{_first_line(error)}') from None


def _bag_order_messages(reader: Any, conns: List[Any]) -> tuple:
    """
    Return ``(rows, conn_by_id)``: the messages of ``conns`` in bag order as ``(id, time, raw)``.

    A bag of one uncompressed sqlite3 file is read with rosbags' own query (the text
    ``Sqlite3Reader.messages`` runs: the same rows in the same order) on the storage's own
    connection, without rosbags' two generators per message; ``conn_by_id`` maps the storage's
    topic ids to ``conns``, matched as rosbags matches them. Anything else (mcap, several
    files, compression) reads through ``reader.messages``.
    """
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader
    storage = getattr(reader, 'storage', None)
    files = getattr(storage, 'storages', None)
    if files is not None:  # a bag directory
        compressed = getattr(getattr(storage, 'metadata', None), 'compression_mode', None)
        storage = files[0] if len(files) == 1 and not compressed else None
    if type(storage) is Sqlite3Reader and storage.dbconn is not None:
        conn_by_id = {}
        for x in storage.connections:  # as rosbags' DirectoryReader.messages pairs them
            match = next((y for y in conns if y.topic == x.topic and y.msgtype == x.msgtype
                          and y.ext == x.ext
                          and (not x.digest or not y.digest or y.digest == x.digest)), None)
            if match is not None:
                conn_by_id[x.id] = match
        if not conn_by_id:
            return iter(()), {}
        ids = tuple({x.id for x in storage.connections if x.id in conn_by_id})
        query = ('SELECT topics.id,messages.timestamp,messages.data FROM messages JOIN topics '
                 f'ON messages.topic_id=topics.id WHERE topics.id IN ({",".join("?" * len(ids))})'
                 ' ORDER BY timestamp')
        return iter(storage.dbconn.execute(query, ids)), conn_by_id
    return ((c.id, t, raw) for c, t, raw in reader.messages(connections=conns)), \
        {c.id: c for c in conns}


def _run(reader: Any, roles: Dict[int, str], typestore: Any, pipeline: Any,
         writer: _AtomicBagWriter, summary: ReplaySummary, source: Path,
         progress: _Progress) -> None:
    """Feed the messages in bag order to the pipeline; write the solved frames."""
    conns = [c for c in reader.connections if c.id in roles]
    out_joints = writer.writer.add_connection(JOINTS_TOPIC, JOINTS_TYPE, typestore=typestore)
    out_lengths = writer.writer.add_connection(LENGTHS_TOPIC, LENGTHS_TYPE, typestore=typestore)
    deserialize = typestore.deserialize_cdr
    read = messages_read(pipeline.depth_source)
    summary.messages_read = read
    done = 0
    lengths = None
    rows, conn_by_id = _bag_order_messages(reader, conns)
    # per storage id: (role, the reader's connection)
    lookup = {cid: (roles[conn.id], conn) for cid, conn in conn_by_id.items()}
    on_keypoints, on_depth = pipeline.on_keypoints, pipeline.on_depth
    write = writer.add
    whole = pipeline.whole_sequence
    tick = progress.tick
    # the last camera_info read per role, as (its bytes but the stamp, its CameraInfoData): a
    # camera_info equal to the previous one but for the stamp reads as the same data
    last_info: Dict[str, tuple] = {}
    while True:
        conn = None
        try:
            item = next(rows, None)
            if item is None:
                break
            cid, bag_time, raw = item
            role, conn = lookup[cid]
            # keypoints and depths: the CDR bytes as rclpy and rosbags write them read without
            # a message; anything else deserialised (read or refused) as before
            if role == 'keypoints':
                stamp, frame_id, pixels, confidences = read_cdr_or_message(
                    raw, keypoints_from_cdr, deserialize, conn.msgtype, pose_array_to_keypoints)
            elif role == 'depth':
                stamp, depth = read_cdr_or_message(raw, depth_from_cdr, deserialize,
                                                   conn.msgtype, point_stamped_to_depth)
            elif role == 'depth_image':
                stamp, frame_id, fields = image_to_depth_fields(deserialize(raw, conn.msgtype))
            else:
                info = _camera_info(raw, role, last_info,
                                    lambda: deserialize(raw, conn.msgtype))
        except Exception as error:  # noqa: B902 (corrupt data raises many kinds)
            where = f' on {conn.topic}' if conn is not None else ''
            raise ReplayError(EXIT_INPUT, f'input bag {source} is corrupt or truncated after '
                                          f'{done} messages{where}: {_first_line(error)}'
                              ) from None
        read[role] += 1
        done += 1
        if role == 'keypoints':
            results = on_keypoints(stamp, frame_id, pixels, confidences, bag_time)
        elif role == 'depth':
            results = on_depth(stamp, depth, bag_time)
        elif role == 'camera_info':
            pipeline.on_camera_info(info)
            continue
        elif role == 'depth_image':
            results = pipeline.on_depth_image(stamp, frame_id, **fields, now_ns=bag_time)
        else:
            pipeline.on_depth_camera_info(info)
            continue
        if results and not whole:
            lengths = _write_results(results, write, out_joints, out_lengths, writer, summary)
        if role == 'keypoints':
            tick(done, read['keypoints'], summary.frames_written)
    if whole:
        lengths = _write_results(pipeline.sequence_results(), write, out_joints, out_lengths,
                                 writer, summary)
    summary.lengths = np.array(lengths if lengths is not None else pipeline.solver.lengths,
                               dtype=float)


def messages_read(depth_source: str) -> Dict[str, int]:
    """Return the zeroed per-role message counts of a replay with this depth source."""
    read = {'keypoints': 0, 'camera_info': 0}
    if depth_source == 'topic':
        read['depth'] = 0
    elif depth_source == 'depth_image':
        read.update(depth_image=0, depth_camera_info=0)
    return read


def _write_results(results: list, write: Callable, out_joints: Any, out_lengths: Any,
                   writer: _AtomicBagWriter, summary: ReplaySummary) -> Any:
    """Write solved frames as CDR; return the last frame's lengths (None if none)."""
    lengths = None
    for result in results:
        # CDR bytes straight from numpy: the bytes serialize_cdr makes of the conversions
        # builders' messages (test_conversions checks it)
        joints = joints_to_pose_array_cdr(result.stamp_ns, result.frame_id,
                                          result.joints, result.orientations)
        part_lengths = lengths_to_multiarray_cdr(result.lengths)
        try:
            write(out_joints, result.stamp_ns, joints)
            write(out_lengths, result.stamp_ns, part_lengths)
        except Exception as error:  # noqa: B902 (rosbags/sqlite3/OS errors)
            raise ReplayError(EXIT_OUTPUT, f'cannot write output bag {writer.output}: '
                                           f'{_first_line(error)}') from None
        summary.frames_written += 1
        lengths = result.lengths
    return lengths


def _camera_info(raw: bytes, role: str, last: Dict[str, tuple],
                 deserialize: Callable[[], Any]) -> Any:
    """
    Return a camera_info's CameraInfoData; deserialise it only if it differs from the last.

    ``last[role]`` keeps the previous message's bytes without the stamp (bytes 4 to 12 of
    the CDR: header.stamp) and its data. Every other byte equal means the same fields
    (CameraInfoData holds no stamp), so the data is reused as it is.
    """
    raw = bytes(raw)
    key = raw[:4] + raw[12:]
    previous = last.get(role)
    if previous is not None and previous[0] == key:
        return previous[1]
    info = camera_info_to_data(deserialize())
    last[role] = (key, info)
    return info


def _nothing_solved(summary: ReplaySummary, topics: Topics) -> str:
    drops = summary.dropped
    if summary.frames_read == 0:
        return f'no keypoints messages on {topics.keypoints}; nothing to solve'
    detail = ', '.join(f'{reason}: {count}' for reason, count in drops.items()) or 'no drops'
    hint = ''
    if 'wrong_joint_count' in drops:
        hint = '; do the keypoints match the skeleton parameter?'
    elif 'no_camera' in drops:
        hint = f'; no usable {topics.camera_info} and no fx, fy, cx, cy parameters'
    elif 'depth_image_encoding' in drops:
        hint = '; the depth images must be 16UC1 or 32FC1'
    elif 'depth_image_size' in drops:
        hint = (f'; the depth images differ from camera_info in size: record '
                f'{topics.depth_camera_info} too')
    elif 'depth_window_invalid' in drops:
        hint = '; the depth images have no valid depth at the depth_image_joints'
    elif 'ground_ray_above_horizon' in drops or 'ground_no_contact' in drops:
        hint = '; are ground_camera_height and ground_camera_pitch right, the ankles seen?'
    elif 'unpaired_keypoints' in drops:
        hint = '; do keypoints and depth stamps agree within sync_tolerance?'
    return (f'no frame could be solved from {summary.frames_read} keypoints frames '
            f'({detail}){hint}')


# ------------------------------------------------------------------------------ command line

def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Replay a rosbag2 bag (sqlite3 or mcap) through the jointed_motion_node '
                    'pipeline and write /joints_3d and /part_lengths to a new bag.',
        epilog=f'exit codes: {EXIT_OK} ok, {EXIT_USAGE} bad arguments or parameters, '
               f'{EXIT_INPUT} unusable input bag, {EXIT_OUTPUT} output exists or cannot be '
               f'written, {EXIT_NOTHING_SOLVED} no frame solved, {EXIT_INTERRUPTED} '
               'interrupted.')
    parser.add_argument('input_bag', metavar='INPUT_BAG',
                        help='rosbag2 directory (or a single .db3/.mcap file)')
    parser.add_argument('output_bag', metavar='OUTPUT_BAG',
                        help='new rosbag2 directory to write (must not exist)')
    parser.add_argument('--params-file', action='append', default=[], metavar='FILE',
                        help='ROS parameters YAML (jointed_motion_node: or /**: '
                             'ros__parameters:); may be repeated')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        dest='params', help='set a parameter (value read as YAML); after '
                                            'the params files, last wins')
    parser.add_argument('--keypoints-topic', default='/keypoints', metavar='TOPIC',
                        help='geometry_msgs/msg/PoseArray input (default: %(default)s)')
    parser.add_argument('--depth-topic', default='/reference_depth', metavar='TOPIC',
                        help='geometry_msgs/msg/PointStamped input (default: %(default)s)')
    parser.add_argument('--camera-info-topic', default='/camera_info', metavar='TOPIC',
                        help='sensor_msgs/msg/CameraInfo input, optional if fx, fy, cx, cy '
                             'are set (default: %(default)s)')
    parser.add_argument('--depth-image-topic', default='/depth_image', metavar='TOPIC',
                        help='sensor_msgs/msg/Image depth input (16UC1 or 32FC1), read when '
                             'reference_depth_source is depth_image (default: %(default)s)')
    parser.add_argument('--depth-camera-info-topic', default='/depth_camera_info',
                        metavar='TOPIC',
                        help='sensor_msgs/msg/CameraInfo of the depth images, optional: needed '
                             'only if their size differs from the keypoints camera_info '
                             '(default: %(default)s)')
    parser.add_argument('--output-storage', choices=STORAGES, default=None,
                        help='storage of the output bag (default: that of the input)')
    parser.add_argument('--node-name', default=NODE_NAME,
                        help='node name whose params file section applies (default: '
                             '%(default)s)')
    parser.add_argument('--people', action='store_true',
                        help='solve every <people_namespace>/<id>/keypoints topic as its own '
                             'person and write <id>/joints_3d and <id>/part_lengths (the same '
                             'as -p people:=true)')
    parser.add_argument('--causal', action='store_true',
                        help='write exactly what the live node publishes, frame by frame '
                             '(default for method robust: use the whole bag, lengths from '
                             'every frame and reflections smoothed over time)')
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument('-q', '--quiet', action='store_true',
                           help='no progress lines and no pipeline warnings')
    verbosity.add_argument('-v', '--verbose', action='store_true',
                           help='every pipeline message, uncapped')
    return parser


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the replay command line; return the exit code."""
    args = build_parser().parse_args(argv)
    stderr = sys.stderr
    from jointed_motion_ros.pipeline import silence_numeric_warnings
    silence_numeric_warnings()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _interrupt)  # clean up as on Ctrl-C
    try:
        ignored: List[str] = []
        values = parameter_values(args.params_file, args.params, args.node_name, ignored)
        summary = replay(args.input_bag, args.output_bag, values,
                         Topics(args.keypoints_topic, args.depth_topic, args.camera_info_topic,
                                args.depth_image_topic, args.depth_camera_info_topic),
                         output_storage=args.output_storage,
                         progress=None if args.quiet else stderr,
                         warnings=None if args.quiet else stderr, verbose=args.verbose,
                         ignored=ignored, causal=args.causal, people=args.people)
    except ReplayError as error:
        return _fail(error.exit_code, str(error))
    except ParameterError as error:
        return _fail(EXIT_USAGE, f'parameter refused: {error}')
    except JointedMotionError as error:  # skeleton, camera, state file problems
        return _fail(EXIT_USAGE, str(error))
    except KeyboardInterrupt:
        return _fail(EXIT_INTERRUPTED, 'interrupted; no output written')
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    print(summary.text(), flush=True)
    return EXIT_OK


def _fail(code: int, message: str) -> int:
    sys.stderr.write(f'{PROG}: error: {_first_line(Exception(message))}\n')
    sys.stderr.flush()
    return code


def cli() -> None:
    """Run ``jointed_motion_replay``: exit with ``main``'s code, 130 too after an interrupt."""
    code = main()
    if code == EXIT_INTERRUPTED:
        # CPython kills itself with SIGINT at exit once a KeyboardInterrupt has left code run
        # from a string (rosbags builds its message types so), even when caught since: an
        # interrupt there came out as -2, not 130. Nothing is left to write: exit now.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == '__main__':  # pragma: no cover
    cli()
