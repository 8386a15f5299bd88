"""
Throughput: the solvers alone, the replay end to end, the live node over DDS (``timing table``).

Three measurements, all in one run so that their ratios mean something on a shared machine
(absolute numbers on a noisy 2-core box move by +-30 % between runs; the ratios much less):

``solver``
    ``Solver.solve`` alone on a precomputed h36m17 (17 joints) walk with 1 px noise, the
    process pinned to one core; frames/s for ``seed`` and ``robust``.
``replay``
    ``jointed_motion_replay`` (the in-process ``replay.replay()``: read, deserialise, pair,
    solve, serialise, write) on a generated 100 000-frame sqlite3 bag (keypoints, depth and a
    camera_info per frame), method seed; robust on a 5 000-frame bag (it is ~20x slower).
    The bag is generated once and cached under the system temp directory.
``node``
    The live node (``python -m jointed_motion_ros.node``, method seed, no state file) in its
    own process, fed by ``benchmarks.dds_publisher`` in another process, received here (raw,
    only the stamp is read); the same for ``benchmarks.relay``, a bare rclpy relay (subscribe
    PoseArray, publish it again). A KEEP_LAST queue is no flow control, so the offered rate
    steps up and the sustained rate is the highest step delivered with at most 0.1 % loss
    (every lower step passing too). Latency = receipt time here - keypoints header stamp (the
    publisher stamps with ``time.time_ns()`` as it publishes). Own ROS_DOMAIN_ID (locked
    against the tests' domains), ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.

Run: ``python -m benchmarks.timing table [--quick] [--only node] [--write docs/performance.md]``
from the repository root (the venv active). ``--write`` replaces the table between the
``<!-- throughput:begin -->`` and ``<!-- throughput:end -->`` markers of that file.
``--profile`` prints cProfile listings (replay and node code path, robust solver). The scenes
here (:func:`scene`, :func:`observations`, :func:`cached_bag`) are the other timings' too.
"""

import argparse
import cProfile
import io
import json
import os
from pathlib import Path
import pstats
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional, Tuple

from benchmarks.report import write_between_markers
from jointed_motion_ros.skeleton import load_skeleton, Skeleton
from jointed_motion_ros.solvers import make_solver
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.tools.ros_domain import reserve_domain_id
from jointed_motion_ros.tools.synthetic import default_camera, HUMAN_LENGTHS_H36M, make_motion
from jointed_motion_ros.tools.synthetic import observe
import numpy as np

REPO = Path(__file__).resolve().parent.parent
RATES = (200, 400, 600, 800, 1000, 1200, 1400, 1700, 2000, 3000, 5000)
LOSS_ALLOWED = 0.001
F, WIDTH, HEIGHT = 1100.0, 1280, 720
NODE_PARAMS = ('-p', 'method:=seed', '-p', "state_file:=''", '-p', f'fx:={F}', '-p', f'fy:={F}',
               '-p', f'cx:={WIDTH / 2.0}', '-p', f'cy:={HEIGHT / 2.0}',
               '-p', 'diagnostics_period:=1.0')
MARK_BEGIN = '<!-- throughput:begin -->'
MARK_END = '<!-- throughput:end -->'


# ----------------------------------------------------------------------------- data

def scene(frames: int, noise_px: float = 1.0, seed: int = 1):
    """Return (skeleton, camera info, camera, pixels (T,J,2), confidences, depths)."""
    skeleton = load_skeleton('h36m17')
    joints = make_motion(skeleton, HUMAN_LENGTHS_H36M, frames, motion='mixed', seed=seed)
    info, camera = default_camera(WIDTH, HEIGHT, F)
    pixels, confidences, depths = observe(camera, joints, noise_px=noise_px, seed=seed,
                                          reference=skeleton)
    return skeleton, info, camera, pixels, confidences, depths


