"""
The one code path of the node and the replay: stamped inputs in, solved frames out.

``Pipeline`` owns the skeleton, the camera model, the stamp pairing, the solver and the state
file. The node and the replay only translate messages into the plain numbers of ``on_*`` and the
returned ``FrameResult`` back into messages, so the same inputs in the same order give the same
outputs. Bad input never raises out of ``on_*``: it is logged (the 1st, 10th, 100th, ... time;
a time anomaly, ``LOGGED_ONCE``, the first time only) and counted in ``counters``.

The frame's known point comes from ``reference_depth_source`` (``reference_depth.py`` holds
the choices, ``depth_source.py`` the numbers): ``topic`` pairs ``on_depth`` values with the
keypoints by stamp; ``depth_image`` pairs ``on_depth_image`` images the same way and reads
the depth joints' windows from them (scaled through ``on_depth_camera_info`` when the sizes
differ); ``constant`` and ``ground_plane`` solve each keypoints frame as it arrives. Only the
reference depth differs: the solver, its state and the results are the same for every
source, and each result carries the depth it was solved with
(``FrameResult.reference_depth``).
"""

from dataclasses import dataclass, field
from itertools import chain
import math
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple
import warnings

from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.depth_source import DepthImage, map_pixels
from jointed_motion_ros.errors import CameraError, FrameError, JointedMotionError
from jointed_motion_ros.errors import StateFileError
from jointed_motion_ros.lagged import HISTORY, LaggedSides
from jointed_motion_ros.offline import measured_of, noise_of, SequenceRecorder
from jointed_motion_ros.pairing import Pair, StampPairer
from jointed_motion_ros.reference_depth import DepthContext, k_of, ReferenceDepth
from jointed_motion_ros.skeleton import load_skeleton, Skeleton
from jointed_motion_ros.solvers import make_solver
from jointed_motion_ros.solvers.base import FrameObservation, FrameSolution, uncertainty_of
from jointed_motion_ros.solvers.depth_evidence import joint_radii
from jointed_motion_ros.solvers.pose_prior import load_prior
from jointed_motion_ros.state import load_into, LoadedState, save_state
import numpy as np

Log = Callable[[str, str], None]
"""``log(level, message)`` with level one of 'debug', 'info', 'warn', 'error'."""


@dataclass
class PipelineConfig:
    """Everything the pipeline needs, as plain values (built from the ROS parameters)."""

    skeleton: str = 'h36m17'
    reference_joint: str = ''
    method: str = 'robust'
    state_file: Optional[str] = None
    """Path of the state file; None or '' turns persistence off."""
    sync_tolerance: float = 0.005
    confidence_threshold: float = 0.0
    projection: str = 'perspective'
    keypoints_rectified: bool = False
    fx: float = math.nan
    fy: float = math.nan
    cx: float = math.nan
    cy: float = math.nan
    max_pending: int = 100
    time_jump_threshold: float = 1.0
    max_future_stamp: float = 5.0
    """Seconds an input stamp may run ahead of ``now_ns`` before it is dropped; 0 = no check."""
    """Seconds a stamp may go back before it counts as time jumping back (a looped bag)."""
    solver_options: Dict[str, object] = field(default_factory=dict)
    reference_depth_source: str = 'topic'
    """'topic', 'depth_image', 'constant' or 'ground_plane' (see depth_source.py)."""
    reference_depth: float = 0.0
    """The fixed depth (m) of the 'constant' source."""
    depth_image_window: int = 5
    depth_image_min_valid: float = 0.3
    depth_image_offset: float = 0.1
    depth_image_joints: str = 'auto'
    depth_image_joint_evidence: bool = True
    """Every present joint's depth sample goes to the solver (FrameObservation.joint_depths)."""
    ground_camera_height: float = 0.0
    ground_camera_pitch: float = 0.0
    ground_contact_joint: str = ''
    ground_contact_height: float = 0.08
    ground_use_lengths: bool = False
    """Climb from the contact joint with the learned lower bounds (else: parts side-on)."""

    def uses_joint_evidence(self) -> bool:
        """Tell whether every seen joint's depth-image sample goes to the solver."""
        return self.reference_depth_source == 'depth_image' and self.depth_image_joint_evidence

    def has_fallback_intrinsics(self) -> bool:
        """Tell whether all of fx, fy, cx, cy are set (finite)."""
        return all(math.isfinite(value) for value in (self.fx, self.fy, self.cx, self.cy))


