"""
Shared rclpy test helpers: an isolated DDS domain, a peer node that talks to the node.

The fixtures built from them (``context``, ``peer``, ``ros``) are in ``conftest.py``.

Importing this module picks a ROS_DOMAIN_ID of this test process's own (from its pid, locked
against other test processes) and keeps discovery on this machine, before any rclpy context
exists. Every wait is bounded.
"""

from contextlib import contextmanager
import glob
import os
import subprocess
import time
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseArray
from jointed_motion_ros.camera import CameraInfoData
from jointed_motion_ros.conversions import camera_info_from_data, depth_to_point_stamped
from jointed_motion_ros.conversions import keypoints_to_pose_array, rclpy_message_types
from jointed_motion_ros.tools.ros_domain import reserve_domain_id
import numpy as np
from rcl_interfaces.msg import Log
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray


@contextmanager
def rclpy_context() -> Iterator[Any]:
    """Yield an initialised rclpy context of its own; shut it down afterwards."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


# rcl reads these when a context is initialised, so setting them on import is early enough.
os.environ['ROS_DOMAIN_ID'] = str(reserve_domain_id())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

NODE = 'jointed_motion_node'
WIDTH, HEIGHT, F, CX, CY = 1280, 720, 1000.0, 640.0, 360.0
RCLPY_TYPES = rclpy_message_types()
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE)
ROSOUT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)


def stamp(ns: int) -> Time:
    """Return a builtin_interfaces/Time for integer nanoseconds."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def project(joints: np.ndarray, f: float = F, cx: float = CX, cy: float = CY) -> np.ndarray:
    """Pinhole projection (no distortion) of (J, 3) optical-frame points to (J, 2) pixels."""
    joints = np.asarray(joints, dtype=float)
    return np.column_stack([f * joints[:, 0] / joints[:, 2] + cx,
                            f * joints[:, 1] / joints[:, 2] + cy])


def keypoints_msg(stamp_ns: int, pixels: np.ndarray, confidences: Optional[Sequence] = None,
                  frame_id: str = 'camera_optical_frame') -> PoseArray:
    """Return the keypoints PoseArray: x = u, y = v, z = confidence."""
    if confidences is None:
        confidences = np.ones(len(pixels))
    return keypoints_to_pose_array(RCLPY_TYPES, stamp_ns, frame_id, pixels, confidences)


def depth_msg(stamp_ns: int, depth: float, frame_id: str = 'camera_optical_frame'):
    """Return the reference_depth PointStamped (point.z = depth)."""
    return depth_to_point_stamped(RCLPY_TYPES, stamp_ns, frame_id, depth)


def keypoints_raw(stamp_ns: int, pixels: np.ndarray, confidences: Optional[Sequence] = None,
                  frame_id: str = 'camera_optical_frame') -> bytes:
    """Return the CDR bytes of :func:`keypoints_msg`, as the node's raw subscription gets them."""
    return serialize_message(keypoints_msg(stamp_ns, pixels, confidences, frame_id))


def depth_raw(stamp_ns: int, depth: float, frame_id: str = 'camera_optical_frame') -> bytes:
    """Return the CDR bytes of :func:`depth_msg`, as the node's raw subscription gets them."""
    return serialize_message(depth_msg(stamp_ns, depth, frame_id))


def camera_info_msg(frame_id: str = 'camera_optical_frame') -> CameraInfo:
    """Return an undistorted pinhole CameraInfo (f, cx, cy above)."""
    info = CameraInfoData(width=WIDTH, height=HEIGHT, distortion_model='plumb_bob',
                          d=(0.0,) * 5, k=(F, 0.0, CX, 0.0, F, CY, 0.0, 0.0, 1.0),
                          r=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                          p=(F, 0.0, CX, 0.0, 0.0, F, CY, 0.0, 0.0, 0.0, 1.0, 0.0))
    return camera_info_from_data(RCLPY_TYPES, info, 0, frame_id)


def joints_of(msg: PoseArray) -> np.ndarray:
    """Return the (J, 3) positions of a joints_3d message."""
    return np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses])


def diagnostic_values(array: DiagnosticArray, suffix: str = ': solver') -> Dict[str, str]:
    """Return the key/values (plus 'level' and 'message') of the status named ``*suffix``."""
    for status in array.status:
        if status.name.endswith(suffix):
            values = {item.key: item.value for item in status.values}
            values['level'] = status.level
            values['message'] = status.message
            return values
    return {}


