"""
Many people at once: one :class:`~jointed_motion_ros.pipeline.Pipeline` per person id.

``People`` is the core of the ``people: true`` mode of the node and of ``jointed_motion_replay
--people``; like the pipeline it knows no ROS. Each person id (the ``<id>`` of
``<people_namespace>/<id>/keypoints``) gets its own pipeline: its own pairing, solver, lengths
and drop counters, so one person's bad input never touches another's. Camera info and a shared
depth image go to every person.

A person silent for ``timeout_s`` (by the caller's clock: the node's, or the bag time) is
retired: everything held for it is freed and, if it was seen long enough, its lengths go to a
:class:`~jointed_motion_ros.build_match.PeopleMemory` of the last ``memory`` retired people,
which the state file keeps. A new track warm-starts from memory when its id is a remembered
one (the anchor), or when a :class:`~jointed_motion_ros.build_match.BuildMatcher` recognises
its build among the remembered people as its lengths converge.
"""

from collections import OrderedDict
from dataclasses import replace
import re
from typing import Any, Dict, List, Optional, Tuple

from jointed_motion_ros.build_match import BuildMatcher, merge_robust_states, PeopleMemory
from jointed_motion_ros.build_match import RetiredPerson
from jointed_motion_ros.camera import CameraInfoData
from jointed_motion_ros.errors import StateFileError
from jointed_motion_ros.offline import measured_of
from jointed_motion_ros.pipeline import FrameResult, Log, Pipeline, PipelineConfig
from jointed_motion_ros.solvers.base import uncertainty_of
from jointed_motion_ros.state import load_into, LoadedState, save_state
import numpy as np

PERSON_ID = re.compile(r'^[A-Za-z0-9_]+$')
"""A person id is one ROS name token: letters, digits, underscores."""
MIN_FRAMES_TO_REMEMBER = 30
"""A track that solved fewer frames than this is not worth remembering."""
PEOPLE_FORMAT = 'people'
PEOPLE_VERSION = 1
IDENTICAL_WINDOW = 256
"""Recent (stamp, keypoints) of all people kept to notice two ids with identical keypoints."""
WARNED_MAX = 1000
"""Warn-once keys kept at most (ids come and go for hours: the set must not grow forever)."""


class Person:
    """One tracked person: its pipeline, when it was last heard, how it started."""

    __slots__ = ('person_id', 'pipeline', 'last_heard_ns', 'matcher', 'origin', 'frames_before')

    def __init__(self, person_id: str, pipeline: Pipeline, now_ns: int,
                 matcher: Optional[BuildMatcher], origin: str) -> None:
        """Start a track; ``origin`` says where its lengths came from."""
        self.person_id = person_id
        self.pipeline = pipeline
        self.last_heard_ns = now_ns
        self.matcher = matcher
        self.origin = origin
        self.frames_before = 0
        """Frames behind the lengths it was warm-started with."""

    @property
    def frames_solved(self) -> int:
        """Frames this track solved."""
        return self.pipeline.counters.get('frames_solved', 0)

    @property
    def frames_known(self) -> int:
        """Frames behind its lengths: its own and those of a warm start."""
        return self.frames_solved + self.frames_before