@dataclass
class FrameResult:
    """One solved frame, ready to become messages."""

    stamp_ns: int
    frame_id: str
    joints: np.ndarray
    """(J, 3) joint positions in the optical frame (m), NaN where unplaced."""
    orientations: np.ndarray
    """(J, 4) quaternions (x, y, z, w) taking +x onto the direction of the part ending there."""
    lengths: np.ndarray
    lower_bounds: np.ndarray
    uncertainty: np.ndarray
    placed: np.ndarray
    reference_depth: float = math.nan
    """The reference joint's depth (m) this frame was solved with, from whichever source."""


@dataclass
class _Keypoints:
    frame_id: str
    pixels: np.ndarray
    confidences: np.ndarray


STAMP_MIN_NS = -(2 ** 31) * 1_000_000_000
STAMP_MAX_NS = (2 ** 31 - 1) * 1_000_000_000 + 999_999_999
"""The stamps a builtin_interfaces/Time (int32 sec, nanosec < 1e9) holds; others are dropped."""

DEPTH_IMAGE_MAX_PENDING = 10
"""Depth images (and keypoint frames) waiting for their partner at most, to bound memory."""

_ZERO_ROW = (0.0, 0.0, 0.0)  # a ray origin of the perspective camera

NO_REFERENCE_DEPTH = frozenset({'reference_missing', 'reference_outside_depth_image',
                                'depth_window_invalid'})
"""Reasons a depth image gives no reference depth while other joints may have theirs."""

LOGGED_ONCE = frozenset({'repeated_stamp', 'out_of_order', 'future_stamp', 'bad_keypoints_stamp',
                         'bad_depth_stamp'})
"""Drops of time anomalies, logged at the first only; other drops at the 1st, 10th, 100th..."""


