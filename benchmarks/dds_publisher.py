"""
A paced keypoints + reference-depth publisher for ``timing table`` (run in its own process).

Publishes pre-serialised messages (the stamp patched into the CDR bytes, ``time.time_ns()``
at the moment of publishing, so a receiver on this machine measures latency from the stamp)
so that the publisher itself costs little CPU. Per frame: the depth, then the keypoints, with
the same stamp. Steps through the offered rates given on the command line, each for
``--seconds``, with a pause between steps, and prints one JSON line per step:
``{"rate": R, "sent": N, "start_ns": ..., "end_ns": ..., "achieved": R'}``.

Run: ``python -m benchmarks.dds_publisher FRAMES.npz --rates 500 1000 --seconds 3``.
"""

import argparse
import json
import struct
import sys
import time

from geometry_msgs.msg import PointStamped, Pose, PoseArray
import numpy as np
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                 reliability=ReliabilityPolicy.RELIABLE)
STAMP_OFFSET = 4
"""Byte offset of header.stamp in a CDR (little-endian) message: after the encapsulation."""


def keypoints_bytes(pixels: np.ndarray, frame_id: str) -> bytearray:
    """Return a serialised keypoints PoseArray (stamp zero) of (J, 2) pixels, confidence 1."""
    msg = PoseArray()
    msg.header.frame_id = frame_id
    poses = []
    for u, v in pixels.tolist():
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = u, v, 1.0
        poses.append(pose)
    msg.poses = poses
    return bytearray(serialize_message(msg))


def depth_bytes(depth: float, frame_id: str) -> bytearray:
    """Return a serialised reference-depth PointStamped (stamp zero)."""
    msg = PointStamped()
    msg.header.frame_id = frame_id
    msg.point.z = float(depth)
    return bytearray(serialize_message(msg))


def with_stamp(template: bytearray, stamp_ns: int) -> bytes:
    """Return ``template`` with header.stamp set to ``stamp_ns``."""
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    struct.pack_into('<iI', template, STAMP_OFFSET, sec, nanosec)
    return bytes(template)


def main() -> int:
    """Publish the rate steps; print one JSON line per step."""
    parser = argparse.ArgumentParser()
    parser.add_argument('frames', help='npz with pixels (T, J, 2) and depths (T,)')
    parser.add_argument('--rates', type=float, nargs='+', required=True)
    parser.add_argument('--seconds', type=float, default=3.0)
    parser.add_argument('--pause', type=float, default=1.0)
    parser.add_argument('--frame-id', default='camera_optical_frame')
    parser.add_argument('--wait', type=float, default=30.0,
                        help='seconds to wait for the subscribers')
    args = parser.parse_args()
    data = np.load(args.frames)
    keypoints = [keypoints_bytes(p, args.frame_id) for p in data['pixels']]
    depths = [depth_bytes(d, args.frame_id) for d in data['depths']]
    rclpy.init()
    node = rclpy.create_node('throughput_publisher')
    kp_pub = node.create_publisher(PoseArray, 'keypoints', QOS)
    depth_pub = node.create_publisher(PointStamped, 'reference_depth', QOS)
    deadline = time.monotonic() + args.wait
    while kp_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    if kp_pub.get_subscription_count() == 0:
        print(json.dumps({'error': 'no subscriber on keypoints'}), flush=True)
        return 1
    time.sleep(1.0)  # let the discovery of the other topics settle
    count = len(keypoints)
    index = 0
    steps = [(False, 50.0, 1.0)] + [(True, rate, args.seconds) for rate in args.rates]
    for report, rate, seconds in steps:  # the first step warms up and is not reported
        total = int(round(rate * seconds))
        start = time.monotonic()
        start_ns = time.time_ns()
        for sent in range(total):
            due = start + sent / rate
            now = time.monotonic()
            if due > now:
                time.sleep(due - now)
            frame = index % count
            index += 1
            stamp_ns = time.time_ns()
            depth_pub.publish(with_stamp(depths[frame], stamp_ns))
            kp_pub.publish(with_stamp(keypoints[frame], stamp_ns))
        elapsed = time.monotonic() - start
        end_ns = time.time_ns()
        if report:
            print(json.dumps({'rate': rate, 'sent': total, 'start_ns': start_ns,
                              'end_ns': end_ns, 'achieved': total / max(elapsed, 1e-9)}),
                  flush=True)
        time.sleep(args.pause)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
