"""
The live node ``jointed_motion_node``: ROS messages in and out around one ``Pipeline``.

The node only translates: messages become plain numbers for ``Pipeline.on_*``, the solved
``FrameResult`` s become messages. It owns the ROS side of things: parameters (declared from
the one table in ``parameters.py``), QoS, timers (diagnostics, periodic state save), the
``~/reset`` service, clock jumps and shutdown. No callback lets an exception escape: it is
logged (throttled) and counted.

Inputs by ``reference_depth_source``: ``topic`` subscribes ``reference_depth``
(PointStamped); ``depth_image`` subscribes ``depth_image`` (sensor_msgs/Image, 16UC1 or 32FC1,
registered to the keypoints' camera) and ``depth_camera_info`` (its CameraInfo, needed only when
its resolution differs from ``camera_info``'s); ``constant`` and ``ground_plane`` need no depth
input at all. The depth logic itself is the pipeline's (``depth_source.py``).

Speed: ``keypoints`` and ``reference_depth`` are raw subscriptions, read from their CDR bytes
straight into numpy, and each callback takes what else is already queued on both in the same
executor wake (an rclpy wake costs more than a frame's work); ``joints_3d`` and
``part_lengths`` are published as CDR bytes built from numpy.

QoS (each overridable with ``qos_overrides.<topic>.<publisher|subscription>.<policy>``):
``keypoints``, ``reference_depth`` and ``depth_image`` best effort, keep last 10 (sensor data;
matches reliable and best-effort publishers, and 10 deep so pairing partners are not lost);
``camera_info`` reliable, keep last 1; ``depth_camera_info`` best effort, keep last 1 (depth
drivers publish it either way); every output reliable, keep last 10. When the depth input
arrives at a lower rate than the keypoints (large images lost over best-effort DDS), the
/diagnostics status warns and names the override that makes the subscription reliable.

Start: the pipeline (and with it the solver and its tables) is built before any subscription
exists, so the first frames of a burst do not wait for it; the node then logs that it is ready.
"""

import math
import time
from typing import Any, Callable, Dict, List, Optional, Union

from geometry_msgs.msg import PointStamped, PoseArray
from jointed_motion_ros import conversions, visuals
from jointed_motion_ros.errors import JointedMotionError, ParameterError
from jointed_motion_ros.parameters import (check_values, config_from_values, NODE_NAME,
                                           PARAMETERS, ParameterSpec, specs_by_name,
                                           validate_value)
from jointed_motion_ros.people_node import PeopleShell
from jointed_motion_ros.pipeline import FrameResult, Pipeline, silence_numeric_warnings
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
import rclpy
from rclpy.clock import Clock, ClockType, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle, InvalidParameterTypeException
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import _declare_qos_parameters, InvalidQosOverridesError
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

# (reliability, depth) defaults; a fresh QoSProfile per entity, because rclpy applies the
# qos_overrides parameters to the profile object it is given, in place.
SENSOR_QOS = (ReliabilityPolicy.BEST_EFFORT, 10)
CAMERA_INFO_QOS = (ReliabilityPolicy.RELIABLE, 1)
DEPTH_CAMERA_INFO_QOS = (ReliabilityPolicy.BEST_EFFORT, 1)
OUTPUT_QOS = (ReliabilityPolicy.RELIABLE, 10)
LOG_THROTTLE_S = 5.0
DRAIN_ROUNDS = 50
"""Queued keypoints + depth messages the node takes in one executor wake at most."""
DRAIN_BUDGET_S = 0.05
"""Seconds one executor wake spends draining the raw inputs at most."""
DEPTH_RATE_SHARE = 0.9
"""Depth messages per keypoints message in a diagnostics period below which the node warns."""
DEPTH_RATE_MIN_FRAMES = 5
"""Keypoints messages a diagnostics period needs before the depth rate is judged."""