class Pipeline:
    """Keypoints, depths and camera info in; solved frames out; state file kept."""

    def __init__(self, config: PipelineConfig, log: Optional[Log] = None,
                 skeleton: Optional[Skeleton] = None) -> None:
        """
        Build skeleton, solver and camera from ``config`` and load the state file.

        ``skeleton``: the model ``config`` names, already loaded (many pipelines of one
        model: a YAML parse costs more than the rest of the set-up). Raises SkeletonError,
        ParameterError or CameraError for a configuration that cannot work; everything that
        happens later is logged and counted instead.
        """
        self.config = config
        self._log = log or (lambda level, message: None)
        self.skeleton: Skeleton = skeleton if skeleton is not None else \
            load_skeleton(config.skeleton, config.reference_joint or None)
        options = dict(config.solver_options)
        lag = int(options.pop('lag', 0))
        history = int(options.pop('side_window', HISTORY))
        self.solver = make_solver(config.method, self.skeleton, **options)
        self._lagged = self._side_window(options, lag, history)
        self._flushed: List[FrameResult] = []
        self._orientations = _Orientations(self.skeleton)
        self._all_present = np.ones(self.skeleton.num_joints, dtype=bool)
        self._all_present.flags.writeable = False
        self.camera: Optional[CameraModel] = None
        self.camera_source = 'none'
        if config.has_fallback_intrinsics():
            self.camera = CameraModel.from_intrinsics(config.fx, config.fy, config.cx,
                                                      config.cy, projection=config.projection)
            self.camera_source = 'parameters'
        self.reference_depth = ReferenceDepth(config, self.skeleton, self._warn_once)
        self.depth_source = self.reference_depth.source
        self.depth_image_joints = self.reference_depth.depth_image_joints
        pending = config.max_pending if self.depth_source != 'depth_image' else \
            min(config.max_pending, DEPTH_IMAGE_MAX_PENDING)
        self._pairer: StampPairer[_Keypoints] = StampPairer(
            int(round(config.sync_tolerance * 1e9)), pending)
        self._counters: Dict[str, int] = {'keypoints_received': 0, 'depths_received': 0,
                                          'camera_infos_received': 0, 'frames_solved': 0,
                                          'time_jumps_back': 0}
        if self.depth_source == 'depth_image':
            self._counters.update(depth_images_received=0, depth_camera_infos_received=0)
        self._depth_camera_info: Optional[CameraInfoData] = None
        self._last_joints: Optional[np.ndarray] = None
        self._warned: set = set()
        self._newest_ns: Dict[str, Optional[int]] = {'keypoints': None, 'depth': None}
        self._last_solved_ns: Optional[int] = None
        self._camera_info: Optional[CameraInfoData] = None
        self._jump_ns = int(round(config.time_jump_threshold * 1e9))
        self._future_ns = int(round(config.max_future_stamp * 1e9))
        self._held: Optional[Tuple[str, int, Callable[[], List[FrameResult]]]] = None
        self._recorder: Optional[SequenceRecorder] = None
        self._depth_only_results: List[FrameResult] = []
        self.state_path: Optional[Path] = Path(config.state_file) if config.state_file else None
        self._state_error = ''
        self._good_state: Optional[dict] = None
        self.state_status = 'persistence off'
        if self.state_path is not None:
            self._load_state()

    # ----------------------------------------------------------------------------- inputs

    def on_camera_info(self, info: CameraInfoData) -> None:
        """Use new intrinsics from now on; unusable ones are refused and the old ones kept."""
        self._counters['camera_infos_received'] += 1
        if info is self._camera_info or info == self._camera_info:
            return
        try:
            camera = CameraModel.from_camera_info(
                info, projection=self.config.projection,
                keypoints_rectified=self.config.keypoints_rectified)
        except CameraError as error:
            self._drop('bad_camera_info', f'camera_info refused: {error}')
            return
        camera.prepare()  # a lens's inverse table now, not on the first keypoints' path
        first = self._camera_info is None
        self._camera_info = info
        self.camera = camera
        self.camera_source = 'camera_info'
        if first:
            self._log('info', f'camera_info received ({info.width}x{info.height}, '
                              f'{info.distortion_model or "no distortion"})')

    def on_keypoints(self, stamp_ns: int, frame_id: str, pixels: np.ndarray,
                     confidences: np.ndarray, now_ns: Optional[int] = None) -> List[FrameResult]:
        """
        Offer one frame of 2D joints; return the frames solved by it (zero or one).

        ``now_ns`` (the node clock, the bag time in the replay; None or 0 = unknown) lets a
        stamp far in the future be dropped instead of solved.
        """
        self._counters['keypoints_received'] += 1
        pixels = np.asarray(pixels, dtype=float)
        confidences = np.asarray(confidences, dtype=float)
        joints = self.skeleton.num_joints
        if pixels.shape != (joints, 2) or confidences.shape != (joints,):
            self._drop('wrong_joint_count',
                       f'keypoints with {len(pixels)} poses dropped: skeleton '
                       f'{self.skeleton.name!r} has {joints} joints')
            return []
        stamp_ns = int(stamp_ns)
        payload = _Keypoints(frame_id, pixels, confidences)

        def process() -> List[FrameResult]:
            if not self._after_last_solved(stamp_ns):
                return []
            if self.depth_source in ('constant', 'ground_plane'):
                return self._emit(self._solve_frame(stamp_ns, payload, None))
            return self._solve_pairs(self._pairer.add_keypoints(stamp_ns, payload))
        return self._gate('keypoints', stamp_ns, now_ns, process)

    def on_depth(self, stamp_ns: int, depth: float,
                 now_ns: Optional[int] = None) -> List[FrameResult]:
        """Offer the reference joint's depth (m); return the frames solved by it."""
        self._counters['depths_received'] += 1
        if self.depth_source != 'topic':
            self._warn_once('unused_depth', f'reference depth ignored: reference_depth_source '
                                            f'is {self.depth_source!r}')
            return []
        depth = float(depth)
        if not (math.isfinite(depth) and depth > 0.0):
            self._drop('bad_depth', f'reference depth {depth!r} dropped: it must be a finite '
                                    'number of metres > 0')
            return []
        stamp_ns = int(stamp_ns)
        return self._gate('depth', stamp_ns, now_ns,
                          lambda: self._solve_pairs(self._pairer.add_depth(stamp_ns, depth)))

    def on_depth_image(self, stamp_ns: int, frame_id: str, encoding: str, is_bigendian: bool,
                       step: int, width: int, height: int, data: Any,
                       now_ns: Optional[int] = None) -> List[FrameResult]:
        """
        Offer a depth image (sensor_msgs/Image fields, registered to the keypoints' camera).

        Only used with reference_depth_source 'depth_image'; a wrong encoding or layout is
        dropped and counted. Returns the frames solved by it.
        """
        self._counters['depth_images_received'] = \
            self._counters.get('depth_images_received', 0) + 1
        if self.depth_source != 'depth_image':
            self._warn_once('unused_depth_image', 'depth image ignored: reference_depth_source '
                                                  f'is {self.depth_source!r}')
            return []
        try:
            image = DepthImage.from_fields(encoding, is_bigendian, step, width, height, data,
                                           int(stamp_ns), frame_id)
        except FrameError as error:
            self._drop(error.reason, f'depth image dropped: {error}')
            return []
        stamp_ns = int(stamp_ns)
        return self._gate('depth', stamp_ns, now_ns,
                          lambda: self._solve_pairs(self._pairer.add_depth(stamp_ns, image)))

    def on_depth_camera_info(self, info: CameraInfoData) -> None:
        """Keep the depth image's CameraInfo, to scale keypoint pixels into its resolution."""
        self._counters['depth_camera_infos_received'] = \
            self._counters.get('depth_camera_infos_received', 0) + 1
        try:
            map_pixels(np.zeros((1, 2)), k_of(info), k_of(info))
            if not (info.width > 0 and info.height > 0):
                raise ValueError('no size')
        except (ValueError, np.linalg.LinAlgError):
            self._drop('bad_camera_info', 'depth_camera_info refused: it needs a size and an '
                                          'invertible K')
            return
        if self._depth_camera_info is None:
            self._log('info', f'depth_camera_info received ({info.width}x{info.height})')
        self._depth_camera_info = info

    def _side_window(self, options: Dict[str, object], lag: int,
                     history: int) -> Optional[LaggedSides]:
        """
        Return the window that decides each published frame's sides (``lagged``), or None.

        ``robust.lag`` > 0 always has one. With lag 0, ``robust.side_window`` > 0 re-chooses
        the limbs' sides over the frames before only with a pose prior (without one the motion
        cost alone did worse than the tracker: training clips 98 -> 155 mm at 0 px) and not
        where depth-image samples place the joints.
        """
        config = self.config
        if config.method != 'robust':
            return None
        prior = load_prior(self.skeleton) if options.get('pose_prior', True) else None
        if lag == 0 and (history == 0 or prior is None or config.uses_joint_evidence()):
            return None
        return LaggedSides(self.skeleton, lag, prior, config.projection == 'orthographic',
                           self.solver.max_gap, self.solver.motion_accel,
                           self.solver.offset_accel, bool(options.get('depth_prior', True)),
                           history)

    @property
    def publishing(self) -> str:
        """Say when each frame is published and how its sides are chosen (a start log line)."""
        lagged = self._lagged
        if self._recorder is not None:
            return 'all published again at the end, their sides chosen over the whole sequence'
        if lagged is None:
            return "each published on arrival, with the tracker's sides"
        if lagged.lag > 0:
            return f'each published {lagged.lag} frames late (its stamp kept), its sides ' \
                'chosen with those frames (robust.lag)'
        return "each published on arrival, its limbs' sides chosen again over it and the " \
            f'{lagged.history} frames before (robust.side_window; 0 = off, about half the cost)'

    # ----------------------------------------------------------------------------- control

    @property
    def whole_sequence(self) -> bool:
        """Tell whether this pipeline records its frames for ``sequence_results``."""
        return self._recorder is not None

    def record_sequence(self) -> bool:
        """
        Record every solved frame for ``sequence_results`` (the replay's whole-bag mode).

        Returns False (and records nothing) for ``method: seed``, which stays as published.
        """
        if self.config.method != 'robust':
            return False
        options = self.config.solver_options
        pose_prior = bool(options.get('pose_prior', True))
        # The whole bag smooths every track at its own likeliest acceleration itself
        # (offline.likeliest_accel); the live bank in its causal pass only moved the lengths
        # it learns, a little for the worse (training clips 26.0 -> 26.2 mm at 0 px). It
        # weighs its own offsets by the prior; the causal pass's published depths (the start
        # joints of its reach raise) only moved its lengths (5.34 -> 5.39 % at 5 px).
        self.solver.use_accel_bank(False)
        self.solver.use_depth_prior(False)
        self._lagged = None  # nothing live is published: the whole bag decides every frame
        self._recorder = SequenceRecorder(self.skeleton, pose_prior, self.solver.motion_accel,
                                          self.solver.offset_accel,
                                          bool(options.get('depth_prior', True)))
        return True

    def sequence_results(self) -> List[FrameResult]:
        """Return every recorded frame re-solved with all frames known (see ``offline``)."""
        if self._recorder is None:
            return []
        results = self._recorder.results(measured_of(self.solver), noise_of(self.solver),
                                         self._orientations)
        if self._depth_only_results:  # frames without the reference joint, in stamp order
            results = sorted(results + self._depth_only_results, key=lambda r: r.stamp_ns)
        return results

    def flush(self) -> List[FrameResult]:
        """End the stream: return the frames a lag still holds (a retired person's last)."""
        self._break_stream()
        out, self._flushed = self._flushed, []
        return out

    def warm_start(self, solver_state: dict, keep_tracking: bool = False) -> None:
        """
        Take learned lengths (``solver.to_state()`` data) as this pipeline's from now on.

        Temporal tracking starts afresh (the state is another track's), unless
        ``keep_tracking`` (a state whose tracks are this pipeline's own, merged). Raises
        StateFileError if the data do not fit; the solver is then reset.
        """
        try:
            self.solver.from_state(solver_state)
        except StateFileError:
            self.solver.reset()
            raise
        if not keep_tracking:
            self.solver.reset_tracking()
        self._good_state = solver_state

    def reset(self) -> None:
        """Forget all learned lengths and bounds (the ~/reset service) and save that."""
        self._break_stream()
        self.solver.reset()
        self._last_joints = None
        self._log('info', 'reset: all part lengths and lower bounds forgotten')
        self.save_state()

    def on_time_jump_back(self) -> None:
        """Time went backwards (a looped bag): clear pairing and temporal tracking."""
        self._counters['time_jumps_back'] += 1
        self._log('warn', 'time jumped back: pairing buffers and reflection tracking reset, '
                          'learned lengths kept')
        self._break_stream()
        self._pairer.reset()
        self.solver.reset_tracking()
        self._newest_ns = {'keypoints': None, 'depth': None}
        self._last_solved_ns = None
        self._last_joints = None

    @property
    def counters(self) -> Dict[str, int]:
        """Return the counts of inputs, solved frames and drops (``dropped_<reason>``)."""
        merged = dict(self._counters)
        for name, count in self._pairer.counters.items():
            merged['dropped_' + name] = count
        merged.update(getattr(self.solver, 'counters', None) or {})  # robust: label swaps
        return merged

    @property
    def frames_dropped(self) -> int:
        """Total frames and depths dropped, all reasons."""
        return sum(count for name, count in self.counters.items() if name.startswith('dropped_'))

    def save_state(self) -> bool:
        """Save the solver state if persistence is on; on failure warn once and go on."""
        state = self.solver.to_state()
        self._good_state = state
        if self.state_path is None:
            return False
        try:
            save_state(self.state_path, self.skeleton, self.solver.method, state)
        except StateFileError as error:
            if str(error) != self._state_error:
                self._log('warn', f'{error}; running on without saving')
            self._state_error = str(error)
            return False
        if self._state_error:
            self._log('info', f'state saved to {self.state_path} again')
        self._state_error = ''
        return True

    def close(self) -> None:
        """Count a message still held for a time check as dropped; save the state."""
        if self._held is not None:
            self._held = None
            self._drop('stale_stamp', 'a last message far behind its stream was dropped')
        self.save_state()

    # ----------------------------------------------------------------------------- internals

    def _load_state(self) -> None:
        def take(loaded: LoadedState) -> None:
            try:
                self.solver.from_state(loaded.solver_state)
            except StateFileError as error:
                self.solver.reset()
                raise StateFileError(f'its solver state does not fit: {error}') from None

        loaded, self.state_status = load_into(self.state_path, self.skeleton, take,
                                              self._log, 'nothing learned')
        if loaded is None:
            return
        self._good_state = loaded.solver_state
        self.state_status = f'loaded from {self.state_path} (saved {loaded.saved_at})'
        note = '' if loaded.method == self.solver.method else \
            f' (written by method {loaded.method!r}: bounds and lengths carried over)'
        self._log('info', f'state {self.state_status}{note}')

    def _restore_good_state(self) -> None:
        """Go back to the last state known good (the last save or load), else to nothing."""
        try:
            if self._good_state is None:
                self.solver.reset()
            else:
                self.solver.from_state(self._good_state)
        except StateFileError:
            self.solver.reset()

    def _gate(self, stream: str, stamp_ns: int, now_ns: Optional[int],
              process: Callable[[], List[FrameResult]]) -> List[FrameResult]:
        """
        Watch one input stream's stamps, then ``process`` the message (or hold or drop it).

        A stamp more than ``max_future_stamp`` ahead of ``now_ns`` is dropped (a broken
        clock). A stamp more than ``time_jump_threshold`` behind its stream's newest is held
        until the next message tells: if that one went back too, time really jumped back (a
        looped bag): pairing and tracking reset and both are solved; if not, the held message
        was a lone stale one and goes on to be dropped (and counted) by pairing.
        """
        if not STAMP_MIN_NS <= stamp_ns <= STAMP_MAX_NS:
            self._drop(f'bad_{stream}_stamp',
                       f'{stream} stamped {stamp_ns} ns dropped: outside what a '
                       'builtin_interfaces/Time can hold, so no output could carry it '
                       '(nanosec >= 1e9?)')
            return []
        if now_ns and self._future_ns and stamp_ns > now_ns + self._future_ns:
            self._drop('future_stamp', f'{stream} stamped {(stamp_ns - now_ns) / 1e9:.3f} s '
                                       'ahead of the clock dropped (check the clocks, or set '
                                       'max_future_stamp: 0)')
            return []
        newest = self._newest_ns[stream]
        stale = newest is not None and stamp_ns < newest - self._jump_ns
        results: List[FrameResult] = []
        if self._held is not None:
            held_stream, held_stamp_ns, held_process = self._held
            self._held = None
            if stale:
                self.on_time_jump_back()  # two messages back in a row: a real jump
            results += held_process()
            self._note_stamp(held_stream, held_stamp_ns)
        elif stale:
            self._held = (stream, stamp_ns, process)
            return []
        self._note_stamp(stream, stamp_ns)
        return results + process() if results else process()

    def _note_stamp(self, stream: str, stamp_ns: int) -> None:
        newest = self._newest_ns[stream]  # None again after a jump back
        self._newest_ns[stream] = stamp_ns if newest is None else max(newest, stamp_ns)

    def _after_last_solved(self, stamp_ns: int) -> bool:
        """Tell whether a frame is newer than the last solved one; drop and count it if not."""
        if self._last_solved_ns is None or stamp_ns > self._last_solved_ns:
            return True
        reason = 'repeated_stamp' if stamp_ns == self._last_solved_ns else 'out_of_order'
        self._drop(reason, f'frame at {stamp_ns} ns dropped: not after the last solved frame '
                           f'at {self._last_solved_ns} ns')
        return False

    def _drop(self, reason: str, message: str) -> None:
        key = 'dropped_' + reason
        count = self._counters.get(key, 0) + 1
        self._counters[key] = count
        if reason in LOGGED_ONCE:
            if count == 1:
                self._log('warn', f'{message} [{reason}: logged once; later ones are only '
                                  f'counted, as {key}]')
        elif _is_power_of_ten(count):
            self._log('warn', f'{message} [{reason}: {count} so far]')

    def _solve_pairs(self, pairs: List[Pair]) -> List[FrameResult]:
        results = []
        for pair in pairs:
            results += self._emit(self._solve_frame(pair.keypoints_stamp_ns, pair.keypoints,
                                                    pair.depth))
        return results

    def _emit(self, result: Optional[FrameResult]) -> List[FrameResult]:
        """Return what is due for publishing: the frame itself, or with a lag an older one."""
        out, self._flushed = self._flushed, []
        if result is None:
            return out
        if self._lagged is None:
            return out + [result]
        return out + self._lagged.add(result, self.solver.lengths, noise_of(self.solver),
                                      self._orientations,
                                      getattr(self.solver, 'accel_factors', None))

    def _break_stream(self) -> None:
        """Mark a break in the stream (time jumped back, reset): held frames are due now."""
        if self._recorder is not None:
            self._recorder.cut()
        if self._lagged is not None:
            self._flushed += self._lagged.flush(self.solver.lengths, noise_of(self.solver),
                                                self._orientations)

    def _solve_frame(self, stamp_ns: int, keypoints: _Keypoints,
                     depth_input: Any) -> Optional[FrameResult]:
        """Solve one frame; ``depth_input`` is the paired depth (float or DepthImage)."""
        if not self._after_last_solved(stamp_ns):
            return None
        if self.camera is None:
            self._drop('no_camera', 'frame dropped: no camera_info received and no fallback '
                                    'fx, fy, cx, cy parameters set')
            return None
        all_present = self._all_seen(keypoints)
        present = self._all_present if all_present else self._present(keypoints)
        if not present[self.skeleton.reference]:
            return self._depth_only(stamp_ns, keypoints, present, depth_input)
        try:
            samples = None
            if self.depth_source in ('topic', 'constant'):  # the depth needs no context
                depth = self.reference_depth.depth(keypoints.pixels, keypoints.frame_id,
                                                   present, depth_input, None)
            else:
                context = self._depth_context()
                depth = self.reference_depth.depth(keypoints.pixels, keypoints.frame_id,
                                                   present, depth_input, context)
                if self.config.uses_joint_evidence():
                    samples = self.reference_depth.joint_depths(keypoints.pixels, present,
                                                                depth_input, context)
            observation = self._observe(keypoints, depth, stamp_ns, present, all_present,
                                        samples)
        except FrameError as error:
            if error.reason in NO_REFERENCE_DEPTH:  # the seen joints may still be placed
                return self._depth_only(stamp_ns, keypoints, present, depth_input, error)
            self._drop(error.reason, f'frame dropped: {error}')
            return None
        except CameraError as error:
            self._drop('bad_keypoints', f'frame dropped: {error}')
            return None
        if observation is None:
            self._drop_reference_missing()
            return None
        try:
            solution = self.solver.solve(observation)
        except (JointedMotionError, ArithmeticError, ValueError) as error:
            self._drop('solver_error', f'frame dropped: solver failed: {error}')
            self._restore_good_state()
            return None
        if not _state_is_sane(solution):
            self._drop('solver_error', 'frame dropped: the solver produced a non-finite or '
                                       'negative length; state restored')
            self._restore_good_state()
            return None
        self._last_solved_ns = stamp_ns
        joints = solution.joints
        self._last_joints = joints.copy()
        self._counters['frames_solved'] += 1
        result = FrameResult(stamp_ns, keypoints.frame_id, joints,
                             self._orientations(joints), solution.lengths,
                             solution.lower_bounds, solution.uncertainty, solution.placed, depth)
        if self._recorder is not None:
            self._recorder.add(observation, result)
        return result

    def _depth_only(self, stamp_ns: int, keypoints: _Keypoints, present: np.ndarray,
                    depth_input: Any, error: Optional[FrameError] = None
                    ) -> Optional[FrameResult]:
        """
        Place the seen joints of a frame without a reference depth from a depth image.

        The reference joint is missing, or the image has no depth for it (off the image, all
        holes). With ``depth_image`` joint evidence (perspective, no lag) every present joint
        with a depth sample goes to its ray at the sample plus the joint's radius; the solver
        and its state are left alone (nothing is learned from such a frame). Else the frame is
        dropped (``error``'s reason, or ``reference_missing``).
        """
        def drop() -> None:
            if error is None:
                self._drop_reference_missing()
            else:
                self._drop(error.reason, f'frame dropped: {error}')
        if not (self.config.uses_joint_evidence() and self._lagged is None
                and self.camera.projection == 'perspective'):
            drop()
            return None
        context = self._depth_context()
        try:
            samples = self.reference_depth.joint_depths(keypoints.pixels, present,
                                                        depth_input, context)
            _, directions = self.camera.rays(np.where(present[:, None], keypoints.pixels,
                                                      np.nan), 1.0)
        except (FrameError, CameraError):
            samples = np.full(len(present), np.nan)
        if not np.any(np.isfinite(samples)):
            drop()
            return None
        radii, _ = joint_radii(self.skeleton.joint_names)
        joints = directions * (samples + radii)[:, None]  # NaN where no sample
        self._last_solved_ns = stamp_ns
        self._counters['frames_depth_only'] = self._counters.get('frames_depth_only', 0) + 1
        solver = self.solver
        ends = np.isfinite(joints[self.skeleton.part_end, 0])
        result = FrameResult(stamp_ns, keypoints.frame_id, joints, self._orientations(joints),
                             solver.lengths.copy(), solver.lower_bounds.copy(),
                             uncertainty_of(solver),
                             ends & np.isfinite(joints[self.skeleton.part_start, 0]))
        if self._recorder is not None:
            self._depth_only_results.append(result)
        return result

    def _depth_context(self) -> DepthContext:
        """Return what a depth source needs of this frame beyond its pixels and depth input."""
        return DepthContext(self.camera, self._camera_info, self._depth_camera_info,
                            self.solver.lower_bounds, self._last_joints)

    def _drop_reference_missing(self) -> None:
        self._drop('reference_missing',
                   f'frame dropped: reference joint '
                   f'{self.skeleton.joint_names[self.skeleton.reference]!r} is missing')

    def _all_seen(self, keypoints: _Keypoints) -> bool:
        """Tell whether every joint is present (``_present`` all True), in plain floats."""
        confidences = keypoints.confidences.tolist()
        # a finite sum has no NaN or infinity in it (Python floats never warn on the way);
        # a finite sum overflowing says False here and ``_present`` decides
        return (math.isfinite(sum(keypoints.pixels.ravel().tolist()))
                and math.isfinite(sum(confidences))
                and min(confidences) >= self.config.confidence_threshold)

    def _present(self, keypoints: _Keypoints) -> np.ndarray:
        finite = np.isfinite(keypoints.pixels)
        confidences = keypoints.confidences
        return finite[:, 0] & finite[:, 1] & np.isfinite(confidences) & \
            (confidences >= self.config.confidence_threshold)

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._log('warn', message)

    def _observe(self, keypoints: _Keypoints, depth: float, stamp_ns: int,
                 present: np.ndarray, all_present: bool,
                 joint_depths: Optional[np.ndarray] = None) -> Optional[FrameObservation]:
        """Turn pixels into rays; None if the reference joint's ray is unusable."""
        pixels = keypoints.pixels
        confidences = keypoints.confidences
        if not all_present:
            pixels = np.where(present[:, None], pixels, np.nan)
            confidences = np.where(present, confidences, 0.0)
        listed = confidences.tolist() if all_present else None  # then all finite
        if listed and min(listed) >= 0.0 and max(listed) <= 1.0:
            weights = confidences.copy()  # what clip gives (it keeps a -0.0, too)
        else:
            weights = confidences.clip(0.0, 1.0)
        if all_present:  # the common camera gives plain rows, which the seed solver reads
            directions = self.camera.ray_direction_rows(pixels.tolist())
            if directions is not None:
                origins = [_ZERO_ROW] * len(directions)
                return FrameObservation(None, None, depth, weights, stamp_ns,
                                        rows=(origins, directions), joint_depths=joint_depths)
        # rows with any non-finite number come back all NaN
        origins, directions = self.camera.rays(pixels, depth)
        if math.isnan(directions[self.skeleton.reference, 0]):
            return None
        return FrameObservation(origins, directions, depth, weights, stamp_ns,
                                joint_depths=joint_depths)