class People:
    """Per-person pipelines, retirement of silent ids, a memory of retired builds."""

    def __init__(self, config: PipelineConfig, memory: int = 20, timeout_s: float = 3.0,
                 log: Optional[Log] = None, whole_sequence: bool = False) -> None:
        """
        Check ``config`` by building one pipeline and load the people memory.

        Every person's pipeline is built from ``config`` without its state file: the state
        file (``config.state_file``) holds the memory of retired people instead. Raises what
        ``Pipeline`` raises for a configuration that cannot work.
        """
        self.config = config
        self._person_config = replace(config, state_file=None)
        self._log = log or (lambda level, message: None)
        checked = Pipeline(self._person_config, log=self._log)  # raises for a bad config
        self.skeleton = checked.skeleton
        self.depth_source = checked.depth_source
        self.publishing = checked.publishing
        self.timeout_ns = int(round(timeout_s * 1e9))
        self.whole_sequence = whole_sequence and config.method == 'robust'
        self.memory = PeopleMemory(memory)
        self.people: Dict[str, Person] = {}
        self._camera_info: Optional[CameraInfoData] = None
        self._depth_camera_info: Optional[CameraInfoData] = None
        self._recent: 'OrderedDict[tuple, str]' = OrderedDict()
        self._warned: set = set()
        self._counters: Dict[str, int] = {
            'people_started': 0, 'people_retired': 0, 'people_returned': 0,
            'people_recognised': 0, 'identical_keypoints': 0, 'dropped_bad_person_id': 0}
        self._retired_counters: Dict[str, int] = {}
        self.state_path = config.state_file or None
        self.state_status = 'persistence off'
        if self.state_path:
            self._load_state()

    # ----------------------------------------------------------------------------- inputs

    def on_keypoints(self, person_id: str, stamp_ns: int, frame_id: str, pixels: np.ndarray,
                     confidences: np.ndarray, now_ns: Optional[int] = None
                     ) -> List[FrameResult]:
        """Offer one frame of one person's 2D joints; return that person's solved frames."""
        person = self._person(person_id, now_ns)
        if person is None:
            return []
        self._check_identical(person_id, stamp_ns, pixels)
        return self._recognise(person, person.pipeline.on_keypoints(
            stamp_ns, frame_id, pixels, confidences, now_ns))

    def on_depth(self, person_id: str, stamp_ns: int, depth: float,
                 now_ns: Optional[int] = None) -> List[FrameResult]:
        """Offer one person's reference depth (m); return that person's solved frames."""
        person = self._person(person_id, now_ns)
        if person is None:
            return []
        return self._recognise(person, person.pipeline.on_depth(stamp_ns, depth, now_ns))

    def on_depth_image(self, stamp_ns: int, frame_id: str, now_ns: Optional[int] = None,
                       **fields: Any) -> Dict[str, List[FrameResult]]:
        """Offer a shared depth image (Image fields) to everyone; return the solved frames."""
        solved = {}
        for person in list(self.people.values()):
            results = self._recognise(person, person.pipeline.on_depth_image(
                stamp_ns, frame_id, **fields, now_ns=now_ns))
            if results:
                solved[person.person_id] = results
        return solved

    def on_camera_info(self, info: CameraInfoData) -> None:
        """Use new intrinsics for everyone, and for everyone who comes later."""
        self._camera_info = info
        for person in self.people.values():
            person.pipeline.on_camera_info(info)

    def on_depth_camera_info(self, info: CameraInfoData) -> None:
        """Keep the depth image's CameraInfo, for everyone."""
        self._depth_camera_info = info
        for person in self.people.values():
            person.pipeline.on_depth_camera_info(info)

    # ----------------------------------------------------------------------------- tracks

    def retire_silent(self, now_ns: int) -> Dict[str, List[FrameResult]]:
        """Retire every person silent for longer than the timeout; return their last frames."""
        due = {}
        for person in list(self.people.values()):
            if now_ns - person.last_heard_ns > self.timeout_ns:
                due[person.person_id] = self.retire(person.person_id, now_ns)
        return due

    def retire(self, person_id: str, now_ns: int) -> List[FrameResult]:
        """
        End a track: free its pipeline, remember its build, return its frames still due.

        Frames still due are those a lag held back, or in the whole-sequence mode all of the
        track's frames solved again with all of them known.
        """
        person = self.people.pop(person_id, None)
        if person is None:
            return []
        pipeline = person.pipeline
        due = pipeline.sequence_results() if self.whole_sequence else pipeline.flush()
        _add_totals(self._retired_counters, pipeline.counters)
        self._counters['people_retired'] += 1
        remembered = self._remember(person, now_ns)
        self._log('info', f'person {person_id!r} retired after {person.frames_solved} frames '
                          f'({person.origin}); ' + ('build remembered' if remembered else
                                                    'too short to remember'))
        return due

    def close(self, now_ns: int) -> Tuple[Dict[str, List[FrameResult]], bool]:
        """
        Retire everyone (their builds are remembered) and save the state file.

        Returns everyone's frames still due, and whether a state file was written.
        """
        due = {person_id: self.retire(person_id, now_ns) for person_id in list(self.people)}
        return due, self.save_state()

    def reset(self) -> None:
        """Forget every person's lengths and the memory of retired people (~/reset)."""
        for person in self.people.values():
            person.pipeline.reset()
            person.matcher = None
        self.memory = PeopleMemory(self.memory.capacity)
        self._log('info', "reset: every person's lengths and the memory of retired people "
                          'forgotten')
        self.save_state()

    def on_time_jump_back(self, now_ns: int) -> None:
        """Time went backwards: every pipeline resets its pairing; silence counts from now."""
        for person in self.people.values():
            person.pipeline.on_time_jump_back()
            person.last_heard_ns = now_ns
        self._recent.clear()

    # ----------------------------------------------------------------------------- reports

    @property
    def counters(self) -> Dict[str, int]:
        """People counters, and every pipeline's drops and solved frames summed (retired too)."""
        merged = dict(self._counters)
        merged['people_tracked'] = len(self.people)
        merged['people_remembered'] = len(self.memory)
        totals = dict(self._retired_counters)
        for person in self.people.values():
            _add_totals(totals, person.pipeline.counters)
        for name, count in totals.items():
            merged[name] = merged.get(name, 0) + count
        return merged

    @property
    def camera_source(self) -> str:
        """Where the intrinsics come from: 'camera_info', 'parameters' or 'none'."""
        if self._camera_info is not None:
            return 'camera_info'
        return 'parameters' if self.config.has_fallback_intrinsics() else 'none'

    @property
    def frames_dropped(self) -> int:
        """Total frames and depths dropped, all people, all reasons."""
        return sum(count for name, count in self.counters.items() if name.startswith('dropped_'))

    def save_state(self) -> bool:
        """Save the memory, with the people tracked now as if retired now; warn on failure."""
        if not self.state_path:
            return False
        people = self.memory.to_list()
        capacity = self.memory.capacity
        for person in self.people.values():
            if person.frames_known >= MIN_FRAMES_TO_REMEMBER and capacity > 0:
                people.append(_retired(person, person.last_heard_ns).to_dict())
        state = {'format': PEOPLE_FORMAT, 'version': PEOPLE_VERSION,
                 'people': people[-capacity:] if capacity > 0 else []}
        try:
            save_state(self.state_path, self.skeleton, self.config.method, state)
        except StateFileError as error:
            self._warn_once('save', f'{error}; running on without saving')
            return False
        return True

    # ----------------------------------------------------------------------------- internals

    def _person(self, person_id: str, now_ns: Optional[int]) -> Optional[Person]:
        """Return the person of an id, starting a track for a new one; None for a bad id."""
        now = int(now_ns or 0)
        person = self.people.get(person_id)
        if person is not None:
            person.last_heard_ns = now
            return person
        if not isinstance(person_id, str) or not PERSON_ID.match(person_id):
            self._counters['dropped_bad_person_id'] += 1
            self._warn_once('bad_id', f'input for person id {person_id!r} dropped: an id is '
                                      'letters, digits and underscores')
            return None
        person = Person(person_id, self._new_pipeline(person_id), now, None, 'new')
        self.people[person_id] = person
        self._counters['people_started'] += 1
        self._log('info', f'person {person_id!r} started ({len(self.people)} tracked)')
        returning = self.memory.take(person_id)
        if returning is not None:
            self._warm_start(person, returning, 'returned')
            self._counters['people_returned'] += 1
        elif self.memory.capacity > 0:  # who retires later is a candidate too (an id switch)
            person.matcher = BuildMatcher(self.memory,
                                          symmetric_parts=self.skeleton.symmetric_parts)
        return person

    def _new_pipeline(self, person_id: str) -> Pipeline:
        def log(level: str, message: str) -> None:  # a person's news is debug, its trouble not
            self._log('debug' if level == 'info' else level, f'person {person_id!r}: {message}')
        pipeline = Pipeline(self._person_config, log=log, skeleton=self.skeleton)
        if self.whole_sequence:
            pipeline.record_sequence()
        if self._camera_info is not None:
            pipeline.on_camera_info(self._camera_info)
        if self._depth_camera_info is not None:
            pipeline.on_depth_camera_info(self._depth_camera_info)
        return pipeline

    def _recognise(self, person: Person, results: List[FrameResult]) -> List[FrameResult]:
        """After frames were solved, let a new track's matcher look; pass ``results`` on."""
        if results and person.matcher is not None:
            self._match(person)
        return results

    def _match(self, person: Person) -> None:
        """Let a new track's matcher look at its lengths; warm-start from a match."""
        solver = person.pipeline.solver
        match = person.matcher.observe(measured_of(solver), uncertainty_of(solver),
                                       person.frames_solved)
        if match is not None and self.memory.take(match.person_id) is not None:
            self._warm_start(person, match, f'recognised as {match.person_id!r}')
            self._counters['people_recognised'] += 1
        if person.matcher.decided:
            person.matcher = None

    def _warm_start(self, person: Person, returning: RetiredPerson, how: str) -> None:
        """
        Give a track the remembered evidence of ``returning``, added to its own.

        Robust states merge (``merge_robust_states``: the length evidence of both tracks,
        the new track's tracking kept); anything else is taken as it is, tracking afresh.
        """
        pipeline = person.pipeline
        try:
            try:
                merged = merge_robust_states(returning.solver_state,
                                             pipeline.solver.to_state(),
                                             self.skeleton.symmetric_parts)
            except ValueError:
                pipeline.warm_start(returning.solver_state)
            else:
                pipeline.warm_start(merged, keep_tracking=True)
        except StateFileError as error:
            self._log('warn', f'person {person.person_id!r}: the remembered lengths of '
                              f'{returning.person_id!r} do not fit ({error}); starting afresh')
            return
        person.origin = how
        person.frames_before = returning.frames
        self._log('info', f'person {person.person_id!r} {how}: lengths of '
                          f'{returning.frames} frames taken back')

    def _remember(self, person: Person, now_ns: int) -> bool:
        if person.frames_known < MIN_FRAMES_TO_REMEMBER or self.memory.capacity == 0:
            return False
        self.memory.add(_retired(person, now_ns))
        return True

    def _check_identical(self, person_id: str, stamp_ns: int, pixels: Any) -> None:
        """Warn when two ids bring identical keypoints at one stamp (a tracker bug)."""
        try:
            key = (int(stamp_ns), np.asarray(pixels, dtype=float).tobytes())
        except (TypeError, ValueError):
            return
        other = self._recent.get(key)
        if other is not None and other != person_id:
            self._counters['identical_keypoints'] += 1
            pair = tuple(sorted((other, person_id)))
            self._warn_once(('identical',) + pair,
                            f'people {pair[0]!r} and {pair[1]!r} have identical keypoints at '
                            f'{stamp_ns} ns (a tracker bug?): solved independently')
            return
        self._recent[key] = person_id
        if len(self._recent) > IDENTICAL_WINDOW:
            self._recent.popitem(last=False)

    def _warn_once(self, key: Any, message: str) -> None:
        if key in self._warned:
            return
        if len(self._warned) >= WARNED_MAX:
            self._warned.clear()
        self._warned.add(key)
        self._log('warn', message)

    def _load_state(self) -> None:
        def take(loaded: LoadedState) -> None:
            state = loaded.solver_state
            if state.get('format') != PEOPLE_FORMAT or state.get('version') != PEOPLE_VERSION:
                raise StateFileError('it is not a people state (people is on): a single-person '
                                     'state?')

        loaded, self.state_status = load_into(self.state_path, self.skeleton, take,
                                              self._log, 'nobody remembered')
        if loaded is None:
            return
        count = self.memory.from_list(loaded.solver_state.get('people') or [])
        self.state_status = f'{count} people loaded from {self.state_path} ' \
            f'(saved {loaded.saved_at})'
        self._log('info', f'state {self.state_status}')


def _add_totals(totals: Dict[str, int], counters: Dict[str, int]) -> None:
    """Add a pipeline's drops and solved frames (the counts summed over people) to totals."""
    for name, count in counters.items():
        if name.startswith('dropped_') or name == 'frames_solved':
            totals[name] = totals.get(name, 0) + count


def _retired(person: Person, now_ns: int) -> RetiredPerson:
    solver = person.pipeline.solver
    return RetiredPerson(person.person_id, measured_of(solver).copy(),
                         uncertainty_of(solver), person.frames_known, solver.to_state(),
                         int(now_ns))