_ROS_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
              float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def _profile(defaults: tuple) -> QoSProfile:
    reliability, depth = defaults
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability)


def descriptor_for(spec: ParameterSpec) -> ParameterDescriptor:
    """Return the ROS ParameterDescriptor of a table entry."""
    descriptor = ParameterDescriptor(
        name=spec.name, type=_ROS_TYPES[spec.type], description=spec.description,
        additional_constraints=spec.constraints(), read_only=spec.read_only)
    if spec.range is not None and not spec.unset_zero:  # NaN (= unset) would fail a range
        if spec.type is int:
            descriptor.integer_range = [IntegerRange(
                from_value=int(spec.range[0]), to_value=int(spec.range[1]), step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(spec.range[0]), to_value=float(spec.range[1]), step=0.0)]
    return descriptor


def depth_rate_warning(keypoints: int, depths: int, seconds: float, keypoints_topic: str,
                       depth_topic: str) -> Optional[str]:
    """
    Return a warning when fewer depth messages than keypoints arrived in a period, else None.

    ``keypoints`` and ``depths`` are the messages received in the last ``seconds``. The text
    names both rates and the fix for the usual cause, large images lost over best-effort DDS.
    """
    if keypoints < DEPTH_RATE_MIN_FRAMES or depths >= DEPTH_RATE_SHARE * keypoints:
        return None
    return (f'{depth_topic} arrives at {depths / seconds:.1f} Hz, {keypoints_topic} at '
            f'{keypoints / seconds:.1f} Hz: keypoints without their depth are dropped; over '
            'best-effort DDS large depth images lose frames: if its publisher is reliable, '
            f'set qos_overrides.{depth_topic}.subscription.reliability:=reliable')