def silence_numeric_warnings() -> None:
    """
    Keep numpy's overflow and invalid-value RuntimeWarnings of this package off the console.

    Hostile input (pixels near 1e308, say) overflows intermediate values in the camera
    model and the solvers; the Pipeline drops and counts every frame whose result is not
    finite, so the warnings only repeat what the drop counters say. For the node's and the
    replay's ``main``; library users keep Python's defaults.
    """
    warnings.filterwarnings('ignore', category=RuntimeWarning, module=r'jointed_motion_ros\.')


def part_orientations(skeleton: Skeleton, solution: FrameSolution) -> np.ndarray:
    """Quaternions (x, y, z, w) taking +x onto each joint's incoming part; identity elsewhere."""
    return _Orientations(skeleton)(solution.joints)


class _Orientations:
    """
    ``part_orientations`` for one skeleton, in plain floats (17 rows: numpy calls cost more).

    The same operations in the same order as the numpy form it replaced (norms summed x, y,
    z; the quaternion's 0, -dz, dy, 1 + dx), so the same bits.
    """

    def __init__(self, skeleton: Skeleton) -> None:
        self.parts = tuple(zip(skeleton.part_start.tolist(), skeleton.part_end.tolist()))
        self.joints = skeleton.num_joints
        self.identity = [(0.0, 0.0, 0.0, 1.0)] * skeleton.num_joints

    def __call__(self, joints: np.ndarray) -> np.ndarray:
        sqrt, isfinite = math.sqrt, math.isfinite
        points = np.asarray(joints, dtype=float).tolist()
        rows = list(self.identity)
        for start, end in self.parts:
            sx, sy, sz = points[start]
            ex, ey, ez = points[end]
            vx, vy, vz = ex - sx, ey - sy, ez - sz
            norm = sqrt(vx * vx + vy * vy + vz * vz)
            if not (norm > 0.0 and isfinite(norm)):
                continue  # unplaced or of zero length: identity
            dx, dy, dz = vx / norm, vy / norm, vz / norm
            w = 1.0 + dx
            if w < 1e-12:
                rows[end] = (0.0, 0.0, 1.0, 0.0)  # +x onto -x: half turn about z
                continue
            size = sqrt(dz * dz + dy * dy + w * w)
            rows[end] = (0.0, -dz / size, dy / size, w / size)
        return np.fromiter(chain.from_iterable(rows), float, 4 * self.joints).reshape(-1, 4)


def _state_is_sane(solution: FrameSolution) -> bool:
    """Tell whether the lengths and bounds a solver returned may enter the state."""
    lengths, bounds = solution.lengths, solution.lower_bounds
    if isinstance(lengths, np.ndarray) and isinstance(bounds, np.ndarray):
        values = lengths.tolist() + bounds.tolist()
        if values and isinstance(values[0], float) and math.isfinite(sum(values)):
            return min(values) >= 0.0  # a finite sum: no NaN or infinity anywhere
    values = np.concatenate([lengths, bounds])
    return bool(np.all(np.isfinite(values)) and np.all(values >= 0.0))


def _is_power_of_ten(count: int) -> bool:
    while count % 10 == 0:
        count //= 10
    return count == 1
