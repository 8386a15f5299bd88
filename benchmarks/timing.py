"""
The one timing entry point: ``python -m benchmarks.timing COMMAND [options]``.

Run from the repository root with the venv active (``source .venv/bin/activate``; the DDS
commands also need ``AMENT_PREFIX_PATH=$PWD/.venv``). Every command has ``--help``.

``table``
    The solvers alone, the replay end to end and the live node against a bare rclpy relay
    over DDS, in one run so that their ratios mean something (``benchmarks.throughput``);
    ``--write docs/performance.md`` puts the table there.
``solver``
    Frames/s of ``seed`` and ``robust`` alone on the throughput scene, pinned to one core,
    best of ``--runs`` (other load only ever slows a run down); the robust state's size;
    ``--profile`` for a cProfile listing.
``pipeline``
    The Pipeline's own CPU per frame, with and without the solve: what the node and the
    replay spend around the solver.
``floor``
    The cheapest per-frame work a robust-type solver cannot skip, each piece written as fast as
    Python + numpy allow, against the 50 us budget (``benchmarks.robust_floor``).
``modes``
    ``jointed_motion_replay`` on one bag of real motion capture (the mocap benchmark split,
    2 px noise) in each mode: ``seed``, ``robust --causal`` (the node's frames), ``robust.lag``
    5 and the whole-bag default, alternated, frames per wall second; and a bare rosbags
    copy of the same bag (read every message, write it to a new bag, nothing decoded).
``ab OLD NEW``
    Two source trees' replays alternated in fresh processes on one cached bag: medians of
    frames per wall and per CPU second, and their ratio (e.g. ``OLD`` from
    ``git archive HEAD | tar -x -C /tmp/old``). ``--whole-bag``: ``robust --causal`` and the
    whole-bag default on the real-motion bag of ``modes`` instead, and the whole-bag stage's
    own ms per frame (the two modes' difference).
``instructions TREE...``
    Machine instructions per frame of each tree, counted by valgrind (deterministic, unlike
    time on a shared machine): ``--mode solver|causal|whole|lag`` (``benchmarks.instructions``).
"""

import argparse
import cProfile
import os
from pathlib import Path
import statistics
import subprocess
import sys
import time
from typing import Dict, List, Optional, Tuple

from benchmarks import instructions, robust_floor, throughput
from jointed_motion_ros.solvers import make_solver
import yaml

AB_CHILD = """
import sys, tempfile, time
import jointed_motion_ros
from jointed_motion_ros.replay import replay
with tempfile.TemporaryDirectory() as directory:
    started, cpu = time.perf_counter(), time.process_time()
    summary = replay(sys.argv[1], directory + '/out',
                     {'method': sys.argv[3], 'state_file': ''}, causal=sys.argv[4] == 'causal')
    elapsed, cpu = time.perf_counter() - started, time.process_time() - cpu
assert summary.frames_solved == int(sys.argv[2]), summary.text()
print(jointed_motion_ros.__file__, int(sys.argv[2]) / elapsed, int(sys.argv[2]) / cpu)
"""


# ----------------------------------------------------------------------------- solver

def best_of(method: str, frames: int, runs: int) -> Dict[str, float]:
    """Return the best frames/s of ``runs`` fresh ``method`` solvers on the throughput scene."""
    skeleton, observations = throughput.observations(frames)
    affinity = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(affinity)})
    try:
        best = float('inf')
        for _ in range(runs):
            solver = make_solver(method, skeleton)
            started = time.perf_counter()
            for obs in observations:
                solver.solve(obs)
            best = min(best, time.perf_counter() - started)
    finally:
        os.sched_setaffinity(0, affinity)
    state = len(yaml.safe_dump(solver.to_state()))
    return {'fps': frames / best, 'us_per_frame': best / frames * 1e6, 'state_chars': state}