class JointedMotionNode(Node):
    """Keypoints + reference depth + camera info in; joints, lengths, markers, diagnostics out."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        """
        Declare the parameters, build the pipeline and the ROS interfaces.

        Raises ParameterError, SkeletonError or CameraError (all JointedMotionError) for a
        configuration that cannot work, with the reason. ``kwargs`` go to ``rclpy.node.Node``.
        """
        super().__init__(node_name, **kwargs)
        try:
            self._set_up()
        except BaseException:
            # Not left to the garbage collector: a half-built node keeps its entities, and when
            # it is collected rcl drops the /rosout publisher of its name, which a later node
            # of the same name in this process (a retry, a test) is then logging through.
            self.destroy_node()
            raise

    def _set_up(self) -> None:
        started = time.monotonic()
        self._specs = specs_by_name()
        self._callback_errors = 0
        self._undecodable = 0
        self._closed = False
        self._declared = False  # cross-parameter checks start once every one is declared
        self.add_on_set_parameters_callback(self._on_set_parameters)
        try:
            for spec in PARAMETERS:
                self.declare_parameter(spec.name, spec.default, descriptor_for(spec))
        except (InvalidParameterTypeException, InvalidParameterValueException) as error:
            raise ParameterError(f'parameter refused: {error}') from None
        self._declared = True
        values = self._parameter_values()
        config = config_from_values(values)
        self._types = conversions.rclpy_message_types()
        self._people: Optional[PeopleShell] = None
        self._last_result: Optional[FrameResult] = None
        self._last_frame_id: Optional[str] = None
        self._empty_frame_warned = False
        self._publish_markers = bool(values['publish_markers'])
        self._marker_scale = float(values['marker_scale'])
        # keypoints and reference_depth arrive as CDR bytes (raw subscriptions), read straight
        # into numpy: rclpy would build 17 Pose objects first, costing more than the solve
        self._drained: List[tuple] = []  # (raw subscription, its guarded handler)
        self._guarded_drain = self._guard(self._drain)
        self._keypoints_sub = self._depth_sub = self._depth_camera_info_sub = None
        self._inputs = {'camera_info': 0}
        if values['people']:
            self._people = PeopleShell(self, config, values, SENSOR_QOS, OUTPUT_QOS)
            self.pipeline = None
            skeleton = self._people.people.skeleton
        else:
            self.pipeline = Pipeline(config, log=self._pipeline_log)
            skeleton = self.pipeline.skeleton
            self._joints_pub = self._publisher(self._types.PoseArray, 'joints_3d')
            self._lengths_pub = self._publisher(self._types.Float64MultiArray, 'part_lengths')
        self._part_start = [int(i) for i in skeleton.part_start]
        self._part_end = [int(i) for i in skeleton.part_end]
        self._markers_pub = self._publisher(visuals.MarkerArray, 'skeleton_markers')
        self._diagnostics_pub = self._publisher(visuals.DiagnosticArray, '/diagnostics')

        self._subscribe_inputs(config.reference_depth_source)
        self._reset_srv = self.create_service(Trigger, '~/reset', self._guard(self._on_reset))

        backward_ns = max(1, int(round(config.time_jump_threshold * 1e9)))
        self._jump_ns = backward_ns
        self._last_input_ns: Optional[int] = None
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-backward_ns),
                          on_clock_change=False),
            post_callback=self._guard(self._on_clock_jump))

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._save_timer = None
        self._diagnostics_timer = None
        self._solved_at_save = self._core.counters.get('frames_solved', 0)
        self._rate_window = (time.monotonic(), self._input_counts())
        self._drops_at_diagnostics = 0
        self._restart_timers(values)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self._discovery_timer = None
        if self._people is not None:
            self._people.discover()
            self._discovery_timer = self.create_timer(
                float(values['people_discovery_period']), self._guard(self._people.discover),
                clock=self._steady)
            self._log_people_start(config, values)
        else:
            self._log_start(config)
        self.get_logger().info(f'ready in {time.monotonic() - started:.2f} s (solver '
                               f'{config.method!r} built before subscribing)')

    # ------------------------------------------------------------------------- set-up helpers

    def _subscribe_inputs(self, source: str) -> None:
        """Subscribe keypoints and reference_depth (one person), depth images, camera_info."""
        if self._people is None:  # with people, PeopleShell subscribes each person's topics
            self._inputs['keypoints'] = 0
            self._keypoints_sub = self._subscription(PoseArray, 'keypoints', SENSOR_QOS,
                                                     self._on_keypoints, raw=True)
            if source == 'topic':
                self._inputs['reference_depth'] = 0
                self._depth_sub = self._subscription(PointStamped, 'reference_depth',
                                                     SENSOR_QOS, self._on_depth, raw=True)
        if source == 'depth_image':
            self._inputs.update(depth_image=0, depth_camera_info=0)
            self._depth_sub = self._subscription(Image, 'depth_image', SENSOR_QOS,
                                                 self._on_depth_image)
            self._depth_camera_info_sub = self._subscription(
                CameraInfo, 'depth_camera_info', DEPTH_CAMERA_INFO_QOS,
                self._on_depth_camera_info)
        self._camera_info_sub = self._subscription(CameraInfo, 'camera_info', CAMERA_INFO_QOS,
                                                   self._on_camera_info)

    def _publisher(self, msg_type: Any, topic: str, profile: Optional[QoSProfile] = None):
        """
        Advertise ``topic``: its own QoS overrides, or a ``profile`` already overridden.

        A topic made at run time (``profile`` given: one per person) has no QoS event
        handlers: each is a waitable that every executor wake walks (~30 us each here), and
        a few hundred of them made each wake cost 4-7 times as much.
        """
        try:
            if profile is not None:
                return self.create_publisher(msg_type, topic, profile,
                                             event_callbacks=PublisherEventCallbacks(
                                                 use_default_callbacks=False))
            return self.create_publisher(
                msg_type, topic, _profile(OUTPUT_QOS),
                qos_overriding_options=QoSOverridingOptions.with_default_policies())
        except (InvalidQosOverridesError, RuntimeError, InvalidParameterTypeException) as error:
            raise ParameterError(f'QoS override for {topic} refused: {error}') from None

    def _subscription(self, msg_type: Any, topic: str, qos: Union[tuple, QoSProfile],
                      callback: Callable[[Any], None], raw: bool = False):
        """
        Subscribe with a guarded ``callback``; a ``raw`` one also drains its queue.

        ``qos``: (reliability, depth) defaults that the topic's own ``qos_overrides``
        parameters change, or a QoSProfile already overridden (``_overridden_profile``) for a
        topic made at run time, which gets no QoS event handlers (see ``_publisher``).
        """
        handle = self._guard(callback)
        if isinstance(qos, QoSProfile):
            profile = qos
            options = {'event_callbacks': SubscriptionEventCallbacks(
                use_default_callbacks=False)}
        else:
            profile = _profile(qos)
            options = {'qos_overriding_options': QoSOverridingOptions.with_default_policies()}
        try:
            subscription = self.create_subscription(
                msg_type, topic, self._then_drain(handle) if raw else handle, profile,
                raw=raw, **options)
        except (InvalidQosOverridesError, RuntimeError, InvalidParameterTypeException) as error:
            raise ParameterError(f'QoS override for {topic} refused: {error}') from None
        if raw:
            self._drained.append((subscription, handle))
        return subscription

    def _overridden_profile(self, entity: type, name: str, defaults: tuple) -> QoSProfile:
        """
        Return ``defaults`` as changed by ``qos_overrides.<name>.<publisher|subscription>.*``.

        For topics made at run time (one per person): their QoS parameters are declared once,
        under a name of their own (the people namespace), not once per topic.
        """
        profile = _profile(defaults)
        try:
            _declare_qos_parameters(entity, self, name, profile,
                                    QoSOverridingOptions.with_default_policies())
        except (InvalidQosOverridesError, InvalidParameterTypeException) as error:
            raise ParameterError(f'QoS override for {name} refused: {error}') from None
        return profile

    def _parameter_values(self) -> Dict[str, Any]:
        return {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}

    def _log_start(self, config: Any) -> None:
        skeleton = self.pipeline.skeleton
        log = self.get_logger()
        log.info(f'skeleton {skeleton.name!r}: {skeleton.num_joints} joints, '
                 f'{skeleton.num_parts} parts; reference joint '
                 f'{skeleton.joint_names[skeleton.reference]!r}; method {config.method!r}; '
                 f'projection {config.projection!r}')
        log.info(f'state file: {self.pipeline.state_status}')
        log.info(f'frames: {self.pipeline.publishing}')
        if self.pipeline.camera_source == 'parameters':
            log.info(f'camera: fx={config.fx:g} fy={config.fy:g} cx={config.cx:g} '
                     f'cy={config.cy:g} from parameters until a camera_info arrives on '
                     f'{self._camera_info_sub.topic_name}')
        else:
            log.info(f'camera: waiting for {self._camera_info_sub.topic_name} (no fallback '
                     'fx, fy, cx, cy set)')
        source = config.reference_depth_source
        if self._depth_sub is not None:
            depth = f'pairing {self._keypoints_sub.topic_name} with ' \
                f'{self._depth_sub.topic_name} within {config.sync_tolerance * 1e3:g} ms'
            if self._depth_camera_info_sub is not None:
                joints = ', '.join(skeleton.joint_names[j]
                                   for j in self.pipeline.depth_image_joints)
                depth += f' (median of {config.depth_image_window} px windows at {joints}, ' \
                    f'+{config.depth_image_offset:g} m to the joint centre; other resolutions ' \
                    f'scaled through {self._depth_camera_info_sub.topic_name})'
        elif source == 'constant':
            depth = f'reference depth fixed at {config.reference_depth:g} m'
        else:
            depth = f'reference depth from a floor {config.ground_camera_height:g} m below the ' \
                f'camera, pitch {config.ground_camera_pitch:g} rad, contact joint ' \
                f'{config.ground_contact_joint or "whichever ankle stands"}'
        log.info(f'{depth}; publishing {self._joints_pub.topic_name}, '
                 f'{self._lengths_pub.topic_name}, {self._markers_pub.topic_name}; service '
                 f'{self.get_fully_qualified_name()}/reset')

    def _log_people_start(self, config: Any, values: Dict[str, Any]) -> None:
        people = self._people.people
        skeleton = people.skeleton
        log = self.get_logger()
        log.info(f'people: one track per {self._people.namespace}/<id>/keypoints; skeleton '
                 f'{skeleton.name!r}, method {config.method!r}; reference depth from '
                 + (f'{self._people.namespace}/<id>/reference_depth'
                    if config.reference_depth_source == 'topic'
                    else f'the shared {config.reference_depth_source!r} source'))
        log.info(f'people: retired after {values["person_timeout"]:g} s of silence; the last '
                 f'{values["people_memory"]} retired remembered; state file: '
                 f'{people.state_status}; outputs <id>/joints_3d, <id>/part_lengths; service '
                 f'{self.get_fully_qualified_name()}/reset')
        log.info(f"people: each person's frames: {people.publishing}")

    @property
    def _core(self) -> Any:
        """Return the plain-Python core: the Pipeline, or with people: true the People."""
        return self.pipeline if self._people is None else self._people.people

    def _input_counts(self) -> Dict[str, int]:
        counts = dict(self._inputs)
        if self._people is not None:
            counts.update(self._people.inputs)
        return counts

    def _keypoints_topic(self) -> str:
        if self._people is None:
            return self._keypoints_sub.topic_name
        return f'{self._people.namespace}/<id>/keypoints'

    def _depth_topic(self) -> str:
        if self._depth_sub is not None:
            return self._depth_sub.topic_name
        return f'{self._people.namespace}/<id>/reference_depth'

    def _pipeline_log(self, level: str, message: str) -> None:
        # one call site per severity: rclpy refuses a call site whose severity changes
        logger = self.get_logger()
        if level == 'debug':
            logger.debug(message)
        elif level == 'warn':
            logger.warning(message)
        elif level == 'error':
            logger.error(message)
        else:
            logger.info(message)

    def _guard(self, callback: Callable[..., Any]) -> Callable[..., Any]:
        """Wrap a callback so that no exception escapes it: log (throttled) and count."""
        name = getattr(callback, '__name__', 'callback')

        def guarded(*args: Any) -> Any:
            try:
                return callback(*args)
            except Exception as error:  # noqa: B902 (a callback must never raise)
                self._callback_errors += 1
                self.get_logger().error(
                    f'{name} failed ({type(error).__name__}: {error}); input ignored '
                    f'[{self._callback_errors} callback errors so far]',
                    throttle_duration_sec=LOG_THROTTLE_S)
                if name == '_on_reset' and len(args) == 2:
                    response = args[1]
                    response.success = False
                    response.message = f'reset failed: {error}'
                    return response
                return None
        guarded.__name__ = name
        return guarded

    # ------------------------------------------------------------------------- parameters

    def _on_set_parameters(self, parameters: List[Parameter]) -> SetParametersResult:
        """Refuse invalid values with a reason (called on declaration and on every set)."""
        ours = [p for p in parameters if p.name in self._specs]
        if not ours:
            return SetParametersResult(successful=True)
        try:
            candidate = {}
            for parameter in ours:
                candidate[parameter.name] = validate_value(self._specs[parameter.name],
                                                           parameter.value)
            if self._declared:
                check_values({**self._parameter_values(), **candidate})
        except ParameterError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters: List[Parameter]) -> None:
        """Apply the parameters that may change at runtime."""
        names = {p.name for p in parameters}
        values = self._parameter_values()
        self._publish_markers = bool(values['publish_markers'])
        self._marker_scale = float(values['marker_scale'])
        if names & {'state_save_period', 'diagnostics_period'}:
            self._restart_timers(values)

    def _restart_timers(self, values: Dict[str, Any]) -> None:
        for timer in (self._save_timer, self._diagnostics_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._save_timer = self._diagnostics_timer = None
        if values['state_save_period'] > 0 and self._core.state_path is not None:
            self._save_timer = self.create_timer(
                values['state_save_period'], self._guard(self._periodic_save),
                clock=self._steady)
        if values['diagnostics_period'] > 0:
            self._diagnostics_timer = self.create_timer(
                values['diagnostics_period'], self._guard(self.publish_diagnostics),
                clock=self._steady)

    # ------------------------------------------------------------------------- inputs

    def _read(self, raw: bytes, read_cdr: Callable[[bytes], Any], msg_type: Any,
              read_message: Callable[[Any], Any]) -> Any:
        """
        Read CDR bytes with the fast reader, else with rclpy; None (counted) if neither can.

        The fast reader takes the layout rclpy and rosbags write; anything else (big-endian
        CDR, say) goes through rclpy's deserialisation, and bytes that are no message of the
        type at all are dropped as ``undecodable_messages``.
        """
        try:
            return conversions.read_cdr_or_message(raw, read_cdr, deserialize_message, msg_type,
                                                   read_message)
        except RuntimeError as error:  # rclpy's RMWError: no such message in these bytes
            self._undecodable += 1
            self.get_logger().warning(
                f'undecodable {msg_type.__name__} dropped ({error}) '
                f'[{self._undecodable} undecodable messages so far]',
                throttle_duration_sec=LOG_THROTTLE_S)
            return None

    def _then_drain(self, handle: Callable[[bytes], None]) -> Callable[[bytes], None]:
        """Return a raw-input callback: ``handle`` the message, then :meth:`_drain`."""
        def callback(raw: bytes) -> None:
            handle(raw)
            self._guarded_drain()
        return callback

    def _drain(self) -> None:
        """
        Take what else waits on the raw inputs (keypoints, reference_depth) in this wake.

        Each wake of rclpy's executor costs ~230 us here (its wait set is rebuilt), more than
        a frame's own work, and it hands over one message per subscription; after a stall
        the node would catch up one frame per two wakes. Each message goes through its
        guarded handler, as from the executor. The drain stops after ``DRAIN_ROUNDS`` rounds,
        ``DRAIN_BUDGET_S`` seconds, or as soon as one of the node's timers is due: under a
        flood it cannot keep up with, every ready subscription of a wake drains in turn, and
        without these stops the timers (diagnostics, people discovery and retirement, state
        saving) and services waited for all of them.
        """
        deadline = time.monotonic() + DRAIN_BUDGET_S
        for _ in range(DRAIN_ROUNDS):
            if time.monotonic() > deadline or self._timer_due():
                return
            taken = False
            for subscription, handle in self._drained:
                try:
                    with subscription.handle:
                        message = subscription.handle.take_message(subscription.msg_type, True)
                except InvalidHandle:  # destroyed meanwhile (shutdown)
                    return
                if message is not None:
                    taken = True
                    handle(message[0])
            if not taken:
                return

    def _timer_due(self) -> bool:
        """Return whether one of this node's timers is due (or overdue) to be called."""
        for timer in self.timers:
            remaining_ns = timer.time_until_next_call()
            if remaining_ns is not None and remaining_ns <= 0:
                return True
        return False

    def _on_keypoints(self, raw: bytes) -> None:
        self._inputs['keypoints'] += 1
        keypoints = self._read(raw, conversions.keypoints_from_cdr, PoseArray,
                               conversions.pose_array_to_keypoints)
        if keypoints is None:
            return
        stamp_ns, frame_id, pixels, confidences = keypoints
        self._last_input_ns = stamp_ns
        if not frame_id and not self._empty_frame_warned:
            self._empty_frame_warned = True
            self.get_logger().warning('keypoints have an empty header.frame_id: joints_3d '
                                      'and skeleton_markers will have none either')
        self._publish(self.pipeline.on_keypoints(stamp_ns, frame_id, pixels, confidences,
                                                 self._now_ns()))

    def _on_depth(self, raw: bytes) -> None:
        self._inputs['reference_depth'] += 1
        depth_input = self._read(raw, conversions.depth_from_cdr, PointStamped,
                                 conversions.point_stamped_to_depth)
        if depth_input is None:
            return
        stamp_ns, depth = depth_input
        self._last_input_ns = stamp_ns
        self._publish(self.pipeline.on_depth(stamp_ns, depth, self._now_ns()))

    def _now_ns(self) -> int:
        """Return the node clock (0 while sim time has no /clock yet: no future check)."""
        return self.get_clock().now().nanoseconds

    def _on_camera_info(self, msg: Any) -> None:
        self._inputs['camera_info'] += 1
        self._core.on_camera_info(conversions.camera_info_to_data(msg))

    def _on_depth_image(self, msg: Any) -> None:
        self._inputs['depth_image'] += 1
        stamp_ns, frame_id, fields = conversions.image_to_depth_fields(msg)
        self._last_input_ns = stamp_ns
        if self._people is not None:
            self._people.on_depth_image(stamp_ns, frame_id, fields)
            return
        self._publish(self.pipeline.on_depth_image(stamp_ns, frame_id, **fields,
                                                   now_ns=self._now_ns()))

    def _on_depth_camera_info(self, msg: Any) -> None:
        self._inputs['depth_camera_info'] += 1
        self._core.on_depth_camera_info(conversions.camera_info_to_data(msg))

    def _on_clock_jump(self, jump: TimeJump) -> None:
        """Clear pairing and tracking, unless the input stamps already went back with it."""
        now_ns = self.get_clock().now().nanoseconds
        already = self._last_input_ns is not None and \
            self._last_input_ns <= now_ns + self._jump_ns
        self.get_logger().warning(
            f'ROS clock jumped back by {-jump.delta.nanoseconds / 1e9:.3f} s '
            '(bag looped or restarted?)' +
            ('; the input stamps went back already' if already else ''))
        if not already and self._people is not None:
            self._people.people.on_time_jump_back(now_ns)
        elif not already:
            self.pipeline.on_time_jump_back()

    # ------------------------------------------------------------------------- outputs

    def _publish(self, results: List[FrameResult]) -> None:
        for result in results:
            self._last_result = result
            self._last_frame_id = result.frame_id
            # CDR bytes from numpy, published as they are (rclpy publish_raw): the bytes
            # rclpy would serialise from conversions.joints_to_pose_array (test_conversions)
            self._joints_pub.publish(conversions.joints_to_pose_array_cdr(
                result.stamp_ns, result.frame_id, result.joints, result.orientations))
            self._lengths_pub.publish(conversions.lengths_to_multiarray_cdr(result.lengths))
            if self._publish_markers and self._markers_pub.get_subscription_count() > 0:
                self._markers_pub.publish(visuals.skeleton_markers(
                    result.stamp_ns, result.frame_id, result.joints, self._part_start,
                    self._part_end, reference=self.pipeline.skeleton.reference,
                    scale=self._marker_scale))

    def publish_diagnostics(self) -> None:
        """Publish /diagnostics: counters, drops, input rates, camera, per-part lengths."""
        now = time.monotonic()
        started, counts = self._rate_window
        elapsed = max(now - started, 1e-9)
        inputs = self._input_counts()
        rates = {name: (inputs[name] - counts[name]) / elapsed for name in inputs}
        self._rate_window = (now, inputs)
        counters = dict(self._core.counters)
        counters['callback_errors'] = self._callback_errors
        counters['dropped_undecodable_messages'] = self._undecodable
        drops = self._core.frames_dropped + self._callback_errors + self._undecodable
        drops_in_period = drops - self._drops_at_diagnostics
        self._drops_at_diagnostics = drops
        warnings = []
        if self._depth_sub is not None or 'reference_depth' in inputs:
            depth_name = 'depth_image' if 'depth_image' in inputs else 'reference_depth'
            warning = depth_rate_warning(
                inputs['keypoints'] - counts['keypoints'],
                inputs[depth_name] - counts[depth_name], elapsed,
                self._keypoints_topic(), self._depth_topic())
            if warning is not None:
                warnings.append(warning)
                self.get_logger().warning(warning, throttle_duration_sec=LOG_THROTTLE_S)
        if self._people is not None:
            array = visuals.DiagnosticArray()
            array.header = conversions.make_header(
                self._types, self.get_clock().now().nanoseconds, '')
            array.status = self._people.statuses(rates, warnings)
            self._diagnostics_pub.publish(array)
            return
        solver = self.pipeline.solver
        result = self._last_result
        uncertainty = result.uncertainty if result is not None else \
            [math.nan] * self.pipeline.skeleton.num_parts
        self._diagnostics_pub.publish(visuals.diagnostics(
            self.get_clock().now().nanoseconds, self.get_name(),
            self.pipeline.skeleton.part_names, solver.lengths, solver.lower_bounds,
            uncertainty, counters, rates, self.pipeline.camera_source,
            self.pipeline.state_status, drops_in_period, hardware_id=self._last_frame_id or '',
            warnings=warnings))

    # ------------------------------------------------------------------------- control

    def _on_reset(self, request: Any, response: Any) -> Any:
        if self._people is not None:
            self._people.people.reset()
            response.success = True
            response.message = 'forgot the lengths of every person and every retired person'
            return response
        self.pipeline.reset()
        self._last_result = None
        if self._last_frame_id is not None:
            self._markers_pub.publish(visuals.clear_markers(
                self.get_clock().now().nanoseconds, self._last_frame_id))
        saved = f'; state saved to {self.pipeline.state_path}' \
            if self.pipeline.state_path is not None else ''
        response.success = True
        response.message = (f'forgot the lengths and lower bounds of '
                            f'{self.pipeline.skeleton.num_parts} parts{saved}')
        return response

    def _periodic_save(self) -> None:
        solved = self._core.counters.get('frames_solved', 0)
        if solved != self._solved_at_save:
            self._core.save_state()
            self._solved_at_save = solved

    def close(self) -> bool:
        """Save the state one last time (once); return whether a state file was written."""
        if self._closed:
            return False
        self._closed = True
        if self._people is not None:
            return self._people.close()
        return self.pipeline.save_state()


def main(args: Optional[List[str]] = None) -> int:
    """Run the node until SIGINT / SIGTERM; save the state; return the exit code."""
    rclpy.init(args=args)  # rclpy's handlers turn SIGINT and SIGTERM into a clean shutdown
    silence_numeric_warnings()
    node: Optional[JointedMotionNode] = None
    code = 0
    try:
        node = JointedMotionNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except JointedMotionError as error:
        rclpy.logging.get_logger(NODE_NAME).fatal(f'cannot start: {error}')
        code = 1
    except Exception:  # noqa: B902
        # A signal can shut the context down while the executor builds its wait set, which
        # then raises RCLError 'context is not valid': that is a normal shutdown too.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            saved = False
            try:
                saved = node.close()
            finally:
                name, path = node.get_name(), node._core.state_path
                node.destroy_node()  # before logging: its rosout publisher may be gone already
            if saved:
                rclpy.logging.get_logger(name).info(f'state saved to {path}')
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
