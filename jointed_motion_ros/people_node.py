"""
The ROS side of ``people: true``: per-person topics around one :class:`~.people.People`.

The node finds the people from the ROS graph: every ``<people_namespace>/<id>/keypoints``
(geometry_msgs/msg/PoseArray) advertised is subscribed, with ``<id>/reference_depth`` beside it
when ``reference_depth_source`` is ``topic``; ``camera_info`` and a ``depth_image`` are shared
by everyone. Each person's frames go out on ``<id>/joints_3d`` and ``<id>/part_lengths``, its
skeleton on ``skeleton_markers`` in the marker namespace ``skeleton/<id>``. A person silent
for ``person_timeout`` seconds (node clock) is retired: its pipeline is freed; the
subscriptions and publishers of an id stay only while its keypoints topic is advertised.
"""

import re
from typing import Any, Dict, List, Optional, Tuple

from geometry_msgs.msg import PointStamped, PoseArray
from jointed_motion_ros import conversions, visuals
from jointed_motion_ros.people import People
from jointed_motion_ros.pipeline import FrameResult, PipelineConfig
from jointed_motion_ros.solvers.base import uncertainty_of
from rclpy.publisher import Publisher
from rclpy.qos import qos_check_compatible, QoSCompatibility
from rclpy.subscription import Subscription

KEYPOINTS_TYPE = 'geometry_msgs/msg/PoseArray'


