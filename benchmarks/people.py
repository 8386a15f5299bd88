"""
Many people at once (``people: true``): accuracy per person, cost per person, load over DDS.

``accuracy``
    Five people of different builds from the real motion capture of the benchmark split (each
    clip scaled about its pelvis by its own factor, 0.88-1.12), side by side before one camera,
    solved by one :class:`~jointed_motion_ros.people.People` with their frames interleaved as a
    tracker sends them, then each alone through a Pipeline. Length error / MPJPE / wrong side
    (as ``benchmarks.accuracy``), causal and whole-bag, at several noise levels.
``cost``
    The People core's time per frame with 1, 5 and 10 people in one run: linear means the
    time per person-frame stays flat.
``dds``
    The installed node's code path (``python -m jointed_motion_ros.node``, ``people: true``,
    robust) against a bare rclpy relay of the same topics, each in its own process, fed by a
    publisher process with N people at 30 Hz: the share of frames delivered and the added
    latency (receipt here - header stamp).

Run: ``python -m benchmarks.people [accuracy|cost|dds|all] [--quick]``; writes
``benchmarks/output/people.md``.
"""

import argparse
import json
import os
from pathlib import Path
import struct
import subprocess
import sys
import time
from typing import Dict, List

from benchmarks.accuracy import metrics, OUTPUT
from benchmarks.throughput import interrupt
from jointed_motion_ros.people import People
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import mocap, synthetic
from jointed_motion_ros.tools.ros_domain import reserve_domain_id
import numpy as np

FPS = 30.0
SCALES = (0.88, 0.95, 1.0, 1.06, 1.12)
NAMESPACE = '/humans/bodies'
F = 1100.0


def crowd(frames: int, sigma: float, count: int = 5, seed: int = 0) -> List[dict]:
    """Return ``count`` people: truth (T,J,3), pixels, confidences, depths, true lengths."""
    skeleton = load_skeleton('h36m17')
    clips = [c for c in mocap.load_clips(split='benchmark') if len(c.positions) >= frames]
    info, camera = synthetic.default_camera(f=F)
    people = []
    for k in range(count):
        clip = clips[(seed + 3 * k) % len(clips)]
        truth = mocap.in_view(clip.positions[:frames], skeleton, 0.7 * k + seed,
                              distance=3.5 + 0.6 * k)
        pelvis = truth[:, :1]
        truth = pelvis + SCALES[k % len(SCALES)] * (truth - pelvis)
        truth[..., 0] += (k - (count - 1) / 2) * 0.9  # side by side
        lengths = np.linalg.norm(truth[:, skeleton.part_end] - truth[:, skeleton.part_start],
                                 axis=2).mean(axis=0)
        pixels, conf, depths = synthetic.observe(camera, truth, noise_px=sigma,
                                                 seed=seed + k + int(10 * sigma),
                                                 reference=skeleton)
        people.append({'id': f'p{k}', 'truth': truth, 'pixels': pixels, 'conf': conf,
                       'depths': depths, 'lengths': lengths})
    return people, info, skeleton


def _collect(results, joints, lengths) -> None:
    for result in results:
        index = int(round(result.stamp_ns * FPS / 1e9))
        joints[index] = result.joints
        lengths[index] = result.lengths


def solve_crowd(people: List[dict], info, skeleton, whole: bool) -> Dict[str, tuple]:
    """Solve everyone with one People, frames interleaved; return joints and lengths by id."""
    core = People(PipelineConfig(method='robust'), timeout_s=3600.0, whole_sequence=whole)
    core.on_camera_info(info)
    frames = people[0]['pixels'].shape[0]
    out = {p['id']: (np.full((frames, skeleton.num_joints, 3), np.nan),
                     np.zeros((frames, skeleton.num_parts))) for p in people}
    for t in range(frames):
        stamp = int(round(t * 1e9 / FPS))
        for person in people:
            pid = person['id']
            core.on_keypoints(pid, stamp, 'camera', person['pixels'][t], person['conf'][t])
            _collect(core.on_depth(pid, stamp, float(person['depths'][t])), *out[pid])
    for pid, due in core.close(frames * 10 ** 9)[0].items():
        _collect(due, *out[pid])
    return out


def solve_alone(person: dict, info, skeleton, whole: bool) -> tuple:
    """Solve one person through a Pipeline of its own; return joints and lengths."""
    pipeline = Pipeline(PipelineConfig(method='robust'))
    if whole:
        pipeline.record_sequence()
    pipeline.on_camera_info(info)
    frames = person['pixels'].shape[0]
    joints = np.full((frames, skeleton.num_joints, 3), np.nan)
    lengths = np.zeros((frames, skeleton.num_parts))
    for t in range(frames):
        stamp = int(round(t * 1e9 / FPS))
        pipeline.on_keypoints(stamp, 'camera', person['pixels'][t], person['conf'][t])
        _collect(pipeline.on_depth(stamp, float(person['depths'][t])), joints, lengths)
    if whole:
        _collect(pipeline.sequence_results(), joints, lengths)
    return joints, lengths


