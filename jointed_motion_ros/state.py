"""
The state file: learned part lengths and bounds that persist across restarts.

Versioned YAML, written atomically (temporary file in the same directory, fsync, ``os.replace``,
then fsync of the directory), so a crash mid-save leaves the previous file whole. A file that is
corrupt, of another version, for another skeleton or unreadable is never used and never
deleted (nor overwritten by the next save): it is set aside (renamed to
``<name>.rejected-<UTC time>``) and the caller is told why. Temporary files that a killed
process left behind (``<name>.*.tmp``, older than ``STALE_TEMPORARY_S``) are removed on load.
"""

from dataclasses import dataclass
import datetime
import glob
import os
from pathlib import Path
import tempfile
import time
from typing import Callable, Optional, Tuple, Union

from jointed_motion_ros.errors import StateFileError
from jointed_motion_ros.skeleton import Skeleton
import yaml

STATE_FORMAT = 'jointed_motion_ros_state'
STATE_VERSION = 1
STALE_TEMPORARY_S = 60.0
"""A save's temporary file older than this was left by a killed process (a save takes ms)."""


@dataclass
class LoadedState:
    """What a state file gave: the solver data, or why the file was set aside."""

    method: str = ''
    solver_state: Optional[dict] = None
    saved_at: str = ''
    set_aside_as: Optional[Path] = None
    problem: str = ''


def default_state_path() -> Path:
    """Return ``$ROS_HOME/jointed_motion_ros/state.yaml`` (ROS_HOME defaults to ``~/.ros``)."""
    ros_home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return Path(ros_home) / 'jointed_motion_ros' / 'state.yaml'


def save_state(path: Union[str, Path], skeleton: Skeleton, method: str,
               solver_state: dict) -> None:
    """Write the state atomically; raise StateFileError (with the OS reason) if it cannot."""
    path = Path(path)
    document = {
        'format': STATE_FORMAT,
        'version': STATE_VERSION,
        'skeleton': skeleton.name,
        'skeleton_signature': skeleton.signature(),
        'reference_joint': skeleton.joint_names[skeleton.reference],
        'part_names': list(skeleton.part_names),
        'method': method,
        'saved_at': datetime.datetime.now(datetime.timezone.utc).isoformat(),
        'solver': solver_state,
    }
    try:
        text = yaml.safe_dump(document, sort_keys=False)
    except yaml.YAMLError as error:
        raise StateFileError(f'cannot save state to {path}: the solver state is not plain '
                             f'data ({error})') from None
    temporary = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        descriptor, temporary = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp',
                                                 dir=path.parent)
        with os.fdopen(descriptor, 'w', encoding='utf-8') as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
        temporary = None
        _fsync_directory(path.parent)
    except OSError as error:
        raise StateFileError(f'cannot save state to {path}: {error.strerror or error}') from None
    finally:
        if temporary is not None:
            try:
                os.unlink(temporary)
            except OSError:
                pass


def load_state(path: Union[str, Path], skeleton: Skeleton) -> Optional[LoadedState]:
    """
    Read the state for ``skeleton``; None if there is no file.

    A file that cannot be used, or cannot be read (permissions, a directory), is renamed
    aside and returned with ``problem`` set, so that no later save overwrites it; if it cannot
    even be renamed, StateFileError says why and the file is left where it is. Stale temporary
    files of interrupted saves are removed first.
    """
    path = Path(path)
    remove_stale_temporaries(path)
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        return None
    except UnicodeDecodeError:
        return set_aside(path, 'it is not UTF-8 text')
    except OSError as error:
        return set_aside(path, f'it cannot be read ({error.strerror or error})')
    problem = _check(text, skeleton)
    if isinstance(problem, str):
        return set_aside(path, problem)
    return problem


def _check(text: str, skeleton: Skeleton) -> Union[str, LoadedState]:
    """Return the loaded state, or the reason the text cannot be used."""
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as error:
        return f'it is not valid YAML ({str(error).splitlines()[0]})'
    if not isinstance(document, dict) or document.get('format') != STATE_FORMAT:
        return f'it is not a {STATE_FORMAT} file'
    if document.get('version') != STATE_VERSION:
        return f'it has version {document.get("version")!r}, this node reads {STATE_VERSION}'
    if document.get('skeleton_signature') != skeleton.signature():
        return (f'it is for skeleton {document.get("skeleton")!r} with reference joint '
                f'{document.get("reference_joint")!r}, not {skeleton.name!r} with '
                f'{skeleton.joint_names[skeleton.reference]!r}')
    solver_state = document.get('solver')
    if not isinstance(solver_state, dict):
        return 'it has no solver state'
    return LoadedState(method=str(document.get('method', '')), solver_state=solver_state,
                       saved_at=str(document.get('saved_at', '')))


def set_aside(path: Union[str, Path], problem: str) -> LoadedState:
    """Rename an unusable state file to ``<name>.rejected-<UTC time>`` and report why."""
    path = Path(path)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%S.%fZ')
    target = path.with_name(f'{path.name}.rejected-{stamp}')
    try:
        os.replace(path, target)
    except OSError as error:
        raise StateFileError(f'state file {path} cannot be used ({problem}) and cannot be '
                             f'set aside: {error.strerror or error}') from None
    return LoadedState(set_aside_as=target, problem=problem)


def load_into(path: Union[str, Path], skeleton: Skeleton,
              take: Callable[[LoadedState], None], log: Callable[[str, str], None],
              nothing: str) -> Tuple[Optional[LoadedState], str]:
    """
    Load ``path`` and hand it to ``take``; return (the state taken, else None, and a status).

    ``take`` refuses a state by raising StateFileError (its message says why): the file is
    then set aside. Problems are logged (``log(level, message)``) as warnings; ``nothing``
    says what a run starts with when the file cannot be read ('nothing learned').
    """
    try:
        loaded = load_state(path, skeleton)
        if loaded is not None and loaded.set_aside_as is None:
            try:
                take(loaded)
            except StateFileError as error:
                loaded = set_aside(path, str(error))
    except StateFileError as error:
        log('warn', f'{error}; starting with {nothing}')
        return None, f'not loaded: {error}'
    if loaded is None:
        return None, f'no state file yet at {path}'
    if loaded.set_aside_as is not None:
        log('warn', f'state file {path} not used because {loaded.problem}; set aside as '
                    f'{loaded.set_aside_as}')
        return None, f'set aside as {loaded.set_aside_as}'
    return loaded, ''


def remove_stale_temporaries(path: Union[str, Path],
                             older_than_s: Optional[float] = None) -> list:
    """
    Remove the temporary files of saves of ``path`` that never finished; return their paths.

    Only ``<name>.*.tmp`` files older than ``older_than_s`` (default ``STALE_TEMPORARY_S``)
    go, so a save in progress in another process is left alone. Errors are ignored.
    """
    path = Path(path)
    limit = STALE_TEMPORARY_S if older_than_s is None else older_than_s
    removed = []
    try:
        candidates = list(path.parent.glob(f'{glob.escape(path.name)}.*.tmp'))
    except OSError:
        return removed
    now = time.time()
    for candidate in candidates:
        try:
            if now - candidate.stat().st_mtime >= limit:
                candidate.unlink()
                removed.append(candidate)
        except OSError:
            pass
    return removed


def _fsync_directory(directory: Path) -> None:
    """Make the rename durable (best effort: some file systems refuse a directory fsync)."""
    try:
        descriptor = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)
