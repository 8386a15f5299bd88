"""
Soak: a million frames through the node's code path with resident memory sampled.

``pipeline`` mode drives ``Pipeline.on_keypoints`` / ``on_depth`` directly (the one code
path of node and replay, without messages) for ``--frames`` frames (default 1 000 000) of a
repeating walk with faults mixed in at fixed rates: keypoints with no depth, depths with no
keypoints, late depths, out-of-order and repeated stamps, wrong joint counts, NaN and negative
depths, a time jump back every 200 000 frames. ``node`` mode does the same through the
node's callbacks (``_on_depth``, ``_on_keypoints`` fed the CDR bytes of real rclpy messages,
as their raw subscriptions are; outputs published with no subscriber; /diagnostics every 1000
frames) at a smaller scale (default 100 000).

Resident memory (VmRSS from /proc/self/status) is sampled every ``--every`` frames; the
start figure is taken after a warm-up (the first 5 % of the frames, at least 10 000), so
first-use allocations (imports, caches, numpy pools) do not count as growth. The run fails
(exit 1) if RSS grew by more than ``--allowed-mib`` (default 2 MiB) from the warm-up sample
to the end, or if a pairing buffer grew past its bound.

Run: ``python -m benchmarks.soak [pipeline|node] [--frames N] [--method seed|robust]
[--write docs/performance.md]`` from the repository root.
"""

import argparse
import gc
import json
import math
from pathlib import Path
import sys
import time
from typing import Callable, Dict, List

from benchmarks.report import write_between_markers
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools.synthetic import default_camera, HUMAN_LENGTHS_H36M, make_motion
from jointed_motion_ros.tools.synthetic import observe
import numpy as np

PERIOD_NS = 33_333_333
F, WIDTH, HEIGHT = 1100.0, 1280, 720
MARK_BEGIN = '<!-- soak:begin -->'
MARK_END = '<!-- soak:end -->'


def rss_kib() -> int:
    """Return this process's resident set size in KiB."""
    with open('/proc/self/status') as status:
        for line in status:
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    raise RuntimeError('no VmRSS in /proc/self/status')


def frames(count: int = 3000):
    """Return (pixels (T, J, 2), confidences (T, J), depths (T,)) of a noisy walk."""
    skeleton = load_skeleton('h36m17')
    joints = make_motion(skeleton, HUMAN_LENGTHS_H36M, count, motion='mixed', seed=5)
    _, camera = default_camera(WIDTH, HEIGHT, F)
    return observe(camera, joints, noise_px=1.0, occlusion=0.02, seed=5, reference=skeleton)