def run_solver(args: argparse.Namespace) -> int:
    """Print the frames/s of each solver asked for (and a profile with --profile)."""
    for method in args.methods.split(','):
        frames = args.frames or (20_000 if method == 'seed' else 1000)
        row = best_of(method, frames, args.runs)
        print(f'{method:7s} {row["fps"]:9,.0f} frames/s {row["us_per_frame"]:8.1f} us/frame '
              f'(best of {args.runs} runs of {frames} frames); state '
              f'{row["state_chars"]:,} characters of YAML')
        if args.profile:
            skeleton, observations = throughput.observations(frames)
            solver = make_solver(method, skeleton)
            profiler = cProfile.Profile()
            profiler.enable()
            for obs in observations:
                solver.solve(obs)
            profiler.disable()
            print(throughput.top(profiler, 20))
    return 0


# ----------------------------------------------------------------------------- pipeline

def pipeline_cost(method: str, frames: int,
                  profiler: Optional[cProfile.Profile] = None) -> Tuple[float, float]:
    """Return CPU us per frame of the Pipeline with its solver, and of the solver alone."""
    from jointed_motion_ros.parameters import config_from_values
    from jointed_motion_ros.pipeline import Pipeline
    _, info, _, pixels, confidences, depths = throughput.scene(frames)
    stamps = [1_000_000_000_000 + t * 33_333_333 for t in range(frames)]
    pipeline = Pipeline(config_from_values({'method': method, 'state_file': ''}))
    observations: List[object] = []
    solve = pipeline.solver.solve

    def recording(observation):
        observations.append(observation)
        return solve(observation)
    pipeline.solver.solve = recording  # keep the observations for the solver-alone run
    if profiler:
        profiler.enable()
    started = time.process_time()
    solved = 0
    for t, stamp in enumerate(stamps):
        pipeline.on_camera_info(info)
        solved += len(pipeline.on_depth(stamp, float(depths[t]), stamp))
        solved += len(pipeline.on_keypoints(stamp, 'camera_optical_frame', pixels[t].copy(),
                                            confidences[t].copy(), stamp))
    total = time.process_time() - started
    if profiler:
        profiler.disable()
    assert solved == frames, solved
    pipeline.solver.solve = solve
    pipeline.solver.reset()
    started = time.process_time()
    for observation in observations:
        solve(observation)
    alone = time.process_time() - started
    return total / frames * 1e6, alone / frames * 1e6


def run_pipeline(args: argparse.Namespace) -> int:
    """Print the Pipeline's share of the per-frame CPU time."""
    profiler = cProfile.Profile() if args.profile else None
    total, alone = pipeline_cost(args.method, args.frames, profiler)
    if profiler:
        print(throughput.top(profiler, 25))
    print(f'{args.method}: pipeline with solver {total:.1f} us/frame, solver alone '
          f'{alone:.1f}, pipeline share {total - alone:.1f} us/frame '
          f'(CPU time, {args.frames} frames)')
    return 0


# ----------------------------------------------------------------------------- ab

def replay_rates(tree: str, bag: Path, frames: int, method: str = 'seed',
                 mode: str = 'causal') -> Tuple[float, float]:
    """Return the frames per wall and per CPU second of one replay with ``tree`` imported."""
    root = str(Path(tree).resolve())
    env = dict(os.environ, PYTHONPATH=root)
    # -P: no current directory first on sys.path, where this repository's own package
    # would shadow the tree's (the child prints which one it imported)
    out = subprocess.run([sys.executable, '-P', '-c', AB_CHILD, str(bag), str(frames), method,
                          mode], env=env, check=True, capture_output=True, text=True
                         ).stdout.split()
    if not out[-3].startswith(root):
        raise SystemExit(f'the child imported {out[-3]}, not the tree {tree}')
    return float(out[-2]), float(out[-1])


