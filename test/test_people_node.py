"""The node with ``people: true``: three people appear, move, leave and come back."""

import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseArray
from jointed_motion_ros.people import MIN_FRAMES_TO_REMEMBER
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import synthetic
import numpy as np
import pytest
from rclpy_fixtures import camera_info_msg, depth_msg, joints_of, keypoints_msg, project
from rclpy_fixtures import RELIABLE
from std_msgs.msg import Float64MultiArray

SKELETON = load_skeleton('h36m17')
BASE = synthetic.human_lengths(SKELETON)
BUILDS = {'alice': 0.92, 'bob': 1.0, 'carol': 1.1}
NAMESPACE = '/humans/bodies'


class Person:
    """One person seen by the peer: its publishers, its answers, its motion."""

    def __init__(self, node, person_id: str, scale: float, seed: int) -> None:
        self.node = node
        self.person_id = person_id
        self.lengths = BASE * scale
        self.motion = synthetic.make_motion(SKELETON, self.lengths, 400, motion='walk',
                                            seed=seed)
        self.frame = 0
        self.joints = []
        self.part_lengths = []
        base = f'{NAMESPACE}/{person_id}'
        self.subscriptions = [
            node.create_subscription(PoseArray, f'{base}/joints_3d', self.joints.append,
                                     RELIABLE),
            node.create_subscription(Float64MultiArray, f'{base}/part_lengths',
                                     self.part_lengths.append, RELIABLE)]
        self.publishers = []
        self.appear()

    def appear(self) -> None:
        base = f'{NAMESPACE}/{self.person_id}'
        self.publishers = [self.node.create_publisher(PoseArray, f'{base}/keypoints', RELIABLE),
                           self.node.create_publisher(PointStamped, f'{base}/reference_depth',
                                                      RELIABLE)]

    def leave(self) -> None:
        for publisher in self.publishers:
            self.node.destroy_publisher(publisher)
        self.publishers = []

    def connected(self) -> bool:
        return bool(self.publishers) and all(p.get_subscription_count() > 0
                                             for p in self.publishers)

    def send(self, stamp_ns: int) -> np.ndarray:
        truth = self.motion[self.frame % len(self.motion)]
        self.frame += 1
        self.publishers[0].publish(keypoints_msg(stamp_ns, project(truth)))
        self.publishers[1].publish(depth_msg(stamp_ns, float(truth[0, 2])))
        return truth


def _now_ns(node) -> int:
    return node.get_clock().now().nanoseconds


def _walk(peer, people, frames: int) -> dict:
    """Send ``frames`` frames of each person (30 Hz stamps); return the last truths."""
    truths = {}
    start = _now_ns(peer.node)
    for i in range(frames):
        stamp = start + int(i * 1e9 / 30)
        for person in people:
            truths[person.person_id] = (stamp, person.send(stamp))
        peer.spin_for(0.004)
    for person in people:
        count = len(person.joints)
        assert peer.spin_until(lambda: len(person.joints) >= count and any(
            m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec == truths[
                person.person_id][0] for m in person.joints), 10.0), person.person_id
    return truths