class PeopleShell:
    """Discovery, per-person subscriptions and publishers, diagnostics of many people."""

    def __init__(self, node: Any, config: PipelineConfig, values: Dict[str, Any],
                 sensor_qos: tuple, output_qos: tuple) -> None:
        """
        Build the People core and start looking for people (``node`` is the rclpy node).

        Every person's inputs get ``sensor_qos`` and outputs ``output_qos``, as changed by
        ``qos_overrides.<people_namespace>.subscription.*`` and ``.publisher.*``: declared
        once, not once per id (ids come and go; their parameters would pile up).
        """
        self.node = node
        self.people = People(config, int(values['people_memory']),
                             float(values['person_timeout']), log=node._pipeline_log)
        self.namespace = node.resolve_topic_name(values['people_namespace']).rstrip('/')
        self._pattern = re.compile('^' + re.escape(self.namespace)
                                   + r'/([A-Za-z0-9_]+)/keypoints$')
        self._input_profile = node._overridden_profile(Subscription, self.namespace,
                                                       sensor_qos)
        self._output_profile = node._overridden_profile(Publisher, self.namespace, output_qos)
        self._subscriptions: Dict[str, List[Any]] = {}
        self._publishers: Dict[str, Tuple[Any, Any]] = {}
        self._frame_ids: Dict[str, str] = {}
        self._drops_at_diagnostics: Dict[str, int] = {}
        self.inputs = {'keypoints': 0}
        if self.people.depth_source == 'topic':
            self.inputs['reference_depth'] = 0

    # ----------------------------------------------------------------------------- graph

    def discover(self) -> None:
        """Subscribe to new people's topics, retire the silent, drop vanished topics."""
        advertised = set()
        for name, types in self.node.get_topic_names_and_types():
            match = self._pattern.match(name)
            # The graph lists a topic while anyone is on it, this node's own subscription
            # too: an id is advertised while somebody publishes its keypoints.
            if (match is not None and KEYPOINTS_TYPE in types
                    and self.node.count_publishers(name) > 0):
                advertised.add(match.group(1))
        for person_id in sorted(advertised - set(self._subscriptions)):
            self._subscribe(person_id)
        self.retire_silent()
        for person_id in list(self._subscriptions):
            if person_id not in advertised and person_id not in self.people.people:
                self._unsubscribe(person_id)

    def retire_silent(self) -> None:
        """Retire the people silent for longer than ``person_timeout``; free their outputs."""
        now_ns = self.node.get_clock().now().nanoseconds
        if now_ns <= 0:  # sim time without /clock yet: no one is silent
            return
        for person_id, due in self.people.retire_silent(now_ns).items():
            self.publish(person_id, due)
            self._free_outputs(person_id, now_ns)

    def _subscribe(self, person_id: str) -> None:
        base = f'{self.namespace}/{person_id}'
        subscriptions = [self.node._subscription(
            PoseArray, f'{base}/keypoints', self._input_profile,
            self._keypoints_handler(person_id), raw=True)]
        if self.people.depth_source == 'topic':
            subscriptions.append(self.node._subscription(
                PointStamped, f'{base}/reference_depth', self._input_profile,
                self._depth_handler(person_id), raw=True))
        self._subscriptions[person_id] = subscriptions
        self._outputs(person_id)  # now, so subscribers match before the first frame is out
        self.node.get_logger().info(f'following person {person_id!r} on {base}/keypoints')
        for subscription in subscriptions:
            self._check_offered_qos(subscription.topic_name)

    def _check_offered_qos(self, topic: str) -> None:
        """Warn when a publisher of a person's input can never connect (its QoS offer)."""
        for info in self.node.get_publishers_info_by_topic(topic):
            compatibility, reason = qos_check_compatible(info.qos_profile, self._input_profile)
            if compatibility == QoSCompatibility.ERROR:
                self.node.get_logger().warning(
                    f'{topic}: a publisher ({info.node_name}) offers QoS this node cannot '
                    f'take ({reason}); change it, or set qos_overrides.{self.namespace}.'
                    'subscription.reliability')

    def _unsubscribe(self, person_id: str) -> None:
        for subscription in self._subscriptions.pop(person_id, []):
            self.node._drained[:] = [entry for entry in self.node._drained
                                     if entry[0] is not subscription]
            self.node.destroy_subscription(subscription)
        for publisher in self._publishers.pop(person_id, ()):
            self.node.destroy_publisher(publisher)

    def _free_outputs(self, person_id: str, now_ns: int) -> None:
        # (its publishers go with its subscriptions, in _unsubscribe: an id silent on a topic
        # still advertised keeps them, so its subscribers stay matched for its return)
        frame_id = self._frame_ids.pop(person_id, None)
        self._drops_at_diagnostics.pop(person_id, None)
        if frame_id is not None and self.node._publish_markers:
            self.node._markers_pub.publish(visuals.person_markers_deleted(
                now_ns, frame_id, f'skeleton/{person_id}'))

    # ----------------------------------------------------------------------------- inputs

    def _keypoints_handler(self, person_id: str):
        def on_keypoints(raw: bytes) -> None:
            self.inputs['keypoints'] += 1
            keypoints = self.node._read(raw, conversions.keypoints_from_cdr, PoseArray,
                                        conversions.pose_array_to_keypoints)
            if keypoints is None:
                return
            stamp_ns, frame_id, pixels, confidences = keypoints
            self.node._last_input_ns = stamp_ns
            self.publish(person_id, self.people.on_keypoints(
                person_id, stamp_ns, frame_id, pixels, confidences, self.node._now_ns()))
        on_keypoints.__name__ = '_on_person_keypoints'
        return on_keypoints

    def _depth_handler(self, person_id: str):
        def on_depth(raw: bytes) -> None:
            self.inputs['reference_depth'] += 1
            depth_input = self.node._read(raw, conversions.depth_from_cdr, PointStamped,
                                          conversions.point_stamped_to_depth)
            if depth_input is None:
                return
            stamp_ns, depth = depth_input
            self.node._last_input_ns = stamp_ns
            self.publish(person_id, self.people.on_depth(person_id, stamp_ns, depth,
                                                         self.node._now_ns()))
        on_depth.__name__ = '_on_person_depth'
        return on_depth

    def on_depth_image(self, stamp_ns: int, frame_id: str, fields: Dict[str, Any]) -> None:
        """Offer a shared depth image to everyone; publish what it solves."""
        solved = self.people.on_depth_image(stamp_ns, frame_id, now_ns=self.node._now_ns(),
                                            **fields)
        for person_id, results in solved.items():
            self.publish(person_id, results)

    # ----------------------------------------------------------------------------- outputs

    def _outputs(self, person_id: str) -> Tuple[Any, Any]:
        """Return a person's joints_3d and part_lengths publishers, made on first use."""
        publishers = self._publishers.get(person_id)
        if publishers is None:
            base = f'{self.namespace}/{person_id}'
            publishers = tuple(self.node._publisher(msg_type, f'{base}/{name}',
                                                    self._output_profile)
                               for msg_type, name in ((self.node._types.PoseArray, 'joints_3d'),
                                                      (self.node._types.Float64MultiArray,
                                                       'part_lengths')))
            self._publishers[person_id] = publishers
        return publishers

    def publish(self, person_id: str, results: List[FrameResult]) -> None:
        """Publish one person's solved frames on its own topics (made on first use)."""
        if not results:
            return
        joints_pub, lengths_pub = self._outputs(person_id)
        skeleton = self.people.skeleton
        markers = self.node._publish_markers and \
            self.node._markers_pub.get_subscription_count() > 0
        for result in results:
            self._frame_ids[person_id] = result.frame_id
            joints_pub.publish(conversions.joints_to_pose_array_cdr(
                result.stamp_ns, result.frame_id, result.joints, result.orientations))
            lengths_pub.publish(conversions.lengths_to_multiarray_cdr(result.lengths))
            if markers:
                self.node._markers_pub.publish(visuals.skeleton_markers(
                    result.stamp_ns, result.frame_id, result.joints, self.node._part_start,
                    self.node._part_end, reference=skeleton.reference,
                    scale=self.node._marker_scale, namespace=f'skeleton/{person_id}'))

    def statuses(self, rates: Dict[str, float], warnings: List[str]) -> list:
        """Return the /diagnostics statuses: all people, then one per person."""
        name = self.node.get_name()
        counters = self.people.counters
        statuses = [visuals.people_status(name, counters, rates, self.people.camera_source,
                                          self.people.state_status, warnings)]
        part_names = self.people.skeleton.part_names
        for person_id, person in sorted(self.people.people.items()):
            drops = person.pipeline.frames_dropped
            in_period = drops - self._drops_at_diagnostics.get(person_id, 0)
            self._drops_at_diagnostics[person_id] = drops
            solver = person.pipeline.solver
            statuses.append(visuals.person_status(
                name, person_id, person.pipeline.counters, part_names, solver.lengths,
                uncertainty_of(solver), person.origin, in_period))
        return statuses

    def close(self) -> bool:
        """Retire everyone and save the memory; return whether a state file was written."""
        return self.people.close(self.node.get_clock().now().nanoseconds)[1]

    def state_path(self) -> Optional[str]:
        """Return the state file of the people memory (None: persistence off)."""
        return self.people.state_path