def bench_accuracy(quick: bool) -> str:
    """Return the accuracy table: per person, alone and in the crowd of five."""
    frames = 150 if quick else 300
    lines = ['| σ (px) | mode | alone: length / MPJPE / wrong side | in a crowd of 5 | '
             'identical |', '| ---: | --- | --- | --- | --- |']
    for sigma in ((2.0,) if quick else (0.0, 2.0, 5.0)):
        people, info, skeleton = crowd(frames, sigma)
        for whole in (False, True):
            together = solve_crowd(people, info, skeleton, whole)
            rows = {'alone': [], 'crowd': []}
            same = True
            for person in people:
                alone = solve_alone(person, info, skeleton, whole)
                mine = together[person['id']]
                same &= bool(np.array_equal(alone[0], mine[0], equal_nan=True))
                for key, (joints, lengths) in (('alone', alone), ('crowd', mine)):
                    rows[key].append(metrics(skeleton, person['truth'], joints, lengths,
                                             person['lengths']))
            cells = [' / '.join((f'{100 * np.mean([r["length"] for r in rows[k]]):.1f} %',
                                 f'{np.mean([r["mpjpe"] for r in rows[k]]):.0f} mm',
                                 f'{100 * np.nanmean([r["wrong"] for r in rows[k]]):.0f} %'))
                     for k in ('alone', 'crowd')]
            lines.append(f'| {sigma:g} | {"whole bag" if whole else "causal"} | {cells[0]} | '
                         f'{cells[1]} | {"yes" if same else "NO"} |')
    return '\n'.join(lines)


def bench_cost(quick: bool) -> str:
    """Return the People core's time per person-frame with 1, 5 and 10 people."""
    frames = 60 if quick else 200
    lines = ['| people | ms per frame (all people) | ms per person-frame |',
             '| ---: | ---: | ---: |']
    for count in (1, 5, 10):
        people, info, _ = crowd(frames, 2.0, count=count)
        core = People(PipelineConfig(method='robust'), timeout_s=3600.0)
        core.on_camera_info(info)
        started = time.perf_counter()
        for t in range(frames):
            stamp = int(round(t * 1e9 / FPS))
            for person in people:
                core.on_keypoints(person['id'], stamp, 'camera', person['pixels'][t],
                                  person['conf'][t])
                core.on_depth(person['id'], stamp, float(person['depths'][t]))
        seconds = time.perf_counter() - started
        lines.append(f'| {count} | {1e3 * seconds / frames:.2f} | '
                     f'{1e3 * seconds / frames / count:.2f} |')
    return '\n'.join(lines)


# ----------------------------------------------------------------------------- DDS load

def _qos(reliable: bool):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT)