def _while_walking(peer, people, predicate, timeout: float = 10.0) -> bool:
    """Keep ``people`` sending frames (30 Hz) until ``predicate()`` holds; return whether."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        stamp = _now_ns(peer.node)
        for person in people:
            person.send(stamp)
        peer.spin_for(1 / 30)
    return True


def _lengths_error(person) -> float:
    return float(np.median(np.abs(np.array(person.part_lengths[-1].data) / person.lengths - 1)))


def _summary(diagnostics) -> dict:
    """Return the key/values of the newest 'people' status (empty before the first)."""
    for array in reversed(diagnostics):
        for status in array.status:
            if status.name.endswith(': people'):
                return {v.key: v.value for v in status.values}
    return {}


def _builds_connected(peer) -> list:
    """Return the people of ``BUILDS``, once the node hears them all; send the CameraInfo."""
    people = [Person(peer.node, pid, scale, seed)
              for seed, (pid, scale) in enumerate(BUILDS.items())]
    assert peer.spin_until(lambda: all(p.connected() for p in people), 30.0)
    assert peer.spin_until(lambda: peer.camera_info_pub.get_subscription_count() > 0, 10.0)
    peer.camera_info_pub.publish(camera_info_msg())
    return people


def scenario(peer, state) -> None:
    """Three people appear, move, one leaves and comes back; then the node is stopped."""
    diagnostics = []
    peer.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append,
                                  RELIABLE)
    people = _builds_connected(peer)
    assert peer.spin_until(lambda: _summary(diagnostics).get('camera_source') ==
                           'camera_info', 10.0)

    truths = _walk(peer, people, 90)
    for person in people:  # each its own outputs, its own lengths
        stamp, truth = truths[person.person_id]
        answer = next(m for m in person.joints
                      if m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec == stamp)
        joints = joints_of(answer)  # on this person's rays, at this person's depth
        np.testing.assert_allclose(joints[0], truth[0], atol=1e-6)
        placed = np.isfinite(joints[:, 0])
        assert placed.sum() >= 15
        # The filtered rays, not the truth's: the executable, fed 3 people at ~250 frames/s,
        # gets 31-39 of the 90 frames each (DDS keeps the newest), and its filters bridge
        # the gaps 1-7 px off; another person's skeleton is 55 px or more off somewhere.
        np.testing.assert_allclose(project(joints[placed]), project(truth[placed]), atol=12.0)
        assert _lengths_error(person) < 0.05, person.person_id
    ratio = np.array(people[2].part_lengths[-1].data) / people[0].part_lengths[-1].data
    assert 1.1 < np.median(ratio) < 1.3  # nobody's lengths are another's
    # (any report since they walked: on a busy machine a person may already have retired)
    assert peer.spin_until(lambda: any(_summary([array]).get('people_tracked') == '3'
                                       for array in diagnostics), 5.0)
    reported = [{s.name for s in array.status} for array in diagnostics]
    assert any({f'jointed_motion_node: person {pid}' for pid in BUILDS} <= names
               for names in reported)
    assert peer.spin_until(lambda: {f'skeleton/{pid}' for pid in BUILDS} <= {
        m.ns for a in peer.markers for m in a.markers}, 5.0)  # one namespace each
    assert not any(m.action == m.DELETEALL for a in peer.markers for m in a.markers)

    # Bob is remembered only if his track solved enough frames: on a busy machine the first
    # walk's burst may leave him short (the node keeps the newest of each queue), so go on.
    assert _while_walking(peer, people, lambda: all(
        len(p.joints) >= MIN_FRAMES_TO_REMEMBER + 10 for p in people), 20.0)
    alice, bob, carol = people
    bob.leave()
    assert _while_walking(peer, [alice, carol], lambda: _summary(diagnostics).get(
        'people_tracked') == '2' and _summary(diagnostics).get('people_remembered') == '1')
    peer.wait_log("person 'bob' retired after")
    assert peer.spin_until(lambda: any(m.ns == 'skeleton/bob' and m.action == m.DELETE
                                       for a in peer.markers for m in a.markers), 5.0)

    bob.appear()  # the same id again: its lengths come back with its first frame
    assert peer.spin_until(bob.connected, 30.0)
    # (its outputs are advertised when the id is found: wait until the peer sees them)
    assert peer.spin_until(lambda: all(peer.node.count_publishers(
        f'{NAMESPACE}/bob/{name}') > 0 for name in ('joints_3d', 'part_lengths')), 10.0)
    before = len(bob.part_lengths)
    _walk(peer, [bob], 3)
    first_back = np.array(bob.part_lengths[before].data)
    assert np.median(np.abs(first_back / bob.lengths - 1)) < 0.05
    peer.wait_log("person 'bob' returned")


def test_three_people_in_process(ros, tmp_path):
    state = tmp_path / 'people.yaml'
    node = ros.start(connect=False, camera_info=False, method='robust', people=True,
                     person_timeout=0.6, people_discovery_period=0.1, state_file=str(state),
                     diagnostics_period=0.2)
    scenario(ros.peer, state)
    ros.stop(node)
    assert 'bob' in state.read_text() and 'carol' in state.read_text()


def test_three_people_through_the_installed_executable(tmp_path, peer):
    from test_executable import Running
    state = tmp_path / 'people.yaml'
    node = Running(tmp_path, '-p', 'people:=true', '-p', 'person_timeout:=0.6',
                   '-p', 'people_discovery_period:=0.1', '-p', f'state_file:={state}',
                   '-p', 'diagnostics_period:=0.2')
    try:
        peer.wait_log('ready in', timeout=30.0)
        scenario(peer, state)
        assert node.stop(signal.SIGINT) == 0, node.output()
        assert 'bob' in state.read_text() and 'carol' in state.read_text()
    finally:
        node.close()


def test_a_flood_it_cannot_keep_up_with_leaves_the_timers_running(tmp_path, peer):
    """Three people sent far faster than solved: diagnostics keep their period, bob retires."""
    from test_executable import Running
    node = Running(tmp_path, '-p', 'people:=true', '-p', 'diagnostics_period:=0.2',
                   '-p', 'person_timeout:=0.6', '-p', 'people_discovery_period:=0.1',
                   '-p', f'state_file:={tmp_path / "people.yaml"}')
    try:
        peer.wait_log('ready in', timeout=30.0)
        arrivals = []
        peer.node.create_subscription(DiagnosticArray, '/diagnostics', lambda array: (
            arrivals.append((time.monotonic(), _summary([array])))), RELIABLE)
        people = _builds_connected(peer)
        alice, bob, carol = people
        flood_start = time.monotonic()
        while time.monotonic() < flood_start + 7.0:  # ~100 frames/s each, bob's first 3 s
            stamp = _now_ns(peer.node)
            for person in people if time.monotonic() < flood_start + 3.0 else [alice, carol]:
                person.send(stamp)
            peer.spin_for(0.0005)
        flood_end = time.monotonic()
        solved, sent = (sum(len(p.joints) for p in people), sum(p.frame for p in people))
        assert solved < 0.6 * sent, (solved, sent)  # it really could not keep up
        during = [at for at, _ in arrivals if flood_start + 2.0 < at < flood_end]
        gaps = np.diff([flood_start + 2.0] + during + [flood_end])
        assert gaps.max() < 1.0, gaps  # 0.2 s asked for (each timer waited for every input)
        assert any(summary.get('people_tracked') == '2' and summary.get('people_retired') == '1'
                   for at, summary in arrivals if at < flood_end), 'bob did not retire'
        assert node.stop(signal.SIGINT) == 0, node.output()
    finally:
        node.close()


def test_people_parameters_are_checked(ros):
    from jointed_motion_ros.errors import ParameterError
    with pytest.raises(ParameterError, match='people_namespace'):
        ros.start(connect=False, camera_info=False, people=True,
                  people_namespace='bad namespace!')
    time.sleep(0.1)


def _held_by(node) -> dict:
    """Return what the node holds that could grow with the ids it has seen."""
    return {'parameters': len(node._parameters), 'subscriptions': len(list(node.subscriptions)),
            'publishers': len(list(node.publishers)), 'waitables': len(list(node.waitables)),
            'drained': len(node._drained)}


def test_ids_coming_and_going_leave_the_node_flat(ros):
    """Waves of short tracks: no parameter, entity or handler piles up per id seen."""
    overrides = {f'qos_overrides.{NAMESPACE}.subscription.depth': 40,
                 f'qos_overrides.{NAMESPACE}.publisher.depth': 30}
    # a person silent for person_timeout is retired and, if a frame comes, started again:
    # 0.5 s outlasts a loaded machine's stalls (0.2 s once restarted a wave mid-walk)
    node = ros.start(connect=False, camera_info=False, method='seed', people=True,
                     person_timeout=0.5, people_discovery_period=0.05, state_file='',
                     **overrides)
    peer = ros.peer
    assert peer.spin_until(lambda: peer.camera_info_pub.get_subscription_count() > 0, 10.0)
    peer.camera_info_pub.publish(camera_info_msg())
    held = []
    for wave in range(4):
        people = [Person(peer.node, f'w{wave}p{k}', 1.0, k) for k in range(4)]
        assert peer.spin_until(lambda: all(p.connected() for p in people), 30.0)
        assert _while_walking(peer, people, lambda: all(len(p.joints) >= 2 for p in people))
        shell = node._people  # every person's topics: the people namespace's QoS overrides
        depths = {s.qos_profile.depth for p in people for s in shell._subscriptions[p.person_id]}
        assert depths == {40}
        depths = {q.qos_profile.depth for p in people for q in shell._publishers[p.person_id]}
        assert depths == {30}
        for person in people:
            person.leave()
            for subscription in person.subscriptions:
                peer.node.destroy_subscription(subscription)
        assert peer.spin_until(lambda: not node._people.people.people
                               and not node._people._subscriptions, 10.0)
        held.append(_held_by(node))
    assert node._people.people.counters['people_started'] == 16
    assert held[-1] == held[0], held


def test_a_person_publisher_that_cannot_connect_is_named(ros):
    """Reliable inputs (the namespace's override) against a best-effort publisher: a warning."""
    from rclpy.qos import qos_profile_sensor_data
    ros.start(connect=False, camera_info=False, people=True, people_discovery_period=0.05,
              **{f'qos_overrides.{NAMESPACE}.subscription.reliability': 'reliable'})
    ros.peer.node.create_publisher(PoseArray, f'{NAMESPACE}/eve/keypoints',
                                   qos_profile_sensor_data)
    text = ros.peer.wait_log(f'{NAMESPACE}/eve/keypoints: a publisher', timeout=10.0)
    assert 'qos_overrides./humans/bodies.subscription.reliability' in text


def test_a_silent_id_still_advertised_keeps_its_topics_for_its_return(ros):
    """Retired, but its tracker still advertises it: its outputs stay matched; it comes back."""
    node = ros.start(connect=False, camera_info=False, method='seed', people=True,
                     person_timeout=0.2, people_discovery_period=0.05)
    peer = ros.peer
    assert peer.spin_until(lambda: peer.camera_info_pub.get_subscription_count() > 0, 10.0)
    peer.camera_info_pub.publish(camera_info_msg())
    dana = Person(peer.node, 'dana', 1.0, 0)
    assert peer.spin_until(dana.connected, 30.0)
    assert _while_walking(peer, [dana], lambda: len(dana.part_lengths) >= 3)
    shell = node._people
    assert peer.spin_until(lambda: 'dana' not in shell.people.people, 5.0)  # silent: retired
    assert 'dana' in shell._publishers and 'dana' in shell._subscriptions
    before = len(dana.part_lengths)
    dana.send(_now_ns(peer.node))  # its very first frame back is answered
    assert peer.spin_until(lambda: len(dana.part_lengths) > before, 5.0)
