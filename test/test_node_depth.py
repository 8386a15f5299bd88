"""The node in-process with each reference depth source: depth images, constant, the floor."""

import math

from diagnostic_msgs.msg import DiagnosticStatus
from jointed_motion_ros import conversions
from jointed_motion_ros.camera import CameraModel
from jointed_motion_ros.depth_source import GroundPlane
from jointed_motion_ros.errors import ParameterError
from jointed_motion_ros.node import JointedMotionNode
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import synthetic, synthetic_depth
import numpy as np
from poses import random_pose
import pytest
from rclpy.parameter import Parameter
from rclpy_fixtures import camera_info_msg, CX, CY, diagnostic_values, F, HEIGHT, joints_of, Peer
from rclpy_fixtures import project
from rclpy_fixtures import RELIABLE, WIDTH
from sensor_msgs.msg import CameraInfo, Image

SECOND = 1_000_000_000
SKELETON = load_skeleton('h36m17')
LENGTHS = np.random.default_rng(7).uniform(0.15, 0.4, size=SKELETON.num_parts)
CAMERA = CameraModel.from_intrinsics(F, F, CX, CY)
TYPES = conversions.rclpy_message_types()


def side_on_pose(seed: int = 1) -> np.ndarray:
    """Return an h36m17 pose with every part seen side-on: one frame shows every length."""
    return random_pose(SKELETON, LENGTHS, np.random.default_rng(seed),
                       side_on=tuple(range(SKELETON.num_parts)))