def run_ab(args: argparse.Namespace) -> int:
    """Alternate the two trees and print the medians and the ratio."""
    if args.whole_bag:
        args.frames = args.frames or 3000
        return run_ab_whole_bag(args)
    args.frames = args.frames or 100_000
    bag = throughput.cached_bag(args.frames)
    rates: Dict[str, List[Tuple[float, float]]] = {'old': [], 'new': []}
    for _ in range(args.rounds):
        for name, tree in (('old', args.old), ('new', args.new)):
            rates[name].append(replay_rates(tree, bag, args.frames))
            wall, cpu = rates[name][-1]
            print(f'{name} {wall:8.0f} frames/s, {cpu:8.0f} frames/CPU s', flush=True)
    for index, unit in ((0, 'frames/s'), (1, 'frames/CPU s')):
        old = statistics.median(r[index] for r in rates['old'])
        new = statistics.median(r[index] for r in rates['new'])
        print(f'median old {old:.0f}, new {new:.0f} {unit}, new/old {new / old:.3f}')
    return 0


def run_ab_whole_bag(args: argparse.Namespace) -> int:
    """Alternate the trees' causal and whole-bag replays of real motion; print the medians."""
    import tempfile
    runs = [(name, tree, mode) for name, tree in (('old', args.old), ('new', args.new))
            for mode in ('causal', 'whole')]
    rates: Dict[tuple, List[Tuple[float, float]]] = {(name, mode): [] for name, _, mode in runs}
    with tempfile.TemporaryDirectory() as directory:
        bag = Path(directory) / 'in'
        frames = real_motion_bag(bag, args.frames)
        for _ in range(args.rounds):
            for name, tree, mode in runs:
                rates[name, mode].append(replay_rates(tree, bag, frames, 'robust', mode))
                wall, cpu = rates[name, mode][-1]
                print(f'{name} {mode:6s} {wall:8.0f} frames/s, {cpu:8.0f} frames/CPU s',
                      flush=True)
    for index, unit in ((0, 'frames/s'), (1, 'frames/CPU s')):
        for name in ('old', 'new'):
            causal = statistics.median(r[index] for r in rates[name, 'causal'])
            whole = statistics.median(r[index] for r in rates[name, 'whole'])
            print(f'median {name}: causal {causal:.0f} {unit}, whole bag {whole:.0f} '
                  f'(causal/whole {causal / whole:.2f}), whole-bag stage '
                  f'{1e3 / whole - 1e3 / causal:.2f} ms/frame ({frames} frames)')
    return 0


# ----------------------------------------------------------------------------- modes

MODES = (('seed', ['-p', 'method:=seed']), ('robust --causal', ['--causal']),
         ('robust lag 5', ['--causal', '-p', 'robust.lag:=5']), ('robust whole bag', []))


def real_motion_bag(path: Path, frames: int) -> int:
    """Write a bag of the benchmark split's clips end to end (2 px noise); return frames."""
    import numpy as np
    from jointed_motion_ros.skeleton import load_skeleton
    from jointed_motion_ros.tools import mocap
    from jointed_motion_ros.tools.bagfile import write_input_bag
    from jointed_motion_ros.tools.synthetic import default_camera
    skeleton = load_skeleton('h36m17')
    clips = mocap.load_clips(split='benchmark')
    joints = np.concatenate([mocap.in_view(clip.positions, skeleton, 1.0 + index,
                                           distance=4.5)
                             for index, clip in enumerate(clips)])[:frames]
    info, camera = default_camera(f=1145.0)
    pixels = camera.project(joints.reshape(-1, 3)).reshape(len(joints), -1, 2)
    pixels += np.random.default_rng(0).normal(0.0, 2.0, pixels.shape)
    stamps = [1_000_000_000 + t * 33_333_333 for t in range(len(joints))]
    write_input_bag(path, camera_info=info, stamps_ns=stamps, pixels=pixels,
                    confidences=np.ones(pixels.shape[:2]), depths=joints[:, 0, 2],
                    frame_id='camera')
    return len(joints)


def bare_pass(bag: Path, out: Path) -> None:
    """Copy every message of ``bag`` to a new sqlite3 bag with rosbags alone (no decoding)."""
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import get_typestore, Stores
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader, Writer(out, version=Writer.VERSION_LATEST) as writer:
        connections = {}
        for connection in reader.connections:
            connections[connection.id] = writer.add_connection(
                connection.topic, connection.msgtype, typestore=typestore,
                serialization_format=connection.ext.serialization_format,
                offered_qos_profiles=connection.ext.offered_qos_profiles)
        for connection, stamp, raw in reader.messages():
            writer.write(connections[connection.id], stamp, raw)


