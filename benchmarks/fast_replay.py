"""
Prototype: the replay's inner loop with raw CDR in and out (for replay.py).

The same Pipeline fed in the same bag order as ``jointed_motion_replay``, but keypoints are read
from their CDR bytes (``conversions.keypoints_from_cdr``), depths with one ``struct`` read, a
camera_info only deserialised when its bytes after the header change, and the outputs written
as CDR bytes built from numpy (``conversions.joints_to_pose_array_cdr``,
``lengths_to_multiarray_cdr``; ``jointed_motion_replay`` now reads keypoints and writes its
outputs this way too). ``main`` checks the output equals the replay's on a bag and prints
frames/s of both.

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/fast_replay.py [FRAMES]``.
"""

from pathlib import Path
import struct
import sys
import tempfile
import time

from jointed_motion_ros.conversions import joints_to_pose_array_cdr as pose_array_cdr
from jointed_motion_ros.conversions import keypoints_from_cdr
from jointed_motion_ros.conversions import lengths_to_multiarray_cdr as multiarray_cdr
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _after_header(raw: bytes) -> int:
    """Return the offset just past header.frame_id (unaligned) in a CDR message."""
    (size,) = struct.unpack_from('<I', raw, 12)
    return 16 + size


def depth_from_cdr(raw: bytes) -> tuple:
    """Return ``(stamp_ns, point.z)`` of a PointStamped's CDR bytes."""
    sec, nanosec = struct.unpack_from('<iI', raw, 4)
    offset = _after_header(raw)
    offset += -(offset - 4) % 8
    return sec * 1_000_000_000 + nanosec, struct.unpack_from('<d', raw, offset + 16)[0]


def fast_replay(input_bag: str, output_bag: str, method: str = 'seed') -> dict:
    """Replay ``input_bag`` into ``output_bag``; return frames, frames/s."""
    from jointed_motion_ros.conversions import camera_info_to_data
    from jointed_motion_ros.pipeline import Pipeline
    from jointed_motion_ros.parameters import config_from_values
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    typestore = get_typestore(Stores.ROS2_JAZZY)
    pipeline = Pipeline(config_from_values({'method': method, 'state_file': ''}))
    roles = {'/keypoints': 'keypoints', '/reference_depth': 'depth',
             '/camera_info': 'camera_info'}
    started = time.perf_counter()
    frames = 0
    last_info = None
    with Reader(Path(input_bag)) as reader, \
            Writer(Path(output_bag), version=Writer.VERSION_LATEST,
                   storage_plugin=StoragePlugin.SQLITE3) as writer:
        joints = writer.add_connection('/joints_3d', 'geometry_msgs/msg/PoseArray',
                                       typestore=typestore)
        lengths = writer.add_connection('/part_lengths', 'std_msgs/msg/Float64MultiArray',
                                        typestore=typestore)
        conns = [c for c in reader.connections if c.topic in roles]
        for conn, _, raw in reader.messages(connections=conns):
            role = roles[conn.topic]
            if role == 'keypoints':
                frames += 1
                stamp, frame_id, pixels, confidences = keypoints_from_cdr(raw)
                results = pipeline.on_keypoints(stamp, frame_id, pixels, confidences)
            elif role == 'depth':
                results = pipeline.on_depth(*depth_from_cdr(raw))
            else:
                body = raw[_after_header(raw):]
                if body != last_info:
                    last_info = body
                    info = camera_info_to_data(typestore.deserialize_cdr(raw, conn.msgtype))
                pipeline.on_camera_info(info)
                results = []
            for result in results:
                writer.write(joints, result.stamp_ns, pose_array_cdr(
                    result.stamp_ns, result.frame_id, result.joints, result.orientations))
                writer.write(lengths, result.stamp_ns, multiarray_cdr(result.lengths))
    elapsed = time.perf_counter() - started
    return {'frames': frames, 'fps': frames / elapsed, 'wall_s': elapsed}


def main() -> int:
    """Compare with jointed_motion_replay on a generated bag: same output, frames/s."""
    from jointed_motion_ros.tools.bagfile import read_output_bag
    from jointed_motion_ros.replay import replay
    from throughput import cached_bag
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 10_000
    bag = cached_bag(count)
    with tempfile.TemporaryDirectory() as directory:
        started = time.perf_counter()
        replay(str(bag), f'{directory}/slow', {'method': 'seed', 'state_file': ''})
        slow = count / (time.perf_counter() - started)
        fast = fast_replay(str(bag), f'{directory}/fast')
        for a, b in zip(read_output_bag(f'{directory}/slow'),
                        read_output_bag(f'{directory}/fast')):
            np.testing.assert_array_equal(a, b)
    print(f'same output; replay {slow:,.0f} frames/s, prototype {fast["fps"]:,.0f} frames/s '
          f'({fast["fps"] / slow:.2f}x) on {count:,} frames')
    return 0


if __name__ == '__main__':
    sys.exit(main())