class Peer:
    """A test node that feeds the node under test and records everything it says."""

    def __init__(self, context: Any, keypoints: str = '/keypoints',
                 reference_depth: str = '/reference_depth', camera_info: str = '/camera_info',
                 joints_3d: str = '/joints_3d', part_lengths: str = '/part_lengths',
                 node_name: str = NODE) -> None:
        """Create the peer node and its executor in ``context``."""
        self.context = context
        self.node_name = node_name
        self.node = rclpy.create_node('jointed_motion_test_peer', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        node = self.node
        self.keypoints_pub = node.create_publisher(PoseArray, keypoints, RELIABLE)
        self.depth_pub = node.create_publisher(PointStamped, reference_depth, RELIABLE)
        self.camera_info_pub = node.create_publisher(CameraInfo, camera_info, RELIABLE)
        self.clock_pub = node.create_publisher(ClockMsg, '/clock', RELIABLE)
        self.joints: List[PoseArray] = []
        self.joint_times: List[float] = []
        """time.monotonic() when each of ``joints`` was taken."""
        self.lengths: List[Float64MultiArray] = []
        self.diagnostics: List[DiagnosticArray] = []
        self.markers: List[MarkerArray] = []
        self.logs: List[Log] = []
        self._subs = [
            node.create_subscription(PoseArray, joints_3d, self._on_joints, RELIABLE),
            node.create_subscription(Float64MultiArray, part_lengths, self.lengths.append,
                                     RELIABLE),
            node.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                     RELIABLE),
            node.create_subscription(MarkerArray, '/skeleton_markers', self.markers.append,
                                     RELIABLE),
            node.create_subscription(Log, '/rosout', self._on_log, ROSOUT),
        ]

    def _on_joints(self, msg: PoseArray) -> None:
        self.joints.append(msg)
        self.joint_times.append(time.monotonic())

    def _on_log(self, msg: Log) -> None:
        if msg.name == self.node_name or msg.name.startswith(self.node_name + '.'):
            self.logs.append(msg)

    def add(self, node: Any) -> None:
        """Spin ``node`` (an in-process node under test) too."""
        self.executor.add_node(node)

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Spin until ``predicate()`` holds or ``timeout`` passes; return whether it held."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def needed_publishers(self, source: str) -> List[Any]:
        """Return the peer's publishers a node with ``reference_depth_source`` subscribes to."""
        needed = [self.keypoints_pub, self.camera_info_pub]
        if source == 'topic':
            needed.append(self.depth_pub)
        return needed

    def wait_connected(self, timeout: float = 15.0, source: str = 'topic') -> None:
        """Wait until the node under test and the peer see each other on every topic."""
        def connected() -> bool:
            return all(pub.get_subscription_count() > 0
                       for pub in self.needed_publishers(source)) and \
                all(sub.get_publisher_count() > 0 for sub in self._subs[:2])
        assert self.spin_until(connected, timeout), 'node under test never connected'

    def log_text(self) -> str:
        """Return everything the node under test logged so far, one line each."""
        return '\n'.join(msg.msg for msg in self.logs)

    def wait_log(self, text: str, timeout: float = 5.0) -> str:
        """Wait for a log line of the node containing ``text``; return it (assert it came)."""
        def found() -> Optional[str]:
            return next((msg.msg for msg in self.logs if text in msg.msg), None)
        self.spin_until(lambda: found() is not None, timeout)
        line = found()
        assert line is not None, f'no log line with {text!r}; logged:\n{self.log_text()}'
        return line

    def send_camera_info(self) -> None:
        """Publish the test CameraInfo."""
        self.camera_info_pub.publish(camera_info_msg())

    def send_frame(self, stamp_ns: int, joints: np.ndarray, reference: int = 0,
                   depth: Optional[float] = None, depth_stamp_ns: Optional[int] = None,
                   pixels: Optional[np.ndarray] = None,
                   confidences: Optional[Sequence] = None) -> None:
        """Publish a keypoints frame projected from ``joints`` and the reference depth."""
        if pixels is None:
            pixels = project(joints)
        self.keypoints_pub.publish(keypoints_msg(stamp_ns, pixels, confidences))
        self.depth_pub.publish(depth_msg(
            stamp_ns if depth_stamp_ns is None else depth_stamp_ns,
            float(joints[reference][2]) if depth is None else depth))

    def solve(self, stamp_ns: int, joints: np.ndarray, reference: int = 0,
              timeout: float = 5.0, **kwargs: Any) -> PoseArray:
        """Send a frame and wait for its joints_3d (and part_lengths); return joints_3d."""
        def answered() -> bool:
            return any(self._ns(m) == stamp_ns for m in self.joints) and \
                len(self.lengths) >= len(self.joints)
        self.send_frame(stamp_ns, joints, reference, **kwargs)
        assert self.spin_until(answered, timeout), \
            f'no joints_3d for the frame at {stamp_ns} ns; logged:\n{self.log_text()}'
        return next(m for m in self.joints if self._ns(m) == stamp_ns)

    @staticmethod
    def _ns(msg: Any) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def destroy(self) -> None:
        """Destroy the peer node and its executor."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


class NodeHarness:
    """In-process nodes under test in one context, spun (and talked to) by a peer."""

    def __init__(self, context: Any, peer: Peer) -> None:
        """Start nodes in ``context``; ``peer`` (of that context) spins and feeds them."""
        self.context = context
        self.peer = peer
        self.nodes: List[Any] = []

    def start(self, connect: bool = True, camera_info: bool = True, **params: Any) -> Any:
        """
        Start a node under test with these parameters and return it.

        Defaults: method seed, no state file, diagnostics every 0.2 s. ``connect`` waits
        until it and the peer see each other (on the topics its depth source needs),
        ``camera_info`` sends the test CameraInfo and waits until the node uses it.
        """
        from jointed_motion_ros.node import JointedMotionNode
        from rclpy.parameter import Parameter
        params.setdefault('method', 'seed')
        params.setdefault('state_file', '')
        params.setdefault('diagnostics_period', 0.2)
        overrides = [Parameter(name, value=value) for name, value in params.items()]
        node = JointedMotionNode(context=self.context, parameter_overrides=overrides)
        self.nodes.append(node)
        self.peer.add(node)
        if connect:
            self.peer.wait_connected(source=params.get('reference_depth_source', 'topic'))
        if camera_info:
            self.peer.send_camera_info()
            assert self.peer.spin_until(lambda: node.pipeline.camera_source == 'camera_info')
        return node

    def stop(self, node: Any) -> None:
        """Close (save) and destroy a node under test."""
        node.close()
        self.peer.executor.remove_node(node)
        node.destroy_node()
        self.nodes.remove(node)

    def close(self) -> None:
        """Stop every node still running."""
        for node in list(self.nodes):
            self.stop(node)


class RecordingPublisher:
    """Stands in for a publisher: keeps what the node publishes, as message objects."""

    def __init__(self, msg_type: Any = None, subscribers: int = 0) -> None:
        """
        Record messages of ``msg_type``; report ``subscribers`` as the subscription count.

        Like an rclpy publisher it takes a message of its type or CDR bytes (which it
        deserialises, so that a test sees what a subscriber would); markers publish only if
        ``subscribers`` > 0.
        """
        self.messages: List[Any] = []
        self.msg_type = msg_type
        self._subscribers = subscribers

    @classmethod
    def replacing(cls, publisher: Any, subscribers: int = 0) -> 'RecordingPublisher':
        """Return a recorder for the message type of a real ``publisher``."""
        return cls(publisher.msg_type, subscribers)

    def publish(self, msg: Any) -> None:
        """Keep ``msg`` (deserialised if it is bytes); TypeError for another type, as rclpy."""
        if isinstance(msg, bytes) and self.msg_type is not None:
            msg = deserialize_message(msg, self.msg_type)
        elif self.msg_type is not None and not isinstance(msg, self.msg_type):
            raise TypeError(f'Expected {self.msg_type}, got {type(msg)}')
        self.messages.append(msg)

    def get_subscription_count(self) -> int:
        """Return the configured subscription count."""
        return self._subscribers


def installed_environment() -> Dict[str, str]:
    """Return the environment a sourced install gives: its site-packages first on PYTHONPATH."""
    from ament_index_python.packages import get_package_prefix
    env = dict(os.environ)
    prefix = get_package_prefix('jointed_motion_ros')
    site = glob.glob(os.path.join(prefix, 'lib', 'python3*', 'site-packages'))
    env['PYTHONPATH'] = os.pathsep.join(site + [env.get('PYTHONPATH', '')]).rstrip(os.pathsep)
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    return env


class NodeProcess:
    """A node command as a subprocess, its output in a file; stop or close it at the end."""

    def __init__(self, command: Sequence[str], tmp_path: Any, env: Dict[str, str]) -> None:
        """Start ``command`` in ``tmp_path`` with the environment ``env``."""
        self.output_path = tmp_path / f'node-{time.monotonic_ns()}.txt'
        self._output = open(self.output_path, 'w')
        self.process = subprocess.Popen(list(command), stdout=self._output,
                                        stderr=subprocess.STDOUT, env=env, cwd=str(tmp_path))

    def output(self) -> str:
        """Return what the node printed so far."""
        self._output.flush()
        return self.output_path.read_text()

    def wait_for(self, text: str, timeout: float = 30.0) -> None:
        """Wait until the node printed ``text`` (fail if it exits or times out first)."""
        deadline = time.monotonic() + timeout
        while text not in self.output():
            assert self.process.poll() is None, self.output()
            assert time.monotonic() < deadline, f'no {text!r} in:\n{self.output()}'
            time.sleep(0.05)

    def stop(self, signum: int, timeout: float = 15.0) -> int:
        """Send ``signum`` and return the exit code (fail if it does not exit in time)."""
        self.process.send_signal(signum)
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f'node did not exit within {timeout} s of signal {signum}:\n'
                                 + self.output()) from None

    def close(self) -> None:
        """Kill the node if it still runs."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10.0)
        self._output.close()