def depth_info_msg(width: int, height: int, scale: float) -> CameraInfo:
    """Return the CameraInfo of a depth image ``scale`` times the keypoints' resolution."""
    msg = camera_info_msg()
    msg.width, msg.height = width, height
    f, cx, cy = F * scale, (CX + 0.5) * scale - 0.5, (CY + 0.5) * scale - 0.5
    msg.k = [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]
    msg.p = [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


class DepthPeer(Peer):
    """The test peer, plus publishers of depth images and their CameraInfo."""

    def __init__(self, context):
        """Create the peer and the depth publishers."""
        super().__init__(context)
        self.image_pub = self.node.create_publisher(Image, '/depth_image', RELIABLE)
        self.depth_info_pub = self.node.create_publisher(CameraInfo, '/depth_camera_info',
                                                         RELIABLE)

    def needed_publishers(self, source: str) -> list:
        """Return the peer's publishers a node with ``reference_depth_source`` subscribes to."""
        needed = super().needed_publishers(source)
        if source == 'depth_image':
            needed += [self.image_pub, self.depth_info_pub]
        return needed

    def send_image(self, stamp_ns: int, depth: np.ndarray, encoding: str = '16UC1',
                   **kwargs) -> None:
        """Publish a depth image (metres, NaN = invalid) in ``encoding``."""
        fields = synthetic_depth.image_fields(depth, encoding, **kwargs)
        self.image_pub.publish(conversions.depth_image_message(
            TYPES, stamp_ns, 'camera_optical_frame', **fields))

    def send_keypoints(self, stamp_ns: int, pixels: np.ndarray) -> None:
        """Publish keypoints only."""
        self.keypoints_pub.publish(conversions.keypoints_to_pose_array(
            TYPES, stamp_ns, 'camera_optical_frame', pixels, np.ones(len(pixels))))

    def answer(self, stamp_ns: int, timeout: float = 5.0):
        """Wait for the joints_3d (and part_lengths) of a frame; return both."""
        def answered() -> bool:
            return any(self._ns(m) == stamp_ns for m in self.joints) and \
                len(self.lengths) >= len(self.joints)
        assert self.spin_until(answered, timeout), \
            f'no joints_3d for the frame at {stamp_ns} ns; logged:\n{self.log_text()}'
        index = next(i for i, m in enumerate(self.joints) if self._ns(m) == stamp_ns)
        return self.joints[index], np.array(self.lengths[index].data)


@pytest.fixture
def peer_class():
    """Use the peer with depth image publishers for ``peer`` and ``ros``."""
    return DepthPeer


def renderer(width: int = WIDTH, height: int = HEIGHT, scale: float = 1.0):
    """Return a depth renderer for the test camera (or one of another resolution)."""
    if scale == 1.0:
        return synthetic_depth.DepthRenderer(CAMERA, width, height)
    info = conversions.camera_info_to_data(depth_info_msg(width, height, scale))
    return synthetic_depth.DepthRenderer(CameraModel.from_camera_info(info), width, height)


def spoiled(depth: np.ndarray, pixels: np.ndarray, seed: int) -> np.ndarray:
    """Holes everywhere (15 % of the pixels) and a NaN disc on a joint that is not the root."""
    rng = np.random.default_rng(seed)
    return synthetic_depth.add_holes(depth, 0.15, rng, centres=[pixels[5]], radius=6.0)


# ----------------------------------------------------------------------------- depth image

@pytest.mark.parametrize('encoding, bigendian', [('16UC1', False), ('32FC1', False),
                                                 ('16UC1', True), ('32FC1', True)])
def test_depth_images_give_the_lengths_of_the_point_stamped_path(ros, encoding, bigendian):
    peer, start = ros.peer, ros.start
    truth = [side_on_pose(seed) for seed in (1, 2, 3)]
    depths = [frame[SKELETON.reference, 2] for frame in truth]
    if encoding == '16UC1':   # what the image can carry: millimetres, or float32 metres
        depths = [round(z * 1000.0) / 1000.0 for z in depths]
    else:
        depths = [float(np.float32(z)) for z in depths]
    topic = start(skeleton='h36m17')
    by_topic = []
    for i, frame in enumerate(truth):
        peer.solve((10 + i) * SECOND, frame, depth=depths[i])
        by_topic.append(np.array(peer.lengths[-1].data))
    peer.executor.remove_node(topic)
    topic.destroy_node()
    peer.joints.clear()
    peer.lengths.clear()
    node = start(reference_depth_source='depth_image', depth_image_offset=0.0,
                 depth_image_joints='')
    draw = renderer()
    for i, frame in enumerate(truth):
        stamp = (10 + i) * SECOND
        pixels = project(frame)
        peer.send_image(stamp, spoiled(draw.render_patches(frame), pixels, i), encoding,
                        is_bigendian=bigendian, padding=4)
        peer.send_keypoints(stamp, pixels)
        joints, lengths = peer.answer(stamp)
        np.testing.assert_allclose(lengths, by_topic[i], rtol=1e-6)
        assert joints_of(joints)[SKELETON.reference, 2] == pytest.approx(depths[i], rel=1e-6)
    np.testing.assert_allclose(lengths, LENGTHS, rtol=5e-3)   # millimetre depths
    assert node.pipeline.counters['frames_solved'] == 3


def test_a_capsule_body_over_a_floor_gives_the_pelvis_depth_within_centimetres(ros):
    peer, start = ros.peer, ros.start
    truth = synthetic.make_motion(SKELETON, synthetic.HUMAN_LENGTHS_H36M, 5, motion='walk',
                                  distance=3.5, seed=4)
    start(reference_depth_source='depth_image', depth_image_offset=0.11)
    draw = synthetic_depth.DepthRenderer(CAMERA, WIDTH, HEIGHT,
                                         floor=GroundPlane(synthetic.CAMERA_HEIGHT))
    for i, frame in enumerate(truth):
        stamp = (10 + i) * SECOND
        pixels = project(frame)
        depth = synthetic_depth.add_noise(draw.render(SKELETON, frame), 0.01,
                                          np.random.default_rng(i))
        peer.send_image(stamp, spoiled(depth, pixels, i), '32FC1')
        peer.send_keypoints(stamp, pixels)
        joints, _ = peer.answer(stamp)
        assert abs(joints_of(joints)[SKELETON.reference, 2] - frame[SKELETON.reference, 2]) \
            < 0.04


def depth_rate_warnings(peer, send_image) -> list:
    """Send 40 frames in ~0.8 s, an image where ``send_image(i)``; return the solver statuses."""
    truth = side_on_pose()
    pixels, image = project(truth), renderer().render_patches(truth)
    peer.diagnostics.clear()
    for i in range(40):
        stamp = (10 * SECOND) + i * SECOND // 50
        if send_image(i):
            peer.send_image(stamp, image)
        peer.send_keypoints(stamp, pixels)
        peer.spin_for(0.02)
    peer.spin_for(0.5)
    return [diagnostic_values(array) for array in peer.diagnostics]


def test_diagnostics_warn_when_depth_images_arrive_slower_than_keypoints(ros):
    """Half the images lost (as over best-effort DDS): WARN in /diagnostics, naming the fix."""
    ros.start(reference_depth_source='depth_image', depth_image_joints='',
              diagnostics_period=0.25)
    statuses = depth_rate_warnings(ros.peer, lambda i: i % 2 == 0)
    fix = 'qos_overrides./depth_image.subscription.reliability:=reliable'
    warned = [s for s in statuses if fix in s.get('message', '')]
    assert warned, [s.get('message') for s in statuses]
    assert all(s['level'] == DiagnosticStatus.WARN for s in warned)
    assert '/depth_image arrives at' in warned[0]['message']
    rates = [float(s['rate_depth_image_hz']) / float(s['rate_keypoints_hz']) for s in warned]
    assert all(rate < 0.9 for rate in rates), rates
    ros.peer.wait_log(fix)


def test_no_depth_rate_warning_when_every_image_arrives(ros):
    ros.start(reference_depth_source='depth_image', depth_image_joints='',
              diagnostics_period=0.25)
    statuses = depth_rate_warnings(ros.peer, lambda i: True)
    assert any(s.get('frames_solved') for s in statuses)
    assert not [s for s in statuses if 'qos_overrides' in s.get('message', '')]


def test_half_resolution_depth_is_scaled_through_depth_camera_info(ros):
    peer, start = ros.peer, ros.start
    node = start(reference_depth_source='depth_image', depth_image_offset=0.0,
                 depth_image_joints='')
    truth = side_on_pose()
    draw = renderer(WIDTH // 2, HEIGHT // 2, 0.5)
    peer.send_image(10 * SECOND, draw.render_patches(truth, half=3))
    peer.send_keypoints(10 * SECOND, project(truth))
    peer.wait_log('depth image is 640x360 but the keypoints camera_info is 1280x720')
    assert node.pipeline.counters['dropped_depth_image_size'] == 1
    peer.depth_info_pub.publish(depth_info_msg(WIDTH // 2, HEIGHT // 2, 0.5))
    peer.wait_log('depth_camera_info received (640x360)')
    peer.send_image(11 * SECOND, draw.render_patches(truth, half=3))
    peer.send_keypoints(11 * SECOND, project(truth))
    joints, lengths = peer.answer(11 * SECOND)
    assert joints_of(joints)[SKELETON.reference, 2] == pytest.approx(
        truth[SKELETON.reference, 2], abs=0.0011)
    np.testing.assert_allclose(lengths, LENGTHS, rtol=0.01)


@pytest.mark.parametrize('spoil, reason, log', [
    (lambda f: dict(f, encoding='rgb8'), 'depth_image_encoding', "encoding 'rgb8' refused"),
    (lambda f: dict(f, encoding='mono16'), 'depth_image_encoding', "encoding 'mono16'"),
    (lambda f: dict(f, step=2), 'depth_image_malformed', 'step 2 is less than width'),
    (lambda f: dict(f, data=f['data'][:100]), 'depth_image_malformed', 'has 100 bytes'),
    (lambda f: dict(f, data=bytes(len(f['data']))), 'depth_window_invalid',
     'depth pixels valid around'),
], ids=['rgb8', 'mono16', 'short_step', 'short_data', 'all_invalid'])
def test_bad_depth_images_are_logged_counted_and_the_node_runs_on(ros, spoil, reason, log):
    peer, start = ros.peer, ros.start
    node = start(reference_depth_source='depth_image')
    truth = side_on_pose()
    fields = spoil(synthetic_depth.image_fields(renderer().render_patches(truth), '16UC1'))
    peer.image_pub.publish(conversions.depth_image_message(
        TYPES, 10 * SECOND, 'camera_optical_frame', **fields))
    peer.send_keypoints(10 * SECOND, project(truth))
    peer.wait_log(log)
    assert node.pipeline.counters['dropped_' + reason] == 1
    assert peer.joints == []
    peer.send_image(11 * SECOND, renderer().render_patches(truth))
    peer.send_keypoints(11 * SECOND, project(truth))
    peer.answer(11 * SECOND)


# ----------------------------------------------------------------------------- constant

def test_constant_depth_needs_no_depth_topic(ros):
    peer, start = ros.peer, ros.start
    truth = side_on_pose()
    node = start(reference_depth_source='constant',
                 reference_depth=float(truth[SKELETON.reference, 2]))
    assert peer.depth_pub.get_subscription_count() == 0
    peer.send_keypoints(10 * SECOND, project(truth))
    joints, lengths = peer.answer(10 * SECOND)
    np.testing.assert_allclose(joints_of(joints), truth, atol=1e-6)
    np.testing.assert_allclose(lengths, LENGTHS, rtol=1e-6)
    peer.wait_log('reference depth fixed at')
    assert node.pipeline.counters['frames_solved'] == 1


@pytest.mark.parametrize('params, message', [
    ({'reference_depth_source': 'constant'}, 'reference_depth > 0'),
    ({'reference_depth_source': 'constant', 'reference_depth': math.nan}, 'reference_depth'),
    ({'reference_depth_source': 'constant', 'reference_depth': -3.0}, 'reference_depth'),
    ({'reference_depth_source': 'ground_plane'}, 'ground_camera_height'),
    ({'reference_depth_source': 'depth_image', 'depth_image_window': 6}, 'odd'),
    ({'reference_depth_source': 'depth_image', 'depth_image_joints': 'belly'},
     "no joint 'belly'"),
    ({'reference_depth_source': 'laser'}, 'reference_depth_source'),
])
def test_bad_depth_parameters_are_refused_at_start(context, params, message):
    with pytest.raises(ParameterError, match=message):
        JointedMotionNode(context=context, parameter_overrides=[
            Parameter(name, value=value) for name, value in
            {'state_file': '', **params}.items()])


# ----------------------------------------------------------------------------- the floor

def test_ground_plane_at_the_contact_joint_gives_the_point_stamped_lengths(ros):
    peer, start = ros.peer, ros.start
    truth = side_on_pose(4)
    ankle = SKELETON.joint_index('r_ankle')
    height = float(truth[ankle, 1]) + 0.08          # the floor 8 cm under the ankle centre
    if height <= 0.1:
        truth = truth + [0.0, 0.1 - height + 0.3, 0.0]
        height = float(truth[ankle, 1]) + 0.08
    topic = start(reference_joint='r_ankle')
    peer.solve(10 * SECOND, truth, reference=ankle)
    expected = np.array(peer.lengths[-1].data)
    peer.executor.remove_node(topic)
    topic.destroy_node()
    peer.joints.clear()
    peer.lengths.clear()
    start(reference_joint='r_ankle', reference_depth_source='ground_plane',
          ground_camera_height=height, ground_contact_joint='r_ankle')
    peer.send_keypoints(10 * SECOND, project(truth))
    joints, lengths = peer.answer(10 * SECOND)
    assert joints_of(joints)[ankle, 2] == pytest.approx(truth[ankle, 2], rel=1e-9)
    np.testing.assert_allclose(lengths, expected, rtol=1e-9)


def test_ground_plane_with_the_lowest_ankle_follows_a_walk(ros):
    peer, start = ros.peer, ros.start
    truth = synthetic.make_motion(SKELETON, synthetic.HUMAN_LENGTHS_H36M, 8, motion='walk',
                                  distance=3.5, seed=2)
    node = start(reference_depth_source='ground_plane',
                 ground_camera_height=synthetic.CAMERA_HEIGHT)
    assert 'floor 0.9 m below the camera' in peer.wait_log('reference depth from a floor')
    for i, frame in enumerate(truth):
        peer.send_keypoints((10 + i) * SECOND, project(frame))
        joints, _ = peer.answer((10 + i) * SECOND)
        assert abs(joints_of(joints)[SKELETON.reference, 2] - frame[SKELETON.reference, 2]) \
            < 0.4
    pixels = project(truth[0])
    pixels[:, 1] -= 1000.0                         # every ray above the horizon
    peer.send_keypoints(30 * SECOND, pixels)
    peer.wait_log('does not meet the floor')
    assert node.pipeline.counters['dropped_ground_ray_above_horizon'] == 1