def long_scene(frames: int, period: int = 3000):
    """Return a scene of ``frames`` frames by repeating a ``period``-frame motion."""
    skeleton, info, camera, pixels, confidences, depths = scene(min(frames, period))
    reps = -(-frames // len(pixels))
    return (skeleton, info, camera, np.tile(pixels, (reps, 1, 1))[:frames],
            np.tile(confidences, (reps, 1))[:frames], np.tile(depths, reps)[:frames])


def observations(frames: int) -> Tuple[Skeleton, List[FrameObservation]]:
    """Return the skeleton and the FrameObservations of :func:`scene`, as the solvers get them."""
    skeleton, _, camera, pixels, confidences, depths = scene(frames)
    out = []
    for t in range(frames):
        origins, directions = camera.rays(pixels[t], depths[t])
        out.append(FrameObservation(origins, directions, float(depths[t]), confidences[t],
                                    t * 33_333_333))
    return skeleton, out


# ----------------------------------------------------------------------------- solver

def bench_solver(method: str, frames: int, profile: bool = False) -> Dict[str, float]:
    """Frames/s of ``Solver.solve`` alone, pinned to one core."""
    skeleton, observations_ = observations(frames)
    solver = make_solver(method, skeleton)
    affinity = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(affinity)})
    try:
        for obs in observations_[:min(50, frames // 10)]:  # warm-up, then start afresh
            solver.solve(obs)
        solver = make_solver(method, skeleton)
        profiler = cProfile.Profile() if profile else None
        if profiler:
            profiler.enable()
        started = time.perf_counter()
        for obs in observations_:
            solver.solve(obs)
        elapsed = time.perf_counter() - started
        if profiler:
            profiler.disable()
            print(f'--- profile: {method} solver, {frames} frames')
            print(top(profiler, 14))
    finally:
        os.sched_setaffinity(0, affinity)
    return {'frames': frames, 'fps': frames / elapsed, 'us_per_frame': elapsed / frames * 1e6}


def top(profiler: cProfile.Profile, count: int, key: str = 'tottime') -> str:
    """Return the ``count`` costliest functions of a profile as text."""
    stream = io.StringIO()
    stats = pstats.Stats(profiler, stream=stream)
    stats.sort_stats(key).print_stats(count)
    lines = stream.getvalue().splitlines()
    start = next((i for i, line in enumerate(lines) if 'ncalls' in line), 0)
    return '\n'.join(line.replace(str(REPO) + '/', '') for line in lines[start:] if line)


# ----------------------------------------------------------------------------- replay

def cached_bag(frames: int) -> Path:
    """Return an input bag of ``frames`` frames, generated once into the temp directory."""
    from jointed_motion_ros.tools.bagfile import write_input_bag
    path = Path(tempfile.gettempdir()) / f'jointed_motion_ros-bench-{frames}'
    if (path / 'metadata.yaml').exists():
        return path
    _, info, _, pixels, confidences, depths = long_scene(frames)
    stamps = [1_000_000_000_000 + t * 33_333_333 for t in range(frames)]
    partial = path.with_name(path.name + f'.partial-{os.getpid()}')
    started = time.monotonic()
    write_input_bag(partial, camera_info=info, stamps_ns=stamps, pixels=pixels,
                    confidences=confidences, depths=depths, frame_id='camera_optical_frame')
    os.rename(partial, path)
    print(f'generated {path} ({frames} frames) in {time.monotonic() - started:.0f} s',
          file=sys.stderr)
    return path


def bench_replay(method: str, frames: int, profile: bool = False) -> Dict[str, float]:
    """Frames/s of the replay end to end (read, solve, write) on a ``frames``-frame bag."""
    from jointed_motion_ros.replay import replay
    bag = cached_bag(frames)
    with tempfile.TemporaryDirectory() as directory:
        profiler = cProfile.Profile() if profile else None
        if profiler:
            profiler.enable()
        started = time.perf_counter()
        summary = replay(str(bag), str(Path(directory) / 'out'),
                         {'method': method, 'state_file': ''})
        elapsed = time.perf_counter() - started
        if profiler:
            profiler.disable()
            print(f'--- profile: replay, method {method}, {frames} frames')
            print(top(profiler, 25))
    assert summary.frames_solved == frames, summary.text()
    return {'frames': frames, 'fps': frames / elapsed, 'wall_s': elapsed}


# ----------------------------------------------------------------------------- node

class Receiver:
    """A raw joints_3d subscription in this process: (stamp, receipt) pairs, nothing else."""

    def __init__(self) -> None:
        """Create the context, node, subscription and a spinning thread."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from geometry_msgs.msg import PoseArray
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('throughput_receiver', context=self.context)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.received: List[tuple] = []
        self.subscription = self.node.create_subscription(PoseArray, 'joints_3d', self._on_raw,
                                                          qos, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_raw(self, raw: bytes) -> None:
        now = time.time_ns()
        sec, nanosec = struct.unpack_from('<iI', raw, 4)
        self.received.append((sec * 1_000_000_000 + nanosec, now))

    def _spin(self) -> None:
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.05)

    def publishers(self) -> int:
        """Return how many publishers joints_3d has."""
        return self.subscription.get_publisher_count()

    def close(self) -> None:
        """Stop spinning and shut the context down."""
        import rclpy
        self._stop = True
        self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def ros_env(domain: int) -> Dict[str, str]:
    """Return the environment of the DDS processes: own domain, localhost only."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONPATH'] = os.pathsep.join([str(REPO), env.get('PYTHONPATH', '')]).rstrip(':')
    env['PYTHONUNBUFFERED'] = '1'
    return env


def interrupt(process: subprocess.Popen, timeout: float = 10.0) -> None:
    """Stop a target with SIGINT, as a user would; kill it if it is not gone in ``timeout``."""
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def bench_target(name: str, command: List[str], receiver: Receiver, frames_file: Path,
                 rates: tuple, seconds: float, env: Dict[str, str],
                 log_dir: Path) -> List[Dict[str, float]]:
    """Run one target (node or relay) through the rate steps; return one row per step."""
    receiver.received.clear()
    log = open(log_dir / f'{name}.log', 'w')
    target = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env,
                              cwd=str(log_dir))
    cpu = CpuSampler(target.pid)
    try:
        deadline = time.monotonic() + 30.0
        while receiver.publishers() == 0:
            if time.monotonic() > deadline or target.poll() is not None:
                raise RuntimeError(f'{name} never published joints_3d; see {log.name}')
            time.sleep(0.1)
        publisher = subprocess.run(
            [sys.executable, '-m', 'benchmarks.dds_publisher', str(frames_file), '--rates',
             *[str(r) for r in rates], '--seconds', str(seconds)],
            capture_output=True, text=True, env=env, timeout=60 + len(rates) * (seconds + 3))
        time.sleep(0.5)
    finally:
        cpu.stop()
        signalled = time.monotonic()
        interrupt(target)
        shutdown_s = time.monotonic() - signalled
        log.close()
    steps = [json.loads(line) for line in publisher.stdout.splitlines() if line.startswith('{')]
    if publisher.returncode != 0 or not steps or 'error' in steps[0]:
        raise RuntimeError(f'publisher failed: {publisher.stdout} {publisher.stderr}')
    received = np.array(receiver.received, dtype=np.int64).reshape(-1, 2)
    rows = []
    for step in steps:
        inside = (received[:, 0] >= step['start_ns']) & (received[:, 0] <= step['end_ns'])
        latency_ms = (received[inside, 1] - received[inside, 0]) / 1e6
        got = int(inside.sum())
        cpu_s = cpu.seconds_between(step['start_ns'], step['end_ns'])
        rows.append({'rate': step['rate'], 'achieved': step['achieved'], 'sent': step['sent'],
                     'received': got, 'loss': 1.0 - got / step['sent'],
                     'received_per_s': got / ((step['end_ns'] - step['start_ns']) / 1e9),
                     'cpu_us_per_frame': 1e6 * cpu_s / step['sent'],
                     'p50_ms': float(np.percentile(latency_ms, 50)) if got else float('nan'),
                     'p99_ms': float(np.percentile(latency_ms, 99)) if got else float('nan'),
                     'shutdown_s': shutdown_s, 'exit_code': target.returncode})
    return rows


class CpuSampler:
    """Samples a process's CPU time (user + system, /proc/<pid>/stat) every 20 ms."""

    def __init__(self, pid: int) -> None:
        """Start sampling ``pid`` in a thread."""
        self.pid = pid
        self.samples: List[tuple] = []  # (time.time_ns(), cpu seconds)
        self._tick = os.sysconf('SC_CLK_TCK')
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            try:
                fields = Path(f'/proc/{self.pid}/stat').read_text().rsplit(')', 1)[1].split()
            except OSError:
                return
            self.samples.append((time.time_ns(), (int(fields[11]) + int(fields[12])) / self._tick))

    def stop(self) -> None:
        """Stop sampling."""
        self._stop.set()
        self.thread.join(timeout=1.0)

    def seconds_between(self, start_ns: int, end_ns: int) -> float:
        """Return the CPU seconds the process used from ``start_ns`` to ``end_ns``."""
        if len(self.samples) < 2:
            return float('nan')
        times, cpu = np.array(self.samples, dtype=float).T
        return float(np.interp(end_ns, times, cpu) - np.interp(start_ns, times, cpu))


def cpu_per_frame(rows: List[Dict[str, float]], below: float) -> float:
    """Return the median CPU us per frame over the steps offered below ``below`` frames/s."""
    values = [row['cpu_us_per_frame'] for row in rows if row['rate'] < below]
    return float(np.median(values)) if values else float('nan')


def sustained(rows: List[Dict[str, float]]) -> Optional[Dict[str, float]]:
    """Return the highest step with loss <= 0.1 % (all lower ones passing too), or None."""
    best = None
    for row in rows:
        if row['loss'] > LOSS_ALLOWED or row['achieved'] < 0.97 * row['rate']:
            break
        best = row
    return best


def bench_node(quick: bool, log_dir: Path, depth: int,
               step_seconds: float = 3.0) -> Dict[str, object]:
    """Relay and node over DDS, input queues ``depth`` deep, through the rate steps."""
    domain = reserve_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env = ros_env(domain)
    _, _, _, pixels, _, depths = scene(300)
    frames_file = log_dir / 'frames.npz'
    np.savez(frames_file, pixels=pixels, depths=depths)
    rates = RATES[:6] if quick else RATES
    seconds = 1.5 if quick else step_seconds
    receiver = Receiver()
    try:
        relay = bench_target('relay', [sys.executable, '-m', 'benchmarks.relay', '--depth',
                                       str(depth)], receiver, frames_file, rates, seconds, env,
                             log_dir)
        overrides = []
        for topic in ('/keypoints', '/reference_depth'):
            overrides += ['-p', f'qos_overrides.{topic}.subscription.depth:={depth}']
        node = bench_target('node', [sys.executable, '-m', 'jointed_motion_ros.node',
                                     '--ros-args', *NODE_PARAMS, *overrides], receiver,
                            frames_file, rates, seconds, env, log_dir)
    finally:
        receiver.close()
    return {'domain': domain, 'depth': depth, 'relay': relay, 'node': node,
            'step_seconds': seconds}


def profile_node_path(frames: int = 5000) -> str:
    """Profile the node's callbacks (CDR bytes in, out) in-process, without DDS."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message
    from jointed_motion_ros.node import JointedMotionNode
    from geometry_msgs.msg import PointStamped, Pose, PoseArray
    _, _, _, pixels, _, depths = scene(frames)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=reserve_domain_id())
    overrides = [Parameter('method', value='seed'), Parameter('state_file', value=''),
                 Parameter('fx', value=F), Parameter('fy', value=F),
                 Parameter('cx', value=WIDTH / 2.0), Parameter('cy', value=HEIGHT / 2.0)]
    node = JointedMotionNode(context=context, parameter_overrides=overrides)
    messages = []
    for t in range(frames):
        keypoints = PoseArray()
        keypoints.header.stamp.sec, keypoints.header.stamp.nanosec = 1000 + t, 0
        keypoints.header.frame_id = 'camera_optical_frame'
        poses = []
        for u, v in pixels[t].tolist():
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = u, v, 1.0
            poses.append(pose)
        keypoints.poses = poses
        depth = PointStamped()
        depth.header = keypoints.header
        depth.point.z = float(depths[t])
        messages.append((serialize_message(keypoints), serialize_message(depth)))
    profiler = cProfile.Profile()
    started = time.perf_counter()
    profiler.enable()
    for keypoints, depth in messages:
        node._on_depth(depth)
        node._on_keypoints(keypoints)
    profiler.disable()
    elapsed = time.perf_counter() - started
    solved = node.pipeline.counters['frames_solved']
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    return (f'--- profile: node callbacks in-process (no DDS), {frames} frames, {solved} solved,'
            f' {frames / elapsed:.0f} frames/s under the profiler\n' + top(profiler, 25))


# ----------------------------------------------------------------------------- report

def table(results: Dict[str, object]) -> str:
    """Return the markdown table of a run."""
    lines = ['| measurement | frames/s | note |', '| --- | ---: | --- |']
    solver = results.get('solver', {})
    for method in ('seed', 'robust'):
        if method in solver:
            row = solver[method]
            lines.append(f'| solver `{method}` alone, 17 joints, one core | {row["fps"]:,.0f} '
                         f'| {row["us_per_frame"]:.0f} us/frame over {row["frames"]:,} frames |')
    replay = results.get('replay', {})
    for method in ('seed', 'robust'):
        if method in replay:
            row = replay[method]
            lines.append(f'| `jointed_motion_replay` `{method}`, end to end | {row["fps"]:,.0f} '
                         f'| {row["frames"]:,}-frame sqlite3 bag in {row["wall_s"]:.1f} s |')
    node = results.get('node')
    if node:
        relay_best, node_best = sustained(node['relay']), sustained(node['node'])
        relay_rate = relay_best['rate'] if relay_best else 0.0
        node_rate = node_best['rate'] if node_best else 0.0
        ratio = node_rate / relay_rate if relay_rate else float('nan')
        depth = node.get('depth', 10)
        lines.append(f'| bare rclpy relay over DDS, sustained (<= 0.1 % loss) | '
                     f'{relay_rate:,.0f} | the yardstick; input queue {depth} deep |')
        lines.append(f'| live node `seed` over DDS, sustained (<= 0.1 % loss) | '
                     f'{node_rate:,.0f} | node / relay = {ratio:.2f}; input queues {depth} '
                     'deep |')
        relay_cpu, node_cpu = cpu_per_frame(node['relay'], 1000), cpu_per_frame(node['node'], 1000)
        lines.append(f'| CPU per frame below 1 000/s (median of the steps), node / relay | '
                     f'{node_cpu:.0f} us / {relay_cpu:.0f} us | relay / node = '
                     f'{relay_cpu / node_cpu:.2f}: the rates one core could sustain |')
        relay_peak = max(row['received_per_s'] for row in node['relay'])
        node_peak = max(row['received_per_s'] for row in node['node'])
        lines.append(f'| most frames/s delivered at any step, node / relay | '
                     f'{node_peak:,.0f} / {relay_peak:,.0f} | node / relay = '
                     f'{node_peak / relay_peak:.2f} (overloaded: the node loses a frame when '
                     'either of its two inputs is dropped) |')
        lines.append(f'| SIGINT to exit (state saved), node / relay | '
                     f'{node["node"][0]["shutdown_s"]:.2f} s / '
                     f'{node["relay"][0]["shutdown_s"]:.2f} s | exit codes '
                     f'{node["node"][0]["exit_code"]} / {node["relay"][0]["exit_code"]} |')
        lines.append('')
        lines.append('Latency, keypoints stamp to joints_3d receipt (ms), per offered rate '
                     f'({node.get("step_seconds", 3.0):g} s per step); loss = share of frames '
                     'never received:')
        lines.append('')
        header = ('| offered /s | relay p50 | relay p99 | relay loss | relay CPU us | node p50 | '
                  'node p99 | node loss | node CPU us | added p50 | added p99 |')
        rule = '| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |'
        lines += [header, rule]
        for relay_row, node_row in zip(node['relay'], node['node']):
            lines.append(f'| {relay_row["rate"]:,.0f} | {relay_row["p50_ms"]:.2f} | '
                         f'{relay_row["p99_ms"]:.2f} | {100 * relay_row["loss"]:.1f} % | '
                         f'{relay_row["cpu_us_per_frame"]:.0f} | '
                         f'{node_row["p50_ms"]:.2f} | {node_row["p99_ms"]:.2f} | '
                         f'{100 * node_row["loss"]:.1f} % | {node_row["cpu_us_per_frame"]:.0f} | '
                         f'{node_row["p50_ms"] - relay_row["p50_ms"]:+.2f} | '
                         f'{node_row["p99_ms"] - relay_row["p99_ms"]:+.2f} |')
    lines.append('')
    lines.append(f'Measured {time.strftime("%Y-%m-%d %H:%M", time.gmtime())} UTC on '
                 f'{os.cpu_count()} cores, Python {sys.version.split()[0]}, one run of '
                 '`python -m benchmarks.timing table`.')
    return '\n'.join(lines)


def write_table(path: Path, text: str) -> None:
    """Put ``text`` between this script's markers in ``path`` (appending them if absent)."""
    write_between_markers(path, text, MARK_BEGIN, MARK_END)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``timing table`` to ``parser``."""
    parser.add_argument('--quick', action='store_true', help='fewer frames and rate steps')
    parser.add_argument('--only', default='solver,replay,node',
                        help='comma-separated subset of solver, replay, node')
    parser.add_argument('--write', type=Path, default=None, help='markdown file to update')
    parser.add_argument('--profile', action='store_true', help='print cProfile listings')
    parser.add_argument('--depth', type=int, default=100,
                        help='input queue depth of node and relay (node default: 10)')
    parser.add_argument('--json', type=Path, default=None, help='write the raw results')
    parser.add_argument('--step-seconds', type=float, default=3.0,
                        help='seconds per offered rate step (the p99 of a step is its worst '
                             '1 %%: in short steps one scheduling stall sets it)')


def run(args: argparse.Namespace) -> int:
    """Run the chosen measurements; print the table (and write it with --write)."""
    only = set(args.only.split(','))
    results: Dict[str, object] = {}
    if 'solver' in only:
        results['solver'] = {
            'seed': bench_solver('seed', 5000 if args.quick else 20000),
            'robust': bench_solver('robust', 300 if args.quick else 2000, args.profile)}
        print(json.dumps(results['solver']), file=sys.stderr)
    if 'replay' in only:
        results['replay'] = {
            'seed': bench_replay('seed', 10_000 if args.quick else 100_000),
            'robust': bench_replay('robust', 1000 if args.quick else 5000)}
        print(json.dumps(results['replay']), file=sys.stderr)
        if args.profile:
            bench_replay('seed', 10_000, profile=True)
    if args.profile:
        print(profile_node_path())
    if 'node' in only:
        with tempfile.TemporaryDirectory(prefix='jointed_motion_ros-throughput-') as directory:
            results['node'] = bench_node(args.quick, Path(directory), args.depth,
                                         args.step_seconds)
        print(json.dumps(results['node']), file=sys.stderr)
    text = table(results)
    print(text)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    if args.write:
        write_table(args.write, text)
    return 0