def run_modes(args: argparse.Namespace) -> int:
    """Replay one real-motion bag in every mode, ``--rounds`` times alternated."""
    import tempfile
    from jointed_motion_ros.replay import main as replay_main
    with tempfile.TemporaryDirectory() as directory:
        bag = Path(directory) / 'in'
        frames = real_motion_bag(bag, args.frames)
        rates: Dict[str, List[float]] = {name: [] for name, _ in MODES}
        rates['bare rosbags copy'] = []
        for round_index in range(args.rounds):
            started = time.perf_counter()
            bare_pass(bag, Path(directory) / f'bare_{round_index}')
            rates['bare rosbags copy'].append(frames / (time.perf_counter() - started))
            for mode, (name, extra) in enumerate(MODES):
                out = Path(directory) / f'out_{round_index}_{mode}'
                started = time.perf_counter()
                code = replay_main([str(bag), str(out), '-q', '-p', "state_file:=''"] + extra)
                assert code == 0, name
                rates[name].append(frames / (time.perf_counter() - started))
        for name, values in rates.items():
            print(f'{name:18s} {statistics.median(values):8.0f} frames/s (median of '
                  f'{len(values)}, {frames} frames)')
    return 0


# ----------------------------------------------------------------------------- main

def parser() -> argparse.ArgumentParser:
    """Return the command line parser, one sub-command per measurement."""
    main_parser = argparse.ArgumentParser(prog='python -m benchmarks.timing',
                                          description=__doc__.split('\n\n')[0].strip())
    commands = main_parser.add_subparsers(dest='command', required=True)
    table = commands.add_parser('table', help='solvers, replay, node vs relay over DDS')
    throughput.add_arguments(table)
    table.set_defaults(run=throughput.run)
    solver = commands.add_parser('solver', help='the solvers alone, best of N runs')
    solver.add_argument('--methods', default='seed,robust', help='comma-separated')
    solver.add_argument('--frames', type=int, default=0,
                        help='frames per run (default 20 000 seed, 1 000 robust)')
    solver.add_argument('--runs', type=int, default=3)
    solver.add_argument('--profile', action='store_true')
    solver.set_defaults(run=run_solver)
    pipeline = commands.add_parser('pipeline', help="the Pipeline's own cost per frame")
    pipeline.add_argument('--frames', type=int, default=20_000)
    pipeline.add_argument('--method', default='seed', choices=['seed', 'robust'])
    pipeline.add_argument('--profile', action='store_true')
    pipeline.set_defaults(run=run_pipeline)
    floor = commands.add_parser('floor', help="a robust-type solver's floor vs 50 us")
    robust_floor.add_arguments(floor)
    floor.set_defaults(run=robust_floor.run)
    modes = commands.add_parser('modes', help='the replay of real motion in every mode')
    modes.add_argument('--frames', type=int, default=3000)
    modes.add_argument('--rounds', type=int, default=2)
    modes.set_defaults(run=run_modes)
    counted = commands.add_parser('instructions', help='instructions per frame (valgrind)')
    instructions.add_arguments(counted)
    counted.set_defaults(run=instructions.run)
    ab = commands.add_parser('ab', help="two source trees' replays alternated")
    ab.add_argument('old')
    ab.add_argument('new')
    ab.add_argument('--frames', type=int, default=0,
                    help='frames (default 100 000, with --whole-bag 3000)')
    ab.add_argument('--rounds', type=int, default=3)
    ab.add_argument('--whole-bag', action='store_true',
                    help='robust causal vs whole bag on real motion (default 3000 frames)')
    ab.set_defaults(run=run_ab)
    return main_parser


def main(argv: Optional[List[str]] = None) -> int:
    """Run the measurement the command line names."""
    args = parser().parse_args(argv)
    return args.run(args)


if __name__ == '__main__':
    sys.exit(main())