def publish(count: int, seconds: float, rate: float) -> int:
    """Publish ``count`` people at ``rate`` Hz each for ``seconds``; print a JSON summary."""
    from benchmarks.dds_publisher import depth_bytes, keypoints_bytes, with_stamp
    from geometry_msgs.msg import PointStamped, PoseArray
    import rclpy
    people, _, _ = crowd(int(rate * seconds) + 1, 2.0, count=count)
    rclpy.init()
    node = rclpy.create_node('people_publisher')
    publishers = [(node.create_publisher(PoseArray, f'{NAMESPACE}/{p["id"]}/keypoints',
                                         _qos(True)),
                   node.create_publisher(PointStamped, f'{NAMESPACE}/{p["id"]}/reference_depth',
                                         _qos(True))) for p in people]
    templates = [([keypoints_bytes(px, 'camera') for px in p['pixels']],
                  [depth_bytes(d, 'camera') for d in p['depths']]) for p in people]
    deadline = time.monotonic() + 30.0
    while any(k.get_subscription_count() == 0 for k, _ in publishers):
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'no subscribers'}), flush=True)
            return 1
        time.sleep(0.05)
    time.sleep(1.0)
    start_ns, sent = time.time_ns(), 0
    frames = int(rate * seconds)
    for t in range(frames):
        due = start_ns + int(t * 1e9 / rate)
        while time.time_ns() < due:
            time.sleep(max(0.0, (due - time.time_ns()) / 1e9 - 0.0005))
        stamp = time.time_ns()
        for (kp_pub, depth_pub), (keypoints, depths) in zip(publishers, templates):
            depth_pub.publish(with_stamp(depths[t], stamp))
            kp_pub.publish(with_stamp(keypoints[t], stamp))
            sent += 1
    print(json.dumps({'start_ns': start_ns, 'end_ns': time.time_ns(), 'sent': sent}),
          flush=True)
    time.sleep(1.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def relay(count: int) -> int:
    """Relay each person's keypoints bytes to its joints_3d, until SIGINT (the yardstick)."""
    from geometry_msgs.msg import PoseArray
    import rclpy
    from rclpy.executors import ExternalShutdownException
    rclpy.init()
    node = rclpy.create_node('people_relay')
    for k in range(count):
        out = node.create_publisher(PoseArray, f'{NAMESPACE}/p{k}/joints_3d', _qos(True))
        node.create_subscription(PoseArray, f'{NAMESPACE}/p{k}/keypoints', out.publish,
                                 _qos(False), raw=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _run_target(name: str, command: List[str], count: int, seconds: float, env: dict,
                rate: float) -> dict:
    """Start a target, feed it, receive here; return delivered share and latency."""
    from geometry_msgs.msg import PoseArray
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    received: List[tuple] = []
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'people_receiver_{name}', context=context)

    def on_joints(raw: bytes) -> None:
        sec, nanosec = struct.unpack_from('<iI', raw, 4)
        received.append((sec * 1_000_000_000 + nanosec, time.time_ns()))
    for k in range(count):
        node.create_subscription(PoseArray, f'{NAMESPACE}/p{k}/joints_3d', on_joints,
                                 _qos(True), raw=True)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    target = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    publisher = subprocess.Popen([sys.executable, '-m', 'benchmarks.people', '_publish',
                                  str(count), str(seconds), str(rate)], env=env,
                                 stdout=subprocess.PIPE, text=True)
    try:
        while publisher.poll() is None:
            executor.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
    finally:
        interrupt(target)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    summary = json.loads(publisher.stdout.read().strip().splitlines()[-1])
    stamps = np.array(received, dtype=np.int64).reshape(-1, 2)
    inside = (stamps[:, 0] >= summary['start_ns']) & (stamps[:, 0] <= summary['end_ns'])
    latency = (stamps[inside, 1] - stamps[inside, 0]) / 1e6
    return {'sent': summary['sent'], 'received': int(inside.sum()),
            'p50': float(np.percentile(latency, 50)) if latency.size else float('nan'),
            'p99': float(np.percentile(latency, 99)) if latency.size else float('nan')}


def bench_dds(quick: bool) -> str:
    """Return the node against the relay, 10 people at 30 Hz (and 16, unless quick)."""
    domain = reserve_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                           os.environ.get('PYTHONPATH', '')]))
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    seconds = 5.0 if quick else 15.0
    lines = ['| people x 30 Hz | relay: delivered / p50 / p99 | node: delivered / p50 / p99 | '
             'node p99 added |', '| ---: | --- | --- | ---: |']
    for count in ((10,) if quick else (10, 16)):
        results = {}
        for name, command in (
                ('relay', [sys.executable, '-m', 'benchmarks.people', '_relay', str(count)]),
                ('node', [sys.executable, '-m', 'jointed_motion_ros.node', '--ros-args',
                          '-p', 'people:=true', '-p', "state_file:=''", '-p', f'fx:={F}',
                          '-p', f'fy:={F}', '-p', 'cx:=640.0', '-p', 'cy:=360.0',
                          '-p', 'people_discovery_period:=0.1'])):
            results[name] = _run_target(name, command, count, seconds, env, 30.0)
        cells = [f'{100 * r["received"] / r["sent"]:.1f} % / {r["p50"]:.2f} ms / '
                 f'{r["p99"]:.2f} ms' for r in (results['relay'], results['node'])]
        lines.append(f'| {count} | {cells[0]} | {cells[1]} | '
                     f'{results["node"]["p99"] - results["relay"]["p99"]:.2f} ms |')
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Run the chosen parts; print and write benchmarks/output/people.md."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == '_publish':
        return publish(int(argv[1]), float(argv[2]), float(argv[3]))
    if argv and argv[0] == '_relay':
        return relay(int(argv[1]))
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('part', nargs='?', default='all',
                        choices=('accuracy', 'cost', 'dds', 'all'))
    parser.add_argument('--quick', action='store_true')
    args = parser.parse_args(argv)
    sections = []
    for name, bench in (('accuracy', bench_accuracy), ('cost', bench_cost),
                        ('dds', bench_dds)):
        if args.part in (name, 'all'):
            text = f'## {name}\n\n{bench(args.quick)}\n'
            print(text, flush=True)
            sections.append(text)
    OUTPUT.mkdir(parents=True, exist_ok=True)
    (OUTPUT / 'people.md').write_text('# people benchmark\n\n' + '\n'.join(sections))
    return 0


if __name__ == '__main__':
    sys.exit(main())