def events(total: int, feed_keypoints: Callable, feed_depth: Callable,
           on_sample: Callable[[int], None], every: int) -> None:
    """
    Feed ``total`` frames with faults mixed in; call ``on_sample(frame)`` every ``every``.

    Frame t is stamped ``t * PERIOD_NS`` (+1000 s), except that every 200 000 frames time
    jumps back to the start (a looped bag).
    """
    pixels, confidences, depths = frames()
    count = len(pixels)
    for t in range(total):
        i = t % count
        stamp = (1000 * 1_000_000_000) + (t % 200_000) * PERIOD_NS
        depth = float(depths[i])
        if t % 1000 == 17:        # keypoints whose depth never comes
            feed_keypoints(stamp, pixels[i], confidences[i])
        elif t % 1000 == 31:      # a depth with no keypoints
            feed_depth(stamp, depth)
        elif t % 1000 == 47:      # the depth late (after the next frame's keypoints)
            feed_keypoints(stamp, pixels[i], confidences[i])
            feed_keypoints(stamp + PERIOD_NS // 2, pixels[i], confidences[i])
            feed_depth(stamp, depth)
        elif t % 1000 == 63:      # an old stamp again (out of order) and a repeat
            feed_depth(stamp - 3 * PERIOD_NS, depth)
            feed_keypoints(stamp - 3 * PERIOD_NS, pixels[i], confidences[i])
            feed_depth(stamp, depth)
            feed_keypoints(stamp, pixels[i], confidences[i])
            feed_depth(stamp, depth)
            feed_keypoints(stamp, pixels[i], confidences[i])
        elif t % 1000 == 79:      # wrong joint count
            feed_depth(stamp, depth)
            feed_keypoints(stamp, pixels[i][:5], confidences[i][:5])
        elif t % 1000 == 95:      # NaN and negative depth
            feed_depth(stamp, math.nan if t % 2 else -1.0)
            feed_keypoints(stamp, pixels[i], confidences[i])
        else:
            feed_depth(stamp, depth)
            feed_keypoints(stamp, pixels[i], confidences[i])
        if t % every == 0:
            on_sample(t)


def run_pipeline(total: int, method: str, every: int) -> Dict[str, object]:
    """Soak the Pipeline directly."""
    pipeline = Pipeline(PipelineConfig(method=method, fx=F, fy=F, cx=WIDTH / 2.0,
                                       cy=HEIGHT / 2.0, max_pending=100))
    pairer = pipeline._pairer
    samples: List[tuple] = []
    pending_max = [0, 0]

    def sample(t: int) -> None:
        gc.collect()
        samples.append((t, rss_kib()))
        keypoints, depths = pairer.pending
        pending_max[0] = max(pending_max[0], keypoints)
        pending_max[1] = max(pending_max[1], depths)

    started = time.perf_counter()
    events(total, lambda s, p, c: pipeline.on_keypoints(s, 'camera_optical_frame', p, c),
           pipeline.on_depth, sample, every)
    elapsed = time.perf_counter() - started
    sample(total)
    return summarise('Pipeline', method, total, elapsed, samples, pipeline.counters,
                     pending_max, pairer.max_pending)


def run_node(total: int, method: str, every: int) -> Dict[str, object]:
    """Soak the node's callbacks in-process (real rclpy messages, no peer)."""
    from geometry_msgs.msg import PointStamped, Pose, PoseArray
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message
    from jointed_motion_ros.node import JointedMotionNode
    context = rclpy.Context()
    rclpy.init(context=context)
    overrides = [Parameter('method', value=method), Parameter('state_file', value=''),
                 Parameter('fx', value=F), Parameter('fy', value=F),
                 Parameter('cx', value=WIDTH / 2.0), Parameter('cy', value=HEIGHT / 2.0),
                 Parameter('diagnostics_period', value=0.0)]
    node = JointedMotionNode(context=context, parameter_overrides=overrides)
    pairer = node.pipeline._pairer
    samples: List[tuple] = []
    pending_max = [0, 0]

    def keypoints(stamp: int, pixels: np.ndarray, confidences: np.ndarray) -> None:
        msg = PoseArray()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.header.frame_id = 'camera_optical_frame'
        poses = []
        for (u, v), c in zip(pixels.tolist(), confidences.tolist()):
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = u, v, c
            poses.append(pose)
        msg.poses = poses
        node._on_keypoints(serialize_message(msg))  # the raw subscription's bytes

    def depth(stamp: int, value: float) -> None:
        msg = PointStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.point.z = value
        node._on_depth(serialize_message(msg))

    def sample(t: int) -> None:
        if t % 1000 == 0:
            node.publish_diagnostics()
        if t % every == 0:
            gc.collect()
            samples.append((t, rss_kib()))
            waiting = pairer.pending
            pending_max[0] = max(pending_max[0], waiting[0])
            pending_max[1] = max(pending_max[1], waiting[1])

    started = time.perf_counter()
    events(total, keypoints, depth, sample, 1000)
    elapsed = time.perf_counter() - started
    gc.collect()
    samples.append((total, rss_kib()))
    counters = dict(node.pipeline.counters)
    counters['callback_errors'] = node._callback_errors
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    return summarise('node callbacks', method, total, elapsed, samples, counters,
                     pending_max, pairer.max_pending)


def summarise(path: str, method: str, total: int, elapsed: float, samples: List[tuple],
              counters: Dict[str, int], pending_max: List[int],
              bound: int) -> Dict[str, object]:
    """Return the soak figures: RSS at warm-up and end, growth, pending maxima, counters."""
    warm = max(total // 20, 10_000)
    after = [(t, kib) for t, kib in samples if t >= warm] or samples[-1:]
    start_t, start_kib = after[0]
    end_t, end_kib = samples[-1]
    tail = [kib for _, kib in after]
    slope = float(np.polyfit([t for t, _ in after], tail, 1)[0]) * 1e6 if len(after) > 2 \
        else 0.0
    return {'path': path, 'method': method, 'frames': total, 'seconds': elapsed,
            'fps': total / elapsed, 'rss_first_kib': samples[0][1],
            'rss_start_kib': start_kib, 'rss_start_frame': start_t, 'rss_end_kib': end_kib,
            'rss_max_kib': max(tail), 'growth_kib': end_kib - start_kib,
            'slope_kib_per_million': slope, 'pending_max': pending_max,
            'pending_bound': bound, 'counters': counters}


def table(rows: List[Dict[str, object]]) -> str:
    """Return the markdown table of soak runs."""
    lines = ['| path | method | frames | frames/s | RSS after warm-up | RSS at end | growth | '
             'most waiting (keypoints, depths) / bound |',
             '| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |']
    for row in rows:
        lines.append(
            f'| {row["path"]} | `{row["method"]}` | {row["frames"]:,} | {row["fps"]:,.0f} | '
            f'{row["rss_start_kib"] / 1024:.1f} MiB (frame {row["rss_start_frame"]:,}) | '
            f'{row["rss_end_kib"] / 1024:.1f} MiB | {row["growth_kib"]:+,} KiB | '
            f'{tuple(row["pending_max"])} / {row["pending_bound"]} |')
    drops = {}
    for row in rows:
        for name, count in row['counters'].items():
            if name.startswith('dropped_') and count:
                drops.setdefault(name[len('dropped_'):], []).append(f'{count:,}')
    lines.append('')
    lines.append('Drops counted (per run, in row order): ' + '; '.join(
        f'{reason} {" / ".join(counts)}' for reason, counts in sorted(drops.items())) + '.')
    return '\n'.join(lines)


def write_table(path: Path, text: str) -> None:
    """Put ``text`` between this script's markers in ``path`` (appending them if absent)."""
    write_between_markers(path, text, MARK_BEGIN, MARK_END)


def main() -> int:
    """Run the soaks asked for; print the table; exit 1 if memory grew."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('modes', nargs='*', default=['pipeline', 'node'],
                        choices=['pipeline', 'node'])
    parser.add_argument('--frames', type=int, default=None,
                        help='frames per run (default: 1 000 000 pipeline, 100 000 node)')
    parser.add_argument('--method', default='seed', choices=['seed', 'robust'])
    parser.add_argument('--every', type=int, default=10_000, help='RSS sample interval')
    parser.add_argument('--allowed-mib', type=float, default=2.0)
    parser.add_argument('--write', type=Path, default=None)
    parser.add_argument('--json', type=Path, default=None)
    args = parser.parse_args()
    rows = []
    for mode in args.modes:
        if mode == 'pipeline':
            rows.append(run_pipeline(args.frames or 1_000_000, args.method, args.every))
        else:
            rows.append(run_node(args.frames or 100_000, args.method, args.every))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    text = table(rows)
    print(text)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    if args.write:
        write_table(args.write, text)
    failed = [row for row in rows if row['growth_kib'] > args.allowed_mib * 1024 or
              max(row['pending_max']) > row['pending_bound']]
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
